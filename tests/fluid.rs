//! Incompressible Navier–Stokes: benchmarks (DFG 2D-1, Turek–Hron CFD1),
//! a manufactured solution on a moving mesh, geometric conservation, and
//! rank-count independence in 3D.

mod common;
use common::*;

/// Steady DFG 2D-1 on the committed mesh (N = 32), on 2 ranks.
#[test]
fn dfg_2d_1_matches_the_benchmark() {
    let out = out_dir("fluid-dfg-2d-1");
    let s = run_case(&case("dfg-2d-1.toml"), 2, &out, &[]);
    // At most twice the errors of this mesh (-0.041 %, -0.88 %, -0.27 %).
    within(num(&s, "c_d"), 5.57953523384, 0.00082, "c_d");
    within(num(&s, "c_l"), 0.010618948146, 0.0176, "c_l");
    within(num(&s, "delta_p"), 0.11752016697, 0.0054, "delta_p");
    // The pressure points are mesh nodes (to the precision of the .msh file).
    assert!(num(&s, "probe_distance_front") < 1e-9 && num(&s, "probe_distance_back") < 1e-9);
    // Newton: at most 6 iterations to 1e-8 relative, quadratic at the end.
    let r = numbers(&s, "newton_residuals");
    let n = r.len() - 1;
    eprintln!("Newton residuals {r:?}");
    assert!(n <= 6, "{n} Newton iterations");
    assert!(r[n] <= 1e-8 * r[0]);
    // Quadratic: r_{k+1} ≈ C r_k² with the same C over the last two steps
    // (linear convergence would make C grow like 1/r_k).
    let (c_last, c_prev) = (r[n] / (r[n - 1] * r[n - 1]), r[n - 1] / (r[n - 2] * r[n - 2]));
    eprintln!("r_(k+1)/r_k^2: {c_prev:.3e}, {c_last:.3e}");
    assert!(
        r[n] / r[n - 1] < 1e-3 && c_last <= 10.0 * c_prev,
        "not quadratic: {r:?}"
    );
}

/// Turek–Hron CFD1 (rigid flag) on the coarse committed mesh, 2 ranks.
#[test]
fn turek_hron_cfd1_drag_and_lift() {
    let out = out_dir("fluid-cfd1");
    let s = run_case(
        &case("turek-hron-cfd1.toml"),
        2,
        &out,
        &["mesh.file=\"meshes/turek-hron-cfd-H8.msh\""],
    );
    // At most twice the errors of this mesh (-0.088 %, -1.41 %).
    within(num(&s, "drag"), 14.29, 0.0017, "drag");
    within(num(&s, "lift"), 1.119, 0.0282, "lift");
    assert!(num(&s, "newton_iterations_max") <= 6.0);
}

/// Unsteady manufactured solution on a moving mesh, Δt ∝ h, θ = 0.5.
#[test]
fn ale_manufactured_solution_converges_at_second_order() {
    let (mut h, mut err) = (Vec::new(), Vec::new());
    for (n, ranks) in [(8, 1), (16, 1), (32, 2)] {
        let cells = format!("[{n}]");
        let dt = format!("time.dt={}", 0.1 / n as f64);
        let sx = format!("mesh.x.cells={cells}");
        let sy = format!("mesh.y.cells={cells}");
        let (_, s) = run_fresh(&format!("fluid-mms-{n}"), "mms-fluid-ale.toml", ranks, &[&sx, &sy, &dt]);
        eprintln!("n = {n}: velocity L2 error {:.4e}", num(&s, "velocity_l2_error"));
        h.push(1.0 / n as f64);
        err.push(num(&s, "velocity_l2_error"));
    }
    assert_order_at_least(&h, &err, 1.9, "velocity L2");
}

