//! METIS partitioning and one rank's part of the mesh.
//!
//! Every rank holds the whole [`Mesh`] during set-up; rank 0 partitions the
//! cells with METIS and broadcasts the result, after which each rank keeps
//! only its cells, the cells around its owned nodes (for exact matrix
//! preallocation) and their nodes. Nodes are renumbered so that each rank
//! owns a contiguous range: a node belongs to the lowest rank among the
//! cells that touch it.

use super::{nodes_per_cell, nodes_per_face, Mesh};
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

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
    let mut part: Vec<i32> = vec![0; mesh.n_cells()];
    if size > 1 {
        // Rank 0 decides; the others learn whether it worked.
        let mut ok = 1u8;
        let mut err = String::new();
        if world.rank() == 0 {
            match metis_dual(mesh, size, weights) {
                Ok(p) => part = p,
                Err(e) => (ok, err) = (0, e),
            }
        }
        world.process_at_rank(0).broadcast_into(&mut ok);
        if ok == 0 {
            return Err(if err.is_empty() {
                "METIS failed on rank 0".into()
            } else {
                err
            });
        }
        world.process_at_rank(0).broadcast_into(&mut part[..]);
    }
    let part: Vec<usize> = part.into_iter().map(|p| p as usize).collect();
    for r in 0..size {
        if !part.contains(&r) {
            return Err(format!(
                "the mesh has {} cells, too few for {size} ranks (rank {r} got none); use fewer ranks or a finer mesh",
                mesh.n_cells()
            ));
        }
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

/// One rank's part of the mesh.
#[derive(Debug, Clone)]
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
    /// Global (partition-contiguous) id and owner rank of each local node.
    pub node_global: Vec<usize>,
    pub node_owner: Vec<usize>,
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
    /// Distribute `mesh` by the cell partition `part`.
    pub fn distribute(mesh: &Mesh, part: &[usize], rank: usize, size: usize) -> LocalMesh {
        let dim = mesh.dim;
        let npc = nodes_per_cell(dim);
        let nn = mesh.n_nodes();
        let NodeNumbering {
            owner,
            global,
            offsets: node_offsets,
        } = NodeNumbering::new(mesh, part, size);
        let mut cell_offsets = vec![0usize; size + 1];
        for &p in part {
            cell_offsets[p + 1] += 1;
        }
        for r in 0..size {
            cell_offsets[r + 1] += cell_offsets[r];
        }

        let own_cells: Vec<usize> = (0..mesh.n_cells()).filter(|&c| part[c] == rank).collect();
        let halo: Vec<usize> = (0..mesh.n_cells())
            .filter(|&c| part[c] != rank && mesh.cell(c).iter().any(|&n| owner[n] == rank))
            .collect();
        // Local node set.
        let mut is_local = vec![false; nn];
        for &c in own_cells.iter().chain(&halo) {
            for &n in mesh.cell(c) {
                is_local[n] = true;
            }
        }
        let mut local_nodes: Vec<usize> = (0..nn).filter(|&n| is_local[n]).collect();
        local_nodes.sort_by_key(|&n| (owner[n] != rank, global[n]));
        let n_owned_nodes = local_nodes.iter().filter(|&&n| owner[n] == rank).count();
        let mut to_local = vec![usize::MAX; nn];
        for (l, &n) in local_nodes.iter().enumerate() {
            to_local[n] = l;
        }
        let mut cell_local = vec![usize::MAX; mesh.n_cells()];
        for (l, &c) in own_cells.iter().enumerate() {
            cell_local[c] = l;
        }
        let map_cells = |cs: &[usize]| -> Vec<usize> {
            cs.iter()
                .flat_map(|&c| mesh.cell(c).iter().map(|&n| to_local[n]))
                .collect()
        };
        let mut faces = Vec::new();
        let mut face_tag = Vec::new();
        let mut face_cell = Vec::new();
        for f in 0..mesh.n_faces() {
            let c = mesh.face_cell[f];
            if part[c] == rank {
                faces.extend(mesh.face(f).iter().map(|&n| to_local[n]));
                face_tag.push(mesh.face_tag[f]);
                face_cell.push(cell_local[c]);
            }
        }
        debug_assert_eq!(map_cells(&own_cells).len(), own_cells.len() * npc);
        LocalMesh {
            dim,
            rank,
            size,
            n_owned_nodes,
            coords: local_nodes.iter().flat_map(|&n| mesh.node(n).to_vec()).collect(),
            node_global: local_nodes.iter().map(|&n| global[n]).collect(),
            node_owner: local_nodes.iter().map(|&n| owner[n]).collect(),
            node_original: local_nodes.clone(),
            node_offsets,
            cells: map_cells(&own_cells),
            cell_region: own_cells.iter().map(|&c| mesh.cell_region[c]).collect(),
            cell_original: own_cells.clone(),
            cell_offsets,
            halo_cells: map_cells(&halo),
            halo_region: halo.iter().map(|&c| mesh.cell_region[c]).collect(),
            regions: mesh.regions.clone(),
            faces,
            face_tag,
            face_cell,
            boundaries: mesh.boundaries.clone(),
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
