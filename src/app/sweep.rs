//! `biofilm sweep`: a parameter study. Every combination of the varied case
//! values (the cartesian product of the `--vary` lists) is one `biofilm
//! run` into its own directory, started as a separate process (under
//! `mpirun` when it asks for more than one rank), a few at a time; the
//! results of all runs are collected into one `sweep.csv`.
//!
//! A sweep started again with the same command keeps the runs that
//! finished (those with a `summary.json`), continues the ones that stopped
//! on request from their checkpoint, and starts the rest again (a run that
//! failed or was killed), so a study that was stopped or killed resumes. A stop request (SIGTERM, SIGUSR1) is passed
//! on to the running runs, which checkpoint; the sweep then exits 75.

use crate::case;
use crate::error::{Context, Error, Result};
use crate::info;
use crate::io::checkpoint::LATEST;
use crate::io::run_dir::LOCK;
use crate::io::write_atomic;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::fs::File;
use std::os::unix::io::AsRawFd;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// What `biofilm sweep` was asked for.
pub struct SweepRequest<'a> {
    pub case: &'a Path,
    /// `KEY=V1,V2,...`, one per varied value.
    pub vary: &'a [String],
    /// `KEY=VALUE` overrides common to every run.
    pub set: &'a [String],
    pub output: Option<&'a Path>,
    /// Runs at a time, and MPI ranks per run.
    pub jobs: usize,
    pub ranks: usize,
    /// Remove an earlier sweep's results from the directory first.
    pub overwrite: bool,
    /// PETSc options passed to every run.
    pub petsc_options: &'a [String],
}

/// One varied case value and the values it takes.
#[derive(Debug, Clone, PartialEq)]
struct Axis {
    key: String,
    values: Vec<String>,
}

/// The study: which case, what is fixed and what varies. A sweep directory
/// holds one plan (`sweep.json`); a different plan needs another directory.
#[derive(Debug, Clone, PartialEq)]
struct Plan {
    case: String,
    set: Vec<String>,
    axes: Vec<Axis>,
    petsc_options: Vec<String>,
}

/// How a run of the sweep ended.
#[derive(Debug, Clone, PartialEq)]
enum Status {
    Pending,
    /// Finished in an earlier start of the sweep (kept).
    Kept,
    Done,
    /// Stopped on request after a checkpoint (continued next time).
    Stopped,
    Failed(i32),
}

impl Status {
    fn label(&self) -> String {
        match self {
            Status::Pending => "pending".into(),
            Status::Kept | Status::Done => "done".into(),
            Status::Stopped => "stopped".into(),
            Status::Failed(code) => format!("failed (exit {code})"),
        }
    }
}

/// Run the parameter study of `req`.
pub fn sweep(req: &SweepRequest) -> Result<()> {
    let plan = Plan {
        case: req.case.display().to_string(),
        set: req.set.to_vec(),
        axes: parse_axes(req.vary)?,
        petsc_options: req.petsc_options.to_vec(),
    };
    if req.jobs == 0 || req.ranks == 0 {
        return Err(Error::input("--jobs and --ranks must be at least 1"));
    }
    let runs = combinations(&plan.axes);
    for (i, values) in runs.iter().enumerate() {
        case::load(req.case, &overrides(&plan, values))
            .map_err(|e| Error::input(format!("{e} (in sweep run {i}: {})", assignments(&plan.axes, values))))?;
    }
    let dir = match req.output {
        Some(o) => o.to_path_buf(),
        None => PathBuf::from("results").join(format!(
            "{}-sweep",
            req.case.file_stem().unwrap_or_default().to_string_lossy()
        )),
    };
    let _lock = claim(&dir, &plan, req.overwrite)?;
    let mut status: Vec<Status> = (0..runs.len())
        .map(|i| match finished(&run_dir(&dir, i)) {
            true => Status::Kept,
            false => Status::Pending,
        })
        .collect();
    let kept = status.iter().filter(|s| **s == Status::Kept).count();
    info!(
        "sweep of {} runs ({kept} finished earlier) in {}, {} at a time, {} rank(s) each",
        runs.len(),
        dir.display(),
        req.jobs,
        req.ranks
    );
    let stopped = execute(&dir, &plan, &runs, req, &mut status)?;
    write_table(&dir, &plan, &runs, &status)?;
    verdict(&dir, &status, stopped)
}

