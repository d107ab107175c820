//! `biofilm run` for fluid cases: steady or transient Navier–Stokes, with
//! forces, pressure probes and errors against exact solutions.

use super::{write_resolved, Setup};
use crate::case::LoadedCase;
use crate::error::{Context, Result};
use crate::expr::Expr;
use crate::io::{FieldWriter, TimeSeries};
use crate::physics::fluid::{Fluid, StepReport};
use crate::{info, log};
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use serde_json::json;
use std::path::Path;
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

pub(super) fn run(
    lc: &LoadedCase,
    s: &Setup,
    out_dir: &Path,
    setup_seconds: f64,
    world: &SimpleCommunicator,
) -> Result<serde_json::Value> {
    let t_start = Instant::now();
    let rank = world.rank() as usize;
    let dim = s.mesh.dim;
    write_resolved(lc, out_dir, rank)?;
    let time = &lc.case.time;
    let fc = &lc.case.fluid;
    let dt = (!time.steady).then_some(time.dt);
    let mut fluid = Fluid::new(lc, &s.mesh, s.layout.clone(), world, dt)?;
    let force_names = ["drag", "lift", "force_z"];
    let mut columns: Vec<String> = ["step", "time", "newton_iterations", "ksp_iterations"]
        .iter()
        .map(|c| c.to_string())
        .collect();
    if !fc.force_tags.is_empty() {
        columns.extend(force_names[..dim].iter().map(|c| c.to_string()));
    }
    columns.extend(fc.pressure_probes.keys().map(|k| format!("p_{k}")));
    let refs: Vec<&str> = columns.iter().map(String::as_str).collect();
    let mut series = TimeSeries::new(out_dir.join("timeseries.csv"), &refs, rank);
    let mut writer = if lc.case.output.fields {
        Some(FieldWriter::create(out_dir, &s.mesh, world)?)
    } else {
        None
    };
    let t0 = Instant::now();
    let mut reports: Vec<StepReport> = Vec::new();
    let mut last = observe(lc, &mut fluid)?;
    let record = |step: usize, fluid: &Fluid, r: &StepReport, o: &Observation, series: &mut TimeSeries| {
        let mut row = vec![
            step as f64,
            fluid.time,
            r.newton_iterations as f64,
            r.ksp_iterations.iter().sum::<usize>() as f64,
        ];
        row.extend(&o.force);
        row.extend(&o.pressures);
        series.push(row);
    };
    if dt.is_none() {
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
        last = observe(lc, &mut fluid)?;
        record(1, &fluid, &r, &last, &mut series);
        reports.push(r);
        if let Some(w) = writer.as_mut() {
            write_fields(w, &fluid, dim)?;
        }
    } else {
        let n_steps = (time.t_end / time.dt).round().max(1.0) as usize;
        let every = lc.case.output.every;
        let progress = log::Progress::new(n_steps);
        for step in 1..=n_steps {
            let r = fluid.step()?;
            last = observe(lc, &mut fluid)?;
            record(step, &fluid, &r, &last, &mut series);
            progress.step(
                step,
                &format!(
                    "t={:.4e} Newton {} GMRES {:?}",
                    fluid.time, r.newton_iterations, r.ksp_iterations
                ),
            );
            reports.push(r);
            let output_now = step == n_steps || (every > 0 && step % every == 0);
            if let (Some(w), true) = (writer.as_mut(), output_now) {
                write_fields(w, &fluid, dim)?;
            }
            if step % 100 == 0 {
                series.flush().context("writing timeseries.csv")?;
            }
        }
    }
    let solve_seconds = t0.elapsed().as_secs_f64();
    series.flush().context("writing timeseries.csv")?;
    let ksp_all: Vec<usize> = reports.iter().flat_map(|r| r.ksp_iterations.iter().copied()).collect();
    let mut summary = json!({
        "case": lc.file(),
        "problem": "fluid",
        "dim": dim,
        "ranks": world.size(),
        "cells": s.global_cells,
        "nodes": s.global_nodes,
        "dofs": s.layout.n_global,
        "steps": reports.len(),
        "final_time": fluid.time,
        "newton_iterations_max": reports.iter().map(|r| r.newton_iterations).max().unwrap_or(0),
        "ksp_iterations_max": ksp_all.iter().copied().max().unwrap_or(0),
        "ksp_iterations_mean": ksp_all.iter().sum::<usize>() as f64 / ksp_all.len().max(1) as f64,
        "solver": fluid.ksp_description()?,
    });
    if reports.len() == 1 {
        summary["newton_residuals"] = json!(reports[0].residuals);
        summary["ksp_iterations"] = json!(reports[0].ksp_iterations);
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
    for key in ["drag", "lift", "c_d", "c_l", "delta_p"] {
        if let Some(v) = summary[key].as_f64() {
            info!("{key} = {v:.8}");
        }
    }
    summary["wall_time"] =
        json!({ "setup": setup_seconds, "solve": solve_seconds, "total": t_start.elapsed().as_secs_f64() });
    Ok(summary)
}
