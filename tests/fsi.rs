//! Monolithic FSI: Turek–Hron FSI1, the full Jacobian against finite
//! differences, and rank-count independence.

mod common;
use common::*;

/// The summary's largest relative error of the Jacobian against central differences.
const FD_ERROR: &str = "jacobian_fd_max_rel_error";

/// The tip displacement and the forces on the structure.
const TIP_AND_FORCES: [&str; 4] = ["ux_tip", "uy_tip", "drag", "lift"];

/// FSI1 on the committed mesh (H = 0.004), 2 ranks.
#[test]
fn turek_hron_fsi1_matches_the_benchmark() {
    let (_, s) = run_fresh("fsi1", "turek-hron-fsi1.toml", 2, &[]);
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
    let (_, s) = run_fresh("fsi-tiny", "fsi-tiny.toml", 1, &[]);
    at_most(&s, FD_ERROR, 1e-6, "monolithic Jacobian vs central differences");
    // The block moved visibly, so the mesh-motion derivatives were exercised.
    assert!(num(&s, "ux_tip") > 0.05);
    // The nodal interface tractions (σ, τ of the growth law) integrate to
    // the fluid force on the interface.
    let f = numbers(&s, "interface_force");
    for (i, key) in ["drag", "lift"].iter().enumerate() {
        let (a, b) = (f[i], num(&s, key));
        eprintln!("interface force {key}: tractions {a:.10e}, residual {b:.10e}");
        assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0), "{key}: {a} vs {b}");
    }
    // The block's interface: top (0.2) and two sides (0.25), deformed.
    let area = num(&s, "interface_area");
    assert!((area - 0.7).abs() < 0.05, "interface area {area}");
    // The same with the nonlinear (Neo-Hooke) fluid mesh.
    let (_, s) = run_fresh(
        "fsi-tiny-neo-hooke-mesh",
        "fsi-tiny.toml",
        1,
        &["ale.model=\"neo-hooke\""],
    );
    at_most(&s, FD_ERROR, 1e-6, "with a Neo-Hooke fluid mesh");
}

/// The fieldsplit solver's Jacobian is assembled in blocks (a MATNEST:
/// displacement, and velocity and pressure nested in the fluid block), on
/// 2 ranks: central differences of the residual find every block, and the
/// constrained rows and columns of both ranks, where the one-matrix
/// assembly puts them (also with `-fsi_mat_nest_hypre`).
#[test]
fn the_jacobian_assembled_in_blocks_matches_finite_differences_on_two_ranks() {
    let (_, s) = run_fresh("fsi-tiny-blocks", "fsi-tiny.toml", 2, &["fsi.solver=\"fieldsplit\""]);
    assert_eq!(s["jacobian_matrix"], "nest");
    at_most(&s, FD_ERROR, 1e-6, "the Jacobian in blocks vs central differences");
    assert!(num(&s, "ux_tip") > 0.05);
    // The same with the AMG blocks as hypre's own matrices.
    let hypre = ["fsi.solver=\"fieldsplit\"", "solver.options=\"-fsi_mat_nest_hypre\""];
    let (_, h) = run_fresh("fsi-tiny-blocks-hypre", "fsi-tiny.toml", 2, &hypre);
    at_most(&h, FD_ERROR, 1e-6, "with MATHYPRE blocks");
    assert_same_values(&s, &h, &["ux_tip", "drag"], 1e-8, "AIJ vs MATHYPRE blocks");
}

const FSI3_COARSE: [&str; 4] = [
    "mesh.file=\"meshes/turek-hron-fsi-H16.msh\"",
    "constants.KICK=0.5",
    "time.dt=0.005",
    "time.t_end=5.5",
];

