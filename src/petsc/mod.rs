//! Safe wrapper over the PETSc objects the solvers use.
//!
//! This module (with `io::hdf5`) is the only place with `unsafe` FFI.
//! Every call goes through [`chk`], which turns PETSc's error code into a
//! [`PetscError`] carrying PETSc's message and the Rust call site.

/// `Drop` for a wrapper that owns the PETSc object in its `raw` field:
/// the object's `XxxDestroy` releases it.
macro_rules! destroy_on_drop {
    ($wrapper:ty, $destroy:ident) => {
        impl Drop for $wrapper {
            fn drop(&mut self) {
                unsafe {
                    crate::petsc::sys::$destroy(&mut self.raw);
                }
            }
        }
    };
}

pub mod block;
pub mod error;
pub mod jacobian_check;
pub mod ksp;
pub mod mat;
pub mod options;
pub mod partitioning;
pub mod shell;
pub mod snes;
pub mod sys;
pub mod vector;

pub use block::{BlockMatrix, FieldNumbering, SystemMatrix};
pub use error::{chk, PetscError};
pub use ksp::{check_solver_options, ConvergedReason, Ksp, SolveStats};
pub use mat::{Matrix, NullSpace};
pub use options::Options;
pub use shell::ShellPreconditioner;
pub use snes::{Eval, LinearOutcome, NonlinearProblem, Snes, SnesOutcome, Tolerances};
pub use vector::{GhostedVector, Vector};

use mpi::traits::AsRaw;
use std::ffi::{CStr, CString};
use std::os::raw::c_char;

pub type Int = sys::PetscInt;
// The element code's index is PETSc's: this fails to compile otherwise.
const _: fn(crate::fem::Index) -> Int = |i| i;

/// PETSc initialised on top of rsmpi's MPI. Dropping it finalises PETSc,
/// then MPI (field order).
pub struct Petsc {
    // PETSc keeps pointers into argv until PetscFinalize.
    _argv_storage: Vec<CString>,
    _argv_ptrs: Vec<*mut c_char>,
    universe: mpi::environment::Universe,
}

impl Petsc {
    /// Initialise MPI and PETSc. `petsc_args` are PETSc options as given on
    /// the command line (e.g. `-ksp_monitor`); they take precedence over the
    /// options inserted later from a case file.
    pub fn initialize(program: &str, petsc_args: &[String]) -> Result<Petsc, PetscError> {
        let universe = mpi::initialize().ok_or_else(|| PetscError::other("MPI was already initialised"))?;
        let mut storage = vec![CString::new(program).unwrap_or_default()];
        for a in petsc_args {
            storage.push(CString::new(a.as_str()).map_err(|_| PetscError::other("PETSc option contains a NUL byte"))?);
        }
        let mut ptrs: Vec<*mut c_char> = storage.iter().map(|s| s.as_ptr() as *mut c_char).collect();
        ptrs.push(std::ptr::null_mut());
        let mut argc = storage.len() as i32;
        let mut argv = ptrs.as_mut_ptr();
        unsafe {
            sys::PETSC_COMM_WORLD = universe.world().as_raw();
            chk(sys::PetscInitialize(
                &mut argc,
                &mut argv,
                std::ptr::null(),
                std::ptr::null(),
            ))?;
            // Errors come back as codes; we print them once, as Rust errors.
            chk(sys::PetscPushErrorHandler(
                Some(sys::PetscReturnErrorHandler),
                std::ptr::null_mut(),
            ))?;
        }
        Ok(Petsc {
            _argv_storage: storage,
            _argv_ptrs: ptrs,
            universe,
        })
    }

    pub fn world(&self) -> mpi::topology::SimpleCommunicator {
        self.universe.world()
    }
}

impl Drop for Petsc {
    fn drop(&mut self) {
        unsafe {
            sys::PetscFinalize();
        }
    }
}

/// "Petsc Release Version 3.18.5, ..." without initialisation.
pub fn version_string() -> String {
    let mut buf = vec![0 as c_char; 256];
    unsafe {
        if sys::PetscGetVersion(buf.as_mut_ptr(), buf.len()) != 0 {
            return "unknown".into();
        }
        CStr::from_ptr(buf.as_ptr()).to_string_lossy().into_owned()
    }
}

/// Abort every rank of the world communicator (an error on one rank must
/// not leave the others waiting in a collective).
pub fn abort_world(code: i32) -> ! {
    unsafe {
        mpi::ffi::MPI_Abort(mpi::ffi::RSMPI_COMM_WORLD, code);
    }
    std::process::exit(code)
}

pub(crate) fn raw_comm<C: AsRaw<Raw = mpi::ffi::MPI_Comm>>(c: &C) -> mpi::ffi::MPI_Comm {
    c.as_raw()
}
