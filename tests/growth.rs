//! The slow time scale: growth runs of the paper's examples on coarse
//! meshes, restart from checkpoints, rank independence.

mod common;
use common::*;
use std::collections::BTreeMap;
use std::path::Path;

/// One interface node of interface.csv.
#[derive(Debug, Clone)]
struct Node {
    id: usize,
    x: f64,
    y: f64,
    flux: f64,
    speed: f64,
}

/// interface.csv: the nodes of every growth step, in interface order.
fn shapes(out: &Path) -> BTreeMap<usize, Vec<Node>> {
    let text = std::fs::read_to_string(out.join("interface.csv")).expect("interface.csv written");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (cs, cn, cx, cy, cj, cv) = (col("step"), col("node"), col("x"), col("y"), col("flux"), col("speed"));
    let mut out: BTreeMap<usize, Vec<Node>> = BTreeMap::new();
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        let num = |i: usize| f[i].parse::<f64>().unwrap_or(0.0);
        out.entry(f[cs].parse().unwrap()).or_default().push(Node {
            id: f[cn].parse().unwrap(),
            x: num(cx),
            y: num(cy),
            flux: num(cj),
            speed: num(cv),
        });
    }
    out
}

fn heights(nodes: &[Node]) -> (f64, f64) {
    nodes.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), n| {
        (lo.min(n.y), hi.max(n.y))
    })
}

/// Largest difference of node positions between two shapes (same nodes).
fn shape_difference(a: &[Node], b: &[Node]) -> f64 {
    assert_eq!(a.len(), b.len());
    let by_id: BTreeMap<usize, &Node> = b.iter().map(|n| (n.id, n)).collect();
    a.iter()
        .map(|n| {
            let m = by_id[&n.id];
            (n.x - m.x).abs().max((n.y - m.y).abs())
        })
        .fold(0.0, f64::max)
}

#[test]
fn uniform_concentration_keeps_the_interface_flat_and_it_rises_uniformly() {
    let out = out_dir("growth-oc-i");
    let s = run_case(&case("operating-conditions-i.toml"), 2, &out, &["growth.steps=3"]);
    let sh = shapes(&out);
    assert_eq!(sh.len(), 4, "shapes before and after each of 3 growth steps");
    let y0 = 0.002;
    let mut last_rise = 0.0;
    for (step, nodes) in &sh {
        let (lo, hi) = heights(nodes);
        let rise = lo - y0;
        if *step > 0 {
            let flat = (hi - lo) / rise;
            eprintln!("step {step}: rise {rise:.6e} m, (max - min)/rise = {flat:.2e}");
            assert!(flat <= 1e-8, "a flat interface stays flat (to 1e-8): {flat:e}");
            assert!(rise > last_rise, "and rises");
        }
        last_rise = rise;
        // The growth of the step is Δt_bio · K1 · J along the normal (0, 1).
        if let Some(next) = sh.get(&(step + 1)) {
            for (n, m) in nodes.iter().zip(next) {
                let expected = 1e6 * 2.5e-3 * n.flux;
                assert!(
                    ((m.y - n.y) - expected).abs() <= 1e-10 * expected,
                    "step {step}: node rises {} instead of Δt_bio K1 J = {expected}",
                    m.y - n.y
                );
                assert!((m.y - n.y - 1e6 * n.speed).abs() <= 1e-10 * expected);
            }
        }
    }
    let balance = num(&s, "balance_rel_end_of_inner_loops_max");
    eprintln!("mass balance at the end of every inner loop: {balance:.2e} of the largest term");
    assert!(balance <= 1e-8);
}

#[test]
fn cosine_concentration_grows_most_under_its_maximum_and_symmetrically() {
    let out = out_dir("growth-oc-ii");
    run_case(&case("operating-conditions-ii.toml"), 2, &out, &["growth.steps=3"]);
    let sh = shapes(&out);
    let last = &sh[&3];
    let mut nodes = last.clone();
    nodes.sort_by(|a, b| a.x.total_cmp(&b.x));
    let rise: Vec<f64> = nodes.iter().map(|n| n.y - 0.002).collect();
    let peak = rise.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let at_peak = nodes[rise.iter().position(|r| *r == peak).unwrap()].x;
    eprintln!(
        "largest rise {peak:.4e} m at x = {at_peak:.4e}; at the sides {:.4e}",
        rise[0]
    );
    assert!((at_peak - 0.005).abs() < 1e-12, "growth peaks under the cosine maximum");
    // Monotone from the centre to the sides.
    let mid = nodes.len() / 2;
    for i in 0..mid {
        assert!(rise[i] < rise[i + 1] && rise[nodes.len() - 1 - i] < rise[nodes.len() - 2 - i]);
    }
    let n = nodes.len();
    let asym = (0..n)
        .map(|i| {
            (rise[i] - rise[n - 1 - i])
                .abs()
                .max((nodes[i].x + nodes[n - 1 - i].x - 0.01).abs())
        })
        .fold(0.0, f64::max)
        / peak;
    eprintln!("asymmetry of the shape: {asym:.2e} of the largest rise");
    assert!(asym <= 1e-8, "symmetric to 1e-8: {asym:e}");
}

