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
    /// 0 in 2D.
    z: f64,
    flux: f64,
    sigma: f64,
    tau: f64,
    speed: f64,
    /// The structure's displacement along x at the end of the inner loop.
    dx: f64,
}

/// interface.csv: the nodes of every growth step, in interface order.
fn shapes(out: &Path) -> BTreeMap<usize, Vec<Node>> {
    let text = std::fs::read_to_string(out.join("interface.csv")).expect("interface.csv written");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (cs, cn, cx, cy, cj, cv) = (col("step"), col("node"), col("x"), col("y"), col("flux"), col("speed"));
    let (csig, ctau, cdx) = (col("normal_stress"), col("shear_stress"), col("dx"));
    let cz = header.iter().position(|h| *h == "z");
    let mut out: BTreeMap<usize, Vec<Node>> = BTreeMap::new();
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        let num = |i: usize| f[i].parse::<f64>().unwrap_or(0.0);
        out.entry(f[cs].parse().unwrap()).or_default().push(Node {
            id: f[cn].parse().unwrap(),
            x: num(cx),
            y: num(cy),
            z: cz.map_or(0.0, num),
            flux: num(cj),
            sigma: num(csig),
            tau: num(ctau),
            speed: num(cv),
            dx: num(cdx),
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
            (n.x - m.x).abs().max((n.y - m.y).abs()).max((n.z - m.z).abs())
        })
        .fold(0.0, f64::max)
}

#[test]
fn uniform_concentration_keeps_the_interface_flat_and_it_rises_uniformly() {
    // growth.dt_bio and growth.k1 of cases/operating-conditions-i.toml.
    const DT_BIO: f64 = 100.0;
    const K1: f64 = 2.5e-5;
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
                let expected = DT_BIO * K1 * n.flux;
                assert!(
                    ((m.y - n.y) - expected).abs() <= 1e-10 * expected,
                    "step {step}: node rises {} instead of Δt_bio K1 J = {expected}",
                    m.y - n.y
                );
                assert!((m.y - n.y - DT_BIO * n.speed).abs() <= 1e-10 * expected);
            }
        }
    }
    let balance = num(&s, "balance_rel_end_of_inner_loops_max");
    eprintln!("mass balance at the end of every inner loop: {balance:.2e} of the largest term");
    assert!(balance <= 1e-8);
    substrate_mass_follows_the_affine_rise(&s, &sh);
}

/// Φ is kept per node while the mesh moves: a flat rise stretches the
/// biofilm by y_new/y_old and compresses the fluid above it (to the top at
/// 10 mm) by (H − y_new)/(H − y_old), so each region's substrate mass
/// scales by exactly that factor.
fn substrate_mass_follows_the_affine_rise(s: &serde_json::Value, sh: &BTreeMap<usize, Vec<Node>>) {
    let records = s["growth_records"].as_array().expect("growth_records");
    let top = 0.01;
    for (k, r) in records.iter().enumerate() {
        let (y_old, y_new) = (heights(&sh[&k]).0, heights(&sh[&(k + 1)]).0);
        let region = |when: &str, name: &str| num(&r[format!("substrate_mass_by_region_{when}")], name);
        let scale_b = region("after", "biofilm") / region("before", "biofilm");
        let scale_f = region("after", "fluid") / region("before", "fluid");
        let (want_b, want_f) = (y_new / y_old, (top - y_new) / (top - y_old));
        eprintln!(
            "step {}: substrate mass {:.6e} -> {:.6e}; biofilm x{scale_b:.9} (rise x{want_b:.9}), fluid x{scale_f:.9} (x{want_f:.9})",
            k + 1,
            num(r, "substrate_mass_before"),
            num(r, "substrate_mass_after")
        );
        assert!(
            (scale_b / want_b - 1.0).abs() <= 1e-9,
            "biofilm mass scales with its height"
        );
        assert!(
            (scale_f / want_f - 1.0).abs() <= 1e-9,
            "fluid mass scales with its height"
        );
        let total = region("after", "biofilm") + region("after", "fluid");
        assert!((num(r, "substrate_mass_after") / total - 1.0).abs() <= 1e-14);
    }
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

fn with(base: &[&'static str], more: &[&'static str]) -> Vec<&'static str> {
    base.iter().chain(more).copied().collect()
}

