//! Meshes of Q1 cells (quadrilaterals in 2D, hexahedra in 3D).
//!
//! [`Mesh`] is the whole mesh as built or read (identical on every rank at
//! set-up); [`partition::LocalMesh`] is one rank's part of it after METIS.

/// The accessors that [`Mesh`] and [`LocalMesh`] share: both keep cells,
/// tagged faces and coordinates as flat node-major arrays (fields `dim`,
/// `cells`, `cell_region`, `faces`, `face_tag`, `coords`) and the region
/// and boundary names (`regions`, `boundaries`).
macro_rules! flat_mesh_accessors {
    ($mesh:ty) => {
        impl $mesh {
            pub fn n_cells(&self) -> usize {
                self.cell_region.len()
            }
            pub fn n_faces(&self) -> usize {
                self.face_tag.len()
            }
            /// Node indices of cell `c`, in reference order.
            pub fn cell(&self, c: usize) -> &[usize] {
                let n = $crate::mesh::nodes_per_cell(self.dim);
                &self.cells[c * n..(c + 1) * n]
            }
            /// Node indices of tagged face `f`.
            pub fn face(&self, f: usize) -> &[usize] {
                let n = $crate::mesh::nodes_per_face(self.dim);
                &self.faces[f * n..(f + 1) * n]
            }
            /// Coordinates of node `i`.
            pub fn node(&self, i: usize) -> &[f64] {
                &self.coords[i * self.dim..(i + 1) * self.dim]
            }
            pub fn region_id(&self, name: &str) -> Option<u32> {
                self.regions.iter().position(|r| r == name).map(|i| i as u32)
            }
            pub fn boundary_id(&self, name: &str) -> Option<u32> {
                self.boundaries.iter().position(|r| r == name).map(|i| i as u32)
            }
            /// The arrays as a [`MeshView`](crate::mesh::MeshView).
            pub fn view(&self) -> $crate::mesh::MeshView<'_> {
                $crate::mesh::MeshView {
                    dim: self.dim,
                    coords: &self.coords,
                    cells: &self.cells,
                    cell_region: &self.cell_region,
                    regions: &self.regions,
                    faces: &self.faces,
                    face_tag: &self.face_tag,
                    boundaries: &self.boundaries,
                }
            }
        }
    };
}

/// The cells, tagged faces and coordinates of a [`Mesh`] or of a rank's
/// part, for code that reads either.
pub struct MeshView<'a> {
    pub dim: usize,
    pub coords: &'a [f64],
    pub cells: &'a [usize],
    pub cell_region: &'a [u32],
    pub regions: &'a [String],
    pub faces: &'a [usize],
    pub face_tag: &'a [u32],
    pub boundaries: &'a [String],
}

flat_mesh_accessors!(MeshView<'_>);

impl MeshView<'_> {
    pub fn n_nodes(&self) -> usize {
        self.coords.len() / self.dim
    }
}

pub mod distributed;
pub mod generator;
pub mod gmsh;
pub mod gmsh_runs;
pub mod partition;
pub mod remesh;

pub use partition::LocalMesh;

/// Reference-element node order (Gmsh = VTK for first order): counter-
/// clockwise in the plane, bottom layer then top layer in 3D.
pub const QUAD_FACES: [[usize; 2]; 4] = [[0, 1], [1, 2], [2, 3], [3, 0]];
pub const HEX_FACES: [[usize; 4]; 6] = [
    [0, 3, 2, 1],
    [4, 5, 6, 7],
    [0, 1, 5, 4],
    [1, 2, 6, 5],
    [2, 3, 7, 6],
    [3, 0, 4, 7],
];

pub fn nodes_per_cell(dim: usize) -> usize {
    1 << dim
}

pub fn nodes_per_face(dim: usize) -> usize {
    1 << (dim - 1)
}

/// Local faces of a cell as lists of local node positions.
pub fn cell_faces(dim: usize) -> Vec<&'static [usize]> {
    if dim == 2 {
        QUAD_FACES.iter().map(|f| &f[..]).collect()
    } else {
        HEX_FACES.iter().map(|f| &f[..]).collect()
    }
}

/// A whole mesh with named cell regions and named boundary faces.
#[derive(Debug, Clone, Default)]
pub struct Mesh {
    /// Space dimension, 2 or 3.
    pub dim: usize,
    /// `n_nodes × dim`, node-major.
    pub coords: Vec<f64>,
    /// `n_cells × 2^dim` node indices in reference order.
    pub cells: Vec<usize>,
    /// Region id of each cell (index into `regions`).
    pub cell_region: Vec<u32>,
    /// Cell region names.
    pub regions: Vec<String>,
    /// `n_faces × 2^(dim-1)` node indices of tagged faces (boundary or interface).
    pub faces: Vec<usize>,
    /// Boundary id of each face (index into `boundaries`).
    pub face_tag: Vec<u32>,
    /// A cell containing the face; normals point out of this cell.
    pub face_cell: Vec<usize>,
    /// Face tag names (boundaries and interfaces).
    pub boundaries: Vec<String>,
    /// The file's element tag of each cell (empty for generated meshes),
    /// so that messages name the element a user can find.
    pub cell_label: Vec<u64>,
}

