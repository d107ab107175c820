//! Growth-run checkpoints: everything the next growth step needs, in one
//! HDF5 file written after every growth step.
//!
//! The file is written under a temporary name and renamed when complete,
//! so a run killed while writing leaves the previous checkpoint intact and
//! never a half-written one under the final name. Reading checks that every
//! dataset is present and has the size of the case's mesh.

use super::hdf5::{H5Error, H5File};
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use std::path::{Path, PathBuf};

/// The state between two growth steps, by node of the whole mesh.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// Growth steps done, and the biological time reached (s).
    pub growth_step: usize,
    pub t_bio: f64,
    /// Hydrodynamic time reached (s).
    pub t_fast: f64,
    pub dim: usize,
    /// Node positions of the current reference configuration (n × dim).
    pub coords: Vec<f64>,
    /// Warm-start fields: fluid velocity (n × dim), pressure and
    /// concentration (n); `has_flow` false when the run has no flow yet.
    pub has_flow: bool,
    pub velocity: Vec<f64>,
    pub pressure: Vec<f64>,
    pub phi: Vec<f64>,
    /// The cell partition in use (so a restart redistributes the same way).
    pub partition: Vec<usize>,
    /// Written inside an inner loop (on a stop request): where it was.
    pub inner: Option<InnerState>,
}

/// The part of an inner loop's state that the whole-mesh fields above do
/// not hold.
#[derive(Debug, Clone, PartialEq)]
pub struct InnerState {
    pub steps_done: usize,
    /// FSI displacement and structure (displacement-rate) velocity (n × dim).
    pub displacement: Vec<f64>,
    pub structure_velocity: Vec<f64>,
    /// Running sums of J, σ, τ over the loop's steps (n each).
    pub sums: [Vec<f64>; 3],
    pub fsi_newton_max: usize,
    pub transport_newton_max: usize,
    /// Relative change of the last step, and its mass balance (change,
    /// inflow, reaction, source).
    pub last_change: f64,
    pub balance: [f64; 4],
}

/// The file (next to the checkpoints) that names the newest one.
pub const LATEST: &str = "checkpoint.latest";

/// The checkpoint file after growth step `step`.
pub fn path_for(dir: &Path, step: usize) -> PathBuf {
    dir.join(format!("checkpoint-g{step:04}.h5"))
}

/// The checkpoint written `inner` steps into the inner loop after growth
/// step `step`.
pub fn inner_path_for(dir: &Path, step: usize, inner: usize) -> PathBuf {
    dir.join(format!("checkpoint-g{step:04}-i{inner:06}.h5"))
}

impl Checkpoint {
    fn n_nodes(&self) -> usize {
        self.phi.len()
    }

    /// Collective. Rank 0's copy is written (all ranks hold the same).
    pub fn write(&self, path: &Path, comm: &SimpleCommunicator) -> Result<(), H5Error> {
        let tmp = path.with_extension("h5.tmp");
        let root = comm.rank() == 0;
        let rows = |n: usize| if root { n } else { 0 };
        {
            let f = H5File::create(&tmp, comm)?;
            let (n, d) = (self.n_nodes(), self.dim);
            let pick = |v: &[f64]| if root { v.to_vec() } else { Vec::new() };
            f.write_rows_f64("/coords", n, d, 0, &pick(&self.coords)[..rows(n) * d])?;
            f.write_rows_f64("/velocity", n, d, 0, &pick(&self.velocity)[..rows(n) * d])?;
            f.write_rows_f64("/pressure", n, 1, 0, &pick(&self.pressure)[..rows(n)])?;
            f.write_rows_f64("/phi", n, 1, 0, &pick(&self.phi)[..rows(n)])?;
            let part: Vec<i64> = if root {
                self.partition.iter().map(|&p| p as i64).collect()
            } else {
                Vec::new()
            };
            f.write_rows_i64("/partition", self.partition.len(), 1, 0, &part)?;
            f.write_rows_f64("/time", 1, 2, 0, &[self.t_bio, self.t_fast][..rows(1) * 2])?;
            if let Some(inner) = &self.inner {
                f.write_rows_f64(
                    "/inner/displacement",
                    n,
                    d,
                    0,
                    &pick(&inner.displacement)[..rows(n) * d],
                )?;
                f.write_rows_f64(
                    "/inner/structure_velocity",
                    n,
                    d,
                    0,
                    &pick(&inner.structure_velocity)[..rows(n) * d],
                )?;
                for (name, v) in ["flux", "normal_stress", "shear_stress"].iter().zip(&inner.sums) {
                    f.write_rows_f64(&format!("/inner/sum_{name}"), n, 1, 0, &pick(v)[..rows(n)])?;
                }
                let mut scalars = vec![inner.last_change];
                scalars.extend(inner.balance);
                f.write_rows_f64("/inner/scalars", 1, 5, 0, &scalars[..rows(1) * 5])?;
                let meta = [
                    inner.steps_done as i64,
                    inner.fsi_newton_max as i64,
                    inner.transport_newton_max as i64,
                ];
                f.write_rows_i64("/inner/meta", 1, 3, 0, &meta[..rows(1) * 3])?;
            }
            // Written last: a file without it was not finished.
            let meta = [self.growth_step as i64, n as i64, d as i64, i64::from(self.has_flow)];
            f.write_rows_i64("/meta", 1, 4, 0, &meta[..rows(1) * 4])?;
            f.flush()?;
        }
        comm.barrier();
        let mut renamed = 1u8;
        if root {
            if let Err(e) = std::fs::rename(&tmp, path) {
                crate::log::info(&format!("checkpoint: renaming {}: {e}", tmp.display()));
                renamed = 0;
            }
        }
        comm.process_at_rank(0).broadcast_into(&mut renamed);
        if renamed == 0 {
            return Err(H5Error(format!(
                "could not rename {} to {}",
                tmp.display(),
                path.display()
            )));
        }
        // Job scripts restart from the file named here.
        if root {
            if let (Some(dir), Some(name)) = (path.parent(), path.file_name()) {
                let latest = dir.join(LATEST);
                super::write_atomic(&latest, &format!("{}\n", name.to_string_lossy()))
                    .map_err(|e| H5Error(format!("writing {}: {e}", latest.display())))?;
            }
        }
        Ok(())
    }