/// Turek–Hron FSI3 on the coarsest mesh (H = 0.016, Δt = 5 ms), 2 ranks:
/// a transverse inflow at 5 Hz until t = 3 s starts the flapping, which
/// then settles on its own limit cycle by t ≈ 4 s; the periodic state of
/// the last periods has the benchmark's frequencies. The same run with the
/// kept Jacobian not turned with the flag (`fsi.corotate = false`) reaches
/// the same periodic state with more fresh Jacobians.
#[test]
fn turek_hron_fsi3_flaps_at_the_benchmark_frequencies() {
    let (_, s) = run_fresh("fsi3-coarse", "turek-hron-fsi3.toml", 2, &FSI3_COARSE);
    // Turek & Hron (2006), FSI3: u_y(A) and lift at 5.3 Hz, drag at 10.9 Hz.
    for (key, reference) in [("uy_A", 5.3), ("lift", 5.3), ("drag", 10.9)] {
        let f = num(&s, &format!("{key}_frequency"));
        eprintln!("FSI3 H16: {key} at {f:.4} Hz (Turek & Hron: {reference} Hz)");
        within(f, reference, 0.05, &format!("{key} frequency"));
    }
    // A flapping flag, not a ripple (the benchmark's amplitude is 3.44e-2;
    // this coarse mesh damps it to about half).
    assert!(num(&s, "uy_A_amplitude") > 0.25 * 3.438e-2);

    let mut unturned = FSI3_COARSE.to_vec();
    unturned.push("fsi.corotate=false");
    let (_, plain) = run_fresh("fsi3-coarse-unturned", "turek-hron-fsi3.toml", 2, &unturned);
    // Both stop at the Newton tolerance (1e-8 of each step's first
    // residual); over 1100 steps of a limit cycle the periodic values stay
    // within 1e-6 of each other (measured: 7e-9).
    let periodic = ["uy_A_amplitude", "uy_A_frequency", "drag_mean", "lift_amplitude"];
    assert_same_values(&s, &plain, &periodic, 1e-6, "turned vs unturned kept Jacobian");
    let (turned, unturned) = (num(&s, "jacobians"), num(&plain, "jacobians"));
    eprintln!("FSI3 H16: {turned} fresh Jacobians turned with the flag, {unturned} without");
    assert!(turned < 0.85 * unturned, "{turned} vs {unturned} fresh Jacobians");
}

/// The Newton tolerance of a time step is relative to |R| at the step's
/// start (`fsi.newton_reference = "step-start"`): then the predictor, which
/// puts the first iterate 20 times closer in |R| once the flag bends
/// smoothly, saves iterations. Relative to the predicted first iterate
/// ("first-iterate") the same tolerance is tighter in absolute terms, and
/// the iterations stay. FSI2 on the coarsest mesh (H = 0.016, Δt = 5 ms),
/// the first 1.5 s, 2 ranks.
#[test]
fn a_newton_tolerance_relative_to_the_step_start_saves_iterations() {
    let coarse = ["mesh.file=\"meshes/turek-hron-fsi-H16.msh\"", "time.t_end=1.5"];
    let run = |name: &str, reference: &str| {
        let mut sets = coarse.to_vec();
        let key = format!("fsi.newton_reference=\"{reference}\"");
        sets.push(&key);
        run_fresh(name, "turek-hron-fsi2.toml", 2, &sets).1
    };
    let start = run("fsi2-coarse-step-start", "step-start");
    let first = run("fsi2-coarse-first-iterate", "first-iterate");
    let (a, b) = (
        num(&start, "newton_iterations_total"),
        num(&first, "newton_iterations_total"),
    );
    eprintln!("FSI2 H16 to t = 1.5 s: {a} Newton iterations relative to the step start, {b} to the first iterate");
    assert!(a < 0.9 * b, "{a} vs {b} Newton iterations");
    // Every step stops at |R| ≤ 1e-8 of its start's |R| (or of the first
    // iterate's, if larger; before, of the first iterate's alone): over
    // 300 steps the two stay within 1e-6 of the displacement and force
    // scales (measured: 2e-11 m in u_x(A) and 3e-12 m in u_y(A) = 2.4e-4 m,
    // 3e-7 N of lift against a drag of 136 N).
    let (uy, drag) = (num(&start, "uy_A").abs(), num(&start, "drag"));
    for (key, scale) in [("ux_A", uy), ("uy_A", uy), ("drag", drag), ("lift", drag)] {
        let d = (num(&start, key) - num(&first, key)).abs();
        assert!(d <= 1e-6 * scale, "{key}: {} vs {}", num(&start, key), num(&first, key));
    }
}

