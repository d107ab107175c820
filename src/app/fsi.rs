//! `biofilm run` for FSI cases (steady): forces on the body, structure
//! displacements at probes.

use super::{write_resolved, Setup};
use crate::case::LoadedCase;
use crate::error::Result;
use crate::info;
use crate::io::FieldWriter;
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
    let r = fsi.solve_steady()?;
    let solve_seconds = t0.elapsed().as_secs_f64();
    info!(
        "steady FSI: {} Newton iterations, |R|: {}",
        r.newton_iterations,
        r.residuals
            .iter()
            .map(|v| format!("{v:.2e}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    let mut summary = json!({
        "case": lc.file(),
        "problem": "fsi",
        "dim": dim,
        "ranks": world.size(),
        "cells": s.global_cells,
        "nodes": s.global_nodes,
        "dofs": s.layout.n_global,
        "newton_iterations_max": r.newton_iterations,
        "newton_residuals": r.residuals,
        "ksp_iterations": r.ksp_iterations,
        "solver": fsi.ksp_description()?,
    });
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
    summary["wall_time"] =
        json!({ "setup": setup_seconds, "solve": solve_seconds, "total": t_start.elapsed().as_secs_f64() });
    Ok(summary)
}
