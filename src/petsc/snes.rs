//! PETSc's nonlinear solver (SNES) for problems stated in Rust.
//!
//! A field states its problem as a [`NonlinearProblem`]: the residual F(x),
//! the Jacobian, and which states are admissible (an inverted cell or a
//! non-finite residual is a domain error, which SNES's line search and the
//! callers' step cutting handle). Every callback catches Rust errors and
//! panics and hands PETSc an error code; the message comes back from
//! [`Snes::solve`]. A solve succeeds only if SNES reports convergence: the
//! residual below its absolute or relative tolerance (the step tolerance is
//! off, so a stalled Newton method is never success).

use super::{chk, raw_comm, sys, Int, Ksp, Matrix, PetscError, Vector};
use mpi::topology::SimpleCommunicator;
use std::ffi::{CStr, CString};
use std::os::raw::c_void;

/// Whether a state is admissible.
#[derive(Debug, Clone, PartialEq)]
pub enum Eval {
    Ok,
    /// Outside the problem's domain (an inverted cell, a non-finite value):
    /// the line search backs off, or the solve stops with
    /// `DIVERGED_FUNCTION_DOMAIN` / `DIVERGED_JACOBIAN_DOMAIN`.
    Outside(String),
}

/// A nonlinear problem F(x) = 0 on owned global vectors.
pub trait NonlinearProblem {
    fn residual(&mut self, x: &Vector, f: &mut Vector) -> Result<Eval, String>;
    /// The Jacobian at `x` into `j` (the matrix given to [`Snes::new`]).
    fn jacobian(&mut self, x: &Vector, j: &mut Matrix) -> Result<Eval, String>;
    /// Modify the Newton update `-y` before the line search (e.g. shorten
    /// it so a positive field stays positive); true if changed.
    fn precheck(&mut self, _x: &Vector, _y: &mut Vector) -> Result<bool, String> {
        Ok(false)
    }
    /// An absolute tolerance on |F| that the problem learns while solving
    /// (asked before the solve and after every residual and Jacobian).
    fn absolute_tolerance(&self) -> Option<f64> {
        None
    }
    /// The problem's own line search (`-<prefix>snes_linesearch_type
    /// shell`): from `x` with residual `f` (norm `fnorm`) and the Newton
    /// direction `y` (the full step is x − y; `linear`: whether its linear
    /// solve converged, its iterations, and whether it kept the last
    /// preconditioner), put the new state into `x` and
    /// its residual into `f` and return the new |F|, or `None` if no step is
    /// acceptable.
    fn line_search(
        &mut self,
        _x: &mut Vector,
        _f: &mut Vector,
        _y: &Vector,
        _fnorm: f64,
        _linear: LinearOutcome,
    ) -> Result<Option<f64>, String> {
        Err("this problem has no line search of its own; choose another -snes_linesearch_type".into())
    }
    /// |F| of the iterate whose Jacobian is asked for next (told before
    /// every Jacobian).
    fn observe_norm(&mut self, _fnorm: f64) {}
    /// Whether the linear solver keeps its preconditioner for the next
    /// solve (asked after every Jacobian; `None`: PETSc's default).
    fn reuse_preconditioner(&self) -> Option<bool> {
        None
    }
    /// The most Krylov iterations of the next linear solve (asked after
    /// every Jacobian; `None`: leave the limit as it is).
    fn linear_iteration_limit(&self) -> Option<usize> {
        None
    }
    /// Convergence besides |F| ≤ max(atol, rtol |F0|) (tested after it):
    /// a residual that has reached the round-off floor of its terms.
    fn converged_at_floor(&mut self, _iteration: usize, _fnorm: f64) -> bool {
        false
    }
}

/// The linear solve of a Newton iteration, as PETSc did it.
#[derive(Debug, Clone, Copy)]
pub struct LinearOutcome {
    pub converged: bool,
    pub iterations: usize,
    /// The solve kept the preconditioner of the last one (the KSP's reuse
    /// flag as SNES left it).
    pub kept_preconditioner: bool,
}

