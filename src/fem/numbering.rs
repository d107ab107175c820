//! The dof numbering of [`DofLayout`] computed from each rank's part of the
//! mesh alone: no rank needs the whole mesh or an array over all nodes.
//!
//! Each rank numbers the field nodes it owns (it sees every cell around
//! them: its own and the halo cells), the ranks learn each other's counts,
//! and each rank asks the owners of its ghost nodes for their dofs. The
//! result is the numbering [`DofLayout::build`] computes from the whole
//! mesh: ranks in order, within a rank the fields in order, within a field
//! the nodes by global id.

use super::dofmap::{region_masks, DofLayout, FieldDofs, FieldSpec};
use super::Index;
use crate::mesh::LocalMesh;
use crate::parallel::exchange;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

/// A dof absent from a field, on the wire.
const NONE: u64 = u64::MAX;

/// What a rank knows about its owned nodes before talking to the others.
pub(crate) struct Owned {
    masks: Vec<u64>,
    /// Per field: index of each owned node among the field's owned nodes.
    index: Vec<Vec<Option<usize>>>,
    /// Per field: owned nodes it lives on.
    pub(crate) counts: Vec<usize>,
}

/// The first global dof of each (rank, field) and of each rank.
pub(crate) struct Starts {
    field: Vec<Vec<usize>>,
    rank: Vec<usize>,
    counts: Vec<Vec<usize>>,
}

impl Owned {
    pub(crate) fn new(local: &LocalMesh, specs: &[FieldSpec]) -> Result<Owned, String> {
        let masks = region_masks(&local.regions, specs)?;
        let n = local.n_owned_nodes;
        let mut lives = vec![vec![false; n]; specs.len()];
        let own = (0..local.n_cells()).map(|c| (local.cell(c), local.cell_region[c]));
        let halo = (0..local.halo_region.len()).map(|c| (local.halo_cell(c), local.halo_region[c]));
        for (nodes, region) in own.chain(halo) {
            for (_, on) in lives
                .iter_mut()
                .enumerate()
                .filter(|(f, _)| masks[*f] & (1u64 << region) != 0)
            {
                nodes.iter().filter(|&&l| l < n).for_each(|&l| on[l] = true);
            }
        }
        let mut counts = vec![0; specs.len()];
        let index = lives
            .iter()
            .zip(&mut counts)
            .map(|(on, count)| {
                on.iter()
                    .map(|&is| {
                        is.then(|| {
                            *count += 1;
                            *count - 1
                        })
                    })
                    .collect()
            })
            .collect();
        Ok(Owned { masks, index, counts })
    }

    /// The starts from every rank's `counts` (in rank order).
    pub(crate) fn starts(specs: &[FieldSpec], counts: Vec<Vec<usize>>) -> Starts {
        let mut field = vec![vec![0; specs.len()]; counts.len()];
        let mut rank = vec![0; counts.len() + 1];
        let mut acc = 0;
        for (r, c) in counts.iter().enumerate() {
            rank[r] = acc;
            for (f, s) in specs.iter().enumerate() {
                field[r][f] = acc;
                acc += c[f] * s.ncomp;
            }
        }
        rank[counts.len()] = acc;
        Starts { field, rank, counts }
    }

    /// Global dof of component 0 of field `f` at owned node `l`.
    fn base(&self, local: &LocalMesh, specs: &[FieldSpec], starts: &Starts, f: usize, l: usize) -> Option<usize> {
        self.index[f][l].map(|i| starts.field[local.rank][f] + i * specs[f].ncomp)
    }

    /// The dofs of the owned nodes with global ids `asked`: per node, one
    /// entry per field.
    pub(crate) fn answer(&self, local: &LocalMesh, specs: &[FieldSpec], starts: &Starts, asked: &[u64]) -> Vec<u64> {
        let first = local.node_offsets[local.rank];
        asked
            .iter()
            .flat_map(|&g| {
                let l = g as usize - first;
                (0..specs.len()).map(move |f| self.base(local, specs, starts, f, l).map_or(NONE, |b| b as u64))
            })
            .collect()
    }
}

/// Global ids of this rank's ghost nodes, by owner, in local order.
pub(crate) fn ghost_requests(local: &LocalMesh) -> Vec<Vec<u64>> {
    let mut asked = vec![Vec::new(); local.size];
    for l in local.n_owned_nodes..local.n_nodes() {
        asked[local.node_owner(l)].push(local.node_global[l] as u64);
    }
    asked
}

