use super::{chk, raw_comm, sys, Int, Matrix, NullSpace, PetscError, Vector};
use mpi::topology::SimpleCommunicator;
use std::ffi::{CStr, CString};

/// A Krylov solver with its own options prefix (e.g. `transport_`), so every
/// option reads `-transport_ksp_type`, `-transport_pc_type`, ...
pub struct Ksp {
    pub(crate) raw: sys::KSP,
    prefix: String,
    /// Contexts that PETSc objects inside this solver point at (Rust
    /// preconditioners), dropped after KSPDestroy, which runs first in
    /// `drop`. Boxed: PETSc holds their addresses, which must not move
    /// when the Vec grows; type-erased: the solver only keeps them alive.
    pub(crate) contexts: Vec<Box<dyn std::any::Any>>,
}

destroy_on_drop!(Ksp, KSPDestroy);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvergedReason(pub i32);

impl ConvergedReason {
    #[track_caller]
    pub fn converged(self) -> bool {
        self.0 > 0
    }
}

/// What one linear solve did.
#[derive(Debug, Clone, Copy)]
pub struct SolveStats {
    pub iterations: usize,
    pub reason: ConvergedReason,
    pub residual_norm: f64,
}

/// Check the solver types named in the options database (and in the
/// case's `options`) for each prefix, by configuring a throw-away KSP and
/// PC from them: an unknown `-<prefix>ksp_type` or `-<prefix>pc_type` is
/// an error here, before the run writes anything.
pub fn check_solver_options(case_options: &str, prefixes: &[&str], comm: &SimpleCommunicator) -> Result<(), String> {
    super::Options::insert_defaults(case_options).map_err(|e| e.message)?;
    for p in prefixes {
        let mut ksp = Ksp::new(comm, p).map_err(|e| e.message)?;
        ksp.set_from_options()
            .map_err(|e| format!("the -{p} solver: {}; see -help for the types this PETSc has", e.message))?;
    }
    Ok(())
}

impl Ksp {
    #[track_caller]
    pub fn new(comm: &SimpleCommunicator, prefix: &str) -> Result<Ksp, PetscError> {
        let mut raw: sys::KSP = std::ptr::null_mut();
        chk(unsafe { sys::KSPCreate(raw_comm(comm), &mut raw) })?;
        let ksp = Ksp {
            raw,
            prefix: prefix.to_owned(),
            contexts: Vec::new(),
        };
        let p = CString::new(prefix).map_err(|_| PetscError::other("NUL in prefix"))?;
        chk(unsafe { sys::KSPSetOptionsPrefix(ksp.raw, p.as_ptr()) })?;
        Ok(ksp)
    }

    /// A second owner of an existing KSP (e.g. a SNES's): PETSc's reference
    /// count keeps it alive until both are gone.
    #[track_caller]
    pub(crate) fn adopt(raw: sys::KSP, prefix: &str) -> Result<Ksp, PetscError> {
        chk(unsafe { sys::PetscObjectReference(raw as sys::PetscObject) })?;
        Ok(Ksp {
            raw,
            prefix: prefix.to_owned(),
            contexts: Vec::new(),
        })
    }

    #[track_caller]
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    #[track_caller]
    pub fn set_operators(&mut self, a: &Matrix, p: &Matrix) -> Result<(), PetscError> {
        chk(unsafe { sys::KSPSetOperators(self.raw, a.raw, p.raw) })
    }

    /// Read `-<prefix>ksp_*`/`-<prefix>pc_*` from the options database.
    #[track_caller]
    pub fn set_from_options(&mut self) -> Result<(), PetscError> {
        chk(unsafe { sys::KSPSetFromOptions(self.raw) })
    }

    #[track_caller]
    pub fn set_up(&mut self) -> Result<(), PetscError> {
        chk(unsafe { sys::KSPSetUp(self.raw) })
    }

    /// Use the current content of `x` as the initial guess.
    #[track_caller]
    pub fn set_initial_guess_nonzero(&mut self, yes: bool) -> Result<(), PetscError> {
        let flag = if yes { sys::PETSC_TRUE } else { sys::PETSC_FALSE };
        chk(unsafe { sys::KSPSetInitialGuessNonzero(self.raw, flag) })
    }

