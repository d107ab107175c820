//! Every time-stepping run stops on SIGUSR1 at the end of the step it is
//! in, with a checkpoint and exit code 75, and `--restart` continues it to
//! the same results as the uninterrupted run: the same time series, the
//! same fields, the same summary (wall times and memory aside). On one
//! rank the computation is deterministic and the results are bit for bit
//! the same; a checkpoint of another case or mesh, or a damaged one, is
//! refused with exit code 2 and nothing written.

mod common;
use biofilm::io::hdf5::H5File;
use common::*;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn run_cmd(case_path: &Path, ranks: usize, out: &Path, sets: &[&str]) -> Command {
    let mut c = biofilm(ranks);
    c.arg("run").arg(case_path).arg("-o").arg(out).arg("-q");
    c.args(sets.iter().flat_map(|s| ["--set", s]));
    c
}

/// A deterministic pseudo-random fraction in [0, 1) for `seed`.
fn fraction(seed: u64) -> f64 {
    let x = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (x >> 11) as f64 / (1u64 << 53) as f64
}

/// Run into `out` and send SIGUSR1 after `delay`; the exit code.
fn run_and_signal(c: &mut Command, delay: Duration) -> Option<i32> {
    let mut child = c.spawn().expect("cannot start biofilm");
    std::thread::sleep(delay);
    unsafe { libc::kill(child.id() as i32, libc::SIGUSR1) };
    child.wait().unwrap().code()
}

/// Stop a run of `case` at a pseudo-random time, continue it with
/// `--restart`; returns (uninterrupted, restarted) output directories.
fn stopped_and_continued(name: &str, case_path: &Path, ranks: usize, sets: &[&str], seed: u64) -> (PathBuf, PathBuf) {
    let full = out_dir(&format!("{name}-full"));
    let t0 = Instant::now();
    let o = run_cmd(case_path, ranks, &full, sets).output().unwrap();
    assert_success(&o, &format!("{name}: uninterrupted run"));
    let seconds = t0.elapsed().as_secs_f64();
    for attempt in 0..6 {
        let part = out_dir(&format!("{name}-part"));
        // Somewhere between the first steps and the last ones.
        let at = seconds * (0.2 + 0.5 * fraction(seed + attempt)) * 0.8f64.powi(attempt as i32);
        let code = run_and_signal(&mut run_cmd(case_path, ranks, &part, sets), Duration::from_secs_f64(at));
        match code {
            Some(75) => {}
            Some(0) => continue, // finished before the signal: try earlier
            other => panic!("{name}: a stopped run exits with 75, not {other:?}"),
        }
        let latest = std::fs::read_to_string(part.join("checkpoint.latest")).unwrap();
        let ck = part.join(latest.trim());
        eprintln!(
            "{name}: stopped after {at:.2} s of {seconds:.2} s, checkpoint {}",
            ck.display()
        );
        let o = run_cmd(case_path, ranks, &part, sets)
            .arg("--restart")
            .arg(&ck)
            .output()
            .unwrap();
        assert_success(&o, &format!("{name}: restart from {}", ck.display()));
        return (full, part);
    }
    panic!("{name}: the run always finished before the signal");
}

/// Wall-clock columns and keys, which no two runs share.
const TIMING_COLUMNS: [&str; 4] = ["step_seconds", "residual_seconds", "jacobian_seconds", "solve_seconds"];
const TIMING_KEYS: [&str; 4] = [
    "wall_time",
    "peak_memory_mib_per_rank",
    "peak_memory_mib_by_rank",
    "step_seconds_median_second_half",
];

/// Largest difference of the two time series (timing columns aside),
/// relative to the largest magnitude of its column.
fn series_difference(a: &Path, b: &Path) -> f64 {
    series_difference_without(a, b, &[])
}

