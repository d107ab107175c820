//! Monolithic FSI: Turek–Hron FSI1, the full Jacobian against finite
//! differences, and rank-count independence.

mod common;
use common::*;

/// FSI1 on the committed mesh (H = 0.004), 2 ranks.
#[test]
fn turek_hron_fsi1_matches_the_benchmark() {
    let out = out_dir("fsi1");
    let s = run_case(&case("turek-hron-fsi1.toml"), 2, &out, &[]);
    // At most twice the errors of this mesh (-0.84 %, -0.16 %, -0.068 %, +0.55 %).
    within(num(&s, "uy_A"), 8.209e-4, 0.0167, "uy_A");
    within(num(&s, "ux_A"), 2.270e-5, 0.0031, "ux_A");
    within(num(&s, "drag"), 14.295, 0.0013, "drag");
    within(num(&s, "lift"), 0.7638, 0.0109, "lift");
    let r = numbers(&s, "newton_residuals");
    eprintln!("Newton residuals {r:?}");
    assert!(r.len() - 1 <= 6, "{} Newton iterations", r.len() - 1);
    assert!(r[r.len() - 1] <= 1e-8 * r[0]);
}

/// The assembled monolithic Jacobian (fluid on the moving mesh, structure,
/// mesh motion, interface) equals central differences of the residual.
#[test]
fn monolithic_jacobian_matches_finite_differences() {
    let out = out_dir("fsi-tiny");
    let s = run_case(&case("fsi-tiny.toml"), 1, &out, &[]);
    let e = num(&s, "jacobian_fd_max_rel_error");
    eprintln!("monolithic Jacobian vs central differences: {e:.3e}");
    assert!(e <= 1e-6, "Jacobian differs from finite differences by {e}");
    // The block moved visibly, so the mesh-motion derivatives were exercised.
    assert!(num(&s, "ux_tip") > 0.05);
    // The nodal interface tractions (σ, τ of the growth law) integrate to
    // the fluid force on the interface.
    let f = s["interface_force"].as_array().unwrap();
    for (i, key) in ["drag", "lift"].iter().enumerate() {
        let (a, b) = (f[i].as_f64().unwrap(), num(&s, key));
        eprintln!("interface force {key}: tractions {a:.10e}, residual {b:.10e}");
        assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0), "{key}: {a} vs {b}");
    }
    // The block's interface: top (0.2) and two sides (0.25), deformed.
    let area = num(&s, "interface_area");
    assert!((area - 0.7).abs() < 0.05, "interface area {area}");
    // The same with the nonlinear (Neo-Hooke) fluid mesh.
    let out = out_dir("fsi-tiny-neo-hooke-mesh");
    let s = run_case(&case("fsi-tiny.toml"), 1, &out, &["ale.model=\"neo-hooke\""]);
    let e = num(&s, "jacobian_fd_max_rel_error");
    eprintln!("with a Neo-Hooke fluid mesh: {e:.3e}");
    assert!(e <= 1e-6, "Jacobian differs from finite differences by {e}");
}

/// Coarse FSI1 (H = 0.008): 1 and 2 ranks agree.
#[test]
fn fsi1_one_and_two_ranks_agree() {
    let (a, b) = (out_dir("fsi1-coarse-1"), out_dir("fsi1-coarse-2"));
    let mesh = "mesh.file=\"meshes/turek-hron-fsi-H8.msh\"";
    let s1 = run_case(&case("turek-hron-fsi1.toml"), 1, &a, &[mesh]);
    let s2 = run_case(&case("turek-hron-fsi1.toml"), 2, &b, &[mesh]);
    for f in ["displacement", "velocity", "pressure"] {
        let d = rel_diff(&read_field(&a, f).values, &read_field(&b, f).values);
        eprintln!("{f}: 1 vs 2 ranks {d:.3e}");
        assert!(d <= 1e-8, "{f} differs by {d}");
    }
    let dd = (num(&s1, "uy_A") - num(&s2, "uy_A")).abs() / num(&s1, "uy_A").abs();
    assert!(dd <= 1e-8, "uy_A differs by {dd}");
}