/// The coarse deformable finger: FSI + transport + growth, short loops.
const COARSE_FINGER: &[&str] = &[
    "mesh.x.cells=[10, 4, 18]",
    "mesh.y.cells=[10, 10]",
    "growth.inner_steps_first=24",
    "growth.inner_steps=6",
    "constants.T_RAMP=0.05",
];

fn with(base: &[&'static str], more: &[&'static str]) -> Vec<&'static str> {
    base.iter().chain(more).copied().collect()
}

#[test]
fn restart_from_a_checkpoint_ends_with_the_same_interface() {
    let full = out_dir("growth-restart-full");
    run_case(
        &case("finger-deformable.toml"),
        2,
        &full,
        &with(COARSE_FINGER, &["growth.steps=4"]),
    );
    let part = out_dir("growth-restart-part");
    run_case(
        &case("finger-deformable.toml"),
        2,
        &part,
        &with(COARSE_FINGER, &["growth.steps=2"]),
    );
    let ck = part.join("checkpoint-g0002.h5");
    assert!(ck.exists());
    let o = biofilm(2)
        .arg("run")
        .arg(case("finger-deformable.toml"))
        .arg("-o")
        .arg(&part)
        .arg("-q")
        .args(
            with(COARSE_FINGER, &["growth.steps=4"])
                .iter()
                .flat_map(|s| ["--set", s]),
        )
        .arg("--restart")
        .arg(&ck)
        .output()
        .unwrap();
    assert_success(&o, "restart from checkpoint-g0002.h5");
    let (a, b) = (shapes(&full), shapes(&part));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    let (first, _) = heights(&a[&0]);
    let moved = shape_difference(&a[&0], &a[&4]);
    let diff = shape_difference(&a[&4], &b[&4]);
    eprintln!("final interface: restarted vs uninterrupted {diff:.2e} m (growth moved it {moved:.2e} m)");
    assert!(moved > 1e-7 && first == 0.0);
    assert!(diff <= 1e-10 * moved, "restart changes the interface by {diff:e}");

    // A damaged checkpoint is refused with a clear error and exit code 2.
    let broken = part.join("broken.h5");
    let bytes = std::fs::read(&ck).unwrap();
    std::fs::write(&broken, &bytes[..bytes.len() / 2]).unwrap();
    let o = biofilm(1)
        .arg("run")
        .arg(case("finger-deformable.toml"))
        .arg("-o")
        .arg(part.join("refused"))
        .args(
            with(COARSE_FINGER, &["growth.steps=4"])
                .iter()
                .flat_map(|s| ["--set", s]),
        )
        .arg("--restart")
        .arg(&broken)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    eprintln!("truncated checkpoint: {}", err.trim());
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("broken.h5") && err.contains("checkpoint"), "{err}");
    assert!(!err.contains("panicked"));
    assert!(!part.join("refused").join("summary.json").exists());
}

#[test]
fn one_and_two_ranks_give_the_same_interface_with_repartitioning() {
    let one = out_dir("growth-ranks-1");
    let two = out_dir("growth-ranks-2");
    let sets = with(COARSE_FINGER, &["growth.steps=3", "growth.repartition=\"always\""]);
    run_case(&case("finger-deformable.toml"), 1, &one, &sets);
    let s2 = run_case(&case("finger-deformable.toml"), 2, &two, &sets);
    assert_eq!(num(&s2, "repartitions"), 3.0);
    let (a, b) = (shapes(&one), shapes(&two));
    let moved = shape_difference(&a[&0], &a[&3]);
    let diff = shape_difference(&a[&3], &b[&3]);
    eprintln!("interface after 3 growth steps: 1 vs 2 ranks {diff:.2e} m (growth moved it {moved:.2e} m)");
    assert!(diff <= 1e-8 * moved);
}