/// `biofilm run cases/finger-deformable.toml -o OUT --set …` on `ranks`,
/// continued from `restart` if given.
fn finger_run(ranks: usize, out: &Path, sets: &[&str], restart: Option<&Path>) -> std::process::Command {
    let mut c = biofilm(ranks);
    c.arg("run").arg(case("finger-deformable.toml")).arg("-o").arg(out);
    c.args(sets.iter().flat_map(|s| ["--set", s]));
    if let Some(r) = restart {
        c.arg("--restart").arg(r);
    }
    c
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
    // (The restarted run keeps only the newest checkpoints.)
    let bytes = std::fs::read(&ck).unwrap();
    let o = finger_run(2, &part, &with(COARSE_FINGER, &["growth.steps=4"]), Some(&ck))
        .arg("-q")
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
    std::fs::write(&broken, &bytes[..bytes.len() / 2]).unwrap();
    let refused = part.join("refused");
    let o = finger_run(1, &refused, &with(COARSE_FINGER, &["growth.steps=4"]), Some(&broken))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    eprintln!("truncated checkpoint: {}", err.trim());
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("broken.h5") && err.contains("checkpoint"), "{err}");
    assert!(!err.contains("panicked"));
    assert!(!refused.join("summary.json").exists());
}

#[test]
fn a_growth_checkpoint_written_by_rows_continues_on_one_and_on_three_ranks() {
    let full = out_dir("growth-rows-full");
    run_case(
        &case("finger-deformable.toml"),
        2,
        &full,
        &with(COARSE_FINGER, &["growth.steps=3"]),
    );
    let part = out_dir("growth-rows-part");
    run_case(
        &case("finger-deformable.toml"),
        2,
        &part,
        &with(COARSE_FINGER, &["growth.steps=1"]),
    );
    let ck = part.join("checkpoint-g0001.h5");
    let a = shapes(&full);
    let moved = shape_difference(&a[&1], &a[&3]);
    for ranks in [1, 3] {
        let dir = out_dir(&format!("growth-rows-on-{ranks}"));
        let o = finger_run(ranks, &dir, &with(COARSE_FINGER, &["growth.steps=3"]), Some(&ck))
            .arg("-q")
            .output()
            .unwrap();
        assert_success(&o, &format!("the 2-rank checkpoint continued on {ranks} ranks"));
        let b = shapes(&dir);
        let diff = shape_difference(&a[&3], &b[&3]);
        eprintln!("2-rank checkpoint continued on {ranks} ranks: {diff:.2e} m from the uninterrupted run (growth moved Γ {moved:.2e} m after it)");
        assert!(moved > 1e-7 && diff <= 1e-8 * moved);
    }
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

/// Radial change (m) by angle (degrees, 180 = upstream) of the disc's
/// interface between the first and the last shape.
fn radial_change(out: &Path) -> Vec<(f64, f64)> {
    let sh = shapes(out);
    let (first, last) = (&sh[sh.keys().next().unwrap()], &sh[sh.keys().last().unwrap()]);
    let by_id: BTreeMap<usize, &Node> = last.iter().map(|n| (n.id, n)).collect();
    let (xc, yc) = (3e-3, 3e-3);
    let mut out: Vec<(f64, f64)> = first
        .iter()
        .map(|n| {
            let m = by_id[&n.id];
            let r0 = (n.x - xc).hypot(n.y - yc);
            let r1 = (m.x - xc).hypot(m.y - yc);
            ((n.y - yc).atan2(n.x - xc).to_degrees(), r1 - r0)
        })
        .collect();
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    out
}

/// Mean radial change over the nodes within 15° of `angle`.
fn around(change: &[(f64, f64)], angle: f64) -> f64 {
    let near: Vec<f64> = change
        .iter()
        .filter(|(a, _)| {
            let d = (a - angle).rem_euclid(360.0);
            d.min(360.0 - d) <= 15.0
        })
        .map(|c| c.1)
        .collect();
    near.iter().sum::<f64>() / near.len() as f64
}

fn run_disc(k: &str) -> Vec<(f64, f64)> {
    let out = out_dir(&format!("growth-law-{k}"));
    run_case(
        &case(&format!("growth-law-{k}.toml")),
        2,
        &out,
        &[
            "mesh.file=\"meshes/growth-disc-H20.msh\"",
            "growth.steps=2",
            "growth.inner_steps_first=120",
            "growth.inner_steps=20",
        ],
    );
    radial_change(&out)
}

#[test]
fn each_term_of_the_growth_law_shapes_the_disc_as_in_the_paper() {
    // K1: growth all round, most at the front (upstream, 180°).
    let c = run_disc("k1");
    let (front, side, back) = (around(&c, 180.0), around(&c, 90.0), around(&c, 0.0));
    eprintln!("K1: radial change front {front:.3e}, side {side:.3e}, back {back:.3e} m");
    assert!(c.iter().all(|(_, d)| *d > 0.0), "K1 grows everywhere");
    assert!(front > 1.3 * back && front > side);

    // K2: erosion, strongest at the front.
    let c = run_disc("k2");
    let (front, side, back) = (around(&c, 180.0), around(&c, 90.0), around(&c, 0.0));
    eprintln!("K2: radial change front {front:.3e}, side {side:.3e}, back {back:.3e} m");
    assert!(c.iter().all(|(_, d)| *d <= 0.0), "K2 only erodes");
    assert!(
        -front > 3.0 * -back && -front > 3.0 * -side,
        "erosion concentrates at the front"
    );

    // K3: nothing at the front stagnation point, erosion at the sides.
    let c = run_disc("k3");
    let stagnation = c
        .iter()
        .min_by(|a, b| (180.0 - a.0.abs()).total_cmp(&(180.0 - b.0.abs())))
        .unwrap();
    let side = 0.5 * (around(&c, 90.0) + around(&c, -90.0));
    let largest = c.iter().map(|d| d.1.abs()).fold(0.0, f64::max);
    eprintln!(
        "K3: at the front stagnation point ({:.1}°) {:.3e} m, sides {side:.3e} m, largest erosion {largest:.3e} m",
        stagnation.0, stagnation.1
    );
    assert!(
        stagnation.1.abs() <= 0.02 * largest,
        "no motion at the stagnation point"
    );
    assert!(side < -0.5 * largest, "erosion at the sides");
}

#[test]
fn flow_makes_the_shape_asymmetric() {
    let out = out_dir("growth-oc-iii");
    run_case(&case("operating-conditions-iii.toml"), 2, &out, &["growth.steps=2"]);
    let sh = shapes(&out);
    let mut nodes = sh[&2].clone();
    nodes.sort_by(|a, b| a.x.total_cmp(&b.x));
    let rise: Vec<f64> = nodes.iter().map(|n| n.y - 0.002).collect();
    let n = rise.len();
    let peak = rise.iter().cloned().fold(0.0, f64::max);
    let asym = (0..n).map(|i| (rise[i] - rise[n - 1 - i]).abs()).fold(0.0, f64::max) / peak;
    eprintln!(
        "rise upstream end {:.3e}, centre {:.3e}, downstream end {:.3e} m; asymmetry {asym:.3} of the peak",
        rise[0],
        rise[n / 2],
        rise[n - 1]
    );
    assert!(asym > 0.2, "the flow skews the growth");
}

#[test]
fn rigid_and_deformable_fingers_end_differently_and_grow_more_in_width() {
    let mut results = Vec::new();
    for name in ["finger-rigid", "finger-deformable"] {
        let out = out_dir(&format!("growth-{name}"));
        run_case(
            &case(&format!("{name}.toml")),
            2,
            &out,
            &with(COARSE_FINGER, &["growth.steps=3"]),
        );
        let sh = shapes(&out);
        let size = |nodes: &[Node]| {
            let (lo, hi) = nodes.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), n| {
                (lo.min(n.x), hi.max(n.x))
            });
            (hi - lo, heights(nodes).1)
        };
        let ((w0, h0), (w1, h1)) = (size(&sh[&0]), size(&sh[&3]));
        eprintln!("{name}: width {w0:.4e} → {w1:.4e} m, height {h0:.4e} → {h1:.4e} m");
        assert!(
            w1 > w0 && w1 - w0 > h1 - h0,
            "{name}: grows more in width than in height"
        );
        // The deformed configuration: the flow bends the soft finger's top
        // downstream; the rigid one stays put.
        for (step, nodes) in sh.range(..3) {
            let top = nodes.iter().max_by(|a, b| a.y.total_cmp(&b.y)).unwrap();
            let largest = nodes.iter().map(|n| n.dx.abs()).fold(0.0, f64::max);
            eprintln!(
                "{name}, growth step {step}: top node deflected {:.3e} m downstream",
                top.dx
            );
            if name == "finger-rigid" {
                assert_eq!(largest, 0.0, "a rigid finger does not deflect");
            } else {
                assert!(top.dx > 0.0 && top.dx >= 0.5 * largest, "the top bends downstream");
            }
        }
        results.push(sh);
    }
    let moved = shape_difference(&results[0][&0], &results[0][&3]);
    let diff = shape_difference(&results[0][&3], &results[1][&3]);
    eprintln!("final shapes, rigid vs deformable: {diff:.3e} m apart (growth moved the interface {moved:.3e} m)");
    assert!(diff > 0.02 * moved, "deformation changes the growth");
}

