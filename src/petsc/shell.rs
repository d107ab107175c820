//! Preconditioners written in Rust (PCSHELL), e.g. the fluid's
//! pressure convection–diffusion preconditioner for the Schur complement.

use super::{chk, sys, Ksp, PetscError, Vector};
use std::cell::RefCell;
use std::os::raw::c_void;
use std::rc::Rc;

/// y = P⁻¹ x for a preconditioner applied by Rust code.
pub trait ShellPreconditioner {
    fn apply(&mut self, x: &Vector, y: &mut Vector) -> Result<(), PetscError>;
}

/// What the PCSHELL context points at; owned by the [`Ksp`] that uses it,
/// so it lives as long as the PC (the KSP is destroyed before its fields).
pub type ShellHandle = Rc<RefCell<dyn ShellPreconditioner>>;

/// PETSc's callback: forwards to the Rust preconditioner. Errors and panics
/// become a PETSc error code (never an unwind across the FFI boundary).
unsafe extern "C" fn shell_apply(pc: sys::PC, x: sys::Vec, y: sys::Vec) -> sys::PetscErrorCode {
    let mut ctx: *mut c_void = std::ptr::null_mut();
    let code = unsafe { sys::PCShellGetContext(pc, (&mut ctx as *mut *mut c_void).cast()) };
    if code != 0 || ctx.is_null() {
        return sys::PETSC_ERR_ARG_WRONGSTATE as sys::PetscErrorCode;
    }
    let handle = unsafe { &*(ctx as *const ShellHandle) };
    // Borrowed views: PETSc owns x and y.
    let (xv, mut yv) = (Vector::borrowed(x), Vector::borrowed(y));
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        handle.try_borrow_mut().map(|mut p| p.apply(&xv, &mut yv))
    }));
    match result {
        Ok(Ok(Ok(()))) => 0,
        Ok(Ok(Err(e))) => {
            crate::log::info(&format!("error in a shell preconditioner: {e}"));
            sys::PETSC_ERR_LIB as sys::PetscErrorCode
        }
        _ => sys::PETSC_ERR_LIB as sys::PetscErrorCode,
    }
}

/// The PC's type name (empty if unset).
unsafe fn pc_type_of(pc: sys::PC) -> Result<Vec<u8>, PetscError> {
    let mut t: sys::PCType = std::ptr::null();
    chk(unsafe { sys::PCGetType(pc, &mut t) })?;
    Ok(if t.is_null() {
        Vec::new()
    } else {
        unsafe { std::ffi::CStr::from_ptr(t) }.to_bytes().to_vec()
    })
}

impl Ksp {
    /// The Schur-complement split's PC (split 1 of a Schur PCFIELDSPLIT) if
    /// the options made it `shell`. `path` leads to that field split: []
    /// for this solver's own, [1] for the one inside its split 1. Sets the
    /// solvers on the way up.
    #[track_caller]
    fn schur_shell_pc(&mut self, path: &[usize]) -> Result<Option<sys::PC>, PetscError> {
        if self.pc_type()? != "fieldsplit" {
            return Ok(None);
        }
        self.set_up()?;
        let mut ksp = self.raw;
        for &index in path {
            ksp = super::ksp::sub_ksp_of(ksp, index, self.prefix())?;
            chk(unsafe { sys::KSPSetUp(ksp) })?;
        }
        let mut pc: sys::PC = std::ptr::null_mut();
        let mut composite: sys::PCCompositeType = 0;
        unsafe {
            chk(sys::KSPGetPC(ksp, &mut pc))?;
            if pc_type_of(pc)? != b"fieldsplit" {
                return Ok(None);
            }
            chk(sys::PCFieldSplitGetType(pc, &mut composite))?;
        }
        if composite != sys::PC_COMPOSITE_SCHUR {
            return Ok(None);
        }
        let sub = super::ksp::sub_ksp_of(ksp, 1, self.prefix())?;
        let mut schur_pc: sys::PC = std::ptr::null_mut();
        unsafe {
            chk(sys::KSPGetPC(sub, &mut schur_pc))?;
            Ok((pc_type_of(schur_pc)? == b"shell").then_some(schur_pc))
        }
    }

    /// Whether the options ask for a Rust preconditioner on the Schur
    /// complement of the field split at `path` (see `schur_shell_pc`), e.g.
    /// `-<prefix>fieldsplit_pressure_pc_type shell`.
    #[track_caller]
    pub fn schur_shell_requested(&mut self, path: &[usize]) -> Result<bool, PetscError> {
        Ok(self.schur_shell_pc(path)?.is_some())
    }

    /// Make `pre` the apply of that Schur split's shell preconditioner.
    #[track_caller]
    pub fn set_schur_shell(&mut self, path: &[usize], pre: ShellHandle) -> Result<(), PetscError> {
        let pc = self
            .schur_shell_pc(path)?
            .ok_or_else(|| PetscError::other(format!("-{}: the Schur split's PC is not a shell", self.prefix())))?;
        let handle: Box<ShellHandle> = Box::new(pre);
        let ctx = &*handle as *const ShellHandle as *mut c_void;
        // The unsizing keeps the allocation (and so `ctx`) in place.
        self.contexts.push(handle);
        unsafe {
            chk(sys::PCShellSetContext(pc, ctx))?;
            chk(sys::PCShellSetApply(pc, Some(shell_apply)))
        }
    }
}
