//! `biofilm run` for scalar transport and diffusion, steady or transient:
//! the mass balance per step, errors against exact or kinetic solutions.

use super::restart::{self, Resume};
use super::runner::{Advance, Inputs, Plan, Problem};
use super::summary::Results;
use crate::case::{KineticsCheck, LoadedCase, ProblemKind};
use crate::error::{Error, Result};
use crate::info;
use crate::io::checkpoint::Record;
use crate::io::{FieldWriter, TimeSeries};
use crate::physics::kinetics::Kinetics;
use crate::physics::transport::{self, Transport, TransportStep};
use std::collections::BTreeMap;

/// The kinetics of the first material that has any (for comparisons).
fn case_kinetics(lc: &LoadedCase) -> Kinetics {
    lc.case
        .materials
        .values()
        .map(transport::kinetics_of)
        .find(|k| *k != Kinetics::None)
        .unwrap_or(Kinetics::None)
}

/// The mass balance and kinetics error over the steps, for the summary.
#[derive(Default)]
struct Balance {
    sum_max: f64,
    term_max: f64,
    rel_step_max: f64,
    kinetics_error: f64,
}

impl Balance {
    fn add(&mut self, r: &TransportStep) {
        let b = r.balance;
        self.sum_max = self.sum_max.max(b.sum().abs());
        self.term_max = self.term_max.max(b.largest_term());
        if b.largest_term() > 0.0 {
            self.rel_step_max = self.rel_step_max.max(b.sum().abs() / b.largest_term());
        }
    }

