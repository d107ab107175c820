//! Reader for Gmsh MSH 4.1 ASCII files with quadrilaterals or hexahedra.
//!
//! Physical groups of the top dimension become cell regions, physical groups
//! one dimension lower become boundary tags. Errors name the file and line.

use super::{cell_faces, face_key, nodes_per_cell, Mesh};
use std::collections::HashMap;
use std::path::Path;

#[derive(Debug)]
pub struct MshError(pub String);

crate::error::message_error!(MshError);

struct Lines<'a> {
    file: String,
    total: usize,
    iter: std::iter::Enumerate<std::str::Lines<'a>>,
    line_no: usize,
}

impl<'a> Lines<'a> {
    fn err(&self, msg: impl std::fmt::Display) -> MshError {
        let hint = if self.line_no >= self.total {
            "; the file ends here, so it is truncated: write it again with gmsh"
        } else {
            ""
        };
        MshError(format!("{}:{}: {}{hint}", self.file, self.line_no, msg))
    }
    fn next_line(&mut self, what: &str) -> Result<&'a str, MshError> {
        match self.iter.next() {
            Some((i, l)) => {
                self.line_no = i + 1;
                Ok(l.trim())
            }
            None => Err(MshError(format!(
                "{}:{}: file ends while reading {what}; the file is truncated, write it again with gmsh",
                self.file, self.line_no
            ))),
        }
    }
    fn numbers<T: std::str::FromStr>(&mut self, what: &str, at_least: usize) -> Result<Vec<T>, MshError> {
        let l = self.next_line(what)?;
        let v: Result<Vec<T>, _> = l.split_whitespace().map(str::parse).collect();
        let v = v.map_err(|_| self.err(format!("expected numbers for {what}, found `{}`", truncate(l))))?;
        if v.len() < at_least {
            return Err(self.err(format!(
                "expected at least {at_least} numbers for {what}, found {}",
                v.len()
            )));
        }
        Ok(v)
    }
}

fn truncate(s: &str) -> String {
    crate::error::clip(s, 60)
}

/// Read a mesh file from disk.
pub fn read(path: &Path) -> Result<Mesh, MshError> {
    let bytes = std::fs::read(path).map_err(|e| MshError(format!("{}: cannot read mesh file: {e}", path.display())))?;
    let text = String::from_utf8(bytes).map_err(|_| {
        MshError(format!(
            "{}: not a text file; biofilm reads ASCII MSH 4.1 (in gmsh: -format msh41 with Mesh.Binary = 0)",
            path.display()
        ))
    })?;
    parse(&text, &path.display().to_string())
}

/// An element as read: its entity, node tags, own tag and line.
struct RawElement {
    entity: i64,
    nodes: Vec<u64>,
    tag: u64,
    line: usize,
}

/// What the sections of a file declare, before cells and faces are built.
#[derive(Default)]
struct Sections {
    physical_names: HashMap<(usize, i64), String>,
    /// (entity dim, entity tag) -> first physical tag
    entity_physical: HashMap<(usize, i64), i64>,
    node_index: HashMap<u64, usize>,
    coords3: Vec<[f64; 3]>,
    /// Tag and line of each node, for messages.
    node_tag: Vec<u64>,
    node_line: Vec<usize>,
    cells: Vec<RawElement>,
    /// Lower-dimensional elements (lines, quads), with their dimension.
    faces: Vec<(RawElement, usize)>,
    cell_dim: usize,
    seen_format: bool,
    seen_elements: bool,
}

impl Lines<'_> {
    /// A count from a header: not negative, and no more than the lines
    /// left (each item takes at least one), so that no header can make
    /// the reader allocate more than the file holds.
    fn count(&self, v: i64, what: &str) -> Result<usize, MshError> {
        if v < 0 {
            return Err(self.err(format!("negative count {v} of {what}; the file is damaged")));
        }
        let left = self.total.saturating_sub(self.line_no);
        if v as u64 > left as u64 {
            return Err(self.err(format!(
                "{v} {what} announced but only {left} lines follow; the header disagrees with the data"
            )));
        }
        Ok(v as usize)
    }

    fn counts(&mut self, what: &str, at_least: usize) -> Result<Vec<usize>, MshError> {
        let v: Vec<i64> = self.numbers(what, at_least)?;
        v.iter().map(|&c| self.count(c, what)).collect()
    }
}

