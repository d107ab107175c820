//! `biofilm run` for FSI cases, steady or transient: forces on the body,
//! structure displacements at probes, interface stresses, and the periodic
//! state of every monitored quantity that settles into periods.

use super::restart::{self, Resume};
use super::runner::{Advance, Inputs, Plan, Problem, COMMON_COLUMNS};
use super::summary::Results;
use crate::coupling::fsi::{Fsi, FsiSnapshot, JacobianInputs, StepReport};
use crate::error::Result;
use crate::info;
use crate::io::checkpoint::Record;
use crate::io::{FieldWriter, TimeSeries};
use crate::physics::growth::StressMeasure;

const COMPONENTS: [&str; 3] = ["ux", "uy", "uz"];

/// The FSI counters of each step, after the common columns; the columns
/// after them (forces, probes) are analysed for periodicity.
const COUNTERS: [&str; 6] = [
    "step_cuts",
    "factorisations",
    "jacobians",
    "residual_seconds",
    "jacobian_seconds",
    "solve_seconds",
];

/// An FSI run: the monolithic solver and its own totals.
pub(super) struct FsiRun<'a> {
    cx: Inputs<'a>,
    fsi: Fsi<'a>,
    /// LU factorisations and Jacobian assemblies over the run.
    factorisations: usize,
    jacobians: usize,
}

impl<'a> FsiRun<'a> {
    pub(super) fn new(cx: Inputs<'a>) -> Result<Self> {
        Ok(FsiRun {
            fsi: Fsi::new(cx.lc, cx.discrete())?,
            factorisations: 0,
            jacobians: 0,
            cx,
        })
    }

    fn steady(&self) -> bool {
        self.cx.lc.case.time.steady
    }

    fn solve(&mut self) -> Result<StepReport> {
        if !self.steady() {
            let time = &self.cx.lc.case.time;
            return self.fsi.step_recovering(time.cut_factor, time.smallest_dt());
        }
        let r = self.fsi.solve_steady()?;
        info!(
            "steady FSI: {} Newton iterations, |R|: {}",
            r.newton_iterations,
            super::residual_list(&r.residuals)
        );
        Ok(r)
    }

    /// Forces, probe displacements and interface stresses at the end.
    fn observations_into(&mut self, results: &mut Results) -> Result<()> {
        let (lc, dim) = (self.cx.lc, self.cx.s.mesh.dim);
        let tags = &lc.case.fluid.force_tags;
        if !tags.is_empty() {
            let f = self.fsi.force(tags)?;
            for (name, v) in super::fluid::FORCE_NAMES[..dim].iter().zip(&f) {
                results.set(*name, v);
                info!("{name} = {v:.8}");
            }
        }
        for (name, point) in &lc.case.fsi.probes {
            let (value, distance) = self.fsi.displacement_at(point)?;
            for (c, v) in COMPONENTS.iter().zip(&value) {
                results.set(format!("{c}_{name}"), v);
            }
            results.set(format!("probe_distance_{name}"), distance);
            info!("probe {name}: displacement {value:?} (node {distance:.2e} m away)");
        }
        let stress = self
            .fsi
            .interface_stress(&lc.case.mesh.interface, &StressMeasure::traction())?;
        results.set("interface_max_abs_normal_stress", stress.max_abs_normal);
        results.set("interface_max_shear_stress", stress.max_shear);
        results.set("interface_area", stress.area);
        results.set("interface_force", &stress.force);
        info!(
            "interface: area {:.4e}, largest |σ| {:.4e} Pa, largest τ {:.4e} Pa",
            stress.area, stress.max_abs_normal, stress.max_shear
        );
        Ok(())
    }