    /// Read and check against the mesh size (`n_nodes`, `dim`, `n_cells`).
    pub fn read(path: &Path, n_nodes: usize, dim: usize, n_cells: usize) -> Result<Checkpoint, String> {
        let name = path.display();
        let broken = |e: H5Error| format!("{name}: not a usable checkpoint ({}); restart from an earlier one", e.0);
        let f = H5File::open(path).map_err(broken)?;
        let (_, meta) = f.read_i64("/meta").map_err(broken)?;
        if meta.len() != 4 {
            return Err(format!(
                "{name}: /meta has {} values, expected 4; not a biofilm checkpoint",
                meta.len()
            ));
        }
        let (step, n, d, has_flow) = (meta[0] as usize, meta[1] as usize, meta[2] as usize, meta[3] != 0);
        if n != n_nodes || d != dim {
            return Err(format!(
                "{name}: the checkpoint is for a {d}D mesh of {n} nodes, the case's mesh is {dim}D with {n_nodes}; restart with the case that wrote it"
            ));
        }
        let read = |key: &str, len: usize| -> Result<Vec<f64>, String> {
            let (_, v) = f.read_f64(key).map_err(broken)?;
            if v.len() != len {
                return Err(format!(
                    "{name}: {key} has {} values, expected {len}; the file is damaged",
                    v.len()
                ));
            }
            if v.iter().any(|x| !x.is_finite()) {
                return Err(format!("{name}: {key} holds non-finite values; the file is damaged"));
            }
            Ok(v)
        };
        let (_, part) = f.read_i64("/partition").map_err(broken)?;
        if part.len() != n_cells {
            return Err(format!(
                "{name}: /partition has {} cells, the mesh {n_cells}; restart with the case that wrote it",
                part.len()
            ));
        }
        let time = read("/time", 2)?;
        let inner = match f.read_i64("/inner/meta") {
            Err(_) => None,
            Ok((_, meta)) if meta.len() == 3 => {
                let scalars = read("/inner/scalars", 5)?;
                Some(InnerState {
                    steps_done: meta[0] as usize,
                    fsi_newton_max: meta[1] as usize,
                    transport_newton_max: meta[2] as usize,
                    displacement: read("/inner/displacement", n * d)?,
                    structure_velocity: read("/inner/structure_velocity", n * d)?,
                    sums: [
                        read("/inner/sum_flux", n)?,
                        read("/inner/sum_normal_stress", n)?,
                        read("/inner/sum_shear_stress", n)?,
                    ],
                    last_change: scalars[0],
                    balance: [scalars[1], scalars[2], scalars[3], scalars[4]],
                })
            }
            Ok(_) => {
                return Err(format!(
                    "{name}: /inner/meta is damaged; restart from an earlier checkpoint"
                ))
            }
        };
        Ok(Checkpoint {
            inner,
            growth_step: step,
            t_bio: time[0],
            t_fast: time[1],
            dim: d,
            coords: read("/coords", n * d)?,
            has_flow,
            velocity: read("/velocity", n * d)?,
            pressure: read("/pressure", n)?,
            phi: read("/phi", n)?,
            partition: part.into_iter().map(|p| p as usize).collect(),
        })
    }
}
