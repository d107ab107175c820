//! METIS partitioning and one rank's part of the mesh.
//!
//! The reader (rank 0) holds the whole [`Mesh`]; it partitions the cells
//! with METIS and sends each rank only its part ([`scatter`]): its cells,
//! the cells of other ranks around its owned nodes (for exact matrix
//! preallocation) and their nodes. Nodes are renumbered so that each rank
//! owns a contiguous range: a node belongs to the lowest rank among the
//! cells that touch it. (The growth loop, which still keeps the whole mesh
//! on every rank, partitions with [`partition_cells`] and cuts its own part
//! with [`LocalMesh::distribute`].)

use super::{nodes_per_cell, nodes_per_face, Mesh};
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

use crate::parallel::{receive_bytes, send_bytes, Pack, Unpack};

/// Cell → rank assignment (identical on all ranks).
pub fn partition_cells(mesh: &Mesh, world: &SimpleCommunicator) -> Result<Vec<usize>, String> {
    partition_cells_weighted(mesh, None, world)
}

/// As [`partition_cells`], balancing the cell weights `weights` (e.g. the
/// unknowns a cell carries) instead of the cell count.
pub fn partition_cells_weighted(
    mesh: &Mesh,
    weights: Option<&[i32]>,
    world: &SimpleCommunicator,
) -> Result<Vec<usize>, String> {
    let size = world.size() as usize;
    // Rank 0 decides; the others learn whether it worked, then the result.
    let mut part = vec![0i32; mesh.n_cells()];
    let mine = match world.rank() {
        0 => partition_here(mesh, size, weights).map(|p| part.iter_mut().zip(p).for_each(|(a, b)| *a = b as i32)),
        _ => Ok(()),
    };
    crate::parallel::root_outcome(world, mine.map_err(crate::error::Error::input)).map_err(|e| e.0)?;
    if size > 1 {
        world.process_at_rank(0).broadcast_into(&mut part[..]);
    }
    Ok(part.into_iter().map(|p| p as usize).collect())
}

/// The cell partition into `parts` computed where the mesh is (METIS),
/// with every part given at least one cell.
pub fn partition_here(mesh: &Mesh, parts: usize, weights: Option<&[i32]>) -> Result<Vec<usize>, String> {
    let part: Vec<usize> = if parts > 1 {
        metis_dual(mesh, parts, weights)?
            .into_iter()
            .map(|p| p as usize)
            .collect()
    } else {
        vec![0; mesh.n_cells()]
    };
    let mut has_cells = vec![false; parts];
    part.iter().for_each(|&p| has_cells[p] = true);
    if let Some(r) = has_cells.iter().position(|&h| !h) {
        return Err(format!(
            "the mesh has {} cells, too few for {parts} ranks (rank {r} got none); use fewer ranks or a finer mesh",
            mesh.n_cells()
        ));
    }
    Ok(part)
}

fn metis_dual(mesh: &Mesh, nparts: usize, weights: Option<&[i32]>) -> Result<Vec<i32>, String> {
    let npc = nodes_per_cell(mesh.dim);
    let eptr: Vec<i32> = (0..=mesh.n_cells()).map(|c| (c * npc) as i32).collect();
    let eind: Vec<i32> = mesh.cells.iter().map(|&n| n as i32).collect();
    // Cells are neighbours when they share a face.
    let dual = metis::mesh_to_dual(&eptr, &eind, nodes_per_face(mesh.dim) as i32).map_err(|e| format!("METIS: {e}"))?;
    let mut part = vec![0i32; mesh.n_cells()];
    let mut graph =
        metis::Graph::new(1, nparts as i32, dual.xadj(), dual.adjncy()).map_err(|e| format!("METIS: {e}"))?;
    if let Some(w) = weights {
        graph = graph.set_vwgt(w);
    }
    graph.part_kway(&mut part).map_err(|e| format!("METIS: {e}"))?;
    Ok(part)
}

/// Largest over mean of the per-rank sums of `weights` under `part`.
pub fn imbalance(part: &[usize], weights: &[i32], size: usize) -> f64 {
    let mut load = vec![0f64; size];
    for (&p, &w) in part.iter().zip(weights) {
        load[p] += w as f64;
    }
    let mean = load.iter().sum::<f64>() / size as f64;
    load.iter().cloned().fold(0.0, f64::max) / mean.max(f64::MIN_POSITIVE)
}

/// Owner rank and partition-contiguous global id of every node of a [`Mesh`].
pub struct NodeNumbering {
    pub owner: Vec<usize>,
    pub global: Vec<usize>,
    /// First global id of each rank, plus the total.
    pub offsets: Vec<usize>,
}

