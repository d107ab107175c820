//! Small MPI helpers shared by the layers above.

use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

/// Each rank's count `n` on every rank, and the displacements of a
/// gather of those counts (exclusive prefix sums).
pub fn gathered_counts(comm: &SimpleCommunicator, n: usize) -> (Vec<i32>, Vec<i32>) {
    let mut counts = vec![0i32; comm.size() as usize];
    comm.all_gather_into(&(n as i32), &mut counts[..]);
    let displs = counts
        .iter()
        .scan(0, |acc, &c| {
            let d = *acc;
            *acc += c;
            Some(d)
        })
        .collect();
    (counts, displs)
}
