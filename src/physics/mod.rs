//! One module per physical field.

pub mod kinetics;
pub mod materials;
pub mod solid;
pub mod transport;

use crate::error::Result;
use crate::fem::DofLayout;
use crate::petsc::{Int, Vector};
use mpi::topology::SimpleCommunicator;

/// Sum a local (owned then ghost) vector into a distributed one.
pub(crate) fn local_to_global(comm: &SimpleCommunicator, layout: &DofLayout, local: &[f64]) -> Result<Vector> {
    let mut v = Vector::new(comm, layout.n_owned)?;
    let n = layout.n_owned;
    v.write(|a| a.copy_from_slice(&local[..n]))?;
    v.add_values(&layout.ghosts, &local[n..])?;
    v.assemble()?;
    Ok(v)
}

/// Zero the owned `rows` (global indices) of `v`; `start` is the rank's first row.
pub(crate) fn zero_rows(v: &mut Vector, rows: &[Int], start: usize) -> Result<()> {
    v.write(|a| {
        for &r in rows {
            a[r as usize - start] = 0.0;
        }
    })?;
    Ok(())
}
