//! The output directory of a run, claimed before the first byte is written.
//!
//! A run writes only into a directory that holds no results of another run
//! (unless `--overwrite`, which first removes those results, or
//! `--restart`, which continues the run found there), and only while it
//! holds the directory's lock, so that two runs never write into one
//! directory at once. Everything here is checked before anything is
//! created; the lock is taken last.

use crate::case::LoadedCase;
use crate::error::{Context, Error, Result};
use crate::io::write_atomic;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use std::fs::File;
use std::os::unix::io::AsRawFd;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// How the run treats results already in its directory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Refuse a directory that holds results.
    Fresh,
    /// Remove the results found there first.
    Overwrite,
    /// Continue the run whose results are there (`--restart`).
    Restart,
}

/// The lock file's name (hidden: it is not a result).
pub const LOCK: &str = ".biofilm.lock";

/// Whether a directory entry is something a run writes: the results,
/// checkpoints, temporary files and per-step subdirectories.
pub fn is_result(name: &str, is_dir: bool) -> bool {
    const FILES: [&str; 7] = [
        "case.resolved.toml",
        "summary.json",
        "timeseries.csv",
        "interface.csv",
        "fields.h5",
        "fields.xdmf",
        "checkpoint.latest",
    ];
    const SWEEP_DIRS: [&str; 4] = ["none", "zero", "first", "monod"];
    if is_dir {
        let growth_dir = name.strip_prefix("growth-").is_some_and(is_digits);
        return growth_dir || SWEEP_DIRS.contains(&name);
    }
    let checkpoint = name.starts_with("checkpoint-") && name.ends_with(".h5");
    let temporary = name.starts_with('.') && name.ends_with(".tmp");
    FILES.contains(&name) || checkpoint || temporary
}

fn is_digits(s: &str) -> bool {
    !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit())
}

/// The results an earlier run left in `dir`, by name.
fn results_in(dir: &Path) -> Vec<(String, bool)> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut found: Vec<(String, bool)> = entries
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_str()?.to_owned();
            let is_dir = e.file_type().ok()?.is_dir();
            is_result(&name, is_dir).then_some((name, is_dir))
        })
        .collect();
    found.sort();
    found
}

fn writable(path: &Path) -> bool {
    let Ok(c) = std::ffi::CString::new(path.as_os_str().as_encoded_bytes()) else {
        return false;
    };
    unsafe { libc::access(c.as_ptr(), libc::W_OK) == 0 }
}

/// The checks that need no writing (rank 0): the path is usable and, for
/// a fresh run, holds no results.
fn precheck(dir: &Path, mode: Mode) -> std::result::Result<(), String> {
    let shown = dir.display();
    let Some(text) = dir.to_str() else {
        return Err(format!(
            "{shown}: the output path is not valid UTF-8; choose another with -o"
        ));
    };
    if text.is_empty() {
        return Err("the output path is empty; give a directory with -o".into());
    }
    if dir.exists() && !dir.is_dir() {
        return Err(format!(
            "{shown}: exists and is not a directory; choose another with -o"
        ));
    }
    // The nearest existing ancestor must let us create what is missing.
    let existing = dir.ancestors().find(|a| a.as_os_str().is_empty() || a.exists());
    let existing = existing.filter(|a| !a.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if !writable(existing) {
        return Err(format!(
            "{shown}: cannot write to {}; choose another output directory with -o",
            existing.display()
        ));
    }
    let found = results_in(dir);
    if mode == Mode::Fresh && !found.is_empty() {
        let names: Vec<&str> = found.iter().take(4).map(|(n, _)| n.as_str()).collect();
        return Err(format!(
            "{shown}: holds the results of an earlier run ({}{}); give --overwrite to replace them, or choose another directory with -o",
            names.join(", "),
            if found.len() > 4 { ", …" } else { "" }
        ));
    }
    Ok(())
}

/// Rank 0's verdict, shared by every rank (collective).
fn agree(world: &SimpleCommunicator, verdict: std::result::Result<(), String>) -> Result<()> {
    let mut ok = u8::from(verdict.is_ok());
    world.process_at_rank(0).broadcast_into(&mut ok);
    if ok == 1 {
        return Ok(());
    }
    let mut msg = verdict.err().unwrap_or_default().into_bytes();
    let mut len = msg.len() as u64;
    world.process_at_rank(0).broadcast_into(&mut len);
    msg.resize(len as usize, 0);
    world.process_at_rank(0).broadcast_into(&mut msg[..]);
    Err(Error::input(String::from_utf8_lossy(&msg).into_owned()))
}

/// Check `dir` for `mode` without writing anything (collective).
pub fn check(dir: &Path, mode: Mode, world: &SimpleCommunicator) -> Result<()> {
    let verdict = if world.rank() == 0 { precheck(dir, mode) } else { Ok(()) };
    agree(world, verdict)
}

/// A claimed output directory; rank 0 holds its lock until this is dropped.
pub struct RunDir {
    pub path: PathBuf,
    _lock: Option<File>,
}

/// Create `dir`, take its lock and, with `--overwrite`, remove an earlier
/// run's results (collective). Call after every other check has passed.
pub fn claim(dir: &Path, mode: Mode, world: &SimpleCommunicator) -> Result<RunDir> {
    set_run_tag(world);
    let mut lock = None;
    let verdict = if world.rank() == 0 {
        claim_on_root(dir, mode).map(|f| lock = Some(f))
    } else {
        Ok(())
    };
    agree(world, verdict)?;
    Ok(RunDir {
        path: dir.to_path_buf(),
        _lock: lock,
    })
}

fn claim_on_root(dir: &Path, mode: Mode) -> std::result::Result<File, String> {
    precheck(dir, mode)?;
    let shown = dir.display();
    std::fs::create_dir_all(dir)
        .map_err(|e| format!("{shown}: cannot create the output directory: {e}; choose another with -o"))?;
    let lock_path = dir.join(LOCK);
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock_path)
        .map_err(|e| format!("{}: cannot open the lock file: {e}", lock_path.display()))?;
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        return Err(format!(
            "{shown}: another biofilm run is writing to this directory (it holds {LOCK}); wait for it to end or choose another directory with -o"
        ));
    }
    // Under the lock: what another run may have left meanwhile.
    precheck(dir, mode)?;
    if mode == Mode::Overwrite {
        for (name, is_dir) in results_in(dir) {
            let p = dir.join(&name);
            let removed = if is_dir {
                std::fs::remove_dir_all(&p)
            } else {
                std::fs::remove_file(&p)
            };
            removed.map_err(|e| format!("{}: cannot remove an earlier result: {e}", p.display()))?;
        }
    }
    Ok(file)
}

