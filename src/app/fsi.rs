//! `biofilm run` for FSI cases, steady or transient: forces on the body,
//! structure displacements at probes, interface stresses.

use super::restart::{self, Resume};
use super::{Output, Setup};
use crate::case::LoadedCase;
use crate::coupling::fsi::{Fsi, FsiSnapshot, JacobianInputs};
use crate::error::Context;
use crate::error::Result;
use crate::info;
use crate::io::checkpoint::Record;
use crate::io::{FieldWriter, TimeSeries};
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

pub(super) fn run(
    lc: &LoadedCase,
    s: &Setup,
    out: &mut Output,
    setup_seconds: f64,
    world: &SimpleCommunicator,
    resume: Option<&Resume>,
) -> Result<serde_json::Value> {
    let t_start = Instant::now();
    let dim = s.mesh.dim;
    let mut fsi = Fsi::new(lc, &s.mesh, s.layout.clone(), world)?;
    let mut series = TimeSeries::new(PathBuf::from("timeseries.csv"), &[], world.rank() as usize);
    let mut totals = Totals::default();
    let mut first = 0;
    if !lc.case.time.steady {
        series = new_series(lc, world.rank() as usize);
        if let Some(res) = resume {
            first = resume_run(s, &mut fsi, &mut series, &mut totals, res, lc)?;
        }
    }
    let out_dir = &out.open(lc)?;
    let t0 = Instant::now();
    let mut periodic_summary = serde_json::Map::new();
    let r = if lc.case.time.steady {
        let r = fsi.solve_steady()?;
        info!(
            "steady FSI: {} Newton iterations, |R|: {}",
            r.newton_iterations,
            r.residuals
                .iter()
                .map(|v| format!("{v:.2e}"))
                .collect::<Vec<_>>()
                .join(" ")
        );
        r
    } else {
        series.set_path(out_dir.join("timeseries.csv"));
        let stepper = Stepper { lc, s, world, out_dir };
        let (r, periodic) = run_transient(&stepper, &mut fsi, series, totals, first)?;
        periodic_summary = periodic;
        r
    };
    let solve_seconds = t0.elapsed().as_secs_f64();
    let mut summary = json!({
        "case": lc.file(),
        "problem": "fsi",
        "dim": dim,
        "ranks": world.size(),
        "cells": s.global_cells,
        "nodes": s.global_nodes,
        "dofs": s.layout.n_global,
        "final_time": fsi.time,
        "newton_iterations_max": r.newton_iterations,
        "step_cuts": r.cuts,
        "newton_residuals": r.residuals,
        "ksp_iterations": r.ksp_iterations,
        "solver": fsi.ksp_description()?,
    });
    for (k, v) in periodic_summary {
        summary[k] = v;
    }
    if lc.case.verification.as_ref().is_some_and(|v| v.check_jacobian) {
        let errors = fsi.jacobian_blocks(&lc.case)?;
        super::report_jacobian_blocks(&mut summary, &errors);
    }
    let fc = &lc.case.fluid;
    if !fc.force_tags.is_empty() {
        let f = fsi.force(&fc.force_tags)?;
        for (i, name) in ["drag", "lift", "force_z"][..dim].iter().enumerate() {
            summary[*name] = json!(f[i]);
            info!("{name} = {:.8}", f[i]);
        }
    }
    let names = ["ux", "uy", "uz"];
    for (name, point) in &lc.case.fsi.probes {
        let (value, distance) = fsi.displacement_at(point)?;
        for (i, v) in value.iter().enumerate() {
            summary[format!("{}_{name}", names[i])] = json!(v);
        }
        summary[format!("probe_distance_{name}")] = json!(distance);
        info!("probe {name}: displacement {value:?} (node {distance:.2e} m away)");
    }
    let stress = fsi.interface_stress(&lc.case.mesh.interface)?;
    summary["interface_max_abs_normal_stress"] = json!(stress.max_abs_normal);
    summary["interface_max_shear_stress"] = json!(stress.max_shear);
    summary["interface_area"] = json!(stress.area);
    summary["interface_force"] = json!(stress.force);
    info!(
        "interface: area {:.4e}, largest |σ| {:.4e} Pa, largest τ {:.4e} Pa",
        stress.area, stress.max_abs_normal, stress.max_shear
    );
    if lc.case.output.fields {
        let (d, u, p) = fsi.owned_values()?;
        let mut w = FieldWriter::create(out_dir, &s.mesh, world)?;
        let moved: Vec<f64> = (0..d.len()).map(|k| s.mesh.coords[k] + d[k]).collect();
        w.write_geometry(&moved)?;
        w.write_step(
            0.0,
            &[("displacement", dim, &d), ("velocity", dim, &u), ("pressure", 1, &p)],
        )?;
    }
    summary["peak_memory_mib_per_rank"] = json!(super::peak_memory_mib(world));
    summary["wall_time"] =
        json!({ "setup": setup_seconds, "solve": solve_seconds, "total": t_start.elapsed().as_secs_f64() });
    Ok(summary)
}

/// The first SERIES_COUNTERS columns of the time series count work; the
/// rest are analysed for periodicity.
const SERIES_COUNTERS: usize = 11;

