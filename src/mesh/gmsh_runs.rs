//! Each rank's run of a Gmsh MSH 4.1 file: every rank scans the file and
//! parses only its run of the nodes and of the elements (the small header
//! sections, physical names and entities, in full), so no rank holds the
//! whole mesh. What the whole-file reader ([`super::gmsh`]) decides from
//! the whole mesh is decided here by exchanges: node tags to indices, the
//! cells' dimension and the regions' order, the cell of each tagged face,
//! the orientation of each cell. The result is the [`Slice`] of the mesh
//! the whole-file reader builds, cut into runs.

use super::distributed::Slice;
use super::gmsh::{element_nodes, MshError, ONE_SECTION};
use super::{cell_faces, corner_jacobian_min, holder, nodes_per_cell, nodes_per_face};
use crate::parallel::{exchange, first_error};
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use std::collections::HashMap;
use std::io::BufRead;
use std::path::Path;

/// Lines of a file read one at a time.
struct Stream {
    reader: std::io::BufReader<std::fs::File>,
    line: String,
    line_no: usize,
    file: String,
    /// Bytes not yet read: no count may announce more items than this.
    left: u64,
}

impl Stream {
    fn err(&self, msg: impl std::fmt::Display) -> MshError {
        MshError(format!("{}:{}: {msg}", self.file, self.line_no))
    }
    /// The next line, trimmed; `None` at the end of the file.
    fn next(&mut self) -> Result<Option<&str>, MshError> {
        self.line.clear();
        let n = self.reader.read_line(&mut self.line).map_err(|e| match e.kind() {
            std::io::ErrorKind::InvalidData => MshError(format!(
                "{}: not a text file; biofilm reads ASCII MSH 4.1 (in gmsh: -format msh41 with Mesh.Binary = 0)",
                self.file
            )),
            _ => self.err(format!("cannot read: {e}")),
        })?;
        self.left = self.left.saturating_sub(n as u64);
        self.line_no += 1;
        Ok((n > 0).then(|| self.line.trim()))
    }
    fn expect(&mut self, what: &str) -> Result<&str, MshError> {
        let no = self.line_no;
        let file = self.file.clone();
        self.next()?.ok_or_else(|| {
            MshError(format!(
                "{file}:{no}: file ends while reading {what}; the file is truncated, write it again with gmsh"
            ))
        })
    }
    fn numbers<T: std::str::FromStr>(&mut self, what: &str, at_least: usize) -> Result<Vec<T>, MshError> {
        let l = self.expect(what)?;
        let v: Option<Vec<T>> = l.split_whitespace().map(|x| x.parse().ok()).collect();
        match v {
            Some(v) if v.len() >= at_least => Ok(v),
            _ => Err(self.err(format!("expected at least {at_least} numbers for {what}"))),
        }
    }
    fn count(&self, v: i64, what: &str) -> Result<usize, MshError> {
        if v < 0 || v as u64 > self.left {
            return Err(self.err(format!("{v} {what} announced; the header disagrees with the data")));
        }
        Ok(v as usize)
    }
    fn skip(&mut self, lines: usize, what: &str) -> Result<(), MshError> {
        for _ in 0..lines {
            self.expect(what)?;
        }
        Ok(())
    }
}

/// The run `rank` of `size` of `n` items.
fn run(n: usize, rank: usize, size: usize) -> std::ops::Range<usize> {
    n * rank / size..n * (rank + 1) / size
}

/// An element of this rank's run, as read.
struct Element {
    dim: usize,
    entity: i64,
    tag: u64,
    nodes: Vec<u64>,
    line: usize,
}

/// What one rank reads: the header sections whole, its runs of the rest.
#[derive(Default)]
struct Read {
    names: HashMap<(usize, i64), String>,
    physical: HashMap<(usize, i64), i64>,
    first_node: usize,
    /// Tag and line of each node of the run, and its coordinates.
    node_tags: Vec<(u64, usize)>,
    coords: Vec<[f64; 3]>,
    elements: Vec<Element>,
    seen_format: bool,
}

