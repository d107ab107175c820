use super::{chk, raw_comm, sys, Int, PetscError, Vector};
use mpi::topology::SimpleCommunicator;

/// A distributed AIJ matrix with exact preallocation.
pub struct Matrix {
    pub(crate) raw: sys::Mat,
}

impl Drop for Matrix {
    fn drop(&mut self) {
        unsafe {
            sys::MatDestroy(&mut self.raw);
        }
    }
}

impl Matrix {
    /// `diag_nnz[i]`/`offdiag_nnz[i]`: nonzeros of owned row i in the owned
    /// column block and outside it. Inserting outside this pattern is an error.
    #[track_caller]
    pub fn aij(
        comm: &SimpleCommunicator,
        n_local_rows: usize,
        n_local_cols: usize,
        diag_nnz: &[Int],
        offdiag_nnz: &[Int],
    ) -> Result<Matrix, PetscError> {
        let mut raw: sys::Mat = std::ptr::null_mut();
        unsafe {
            chk(sys::MatCreate(raw_comm(comm), &mut raw))?;
            let m = Matrix { raw };
            chk(sys::MatSetSizes(
                m.raw,
                n_local_rows as Int,
                n_local_cols as Int,
                sys::PETSC_DETERMINE,
                sys::PETSC_DETERMINE,
            ))?;
            chk(sys::MatSetType(m.raw, c"aij".as_ptr()))?;
            chk(sys::MatSeqAIJSetPreallocation(m.raw, 0, diag_nnz.as_ptr()))?;
            chk(sys::MatMPIAIJSetPreallocation(
                m.raw,
                0,
                diag_nnz.as_ptr(),
                0,
                offdiag_nnz.as_ptr(),
            ))?;
            chk(sys::MatSetOption(
                m.raw,
                sys::MAT_NEW_NONZERO_ALLOCATION_ERR,
                sys::PETSC_TRUE,
            ))?;
            Ok(m)
        }
    }

    /// Add a dense block `values` (row-major, rows × cols). Negative
    /// indices are ignored by PETSc (used for constrained dofs).
    #[inline]
    #[track_caller]
    pub fn add_values(&mut self, rows: &[Int], cols: &[Int], values: &[f64]) -> Result<(), PetscError> {
        debug_assert_eq!(rows.len() * cols.len(), values.len());
        chk(unsafe {
            sys::MatSetValues(
                self.raw,
                rows.len() as Int,
                rows.as_ptr(),
                cols.len() as Int,
                cols.as_ptr(),
                values.as_ptr(),
                sys::ADD_VALUES,
            )
        })
    }

    #[track_caller]
    pub fn assemble(&mut self) -> Result<(), PetscError> {
        chk(unsafe { sys::MatAssemblyBegin(self.raw, sys::MAT_FINAL_ASSEMBLY) })?;
        chk(unsafe { sys::MatAssemblyEnd(self.raw, sys::MAT_FINAL_ASSEMBLY) })
    }

    #[track_caller]
    pub fn zero_entries(&mut self) -> Result<(), PetscError> {
        chk(unsafe { sys::MatZeroEntries(self.raw) })
    }

    /// Replace rows and columns of constrained dofs by `diag` on the
    /// diagonal; with `x` holding the constrained values, `b` is corrected so
    /// the system stays consistent (and symmetric if it was).
    #[track_caller]
    pub fn zero_rows_columns(&mut self, rows: &[Int], diag: f64, x: &Vector, b: &mut Vector) -> Result<(), PetscError> {
        chk(unsafe { sys::MatZeroRowsColumns(self.raw, rows.len() as Int, rows.as_ptr(), diag, x.raw, b.raw) })
    }

    /// Replace rows (not columns) of constrained dofs by `diag`.
    #[track_caller]
    pub fn zero_rows(&mut self, rows: &[Int], diag: f64) -> Result<(), PetscError> {
        chk(unsafe {
            sys::MatZeroRows(
                self.raw,
                rows.len() as Int,
                rows.as_ptr(),
                diag,
                std::ptr::null_mut(),
                std::ptr::null_mut(),
            )
        })
    }

