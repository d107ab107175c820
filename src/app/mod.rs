//! What the commands do: set up a case (mesh, partition, dofs), check it,
//! or run it and write the results.

use crate::case::{self, LoadedCase};
use crate::error::{Context, Error, Result};
use crate::fem::{DofLayout, FieldSpec};
use crate::io::{write_atomic, FieldWriter, TimeSeries};
use crate::mesh::generator::{self, Axis, BlockSpec, BoxRegion};
use crate::mesh::partition::partition_cells;
use crate::mesh::{gmsh, LocalMesh, Mesh};
use crate::physics::kinetics::Kinetics;
use crate::physics::solid::Solid;
use crate::physics::transport::{self, Transport};
use crate::{info, log};
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use serde_json::json;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

mod fluid;
mod fsi;
mod mesh_motion;

/// Build the whole mesh the case describes.
pub fn build_mesh(lc: &LoadedCase) -> Result<Mesh> {
    let m = &lc.case.mesh;
    let mesh = match m.kind.as_str() {
        "gmsh" => gmsh::read(&lc.mesh_file().expect("validated"))?,
        _ => {
            let axis = |a: &case::AxisSection| Axis {
                points: a.points.clone(),
                cells: a.cells.clone(),
                grading: if a.grading.is_empty() {
                    vec![1.0; a.cells.len()]
                } else {
                    a.grading.clone()
                },
            };
            let mut axes = vec![axis(m.x.as_ref().unwrap()), axis(m.y.as_ref().unwrap())];
            if let Some(z) = &m.z {
                axes.push(axis(z));
            }
            let boxes = |v: &[case::BoxSection]| -> Vec<BoxRegion> {
                v.iter()
                    .map(|b| BoxRegion {
                        name: b.name.clone(),
                        min: b.min.clone(),
                        max: b.max.clone(),
                    })
                    .collect()
            };
            generator::build(&BlockSpec {
                axes,
                refine: m.refine,
                default_region: m.default_region.clone(),
                regions: boxes(&m.region),
                holes: boxes(&m.hole),
                interface_name: m.interface.clone(),
            })
        }
    };
    if mesh.regions.len() > 64 {
        return Err(Error::input(format!(
            "{}: the mesh has {} regions; at most 64 are supported",
            lc.file(),
            mesh.regions.len()
        )));
    }
    let min_j = mesh.min_corner_jacobian();
    if min_j <= 0.0 {
        return Err(Error::input(format!(
            "{}: mesh: a cell is inverted or degenerate (corner Jacobian {min_j:.3e}); fix the mesh",
            lc.file()
        )));
    }
    // Boundaries that no face carries (e.g. an unused side) are still valid tags.
    case::validate_against_mesh(lc, mesh.dim, &mesh.regions, &mesh.boundaries)?;
    Ok(mesh)
}

/// A case distributed over the ranks, with its dof layout.
pub struct Setup {
    pub mesh: LocalMesh,
    pub layout: DofLayout,
    pub global_cells: usize,
    pub global_nodes: usize,
    pub region_cells: Vec<(String, usize)>,
    pub boundary_faces: Vec<(String, usize)>,
}

pub fn setup(lc: &LoadedCase, world: &SimpleCommunicator) -> Result<Setup> {
    let mesh = build_mesh(lc)?;
    let part = partition_cells(&mesh, world).map_err(Error::input)?;
    let local = LocalMesh::distribute(&mesh, &part, world.rank() as usize, world.size() as usize);
    // The solid carries a displacement vector, the scalar problems one field.
    let field = |name: &str, ncomp: usize| FieldSpec {
        name: name.into(),
        ncomp,
        regions: vec![],
    };
    let specs = match lc.case.problem.kind.as_str() {
        "solid" | "mesh" => vec![field("displacement", mesh.dim)],
        "fluid" => vec![field("velocity", mesh.dim), field("pressure", 1)],
        "fsi" => crate::physics::fsi::field_specs(lc, &mesh),
        _ => vec![field("u", 1)],
    };
    let layout = DofLayout::build(&mesh, &part, &local, &specs).map_err(Error::input)?;
    Ok(Setup {
        global_cells: mesh.n_cells(),
        global_nodes: mesh.n_nodes(),
        region_cells: mesh.region_cell_counts(),
        boundary_faces: mesh.boundary_face_counts(),
        mesh: local,
        layout,
    })
}