impl Mesh {
    pub fn n_nodes(&self) -> usize {
        self.coords.len() / self.dim
    }

    /// Bytes of mesh data held (coordinates, cells, faces, names).
    pub fn bytes(&self) -> usize {
        let u = std::mem::size_of::<usize>();
        let names = |v: &[String]| v.iter().map(|s| s.len() + u).sum::<usize>();
        self.coords.len() * 8
            + self.cells.len() * u
            + self.cell_region.len() * 4
            + self.faces.len() * u
            + self.face_tag.len() * 4
            + self.face_cell.len() * u
            + self.cell_label.len() * 8
            + names(&self.regions)
            + names(&self.boundaries)
    }

    /// Cells per region name, in region order.
    pub fn region_cell_counts(&self) -> Vec<(String, usize)> {
        let mut counts = vec![0usize; self.regions.len()];
        for &r in &self.cell_region {
            counts[r as usize] += 1;
        }
        self.regions.iter().cloned().zip(counts).collect()
    }

    pub fn boundary_face_counts(&self) -> Vec<(String, usize)> {
        let mut counts = vec![0usize; self.boundaries.len()];
        for &t in &self.face_tag {
            counts[t as usize] += 1;
        }
        self.boundaries.iter().cloned().zip(counts).collect()
    }

    /// Smallest Jacobian determinant over the cell corners (≤ 0: inverted).
    pub fn min_corner_jacobian(&self) -> f64 {
        self.worst_cell().map_or(f64::INFINITY, |(_, j)| j)
    }

    /// The cell with the smallest corner Jacobian, and that Jacobian.
    pub fn worst_cell(&self) -> Option<(usize, f64)> {
        let mut worst: Option<(usize, f64)> = None;
        for c in 0..self.n_cells() {
            let x: Vec<&[f64]> = self.cell(c).iter().map(|&n| self.node(n)).collect();
            let j = corner_jacobian_min(self.dim, &x);
            match worst {
                Some((_, w)) if w <= j => {}
                _ => worst = Some((c, j)),
            }
        }
        worst
    }

