//! Helpers for tests that run the `biofilm` binary, on 1 or more ranks.
#![allow(dead_code)]

use biofilm::io::hdf5::H5File;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn case(name: &str) -> PathBuf {
    root().join("cases").join(name)
}

/// A fresh, empty output directory under target/test-output.
pub fn out_dir(name: &str) -> PathBuf {
    let d = root().join("target").join("test-output").join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The binary under `mpirun -n ranks` (or directly for one rank).
pub fn biofilm(ranks: usize) -> Command {
    let exe = env!("CARGO_BIN_EXE_biofilm");
    if ranks == 1 {
        return Command::new(exe);
    }
    let mut c = Command::new("mpirun");
    c.args(["--oversubscribe", "--bind-to", "none", "-n", &ranks.to_string(), exe])
        .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
        .env("OMPI_MCA_btl_vader_single_copy_mechanism", "none");
    c
}

/// The command `biofilm run CASE -o OUT [-q] --set ...` on `ranks`.
pub fn run_command(case_path: &Path, ranks: usize, out: &Path, quiet: bool, sets: &[&str]) -> Command {
    let mut c = biofilm(ranks);
    c.arg("run").arg(case_path).arg("-o").arg(out);
    if quiet {
        c.arg("-q");
    }
    for s in sets {
        c.arg("--set").arg(s);
    }
    c
}

/// `biofilm run CASE -o OUT -q --set ...` on `ranks`; panics with the output on failure.
pub fn run_case(case_path: &Path, ranks: usize, out: &Path, sets: &[&str]) -> Value {
    let o = run_command(case_path, ranks, out, true, sets)
        .output()
        .expect("cannot start biofilm");
    assert_success(&o, &format!("run {} on {ranks} ranks", case_path.display()));
    read_summary(out)
}

/// The committed case `case_name` with its text `from` replaced by `to`,
/// written as `file` into a fresh `out_dir(dir)`: its path. Panics if the
/// case no longer contains `from`.
pub fn edited_case(case_name: &str, from: &str, to: &str, dir: &str, file: &str) -> PathBuf {
    let text = std::fs::read_to_string(case(case_name)).unwrap();
    assert!(text.contains(from), "{case_name} no longer contains {from}");
    let path = out_dir(dir).join(file);
    std::fs::write(&path, text.replace(from, to)).unwrap();
    path
}

/// `run_case` of the committed case `case_name` into a fresh `out_dir(name)`:
/// that directory and the summary.
pub fn run_fresh(name: &str, case_name: &str, ranks: usize, sets: &[&str]) -> (PathBuf, Value) {
    let out = out_dir(name);
    let s = run_case(&case(case_name), ranks, &out, sets);
    (out, s)
}

/// `run_case` on 1 and on 2 ranks, into fresh `out_dir("{name}-1")` and
/// `out_dir("{name}-2")`: each run's directory and summary.
pub fn run_on_one_and_two_ranks(case_path: &Path, name: &str, sets: &[&str]) -> [(PathBuf, Value); 2] {
    [1, 2].map(|ranks| {
        let out = out_dir(&format!("{name}-{ranks}"));
        let s = run_case(case_path, ranks, &out, sets);
        (out, s)
    })
}

/// Run `c` and expect exit `code` (whatever it writes); return its stderr.
pub fn stderr_of_exit(mut c: Command, code: i32, what: &str) -> String {
    let o = c.output().expect("cannot start biofilm");
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert_eq!(
        o.status.code(),
        Some(code),
        "{what}: exit {:?}, stderr:\n{err}",
        o.status
    );
    err
}

pub fn assert_success(o: &Output, what: &str) {
    assert!(
        o.status.success(),
        "{what} failed ({:?})\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

pub fn read_summary(out: &Path) -> Value {
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json written");
    serde_json::from_str(&text).expect("summary.json parses")
}

pub fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("summary has no number `{key}`: {v}"))
}

/// A nodal field of the last output step, indexed by the original node id
/// (so runs on different rank counts compare entry by entry).
pub struct Field {
    pub coords: Vec<f64>,
    pub values: Vec<f64>,
    pub dim: usize,
    pub ncomp: usize,
}

pub fn read_field(out: &Path, name: &str) -> Field {
    let f = H5File::open(&out.join("fields.h5")).unwrap();
    let (_, ids) = f.read_i64("/mesh/original_node_id").unwrap();
    let (gd, geo) = f.read_f64("/mesh/geometry/0").unwrap();
    let mut step = 0;
    while f.read_f64(&format!("/fields/{name}/{}", step + 1)).is_ok() {
        step += 1;
    }
    let (vd, vals) = f.read_f64(&format!("/fields/{name}/{step}")).unwrap();
    let (n, dim, ncomp) = (ids.len(), gd[1], vd[1]);
    let mut coords = vec![0.0; n * dim];
    let mut values = vec![0.0; n * ncomp];
    for (row, &id) in ids.iter().enumerate() {
        let id = id as usize;
        coords[id * dim..(id + 1) * dim].copy_from_slice(&geo[row * dim..(row + 1) * dim]);
        values[id * ncomp..(id + 1) * ncomp].copy_from_slice(&vals[row * ncomp..(row + 1) * ncomp]);
    }
    Field {
        coords,
        values,
        dim,
        ncomp,
    }
}

/// max |a - b| / max |a|
pub fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let scale = a.iter().fold(0.0f64, |m, x| m.max(x.abs())).max(1e-300);
    a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs())) / scale
}

