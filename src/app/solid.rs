//! `biofilm run` for solids: quasi-static load steps with probes, or
//! elastodynamics with the energy per step.

use super::restart::{self, Resume};
use super::runner::{Advance, Inputs, Plan, Problem};
use super::summary::Results;
use crate::error::{Error, Result};
use crate::expr::Expr;
use crate::info;
use crate::io::checkpoint::Record;
use crate::io::{FieldWriter, TimeSeries};
use crate::physics::solid::Solid;

const COMPONENTS: [&str; 3] = ["ux", "uy", "uz"];

/// The displacement at each probe of the case, into the results.
fn probes_into(cx: &Inputs, solid: &Solid, results: &mut Results) -> Result<()> {
    for (name, point) in &cx.lc.case.solid.probes {
        let (value, distance) = solid.probe(point)?;
        for (c, v) in COMPONENTS.iter().zip(&value) {
            results.set(format!("{c}_{name}"), v);
        }
        results.set(format!("probe_distance_{name}"), distance);
        info!("probe {name}: displacement {value:?} (node {distance:.2e} m away)");
    }
    Ok(())
}

fn jacobian_check_into(cx: &Inputs, solid: &mut Solid, results: &mut Results) -> Result<()> {
    if cx.lc.case.verification.as_ref().is_some_and(|v| v.check_jacobian) {
        let errors = solid.jacobian_blocks(&cx.lc.case)?;
        super::report_jacobian_blocks(results, &errors);
    }
    Ok(())
}

fn write_displacement(solid: &Solid, w: &mut FieldWriter, t: f64, dim: usize) -> Result<()> {
    let d = solid.owned_node_values()?;
    w.write_step(t, &[("displacement", dim, &d)])?;
    Ok(())
}

/// A quasi-static solid: the load applied in `solid.load_steps` increments,
/// each solved by Newton; "time" is the load factor.
pub(super) struct LoadSteps<'a> {
    cx: Inputs<'a>,
    solid: Solid<'a>,
    /// Load increments, and the load factor reached.
    steps: usize,
    factor: f64,
}

impl<'a> LoadSteps<'a> {
    pub(super) fn new(cx: Inputs<'a>) -> Result<Self> {
        Ok(LoadSteps {
            solid: Solid::new(cx.lc, cx.discrete())?,
            steps: cx.lc.case.solid.load_steps.unwrap_or(1).max(1),
            factor: 0.0,
            cx,
        })
    }
}

impl Problem for LoadSteps<'_> {
    fn plan(&self) -> Plan {
        Plan {
            kind: "solid",
            transient: false,
            n_steps: self.steps,
        }
    }

    fn time(&self) -> f64 {
        self.factor
    }

    fn columns(&self) -> Vec<String> {
        Vec::new()
    }

    fn step(&mut self, step: usize) -> Result<Advance> {
        self.factor = step as f64 / self.steps as f64;
        let st = self.solid.load_step(self.factor)?;
        info!(
            "load {:.3}: {} Newton iterations, |R|: {}",
            st.factor,
            st.solve.newton_iterations,
            super::residual_list(&st.solve.residuals)
        );
        let progress = format!("load {:.3}", st.factor);
        Ok(Advance {
            report: st.solve,
            row: Vec::new(),
            progress,
        })
    }

    fn write_fields(&mut self, w: &mut FieldWriter) -> Result<()> {
        write_displacement(&self.solid, w, self.factor, self.cx.s.mesh.dim)
    }

    fn save(&self, _r: &mut Record) -> Result<()> {
        Ok(()) // load steps do not stop on a signal
    }

    fn restore(&mut self, _res: &Resume, _t: f64) -> Result<()> {
        Ok(())
    }

    fn summarise(&mut self, _series: &TimeSeries, results: &mut Results) -> Result<()> {
        results.set("load_steps", self.steps);
        jacobian_check_into(&self.cx, &mut self.solid, results)?;
        probes_into(&self.cx, &self.solid, results)
    }

    fn solver(&self) -> Result<String> {
        self.solid.ksp_description()
    }
}

/// Elastodynamics: one-step-θ from the initial velocity; the energy and
/// its largest drift per step.
pub(super) struct Dynamics<'a> {
    cx: Inputs<'a>,
    solid: Solid<'a>,
    /// Time reached.
    t: f64,
    /// Kinetic plus strain energy at t = 0, and its largest change in a step.
    energy_initial: f64,
    drift: f64,
}