    /// The median step time over the second half of a transient run, and
    /// the periodic state of every monitored column that has settled.
    fn periodic_into(&self, series: &TimeSeries, results: &mut Results) {
        let rows = series.rows();
        let column = |name: &str| series.columns().iter().position(|c| c == name);
        let (Some(seconds), Some(time)) = (column("step_seconds"), column("time")) else {
            return;
        };
        let mut late: Vec<f64> = rows[rows.len() / 2..].iter().map(|r| r[seconds]).collect();
        late.sort_by(f64::total_cmp);
        results.set("step_seconds_median_second_half", late[late.len() / 2]);
        let t: Vec<f64> = rows.iter().map(|r| r[time]).collect();
        let monitored = COMMON_COLUMNS.len() + COUNTERS.len();
        for (c, name) in series.columns().iter().enumerate().skip(monitored) {
            let y: Vec<f64> = rows.iter().map(|r| r[c]).collect();
            let analysis = crate::coupling::periodic::analyse(&t, &y, self.cx.lc.case.fsi.periods);
            // Reported when the periods agree to 5 % (a settled oscillation).
            // Mean and amplitude as Turek & Hron define them: (max ± min)/2
            // over the last period; the time average beside them.
            if let Some(p) = analysis.filter(|p| p.is_settled(0.05)) {
                results.set(format!("{name}_mean"), p.last_mid);
                results.set(format!("{name}_amplitude"), p.last_half_range);
                results.set(format!("{name}_frequency"), p.frequency);
                results.set(format!("{name}_time_mean"), p.mean);
                results.set(format!("{name}_period_variation"), p.variation);
                info!(
                    "{name}: mean {:.6e}, amplitude {:.6e} (last period), frequency {:.4} Hz over {} periods (variation {:.2e}), time mean {:.6e}",
                    p.last_mid, p.last_half_range, p.frequency, p.periods, p.variation, p.mean
                );
            }
        }
    }
}

impl FsiRun<'_> {
    /// The state saved by `save` (unknowns, node velocity, the level
    /// before), at time `t`, with a fresh Jacobian to come.
    fn saved_state(&self, res: &Resume, t: f64) -> Result<FsiSnapshot> {
        let (r, s) = (&res.record, self.cx.s);
        let previous = match r.scalar("previous_dt") {
            Ok(dt) => Some((restart::get_layout(res, "previous", s)?, dt)),
            Err(_) => None,
        };
        Ok(FsiSnapshot {
            state: restart::get_layout(res, "state", s)?,
            velocity: restart::get_layout(res, "node_velocity", s)?,
            previous,
            time: t,
            refactor: true,
            factored_dt: 0.0,
            fresh_iterations: 0,
            factored_at: None,
        })
    }
}