impl NodeNumbering {
    pub fn new(mesh: &Mesh, part: &[usize], size: usize) -> NodeNumbering {
        let nn = mesh.n_nodes();
        let mut owner = vec![usize::MAX; nn];
        for c in 0..mesh.n_cells() {
            for &n in mesh.cell(c) {
                owner[n] = owner[n].min(part[c]);
            }
        }
        let mut offsets = vec![0usize; size + 1];
        for &o in &owner {
            offsets[o + 1] += 1;
        }
        for r in 0..size {
            offsets[r + 1] += offsets[r];
        }
        let mut next = offsets.clone();
        let mut global = vec![0usize; nn];
        for n in 0..nn {
            global[n] = next[owner[n]];
            next[owner[n]] += 1;
        }
        NodeNumbering { owner, global, offsets }
    }
}

/// Every rank's part of a whole mesh, cut one after another by the reader:
/// one pass over the mesh sorts cells and faces by rank, after which each
/// part costs time in proportion to its own size.
pub struct Parts<'a> {
    mesh: &'a Mesh,
    size: usize,
    numbering: NodeNumbering,
    cell_offsets: Vec<usize>,
    /// Per rank: its cells, the other ranks' cells touching its owned
    /// nodes, and its tagged faces; ascending.
    own: Vec<Vec<usize>>,
    halo: Vec<Vec<usize>>,
    faces: Vec<Vec<usize>>,
    /// Work maps from mesh to part numbering, reset after each part.
    to_local: Vec<usize>,
    cell_local: Vec<usize>,
}