    /// The most iterations a solve may take (`-<prefix>ksp_max_it`).
    #[track_caller]
    pub fn max_iterations(&self) -> Result<usize, PetscError> {
        let (mut rtol, mut abstol, mut dtol, mut maxits) = (0.0, 0.0, 0.0, 0 as Int);
        chk(unsafe { sys::KSPGetTolerances(self.raw, &mut rtol, &mut abstol, &mut dtol, &mut maxits) })?;
        Ok(maxits.max(0) as usize)
    }

    /// Keep the preconditioner (e.g. an LU factorisation) built for an
    /// earlier operator when the operator changes: the Krylov method then
    /// solves with the new operator, preconditioned by the old one.
    #[track_caller]
    pub fn set_reuse_preconditioner(&mut self, yes: bool) -> Result<(), PetscError> {
        let flag = if yes { sys::PETSC_TRUE } else { sys::PETSC_FALSE };
        chk(unsafe { sys::KSPSetReusePreconditioner(self.raw, flag) })?;
        set_reuse_inside(self.raw, yes)
    }

    /// Set up the solver and, inside its field splits, every inner solver
    /// from the operators now.
    #[track_caller]
    pub fn set_up_everything(&mut self) -> Result<(), PetscError> {
        self.set_up()?;
        set_up_inside(self.raw)
    }

    /// Solve; a diverged solve is reported as an error naming the prefix.
    #[track_caller]
    pub fn solve(&mut self, b: &Vector, x: &mut Vector) -> Result<SolveStats, PetscError> {
        let stats = self.try_solve(b, x)?;
        if stats.reason.0 < 0 {
            return Err(PetscError::other(format!(
                "linear solver -{}ksp diverged (reason {}, {} iterations, residual {:.3e}); try -{}pc_type lu or check the boundary conditions",
                self.prefix, stats.reason.0, stats.iterations, stats.residual_norm, self.prefix
            )));
        }
        Ok(stats)
    }

    /// Solve; a diverged solve is returned in `reason`, not as an error.
    #[track_caller]
    pub fn try_solve(&mut self, b: &Vector, x: &mut Vector) -> Result<SolveStats, PetscError> {
        chk(unsafe { sys::KSPSolve(self.raw, b.raw, x.raw) })?;
        let mut its: Int = 0;
        let mut reason: sys::KSPConvergedReason = 0;
        let mut rnorm = 0.0;
        unsafe {
            chk(sys::KSPGetIterationNumber(self.raw, &mut its))?;
            chk(sys::KSPGetConvergedReason(self.raw, &mut reason))?;
            chk(sys::KSPGetResidualNorm(self.raw, &mut rnorm))?;
        }
        Ok(SolveStats {
            iterations: its as usize,
            reason: ConvergedReason(reason),
            residual_norm: rnorm,
        })
    }

    /// Define a named split of the preconditioner (PCFIELDSPLIT), so options
    /// read `-<prefix>fieldsplit_<name>_pc_type`.
    #[track_caller]
    pub fn field_split(&mut self, split: Split, comm: &SimpleCommunicator) -> Result<(), PetscError> {
        let mut pc: sys::PC = std::ptr::null_mut();
        chk(unsafe { sys::KSPGetPC(self.raw, &mut pc) })?;
        pc_field_split(pc, split, None, comm)
    }

    /// A split whose block has the near-null space `near_null` (rigid-body
    /// modes for an elasticity block): PCFIELDSPLIT hands it to the block's
    /// matrix, where GAMG builds its coarse spaces from it.
    #[track_caller]
    pub fn field_split_with_near_null_space(
        &mut self,
        split: Split,
        near_null: &NullSpace,
        comm: &SimpleCommunicator,
    ) -> Result<(), PetscError> {
        let mut pc: sys::PC = std::ptr::null_mut();
        chk(unsafe { sys::KSPGetPC(self.raw, &mut pc) })?;
        pc_field_split(pc, split, Some(near_null), comm)
    }