/// The message for a second `$Nodes` or `$Elements` section.
pub(crate) const ONE_SECTION: &str =
    "a second $Nodes or $Elements section; write the mesh again with gmsh (one section of each)";

/// Parse MSH 4.1 text; `file` is used in messages.
pub fn parse(text: &str, file: &str) -> Result<Mesh, MshError> {
    let mut lines = Lines {
        file: file.to_owned(),
        total: text.lines().count(),
        iter: text.lines().enumerate(),
        line_no: 0,
    };
    let mut s = Sections::default();
    while let Some((i, l)) = lines.iter.next() {
        lines.line_no = i + 1;
        match l.trim() {
            "$MeshFormat" => read_format(&mut lines, &mut s)?,
            "$PhysicalNames" => read_physical_names(&mut lines, &mut s)?,
            "$Entities" => read_entities(&mut lines, &mut s)?,
            "$Nodes" if !s.node_tag.is_empty() => return Err(lines.err(ONE_SECTION)),
            "$Elements" if s.seen_elements => return Err(lines.err(ONE_SECTION)),
            "$Nodes" => read_nodes(&mut lines, &mut s)?,
            "$Elements" => read_elements(&mut lines, &mut s)?,
            _ => {}
        }
    }
    if !s.seen_format {
        return Err(MshError(format!(
            "{file}: no $MeshFormat section; this is not a Gmsh MSH file"
        )));
    }
    if !s.seen_elements || s.cells.is_empty() {
        return Err(MshError(format!("{file}: no quadrilateral or hexahedral cells found")));
    }
    let mesh = orient(assemble(s, file)?);
    check_cells(&mesh, file)?;
    Ok(mesh)
}

fn read_format(lines: &mut Lines, s: &mut Sections) -> Result<(), MshError> {
    let v: Vec<&str> = lines.next_line("$MeshFormat")?.split_whitespace().collect();
    if v.len() < 3 {
        return Err(lines.err("malformed $MeshFormat line"));
    }
    if !v[0].starts_with("4.1") {
        return Err(lines.err(format!(
            "MSH version {} is not supported; save as MSH 4.1 (gmsh -format msh41)",
            truncate(v[0])
        )));
    }
    if v[1] != "0" {
        return Err(lines.err("binary MSH is not supported; save as ASCII (Mesh.Binary = 0)"));
    }
    s.seen_format = true;
    Ok(())
}

fn read_physical_names(lines: &mut Lines, s: &mut Sections) -> Result<(), MshError> {
    let n = lines.counts("physical names", 1)?[0];
    for _ in 0..n {
        let l = lines.next_line("a physical name")?;
        let mut it = l.splitn(3, ' ');
        let dim: usize = it
            .next()
            .and_then(|s| s.parse().ok())
            .filter(|d| *d <= 3)
            .ok_or_else(|| lines.err("bad physical name dimension (0 to 3)"))?;
        let tag: i64 = it
            .next()
            .and_then(|s| s.trim().parse().ok())
            .ok_or_else(|| lines.err("bad physical tag"))?;
        let name = it.next().unwrap_or("").trim().trim_matches('"').to_owned();
        s.physical_names.insert((dim, tag), name);
    }
    Ok(())
}

fn read_entities(lines: &mut Lines, s: &mut Sections) -> Result<(), MshError> {
    let counts = lines.counts("entities", 4)?;
    for (dim, &count) in counts.iter().enumerate().take(4) {
        for _ in 0..count {
            let v: Vec<f64> = lines.numbers("an entity", 1)?;
            let tag = v[0] as i64;
            // Points: tag x y z nphys ...; others: tag 6 box values nphys ...
            let at = if dim == 0 { 4 } else { 7 };
            if v.len() <= at {
                return Err(lines.err("malformed entity line"));
            }
            let nphys = v[at];
            if !(nphys >= 0.0 && nphys.fract() == 0.0 && nphys < (v.len() - at) as f64) {
                return Err(lines.err("malformed entity physical tags"));
            }
            if nphys > 0.0 {
                s.entity_physical.insert((dim, tag), v[at + 1] as i64);
            }
        }
    }
    Ok(())
}

