//! `biofilm sweep`: the cartesian product of the varied values, one run
//! each (2 ranks), collected into sweep.csv; a second start resumes.

mod common;
use common::*;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

/// `biofilm sweep CASE -o OUT --vary ... --set ...` with 2-rank runs.
fn sweep_command(case_path: &Path, out: &Path, vary: &[&str], sets: &[&str]) -> Command {
    let mut c = biofilm(1);
    c.arg("sweep")
        .arg(case_path)
        .arg("-o")
        .arg(out)
        .args(["--ranks", "2", "-j", "1"]);
    c.args(vary.iter().flat_map(|v| ["--vary", v]));
    c.args(sets.iter().flat_map(|s| ["--set", s]));
    c.env("BIOFILM_MPIRUN_FLAGS", "--oversubscribe --bind-to none")
        .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
        .env("OMPI_MCA_btl_vader_single_copy_mechanism", "none");
    c
}

/// sweep.csv as one map per row, by column name.
fn read_table(out: &Path) -> Vec<BTreeMap<String, String>> {
    let text = std::fs::read_to_string(out.join("sweep.csv")).expect("sweep.csv written");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    lines
        .map(|l| {
            header
                .iter()
                .zip(l.split(','))
                .map(|(h, v)| (h.to_string(), v.to_string()))
                .collect()
        })
        .collect()
}

fn modified(p: &Path) -> std::time::SystemTime {
    std::fs::metadata(p).and_then(|m| m.modified()).expect("file exists")
}

const VARY: &[&str] = &["growth.k1=2.5e-5,5e-5"];
const SETS: &[&str] = &["growth.steps=1", "growth.inner_steps_first=20"];

#[test]
fn a_two_run_sweep_collects_its_results_and_resumes_without_rerunning() {
    let out = out_dir("sweep-k1");
    let case_path = case("operating-conditions-i.toml");
    let o = sweep_command(&case_path, &out, VARY, SETS)
        .output()
        .expect("cannot start biofilm");
    assert_success(&o, "the sweep");
    let rows = read_table(&out);
    assert_eq!(rows.len(), 2, "one row per value of growth.k1");
    for (row, k1) in rows.iter().zip(["2.5e-5", "5e-5"]) {
        assert_eq!(row["status"], "done");
        assert_eq!(row["growth.k1"], k1);
    }
    // The law is K1·J: doubling K1 doubles the speed, whatever J is.
    let speed: Vec<f64> = rows.iter().map(|r| r["speed_max"].parse().expect("a number")).collect();
    let ratio = speed[1] / speed[0];
    eprintln!("speed_max {:.6e}, {:.6e}: ratio {ratio:.12}", speed[0], speed[1]);
    assert!((ratio - 2.0).abs() <= 1e-9, "speed ratio {ratio} for twice the K1");
    let from_summary = num(&read_summary(&out.join("run-001")), "interface_height_max");
    let in_table: f64 = rows[1]["interface_height_max"].parse().unwrap();
    assert!((in_table - from_summary).abs() <= 1e-12 * from_summary.abs());

    // Started again: both runs are kept as they are.
    let first = out.join("run-000").join("summary.json");
    let second = out.join("run-001").join("summary.json");
    let (t_first, t_second) = (modified(&first), modified(&second));
    let o = sweep_command(&case_path, &out, VARY, SETS).output().unwrap();
    assert_success(&o, "the sweep started again");
    assert_eq!(modified(&first), t_first, "a finished run is not run again");
    assert_eq!(modified(&second), t_second);

    // One run lost its summary (it did not finish): only that one runs again.
    std::fs::remove_file(&second).unwrap();
    let o = sweep_command(&case_path, &out, VARY, SETS).output().unwrap();
    assert_success(&o, "the sweep resumed");
    assert_eq!(modified(&first), t_first);
    assert!(second.is_file(), "the unfinished run ran again");
    let again: f64 = read_table(&out)[1]["speed_max"].parse().unwrap();
    assert!(
        (again - speed[1]).abs() <= 1e-12 * speed[1],
        "the same answer: {again:e} vs {:e}",
        speed[1]
    );

    // The plot of the study.
    let png = out.join("sweep.png");
    let plot = Command::new(root().join("scripts/plot-sweep"))
        .arg(&out)
        .output()
        .unwrap();
    assert_success(&plot, "scripts/plot-sweep");
    assert!(
        std::fs::metadata(&png).map(|m| m.len() > 1000).unwrap_or(false),
        "sweep.png drawn"
    );

    // Another study in the same directory is refused and changes nothing.
    let before = snapshot(&out);
    let other = sweep_command(&case_path, &out, &["growth.k1=1e-3,2e-3"], SETS);
    let line = expect_exit(other, 2, "a different sweep in the same directory");
    assert!(
        line.contains("different sweep") && line.contains("--overwrite"),
        "{line}"
    );
    assert_eq!(snapshot(&out), before);
}

#[test]
fn a_sweep_with_a_bad_value_is_refused_before_anything_is_written() {
    let out = out_dir("sweep-bad").join("study");
    let case_path = case("operating-conditions-i.toml");
    for (vary, expect) in [
        (vec!["growth.k1=2.5e-3,oops"], "growth.k1"),
        (vec!["growth.k1=2.5e-3,-1"], "growth.k1"),
        (vec!["growth.nosuch=1,2"], "nosuch"),
        (vec!["growth.k1"], "--vary"),
        (vec!["growth.k1=1e-3", "growth.k1=2e-3"], "already varied"),
    ] {
        let line = expect_exit(sweep_command(&case_path, &out, &vary, SETS), 2, &format!("{vary:?}"));
        assert!(line.contains(expect), "{vary:?}: {line}");
        assert!(!out.exists(), "{vary:?}: nothing written");
    }
}
