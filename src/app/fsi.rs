//! `biofilm run` for FSI cases, steady or transient: forces on the body,
//! structure displacements at probes, interface stresses.

use super::{write_resolved, Setup};
use crate::case::LoadedCase;
use crate::error::Context;
use crate::error::Result;
use crate::info;
use crate::io::{FieldWriter, TimeSeries};
use crate::physics::fsi::Fsi;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use serde_json::json;
use std::path::Path;
use std::time::Instant;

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
    let mut fsi = Fsi::new(lc, &s.mesh, s.layout.clone(), world)?;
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
        let (r, periodic) = run_transient(lc, &mut fsi, out_dir, rank)?;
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
        let e = fsi.jacobian_check()?;
        info!("monolithic Jacobian vs finite differences: largest relative difference {e:.3e}");
        summary["jacobian_fd_max_rel_error"] = json!(e);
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

/// Time steps to `time.t_end`; one row per step in timeseries.csv (Newton
/// iterations, forces, probe displacements). Returns the last step's report
/// with the largest Newton iteration count of all steps, and the periodic
/// analysis of every monitored quantity that has settled into periods.
fn run_transient(
    lc: &LoadedCase,
    fsi: &mut Fsi,
    out_dir: &Path,
    rank: usize,
) -> Result<(
    crate::physics::fsi::StepReport,
    serde_json::Map<String, serde_json::Value>,
)> {
    let time = &lc.case.time;
    let dim = lc.dim();
    let n_steps = (time.t_end / time.dt).round().max(1.0) as usize;
    let probes: Vec<(String, Vec<f64>)> = lc.case.fsi.probes.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    let forces = &lc.case.fluid.force_tags;
    // The first SERIES_COUNTERS columns count work; the rest are analysed for periodicity.
    const SERIES_COUNTERS: usize = 11;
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
    if !forces.is_empty() {
        columns.extend(["drag", "lift", "force_z"][..dim].iter().map(|c| c.to_string()));
    }
    for (p, _) in &probes {
        columns.extend(["ux", "uy", "uz"][..dim].iter().map(|c| format!("{c}_{p}")));
    }
    let refs: Vec<&str> = columns.iter().map(String::as_str).collect();
    let mut series = TimeSeries::new(out_dir.join("timeseries.csv"), &refs, rank);
    let progress = crate::log::Progress::new(n_steps);
    let mut last: crate::physics::fsi::StepReport = Default::default();
    let mut history: Vec<Vec<f64>> = Vec::new();
    let (mut most, mut cuts, mut factorisations, mut jacobians, mut krylov) = (0, 0, 0, 0, 0);
    let mut step_seconds = Vec::with_capacity(n_steps);
    for step in 1..=n_steps {
        let t0 = std::time::Instant::now();
        let r = fsi.step_recovering(lc.case.time.cut_factor, lc.case.time.smallest_dt())?;
        let seconds = t0.elapsed().as_secs_f64();
        step_seconds.push(seconds);
        most = most.max(r.newton_iterations);
        cuts += r.cuts;
        factorisations += r.factorisations;
        jacobians += r.jacobians;
        krylov += r.ksp_iterations.iter().sum::<usize>();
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
        history.push(row.clone());
        series.push(row);
        progress.step(step, &format!("t={:.4e} Newton {}", fsi.time, r.newton_iterations));
        if step % 50 == 0 {
            series.flush().context("writing timeseries.csv")?;
        }
        last = r;
    }
    series.flush().context("writing timeseries.csv")?;
    // The summary reports the largest Newton count over the steps.
    last.newton_iterations = most;
    last.cuts = cuts;
    let mut periodic = serde_json::Map::new();
    // Wall time per step (rank 0), median over the second half of the run.
    let mut late = step_seconds[step_seconds.len() / 2..].to_vec();
    late.sort_by(f64::total_cmp);
    periodic.insert("step_seconds_median_second_half".into(), json!(late[late.len() / 2]));
    periodic.insert("factorisations".into(), json!(factorisations));
    periodic.insert("jacobians".into(), json!(jacobians));
    periodic.insert("ksp_iterations_total".into(), json!(krylov));
    let t: Vec<f64> = history.iter().map(|r| r[1]).collect();
    for (c, name) in columns.iter().enumerate().skip(SERIES_COUNTERS) {
        let y: Vec<f64> = history.iter().map(|r| r[c]).collect();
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
    Ok((last, periodic))
}
