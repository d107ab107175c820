//! The monolithic FSI step as a SNES problem, with the kept-Jacobian
//! (Newton-chord) strategy.
//!
//! SNES runs the Newton iteration and decides convergence. The Jacobian
//! callback decides whether to assemble a fresh Jacobian or keep the last
//! one (a kept matrix is not touched, so the preconditioner is kept: with
//! LU one triangular solve is the update; with fieldsplit, within a step,
//! one outer solve with the kept blocks):
//! it is kept while the iterations since its assembly contract |R| by at
//! least `fsi.jacobian_reuse_contraction` on average, no single iteration
//! stalls, and the tolerance stays within reach. The problem's own line
//! search (`-fsi_snes_linesearch_type shell`, the default) applies the
//! Anderson acceleration of the kept-Jacobian iterations, halves an update
//! that would invert a cell, and undoes a kept Jacobian's update that raised
//! |R| (the next Jacobian is then fresh). Any PETSc line search can replace
//! it; inverted cells are then domain errors that it backs off from.
//!
//! Whether the next iteration keeps the Jacobian is decided as soon as its
//! residual is known, so that a kept Jacobian's residual can be turned into
//! the frame it was assembled in (`fsi.corotate`, see [`Corotation`]).

use super::corotation::Corotation;
use super::{chord_keeps_pace, Fsi, JacobianInputs, Reuse, Rows};
use crate::error::{Error, Result};
use crate::petsc::{Eval, LinearOutcome, Matrix, NonlinearProblem, Vector};
use crate::physics::StepReport;
use std::time::Instant;

/// Relative round-off of the assembled residual against the size of its
/// terms (|J x| on the free rows): its absolute tolerance, so that a state
/// that is already converged (a steady state reached) converges.
const ROUND_OFF: f64 = 1e-13;

/// One FSI step's (or the steady problem's) nonlinear solve.
pub(super) struct FsiStep<'a, 'm> {
    pub fsi: &'a mut Fsi<'m>,
    dt: f64,
    /// The values of the owned constrained rows at the new level.
    constrained: Vec<f64>,
    /// |R| of the current iterate, the first one, and the one before the
    /// last update.
    norm: f64,
    first: f64,
    before_update: f64,
    /// |R| at the step's start (transient runs): the tolerance is
    /// `newton_rtol` times it, or times `first` if that is larger.
    start: Option<f64>,
    /// |R| and the iteration where the current Jacobian took over.
    base: (f64, usize),
    iteration: usize,
    /// The current Newton direction comes from a kept Jacobian; the last
    /// one's factorisation was reused as a preconditioner (GMRES mode).
    kept: bool,
    reused: bool,
    /// The next Jacobian must be fresh (an undone or failed update).
    force_fresh: bool,
    /// The last update was made with a freshly assembled Jacobian.
    fresh_update: bool,
    anderson: crate::coupling::anderson::Anderson,
    /// Local values (ghosts included) of the state last loaded, and the
    /// work vectors of an update: kept for the whole step.
    local: Vec<f64>,
    vectors: Option<UpdateVectors>,
    /// The next Newton iteration keeps the Jacobian.
    keep_next: bool,
    /// The rotation the current residual was turned by (identity when the
    /// Jacobian is fresh or `fsi.corotate` is off).
    corotation: Corotation,
    /// [`Self::decide`] ran for the coming iteration; it does not when a
    /// PETSc line search replaces the problem's own, which alone turns the
    /// update back (so then nothing is turned).
    decided: bool,
    own_search: bool,
    pub report: StepReport,
    /// Set when PETSc kept or rebuilt the preconditioner against the
    /// loop's count (a defect, reported as such).
    pub mismatch: Option<String>,
}

/// The vectors an update works with (the size of the iterate).
struct UpdateVectors {
    /// The accelerated update, the trial iterate, and the iterate and
    /// residual before the update (to undo it).
    delta: Vector,
    trial: Vector,
    x_old: Vector,
    f_old: Vector,
    /// The Newton direction turned back from the kept Jacobian's frame.
    turned: Vector,
}