    /// Splits of the `index`-th split's own PCFIELDSPLIT (a nested field
    /// split; indices in the numbering of that split's rows). Sets up the
    /// outer preconditioner first; returns false (and does nothing) when the
    /// inner preconditioner is not a field split.
    #[track_caller]
    pub fn nested_field_split(
        &mut self,
        index: usize,
        splits: &[Split],
        comm: &SimpleCommunicator,
    ) -> Result<bool, PetscError> {
        self.set_up()?;
        let sub = self.sub_ksp(index)?;
        unsafe {
            let mut inner: sys::PC = std::ptr::null_mut();
            chk(sys::KSPGetPC(sub, &mut inner))?;
            let mut t: sys::PCType = std::ptr::null();
            chk(sys::PCGetType(inner, &mut t))?;
            if t.is_null() || std::ffi::CStr::from_ptr(t).to_bytes() != b"fieldsplit" {
                return Ok(false);
            }
            for &split in splits {
                pc_field_split(inner, split, None, comm)?;
            }
        }
        Ok(true)
    }

    /// The `index`-th split's KSP of this solver's (set-up) PCFIELDSPLIT.
    #[track_caller]
    pub(crate) fn sub_ksp(&self, index: usize) -> Result<sys::KSP, PetscError> {
        sub_ksp_of(self.raw, index, &self.prefix)
    }

    /// Name of the configured preconditioner type (after set_from_options).
    #[track_caller]
    /// Whether the preconditioner is PCFIELDSPLIT (as set, by the options
    /// or the case's preset).
    pub fn uses_fieldsplit(&self) -> Result<bool, PetscError> {
        Ok(self.pc_type()? == "fieldsplit")
    }

    pub fn pc_type(&self) -> Result<String, PetscError> {
        let mut pc: sys::PC = std::ptr::null_mut();
        let mut t: sys::PCType = std::ptr::null();
        unsafe {
            chk(sys::KSPGetPC(self.raw, &mut pc))?;
            chk(sys::PCGetType(pc, &mut t))?;
            Ok(if t.is_null() {
                String::new()
            } else {
                std::ffi::CStr::from_ptr(t).to_string_lossy().into_owned()
            })
        }
    }

    #[track_caller]
    pub fn ksp_type(&self) -> Result<String, PetscError> {
        let mut t: sys::KSPType = std::ptr::null();
        unsafe {
            chk(sys::KSPGetType(self.raw, &mut t))?;
            Ok(if t.is_null() {
                String::new()
            } else {
                std::ffi::CStr::from_ptr(t).to_string_lossy().into_owned()
            })
        }
    }

    /// With a Schur-complement field split whose preconditioner was set to
    /// `user` (`-<prefix>pc_fieldsplit_schur_precondition user`), build the
    /// Schur preconditioner from `sp`. Returns whether `sp` is used.
    #[track_caller]
    pub fn use_schur_preconditioner(&mut self, sp: &Matrix) -> Result<bool, PetscError> {
        if self.pc_type()? != "fieldsplit" {
            return Ok(false);
        }
        let mut pc: sys::PC = std::ptr::null_mut();
        let mut kind: sys::PCFieldSplitSchurPreType = 0;
        let mut current: sys::Mat = std::ptr::null_mut();
        let mut composite: sys::PCCompositeType = 0;
        unsafe {
            chk(sys::KSPGetPC(self.raw, &mut pc))?;
            chk(sys::PCFieldSplitGetType(pc, &mut composite))?;
            if composite != sys::PC_COMPOSITE_SCHUR {
                return Ok(false);
            }
            chk(sys::PCFieldSplitGetSchurPre(pc, &mut kind, &mut current))?;
            if kind != sys::PC_FIELDSPLIT_SCHUR_PRE_USER {
                return Ok(false);
            }
            chk(sys::PCFieldSplitSetSchurPre(pc, kind, sp.raw))?;
        }
        Ok(true)
    }
}

/// The `index`-th split's KSP of the (set-up) PCFIELDSPLIT of `ksp`.
#[track_caller]
pub(crate) fn sub_ksp_of(ksp: sys::KSP, index: usize, prefix: &str) -> Result<sys::KSP, PetscError> {
    let subs = sub_ksps(ksp)?;
    subs.get(index)
        .copied()
        .ok_or_else(|| PetscError::other(format!("no split {index} in -{prefix}pc_fieldsplit")))
}