/// Transient FSI (one-step-θ: structure inertia, grid velocity, kinematic
/// interface rows): its Jacobian is exact too, and with a constant inflow
/// it settles on the steady solution.
#[test]
fn transient_fsi_has_an_exact_jacobian_and_reaches_the_steady_state() {
    let (a, b, c) = (
        out_dir("fsi-tiny-steady"),
        out_dir("fsi-tiny-transient"),
        out_dir("fsi-tiny-jac"),
    );
    let steady = run_case(&case("fsi-tiny.toml"), 1, &a, &["verification.check_jacobian=false"]);
    let transient = run_case(
        &case("fsi-tiny.toml"),
        2,
        &b,
        &[
            "verification.check_jacobian=false",
            "time.steady=false",
            "time.dt=0.5",
            "time.t_end=20.0",
            "time.theta=0.66",
        ],
    );
    for key in ["ux_tip", "uy_tip", "drag", "lift"] {
        let (s, t) = (num(&steady, key), num(&transient, key));
        eprintln!("{key}: steady {s:.12e}, transient at t = 20: {t:.12e}");
        assert!((s - t).abs() <= 1e-9 * s.abs(), "{key}: {t} has not settled on {s}");
    }
    let jac = run_case(
        &case("fsi-tiny.toml"),
        1,
        &c,
        &["time.steady=false", "time.dt=0.05", "time.t_end=0.2"],
    );
    let e = num(&jac, "jacobian_fd_max_rel_error");
    eprintln!("transient monolithic Jacobian vs central differences: {e:.3e}");
    assert!(e <= 1e-6, "transient Jacobian differs by {e}");
}

/// Transient LU runs keep the factorisation (as GMRES's preconditioner for
/// a fresh Jacobian, `fsi.jacobian_reuse_contraction = 0`), or by default
/// the Jacobian with its factorisation while Newton contracts fast: both
/// give the answer of a fresh factorisation at every Newton iteration, with
/// fewer factorisations (and fewer Jacobians). The 3D block, 2 ranks.
#[test]
fn keeping_the_jacobian_or_its_factorisation_gives_the_same_transient_answer() {
    let dirs = [
        out_dir("fsi-block-refactor"),
        out_dir("fsi-block-reuse"),
        out_dir("fsi-block-chord"),
    ];
    let fresh = run_case(&case("fsi-block-3d.toml"), 2, &dirs[0], &["fsi.lu_reuse_iterations=0"]);
    let kept_lu = run_case(
        &case("fsi-block-3d.toml"),
        2,
        &dirs[1],
        &["fsi.jacobian_reuse_contraction=0"],
    );
    let chord = run_case(&case("fsi-block-3d.toml"), 2, &dirs[2], &[]);
    for key in ["ux_tip", "uy_tip", "drag", "lift"] {
        let f = num(&fresh, key);
        for (name, other) in [("kept factorisation", &kept_lu), ("kept Jacobian", &chord)] {
            let k = num(other, key);
            eprintln!("{key}: factor every iteration {f:.12e}, {name} {k:.12e}");
            assert!((f - k).abs() <= 1e-8 * f.abs(), "{key}, {name}: {k} vs {f}");
        }
    }
    assert!(num(&fresh, "ux_tip") > 1e-3, "the block bent");
    let newton = |dir: &std::path::Path| -> f64 {
        std::fs::read_to_string(dir.join("timeseries.csv"))
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| l.split(',').nth(2).unwrap().parse::<f64>().unwrap())
            .sum()
    };
    let (nf, nk) = (num(&fresh, "factorisations"), num(&kept_lu, "factorisations"));
    eprintln!(
        "factorisations: {nf} (one per Newton iteration: {}) against {nk} kept",
        newton(&dirs[0])
    );
    assert_eq!(nf, newton(&dirs[0]), "without reuse every Newton iteration factors");
    assert_eq!(
        num(&kept_lu, "jacobians"),
        newton(&dirs[1]),
        "a fresh Jacobian at every iteration"
    );
    assert!(nk < nf / 2.0, "the factorisation was kept: {nk} of {nf}");
    let (jc, fc, nc) = (
        num(&chord, "jacobians"),
        num(&chord, "factorisations"),
        newton(&dirs[2]),
    );
    eprintln!("kept Jacobian: {jc} Jacobians, {fc} factorisations, {nc} Newton iterations");
    assert_eq!(jc, fc, "every fresh Jacobian is factored");
    assert!(jc < nc, "the Jacobian was kept over iterations: {jc} of {nc}");
}

