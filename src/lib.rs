//! biofilm: multi-scale FSI, substrate transport and growth on PETSc.
//!
//! Dependency direction: `petsc` (all FFI) ← `mesh`, `fem` (no PETSc
//! types beyond indices) ← `physics` (one module per field) ← `coupling`
//! ← `app`/`io`.

// Index loops are the clearest form for small dense element arrays.
#![allow(clippy::needless_range_loop)]

pub mod app;
pub mod case;
pub mod coupling;
pub mod error;
pub mod expr;
pub mod fem;
pub mod io;
pub mod log;
pub mod mesh;
pub mod parallel;
pub mod petsc;
pub mod physics;
pub mod signals;