fn read_header_sections(st: &mut Stream, r: &mut Read, section: &str) -> Result<(), MshError> {
    match section {
        "$MeshFormat" => {
            let v: Vec<String> = st
                .expect("$MeshFormat")?
                .split_whitespace()
                .map(str::to_owned)
                .collect();
            if v.len() < 3 || !v[0].starts_with("4.1") || v[1] != "0" {
                return Err(st.err("only ASCII MSH 4.1 is read (gmsh -format msh41, Mesh.Binary = 0)"));
            }
            r.seen_format = true;
        }
        "$PhysicalNames" => {
            let n = st.numbers::<i64>("physical names", 1)?[0];
            for _ in 0..st.count(n, "physical names")? {
                let l = st.expect("a physical name")?.to_owned();
                let mut it = l.splitn(3, ' ');
                let dim = it.next().and_then(|s| s.parse::<usize>().ok()).filter(|d| *d <= 3);
                let tag = it.next().and_then(|s| s.trim().parse::<i64>().ok());
                let (Some(dim), Some(tag)) = (dim, tag) else {
                    return Err(st.err("bad physical name line"));
                };
                r.names
                    .insert((dim, tag), it.next().unwrap_or("").trim().trim_matches('"').to_owned());
            }
        }
        "$Entities" => {
            let counts = st.numbers::<i64>("entities", 4)?;
            for (dim, &count) in counts.iter().enumerate().take(4) {
                for _ in 0..st.count(count, "entities")? {
                    let v: Vec<f64> = st.numbers("an entity", 1)?;
                    let at = if dim == 0 { 4 } else { 7 };
                    let nphys = v.get(at).copied().unwrap_or(-1.0);
                    if !(nphys >= 0.0 && nphys.fract() == 0.0 && nphys < (v.len() - at) as f64) {
                        return Err(st.err("malformed entity line"));
                    }
                    if nphys > 0.0 {
                        r.physical.insert((dim, v[0] as i64), v[at + 1] as i64);
                    }
                }
            }
        }
        _ => {}
    }
    Ok(())
}

/// The nodes of this rank's run of `$Nodes`.
fn read_node_run(st: &mut Stream, r: &mut Read, rank: usize, size: usize) -> Result<(), MshError> {
    let h = st.numbers::<i64>("nodes", 4)?;
    let (blocks, total) = (st.count(h[0], "node blocks")?, st.count(h[1], "nodes")?);
    let mine = run(total, rank, size);
    r.first_node = mine.start;
    let mut at = 0usize;
    for _ in 0..blocks {
        let b = st.numbers::<i64>("a node block header", 4)?;
        let n = st.count(b[3], "nodes in the block")?;
        let lo = mine.start.clamp(at, at + n);
        let keep = lo..mine.end.clamp(lo, at + n);
        let (skip_before, kept) = (keep.start - at, keep.len());
        st.skip(skip_before, "node tags")?;
        for _ in 0..kept {
            let t = st.numbers::<u64>("a node tag", 1)?[0];
            r.node_tags.push((t, st.line_no));
        }
        st.skip(n - skip_before - kept + skip_before, "node tags and coordinates")?;
        for _ in 0..kept {
            let x: Vec<f64> = st.numbers("node coordinates", 3)?;
            if x.iter().take(3).any(|v| !v.is_finite()) {
                return Err(st.err("a node has a non-finite coordinate"));
            }
            r.coords.push([x[0], x[1], x[2]]);
        }
        st.skip(n - skip_before - kept, "node coordinates")?;
        at += n;
    }
    if at != total {
        return Err(st.err(format!(
            "the $Nodes header announces {total} nodes, the blocks hold {at}"
        )));
    }
    Ok(())
}

/// The elements of this rank's run of `$Elements`.
fn read_element_run(st: &mut Stream, r: &mut Read, rank: usize, size: usize) -> Result<(), MshError> {
    let h = st.numbers::<i64>("elements", 4)?;
    let (blocks, total) = (st.count(h[0], "element blocks")?, st.count(h[1], "elements")?);
    let mine = run(total, rank, size);
    let mut at = 0usize;
    for _ in 0..blocks {
        let b = st.numbers::<i64>("an element block header", 4)?;
        let (dim, entity, etype) = (b[0], b[1], b[2]);
        if !(0..=3).contains(&dim) {
            return Err(st.err(format!("element block of dimension {dim}; expected 0 to 3")));
        }
        let n = st.count(b[3], "elements in the block")?;
        let npe = element_nodes(etype).map_err(|e| st.err(e))?;
        for k in at..at + n {
            if !mine.contains(&k) || !matches!(etype, 1 | 3 | 5) {
                st.expect("an element")?;
                continue;
            }
            let v: Vec<u64> = st.numbers("an element", 1 + npe)?;
            r.elements.push(Element {
                dim: dim as usize,
                entity,
                tag: v[0],
                nodes: v[1..1 + npe].to_vec(),
                line: st.line_no,
            });
        }
        at += n;
    }
    if at != total {
        return Err(st.err(format!(
            "the $Elements header announces {total} elements, the blocks hold {at}"
        )));
    }
    Ok(())
}

