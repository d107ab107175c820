//! `biofilm run` for solids: quasi-static load steps with probes, or
//! elastodynamics with the energy per step.

use super::restart::{self, Resume};
use super::{Output, Setup};
use crate::case::LoadedCase;
use crate::error::{Context, Error, Result};
use crate::io::{FieldWriter, TimeSeries};
use crate::physics::solid::Solid;
use crate::{info, log};
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use serde_json::json;
use std::path::Path;
use std::time::Instant;

/// A quasi-static solid solve: load increments, Newton, probes.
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
    let mut solid = Solid::new(lc, &s.mesh, s.layout.clone(), world)?;
    if !lc.case.time.steady {
        return run_dynamic(lc, s, out, setup_seconds, world, solid, resume);
    }
    let out_dir = &out.open(lc)?;
    let steps = lc.case.solid.load_steps.unwrap_or(1).max(1);
    let t0 = Instant::now();
    let report = solid.solve_static(steps)?;
    let solve_seconds = t0.elapsed().as_secs_f64();
    for st in &report {
        info!(
            "load {:.3}: {} Newton iterations, |R|: {}",
            st.factor,
            st.solve.newton_iterations,
            st.solve
                .residuals
                .iter()
                .map(|r| format!("{r:.2e}"))
                .collect::<Vec<_>>()
                .join(" ")
        );
    }
    let columns = ["load_step", "factor", "newton_iterations", "ksp_iterations"];
    let mut series = TimeSeries::new(out_dir.join("timeseries.csv"), &columns, rank);
    for (i, st) in report.iter().enumerate() {
        series.push(vec![
            (i + 1) as f64,
            st.factor,
            st.solve.newton_iterations as f64,
            st.solve.ksp_total() as f64,
        ]);
    }
    series.flush().context("writing timeseries.csv")?;
    if lc.case.output.fields {
        let mut w = FieldWriter::create(out_dir, &s.mesh, world)?;
        let d = solid.owned_node_values()?;
        w.write_step(1.0, &[("displacement", s.mesh.dim, &d)])?;
    }
    let mut summary = json!({
        "case": lc.file(),
        "problem": "solid",
        "dim": s.mesh.dim,
        "ranks": world.size(),
        "cells": s.global_cells,
        "nodes": s.global_nodes,
        "dofs": s.layout.n_global,
        "load_steps": steps,
        "newton_iterations_max": report.iter().map(|r| r.solve.newton_iterations).max().unwrap_or(0),
        "newton_residuals": report.iter().map(|r| r.solve.residuals.clone()).collect::<Vec<_>>(),
        "ksp_iterations_total": report.iter().map(|r| r.solve.ksp_total()).sum::<usize>(),
        "solver": solid.ksp_description()?,
    });
    if lc.case.verification.as_ref().is_some_and(|v| v.check_jacobian) {
        let errors = solid.jacobian_blocks(&lc.case)?;
        super::report_jacobian_blocks(&mut summary, &errors);
    }
    let names = ["ux", "uy", "uz"];
    for (name, point) in &lc.case.solid.probes {
        let (value, distance) = solid.probe(point)?;
        for (i, v) in value.iter().enumerate() {
            summary[format!("{}_{name}", names[i])] = json!(v);
        }
        summary[format!("probe_distance_{name}")] = json!(distance);
        info!("probe {name}: displacement {value:?} (node {distance:.2e} m away)");
    }
    summary["wall_time"] =
        json!({ "setup": setup_seconds, "solve": solve_seconds, "total": t_start.elapsed().as_secs_f64() });
    Ok(summary)
}