/// As [`series_difference`], without the columns `skip` as well.
fn series_difference_without(a: &Path, b: &Path, skip: &[&str]) -> f64 {
    let read = |p: &Path| -> (Vec<String>, Vec<Vec<f64>>) {
        let text = std::fs::read_to_string(p.join("timeseries.csv")).unwrap();
        let mut lines = text.lines();
        let header = lines.next().unwrap().split(',').map(str::to_owned).collect();
        let rows = lines
            .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
            .collect();
        (header, rows)
    };
    let ((ha, ra), (hb, rb)) = (read(a), read(b));
    assert_eq!(ha, hb, "same columns");
    assert_eq!(ra.len(), rb.len(), "same number of rows");
    let mut worst = 0.0f64;
    for (c, name) in ha.iter().enumerate() {
        if TIMING_COLUMNS.contains(&name.as_str()) || skip.contains(&name.as_str()) {
            continue;
        }
        let scale = ra.iter().fold(0.0f64, |m, r| m.max(r[c].abs())).max(1e-300);
        for (x, y) in ra.iter().zip(&rb) {
            worst = worst.max((x[c] - y[c]).abs() / scale);
        }
    }
    worst
}

/// The summary without its wall times and memory.
fn summary_without_timing(dir: &Path) -> Value {
    let mut s = read_summary(dir);
    for k in TIMING_KEYS {
        s.as_object_mut().unwrap().remove(k);
    }
    s
}

/// Every output step of every field in `names`, compared bit for bit.
fn assert_same_fields(a: &Path, b: &Path, names: &[&str]) {
    let (fa, fb) = (
        H5File::open(&a.join("fields.h5")).unwrap(),
        H5File::open(&b.join("fields.h5")).unwrap(),
    );
    for name in names {
        let mut step = 0;
        while let Ok((_, x)) = fa.read_f64(&format!("/fields/{name}/{step}")) {
            let (_, y) = fb
                .read_f64(&format!("/fields/{name}/{step}"))
                .expect("the same output steps");
            assert!(x == y, "field {name}, output step {step} differs");
            step += 1;
        }
        assert!(step > 0, "no output of {name}");
        assert!(
            fb.read_f64(&format!("/fields/{name}/{step}")).is_err(),
            "no extra output steps"
        );
    }
    let xdmf = |d: &Path| std::fs::read_to_string(d.join("fields.xdmf")).unwrap();
    assert_eq!(xdmf(a), xdmf(b), "fields.xdmf");
}

/// On one rank: identical time series, summary and fields.
fn bit_identical(name: &str, case_name: &str, sets: &[&str], fields: &[&str], seed: u64) {
    let (full, part) = stopped_and_continued(name, &case(case_name), 1, sets, seed);
    let d = series_difference(&full, &part);
    eprintln!("{name}: largest relative difference of the time series {d:e}");
    assert_eq!(d, 0.0, "{name}: the time series differ");
    assert_eq!(
        summary_without_timing(&full),
        summary_without_timing(&part),
        "{name}: summary"
    );
    if !fields.is_empty() {
        assert_same_fields(&full, &part, fields);
    }
}

#[test]
fn transport_continues_bit_for_bit() {
    let sets = ["time.dt=1e-4", "time.t_end=0.1", "output.every=100"];
    bit_identical("restart-heat", "heat-transient-2d.toml", &sets, &["u"], 1);
}