fn read_file(path: &Path, rank: usize, size: usize) -> Result<Read, MshError> {
    let file = path.display().to_string();
    let f = std::fs::File::open(path).map_err(|e| MshError(format!("{file}: cannot read mesh file: {e}")))?;
    let left = f.metadata().map(|m| m.len()).unwrap_or(0);
    let mut st = Stream {
        reader: std::io::BufReader::new(f),
        line: String::new(),
        line_no: 0,
        file,
        left,
    };
    let mut r = Read::default();
    let mut seen = std::collections::BTreeSet::new();
    while let Some(l) = st.next()? {
        let section = l.to_owned();
        match section.as_str() {
            "$Nodes" | "$Elements" if !seen.insert(section.clone()) => return Err(st.err(ONE_SECTION)),
            "$Nodes" => read_node_run(&mut st, &mut r, rank, size)?,
            "$Elements" => read_element_run(&mut st, &mut r, rank, size)?,
            s => read_header_sections(&mut st, &mut r, s)?,
        }
    }
    if !r.seen_format {
        return Err(MshError(format!(
            "{}: no $MeshFormat section; this is not a Gmsh MSH file",
            st.file
        )));
    }
    Ok(r)
}

/// Names in the order of first appearance over the runs in rank order.
fn merged_names(mine: &[String], world: &SimpleCommunicator) -> Vec<String> {
    let mut p = crate::parallel::Pack::default();
    p.strings(mine);
    let size = world.size() as usize;
    let words: Vec<u64> =
        p.0.chunks(8)
            .map(|c| {
                let mut b = [0u8; 8];
                b[..c.len()].copy_from_slice(c);
                u64::from_le_bytes(b)
            })
            .collect();
    let mut out = vec![Vec::new(); size];
    for dest in out.iter_mut() {
        dest.push(p.0.len() as u64);
        dest.extend_from_slice(&words);
    }
    let mut names: Vec<String> = Vec::new();
    for v in exchange(world, &out) {
        let bytes: Vec<u8> = v[1..]
            .iter()
            .flat_map(|w| w.to_le_bytes())
            .take(v[0] as usize)
            .collect();
        for n in crate::parallel::Unpack::new(&bytes).strings() {
            if !names.contains(&n) {
                names.push(n);
            }
        }
    }
    names
}

/// Exclusive prefix sum of `n` over the ranks.
fn first_of(n: usize, world: &SimpleCommunicator) -> usize {
    let mut all = vec![0u64; world.size() as usize];
    world.all_gather_into(&(n as u64), &mut all[..]);
    all[..world.rank() as usize].iter().sum::<u64>() as usize
}

fn tag_rank(tag: u64, size: usize) -> usize {
    (tag.wrapping_mul(0x9e37_79b9_7f4a_7c15) >> 17) as usize % size
}