/// The sweep's exit: interrupted, failed runs, or done.
fn verdict(dir: &Path, status: &[Status], stopped: bool) -> Result<()> {
    let failed: Vec<String> = status
        .iter()
        .enumerate()
        .filter(|(_, s)| matches!(s, Status::Failed(_)))
        .map(|(i, s)| format!("{} ({})", run_name(i), s.label()))
        .collect();
    if stopped {
        return Err(Error::interrupted(format!(
            "sweep stopped on request; run the same command again to continue it (results so far in {})",
            dir.join("sweep.csv").display()
        )));
    }
    if !failed.is_empty() {
        return Err(Error::runtime(format!(
            "{} of {} runs failed: {}; their logs are run-NNN.log in {}",
            failed.len(),
            status.len(),
            failed.join(", "),
            dir.display()
        )));
    }
    info!("sweep done; results in {}", dir.join("sweep.csv").display());
    Ok(())
}

/// `KEY=V1,V2,...` → axes; a key varied twice or an empty list is refused.
fn parse_axes(vary: &[String]) -> Result<Vec<Axis>> {
    if vary.is_empty() {
        return Err(Error::input(
            "a sweep needs at least one --vary KEY=V1,V2,... (e.g. --vary growth.k3=1e-12,1e-11)",
        ));
    }
    let mut axes: Vec<Axis> = Vec::new();
    for arg in vary {
        let bad = |why: &str| {
            Error::input(format!(
                "--vary {}: {why}; write KEY=V1,V2,...",
                crate::error::clip(arg, 80)
            ))
        };
        let (key, list) = arg.split_once('=').ok_or_else(|| bad("no `=`"))?;
        let key = key.trim();
        if key.is_empty() {
            return Err(bad("no key before `=`"));
        }
        let values = split_values(list);
        if values.iter().any(|v| v.is_empty()) {
            return Err(bad("an empty value"));
        }
        if axes.iter().any(|a| a.key == key) {
            return Err(bad("this key is already varied; give all its values in one --vary"));
        }
        axes.push(Axis {
            key: key.to_string(),
            values,
        });
    }
    Ok(axes)
}

/// Split at the commas that are outside brackets and quotes, so that a
/// value may be a TOML array or a string holding a comma.
fn split_values(list: &str) -> Vec<String> {
    let (mut out, mut current, mut depth, mut quote) = (Vec::new(), String::new(), 0i32, None);
    for c in list.chars() {
        match (c, quote) {
            ('"' | '\'', None) => quote = Some(c),
            (q, Some(open)) if q == open => quote = None,
            ('[' | '{', None) => depth += 1,
            (']' | '}', None) => depth -= 1,
            (',', None) if depth == 0 => {
                out.push(current.trim().to_string());
                current.clear();
                continue;
            }
            _ => {}
        }
        current.push(c);
    }
    out.push(current.trim().to_string());
    out
}

/// Every combination of the axes' values; the first axis varies slowest.
fn combinations(axes: &[Axis]) -> Vec<Vec<String>> {
    let mut runs = vec![Vec::new()];
    for axis in axes {
        runs = runs
            .iter()
            .flat_map(|prefix| {
                axis.values.iter().map(move |v| {
                    let mut r = prefix.clone();
                    r.push(v.clone());
                    r
                })
            })
            .collect();
    }
    runs
}

/// The `--set` list of one run: the common overrides, then its values.
fn overrides(plan: &Plan, values: &[String]) -> Vec<String> {
    let mut all = plan.set.clone();
    all.extend(plan.axes.iter().zip(values).map(|(a, v)| format!("{}={v}", a.key)));
    all
}

fn assignments(axes: &[Axis], values: &[String]) -> String {
    let parts: Vec<String> = axes.iter().zip(values).map(|(a, v)| format!("{}={v}", a.key)).collect();
    parts.join(", ")
}

fn run_name(i: usize) -> String {
    format!("run-{i:03}")
}

fn run_dir(dir: &Path, i: usize) -> PathBuf {
    dir.join(run_name(i))
}

/// A run is finished when it wrote its summary (the last thing a run does).
fn finished(run: &Path) -> bool {
    std::fs::read_to_string(run.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Value>(&t).ok())
        .is_some()
}

impl Plan {
    fn to_json(&self) -> Value {
        let axes: Vec<Value> = self
            .axes
            .iter()
            .map(|a| json!({ "key": a.key, "values": a.values }))
            .collect();
        json!({ "case": self.case, "set": self.set, "vary": axes, "petsc_options": self.petsc_options })
    }