/// Elastodynamics: one-step-θ from the initial velocity; energy per step.
fn run_dynamic(
    lc: &LoadedCase,
    s: &Setup,
    out: &mut Output,
    setup_seconds: f64,
    world: &SimpleCommunicator,
    mut solid: Solid,
    resume: Option<&Resume>,
) -> Result<serde_json::Value> {
    let t_start = Instant::now();
    let rank = world.rank() as usize;
    let dim = s.mesh.dim;
    let time = &lc.case.time;
    let v0: Vec<crate::expr::Expr> = if lc.case.solid.initial_velocity.is_empty() {
        vec![crate::expr::Expr::constant(0.0); dim]
    } else if lc.case.solid.initial_velocity.len() == dim {
        lc.case
            .solid
            .initial_velocity
            .iter()
            .enumerate()
            .map(|(i, v)| lc.expr(&format!("solid.initial_velocity[{i}]"), v))
            .collect::<std::result::Result<_, _>>()?
    } else {
        return Err(Error::input(format!(
            "{}: solid.initial_velocity: give {dim} components",
            lc.file()
        )));
    };
    solid.start_dynamics(time.dt, time.theta, &v0)?;
    let n_steps = (time.t_end / time.dt).round().max(1.0) as usize;
    let probes: Vec<(String, Vec<f64>)> = lc
        .case
        .solid
        .probes
        .iter()
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    let names = ["ux", "uy", "uz"];
    let mut columns: Vec<String> = [
        "step",
        "time",
        "newton_iterations",
        "ksp_iterations",
        "kinetic",
        "strain",
        "energy",
    ]
    .iter()
    .map(|c| c.to_string())
    .collect();
    for (p, _) in &probes {
        for n in names.iter().take(dim) {
            columns.push(format!("{n}_{p}"));
        }
    }
    let refs: Vec<&str> = columns.iter().map(String::as_str).collect();
    let mut series = TimeSeries::new(Path::new("timeseries.csv").to_path_buf(), &refs, rank);
    let (k0, w0) = solid.energy()?;
    let mut e0 = k0 + w0;
    let (mut drift, mut newton_max, mut t) = (0.0f64, 0usize, 0.0);
    let mut first = 0;
    if let Some(res) = resume {
        let (step, time_reached) = restart::resume_loop(res, &mut series, n_steps)?;
        let get = |name: &str| restart::get_layout(res, name, s).map(|v| v[..s.layout.n_owned].to_vec());
        solid.resume_dynamics(&[get("displacement")?, get("velocity")?, get("residual")?])?;
        let v = |name| restart::total(&res.record, name).map_err(|e| res.damaged(e));
        (e0, drift, newton_max) = (v("energy_initial")?, v("drift")?, v("newton_max")? as usize);
        (first, t) = (step, time_reached);
        info!("restart from {} after step {step} (t = {t:.6e})", res.path.display());
    }
    let out_dir = &out.open(lc)?;
    series.set_path(out_dir.join("timeseries.csv"));
    let progress = log::Progress::new(n_steps);
    for step in first + 1..=n_steps {
        let r = solid.step_dynamic()?;
        t += time.dt;
        newton_max = newton_max.max(r.solve.newton_iterations);
        let (k, w) = solid.energy()?;
        if e0 > 0.0 {
            drift = drift.max(((k + w) - e0).abs() / e0);
        }
        let mut row = vec![
            step as f64,
            t,
            r.solve.newton_iterations as f64,
            r.solve.ksp_total() as f64,
            k,
            w,
            k + w,
        ];
        for (_, point) in &probes {
            row.extend(solid.probe(point)?.0);
        }
        series.push(row);
        progress.step(step, &format!("t={t:.4e} energy {:.6e}", k + w));
        if step % 100 == 0 {
            series.flush().context("writing timeseries.csv")?;
        }
        if restart::stop_requested(world, step, n_steps) {
            series.flush().context("writing timeseries.csv")?;
            let mut rec = restart::loop_record("solid", &s.fingerprint, world, step, t, &series);
            let [u, v, r] = solid.dynamic_state()?;
            restart::put_layout(&mut rec, "displacement", s, world, &u);
            restart::put_layout(&mut rec, "velocity", s, world, &v);
            restart::put_layout(&mut rec, "residual", s, world, &r);
            restart::put_totals(
                &mut rec,
                &[
                    ("energy_initial", e0),
                    ("drift", drift),
                    ("newton_max", newton_max as f64),
                ],
            );
            return Err(restart::write_and_stop(&rec, out_dir, step, world));
        }
    }
    series.flush().context("writing timeseries.csv")?;
    let (k1, w1) = solid.energy()?;
    if lc.case.output.fields {
        let mut w = FieldWriter::create(out_dir, &s.mesh, world)?;
        let d = solid.owned_node_values()?;
        w.write_step(t, &[("displacement", dim, &d)])?;
    }
    let mut summary = json!({
        "case": lc.file(),
        "problem": "solid",
        "dim": dim,
        "ranks": world.size(),
        "cells": s.global_cells,
        "dofs": s.layout.n_global,
        "steps": n_steps,
        "theta": time.theta,
        "final_time": t,
        "newton_iterations_max": newton_max,
        "energy_initial": e0,
        "energy_final": k1 + w1,
        "energy_max_rel_drift": drift,
        "solver": solid.ksp_description()?,
    });
    for (name, point) in &probes {
        let (value, _) = solid.probe(point)?;
        for (i, v) in value.iter().enumerate() {
            summary[format!("{}_{name}", names[i])] = json!(v);
        }
    }
    info!(
        "energy: initial {e0:.6e}, final {:.6e}, largest relative drift {drift:.3e}",
        k1 + w1
    );
    if lc.case.verification.as_ref().is_some_and(|v| v.check_jacobian) {
        let errors = solid.jacobian_blocks(&lc.case)?;
        super::report_jacobian_blocks(&mut summary, &errors);
    }
    summary["wall_time"] = json!({ "setup": setup_seconds, "total": t_start.elapsed().as_secs_f64() });
    Ok(summary)
}