/// The original index of every node tag the elements name (cells first),
/// from a directory of the runs' tags spread over the ranks; refuses
/// duplicate, unknown and unused tags. Collective.
fn node_indices(
    r: &Read,
    cells: &[&Element],
    faces: &[&Element],
    file: &str,
    world: &SimpleCommunicator,
) -> Result<HashMap<u64, usize>, MshError> {
    let size = world.size() as usize;
    let mut entries = vec![Vec::new(); size];
    for (k, &(t, line)) in r.node_tags.iter().enumerate() {
        entries[tag_rank(t, size)].extend([t, (r.first_node + k) as u64, line as u64]);
    }
    let mut directory: HashMap<u64, (usize, usize, bool)> = HashMap::new();
    let mut problem = None;
    for rec in exchange(world, &entries).iter().flat_map(|v| v.chunks(3)) {
        if directory
            .insert(rec[0], (rec[1] as usize, rec[2] as usize, false))
            .is_some()
        {
            problem.get_or_insert(format!(
                "{file}:{}: node tag {} appears twice in $Nodes; give every node its own tag",
                rec[2], rec[0]
            ));
        }
    }
    // A duplicate tag is reported before the elements that name the tags.
    let duplicate = problem.take().map_or(Ok(()), |p| Err(crate::error::Error::input(p)));
    first_error(world, duplicate).map_err(|e| MshError(e.0))?;
    let mut asked = vec![Vec::new(); size];
    for (used, els) in [(1u64, cells), (0, faces)] {
        for e in els.iter() {
            e.nodes.iter().for_each(|&t| asked[tag_rank(t, size)].extend([t, used]));
        }
    }
    let replies: Vec<Vec<u64>> = exchange(world, &asked)
        .iter()
        .map(|v| {
            v.chunks(2)
                .map(|q| match directory.get_mut(&q[0]) {
                    Some(d) => {
                        d.2 |= q[1] == 1;
                        d.0 as u64
                    }
                    None => u64::MAX,
                })
                .collect()
        })
        .collect();
    if let Some((t, d)) = directory.iter().find(|(_, d)| !d.2) {
        problem.get_or_insert(format!(
            "{file}:{}: node {t} belongs to no cell; remove it (gmsh: save physical groups only, Mesh.SaveAll = 0)",
            d.1
        ));
    }
    let answers = exchange(world, &replies);
    let mut index = HashMap::new();
    for (dest, qs) in asked.iter().enumerate() {
        for (q, &i) in qs.chunks(2).zip(&answers[dest]) {
            index.insert(q[0], i as usize);
        }
    }
    if let Some(e) = cells
        .iter()
        .chain(faces)
        .find(|e| e.nodes.iter().any(|t| index[t] == usize::MAX))
    {
        problem.get_or_insert(format!(
            "{file}:{}: element {} refers to a node that is not in $Nodes",
            e.line, e.tag
        ));
    }
    problem.map_or(Ok(index), |p| Err(MshError(p)))
}

impl Read {
    /// The region of a cell, from its entity's physical group.
    fn region_of(&self, dim: usize, e: &Element) -> String {
        match self.physical.get(&(dim, e.entity)) {
            Some(p) => self
                .names
                .get(&(dim, *p))
                .cloned()
                .unwrap_or_else(|| format!("region{p}")),
            None => "domain".to_owned(),
        }
    }
    /// The boundary tag of a face (of an entity with a physical group).
    fn boundary_of(&self, e: &Element) -> String {
        let p = self.physical.get(&(e.dim, e.entity)).copied().unwrap_or_default();
        self.names
            .get(&(e.dim, p))
            .cloned()
            .unwrap_or_else(|| format!("boundary{p}"))
    }
}

/// The cells' dimension: the highest of the quadrilaterals and hexahedra
/// of all runs. Collective.
fn cell_dimension(r: &Read, file: &str, world: &SimpleCommunicator) -> Result<usize, MshError> {
    let mine = r
        .elements
        .iter()
        .filter(|e| e.nodes.len() >= 4)
        .map(|e| e.dim as u64)
        .max();
    let mut dim = 0u64;
    world.all_reduce_into(&mine.unwrap_or(0), &mut dim, mpi::collective::SystemOperation::max());
    match dim as usize {
        d @ 2..=3 => Ok(d),
        _ => Err(MshError(format!("{file}: no quadrilateral or hexahedral cells found"))),
    }
}

/// `names` without repeats, in the order of first appearance.
fn first_names(names: impl Iterator<Item = String>) -> Vec<String> {
    names.fold(Vec::new(), |mut v, n| {
        if !v.contains(&n) {
            v.push(n);
        }
        v
    })
}

/// The lowest rank's error on every rank (collective).
fn agree(world: &SimpleCommunicator, r: Result<(), &MshError>) -> Result<(), MshError> {
    let r = r.map_err(|e| crate::error::Error::input(e.0.clone()));
    first_error(world, r).map_err(|e| MshError(e.0))
}

