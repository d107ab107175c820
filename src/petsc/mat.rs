use super::{chk, raw_comm, sys, Int, PetscError, Vector};
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

/// A distributed AIJ matrix with exact preallocation.
pub struct Matrix {
    pub(crate) raw: sys::Mat,
}

impl Matrix {
    /// A second handle to the same PETSc matrix that does not own it (for
    /// a callback that must see the matrix its caller holds).
    pub fn alias(&self) -> std::mem::ManuallyDrop<Matrix> {
        Matrix::borrowed(self.raw)
    }

    /// A view of a matrix PETSc passes to a callback (not destroyed by it).
    pub(crate) fn borrowed(raw: sys::Mat) -> std::mem::ManuallyDrop<Matrix> {
        std::mem::ManuallyDrop::new(Matrix { raw })
    }
}

destroy_on_drop!(Matrix, MatDestroy);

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
        Matrix::preallocated(comm, (n_local_rows, n_local_cols), None, false, diag_nnz, offdiag_nnz)
    }

    /// [`Matrix::aij`] with (row, column) block sizes `bs`, and with
    /// `hypre` a MATHYPRE (hypre's own parallel CSR, which BoomerAMG takes
    /// without a copy; MatGetInfo does not know it).
    pub(crate) fn preallocated(
        comm: &SimpleCommunicator,
        (n_local_rows, n_local_cols): (usize, usize),
        bs: Option<(usize, usize)>,
        hypre: bool,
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
            if let Some((rbs, cbs)) = bs {
                chk(sys::MatSetBlockSizes(m.raw, rbs as Int, cbs as Int))?;
            }
            if hypre {
                chk(sys::MatSetType(m.raw, c"hypre".as_ptr()))?;
                chk(sys::MatHYPRESetPreallocation(
                    m.raw,
                    0,
                    diag_nnz.as_ptr(),
                    0,
                    offdiag_nnz.as_ptr(),
                ))?;
                return Ok(m);
            }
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

    /// Replace rows (not columns) of constrained dofs by `diag`, keeping
    /// the nonzero pattern for the next assembly.
    #[track_caller]
    pub fn zero_rows(&mut self, rows: &[Int], diag: f64) -> Result<(), PetscError> {
        chk(unsafe { sys::MatSetOption(self.raw, sys::MAT_KEEP_NONZERO_PATTERN, sys::PETSC_TRUE) })?;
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

    /// Build a matrix from a rank-local CSR image: `rows[i]` is the global
    /// row of local row i (or -1), columns sorted per row. The owned rows
    /// must be complete PETSc rows (they define the pattern); the other rows
    /// are added to their owners' rows. Collective.
    #[track_caller]
    pub fn from_local_csr(
        comm: &SimpleCommunicator,
        n_local: usize,
        rows: &[Int],
        row_start: &[usize],
        cols: &[Int],
        values: &[f64],
    ) -> Result<Matrix, PetscError> {
        let mut raw: sys::Mat = std::ptr::null_mut();
        chk(unsafe { sys::MatCreate(raw_comm(comm), &mut raw) })?;
        let mut m = Matrix { raw };
        chk(unsafe {
            sys::MatSetSizes(
                raw,
                n_local as Int,
                n_local as Int,
                sys::PETSC_DETERMINE,
                sys::PETSC_DETERMINE,
            )
        })?;
        chk(unsafe { sys::MatSetType(raw, c"aij".as_ptr()) })?;
        // The layout is not set up before preallocation: take the range from a scan.
        let n = n_local as Int;
        let mut lo: Int = 0;
        comm.exclusive_scan_into(&n, &mut lo, mpi::collective::SystemOperation::sum());
        if comm.rank() == 0 {
            lo = 0;
        }
        let hi = lo + n;
        // Owned rows in global order as one CSR block.
        let mut order: Vec<usize> = (0..rows.len()).filter(|&i| rows[i] >= lo && rows[i] < hi).collect();
        order.sort_unstable_by_key(|&i| rows[i]);
        if order.len() != (hi - lo) as usize {
            return Err(PetscError::other(format!(
                "local CSR has {} of the {} owned rows",
                order.len(),
                hi - lo
            )));
        }
        let mut ia: Vec<Int> = Vec::with_capacity(order.len() + 1);
        let mut ja: Vec<Int> = Vec::new();
        let mut va: Vec<f64> = Vec::new();
        ia.push(0);
        for &i in &order {
            ja.extend_from_slice(&cols[row_start[i]..row_start[i + 1]]);
            va.extend_from_slice(&values[row_start[i]..row_start[i + 1]]);
            ia.push(ja.len() as Int);
        }
        unsafe {
            chk(sys::MatSeqAIJSetPreallocationCSR(
                raw,
                ia.as_ptr(),
                ja.as_ptr(),
                va.as_ptr(),
            ))?;
            chk(sys::MatMPIAIJSetPreallocationCSR(
                raw,
                ia.as_ptr(),
                ja.as_ptr(),
                va.as_ptr(),
            ))?;
            chk(sys::MatSetOption(
                raw,
                sys::MAT_NEW_NONZERO_ALLOCATION_ERR,
                sys::PETSC_TRUE,
            ))?;
        }
        m.add_ghost_rows(rows, row_start, cols, values, lo, hi)?;
        m.assemble()?;
        Ok(m)
    }

    /// Replace the values of a matrix made by [`Matrix::from_local_csr`]
    /// with the same local CSR pattern: owned rows are copied straight into
    /// PETSc's arrays, the other rows added to their owners'. Collective.
    #[track_caller]
    pub fn update_from_local_csr(
        &mut self,
        rows: &[Int],
        row_start: &[usize],
        cols: &[Int],
        values: &[f64],
    ) -> Result<(), PetscError> {
        let (lo, hi) = self.ownership_range()?;
        let (diag, offdiag) = self.seq_blocks()?;
        let (dia_i, dia_v) = seq_arrays(diag)?;
        let (off_i, off_v) = if offdiag.is_null() {
            (std::ptr::null(), std::ptr::null_mut())
        } else {
            seq_arrays(offdiag)?
        };
        let mut result = Ok(());
        for (i, &r) in rows.iter().enumerate() {
            if r < lo || r >= hi {
                continue;
            }
            let lr = (r - lo) as usize;
            let (a, b) = (row_start[i], row_start[i + 1]);
            let (row_cols, row_vals) = (&cols[a..b], &values[a..b]);
            // Sorted global columns: [below the owned range | owned | above].
            let d0 = row_cols.partition_point(|&c| c < lo);
            let d1 = row_cols.partition_point(|&c| c < hi);
            unsafe {
                let (ds, de) = (*dia_i.add(lr) as usize, *dia_i.add(lr + 1) as usize);
                let (os, oe) = if off_i.is_null() {
                    (0, 0)
                } else {
                    (*off_i.add(lr) as usize, *off_i.add(lr + 1) as usize)
                };
                if de - ds != d1 - d0 || oe - os != row_cols.len() - (d1 - d0) {
                    result = Err(PetscError::other(format!(
                        "row {r}: the local pattern does not match the matrix"
                    )));
                    break;
                }
                std::ptr::copy_nonoverlapping(row_vals[d0..d1].as_ptr(), dia_v.add(ds), d1 - d0);
                if d0 > 0 {
                    std::ptr::copy_nonoverlapping(row_vals[..d0].as_ptr(), off_v.add(os), d0);
                }
                if b - a > d1 {
                    std::ptr::copy_nonoverlapping(row_vals[d1..].as_ptr(), off_v.add(os + d0), row_cols.len() - d1);
                }
            }
        }
        restore_seq_arrays(diag, dia_v)?;
        if !offdiag.is_null() {
            restore_seq_arrays(offdiag, off_v)?;
        }
        result?;
        self.add_ghost_rows(rows, row_start, cols, values, lo, hi)?;
        self.assemble()
    }

    fn add_ghost_rows(
        &mut self,
        rows: &[Int],
        row_start: &[usize],
        cols: &[Int],
        values: &[f64],
        lo: Int,
        hi: Int,
    ) -> Result<(), PetscError> {
        for (i, &r) in rows.iter().enumerate() {
            if r < 0 || (r >= lo && r < hi) {
                continue;
            }
            let (a, b) = (row_start[i], row_start[i + 1]);
            chk(unsafe {
                sys::MatSetValues(
                    self.raw,
                    1,
                    &r,
                    (b - a) as Int,
                    cols[a..b].as_ptr(),
                    values[a..b].as_ptr(),
                    sys::ADD_VALUES,
                )
            })?;
        }
        Ok(())
    }

    fn ownership_range(&self) -> Result<(Int, Int), PetscError> {
        let (mut lo, mut hi): (Int, Int) = (0, 0);
        chk(unsafe { sys::MatGetOwnershipRange(self.raw, &mut lo, &mut hi) })?;
        Ok((lo, hi))
    }

    /// The diagonal and off-diagonal sequential blocks (off-diagonal null on one rank).
    fn seq_blocks(&self) -> Result<(sys::Mat, sys::Mat), PetscError> {
        let mut size: i32 = 0;
        unsafe { mpi::ffi::MPI_Comm_size(self.comm_raw()?, &mut size) };
        if size == 1 {
            return Ok((self.raw, std::ptr::null_mut()));
        }
        let (mut ad, mut ao): (sys::Mat, sys::Mat) = (std::ptr::null_mut(), std::ptr::null_mut());
        let mut colmap: *const Int = std::ptr::null();
        chk(unsafe { sys::MatMPIAIJGetSeqAIJ(self.raw, &mut ad, &mut ao, &mut colmap) })?;
        Ok((ad, ao))
    }

    fn comm_raw(&self) -> Result<mpi::ffi::MPI_Comm, PetscError> {
        let mut comm: mpi::ffi::MPI_Comm = unsafe { mpi::ffi::RSMPI_COMM_NULL };
        chk(unsafe { sys::PetscObjectGetComm(self.raw as sys::PetscObject, &mut comm) })?;
        Ok(comm)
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

    /// Nonzeros allocated on this rank (MatGetInfo; PETSc no longer counts
    /// the bytes, each AIJ nonzero takes a value and a column index).
    #[track_caller]
    pub fn nonzeros(&self) -> Result<f64, PetscError> {
        let mut info = sys::MatInfo::default();
        chk(unsafe { sys::MatGetInfo(self.raw, sys::MAT_LOCAL, &mut info) })?;
        Ok(info.nz_allocated)
    }
}

/// The CSR structure of a sequential AIJ block, borrowed from PETSc
/// (MatGetRowIJ) until it is given back (MatRestoreRowIJ).
struct SeqArrays {
    n: Int,
    ia: *const Int,
    ja: *const Int,
}

impl SeqArrays {
    /// MatGetRowIJ, or with `restore` MatRestoreRowIJ (the same arguments):
    /// whether PETSc could do it.
    fn row_ij(m: sys::Mat, restore: bool) -> Result<(SeqArrays, bool), PetscError> {
        let mut a = SeqArrays {
            n: 0,
            ia: std::ptr::null(),
            ja: std::ptr::null(),
        };
        let call = if restore {
            sys::MatRestoreRowIJ
        } else {
            sys::MatGetRowIJ
        };
        let (no, mut done) = (sys::PETSC_FALSE, sys::PETSC_FALSE);
        chk(unsafe { call(m, 0, no, no, &mut a.n, &mut a.ia, &mut a.ja, &mut done) })?;
        Ok((a, done == sys::PETSC_TRUE))
    }
}

/// Row offsets and values of a sequential AIJ block, borrowed from PETSc
/// until [`restore_seq_arrays`].
fn seq_arrays(m: sys::Mat) -> Result<(*const Int, *mut f64), PetscError> {
    let (a, done) = SeqArrays::row_ij(m, false)?;
    if !done {
        return Err(PetscError::other("MatGetRowIJ is not available for this matrix type"));
    }
    let mut v: *mut f64 = std::ptr::null_mut();
    chk(unsafe { sys::MatSeqAIJGetArray(m, &mut v) })?;
    Ok((a.ia, v))
}

fn restore_seq_arrays(m: sys::Mat, mut v: *mut f64) -> Result<(), PetscError> {
    chk(unsafe { sys::MatSeqAIJRestoreArray(m, &mut v) })?;
    // For SeqAIJ without shift or symmetrisation the row arrays are PETSc's
    // own (not copies); restoring only clears the borrowed pointers.
    SeqArrays::row_ij(m, true).map(|_| ())
}

/// A (near-)null space spanned by the given vectors (e.g. rigid-body modes).
pub struct NullSpace {
    pub(crate) raw: sys::MatNullSpace,
}

destroy_on_drop!(NullSpace, MatNullSpaceDestroy);

impl NullSpace {
    /// Rigid-body modes (translations and rotations) from node coordinates
    /// stored with block size = dimension.
    #[track_caller]
    pub fn rigid_body(coords: &Vector) -> Result<NullSpace, PetscError> {
        let mut raw: sys::MatNullSpace = std::ptr::null_mut();
        chk(unsafe { sys::MatNullSpaceCreateRigidBody(coords.raw, &mut raw) })?;
        Ok(NullSpace { raw })
    }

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
