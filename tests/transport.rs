//! Substrate transport: the kinetics benchmarks of Fig. 3 against
//! their exact solutions, θ-scheme time orders, the mass balance of the
//! fluid–biofilm cube on 1 and 2 ranks, ALE manufactured solution with Monod
//! kinetics, and geometric conservation on a moving mesh.

mod common;
use common::*;
use std::path::Path;

fn read_csv(path: &std::path::Path) -> Vec<std::collections::HashMap<String, f64>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(str::to_owned).collect();
    lines
        .map(|l| {
            header
                .iter()
                .cloned()
                .zip(l.split(',').map(|v| v.parse::<f64>().unwrap()))
                .collect()
        })
        .collect()
}

#[test]
fn kinetics_benchmarks_match_the_exact_solutions() {
    for name in ["kinetics-batch.toml", "kinetics-column.toml"] {
        let (_, s) = run_fresh(&format!("kin-{name}"), name, 1, &[]);
        // At most twice the errors of these meshes and steps.
        let bounds = if name.contains("batch") {
            [3.0e-6, 9.5e-4, 1.39e-4]
        } else {
            [6.0e-7, 2.0e-6, 3.4e-7]
        };
        for (kin, bound) in ["zero", "first", "monod"].into_iter().zip(bounds) {
            let e = num(&s, &format!("max_rel_error_{kin}"));
            eprintln!("{name} {kin}: max relative error {e:.3e}");
            assert!(e < bound, "{name} {kin}: {e} (bound {bound:e})");
            assert!(e > 0.0);
        }
        let balance = num(&s, "mass_balance_max_rel");
        eprintln!(
            "{name}: mass balance {balance:.3e}, Newton max {}",
            num(&s, "newton_iterations_max")
        );
        assert!(balance < 1e-10, "{name}: balance {balance}");
        // Monod: ≤ 5 Newton iterations per step to 1e-12 relative.
        assert!(num(&s["runs"]["monod"], "newton_iterations_max") <= 5.0);
    }
}

#[test]
fn theta_scheme_orders_on_the_monod_batch() {
    // At most twice the deviations of the fitted orders (2.26e-3, 3.8e-6).
    for (theta, expected, slack) in [(0.66, 1.0, 0.0045), (0.5, 2.0, 7e-6)] {
        let order = time_order(
            "kin-theta",
            "kinetics-batch.toml",
            theta,
            &[3456.0, 1728.0, 864.0],
            &["time.t_end=259200.0", "verification.sweep=[\"monod\"]"],
            "max_rel_error_monod",
        );
        assert!((order - expected).abs() < slack, "theta {theta}: order {order}");
    }
}

const COARSE_CUBE: [&str; 4] = [
    "mesh.x={points=[0.0,0.01],cells=[4]}",
    "mesh.y={points=[0.0,0.002,0.01],cells=[2,4]}",
    "mesh.z={points=[0.0,0.01],cells=[4]}",
    "time.t_end=2000.0",
];

