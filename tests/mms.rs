//! Manufactured-solution convergence of the diffusion–reaction operator:
//! L2 order ≥ 1.9 and H1 order ≥ 0.95 over three refinements, on graded
//! quadrilaterals and hexahedra with Dirichlet, Neumann and Robin faces.
//! The finest 3D level runs on 2 ranks.

mod common;
use common::*;

fn convergence(case_name: &str, levels: &[u32], ranks_finest: usize) -> (f64, f64) {
    let (mut h, mut l2, mut h1) = (vec![], vec![], vec![]);
    for (i, &r) in levels.iter().enumerate() {
        let ranks = if i + 1 == levels.len() { ranks_finest } else { 1 };
        let out = out_dir(&format!("mms-{case_name}-{r}"));
        let s = run_case(&case(case_name), ranks, &out, &[&format!("mesh.refine={r}")]);
        h.push(0.5f64.powi(r as i32));
        l2.push(num(&s, "l2_error"));
        h1.push(num(&s, "h1_error"));
    }
    let (o2, o1) = (fitted_order(&h, &l2), fitted_order(&h, &h1));
    eprintln!("{case_name}: L2 {l2:?} order {o2:.3}; H1 {h1:?} order {o1:.3}");
    (o2, o1)
}

#[test]
fn quadrilaterals_converge_at_orders_2_and_1() {
    let (l2, h1) = convergence("mms-diffusion-2d.toml", &[1, 2, 3], 1);
    assert!(l2 >= 1.9, "L2 order {l2}");
    assert!(h1 >= 0.95, "H1 order {h1}");
}

#[test]
fn hexahedra_converge_at_orders_2_and_1() {
    let (l2, h1) = convergence("mms-diffusion-3d.toml", &[0, 1, 2], 2);
    assert!(l2 >= 1.9, "L2 order {l2}");
    assert!(h1 >= 0.95, "H1 order {h1}");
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
        let mut err = vec![];
        for dt in dts {
            let out = out_dir(&format!("theta-{theta}-{dt}"));
            let s = run_case(
                &case("heat-transient-2d.toml"),
                1,
                &out,
                &[
                    &format!("time.theta={theta}"),
                    &format!("time.dt={dt}"),
                    &format!("mesh.refine={refine}"),
                    "output.fields=false",
                ],
            );
            err.push(num(&s, "l2_error"));
        }
        let order = fitted_order(&dts, &err);
        eprintln!("theta {theta}: errors {err:?}, order {order:.3}");
        assert!(
            (order - expected).abs() < slack,
            "theta {theta}: time order {order}, expected {expected}"
        );
    }
}