    fn from_json(v: &Value) -> Option<Plan> {
        let strings = |v: &Value| -> Option<Vec<String>> {
            v.as_array()?.iter().map(|s| s.as_str().map(str::to_string)).collect()
        };
        let axes = v["vary"]
            .as_array()?
            .iter()
            .map(|a| {
                Some(Axis {
                    key: a["key"].as_str()?.to_string(),
                    values: strings(&a["values"])?,
                })
            })
            .collect::<Option<Vec<Axis>>>()?;
        Some(Plan {
            case: v["case"].as_str()?.to_string(),
            set: strings(&v["set"])?,
            axes,
            petsc_options: strings(&v["petsc_options"])?,
        })
    }
}

/// Whether a directory entry is something a sweep writes.
fn is_sweep_result(name: &str) -> bool {
    let run = |s: &str| {
        s.strip_prefix("run-")
            .is_some_and(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
    };
    const FILES: [&str; 2] = ["sweep.json", "sweep.csv"];
    FILES.contains(&name) || run(name) || name.strip_suffix(".log").is_some_and(run)
}

/// Check the directory against the plan, take its lock, remove an earlier
/// sweep's results with `--overwrite`, and write the plan. Nothing is
/// written before every check has passed.
fn claim(dir: &Path, plan: &Plan, overwrite: bool) -> Result<File> {
    let shown = dir.display();
    let plan_path = dir.join("sweep.json");
    let earlier = std::fs::read_to_string(&plan_path).ok();
    if let (Some(text), false) = (&earlier, overwrite) {
        let same = serde_json::from_str::<Value>(text)
            .ok()
            .and_then(|v| Plan::from_json(&v))
            .as_ref()
            == Some(plan);
        if !same {
            return Err(Error::input(format!(
                "{shown}: holds a different sweep (its sweep.json); give --overwrite to replace it, or choose another directory with -o"
            )));
        }
    }
    if earlier.is_none() && !overwrite && dir.read_dir().is_ok_and(|mut d| d.next().is_some()) {
        return Err(Error::input(format!(
            "{shown}: is not empty and holds no sweep; choose another directory with -o"
        )));
    }
    std::fs::create_dir_all(dir).map_err(|e| {
        Error::input(format!(
            "{shown}: cannot create the sweep directory: {e}; choose another with -o"
        ))
    })?;
    let lock = File::options()
        .create(true)
        .truncate(false)
        .write(true)
        .open(dir.join(LOCK))
        .map_err(|e| Error::input(format!("{shown}: cannot open its lock file: {e}")))?;
    if unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        return Err(Error::input(format!(
            "{shown}: another sweep is running in this directory; wait for it to end or choose another with -o"
        )));
    }
    if overwrite {
        remove_sweep_results(dir)?;
    }
    let text = serde_json::to_string_pretty(&plan.to_json()).map_err(|e| Error::runtime(e.to_string()))?;
    write_atomic(&plan_path, &(text + "\n")).context("writing sweep.json")?;
    Ok(lock)
}

fn remove_sweep_results(dir: &Path) -> Result<()> {
    for entry in std::fs::read_dir(dir).context(dir.display())?.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if !is_sweep_result(&name) {
            continue;
        }
        let p = entry.path();
        let removed = if p.is_dir() {
            std::fs::remove_dir_all(&p)
        } else {
            std::fs::remove_file(&p)
        };
        removed.context(format!("removing {}", p.display()))?;
    }
    Ok(())
}

/// The runs that the sweep's last start saw stop on request (status
/// `stopped` in sweep.csv): they continue from their checkpoint.
fn stopped_earlier(dir: &Path) -> Vec<String> {
    let Ok(text) = std::fs::read_to_string(dir.join("sweep.csv")) else {
        return Vec::new();
    };
    let stopped = Status::Stopped.label();
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let mut fields = l.split(',');
            let run = fields.next()?;
            (fields.next()? == stopped).then(|| run.to_string())
        })
        .collect()
}

