//! The promises a run makes about bad input and its output directory:
//! bad input is exit 2 with one line naming the file and the key, line or
//! cell, and leaves the output directory exactly as it was, even with
//! `--overwrite`; a directory holding another run is refused; two runs
//! never write into one directory at once.

mod common;
use common::*;
use std::path::{Path, PathBuf};
use std::process::Command;

const HEAT: &str = "heat-transient-2d.toml";

/// A directory holding the results of a finished heat run.
fn earlier_run(name: &str) -> PathBuf {
    let d = out_dir(name);
    run_case(&case(HEAT), 1, &d, &[]);
    std::fs::write(d.join("notes.txt"), "the user's own file\n").unwrap();
    d
}

fn run_into(case_path: &Path, out: &Path, sets: &[&str], extra: &[&str]) -> Command {
    let mut c = biofilm(1);
    c.arg("run").arg(case_path).arg("-o").arg(out).arg("-q");
    c.args(sets.iter().flat_map(|s| ["--set", s]));
    c.args(extra);
    c
}

/// `case` with `sets` (and `extra` arguments), run with `--overwrite` into
/// a directory holding an earlier run: exit `code`, one line holding every
/// `expect`, and not a byte of the directory changed.
fn refused(name: &str, case_path: &Path, sets: &[&str], extra: &[&str], code: i32, expect: &[&str]) -> String {
    let dir = earlier_run(name);
    let before = snapshot(&dir);
    let mut args = vec!["--overwrite"];
    args.extend_from_slice(extra);
    let line = expect_exit(run_into(case_path, &dir, sets, &args), code, name);
    for e in expect {
        assert!(line.contains(e), "{name}: `{line}` should mention `{e}`");
    }
    assert!(before == snapshot(&dir), "{name}: the output directory changed");
    eprintln!("{name}: {line}");
    line
}

#[test]
fn non_finite_numbers_are_refused_naming_the_key() {
    let c = case(HEAT);
    refused(
        "rel-dt-inf",
        &c,
        &["time.dt=inf"],
        &[],
        2,
        &[HEAT, "time.dt", "not a finite"],
    );
    refused(
        "rel-const-nan",
        &c,
        &["constants.k=nan"],
        &[],
        2,
        &[HEAT, "constants.k", "not a finite"],
    );
    let source = "materials.domain.source";
    for (name, expr) in [("rel-div0", "1/0"), ("rel-log0", "log(0)"), ("rel-sqrt", "sqrt(-1-x)")] {
        let set = format!("{source}=\"{expr}\"");
        refused(name, &c, &[&set], &[], 2, &[HEAT, source, expr]);
    }
    refused(
        "rel-initial-nan",
        &c,
        &["initial.value=\"0/0\""],
        &[],
        2,
        &[HEAT, "initial.value", "NaN"],
    );
}

#[test]
fn huge_and_deeply_nested_input_is_refused_with_a_short_line() {
    let c = case(HEAT);
    refused(
        "rel-huge-box",
        &c,
        &["mesh.x={points=[0.0,1.0],cells=[4000000000]}"],
        &[],
        2,
        &[HEAT, "mesh", "GB", "available"],
    );
    let minus = format!("materials.domain.source=\"{}x\"", "-".repeat(40_000));
    refused(
        "rel-deep-minus",
        &c,
        &[&minus],
        &[],
        2,
        &[HEAT, "materials.domain.source", "tokens"],
    );
    let parens = format!("materials.domain.source=\"{}x{}\"", "(".repeat(500), ")".repeat(500));
    refused("rel-deep-parens", &c, &[&parens], &[], 2, &["nested deeper than"]);
    let tower = format!("materials.domain.source=\"{}\"", vec!["x"; 30_000].join("^"));
    refused("rel-tower", &c, &[&tower], &[], 2, &["materials.domain.source"]);
    let long_key = format!("materials.{}.diffusivity=1.0", "q".repeat(100_000));
    refused("rel-long-key", &c, &[&long_key], &[], 2, &[HEAT]);
}

#[test]
fn unknown_solver_types_are_refused_before_writing() {
    refused(
        "rel-ksp-type",
        &case(HEAT),
        &[],
        &["--", "-transport_ksp_type", "nosuchksp"],
        2,
        &[HEAT, "nosuchksp"],
    );
    refused(
        "rel-pc-type",
        &case("fsi-tiny.toml"),
        &[],
        &["--", "-fsi_pc_type", "nosuchpc"],
        2,
        &["fsi-tiny.toml", "nosuchpc"],
    );
}

#[test]
fn misspelled_options_are_reported() {
    let out = out_dir("rel-misspelled");
    let o = run_into(&case(HEAT), &out, &[], &["--", "-transport_ksp_rtoll", "1e-3"])
        .arg("--overwrite")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("warning") && err.contains("-transport_ksp_rtoll"), "{err}");
}

