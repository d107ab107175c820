use super::{chk, raw_comm, sys, Int, PetscError};
use mpi::topology::SimpleCommunicator;

/// A distributed PETSc vector (MPI layout, `n_local` owned entries per rank).
pub struct Vector {
    pub(crate) raw: sys::Vec,
}

destroy_on_drop!(Vector, VecDestroy);

impl Vector {
    /// A view of a vector PETSc passes to a callback: PETSc owns it, so the
    /// view must not destroy it.
    pub(crate) fn borrowed(raw: sys::Vec) -> std::mem::ManuallyDrop<Vector> {
        std::mem::ManuallyDrop::new(Vector { raw })
    }
}

impl Vector {
    #[track_caller]
    pub fn new(comm: &SimpleCommunicator, n_local: usize) -> Result<Vector, PetscError> {
        let mut raw: sys::Vec = std::ptr::null_mut();
        chk(unsafe { sys::VecCreateMPI(raw_comm(comm), n_local as Int, sys::PETSC_DETERMINE, &mut raw) })?;
        Ok(Vector { raw })
    }

    #[track_caller]
    pub fn duplicate(&self) -> Result<Vector, PetscError> {
        let mut raw: sys::Vec = std::ptr::null_mut();
        chk(unsafe { sys::VecDuplicate(self.raw, &mut raw) })?;
        Ok(Vector { raw })
    }

    #[track_caller]
    pub fn copy_from(&mut self, other: &Vector) -> Result<(), PetscError> {
        chk(unsafe { sys::VecCopy(other.raw, self.raw) })
    }

    #[track_caller]
    pub fn set_all(&mut self, value: f64) -> Result<(), PetscError> {
        chk(unsafe { sys::VecSet(self.raw, value) })
    }

    #[track_caller]
    pub fn add_values(&mut self, indices: &[Int], values: &[f64]) -> Result<(), PetscError> {
        self.set_values_with(indices, values, sys::ADD_VALUES)
    }

    #[track_caller]
    pub fn set_values(&mut self, indices: &[Int], values: &[f64]) -> Result<(), PetscError> {
        self.set_values_with(indices, values, sys::INSERT_VALUES)
    }

    /// VecSetValues: global `indices`, `mode` ADD_VALUES or INSERT_VALUES.
    #[track_caller]
    fn set_values_with(&mut self, indices: &[Int], values: &[f64], mode: sys::InsertMode) -> Result<(), PetscError> {
        debug_assert_eq!(indices.len(), values.len());
        let n = indices.len() as Int;
        chk(unsafe { sys::VecSetValues(self.raw, n, indices.as_ptr(), values.as_ptr(), mode) })
    }

    /// Communicate off-rank contributions (collective).
    #[track_caller]
    pub fn assemble(&mut self) -> Result<(), PetscError> {
        chk(unsafe { sys::VecAssemblyBegin(self.raw) })?;
        chk(unsafe { sys::VecAssemblyEnd(self.raw) })
    }

    #[track_caller]
    pub fn local_size(&self) -> Result<usize, PetscError> {
        let mut n: Int = 0;
        chk(unsafe { sys::VecGetLocalSize(self.raw, &mut n) })?;
        Ok(n as usize)
    }

    #[track_caller]
    pub fn global_size(&self) -> Result<usize, PetscError> {
        let mut n: Int = 0;
        chk(unsafe { sys::VecGetSize(self.raw, &mut n) })?;
        Ok(n as usize)
    }

    #[track_caller]
    pub fn ownership_range(&self) -> Result<(usize, usize), PetscError> {
        let (mut lo, mut hi): (Int, Int) = (0, 0);
        chk(unsafe { sys::VecGetOwnershipRange(self.raw, &mut lo, &mut hi) })?;
        Ok((lo as usize, hi as usize))
    }

    /// Read the owned entries.
    #[track_caller]
    pub fn read<R>(&self, f: impl FnOnce(&[f64]) -> R) -> Result<R, PetscError> {
        let n = self.local_size()?;
        let mut ptr: *const f64 = std::ptr::null();
        chk(unsafe { sys::VecGetArrayRead(self.raw, &mut ptr) })?;
        // PETSc may return no array for an empty part.
        let r = f(if n == 0 {
            &[]
        } else {
            unsafe { std::slice::from_raw_parts(ptr, n) }
        });
        chk(unsafe { sys::VecRestoreArrayRead(self.raw, &mut ptr) })?;
        Ok(r)
    }

