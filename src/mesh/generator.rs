//! Block-structured meshes: boxes and channels with rectangular regions
//! (e.g. a biofilm) and rectangular holes (rigid obstacles), graded axes.

use super::{cell_faces, face_key, nodes_per_cell, Mesh};
use std::collections::HashMap;

/// One coordinate axis: breakpoints, cells per segment, grading per segment
/// (ratio of last to first cell size; 1 = uniform).
#[derive(Debug, Clone)]
pub struct Axis {
    /// Segment ends, increasing.
    pub points: Vec<f64>,
    /// Cells per segment.
    pub cells: Vec<usize>,
    /// Last over first cell size per segment (missing entries: 1).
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
    /// The region of the cells inside; for a hole, the boundary tag of
    /// the faces it exposes.
    pub name: String,
    /// Lower and upper corner; a cell is inside when its centre is.
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

impl BoxRegion {
    pub fn new(name: &str, min: Vec<f64>, max: Vec<f64>) -> BoxRegion {
        BoxRegion {
            name: name.into(),
            min,
            max,
        }
    }

    fn contains(&self, p: &[f64]) -> bool {
        p.iter()
            .zip(&self.min)
            .zip(&self.max)
            .all(|((x, lo), hi)| x > lo && x < hi)
    }
}

#[derive(Debug, Clone)]
pub struct BlockSpec {
    /// One axis per direction: 2 or 3.
    pub axes: Vec<Axis>,
    /// Each refinement halves every cell.
    pub refine: u32,
    /// The region of the cells in none of `regions`.
    pub default_region: String,
    /// Later regions win where they overlap.
    pub regions: Vec<BoxRegion>,
    /// Cells removed; their exposed faces get the hole's name as boundary tag.
    pub holes: Vec<BoxRegion>,
    /// Tag of the faces between two regions (e.g. "interface").
    pub interface_name: String,
}

pub const SIDE_NAMES: [&str; 6] = ["left", "right", "bottom", "top", "front", "back"];

/// The structured grid of a block spec: node coordinates per axis.
struct Grid {
    dim: usize,
    xs: Vec<Vec<f64>>,
    /// Nodes per axis.
    nn: Vec<usize>,
}

impl Grid {
    fn cells_per_axis(&self, d: usize) -> usize {
        self.nn[d] - 1
    }

    fn n_cells(&self) -> usize {
        (0..self.dim).map(|d| self.cells_per_axis(d)).product()
    }

    fn n_nodes(&self) -> usize {
        self.nn.iter().product()
    }

    fn node_id(&self, ijk: [usize; 3]) -> usize {
        let mut id = ijk[self.dim - 1];
        for d in (0..self.dim - 1).rev() {
            id = id * self.nn[d] + ijk[d];
        }
        id
    }

    /// Every grid point's index triple, x fastest.
    fn points(&self, counts: &[usize]) -> impl Iterator<Item = [usize; 3]> {
        let (nx, ny) = (counts[0], counts[1]);
        let nz = if self.dim == 3 { counts[2] } else { 1 };
        (0..nz).flat_map(move |k| (0..ny).flat_map(move |j| (0..nx).map(move |i| [i, j, k])))
    }

    fn coordinates(&self) -> Vec<f64> {
        let mut coords = Vec::with_capacity(self.n_nodes() * self.dim);
        for ijk in self.points(&self.nn) {
            coords.extend((0..self.dim).map(|d| self.xs[d][ijk[d]]));
        }
        coords
    }
}

/// Corner offsets of a cell in reference order.
fn corner_offsets(dim: usize) -> &'static [[usize; 3]] {
    if dim == 2 {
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
    }
}

/// Every structured cell: its nodes, its region (later boxes win) and the
/// hole it falls into, if any.
struct GridCells {
    cells: Vec<usize>,
    region: Vec<u32>,
    hole: Vec<Option<usize>>,
}