impl Problem for FsiRun<'_> {
    fn plan(&self) -> Plan {
        Plan::of_case("fsi", &self.cx)
    }

    fn time(&self) -> f64 {
        self.fsi.time
    }

    fn columns(&self) -> Vec<String> {
        let (lc, dim) = (self.cx.lc, self.cx.s.mesh.dim);
        let mut columns: Vec<String> = COUNTERS.iter().map(|c| c.to_string()).collect();
        if !lc.case.fluid.force_tags.is_empty() {
            columns.extend(super::fluid::FORCE_NAMES[..dim].iter().map(|c| c.to_string()));
        }
        for p in lc.case.fsi.probes.keys() {
            columns.extend(COMPONENTS[..dim].iter().map(|c| format!("{c}_{p}")));
        }
        columns
    }

    fn step(&mut self, _step: usize) -> Result<Advance> {
        let r = self.solve()?;
        self.factorisations += r.factorisations;
        self.jacobians += r.jacobians;
        let mut row = vec![
            r.cuts as f64,
            r.factorisations as f64,
            r.jacobians as f64,
            r.residual_seconds,
            r.jacobian_seconds,
            r.solve_seconds,
        ];
        let lc = self.cx.lc;
        if !lc.case.fluid.force_tags.is_empty() {
            row.extend(self.fsi.force(&lc.case.fluid.force_tags)?);
        }
        for point in lc.case.fsi.probes.values() {
            row.extend(self.fsi.displacement_at(point)?.0);
        }
        let progress = format!("t={:.4e} Newton {}", self.fsi.time, r.newton_iterations);
        Ok(Advance {
            report: r,
            row,
            progress,
        })
    }

    fn write_fields(&mut self, w: &mut FieldWriter) -> Result<()> {
        let (d, u, p) = self.fsi.owned_values()?;
        let (mesh, dim) = (&self.cx.s.mesh, self.cx.s.mesh.dim);
        let moved: Vec<f64> = (0..d.len()).map(|k| mesh.coords[k] + d[k]).collect();
        w.write_geometry(&moved)?;
        let fields = [
            ("displacement", dim, &d[..]),
            ("velocity", dim, &u[..]),
            ("pressure", 1, &p[..]),
        ];
        w.write_step(self.fsi.time, &fields)?;
        Ok(())
    }

    fn save(&self, r: &mut Record) -> Result<()> {
        let snap = self.fsi.snapshot()?;
        let s = self.cx.s;
        restart::put_layout(r, "state", s, &snap.state);
        restart::put_layout(r, "node_velocity", s, &snap.velocity);
        if let Some((before, dt)) = &snap.previous {
            restart::put_layout(r, "previous", s, before);
            r.put_scalar("previous_dt", *dt);
        }
        r.put_ints("refactor", vec![i64::from(snap.refactor)]);
        r.put_scalar("factored_dt", snap.factored_dt);
        r.put_ints("fresh_iterations", vec![snap.fresh_iterations as i64]);
        if let Some(j) = &snap.factored_at {
            restart::put_layout(r, "jacobian/iterate", s, &j.iterate);
            restart::put_layout(r, "jacobian/old", s, &j.old);
            r.put_scalar("jacobian/dt", j.dt);
        }
        let totals = [
            ("factorisations", self.factorisations as f64),
            ("jacobians", self.jacobians as f64),
        ];
        restart::put_totals(r, &totals);
        Ok(())
    }

    fn restore(&mut self, res: &Resume, t: f64) -> Result<()> {
        let (r, s) = (&res.record, self.cx.s);
        let bad = |e: String| res.damaged(e);
        let factored_at = match r.scalar("jacobian/dt") {
            Ok(dt) => Some(JacobianInputs {
                iterate: restart::get_layout(res, "jacobian/iterate", s)?,
                old: restart::get_layout(res, "jacobian/old", s)?,
                dt,
            }),
            Err(_) => None,
        };
        let mut snap = self.saved_state(res, t)?;
        snap.refactor = r.count("refactor").map_err(bad)? != 0;
        snap.factored_dt = r.scalar("factored_dt").map_err(bad)?;
        // Checkpoints of builds that did not keep fieldsplit preconditioners lack it.
        snap.fresh_iterations = match r.ints("fresh_iterations") {
            Ok(_) => r.count("fresh_iterations").map_err(bad)?,
            Err(_) => 0,
        };
        snap.factored_at = factored_at;
        self.fsi.resume(snap)?;
        let v = |name| restart::total(r, name).map_err(bad);
        self.factorisations = v("factorisations")? as usize;
        self.jacobians = v("jacobians")? as usize;
        Ok(())
    }

    fn start_from(&mut self, res: &Resume, t: f64) -> Result<()> {
        // Only the state: the first Jacobian is fresh, the totals start at 0.
        let snap = self.saved_state(res, t)?;
        self.fsi.resume(snap)
    }

    fn summarise(&mut self, series: &TimeSeries, results: &mut Results) -> Result<()> {
        if self.cx.transient() {
            results.set("factorisations", self.factorisations);
            results.set("jacobians", self.jacobians);
            self.periodic_into(series, results);
        }
        let (kind, nonzeros) = self.fsi.jacobian_storage()?;
        results.set("jacobian_matrix", kind);
        results.set("jacobian_nonzeros_by_rank", nonzeros);
        if self.cx.lc.case.verification.as_ref().is_some_and(|v| v.check_jacobian) {
            let errors = self.fsi.jacobian_blocks(&self.cx.lc.case)?;
            super::report_jacobian_blocks(results, &errors);
        }
        self.observations_into(results)
    }

    fn solver(&self) -> Result<String> {
        self.fsi.ksp_description()
    }
}
