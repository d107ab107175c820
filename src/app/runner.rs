//! The one runner every fixed-mesh problem kind goes through: it owns the
//! resolved case, the output directory, the time series, the field writer,
//! the step loop with its progress bar, checkpoints on a stop request and
//! the typed summary. A problem kind only says how to take one step, what
//! to record and save, and what to report ([`Problem`]).

use super::restart::{self, Resume};
use super::summary::{Results, Summary, WallTime, Work};
use super::{Output, Setup};
use crate::case::LoadedCase;
use crate::error::{Context, Result};
use crate::info;
use crate::io::checkpoint::Record;
use crate::io::{FieldWriter, TimeSeries};
use crate::physics::StepReport;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What every problem's runner shares: the case, its distributed set-up
/// and the communicator.
#[derive(Clone, Copy)]
pub(super) struct Inputs<'a> {
    pub lc: &'a LoadedCase,
    pub s: &'a Setup,
    pub world: &'a SimpleCommunicator,
}

impl<'a> Inputs<'a> {
    /// The mesh part, numbering and communicator a field's solver is built on.
    pub fn discrete(&self) -> crate::physics::Discrete<'a> {
        crate::physics::Discrete {
            mesh: &self.s.mesh,
            layout: self.s.layout.clone(),
            comm: self.world,
        }
    }

    /// Time steps of a transient case.
    pub fn time_steps(&self) -> usize {
        let time = &self.lc.case.time;
        (time.t_end / time.dt).round().max(1.0) as usize
    }

    /// Whether the case steps in time (`[time] steady = false`).
    pub fn transient(&self) -> bool {
        !self.lc.case.time.steady
    }

    /// The steps of the run: the time steps of a transient case, the one
    /// solve of a steady one.
    pub fn steps(&self) -> usize {
        if self.transient() {
            self.time_steps()
        } else {
            1
        }
    }
}

/// One step's outcome, as the problem reports it to the runner.
pub(super) struct Advance {
    pub report: StepReport,
    /// The problem's own columns of this step's time-series row.
    pub row: Vec<f64>,
    /// The progress line's text.
    pub progress: String,
}

/// What the runner needs to know of a problem before it steps.
pub(super) struct Plan {
    /// The checkpoint kind, checked when a run continues from one.
    pub kind: &'static str,
    /// Whether the problem steps in time (and so can stop and continue).
    pub transient: bool,
    pub n_steps: usize,
}

impl Plan {
    /// Time steps as the case's `[time]` says, or one solve when steady.
    pub fn of_case(kind: &'static str, cx: &Inputs) -> Plan {
        Plan {
            kind,
            transient: cx.transient(),
            n_steps: cx.steps(),
        }
    }
}

/// The hooks of one problem kind.
pub(super) trait Problem {
    fn plan(&self) -> Plan;
    /// Time reached (the load factor for load steps).
    fn time(&self) -> f64;
    /// The problem's own time-series columns, after the common ones.
    fn columns(&self) -> Vec<String>;
    /// Take step `step` (from 1).
    fn step(&mut self, step: usize) -> Result<Advance>;
    fn write_fields(&mut self, w: &mut FieldWriter) -> Result<()>;
    /// The solver state and the problem's own totals into a checkpoint
    /// (collective).
    fn save(&self, r: &mut Record) -> Result<()>;
    /// The state of `save` back, at time `t`.
    fn restore(&mut self, res: &Resume, t: f64) -> Result<()>;
    /// The state (not the solver's history) of another run's `save` as this
    /// run's state at time `t` (`--start-from`; only FSI takes it, which
    /// `app::run` checks before anything is written).
    fn start_from(&mut self, res: &Resume, _t: f64) -> Result<()> {
        Err(crate::error::Error::input(format!(
            "{}: --start-from takes the state of transient FSI runs only",
            res.path.display()
        )))
    }
    /// The results after the last step.
    fn summarise(&mut self, series: &TimeSeries, results: &mut Results) -> Result<()>;
    /// The linear solver, as PETSc describes it.
    fn solver(&self) -> Result<String>;
    /// Parts of the solve time that the problem measures itself.
    fn solve_parts(&self) -> Vec<(&'static str, f64)> {
        Vec::new()
    }
}