/// What to try after a nonlinear solve failed for `reason`.
pub fn hint_for(reason: i32) -> &'static str {
    match reason {
        -4 => "; the residual is not finite: check the case's expressions, material values and time step at this time",
        -5 | -9 => "; reduce time.dt, or raise solver.newton_max_iterations",
        -3 => "; the linear solver failed: try a direct solve (-<prefix>pc_type lu -<prefix>pc_factor_mat_solver_type mumps)",
        -1 | -10 => "; a state outside the problem's domain (an inverted cell, a non-finite value): reduce time.dt",
        -6 => "; the line search failed: reduce time.dt or try -<prefix>snes_linesearch_type bt",
        _ => "",
    }
}

/// What a solve did.
#[derive(Debug, Clone, Default)]
pub struct SnesOutcome {
    /// PETSc's converged reason (> 0 converged, < 0 diverged).
    pub reason: i32,
    /// Newton iterations.
    pub iterations: usize,
    /// |F| at each iteration, from the initial one.
    pub residuals: Vec<f64>,
    /// Krylov iterations of each iteration's linear solve.
    pub linear_per_iteration: Vec<usize>,
}

impl SnesOutcome {
    pub fn converged(&self) -> bool {
        self.reason > 0
    }

    /// "after 3 iterations; |F|: 1.2e0 3.4e-5 …" for messages.
    pub fn history(&self) -> String {
        let norms: Vec<String> = self.residuals.iter().map(|v| format!("{v:.2e}")).collect();
        match norms.is_empty() {
            true => format!("after {} iterations", self.iterations),
            false => format!("after {} iterations; |F|: {}", self.iterations, norms.join(" ")),
        }
    }

    /// "`what` did not converge (REASON after … ; |F|: …)" and what to try.
    pub fn failure(&self, what: &str) -> String {
        format!(
            "{what} did not converge ({} {}){}",
            reason_name(self.reason),
            self.history(),
            hint_for(self.reason)
        )
    }
}

/// The problem and the first error of a solve, behind the callbacks.
struct Context<'a> {
    problem: &'a mut dyn NonlinearProblem,
    error: Option<String>,
}

/// Run `f` for a callback: errors and panics are kept in the context and
/// become a PETSc error code.
unsafe fn guarded(
    ctx: *mut c_void,
    f: impl FnOnce(&mut dyn NonlinearProblem) -> Result<(), String>,
) -> sys::PetscErrorCode {
    if ctx.is_null() {
        return sys::PETSC_ERR_ARG_WRONGSTATE as sys::PetscErrorCode;
    }
    let ctx = unsafe { &mut *(ctx as *mut Context) };
    let problem = &mut *ctx.problem;
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| f(problem)));
    let message = match outcome {
        Ok(Ok(())) => return 0,
        Ok(Err(e)) => e,
        Err(panic) => format!(
            "internal error (panic) in a nonlinear solver callback: {}",
            panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default()
        ),
    };
    ctx.error.get_or_insert(message);
    sys::PETSC_ERR_USER as sys::PetscErrorCode
}

unsafe extern "C" fn snes_function(snes: sys::SNES, x: sys::Vec, f: sys::Vec, ctx: *mut c_void) -> sys::PetscErrorCode {
    unsafe {
        guarded(ctx, |p| {
            let (xv, mut fv) = (Vector::borrowed(x), Vector::borrowed(f));
            let eval = p.residual(&xv, &mut fv)?;
            if let Some(atol) = p.absolute_tolerance() {
                set_atol(snes, atol).map_err(|e| e.to_string())?;
            }
            match eval {
                Eval::Ok => Ok(()),
                Eval::Outside(why) => {
                    crate::log::debug(&format!("nonlinear solve: residual outside the domain: {why}"));
                    chk(sys::SNESSetFunctionDomainError(snes)).map_err(|e| e.to_string())
                }
            }
        })
    }
}