    /// y = A x
    #[track_caller]
    pub fn mult(&self, x: &Vector, y: &mut Vector) -> Result<(), PetscError> {
        chk(unsafe { sys::MatMult(self.raw, x.raw, y.raw) })
    }

    /// A new matrix with the same layout and pattern (and values if asked).
    #[track_caller]
    pub fn duplicate(&self, copy_values: bool) -> Result<Matrix, PetscError> {
        let mut raw: sys::Mat = std::ptr::null_mut();
        let op = if copy_values {
            sys::MAT_COPY_VALUES
        } else {
            sys::MAT_DO_NOT_COPY_VALUES
        };
        chk(unsafe { sys::MatDuplicate(self.raw, op, &mut raw) })?;
        Ok(Matrix { raw })
    }

    /// self = other (same nonzero pattern).
    #[track_caller]
    pub fn copy_from(&mut self, other: &Matrix) -> Result<(), PetscError> {
        chk(unsafe { sys::MatCopy(other.raw, self.raw, sys::SAME_NONZERO_PATTERN) })
    }

    #[track_caller]
    pub fn scale(&mut self, alpha: f64) -> Result<(), PetscError> {
        chk(unsafe { sys::MatScale(self.raw, alpha) })
    }

    /// self += alpha * x (same nonzero pattern).
    #[track_caller]
    pub fn axpy(&mut self, alpha: f64, x: &Matrix) -> Result<(), PetscError> {
        chk(unsafe { sys::MatAXPY(self.raw, alpha, x.raw, sys::SAME_NONZERO_PATTERN) })
    }

    #[track_caller]
    pub fn set_block_size(&mut self, bs: usize) -> Result<(), PetscError> {
        chk(unsafe { sys::MatSetBlockSize(self.raw, bs as Int) })
    }

    #[track_caller]
    pub fn set_symmetric(&mut self, symmetric: bool) -> Result<(), PetscError> {
        let flag = if symmetric { sys::PETSC_TRUE } else { sys::PETSC_FALSE };
        chk(unsafe { sys::MatSetOption(self.raw, sys::MAT_SYMMETRIC, flag) })?;
        chk(unsafe { sys::MatSetOption(self.raw, sys::MAT_SYMMETRY_ETERNAL, flag) })
    }

    #[track_caller]
    pub fn set_near_null_space(&mut self, nsp: &NullSpace) -> Result<(), PetscError> {
        chk(unsafe { sys::MatSetNearNullSpace(self.raw, nsp.raw) })
    }

    /// Bytes PETSc allocated for this matrix (MatGetInfo, local).
    #[track_caller]
    pub fn memory_bytes(&self) -> Result<f64, PetscError> {
        let mut info = sys::MatInfo::default();
        chk(unsafe { sys::MatGetInfo(self.raw, sys::MAT_LOCAL, &mut info) })?;
        Ok(info.memory)
    }
}

/// A (near-)null space spanned by the given vectors (e.g. rigid-body modes).
pub struct NullSpace {
    raw: sys::MatNullSpace,
}

impl Drop for NullSpace {
    fn drop(&mut self) {
        unsafe {
            sys::MatNullSpaceDestroy(&mut self.raw);
        }
    }
}

impl NullSpace {
    #[track_caller]
    pub fn new(comm: &SimpleCommunicator, has_constant: bool, vectors: &[Vector]) -> Result<NullSpace, PetscError> {
        let raws: Vec<sys::Vec> = vectors.iter().map(|v| v.raw).collect();
        let mut raw: sys::MatNullSpace = std::ptr::null_mut();
        let flag = if has_constant {
            sys::PETSC_TRUE
        } else {
            sys::PETSC_FALSE
        };
        chk(unsafe { sys::MatNullSpaceCreate(raw_comm(comm), flag, raws.len() as Int, raws.as_ptr(), &mut raw) })?;
        Ok(NullSpace { raw })
    }
}