impl UpdateVectors {
    fn like(x: &Vector) -> Result<UpdateVectors> {
        Ok(UpdateVectors {
            delta: x.duplicate()?,
            trial: x.duplicate()?,
            x_old: x.duplicate()?,
            f_old: x.duplicate()?,
            turned: x.duplicate()?,
        })
    }
}

impl<'a, 'm> FsiStep<'a, 'm> {
    /// One step's solve; `own_search`: the problem's own line search runs.
    pub fn new(fsi: &'a mut Fsi<'m>, t_new: f64, own_search: bool) -> FsiStep<'a, 'm> {
        let dt = fsi.transient.as_ref().map_or(0.0, |t| t.dt);
        let (idx, val) = fsi.dirichlet_entries(t_new);
        let constrained = crate::physics::owned_values_of(&fsi.dirichlet_rows, &idx, &val);
        let anderson = crate::coupling::anderson::Anderson::new(fsi.anderson_depth);
        let start = fsi.start_norm.take();
        FsiStep {
            fsi,
            dt,
            constrained,
            norm: f64::INFINITY,
            first: 0.0,
            before_update: f64::INFINITY,
            start,
            base: (f64::INFINITY, 0),
            iteration: 0,
            kept: false,
            reused: false,
            force_fresh: false,
            fresh_update: false,
            anderson,
            local: Vec::new(),
            vectors: None,
            keep_next: false,
            corotation: Corotation::default(),
            decided: false,
            own_search,
            report: StepReport::default(),
            mismatch: None,
        }
    }

    /// The iterate `x`, with the constrained values, into the solver's
    /// state, and its local values into `self.local`.
    fn load(&mut self, x: &Vector) -> Result<()> {
        let rows = (&self.fsi.dirichlet_rows[..], &self.constrained[..]);
        let start = self.fsi.layout.rank_start;
        crate::physics::constrained_local_into(&mut self.fsi.state, x, rows, start, &mut self.local)
    }

    /// The residual at `x` into `f` (zero on Dirichlet rows) and its norm,
    /// or why `x` is not admissible.
    fn residual_at(&mut self, x: &Vector, f: &mut Vector) -> Result<std::result::Result<f64, String>> {
        self.load(x)?;
        self.residual_of_loaded(x, f)
    }

    /// |R| at `x` (residual into `f`), None when `x` is not admissible.
    pub(super) fn residual_norm(&mut self, x: &Vector, f: &mut Vector) -> Result<Option<f64>> {
        Ok(self.residual_at(x, f)?.ok())
    }

    /// The |R| Newton stops at: `newton_rtol` times the larger of the
    /// step's start and its first iterate.
    fn target(&self) -> f64 {
        self.fsi.newton_rtol * self.first.max(self.start.unwrap_or(0.0))
    }

    /// [`Self::residual_at`] for the `x` that [`Self::load`] has just loaded.
    fn residual_of_loaded(&mut self, x: &Vector, f: &mut Vector) -> Result<std::result::Result<f64, String>> {
        let clock = Instant::now();
        let (r, min_j) = self.fsi.assemble_rows(&self.local, Rows::Coupled, false)?;
        self.report.residual_seconds += clock.elapsed().as_secs_f64();
        let min_j = self.fsi.global_min(min_j);
        if min_j <= 0.0 {
            return Ok(Err(format!("an element inverted (Jacobian {min_j:.3e})")));
        }
        let start = self.fsi.layout.rank_start;
        crate::physics::local_to_global_into(&self.fsi.layout, &r, f)?;
        crate::physics::zero_rows(f, &self.fsi.dirichlet_rows, start)?;
        crate::physics::constraint_residual(f, x, &self.fsi.dirichlet_rows, &self.constrained, start)?;
        let norm = f.norm2()?;
        if !norm.is_finite() {
            return Ok(Err("the residual is not finite".into()));
        }
        Ok(Ok(norm))
    }