    /// Modify the owned entries in place.
    #[track_caller]
    pub fn write<R>(&mut self, f: impl FnOnce(&mut [f64]) -> R) -> Result<R, PetscError> {
        let n = self.local_size()?;
        let mut ptr: *mut f64 = std::ptr::null_mut();
        chk(unsafe { sys::VecGetArray(self.raw, &mut ptr) })?;
        let r = f(if n == 0 {
            &mut []
        } else {
            unsafe { std::slice::from_raw_parts_mut(ptr, n) }
        });
        chk(unsafe { sys::VecRestoreArray(self.raw, &mut ptr) })?;
        Ok(r)
    }

    #[track_caller]
    pub fn set_block_size(&mut self, bs: usize) -> Result<(), PetscError> {
        chk(unsafe { sys::VecSetBlockSize(self.raw, bs as Int) })
    }

    #[track_caller]
    pub fn norm2(&self) -> Result<f64, PetscError> {
        let mut v = 0.0;
        chk(unsafe { sys::VecNorm(self.raw, sys::NORM_2, &mut v) })?;
        Ok(v)
    }

    #[track_caller]
    pub fn norm_inf(&self) -> Result<f64, PetscError> {
        let mut v = 0.0;
        chk(unsafe { sys::VecNorm(self.raw, sys::NORM_INFINITY, &mut v) })?;
        Ok(v)
    }

    /// self += alpha * x
    #[track_caller]
    pub fn axpy(&mut self, alpha: f64, x: &Vector) -> Result<(), PetscError> {
        chk(unsafe { sys::VecAXPY(self.raw, alpha, x.raw) })
    }

    /// self = a .* b (entrywise).
    #[track_caller]
    pub fn pointwise_mult(&mut self, a: &Vector, b: &Vector) -> Result<(), PetscError> {
        chk(unsafe { sys::VecPointwiseMult(self.raw, a.raw, b.raw) })
    }

    #[track_caller]
    pub fn scale(&mut self, alpha: f64) -> Result<(), PetscError> {
        chk(unsafe { sys::VecScale(self.raw, alpha) })
    }
}

/// A vector with ghost entries: owned entries first, then copies of the
/// off-rank entries listed at creation. The global part is an ordinary
/// [`Vector`] usable in solves.
pub struct GhostedVector {
    vector: Vector,
    n_owned: usize,
    n_ghost: usize,
}

impl GhostedVector {
    #[track_caller]
    pub fn new(comm: &SimpleCommunicator, n_owned: usize, ghosts: &[Int]) -> Result<GhostedVector, PetscError> {
        let mut raw: sys::Vec = std::ptr::null_mut();
        chk(unsafe {
            sys::VecCreateGhost(
                raw_comm(comm),
                n_owned as Int,
                sys::PETSC_DECIDE,
                ghosts.len() as Int,
                ghosts.as_ptr(),
                &mut raw,
            )
        })?;
        Ok(GhostedVector {
            vector: Vector { raw },
            n_owned,
            n_ghost: ghosts.len(),
        })
    }

    #[track_caller]
    pub fn vector(&self) -> &Vector {
        &self.vector
    }

    #[track_caller]
    pub fn vector_mut(&mut self) -> &mut Vector {
        &mut self.vector
    }

    /// Refresh the ghost copies from their owners (collective).
    #[track_caller]
    pub fn update_ghosts(&mut self) -> Result<(), PetscError> {
        chk(unsafe { sys::VecGhostUpdateBegin(self.vector.raw, sys::INSERT_VALUES, sys::SCATTER_FORWARD) })?;
        chk(unsafe { sys::VecGhostUpdateEnd(self.vector.raw, sys::INSERT_VALUES, sys::SCATTER_FORWARD) })
    }

    /// Copy owned then ghost values into `out` (call `update_ghosts` first).
    #[track_caller]
    pub fn read_local_into(&self, out: &mut Vec<f64>) -> Result<(), PetscError> {
        let mut local: sys::Vec = std::ptr::null_mut();
        chk(unsafe { sys::VecGhostGetLocalForm(self.vector.raw, &mut local) })?;
        let n = self.n_owned + self.n_ghost;
        let mut ptr: *const f64 = std::ptr::null();
        chk(unsafe { sys::VecGetArrayRead(local, &mut ptr) })?;
        out.clear();
        if n > 0 {
            out.extend_from_slice(unsafe { std::slice::from_raw_parts(ptr, n) });
        }
        chk(unsafe { sys::VecRestoreArrayRead(local, &mut ptr) })?;
        chk(unsafe { sys::VecGhostRestoreLocalForm(self.vector.raw, &mut local) })
    }
}
