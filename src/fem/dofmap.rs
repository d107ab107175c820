//! Node-based degrees of freedom for one or several fields.
//!
//! A field has `ncomp` components on every node of the cells of its regions
//! (e.g. pressure on fluid cells only). All fields of one system share one
//! PETSc numbering: each rank owns a contiguous range, ordered
//! `[field 0 owned dofs, field 1 owned dofs, ...]`, components interleaved
//! per node. Ghost entries follow the owned ones in the local vector.

use super::Index;
use crate::mesh::partition::NodeNumbering;
use crate::mesh::{LocalMesh, Mesh};

/// A field to number: what [`DofLayout`] is built from.
#[derive(Debug, Clone)]
pub struct FieldSpec {
    /// The field's name (in output files and messages).
    pub name: String,
    /// Components per node (e.g. `dim` for a velocity).
    pub ncomp: usize,
    /// Regions the field lives on; empty = everywhere.
    pub regions: Vec<String>,
}

/// One field's numbering on this rank.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldDofs {
    /// As in its [`FieldSpec`].
    pub name: String,
    pub ncomp: usize,
    /// Region ids the field lives on (mask over `LocalMesh::regions`).
    pub region_mask: u64,
    /// Global dof of component 0 per local node, or -1.
    pub node_dof: Vec<Index>,
    /// Position of component 0 in the ghosted local vector per local node, or -1.
    pub node_local: Vec<Index>,
    /// Owned dofs of this field: global range on this rank, first and count.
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
    pub fn owned_indices(&self) -> Vec<Index> {
        (self.owned_start..self.owned_start + self.owned_len)
            .map(|i| i as Index)
            .collect()
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct DofLayout {
    /// One per field, in numbering order.
    pub fields: Vec<FieldDofs>,
    /// First global dof of this rank and owned count.
    pub rank_start: usize,
    pub n_owned: usize,
    /// Global dofs of all fields on all ranks.
    pub n_global: usize,
    /// Global dofs of the ghost entries, in local-vector order.
    pub ghosts: Vec<Index>,
}

/// The region mask of each field over the region names `regions`.
pub(crate) fn region_masks(regions: &[String], specs: &[FieldSpec]) -> Result<Vec<u64>, String> {
    let mut masks = Vec::new();
    for s in specs {
        let mut mask = if s.regions.is_empty() { u64::MAX } else { 0 };
        for r in &s.regions {
            let id = regions.iter().position(|x| x == r).ok_or_else(|| {
                format!(
                    "field `{}` lives on region `{r}`, which the mesh does not have (regions: {})",
                    s.name,
                    regions.join(", ")
                )
            })?;
            mask |= 1u64 << id;
        }
        masks.push(mask);
    }
    Ok(masks)
}

/// The region mask of each field and which nodes it lives on.
fn memberships(mesh: &Mesh, specs: &[FieldSpec]) -> Result<Vec<(u64, Vec<bool>)>, String> {
    let mut out = Vec::new();
    for mask in region_masks(&mesh.regions, specs)? {
        let mut is = vec![false; mesh.n_nodes()];
        for c in (0..mesh.n_cells()).filter(|&c| mask & (1u64 << mesh.cell_region[c]) != 0) {
            for &n in mesh.cell(c) {
                is[n] = true;
            }
        }
        out.push((mask, is));
    }
    Ok(out)
}

/// The global dof numbering of every field: ranks in order, within a rank
/// the fields in order, within a field its nodes by global node id.
struct Numbered {
    /// Owning rank of each node.
    owner: Vec<usize>,
    /// Per (rank, field): the field's nodes that rank owns.
    counts: Vec<Vec<usize>>,
    /// Per field and node: its index among the field's nodes of its owner.
    index_in_owner: Vec<Vec<usize>>,
    /// Per (rank, field): the first global dof.
    field_start: Vec<Vec<usize>>,
    /// First global dof of each rank, and the total at the end.
    rank_starts: Vec<usize>,
}

impl Numbered {
    fn new(mesh: &Mesh, part: &[usize], size: usize, specs: &[FieldSpec], members: &[(u64, Vec<bool>)]) -> Self {
        let numbering = NodeNumbering::new(mesh, part, size);
        let (nn, nf) = (mesh.n_nodes(), specs.len());
        let mut by_global = vec![0usize; nn];
        for n in 0..nn {
            by_global[numbering.global[n]] = n;
        }
        let mut counts = vec![vec![0usize; nf]; size];
        let mut index_in_owner = vec![vec![usize::MAX; nn]; nf];
        for &n in &by_global {
            let o = numbering.owner[n];
            for f in (0..nf).filter(|&f| members[f].1[n]) {
                index_in_owner[f][n] = counts[o][f];
                counts[o][f] += 1;
            }
        }
        let mut field_start = vec![vec![0usize; nf]; size];
        let mut rank_starts = vec![0usize; size + 1];
        let mut acc = 0usize;
        for r in 0..size {
            rank_starts[r] = acc;
            for f in 0..nf {
                field_start[r][f] = acc;
                acc += counts[r][f] * specs[f].ncomp;
            }
        }
        rank_starts[size] = acc;
        Numbered {
            owner: numbering.owner,
            counts,
            index_in_owner,
            field_start,
            rank_starts,
        }
    }

    /// Global dof of component 0 of field `f` at node `n`.
    fn base(&self, f: usize, n: usize, ncomp: usize) -> usize {
        self.field_start[self.owner[n]][f] + self.index_in_owner[f][n] * ncomp
    }
}

impl DofLayout {
    /// Number the dofs of `specs` on the whole mesh (every rank computes the
    /// same numbering) and keep what `local` needs.
    pub fn build(mesh: &Mesh, part: &[usize], local: &LocalMesh, specs: &[FieldSpec]) -> Result<DofLayout, String> {
        let members = memberships(mesh, specs)?;
        let num = Numbered::new(mesh, part, local.size, specs, &members);
        let rank = local.rank;
        let rank_start = num.rank_starts[rank];
        let n_owned = num.rank_starts[rank + 1] - rank_start;
        // Ghost entries: for each field, its ghost nodes in local order.
        let mut ghosts: Vec<Index> = Vec::new();
        let mut ghost_pos: Vec<Vec<Index>> = vec![vec![-1; local.n_nodes()]; specs.len()];
        for (f, s) in specs.iter().enumerate() {
            for l in local.n_owned_nodes..local.n_nodes() {
                let n = local.node_original[l];
                if members[f].1[n] {
                    ghost_pos[f][l] = (n_owned + ghosts.len()) as Index;
                    let base = num.base(f, n, s.ncomp);
                    ghosts.extend((0..s.ncomp).map(|c| (base + c) as Index));
                }
            }
        }
        let mut fields = Vec::new();
        for (f, s) in specs.iter().enumerate() {
            let mut node_dof = vec![-1 as Index; local.n_nodes()];
            let mut node_local = vec![-1 as Index; local.n_nodes()];
            for l in (0..local.n_nodes()).filter(|&l| members[f].1[local.node_original[l]]) {
                let n = local.node_original[l];
                let base = num.base(f, n, s.ncomp);
                node_dof[l] = base as Index;
                node_local[l] = if num.owner[n] == rank {
                    (base - rank_start) as Index
                } else {
                    ghost_pos[f][l]
                };
            }
            fields.push(FieldDofs {
                name: s.name.clone(),
                ncomp: s.ncomp,
                region_mask: members[f].0,
                node_dof,
                node_local,
                owned_start: num.field_start[rank][f],
                owned_len: num.counts[rank][f] * s.ncomp,
                n_global: (0..local.size).map(|r| num.counts[r][f] * s.ncomp).sum(),
            });
        }
        Ok(DofLayout {
            fields,
            rank_start,
            n_owned,
            n_global: num.rank_starts[local.size],
            ghosts,
        })
    }

    pub fn field(&self, name: &str) -> Option<&FieldDofs> {
        self.fields.iter().find(|f| f.name == name)
    }

    pub fn n_local(&self) -> usize {
        self.n_owned + self.ghosts.len()
    }

    /// Field `f` numbered on its own, in the order PETSc gives the rows of
    /// the index set of its owned dofs (e.g. the pressure block of a field
    /// split). `field_starts[r]` is the field's first global dof on rank `r`
    /// in this layout and `block_starts[r]` its first row in the block.
    pub fn single_field(
        &self,
        f: usize,
        mesh: &LocalMesh,
        field_starts: &[usize],
        block_starts: &[usize],
    ) -> DofLayout {
        let old = &self.fields[f];
        let rank = mesh.rank;
        let renumber = |l: usize| -> Index {
            let d = old.node_dof[l];
            if d < 0 {
                return -1;
            }
            let o = mesh.node_owner(l);
            (d as usize - field_starts[o] + block_starts[o]) as Index
        };
        let node_dof: Vec<Index> = (0..mesh.n_nodes()).map(renumber).collect();
        let rank_start = block_starts[rank];
        let mut node_local = vec![-1 as Index; mesh.n_nodes()];
        let mut ghosts = Vec::new();
        for l in 0..mesh.n_nodes() {
            if node_dof[l] < 0 {
                continue;
            }
            if l < mesh.n_owned_nodes {
                node_local[l] = node_dof[l] - rank_start as Index;
            } else {
                node_local[l] = (old.owned_len + ghosts.len()) as Index;
                for c in 0..old.ncomp {
                    ghosts.push(node_dof[l] + c as Index);
                }
            }
        }
        DofLayout {
            fields: vec![FieldDofs {
                node_dof,
                node_local,
                owned_start: rank_start,
                ..old.clone()
            }],
            rank_start,
            n_owned: old.owned_len,
            n_global: old.n_global,
            ghosts,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fem::sparsity::preallocate;
    use crate::mesh::generator::{build, Axis, BlockSpec, BoxRegion};
    use std::collections::{BTreeSet, HashMap};

    /// A 6×4 channel with a biofilm block at the bottom, cut into two ranks
    /// by x, with velocity (2 components) everywhere and pressure on fluid.
    #[test]
    fn two_rank_layout_is_consistent() {
        let mesh = build(&BlockSpec {
            axes: vec![Axis::uniform(0.0, 6.0, 6), Axis::uniform(0.0, 4.0, 4)],
            refine: 0,
            default_region: "fluid".into(),
            regions: vec![BoxRegion::new("biofilm", vec![0.0, 0.0], vec![6.0, 1.0])],
            holes: vec![],
            interface_name: "interface".into(),
        });
        let part: Vec<usize> = (0..mesh.n_cells())
            .map(|c| {
                let x0 = mesh.node(mesh.cell(c)[0])[0];
                usize::from(x0 >= 3.0)
            })
            .collect();
        let specs = [
            FieldSpec {
                name: "u".into(),
                ncomp: 2,
                regions: vec![],
            },
            FieldSpec {
                name: "p".into(),
                ncomp: 1,
                regions: vec!["fluid".into()],
            },
        ];
        let mut dof_of: HashMap<(usize, usize), Index> = HashMap::new(); // (original node, field) -> dof
        let mut owned_all = BTreeSet::new();
        let mut total = 0;
        for rank in 0..2 {
            let local = LocalMesh::distribute(&mesh, &part, rank, 2);
            let layout = DofLayout::build(&mesh, &part, &local, &specs).unwrap();
            total = layout.n_global;
            for i in layout.rank_start..layout.rank_start + layout.n_owned {
                assert!(owned_all.insert(i), "dof {i} owned twice");
            }
            for (f, fd) in layout.fields.iter().enumerate() {
                for l in 0..local.n_nodes() {
                    let n = local.node_original[l];
                    let d = fd.node_dof[l];
                    // Pressure is absent exactly on nodes with no fluid cell.
                    let on_fluid = (0..mesh.n_cells())
                        .any(|c| mesh.cell(c).contains(&n) && mesh.regions[mesh.cell_region[c] as usize] == "fluid");
                    assert_eq!(d >= 0, f == 0 || on_fluid);
                    if d < 0 {
                        continue;
                    }
                    // The same node has the same dof on every rank.
                    if let Some(prev) = dof_of.insert((n, f), d) {
                        assert_eq!(prev, d);
                    }
                    // Owned dofs sit in the owner's range, local positions agree.
                    let owned = local.node_owner(l) == rank;
                    let in_range =
                        (d as usize) >= layout.rank_start && (d as usize) < layout.rank_start + layout.n_owned;
                    assert_eq!(owned, in_range);
                    let pos = fd.node_local[l] as usize;
                    if owned {
                        assert_eq!(pos, d as usize - layout.rank_start);
                    } else {
                        assert_eq!(layout.ghosts[pos - layout.n_owned], d);
                    }
                }
            }
            // Preallocation equals a brute-force count over the whole mesh.
            let pre = preallocate(&local, &layout, |_, _, _| true);
            let mut cols: HashMap<Index, BTreeSet<Index>> = HashMap::new();
            for c in 0..mesh.n_cells() {
                let region = mesh.cell_region[c];
                let fields: Vec<usize> = (0..2).filter(|&f| layout.fields[f].lives_on(region)).collect();
                for &a in mesh.cell(c) {
                    for &b in mesh.cell(c) {
                        for &f in &fields {
                            for &g in &fields {
                                let (Some(&ra), Some(&cb)) = (dof_of.get(&(a, f)), dof_of.get(&(b, g))) else {
                                    continue;
                                };
                                for i in 0..specs[f].ncomp {
                                    for j in 0..specs[g].ncomp {
                                        cols.entry(ra + i as Index).or_default().insert(cb + j as Index);
                                    }
                                }
                            }
                        }
                    }
                }
            }
            let (lo, hi) = (
                layout.rank_start as Index,
                (layout.rank_start + layout.n_owned) as Index,
            );
            for row in lo..hi {
                let Some(set) = cols.get(&row) else { continue };
                let d = set.iter().filter(|&&c| c >= lo && c < hi).count() as Index;
                let o = set.len() as Index - d;
                let r = (row - lo) as usize;
                assert_eq!((pre.diag[r], pre.offdiag[r]), (d, o), "row {row}");
            }
        }
        assert_eq!(owned_all.len(), total);
        assert_eq!(*owned_all.iter().last().unwrap(), total - 1);
        // 7 × 5 nodes × 2 velocity components + 7 × 4 fluid nodes of pressure.
        assert_eq!(total, 35 * 2 + 28);
    }
}