/// The finger as the paper solved it, a slab of hexahedra with symmetry
/// faces front and back (cases/finger-3d.toml, one layer of cubes), and as
/// the plane problem: the same continuum problem, and on cubes the same
/// element length, so both grow alike; every node of the slab's two faces
/// ends where the plane finger's node at its place does, to 3 % of how far
/// growth moved the interface (0.75 % measured).
#[test]
fn the_finger_as_a_slab_grows_like_the_plane_finger() {
    let sets = with(COARSE_FINGER, &["growth.steps=3"]);
    let plane = out_dir("growth-finger-plane");
    run_case(&case("finger-deformable.toml"), 2, &plane, &sets);
    let slab = out_dir("growth-finger-slab");
    run_case(&case("finger-3d.toml"), 2, &slab, &with(&sets, &["mesh.z.cells=[1]"]));
    let (p, s) = (shapes(&plane), shapes(&slab));
    let place = |n: &Node| ((n.x * 1e9).round() as i64, (n.y * 1e9).round() as i64);
    let start: BTreeMap<(i64, i64), usize> = p[&0].iter().map(|n| (place(n), n.id)).collect();
    let end = |sh: &BTreeMap<usize, Vec<Node>>, id: usize| {
        let n = sh[&3].iter().find(|n| n.id == id).unwrap();
        (n.x, n.y)
    };
    let moved = shape_difference(&p[&0], &p[&3]);
    assert_eq!(
        s[&0].len(),
        2 * p[&0].len(),
        "the slab's Γ: the plane one's nodes, front and back"
    );
    let mut largest = 0.0f64;
    for n in &s[&0] {
        let ((xs, ys), (xp, yp)) = (end(&s, n.id), end(&p, start[&place(n)]));
        largest = largest.max((xs - xp).abs().max((ys - yp).abs()));
    }
    eprintln!("slab vs plane after 3 growth steps: {largest:.3e} m apart (growth moved Γ {moved:.3e} m)");
    assert!(largest <= 0.03 * moved);
}

