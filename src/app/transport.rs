//! `biofilm run` for scalar transport and diffusion, steady or transient:
//! the mass balance per step, errors against exact or kinetic solutions.

use super::restart::{self, Resume};
use super::{Output, Setup, Timers};
use crate::case::{KineticsCheck, LoadedCase, ProblemKind};
use crate::error::{Context, Error, Result};
use crate::io::{FieldWriter, TimeSeries};
use crate::physics::kinetics::Kinetics;
use crate::physics::transport::{self, Transport, TransportStep};
use crate::{info, log};
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use serde_json::json;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// The kinetics of the first material that has any (for comparisons).
fn case_kinetics(lc: &LoadedCase) -> Kinetics {
    lc.case
        .materials
        .values()
        .map(transport::kinetics_of)
        .find(|k| *k != Kinetics::None)
        .unwrap_or(Kinetics::None)
}

/// Sums and extremes over the steps, for the summary.
#[derive(Default)]
struct Totals {
    ksp: usize,
    ksp_max: usize,
    newton: usize,
    newton_max: usize,
    ksp_per_solve_max: usize,
    balance_sum_max: f64,
    balance_term_max: f64,
    balance_rel_step_max: f64,
    kinetics_error: f64,
}

impl Totals {
    fn add(&mut self, r: &TransportStep) {
        self.ksp += r.solve.ksp_total();
        self.ksp_max = self.ksp_max.max(r.solve.ksp_total());
        self.newton_max = self.newton_max.max(r.solve.newton_iterations);
        self.newton += r.solve.newton_iterations;
        self.ksp_per_solve_max = self.ksp_per_solve_max.max(r.solve.ksp_max());
        let b = r.balance;
        self.balance_sum_max = self.balance_sum_max.max(b.sum().abs());
        self.balance_term_max = self.balance_term_max.max(b.largest_term());
        if b.largest_term() > 0.0 {
            self.balance_rel_step_max = self.balance_rel_step_max.max(b.sum().abs() / b.largest_term());
        }
    }

    fn named(&self) -> [(&'static str, f64); 9] {
        [
            ("ksp", self.ksp as f64),
            ("ksp_max", self.ksp_max as f64),
            ("newton", self.newton as f64),
            ("newton_max", self.newton_max as f64),
            ("ksp_per_solve_max", self.ksp_per_solve_max as f64),
            ("balance_sum_max", self.balance_sum_max),
            ("balance_term_max", self.balance_term_max),
            ("balance_rel_step_max", self.balance_rel_step_max),
            ("kinetics_error", self.kinetics_error),
        ]
    }

    fn restore(res: &Resume) -> Result<Totals> {
        let v = |name| restart::total(&res.record, name).map_err(|e| res.damaged(e));
        Ok(Totals {
            ksp: v("ksp")? as usize,
            ksp_max: v("ksp_max")? as usize,
            newton: v("newton")? as usize,
            newton_max: v("newton_max")? as usize,
            ksp_per_solve_max: v("ksp_per_solve_max")? as usize,
            balance_sum_max: v("balance_sum_max")?,
            balance_term_max: v("balance_term_max")?,
            balance_rel_step_max: v("balance_rel_step_max")?,
            kinetics_error: v("kinetics_error")?,
        })
    }
}

/// The time series' columns of this case.
fn columns(lc: &LoadedCase, solver: &Transport, regions: &[String]) -> Vec<String> {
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
    columns.extend(lc.case.boundary.iter().map(|b| format!("inflow_{}", b.tags[0])));
    if solver.has_interface() {
        columns.push("interface_inflow".into());
    }
    if batch_kinetics(lc) {
        columns.extend(["exact".to_string(), "error".to_string()]);
    }
    columns
}

fn batch_kinetics(lc: &LoadedCase) -> bool {
    lc.case.verification.as_ref().and_then(|v| v.kinetics) == Some(KineticsCheck::Batch)
}

/// A transport run: its solver, output and totals.
struct Run<'a> {
    lc: &'a LoadedCase,
    solver: Transport<'a>,
    writer: Option<FieldWriter>,
    series: TimeSeries,
    totals: Totals,
    timers: Timers,
    field_name: &'static str,
}