fn read_nodes(lines: &mut Lines, s: &mut Sections) -> Result<(), MshError> {
    let h = lines.counts("nodes", 4)?;
    let (blocks, total) = (h[0], h[1]);
    s.coords3.reserve(total);
    let mut read = 0usize;
    for _ in 0..blocks {
        let b: Vec<i64> = lines.numbers("a node block header", 4)?;
        let parametric = b[2] != 0;
        let n = lines.count(b[3], "nodes in the block")?;
        let mut tags = Vec::with_capacity(n);
        for _ in 0..n {
            let t: Vec<u64> = lines.numbers("a node tag", 1)?;
            tags.push((t[0], lines.line_no));
        }
        for (t, tag_line) in tags {
            let x: Vec<f64> = lines.numbers("node coordinates", 3)?;
            if parametric && x.len() < 4 {
                return Err(lines.err("parametric node without parameters"));
            }
            if x.iter().any(|v| !v.is_finite()) {
                return Err(lines.err(format!("node {t} has a non-finite coordinate")));
            }
            if s.node_index.insert(t, s.coords3.len()).is_some() {
                return Err(MshError(format!(
                    "{}:{tag_line}: node tag {t} appears twice in $Nodes; give every node its own tag",
                    lines.file
                )));
            }
            s.coords3.push([x[0], x[1], x[2]]);
            s.node_tag.push(t);
            s.node_line.push(lines.line_no);
        }
        read += n;
    }
    if read != total {
        return Err(lines.err(format!(
            "the $Nodes header announces {total} nodes, the blocks hold {read}; the file is damaged"
        )));
    }
    Ok(())
}

fn read_elements(lines: &mut Lines, s: &mut Sections) -> Result<(), MshError> {
    let h = lines.counts("elements", 4)?;
    let mut read = 0usize;
    for _ in 0..h[0] {
        let b: Vec<i64> = lines.numbers("an element block header", 4)?;
        let (edim, entity, etype) = (b[0], b[1], b[2]);
        if !(0..=3).contains(&edim) {
            return Err(lines.err(format!("element block of dimension {edim}; expected 0 to 3")));
        }
        let n = lines.count(b[3], "elements in the block")?;
        let npe = nodes_per_element(lines, etype)?;
        for _ in 0..n {
            let v: Vec<u64> = lines.numbers("an element", 1 + npe)?;
            let el = RawElement {
                entity,
                nodes: v[1..1 + npe].to_vec(),
                tag: v[0],
                line: lines.line_no,
            };
            match etype {
                3 | 5 => {
                    s.cell_dim = s.cell_dim.max(edim as usize);
                    if etype == 3 {
                        // A quad is a face in a 3D mesh; decided once cell_dim is known.
                        let face = RawElement {
                            nodes: el.nodes.clone(),
                            ..el
                        };
                        s.faces.push((face, 2));
                    }
                    s.cells.push(el);
                }
                1 => s.faces.push((el, 1)),
                _ => {}
            }
        }
        read += n;
    }
    if read != h[1] {
        return Err(lines.err(format!(
            "the $Elements header announces {} elements, the blocks hold {read}; the file is damaged",
            h[1]
        )));
    }
    s.seen_elements = true;
    Ok(())
}

fn nodes_per_element(lines: &Lines, etype: i64) -> Result<usize, MshError> {
    element_nodes(etype).map_err(|e| lines.err(e))
}

/// Nodes of a first-order element of Gmsh type `etype`, or why it is refused.
pub(crate) fn element_nodes(etype: i64) -> Result<usize, String> {
    match etype {
        1 => Ok(2),  // line
        3 => Ok(4),  // quad
        5 => Ok(8),  // hex
        15 => Ok(1), // point
        2 | 4 | 6 | 7 => Err(format!(
            "element type {etype} (triangle/tetrahedron/prism/pyramid) is not supported; \
             mesh with quadrilaterals or hexahedra (Mesh.RecombineAll = 1, transfinite volumes)"
        )),
        _ => Err(format!(
            "element type {etype} is not supported; use first-order quadrilaterals or hexahedra"
        )),
    }
}