unsafe extern "C" fn snes_jacobian(
    snes: sys::SNES,
    x: sys::Vec,
    j: sys::Mat,
    _p: sys::Mat,
    ctx: *mut c_void,
) -> sys::PetscErrorCode {
    unsafe {
        guarded(ctx, |p| {
            let (xv, mut jm) = (Vector::borrowed(x), Matrix::borrowed(j));
            let mut fnorm = 0.0;
            chk(sys::SNESGetFunctionNorm(snes, &mut fnorm)).map_err(|e| e.to_string())?;
            p.observe_norm(fnorm);
            let eval = p.jacobian(&xv, &mut jm)?;
            if let Some(atol) = p.absolute_tolerance() {
                set_atol(snes, atol).map_err(|e| e.to_string())?;
            }
            if let Some(reuse) = p.reuse_preconditioner() {
                // SNES sets the KSP's reuse flag from its preconditioner lag
                // after this callback returns (a flag set here would be
                // overwritten): -1 keeps the preconditioner, 1 rebuilds it.
                let lag = if reuse { -1 } else { 1 };
                chk(sys::SNESSetLagPreconditioner(snes, lag)).map_err(|e| e.to_string())?;
                // The lag reaches the outermost preconditioner only.
                let mut ksp: sys::KSP = std::ptr::null_mut();
                chk(sys::SNESGetKSP(snes, &mut ksp)).map_err(|e| e.to_string())?;
                super::ksp::set_reuse_inside(ksp, reuse).map_err(|e| e.to_string())?;
            }
            if let Some(limit) = p.linear_iteration_limit() {
                let mut ksp: sys::KSP = std::ptr::null_mut();
                chk(sys::SNESGetKSP(snes, &mut ksp)).map_err(|e| e.to_string())?;
                let d = sys::PETSC_DEFAULT as f64;
                chk(sys::KSPSetTolerances(ksp, d, d, d, limit as Int)).map_err(|e| e.to_string())?;
            }
            match eval {
                Eval::Ok => Ok(()),
                Eval::Outside(why) => {
                    crate::log::debug(&format!("nonlinear solve: Jacobian outside the domain: {why}"));
                    chk(sys::SNESSetJacobianDomainError(snes)).map_err(|e| e.to_string())
                }
            }
        })
    }
}

unsafe extern "C" fn snes_line_search(ls: sys::SNESLineSearch, ctx: *mut c_void) -> sys::PetscErrorCode {
    unsafe {
        guarded(ctx, |p| {
            let (mut x, mut f, mut y, mut w, mut g) = (
                std::ptr::null_mut(),
                std::ptr::null_mut(),
                std::ptr::null_mut(),
                std::ptr::null_mut(),
                std::ptr::null_mut(),
            );
            let (mut xnorm, mut fnorm, mut ynorm) = (0.0, 0.0, 0.0);
            let mut snes: sys::SNES = std::ptr::null_mut();
            let mut ksp: sys::KSP = std::ptr::null_mut();
            let mut reason: sys::KSPConvergedReason = 0;
            chk(sys::SNESLineSearchGetVecs(ls, &mut x, &mut f, &mut y, &mut w, &mut g)).map_err(|e| e.to_string())?;
            chk(sys::SNESLineSearchGetNorms(ls, &mut xnorm, &mut fnorm, &mut ynorm)).map_err(|e| e.to_string())?;
            chk(sys::SNESLineSearchGetSNES(ls, &mut snes)).map_err(|e| e.to_string())?;
            chk(sys::SNESGetKSP(snes, &mut ksp)).map_err(|e| e.to_string())?;
            chk(sys::KSPGetConvergedReason(ksp, &mut reason)).map_err(|e| e.to_string())?;
            let mut its: Int = 0;
            chk(sys::KSPGetIterationNumber(ksp, &mut its)).map_err(|e| e.to_string())?;
            let mut reused = sys::PETSC_FALSE;
            chk(sys::KSPGetReusePreconditioner(ksp, &mut reused)).map_err(|e| e.to_string())?;
            let linear = LinearOutcome {
                converged: reason > 0,
                iterations: its.max(0) as usize,
                kept_preconditioner: reused == sys::PETSC_TRUE,
            };
            let (mut xv, mut fv, yv) = (Vector::borrowed(x), Vector::borrowed(f), Vector::borrowed(y));
            match p.line_search(&mut xv, &mut fv, &yv, fnorm, linear)? {
                Some(new_fnorm) => {
                    let (xn, yn) = (
                        xv.norm2().map_err(|e| e.to_string())?,
                        yv.norm2().map_err(|e| e.to_string())?,
                    );
                    chk(sys::SNESLineSearchSetNorms(ls, xn, new_fnorm, yn)).map_err(|e| e.to_string())
                }
                None => {
                    chk(sys::SNESLineSearchSetReason(ls, sys::SNES_LINESEARCH_FAILED_USER)).map_err(|e| e.to_string())
                }
            }
        })
    }
}