/// `biofilm check`: everything up to the solve.
pub fn check(path: &Path, overrides: &[String], world: &SimpleCommunicator) -> Result<()> {
    let lc = case::load(path, overrides)?;
    let s = setup(&lc, world)?;
    let owned = s.layout.n_owned as u64;
    let mut min_owned = 0u64;
    let mut max_owned = 0u64;
    world.all_reduce_into(&owned, &mut min_owned, SystemOperation::min());
    world.all_reduce_into(&owned, &mut max_owned, SystemOperation::max());
    if world.rank() == 0 {
        println!("case      {}", lc.file());
        println!("problem   {} ({}D)", lc.case.problem.kind, s.mesh.dim);
        println!("mesh      {} cells, {} nodes", s.global_cells, s.global_nodes);
        for (r, n) in &s.region_cells {
            println!("  region   {r}: {n} cells");
        }
        for (b, n) in &s.boundary_faces {
            println!("  boundary {b}: {n} faces");
        }
        println!(
            "dofs      {} ({})",
            s.layout.n_global,
            s.layout
                .fields
                .iter()
                .map(|f| f.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
        println!(
            "ranks     {} (owned dofs per rank {min_owned}..{max_owned})",
            world.size()
        );
        println!("ok");
    }
    Ok(())
}

/// Seconds per phase of a run.
#[derive(Default)]
struct Timers(BTreeMap<&'static str, f64>);

impl Timers {
    fn add(&mut self, phase: &'static str, since: Instant) {
        *self.0.entry(phase).or_insert(0.0) += since.elapsed().as_secs_f64();
    }
}

/// `biofilm run`.
pub fn run(
    path: &Path,
    output: Option<&Path>,
    overrides: &[String],
    restart: Option<&Path>,
    world: &SimpleCommunicator,
) -> Result<()> {
    let t_start = Instant::now();
    let rank = world.rank() as usize;
    let lc = case::load(path, overrides)?;
    let out_dir: PathBuf = match output {
        Some(o) => o.to_path_buf(),
        None => PathBuf::from("results").join(path.file_stem().unwrap_or_default()),
    };
    if lc.case.problem.kind == "growth" {
        let mesh = build_mesh(&lc)?;
        create_dir(&out_dir, world)?;
        write_resolved(&lc, &out_dir, rank)?;
        info!(
            "{}: growth, {}D, {} cells, {} nodes on {} rank(s)",
            lc.file(),
            mesh.dim,
            mesh.n_cells(),
            mesh.n_nodes(),
            world.size()
        );
        let mut summary = crate::coupling::multiscale::run(&lc, mesh, &out_dir, restart, world)?;
        summary["peak_memory_mib_per_rank"] = json!(peak_memory_mib(world));
        write_summary(&out_dir, &summary, rank)?;
        info!(
            "done in {:.2} s; results in {}",
            t_start.elapsed().as_secs_f64(),
            out_dir.display()
        );
        return Ok(());
    }
    if restart.is_some() {
        return Err(Error::input(format!(
            "{}: --restart continues growth runs only (problem.kind = \"growth\"); drop it",
            lc.file()
        )));
    }
    let t0 = Instant::now();
    let s = setup(&lc, world)?;
    let setup_seconds = t0.elapsed().as_secs_f64();
    create_dir(&out_dir, world)?;
    info!(
        "{}: {}D, {} cells, {} nodes, {} dofs on {} rank(s)",
        lc.file(),
        s.mesh.dim,
        s.global_cells,
        s.global_nodes,
        s.layout.n_global,
        world.size()
    );
    let sweep = lc
        .case
        .verification
        .as_ref()
        .map(|v| v.sweep.clone())
        .unwrap_or_default();
    if lc.case.problem.kind == "solid" {
        let summary = run_solid(&lc, &s, &out_dir, setup_seconds, world)?;
        write_summary_with_memory(&out_dir, summary, world)?;
    } else if lc.case.problem.kind == "fsi" {
        let summary = fsi::run(&lc, &s, &out_dir, setup_seconds, world)?;
        write_summary_with_memory(&out_dir, summary, world)?;
    } else if lc.case.problem.kind == "mesh" {
        let summary = mesh_motion::run(&lc, &s, &out_dir, setup_seconds, world)?;
        write_summary_with_memory(&out_dir, summary, world)?;
    } else if lc.case.problem.kind == "fluid" {
        let summary = fluid::run(&lc, &s, &out_dir, setup_seconds, world)?;
        write_summary_with_memory(&out_dir, summary, world)?;
    } else if sweep.is_empty() {
        let summary = run_single(&lc, &s, &out_dir, setup_seconds, world)?;
        write_summary_with_memory(&out_dir, summary, world)?;
    } else {
        // One run per kinetics, each in its own directory; one summary over all.
        let mut combined =
            json!({ "case": lc.file(), "problem": lc.case.problem.kind, "ranks": world.size(), "runs": {} });
        let (mut balance, mut newton) = (0.0f64, 0u64);
        for kin in &sweep {
            let mut lk = lc.clone();
            for m in lk.case.materials.values_mut() {
                if m.kinetics != "none" {
                    m.kinetics = kin.clone();
                }
            }
            let sub = out_dir.join(kin);
            create_dir(&sub, world)?;
            info!("kinetics sweep: {kin}");
            let summary = run_single(&lk, &s, &sub, setup_seconds, world)?;
            write_summary(&sub, &summary, rank)?;
            combined[format!("max_rel_error_{kin}")] = summary["max_rel_error"].clone();
            balance = balance.max(summary["mass_balance_max_rel"].as_f64().unwrap_or(0.0));
            newton = newton.max(summary["newton_iterations_max"].as_u64().unwrap_or(0));
            combined["runs"][kin] = summary;
        }
        combined["mass_balance_max_rel"] = json!(balance);
        combined["newton_iterations_max"] = json!(newton);
        combined["wall_time"] = json!({ "total": t_start.elapsed().as_secs_f64() });
        write_summary(&out_dir, &combined, rank)?;
    }
    info!(
        "done in {:.2} s; results in {}",
        t_start.elapsed().as_secs_f64(),
        out_dir.display()
    );
    Ok(())
}

/// Largest peak resident memory of a rank (MiB), over all ranks.
pub(crate) fn peak_memory_mib(world: &SimpleCommunicator) -> f64 {
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // ru_maxrss is in KiB on Linux.
    let mine = if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } == 0 {
        usage.ru_maxrss as f64 / 1024.0
    } else {
        0.0
    };
    let mut most = 0.0f64;
    world.all_reduce_into(&mine, &mut most, SystemOperation::max());
    most
}

/// Rank 0 creates the directory; every rank learns whether it worked.
fn create_dir(dir: &Path, world: &SimpleCommunicator) -> Result<()> {
    let created = if world.rank() == 0 {
        std::fs::create_dir_all(dir).map_err(|e| e.to_string())
    } else {
        Ok(())
    };
    let mut ok = u8::from(created.is_ok());
    world.process_at_rank(0).broadcast_into(&mut ok);
    if ok == 0 {
        return Err(Error::input(format!(
            "{}: cannot create output directory{}; choose another with --output",
            dir.display(),
            created.err().map(|e| format!(": {e}")).unwrap_or_default()
        )));
    }
    Ok(())
}

/// The summary with the peak memory per rank added (collective).
fn write_summary_with_memory(dir: &Path, mut summary: serde_json::Value, world: &SimpleCommunicator) -> Result<()> {
    summary["peak_memory_mib_per_rank"] = json!(peak_memory_mib(world));
    write_summary(dir, &summary, world.rank() as usize)
}

fn write_summary(dir: &Path, summary: &serde_json::Value, rank: usize) -> Result<()> {
    if rank == 0 {
        let text = serde_json::to_string_pretty(summary).map_err(|e| Error::runtime(e.to_string()))?;
        write_atomic(&dir.join("summary.json"), &(text + "\n")).context("writing summary.json")?;
    }
    Ok(())
}

/// The kinetics of the first material that has any (for comparisons).
fn case_kinetics(lc: &LoadedCase) -> Kinetics {
    lc.case
        .materials
        .values()
        .map(transport::kinetics_of)
        .find(|k| *k != Kinetics::None)
        .unwrap_or(Kinetics::None)
}

/// The resolved case (with `--set` applied), next to the results.
fn write_resolved(lc: &LoadedCase, out_dir: &Path, rank: usize) -> Result<()> {
    if rank == 0 {
        let resolved = toml::to_string(&lc.case).map_err(|e| Error::runtime(e.to_string()))?;
        write_atomic(&out_dir.join("case.resolved.toml"), &resolved).context("writing case.resolved.toml")?;
    }
    Ok(())
}

/// One transient or steady solve of `lc` on the distributed mesh `s`.
fn run_single(
    lc: &LoadedCase,
    s: &Setup,
    out_dir: &Path,
    setup_seconds: f64,
    world: &SimpleCommunicator,
) -> Result<serde_json::Value> {
    let t_start = Instant::now();
    let mut timers = Timers::default();
    timers.0.insert("setup", setup_seconds);
    let rank = world.rank() as usize;
    // The resolved case, next to the results.
    write_resolved(lc, out_dir, rank)?;
    let verification = lc.case.verification.clone();
    let kinetics_mode = verification.as_ref().and_then(|v| v.kinetics.clone());
    let kinetics = case_kinetics(lc);
    let phi_ref = verification.as_ref().map_or(0.0, |v| v.initial);
    let t0 = Instant::now();
    let mut solver = Transport::new(lc, &s.mesh, s.layout.clone(), world)?;
    let init = lc.expr("initial.value", &lc.case.initial.value)?;
    solver.set_initial(&init)?;
    timers.add("setup_solver", t0);
    let field_name = if lc.case.problem.kind == "diffusion" {
        "u"
    } else {
        "phi"
    };

    let t0 = Instant::now();
    let mut writer = if lc.case.output.fields {
        Some(FieldWriter::create(out_dir, &s.mesh, world)?)
    } else {
        None
    };
    timers.add("output", t0);
    let regions = s.mesh.regions.clone();
    let mut columns: Vec<String> = [
        "step",
        "time",
        "newton_iterations",
        "ksp_iterations",
        "newton_residual",
        "phi_min",
        "phi_max",
        "phi_integral",
        "mass_change",
        "inflow",
        "reaction",
        "source",
        "balance_sum",
    ]
    .iter()
    .map(|c| c.to_string())
    .collect();
    columns.extend(regions.iter().map(|r| format!("mass_{r}")));
    let boundary_names: Vec<String> = lc
        .case
        .boundary
        .iter()
        .map(|b| format!("inflow_{}", b.tags[0]))
        .collect();
    columns.extend(boundary_names.iter().cloned());
    let with_interface = solver.has_interface();
    if with_interface {
        columns.push("interface_inflow".into());
    }
    if kinetics_mode.as_deref() == Some("batch") {
        columns.extend(["exact".to_string(), "error".to_string()]);
    }
    let column_refs: Vec<&str> = columns.iter().map(String::as_str).collect();
    let mut kinetics_error = 0.0f64;
    let mut series = TimeSeries::new(out_dir.join("timeseries.csv"), &column_refs, rank);
    let time = &lc.case.time;
    let n_steps = if time.steady {
        1
    } else {
        (time.t_end / time.dt).round().max(1.0) as usize
    };
    let every = lc.case.output.every;
    let mut t = 0.0;
    let (mut its_total, mut its_max, mut newton_max) = (0usize, 0usize, 0usize);
    let (mut newton_total, mut ksp_per_solve_max) = (0usize, 0usize);
    let (mut balance_sum_max, mut balance_term_max, mut balance_rel_step_max) = (0.0f64, 0.0f64, 0.0f64);
    let mut write_fields = |solver: &Transport, t: f64, timers: &mut Timers| -> Result<()> {
        if let Some(w) = writer.as_mut() {
            let t0 = Instant::now();
            if solver.mesh_moves() {
                w.write_geometry(solver.owned_coords())?;
            }
            let vals = solver.owned_node_values()?;
            if solver.has_interface() {
                let j = solver.interface_flux_density();
                w.write_step(t, &[(field_name, 1, &vals), ("interface_flux", 1, &j)])?;
            } else {
                w.write_step(t, &[(field_name, 1, &vals)])?;
            }
            timers.add("output", t0);
        }
        Ok(())
    };
    if !time.steady {
        write_fields(&solver, 0.0, &mut timers)?;
    }
    let progress = log::Progress::new(n_steps);
    let mut first_step = true;
    for step in 1..=n_steps {
        let r = solver.step(t)?;
        if first_step {
            info!("solver: {} (options prefix -transport_)", solver.ksp_description()?);
            first_step = false;
        }
        if !time.steady {
            t += time.dt;
        }
        its_total += r.ksp_iterations;
        its_max = its_max.max(r.ksp_iterations);
        newton_max = newton_max.max(r.newton_iterations);
        newton_total += r.newton_iterations;
        ksp_per_solve_max = ksp_per_solve_max.max(r.ksp_iterations_max_solve);
        let (lo, hi, integral) = solver.statistics()?;
        if !(lo.is_finite() && hi.is_finite()) {
            return Err(Error::runtime(format!(
                "step {step}: the solution is not finite (NaN or Inf); reduce dt or check the case"
            )));
        }
        let b = r.balance;
        balance_sum_max = balance_sum_max.max(b.sum().abs());
        balance_term_max = balance_term_max.max(b.largest_term());
        if b.largest_term() > 0.0 {
            balance_rel_step_max = balance_rel_step_max.max(b.sum().abs() / b.largest_term());
        }
        let mut row = vec![
            step as f64,
            t,
            r.newton_iterations as f64,
            r.ksp_iterations as f64,
            r.residual,
            lo,
            hi,
            integral,
            b.mass_change,
            b.inflow,
            b.reaction,
            b.source,
            b.sum(),
        ];
        row.extend(solver.region_masses()?.iter().map(|(_, m)| *m));
        row.extend(r.boundary_inflow.iter().map(|(_, v)| *v));
        if with_interface {
            row.push(r.interface_inflow.unwrap_or(0.0));
        }
        if kinetics_mode.as_deref() == Some("batch") {
            let exact = kinetics.batch_exact(phi_ref, t);
            let err = (hi - exact).abs().max((lo - exact).abs());
            kinetics_error = kinetics_error.max(err);
            row.extend([exact, err]);
        }
        series.push(row);
        progress.step(
            step,
            &format!("t={t:.4e} newton {} ksp {}", r.newton_iterations, r.ksp_iterations),
        );
        if time.steady || step == n_steps || (every > 0 && step % every == 0) {
            write_fields(&solver, t, &mut timers)?;
            series.flush().context("writing timeseries.csv")?;
        }
    }
    series.flush().context("writing timeseries.csv")?;
    let (phi_min, phi_max, phi_integral) = solver.statistics()?;
    let masses: BTreeMap<String, f64> = solver.region_masses()?.into_iter().collect();
    let mut summary = json!({
        "case": lc.file(),
        "problem": lc.case.problem.kind,
        "dim": s.mesh.dim,
        "ranks": world.size(),
        "cells": s.global_cells,
        "nodes": s.global_nodes,
        "dofs": s.layout.n_global,
        "steps": n_steps,
        "final_time": t,
        "ksp_iterations_total": its_total,
        "ksp_iterations_max": its_max,
        "newton_iterations_max": newton_max,
        "newton_iterations_total": newton_total,
        "jacobian_assemblies": solver.timings.jacobian_assemblies,
        "ksp_iterations_per_solve_max": ksp_per_solve_max,
        "solver": solver.ksp_description()?,
        "u_min": phi_min,
        "u_max": phi_max,
        "u_integral": phi_integral,
        "mass": masses,
        "mass_balance_max_rel": if balance_term_max > 0.0 { balance_sum_max / balance_term_max } else { 0.0 },
        "mass_balance_max_rel_per_step": balance_rel_step_max,
        "min_cell_jacobian": solver.min_jacobian,
    });
    if let Some(e) = verification.as_ref().and_then(|v| v.exact.clone()) {
        let exact = lc.expr("verification.exact", &e)?;
        let e = solver.errors(&exact, t)?;
        info!("error against the exact solution: L2 {:.6e}, H1 {:.6e}", e.l2, e.h1);
        summary["l2_error"] = json!(e.l2);
        summary["h1_error"] = json!(e.h1);
    }
    if kinetics_mode.as_deref() == Some("column") {
        let u = verification.as_ref().map_or(1.0, |v| v.velocity);
        kinetics_error = solver.max_nodal_deviation(|x| kinetics.batch_exact(phi_ref, x[0] / u))?;
    }
    if kinetics_mode.is_some() {
        // Relative to the largest exact value, the initial/inlet one.
        let rel = kinetics_error / phi_ref;
        info!(
            "largest deviation from the exact {} solution: {rel:.3e} of the initial value",
            kinetics_mode.as_deref().unwrap_or("")
        );
        summary["max_rel_error"] = json!(rel);
    }
    let tm = solver.timings;
    timers.0.insert("matrix_setup", tm.matrix_setup);
    timers.0.insert("assembly", tm.assembly);
    timers.0.insert("jacobian_assembly", tm.jacobian_assembly);
    timers.0.insert("solve", tm.solve);
    let mut wall: BTreeMap<String, f64> = timers.0.iter().map(|(k, v)| (k.to_string(), *v)).collect();
    wall.insert("total".into(), t_start.elapsed().as_secs_f64());
    summary["wall_time"] = json!(wall);
    Ok(summary)
}

/// A quasi-static solid solve: load increments, Newton, probes.
fn run_solid(
    lc: &LoadedCase,
    s: &Setup,
    out_dir: &Path,
    setup_seconds: f64,
    world: &SimpleCommunicator,
) -> Result<serde_json::Value> {
    let t_start = Instant::now();
    let rank = world.rank() as usize;
    write_resolved(lc, out_dir, rank)?;
    let mut solid = Solid::new(lc, &s.mesh, s.layout.clone(), world)?;
    if !lc.case.time.steady {
        return run_solid_dynamic(lc, s, out_dir, setup_seconds, world, solid);
    }
    let steps = lc.case.solid.load_steps.unwrap_or(1).max(1);
    let t0 = Instant::now();
    let report = solid.solve_static(steps)?;
    let solve_seconds = t0.elapsed().as_secs_f64();
    for st in &report {
        info!(
            "load {:.3}: {} Newton iterations, |R|: {}",
            st.factor,
            st.newton_iterations,
            st.residuals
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
            st.newton_iterations as f64,
            st.ksp_iterations as f64,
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
        "newton_iterations_max": report.iter().map(|r| r.newton_iterations).max().unwrap_or(0),
        "newton_residuals": report.iter().map(|r| r.residuals.clone()).collect::<Vec<_>>(),
        "ksp_iterations_total": report.iter().map(|r| r.ksp_iterations).sum::<usize>(),
        "solver": solid.ksp_description()?,
    });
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
fn run_solid_dynamic(
    lc: &LoadedCase,
    s: &Setup,
    out_dir: &Path,
    setup_seconds: f64,
    world: &SimpleCommunicator,
    mut solid: Solid,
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
    let mut series = TimeSeries::new(out_dir.join("timeseries.csv"), &refs, rank);
    let (k0, w0) = solid.energy()?;
    let e0 = k0 + w0;
    let (mut drift, mut newton_max, mut t) = (0.0f64, 0usize, 0.0);
    let progress = log::Progress::new(n_steps);
    for step in 1..=n_steps {
        let r = solid.step_dynamic()?;
        t += time.dt;
        newton_max = newton_max.max(r.newton_iterations);
        let (k, w) = solid.energy()?;
        if e0 > 0.0 {
            drift = drift.max(((k + w) - e0).abs() / e0);
        }
        let mut row = vec![
            step as f64,
            t,
            r.newton_iterations as f64,
            r.ksp_iterations as f64,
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
    summary["wall_time"] = json!({ "setup": setup_seconds, "total": t_start.elapsed().as_secs_f64() });
    Ok(summary)
}
