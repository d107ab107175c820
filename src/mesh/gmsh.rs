//! Reader for Gmsh MSH 4.1 ASCII files with quadrilaterals or hexahedra.
//!
//! Physical groups of the top dimension become cell regions, physical groups
//! one dimension lower become boundary tags. Errors name the file and line.

use super::{cell_faces, face_key, nodes_per_cell, Mesh};
use std::collections::HashMap;
use std::path::Path;

#[derive(Debug)]
pub struct MshError(pub String);

impl std::fmt::Display for MshError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for MshError {}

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
    if s.len() > 60 {
        format!("{}...", &s[..60])
    } else {
        s.to_owned()
    }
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

/// Parse MSH 4.1 text; `file` is used in messages.
pub fn parse(text: &str, file: &str) -> Result<Mesh, MshError> {
    let mut lines = Lines {
        file: file.to_owned(),
        total: text.lines().count(),
        iter: text.lines().enumerate(),
        line_no: 0,
    };
    let mut physical_names: HashMap<(usize, i64), String> = HashMap::new();
    // (entity dim, entity tag) -> first physical tag
    let mut entity_physical: HashMap<(usize, i64), i64> = HashMap::new();
    let mut node_index: HashMap<u64, usize> = HashMap::new();
    let mut coords3: Vec<[f64; 3]> = Vec::new();
    // Elements by dimension: (entity tag, node tags)
    let mut cells_raw: Vec<(i64, Vec<u64>)> = Vec::new();
    let mut faces_raw: Vec<(i64, Vec<u64>, usize)> = Vec::new();
    let mut cell_dim = 0usize;
    let mut seen_format = false;
    let mut seen_elements = false;

    while let Some((i, l)) = lines.iter.next() {
        lines.line_no = i + 1;
        let l = l.trim();
        match l {
            "$MeshFormat" => {
                let v: Vec<&str> = lines.next_line("$MeshFormat")?.split_whitespace().collect();
                if v.len() < 3 {
                    return Err(lines.err("malformed $MeshFormat line"));
                }
                if !v[0].starts_with("4.1") {
                    return Err(lines.err(format!(
                        "MSH version {} is not supported; save as MSH 4.1 (gmsh -format msh41)",
                        v[0]
                    )));
                }
                if v[1] != "0" {
                    return Err(lines.err("binary MSH is not supported; save as ASCII (Mesh.Binary = 0)"));
                }
                seen_format = true;
            }
            "$PhysicalNames" => {
                let n: Vec<usize> = lines.numbers("the number of physical names", 1)?;
                for _ in 0..n[0] {
                    let l = lines.next_line("a physical name")?;
                    let mut it = l.splitn(3, ' ');
                    let dim: usize = it
                        .next()
                        .and_then(|s| s.parse().ok())
                        .ok_or_else(|| lines.err("bad physical name dimension"))?;
                    let tag: i64 = it
                        .next()
                        .and_then(|s| s.trim().parse().ok())
                        .ok_or_else(|| lines.err("bad physical tag"))?;
                    let name = it.next().unwrap_or("").trim().trim_matches('"').to_owned();
                    physical_names.insert((dim, tag), name);
                }
            }
            "$Entities" => {
                let counts: Vec<usize> = lines.numbers("entity counts", 4)?;
                for (dim, &count) in counts.iter().enumerate().take(4) {
                    for _ in 0..count {
                        let v: Vec<f64> = lines.numbers("an entity", 1)?;
                        let tag = v[0] as i64;
                        // Points: tag x y z nphys ...; others: tag 6 box values nphys ...
                        let at = if dim == 0 { 4 } else { 7 };
                        if v.len() <= at {
                            return Err(lines.err("malformed entity line"));
                        }
                        let nphys = v[at] as usize;
                        if nphys > 0 {
                            if v.len() <= at + nphys {
                                return Err(lines.err("malformed entity physical tags"));
                            }
                            entity_physical.insert((dim, tag), v[at + 1] as i64);
                        }
                    }
                }
            }
            "$Nodes" => {
                let h: Vec<usize> = lines.numbers("the $Nodes header", 4)?;
                let (blocks, total) = (h[0], h[1]);
                coords3.reserve(total);
                for _ in 0..blocks {
                    let b: Vec<i64> = lines.numbers("a node block header", 4)?;
                    let parametric = b[2] != 0;
                    let n = b[3] as usize;
                    let mut tags = Vec::with_capacity(n);
                    for _ in 0..n {
                        let t: Vec<u64> = lines.numbers("a node tag", 1)?;
                        tags.push(t[0]);
                    }
                    for t in tags {
                        let x: Vec<f64> = lines.numbers("node coordinates", 3)?;
                        if parametric && x.len() < 4 {
                            return Err(lines.err("parametric node without parameters"));
                        }
                        node_index.insert(t, coords3.len());
                        coords3.push([x[0], x[1], x[2]]);
                    }
                }
            }
            "$Elements" => {
                let h: Vec<usize> = lines.numbers("the $Elements header", 4)?;
                for _ in 0..h[0] {
                    let b: Vec<i64> = lines.numbers("an element block header", 4)?;
                    let (edim, etag, etype, n) = (b[0] as usize, b[1], b[2], b[3] as usize);
                    let npe = match etype {
                        1 => 2,  // line
                        3 => 4,  // quad
                        5 => 8,  // hex
                        15 => 1, // point
                        2 | 4 | 6 | 7 => {
                            return Err(lines.err(format!(
                                "element type {etype} (triangle/tetrahedron/prism/pyramid) is not supported; \
                                 mesh with quadrilaterals or hexahedra (Mesh.RecombineAll = 1, transfinite volumes)"
                            )))
                        }
                        _ => {
                            return Err(lines.err(format!(
                                "element type {etype} is not supported; use first-order quadrilaterals or hexahedra"
                            )))
                        }
                    };
                    for _ in 0..n {
                        let v: Vec<u64> = lines.numbers("an element", 1 + npe)?;
                        let nodes = v[1..1 + npe].to_vec();
                        match etype {
                            3 | 5 => {
                                cell_dim = cell_dim.max(edim);
                                cells_raw.push((etag, nodes));
                            }
                            1 => faces_raw.push((etag, nodes, 1)),
                            _ => {}
                        }
                        if etype == 3 {
                            // A quad is a face in a 3D mesh; decided once cell_dim is known.
                            faces_raw.push((etag, cells_raw.last().unwrap().1.clone(), 2));
                        }
                    }
                }
                seen_elements = true;
            }
            _ => {}
        }
    }
    if !seen_format {
        return Err(MshError(format!(
            "{file}: no $MeshFormat section; this is not a Gmsh MSH file"
        )));
    }
    if !seen_elements || cells_raw.is_empty() {
        return Err(MshError(format!("{file}: no quadrilateral or hexahedral cells found")));
    }
    let dim = cell_dim;
    // Keep cells of the top dimension only.
    let cells_top: Vec<(i64, Vec<u64>)> = cells_raw
        .into_iter()
        .filter(|(_, n)| n.len() == nodes_per_cell(dim))
        .collect();

    // Regions from physical groups of the cell entities.
    let mut regions: Vec<String> = Vec::new();
    let mut region_of = |etag: i64| -> u32 {
        let name = match entity_physical.get(&(dim, etag)) {
            Some(p) => physical_names
                .get(&(dim, *p))
                .cloned()
                .unwrap_or_else(|| format!("region{p}")),
            None => "domain".to_owned(),
        };
        if let Some(i) = regions.iter().position(|r| *r == name) {
            i as u32
        } else {
            regions.push(name);
            (regions.len() - 1) as u32
        }
    };
    let lookup = |t: u64| -> Result<usize, MshError> {
        node_index
            .get(&t)
            .copied()
            .ok_or_else(|| MshError(format!("{file}: element refers to node {t}, which is not in $Nodes")))
    };
    let mut cells = Vec::with_capacity(cells_top.len() * nodes_per_cell(dim));
    let mut cell_region = Vec::with_capacity(cells_top.len());
    for (etag, nodes) in &cells_top {
        cell_region.push(region_of(*etag));
        for &t in nodes {
            cells.push(lookup(t)?);
        }
    }
    // Faces of physical groups of dimension dim-1, matched to a cell face.
    let npc = nodes_per_cell(dim);
    let local_faces = cell_faces(dim);
    let mut cell_of_face: HashMap<[usize; 4], (usize, usize)> = HashMap::new();
    for c in 0..cell_region.len() {
        for (lf, f) in local_faces.iter().enumerate() {
            let nodes: Vec<usize> = f.iter().map(|&l| cells[c * npc + l]).collect();
            cell_of_face.entry(face_key(&nodes)).or_insert((c, lf));
        }
    }
    let mut boundaries: Vec<String> = Vec::new();
    let mut faces = Vec::new();
    let mut face_tag = Vec::new();
    let mut face_cell = Vec::new();
    for (etag, nodes, fdim) in faces_raw {
        if fdim != dim - 1 {
            continue;
        }
        let Some(p) = entity_physical.get(&(fdim, etag)) else {
            continue;
        };
        let name = physical_names
            .get(&(fdim, *p))
            .cloned()
            .unwrap_or_else(|| format!("boundary{p}"));
        let idx: Vec<usize> = nodes.iter().map(|&t| lookup(t)).collect::<Result<_, _>>()?;
        let Some(&(c, lf)) = cell_of_face.get(&face_key(&idx)) else {
            return Err(MshError(format!(
                "{file}: boundary element of physical group `{name}` is not a face of any cell; the mesh is not conforming"
            )));
        };
        let tag = match boundaries.iter().position(|b| *b == name) {
            Some(i) => i as u32,
            None => {
                boundaries.push(name);
                (boundaries.len() - 1) as u32
            }
        };
        faces.extend(local_faces[lf].iter().map(|&l| cells[c * npc + l]));
        face_tag.push(tag);
        face_cell.push(c);
    }
    let coords: Vec<f64> = coords3.iter().flat_map(|x| x[..dim].to_vec()).collect();
    let mesh = Mesh {
        dim,
        coords,
        cells,
        cell_region,
        regions,
        faces,
        face_tag,
        face_cell,
        boundaries,
    };
    // Orient cells: gmsh may emit clockwise quads; flip them so Jacobians are positive.
    Ok(orient(mesh))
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