impl Run<'_> {
    fn write_fields(&mut self, t: f64) -> Result<()> {
        let Some(w) = self.writer.as_mut() else {
            return Ok(());
        };
        let t0 = Instant::now();
        if self.solver.mesh_moves() {
            w.write_geometry(self.solver.owned_coords())?;
        }
        let vals = self.solver.owned_node_values()?;
        if self.solver.has_interface() {
            let j = self.solver.interface_flux_density();
            w.write_step(t, &[(self.field_name, 1, &vals), ("interface_flux", 1, &j)])?;
        } else {
            w.write_step(t, &[(self.field_name, 1, &vals)])?;
        }
        self.timers.add("output", t0);
        Ok(())
    }

    /// The time-series row of step `step`, ending at `t`.
    fn record(&mut self, step: usize, t: f64, r: &TransportStep) -> Result<()> {
        let (lo, hi, integral) = self.solver.statistics()?;
        if !(lo.is_finite() && hi.is_finite()) {
            return Err(Error::runtime(format!(
                "step {step}: the solution is not finite (NaN or Inf); reduce dt or check the case"
            )));
        }
        self.totals.add(r);
        let b = r.balance;
        let mut row = vec![
            step as f64,
            t,
            r.solve.newton_iterations as f64,
            r.solve.ksp_total() as f64,
            r.solve.relative_residual(),
            lo,
            hi,
            integral,
            b.mass_change,
            b.inflow,
            b.reaction,
            b.source,
            b.sum(),
        ];
        row.extend(self.solver.region_masses()?.iter().map(|(_, m)| *m));
        row.extend(r.boundary_inflow.iter().map(|(_, v)| *v));
        if self.solver.has_interface() {
            row.push(r.interface_inflow.unwrap_or(0.0));
        }
        if batch_kinetics(self.lc) {
            let phi_ref = self.lc.case.verification.as_ref().map_or(0.0, |v| v.initial);
            let exact = case_kinetics(self.lc).batch_exact(phi_ref, t);
            let err = (hi - exact).abs().max((lo - exact).abs());
            self.totals.kinetics_error = self.totals.kinetics_error.max(err);
            row.extend([exact, err]);
        }
        self.series.push(row);
        Ok(())
    }

    /// The checkpoint after step `step` (collective).
    fn checkpoint(
        &self,
        s: &Setup,
        world: &SimpleCommunicator,
        step: usize,
        t: f64,
    ) -> Result<crate::io::checkpoint::Record> {
        let mut r = restart::loop_record("transport", &s.fingerprint, world, step, t, &self.series);
        let phi = self.solver.owned_node_values()?;
        r.put(
            "phi",
            1,
            crate::io::dense::gather_nodes(world, &s.mesh, &phi, 1, s.global_nodes),
        );
        r.put("hidden", 1, self.solver.hidden_state().to_vec());
        restart::put_totals(&mut r, &self.totals.named());
        if let Some(w) = &self.writer {
            r.put_text("fields", w.state());
        }
        Ok(r)
    }

    /// Continue from `res`: Φ, the loop position, the rows and totals.
    fn resume(&mut self, s: &Setup, res: &Resume, n_steps: usize) -> Result<(usize, f64)> {
        let (step, t) = restart::resume_loop(res, &mut self.series, n_steps)?;
        let dense = res.record.reals("phi", s.global_nodes).map_err(|e| res.damaged(e))?;
        let hidden = res.record.reals("hidden", 3).map_err(|e| res.damaged(e))?;
        let values = crate::io::dense::scatter_nodes(&s.mesh, dense, 1, false);
        self.solver.resume(&values, t, [hidden[0], hidden[1], hidden[2]])?;
        self.totals = Totals::restore(res)?;
        info!("restart from {} after step {step} (t = {t:.6e})", res.path.display());
        Ok((step, t))
    }
}

/// One transient or steady solve of `lc` on the distributed mesh `s`,
/// from the start or from the checkpoint `resume`.
pub(super) fn run(
    lc: &LoadedCase,
    s: &Setup,
    out: &mut Output,
    setup_seconds: f64,
    world: &SimpleCommunicator,
    resume: Option<&Resume>,
) -> Result<serde_json::Value> {
    let t_start = Instant::now();
    let mut timers = Timers::default();
    timers.0.insert("setup", setup_seconds);
    let t0 = Instant::now();
    let mut solver = Transport::new(lc, &s.mesh, s.layout.clone(), world)?;
    let init = lc.expr("initial.value", &lc.case.initial.value)?;
    solver.set_initial(&init)?;
    timers.add("setup_solver", t0);
    let time = &lc.case.time;
    let n_steps = if time.steady {
        1
    } else {
        (time.t_end / time.dt).round().max(1.0) as usize
    };
    let cols = columns(lc, &solver, &s.mesh.regions);
    let col_refs: Vec<&str> = cols.iter().map(String::as_str).collect();
    let rank = world.rank() as usize;
    let mut run = Run {
        lc,
        series: TimeSeries::new(Path::new("timeseries.csv").to_path_buf(), &col_refs, rank),
        solver,
        writer: None,
        totals: Totals::default(),
        timers,
        field_name: if lc.case.problem.kind == ProblemKind::Diffusion {
            "u"
        } else {
            "phi"
        },
    };
    let (first, mut t) = match resume {
        Some(res) => run.resume(s, res, n_steps)?,
        None => (0, 0.0),
    };
    let out_dir = out.open(lc)?;
    run.series.set_path(out_dir.join("timeseries.csv"));
    let t0 = Instant::now();
    if lc.case.output.fields {
        run.writer = Some(restart::field_writer(&out_dir, &s.mesh, world, resume)?);
    }
    run.timers.add("output", t0);
    if !time.steady && resume.is_none() {
        run.write_fields(0.0)?;
    }
    time_loop(&mut run, s, &out_dir, world, first, &mut t, n_steps)?;
    summary(run, s, world, t, n_steps, t_start)
}

