//! Nonlinear solves on PETSc's SNES: a solve that does not converge is
//! never reported as success (exit 3, one line naming the field, the step
//! or time and SNES's reason), and the SNES options a PETSc user expects
//! work under each field's prefix.

mod common;
use common::*;
use std::path::Path;
use std::process::Command;

fn run(case_name: &str, out: &Path, sets: &[&str], petsc: &[&str]) -> Command {
    let mut c = biofilm(1);
    c.arg("run").arg(case(case_name)).arg("-o").arg(out).arg("-q");
    c.args(sets.iter().flat_map(|s| ["--set", s]));
    c.arg("--").args(petsc);
    c
}

/// Exit 3 with one line holding every `expect`, and no summary written.
fn fails(name: &str, case_name: &str, sets: &[&str], petsc: &[&str], expect: &[&str]) {
    let out = out_dir(name);
    let line = expect_exit(run(case_name, &out, sets, petsc), 3, name);
    eprintln!("{name}: {line}");
    for e in expect {
        assert!(line.contains(e), "{name}: `{line}` should mention `{e}`");
    }
    assert!(
        !out.join("summary.json").exists(),
        "{name}: nothing is reported as converged"
    );
}

#[test]
fn a_residual_that_becomes_infinite_is_a_failure_not_the_answer() {
    // 1e300 overflows the diffusion term: the residual is not finite.
    fails(
        "snes-overflow",
        "heat-transient-2d.toml",
        &["materials.domain.diffusivity=1e300"],
        &[],
        &["step 1", "transport", "DIVERGED_FNORM_NAN", "not finite"],
    );
    // Finite at set-up (t = 0), infinite at t = 0.1, the second step.
    fails(
        "snes-source-pole",
        "heat-transient-2d.toml",
        &["materials.domain.source=\"1/(0.1-t)\""],
        &[],
        &["step 2", "transport", "t = 1.000000e-1", "DIVERGED_FNORM_NAN"],
    );
}

#[test]
fn a_steady_fsi_solve_that_stalls_is_a_failure() {
    // One Jacobi iteration per linear solve: |R| creeps from 0.290 to
    // 0.238; the converged drag is 3.514.
    fails(
        "snes-fsi-stall",
        "fsi-tiny.toml",
        &[],
        &[
            "-fsi_pc_type",
            "jacobi",
            "-fsi_ksp_max_it",
            "1",
            "-fsi_ksp_converged_maxits",
        ],
        &["fsi", "t = 0.000000e0", "DIVERGED_MAX_IT", "|F|: 2.90e-1"],
    );
}

#[test]
fn a_stiff_flag_converges_for_real() {
    let out = out_dir("snes-stiff");
    let o = run("fsi-tiny.toml", &out, &["materials.flag.young=1e20"], &[])
        .output()
        .unwrap();
    assert_success(&o, "stiff flag");
    let r = numbers(&read_summary(&out), "newton_residuals");
    eprintln!("stiff flag: |R| {r:?}");
    assert!(r[r.len() - 1] <= 1e-8 * r[0], "converged to the tolerance: {r:?}");
}