#[test]
fn mass_is_conserved_at_every_step_on_one_and_two_ranks() {
    let mut fields = vec![];
    for ranks in [1, 2] {
        let out = out_dir(&format!("mass-cube-{ranks}"));
        let s = run_case(&case("mass-conservation.toml"), ranks, &out, &COARSE_CUBE);
        assert_eq!(num(&s, "ranks"), ranks as f64);
        let rows = read_csv(&out.join("timeseries.csv"));
        assert_eq!(rows.len(), 10);
        for r in &rows {
            let terms = [r["mass_change"], r["inflow"], r["reaction"]];
            let largest = terms.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(largest > 0.0);
            let rel = r["balance_sum"].abs() / largest;
            assert!(rel <= 1e-10, "step {}: balance {rel:e}", r["step"]);
            // The Dirichlet inflows add up to the boundary term (no other boundary flux here).
            assert!((r["inflow_top"] + r["inflow_bottom"] - r["inflow"]).abs() <= 1e-12 * largest);
            assert!(r["newton_iterations"] <= 5.0);
        }
        eprintln!(
            "{ranks} rank(s): worst per-step balance {:.3e}",
            num(&s, "mass_balance_max_rel_per_step")
        );
        // Flux through Γ from the biofilm-side residual: the fluid (no uptake)
        // changes by what enters on top minus what leaves into the biofilm.
        for w in rows.windows(2) {
            let d_fluid = w[1]["mass_fluid"] - w[0]["mass_fluid"];
            let expected = w[1]["inflow_top"] - w[1]["interface_inflow"];
            assert!(w[1]["interface_inflow"] > 0.0, "substrate flows into the biofilm");
            assert!(
                (d_fluid - expected).abs() <= 1e-9 * w[1]["interface_inflow"],
                "{d_fluid:e} vs {expected:e}"
            );
        }
        // A flat layer: the flux density J is the same at every interface node.
        let j = read_field(&out, "interface_flux");
        let is_on = |i: usize| (j.coords[3 * i + 1] - 0.002).abs() < 1e-12;
        let on: Vec<f64> = (0..j.values.len()).filter(|&i| is_on(i)).map(|i| j.values[i]).collect();
        let off_max = (0..j.values.len())
            .filter(|&i| !is_on(i))
            .fold(0.0f64, |m, i| m.max(j.values[i].abs()));
        let (lo, hi) = on
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(a, b), &v| (a.min(v), b.max(v)));
        eprintln!(
            "{ranks} rank(s): interface J in [{lo:.6e}, {hi:.6e}] mol/m2/s over {} nodes",
            on.len()
        );
        assert_eq!(on.len(), 25);
        assert!(lo > 0.0 && (hi - lo) <= 1e-8 * hi, "J not uniform: {lo} .. {hi}");
        assert_eq!(off_max, 0.0);
        // Uptake happens in the biofilm only, so there is substrate loss.
        assert!(rows.iter().all(|r| r["reaction"] > 0.0));
        fields.push(read_field(&out, "phi"));
    }
    let d = rel_diff(&fields[0].values, &fields[1].values);
    eprintln!("mass cube: 1 vs 2 ranks max relative difference {d:.3e}");
    assert!(d < 1e-10, "1 vs 2 ranks differ by {d}");
}

#[test]
fn ale_monod_manufactured_solution_converges_at_order_2() {
    let (mut h, mut l2) = (vec![], vec![]);
    for r in 0..3u32 {
        let dt = 0.025 / 2f64.powi(r as i32);
        let ranks = if r == 2 { 2 } else { 1 };
        let (refine, dt) = (format!("mesh.refine={r}"), format!("time.dt={dt}"));
        let name = format!("ale-mms-{r}");
        let (_, s) = run_fresh(&name, "mms-transport-ale.toml", ranks, &[&refine, &dt]);
        h.push(0.5f64.powi(r as i32));
        l2.push(num(&s, "l2_error"));
        assert!(num(&s, "newton_iterations_max") <= 5.0);
    }
    assert_order_at_least(&h, &l2, 1.9, "ALE MMS: L2");
}

#[test]
fn uniform_field_stays_uniform_on_a_moving_mesh() {
    let (out, s) = run_fresh(
        "gcl",
        "mms-transport-ale.toml",
        2,
        &[
            "materials.domain.kinetics=\"none\"",
            "materials.domain.source=\"0\"",
            "initial.value=\"1\"",
            "boundary=[]",
            "verification.exact=\"1\"",
            "time.theta=0.66",
        ],
    );
    let dev = (num(&s, "u_min") - 1.0).abs().max((num(&s, "u_max") - 1.0).abs());
    eprintln!("GCL: max deviation from 1: {dev:.3e}");
    assert!(dev <= 1e-12, "uniform field drifted by {dev}");
    // The mesh did move: geometry was written for every output step.
    let f = biofilm::io::hdf5::H5File::open(&out.join("fields.h5")).unwrap();
    let (_, g0) = f.read_f64("/mesh/geometry/0").unwrap();
    let (_, g2) = f.read_f64("/mesh/geometry/2").unwrap();
    let moved = g0.iter().zip(&g2).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(moved > 1e-3, "mesh did not move ({moved})");
}