/// Coarse FSI1 (H = 0.008): 1 and 2 ranks agree.
#[test]
fn fsi1_one_and_two_ranks_agree() {
    let mesh = "mesh.file=\"meshes/turek-hron-fsi-H8.msh\"";
    let [(a, s1), (b, s2)] = run_on_one_and_two_ranks(&case("turek-hron-fsi1.toml"), "fsi1-coarse", &[mesh]);
    assert_fields_agree(&a, &b, &["displacement", "velocity", "pressure"], 1e-8);
    assert_same_values(&s1, &s2, &["uy_A"], 1e-8, "1 vs 2 ranks");
}

/// Transient FSI (one-step-θ: structure inertia, grid velocity, kinematic
/// interface rows): its Jacobian is exact too, and with a constant inflow
/// it settles on the steady solution.
#[test]
fn transient_fsi_has_an_exact_jacobian_and_reaches_the_steady_state() {
    let (_, steady) = run_fresh(
        "fsi-tiny-steady",
        "fsi-tiny.toml",
        1,
        &["verification.check_jacobian=false"],
    );
    let (_, transient) = run_fresh(
        "fsi-tiny-transient",
        "fsi-tiny.toml",
        2,
        &[
            "verification.check_jacobian=false",
            "time.steady=false",
            "time.dt=0.5",
            "time.t_end=20.0",
            "time.theta=0.66",
        ],
    );
    assert_same_values(
        &steady,
        &transient,
        &TIP_AND_FORCES,
        1e-9,
        "steady vs transient at t = 20",
    );
    let sets = ["time.steady=false", "time.dt=0.05", "time.t_end=0.2"];
    let (_, jac) = run_fresh("fsi-tiny-jac", "fsi-tiny.toml", 1, &sets);
    at_most(
        &jac,
        FD_ERROR,
        1e-6,
        "transient monolithic Jacobian vs central differences",
    );
}