/// Where a run's first state comes from.
#[derive(Clone, Copy)]
pub(super) enum Start<'a> {
    /// The case's initial state.
    Initial,
    /// `--restart`: this case's own checkpoint, continued exactly.
    Restart(&'a Path),
    /// `--start-from`: the state in a checkpoint of another run of the same
    /// problem kind on the same mesh (any other setting may differ), taken
    /// as this run's state at that checkpoint's time.
    From(&'a Path),
}

/// The columns every time series starts with.
pub(super) const COMMON_COLUMNS: [&str; 5] = ["step", "time", "newton_iterations", "ksp_iterations", "step_seconds"];

/// Build the problem with `build`, then run it from `start`; the summary.
pub(super) fn run<'a, P: Problem>(
    cx: &Inputs<'a>,
    out: &mut Output,
    setup_seconds: f64,
    start: Start,
    build: impl FnOnce(Inputs<'a>) -> Result<P>,
) -> Result<Summary> {
    let t_start = Instant::now();
    let mut wall = WallTime {
        setup: setup_seconds,
        ..WallTime::default()
    };
    let t0 = Instant::now();
    let mut problem = build(*cx)?;
    let kind = problem.plan().kind;
    let (resume, state) = match start {
        Start::Initial => (None, None),
        Start::Restart(path) => (Some(restart::read(path, kind, &cx.s.fingerprint)?), None),
        Start::From(path) => (None, Some(restart::read_state(path, kind, &cx.s.fingerprint)?)),
    };
    let resume = resume.as_ref();
    let mut run = Run::new(cx, &problem);
    if let Some(res) = resume {
        run.resume(&mut problem, res)?;
    }
    if let Some(res) = &state {
        run.start_from(&mut problem, res)?;
    }
    wall.solver_setup = t0.elapsed().as_secs_f64();
    let out_dir = out.open(cx.lc)?;
    run.open(&out_dir, resume)?;
    if problem.plan().transient && resume.is_none() {
        run.write_fields(&mut problem)?;
    }
    run.steps(&mut problem, &out_dir)?;
    let t0 = Instant::now();
    let mut results = Results::default();
    problem.summarise(&run.series, &mut results)?;
    wall.results = t0.elapsed().as_secs_f64();
    wall.solve = run.solve_seconds;
    wall.output = run.output_seconds;
    wall.parts = problem
        .solve_parts()
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
    run.work.final_time = problem.time();
    let mut summary = header(cx, problem.solver()?, run.work, results, wall);
    summary.wall_time.total = t_start.elapsed().as_secs_f64() + setup_seconds;
    Ok(summary)
}

/// The summary of a run on `cx` (peak memory is collective).
pub(super) fn header(cx: &Inputs, solver: String, work: Work, results: Results, wall_time: WallTime) -> Summary {
    let s = cx.s;
    Summary {
        case: cx.lc.file(),
        problem: cx.lc.case.problem.kind,
        dim: s.mesh.dim,
        ranks: cx.world.size(),
        cells: s.global_cells,
        nodes: s.global_nodes,
        dofs: Some(s.layout.n_global),
        solver: Some(solver),
        work: Some(work),
        results,
        wall_time,
        peak_memory_mib_per_rank: super::peak_memory_mib(cx.world),
        peak_memory_mib_by_rank: super::summary::peak_memory_mib_by_rank(cx.world),
        mesh_memory: Some(s.mesh_memory.clone()),
    }
}

/// The state of the step loop.
struct Run<'c, 'a> {
    cx: &'c Inputs<'a>,
    series: TimeSeries,
    writer: Option<FieldWriter>,
    work: Work,
    first: usize,
    /// The step the time series' first row follows (0, or the step a run
    /// started from another run's state began at).
    series_start: usize,
    n_steps: usize,
    solve_seconds: f64,
    output_seconds: f64,
}

impl<'c, 'a> Run<'c, 'a> {
    fn new<P: Problem>(cx: &'c Inputs<'a>, problem: &P) -> Self {
        let mut columns: Vec<String> = COMMON_COLUMNS.iter().map(|c| c.to_string()).collect();
        columns.extend(problem.columns());
        let refs: Vec<&str> = columns.iter().map(String::as_str).collect();
        Run {
            cx,
            series: TimeSeries::new(PathBuf::from("timeseries.csv"), &refs, cx.world.rank() as usize),
            writer: None,
            work: Work::default(),
            first: 0,
            series_start: 0,
            n_steps: problem.plan().n_steps,
            solve_seconds: 0.0,
            output_seconds: 0.0,
        }
    }

    fn resume<P: Problem>(&mut self, problem: &mut P, res: &Resume) -> Result<()> {
        let (step, series_start, t) = restart::resume_loop(res, &mut self.series, self.n_steps)?;
        self.series_start = series_start;
        let r = &res.record;
        let residuals = r.reals_any("work/residuals").map_err(|e| res.damaged(e))?.to_vec();
        let ksp = r.ints("work/ksp").map_err(|e| res.damaged(e))?;
        let ksp = ksp.iter().map(|&k| k.max(0) as usize).collect();
        let value = |name: &str| restart::total(r, name).map_err(|e| res.damaged(e));
        self.work = Work::from_named(value, residuals, ksp)?;
        problem.restore(res, t)?;
        self.first = step;
        info!("restart from {} after step {step} (t = {t:.6e})", res.path.display());
        Ok(())
    }

    /// Take the state of `res` at its time, which must be a step of this
    /// run before its last.
    fn start_from<P: Problem>(&mut self, problem: &mut P, res: &Resume) -> Result<()> {
        let t = res.record.scalar("loop/time").map_err(|e| res.damaged(e))?;
        let dt = self.cx.lc.case.time.dt;
        let step = (t / dt).round();
        if (step * dt - t).abs() > 1e-9 * dt || step as usize >= self.n_steps {
            return Err(crate::error::Error::input(format!(
                "{}: its time {t:.9e} s is not a step of this run (time.dt = {dt:e}, time.t_end = {:e}); \
                 give a time.dt that divides it and a later time.t_end",
                res.path.display(),
                self.cx.lc.case.time.t_end
            )));
        }
        problem.start_from(res, t)?;
        self.first = step as usize;
        self.series_start = self.first;
        info!("start from the state in {} (t = {t:.6e})", res.path.display());
        Ok(())
    }

    fn open(&mut self, out_dir: &Path, resume: Option<&Resume>) -> Result<()> {
        let t0 = Instant::now();
        self.series.set_path(out_dir.join("timeseries.csv"));
        if self.cx.lc.case.output.fields {
            self.writer = Some(restart::field_writer(out_dir, &self.cx.s.mesh, self.cx.world, resume)?);
        }
        self.output_seconds += t0.elapsed().as_secs_f64();
        Ok(())
    }

    fn write_fields<P: Problem>(&mut self, problem: &mut P) -> Result<()> {
        let t0 = Instant::now();
        if let Some(w) = self.writer.as_mut() {
            problem.write_fields(w)?;
        }
        self.output_seconds += t0.elapsed().as_secs_f64();
        Ok(())
    }

    fn flush(&mut self) -> Result<()> {
        let t0 = Instant::now();
        self.series.flush().context("writing timeseries.csv")?;
        self.output_seconds += t0.elapsed().as_secs_f64();
        Ok(())
    }

    /// Steps `first + 1 ..= n_steps`; on a stop request, the checkpoint.
    fn steps<P: Problem>(&mut self, problem: &mut P, out_dir: &Path) -> Result<()> {
        let every = self.cx.lc.case.output.every;
        let progress = crate::log::Progress::new(self.n_steps);
        for step in self.first + 1..=self.n_steps {
            let t0 = Instant::now();
            let adv = problem.step(step)?;
            let seconds = t0.elapsed().as_secs_f64();
            self.solve_seconds += seconds;
            self.work.add(&adv.report);
            let r = &adv.report;
            let mut row = vec![
                step as f64,
                problem.time(),
                r.newton_iterations as f64,
                r.ksp_total() as f64,
                seconds,
            ];
            row.extend(adv.row);
            self.series.push(row);
            progress.step(step, &adv.progress);
            let last = step == self.n_steps;
            if last || (every > 0 && step % every == 0) {
                self.write_fields(problem)?;
                self.flush()?;
            } else if step % 50 == 0 {
                self.flush()?;
            }
            let out = &self.cx.lc.case.output;
            if problem.plan().transient && out.checkpoint_every > 0 && step % out.checkpoint_every == 0 && !last {
                self.flush()?;
                let record = self.checkpoint(problem, step)?;
                let keep = (out.checkpoint_every, out.keep_checkpoints);
                restart::write_periodic(&record, out_dir, step, keep, self.cx.world)?;
            }
            if problem.plan().transient && restart::stop_requested(self.cx.world, step, self.n_steps) {
                self.flush()?;
                let record = self.checkpoint(problem, step)?;
                return Err(restart::write_and_stop(&record, out_dir, step, self.cx.world));
            }
        }
        self.flush()
    }

    /// The checkpoint after step `step` (collective).
    fn checkpoint<P: Problem>(&self, problem: &P, step: usize) -> Result<Record> {
        let cx = self.cx;
        let t = problem.time();
        let mut r = restart::loop_record(
            problem.plan().kind,
            &cx.s.fingerprint,
            cx.world,
            (step, self.series_start),
            t,
            &self.series,
        );
        restart::put_totals(&mut r, &self.work.named());
        r.put("work/residuals", 1, self.work.newton_residuals.clone());
        r.put_ints("work/ksp", self.work.ksp_iterations.iter().map(|&k| k as i64).collect());
        if let Some(w) = &self.writer {
            r.put_text("fields", w.state());
        }
        problem.save(&mut r)?;
        Ok(r)
    }
}
