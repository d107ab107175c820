//! What the commands do: set up a case (mesh, partition, dofs), check it,
//! or run it and write the results.

use crate::case::{self, LoadedCase};
use crate::error::{Context, Error, Result};
use crate::fem::{DofLayout, FieldSpec};
use crate::io::{write_atomic, FieldWriter, TimeSeries};
use crate::mesh::generator::{self, Axis, BlockSpec, BoxRegion};
use crate::mesh::partition::partition_cells;
use crate::mesh::{gmsh, LocalMesh, Mesh};
use crate::physics::diffusion::Diffusion;
use crate::{info, log};
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use serde_json::json;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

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
    case::validate_against_mesh(lc, &mesh.regions, &mesh.boundaries)?;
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
    let specs = [FieldSpec {
        name: "u".into(),
        ncomp: 1,
        regions: vec![],
    }];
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
        println!("dofs      {} (u)", s.layout.n_global);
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
pub fn run(path: &Path, output: Option<&Path>, overrides: &[String], world: &SimpleCommunicator) -> Result<()> {
    let t_start = Instant::now();
    let mut timers = Timers::default();
    let rank = world.rank() as usize;
    let lc = case::load(path, overrides)?;
    let out_dir: PathBuf = match output {
        Some(o) => o.to_path_buf(),
        None => PathBuf::from("results").join(path.file_stem().unwrap_or_default()),
    };
    let t0 = Instant::now();
    let s = setup(&lc, world)?;
    timers.add("setup", t0);
    if rank == 0 {
        std::fs::create_dir_all(&out_dir).map_err(|e| {
            Error::input(format!(
                "{}: cannot create output directory: {e}; choose another with --output",
                out_dir.display()
            ))
        })?;
    }
    world.barrier();
    info!(
        "{}: {}D, {} cells, {} nodes, {} dofs on {} rank(s)",
        lc.file(),
        s.mesh.dim,
        s.global_cells,
        s.global_nodes,
        s.layout.n_global,
        world.size()
    );
    // The resolved case, next to the results.
    if rank == 0 {
        let resolved = toml::to_string(&lc.case).map_err(|e| Error::runtime(e.to_string()))?;
        write_atomic(&out_dir.join("case.resolved.toml"), &resolved).context("writing case.resolved.toml")?;
    }

    let t0 = Instant::now();
    let mut solver = Diffusion::new(&lc, &s.mesh, s.layout.clone(), world)?;
    solver.assemble_operators()?;
    let init = lc.expr("initial.value", &lc.case.initial.value)?;
    solver.set_initial(&init)?;
    timers.add("setup_solver", t0);
    info!("solver: {} (options prefix -transport_)", solver.ksp_description()?);

    let t0 = Instant::now();
    let mut writer = if lc.case.output.fields {
        Some(FieldWriter::create(&out_dir, &s.mesh, world)?)
    } else {
        None
    };
    timers.add("output", t0);
    let mut series = TimeSeries::new(
        out_dir.join("timeseries.csv"),
        &[
            "step",
            "time",
            "ksp_iterations",
            "residual_norm",
            "u_min",
            "u_max",
            "u_integral",
        ],
        rank,
    );
    let time = &lc.case.time;
    let n_steps = if time.steady {
        1
    } else {
        (time.t_end / time.dt).round().max(1.0) as usize
    };
    let every = lc.case.output.every;
    let mut t = 0.0;
    let (mut its_total, mut its_max) = (0usize, 0usize);
    let mut write_fields = |solver: &Diffusion, t: f64, timers: &mut Timers| -> Result<()> {
        if let Some(w) = writer.as_mut() {
            let t0 = Instant::now();
            let vals = solver.owned_node_values()?;
            w.write_step(t, &[("u", 1, &vals)])?;
            timers.add("output", t0);
        }
        Ok(())
    };
    if !time.steady {
        write_fields(&solver, 0.0, &mut timers)?;
    }
    let progress = log::Progress::new(n_steps);
    for step in 1..=n_steps {
        let t0 = Instant::now();
        let stats = solver.solve(t)?;
        timers.add("solve", t0);
        if !time.steady {
            t += time.dt;
        }
        its_total += stats.iterations;
        its_max = its_max.max(stats.iterations);
        let (lo, hi, integral) = solver.statistics()?;
        if !(lo.is_finite() && hi.is_finite()) {
            return Err(Error::runtime(format!(
                "step {step}: the solution is not finite (NaN or Inf); reduce dt or check the case"
            )));
        }
        series.push(vec![
            step as f64,
            t,
            stats.iterations as f64,
            stats.residual_norm,
            lo,
            hi,
            integral,
        ]);
        progress.step(step, &format!("t={t:.4e} ksp {} its", stats.iterations));
        if time.steady || step == n_steps || (every > 0 && step % every == 0) {
            write_fields(&solver, t, &mut timers)?;
            series.flush().context("writing timeseries.csv")?;
        }
    }
    series.flush().context("writing timeseries.csv")?;
    let (u_min, u_max, u_integral) = solver.statistics()?;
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
        "solver": solver.ksp_description()?,
        "u_min": u_min,
        "u_max": u_max,
        "u_integral": u_integral,
        "min_cell_jacobian": solver.min_jacobian,
    });
    if let Some(v) = &lc.case.verification {
        let exact = lc.expr("verification.exact", &v.exact)?;
        let e = solver.errors(&exact, t)?;
        info!("error against the exact solution: L2 {:.6e}, H1 {:.6e}", e.l2, e.h1);
        summary["l2_error"] = json!(e.l2);
        summary["h1_error"] = json!(e.h1);
    }
    let tm = solver.timings;
    timers.0.insert("matrix_setup", tm.matrix_setup);
    timers.0.insert("matrix_assembly", tm.matrix_assembly);
    timers.0.insert("load_assembly", tm.load_assembly);
    timers.0.insert("pc_setup", tm.pc_setup);
    timers.0.insert("ksp_solve", tm.solve);
    let mut wall: BTreeMap<String, f64> = timers.0.iter().map(|(k, v)| (k.to_string(), *v)).collect();
    wall.insert("total".into(), t_start.elapsed().as_secs_f64());
    summary["wall_time"] = json!(wall);
    if rank == 0 {
        let text = serde_json::to_string_pretty(&summary).map_err(|e| Error::runtime(e.to_string()))?;
        write_atomic(&out_dir.join("summary.json"), &(text + "\n")).context("writing summary.json")?;
    }
    info!(
        "done in {:.2} s; results in {}",
        t_start.elapsed().as_secs_f64(),
        out_dir.display()
    );
    Ok(())
}
