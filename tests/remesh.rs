//! Remeshing between growth steps: the coarse copy of
//! cases/finger-remesh.toml meshed afresh by Gmsh after every growth step
//! keeps its outline and its substrate mass, restarts from a checkpoint
//! written after a remesh as if uninterrupted, and gives the same
//! interface on 1 and 2 ranks.

mod common;
use common::*;
use std::path::Path;

fn finger() -> std::path::PathBuf {
    case("finger-remesh.toml")
}

/// The coarse finger, remeshed after every growth step.
fn sets(steps: &'static str) -> Vec<&'static str> {
    COARSE_FINGER.iter().copied().chain(["remesh.every=1", steps]).collect()
}

/// interface.csv: per growth step, the (x, y) of Γ's nodes in interface order.
fn shapes(out: &Path) -> Vec<Vec<(f64, f64)>> {
    let text = std::fs::read_to_string(out.join("interface.csv")).expect("interface.csv written");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (cs, cx, cy) = (col("step"), col("x"), col("y"));
    let mut steps: Vec<Vec<(f64, f64)>> = Vec::new();
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        let s: usize = f[cs].parse().unwrap();
        if steps.len() <= s {
            steps.resize(s + 1, Vec::new());
        }
        steps[s].push((f[cx].parse().unwrap(), f[cy].parse().unwrap()));
    }
    steps
}

/// Largest difference of node positions between two shapes (same order).
fn difference(a: &[(f64, f64)], b: &[(f64, f64)]) -> f64 {
    assert_eq!(a.len(), b.len(), "the same interface nodes");
    a.iter()
        .zip(b)
        .map(|(p, q)| (p.0 - q.0).abs().max((p.1 - q.1).abs()))
        .fold(0.0, f64::max)
}

#[test]
fn remeshing_keeps_the_outline_and_the_substrate_mass() {
    // Under results/finger-remesh, where scripts/plot-growth looks for it.
    let out = out_dir("remesh-finger/finger-remesh");
    let s = run_case(&finger(), 2, &out, &sets("growth.steps=3"));
    assert_eq!(num(&s, "remeshes"), 3.0, "a remesh after every growth step");
    for r in s["remesh_records"].as_array().unwrap() {
        eprintln!("remesh: {r}");
        let change = num(r, "substrate_rel_change");
        assert!(change <= 1e-10, "substrate mass changed by {change:e} in a remesh");
        assert_eq!(num(r, "interface_nodes_before"), num(r, "interface_nodes_after"));
        assert!(num(r, "quality_after") > 0.0);
    }
    let first = &s["remesh_records"][0];
    assert_ne!(num(first, "cells_before"), num(first, "cells_after"), "a new interior");
    // Transport on the remeshed meshes still balances its mass.
    assert!(num(&s, "balance_rel_end_of_inner_loops_max") <= 1e-8);
    // interface.csv goes on across the remeshes with the same nodes.
    let sh = shapes(&out);
    assert_eq!(sh.len(), 4);
    let moved = difference(&sh[0], &sh[3]);
    eprintln!("growth moved the interface {moved:.3e} m through 3 remeshes");
    assert!(moved > 1e-7);
    // The figure: shapes and the last mesh.
    let figs = plot_growth(out.parent().unwrap());
    assert!(figs.join("finger-remesh.png").exists());
}

#[test]
fn a_run_restarted_after_a_remesh_ends_as_the_uninterrupted_one() {
    let full = out_dir("remesh-restart-full");
    run_case(&finger(), 2, &full, &sets("growth.steps=3"));
    let part = out_dir("remesh-restart-part");
    run_case(&finger(), 2, &part, &sets("growth.steps=2"));
    let ck = part.join("checkpoint-g0002.h5");
    let o = run_command(&finger(), 2, &part, true, &sets("growth.steps=3"))
        .arg("--restart")
        .arg(&ck)
        .output()
        .unwrap();
    assert_success(&o, "restart after a remesh");
    let (a, b) = (shapes(&full), shapes(&part));
    let moved = difference(&a[0], &a[3]);
    let diff = difference(&a[3], &b[3]);
    eprintln!("after a remesh: restarted vs uninterrupted {diff:.2e} m (growth moved Γ {moved:.2e} m)");
    assert!(diff <= 1e-10 * moved, "restart changes the interface by {diff:e}");
    let s = read_summary(&part);
    assert_eq!(
        num(&s, "remeshes"),
        3.0,
        "the summary counts the remeshes before the restart"
    );
}

#[test]
fn one_and_two_ranks_agree_through_remeshes() {
    let one = out_dir("remesh-ranks-1");
    let two = out_dir("remesh-ranks-2");
    run_case(&finger(), 1, &one, &sets("growth.steps=3"));
    run_case(&finger(), 2, &two, &sets("growth.steps=3"));
    let (a, b) = (shapes(&one), shapes(&two));
    let moved = difference(&a[0], &a[3]);
    let diff = difference(&a[3], &b[3]);
    eprintln!("through 3 remeshes: 1 vs 2 ranks {diff:.2e} m (growth moved Γ {moved:.2e} m)");
    assert!(diff <= 1e-8 * moved);
}

#[test]
fn a_missing_gmsh_stops_the_run_before_it_starts() {
    let out = out_dir("remesh-no-gmsh");
    let mut more = sets("growth.steps=1");
    more.push("remesh.gmsh=\"/nonexistent/gmsh\"");
    let err = expect_exit(run_command(&finger(), 2, &out, true, &more), 2, "a run without gmsh");
    assert!(
        err.contains("remesh.gmsh") && err.contains("/nonexistent/gmsh"),
        "{err}"
    );
    assert!(!out.join("summary.json").exists() && !out.join("interface.csv").exists());
}
