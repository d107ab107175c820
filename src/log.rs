//! One logger: messages from rank 0 (all ranks with BIOFILM_LOG_ALL=1),
//! prefixed with the wall time since start. A progress bar replaces step
//! lines when stderr is a terminal.

use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::OnceLock;
use std::time::Instant;

static RANK: AtomicUsize = AtomicUsize::new(0);
static QUIET: AtomicBool = AtomicBool::new(false);
static VERBOSE: AtomicBool = AtomicBool::new(false);
static START: OnceLock<Instant> = OnceLock::new();

pub fn init(rank: usize, quiet: bool) {
    RANK.store(rank, Ordering::Relaxed);
    QUIET.store(quiet, Ordering::Relaxed);
    START.get_or_init(Instant::now);
}

/// Also print `debug` lines (solver iterations).
pub fn set_verbose(v: bool) {
    VERBOSE.store(v, Ordering::Relaxed);
}

/// A line shown only with `--verbose`.
pub fn debug(msg: &str) {
    if VERBOSE.load(Ordering::Relaxed) {
        info(msg);
    }
}

/// Whether the run is verbose (the same on every rank, so that a
/// collective computation of what `debug` shows stays collective).
pub fn verbose() -> bool {
    VERBOSE.load(Ordering::Relaxed)
}

pub fn enabled() -> bool {
    !QUIET.load(Ordering::Relaxed)
        && (RANK.load(Ordering::Relaxed) == 0 || std::env::var_os("BIOFILM_LOG_ALL").is_some())
}

pub fn elapsed() -> f64 {
    START.get_or_init(Instant::now).elapsed().as_secs_f64()
}

pub fn info(msg: &str) {
    if enabled() {
        let rank = RANK.load(Ordering::Relaxed);
        let who = if rank == 0 { String::new() } else { format!("[{rank}] ") };
        eprintln!("[{:9.3}s] {who}{msg}", elapsed());
    }
}

/// A warning: shown on rank 0, also with `-q`.
pub fn warn(msg: &str) {
    if RANK.load(Ordering::Relaxed) == 0 {
        eprintln!("warning: {msg}");
    }
}

#[macro_export]
macro_rules! info {
    ($($arg:tt)*) => { $crate::log::info(&format!($($arg)*)) };
}

/// Progress over a known number of steps: a bar on a terminal, one log
/// line every `log_every` steps otherwise.
pub struct Progress {
    total: usize,
    tty: bool,
    log_every: usize,
}

impl Progress {
    pub fn new(total: usize) -> Progress {
        let tty = std::io::stderr().is_terminal() && enabled();
        Progress {
            total,
            tty,
            log_every: (total / 20).max(1),
        }
    }

    pub fn step(&self, i: usize, msg: &str) {
        if !enabled() {
            return;
        }
        if self.tty {
            let width = 30;
            let filled = (i * width) / self.total.max(1);
            eprint!(
                "\r[{}{}] {i}/{} {msg}\x1b[K",
                "#".repeat(filled),
                " ".repeat(width - filled),
                self.total
            );
            let _ = std::io::stderr().flush();
            if i == self.total {
                eprintln!();
            }
        } else if i % self.log_every == 0 || i == self.total {
            info(&format!("step {i}/{} {msg}", self.total));
        }
    }
}
