//! The Jacobian of a [`NonlinearProblem`] against central differences of
//! its residual, block by block: every (row field, column field) pair is
//! compared relative to its own largest entry, so that a wrong small block
//! (an ALE shape derivative beside the stiff structure, say) cannot hide
//! behind the largest entries of the matrix. For small meshes: two residual
//! evaluations per unknown.

use super::{Eval, Matrix, NonlinearProblem, Vector};
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

/// Which block every owned unknown belongs to, and the blocks' names.
pub struct Blocks {
    /// Block index of each owned unknown (in the owned global order).
    pub of_owned: Vec<usize>,
    pub names: Vec<String>,
}

/// One block's comparison.
#[derive(Debug, Clone, PartialEq)]
pub struct BlockError {
    pub rows: String,
    pub cols: String,
    /// Largest |J − J_fd| over the block, relative to its largest |J|.
    pub error: f64,
    /// Its largest |J| entry.
    pub size: f64,
}

fn fail(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// Compare the Jacobian of `problem` at `x` (assembled into `j`) with
/// central differences, per block; blocks whose Jacobian and differences
/// are both zero are left out. `perturb` (rows, columns, factor) scales
/// one block of the Jacobian before the comparison: a check of the check.
/// Collective.
pub fn check_blocks(
    comm: &SimpleCommunicator,
    problem: &mut dyn NonlinearProblem,
    x: &Vector,
    j: &mut Matrix,
    blocks: &Blocks,
    perturb: Option<(usize, usize, f64)>,
) -> Result<Vec<BlockError>, String> {
    let n = blocks.of_owned.len();
    let nb = blocks.names.len();
    // Block of every global column (small problems: gathered on every rank).
    let (counts, displs) = crate::parallel::gathered_counts(comm, n);
    let n_global = counts.iter().sum::<i32>() as usize;
    let mine: Vec<u64> = blocks.of_owned.iter().map(|&b| b as u64).collect();
    let mut of_global = vec![0u64; n_global];
    {
        let mut part = mpi::datatype::PartitionMut::new(&mut of_global[..], &counts[..], &displs[..]);
        comm.all_gather_varcount_into(&mine[..], &mut part);
    }
    let start = displs[comm.rank() as usize] as usize;
    if let Eval::Outside(why) = problem.jacobian(x, j)? {
        return Err(format!("the Jacobian's state is outside the domain: {why}"));
    }
    let xs: Vec<f64> = x.read(|v| v.to_vec()).map_err(fail)?;
    let (mut diff, mut size) = (vec![0.0f64; nb * nb], vec![0.0f64; nb * nb]);
    let (mut plus, mut minus) = (x.duplicate().map_err(fail)?, x.duplicate().map_err(fail)?);
    let (mut fp, mut fm) = (x.duplicate().map_err(fail)?, x.duplicate().map_err(fail)?);
    let (mut unit, mut col) = (x.duplicate().map_err(fail)?, x.duplicate().map_err(fail)?);
    for k in 0..n_global {
        let local_k = (start..start + n).contains(&k).then(|| k - start);
        let mut value = local_k.map_or(0.0, |i| xs[i]);
        let mine = value;
        comm.all_reduce_into(&mine, &mut value, SystemOperation::sum());
        let h = 1e-6 * (1.0 + value.abs());
        for (v, shift) in [(&mut plus, h), (&mut minus, -h)] {
            v.copy_from(x).map_err(fail)?;
            v.write(|a| {
                if let Some(i) = local_k {
                    a[i] += shift;
                }
            })
            .map_err(fail)?;
        }
        for (v, f) in [(&plus, &mut fp), (&minus, &mut fm)] {
            if let Eval::Outside(why) = problem.residual(v, f)? {
                return Err(format!("a perturbed state is outside the domain: {why}"));
            }
        }
        unit.set_all(0.0).map_err(fail)?;
        unit.write(|a| {
            if let Some(i) = local_k {
                a[i] = 1.0;
            }
        })
        .map_err(fail)?;
        j.mult(&unit, &mut col).map_err(fail)?;
        let cb = of_global[k] as usize;
        fp.read(|p| {
            fm.read(|m| {
                col.read(|c| {
                    for i in 0..n {
                        let fd = (p[i] - m[i]) / (2.0 * h);
                        let rb = blocks.of_owned[i];
                        let jv = match perturb {
                            Some((pr, pc, factor)) if (pr, pc) == (rb, cb) => c[i] * (1.0 + factor),
                            _ => c[i],
                        };
                        let at = rb * nb + cb;
                        diff[at] = diff[at].max((fd - jv).abs());
                        size[at] = size[at].max(jv.abs());
                    }
                })
            })
        })
        .map_err(fail)?
        .map_err(fail)?
        .map_err(fail)?;
    }
    // Back to the state the check started from.
    problem.residual(x, &mut fp)?;
    let (mut gdiff, mut gsize) = (vec![0.0f64; nb * nb], vec![0.0f64; nb * nb]);
    comm.all_reduce_into(&diff[..], &mut gdiff[..], SystemOperation::max());
    comm.all_reduce_into(&size[..], &mut gsize[..], SystemOperation::max());
    let scale = gsize.iter().fold(0.0f64, |a, &b| a.max(b));
    let mut out = Vec::new();
    for r in 0..nb {
        for c in 0..nb {
            let (d, s) = (gdiff[r * nb + c], gsize[r * nb + c]);
            // Zero in both (up to round-off of the whole matrix): no coupling.
            if s == 0.0 && d <= 1e-12 * scale {
                continue;
            }
            out.push(BlockError {
                rows: blocks.names[r].clone(),
                cols: blocks.names[c].clone(),
                error: if s > 0.0 { d / s } else { f64::INFINITY },
                size: s,
            });
        }
    }
    Ok(out)
}

/// The largest error over all blocks.
pub fn worst(errors: &[BlockError]) -> f64 {
    errors.iter().fold(0.0f64, |a, e| a.max(e.error))
}
