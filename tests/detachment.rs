//! Detachment on the coarse deformable finger: threshold erosion adds its
//! speed exactly where a strength is exceeded, and a prescribed overload
//! of the attachment sloughs the whole finger (a known piece).

mod common;
use common::*;
use std::collections::BTreeMap;
use std::path::Path;

const COARSE_FINGER: &[&str] = &[
    "mesh.x.cells=[10, 4, 18]",
    "mesh.y.cells=[10, 10]",
    "growth.inner_steps_first=24",
    "growth.inner_steps=6",
    "constants.T_RAMP=0.05",
    "growth.smoothing=0",
];

fn run(name: &str, more: &[String]) -> (std::path::PathBuf, serde_json::Value) {
    let out = out_dir(name);
    let sets: Vec<&str> = COARSE_FINGER
        .iter()
        .copied()
        .chain(more.iter().map(String::as_str))
        .collect();
    let s = run_case(&case("finger-deformable.toml"), 2, &out, &sets);
    (out, s)
}

/// interface.csv of growth step `step`: (τ, speed) by node.
fn speeds(out: &Path, step: usize) -> BTreeMap<usize, (f64, f64)> {
    let text = std::fs::read_to_string(out.join("interface.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (cs, cn, ct, cv) = (col("step"), col("node"), col("shear_stress"), col("speed"));
    lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|f| f[cs].parse::<usize>().unwrap() == step)
        .map(|f| (f[cn].parse().unwrap(), (f[ct].parse().unwrap(), f[cv].parse().unwrap())))
        .collect()
}

#[test]
fn threshold_erosion_adds_its_speed_where_the_shear_strength_is_exceeded() {
    let (plain, _) = run("detach-erosion-plain", &["growth.steps=1".into()]);
    let base = speeds(&plain, 0);
    let taus: Vec<f64> = base.values().map(|v| v.0.abs()).collect();
    let mut strength = 0.2 * taus.iter().cloned().fold(0.0, f64::max);
    // Away from every node's τ, so that solver noise cannot move a node across it.
    while taus.iter().any(|t| (t - strength).abs() <= 1e-6 * strength) {
        strength *= 1.01;
    }
    let erosion = 1e-12;
    let (eroded, _) = run(
        "detach-erosion",
        &[
            "growth.steps=1".into(),
            format!("detachment.shear_strength={strength:e}"),
            format!("detachment.erosion_speed={erosion:e}"),
        ],
    );
    let with = speeds(&eroded, 0);
    let (mut hit, mut spared) = (0, 0);
    // The two runs' inner loops agree to the solver tolerance (Newton 1e-8
    // relative), not bit for bit (reductions on 2 ranks).
    let largest = base.values().map(|v| v.1.abs()).fold(0.0, f64::max);
    for (n, (tau, v)) in &base {
        let (tau2, v2) = with[n];
        assert!(
            (tau - tau2).abs() <= 1e-8 * tau.abs().max(1e-30),
            "node {n}: τ {tau:e} vs {tau2:e}"
        );
        let eroded = tau.abs() > strength;
        let expected = if eroded { v - erosion } else { *v };
        if eroded {
            hit += 1;
        } else {
            spared += 1;
        }
        assert!(
            (v2 - expected).abs() <= 1e-8 * largest + 1e-9 * erosion,
            "node {n}: {v2:e} vs {expected:e}"
        );
    }
    eprintln!("threshold erosion at {strength:.3e} Pa: {hit} nodes eroded, {spared} not");
    assert!(hit > 0 && spared > 0);
}

#[test]
fn an_overloaded_attachment_sloughs_the_whole_finger() {
    let sub = "detachment.substratum=[\"bottom\"]".to_string();
    let (_, held) = run(
        "detach-held",
        &[
            "growth.steps=1".into(),
            sub.clone(),
            "detachment.attachment_strength=1e9".into(),
        ],
    );
    assert_eq!(num(&held, "detachments"), 0.0);
    let traction = num(&held["growth_records"][0], "attachment_traction_max");
    eprintln!("mean traction on the finger's attachment after the first inner loop: {traction:.4e} Pa");
    assert!(traction > 0.0);
    // Twice that strength holds; half of it does not.
    let (_, strong) = run(
        "detach-strong",
        &[
            "growth.steps=1".into(),
            sub.clone(),
            format!("detachment.attachment_strength={:e}", 2.0 * traction),
        ],
    );
    assert_eq!(num(&strong, "detachments"), 0.0);
    // Under results/finger-slough, where scripts/plot-growth looks for it.
    let (weak_dir, weak) = run(
        "detach/finger-slough",
        &[
            "growth.steps=3".into(),
            sub,
            format!("detachment.attachment_strength={:e}", 0.5 * traction),
        ],
    );
    assert_eq!(num(&weak, "detachments"), 1.0);
    let r = &weak["detachment_records"][0];
    eprintln!("sloughed: {r}");
    // The whole finger: 40 × 100 µm (per unit depth), grown for one day.
    let volume = num(r, "volume");
    within(volume, 40e-6 * 100e-6, 0.05, "detached area");
    assert_eq!(num(r, "biofilm_volume_left"), 0.0);
    assert!(num(r, "substrate") > 0.0);
    // No biofilm is left, so the run ends after that growth step.
    assert_eq!(num(&weak, "growth_steps"), 1.0);
    assert_eq!(weak["all_detached"], true);
    // Its checkpoint holds the changed regions: a restart from it finds no
    // biofilm and reports the detachment before it.
    let ck = weak_dir.join("checkpoint-g0001.h5");
    let sets: Vec<String> = COARSE_FINGER
        .iter()
        .map(|s| s.to_string())
        .chain([
            "growth.steps=3".into(),
            "detachment.substratum=[\"bottom\"]".into(),
            format!("detachment.attachment_strength={:e}", 0.5 * traction),
        ])
        .collect();
    let sets: Vec<&str> = sets.iter().map(String::as_str).collect();
    let o = run_command(&case("finger-deformable.toml"), 2, &weak_dir, true, &sets)
        .arg("--restart")
        .arg(&ck)
        .output()
        .unwrap();
    assert_success(&o, "restart after the finger sloughed");
    let again = read_summary(&weak_dir);
    assert_eq!(num(&again, "detachments"), 1.0);
    assert_eq!(again["all_detached"], true);
    // The figure: shapes until it sloughs, tractions against the strength.
    let figs = plot_growth(weak_dir.parent().unwrap());
    assert!(figs.join("finger-slough.png").exists());
}
