//! Stop requests from the batch system.
//!
//! Schedulers send SIGTERM (SLURM, to every task, some time before the
//! kill) or a user-chosen signal such as SIGUSR1 (`sbatch --signal`;
//! `mpirun` forwards SIGUSR1 to every rank, while SIGTERM sent to `mpirun`
//! itself kills the job). The first SIGTERM or SIGUSR1 only sets a flag:
//! the run finishes the step it is in, writes a checkpoint and exits with
//! [`EXIT_CHECKPOINTED`]. A second one exits at once with
//! [`EXIT_KILLED`]; checkpoints are written under a temporary name and
//! renamed when complete, so the last good one is never damaged.

use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The run stopped on request after writing a checkpoint: resubmit it
/// with `--restart` (EX_TEMPFAIL of sysexits.h: "try again later").
pub const EXIT_CHECKPOINTED: i32 = 75;
/// A second stop request: exited at once.
pub const EXIT_KILLED: i32 = 143;

static RECEIVED: AtomicUsize = AtomicUsize::new(0);

extern "C" fn on_signal(_signal: libc::c_int) {
    // Only async-signal-safe work here: an atomic and _exit.
    if RECEIVED.fetch_add(1, Ordering::SeqCst) >= 1 {
        unsafe { libc::_exit(EXIT_KILLED) };
    }
}

/// Catch SIGTERM and SIGUSR1 (call once, at start-up).
pub fn install() {
    let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    unsafe {
        libc::signal(libc::SIGTERM, handler);
        libc::signal(libc::SIGUSR1, handler);
    }
}

/// Whether this process has been asked to stop (not collective).
pub fn received() -> bool {
    RECEIVED.load(Ordering::SeqCst) > 0
}

/// Whether any rank has been asked to stop (collective: every rank calls
/// it at the same point, so all stop after the same step).
pub fn stop_requested(comm: &SimpleCommunicator) -> bool {
    let mine = u8::from(received());
    let mut any = 0u8;
    comm.all_reduce_into(&mine, &mut any, SystemOperation::max());
    any != 0
}