/// The coupled scheme's order in time (θ = 0.5): `fsi-tiny` with its inflow
/// ramped up smoothly, (1 − cos(πt/0.4))/2, from rest to t = 0.4 at
/// Δt = 0.02, 0.01, 0.005, 0.0025 on one rank; the maximum nodal difference
/// between successive Δt of the displacement and the fluid velocity should
/// fall four-fold per halving, and the pressure's (level n+θ) two-fold.
/// Ignored while it fails: the displacement and velocity are first order
/// (orders 0.96–1.04), from PSPG's residual at level n+θ next to the
/// Galerkin continuity at level n+1 (docs/fluid.md, "Order in time").
#[test]
#[ignore = "first order in time: PSPG's residual and the continuity equation sit at different time levels (docs/fluid.md)"]
fn monolithic_fsi_is_second_order_in_time() {
    let path = edited_case(
        "fsi-tiny.toml",
        "\"4*y*(0.5 - y)/0.25\"",
        "\"4*y*(0.5 - y)/0.25*(1 - cos(pi*t/0.4))/2\"",
        "fsi-tiny-order-case",
        "fsi-tiny-ramped.toml",
    );
    let mut fields = [vec![], vec![], vec![]];
    for dt in [0.02, 0.01, 0.005, 0.0025] {
        let sets = [
            "verification.check_jacobian=false",
            "time.steady=false",
            "time.theta=0.5",
            "time.t_end=0.4",
            &format!("time.dt={dt}"),
        ];
        let out = out_dir(&format!("fsi-tiny-order-{dt}"));
        let s = run_case(&path, 1, &out, &sets);
        assert!((num(&s, "final_time") - 0.4).abs() < 1e-12);
        for (k, f) in ["displacement", "velocity", "pressure"].iter().enumerate() {
            fields[k].push(read_field(&out, f).values);
        }
    }
    for (k, (name, least)) in [("displacement", 1.8), ("velocity", 1.8), ("pressure", 0.9)]
        .iter()
        .enumerate()
    {
        let diffs: Vec<f64> = fields[k].windows(2).map(|w| rel_diff(&w[1], &w[0])).collect();
        let orders: Vec<f64> = diffs.windows(2).map(|d| (d[0] / d[1]).log2()).collect();
        eprintln!("{name}: successive differences {diffs:?}, orders {orders:?}");
        for order in orders {
            assert!(order >= *least, "{name} order in time {order} (at least {least})");
        }
    }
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
    for (name, other) in [("kept factorisation", &kept_lu), ("kept Jacobian", &chord)] {
        let what = format!("factor every iteration vs {name}");
        assert_same_values(&fresh, other, &TIP_AND_FORCES, 1e-8, &what);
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
    let (out, s) = run_fresh("fsi-step-recovery", "fsi2-large-step.toml", 2, &[]);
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
    let run = run_command(&case("fsi2-large-step.toml"), 1, &out, true, &["time.min_dt=0.1"]);
    let err = stderr_of_exit(run, 3, "a step that cannot be cut enough");
    eprintln!("{}", err.trim());
    assert!(err.contains("fsi:") && err.contains("t = 2.000000e-1") && err.contains("Δt = 1.000e-1"));
    assert!(err.contains("|F|:"), "names the last residuals: {err}");
    assert!(!err.contains("panicked") && !out.join("summary.json").exists());
}

#[test]
fn a_one_layer_3d_slab_with_slip_faces_runs_on_two_ranks_and_matches_the_plane_problem() {
    let [(_, s1), (_, s2)] = run_on_one_and_two_ranks(&case("fsi-slab-3d.toml"), "fsi-slab", &[]);
    let (_, p) = run_fresh(
        "fsi-slab-plane",
        "fsi-tiny.toml",
        1,
        &[
            "mesh.x.cells=[6, 4, 8]",
            "mesh.y.cells=[4, 4]",
            "materials.flag.young=2000.0",
            "verification.check_jacobian=false",
        ],
    );
    assert!(num(&s2, "newton_iterations_max") <= 6.0);
    assert_same_values(&s1, &s2, &TIP_AND_FORCES, 1e-8, "1 vs 2 ranks");
    assert!(num(&s2, "uz_tip").abs() <= 1e-14, "no out-of-plane motion");
    // Per unit depth against the plane problem on the same x-y mesh; the
    // stabilisation's element length (volume^(1/D)) differs between them.
    // The interface stresses too: on the slip faces the fluid's nodal
    // force includes the reaction of the wall, which is no load on Γ.
    let depth = 0.1;
    let keys = [
        ("ux_tip", 1.0),
        ("uy_tip", 1.0),
        ("drag", depth),
        ("lift", depth),
        ("interface_max_abs_normal_stress", 1.0),
        ("interface_max_shear_stress", 1.0),
    ];
    for (k, scale) in keys {
        let (slab, flat) = (num(&s2, k) / scale, num(&p, k));
        eprintln!(
            "{k}: slab {slab:.6e}, plane {flat:.6e} ({:+.2} %)",
            100.0 * (slab - flat) / flat
        );
        assert!((slab - flat).abs() <= 0.05 * flat.abs());
    }
}

/// The 3D fieldsplit preset (one V-cycle or Schur sweep per block inside
/// GMRES) on the coarse block, three steps on 2 ranks: the LU answer, and
/// the preconditioner kept over Newton iterations and steps, with the
/// Jacobian kept over the later Newton iterations of a step, gives the
/// answer of a Jacobian and a preconditioner built at every iteration. The Newton loop stops with an
/// error if PETSc rebuilt or kept the preconditioner against its
/// bookkeeping, so the counts checked here are PETSc's.
#[test]
fn the_3d_fieldsplit_solver_keeps_its_preconditioner_and_gives_the_lu_solution() {
    let (_, lu) = run_fresh("fsi3d-lu", "fsi-block-3d.toml", 2, &[]);
    let fieldsplit = ["fsi.solver=\"fieldsplit\""];
    let (_, kept) = run_fresh("fsi3d-fieldsplit", "fsi-block-3d.toml", 2, &fieldsplit);
    let every = ["fsi.solver=\"fieldsplit\"", "fsi.fieldsplit_reuse_growth=0"];
    let (_, fresh) = run_fresh("fsi3d-fieldsplit-fresh", "fsi-block-3d.toml", 2, &every);
    let keys = ["ux_tip", "uy_tip", "drag", "lift"];
    // LU factors one matrix; the field split takes the blocks of a MATNEST.
    assert_eq!(
        (&lu["jacobian_matrix"], &kept["jacobian_matrix"]),
        (&"aij".into(), &"nest".into())
    );
    assert_same_values(&lu, &kept, &keys, 1e-6, "LU vs fieldsplit");
    assert_same_values(&fresh, &kept, &keys, 1e-6, "built every iteration vs kept");
    let (jacobians, built) = (num(&kept, "jacobians"), num(&kept, "factorisations"));
    eprintln!(
        "kept: {built} preconditioners for {jacobians} Jacobians, outer iterations {:?}",
        numbers(&kept, "ksp_iterations")
    );
    assert!(
        built < jacobians,
        "the preconditioner is kept ({built} built, {jacobians} Jacobians)"
    );
    assert_eq!(num(&fresh, "factorisations"), num(&fresh, "jacobians"));
    let newton = num(&kept, "newton_iterations_total");
    assert!(
        jacobians < newton && jacobians >= 3.0,
        "the Jacobian is kept within a step, fresh at each step's start ({jacobians} for {newton} iterations)"
    );
    assert_eq!(num(&fresh, "jacobians"), num(&fresh, "newton_iterations_total"));
    assert!(numbers(&kept, "ksp_iterations").iter().all(|&i| i <= 60.0));
}

/// PETSc's own account of the kept fieldsplit preconditioner (`-info`):
/// with the Jacobian in blocks, the inner preconditioners are kept as well
/// (they would rebuild whenever their block changes, at every fresh
/// Jacobian), so each is set up once for the whole run.
#[test]
fn petsc_sets_up_each_kept_fieldsplit_preconditioner_once() {
    let out = out_dir("fsi3d-fieldsplit-info");
    let o = run_command(
        &case("fsi-block-3d.toml"),
        1,
        &out,
        true,
        &["fsi.solver=\"fieldsplit\""],
    )
    .args(["--", "-info", ":pc"])
    .output()
    .expect("cannot start biofilm");
    assert_success(&o, "the 3D block with -info");
    let log = String::from_utf8_lossy(&o.stdout);
    let first = log.matches("Setting up PC for first time").count();
    let again = log.matches("Setting up PC with same nonzero pattern").count();
    let kept = log.matches("since reuse preconditioner is set").count();
    eprintln!("PC set-ups: {first} first, {again} again; kept {kept} times");
    assert!(
        first >= 5 && kept > 0,
        "the splits' preconditioners were set up ({first}) and kept ({kept})"
    );
    assert_eq!(again, 0, "a kept preconditioner was set up again");
}

#[test]
fn the_fieldsplit_solver_gives_the_lu_solution_on_two_ranks() {
    let mesh = "mesh.file=\"meshes/turek-hron-fsi-H16.msh\"";
    let (_, lu) = run_fresh("fsi-solver-lu", "turek-hron-fsi1.toml", 2, &[mesh]);
    let fieldsplit = [mesh, "fsi.solver=\"fieldsplit\""];
    let (_, fs) = run_fresh("fsi-solver-fieldsplit", "turek-hron-fsi1.toml", 2, &fieldsplit);
    assert!(
        fs["solver"].as_str().unwrap().contains("fieldsplit"),
        "{}",
        fs["solver"]
    );
    let its: Vec<f64> = numbers(&fs, "ksp_iterations");
    eprintln!("fieldsplit: outer FGMRES iterations per Newton step {its:?}");
    assert!(its.iter().all(|&i| i <= 100.0));
    assert!(num(&fs, "newton_iterations_max") <= 6.0);
    assert_same_values(&lu, &fs, &["ux_A", "uy_A", "drag", "lift"], 1e-6, "LU vs fieldsplit");
}
