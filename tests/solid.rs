//! Hyperelastic structure: Turek–Hron CSM1 against the published
//! tip displacement, Newton convergence, and 1 vs 2 ranks.

mod common;
use common::*;

const UX_REF: f64 = -7.187e-3;
const UY_REF: f64 = -6.610e-2;

#[test]
fn csm1_tip_displacement_matches_turek_hron() {
    let out = out_dir("csm1");
    let s = run_case(&case("turek-hron-csm1.toml"), 1, &out, &[]);
    let (ux, uy) = (num(&s, "ux_A"), num(&s, "uy_A"));
    let (ex, ey) = (ux / UX_REF - 1.0, uy / UY_REF - 1.0);
    eprintln!(
        "CSM1 (320x32): ux_A {ux:.5e} ({:+.2} %), uy_A {uy:.5e} ({:+.2} %)",
        100.0 * ex,
        100.0 * ey
    );
    // At most twice the error of this mesh (-0.40 %, -0.20 %).
    assert!(ex.abs() < 0.0079 && ey.abs() < 0.004, "ux {ex:e}, uy {ey:e}");
    // One load step, quadratic convergence: ≤ 8 Newton iterations.
    let newton = num(&s, "newton_iterations_max");
    assert!(newton <= 8.0, "{newton} Newton iterations");
    let r: Vec<f64> = s["newton_residuals"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    eprintln!("CSM1 Newton residuals: {r:?}");
    // The last decades fall quadratically: the error exponent roughly doubles.
    let k = r
        .iter()
        .position(|&v| v < 1e-2 * r[0])
        .expect("residual reaches 1e-2 of the start");
    assert!(r[k + 1] < 1e-2 * r[k], "not quadratic: {r:?}");
}

/// The bound follows from where Newton stops. Both runs solve each Newton
/// system with LU (exact up to round-off, unlike an iterative solve whose
/// error depends on the partition) and stop once |R| ≤ rtol |R0|, with
/// rtol = solver.newton_rtol = 1e-10 and R0 = −f (the gravity load, from
/// u = 0). Gravity on a cantilever loads mainly its softest mode, so
/// |K⁻¹| |f| ≈ |u|, and the two solutions, each within |K⁻¹| rtol |f| of
/// the exact discrete one, differ by at most 2 rtol |u|₂; relative to the
/// largest displacement (the measure compared) 2 rtol |u|₂ / |u|∞.
#[test]
fn csm1_one_and_two_ranks_agree() {
    let rtol = 1e-10;
    let mut fields = vec![];
    for ranks in [1, 2] {
        let out = out_dir(&format!("csm1-ranks-{ranks}"));
        let s = run_case(
            &case("turek-hron-csm1.toml"),
            ranks,
            &out,
            &[
                "mesh.file=\"meshes/turek-hron-flag-80x8.msh\"",
                &format!("solver.newton_rtol={rtol}"),
                "solver.options=\"-solid_ksp_type preonly -solid_pc_type lu -solid_pc_factor_mat_solver_type mumps\"",
            ],
        );
        assert_eq!(num(&s, "ranks"), ranks as f64);
        fields.push(read_field(&out, "displacement"));
    }
    let u = &fields[0].values;
    let norm2 = u.iter().map(|x| x * x).sum::<f64>().sqrt();
    let norm_inf = u.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let bound = 2.0 * rtol * norm2 / norm_inf;
    let d = rel_diff(&fields[0].values, &fields[1].values);
    eprintln!("CSM1 80x8: 1 vs 2 ranks max relative difference {d:.3e} (bound from the Newton tolerance {bound:.3e})");
    assert!(d <= bound, "{d} > {bound}");
}

/// A homogeneous finite deformation prescribed on the boundary of a mesh of
/// distorted quadrilaterals is reproduced at every node (both laws).
#[test]
fn patch_test_reproduces_a_homogeneous_deformation() {
    for law in ["neo-hooke", "svk"] {
        let out = out_dir(&format!("patch-{law}"));
        let ranks = if law == "svk" { 2 } else { 1 };
        run_case(
            &case("solid-patch-test.toml"),
            ranks,
            &out,
            &[&format!("materials.domain.law=\"{law}\"")],
        );
        let f = read_field(&out, "displacement");
        let mut err = 0.0f64;
        for i in 0..f.values.len() / 2 {
            let (x, y) = (f.coords[2 * i], f.coords[2 * i + 1]);
            err = err.max((f.values[2 * i] - (0.2 * x + 0.3 * y)).abs());
            err = err.max((f.values[2 * i + 1] - (-0.1 * x - 0.1 * y)).abs());
        }
        eprintln!("patch test ({law}, {ranks} rank(s)): max nodal error {err:.3e}");
        assert!(err <= 1e-12, "{law}: {err}");
        // The mesh really is distorted: cells that are not parallelograms.
        let h5 = biofilm::io::hdf5::H5File::open(&out.join("fields.h5")).unwrap();
        let (_, topo) = h5.read_i64("/mesh/topology").unwrap();
        let (_, geo) = h5.read_f64("/mesh/geometry/0").unwrap();
        let p = |n: i64, k: usize| geo[2 * n as usize + k];
        let skewed = topo
            .chunks(4)
            .filter(|c| (0..2).any(|k| (p(c[0], k) + p(c[2], k) - p(c[1], k) - p(c[3], k)).abs() > 1e-3))
            .count();
        assert!(skewed * 2 > topo.len() / 4, "only {skewed} non-parallelogram cells");
    }
}

/// Free vibration: θ = 0.5 keeps the total energy (to 1e-6 over ten
/// periods), θ = 0.66 dissipates it; 2 ranks for the first.
#[test]
fn cantilever_energy_is_conserved_by_crank_nicolson_and_damped_by_theta_066() {
    let (out, s) = run_fresh("vibration-cn", "cantilever-vibration.toml", 2, &[]);
    // At most twice the drift of this mesh and step (1.26e-7).
    let what = "theta 0.5: largest relative energy drift over 10 periods";
    at_most(&s, "energy_max_rel_drift", 2.5e-7, what);
    // It really vibrated: the tip moved through zero several times.
    let text = std::fs::read_to_string(out.join("timeseries.csv")).unwrap();
    let uy: Vec<f64> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(8).unwrap().parse().unwrap())
        .collect();
    let crossings = uy.windows(2).filter(|w| w[0] * w[1] < 0.0).count();
    eprintln!("theta 0.5: {crossings} zero crossings of the tip deflection");
    assert!(crossings >= 18, "{crossings} zero crossings");
    let (_, s) = run_fresh("vibration-066", "cantilever-vibration.toml", 1, &["time.theta=0.66"]);
    let (e0, e1) = (num(&s, "energy_initial"), num(&s, "energy_final"));
    eprintln!("theta 0.66: energy {e0:.4e} -> {e1:.4e}");
    assert!(e1 < 0.5 * e0, "theta 0.66 should dissipate: {e0} -> {e1}");
}