/// The layout from the owned numbering and the owners' `replies` to
/// [`ghost_requests`].
pub(crate) fn layout(
    local: &LocalMesh,
    specs: &[FieldSpec],
    owned: &Owned,
    starts: &Starts,
    replies: &[Vec<u64>],
) -> DofLayout {
    let (nf, rank) = (specs.len(), local.rank);
    let mut node_dof = vec![vec![-1 as Index; local.n_nodes()]; nf];
    for (f, dofs) in node_dof.iter_mut().enumerate() {
        for (l, d) in dofs.iter_mut().enumerate().take(local.n_owned_nodes) {
            *d = owned.base(local, specs, starts, f, l).map_or(-1, |b| b as Index);
        }
    }
    let mut next = vec![0usize; local.size];
    for l in local.n_owned_nodes..local.n_nodes() {
        let o = local.node_owner(l);
        for (f, dofs) in node_dof.iter_mut().enumerate() {
            let b = replies[o][next[o] * nf + f];
            dofs[l] = if b == NONE { -1 } else { b as Index };
        }
        next[o] += 1;
    }
    let rank_start = starts.rank[rank];
    let n_owned = starts.rank[rank + 1] - rank_start;
    let mut ghosts = Vec::new();
    let mut fields = Vec::new();
    for (f, s) in specs.iter().enumerate() {
        let mut node_local = vec![-1 as Index; local.n_nodes()];
        for (l, &d) in node_dof[f].iter().enumerate().filter(|(_, &d)| d >= 0) {
            node_local[l] = if l < local.n_owned_nodes {
                d - rank_start as Index
            } else {
                let at = (n_owned + ghosts.len()) as Index;
                ghosts.extend((0..s.ncomp).map(|c| d + c as Index));
                at
            };
        }
        fields.push(FieldDofs {
            name: s.name.clone(),
            ncomp: s.ncomp,
            region_mask: owned.masks[f],
            node_dof: std::mem::take(&mut node_dof[f]),
            node_local,
            owned_start: starts.field[rank][f],
            owned_len: starts.counts[rank][f] * s.ncomp,
            n_global: starts.counts.iter().map(|c| c[f] * s.ncomp).sum(),
        });
    }
    DofLayout {
        fields,
        rank_start,
        n_owned,
        n_global: starts.rank[local.size],
        ghosts,
    }
}

impl DofLayout {
    /// The layout of `specs` on this rank's part, numbered together with
    /// the other ranks (collective over `world`).
    pub fn distributed(
        local: &LocalMesh,
        specs: &[FieldSpec],
        world: &SimpleCommunicator,
    ) -> Result<DofLayout, String> {
        // The region names are the same on every rank: so is an error here.
        let owned = Owned::new(local, specs)?;
        let mine: Vec<u64> = owned.counts.iter().map(|&c| c as u64).collect();
        let mut all = vec![0u64; mine.len() * local.size];
        world.all_gather_into(&mine[..], &mut all[..]);
        let counts = all
            .chunks(specs.len().max(1))
            .map(|c| c.iter().map(|&x| x as usize).collect())
            .collect();
        let starts = Owned::starts(specs, counts);
        let asked = exchange(world, &ghost_requests(local));
        let answers: Vec<Vec<u64>> = asked.iter().map(|a| owned.answer(local, specs, &starts, a)).collect();
        let replies = exchange(world, &answers);
        Ok(layout(local, specs, &owned, &starts, &replies))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generator::{build, Axis, BlockSpec, BoxRegion};
    use crate::mesh::partition::partition_here;

    /// The numbering from the parts alone equals the one from the whole
    /// mesh, on a 3D channel with a biofilm block cut by METIS into 3.
    #[test]
    fn parts_alone_number_as_the_whole_mesh_does() {
        let mesh = build(&BlockSpec {
            axes: vec![
                Axis::uniform(0.0, 6.0, 6),
                Axis::uniform(0.0, 3.0, 3),
                Axis::uniform(0.0, 2.0, 2),
            ],
            refine: 0,
            default_region: "fluid".into(),
            regions: vec![BoxRegion::new("biofilm", vec![1.0, 0.0, 0.0], vec![4.0, 1.0, 1.0])],
            holes: vec![],
            interface_name: "interface".into(),
        });
        let size = 3;
        let part = partition_here(&mesh, size, None).unwrap();
        let spec = |name: &str, ncomp, regions: &[&str]| FieldSpec {
            name: name.into(),
            ncomp,
            regions: regions.iter().map(|r| r.to_string()).collect(),
        };
        let specs = [spec("d", 3, &[]), spec("u", 3, &["fluid"]), spec("p", 1, &["fluid"])];
        let locals: Vec<LocalMesh> = (0..size)
            .map(|r| LocalMesh::distribute(&mesh, &part, r, size))
            .collect();
        let owned: Vec<Owned> = locals.iter().map(|l| Owned::new(l, &specs).unwrap()).collect();
        let counts: Vec<Vec<usize>> = owned.iter().map(|o| o.counts.clone()).collect();
        let requests: Vec<Vec<Vec<u64>>> = locals.iter().map(ghost_requests).collect();
        for r in 0..size {
            // What each owner o answers to rank r.
            let starts = Owned::starts(&specs, counts.clone());
            let replies: Vec<Vec<u64>> = (0..size)
                .map(|o| owned[o].answer(&locals[o], &specs, &starts, &requests[r][o]))
                .collect();
            let got = layout(&locals[r], &specs, &owned[r], &starts, &replies);
            let want = DofLayout::build(&mesh, &part, &locals[r], &specs).unwrap();
            assert_eq!(got, want, "rank {r}");
            assert!(!got.ghosts.is_empty(), "rank {r} has ghosts");
        }
    }
}