/// PETSc's default test, then the problem's round-off floor.
unsafe extern "C" fn snes_converged(
    snes: sys::SNES,
    it: Int,
    xnorm: f64,
    snorm: f64,
    fnorm: f64,
    reason: *mut sys::SNESConvergedReason,
    ctx: *mut c_void,
) -> sys::PetscErrorCode {
    unsafe {
        let code = sys::SNESConvergedDefault(snes, it, xnorm, snorm, fnorm, reason, std::ptr::null_mut());
        if code != 0 || *reason != sys::SNES_CONVERGED_ITERATING || ctx.is_null() {
            return code;
        }
        guarded(ctx, |p| {
            if fnorm.is_finite() && p.converged_at_floor(it.max(0) as usize, fnorm) {
                *reason = sys::SNES_CONVERGED_FNORM_ABS;
            }
            Ok(())
        })
    }
}

/// After each Newton iteration: the Krylov iterations its linear solve took.
unsafe extern "C" fn snes_monitor(snes: sys::SNES, it: Int, _fnorm: f64, ctx: *mut c_void) -> sys::PetscErrorCode {
    if it == 0 || ctx.is_null() {
        return 0;
    }
    let linear = unsafe { &mut *(ctx as *mut Vec<usize>) };
    let mut ksp: sys::KSP = std::ptr::null_mut();
    let mut n: Int = 0;
    unsafe {
        if sys::SNESGetKSP(snes, &mut ksp) == 0 && sys::KSPGetIterationNumber(ksp, &mut n) == 0 {
            linear.push(n.max(0) as usize);
        }
    }
    0
}

unsafe extern "C" fn snes_precheck(
    _ls: sys::SNESLineSearch,
    x: sys::Vec,
    y: sys::Vec,
    changed: *mut sys::PetscBool,
    ctx: *mut c_void,
) -> sys::PetscErrorCode {
    unsafe {
        guarded(ctx, |p| {
            let (xv, mut yv) = (Vector::borrowed(x), Vector::borrowed(y));
            let did = p.precheck(&xv, &mut yv)?;
            *changed = if did { sys::PETSC_TRUE } else { sys::PETSC_FALSE };
            Ok(())
        })
    }
}

/// Only the absolute tolerance of `snes` changes.
fn set_atol(snes: sys::SNES, atol: f64) -> Result<(), PetscError> {
    let d = sys::PETSC_DEFAULT as f64;
    chk(unsafe { sys::SNESSetTolerances(snes, atol, d, d, sys::PETSC_DEFAULT, sys::PETSC_DEFAULT) })
}

/// A SNES with its own options prefix; its KSP and PC share it, so every
/// `-<prefix>ksp_*`/`-<prefix>pc_*` option applies to its linear solves.
pub struct Snes {
    raw: sys::SNES,
    prefix: String,
    /// Residual storage and the Jacobian matrix given to SNES.
    residual: Vector,
    /// The SNES's own KSP (a second reference; dropped after the SNES).
    ksp: Ksp,
    history: Vec<f64>,
    /// Krylov iterations of each Newton iteration's linear solve (filled by
    /// a monitor; boxed because PETSc holds the address of the Vec itself,
    /// which must not move with the Snes).
    #[allow(clippy::box_collection)]
    linear: Box<Vec<usize>>,
}

destroy_on_drop!(Snes, SNESDestroy);

/// The name of a converged reason (`CONVERGED_FNORM_RELATIVE`, …).
pub fn reason_name(reason: i32) -> String {
    let names = unsafe { sys::SNESConvergedReasons };
    // PETSc's table is indexed by the reason itself, -11 to 6.
    if names.is_null() || !(-11..=6).contains(&reason) {
        return format!("reason {reason}");
    }
    let p = unsafe { *names.offset(reason as isize) };
    if p.is_null() {
        return format!("reason {reason}");
    }
    unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
}

