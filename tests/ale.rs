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

/// A strip held at its two ends: on three ranks the middle part holds
/// none of the prescribed nodes.
const STRIP: &str = r#"
[problem]
kind = "mesh"
description = "strip held at its ends"

[mesh]
kind = "box"
x = { points = [0.0, 6.0], cells = [36] }
y = { points = [0.0, 1.0], cells = [2] }

[ale]
poisson = 0.3
stiffening = 0.0

[[boundary]]
tags = ["left", "right"]
type = "dirichlet"
values = ["0.01*x", "0.0"]
"#;

#[test]
fn a_rank_that_holds_no_prescribed_node_solves_with_the_others() {
    let case_dir = out_dir("ale-strip-case");
    let strip = case_dir.join("strip.toml");
    std::fs::write(&strip, STRIP).unwrap();
    let (one, three) = (out_dir("ale-strip-1"), out_dir("ale-strip-3"));
    run_case(&strip, 1, &one, &[]);
    let mut child = run_command(&strip, 3, &three, true, &[]).spawn().unwrap();
    let t0 = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break Some(s);
        }
        if t0.elapsed().as_secs() > 120 {
            child.kill().ok();
            break None;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    let status = status.expect("the three-rank run ended within 120 s (a rank left out of the solve hangs the others)");
    assert!(status.success(), "three ranks: {status}");
    let (a, b) = (read_field(&one, "displacement"), read_field(&three, "displacement"));
    let rd = rel_diff(&a.values, &b.values);
    eprintln!("strip held at its ends, 1 vs 3 ranks: displacement {rd:.3e}");
    assert!(rd < 1e-9);
}
