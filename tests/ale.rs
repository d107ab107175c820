//! Pseudo-elastic mesh motion: the affine patch test and what Jacobian
//! stiffening buys around a displaced obstacle.

mod common;
use common::*;

#[test]
fn affine_motion_is_reproduced_on_two_ranks() {
    let (_, s) = run_fresh("ale-affine", "mesh-motion-affine.toml", 2, &[]);
    at_most(&s, "displacement_max_nodal_error", 1e-12, "affine mesh motion");
    // det(I + A) of the affine map.
    assert!((num(&s, "min_jacobian_ratio") - 1.1895).abs() < 1e-10);
}

#[test]
fn stiffening_keeps_small_cells_valid() {
    let [(a, stiff), (b, stiff2)] = run_on_one_and_two_ranks(&case("mesh-motion-obstacle.toml"), "ale-stiff", &[]);
    let (_, plain) = run_fresh("ale-plain", "mesh-motion-obstacle.toml", 1, &["ale.stiffening=0.0"]);
    let (rs, rp) = (num(&stiff, "min_jacobian_ratio"), num(&plain, "min_jacobian_ratio"));
    eprintln!("worst Jacobian ratio: stiffening 1 -> {rs:.4}, none -> {rp:.4}");
    assert!(rs > 0.1, "stiffened motion leaves a cell at ratio {rs}");
    assert!(rp < rs, "stiffening should help: {rp} vs {rs}");
    let d = (num(&stiff2, "min_jacobian_ratio") - rs).abs();
    assert!(d < 1e-8, "1 vs 2 ranks: {d}");
    let (f1, f2) = (read_field(&a, "displacement"), read_field(&b, "displacement"));
    let rd = rel_diff(&f1.values, &f2.values);
    eprintln!("1 vs 2 ranks displacement {rd:.3e}");
    assert!(rd < 1e-9);
}