#[test]
fn a_step_far_too_large_is_cut_until_it_converges() {
    // FSI2 started impulsively with 20× its time step: one step fails and is
    // redone in halves; the run finishes.
    let out = out_dir("fsi-step-recovery");
    let s = run_case(&case("fsi2-large-step.toml"), 2, &out, &[]);
    let cuts = num(&s, "step_cuts");
    eprintln!("steps cut after a solver failure: {cuts}");
    assert!(cuts >= 1.0);
    let ts = std::fs::read_to_string(out.join("timeseries.csv")).unwrap();
    assert_eq!(ts.lines().count(), 1 + 3, "all three steps done");
    assert!(!ts.contains("NaN") && !ts.contains("inf"));
}

#[test]
fn a_step_that_cannot_be_cut_enough_stops_with_the_step_and_residuals() {
    let out = out_dir("fsi-step-unrecoverable");
    let o = biofilm(1)
        .arg("run")
        .arg(case("fsi2-large-step.toml"))
        .arg("-o")
        .arg(&out)
        .args(["-q", "--set", "time.min_dt=0.1"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    eprintln!("{}", err.trim());
    assert_eq!(o.status.code(), Some(3), "{err}");
    assert!(err.contains("fsi:") && err.contains("t = 2.000000e-1") && err.contains("Δt = 1.000e-1"));
    assert!(err.contains("|F|:"), "names the last residuals: {err}");
    assert!(!err.contains("panicked") && !out.join("summary.json").exists());
}

#[test]
fn a_one_layer_3d_slab_with_slip_faces_runs_on_two_ranks_and_matches_the_plane_problem() {
    let (one, two, plane) = (out_dir("fsi-slab-1"), out_dir("fsi-slab-2"), out_dir("fsi-slab-plane"));
    let s1 = run_case(&case("fsi-slab-3d.toml"), 1, &one, &[]);
    let s2 = run_case(&case("fsi-slab-3d.toml"), 2, &two, &[]);
    let p = run_case(
        &case("fsi-tiny.toml"),
        1,
        &plane,
        &[
            "mesh.x.cells=[6, 4, 8]",
            "mesh.y.cells=[4, 4]",
            "materials.flag.young=2000.0",
            "verification.check_jacobian=false",
        ],
    );
    assert!(num(&s2, "newton_iterations_max") <= 6.0);
    for k in ["ux_tip", "uy_tip", "drag", "lift"] {
        let (a, b) = (num(&s1, k), num(&s2, k));
        assert!((a - b).abs() <= 1e-8 * a.abs(), "{k}: 1 rank {a}, 2 ranks {b}");
    }
    assert!(num(&s2, "uz_tip").abs() <= 1e-14, "no out-of-plane motion");
    // Per unit depth against the plane problem on the same x-y mesh; the
    // stabilisation's element length (volume^(1/D)) differs between them.
    let depth = 0.1;
    for (k, scale) in [("ux_tip", 1.0), ("uy_tip", 1.0), ("drag", depth), ("lift", depth)] {
        let (slab, flat) = (num(&s2, k) / scale, num(&p, k));
        eprintln!(
            "{k}: slab {slab:.6e}, plane {flat:.6e} ({:+.2} %)",
            100.0 * (slab - flat) / flat
        );
        assert!((slab - flat).abs() <= 0.05 * flat.abs());
    }
}

#[test]
fn the_fieldsplit_solver_gives_the_lu_solution_on_two_ranks() {
    let mesh = "mesh.file=\"meshes/turek-hron-fsi-H16.msh\"";
    let (a, b) = (out_dir("fsi-solver-lu"), out_dir("fsi-solver-fieldsplit"));
    let lu = run_case(&case("turek-hron-fsi1.toml"), 2, &a, &[mesh]);
    let fs = run_case(
        &case("turek-hron-fsi1.toml"),
        2,
        &b,
        &[mesh, "fsi.solver=\"fieldsplit\""],
    );
    assert!(
        fs["solver"].as_str().unwrap().contains("fieldsplit"),
        "{}",
        fs["solver"]
    );
    let its: Vec<f64> = numbers(&fs, "ksp_iterations");
    eprintln!("fieldsplit: outer FGMRES iterations per Newton step {its:?}");
    assert!(its.iter().all(|&i| i <= 100.0));
    assert!(num(&fs, "newton_iterations_max") <= 6.0);
    for k in ["ux_A", "uy_A", "drag", "lift"] {
        let (x, y) = (num(&lu, k), num(&fs, k));
        eprintln!("{k}: LU {x:.10e}, fieldsplit {y:.10e}");
        assert!((x - y).abs() <= 1e-6 * x.abs(), "{k}");
    }
}