#[test]
fn check_refuses_options_that_no_solver_reads() {
    let check = |opts: &[&str]| {
        let mut c = biofilm(1);
        c.arg("check").arg(case(HEAT)).arg("--").args(opts);
        c
    };
    let line = expect_exit(check(&["-transport_ksp_rtoll", "1e-3"]), 2, "misspelled");
    assert!(line.contains("-transport_ksp_rtoll") && line.contains(HEAT), "{line}");
    let line = expect_exit(check(&["-fsi_ksp_rtol", "1e-3"]), 2, "another solver's");
    assert!(line.contains("-fsi_ksp_rtol"), "{line}");
    let line = expect_exit(check(&["-transport_pc_type", "nosuchpc"]), 2, "unknown type");
    assert!(line.contains("nosuchpc"), "{line}");
    let o = check(&[
        "-transport_ksp_rtol",
        "1e-3",
        "-transport_pc_type",
        "gamg",
        "-transport_pc_gamg_threshold",
        "0.02",
    ])
    .output()
    .unwrap();
    assert_success(&o, "check with valid options");
}

/// The heat case on `mesh` (a .msh text): its one error line.
fn mesh_refused(name: &str, mesh: &str, expect: &[&str]) {
    let dir = out_dir(name);
    std::fs::write(dir.join("mesh.msh"), mesh).unwrap();
    let text = std::fs::read_to_string(case(HEAT)).unwrap();
    let mut t: toml::Table = toml::from_str(&text).unwrap();
    let mut m = toml::Table::new();
    m.insert("kind".into(), "gmsh".into());
    m.insert("file".into(), "mesh.msh".into());
    t.insert("mesh".into(), toml::Value::Table(m));
    let case_path = dir.join("case.toml");
    std::fs::write(&case_path, toml::to_string(&t).unwrap()).unwrap();
    let mut check = biofilm(1);
    check.arg("check").arg(&case_path);
    let line = expect_exit(check, 2, name);
    for e in expect {
        assert!(line.contains(e), "{name}: check: `{line}` should mention `{e}`");
    }
    let out = earlier_run(&format!("{name}-out"));
    let before = snapshot(&out);
    let line = expect_exit(run_into(&case_path, &out, &[], &["--overwrite"]), 2, name);
    eprintln!("{name}: {line}");
    for e in expect {
        assert!(line.contains(e), "{name}: `{line}` should mention `{e}`");
    }
    assert!(before == snapshot(&out), "{name}: the output directory changed");
}

fn unit_square() -> String {
    std::fs::read_to_string(case("meshes/unit-square.msh")).unwrap()
}

/// The node block header of unit-square.msh, and node 2's entity block.
const NODES: &str = "$Nodes\n9 81 1 81\n";
const NODE_2: &str = "0 2 0 1\n2\n";

/// Broken copies of unit-square.msh: the output directory, the text
/// replaced, its replacement, and what the error line must mention.
#[rustfmt::skip]
const BROKEN_MESHES: [(&str, &str, &str, &[&str]); 7] = [
    // A node no cell uses (an extra block of one node).
    ("rel-msh-orphan", NODES, "$Nodes\n10 82 1 82\n0 1 0 1\n82\n5 5 0\n", &["mesh.msh:", "node 82 belongs to no"]),
    // A duplicate tag: node 2's tag given to node 1.
    ("rel-msh-dup", NODE_2, "0 2 0 1\n1\n", &["mesh.msh:", "node tag 1 appears twice"]),
    ("rel-msh-negative", NODE_2, "0 2 0 -1\n2\n", &["mesh.msh:", "negative count -1"]),
    ("rel-msh-huge", NODES, "$Nodes\n9 999999999999 1 999999999999\n",
        &["mesh.msh:25:", "999999999999", "header disagrees"]),
    ("rel-msh-count", NODES, "$Nodes\n9 80 1 81\n", &["mesh.msh:", "announces 80 nodes"]),
    ("rel-msh-nan", "\n1 0 0\n", "\nnan 0 0\n", &["mesh.msh:", "non-finite coordinate"]),
    ("rel-msh-big-block", NODE_2, "0 2 0 2000000000\n2\n", &["mesh.msh:", "2000000000"]),
];

#[test]
fn broken_mesh_files_are_refused_naming_file_and_line() {
    let sq = unit_square();
    for (name, from, to, expect) in BROKEN_MESHES {
        assert_eq!(sq.matches(from).count(), 1, "{name}: `{from}` once in unit-square.msh");
        mesh_refused(name, &sq.replacen(from, to, 1), expect);
    }
}

#[test]
fn an_inverted_cell_is_named_by_its_element_tag() {
    // The centre node moved far outside: the cells around it fold over.
    let broken = unit_square().replacen("0.5000000000003758 0.5000000000003758 0", "3 3 0", 1);
    mesh_refused("rel-msh-inverted", &broken, &["mesh.msh", "element", "not convex"]);
}