    /// Whether the Jacobian in the matrix serves this iteration too.
    fn keep_jacobian(&self) -> bool {
        let f = &self.fsi;
        let c = f.jacobian_reuse_contraction;
        if c <= 0.0 || f.refactor || self.dt != f.factored_dt || self.force_fresh {
            return false;
        }
        if self.iteration == 0 && !f.reuse.factors_every_jacobian() {
            // A checkpoint keeps the inputs of a kept preconditioner, not of
            // a kept fieldsplit Jacobian: each step starts with a fresh one.
            return false;
        }
        let (base_norm, base_iteration) = self.base;
        let since = self.iteration - base_iteration;
        let average = if since > 0 {
            (self.norm / base_norm).powf(1.0 / since as f64)
        } else {
            0.0
        };
        // Slow: on average over two or more iterations, stalling in one, or
        // too slow to reach the tolerance before the iteration limit (a
        // failed step would be cut, which upsets the θ-scheme's forces).
        let left = f.newton_max.saturating_sub(self.iteration);
        let slow = (since >= 2 && average > c)
            || self.norm > 0.5 * self.before_update
            || (since >= 1 && !chord_keeps_pace(average, self.norm, self.target(), left));
        !slow
    }

    /// Decide whether the next iteration keeps the Jacobian, once the
    /// residual `f` at the loaded iterate is known; a kept Jacobian's
    /// residual is turned into its frame.
    fn decide(&mut self, f: &mut Vector) -> Result<()> {
        if self.iteration == 0 {
            self.base = (self.norm, 0);
        }
        self.keep_next = self.keep_jacobian();
        self.decided = true;
        let turn = self.keep_next && self.fsi.corotate && self.own_search;
        // The kept Jacobian's own state (with LU also the factored one; a
        // kept fieldsplit preconditioner may be older than the Jacobian).
        self.corotation = match (&self.fsi.assembled_at, turn) {
            (Some(kept), true) => Corotation::between(self.fsi, &kept.iterate, &self.local),
            _ => Corotation::default(),
        };
        if crate::log::verbose() && !self.corotation.is_identity() {
            crate::log::debug(&format!(
                "fsi: kept Jacobian turned by up to {:.2e} rad",
                self.corotation.largest_turn()
            ));
        }
        self.corotation.turn_to_kept_frame(f)
    }

    fn jacobian_at(&mut self, x: &Vector) -> Result<()> {
        if !std::mem::take(&mut self.decided) {
            // A PETSc line search computed this residual.
            if self.iteration == 0 {
                self.base = (self.norm, 0);
            }
            self.keep_next = self.keep_jacobian();
            self.corotation = Corotation::default();
        }
        self.kept = self.keep_next;
        self.force_fresh = false;
        if !self.kept {
            self.base = (self.norm, self.iteration);
            self.load(x)?;
            let local = self.local.clone();
            let clock = Instant::now();
            if self.fsi.jacobian_reuse_contraction > 0.0 && self.fsi.reuse.factors_every_jacobian() {
                // A fresh Jacobian of the LU chord mode is always factored.
                self.fsi.refactor = true;
            }
            // A kept preconditioner keeps its PCD operators too.
            let keeps_preconditioner = self.keeps_preconditioner();
            if !std::mem::take(&mut self.fsi.jacobian_at_state) {
                self.fsi.assemble_jacobian(&local, !keeps_preconditioner)?;
            }
            self.report.jacobian_seconds += clock.elapsed().as_secs_f64();
            self.report.jacobians += 1;
            self.fsi.measure_residual_scale(x)?;
            self.fsi.assembled_at = Some(JacobianInputs {
                iterate: local,
                old: self.fsi.transient.as_ref().map_or(Vec::new(), |t| t.old.clone()),
                dt: self.dt,
            });
        }
        // A new matrix is factored unless its last factorisation is kept as
        // the preconditioner (GMRES mode).
        self.reused = self.keeps_preconditioner();
        if !self.kept && !self.reused {
            self.report.factorisations += 1;
            self.fsi.factored_at = self.fsi.assembled_at.clone();
            // Built for this Δt, whether or not its solve converges.
            self.fsi.factored_dt = self.dt;
        }
        self.iteration += 1;
        Ok(())
    }

    /// Whether this iteration's linear solve keeps the last preconditioner.
    fn keeps_preconditioner(&self) -> bool {
        self.fsi.reuse.enabled() && !self.fsi.refactor && self.dt == self.fsi.factored_dt
    }

