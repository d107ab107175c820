//! Node-based degrees of freedom for one or several fields.
//!
//! A field has `ncomp` components on every node of the cells of its regions
//! (e.g. pressure on fluid cells only). All fields of one system share one
//! PETSc numbering: each rank owns a contiguous range, ordered
//! `[field 0 owned dofs, field 1 owned dofs, ...]`, components interleaved
//! per node. Ghost entries follow the owned ones in the local vector.

use crate::mesh::partition::NodeNumbering;
use crate::mesh::{LocalMesh, Mesh};
use crate::petsc::Int;

#[derive(Debug, Clone)]
pub struct FieldSpec {
    pub name: String,
    pub ncomp: usize,
    /// Regions the field lives on; empty = everywhere.
    pub regions: Vec<String>,
}

#[derive(Debug, Clone)]
pub struct FieldDofs {
    pub name: String,
    pub ncomp: usize,
    /// Region ids the field lives on (mask over `LocalMesh::regions`).
    pub region_mask: u64,
    /// Global dof of component 0 per local node, or -1.
    pub node_dof: Vec<Int>,
    /// Position of component 0 in the ghosted local vector per local node, or -1.
    pub node_local: Vec<Int>,
    /// Owned dofs of this field: global range on this rank.
    pub owned_start: usize,
    pub owned_len: usize,
    /// Global dofs of this field in all ranks.
    pub n_global: usize,
}

impl FieldDofs {
    pub fn lives_on(&self, region: u32) -> bool {
        self.region_mask & (1u64 << region) != 0
    }
    /// Global indices of this field's owned dofs (for index sets).
    pub fn owned_indices(&self) -> Vec<Int> {
        (self.owned_start..self.owned_start + self.owned_len)
            .map(|i| i as Int)
            .collect()
    }
}

#[derive(Debug, Clone)]
pub struct DofLayout {
    pub fields: Vec<FieldDofs>,
    /// First global dof of this rank and owned count.
    pub rank_start: usize,
    pub n_owned: usize,
    pub n_global: usize,
    /// Global dofs of the ghost entries, in local-vector order.
    pub ghosts: Vec<Int>,
}

impl DofLayout {
    /// Number the dofs of `specs` on the whole mesh (every rank computes the
    /// same numbering) and keep what `local` needs.
    pub fn build(mesh: &Mesh, part: &[usize], local: &LocalMesh, specs: &[FieldSpec]) -> Result<DofLayout, String> {
        let size = local.size;
        let rank = local.rank;
        let numbering = NodeNumbering::new(mesh, part, size);
        let nn = mesh.n_nodes();
        // Original node index by global id.
        let mut by_global = vec![0usize; nn];
        for n in 0..nn {
            by_global[numbering.global[n]] = n;
        }
        let mut masks = Vec::new();
        let mut members: Vec<Vec<bool>> = Vec::new();
        for s in specs {
            let mut mask = 0u64;
            if s.regions.is_empty() {
                mask = u64::MAX;
            }
            for r in &s.regions {
                let id = mesh.region_id(r).ok_or_else(|| {
                    format!(
                        "field `{}` lives on region `{r}`, which the mesh does not have (regions: {})",
                        s.name,
                        mesh.regions.join(", ")
                    )
                })?;
                mask |= 1u64 << id;
            }
            let mut is = vec![false; nn];
            for c in 0..mesh.n_cells() {
                if mask & (1u64 << mesh.cell_region[c]) != 0 {
                    for &n in mesh.cell(c) {
                        is[n] = true;
                    }
                }
            }
            masks.push(mask);
            members.push(is);
        }
        // Per (rank, field): number of field nodes owned; index of each node within.
        let nf = specs.len();
        let mut counts = vec![vec![0usize; nf]; size];
        let mut index_in_owner = vec![vec![usize::MAX; nn]; nf];
        for g in 0..nn {
            let n = by_global[g];
            let o = numbering.owner[n];
            for f in 0..nf {
                if members[f][n] {
                    index_in_owner[f][n] = counts[o][f];
                    counts[o][f] += 1;
                }
            }
        }
        // field_start[r][f]: first global dof of field f on rank r.
        let mut field_start = vec![vec![0usize; nf]; size];
        let mut acc = 0usize;
        let mut rank_starts = vec![0usize; size + 1];
        for r in 0..size {
            rank_starts[r] = acc;
            for f in 0..nf {
                field_start[r][f] = acc;
                acc += counts[r][f] * specs[f].ncomp;
            }
        }
        rank_starts[size] = acc;
        let n_global = acc;
        let rank_start = rank_starts[rank];
        let n_owned = rank_starts[rank + 1] - rank_start;

        let mut ghosts: Vec<Int> = Vec::new();
        let mut fields = Vec::new();
        let mut ghost_pos: Vec<Vec<Int>> = vec![vec![-1; local.n_nodes()]; nf];
        // Ghost entries: for each field, ghost nodes in local order.
        for f in 0..nf {
            for l in local.n_owned_nodes..local.n_nodes() {
                let n = local.node_original[l];
                if members[f][n] {
                    ghost_pos[f][l] = (n_owned + ghosts.len()) as Int;
                    let o = numbering.owner[n];
                    let base = field_start[o][f] + index_in_owner[f][n] * specs[f].ncomp;
                    for c in 0..specs[f].ncomp {
                        ghosts.push((base + c) as Int);
                    }
                }
            }
        }
        for (f, s) in specs.iter().enumerate() {
            let mut node_dof = vec![-1 as Int; local.n_nodes()];
            let mut node_local = vec![-1 as Int; local.n_nodes()];
            for l in 0..local.n_nodes() {
                let n = local.node_original[l];
                if members[f][n] {
                    let o = numbering.owner[n];
                    let base = field_start[o][f] + index_in_owner[f][n] * s.ncomp;
                    node_dof[l] = base as Int;
                    node_local[l] = if o == rank {
                        (base - rank_start) as Int
                    } else {
                        ghost_pos[f][l]
                    };
                }
            }
            let n_global_f: usize = (0..size).map(|r| counts[r][f] * s.ncomp).sum();
            fields.push(FieldDofs {
                name: s.name.clone(),
                ncomp: s.ncomp,
                region_mask: masks[f],
                node_dof,
                node_local,
                owned_start: field_start[rank][f],
                owned_len: counts[rank][f] * s.ncomp,
                n_global: n_global_f,
            });
        }
        Ok(DofLayout {
            fields,
            rank_start,
            n_owned,
            n_global,
            ghosts,
        })
    }

    pub fn field(&self, name: &str) -> Option<&FieldDofs> {
        self.fields.iter().find(|f| f.name == name)
    }

    pub fn n_local(&self) -> usize {
        self.n_owned + self.ghosts.len()
    }
}