#[test]
fn periodic_checkpoints_keep_the_newest_and_continue_bit_for_bit() {
    let sets = ["time.dt=1e-4", "time.t_end=0.1", "output.every=100"];
    let periodic = [&sets[..], &["output.checkpoint_every=200", "output.keep_checkpoints=2"]].concat();
    let heat = case("heat-transient-2d.toml");
    let full = out_dir("periodic-full");
    assert_success(&run_cmd(&heat, 1, &full, &sets).output().unwrap(), "uninterrupted run");
    let part = out_dir("periodic-part");
    assert_success(
        &run_cmd(&heat, 1, &part, &periodic).output().unwrap(),
        "run with checkpoints",
    );
    let exists = |step: usize| part.join(format!("checkpoint-s{step:07}.h5")).exists();
    assert!(exists(600) && exists(800), "the newest two checkpoints are kept");
    assert!(
        !exists(200) && !exists(400) && !exists(1000),
        "older ones are deleted, none after the last step"
    );
    let latest = std::fs::read_to_string(part.join("checkpoint.latest")).unwrap();
    assert_eq!(latest.trim(), "checkpoint-s0000800.h5");
    // As if the job had died after step 799: continue from step 600.
    let o = run_cmd(&heat, 1, &part, &periodic)
        .arg("--restart")
        .arg(part.join("checkpoint-s0000600.h5"))
        .output()
        .unwrap();
    assert_success(&o, "restart from a periodic checkpoint");
    assert_eq!(series_difference(&full, &part), 0.0, "the time series differ");
    assert_eq!(summary_without_timing(&full), summary_without_timing(&part), "summary");
    assert_same_fields(&full, &part, &["u"]);
}

#[test]
fn a_moving_mesh_fluid_continues_bit_for_bit() {
    let sets = ["time.dt=0.004", "time.t_end=0.2", "output.every=10"];
    bit_identical(
        "restart-fluid",
        "mms-fluid-ale.toml",
        &sets,
        &["velocity", "pressure"],
        2,
    );
}

/// A checkpoint written on 2 ranks continues on 1 and on 4 ranks (another
/// partition): the time series and every field written after it agree with
/// the uninterrupted 2-rank run to the solver tolerance, and the field
/// file keeps its node order (rows compared one for one).
#[test]
fn a_two_rank_checkpoint_continues_on_one_and_on_four_ranks() {
    let sets = [
        "time.dt=0.004",
        "time.t_end=0.2",
        "output.every=10",
        "output.checkpoint_every=20",
    ];
    let fluid = case("mms-fluid-ale.toml");
    let full = out_dir("ranks-restart-full");
    assert_success(&run_cmd(&fluid, 2, &full, &sets).output().unwrap(), "2-rank run");
    let checkpoint = full.join("checkpoint-s0000020.h5");
    assert!(checkpoint.exists(), "the checkpoint after step 20");
    // Iteration counts depend on the partition (block preconditioners).
    let counts = ["newton_iterations", "ksp_iterations"];
    for ranks in [1, 4] {
        let dir = out_dir(&format!("ranks-restart-on-{ranks}"));
        std::fs::create_dir_all(&dir).unwrap();
        for f in [
            "fields.h5",
            "fields.xdmf",
            "timeseries.csv",
            "case.resolved.toml",
            "checkpoint-s0000020.h5",
        ] {
            std::fs::copy(full.join(f), dir.join(f)).unwrap();
        }
        let o = run_cmd(&fluid, ranks, &dir, &sets)
            .arg("--restart")
            .arg(dir.join("checkpoint-s0000020.h5"))
            .output()
            .unwrap();
        assert_success(&o, &format!("continued on {ranks} ranks"));
        let series = series_difference_without(&full, &dir, &counts);
        let (a, b) = (
            H5File::open(&full.join("fields.h5")).unwrap(),
            H5File::open(&dir.join("fields.h5")).unwrap(),
        );
        let mut fields = 0.0f64;
        for name in ["fields/velocity", "fields/pressure", "mesh/geometry"] {
            for step in 0..=5 {
                let (x, y) = (
                    a.read_f64(&format!("/{name}/{step}")),
                    b.read_f64(&format!("/{name}/{step}")),
                );
                if let (Ok((dx, x)), Ok((dy, y))) = (x, y) {
                    assert_eq!(dx, dy, "{name}/{step}: the same rows");
                    fields = fields.max(rel_diff(&x, &y));
                }
            }
        }
        assert_eq!(
            a.read_i64("/mesh/original_node_id").unwrap(),
            b.read_i64("/mesh/original_node_id").unwrap()
        );
        eprintln!("2 -> {ranks} ranks: time series differ by {series:.2e}, fields by {fields:.2e}");
        assert!(
            series < 1e-8 && fields < 1e-8,
            "continued on {ranks} ranks: series {series:e}, fields {fields:e}"
        );
        assert!(b.read_f64("/fields/velocity/5").is_ok(), "the last output step written");
        if ranks == 4 {
            // Again from the 4-rank run's own checkpoint on 4 ranks: the
            // file's rows are still the 2-rank run's.
            drop(b);
            let o = run_cmd(&fluid, 4, &dir, &sets)
                .arg("--restart")
                .arg(dir.join("checkpoint-s0000040.h5"))
                .output()
                .unwrap();
            assert_success(&o, "continued again on 4 ranks");
            let b = H5File::open(&dir.join("fields.h5")).unwrap();
            let (_, x) = a.read_f64("/fields/velocity/5").unwrap();
            let (_, y) = b.read_f64("/fields/velocity/5").unwrap();
            let d = rel_diff(&x, &y);
            eprintln!("2 -> 4 -> 4 ranks: last velocity differs by {d:.2e}");
            assert!(d < 1e-8, "continued twice: fields differ by {d:e}");
        }
    }
}