/// |sum| of a growth record's substrate balance (end of its inner loop)
/// and its largest term, printed.
fn balance_of(r: &serde_json::Value) -> (f64, f64) {
    let b = &r["balance"];
    let terms = ["mass_change", "inflow", "reaction"].map(|k| b[k].as_f64().unwrap().abs());
    let largest = terms.iter().cloned().fold(0.0, f64::max);
    let sum = b["sum"].as_f64().unwrap().abs();
    eprintln!(
        "growth step {}: change {:.3e}, inflow {:.3e}, reaction {:.3e}, sum {sum:.2e} ({:.2e} of the largest)",
        r["step"],
        terms[0],
        terms[1],
        terms[2],
        sum / largest
    );
    (sum, largest)
}

/// cases/colony-3d.toml on a coarse mesh (40 µm cells, short inner loops):
/// FSI, transport and growth of a 3D colony on 1 and 2 ranks. The substrate
/// balance closes at the end of every inner loop, the colony grows, and
/// the two runs give the same interface; `scripts/plot-growth` draws it.
#[test]
fn a_3d_colony_grows_in_flow_with_its_mass_balance_on_one_and_two_ranks() {
    let sets = [
        "mesh.x.cells=[5, 2, 6]",
        "mesh.y.cells=[3, 3]",
        "mesh.z.cells=[2, 2]",
        "growth.inner_steps_first=24",
        "growth.inner_steps=6",
        "constants.T_RAMP=0.05",
        "growth.steps=3",
        "output.fields=false",
    ];
    let (one, results) = (out_dir("growth-colony-1"), out_dir("growth-colony-2"));
    let two = results.join("colony-3d");
    run_case(&case("colony-3d.toml"), 1, &one, &sets);
    let s2 = run_case(&case("colony-3d.toml"), 2, &two, &sets);
    let steps = s2["growth_records"].as_array().unwrap();
    assert_eq!(steps.len(), 3);
    for r in steps {
        let (sum, largest) = balance_of(r);
        assert!(largest > 0.0 && sum <= 1e-8 * largest);
        assert!(r["fsi_newton_max"].as_f64().unwrap() >= 1.0, "the flow was solved");
    }
    let (a, b) = (shapes(&one), shapes(&two));
    let moved = shape_difference(&a[&0], &a[&3]);
    let diff = shape_difference(&a[&3], &b[&3]);
    eprintln!("colony after 3 growth steps: 1 vs 2 ranks {diff:.2e} m (growth moved Γ {moved:.2e} m)");
    assert!(moved > 0.0 && diff <= 1e-8 * moved);
    assert!(num(&s2, "interface_height_max") > 1e-4, "the colony grows");
    // Its figure: the interface per growth step in three sections.
    let figure = plot_growth(&results).join("colony-3d.png");
    let meta = std::fs::metadata(&figure).expect("colony-3d.png drawn");
    assert!(meta.len() > 10_000, "colony-3d.png is suspiciously small");
}