/// The command line of run `i`: continued from its checkpoint when it
/// stopped on request (`resume`), otherwise started afresh over whatever
/// it left (a run that failed or was killed).
fn run_command(dir: &Path, i: usize, plan: &Plan, values: &[String], ranks: usize, resume: bool) -> Result<Command> {
    let exe = std::env::current_exe().context("finding the biofilm executable")?;
    let mut cmd = if ranks > 1 {
        let launcher = std::env::var("BIOFILM_MPIRUN").unwrap_or_else(|_| "mpirun".into());
        let mut c = Command::new(launcher);
        let flags = std::env::var("BIOFILM_MPIRUN_FLAGS").unwrap_or_default();
        c.args(flags.split_whitespace())
            .arg("-n")
            .arg(ranks.to_string())
            .arg(exe);
        c
    } else {
        Command::new(exe)
    };
    let out = run_dir(dir, i);
    cmd.arg("run").arg(&plan.case).arg("-o").arg(&out);
    for o in overrides(plan, values) {
        cmd.arg("--set").arg(o);
    }
    let checkpoint = std::fs::read_to_string(out.join(LATEST))
        .ok()
        .map(|name| out.join(name.trim()))
        .filter(|p| resume && p.is_file());
    match checkpoint {
        Some(ck) => cmd.arg("--restart").arg(ck),
        None => cmd.arg("--overwrite"),
    };
    if !plan.petsc_options.is_empty() {
        cmd.arg("--").args(&plan.petsc_options);
    }
    let log = File::create(dir.join(format!("{}.log", run_name(i))))
        .context(format!("creating the log of {}", run_name(i)))?;
    let log_err = log.try_clone().context("opening a run log")?;
    cmd.stdin(Stdio::null()).stdout(log).stderr(log_err);
    Ok(cmd)
}

/// Run the pending runs, `req.jobs` at a time, updating `status` and
/// sweep.csv as each ends. True when a stop request ended the sweep.
fn execute(dir: &Path, plan: &Plan, runs: &[Vec<String>], req: &SweepRequest, status: &mut [Status]) -> Result<bool> {
    let mut queue: Vec<usize> = (0..runs.len())
        .filter(|&i| status[i] == Status::Pending)
        .rev()
        .collect();
    let stopped = stopped_earlier(dir);
    let mut running: Vec<(usize, Child, Instant)> = Vec::new();
    let mut forwarded = false;
    while !queue.is_empty() || !running.is_empty() {
        let stop = crate::signals::received();
        if stop && !forwarded {
            for (_, child, _) in &running {
                // mpirun passes SIGUSR1 on to every rank.
                unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGUSR1) };
            }
            forwarded = true;
        }
        while !stop && running.len() < req.jobs {
            let Some(i) = queue.pop() else { break };
            let resume = stopped.contains(&run_name(i));
            let child = run_command(dir, i, plan, &runs[i], req.ranks, resume)?
                .spawn()
                .context(format!("starting {}", run_name(i)))?;
            info!("{} started: {}", run_name(i), assignments(&plan.axes, &runs[i]));
            running.push((i, child, Instant::now()));
        }
        if stop && running.is_empty() {
            return Ok(true);
        }
        if reap(&mut running, plan, runs, status)? {
            write_table(dir, plan, runs, status)?;
        } else {
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    Ok(crate::signals::received())
}

/// Collect the runs that ended; true if any did.
fn reap(
    running: &mut Vec<(usize, Child, Instant)>,
    plan: &Plan,
    runs: &[Vec<String>],
    status: &mut [Status],
) -> Result<bool> {
    let mut any = false;
    let mut k = 0;
    while k < running.len() {
        let (i, child, t0) = &mut running[k];
        let Some(exit) = child.try_wait().context(format!("waiting for {}", run_name(*i)))? else {
            k += 1;
            continue;
        };
        status[*i] = match exit.code() {
            Some(0) => Status::Done,
            Some(crate::signals::EXIT_CHECKPOINTED) => Status::Stopped,
            Some(code) => Status::Failed(code),
            None => Status::Failed(-1),
        };
        info!(
            "{} {} after {:.1} s: {}",
            run_name(*i),
            status[*i].label(),
            t0.elapsed().as_secs_f64(),
            assignments(&plan.axes, &runs[*i])
        );
        running.swap_remove(k);
        any = true;
    }
    Ok(any)
}