impl Snes {
    /// A Newton solver (`newtonls`, full steps) for `n_owned` unknowns per
    /// rank under `prefix`, with tolerances `rtol`/`atol` on |F| and at most
    /// `max_it` iterations; `-<prefix>snes_*` options override all of it.
    #[track_caller]
    pub fn new(
        comm: &SimpleCommunicator,
        prefix: &str,
        n_owned: usize,
        tolerances: Tolerances,
    ) -> Result<Snes, PetscError> {
        let mut raw: sys::SNES = std::ptr::null_mut();
        chk(unsafe { sys::SNESCreate(raw_comm(comm), &mut raw) })?;
        let p = CString::new(prefix).map_err(|_| PetscError::other("NUL in prefix"))?;
        chk(unsafe { sys::SNESSetOptionsPrefix(raw, p.as_ptr()) })?;
        let t = CString::new("newtonls").expect("no NUL");
        chk(unsafe { sys::SNESSetType(raw, t.as_ptr()) })?;
        let residual = Vector::new(comm, n_owned)?;
        let mut ksp_raw: sys::KSP = std::ptr::null_mut();
        chk(unsafe { sys::SNESGetKSP(raw, &mut ksp_raw) })?;
        let ksp = Ksp::adopt(ksp_raw, prefix)?;
        let mut s = Snes {
            raw,
            prefix: prefix.to_owned(),
            residual,
            ksp,
            history: vec![0.0; 1000],
            linear: Box::default(),
        };
        let lp = &mut *s.linear as *mut Vec<usize> as *mut c_void;
        chk(unsafe { sys::SNESMonitorSet(raw, Some(snes_monitor), lp, None) })?;
        s.set_tolerances(tolerances)?;
        // Full Newton steps unless the options ask for a line search.
        super::Options::insert_defaults(&format!("-{prefix}snes_linesearch_type basic"))?;
        chk(unsafe {
            sys::SNESSetConvergenceHistory(
                raw,
                s.history.as_mut_ptr(),
                std::ptr::null_mut(),
                s.history.len() as Int,
                sys::PETSC_TRUE,
            )
        })?;
        Ok(s)
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The linear solver (configure field splits, shells, … on it).
    pub fn ksp(&mut self) -> &mut Ksp {
        &mut self.ksp
    }

    #[track_caller]
    pub fn set_tolerances(&mut self, t: Tolerances) -> Result<(), PetscError> {
        // stol = 0: a small update is never convergence by itself. No
        // divergence test: a Newton method far from the solution may raise
        // |F| before it converges (the iteration limit still ends it).
        chk(unsafe { sys::SNESSetTolerances(self.raw, t.atol, t.rtol, 0.0, t.max_it as Int, -1) })?;
        chk(unsafe { sys::SNESSetDivergenceTolerance(self.raw, -1.0) })
    }

    /// The absolute tolerance alone (e.g. a round-off level found during a solve).
    #[track_caller]
    pub fn set_atol(&mut self, atol: f64) -> Result<(), PetscError> {
        set_atol(self.raw, atol)
    }

    /// How many failed linear solves a solve survives (its line search
    /// sees whether the last one converged).
    #[track_caller]
    pub fn set_max_linear_solve_failures(&mut self, n: usize) -> Result<(), PetscError> {
        chk(unsafe { sys::SNESSetMaxLinearSolveFailures(self.raw, n as Int) })
    }

    /// Read `-<prefix>snes_*`, `-<prefix>ksp_*`, `-<prefix>pc_*` (once the
    /// Jacobian is attached with [`Snes::set_jacobian`]).
    #[track_caller]
    pub fn set_from_options(&mut self) -> Result<(), PetscError> {
        chk(unsafe { sys::SNESSetFromOptions(self.raw) })
    }

    /// Attach the Jacobian matrix (also the preconditioning matrix).
    #[track_caller]
    pub fn set_jacobian(&mut self, j: &Matrix) -> Result<(), PetscError> {
        chk(unsafe { sys::SNESSetJacobian(self.raw, j.raw, j.raw, Some(snes_jacobian), std::ptr::null_mut()) })
    }

    /// Solve F(x) = 0 from `x` (overwritten with the solution). Converged
    /// or not, the outcome says what happened; an error means a callback
    /// Whether the line search is the problem's own (`shell`, see
    /// [`NonlinearProblem::line_search`]).
    pub fn line_search_is_shell(&self) -> Result<bool, PetscError> {
        let mut ls: sys::SNESLineSearch = std::ptr::null_mut();
        let mut t: sys::SNESLineSearchType = std::ptr::null();
        unsafe {
            chk(sys::SNESGetLineSearch(self.raw, &mut ls))?;
            chk(sys::SNESLineSearchGetType(ls, &mut t))?;
            Ok(!t.is_null() && std::ffi::CStr::from_ptr(t).to_bytes() == b"shell")
        }
    }

    /// failed (its message) or PETSc did.
    pub fn solve(&mut self, problem: &mut dyn NonlinearProblem, x: &mut Vector) -> Result<SnesOutcome, String> {
        if let Some(atol) = problem.absolute_tolerance() {
            self.set_atol(atol).map_err(|e| e.to_string())?;
        }
        self.linear.clear();
        let mut ctx = Context { problem, error: None };
        let cp = &mut ctx as *mut Context as *mut c_void;
        let code = unsafe {
            let mut ls: sys::SNESLineSearch = std::ptr::null_mut();
            let set = sys::SNESSetFunction(self.raw, self.residual.raw, Some(snes_function), cp);
            let set = set.max(sys::SNESSetJacobian(
                self.raw,
                std::ptr::null_mut(),
                std::ptr::null_mut(),
                Some(snes_jacobian),
                cp,
            ));
            let set = set.max(sys::SNESGetLineSearch(self.raw, &mut ls));
            let set = set.max(sys::SNESLineSearchSetPreCheck(ls, Some(snes_precheck), cp));
            let set = set.max(sys::SNESLineSearchShellSetUserFunc(ls, Some(snes_line_search), cp));
            let set = set.max(sys::SNESSetConvergenceTest(self.raw, Some(snes_converged), cp, None));
            if set != 0 {
                set
            } else {
                sys::SNESSolve(self.raw, std::ptr::null_mut(), x.raw)
            }
        };
        // The callbacks must not keep a pointer to this frame.
        unsafe {
            sys::SNESSetFunction(self.raw, self.residual.raw, Some(snes_function), std::ptr::null_mut());
            sys::SNESSetJacobian(
                self.raw,
                std::ptr::null_mut(),
                std::ptr::null_mut(),
                Some(snes_jacobian),
                std::ptr::null_mut(),
            );
        }
        if let Some(e) = ctx.error.take() {
            return Err(e);
        }
        chk(code).map_err(|e| e.to_string())?;
        self.outcome().map_err(|e| e.to_string())
    }

    fn outcome(&self) -> Result<SnesOutcome, PetscError> {
        let (mut reason, mut its, mut n) = (0, 0, 0);
        let mut hist: *mut f64 = std::ptr::null_mut();
        unsafe {
            chk(sys::SNESGetConvergedReason(self.raw, &mut reason))?;
            chk(sys::SNESGetIterationNumber(self.raw, &mut its))?;
            chk(sys::SNESGetConvergenceHistory(
                self.raw,
                &mut hist,
                std::ptr::null_mut(),
                &mut n,
            ))?;
        }
        let residuals = if hist.is_null() {
            Vec::new()
        } else {
            unsafe { std::slice::from_raw_parts(hist, n.max(0) as usize) }.to_vec()
        };
        Ok(SnesOutcome {
            reason,
            iterations: its.max(0) as usize,
            residuals,
            linear_per_iteration: (*self.linear).clone(),
        })
    }

    /// "newtonls (basic line search) with gmres + hypre" for logs.
    pub fn description(&self) -> Result<String, PetscError> {
        let mut t: sys::SNESType = std::ptr::null();
        chk(unsafe { sys::SNESGetType(self.raw, &mut t) })?;
        let name = if t.is_null() {
            String::new()
        } else {
            unsafe { CStr::from_ptr(t) }.to_string_lossy().into_owned()
        };
        Ok(format!(
            "{name} with {} + {}",
            self.ksp.ksp_type()?,
            self.ksp.pc_type()?
        ))
    }
}

/// SNES tolerances on |F| and the iteration limit.
#[derive(Debug, Clone, Copy)]
pub struct Tolerances {
    pub rtol: f64,
    pub atol: f64,
    pub max_it: usize,
}