/// Per growth record of `s`: Γ's node count, the bytes gathered at rank 0
/// for the interface and the bytes each rank received for whole-mesh
/// arrays.
fn gathered(s: &serde_json::Value) -> Vec<[f64; 3]> {
    s["growth_records"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let g = &r["gathered"];
            [
                "interface_nodes",
                "interface_bytes_gathered_at_rank_0",
                "whole_mesh_bytes_per_rank",
            ]
            .map(|k| num(g, k))
        })
        .collect()
}

#[test]
fn the_growth_step_gathers_only_the_interface_at_rank_0() {
    // The coarse colony, then with the fluid away from the colony refined
    // (the cells up- and downstream and above it): Γ is the same.
    let base = [
        "mesh.z.cells=[2, 2]",
        "growth.inner_steps_first=6",
        "growth.inner_steps=3",
        "constants.T_RAMP=0.05",
        "growth.steps=2",
        "output.fields=false",
    ];
    let run = |name: &str, x: &'static str, y: &'static str| {
        let sets: Vec<&str> = base.iter().copied().chain([x, y]).collect();
        gathered(&run_case(&case("colony-3d.toml"), 2, &out_dir(name), &sets))
    };
    let coarse = run("growth-gather-coarse", "mesh.x.cells=[5, 2, 6]", "mesh.y.cells=[3, 3]");
    let fine = run("growth-gather-fine", "mesh.x.cells=[15, 2, 18]", "mesh.y.cells=[3, 9]");
    for (c, f) in coarse.iter().zip(&fine) {
        eprintln!(
            "growth step: Γ {} nodes, {} bytes gathered at rank 0 for it, {} per rank for whole-mesh arrays / refined away from Γ: {} nodes, {} bytes, {}",
            c[0], c[1], c[2], f[0], f[1], f[2]
        );
        assert!(c[0] > 0.0 && c[0] == f[0], "the same interface");
        // Faces, node data and answers of both rounds: a few hundred bytes
        // per Γ node, whatever the mesh around it.
        assert!(c[1] > 0.0 && c[1] <= 400.0 * c[0], "{} bytes for {} nodes", c[1], c[0]);
        assert_eq!(c[1], f[1], "the interface's bytes do not grow with the mesh");
        // The state stays distributed, the checkpoint written by rows: no
        // whole-mesh array is made.
        assert_eq!((c[2], f[2]), (0.0, 0.0));
    }
}

#[test]
fn mass_is_conserved_at_the_end_of_every_inner_loop_in_3d() {
    let out = out_dir("growth-mass-conservation");
    let s = run_case(&case("mass-conservation-growth.toml"), 2, &out, &["growth.steps=3"]);
    let steps = s["growth_records"].as_array().unwrap();
    assert_eq!(steps.len(), 3);
    for r in steps {
        let (sum, largest) = balance_of(r);
        assert!(sum <= 1e-8 * largest);
    }
    // The layer rises and stays flat (3D hexahedra, 2 ranks).
    let span = num(&s, "interface_height_span");
    let rise = num(&s, "interface_height_max") - 0.002;
    eprintln!("layer rise {rise:.4e} m, height span {span:.2e} m");
    assert!(rise > 0.0 && span <= 1e-8 * rise);
}

/// The rank processes of a `mpirun` job (its children).
fn children(pid: u32) -> Vec<u32> {
    let o = std::process::Command::new("pgrep")
        .arg("-P")
        .arg(pid.to_string())
        .output()
        .unwrap();
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter_map(|l| l.trim().parse().ok())
        .collect()
}