static RUN_TAG: OnceLock<String> = OnceLock::new();

/// Rank 0's process id on every rank: temporary names that every rank
/// agrees on (collective HDF5 files) and that no other run shares.
fn set_run_tag(world: &SimpleCommunicator) {
    let mut pid = std::process::id();
    world.process_at_rank(0).broadcast_into(&mut pid);
    let _ = RUN_TAG.set(format!("{pid}"));
}

/// The temporary name under which `path` is written before the rename.
pub fn temporary_name(path: &Path) -> PathBuf {
    let tag = RUN_TAG.get().cloned().unwrap_or_else(|| std::process::id().to_string());
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.{tag}.tmp"))
}

/// A run's output directory, opened only when the run is about to write:
/// every check that can fail (case, mesh, restart, solver options) runs
/// before [`Output::open`], which claims the directory and writes the
/// resolved case.
pub struct Output<'w> {
    dir: PathBuf,
    mode: Mode,
    world: &'w SimpleCommunicator,
    /// The claim of a top-level directory (rank 0 holds its lock).
    claim: Option<RunDir>,
    /// A subdirectory of an opened output (one run of a sweep).
    child: bool,
    opened: bool,
}

impl<'w> Output<'w> {
    /// Check `dir` for `mode`, writing nothing (collective).
    pub fn new(dir: PathBuf, mode: Mode, world: &'w SimpleCommunicator) -> Result<Output<'w>> {
        check(&dir, mode, world)?;
        Ok(Output {
            dir,
            mode,
            world,
            claim: None,
            child: false,
            opened: false,
        })
    }

    pub fn path(&self) -> &Path {
        &self.dir
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Claim the directory and write `lc` as `case.resolved.toml` (first
    /// call); later calls only return the path (collective).
    pub fn open(&mut self, lc: &LoadedCase) -> Result<PathBuf> {
        if self.opened {
            return Ok(self.dir.clone());
        }
        if self.child {
            create_subdir(&self.dir, self.world)?;
        } else {
            self.claim = Some(claim(&self.dir, self.mode, self.world)?);
        }
        if self.world.rank() == 0 {
            let resolved = toml::to_string(&lc.case).map_err(|e| Error::runtime(e.to_string()))?;
            write_atomic(&self.dir.join("case.resolved.toml"), &resolved).context("writing case.resolved.toml")?;
        }
        self.opened = true;
        Ok(self.dir.clone())
    }

    /// An output in the subdirectory `name` of this opened one.
    pub fn child(&self, name: &str) -> Output<'w> {
        debug_assert!(self.opened, "open the parent first");
        Output {
            dir: self.dir.join(name),
            mode: self.mode,
            world: self.world,
            claim: None,
            child: true,
            opened: false,
        }
    }
}

/// Rank 0 creates a subdirectory; every rank learns whether it worked.
fn create_subdir(dir: &Path, world: &SimpleCommunicator) -> Result<()> {
    let created = if world.rank() == 0 {
        std::fs::create_dir_all(dir).map_err(|e| e.to_string())
    } else {
        Ok(())
    };
    let mut ok = u8::from(created.is_ok());
    world.process_at_rank(0).broadcast_into(&mut ok);
    if ok == 0 {
        return Err(Error::runtime(format!(
            "{}: cannot create the directory{}",
            dir.display(),
            created.err().map(|e| format!(": {e}")).unwrap_or_default()
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_are_recognised_by_name() {
        for n in [
            "summary.json",
            "checkpoint-g0003.h5",
            "checkpoint-g0001-i000020.h5",
            ".fields.xdmf.77.tmp",
        ] {
            assert!(is_result(n, false), "{n}");
        }
        assert!(is_result("growth-0002", true) && is_result("monod", true));
        for n in ["notes.txt", "job-12.log", LOCK, "summary.json.bak"] {
            assert!(!is_result(n, false), "{n}");
        }
        assert!(!is_result("growth-x", true) && !is_result("data", true));
    }

    #[test]
    fn temporary_names_are_hidden_and_unique_per_run() {
        let t = temporary_name(Path::new("/a/b/summary.json"));
        let name = t.file_name().unwrap().to_str().unwrap();
        assert!(name.starts_with(".summary.json.") && name.ends_with(".tmp"), "{name}");
        assert!(is_result(name, false));
        assert_eq!(t.parent(), Some(Path::new("/a/b")));
    }
}