/// The same solution on one 16 × 16 mesh with Δt halved three times: the
/// velocity at t = 0.2 converges at second order in Δt (θ = 0.5) on the
/// moving mesh. Self-convergence (differences between successive Δt) takes
/// the fixed spatial error out. A continuity equation on the configuration
/// x^{n+θ} instead of x^{n+1} gives order 1 here.
#[test]
fn ale_crank_nicolson_is_second_order_in_time() {
    let mut fields = Vec::new();
    for dt in [0.04, 0.02, 0.01, 0.005] {
        let sets = ["mesh.x.cells=[16]", "mesh.y.cells=[16]", &format!("time.dt={dt}")];
        let (out, s) = run_fresh(&format!("fluid-mms-dt-{dt}"), "mms-fluid-ale.toml", 1, &sets);
        assert!((num(&s, "final_time") - 0.2).abs() < 1e-12);
        fields.push(read_field(&out, "velocity").values);
    }
    let diffs: Vec<f64> = fields.windows(2).map(|w| rel_diff(&w[1], &w[0])).collect();
    let orders: Vec<f64> = diffs.windows(2).map(|d| (d[0] / d[1]).log2()).collect();
    eprintln!("successive velocity differences {diffs:?}, orders {orders:?}");
    for order in orders {
        assert!(order >= 1.8, "velocity order in time {order} (2 expected)");
    }
}

/// A uniform flow stays uniform on a strongly moving mesh (2 ranks).
#[test]
fn uniform_flow_stays_uniform_on_a_moving_mesh() {
    let (_, s) = run_fresh("fluid-gcl", "uniform-flow-ale.toml", 2, &[]);
    at_most(&s, "velocity_max_nodal_error", 1e-12, "uniform flow on a moving mesh");
    at_most(&s, "pressure_l2_error", 1e-12, "uniform flow on a moving mesh");
    assert_eq!(num(&s, "steps"), 10.0);
}

/// 3D channel with an obstacle: 1 and 2 ranks agree. Both are solved to
/// Newton and GMRES tolerances of 1e-10 (the case's 1e-8 would be as
/// large as the bound), 100 times below the agreement asked for.
#[test]
fn channel_obstacle_3d_one_and_two_ranks_agree() {
    let tight = ["solver.newton_rtol=1e-10", "solver.options=\"-fluid_ksp_rtol 1e-10\""];
    let [(a, s1), (b, s2)] = run_on_one_and_two_ranks(&case("channel-obstacle-3d.toml"), "fluid-3d", &tight);
    assert_fields_agree(&a, &b, &["velocity", "pressure"], 1e-8);
    assert_same_values(&s1, &s2, &["drag"], 1e-8, "1 vs 2 ranks");
    assert!(num(&s1, "drag") > 0.0);
}

/// The default solver (PCD Schur preconditioner) in time on 2 ranks: the
/// 3D channel with the inflow ramped over 0.05 s, dt = 0.01, 5 steps; 1 and
/// 2 ranks agree and every Newton step's GMRES stays far below the limit
/// (the SIMPLE-type preconditioner gave a preconditioned residual of 1e63
/// on this problem).
#[test]
fn transient_3d_channel_with_the_default_preconditioner_on_two_ranks() {
    let path = edited_case(
        "channel-obstacle-3d.toml",
        "\"16*Um*y*z*(H - y)*(H - z)/H^4\"",
        "\"16*Um*y*z*(H - y)*(H - z)/H^4*min(t/0.05, 1)\"",
        "fluid-3d-transient-case",
        "channel-obstacle-3d-ramped.toml",
    );
    let sets = ["time.steady=false", "time.dt=0.01", "time.t_end=0.05"];
    let [(a, s1), (b, s2)] = run_on_one_and_two_ranks(&path, "fluid-3d-transient", &sets);
    assert_fields_agree(&a, &b, &["velocity", "pressure"], 1e-8);
    for s in [&s1, &s2] {
        let its = num(s, "ksp_iterations_max");
        eprintln!("most GMRES iterations per Newton step: {its}");
        assert!(its <= 150.0, "PCD needed {its} GMRES iterations in a Newton step");
        assert_eq!(num(s, "steps"), 5.0);
    }
}