#[test]
fn sigterm_mid_inner_loop_leaves_a_checkpoint_to_restart_from() {
    let sets = with(COARSE_FINGER, &["growth.steps=3", "growth.inner_steps=40"]);
    let full = out_dir("growth-signal-full");
    run_case(&case("finger-deformable.toml"), 2, &full, &sets);

    let part = out_dir("growth-signal-part");
    let child = finger_run(2, &part, &sets, None)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Into the second inner loop (40 steps), then SIGTERM to every rank,
    // as a batch system does before the kill.
    wait_until(300, "growth step 1 never finished", || {
        part.join("checkpoint-g0001.h5").exists()
    });
    std::thread::sleep(std::time::Duration::from_millis(300));
    let ranks = children(child.id());
    assert_eq!(ranks.len(), 2, "two rank processes under mpirun");
    for r in &ranks {
        unsafe { libc::kill(*r as i32, libc::SIGTERM) };
    }
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        o.status.code(),
        Some(75),
        "the documented exit code after a checkpoint: {err}"
    );
    let line = err
        .lines()
        .find(|l| l.contains("stop requested"))
        .expect("a stop message");
    eprintln!("{line}");
    let ck = line.rsplit("--restart ").next().unwrap().trim().to_string();
    assert!(ck.contains("-i0"), "stopped inside the inner loop: {ck}");
    assert!(!std::fs::read_dir(&part)
        .unwrap()
        .any(|e| e.unwrap().file_name().to_string_lossy().ends_with(".tmp")));

    let o = finger_run(2, &part, &sets, Some(Path::new(&ck)))
        .arg("-q")
        .output()
        .unwrap();
    assert_success(&o, "restart from the signal checkpoint");
    let (a, b) = (shapes(&full), shapes(&part));
    let moved = shape_difference(&a[&0], &a[&3]);
    let diff = shape_difference(&a[&3], &b[&3]);
    eprintln!("final interface: stopped by SIGTERM and restarted vs uninterrupted {diff:.2e} m (growth {moved:.2e} m)");
    assert!(diff <= 1e-10 * moved);
}

#[test]
fn growth_the_mesh_cannot_follow_stops_with_a_clear_message() {
    // K1 800× too large: the layer would rise some 14 mm, through the whole
    // fluid (8 mm), in the first growth step, which no sub-stepping can
    // make valid.
    let out = out_dir("growth-too-fast");
    let sets = ["growth.k1=2e-2", "growth.steps=2", "growth.max_splits=2"];
    let run = run_command(&case("operating-conditions-i.toml"), 1, &out, false, &sets);
    let err = stderr_of_exit(run, 3, "growth the mesh cannot follow");
    let line = err.lines().find(|l| l.starts_with("error")).unwrap_or_default();
    eprintln!("{line}");
    assert!(err.contains("splitting into 2 sub-steps") && err.contains("splitting into 4 sub-steps"));
    assert!(
        line.contains("growth step 1") && line.contains("cannot follow") && line.contains("initial mesh"),
        "{line}"
    );
    assert!(!err.contains("panicked"));
    assert!(!out.join("summary.json").exists() && !out.join("checkpoint-g0001.h5").exists());
}

/// One growth step of the coarse rigid finger (steady flow after 24 fast
/// steps): interface.csv's step-0 nodes, by position in nm.
fn rigid_finger_step(name: &str, sets: &[&str]) -> BTreeMap<(i64, i64), Node> {
    let out = out_dir(name);
    let base = [
        "mesh.y.cells=[10, 10]",
        "growth.steps=1",
        "growth.inner_steps_first=24",
        "constants.T_RAMP=0.05",
    ];
    let all: Vec<&str> = base.iter().chain(sets).copied().collect();
    run_case(&case("finger-rigid.toml"), 2, &out, &all);
    let nm = |x: f64| (x * 1e9).round() as i64;
    shapes(&out)[&0]
        .iter()
        .map(|n| ((nm(n.x), nm(n.y)), n.clone()))
        .collect()
}

#[test]
fn nodal_forces_are_tractions_times_the_surface_a_node_carries() {
    let cells = "mesh.x.cells=[10, 4, 18]";
    let traction = rigid_finger_step("growth-measure-traction", &[cells]);
    let depth = 2e-5;
    let nodal = rigid_finger_step(
        "growth-measure-nodal",
        &[cells, "growth.stress_measure=\"nodal-force\"", "growth.depth=2e-5"],
    );
    // Interior nodes of the finger's flat faces carry h = 10 µm (both
    // faces have 10 µm cells here) times the slab depth.
    let (x0, x1, top) = (200_000, 240_000, 100_000);
    let interior = |&(x, y): &(i64, i64)| (y > 0 && y < top && (x == x0 || x == x1)) || (y == top && x > x0 && x < x1);
    let surface = 1e-5 * depth;
    let scale = traction.values().map(|n| n.sigma.abs().max(n.tau)).fold(0.0, f64::max);
    let mut checked = 0;
    for (at, t) in traction.iter().filter(|(at, _)| interior(at)) {
        let n = &nodal[at];
        for (what, a, b) in [("σ", t.sigma, n.sigma), ("τ", t.tau, n.tau)] {
            assert!(
                (b / surface - a).abs() <= 1e-9 * scale,
                "{what} at {at:?}: nodal force {b:e} N is not traction {a:e} Pa × {surface:e} m²"
            );
        }
        checked += 1;
    }
    assert_eq!(checked, 9 + 9 + 3, "the interior nodes of the three faces");
}