    fn named(&self) -> [(&'static str, f64); 4] {
        [
            ("balance_sum_max", self.sum_max),
            ("balance_term_max", self.term_max),
            ("balance_rel_step_max", self.rel_step_max),
            ("kinetics_error", self.kinetics_error),
        ]
    }

    fn restore(res: &Resume) -> Result<Balance> {
        let v = |name| restart::total(&res.record, name).map_err(|e| res.damaged(e));
        Ok(Balance {
            sum_max: v("balance_sum_max")?,
            term_max: v("balance_term_max")?,
            rel_step_max: v("balance_rel_step_max")?,
            kinetics_error: v("kinetics_error")?,
        })
    }
}

/// The time series' columns of this case.
fn columns(lc: &LoadedCase, solver: &Transport, regions: &[String]) -> Vec<String> {
    let mut columns: Vec<String> = [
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

/// A transport or diffusion run: its solver, the time reached, the mass
/// balance so far.
pub(super) struct TransportRun<'a> {
    cx: Inputs<'a>,
    solver: Transport<'a>,
    /// Time reached.
    t: f64,
    balance: Balance,
    /// The linear solver has been named in the log (after the first step).
    announced: bool,
}

impl<'a> TransportRun<'a> {
    pub(super) fn new(cx: Inputs<'a>) -> Result<Self> {
        let mut solver = Transport::new(cx.lc, cx.discrete())?;
        let init = cx.lc.expr("initial.value", &cx.lc.case.initial.value)?;
        solver.set_initial(&init)?;
        Ok(TransportRun {
            cx,
            solver,
            t: 0.0,
            balance: Balance::default(),
            announced: false,
        })
    }

    fn field_name(&self) -> &'static str {
        if self.cx.lc.case.problem.kind == ProblemKind::Diffusion {
            "u"
        } else {
            "phi"
        }
    }

    /// The problem's columns of step `step`'s row, ending at `t`.
    fn row(&mut self, step: usize, r: &TransportStep) -> Result<Vec<f64>> {
        let (lo, hi, integral) = self.solver.statistics()?;
        if !(lo.is_finite() && hi.is_finite()) {
            return Err(Error::runtime(format!(
                "step {step}: the solution is not finite (NaN or Inf); reduce dt or check the case"
            )));
        }
        self.balance.add(r);
        let b = r.balance;
        let mut row = vec![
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
        if batch_kinetics(self.cx.lc) {
            let phi_ref = self.cx.lc.case.verification.as_ref().map_or(0.0, |v| v.initial);
            let exact = case_kinetics(self.cx.lc).batch_exact(phi_ref, self.t);
            let err = (hi - exact).abs().max((lo - exact).abs());
            self.balance.kinetics_error = self.balance.kinetics_error.max(err);
            row.extend([exact, err]);
        }
        Ok(row)
    }

    /// Errors against the exact solution and the kinetics of the case.
    fn errors_into(&self, results: &mut Results) -> Result<()> {
        let lc = self.cx.lc;
        let verification = lc.case.verification.as_ref();
        if let Some(e) = verification.and_then(|v| v.exact.clone()) {
            let exact = lc.expr("verification.exact", &e)?;
            let e = self.solver.errors(&exact, self.t)?;
            info!("error against the exact solution: L2 {:.6e}, H1 {:.6e}", e.l2, e.h1);
            results.set("l2_error", e.l2);
            results.set("h1_error", e.h1);
        }
        let Some(mode) = verification.and_then(|v| v.kinetics) else {
            return Ok(());
        };
        let phi_ref = verification.map_or(0.0, |v| v.initial);
        let mut kinetics_error = self.balance.kinetics_error;
        if mode == KineticsCheck::Column {
            let u = verification.map_or(1.0, |v| v.velocity);
            let kinetics = case_kinetics(lc);
            kinetics_error = self
                .solver
                .max_nodal_deviation(|x| kinetics.batch_exact(phi_ref, x[0] / u))?;
        }
        // Relative to the largest exact value, the initial/inlet one.
        let rel = kinetics_error / phi_ref;
        info!(
            "largest deviation from the exact {} solution: {rel:.3e} of the initial value",
            mode.name()
        );
        results.set("max_rel_error", rel);
        Ok(())
    }
}

impl Problem for TransportRun<'_> {
    fn plan(&self) -> Plan {
        Plan::of_case("transport", &self.cx)
    }

    fn time(&self) -> f64 {
        self.t
    }

    fn columns(&self) -> Vec<String> {
        columns(self.cx.lc, &self.solver, &self.cx.s.mesh.regions)
    }

    fn step(&mut self, step: usize) -> Result<Advance> {
        let r = self.solver.step(self.t).map_err(|e| e.at(format!("step {step}")))?;
        if !self.announced {
            info!(
                "solver: {} (options prefix -transport_)",
                self.solver.ksp_description()?
            );
            self.announced = true;
        }
        if self.cx.transient() {
            self.t += self.cx.lc.case.time.dt;
        }
        let row = self.row(step, &r)?;
        let progress = format!(
            "t={:.4e} newton {} ksp {}",
            self.t,
            r.solve.newton_iterations,
            r.solve.ksp_total()
        );
        Ok(Advance {
            report: r.solve,
            row,
            progress,
        })
    }

    fn write_fields(&mut self, w: &mut FieldWriter) -> Result<()> {
        if self.solver.mesh_moves() {
            w.write_geometry(self.solver.owned_coords())?;
        }
        let vals = self.solver.owned_node_values()?;
        let name = self.field_name();
        if self.solver.has_interface() {
            let j = self.solver.interface_flux_density();
            w.write_step(self.t, &[(name, 1, &vals), ("interface_flux", 1, &j)])?;
        } else {
            w.write_step(self.t, &[(name, 1, &vals)])?;
        }
        Ok(())
    }

    fn save(&self, r: &mut Record) -> Result<()> {
        let s = self.cx.s;
        // Each rank writes its owned nodes' rows (see `restart::put_layout`).
        r.node_rows
            .get_or_insert_with(|| crate::io::checkpoint::NodeRows::of(&s.mesh));
        r.put_node_rows("phi", 1, self.solver.owned_node_values()?);
        r.put("hidden", 1, self.solver.hidden_state().to_vec());
        restart::put_totals(r, &self.balance.named());
        Ok(())
    }

    fn restore(&mut self, res: &Resume, t: f64) -> Result<()> {
        let s = self.cx.s;
        let dense = res.record.reals("phi", s.global_nodes).map_err(|e| res.damaged(e))?;
        let hidden = res.record.reals("hidden", 3).map_err(|e| res.damaged(e))?;
        let values = crate::io::dense::scatter_nodes(&s.mesh, dense, 1, false);
        self.solver.resume(&values, t, [hidden[0], hidden[1], hidden[2]])?;
        self.balance = Balance::restore(res)?;
        self.t = t;
        Ok(())
    }

    fn summarise(&mut self, _series: &TimeSeries, results: &mut Results) -> Result<()> {
        let (phi_min, phi_max, phi_integral) = self.solver.statistics()?;
        let masses: BTreeMap<String, f64> = self.solver.region_masses()?.into_iter().collect();
        let b = &self.balance;
        results.set("u_min", phi_min);
        results.set("u_max", phi_max);
        results.set("u_integral", phi_integral);
        results.set("mass", masses);
        let relative = if b.term_max > 0.0 { b.sum_max / b.term_max } else { 0.0 };
        results.set("mass_balance_max_rel", relative);
        results.set("mass_balance_max_rel_per_step", b.rel_step_max);
        results.set("min_cell_jacobian", self.solver.min_jacobian);
        results.set("jacobian_assemblies", self.solver.timings.jacobian_assemblies);
        self.errors_into(results)?;
        if self.cx.lc.case.verification.as_ref().is_some_and(|v| v.check_jacobian) {
            let errors = self.solver.jacobian_blocks(&self.cx.lc.case, self.t)?;
            super::report_jacobian_blocks(results, &errors);
        }
        Ok(())
    }

    fn solver(&self) -> Result<String> {
        self.solver.ksp_description()
    }

    fn solve_parts(&self) -> Vec<(&'static str, f64)> {
        let tm = self.solver.timings;
        vec![
            ("matrix_setup", tm.matrix_setup),
            ("assembly", tm.assembly),
            ("jacobian_assembly", tm.jacobian_assembly),
            ("linear_solve", tm.solve),
        ]
    }
}
