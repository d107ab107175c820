//! Manufactured-solution convergence of the diffusion–reaction operator:
//! L2 order ≥ 1.9 and H1 order ≥ 0.95 over three refinements, on graded
//! quadrilaterals and hexahedra with Dirichlet, Neumann and Robin faces.
//! The finest 3D level runs on 2 ranks.

mod common;
use common::*;

/// L2 and H1 errors of `case_name` over `mesh.refine` `levels` (the finest
/// on `ranks_finest` ranks) fall at orders of at least 1.9 and 0.95.
fn assert_converges(case_name: &str, levels: &[u32], ranks_finest: usize) {
    let (mut h, mut l2, mut h1) = (vec![], vec![], vec![]);
    for (i, &r) in levels.iter().enumerate() {
        let ranks = if i + 1 == levels.len() { ranks_finest } else { 1 };
        let name = format!("mms-{case_name}-{r}");
        let (_, s) = run_fresh(&name, case_name, ranks, &[&format!("mesh.refine={r}")]);
        h.push(0.5f64.powi(r as i32));
        l2.push(num(&s, "l2_error"));
        h1.push(num(&s, "h1_error"));
    }
    assert_order_at_least(&h, &l2, 1.9, &format!("{case_name}: L2"));
    assert_order_at_least(&h, &h1, 0.95, &format!("{case_name}: H1"));
}

#[test]
fn quadrilaterals_converge_at_orders_2_and_1() {
    assert_converges("mms-diffusion-2d.toml", &[1, 2, 3], 1);
}

#[test]
fn hexahedra_converge_at_orders_2_and_1() {
    assert_converges("mms-diffusion-3d.toml", &[0, 1, 2], 2);
}

/// One-step-θ: backward Euler (θ = 1) is first order, Crank–Nicolson
/// (θ = 0.5) second order in time (fine mesh, so the space error is small).
#[test]
fn theta_scheme_time_orders() {
    // At most twice the deviations of the fitted orders (0.0240, 0.0615).
    for (theta, expected, slack, dts, refine) in [
        (1.0, 1.0, 0.048, [0.2, 0.1, 0.05], 2),
        (0.5, 2.0, 0.12, [0.25, 0.125, 0.0625], 3),
    ] {
        let refine = format!("mesh.refine={refine}");
        let sets = [refine.as_str(), "output.fields=false"];
        let order = time_order("theta", "heat-transient-2d.toml", theta, &dts, &sets, "l2_error");
        assert!(
            (order - expected).abs() < slack,
            "theta {theta}: time order {order}, expected {expected}"
        );
    }
}