/// Largest difference of the growth speed at the same positions, over the
/// largest speed.
fn speed_difference(a: &BTreeMap<(i64, i64), Node>, b: &BTreeMap<(i64, i64), Node>) -> f64 {
    let largest = a.values().map(|n| n.speed.abs()).fold(0.0, f64::max);
    a.iter()
        .map(|(at, n)| (n.speed - b[at].speed).abs())
        .fold(0.0, f64::max)
        / largest
}

#[test]
fn a_reference_pressure_makes_normal_stress_erosion_independent_of_the_outlet() {
    let k2_only = ["growth.k1=0", "growth.k3=0"];
    let short = [
        "mesh.x.points=[0.0, 0.2e-3, 0.24e-3, 0.6e-3]",
        "mesh.x.cells=[10, 4, 18]",
    ];
    let long = [
        "mesh.x.points=[0.0, 0.2e-3, 0.24e-3, 0.9e-3]",
        "mesh.x.cells=[10, 4, 33]",
    ];
    let run = |name: &str, outlet: &[&'static str], reference: &'static str| {
        let sets: Vec<&str> = k2_only.iter().chain(outlet).copied().chain([reference]).collect();
        rigid_finger_step(name, &sets)
    };
    let mean = "growth.reference_pressure=\"interface-mean\"";
    let with_reference = speed_difference(
        &run("growth-pref-short", &short, mean),
        &run("growth-pref-long", &long, mean),
    );
    let level = "growth.reference_pressure=0.0";
    let on_outflow_level = speed_difference(
        &run("growth-plevel-short", &short, level),
        &run("growth-plevel-long", &long, level),
    );
    eprintln!("K2 erosion, outlet 0.6 → 0.9 mm: changes by {with_reference:.2e} (interface-mean reference), {on_outflow_level:.2e} (outflow level)");
    assert!(
        with_reference < 0.01,
        "measured from the interface mean, σ does not see the outlet"
    );
    // The contrast: on the outflow's pressure scale σ follows the outlet.
    assert!(
        on_outflow_level > 0.05,
        "the absolute pressure level moves with the outlet"
    );
}

#[test]
fn the_mean_over_the_inner_loop_leaves_out_its_start() {
    let cells = "mesh.x.cells=[10, 4, 18]";
    let last = rigid_finger_step("growth-average-last", &[cells]);
    let run = |name: &str, skip: Option<&'static str>| {
        let mut sets = vec![cells, "growth.inner_steps=24", "growth.average=\"mean\""];
        sets.extend(skip);
        rigid_finger_step(name, &sets)
    };
    // Averaged over the last of the 24 steps only, the mean is that step.
    let only_last = run("growth-average-mean-23", Some("growth.mean_skip=23"));
    assert!(
        speed_difference(&only_last, &last) <= 1e-12,
        "the mean of one step is that step"
    );
    let whole = run("growth-average-mean-0", Some("growth.mean_skip=0"));
    let second_half = run("growth-average-mean-default", None);
    let (with_start, without) = (speed_difference(&whole, &last), speed_difference(&second_half, &last));
    eprintln!("mean of the inner loop against its last step: whole loop {with_start:.3e}, second half (default) {without:.3e}");
    // The inflow ramps up over the first 10 steps: in the mean of the whole
    // loop it weighs; the default window starts after it.
    assert!(with_start > 0.05, "the start-up is part of the whole-loop mean");
    assert!(without < 0.2 * with_start, "the default mean leaves the start-up out");
}

