//! Block-structured meshes: boxes and channels with rectangular regions
//! (e.g. a biofilm) and rectangular holes (rigid obstacles), graded axes.

use super::{cell_faces, face_key, nodes_per_cell, Mesh};
use std::collections::HashMap;

/// One coordinate axis: breakpoints, cells per segment, grading per segment
/// (ratio of last to first cell size; 1 = uniform).
#[derive(Debug, Clone)]
pub struct Axis {
    pub points: Vec<f64>,
    pub cells: Vec<usize>,
    pub grading: Vec<f64>,
}

impl Axis {
    pub fn uniform(a: f64, b: f64, n: usize) -> Axis {
        Axis {
            points: vec![a, b],
            cells: vec![n],
            grading: vec![1.0],
        }
    }

    /// Node coordinates along the axis.
    pub fn coordinates(&self, refine: u32) -> Vec<f64> {
        let mut x = vec![self.points[0]];
        for s in 0..self.cells.len() {
            let (a, b) = (self.points[s], self.points[s + 1]);
            let n = self.cells[s] << refine;
            let g = self.grading.get(s).copied().unwrap_or(1.0);
            // Geometric sizes h_i = h0 r^i with h_{n-1}/h_0 = g.
            let r = if n > 1 { g.powf(1.0 / (n as f64 - 1.0)) } else { 1.0 };
            let weights: Vec<f64> = (0..n).map(|i| r.powi(i as i32)).collect();
            let total: f64 = weights.iter().sum();
            let mut acc = 0.0;
            for w in weights.iter().take(n - 1) {
                acc += w;
                x.push(a + (b - a) * acc / total);
            }
            x.push(b);
        }
        x
    }
}

