//! Graph partitioning in parallel through PETSc's MatPartitioning with
//! PT-Scotch: the graph (e.g. the cells' face adjacency) is distributed by
//! rows, and no rank needs more than its rows.

use super::{chk, raw_comm, sys, Int, PetscError};
use mpi::topology::SimpleCommunicator;
use std::os::raw::{c_int, c_void};

/// A copy of `v` in memory from PetscMalloc, which PETSc frees itself
/// (MatCreateMPIAdj and MatPartitioningSetVertexWeights take ownership).
fn petsc_owned_copy(v: &[Int]) -> Result<*mut Int, PetscError> {
    let mut p: *mut Int = std::ptr::null_mut();
    unsafe {
        chk(sys::PetscMallocA(
            1,
            sys::PETSC_FALSE,
            line!() as c_int,
            c"petsc_owned_copy".as_ptr(),
            c"partitioning.rs".as_ptr(),
            v.len().max(1) * std::mem::size_of::<Int>(),
            (&mut p as *mut *mut Int).cast::<c_void>(),
        ))?;
        std::ptr::copy_nonoverlapping(v.as_ptr(), p, v.len());
    }
    Ok(p)
}

/// The part (0..parts) of each of this rank's rows of a graph distributed
/// by rows: `xadj` (this rank's rows, CSR offsets) and `adjncy` (global
/// vertex ids, no self loops) of a graph with `n_global` vertices;
/// `weights` per row, if given. Collective over `comm`.
pub fn partition_graph(
    comm: &SimpleCommunicator,
    n_global: usize,
    xadj: &[Int],
    adjncy: &[Int],
    weights: Option<&[Int]>,
    parts: usize,
) -> Result<Vec<usize>, PetscError> {
    let n_local = xadj.len() - 1;
    unsafe {
        let mut adj: sys::Mat = std::ptr::null_mut();
        chk(sys::MatCreateMPIAdj(
            raw_comm(comm),
            n_local as Int,
            n_global as Int,
            petsc_owned_copy(xadj)?,
            petsc_owned_copy(adjncy)?,
            std::ptr::null_mut(),
            &mut adj,
        ))?;
        let mut part: sys::MatPartitioning = std::ptr::null_mut();
        let result = (|| {
            chk(sys::MatPartitioningCreate(raw_comm(comm), &mut part))?;
            chk(sys::MatPartitioningSetAdjacency(part, adj))?;
            chk(sys::MatPartitioningSetNParts(part, parts as Int))?;
            chk(sys::MatPartitioningSetType(part, c"ptscotch".as_ptr()))?;
            if let Some(w) = weights {
                chk(sys::MatPartitioningSetVertexWeights(part, petsc_owned_copy(w)?))?;
            }
            let mut is: sys::IS = std::ptr::null_mut();
            chk(sys::MatPartitioningApply(part, &mut is))?;
            let mut idx: *const Int = std::ptr::null();
            chk(sys::ISGetIndices(is, &mut idx))?;
            let out = std::slice::from_raw_parts(idx, n_local)
                .iter()
                .map(|&p| p as usize)
                .collect();
            chk(sys::ISRestoreIndices(is, &mut idx))?;
            chk(sys::ISDestroy(&mut is))?;
            Ok(out)
        })();
        sys::MatPartitioningDestroy(&mut part);
        sys::MatDestroy(&mut adj);
        result
    }
}
