//! Stopping a time-stepping run on a signal and continuing it exactly.
//!
//! At the end of every step the runners ask [`stop_requested`]; on a stop
//! request they fill a [`Record`] with their solver state, their loop
//! position, the rows of their time series, their running totals and the
//! state of their field output, write it as `checkpoint-sNNNNNNN.h5` and
//! stop with exit code 75. `--restart` reads it back before anything is
//! written, and the run continues as if it had not stopped: the same
//! iterations, the same rows, the same summary (wall times aside).

use super::Setup;
use crate::error::{Error, Result};
use crate::io::checkpoint::{self, Fingerprint, Record};
use crate::io::dense;
use crate::io::{FieldWriter, TimeSeries};
use crate::mesh::LocalMesh;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use std::path::{Path, PathBuf};

/// A checkpoint to continue from, and where it came from.
pub struct Resume {
    pub record: Record,
    pub path: PathBuf,
}

impl Resume {
    /// A restored value's error, naming the file.
    pub fn damaged(&self, e: String) -> Error {
        Error::input(format!("{}: {e}; restart from another checkpoint", self.path.display()))
    }
}

/// Whether any rank was asked to stop, checked after step `step` of
/// `n_steps` (collective; never after the last step, which ends the run).
pub fn stop_requested(world: &SimpleCommunicator, step: usize, n_steps: usize) -> bool {
    step < n_steps && crate::signals::stop_requested(world)
}

/// A record for this run's checkpoint, with the loop position and the
/// time series filled in.
pub fn loop_record(
    kind: &str,
    fingerprint: &Fingerprint,
    world: &SimpleCommunicator,
    (step, series_start): (usize, usize),
    t: f64,
    series: &TimeSeries,
) -> Record {
    let mut r = Record::new(kind, fingerprint.clone());
    r.put_ints("loop/step", vec![step as i64]);
    // A run started from another run's state has rows from that step on.
    r.put_ints("loop/series_start", vec![series_start as i64]);
    r.put_ints("loop/ranks", vec![i64::from(world.size())]);
    r.put_scalar("loop/time", t);
    let cols = series.columns().len();
    r.put("series", cols, series.rows().iter().flatten().copied().collect());
    r.put_text("series/columns", series.columns().join(","));
    r
}

/// Write `record` after step `step` and stop: the error that ends the run
/// with exit code 75 names the file to continue from.
pub fn write_and_stop(record: &Record, out_dir: &Path, step: usize, world: &SimpleCommunicator) -> Error {
    let path = checkpoint::step_path_for(out_dir, step);
    if let Err(e) = record.write(&path, world) {
        return Error::runtime(format!("writing {}: {}", path.display(), e.0));
    }
    Error::interrupted(format!(
        "stop requested; the state after step {step} is saved in {}: continue with --restart {}",
        path.display(),
        path.display()
    ))
}

/// Write the periodic checkpoint after step `step` and delete the one
/// `keep` checkpoints older, once the new one is complete; `(every, keep)`.
pub fn write_periodic(
    record: &Record,
    out_dir: &Path,
    step: usize,
    (every, keep): (usize, usize),
    world: &SimpleCommunicator,
) -> Result<()> {
    let path = checkpoint::step_path_for(out_dir, step);
    record
        .write(&path, world)
        .map_err(|e| Error::runtime(format!("writing {}: {}", path.display(), e.0)))?;
    if world.rank() == 0 && step > keep * every {
        let _ = std::fs::remove_file(checkpoint::step_path_for(out_dir, step - keep * every));
    }
    Ok(())
}

/// The loop position of a checkpoint: (steps done, the step its time
/// series starts after, time reached), with the time series' rows put back
/// into `series`.
pub fn resume_loop(res: &Resume, series: &mut TimeSeries, n_steps: usize) -> Result<(usize, usize, f64)> {
    resume_loop_of(&res.record, series, n_steps).map_err(|e| res.damaged(e))
}

fn resume_loop_of(
    r: &Record,
    series: &mut TimeSeries,
    n_steps: usize,
) -> std::result::Result<(usize, usize, f64), String> {
    let step = r.count("loop/step")?;
    if step == 0 || step >= n_steps {
        return Err(format!(
            "the checkpoint is after step {step}, the case runs {n_steps} steps; give a later time.t_end to continue"
        ));
    }
    let columns = r.text("series/columns")?;
    if columns != series.columns().join(",") {
        return Err("its time series has other columns than this case's".into());
    }
    let cols = series.columns().len();
    let flat = r.reals_any("series")?;
    // Checkpoints written before the key existed: the rows end at `step`.
    let series_start = match r.ints("loop/series_start") {
        Ok(_) => r.count("loop/series_start")?,
        Err(_) => step.saturating_sub(flat.len() / cols.max(1)),
    };
    if series_start > step {
        return Err(format!(
            "its time series starts after step {series_start}, beyond its step {step}"
        ));
    }
    let expected = (step - series_start) * cols;
    if flat.len() != expected {
        return Err(format!(
            "its time series has {} values, expected {expected}",
            flat.len()
        ));
    }
    // The rows' own step column must run from series_start + 1 to step.
    if columns.starts_with("step,") && expected > 0 {
        let (first, last) = (flat[0], flat[expected - cols]);
        if first != (series_start + 1) as f64 || last != step as f64 {
            return Err(format!(
                "its time series runs from step {first} to {last}, expected {} to {step}",
                series_start + 1
            ));
        }
    }
    series.restore_rows(flat.chunks(cols).map(<[f64]>::to_vec).collect());
    Ok((step, series_start, r.scalar("loop/time")?))
}