impl<'a> Parts<'a> {
    pub fn new(mesh: &'a Mesh, part: &[usize], size: usize) -> Parts<'a> {
        let numbering = NodeNumbering::new(mesh, part, size);
        let mut cell_offsets = vec![0usize; size + 1];
        let (mut own, mut halo) = (vec![Vec::new(); size], vec![Vec::new(); size]);
        let mut owners = Vec::new();
        for (c, &p) in part.iter().enumerate() {
            cell_offsets[p + 1] += 1;
            own[p].push(c);
            owners.clear();
            owners.extend(mesh.cell(c).iter().map(|&n| numbering.owner[n]).filter(|&o| o != p));
            owners.sort_unstable();
            owners.dedup();
            owners.iter().for_each(|&o| halo[o].push(c));
        }
        for r in 0..size {
            cell_offsets[r + 1] += cell_offsets[r];
        }
        let mut faces = vec![Vec::new(); size];
        for f in 0..mesh.n_faces() {
            faces[part[mesh.face_cell[f]]].push(f);
        }
        Parts {
            mesh,
            size,
            numbering,
            cell_offsets,
            own,
            halo,
            faces,
            to_local: vec![usize::MAX; mesh.n_nodes()],
            cell_local: vec![usize::MAX; mesh.n_cells()],
        }
    }

    /// The part of `rank`.
    pub fn local(&mut self, rank: usize) -> LocalMesh {
        let mesh = self.mesh;
        let (owner, global) = (&self.numbering.owner, &self.numbering.global);
        let (own, halo) = (&self.own[rank], &self.halo[rank]);
        let mut nodes: Vec<usize> = own
            .iter()
            .chain(halo)
            .flat_map(|&c| mesh.cell(c).iter().copied())
            .collect();
        nodes.sort_unstable();
        nodes.dedup();
        nodes.sort_by_key(|&n| (owner[n] != rank, global[n]));
        let n_owned_nodes = nodes.iter().filter(|&&n| owner[n] == rank).count();
        nodes.iter().enumerate().for_each(|(l, &n)| self.to_local[n] = l);
        own.iter().enumerate().for_each(|(l, &c)| self.cell_local[c] = l);
        let to_local = &self.to_local;
        let map_cells = |cs: &[usize]| -> Vec<usize> {
            cs.iter()
                .flat_map(|&c| mesh.cell(c).iter().map(|&n| to_local[n]))
                .collect()
        };
        let faces = &self.faces[rank];
        let local = LocalMesh {
            dim: mesh.dim,
            rank,
            size: self.size,
            n_owned_nodes,
            coords: nodes.iter().flat_map(|&n| mesh.node(n).to_vec()).collect(),
            node_global: nodes.iter().map(|&n| global[n]).collect(),
            node_original: nodes.clone(),
            node_offsets: self.numbering.offsets.clone(),
            cells: map_cells(own),
            cell_region: own.iter().map(|&c| mesh.cell_region[c]).collect(),
            cell_original: own.clone(),
            cell_offsets: self.cell_offsets.clone(),
            halo_cells: map_cells(halo),
            halo_region: halo.iter().map(|&c| mesh.cell_region[c]).collect(),
            regions: mesh.regions.clone(),
            faces: faces
                .iter()
                .flat_map(|&f| mesh.face(f).iter().map(|&n| to_local[n]))
                .collect(),
            face_tag: faces.iter().map(|&f| mesh.face_tag[f]).collect(),
            face_cell: faces.iter().map(|&f| self.cell_local[mesh.face_cell[f]]).collect(),
            boundaries: mesh.boundaries.clone(),
        };
        nodes.iter().for_each(|&n| self.to_local[n] = usize::MAX);
        own.iter().for_each(|&c| self.cell_local[c] = usize::MAX);
        local
    }
}

/// Each rank's part of the mesh that rank 0 holds (`Some` there, `None`
/// elsewhere) under the partition `part` (rank 0 only): rank 0 cuts and
/// sends the parts one at a time, so no other rank ever sees the whole.
pub fn scatter(mesh: Option<&Mesh>, part: &[usize], world: &SimpleCommunicator) -> LocalMesh {
    let size = world.size() as usize;
    match mesh {
        Some(mesh) => {
            let mut parts = Parts::new(mesh, part, size);
            for r in 1..size {
                send_bytes(world, r, &parts.local(r).pack());
            }
            parts.local(0)
        }
        None => LocalMesh::unpack(&receive_bytes(world, 0)),
    }
}

/// One rank's part of the mesh.
#[derive(Debug, Clone, PartialEq)]
pub struct LocalMesh {
    /// Space dimension, 2 or 3.
    pub dim: usize,
    /// This rank and the number of ranks.
    pub rank: usize,
    pub size: usize,
    /// Local nodes: owned first (in global order), then ghosts (in global order).
    pub n_owned_nodes: usize,
    /// `n_nodes × dim`, node-major, by local node.
    pub coords: Vec<f64>,
    /// Global (partition-contiguous) id of each local node.
    pub node_global: Vec<usize>,
    /// Index of the node in the mesh as built or read.
    pub node_original: Vec<usize>,
    /// First global node id owned by each rank, plus the total at the end.
    pub node_offsets: Vec<usize>,
    /// Owned cells (assembled here), local node ids.
    pub cells: Vec<usize>,
    /// Region id of each owned cell (index into `regions`).
    pub cell_region: Vec<u32>,
    /// Index of each owned cell in the mesh as built or read.
    pub cell_original: Vec<usize>,
    /// First global cell (in rank order) of each rank, plus the total.
    pub cell_offsets: Vec<usize>,
    /// Cells of other ranks touching owned nodes: for sparsity only.
    pub halo_cells: Vec<usize>,
    /// Region id of each halo cell.
    pub halo_region: Vec<u32>,
    /// Cell region names, as in the whole [`Mesh`].
    pub regions: Vec<String>,
    /// Tagged faces of owned cells, local node ids.
    pub faces: Vec<usize>,
    /// Boundary id of each face (index into `boundaries`).
    pub face_tag: Vec<u32>,
    /// The owned cell (local index) of each face; normals point out of it.
    pub face_cell: Vec<usize>,
    /// Face tag names, as in the whole [`Mesh`].
    pub boundaries: Vec<String>,
}

impl LocalMesh {
    /// Distribute `mesh` by the cell partition `part`: this rank's part.
    pub fn distribute(mesh: &Mesh, part: &[usize], rank: usize, size: usize) -> LocalMesh {
        Parts::new(mesh, part, size).local(rank)
    }

    /// Owner rank of local node `l`.
    pub fn node_owner(&self, l: usize) -> usize {
        if l < self.n_owned_nodes {
            return self.rank;
        }
        let g = self.node_global[l];
        super::holder(&self.node_offsets, g)
    }

    /// Bytes of mesh data held: the whole part, and the share of it that
    /// belongs to ghost nodes and halo cells.
    pub fn bytes(&self) -> (usize, usize) {
        let u = std::mem::size_of::<usize>();
        let names = |v: &[String]| v.iter().map(|s| s.len() + u).sum::<usize>();
        let per_node = self.dim * 8 + 2 * u;
        let per_cell = self.nodes_per_cell() * u + 4;
        let total = self.n_nodes() * per_node
            + self.n_cells() * (per_cell + u)
            + self.halo_region.len() * per_cell
            + self.n_faces() * (nodes_per_face(self.dim) * u + 4 + u)
            + (self.node_offsets.len() + self.cell_offsets.len()) * u
            + names(&self.regions)
            + names(&self.boundaries);
        let halo = (self.n_nodes() - self.n_owned_nodes) * per_node + self.halo_region.len() * per_cell;
        (total, halo)
    }