/// `scripts/plot-growth` on coarse runs of the mass-conservation cube, the
/// operating conditions and the deformable finger: every figure of those
/// examples is drawn, with the concentration fields the runs wrote.
#[test]
fn plot_growth_draws_the_example_figures_from_coarse_runs() {
    let results = out_dir("growth-plots");
    let runs: [(&str, Vec<&str>); 5] = [
        ("mass-conservation-growth", vec!["growth.steps=2"]),
        ("operating-conditions-i", vec!["growth.steps=2"]),
        ("operating-conditions-ii", vec!["growth.steps=2"]),
        (
            "operating-conditions-iii",
            vec!["growth.steps=2", "growth.inner_steps_first=30"],
        ),
        (
            "finger-deformable",
            with(COARSE_FINGER, &["growth.steps=2", "output.fields=true"]),
        ),
    ];
    for (name, sets) in &runs {
        run_case(&case(&format!("{name}.toml")), 2, &results.join(name), sets);
    }
    let figs = plot_growth(&results);
    for f in [
        "mass-conservation-growth.png",
        "fig4-concentration.png",
        "fig5-profiles.png",
        "fig6a-mass-balance-growth.png",
        "operating-conditions.png",
        "operating-conditions-rise.png",
        "finger.png",
        "finger-deflection.png",
    ] {
        let meta = std::fs::metadata(figs.join(f)).unwrap_or_else(|_| panic!("{f} not drawn"));
        assert!(meta.len() > 10_000, "{f} is suspiciously small");
    }
    // A damaged result is refused with a message, not drawn.
    let broken = results.join("broken");
    std::fs::create_dir_all(&broken).unwrap();
    std::fs::write(broken.join("interface.csv"), "step,x\n0,oops\n").unwrap();
    let o = std::process::Command::new(root().join("scripts/plot-growth"))
        .arg(&broken)
        .arg("-o")
        .arg(results.join("broken.png"))
        .output()
        .unwrap();
    assert!(!o.status.success(), "a damaged interface.csv must not plot");
    assert!(!results.join("broken.png").exists());
}

/// The coarse streamer (the Turek–Hron FSI2 filament on the H = 0.016
/// mesh): the inner loop runs until two periods of the lift agree, growth
/// uses J, σ, τ averaged over exactly those periods, and that average is
/// not what the last instant of the flapping would give.
#[test]
fn a_flapping_streamer_grows_from_its_period_average() {
    // Under results/streamer, where scripts/plot-growth looks for it.
    let out = out_dir("growth-streamer/streamer");
    let s = run_case(
        &case("streamer.toml"),
        2,
        &out,
        &[
            "mesh.file=\"meshes/turek-hron-fsi-H16.msh\"",
            "growth.steps=1",
            "growth.inner_steps_first=1600",
            "fsi.periods=2",
            "growth.period_tolerance=0.1",
        ],
    );
    let r = &s["growth_records"][0];
    let a = &r["averaging"];
    eprintln!(
        "streamer: {a}; speeds {:.3e}..{:.3e} (last step {:.3e}..{:.3e}), largest difference {:.3e}",
        num(r, "speed_min"),
        num(r, "speed_max"),
        num(r, "speed_last_step_min"),
        num(r, "speed_last_step_max"),
        num(r, "speed_difference_to_last_step")
    );
    assert_eq!(a["kind"], "periods", "growth is driven by the period average");
    // Turek & Hron (2006), FSI2: the filament flaps at 2.0 Hz (u_y(A), lift).
    let f = num(a, "frequency");
    assert!((f - 2.0).abs() <= 0.05 * 2.0, "detected frequency {f} Hz");
    let variation = num(a, "variation");
    assert!(
        variation <= 0.1,
        "the inner loop stops once the periods agree: {variation}"
    );
    // The window is the last two periods, after the start-up (the inlet's
    // transverse kick ends at t = 2 s, step 400).
    let (first, last) = (num(a, "first_step"), num(a, "last_step"));
    let dt = 0.005;
    let span = (last - first + 1.0) * dt;
    assert!((span * f - 2.0).abs() < 0.05, "window of {span} s is not two periods");
    let steps = num(r, "inner_steps");
    assert!(
        first * dt > 2.0 && steps - last <= 1.0,
        "window {first}..{last} of {steps} steps"
    );
    // monitored.csv holds the lift of every inner step.
    let monitored = std::fs::read_to_string(out.join("growth-0000/monitored.csv")).unwrap();
    assert_eq!(
        monitored.lines().count() as f64,
        steps + 1.0,
        "header and one row per step"
    );
    // Averaged over the periods, growth differs from the last instant's.
    let (largest, difference) = (
        num(r, "speed_max").abs().max(num(r, "speed_min").abs()),
        num(r, "speed_difference_to_last_step"),
    );
    assert!(
        difference > 0.05 * largest,
        "period average vs last step: {difference:e} of {largest:e}"
    );
    assert!(num(r, "balance_rel") <= 1e-8);
    // The figure: the lift with the averaged periods, and the shapes.
    let figs = plot_growth(out.parent().unwrap());
    let meta = std::fs::metadata(figs.join("streamer.png")).expect("streamer.png drawn");
    assert!(meta.len() > 10_000, "streamer.png is suspiciously small");
}