fn new_series(lc: &LoadedCase, rank: usize) -> TimeSeries {
    let dim = lc.dim();
    let mut columns: Vec<String> = [
        "step",
        "time",
        "newton_iterations",
        "step_cuts",
        "factorisations",
        "jacobians",
        "ksp_iterations",
        "step_seconds",
        "residual_seconds",
        "jacobian_seconds",
        "solve_seconds",
    ]
    .iter()
    .map(|c| c.to_string())
    .collect();
    if !lc.case.fluid.force_tags.is_empty() {
        columns.extend(["drag", "lift", "force_z"][..dim].iter().map(|c| c.to_string()));
    }
    for p in lc.case.fsi.probes.keys() {
        columns.extend(["ux", "uy", "uz"][..dim].iter().map(|c| format!("{c}_{p}")));
    }
    let refs: Vec<&str> = columns.iter().map(String::as_str).collect();
    TimeSeries::new(PathBuf::from("timeseries.csv"), &refs, rank)
}

/// Sums and extremes over the steps, and the last step's solver history.
#[derive(Default)]
struct Totals {
    newton_max: usize,
    cuts: usize,
    factorisations: usize,
    jacobians: usize,
    krylov: usize,
    last_residuals: Vec<f64>,
    last_ksp: Vec<usize>,
}

impl Totals {
    fn add(&mut self, r: &crate::coupling::fsi::StepReport) {
        self.newton_max = self.newton_max.max(r.newton_iterations);
        self.cuts += r.cuts;
        self.factorisations += r.factorisations;
        self.jacobians += r.jacobians;
        self.krylov += r.ksp_iterations.iter().sum::<usize>();
        self.last_residuals.clone_from(&r.residuals);
        self.last_ksp.clone_from(&r.ksp_iterations);
    }
}

/// What a transient run needs besides its solver.
struct Stepper<'a> {
    lc: &'a LoadedCase,
    s: &'a Setup,
    world: &'a SimpleCommunicator,
    out_dir: &'a Path,
}

/// The checkpoint after step `step` (collective).
fn checkpoint(st: &Stepper, fsi: &Fsi, series: &TimeSeries, totals: &Totals, step: usize) -> Result<Record> {
    let snap = fsi.snapshot()?;
    let mut r = restart::loop_record("fsi", &st.s.fingerprint, st.world, step, snap.time, series);
    restart::put_layout(&mut r, "state", st.s, st.world, &snap.state);
    restart::put_layout(&mut r, "node_velocity", st.s, st.world, &snap.velocity);
    if let Some((before, dt)) = &snap.previous {
        restart::put_layout(&mut r, "previous", st.s, st.world, before);
        r.put_scalar("previous_dt", *dt);
    }
    r.put_ints("refactor", vec![i64::from(snap.refactor)]);
    r.put_scalar("factored_dt", snap.factored_dt);
    if let Some(j) = &snap.factored_at {
        restart::put_layout(&mut r, "jacobian/iterate", st.s, st.world, &j.iterate);
        restart::put_layout(&mut r, "jacobian/old", st.s, st.world, &j.old);
        r.put_scalar("jacobian/dt", j.dt);
    }
    restart::put_totals(
        &mut r,
        &[
            ("newton_max", totals.newton_max as f64),
            ("cuts", totals.cuts as f64),
            ("factorisations", totals.factorisations as f64),
            ("jacobians", totals.jacobians as f64),
            ("krylov", totals.krylov as f64),
        ],
    );
    r.put("last_residuals", 1, totals.last_residuals.clone());
    r.put_ints("last_ksp", totals.last_ksp.iter().map(|&k| k as i64).collect());
    Ok(r)
}

/// Put the solver, the rows and the totals of `res` back; the steps done.
fn resume_run(
    s: &Setup,
    fsi: &mut Fsi,
    series: &mut TimeSeries,
    totals: &mut Totals,
    res: &Resume,
    lc: &LoadedCase,
) -> Result<usize> {
    let time = &lc.case.time;
    let n_steps = (time.t_end / time.dt).round().max(1.0) as usize;
    let (step, t) = restart::resume_loop(res, series, n_steps)?;
    let r = &res.record;
    let bad = |e: String| res.damaged(e);
    let previous = match r.scalar("previous_dt") {
        Ok(dt) => Some((restart::get_layout(res, "previous", s)?, dt)),
        Err(_) => None,
    };
    let factored_at = match r.scalar("jacobian/dt") {
        Ok(dt) => Some(JacobianInputs {
            iterate: restart::get_layout(res, "jacobian/iterate", s)?,
            old: restart::get_layout(res, "jacobian/old", s)?,
            dt,
        }),
        Err(_) => None,
    };
    fsi.resume(FsiSnapshot {
        state: restart::get_layout(res, "state", s)?,
        velocity: restart::get_layout(res, "node_velocity", s)?,
        previous,
        time: t,
        refactor: r.count("refactor").map_err(bad)? != 0,
        factored_dt: r.scalar("factored_dt").map_err(bad)?,
        factored_at,
    })?;
    let v = |name| restart::total(r, name).map_err(bad);
    *totals = Totals {
        newton_max: v("newton_max")? as usize,
        cuts: v("cuts")? as usize,
        factorisations: v("factorisations")? as usize,
        jacobians: v("jacobians")? as usize,
        krylov: v("krylov")? as usize,
        last_residuals: r.reals_any("last_residuals").map_err(bad)?.to_vec(),
        last_ksp: r
            .ints("last_ksp")
            .map_err(bad)?
            .iter()
            .map(|&k| k.max(0) as usize)
            .collect(),
    };
    info!("restart from {} after step {step} (t = {t:.6e})", res.path.display());
    Ok(step)
}