/// Cells, regions and tagged faces from the sections read.
fn assemble(s: Sections, file: &str) -> Result<Mesh, MshError> {
    let dim = s.cell_dim;
    let npc = nodes_per_cell(dim);
    let lookup = |t: u64, line: usize| -> Result<usize, MshError> {
        s.node_index.get(&t).copied().ok_or_else(|| {
            MshError(format!(
                "{file}:{line}: element refers to node {t}, which is not in $Nodes"
            ))
        })
    };
    // Keep cells of the top dimension only; regions from their physical groups.
    let mut regions: Vec<String> = Vec::new();
    let mut cells = Vec::with_capacity(s.cells.len() * npc);
    let (mut cell_region, mut cell_label) = (Vec::new(), Vec::new());
    for el in s.cells.iter().filter(|e| e.nodes.len() == npc) {
        let name = match s.entity_physical.get(&(dim, el.entity)) {
            Some(p) => s
                .physical_names
                .get(&(dim, *p))
                .cloned()
                .unwrap_or_else(|| format!("region{p}")),
            None => "domain".to_owned(),
        };
        cell_region.push(index_of(&mut regions, name));
        cell_label.push(el.tag);
        for &t in &el.nodes {
            cells.push(lookup(t, el.line)?);
        }
    }
    check_every_node_used(&s, &cells, dim, file)?;
    // Faces of physical groups of dimension dim-1, matched to a cell face.
    let local_faces = cell_faces(dim);
    let mut cell_of_face: HashMap<[usize; 4], (usize, usize)> = HashMap::new();
    for c in 0..cell_region.len() {
        for (lf, f) in local_faces.iter().enumerate() {
            let nodes: Vec<usize> = f.iter().map(|&l| cells[c * npc + l]).collect();
            cell_of_face.entry(face_key(&nodes)).or_insert((c, lf));
        }
    }
    let mut boundaries: Vec<String> = Vec::new();
    let (mut faces, mut face_tag, mut face_cell) = (Vec::new(), Vec::new(), Vec::new());
    for (el, fdim) in &s.faces {
        if *fdim + 1 != dim {
            continue;
        }
        let Some(p) = s.entity_physical.get(&(*fdim, el.entity)) else {
            continue;
        };
        let name = s
            .physical_names
            .get(&(*fdim, *p))
            .cloned()
            .unwrap_or_else(|| format!("boundary{p}"));
        let idx: Vec<usize> = el.nodes.iter().map(|&t| lookup(t, el.line)).collect::<Result<_, _>>()?;
        let Some(&(c, lf)) = cell_of_face.get(&face_key(&idx)) else {
            return Err(MshError(format!(
                "{file}:{}: boundary element {} of physical group `{}` is not a face of any cell; the mesh is not conforming",
                el.line,
                el.tag,
                truncate(&name)
            )));
        };
        face_tag.push(index_of(&mut boundaries, name));
        faces.extend(local_faces[lf].iter().map(|&l| cells[c * npc + l]));
        face_cell.push(c);
    }
    let coords: Vec<f64> = s.coords3.iter().flat_map(|x| x[..dim].to_vec()).collect();
    Ok(Mesh {
        dim,
        coords,
        cells,
        cell_region,
        regions,
        faces,
        face_tag,
        face_cell,
        boundaries,
        cell_label,
    })
}

fn index_of(names: &mut Vec<String>, name: String) -> u32 {
    match names.iter().position(|r| *r == name) {
        Some(i) => i as u32,
        None => {
            names.push(name);
            (names.len() - 1) as u32
        }
    }
}

/// A node that no cell uses has no equation: refuse it, naming its line.
fn check_every_node_used(s: &Sections, cells: &[usize], dim: usize, file: &str) -> Result<(), MshError> {
    let mut used = vec![false; s.coords3.len()];
    for &n in cells {
        used[n] = true;
    }
    match used.iter().position(|u| !u) {
        Some(n) => Err(MshError(format!(
            "{file}:{}: node {} belongs to no {} cell; remove it (gmsh: save physical groups only, Mesh.SaveAll = 0)",
            s.node_line[n],
            s.node_tag[n],
            if dim == 2 { "quadrilateral" } else { "hexahedral" }
        ))),
        None => Ok(()),
    }
}