#[test]
fn a_directory_with_another_run_is_refused_and_overwrite_removes_only_results() {
    let dir = earlier_run("rel-other-run");
    let before = snapshot(&dir);
    let line = expect_exit(run_into(&case("fsi-tiny.toml"), &dir, &[], &[]), 2, "other run");
    assert!(line.contains("earlier run") && line.contains("--overwrite"), "{line}");
    assert!(before == snapshot(&dir), "a refused run changed the directory");
    let o = run_into(&case("fsi-tiny.toml"), &dir, &[], &["--overwrite"])
        .output()
        .unwrap();
    assert_success(&o, "fsi-tiny --overwrite");
    // The time series there now is the FSI run's (one row, no field Φ).
    let series = std::fs::read_to_string(dir.join("timeseries.csv")).unwrap();
    assert!(
        series.contains("factorisations") && !series.contains("phi_min"),
        "the heat run's time series is gone: {series}"
    );
    assert!(dir.join("notes.txt").exists(), "files that are not results stay");
    let resolved = std::fs::read_to_string(dir.join("case.resolved.toml")).unwrap();
    assert!(resolved.contains("fsi"), "the resolved case is the new run's");
}

#[test]
fn output_paths_that_cannot_be_written_are_refused_up_front() {
    use std::os::unix::ffi::OsStrExt;
    let base = out_dir("rel-paths");
    let bad = base.join(std::ffi::OsStr::from_bytes(b"res\xffults"));
    let line = expect_exit(run_into(&case(HEAT), &bad, &[], &[]), 2, "non-UTF-8 path");
    assert!(line.contains("UTF-8") && line.contains("-o"), "{line}");
    assert!(std::fs::read_dir(&base).unwrap().next().is_none(), "nothing created");
    let file = base.join("a-file");
    std::fs::write(&file, "x").unwrap();
    let line = expect_exit(run_into(&case(HEAT), &file, &[], &[]), 2, "a file as directory");
    assert!(line.contains("a-file") && line.contains("not a directory"), "{line}");
    let proc_dir = Path::new("/proc/biofilm-cannot-write-here");
    let line = expect_exit(run_into(&case(HEAT), proc_dir, &[], &[]), 2, "/proc path");
    assert!(line.contains("/proc/biofilm-cannot-write-here"), "{line}");
}

fn resolved_dt(dir: &Path) -> f64 {
    let text = std::fs::read_to_string(dir.join("case.resolved.toml")).unwrap();
    let t: toml::Table = toml::from_str(&text).unwrap();
    t["time"]["dt"].as_float().unwrap()
}

/// A heat run long enough (a few seconds) to be caught writing.
const LONG_HEAT: &[&str] = &["time.dt=1e-5", "time.t_end=0.02", "output.every=100"];

#[test]
fn a_second_run_into_a_busy_directory_is_refused_and_the_first_completes() {
    let dir = out_dir("rel-concurrent");
    let mut first = run_into(&case(HEAT), &dir, LONG_HEAT, &[]).spawn().unwrap();
    // Wait until the first run has claimed the directory.
    let t0 = std::time::Instant::now();
    while !dir.join("case.resolved.toml").exists() {
        assert!(t0.elapsed().as_secs() < 60, "the first run never started writing");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let line = expect_exit(
        run_into(&case(HEAT), &dir, &["time.dt=2e-5"], &["--overwrite"]),
        2,
        "second run",
    );
    assert!(line.contains("another biofilm run"), "{line}");
    let status = first.wait().unwrap();
    assert!(status.success(), "the first run failed: {status:?}");
    let s = read_summary(&dir);
    assert_eq!(num(&s, "steps"), 2000.0, "the first run's summary");
    assert_eq!(resolved_dt(&dir), 1e-5, "the first run's resolved case");
    let f = read_field(&dir, "u");
    assert!(f.values.iter().all(|v| v.is_finite()), "fields.h5 reads back");
}

#[test]
fn two_runs_started_together_into_a_fresh_directory_leave_one_intact_run() {
    let dir = out_dir("rel-race").join("fresh");
    let a = run_into(&case(HEAT), &dir, LONG_HEAT, &[]).spawn().unwrap();
    let b = run_into(&case(HEAT), &dir, &["time.dt=2e-5", "time.t_end=0.02"], &[])
        .spawn()
        .unwrap();
    let (ra, rb) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    let codes = [ra.status.code(), rb.status.code()];
    assert!(
        codes.contains(&Some(0)) && codes.contains(&Some(2)),
        "one run wins, the other is refused: {codes:?}"
    );
    let winner_dt = if ra.status.success() { 1e-5 } else { 2e-5 };
    assert_eq!(resolved_dt(&dir), winner_dt, "the winner's resolved case");
    assert!(read_field(&dir, "u").values.iter().all(|v| v.is_finite()));
}