    /// The worst scaled corner Jacobian over the cells: at each corner the
    /// determinant of its edge vectors over the product of their lengths
    /// (1 for a right angle, 0 for a degenerate corner, < 0 inverted).
    pub fn min_scaled_jacobian(&self) -> f64 {
        (0..self.n_cells())
            .map(|c| {
                let x: Vec<&[f64]> = self.cell(c).iter().map(|&n| self.node(n)).collect();
                scaled_corner_jacobian_min(self.dim, &x)
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// A digest of the mesh as built (nodes, cells, regions, tagged faces):
    /// a checkpoint restarts only on the mesh that wrote it.
    pub fn fingerprint(&self) -> String {
        let mut h = Fnv::default();
        self.coords.iter().for_each(|x| h.write(&x.to_le_bytes()));
        self.cells.iter().for_each(|&n| h.write(&(n as u64).to_le_bytes()));
        self.cell_region.iter().for_each(|&r| h.write(&r.to_le_bytes()));
        self.faces.iter().for_each(|&n| h.write(&(n as u64).to_le_bytes()));
        self.face_tag.iter().for_each(|&t| h.write(&t.to_le_bytes()));
        for name in self.regions.iter().chain(&self.boundaries) {
            h.write(name.as_bytes());
        }
        fingerprint_text(self.dim, self.n_nodes(), self.n_cells(), h.0)
    }

    /// How a message names cell `c`: the file's element tag when known.
    pub fn cell_name(&self, c: usize) -> String {
        match self.cell_label.get(c) {
            Some(tag) => format!("element {tag}"),
            None => format!("cell {c}"),
        }
    }
}

flat_mesh_accessors!(Mesh);

/// The rank whose run holds item `i`, from the runs' first items `starts`
/// (ascending, the first 0; an empty run shares its start with the next).
pub(crate) fn holder<T: PartialOrd + Copy>(starts: &[T], i: T) -> usize {
    starts.partition_point(|&s| s <= i) - 1
}

/// How a mesh's fingerprint reads.
pub(crate) fn fingerprint_text(dim: usize, nodes: usize, cells: usize, digest: u64) -> String {
    format!("{dim}D, {nodes} nodes, {cells} cells, digest {digest:016x}")
}

/// 64-bit FNV-1a: a stable digest (not a defence against forgery).
pub(crate) struct Fnv(pub(crate) u64);

impl Default for Fnv {
    fn default() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv {
    pub(crate) fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    }
}

/// Corner i of a quadrilateral: its next and previous corner
/// (counter-clockwise); of a hexahedron: its three neighbours, ordered
/// right-handed.
const QUAD_CORNER_NEIGHBOURS: [[usize; 2]; 4] = [[1, 3], [2, 0], [3, 1], [0, 2]];
const HEX_CORNER_NEIGHBOURS: [[usize; 3]; 8] = [
    [1, 3, 4],
    [2, 0, 5],
    [3, 1, 6],
    [0, 2, 7],
    [7, 5, 0],
    [4, 6, 1],
    [5, 7, 2],
    [6, 4, 3],
];

/// Minimum over the corners of the Q1 map's Jacobian determinant; −∞
/// when a coordinate is not finite (such a cell is never acceptable).
pub fn corner_jacobian_min(dim: usize, x: &[&[f64]]) -> f64 {
    if x.iter().any(|p| p.iter().any(|v| !v.is_finite())) {
        return f64::NEG_INFINITY;
    }
    let sub = |a: &[f64], b: &[f64]| -> [f64; 3] {
        let mut d = [0.0; 3];
        for k in 0..a.len() {
            d[k] = a[k] - b[k];
        }
        d
    };
    let mut min = f64::INFINITY;
    if dim == 2 {
        for (i, nb) in QUAD_CORNER_NEIGHBOURS.iter().enumerate() {
            let a = sub(x[nb[0]], x[i]);
            let b = sub(x[nb[1]], x[i]);
            min = min.min(a[0] * b[1] - a[1] * b[0]);
        }
    } else {
        for (i, nb) in HEX_CORNER_NEIGHBOURS.iter().enumerate() {
            let a = sub(x[nb[0]], x[i]);
            let b = sub(x[nb[1]], x[i]);
            let c = sub(x[nb[2]], x[i]);
            let det = a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                + a[2] * (b[0] * c[1] - b[1] * c[0]);
            min = min.min(det);
        }
    }
    min
}

/// [`corner_jacobian_min`] with each corner's determinant divided by the
/// lengths of its edges.
pub fn scaled_corner_jacobian_min(dim: usize, x: &[&[f64]]) -> f64 {
    let edge = |to: usize, from: usize| -> [f64; 3] {
        let mut e = [0.0; 3];
        for k in 0..dim {
            e[k] = x[to][k] - x[from][k];
        }
        e
    };
    let norm = |e: &[f64; 3]| (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
    let scaled = |i: usize, nb: &[usize]| -> f64 {
        let (a, b) = (edge(nb[0], i), edge(nb[1], i));
        let q = if dim == 2 {
            (a[0] * b[1] - a[1] * b[0]) / (norm(&a) * norm(&b))
        } else {
            let c = edge(nb[2], i);
            let det = a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                + a[2] * (b[0] * c[1] - b[1] * c[0]);
            det / (norm(&a) * norm(&b) * norm(&c))
        };
        if q.is_finite() {
            q
        } else {
            f64::NEG_INFINITY
        }
    };
    let worst = |nbs: &mut dyn Iterator<Item = (usize, &[usize])>| {
        nbs.map(|(i, nb)| scaled(i, nb)).fold(f64::INFINITY, f64::min)
    };
    if dim == 2 {
        worst(&mut QUAD_CORNER_NEIGHBOURS.iter().enumerate().map(|(i, nb)| (i, &nb[..])))
    } else {
        worst(&mut HEX_CORNER_NEIGHBOURS.iter().enumerate().map(|(i, nb)| (i, &nb[..])))
    }
}

/// Key of a face independent of node order and orientation.
pub(crate) fn face_key(nodes: &[usize]) -> [usize; 4] {
    let mut k = [usize::MAX; 4];
    k[..nodes.len()].copy_from_slice(nodes);
    k[..nodes.len()].sort_unstable();
    k
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaled_jacobians_of_a_square_a_rhombus_and_a_folded_cell() {
        let q = |p: [[f64; 2]; 4]| scaled_corner_jacobian_min(2, &p.iter().map(|c| &c[..]).collect::<Vec<_>>());
        assert!((q([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]) - 1.0).abs() < 1e-15);
        // A rhombus with 60° and 120° corners: sin 60°.
        let (c, s) = (0.5, 0.75f64.sqrt());
        let r = q([[0.0, 0.0], [1.0, 0.0], [1.0 + c, s], [c, s]]);
        assert!((r - s).abs() < 1e-15, "{r}");
        // A corner folded past 180°: negative.
        assert!(q([[0.0, 0.0], [1.0, 0.0], [0.2, 0.2], [0.0, 1.0]]) < 0.0);
        // A hexahedron: the unit cube.
        let cube: Vec<[f64; 3]> = (0..8)
            .map(|a| {
                let xy = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]][a % 4];
                [xy[0], xy[1], (a / 4) as f64]
            })
            .collect();
        let h = scaled_corner_jacobian_min(3, &cube.iter().map(|c| &c[..]).collect::<Vec<_>>());
        assert!((h - 1.0).abs() < 1e-15, "{h}");
    }
}
