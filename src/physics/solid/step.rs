//! The nonlinear problems of a solid that SNES solves: a quasi-static
//! load step and a step of elastodynamics.

use super::*;

/// A solid's nonlinear step: the residual (zero on Dirichlet rows, or the
/// distance to their values) and the Jacobian, given f_int − f_ext.
pub(super) trait SolidStep {
    /// Values the residual is evaluated with on the constrained rows (the
    /// unknowns they eliminate), if it is.
    fn constrained(&self) -> Option<&[f64]> {
        None
    }
    fn residual(&mut self, solid: &mut Solid, x: &Vector, local: &[f64], f: &mut Vector) -> Result<Eval>;
    fn jacobian(&mut self, solid: &mut Solid, local: &[f64]) -> Result<Eval>;
    fn absolute_tolerance(&self) -> f64 {
        f64::MIN_POSITIVE
    }
}

/// Quasi-static equilibrium at a load factor.
pub(super) struct StaticStep {
    pub(super) factor: f64,
    /// The Dirichlet values at this factor (zero elsewhere).
    pub(super) target: Vector,
    /// The round-off level of the residual (see `Solid::measure_forces`).
    pub(super) floor: f64,
}

impl SolidStep for StaticStep {
    fn residual(&mut self, solid: &mut Solid, x: &Vector, local: &[f64], f: &mut Vector) -> Result<Eval> {
        let r = match solid.internal_residual(local, self.factor, false)? {
            Ok(r) => r,
            Err(why) => {
                return Ok(Eval::Outside(format!(
                    "{why} at load factor {}; use more solid.load_steps",
                    self.factor
                )))
            }
        };
        self.floor = solid.force_scale * ROUND_OFF;
        f.copy_from(&r)?;
        let start = solid.layout.rank_start;
        let rows: Vec<usize> = solid.dirichlet_rows.iter().map(|&r| r as usize - start).collect();
        let (g, u) = (
            self.target.read(|v| rows.iter().map(|&i| v[i]).collect::<Vec<f64>>())?,
            x.read(|v| rows.iter().map(|&i| v[i]).collect::<Vec<f64>>())?,
        );
        f.write(|v| rows.iter().enumerate().for_each(|(k, &i)| v[i] = u[k] - g[k]))?;
        Ok(Eval::Ok)
    }

    fn jacobian(&mut self, solid: &mut Solid, local: &[f64]) -> Result<Eval> {
        solid.jac.zero_entries()?;
        if let Err(why) = solid.internal_residual(local, self.factor, true)? {
            return Ok(Eval::Outside(why));
        }
        solid.jac.assemble()?;
        self.floor = solid.force_scale * ROUND_OFF;
        solid.jac.zero_rows(&solid.dirichlet_rows, 1.0)?;
        Ok(Eval::Ok)
    }

    fn absolute_tolerance(&self) -> f64 {
        self.floor.max(f64::MIN_POSITIVE)
    }
}

/// Relative round-off of an assembled force: many element contributions
/// summed per node, each to machine precision (CSM1's residual stalls at
/// 1.2e-13 of its element forces).
pub(super) const ROUND_OFF: f64 = 1e-12;

/// One step of elastodynamics: M a + θ r(d) + (1 − θ) r(dⁿ) = 0.
pub(super) struct DynamicStep {
    /// The prescribed displacements of the owned constrained rows.
    pub(super) constrained: Vec<f64>,
    /// The round-off level of the residual (see `Solid::measure_forces`).
    pub(super) floor: f64,
    /// The last state (local values) and its f_int − f_ext.
    pub(super) last: Option<(Vec<f64>, Vector)>,
}

impl SolidStep for DynamicStep {
    fn constrained(&self) -> Option<&[f64]> {
        Some(&self.constrained)
    }

    fn residual(&mut self, solid: &mut Solid, x: &Vector, local: &[f64], f: &mut Vector) -> Result<Eval> {
        let r_new = match solid.internal_residual(local, 1.0, false)? {
            Ok(r) => r,
            Err(why) => return Ok(Eval::Outside(format!("{why}; reduce dt"))),
        };
        self.floor = solid.force_scale * ROUND_OFF;
        let dy = solid.dynamics.as_ref().expect("start_dynamics first");
        let (dt, theta) = (dy.dt, dy.theta);
        // The acceleration of d with its constrained values.
        let acc = dy.rate(
            solid.comm,
            solid.u.vector(),
            (1.0 / (theta * dt * dt), -1.0 / (theta * dt)),
        )?;
        dy.mass.mult(&acc, f)?;
        f.axpy(theta, &r_new)?;
        f.axpy(1.0 - theta, &dy.r_old)?;
        let start = solid.layout.rank_start;
        crate::physics::constraint_residual(f, x, &solid.dirichlet_rows, &self.constrained, start)?;
        self.last = Some((local.to_vec(), r_new));
        Ok(Eval::Ok)
    }

    fn jacobian(&mut self, solid: &mut Solid, local: &[f64]) -> Result<Eval> {
        solid.jac.zero_entries()?;
        if let Err(why) = solid.internal_residual(local, 1.0, true)? {
            return Ok(Eval::Outside(why));
        }
        solid.jac.assemble()?;
        let dy = solid.dynamics.as_ref().expect("start_dynamics first");
        // J = θ K + M/(θΔt²)
        solid.jac.scale(dy.theta)?;
        solid.jac.axpy(1.0 / (dy.theta * dy.dt * dy.dt), &dy.mass)?;
        self.floor = solid.force_scale * ROUND_OFF;
        let n = solid.layout.n_owned;
        let (zero, mut b) = (Vector::new(solid.comm, n)?, Vector::new(solid.comm, n)?);
        solid.jac.zero_rows_columns(&solid.dirichlet_rows, 1.0, &zero, &mut b)?;
        Ok(Eval::Ok)
    }

    fn absolute_tolerance(&self) -> f64 {
        self.floor.max(f64::MIN_POSITIVE)
    }
}

/// A solid step as SNES sees it.
pub(super) struct SolidProblem<'a, 'm> {
    pub(super) solid: &'a mut Solid<'m>,
    pub(super) step: &'a mut dyn SolidStep,
}

impl NonlinearProblem for SolidProblem<'_, '_> {
    fn residual(&mut self, x: &Vector, f: &mut Vector) -> std::result::Result<Eval, String> {
        let local = self.solid.local_of(x, self.step.constrained()).map_err(|e| e.0)?;
        self.step.residual(self.solid, x, &local, f).map_err(|e| e.0)
    }

    fn jacobian(&mut self, x: &Vector, _j: &mut Matrix) -> std::result::Result<Eval, String> {
        let local = self.solid.local_of(x, self.step.constrained()).map_err(|e| e.0)?;
        self.step.jacobian(self.solid, &local).map_err(|e| e.0)
    }

    fn absolute_tolerance(&self) -> Option<f64> {
        Some(self.step.absolute_tolerance())
    }
}