fn time_loop(
    run: &mut Run,
    s: &Setup,
    out_dir: &Path,
    world: &SimpleCommunicator,
    first: usize,
    t: &mut f64,
    n_steps: usize,
) -> Result<()> {
    let time = &run.lc.case.time;
    let every = run.lc.case.output.every;
    let progress = log::Progress::new(n_steps);
    for step in first + 1..=n_steps {
        let r = run.solver.step(*t).map_err(|e| e.at(format!("step {step}")))?;
        if step == first + 1 {
            info!("solver: {} (options prefix -transport_)", run.solver.ksp_description()?);
        }
        if !time.steady {
            *t += time.dt;
        }
        run.record(step, *t, &r)?;
        progress.step(
            step,
            &format!(
                "t={:.4e} newton {} ksp {}",
                *t,
                r.solve.newton_iterations,
                r.solve.ksp_total()
            ),
        );
        if time.steady || step == n_steps || (every > 0 && step % every == 0) {
            run.write_fields(*t)?;
            run.series.flush().context("writing timeseries.csv")?;
        }
        if restart::stop_requested(world, step, n_steps) {
            run.series.flush().context("writing timeseries.csv")?;
            let record = run.checkpoint(s, world, step, *t)?;
            return Err(restart::write_and_stop(&record, out_dir, step, world));
        }
    }
    run.series.flush().context("writing timeseries.csv")
}

fn summary(
    mut run: Run,
    s: &Setup,
    world: &SimpleCommunicator,
    t: f64,
    n_steps: usize,
    t_start: Instant,
) -> Result<serde_json::Value> {
    let lc = run.lc;
    let verification = lc.case.verification.clone();
    let kinetics_mode = verification.as_ref().and_then(|v| v.kinetics);
    let solver = &run.solver;
    let (phi_min, phi_max, phi_integral) = solver.statistics()?;
    let masses: BTreeMap<String, f64> = solver.region_masses()?.into_iter().collect();
    let tot = &run.totals;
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
        "ksp_iterations_total": tot.ksp,
        "ksp_iterations_max": tot.ksp_max,
        "newton_iterations_max": tot.newton_max,
        "newton_iterations_total": tot.newton,
        "jacobian_assemblies": solver.timings.jacobian_assemblies,
        "ksp_iterations_per_solve_max": tot.ksp_per_solve_max,
        "solver": solver.ksp_description()?,
        "u_min": phi_min,
        "u_max": phi_max,
        "u_integral": phi_integral,
        "mass": masses,
        "mass_balance_max_rel": if tot.balance_term_max > 0.0 { tot.balance_sum_max / tot.balance_term_max } else { 0.0 },
        "mass_balance_max_rel_per_step": tot.balance_rel_step_max,
        "min_cell_jacobian": solver.min_jacobian,
    });
    if let Some(e) = verification.as_ref().and_then(|v| v.exact.clone()) {
        let exact = lc.expr("verification.exact", &e)?;
        let e = solver.errors(&exact, t)?;
        info!("error against the exact solution: L2 {:.6e}, H1 {:.6e}", e.l2, e.h1);
        summary["l2_error"] = json!(e.l2);
        summary["h1_error"] = json!(e.h1);
    }
    let phi_ref = verification.as_ref().map_or(0.0, |v| v.initial);
    let mut kinetics_error = tot.kinetics_error;
    if kinetics_mode == Some(KineticsCheck::Column) {
        let u = verification.as_ref().map_or(1.0, |v| v.velocity);
        let kinetics = case_kinetics(lc);
        kinetics_error = solver.max_nodal_deviation(|x| kinetics.batch_exact(phi_ref, x[0] / u))?;
    }
    if kinetics_mode.is_some() {
        // Relative to the largest exact value, the initial/inlet one.
        let rel = kinetics_error / phi_ref;
        info!(
            "largest deviation from the exact {} solution: {rel:.3e} of the initial value",
            kinetics_mode.map_or("", KineticsCheck::name)
        );
        summary["max_rel_error"] = json!(rel);
    }
    if verification.as_ref().is_some_and(|v| v.check_jacobian) {
        let errors = run.solver.jacobian_blocks(&lc.case, t)?;
        super::report_jacobian_blocks(&mut summary, &errors);
    }
    let solver = &run.solver;
    let tm = solver.timings;
    run.timers.0.insert("matrix_setup", tm.matrix_setup);
    run.timers.0.insert("assembly", tm.assembly);
    run.timers.0.insert("jacobian_assembly", tm.jacobian_assembly);
    run.timers.0.insert("solve", tm.solve);
    let mut wall: BTreeMap<String, f64> = run.timers.0.iter().map(|(k, v)| (k.to_string(), *v)).collect();
    wall.insert("total".into(), t_start.elapsed().as_secs_f64());
    summary["wall_time"] = json!(wall);
    Ok(summary)
}
