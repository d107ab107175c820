//! Exact preallocation counts from the mesh connectivity.

use super::dofmap::DofLayout;
use super::Index;
use crate::mesh::LocalMesh;

/// Per owned row: nonzeros in the owned column block and outside it.
pub struct Preallocation {
    pub diag: Vec<Index>,
    pub offdiag: Vec<Index>,
}

/// Count the nonzeros of a system where field `f` couples to field `g`
/// through every cell on which `couples(f, g, region)` holds.
pub fn preallocate(mesh: &LocalMesh, layout: &DofLayout, couples: impl Fn(usize, usize, u32) -> bool) -> Preallocation {
    let npc = mesh.nodes_per_cell();
    let n_owned_nodes = mesh.n_owned_nodes;
    // Owned node -> cells (owned and halo) around it.
    let mut start = vec![0usize; n_owned_nodes + 1];
    let all_cells = |i: usize| -> (&[usize], u32) {
        if i < mesh.n_cells() {
            (mesh.cell(i), mesh.cell_region[i])
        } else {
            let h = i - mesh.n_cells();
            (mesh.halo_cell(h), mesh.halo_region[h])
        }
    };
    let n_all = mesh.n_cells() + mesh.halo_region.len();
    for i in 0..n_all {
        for &n in all_cells(i).0 {
            if n < n_owned_nodes {
                start[n + 1] += 1;
            }
        }
    }
    for n in 0..n_owned_nodes {
        start[n + 1] += start[n];
    }
    let mut fill = start.clone();
    let mut adj = vec![0usize; start[n_owned_nodes]];
    for i in 0..n_all {
        for &n in all_cells(i).0 {
            if n < n_owned_nodes {
                adj[fill[n]] = i;
                fill[n] += 1;
            }
        }
    }
    let mut diag = vec![0 as Index; layout.n_owned];
    let mut offdiag = vec![0 as Index; layout.n_owned];
    let nf = layout.fields.len();
    let mut mark = vec![usize::MAX; mesh.n_nodes() * nf.max(1)];
    let _ = npc;
    for n in 0..n_owned_nodes {
        for (f, fd) in layout.fields.iter().enumerate() {
            if fd.node_dof[n] < 0 {
                continue;
            }
            let (mut d, mut o) = (0 as Index, 0 as Index);
            let stamp = n * nf + f;
            for &ci in &adj[start[n]..start[n + 1]] {
                let (nodes, region) = all_cells(ci);
                for (g, gd) in layout.fields.iter().enumerate() {
                    if !gd.lives_on(region) || !fd.lives_on(region) || !couples(f, g, region) {
                        continue;
                    }
                    for &m in nodes {
                        let key = m * nf + g;
                        if mark[key] == stamp || gd.node_dof[m] < 0 {
                            continue;
                        }
                        mark[key] = stamp;
                        if m < mesh.n_owned_nodes {
                            d += gd.ncomp as Index;
                        } else {
                            o += gd.ncomp as Index;
                        }
                    }
                }
            }
            let row0 = fd.node_dof[n] as usize - layout.rank_start;
            for c in 0..fd.ncomp {
                diag[row0 + c] = d;
                offdiag[row0 + c] = o;
            }
        }
    }
    Preallocation { diag, offdiag }
}