#[test]
fn elastodynamics_continues_bit_for_bit() {
    let sets = ["time.t_end=60.0"];
    bit_identical("restart-solid", "cantilever-vibration.toml", &sets, &[], 3);
}

/// FSI2 on the coarsest mesh: 200 steps, flapping under way, with the
/// kept Jacobian and its factorisation carried across the stop.
const FSI2_COARSE: &[&str] = &["mesh.file=meshes/turek-hron-fsi-H16.msh", "time.t_end=1.0"];

#[test]
fn fsi2_continues_bit_for_bit_with_its_kept_jacobian() {
    let sets = ["mesh.file=meshes/turek-hron-fsi-H16.msh", "time.t_end=1.5"];
    bit_identical(
        "restart-fsi2",
        "turek-hron-fsi2.toml",
        &sets,
        &["displacement", "velocity", "pressure"],
        4,
    );
}

/// The same with the fieldsplit solver, whose preconditioner is kept over
/// Newton iterations and steps: rebuilt on restart from the inputs it was
/// built from, with the iteration count it is judged against.
#[test]
fn fsi2_continues_bit_for_bit_with_its_kept_fieldsplit_preconditioner() {
    let sets = [
        "mesh.file=meshes/turek-hron-fsi-H16.msh",
        "time.t_end=0.15",
        "fsi.solver=\"fieldsplit\"",
    ];
    bit_identical(
        "restart-fsi2-fieldsplit",
        "turek-hron-fsi2.toml",
        &sets,
        &["displacement", "velocity", "pressure"],
        6,
    );
}

#[test]
fn a_signal_during_start_up_stops_the_run_after_its_first_step() {
    let out = out_dir("restart-early");
    let sets = ["time.dt=1e-4", "time.t_end=0.1"];
    let mut child = run_cmd(&case("heat-transient-2d.toml"), 1, &out, &sets)
        .spawn()
        .unwrap();
    // The moment the program catches SIGUSR1 (/proc/PID/status, SigCgt)
    // is when the signal is sent. PETSc's start-up catches SIGHUP: not yet
    // caught then, so the handler was installed before PETSc started.
    let caught = |pid: u32| -> u64 {
        let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
        status
            .lines()
            .find_map(|l| l.strip_prefix("SigCgt:"))
            .and_then(|m| u64::from_str_radix(m.trim(), 16).ok())
            .unwrap_or(0)
    };
    let bit = |sig: i32| 1u64 << (sig - 1);
    let t0 = Instant::now();
    let mask = loop {
        let m = caught(child.id());
        if m & bit(libc::SIGUSR1) != 0 {
            break m;
        }
        assert!(t0.elapsed().as_secs() < 30, "the handler was never installed");
        std::thread::sleep(Duration::from_micros(200));
    };
    unsafe { libc::kill(child.id() as i32, libc::SIGUSR1) };
    assert_eq!(
        mask & bit(libc::SIGHUP),
        0,
        "SIGUSR1 was caught only after PETSc started"
    );
    let code = child.wait().unwrap().code();
    assert_eq!(code, Some(75), "a signal during start-up is a stop request, not a kill");
    let latest = std::fs::read_to_string(out.join("checkpoint.latest")).unwrap();
    assert_eq!(latest.trim(), "checkpoint-s0000001.h5", "stopped after the first step");
}

