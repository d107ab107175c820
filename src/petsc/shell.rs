//! Preconditioners written in Rust (PCSHELL), e.g. the fluid's
//! pressure convection–diffusion preconditioner for the Schur complement.

use super::{chk, sys, Ksp, PetscError, Vector};
use std::cell::RefCell;
use std::mem::ManuallyDrop;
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
    let xv = ManuallyDrop::new(Vector { raw: x });
    let mut yv = ManuallyDrop::new(Vector { raw: y });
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

impl Ksp {
    /// The Schur-complement split's PC (split 1 of this solver's
    /// PCFIELDSPLIT) if the options made it `shell`; sets the solver up.
    #[track_caller]
    fn schur_shell_pc(&mut self) -> Result<Option<sys::PC>, PetscError> {
        if self.pc_type()? != "fieldsplit" {
            return Ok(None);
        }
        self.set_up()?;
        let mut composite: sys::PCCompositeType = 0;
        let mut outer: sys::PC = std::ptr::null_mut();
        unsafe {
            chk(sys::KSPGetPC(self.raw, &mut outer))?;
            chk(sys::PCFieldSplitGetType(outer, &mut composite))?;
        }
        if composite != sys::PC_COMPOSITE_SCHUR {
            return Ok(None);
        }
        let sub = self.sub_ksp(1)?;
        let mut pc: sys::PC = std::ptr::null_mut();
        let mut t: sys::PCType = std::ptr::null();
        unsafe {
            chk(sys::KSPGetPC(sub, &mut pc))?;
            chk(sys::PCGetType(pc, &mut t))?;
            let shell = !t.is_null() && std::ffi::CStr::from_ptr(t).to_bytes() == b"shell";
            Ok(shell.then_some(pc))
        }
    }

    /// Whether the options ask for a Rust preconditioner on the Schur
    /// complement (`-<prefix>fieldsplit_<name>_pc_type shell` on split 1).
    #[track_caller]
    pub fn schur_shell_requested(&mut self) -> Result<bool, PetscError> {
        Ok(self.schur_shell_pc()?.is_some())
    }

    /// Make `pre` the apply of the Schur split's shell preconditioner.
    #[track_caller]
    pub fn set_schur_shell(&mut self, pre: ShellHandle) -> Result<(), PetscError> {
        let pc = self
            .schur_shell_pc()?
            .ok_or_else(|| PetscError::other(format!("-{}: the Schur split's PC is not a shell", self.prefix())))?;
        let handle: Box<ShellHandle> = Box::new(pre);
        let ctx = &*handle as *const ShellHandle as *mut c_void;
        self.shells.push(handle);
        unsafe {
            chk(sys::PCShellSetContext(pc, ctx))?;
            chk(sys::PCShellSetApply(pc, Some(shell_apply)))
        }
    }
}