    fn pack(&self) -> Vec<u8> {
        let mut p = Pack::default();
        for v in [self.dim, self.rank, self.size, self.n_owned_nodes] {
            p.usize(v);
        }
        p.f64s(&self.coords);
        for v in [&self.node_global, &self.node_original, &self.node_offsets, &self.cells] {
            p.usizes(v);
        }
        p.u32s(&self.cell_region);
        for v in [&self.cell_original, &self.cell_offsets, &self.halo_cells] {
            p.usizes(v);
        }
        p.u32s(&self.halo_region);
        p.strings(&self.regions);
        p.usizes(&self.faces);
        p.u32s(&self.face_tag);
        p.usizes(&self.face_cell);
        p.strings(&self.boundaries);
        p.0
    }

    fn unpack(bytes: &[u8]) -> LocalMesh {
        let mut u = Unpack::new(bytes);
        LocalMesh {
            dim: u.usize(),
            rank: u.usize(),
            size: u.usize(),
            n_owned_nodes: u.usize(),
            coords: u.f64s(),
            node_global: u.usizes(),
            node_original: u.usizes(),
            node_offsets: u.usizes(),
            cells: u.usizes(),
            cell_region: u.u32s(),
            cell_original: u.usizes(),
            cell_offsets: u.usizes(),
            halo_cells: u.usizes(),
            halo_region: u.u32s(),
            regions: u.strings(),
            faces: u.usizes(),
            face_tag: u.u32s(),
            face_cell: u.usizes(),
            boundaries: u.strings(),
        }
    }

    pub fn n_nodes(&self) -> usize {
        self.node_global.len()
    }
    pub fn n_global_nodes(&self) -> usize {
        self.node_offsets[self.size]
    }
    pub fn n_global_cells(&self) -> usize {
        self.cell_offsets[self.size]
    }
    pub fn nodes_per_cell(&self) -> usize {
        nodes_per_cell(self.dim)
    }
    pub fn halo_cell(&self, c: usize) -> &[usize] {
        let n = self.nodes_per_cell();
        &self.halo_cells[c * n..(c + 1) * n]
    }
    /// Cell node coordinates into `x` (npc × dim).
    #[inline]
    pub fn cell_coords_into(&self, c: usize, x: &mut [f64]) {
        let d = self.dim;
        for (a, &n) in self.cell(c).iter().enumerate() {
            x[a * d..(a + 1) * d].copy_from_slice(&self.coords[n * d..(n + 1) * d]);
        }
    }
}

flat_mesh_accessors!(LocalMesh);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generator::{build, Axis, BlockSpec, BoxRegion};

    /// A part sent as bytes arrives whole, and every node and cell of the
    /// mesh is owned by exactly one part.
    #[test]
    fn parts_cover_the_mesh_and_survive_the_wire() {
        let mesh = build(&BlockSpec {
            axes: vec![
                Axis::uniform(0.0, 4.0, 4),
                Axis::uniform(0.0, 3.0, 3),
                Axis::uniform(0.0, 2.0, 2),
            ],
            refine: 0,
            default_region: "fluid".into(),
            regions: vec![BoxRegion::new("biofilm", vec![0.0, 0.0, 0.0], vec![2.0, 1.0, 1.0])],
            holes: vec![],
            interface_name: "interface".into(),
        });
        let size = 3;
        let part = partition_here(&mesh, size, None).unwrap();
        let mut parts = Parts::new(&mesh, &part, size);
        let (mut nodes, mut cells, mut faces) = (vec![0; mesh.n_nodes()], vec![0; mesh.n_cells()], 0);
        for r in 0..size {
            let local = parts.local(r);
            assert_eq!(LocalMesh::unpack(&local.pack()), local);
            (0..local.n_owned_nodes).for_each(|l| nodes[local.node_original[l]] += 1);
            local.cell_original.iter().for_each(|&c| cells[c] += 1);
            faces += local.n_faces();
            for (l, &n) in local.node_original.iter().enumerate() {
                assert_eq!(local.node(l), mesh.node(n));
                assert_eq!(local.node_owner(l) == r, l < local.n_owned_nodes);
            }
            assert!(local.n_nodes() > local.n_owned_nodes, "rank {r} has ghost nodes");
        }
        assert!(nodes.iter().chain(&cells).all(|&k| k == 1));
        assert_eq!(faces, mesh.n_faces());
    }
}