    /// With `--verbose`: |R| by rows (structure and fluid-mesh displacement,
    /// velocity, pressure), to see where a kept Jacobian falls short.
    fn log_rows(&self, f: &Vector) -> Result<()> {
        if !crate::log::verbose() {
            return Ok(());
        }
        let [s, m, u, p] = self.fsi.norms_by_rows(f)?;
        crate::log::debug(&format!(
            "fsi: iteration {} ({}): |R| structure {s:.2e}, fluid mesh {m:.2e}, velocity {u:.2e}, pressure {p:.2e}",
            self.iteration,
            if self.kept { "kept Jacobian" } else { "fresh Jacobian" }
        ));
        Ok(())
    }

    /// The update −y into `delta`, Anderson-accelerated over the kept
    /// Jacobian's iterations; the plain update for the history.
    fn accelerated(&mut self, y: &Vector, delta: &mut Vector) -> Result<Option<Vec<f64>>> {
        delta.copy_from(y)?;
        delta.scale(-1.0)?;
        if self.fsi.jacobian_reuse_contraction <= 0.0 || self.fsi.anderson_depth == 0 {
            return Ok(None);
        }
        if !self.kept {
            self.anderson.reset();
        }
        let plain = delta.read(|v| v.to_vec())?;
        let step = self.anderson.update(self.fsi.comm, &plain);
        delta.write(|v| v.copy_from_slice(&step))?;
        Ok(Some(plain))
    }

    /// x + α δ with α halved while a cell would invert (at most to 1/64);
    /// the accepted x is loaded (see [`Self::load`]).
    fn admissible_step(&mut self, x: &mut Vector, delta: &Vector, trial: &mut Vector) -> Result<Option<f64>> {
        let mut alpha = 1.0;
        loop {
            trial.copy_from(x)?;
            trial.axpy(alpha, delta)?;
            self.load(trial)?;
            if self.fsi.min_cell_jacobian(&self.local) > 0.0 {
                x.copy_from(trial)?;
                return Ok(Some(alpha));
            }
            if alpha < 1.0 / 64.0 {
                return Ok(None);
            }
            alpha *= 0.5;
            crate::log::debug(&format!("fsi: Newton update halved to {alpha} (a cell would invert)"));
        }
    }

    /// The linear solve did not converge: give up, unless it was the kept
    /// factorisation's (then the next iteration factors the Jacobian).
    fn after_unconverged_solve(&mut self, fnorm: f64) -> Option<f64> {
        if !self.reused {
            return None;
        }
        crate::log::debug("fsi: the kept factorisation did not converge; refactoring");
        self.fsi.refactor = true;
        self.force_fresh = true;
        Some(fnorm)
    }

    /// The accelerated, admissible update from `x` (residual `f`) along −`y`;
    /// the new |R|, or None when no admissible update exists.
    fn update(
        &mut self,
        (x, f): (&mut Vector, &mut Vector),
        y: &Vector,
        fnorm: f64,
        iterations: usize,
    ) -> Result<Option<f64>> {
        let mut v = match self.vectors.take() {
            Some(v) => v,
            None => UpdateVectors::like(x)?,
        };
        let result = self.update_with(&mut v, (x, f), y, fnorm, iterations);
        self.vectors = Some(v);
        result
    }