/// The field output of a run: created anew, or continued after the steps
/// a checkpoint names (on any rank count).
pub fn field_writer(
    out_dir: &Path,
    mesh: &LocalMesh,
    world: &SimpleCommunicator,
    resume: Option<&Resume>,
) -> Result<FieldWriter> {
    let Some(res) = resume else {
        return Ok(FieldWriter::create(out_dir, mesh, world)?);
    };
    let state = res.record.text("fields").map_err(|e| res.damaged(e))?;
    FieldWriter::resume(out_dir, mesh, world, state).map_err(|e| Error::input(e.0))
}

/// Named running totals of a runner (sums, maxima), saved and restored
/// together.
pub fn put_totals(r: &mut Record, totals: &[(&str, f64)]) {
    for (name, v) in totals {
        r.put_scalar(&format!("totals/{name}"), *v);
    }
}

pub fn total(r: &Record, name: &str) -> std::result::Result<f64, String> {
    r.scalar(&format!("totals/{name}"))
}

/// A `--restart` file: read, and checked against this run's kind, case
/// and mesh. Errors are input errors naming the file.
pub fn read(path: &Path, kind: &str, fingerprint: &Fingerprint) -> Result<Resume> {
    let record = Record::read(path).map_err(Error::input)?;
    record.check_origin(path, kind, fingerprint).map_err(Error::input)?;
    Ok(Resume {
        record,
        path: path.to_path_buf(),
    })
}

/// A `--start-from` file: read, and checked against this run's kind and
/// mesh only (the case may differ). Errors are input errors naming the file.
pub fn read_state(path: &Path, kind: &str, fingerprint: &Fingerprint) -> Result<Resume> {
    let record = Record::read(path).map_err(Error::input)?;
    record
        .check_kind_and_mesh(path, kind, &fingerprint.mesh)
        .map_err(|e| Error::input(format!("--start-from {e}")))?;
    Ok(Resume {
        record,
        path: path.to_path_buf(),
    })
}

/// A local vector of the set-up's layout (or an owned dof array: only
/// owned entries are read), one array of node rows per field: each rank
/// holds and writes its owned nodes' rows, and no rank a whole-mesh array
/// (reading puts the rows back by mesh id).
pub fn put_layout(r: &mut Record, name: &str, s: &Setup, local: &[f64]) {
    r.node_rows.get_or_insert_with(|| checkpoint::NodeRows::of(&s.mesh));
    for f in &s.layout.fields {
        r.put_node_rows(
            &format!("{name}/{}", f.name),
            f.ncomp,
            dense::owned_field(&s.mesh, f, local),
        );
    }
}

/// The local vector of the set-up's layout saved by [`put_layout`] (its
/// first `n_owned` entries are the owned dof array).
pub fn get_layout(res: &Resume, name: &str, s: &Setup) -> Result<Vec<f64>> {
    let dense: Vec<Vec<f64>> = s
        .layout
        .fields
        .iter()
        .map(|f| {
            let key = format!("{name}/{}", f.name);
            res.record.reals(&key, s.global_nodes * f.ncomp).map(<[f64]>::to_vec)
        })
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| res.damaged(e))?;
    Ok(dense::scatter_layout(&s.mesh, &s.layout, &dense))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::checkpoint::{Fingerprint, Record};

    /// A checkpoint after `step` whose series holds the rows of steps
    /// `rows` (columns step, time), with or without `loop/series_start`.
    fn record(step: usize, rows: std::ops::RangeInclusive<usize>, start: Option<usize>) -> Record {
        let fp = Fingerprint {
            case: String::new(),
            mesh: String::new(),
        };
        let mut r = Record::new("fsi", fp);
        r.put_ints("loop/step", vec![step as i64]);
        if let Some(s) = start {
            r.put_ints("loop/series_start", vec![s as i64]);
        }
        r.put_scalar("loop/time", step as f64);
        r.put("series", 2, rows.flat_map(|k| [k as f64, k as f64]).collect());
        r.put_text("series/columns", "step,time".into());
        r
    }

    #[test]
    fn a_run_started_from_another_state_continues_from_its_own_rows() {
        let series = || TimeSeries::new("timeseries.csv".into(), &["step", "time"], 0);
        let mut s = series();
        assert_eq!(resume_loop_of(&record(10, 1..=10, Some(0)), &mut s, 20).unwrap().1, 0);
        assert_eq!(s.rows().len(), 10);
        // Started from the state at step 7: rows 8 to 10.
        assert_eq!(
            resume_loop_of(&record(10, 8..=10, Some(7)), &mut series(), 20)
                .unwrap()
                .1,
            7
        );
        // Written before the key existed: the start follows from the rows.
        assert_eq!(
            resume_loop_of(&record(10, 8..=10, None), &mut series(), 20).unwrap().1,
            7
        );
        // Rows that do not end at the checkpoint's step, or too few for the start: refused.
        assert!(resume_loop_of(&record(10, 7..=9, None), &mut series(), 20).is_err());
        assert!(resume_loop_of(&record(10, 9..=10, Some(7)), &mut series(), 20).is_err());
    }
}
