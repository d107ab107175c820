//! `biofilm run` for fluid cases: steady or transient Navier–Stokes, with
//! forces, pressure probes and errors against exact solutions.

use super::restart::{self, Resume};
use super::{Output, Setup};
use crate::case::LoadedCase;
use crate::error::{Context, Result};
use crate::expr::Expr;
use crate::io::checkpoint::Record;
use crate::io::{FieldWriter, TimeSeries};
use crate::physics::fluid::{Fluid, StepReport};
use crate::{info, log};
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What is observed after each solve: forces and probe pressures.
struct Observation {
    force: Vec<f64>,
    pressures: Vec<f64>,
}

fn observe(lc: &LoadedCase, fluid: &mut Fluid) -> Result<Observation> {
    let fc = &lc.case.fluid;
    let force = if fc.force_tags.is_empty() {
        Vec::new()
    } else {
        fluid.force(&fc.force_tags)?
    };
    let mut pressures = Vec::new();
    for point in fc.pressure_probes.values() {
        pressures.push(fluid.pressure_at(point)?.0);
    }
    Ok(Observation { force, pressures })
}

fn write_fields(w: &mut FieldWriter, fluid: &Fluid, dim: usize) -> Result<()> {
    if fluid.moves() {
        w.write_geometry(&fluid.owned_coordinates())?;
    }
    let (u, p) = fluid.owned_values()?;
    w.write_step(fluid.time, &[("velocity", dim, &u), ("pressure", 1, &p)])?;
    Ok(())
}

/// Newton and Krylov counts over the steps, for the summary.
#[derive(Default)]
struct Totals {
    steps: usize,
    newton_max: usize,
    ksp_max: usize,
    ksp_sum: usize,
    ksp_solves: usize,
    /// The only step's solver history (steady runs).
    residuals: Vec<f64>,
    ksp: Vec<usize>,
}

impl Totals {
    fn add(&mut self, r: &StepReport) {
        self.steps += 1;
        self.newton_max = self.newton_max.max(r.newton_iterations);
        self.ksp_max = self.ksp_max.max(r.ksp_iterations.iter().copied().max().unwrap_or(0));
        self.ksp_sum += r.ksp_iterations.iter().sum::<usize>();
        self.ksp_solves += r.ksp_iterations.len();
        self.residuals.clone_from(&r.residuals);
        self.ksp.clone_from(&r.ksp_iterations);
    }

