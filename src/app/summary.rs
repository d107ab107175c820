//! `summary.json`: one typed record for every problem kind. The header,
//! the work counters and the timers mean the same for every kind; the
//! problem's own results (forces, errors, energies, periodic states) sit
//! beside them under their own names.

use crate::case::ProblemKind;
use crate::error::{Context, Error, Result};
use crate::io::write_atomic;
use crate::physics::StepReport;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use serde::Serialize;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;

/// A run's summary, written as `summary.json` by rank 0.
#[derive(Serialize)]
pub struct Summary {
    /// The case file.
    pub case: String,
    pub problem: ProblemKind,
    pub dim: usize,
    pub ranks: i32,
    pub cells: usize,
    pub nodes: usize,
    /// Unknowns (none for growth, whose meshes change).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dofs: Option<usize>,
    /// The linear solver as PETSc describes it (none for growth, which
    /// runs several).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub solver: Option<String>,
    /// Work counters of the steps (none for growth: its inner loops report
    /// theirs per growth step).
    #[serde(flatten)]
    pub work: Option<Work>,
    /// The problem's own results, each under its documented name.
    #[serde(flatten)]
    pub results: Results,
    pub wall_time: WallTime,
    /// Largest peak resident memory of any rank.
    pub peak_memory_mib_per_rank: f64,
    /// Peak resident memory of each rank.
    pub peak_memory_mib_by_rank: Vec<f64>,
    /// Mesh data held (none for growth, whose meshes change).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mesh_memory: Option<MeshMemory>,
}

/// Bytes of mesh data: the whole mesh, which only the reader (rank 0)
/// holds and only during set-up, and each rank's part after it.
#[derive(Serialize, Clone, Debug, Default)]
pub struct MeshMemory {
    pub whole_mesh_bytes: usize,
    /// Each rank's part, and the share of it in ghost nodes and halo cells.
    pub part_bytes_by_rank: Vec<usize>,
    pub halo_bytes_by_rank: Vec<usize>,
}

impl MeshMemory {
    /// Collective: every rank's part of `local`.
    pub fn of(whole_mesh_bytes: usize, local: &crate::mesh::LocalMesh, world: &SimpleCommunicator) -> MeshMemory {
        let (part, halo) = local.bytes();
        let mut all = vec![0u64; 2 * world.size() as usize];
        world.all_gather_into(&[part as u64, halo as u64][..], &mut all[..]);
        MeshMemory {
            whole_mesh_bytes,
            part_bytes_by_rank: all.iter().step_by(2).map(|&b| b as usize).collect(),
            halo_bytes_by_rank: all.iter().skip(1).step_by(2).map(|&b| b as usize).collect(),
        }
    }
}

/// Resident memory of each rank now (MiB; collective).
pub fn resident_memory_mib_by_rank(world: &SimpleCommunicator) -> Vec<f64> {
    // The second field of /proc/self/statm: resident pages.
    let pages = std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|t| t.split_whitespace().nth(1).and_then(|v| v.parse::<f64>().ok()))
        .unwrap_or(0.0);
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) } as f64;
    let mut all = vec![0.0f64; world.size() as usize];
    world.all_gather_into(&(pages * page / (1024.0 * 1024.0)), &mut all[..]);
    all
}

/// Peak resident memory of each rank (MiB; collective).
pub fn peak_memory_mib_by_rank(world: &SimpleCommunicator) -> Vec<f64> {
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // ru_maxrss is in KiB on Linux.
    let mine = if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } == 0 {
        usage.ru_maxrss as f64 / 1024.0
    } else {
        0.0
    };
    let mut all = vec![0.0f64; world.size() as usize];
    world.all_gather_into(&mine, &mut all[..]);
    all
}

impl Summary {
    pub fn write(&self, dir: &Path, rank: usize) -> Result<()> {
        if rank != 0 {
            return Ok(());
        }
        let text = serde_json::to_string_pretty(self).map_err(|e| Error::runtime(e.to_string()))?;
        write_atomic(&dir.join("summary.json"), &(text + "\n")).context("writing summary.json")
    }
}

/// Work counted over the steps of a run (time steps, load steps, or the one
/// solve of a steady problem).
#[derive(Serialize, Default, Clone)]
pub struct Work {
    /// Steps taken (time steps, load steps, or 1).
    pub steps: usize,
    /// Time at the end of the run (the load factor for load steps).
    pub final_time: f64,
    /// Newton iterations: most in one step, and over the run.
    pub newton_iterations_max: usize,
    pub newton_iterations_total: usize,
    /// Krylov iterations over the run.
    pub ksp_iterations_total: usize,
    /// Most Krylov iterations of any one linear solve, and the mean.
    pub ksp_iterations_max: usize,
    pub ksp_iterations_mean: f64,
    /// Step cuts after failed solves.
    pub step_cuts: usize,
    /// The last step's |F| per Newton iteration and its Krylov iterations.
    pub newton_residuals: Vec<f64>,
    pub ksp_iterations: Vec<usize>,
    #[serde(skip)]
    linear_solves: usize,
}

