//! `biofilm run` for fluid cases: steady or transient Navier–Stokes, with
//! forces, pressure probes and errors against exact solutions.

use super::restart::{self, Resume};
use super::runner::{Advance, Inputs, Plan, Problem};
use super::summary::Results;
use crate::error::Result;
use crate::expr::Expr;
use crate::info;
use crate::io::checkpoint::Record;
use crate::io::{FieldWriter, TimeSeries};
use crate::physics::fluid::Fluid;

pub(super) const FORCE_NAMES: [&str; 3] = ["drag", "lift", "force_z"];

/// A fluid run: the solver and what the last step observed.
pub(super) struct FluidRun<'a> {
    cx: Inputs<'a>,
    fluid: Fluid<'a>,
    force: Vec<f64>,
}

impl<'a> FluidRun<'a> {
    pub(super) fn new(cx: Inputs<'a>) -> Result<Self> {
        let time = &cx.lc.case.time;
        let dt = (!time.steady).then_some(time.dt);
        let fluid = Fluid::new(cx.lc, cx.discrete(), dt)?;
        Ok(FluidRun {
            cx,
            fluid,
            force: Vec::new(),
        })
    }

    fn steady(&self) -> bool {
        self.cx.lc.case.time.steady
    }

    /// Forces and probe pressures after a solve.
    fn observe(&mut self) -> Result<Vec<f64>> {
        let fc = &self.cx.lc.case.fluid;
        self.force = if fc.force_tags.is_empty() {
            Vec::new()
        } else {
            self.fluid.force(&fc.force_tags)?
        };
        let mut row = self.force.clone();
        for point in fc.pressure_probes.values() {
            row.push(self.fluid.pressure_at(point)?.0);
        }
        Ok(row)
    }

    fn forces_into(&self, results: &mut Results) {
        let fc = &self.cx.lc.case.fluid;
        if self.force.is_empty() {
            return;
        }
        for (name, f) in FORCE_NAMES.iter().zip(&self.force) {
            results.set(*name, f);
        }
        if fc.force_coefficient_scale > 0.0 {
            results.set("c_d", fc.force_coefficient_scale * self.force[0]);
            results.set("c_l", fc.force_coefficient_scale * self.force[1]);
        }
    }

    fn probes_into(&mut self, results: &mut Results) -> Result<()> {
        let fc = &self.cx.lc.case.fluid;
        for (name, point) in &fc.pressure_probes {
            let (p, distance) = self.fluid.pressure_at(point)?;
            results.set(format!("p_{name}"), p);
            results.set(format!("probe_distance_{name}"), distance);
        }
        if let [a, b] = &fc.pressure_difference[..] {
            let p = |n: &String| results.f64(&format!("p_{n}")).unwrap_or(0.0);
            let delta = p(a) - p(b);
            results.set("delta_p", delta);
        }
        Ok(())
    }

    /// Errors against the exact velocity and pressure of the case.
    fn errors_into(&mut self, results: &mut Results) -> Result<()> {
        let lc = self.cx.lc;
        let Some(v) = lc.case.verification.as_ref().filter(|v| !v.exact_velocity.is_empty()) else {
            return Ok(());
        };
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
        let (eu, ep) = self.fluid.errors(&exact_u, exact_p.as_ref())?;
        results.set("velocity_l2_error", eu);
        if exact_p.is_some() {
            results.set("pressure_l2_error", ep);
        }
        results.set(
            "velocity_max_nodal_error",
            self.fluid.max_nodal_velocity_error(&exact_u)?,
        );
        info!("velocity L2 error {eu:.4e}, pressure L2 error {ep:.4e}");
        Ok(())
    }
}

impl Problem for FluidRun<'_> {
    fn plan(&self) -> Plan {
        Plan::of_case("fluid", &self.cx)
    }

    fn time(&self) -> f64 {
        self.fluid.time
    }

    fn columns(&self) -> Vec<String> {
        let fc = &self.cx.lc.case.fluid;
        let mut columns = Vec::new();
        if !fc.force_tags.is_empty() {
            columns.extend(FORCE_NAMES[..self.cx.s.mesh.dim].iter().map(|c| c.to_string()));
        }
        columns.extend(fc.pressure_probes.keys().map(|k| format!("p_{k}")));
        columns
    }

    fn step(&mut self, _step: usize) -> Result<Advance> {
        let report = if self.steady() {
            let r = self.fluid.solve_steady()?;
            info!(
                "steady: {} Newton iterations, |R|: {}; GMRES iterations {:?}",
                r.newton_iterations,
                super::residual_list(&r.residuals),
                r.ksp_iterations
            );
            r
        } else {
            self.fluid.step()?
        };
        let row = self.observe()?;
        let progress = format!(
            "t={:.4e} Newton {} GMRES {:?}",
            self.fluid.time, report.newton_iterations, report.ksp_iterations
        );
        Ok(Advance { report, row, progress })
    }

    fn write_fields(&mut self, w: &mut FieldWriter) -> Result<()> {
        if self.fluid.moves() {
            w.write_geometry(&self.fluid.owned_coordinates())?;
        }
        let (u, p) = self.fluid.owned_values()?;
        let dim = self.cx.s.mesh.dim;
        w.write_step(self.fluid.time, &[("velocity", dim, &u), ("pressure", 1, &p)])?;
        Ok(())
    }

    fn save(&self, r: &mut Record) -> Result<()> {
        restart::put_layout(r, "state", self.cx.s, &self.fluid.local_state()?);
        Ok(())
    }

    fn restore(&mut self, res: &Resume, t: f64) -> Result<()> {
        self.fluid.resume(&restart::get_layout(res, "state", self.cx.s)?, t)?;
        self.observe()?;
        Ok(())
    }

    fn summarise(&mut self, _series: &TimeSeries, results: &mut Results) -> Result<()> {
        self.forces_into(results);
        self.probes_into(results)?;
        self.errors_into(results)?;
        if self.cx.lc.case.verification.as_ref().is_some_and(|v| v.check_jacobian) {
            let errors = self.fluid.jacobian_blocks(&self.cx.lc.case)?;
            super::report_jacobian_blocks(results, &errors);
        }
        for key in ["drag", "lift", "c_d", "c_l", "delta_p"] {
            if let Some(v) = results.f64(key) {
                info!("{key} = {v:.8}");
            }
        }
        Ok(())
    }

    fn solver(&self) -> Result<String> {
        self.fluid.ksp_description()
    }
}