#[test]
fn fsi2_on_two_ranks_continues_as_close_as_two_uninterrupted_runs_agree() {
    // MUMPS' parallel factorisation is not bitwise reproducible, so two
    // uninterrupted runs on 2 ranks differ by round-off that the flapping
    // amplifies; the restarted run must stay within that spread (a lost
    // Jacobian or predictor would cost the Newton tolerance, 1e-8, at once).
    let (full, part) = stopped_and_continued("restart-fsi2-2r", &case("turek-hron-fsi2.toml"), 2, FSI2_COARSE, 5);
    let again = out_dir("restart-fsi2-2r-again");
    let o = run_cmd(&case("turek-hron-fsi2.toml"), 2, &again, FSI2_COARSE)
        .output()
        .unwrap();
    assert_success(&o, "second uninterrupted run");
    let (spread, restarted) = (series_difference(&full, &again), series_difference(&full, &part));
    eprintln!("2 ranks: uninterrupted runs differ by {spread:e}, the restarted run by {restarted:e}");
    assert!(
        restarted <= 10.0 * spread.max(1e-12),
        "restart {restarted:e} vs spread {spread:e}"
    );
}

/// The coarse finger of the growth tests, on one rank.
const FINGER: &[&str] = &[
    "mesh.x.cells=[10, 4, 18]",
    "mesh.y.cells=[10, 10]",
    "growth.inner_steps_first=24",
    "growth.inner_steps=6",
    "constants.T_RAMP=0.05",
    "growth.steps=3",
];

#[test]
fn a_growth_run_continues_bit_for_bit_and_reports_the_whole_run() {
    let (full, part) = stopped_and_continued("restart-growth", &case("finger-deformable.toml"), 1, FINGER, 6);
    let read = |d: &Path| std::fs::read_to_string(d.join("interface.csv")).unwrap();
    assert_eq!(read(&full), read(&part), "interface.csv");
    for step in 0..3 {
        let dir = format!("growth-{step:04}");
        let names = [
            "concentration",
            "displacement",
            "velocity",
            "pressure",
            "interface_flux",
        ];
        assert_same_fields(&full.join(&dir), &part.join(&dir), &names);
    }
    let (a, b) = (summary_without_timing(&full), summary_without_timing(&part));
    assert_eq!(
        a["growth_records"], b["growth_records"],
        "every growth step in the summary"
    );
    assert_eq!(a, b, "summary");
    // The rigid finger on the same mesh is another case: refused.
    let ck = full.join("checkpoint-g0002.h5");
    let target = out_dir("restart-growth-rigid");
    let mut c = run_cmd(&case("finger-rigid.toml"), 1, &target, FINGER);
    c.arg("--restart").arg(&ck);
    let line = expect_exit(c, 2, "a deformable finger's checkpoint for the rigid finger");
    assert!(
        line.contains("another case") && line.contains("checkpoint-g0002.h5"),
        "{line}"
    );
    assert!(snapshot(&target).is_empty(), "nothing written");
}

