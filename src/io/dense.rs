//! Distributed values as whole-mesh arrays ordered by the mesh's own node
//! numbering (independent of the partition), and back: what checkpoints
//! store, so that a restart finds every value at its node on any rank.

use crate::fem::{DofLayout, FieldDofs};
use crate::mesh::LocalMesh;
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

/// Whole-mesh array (on every rank) of the values at the owned nodes of
/// `mesh` (`ncomp` per node). Collective.
pub fn gather_nodes(
    comm: &SimpleCommunicator,
    mesh: &LocalMesh,
    owned: &[f64],
    ncomp: usize,
    n_nodes: usize,
) -> Vec<f64> {
    // −0.0 is the additive identity, so every value, −0.0 included, comes back bit for bit.
    let mut mine = vec![-0.0; n_nodes * ncomp];
    for l in 0..mesh.n_owned_nodes {
        let m = mesh.node_original[l];
        mine[m * ncomp..(m + 1) * ncomp].copy_from_slice(&owned[l * ncomp..(l + 1) * ncomp]);
    }
    // Each node has one owner, so the sum is exact.
    let mut all = vec![0.0; n_nodes * ncomp];
    comm.all_reduce_into(&mine[..], &mut all[..], SystemOperation::sum());
    all
}

/// The values at the owned nodes (`ghosts` false) or at every local node
/// (true) of `mesh`, from a whole-mesh array.
pub fn scatter_nodes(mesh: &LocalMesh, dense: &[f64], ncomp: usize, ghosts: bool) -> Vec<f64> {
    let n = if ghosts { mesh.n_nodes() } else { mesh.n_owned_nodes };
    (0..n)
        .flat_map(|l| {
            let m = mesh.node_original[l];
            dense[m * ncomp..(m + 1) * ncomp].to_vec()
        })
        .collect()
}

/// The values of field `f` at the owned nodes of `mesh` (`ncomp` each)
/// from a local (ghosted) vector of its layout; −0.0 where the field does
/// not live (the identity of the sum that gathers them).
pub fn owned_field(mesh: &LocalMesh, f: &FieldDofs, local: &[f64]) -> Vec<f64> {
    let nc = f.ncomp;
    (0..mesh.n_owned_nodes)
        .flat_map(|l| match f.node_local[l] {
            k if k >= 0 => local[k as usize..k as usize + nc].to_vec(),
            _ => vec![-0.0; nc],
        })
        .collect()
}

/// The local (ghosted) vector of `layout` whose fields are `dense`.
pub fn scatter_layout(mesh: &LocalMesh, layout: &DofLayout, dense: &[Vec<f64>]) -> Vec<f64> {
    let len = layout.n_owned + layout.ghosts.len();
    let mut local = vec![0.0; len];
    for (f, values) in layout.fields.iter().zip(dense) {
        let nc = f.ncomp;
        for l in 0..mesh.n_nodes() {
            if f.node_local[l] >= 0 {
                let (k, m) = (f.node_local[l] as usize, mesh.node_original[l]);
                local[k..k + nc].copy_from_slice(&values[m * nc..(m + 1) * nc]);
            }
        }
    }
    local
}