impl<'a> Dynamics<'a> {
    pub(super) fn new(cx: Inputs<'a>) -> Result<Self> {
        let mut solid = Solid::new(cx.lc, cx.discrete())?;
        let time = &cx.lc.case.time;
        solid.start_dynamics(time.dt, time.theta, &initial_velocity(&cx)?)?;
        let (k0, w0) = solid.energy()?;
        Ok(Dynamics {
            cx,
            solid,
            t: 0.0,
            energy_initial: k0 + w0,
            drift: 0.0,
        })
    }
}

/// `solid.initial_velocity` (zero when not given).
fn initial_velocity(cx: &Inputs) -> Result<Vec<Expr>> {
    let (lc, dim) = (cx.lc, cx.s.mesh.dim);
    let given = &lc.case.solid.initial_velocity;
    if given.is_empty() {
        return Ok(vec![Expr::constant(0.0); dim]);
    }
    if given.len() != dim {
        return Err(Error::input(format!(
            "{}: solid.initial_velocity: give {dim} components",
            lc.file()
        )));
    }
    Ok(given
        .iter()
        .enumerate()
        .map(|(i, v)| lc.expr(&format!("solid.initial_velocity[{i}]"), v))
        .collect::<std::result::Result<_, _>>()?)
}

impl Problem for Dynamics<'_> {
    fn plan(&self) -> Plan {
        Plan {
            kind: "solid",
            transient: true,
            n_steps: self.cx.time_steps(),
        }
    }

    fn time(&self) -> f64 {
        self.t
    }

    fn columns(&self) -> Vec<String> {
        let mut columns: Vec<String> = ["kinetic", "strain", "energy"].iter().map(|c| c.to_string()).collect();
        for p in self.cx.lc.case.solid.probes.keys() {
            columns.extend(COMPONENTS[..self.cx.s.mesh.dim].iter().map(|c| format!("{c}_{p}")));
        }
        columns
    }

    fn step(&mut self, _step: usize) -> Result<Advance> {
        let r = self.solid.step_dynamic()?;
        self.t += self.cx.lc.case.time.dt;
        let (k, w) = self.solid.energy()?;
        let e0 = self.energy_initial;
        if e0 > 0.0 {
            self.drift = self.drift.max(((k + w) - e0).abs() / e0);
        }
        let mut row = vec![k, w, k + w];
        for point in self.cx.lc.case.solid.probes.values() {
            row.extend(self.solid.probe(point)?.0);
        }
        let progress = format!("t={:.4e} energy {:.6e}", self.t, k + w);
        Ok(Advance {
            report: r.solve,
            row,
            progress,
        })
    }

    fn write_fields(&mut self, w: &mut FieldWriter) -> Result<()> {
        write_displacement(&self.solid, w, self.t, self.cx.s.mesh.dim)
    }

    fn save(&self, r: &mut Record) -> Result<()> {
        let [u, v, res] = self.solid.dynamic_state()?;
        let s = self.cx.s;
        restart::put_layout(r, "displacement", s, &u);
        restart::put_layout(r, "velocity", s, &v);
        restart::put_layout(r, "residual", s, &res);
        restart::put_totals(r, &[("energy_initial", self.energy_initial), ("drift", self.drift)]);
        Ok(())
    }

    fn restore(&mut self, res: &Resume, t: f64) -> Result<()> {
        let s = self.cx.s;
        let get = |name: &str| restart::get_layout(res, name, s).map(|v| v[..s.layout.n_owned].to_vec());
        self.solid
            .resume_dynamics(&[get("displacement")?, get("velocity")?, get("residual")?])?;
        let v = |name| restart::total(&res.record, name).map_err(|e| res.damaged(e));
        (self.energy_initial, self.drift, self.t) = (v("energy_initial")?, v("drift")?, t);
        Ok(())
    }

    fn summarise(&mut self, _series: &TimeSeries, results: &mut Results) -> Result<()> {
        let (k1, w1) = self.solid.energy()?;
        results.set("theta", self.cx.lc.case.time.theta);
        results.set("energy_initial", self.energy_initial);
        results.set("energy_final", k1 + w1);
        results.set("energy_max_rel_drift", self.drift);
        info!(
            "energy: initial {:.6e}, final {:.6e}, largest relative drift {:.3e}",
            self.energy_initial,
            k1 + w1,
            self.drift
        );
        probes_into(&self.cx, &self.solid, results)?;
        jacobian_check_into(&self.cx, &mut self.solid, results)
    }

    fn solver(&self) -> Result<String> {
        self.solid.ksp_description()
    }
}