/// After orientation every cell must have positive corner Jacobians.
fn check_cells(m: &Mesh, file: &str) -> Result<(), MshError> {
    match m.worst_cell() {
        Some((c, j)) if j <= 0.0 => Err(MshError(format!(
            "{file}: {} is degenerate or not convex (corner Jacobian {j:.3e}); fix the mesh",
            m.cell_name(c)
        ))),
        _ => Ok(()),
    }
}

/// Reorder the nodes of inverted cells so every Jacobian is positive.
fn orient(mut m: Mesh) -> Mesh {
    let npc = nodes_per_cell(m.dim);
    for c in 0..m.n_cells() {
        let x: Vec<&[f64]> = m.cell(c).iter().map(|&n| m.node(n)).collect();
        if super::corner_jacobian_min(m.dim, &x) < 0.0 {
            let cell = &mut m.cells[c * npc..(c + 1) * npc];
            // Mirror in the first reference direction: 0<->1, 2<->3 (and 4<->5, 6<->7).
            cell.swap(0, 1);
            cell.swap(2, 3);
            if m.dim == 3 {
                cell.swap(4, 5);
                cell.swap(6, 7);
            }
        }
    }
    m
}

impl From<MshError> for crate::error::Error {
    fn from(e: MshError) -> Self {
        crate::error::Error::input(e.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SQUARE: &str =
        "$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$PhysicalNames\n2\n1 1 \"left\"\n2 2 \"domain\"\n$EndPhysicalNames\n\
$Entities\n0 1 1 0\n1 0 0 0 0 1 0 1 1 2 1 -2\n1 0 0 0 1 1 0 1 2 0\n$EndEntities\n\
$Nodes\n2 4 1 4\n1 1 0 2\n1\n2\n0 0 0\n0 1 0\n2 1 0 2\n3\n4\n1 0 0\n1 1 0\n$EndNodes\n\
$Elements\n2 2 1 2\n1 1 1 1\n1 1 2\n2 1 3 1\n2 1 3 4 2\n$EndElements\n";

    #[test]
    fn reads_a_square() {
        let m = parse(SQUARE, "square.msh").unwrap();
        assert_eq!(m.dim, 2);
        assert_eq!(m.n_cells(), 1);
        assert_eq!(m.n_nodes(), 4);
        assert_eq!(m.regions, vec!["domain".to_string()]);
        assert_eq!(m.boundaries, vec!["left".to_string()]);
        assert_eq!(m.n_faces(), 1);
        assert!(m.min_corner_jacobian() > 0.0);
    }

    #[test]
    fn truncated_file_names_the_line() {
        let cut = &SQUARE[..SQUARE.find("2 1 3 4 2").unwrap()];
        let e = parse(cut, "cut.msh").unwrap_err().0;
        assert!(e.starts_with("cut.msh:"), "{e}");
        assert!(e.contains("truncated"), "{e}");
        // Cut inside a line.
        let cut = &SQUARE[..SQUARE.find("0 1 0\n2 1 0 2").unwrap() + 3];
        let e = parse(cut, "cut.msh").unwrap_err().0;
        assert!(e.starts_with("cut.msh:20:") && e.contains("truncated"), "{e}");
    }

    #[test]
    fn rejects_triangles_and_binary() {
        let tri = SQUARE.replace("2 1 3 1\n2 1 3 4 2", "2 1 2 1\n2 1 3 4");
        assert!(parse(&tri, "t.msh").unwrap_err().0.contains("not supported"));
        let bin = SQUARE.replace("4.1 0 8", "4.1 1 8");
        assert!(parse(&bin, "b.msh").unwrap_err().0.contains("binary"));
        let old = SQUARE.replace("4.1 0 8", "2.2 0 8");
        assert!(parse(&old, "o.msh").unwrap_err().0.contains("4.1"));
    }
}