#[test]
fn plot_command_draws_the_figures() {
    let results = out_dir("plots");
    let figs = results.join("figures");
    let o = std::process::Command::new(root().join("scripts/plot-transport"))
        .arg("--rerun")
        .arg("--results")
        .arg(&results)
        .arg("--out")
        .arg(&figs)
        .output()
        .unwrap();
    assert_success(&o, "scripts/plot-transport");
    for f in ["fig3a-batch.png", "fig3b-column.png", "fig6b-mass-balance.png"] {
        let meta = std::fs::metadata(figs.join(f)).unwrap_or_else(|_| panic!("{f} not drawn"));
        assert!(meta.len() > 10_000, "{f} is suspiciously small");
    }
}

/// The full case (its default resolution, 50 steps) on 1 and 2 ranks.
#[test]
fn mass_conservation_case_balances_at_every_step() {
    for ranks in [1, 2] {
        let name = format!("mass-cube-full-{ranks}");
        let (_, s) = run_fresh(&name, "mass-conservation.toml", ranks, &["output.fields=false"]);
        let what = format!("mass-conservation.toml on {ranks} rank(s): worst per-step |sum|/largest term");
        at_most(&s, "mass_balance_max_rel_per_step", 1e-10, &what);
        assert!(num(&s, "newton_iterations_max") <= 5.0);
    }
}

/// Table I's uptake rate, consumed within ~14 µm of Γ, on the case's
/// resolving mesh, on 2 ranks: the balance closes at every step, Newton
/// converges, and the flux into the biofilm is mesh-converged (the layer
/// with 10 cells instead of 25 changes it by less than 1e-4).
#[test]
fn mass_balance_closes_at_the_papers_uptake_rate() {
    let (out, s) = run_fresh(
        "mass-cube-table1",
        "mass-conservation-table1.toml",
        2,
        &["output.fields=false"],
    );
    // What is left of the balance is the summed residual at Newton's stop
    // (rtol 1e-12 of each step's first residual, which the fast uptake of
    // the first steps makes large): 1.3e-10 here; the fast-loop target is 1e-8.
    at_most(
        &s,
        "mass_balance_max_rel_per_step",
        1e-8,
        "mass-conservation-table1.toml: worst per-step balance",
    );
    assert!(num(&s, "newton_iterations_max") <= 8.0);
    let coarse_out = out_dir("mass-cube-table1-coarse");
    run_case(
        &case("mass-conservation-table1.toml"),
        2,
        &coarse_out,
        &["output.fields=false", "mesh.y.cells=[4, 10, 8]"],
    );
    let last = |dir: &Path| read_csv(&dir.join("timeseries.csv")).last().expect("steps")["interface_inflow"];
    let (fine, coarse) = (last(&out), last(&coarse_out));
    let change = (fine - coarse).abs() / fine;
    eprintln!("flux into the biofilm: {fine:.9e} (25 cells), {coarse:.9e} (10 cells): {change:.2e}");
    assert!(fine > 0.0 && change < 1e-4, "the uptake layer is resolved");
}

/// The balance also closes with Neumann and Robin boundaries (their inflow
/// comes from the data, the Dirichlet inflow from the residual), on 2 ranks.
#[test]
fn mass_balance_closes_with_natural_boundaries() {
    let (out, s) = run_fresh(
        "balance-natural",
        "heat-transient-2d.toml",
        2,
        &[
            "boundary=[{tags=[\"left\",\"right\"],type=\"dirichlet\",value=\"exp(-t)*sin(pi*x)*sin(pi*y) + x\"},\
{tags=[\"bottom\"],type=\"neumann\",value=\"0.1*exp(-t)*pi*sin(pi*x)\"},\
{tags=[\"top\"],type=\"robin\",coefficient=2.0,value=\"x\"}]",
            "output.fields=false",
        ],
    );
    at_most(
        &s,
        "mass_balance_max_rel_per_step",
        1e-10,
        "natural boundaries: worst per-step balance",
    );
    let rows = read_csv(&out.join("timeseries.csv"));
    assert!(rows.iter().all(|r| r["inflow_bottom"] != 0.0 && r["inflow_top"] != 0.0));
}