    fn update_with(
        &mut self,
        v: &mut UpdateVectors,
        (x, f): (&mut Vector, &mut Vector),
        y: &Vector,
        fnorm: f64,
        iterations: usize,
    ) -> Result<Option<f64>> {
        self.fsi.factored_dt = self.dt;
        if !self.reused {
            self.fsi.fresh_iterations = iterations;
        }
        self.fsi.refactor = self.fsi.reuse.exceeded(iterations, self.fsi.fresh_iterations);
        let y = if self.corotation.is_identity() {
            y
        } else {
            v.turned.copy_from(y)?;
            self.corotation.turn_to_current_frame(&mut v.turned)?;
            &v.turned
        };
        let plain = self.accelerated(y, &mut v.delta)?;
        v.x_old.copy_from(x)?;
        v.f_old.copy_from(f)?;
        let Some(alpha) = self.admissible_step(x, &v.delta, &mut v.trial)? else {
            return Ok(None);
        };
        let norm = match self.residual_of_loaded(x, f)? {
            Ok(n) => n,
            Err(why) => {
                crate::log::debug(&format!("fsi: {why} after the update"));
                return Ok(None);
            }
        };
        if self.kept && norm > fnorm && norm > self.target() {
            // A stale Jacobian's update that raised |R| is undone; the next
            // Jacobian is fresh.
            crate::log::debug("fsi: the kept Jacobian's update raised |R|; undone");
            x.copy_from(&v.x_old)?;
            f.copy_from(&v.f_old)?;
            self.force_fresh = true;
            self.load(x)?;
            // The next Jacobian is fresh, in the current frame.
            self.corotation.turn_to_current_frame(f)?;
            self.keep_next = false;
            self.corotation = Corotation::default();
            return Ok(Some(fnorm));
        }
        if let Some(p) = plain {
            let applied = v.delta.read(|d| d.iter().map(|d| alpha * d).collect())?;
            self.anderson.applied(p, applied);
        }
        self.fresh_update = !self.kept;
        self.before_update = fnorm;
        self.norm = norm;
        self.log_rows(f)?;
        self.decide(f)?;
        Ok(Some(norm))
    }
}

impl NonlinearProblem for FsiStep<'_, '_> {
    fn residual(&mut self, x: &Vector, f: &mut Vector) -> std::result::Result<Eval, String> {
        match self.residual_at(x, f).map_err(|e| e.0)? {
            Ok(norm) => {
                // SNES asks for the first residual only; the line search
                // computes the others.
                if self.iteration == 0 {
                    self.norm = norm;
                    self.log_rows(f).map_err(|e| e.0)?;
                    self.decide(f).map_err(|e| e.0)?;
                }
                Ok(Eval::Ok)
            }
            Err(why) => Ok(Eval::Outside(why)),
        }
    }

    fn observe_norm(&mut self, fnorm: f64) {
        if self.iteration == 0 {
            self.first = fnorm;
            if let Some(start) = self.start {
                crate::log::debug(&format!(
                    "fsi: |R| {start:.3e} at the step's start, {fnorm:.3e} at the predicted first iterate"
                ));
            }
        }
        self.norm = fnorm;
    }

    fn jacobian(&mut self, x: &Vector, _j: &mut Matrix) -> std::result::Result<Eval, String> {
        self.jacobian_at(x).map(|_| Eval::Ok).map_err(|e| e.0)
    }

    fn reuse_preconditioner(&self) -> Option<bool> {
        Some(self.reused)
    }

    fn linear_iteration_limit(&self) -> Option<usize> {
        let configured = self.fsi.linear_max_iterations?;
        match self.fsi.reuse {
            // A kept block preconditioner that needs more than the allowed
            // growth is rebuilt at once (the solve counts as unconverged).
            Reuse::Growth(factor) if self.reused => {
                let allowed = (factor * self.fsi.fresh_iterations.max(1) as f64).ceil() as usize;
                Some(allowed.min(configured))
            }
            _ => Some(configured),
        }
    }

    fn absolute_tolerance(&self) -> Option<f64> {
        let start = self.fsi.newton_rtol * self.start.unwrap_or(0.0);
        Some((ROUND_OFF * self.fsi.residual_scale).max(start).max(f64::MIN_POSITIVE))
    }

    fn line_search(
        &mut self,
        x: &mut Vector,
        f: &mut Vector,
        y: &Vector,
        fnorm: f64,
        linear: LinearOutcome,
    ) -> std::result::Result<Option<f64>, String> {
        if !self.kept && linear.kept_preconditioner != self.reused {
            // The counts in the summary (factorisations) follow `reused`.
            let why = format!(
                "fsi: the linear solve {} the preconditioner, the Newton loop expected it {} (a defect: please report it)",
                if linear.kept_preconditioner { "kept" } else { "rebuilt" },
                if self.reused { "kept" } else { "rebuilt" }
            );
            self.mismatch = Some(why.clone());
            return Err(why);
        }
        let (converged, iterations) = (linear.converged, linear.iterations);
        if !converged {
            let retry = self.after_unconverged_solve(fnorm);
            if retry.is_some() {
                self.corotation.turn_to_current_frame(f).map_err(|e| e.0)?;
                self.corotation = Corotation::default();
                self.keep_next = false;
            }
            return Ok(retry);
        }
        self.update((x, f), y, fnorm, iterations).map_err(|e| e.0)
    }

