//! Finite-element machinery without PETSc types: quadrature, Q1 elements,
//! dof maps and sparsity.

pub mod assembly;
pub mod csr;
pub mod dofmap;
pub mod dual;
pub mod element;
pub mod quadrature;
pub mod sparsity;

pub use dofmap::{DofLayout, FieldDofs, FieldSpec};
pub use element::{FaceQ1, Q1};
