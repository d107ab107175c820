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
}

/// The checkpoint file after growth step `step`.
pub fn path_for(dir: &Path, step: usize) -> PathBuf {
    dir.join(format!("checkpoint-g{step:04}.h5"))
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
        Ok(Checkpoint {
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