#[test]
fn snes_options_work_under_each_prefix() {
    let out = out_dir("snes-options-fsi");
    let o = run(
        "fsi-tiny.toml",
        &out,
        &[],
        &[
            "-fsi_snes_monitor",
            "-fsi_snes_converged_reason",
            "-fsi_snes_linesearch_type",
            "bt",
        ],
    )
    .output()
    .unwrap();
    assert_success(&o, "-fsi_snes_* options");
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("SNES Function norm"), "{text}");
    assert!(
        text.contains("Nonlinear fsi_ solve converged due to CONVERGED_FNORM"),
        "{text}"
    );
    assert!(
        (num(&read_summary(&out), "drag") - 3.5135280357).abs() < 1e-8,
        "the same answer with bt"
    );

    let out = out_dir("snes-options-transport");
    let o = run(
        "heat-transient-2d.toml",
        &out,
        &["time.t_end=0.1"],
        &["-transport_snes_converged_reason"],
    )
    .output()
    .unwrap();
    assert_success(&o, "-transport_snes_converged_reason");
    let text = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        text.matches("Nonlinear transport_ solve converged due to").count(),
        2,
        "{text}"
    );

    let out = out_dir("snes-options-test-jacobian");
    let o = run("fsi-tiny.toml", &out, &[], &["-fsi_snes_test_jacobian"])
        .output()
        .unwrap();
    assert_success(&o, "-fsi_snes_test_jacobian");
    let text = String::from_utf8_lossy(&o.stdout);
    let ratios: Vec<f64> = text
        .lines()
        .filter(|l| l.contains("||J - Jfd||_F/||J||_F ="))
        .filter_map(|l| l.split("||J - Jfd||_F/||J||_F =").nth(1))
        .filter_map(|v| v.split(',').next().and_then(|x| x.trim().parse().ok()))
        .collect();
    eprintln!("-fsi_snes_test_jacobian: {ratios:?}");
    assert!(!ratios.is_empty(), "SNES compared the Jacobian: {text}");
    assert!(
        ratios.iter().all(|&r| r < 1e-5),
        "the hand-coded Jacobian matches: {ratios:?}"
    );
}

/// `jacobian_fd_blocks` of a run with `verification.check_jacobian`.
fn block_errors(name: &str, case_name: &str, sets: &[&str]) -> Vec<(String, f64)> {
    let out = out_dir(name);
    let mut all = vec!["verification.check_jacobian=true"];
    all.extend_from_slice(sets);
    let o = run(case_name, &out, &all, &[]).output().unwrap();
    assert_success(&o, name);
    let s = read_summary(&out);
    let blocks: Vec<(String, f64)> = s["jacobian_fd_blocks"]
        .as_object()
        .expect("per-block errors in the summary")
        .iter()
        .map(|(k, v)| (k.clone(), v.as_f64().unwrap()))
        .collect();
    eprintln!("{name}: {blocks:?}");
    blocks
}

const SMALL_SQUARE: [&str; 2] = [
    "mesh.x={points=[0.0,1.0],cells=[4]}",
    "mesh.y={points=[0.0,1.0],cells=[4]}",
];

#[test]
fn every_block_of_every_jacobian_matches_finite_differences() {
    let fsi = block_errors("blocks-fsi", "fsi-tiny.toml", &[]);
    for b in [
        "structure/structure",
        "velocity/fluid mesh",
        "fluid mesh/structure",
        "pressure/velocity",
    ] {
        assert!(fsi.iter().any(|(k, _)| k == b), "block {b} compared");
    }
    let transient = block_errors(
        "blocks-fsi-transient",
        "fsi-tiny.toml",
        &["time.steady=false", "time.dt=0.05", "time.t_end=0.1"],
    );
    let mut small = SMALL_SQUARE.to_vec();
    small.push("time.t_end=0.05");
    let fluid = block_errors("blocks-fluid", "mms-fluid-ale.toml", &small);
    let solid = block_errors("blocks-solid", "cantilever-vibration.toml", &["time.t_end=0.1"]);
    let statics = block_errors(
        "blocks-solid-static",
        "turek-hron-csm1.toml",
        &["mesh.file=\"meshes/turek-hron-flag-40x4.msh\""],
    );
    let mut heat = SMALL_SQUARE.to_vec();
    heat.push("time.t_end=0.1");
    let transport = block_errors("blocks-transport", "heat-transient-2d.toml", &heat);
    for (k, e) in [fsi, transient, fluid, solid, statics, transport].iter().flatten() {
        assert!(*e <= 1e-6, "block {k}: {e:e}");
    }
}

#[test]
fn a_wrong_block_is_found() {
    // The ALE shape derivative of the fluid momentum, off by 1e-3: small
    // beside the structure's stiffness, caught in its own block.
    let blocks = block_errors(
        "blocks-perturbed",
        "fsi-tiny.toml",
        &["verification.perturb_jacobian=\"velocity/fluid mesh\""],
    );
    for (k, e) in &blocks {
        if k == "velocity/fluid mesh" {
            assert!(*e > 5e-4, "the perturbed block stands out: {e:e}");
        } else {
            assert!(*e <= 1e-6, "block {k}: {e:e}");
        }
    }
}