/// An axis-aligned box `[min, max]` (dim entries each).
#[derive(Debug, Clone)]
pub struct BoxRegion {
    pub name: String,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

impl BoxRegion {
    fn contains(&self, p: &[f64]) -> bool {
        p.iter()
            .zip(&self.min)
            .zip(&self.max)
            .all(|((x, lo), hi)| x > lo && x < hi)
    }
}

#[derive(Debug, Clone)]
pub struct BlockSpec {
    pub axes: Vec<Axis>,
    pub refine: u32,
    pub default_region: String,
    /// Later regions win where they overlap.
    pub regions: Vec<BoxRegion>,
    /// Cells removed; their exposed faces get the hole's name as boundary tag.
    pub holes: Vec<BoxRegion>,
    /// Tag of the faces between two regions (e.g. "interface").
    pub interface_name: String,
}

pub const SIDE_NAMES: [&str; 6] = ["left", "right", "bottom", "top", "front", "back"];

/// Build the mesh. Box sides are tagged left/right (x), bottom/top (y),
/// front/back (z).
pub fn build(spec: &BlockSpec) -> Mesh {
    let dim = spec.axes.len();
    let xs: Vec<Vec<f64>> = spec.axes.iter().map(|a| a.coordinates(spec.refine)).collect();
    let nn: Vec<usize> = xs.iter().map(|x| x.len()).collect();
    let nc: Vec<usize> = nn.iter().map(|n| n - 1).collect();
    let node_id = |ijk: [usize; 3]| -> usize {
        let mut id = ijk[dim - 1];
        for d in (0..dim - 1).rev() {
            id = id * nn[d] + ijk[d];
        }
        id
    };
    let n_struct_cells: usize = nc.iter().product();
    let mut regions = vec![spec.default_region.clone()];
    for r in &spec.regions {
        if !regions.contains(&r.name) {
            regions.push(r.name.clone());
        }
    }
    // Corner offsets in reference order.
    let corners: &[[usize; 3]] = if dim == 2 {
        &[[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    } else {
        &[
            [0, 0, 0],
            [1, 0, 0],
            [1, 1, 0],
            [0, 1, 0],
            [0, 0, 1],
            [1, 0, 1],
            [1, 1, 1],
            [0, 1, 1],
        ]
    };
    let mut cells = Vec::with_capacity(n_struct_cells * nodes_per_cell(dim));
    let mut cell_region = Vec::with_capacity(n_struct_cells);
    let mut cell_hole: Vec<Option<usize>> = Vec::new();
    let nz = if dim == 3 { nc[2] } else { 1 };
    for k in 0..nz {
        for j in 0..nc[1] {
            for i in 0..nc[0] {
                let ijk = [i, j, k];
                let mut centre = [0.0; 3];
                for d in 0..dim {
                    centre[d] = 0.5 * (xs[d][ijk[d]] + xs[d][ijk[d] + 1]);
                }
                let centre = &centre[..dim];
                let mut region = 0u32;
                for r in &spec.regions {
                    if r.contains(centre) {
                        region = regions.iter().position(|n| *n == r.name).unwrap() as u32;
                    }
                }
                let hole = spec.holes.iter().position(|h| h.contains(centre));
                for c in corners {
                    cells.push(node_id([i + c[0], j + c[1], k + c[2]]));
                }
                cell_region.push(region);
                cell_hole.push(hole);
            }
        }
    }
    // Coordinates of the full structured node set.
    let n_struct_nodes: usize = nn.iter().product();
    let mut coords = Vec::with_capacity(n_struct_nodes * dim);
    let nzn = if dim == 3 { nn[2] } else { 1 };
    for k in 0..nzn {
        for j in 0..nn[1] {
            for i in 0..nn[0] {
                let ijk = [i, j, k];
                for d in 0..dim {
                    coords.push(xs[d][ijk[d]]);
                }
            }
        }
    }

    // Faces: count how often each cell face occurs among kept cells.
    let npc = nodes_per_cell(dim);
    let local_faces = cell_faces(dim);
    let mut boundaries: Vec<String> = SIDE_NAMES[..2 * dim].iter().map(|s| s.to_string()).collect();
    let hole_tag: Vec<u32> = spec
        .holes
        .iter()
        .map(|h| {
            if let Some(p) = boundaries.iter().position(|b| *b == h.name) {
                p as u32
            } else {
                boundaries.push(h.name.clone());
                (boundaries.len() - 1) as u32
            }
        })
        .collect();
    // Only meshes with inclusions have an interface.
    let interface_tag = if spec.regions.is_empty() {
        u32::MAX
    } else {
        boundaries.push(spec.interface_name.clone());
        (boundaries.len() - 1) as u32
    };
    let mut face_owner: HashMap<[usize; 4], (usize, usize)> = HashMap::new();
    let mut faces = Vec::new();
    let mut face_tag = Vec::new();
    let mut face_cell = Vec::new();
    let mut push_face = |nodes: &[usize], tag: u32, cell: usize, faces: &mut Vec<usize>| {
        faces.extend_from_slice(nodes);
        face_tag.push(tag);
        face_cell.push(cell);
    };
    // Interface and hole faces: between a kept cell and a neighbour.
    for c in 0..n_struct_cells {
        let cn = &cells[c * npc..(c + 1) * npc];
        for (lf, f) in local_faces.iter().enumerate() {
            let nodes: Vec<usize> = f.iter().map(|&l| cn[l]).collect();
            let key = face_key(&nodes);
            if let Some((other, _)) = face_owner.remove(&key) {
                let (kept_c, kept_o) = (cell_hole[c].is_none(), cell_hole[other].is_none());
                if kept_c && kept_o && cell_region[c] != cell_region[other] {
                    // Normal out of the non-default (inclusion) region.
                    let inner = if cell_region[c] != 0 { c } else { other };
                    let inner_nodes: Vec<usize> = if inner == c {
                        nodes.clone()
                    } else {
                        let on = &cells[other * npc..(other + 1) * npc];
                        let olf = local_faces
                            .iter()
                            .position(|g| face_key(&g.iter().map(|&l| on[l]).collect::<Vec<_>>()) == key)
                            .unwrap();
                        local_faces[olf].iter().map(|&l| on[l]).collect()
                    };
                    push_face(&inner_nodes, interface_tag, inner, &mut faces);
                } else if kept_c != kept_o {
                    let (kept, hole) = if kept_c { (c, other) } else { (other, c) };
                    let kn = &cells[kept * npc..(kept + 1) * npc];
                    let klf = local_faces
                        .iter()
                        .position(|g| face_key(&g.iter().map(|&l| kn[l]).collect::<Vec<_>>()) == key)
                        .unwrap();
                    let knodes: Vec<usize> = local_faces[klf].iter().map(|&l| kn[l]).collect();
                    push_face(&knodes, hole_tag[cell_hole[hole].unwrap()], kept, &mut faces);
                }
            } else {
                face_owner.insert(key, (c, lf));
            }
        }
    }
    // Remaining unmatched faces lie on the box sides.
    let mut outer: Vec<([usize; 4], (usize, usize))> = face_owner.into_iter().collect();
    outer.sort_unstable_by_key(|(_, (c, lf))| (*c, *lf));
    for (_, (c, lf)) in outer {
        if cell_hole[c].is_some() {
            continue;
        }
        let cn = &cells[c * npc..(c + 1) * npc];
        let nodes: Vec<usize> = local_faces[lf].iter().map(|&l| cn[l]).collect();
        let side = box_side(dim, &nodes, &coords, &xs);
        push_face(&nodes, side as u32, c, &mut faces);
    }

    // Drop hole cells and the nodes only they used.
    let mut used = vec![false; n_struct_nodes];
    let mut new_cells = Vec::with_capacity(cells.len());
    let mut new_region = Vec::with_capacity(cell_region.len());
    let mut cell_map = vec![usize::MAX; n_struct_cells];
    for c in 0..n_struct_cells {
        if cell_hole[c].is_none() {
            cell_map[c] = new_region.len();
            new_region.push(cell_region[c]);
            for &n in &cells[c * npc..(c + 1) * npc] {
                used[n] = true;
                new_cells.push(n);
            }
        }
    }
    let mut node_map = vec![usize::MAX; n_struct_nodes];
    let mut new_coords = Vec::with_capacity(coords.len());
    let mut next = 0;
    for n in 0..n_struct_nodes {
        if used[n] {
            node_map[n] = next;
            next += 1;
            new_coords.extend_from_slice(&coords[n * dim..(n + 1) * dim]);
        }
    }
    for n in new_cells.iter_mut() {
        *n = node_map[*n];
    }
    for n in faces.iter_mut() {
        *n = node_map[*n];
    }
    for c in face_cell.iter_mut() {
        *c = cell_map[*c];
    }
    Mesh {
        dim,
        coords: new_coords,
        cells: new_cells,
        cell_region: new_region,
        regions,
        faces,
        face_tag,
        face_cell,
        boundaries,
        cell_label: Vec::new(),
    }
}

fn box_side(dim: usize, nodes: &[usize], coords: &[f64], xs: &[Vec<f64>]) -> usize {
    for d in 0..dim {
        let first = coords[nodes[0] * dim + d];
        if nodes.iter().all(|&n| coords[n * dim + d] == first) {
            if first == xs[d][0] {
                return 2 * d;
            }
            if first == *xs[d].last().unwrap() {
                return 2 * d + 1;
            }
        }
    }
    unreachable!("an unmatched face of a kept cell lies on the box boundary")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec2d() -> BlockSpec {
        BlockSpec {
            axes: vec![Axis::uniform(0.0, 4.0, 4), Axis::uniform(0.0, 3.0, 3)],
            refine: 0,
            default_region: "fluid".into(),
            regions: vec![BoxRegion {
                name: "biofilm".into(),
                min: vec![0.0, 0.0],
                max: vec![4.0, 1.0],
            }],
            holes: vec![BoxRegion {
                name: "obstacle".into(),
                min: vec![1.0, 1.0],
                max: vec![2.0, 2.0],
            }],
            interface_name: "interface".into(),
        }
    }

    #[test]
    fn graded_axis_hits_breakpoints_and_ratio() {
        let a = Axis {
            points: vec![0.0, 1.0, 3.0],
            cells: vec![4, 5],
            grading: vec![1.0, 4.0],
        };
        let x = a.coordinates(0);
        assert_eq!(x.len(), 10);
        assert_eq!(x[4], 1.0);
        assert_eq!(*x.last().unwrap(), 3.0);
        let ratio = (x[9] - x[8]) / (x[5] - x[4]);
        assert!((ratio - 4.0).abs() < 1e-12);
        assert_eq!(a.coordinates(1).len(), 19);
    }

    #[test]
    fn regions_holes_and_tags() {
        let m = build(&spec2d());
        assert_eq!(m.n_cells(), 11);
        assert_eq!(m.n_nodes(), 20);
        let counts: HashMap<String, usize> = m.boundary_face_counts().into_iter().collect();
        assert_eq!(counts["left"], 3);
        assert_eq!(counts["top"], 4);
        assert_eq!(counts["obstacle"], 4);
        // Interface y = 1 minus the part under the hole.
        assert_eq!(counts["interface"], 3);
        let regions: HashMap<String, usize> = m.region_cell_counts().into_iter().collect();
        assert_eq!(regions["biofilm"], 4);
        assert_eq!(regions["fluid"], 7);
        assert!(m.min_corner_jacobian() > 0.0);
        // Interface faces belong to a biofilm cell.
        let itag = m.boundary_id("interface").unwrap();
        for f in 0..m.n_faces() {
            if m.face_tag[f] == itag {
                assert_eq!(m.regions[m.cell_region[m.face_cell[f]] as usize], "biofilm");
            }
        }
    }

    #[test]
    fn hex_box_has_positive_jacobians_and_all_sides() {
        let spec = BlockSpec {
            axes: vec![
                Axis::uniform(0.0, 1.0, 3),
                Axis::uniform(0.0, 2.0, 2),
                Axis::uniform(0.0, 1.0, 1),
            ],
            refine: 0,
            default_region: "domain".into(),
            regions: vec![],
            holes: vec![],
            interface_name: "interface".into(),
        };
        let m = build(&spec);
        assert_eq!(m.n_cells(), 6);
        assert_eq!(m.n_nodes(), 4 * 3 * 2);
        assert!(m.min_corner_jacobian() > 0.0);
        let counts: HashMap<String, usize> = m.boundary_face_counts().into_iter().collect();
        assert_eq!(counts["front"], 6);
        assert_eq!(counts["left"], 2);
        assert_eq!(counts["top"], 3);
    }
}