/// The solvers of `ksp`'s PCFIELDSPLIT (an error when it is not set up).
fn sub_ksps(ksp: sys::KSP) -> Result<Vec<sys::KSP>, PetscError> {
    let mut pc: sys::PC = std::ptr::null_mut();
    let mut n: Int = 0;
    let mut subs: *mut sys::KSP = std::ptr::null_mut();
    unsafe {
        chk(sys::KSPGetPC(ksp, &mut pc))?;
        chk(sys::PCFieldSplitGetSubKSP(pc, &mut n, &mut subs))?;
        let out = (0..n.max(0) as usize)
            .map(|i| *subs.add(i))
            .filter(|k| !k.is_null())
            .collect();
        // The array (not the KSPs) is ours to free. PetscFree(a) is a
        // macro for PetscFreeA(1, …, &a): it takes the pointer's address.
        let mut p = subs;
        let addr: *mut *mut sys::KSP = &mut p;
        sys::PetscFreeA(1, line!() as i32, c"sub_ksps".as_ptr(), c"ksp.rs".as_ptr(), addr.cast());
        Ok(out)
    }
}

/// The solvers inside `ksp`'s field split, when its preconditioner is a
/// PCFIELDSPLIT that is set up; none otherwise.
fn set_up_splits(ksp: sys::KSP) -> Vec<sys::KSP> {
    let mut pc: sys::PC = std::ptr::null_mut();
    let mut t: sys::PCType = std::ptr::null();
    let fieldsplit = unsafe {
        sys::KSPGetPC(ksp, &mut pc) == 0
            && sys::PCGetType(pc, &mut t) == 0
            && !t.is_null()
            && CStr::from_ptr(t).to_bytes() == b"fieldsplit"
    };
    // A Schur split has its solvers only once set up (PETSc says so with an error).
    if fieldsplit {
        sub_ksps(ksp).unwrap_or_default()
    } else {
        Vec::new()
    }
}

/// The reuse flag of every preconditioner inside the field splits of
/// `ksp`, recursively. SNES sets it on the outermost one only, and an inner
/// one rebuilds whenever its matrix has changed: with the Jacobian in
/// blocks its matrix is a block of the Jacobian, which every assembly
/// changes.
pub(crate) fn set_reuse_inside(ksp: sys::KSP, reuse: bool) -> Result<(), PetscError> {
    let flag = if reuse { sys::PETSC_TRUE } else { sys::PETSC_FALSE };
    for sub in set_up_splits(ksp) {
        let mut pc: sys::PC = std::ptr::null_mut();
        chk(unsafe { sys::KSPGetPC(sub, &mut pc) })?;
        chk(unsafe { sys::PCSetReusePreconditioner(pc, flag) })?;
        set_reuse_inside(sub, reuse)?;
    }
    Ok(())
}

/// Set up every solver inside the field splits of the set-up `ksp`,
/// recursively, from their operators now (PETSc would do it at their
/// first use).
fn set_up_inside(ksp: sys::KSP) -> Result<(), PetscError> {
    for sub in set_up_splits(ksp) {
        chk(unsafe { sys::KSPSetUp(sub) })?;
        set_up_inside(sub)?;
    }
    Ok(())
}

/// One split of a PCFIELDSPLIT: its name (options read
/// `-<prefix>fieldsplit_<name>_…`), the global indices of its rows and
/// their block size.
pub type Split<'a> = (&'a str, &'a [Int], usize);

/// PCFieldSplitSetIS with a named split of the given global indices.
fn pc_field_split(
    pc: sys::PC,
    (name, global_indices, block_size): Split,
    near_null: Option<&NullSpace>,
    comm: &SimpleCommunicator,
) -> Result<(), PetscError> {
    let mut is: sys::IS = std::ptr::null_mut();
    let n = CString::new(name).map_err(|_| PetscError::other("NUL in split name"))?;
    unsafe {
        chk(sys::ISCreateGeneral(
            raw_comm(comm),
            global_indices.len() as Int,
            global_indices.as_ptr(),
            sys::PETSC_COPY_VALUES,
            &mut is,
        ))?;
        let key = c"nearnullspace";
        let r = chk(sys::ISSetBlockSize(is, block_size as Int))
            .and_then(|_| match near_null {
                // The IS keeps a reference; PCFIELDSPLIT looks it up by this name.
                Some(nsp) => chk(sys::PetscObjectCompose(
                    is as sys::PetscObject,
                    key.as_ptr(),
                    nsp.raw as sys::PetscObject,
                )),
                None => Ok(()),
            })
            .and_then(|_| chk(sys::PCFieldSplitSetIS(pc, n.as_ptr(), is)));
        sys::ISDestroy(&mut is);
        r
    }
}
