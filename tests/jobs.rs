//! The batch job scripts: syntax, and a dry run of the SLURM chaining with
//! the scheduler stubbed by a fake `sbatch` on PATH.

mod common;
use common::*;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

#[test]
fn job_scripts_pass_bash_syntax_check() {
    for s in ["slurm-job.sh", "pbs-job.sh", "job-common.sh"] {
        let o = Command::new("bash")
            .arg("-n")
            .arg(root().join("scripts").join(s))
            .output()
            .unwrap();
        assert_success(&o, &format!("bash -n scripts/{s}"));
    }
}

/// A coarse growth case (the finger, 3 growth steps) in `dir`.
fn coarse_case(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(case("finger-deformable.toml"))
        .unwrap()
        .replace("cells = [20, 8, 36]", "cells = [10, 4, 18]")
        .replace("cells = [20, 20]", "cells = [10, 10]")
        .replace("T_RAMP = 0.5", "T_RAMP = 0.05")
        .replace("steps = 8", "steps = 3")
        .replace("inner_steps_first = 500", "inner_steps_first = 24")
        .replace("inner_steps = 20", "inner_steps = 40");
    let p = dir.join("finger-coarse.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// `bash scripts/slurm-job.sh CASE OUT` as job `id`, with the fake
/// scheduler first on `path` and the ranks launched by mpirun.
fn slurm_job(case_file: &Path, out: &Path, path: &str, id: &str) -> Command {
    let mut c = Command::new("bash");
    c.arg(root().join("scripts").join("slurm-job.sh"))
        .arg(case_file)
        .arg(out)
        .current_dir(root())
        .env("PATH", path)
        .env("SLURM_JOB_ID", id)
        .env("BIOFILM", env!("CARGO_BIN_EXE_biofilm"))
        .env("BIOFILM_LAUNCH", "mpirun --oversubscribe --bind-to none -n 2")
        .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
        .env("OMPI_MCA_btl_vader_single_copy_mechanism", "none")
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    c
}

/// A fake `sbatch` in `dir/bin` that appends its arguments to
/// `dir/sbatch.calls` and then runs `reply`: that record and a PATH with
/// the fake first.
fn fake_sbatch(dir: &Path, reply: &str) -> (PathBuf, String) {
    let bin = dir.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    let record = dir.join("sbatch.calls");
    let fake = bin.join("sbatch");
    std::fs::write(
        &fake,
        format!("#!/bin/sh\necho \"$@\" >> {}\n{reply}", record.display()),
    )
    .unwrap();
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    let path = format!("{}:{}", bin.display(), std::env::var("PATH").unwrap());
    (record, path)
}

/// SLURM's walltime warning (SIGUSR1 to the batch shell) to the running
/// job `id`, which must end with the checkpoint code.
fn warn_of_walltime(job: Child, out: &Path, id: &str) {
    unsafe { libc::kill(job.id() as i32, libc::SIGUSR1) };
    let o = job.wait_with_output().unwrap();
    let log = std::fs::read_to_string(out.join(format!("job-{id}.log"))).unwrap_or_default();
    assert_eq!(
        o.status.code(),
        Some(75),
        "the job ends with the checkpoint code:\n{log}"
    );
}

/// Run job `id` to its end, which must be a success: its log.
fn finish(mut job: Command, out: &Path, id: &str) -> String {
    let o = job.output().unwrap();
    let log = std::fs::read_to_string(out.join(format!("job-{id}.log"))).unwrap_or_default();
    assert_eq!(o.status.code(), Some(0), "{log}");
    log
}

#[test]
fn slurm_script_checkpoints_on_the_walltime_signal_and_resubmits_itself() {
    let dir = out_dir("jobs-slurm");
    let case_file = coarse_case(&dir);
    // The scheduler: a fake sbatch that records how it was called.
    let (record, path) = fake_sbatch(&dir, "echo Submitted batch job 102\n");
    let out = dir.join("run");
    let script = root().join("scripts").join("slurm-job.sh");
    let job = |id: &str| slurm_job(&case_file, &out, &path, id);

    // First job: SLURM's walltime warning (SIGUSR1 to the batch shell)
    // arrives during the second inner loop.
    let first = job("101").spawn().unwrap();
    wait_until(300, "growth step 1 never finished", || {
        out.join("checkpoint-g0001.h5").exists()
    });
    std::thread::sleep(Duration::from_millis(200));
    warn_of_walltime(first, &out, "101");
    let calls = std::fs::read_to_string(&record).expect("sbatch was called");
    eprintln!("sbatch {}", calls.trim());
    assert_eq!(calls.lines().count(), 1);
    assert!(calls.contains("--dependency=afterany:101"), "{calls}");
    assert!(
        calls.contains(&*script.to_string_lossy())
            && calls.contains(&*case_file.to_string_lossy())
            && calls.contains(&*out.to_string_lossy()),
        "resubmits itself with the same case and output directory: {calls}"
    );
    let latest = std::fs::read_to_string(out.join("checkpoint.latest")).unwrap();
    assert!(out.join(latest.trim()).exists(), "checkpoint.latest names a file");

    // The resubmitted job: continues from that checkpoint and finishes.
    let log2 = finish(job("102"), &out, "102");
    assert!(
        log2.contains(&format!("--restart {}", out.join(latest.trim()).display())),
        "{log2}"
    );
    assert!(log2.contains("finished"));
    assert_eq!(
        std::fs::read_to_string(&record).unwrap().lines().count(),
        1,
        "no resubmission after the end"
    );
    let s = read_summary(&out);
    assert_eq!(num(&s, "growth_steps"), 3.0);
    let csv = std::fs::read_to_string(out.join("interface.csv")).unwrap();
    for step in 0..=3 {
        assert!(
            csv.lines().any(|l| l.starts_with(&format!("{step},"))),
            "interface.csv has step {step}"
        );
    }
}

#[test]
fn slurm_script_chains_a_transient_fsi_run_the_same_way() {
    let dir = out_dir("jobs-slurm-fsi2");
    let mesh = case("meshes/turek-hron-fsi-H16.msh");
    let text = std::fs::read_to_string(case("turek-hron-fsi2.toml"))
        .unwrap()
        .replace("meshes/turek-hron-fsi-H5.msh", &mesh.to_string_lossy())
        .replace("t_end = 15.0", "t_end = 1.0");
    let case_file = dir.join("fsi2-coarse.toml");
    std::fs::write(&case_file, text).unwrap();
    let (record, path) = fake_sbatch(&dir, "");
    let out = dir.join("run");
    let job = |id: &str| slurm_job(&case_file, &out, &path, id);
    // The walltime warning once 50 steps are written.
    let first = job("201").spawn().unwrap();
    let rows = || std::fs::read_to_string(out.join("timeseries.csv")).map_or(0, |t| t.lines().count());
    wait_until(300, "no steps written", || rows() >= 51);
    warn_of_walltime(first, &out, "201");
    let calls = std::fs::read_to_string(&record).expect("sbatch was called");
    assert!(calls.contains("--dependency=afterany:201"), "{calls}");
    let latest = std::fs::read_to_string(out.join("checkpoint.latest")).unwrap();
    assert!(latest.starts_with("checkpoint-s"), "{latest}");
    let log2 = finish(job("202"), &out, "202");
    assert!(log2.contains("--restart"), "{log2}");
    let s = read_summary(&out);
    assert!((num(&s, "final_time") - 1.0).abs() < 1e-9, "{s}");
    assert_eq!(rows(), 201, "every step in the time series once");
}