/// Read this rank's runs of the MSH file at `path` (collective). Errors
/// name the file and line; every rank returns the lowest rank's error.
pub fn read_runs(path: &Path, world: &SimpleCommunicator) -> Result<Slice, MshError> {
    let (rank, size) = (world.rank() as usize, world.size() as usize);
    let file = path.display().to_string();
    let read = read_file(path, rank, size);
    agree(world, read.as_ref().map(|_| ()))?;
    let r = read.expect("agreed above");
    let dim = cell_dimension(&r, &file, world)?;
    let npc = nodes_per_cell(dim);
    let cells: Vec<&Element> = r.elements.iter().filter(|e| e.nodes.len() == npc).collect();
    let tagged = |e: &&Element| r.physical.contains_key(&(e.dim, e.entity));
    let faces: Vec<&Element> = r
        .elements
        .iter()
        .filter(|e| e.dim + 1 == dim && e.nodes.len() == nodes_per_face(dim))
        .filter(tagged)
        .collect();
    let regions = merged_names(&first_names(cells.iter().map(|e| r.region_of(dim, e))), world);
    let boundaries = merged_names(&first_names(faces.iter().map(|e| r.boundary_of(e))), world);
    let index = node_indices(&r, &cells, &faces, &file, world);
    agree(world, index.as_ref().map(|_| ()))?;
    let index = index.expect("agreed above");
    let position = |names: &[String], n: String| names.iter().position(|x| *x == n).unwrap_or_default() as u32;
    let mut slice = Slice {
        dim,
        first_node: r.first_node,
        coords: r.coords.iter().flat_map(|x| x[..dim].to_vec()).collect(),
        first_cell: first_of(cells.len(), world),
        cells: cells.iter().flat_map(|e| e.nodes.iter().map(|t| index[t])).collect(),
        cell_region: cells.iter().map(|e| position(&regions, r.region_of(dim, e))).collect(),
        first_face: first_of(faces.len(), world),
        face_tag: faces.iter().map(|e| position(&boundaries, r.boundary_of(e))).collect(),
        regions,
        boundaries,
        ..Slice::default()
    };
    let face_nodes: Vec<Vec<usize>> = faces
        .iter()
        .map(|e| e.nodes.iter().map(|t| index[t]).collect())
        .collect();
    let matched = match_faces(&slice, &face_nodes, world);
    let unmatched = matched.iter().position(Option::is_none).map(|f| {
        let e = faces[f];
        MshError(format!(
            "{file}:{}: boundary element {} of physical group `{}` is not a face of any cell; the mesh is not conforming",
            e.line,
            e.tag,
            r.boundary_of(e)
        ))
    });
    agree(world, unmatched.as_ref().map_or(Ok(()), Err))?;
    for (cell, nodes) in matched.into_iter().flatten() {
        slice.faces.extend(nodes);
        slice.face_cell.push(cell);
    }
    let bad = orient(&mut slice, world).map(|c| {
        MshError(format!(
            "{file}: element {} is degenerate or not convex; fix the mesh",
            cells[c].tag
        ))
    });
    agree(world, bad.as_ref().map_or(Ok(()), Err))?;
    Ok(slice)
}