/// Least-squares slope of log(err) against log(h).
pub fn fitted_order(h: &[f64], err: &[f64]) -> f64 {
    let n = h.len() as f64;
    let lx: Vec<f64> = h.iter().map(|v| v.ln()).collect();
    let ly: Vec<f64> = err.iter().map(|v| v.ln()).collect();
    let mx = lx.iter().sum::<f64>() / n;
    let my = ly.iter().sum::<f64>() / n;
    let num: f64 = lx.iter().zip(&ly).map(|(x, y)| (x - mx) * (y - my)).sum();
    let den: f64 = lx.iter().map(|x| (x - mx) * (x - mx)).sum();
    num / den
}

/// Assert `value` within `rel` (relative) of `reference`, and log the deviation.
pub fn within(value: f64, reference: f64, rel: f64, what: &str) {
    let e = (value - reference).abs() / reference.abs();
    eprintln!(
        "{what}: {value:.8e} vs {reference:e} ({:+.3} %)",
        100.0 * (value - reference) / reference
    );
    assert!(
        e <= rel,
        "{what} = {value} is {:.3} % off {reference} (allowed {} %)",
        100.0 * e,
        100.0 * rel
    );
}

/// The number `key` of summary `s`, logged and asserted to be at most `bound`.
pub fn at_most(s: &Value, key: &str, bound: f64, what: &str) -> f64 {
    let v = num(s, key);
    eprintln!("{what}: {key} = {v:.3e} (at most {bound:e})");
    assert!(v <= bound, "{what}: {key} = {v} is above {bound:e}");
    v
}

/// Each of `keys` of summary `b` within `rel` (relative to `a`'s value) of
/// the same key of summary `a`; `what` names the two runs.
pub fn assert_same_values(a: &Value, b: &Value, keys: &[&str], rel: f64, what: &str) {
    for key in keys {
        let (x, y) = (num(a, key), num(b, key));
        eprintln!("{key}, {what}: {x:.12e} vs {y:.12e}");
        assert!(
            (x - y).abs() <= rel * x.abs(),
            "{key}, {what}: {y} vs {x} (allowed relative difference {rel:e})"
        );
    }
}

/// The nodal `fields` written in `a` and `b` (1 and 2 ranks, say) agree:
/// `rel_diff` at most `tol` for each.
pub fn assert_fields_agree(a: &Path, b: &Path, fields: &[&str], tol: f64) {
    let name = |d: &Path| d.file_name().unwrap_or_default().to_string_lossy().to_string();
    for f in fields {
        let d = rel_diff(&read_field(a, f).values, &read_field(b, f).values);
        eprintln!("{f}: {} vs {} max relative difference {d:.3e}", name(a), name(b));
        assert!(
            d <= tol,
            "{f} differs by {d} between {} and {} (allowed {tol:e})",
            name(a),
            name(b)
        );
    }
}

/// `fitted_order` of `err` against `h`, logged and asserted at least `min`.
pub fn assert_order_at_least(h: &[f64], err: &[f64], min: f64, what: &str) -> f64 {
    let order = fitted_order(h, err);
    eprintln!("{what}: errors {err:?}, order {order:.3}");
    assert!(order >= min, "{what} order {order} (at least {min} expected)");
    order
}