/// Time steps to `time.t_end`, from step `first`; one row per step in
/// timeseries.csv (Newton iterations, forces, probe displacements).
/// Returns the last step's report with the largest Newton iteration count
/// of all steps, and the periodic analysis of every monitored quantity
/// that has settled into periods.
fn run_transient(
    st: &Stepper,
    fsi: &mut Fsi,
    mut series: TimeSeries,
    mut totals: Totals,
    first: usize,
) -> Result<(
    crate::coupling::fsi::StepReport,
    serde_json::Map<String, serde_json::Value>,
)> {
    let lc = st.lc;
    let time = &lc.case.time;
    let n_steps = (time.t_end / time.dt).round().max(1.0) as usize;
    let probes: Vec<(String, Vec<f64>)> = lc.case.fsi.probes.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    let forces = &lc.case.fluid.force_tags;
    let progress = crate::log::Progress::new(n_steps);
    for step in first + 1..=n_steps {
        let t0 = std::time::Instant::now();
        let r = fsi.step_recovering(time.cut_factor, time.smallest_dt())?;
        let seconds = t0.elapsed().as_secs_f64();
        totals.add(&r);
        let mut row = vec![
            step as f64,
            fsi.time,
            r.newton_iterations as f64,
            r.cuts as f64,
            r.factorisations as f64,
            r.jacobians as f64,
            r.ksp_iterations.iter().sum::<usize>() as f64,
            seconds,
            r.residual_seconds,
            r.jacobian_seconds,
            r.solve_seconds,
        ];
        if !forces.is_empty() {
            row.extend(fsi.force(forces)?);
        }
        for (_, point) in &probes {
            row.extend(fsi.displacement_at(point)?.0);
        }
        series.push(row);
        progress.step(step, &format!("t={:.4e} Newton {}", fsi.time, r.newton_iterations));
        if step % 50 == 0 {
            series.flush().context("writing timeseries.csv")?;
        }
        if restart::stop_requested(st.world, step, n_steps) {
            series.flush().context("writing timeseries.csv")?;
            let record = checkpoint(st, fsi, &series, &totals, step)?;
            return Err(restart::write_and_stop(&record, st.out_dir, step, st.world));
        }
    }
    series.flush().context("writing timeseries.csv")?;
    let last = crate::coupling::fsi::StepReport {
        newton_iterations: totals.newton_max,
        cuts: totals.cuts,
        residuals: totals.last_residuals.clone(),
        ksp_iterations: totals.last_ksp.clone(),
        ..Default::default()
    };
    Ok((last, periodic_summary(lc, &series, &totals)))
}

/// Work counters, the median step time over the second half of the run,
/// and the periodic state of every monitored column that has settled.
fn periodic_summary(
    lc: &LoadedCase,
    series: &TimeSeries,
    totals: &Totals,
) -> serde_json::Map<String, serde_json::Value> {
    let rows = series.rows();
    let mut periodic = serde_json::Map::new();
    // Wall time per step (rank 0), median over the second half of the run.
    let mut late: Vec<f64> = rows[rows.len() / 2..].iter().map(|r| r[7]).collect();
    late.sort_by(f64::total_cmp);
    periodic.insert("step_seconds_median_second_half".into(), json!(late[late.len() / 2]));
    periodic.insert("factorisations".into(), json!(totals.factorisations));
    periodic.insert("jacobians".into(), json!(totals.jacobians));
    periodic.insert("ksp_iterations_total".into(), json!(totals.krylov));
    let t: Vec<f64> = rows.iter().map(|r| r[1]).collect();
    for (c, name) in series.columns().iter().enumerate().skip(SERIES_COUNTERS) {
        let y: Vec<f64> = rows.iter().map(|r| r[c]).collect();
        let analysis = crate::coupling::periodic::analyse(&t, &y, lc.case.fsi.periods);
        // Reported when the periods agree to 5 % (a settled oscillation).
        if let Some(p) = analysis.filter(|p| p.is_settled(0.05)) {
            periodic.insert(format!("{name}_mean"), json!(p.mean));
            periodic.insert(format!("{name}_amplitude"), json!(p.amplitude));
            periodic.insert(format!("{name}_frequency"), json!(p.frequency));
            periodic.insert(format!("{name}_period_variation"), json!(p.variation));
            info!(
                "{name}: mean {:.6e}, amplitude {:.6e}, frequency {:.4} Hz over {} periods (variation {:.2e})",
                p.mean, p.amplitude, p.frequency, p.periods, p.variation
            );
        }
    }
    periodic
}