/// The numbers of a finished run's summary: every top-level number, the
/// total wall time and, for growth, the largest interface speed of any
/// growth step.
fn metrics(run: &Path) -> BTreeMap<String, f64> {
    let mut m = BTreeMap::new();
    let Some(summary) = std::fs::read_to_string(run.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Value>(&t).ok())
    else {
        return m;
    };
    if let Some(obj) = summary.as_object() {
        for (k, v) in obj {
            if let Some(x) = v.as_f64() {
                m.insert(k.clone(), x);
            }
        }
    }
    if let Some(t) = summary["wall_time"]["total"].as_f64() {
        m.insert("wall_time_total".into(), t);
    }
    if let Some(records) = summary["growth_records"].as_array() {
        let speeds = records.iter().filter_map(|r| r["speed_max"].as_f64());
        if let Some(s) = speeds.reduce(f64::max) {
            m.insert("speed_max".into(), s);
        }
    }
    m
}

/// `sweep.csv`: one row per run (its values, status and results); the
/// result columns are the union over the finished runs.
fn write_table(dir: &Path, plan: &Plan, runs: &[Vec<String>], status: &[Status]) -> Result<()> {
    let results: Vec<BTreeMap<String, f64>> = (0..runs.len()).map(|i| metrics(&run_dir(dir, i))).collect();
    let mut columns: Vec<&String> = results.iter().flat_map(|m| m.keys()).collect();
    columns.sort();
    columns.dedup();
    let mut header = vec!["run".to_string(), "status".to_string()];
    header.extend(plan.axes.iter().map(|a| a.key.clone()));
    header.extend(columns.iter().map(|c| c.to_string()));
    let mut lines = vec![csv_row(&header)];
    for (i, values) in runs.iter().enumerate() {
        let mut row = vec![run_name(i), status[i].label()];
        row.extend(values.iter().cloned());
        row.extend(
            columns
                .iter()
                .map(|c| results[i].get(*c).map(|x| format!("{x:e}")).unwrap_or_default()),
        );
        lines.push(csv_row(&row));
    }
    write_atomic(&dir.join("sweep.csv"), &(lines.join("\n") + "\n")).context("writing sweep.csv")
}

/// A CSV line; fields holding a comma, quote or newline are quoted.
fn csv_row(fields: &[String]) -> String {
    let quoted: Vec<String> = fields
        .iter()
        .map(|f| match f.contains([',', '"', '\n']) {
            true => format!("\"{}\"", f.replace('"', "\"\"")),
            false => f.clone(),
        })
        .collect();
    quoted.join(",")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_split_outside_brackets_and_quotes() {
        assert_eq!(split_values("1e-12, 1e-11,1e-10"), ["1e-12", "1e-11", "1e-10"]);
        assert_eq!(split_values("[1, 2],[3, 4]"), ["[1, 2]", "[3, 4]"]);
        assert_eq!(split_values("\"a,b\",'c'"), ["\"a,b\"", "'c'"]);
    }

    #[test]
    fn the_product_varies_the_first_axis_slowest() {
        let axes = parse_axes(&["a=1,2".into(), "b=x,y,z".into()]).unwrap();
        let runs = combinations(&axes);
        assert_eq!(runs.len(), 6);
        assert_eq!(runs[0], ["1", "x"]);
        assert_eq!(runs[2], ["1", "z"]);
        assert_eq!(runs[3], ["2", "x"]);
    }

    #[test]
    fn bad_vary_arguments_are_refused() {
        for bad in ["growth.k3", "=1,2", "growth.k3=1,,2", "growth.k3="] {
            assert!(parse_axes(&[bad.into()]).is_err(), "{bad}");
        }
        assert!(parse_axes(&["a=1".into(), "a=2".into()]).is_err());
        assert!(parse_axes(&[]).is_err());
    }

    #[test]
    fn a_plan_survives_its_json() {
        let plan = Plan {
            case: "cases/x.toml".into(),
            set: vec!["growth.steps=2".into()],
            axes: parse_axes(&["growth.k1=1,2".into()]).unwrap(),
            petsc_options: vec!["-fsi_pc_type".into(), "lu".into()],
        };
        assert_eq!(Plan::from_json(&plan.to_json()).as_ref(), Some(&plan));
    }

    #[test]
    fn csv_fields_with_commas_are_quoted() {
        assert_eq!(
            csv_row(&["a".into(), "[1, 2]".into(), "x\"y".into()]),
            "a,\"[1, 2]\",\"x\"\"y\""
        );
        assert_eq!(csv_row(&["\"q,\"".into()]), "\"\"\"q,\"\"\"");
    }
}
