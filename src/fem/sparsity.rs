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
    preallocate_by_node(mesh, layout, |f, g, region, _| couples(f, g, region))
}

/// As [`preallocate`], with a coupling that may depend on the row's
/// (owned, local) node too: `couples(f, g, region, node)`.
pub fn preallocate_by_node(
    mesh: &LocalMesh,
    layout: &DofLayout,
    couples: impl Fn(usize, usize, u32, usize) -> bool,
) -> Preallocation {
    let mut diag = vec![0 as Index; layout.n_owned];
    let mut offdiag = vec![0 as Index; layout.n_owned];
    for_each_row_block(mesh, layout, couples, |n, f, coupled| {
        let (mut d, mut o) = (0 as Index, 0 as Index);
        for &(m, g) in coupled {
            let ncomp = layout.fields[g].ncomp as Index;
            if m < mesh.n_owned_nodes {
                d += ncomp;
            } else {
                o += ncomp;
            }
        }
        let fd = &layout.fields[f];
        let row0 = fd.node_dof[n] as usize - layout.rank_start;
        for c in 0..fd.ncomp {
            diag[row0 + c] = d;
            offdiag[row0 + c] = o;
        }
    });
    Preallocation { diag, offdiag }
}

/// As [`preallocate_by_node`], split by field pair, for a matrix assembled
/// in blocks: entry `f * F + g` (F fields) counts, for each owned row of
/// field `f` in that field's owned order, the columns of field `g` in this
/// rank's part of `g` and outside it.
pub fn preallocate_blocks(
    mesh: &LocalMesh,
    layout: &DofLayout,
    couples: impl Fn(usize, usize, u32, usize) -> bool,
) -> Vec<Preallocation> {
    let nf = layout.fields.len();
    let mut blocks: Vec<Preallocation> = (0..nf * nf)
        .map(|k| {
            let rows = layout.fields[k / nf].owned_len;
            Preallocation {
                diag: vec![0; rows],
                offdiag: vec![0; rows],
            }
        })
        .collect();
    let (mut d, mut o) = (vec![0 as Index; nf], vec![0 as Index; nf]);
    for_each_row_block(mesh, layout, couples, |n, f, coupled| {
        d.iter_mut().chain(o.iter_mut()).for_each(|c| *c = 0);
        for &(m, g) in coupled {
            let ncomp = layout.fields[g].ncomp as Index;
            if m < mesh.n_owned_nodes {
                d[g] += ncomp;
            } else {
                o[g] += ncomp;
            }
        }
        let fd = &layout.fields[f];
        let row0 = fd.node_dof[n] as usize - fd.owned_start;
        for g in 0..nf {
            let block = &mut blocks[f * nf + g];
            block.diag[row0..row0 + fd.ncomp].fill(d[g]);
            block.offdiag[row0..row0 + fd.ncomp].fill(o[g]);
        }
    });
    blocks
}

/// The nonzero pattern of [`preallocate_by_node`], by row block: for each
/// owned node and field, its rows (global dofs) and their columns (global
/// dofs, sorted). Inserting it once before the first assembly puts every
/// entry in place, so that assembling values never moves a row's entries.
pub fn for_each_row_pattern(
    mesh: &LocalMesh,
    layout: &DofLayout,
    couples: impl Fn(usize, usize, u32, usize) -> bool,
    mut visit: impl FnMut(&[Index], &[Index]),
) {
    let (mut rows, mut cols) = (Vec::new(), Vec::new());
    for_each_row_block(mesh, layout, couples, |n, f, coupled| {
        cols.clear();
        for &(m, g) in coupled {
            let gd = &layout.fields[g];
            cols.extend((0..gd.ncomp).map(|c| gd.node_dof[m] + c as Index));
        }
        cols.sort_unstable();
        let fd = &layout.fields[f];
        rows.clear();
        rows.extend((0..fd.ncomp).map(|c| fd.node_dof[n] + c as Index));
        visit(&rows, &cols);
    });
}

/// For each owned node `n` and field `f` with dofs there: the (node, field)
/// pairs its rows couple to, each once.
fn for_each_row_block(
    mesh: &LocalMesh,
    layout: &DofLayout,
    couples: impl Fn(usize, usize, u32, usize) -> bool,
    mut visit: impl FnMut(usize, usize, &[(usize, usize)]),
) {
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
    let nf = layout.fields.len();
    let mut mark = vec![usize::MAX; mesh.n_nodes() * nf.max(1)];
    let mut coupled = Vec::new();
    for n in 0..n_owned_nodes {
        for (f, fd) in layout.fields.iter().enumerate() {
            if fd.node_dof[n] < 0 {
                continue;
            }
            coupled.clear();
            let stamp = n * nf + f;
            for &ci in &adj[start[n]..start[n + 1]] {
                let (nodes, region) = all_cells(ci);
                for (g, gd) in layout.fields.iter().enumerate() {
                    if !gd.lives_on(region) || !fd.lives_on(region) || !couples(f, g, region, n) {
                        continue;
                    }
                    for &m in nodes {
                        let key = m * nf + g;
                        if mark[key] == stamp || gd.node_dof[m] < 0 {
                            continue;
                        }
                        mark[key] = stamp;
                        coupled.push((m, g));
                    }
                }
            }
            visit(n, f, &coupled);
        }
    }
}