fn grid_cells(spec: &BlockSpec, grid: &Grid, regions: &[String]) -> GridCells {
    let dim = grid.dim;
    let n = grid.n_cells();
    let mut out = GridCells {
        cells: Vec::with_capacity(n * nodes_per_cell(dim)),
        region: Vec::with_capacity(n),
        hole: Vec::with_capacity(n),
    };
    let counts: Vec<usize> = (0..dim).map(|d| grid.cells_per_axis(d)).collect();
    for ijk in grid.points(&counts) {
        let mut centre = [0.0; 3];
        for d in 0..dim {
            centre[d] = 0.5 * (grid.xs[d][ijk[d]] + grid.xs[d][ijk[d] + 1]);
        }
        let centre = &centre[..dim];
        let mut region = 0u32;
        for r in spec.regions.iter().filter(|r| r.contains(centre)) {
            region = regions.iter().position(|n| *n == r.name).unwrap() as u32;
        }
        for c in corner_offsets(dim) {
            out.cells
                .push(grid.node_id([ijk[0] + c[0], ijk[1] + c[1], ijk[2] + c[2]]));
        }
        out.region.push(region);
        out.hole.push(spec.holes.iter().position(|h| h.contains(centre)));
    }
    out
}

/// The boundary names (box sides, then holes, then the interface) with
/// the tag of each hole and of the interface (`u32::MAX`: none, as only
/// meshes with inclusions have one).
fn boundary_names(spec: &BlockSpec, dim: usize) -> (Vec<String>, Vec<u32>, u32) {
    let mut boundaries: Vec<String> = SIDE_NAMES[..2 * dim].iter().map(|s| s.to_string()).collect();
    let mut hole_tag = Vec::new();
    for h in &spec.holes {
        let tag = match boundaries.iter().position(|b| *b == h.name) {
            Some(p) => p,
            None => {
                boundaries.push(h.name.clone());
                boundaries.len() - 1
            }
        };
        hole_tag.push(tag as u32);
    }
    let interface_tag = if spec.regions.is_empty() {
        u32::MAX
    } else {
        boundaries.push(spec.interface_name.clone());
        (boundaries.len() - 1) as u32
    };
    (boundaries, hole_tag, interface_tag)
}

/// Boundary faces: nodes, tag and the kept cell each belongs to.
#[derive(Default)]
struct Faces {
    nodes: Vec<usize>,
    tag: Vec<u32>,
    cell: Vec<usize>,
}

impl Faces {
    fn push(&mut self, nodes: &[usize], tag: u32, cell: usize) {
        self.nodes.extend_from_slice(nodes);
        self.tag.push(tag);
        self.cell.push(cell);
    }
}

/// The nodes of the face of `cell` whose key is `key`, in that cell's
/// orientation.
fn face_of(g: &GridCells, dim: usize, cell: usize, key: &[usize; 4]) -> Vec<usize> {
    let npc = nodes_per_cell(dim);
    let cn = &g.cells[cell * npc..(cell + 1) * npc];
    let local = cell_faces(dim);
    let f = local
        .iter()
        .find(|f| face_key(&f.iter().map(|&l| cn[l]).collect::<Vec<_>>()) == *key)
        .unwrap();
    f.iter().map(|&l| cn[l]).collect()
}

