//! Finite-element machinery without PETSc types: quadrature, Q1 elements,
//! dof maps and sparsity.

pub mod assembly;
pub mod csr;
pub mod dofmap;
pub mod dual;
pub mod element;
pub mod numbering;
pub mod quadrature;
pub mod sparsity;
pub mod transfer;

pub use dofmap::{DofLayout, FieldDofs, FieldSpec};

/// A global dof index. The PETSc layer uses it as its `PetscInt` (and
/// fails to compile against a PETSc whose `PetscInt` differs).
pub type Index = i32;
pub use element::{FaceQ1, Q1};