#[test]
fn a_checkpoint_of_another_case_or_mesh_or_a_damaged_one_is_refused() {
    let heat = ["time.dt=1e-4", "time.t_end=0.1", "output.every=100"];
    let (_, part) = stopped_and_continued("restart-refused", &case("heat-transient-2d.toml"), 1, &heat, 7);
    let ck = part.join(std::fs::read_to_string(part.join("checkpoint.latest")).unwrap().trim());
    let target = out_dir("restart-refused-target");
    let before = snapshot(&target);
    let refused = |sets: &[&str], file: &Path, expect: &[&str]| {
        let mut c = run_cmd(&case("heat-transient-2d.toml"), 1, &target, sets);
        c.arg("--restart").arg(file);
        let line = expect_exit(c, 2, "refused restart");
        eprintln!("{line}");
        for e in expect {
            assert!(line.contains(e), "`{line}` should mention `{e}`");
        }
        assert!(
            before == snapshot(&target),
            "a refused restart wrote into the directory"
        );
    };
    let mut other_case = heat.to_vec();
    other_case.push("materials.domain.diffusivity=0.2");
    refused(&other_case, &ck, &["another case", "materials.domain.diffusivity"]);
    // Into the directory of the run itself: nothing there changes either.
    let own = snapshot(&part);
    let mut c = run_cmd(&case("heat-transient-2d.toml"), 1, &part, &other_case);
    c.arg("--restart").arg(&ck);
    expect_exit(c, 2, "refused restart into its own directory");
    assert!(own == snapshot(&part), "a refused restart changed the run's directory");
    let mut other_mesh = heat.to_vec();
    other_mesh.push("mesh.x={points=[0.0,1.0],cells=[31]}");
    refused(&other_mesh, &ck, &["another mesh"]);
    // One flipped bit in the data of Φ (node rows, written in parallel):
    // found by the file's digest.
    let bytes = std::fs::read(&ck).unwrap();
    let phi = H5File::open(&ck).unwrap().read_f64("/node/phi").unwrap().1;
    let probe = phi[phi.len() / 2].to_le_bytes();
    let at = bytes
        .windows(8)
        .position(|w| w == probe)
        .expect("Φ's bytes in the file");
    let mut flipped = bytes.clone();
    flipped[at + 3] ^= 0x10;
    let bad = target.parent().unwrap().join("restart-flipped.h5");
    std::fs::write(&bad, &flipped).unwrap();
    refused(&heat, &bad, &["restart-flipped.h5", "not a usable checkpoint"]);
    std::fs::write(&bad, &bytes[..bytes.len() / 2]).unwrap();
    refused(&heat, &bad, &["restart-flipped.h5", "checkpoint"]);
}