/// For each tagged face (nodes by original index): the lowest cell that
/// has it and its nodes in that cell's face order (as the whole-file
/// reader takes them), or `None`. The faces meet the cells at the rank a
/// hash of their sorted nodes names. Collective.
fn match_faces(s: &Slice, faces: &[Vec<usize>], world: &SimpleCommunicator) -> Vec<Option<(usize, Vec<usize>)>> {
    let size = world.size() as usize;
    let (npc, npf) = (nodes_per_cell(s.dim), nodes_per_face(s.dim));
    let key = |nodes: &[usize]| {
        let mut k: Vec<u64> = nodes.iter().map(|&n| n as u64).collect();
        k.sort_unstable();
        k
    };
    let meet = |k: &[u64]| {
        k.iter()
            .fold(0xcbf2_9ce4_8422_2325u64, |h, &x| (h ^ x).wrapping_mul(0x100_0000_01b3)) as usize
            % size
    };
    let mut out = vec![Vec::new(); size];
    for c in 0..s.n_cells() {
        let cell = &s.cells[c * npc..(c + 1) * npc];
        for f in cell_faces(s.dim) {
            let nodes: Vec<usize> = f.iter().map(|&l| cell[l]).collect();
            let k = key(&nodes);
            let to = &mut out[meet(&k)];
            to.push(0);
            to.extend(&k);
            to.push((s.first_cell + c) as u64);
            to.extend(nodes.iter().map(|&n| n as u64));
        }
    }
    for (i, nodes) in faces.iter().enumerate() {
        let k = key(nodes);
        let to = &mut out[meet(&k)];
        to.push(1);
        to.extend(&k);
        to.push((s.first_face + i) as u64);
        to.extend(std::iter::repeat(0).take(npf));
    }
    let rec = 2 + 2 * npf;
    let got = exchange(world, &out);
    let mut lowest: HashMap<&[u64], &[u64]> = HashMap::new();
    for r in got.iter().flat_map(|v| v.chunks(rec)).filter(|r| r[0] == 0) {
        let e = lowest.entry(&r[1..1 + npf]).or_insert(r);
        if r[1 + npf] < e[1 + npf] {
            *e = r;
        }
    }
    let mut firsts = vec![0u64; size];
    world.all_gather_into(&(s.first_face as u64), &mut firsts[..]);
    let mut replies = vec![Vec::new(); size];
    for r in got.iter().flat_map(|v| v.chunks(rec)).filter(|r| r[0] == 1) {
        let holder = holder(&firsts, r[1 + npf]);
        let to = &mut replies[holder];
        to.push(r[1 + npf]);
        match lowest.get(&r[1..1 + npf]) {
            Some(c) => to.extend(&c[1 + npf..]),
            None => to.extend(std::iter::repeat(u64::MAX).take(1 + npf)),
        }
    }
    let mut result = vec![None; faces.len()];
    for r in exchange(world, &replies).iter().flat_map(|v| v.chunks(2 + npf)) {
        if r[1] != u64::MAX {
            result[r[0] as usize - s.first_face] = Some((r[1] as usize, r[2..].iter().map(|&n| n as usize).collect()));
        }
    }
    result
}

/// Mirror the cells whose corners are inverted (as the whole-file reader
/// does), with their nodes' coordinates from the runs that hold them; the
/// first cell still not positive after that, if any. Collective.
fn orient(s: &mut Slice, world: &SimpleCommunicator) -> Option<usize> {
    let (size, d, npc) = (world.size() as usize, s.dim, nodes_per_cell(s.dim));
    let mut starts = vec![0u64; size];
    world.all_gather_into(&(s.first_node as u64), &mut starts[..]);
    let holder = |n: usize| holder(&starts, n as u64);
    let mut asked = vec![Vec::new(); size];
    let mut wanted: Vec<usize> = s.cells.clone();
    wanted.sort_unstable();
    wanted.dedup();
    wanted.iter().for_each(|&n| asked[holder(n)].push(n as u64));
    let replies: Vec<Vec<u64>> = exchange(world, &asked)
        .iter()
        .map(|v| {
            v.iter()
                .flat_map(|&n| {
                    let i = n as usize - s.first_node;
                    s.coords[i * d..(i + 1) * d]
                        .iter()
                        .map(|x| x.to_bits())
                        .collect::<Vec<_>>()
                })
                .collect()
        })
        .collect();
    let answers = exchange(world, &replies);
    let mut x: HashMap<usize, Vec<f64>> = HashMap::new();
    for (dest, ns) in asked.iter().enumerate() {
        for (&n, c) in ns.iter().zip(answers[dest].chunks(d)) {
            x.insert(n as usize, c.iter().map(|&b| f64::from_bits(b)).collect());
        }
    }
    let mut bad = None;
    for c in 0..s.n_cells() {
        let cell = &mut s.cells[c * npc..(c + 1) * npc];
        let corners = |cell: &[usize]| corner_jacobian_min(d, &cell.iter().map(|n| &x[n][..]).collect::<Vec<_>>());
        if corners(cell) < 0.0 {
            cell.swap(0, 1);
            cell.swap(2, 3);
            if d == 3 {
                cell.swap(4, 5);
                cell.swap(6, 7);
            }
        }
        if corners(cell) <= 0.0 {
            bad.get_or_insert(c);
        }
    }
    bad
}