    fn named(&self) -> [(&'static str, f64); 5] {
        [
            ("steps", self.steps as f64),
            ("newton_max", self.newton_max as f64),
            ("ksp_max", self.ksp_max as f64),
            ("ksp_sum", self.ksp_sum as f64),
            ("ksp_solves", self.ksp_solves as f64),
        ]
    }

    fn restore(res: &Resume) -> Result<Totals> {
        let v = |name| restart::total(&res.record, name).map_err(|e| res.damaged(e));
        Ok(Totals {
            steps: v("steps")? as usize,
            newton_max: v("newton_max")? as usize,
            ksp_max: v("ksp_max")? as usize,
            ksp_sum: v("ksp_sum")? as usize,
            ksp_solves: v("ksp_solves")? as usize,
            ..Totals::default()
        })
    }
}

fn new_series(lc: &LoadedCase, dim: usize, rank: usize) -> TimeSeries {
    let fc = &lc.case.fluid;
    let mut columns: Vec<String> = ["step", "time", "newton_iterations", "ksp_iterations"]
        .iter()
        .map(|c| c.to_string())
        .collect();
    if !fc.force_tags.is_empty() {
        columns.extend(FORCE_NAMES[..dim].iter().map(|c| c.to_string()));
    }
    columns.extend(fc.pressure_probes.keys().map(|k| format!("p_{k}")));
    let refs: Vec<&str> = columns.iter().map(String::as_str).collect();
    TimeSeries::new(PathBuf::from("timeseries.csv"), &refs, rank)
}

const FORCE_NAMES: [&str; 3] = ["drag", "lift", "force_z"];

fn record(step: usize, fluid: &Fluid, r: &StepReport, o: &Observation, series: &mut TimeSeries) {
    let mut row = vec![
        step as f64,
        fluid.time,
        r.newton_iterations as f64,
        r.ksp_iterations.iter().sum::<usize>() as f64,
    ];
    row.extend(&o.force);
    row.extend(&o.pressures);
    series.push(row);
}

/// The checkpoint after step `step` (collective).
fn checkpoint(
    s: &Setup,
    world: &SimpleCommunicator,
    fluid: &Fluid,
    series: &TimeSeries,
    totals: &Totals,
    writer: Option<&FieldWriter>,
    step: usize,
) -> Result<Record> {
    let mut r = restart::loop_record("fluid", &s.fingerprint, world, step, fluid.time, series);
    restart::put_layout(&mut r, "state", s, world, &fluid.local_state()?);
    restart::put_totals(&mut r, &totals.named());
    if let Some(w) = writer {
        r.put_text("fields", w.state());
    }
    Ok(r)
}

/// Steps to `time.t_end` from step `first` (transient runs).
#[allow(clippy::too_many_arguments)]
fn time_loop(
    lc: &LoadedCase,
    s: &Setup,
    world: &SimpleCommunicator,
    out_dir: &Path,
    fluid: &mut Fluid,
    series: &mut TimeSeries,
    totals: &mut Totals,
    writer: &mut Option<FieldWriter>,
    first: usize,
) -> Result<Observation> {
    let time = &lc.case.time;
    let n_steps = (time.t_end / time.dt).round().max(1.0) as usize;
    let every = lc.case.output.every;
    let progress = log::Progress::new(n_steps);
    let mut last = observe(lc, fluid)?;
    for step in first + 1..=n_steps {
        let r = fluid.step()?;
        last = observe(lc, fluid)?;
        record(step, fluid, &r, &last, series);
        progress.step(
            step,
            &format!(
                "t={:.4e} Newton {} GMRES {:?}",
                fluid.time, r.newton_iterations, r.ksp_iterations
            ),
        );
        totals.add(&r);
        let output_now = step == n_steps || (every > 0 && step % every == 0);
        if let (Some(w), true) = (writer.as_mut(), output_now) {
            write_fields(w, fluid, s.mesh.dim)?;
        }
        if step % 100 == 0 {
            series.flush().context("writing timeseries.csv")?;
        }
        if restart::stop_requested(world, step, n_steps) {
            series.flush().context("writing timeseries.csv")?;
            let rec = checkpoint(s, world, fluid, series, totals, writer.as_ref(), step)?;
            return Err(restart::write_and_stop(&rec, out_dir, step, world));
        }
    }
    Ok(last)
}

pub(super) fn run(
    lc: &LoadedCase,
    s: &Setup,
    out: &mut Output,
    setup_seconds: f64,
    world: &SimpleCommunicator,
    resume: Option<&Resume>,
) -> Result<serde_json::Value> {
    let t_start = Instant::now();
    let rank = world.rank() as usize;
    let dim = s.mesh.dim;
    let time = &lc.case.time;
    let fc = &lc.case.fluid;
    let dt = (!time.steady).then_some(time.dt);
    let mut fluid = Fluid::new(lc, &s.mesh, s.layout.clone(), world, dt)?;
    let mut series = new_series(lc, dim, rank);
    let mut totals = Totals::default();
    let mut first = 0;
    if let Some(res) = resume {
        let n_steps = (time.t_end / time.dt).round().max(1.0) as usize;
        let (step, t) = restart::resume_loop(res, &mut series, n_steps)?;
        fluid.resume(&restart::get_layout(res, "state", s)?, t)?;
        totals = Totals::restore(res)?;
        first = step;
        info!("restart from {} after step {step} (t = {t:.6e})", res.path.display());
    }
    let out_dir = &out.open(lc)?;
    series.set_path(out_dir.join("timeseries.csv"));
    let mut writer = if lc.case.output.fields {
        Some(restart::field_writer(out_dir, &s.mesh, world, resume)?)
    } else {
        None
    };
    let t0 = Instant::now();
    let last = if dt.is_none() {
        let r = fluid.solve_steady()?;
        info!(
            "steady: {} Newton iterations, |R|: {}; GMRES iterations {:?}",
            r.newton_iterations,
            r.residuals
                .iter()
                .map(|v| format!("{v:.2e}"))
                .collect::<Vec<_>>()
                .join(" "),
            r.ksp_iterations
        );
        let last = observe(lc, &mut fluid)?;
        record(1, &fluid, &r, &last, &mut series);
        totals.add(&r);
        if let Some(w) = writer.as_mut() {
            write_fields(w, &fluid, dim)?;
        }
        last
    } else {
        time_loop(
            lc,
            s,
            world,
            out_dir,
            &mut fluid,
            &mut series,
            &mut totals,
            &mut writer,
            first,
        )?
    };
    let solve_seconds = t0.elapsed().as_secs_f64();
    series.flush().context("writing timeseries.csv")?;
    let force_names = FORCE_NAMES;
    let mut summary = json!({
        "case": lc.file(),
        "problem": "fluid",
        "dim": dim,
        "ranks": world.size(),
        "cells": s.global_cells,
        "nodes": s.global_nodes,
        "dofs": s.layout.n_global,
        "steps": totals.steps,
        "final_time": fluid.time,
        "newton_iterations_max": totals.newton_max,
        "ksp_iterations_max": totals.ksp_max,
        "ksp_iterations_mean": totals.ksp_sum as f64 / totals.ksp_solves.max(1) as f64,
        "solver": fluid.ksp_description()?,
    });
    if totals.steps == 1 {
        summary["newton_residuals"] = json!(totals.residuals);
        summary["ksp_iterations"] = json!(totals.ksp);
    }
    if !last.force.is_empty() {
        for (i, name) in force_names[..dim].iter().enumerate() {
            summary[*name] = json!(last.force[i]);
        }
        if fc.force_coefficient_scale > 0.0 {
            summary["c_d"] = json!(fc.force_coefficient_scale * last.force[0]);
            summary["c_l"] = json!(fc.force_coefficient_scale * last.force[1]);
        }
    }
    for (name, point) in &fc.pressure_probes {
        let (p, distance) = fluid.pressure_at(point)?;
        summary[format!("p_{name}")] = json!(p);
        summary[format!("probe_distance_{name}")] = json!(distance);
    }
    if let [a, b] = &fc.pressure_difference[..] {
        let delta =
            summary[format!("p_{a}")].as_f64().unwrap_or(0.0) - summary[format!("p_{b}")].as_f64().unwrap_or(0.0);
        summary["delta_p"] = json!(delta);
    }
    if let Some(v) = &lc.case.verification {
        if !v.exact_velocity.is_empty() {
            let exact_u: Vec<Expr> = v
                .exact_velocity
                .iter()
                .enumerate()
                .map(|(i, e)| lc.expr(&format!("verification.exact_velocity[{i}]"), e))
                .collect::<std::result::Result<_, _>>()?;
            let exact_p = match &v.exact_pressure {
                Some(e) => Some(lc.expr("verification.exact_pressure", e)?),
                None => None,
            };
            let (eu, ep) = fluid.errors(&exact_u, exact_p.as_ref())?;
            summary["velocity_l2_error"] = json!(eu);
            if exact_p.is_some() {
                summary["pressure_l2_error"] = json!(ep);
            }
            summary["velocity_max_nodal_error"] = json!(fluid.max_nodal_velocity_error(&exact_u)?);
            info!("velocity L2 error {eu:.4e}, pressure L2 error {ep:.4e}");
        }
    }
    if lc.case.verification.as_ref().is_some_and(|v| v.check_jacobian) {
        let errors = fluid.jacobian_blocks(&lc.case)?;
        super::report_jacobian_blocks(&mut summary, &errors);
    }
    for key in ["drag", "lift", "c_d", "c_l", "delta_p"] {
        if let Some(v) = summary[key].as_f64() {
            info!("{key} = {v:.8}");
        }
    }
    summary["wall_time"] =
        json!({ "setup": setup_seconds, "solve": solve_seconds, "total": t_start.elapsed().as_secs_f64() });
    Ok(summary)
}