impl Work {
    pub fn add(&mut self, r: &StepReport) {
        self.steps += 1;
        self.newton_iterations_max = self.newton_iterations_max.max(r.newton_iterations);
        self.newton_iterations_total += r.newton_iterations;
        self.ksp_iterations_total += r.ksp_total();
        self.ksp_iterations_max = self.ksp_iterations_max.max(r.ksp_max());
        self.linear_solves += r.ksp_iterations.len();
        self.ksp_iterations_mean = self.ksp_iterations_total as f64 / self.linear_solves.max(1) as f64;
        self.step_cuts += r.cuts;
        self.newton_residuals.clone_from(&r.residuals);
        self.ksp_iterations.clone_from(&r.ksp_iterations);
    }

    /// The counters of several runs together (the last run's history).
    pub fn merge(&mut self, other: &Work) {
        self.steps += other.steps;
        self.final_time = other.final_time;
        self.newton_iterations_max = self.newton_iterations_max.max(other.newton_iterations_max);
        self.newton_iterations_total += other.newton_iterations_total;
        self.ksp_iterations_total += other.ksp_iterations_total;
        self.ksp_iterations_max = self.ksp_iterations_max.max(other.ksp_iterations_max);
        self.linear_solves += other.linear_solves;
        self.ksp_iterations_mean = self.ksp_iterations_total as f64 / self.linear_solves.max(1) as f64;
        self.step_cuts += other.step_cuts;
        self.newton_residuals.clone_from(&other.newton_residuals);
        self.ksp_iterations.clone_from(&other.ksp_iterations);
    }

    /// The counters as named totals, for a checkpoint.
    pub fn named(&self) -> Vec<(&'static str, f64)> {
        vec![
            ("steps", self.steps as f64),
            ("newton_max", self.newton_iterations_max as f64),
            ("newton", self.newton_iterations_total as f64),
            ("ksp", self.ksp_iterations_total as f64),
            ("ksp_max", self.ksp_iterations_max as f64),
            ("linear_solves", self.linear_solves as f64),
            ("cuts", self.step_cuts as f64),
        ]
    }

    /// The counters from named totals; `value` reads one by name.
    pub fn from_named(value: impl Fn(&str) -> Result<f64>, residuals: Vec<f64>, ksp: Vec<usize>) -> Result<Work> {
        let ksp_total = value("ksp")? as usize;
        let linear_solves = value("linear_solves")? as usize;
        Ok(Work {
            steps: value("steps")? as usize,
            final_time: 0.0,
            newton_iterations_max: value("newton_max")? as usize,
            newton_iterations_total: value("newton")? as usize,
            ksp_iterations_total: ksp_total,
            ksp_iterations_max: value("ksp_max")? as usize,
            ksp_iterations_mean: ksp_total as f64 / linear_solves.max(1) as f64,
            step_cuts: value("cuts")? as usize,
            newton_residuals: residuals,
            ksp_iterations: ksp,
            linear_solves,
        })
    }
}

/// A problem's own results, by name (serialised flat beside the header).
#[derive(Serialize, Default)]
#[serde(transparent)]
pub struct Results(BTreeMap<String, Value>);

impl From<serde_json::Map<String, Value>> for Results {
    fn from(map: serde_json::Map<String, Value>) -> Self {
        Results(map.into_iter().collect())
    }
}

impl Results {
    pub fn set(&mut self, key: impl Into<String>, value: impl Serialize) {
        let v = serde_json::to_value(value).unwrap_or(Value::Null);
        self.0.insert(key.into(), v);
    }

    pub fn get(&self, key: &str) -> Option<&Value> {
        self.0.get(key)
    }

    pub fn f64(&self, key: &str) -> Option<f64> {
        self.0.get(key).and_then(Value::as_f64)
    }
}

/// Wall seconds of rank 0, with one meaning for every problem kind.
#[derive(Serialize, Default, Clone)]
pub struct WallTime {
    /// Mesh built or read, partitioned and distributed; dof layout.
    pub setup: f64,
    /// The problem's solvers built and its initial state set.
    pub solver_setup: f64,
    /// Every step: assembly, nonlinear and linear solves (output excluded).
    pub solve: f64,
    /// Fields, time series and checkpoints written.
    pub output: f64,
    /// Results after the last step: errors, probes, Jacobian checks.
    pub results: f64,
    /// The whole run, from reading the case to the summary.
    pub total: f64,
    /// Parts of `solve` that a problem measures itself (e.g. `assembly`,
    /// `linear_solve`), or of a growth run's inner loops.
    #[serde(flatten)]
    pub parts: BTreeMap<String, f64>,
}