#[test]
fn a_rank_killed_ends_the_job_within_30_s_and_the_last_checkpoint_restarts() {
    let out = out_dir("restart-killed");
    let mut sets = FINGER.to_vec();
    sets.push("growth.steps=4");
    let mut job = run_cmd(&case("finger-deformable.toml"), 2, &out, &sets)
        .spawn()
        .unwrap();
    // Once the first growth step is saved, SIGKILL one rank.
    let t0 = Instant::now();
    while !out.join("checkpoint-g0001.h5").exists() {
        assert!(t0.elapsed().as_secs() < 300, "no checkpoint written");
        std::thread::sleep(Duration::from_millis(50));
    }
    let ranks = std::process::Command::new("pgrep")
        .arg("-P")
        .arg(job.id().to_string())
        .output()
        .unwrap();
    let pids: Vec<i32> = String::from_utf8_lossy(&ranks.stdout)
        .lines()
        .filter_map(|l| l.trim().parse().ok())
        .collect();
    assert!(!pids.is_empty(), "the ranks are children of mpirun");
    let killed_at = Instant::now();
    unsafe { libc::kill(*pids.last().unwrap(), libc::SIGKILL) };
    let status = loop {
        if let Some(s) = job.try_wait().unwrap() {
            break s;
        }
        assert!(
            killed_at.elapsed().as_secs() < 30,
            "the job still runs 30 s after a rank died"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    eprintln!(
        "a rank killed: the job ended after {:.1} s ({status:?})",
        killed_at.elapsed().as_secs_f64()
    );
    assert!(!status.success());
    let latest = std::fs::read_to_string(out.join("checkpoint.latest")).unwrap();
    let ck = out.join(latest.trim());
    let o = run_cmd(&case("finger-deformable.toml"), 2, &out, &sets)
        .arg("--restart")
        .arg(&ck)
        .output()
        .unwrap();
    assert_success(&o, &format!("restart from {} after the kill", ck.display()));
    assert_eq!(num(&read_summary(&out), "growth_steps"), 4.0);
}

/// `--start-from`: a new FSI run takes the state of another run's
/// checkpoint at its time, on any rank count and with its own Δt; what is
/// not such a state is refused before anything is written.
#[test]
fn an_fsi_run_starts_from_another_runs_state() {
    let sets = ["mesh.file=meshes/turek-hron-fsi-H16.msh", "time.t_end=1.5"];
    let first = out_dir("start-from-first");
    let mut a = sets.to_vec();
    a.push("output.checkpoint_every=100");
    assert_success(
        &run_cmd(&case("turek-hron-fsi2.toml"), 2, &first, &a).output().unwrap(),
        "first run",
    );
    let whole = read_summary(&first);
    let ck = first.join("checkpoint-s0000200.h5");
    let from = |dir: &Path, ranks: usize, extra: &[&str]| -> Command {
        let mut s = sets.to_vec();
        s.extend_from_slice(extra);
        let mut c = run_cmd(&case("turek-hron-fsi2.toml"), ranks, dir, &s);
        c.arg("--start-from").arg(&ck);
        c
    };
    // The same case from t = 1 s: the last 100 steps again, to the Newton
    // tolerance (1e-8 of each step's first residual), on 2 ranks and on 1.
    for (name, ranks) in [("start-from-2", 2), ("start-from-1", 1)] {
        let dir = out_dir(name);
        assert_success(&from(&dir, ranks, &[]).output().unwrap(), name);
        let s = read_summary(&dir);
        assert_eq!(num(&s, "steps"), 100.0, "steps 201 to 300");
        assert_same_values(&whole, &s, &["uy_A", "ux_A", "drag", "lift"], 1e-6, name);
    }
    // Its own Δt: 200 steps of 2.5 ms, the same motion to the time error.
    let dir = out_dir("start-from-dt");
    assert_success(&from(&dir, 2, &["time.dt=0.0025"]).output().unwrap(), "half Δt");
    let half = read_summary(&dir);
    assert_eq!(num(&half, "steps"), 200.0);
    assert_same_values(&whole, &half, &["uy_A", "drag"], 1e-2, "Δt halved from t = 1 s");
    // Refused, with nothing written: not a step of the run, another mesh,
    // together with --restart, not FSI.
    let refused_dir = out_dir("start-from-refused");
    let refused = |c: Command, expect: &str| {
        let line = expect_exit(c, 2, expect);
        assert!(line.contains(expect), "`{line}` should say `{expect}`");
        let left = std::fs::read_dir(&refused_dir).map_or(0, |d| d.count());
        assert_eq!(left, 0, "a refused start wrote results");
    };
    refused(from(&refused_dir, 1, &["time.dt=0.003"]), "not a step of this run");
    let other_mesh = ["mesh.file=meshes/turek-hron-fsi-H8.msh"];
    refused(from(&refused_dir, 1, &other_mesh), "another mesh");
    let mut both = from(&refused_dir, 1, &[]);
    both.arg("--restart").arg(&ck);
    refused(both, "give one of them");
    let mut heat = run_cmd(&case("heat-transient-2d.toml"), 1, &refused_dir, &[]);
    heat.arg("--start-from").arg(&ck);
    refused(heat, "transient FSI runs only");
}