    fn converged_at_floor(&mut self, _iteration: usize, fnorm: f64) -> bool {
        // Round-off floor (a tiny |R0|, as at the start of a ramp): once |R|
        // is down by 1e5, an update with a fresh Jacobian that does not
        // halve it cannot do better; the step is accepted.
        let floor = self.fresh_update && fnorm > 0.5 * self.before_update && fnorm <= 1e-5 * self.first;
        if floor {
            crate::log::debug(&format!(
                "fsi: |R| = {fnorm:.3e} ({:.1e} |R0|) stalls at round-off; converged",
                fnorm / self.first
            ));
        }
        floor
    }
}

/// The error of a step whose nonlinear solve did not converge.
pub(super) fn not_converged(t_new: f64, outcome: &crate::petsc::SnesOutcome) -> Error {
    Error::runtime(outcome.failure(&format!("fsi: the nonlinear solve at t = {t_new:.6e}")))
}

impl Fsi<'_> {
    /// |R| on the structure's displacement rows, the fluid mesh's, the
    /// velocity rows and the pressure rows (collective).
    pub(super) fn norms_by_rows(&self, f: &Vector) -> Result<[f64; 4]> {
        use super::{DISPLACEMENT, PRESSURE, VELOCITY};
        use mpi::collective::SystemOperation;
        use mpi::traits::*;
        let start = self.layout.rank_start;
        let fields = &self.layout.fields;
        let mut sums = [0.0f64; 4];
        f.read(|v| {
            for n in 0..self.mesh.n_owned_nodes {
                let disp_slot = if self.on_structure[n] { 0 } else { 1 };
                for (field, slot) in [(DISPLACEMENT, disp_slot), (VELOCITY, 2), (PRESSURE, 3)] {
                    let field = &fields[field];
                    if field.node_dof[n] < 0 {
                        continue;
                    }
                    let k = field.node_dof[n] as usize - start;
                    sums[slot] += v[k..k + field.ncomp].iter().map(|x| x * x).sum::<f64>();
                }
            }
        })?;
        let mut all = [0.0f64; 4];
        self.comm
            .all_reduce_into(&sums[..], &mut all[..], SystemOperation::sum());
        Ok(all.map(f64::sqrt))
    }

    /// The smallest of every rank's `mine` (collective).
    pub(super) fn global_min(&self, mine: f64) -> f64 {
        use mpi::collective::SystemOperation;
        use mpi::traits::*;
        let mut all = 0.0f64;
        self.comm.all_reduce_into(&mine, &mut all, SystemOperation::min());
        all
    }

    /// |J x| on the free rows of the Jacobian just assembled (before the
    /// identity rows), kept as the largest so far.
    pub(super) fn measure_residual_scale(&mut self, x: &Vector) -> Result<()> {
        let mut jx = Vector::new(self.comm, self.layout.n_owned)?;
        self.jac.as_ref().expect("Jacobian present").mult(x, &mut jx)?;
        crate::physics::zero_rows(&mut jx, &self.dirichlet_rows, self.layout.rank_start)?;
        self.residual_scale = self.residual_scale.max(jx.norm2()?);
        crate::log::debug(&format!("fsi: |J x| so far {:.3e}", self.residual_scale));
        Ok(())
    }

    /// A fresh Jacobian at `local` (identity rows and columns for Dirichlet
    /// dofs), and with `with_pcd` the PCD operators when the solver uses them.
    pub(super) fn assemble_jacobian(&mut self, local: &[f64], with_pcd: bool) -> Result<()> {
        self.jac.as_mut().expect("Jacobian present").zero_entries()?;
        self.assemble_rows(local, Rows::Coupled, true)?;
        let jac = self.jac.as_mut().expect("Jacobian present");
        jac.assemble_constrained(&self.dirichlet_rows, self.comm)?;
        if with_pcd {
            self.update_pcd(local)?;
        }
        Ok(())
    }
}