/// Interface faces (oriented out of the inclusion), faces exposed by holes
/// and the box sides, found by matching each cell face with its neighbour.
fn boundary_faces(spec: &BlockSpec, grid: &Grid, g: &GridCells, coords: &[f64]) -> (Faces, Vec<String>) {
    let dim = grid.dim;
    let npc = nodes_per_cell(dim);
    let (boundaries, hole_tag, interface_tag) = boundary_names(spec, dim);
    let mut unmatched: HashMap<[usize; 4], (usize, usize)> = HashMap::new();
    let mut faces = Faces::default();
    for c in 0..grid.n_cells() {
        let cn = &g.cells[c * npc..(c + 1) * npc];
        for (lf, f) in cell_faces(dim).iter().enumerate() {
            let key = face_key(&f.iter().map(|&l| cn[l]).collect::<Vec<_>>());
            let Some((other, _)) = unmatched.remove(&key) else {
                unmatched.insert(key, (c, lf));
                continue;
            };
            let (kept_c, kept_o) = (g.hole[c].is_none(), g.hole[other].is_none());
            if kept_c && kept_o && g.region[c] != g.region[other] {
                let inner = if g.region[c] != 0 { c } else { other };
                faces.push(&face_of(g, dim, inner, &key), interface_tag, inner);
            } else if kept_c != kept_o {
                let (kept, hole) = if kept_c { (c, other) } else { (other, c) };
                let tag = hole_tag[g.hole[hole].unwrap()];
                faces.push(&face_of(g, dim, kept, &key), tag, kept);
            }
        }
    }
    // Faces left unmatched lie on the box sides.
    let mut outer: Vec<(usize, usize)> = unmatched.into_values().filter(|&(c, _)| g.hole[c].is_none()).collect();
    outer.sort_unstable();
    for (c, lf) in outer {
        let cn = &g.cells[c * npc..(c + 1) * npc];
        let nodes: Vec<usize> = cell_faces(dim)[lf].iter().map(|&l| cn[l]).collect();
        let side = box_side(dim, &nodes, coords, &grid.xs);
        faces.push(&nodes, side as u32, c);
    }
    (faces, boundaries)
}

/// Build the mesh. Box sides are tagged left/right (x), bottom/top (y),
/// front/back (z).
pub fn build(spec: &BlockSpec) -> Mesh {
    let dim = spec.axes.len();
    let xs: Vec<Vec<f64>> = spec.axes.iter().map(|a| a.coordinates(spec.refine)).collect();
    let grid = Grid {
        dim,
        nn: xs.iter().map(Vec::len).collect(),
        xs,
    };
    let mut regions = vec![spec.default_region.clone()];
    for r in &spec.regions {
        if !regions.contains(&r.name) {
            regions.push(r.name.clone());
        }
    }
    let g = grid_cells(spec, &grid, &regions);
    let coords = grid.coordinates();
    let (faces, boundaries) = boundary_faces(spec, &grid, &g, &coords);
    without_holes(&grid, g, coords, faces, regions, boundaries)
}

/// The mesh without the hole cells and the nodes only they used.
fn without_holes(
    grid: &Grid,
    g: GridCells,
    coords: Vec<f64>,
    mut faces: Faces,
    regions: Vec<String>,
    boundaries: Vec<String>,
) -> Mesh {
    let (dim, npc) = (grid.dim, nodes_per_cell(grid.dim));
    let mut used = vec![false; grid.n_nodes()];
    let mut new_cells = Vec::with_capacity(g.cells.len());
    let mut new_region = Vec::with_capacity(g.region.len());
    let mut cell_map = vec![usize::MAX; grid.n_cells()];
    for c in (0..grid.n_cells()).filter(|&c| g.hole[c].is_none()) {
        cell_map[c] = new_region.len();
        new_region.push(g.region[c]);
        for &n in &g.cells[c * npc..(c + 1) * npc] {
            used[n] = true;
            new_cells.push(n);
        }
    }
    let mut node_map = vec![usize::MAX; grid.n_nodes()];
    let mut new_coords = Vec::with_capacity(coords.len());
    for n in (0..grid.n_nodes()).filter(|&n| used[n]) {
        node_map[n] = new_coords.len() / dim;
        new_coords.extend_from_slice(&coords[n * dim..(n + 1) * dim]);
    }
    for n in new_cells.iter_mut().chain(faces.nodes.iter_mut()) {
        *n = node_map[*n];
    }
    for c in faces.cell.iter_mut() {
        *c = cell_map[*c];
    }
    Mesh {
        dim,
        coords: new_coords,
        cells: new_cells,
        cell_region: new_region,
        regions,
        faces: faces.nodes,
        face_tag: faces.tag,
        face_cell: faces.cell,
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
            regions: vec![BoxRegion::new("biofilm", vec![0.0, 0.0], vec![4.0, 1.0])],
            holes: vec![BoxRegion::new("obstacle", vec![1.0, 1.0], vec![2.0, 2.0])],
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