/// The fitted order in time of summary `key` over runs of `case_name` on
/// one rank with `time.theta=theta`, each `time.dt` of `dts`, then `sets`,
/// each written to `out_dir("{name}-{theta}-{dt}")`.
pub fn time_order(name: &str, case_name: &str, theta: f64, dts: &[f64], sets: &[&str], key: &str) -> f64 {
    let mut err = vec![];
    for dt in dts {
        let (t, d) = (format!("time.theta={theta}"), format!("time.dt={dt}"));
        let mut all = vec![t.as_str(), d.as_str()];
        all.extend_from_slice(sets);
        let s = run_case(&case(case_name), 1, &out_dir(&format!("{name}-{theta}-{dt}")), &all);
        err.push(num(&s, key));
    }
    let order = fitted_order(dts, &err);
    eprintln!("{case_name}, theta {theta}: errors {err:?}, order {order:.3}");
    order
}

/// Wait (polling every 20 ms) until `done`, at most `seconds`; panics with `what` after that.
pub fn wait_until(seconds: u64, what: &str, mut done: impl FnMut() -> bool) {
    let t0 = std::time::Instant::now();
    while !done() {
        assert!(t0.elapsed().as_secs() < seconds, "{what}");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// A summary entry that is an array of numbers.
pub fn numbers(v: &Value, key: &str) -> Vec<f64> {
    v[key]
        .as_array()
        .unwrap_or_else(|| panic!("summary has no array `{key}`: {v}"))
        .iter()
        .map(|x| x.as_f64().expect("numbers"))
        .collect()
}

/// Every file under `dir` with its bytes (a directory's state, to show
/// that a refused run changed nothing).
pub fn snapshot(dir: &Path) -> std::collections::BTreeMap<PathBuf, Vec<u8>> {
    let mut out = std::collections::BTreeMap::new();
    if !dir.exists() {
        return out;
    }
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if e.file_type().unwrap().is_dir() {
                out.insert(p.clone(), Vec::new());
                stack.push(p);
            } else {
                out.insert(p.clone(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

/// Run `biofilm` with `args` and expect exit `code` with one stderr line
/// (for codes 2 and 3) and no panic; return that line.
pub fn expect_exit(c: Command, code: i32, what: &str) -> String {
    let err = stderr_of_exit(c, code, what);
    assert!(
        !err.contains("panicked") && !err.contains("backtrace") && !err.contains("Signal:"),
        "{what}: {err}"
    );
    let lines: Vec<&str> = err
        .lines()
        .filter(|l| !l.trim().is_empty() && (l.starts_with("error") || l.starts_with("stopped")))
        .collect();
    assert_eq!(lines.len(), 1, "{what}: one error line expected, got:\n{err}");
    assert!(
        lines[0].chars().count() <= 320,
        "{what}: error line too long ({})",
        lines[0].len()
    );
    lines[0].to_string()
}

/// `scripts/plot-growth --results RESULTS --figures RESULTS/figures`,
/// which must succeed; the figures folder.
pub fn plot_growth(results: &Path) -> PathBuf {
    let figures = results.join("figures");
    let o = Command::new(root().join("scripts/plot-growth"))
        .arg("--results")
        .arg(results)
        .arg("--figures")
        .arg(&figures)
        .output()
        .unwrap();
    assert_success(&o, "scripts/plot-growth");
    figures
}

/// The coarse deformable finger (10 µm cells, short inner loops, a short
/// ramp): `--set`s for cases/finger-deformable.toml and its variants.
pub const COARSE_FINGER: &[&str] = &[
    "mesh.x.cells=[10, 4, 18]",
    "mesh.y.cells=[10, 10]",
    "growth.inner_steps_first=24",
    "growth.inner_steps=6",
    "constants.T_RAMP=0.05",
];

/// Run the ignored test `name` of the calling test binary on `ranks` MPI
/// ranks (for checks that need several ranks in one process group),
/// within `seconds`; fails unless it passed on every rank. Its output.
pub fn run_inner_on_ranks(name: &str, ranks: usize, seconds: u64) -> String {
    let me = std::env::current_exe().unwrap();
    let o = Command::new("timeout")
        .arg(seconds.to_string())
        .args([
            "mpirun",
            "--oversubscribe",
            "--bind-to",
            "none",
            "-n",
            &ranks.to_string(),
        ])
        .arg(me)
        .args(["--ignored", "--exact", name, "--test-threads=1", "--nocapture"])
        .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
        .env("OMPI_MCA_btl_vader_single_copy_mechanism", "none")
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        o.status.success() && text.contains("1 passed"),
        "{name} on {ranks} ranks failed:\n{text}"
    );
    text
}
