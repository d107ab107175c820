//! The solve of one FSI step: SNES set-up, the field splits of the
//! fieldsplit preset, time-step cuts on failure, and the kept factorisation.

use super::*;

impl<'m> Fsi<'m> {
    /// The next Newton iteration assembles and factors a fresh Jacobian.
    /// The growth loop asks for this at every fast step: a kept Jacobian is
    /// not in a checkpoint, so a run restarted between two steps then takes
    /// the same Newton iterations as the uninterrupted one.
    pub fn renew_jacobian(&mut self) {
        self.refactor = true;
    }

    /// Newton on the steady coupled problem from the current state.
    pub fn solve_steady(&mut self) -> Result<StepReport> {
        self.newton(0.0)
    }

    /// Advance one time step (one Newton loop on all fields).
    pub fn step(&mut self) -> Result<StepReport> {
        let tr = self.transient.as_mut().expect("a transient FSI run");
        self.state.read_local_into(&mut tr.old)?;
        let t_new = self.time + tr.dt;
        let mut start_seconds = 0.0;
        if self.relative_to_start {
            (self.start_norm, start_seconds) = self.start_residual_norm(t_new)?;
        }
        self.predict()?;
        let mut report = self.newton(t_new)?;
        report.residual_seconds += start_seconds;
        // vⁿ⁺¹ = (d − dⁿ)/(θΔt) − (1 − θ)/θ vⁿ on the displacement slots.
        let mut now = Vec::new();
        self.state.read_local_into(&mut now)?;
        let tr = self.transient.as_mut().expect("a transient FSI run");
        let disp = &self.layout.fields[DISPLACEMENT];
        let d = self.mesh.dim;
        for n in 0..self.mesh.n_nodes() {
            for i in 0..d {
                let k = disp.node_local[n] as usize + i;
                tr.velocity[k] =
                    (now[k] - tr.old[k]) / (tr.theta * tr.dt) - (1.0 - tr.theta) / tr.theta * tr.velocity[k];
            }
        }
        tr.previous = Some((tr.old.clone(), tr.dt));
        self.time = t_new;
        Ok(report)
    }

    /// |R| at the step's start: the old level with the boundary values of
    /// `t_new` (None when that is not admissible). Newton's tolerance is
    /// relative to it rather than to the predicted first iterate's |R|
    /// alone, so that a better predictor saves iterations instead of
    /// tightening the tolerance (in FSI2's flapping the predicted first |R|
    /// is about 20 times smaller than this one).
    /// Also the seconds its assembly took.
    fn start_residual_norm(&mut self, t_new: f64) -> Result<(Option<f64>, f64)> {
        let mut x = Vector::new(self.comm, self.layout.n_owned)?;
        x.copy_from(self.state.vector())?;
        let (idx, val) = self.dirichlet_entries(t_new);
        x.set_values(&idx, &val)?;
        x.assemble()?;
        let mut f = x.duplicate()?;
        self.prepare_structure_step();
        let mut step = newton::FsiStep::new(self, t_new, false);
        let norm = step.residual_norm(&x, &mut f);
        let seconds = step.report.residual_seconds;
        drop(step);
        self.forget_structure_step();
        Ok((norm?, seconds))
    }

    /// The first Newton iterate of a step. Displacement: the θ-scheme's
    /// dⁿ⁺¹ = dⁿ + Δt((1 − θ)vⁿ + θvⁿ⁺¹) with vⁿ⁺¹ extrapolated from vⁿ and
    /// the last step's mean velocity (dⁿ − dⁿ⁻¹)/Δtⁿ⁻¹, which lies half a
    /// step back; second order, so the first update is small enough for the
    /// kept Jacobian. Velocity and pressure extrapolated linearly from the
    /// last two levels. Without a last level, d = dⁿ + Δt vⁿ. When the
    /// prediction would invert a cell (large steps), dⁿ is kept.
    fn predict(&mut self) -> Result<()> {
        let tr = self.transient.as_ref().expect("a transient FSI run");
        let f = &self.layout.fields;
        let (start, d, mesh) = (self.layout.rank_start, self.mesh.dim, self.mesh);
        let (old, velocity, dt, theta) = (&tr.old, &tr.velocity, tr.dt, tr.theta);
        let previous = tr.previous.as_ref();
        self.state.vector_mut().write(|v| {
            for n in 0..mesh.n_owned_nodes {
                let disp = &f[DISPLACEMENT];
                for i in 0..d {
                    let k = disp.node_local[n] as usize + i;
                    let next = match previous {
                        Some((before, dt_before)) => {
                            let mean = (old[k] - before[k]) / dt_before;
                            velocity[k] + 2.0 * dt / dt_before * (velocity[k] - mean)
                        }
                        None => velocity[k],
                    };
                    v[disp.node_dof[n] as usize - start + i] =
                        old[k] + dt * ((1.0 - theta) * velocity[k] + theta * next);
                }
                let Some((before, dt_before)) = previous else { continue };
                for field in [&f[VELOCITY], &f[PRESSURE]] {
                    if field.node_dof[n] < 0 {
                        continue;
                    }
                    for i in 0..field.ncomp {
                        let k = field.node_local[n] as usize + i;
                        v[field.node_dof[n] as usize - start + i] = old[k] + dt / dt_before * (old[k] - before[k]);
                    }
                }
            }
        })?;
        self.state.update_ghosts()?;
        let mut predicted = Vec::new();
        self.state.read_local_into(&mut predicted)?;
        if self.min_cell_jacobian(&predicted) > 0.0 {
            return Ok(());
        }
        let old = &self.transient.as_ref().expect("a transient FSI run").old;
        let disp = &self.layout.fields[DISPLACEMENT];
        self.state.vector_mut().write(|v| {
            for n in 0..mesh.n_owned_nodes {
                for i in 0..d {
                    v[disp.node_dof[n] as usize - start + i] = old[disp.node_local[n] as usize + i];
                }
            }
        })?;
        self.state.update_ghosts()?;
        Ok(())
    }

    /// With `-fsi_pc_type fieldsplit`: the splits "displacement" (structure
    /// and fluid mesh) and "fluid" (velocity and pressure), and inside the
    /// fluid split, if it is a field split itself, "velocity" and
    /// "pressure" (see `FIELDSPLIT_OPTIONS`).
    pub(super) fn define_splits(&mut self, ksp: &mut Ksp) -> Result<()> {
        if self.splits_defined || !ksp.uses_fieldsplit()? {
            return Ok(());
        }
        let d = self.mesh.dim;
        let f = &self.layout.fields;
        let disp = f[DISPLACEMENT].owned_indices();
        let mut fluid = f[VELOCITY].owned_indices();
        fluid.extend(f[PRESSURE].owned_indices());
        let (nv, np) = (f[VELOCITY].owned_len, f[PRESSURE].owned_len);
        let rigid = displacement_rigid_body_modes(self.mesh, &self.layout, self.comm)?;
        ksp.field_split_with_near_null_space(("displacement", &disp, d), &rigid, self.comm)?;
        ksp.field_split(("fluid", &fluid, 1), self.comm)?;
        // The fluid split's rows: this rank's velocity then pressure rows,
        // after those of the lower ranks.
        let size = self.comm.size() as usize;
        let mut counts = vec![0u64; size];
        self.comm.all_gather_into(&(fluid.len() as u64), &mut counts[..]);
        let offset: u64 = counts[..self.comm.rank() as usize].iter().sum();
        let vel: Vec<Int> = (0..nv).map(|i| (offset as usize + i) as Int).collect();
        let pres: Vec<Int> = (0..np).map(|i| (offset as usize + nv + i) as Int).collect();
        let nested = ksp.nested_field_split(1, &[("velocity", &vel, d), ("pressure", &pres, 1)], self.comm)?;
        if nested && ksp.schur_shell_requested(&[1])? {
            let pressure = split_layout(self.mesh, &self.layout, PRESSURE, self.comm);
            let pattern = preallocate(self.mesh, &pressure, |_, _, _| true);
            let setup = PcdSetup {
                mesh: self.mesh,
                comm: self.comm,
                pressure: &pressure,
                pattern: &pattern,
                outflow_tags: self.outflow_tags.clone(),
                inflow_tags: self.velocity_bcs.iter().flat_map(|b| b.tags.iter().copied()).collect(),
                prefix: "fsi_pcd_",
            };
            let pcd = Rc::new(RefCell::new(Pcd::new(&setup)?));
            ksp.set_schur_shell(&[1], pcd.clone())?;
            self.pcd = Some(pcd);
        }
        self.splits_defined = true;
        Ok(())
    }

    /// One time step of the case's Δt that survives solver failures: when
    /// Newton or the linear solver fails (divergence, a non-finite residual,
    /// an inverted cell), the state is restored and the step is done in
    /// 1/`cut` sub-steps, recursively, down to `min_dt`; below that the
    /// error says which step failed, at which Δt, and the last residuals.
    pub fn step_recovering(&mut self, cut: f64, min_dt: f64) -> Result<StepReport> {
        let dt = self.transient.as_ref().expect("a transient FSI run").dt;
        let r = self.advance(dt, cut, min_dt);
        self.transient.as_mut().expect("a transient FSI run").dt = dt;
        r
    }

    pub(super) fn advance(&mut self, dt: f64, cut: f64, min_dt: f64) -> Result<StepReport> {
        let mut saved = Vec::new();
        self.state.read_local_into(&mut saved)?;
        let (saved_velocity, saved_time) = (self.transient.as_ref().expect("transient").velocity.clone(), self.time);
        self.transient.as_mut().expect("transient").dt = dt;
        match self.step() {
            Ok(r) => Ok(r),
            Err(e) if e.1 == crate::error::ErrorKind::Runtime => {
                let sub = dt * cut;
                if sub < min_dt * (1.0 - 1e-12) {
                    return Err(Error::runtime(format!(
                        "fsi: the step from t = {saved_time:.6e} s fails even with Δt = {dt:.3e} s (time.min_dt = {min_dt:.3e} s): {}",
                        e.0
                    )));
                }
                crate::info!(
                    "fsi: the step from t = {saved_time:.6e} s with Δt = {dt:.3e} s failed ({}); cutting Δt to {sub:.3e} s",
                    e.0
                );
                // Back to the start of the step.
                let n = self.layout.n_owned;
                self.state.vector_mut().write(|v| v.copy_from_slice(&saved[..n]))?;
                self.state.update_ghosts()?;
                let tr = self.transient.as_mut().expect("transient");
                tr.velocity = saved_velocity;
                self.time = saved_time;
                let parts = (1.0 / cut).round().max(2.0) as usize;
                let mut report = StepReport::default();
                for _ in 0..parts {
                    let r = self.advance(dt / parts as f64, cut, min_dt)?;
                    report.newton_iterations = report.newton_iterations.max(r.newton_iterations);
                    report.ksp_iterations.extend(r.ksp_iterations);
                    report.residuals = r.residuals;
                    report.cuts += r.cuts;
                    report.factorisations += r.factorisations;
                    report.jacobians += r.jacobians;
                    report.residual_seconds += r.residual_seconds;
                    report.jacobian_seconds += r.jacobian_seconds;
                    report.solve_seconds += r.solve_seconds;
                }
                report.cuts += 1;
                Ok(report)
            }
            Err(e) => Err(e),
        }
    }

    pub(super) fn newton(&mut self, t_new: f64) -> Result<StepReport> {
        let (idx, val) = self.dirichlet_entries(t_new);
        self.state.vector_mut().set_values(&idx, &val)?;
        self.state.vector_mut().assemble()?;
        self.state.update_ghosts()?;
        let mut snes = self.snes.take().expect("the FSI solver's SNES");
        let configured = self.configure(&mut snes);
        let mut x = Vector::new(self.comm, self.layout.n_owned)?;
        x.copy_from(self.state.vector())?;
        let clock = Instant::now();
        // The old level, Δt and θ stay fixed while SNES iterates.
        self.prepare_structure_step();
        let mut internal = None;
        let solved = configured.map_err(|e| e.0).and_then(|_| {
            let own_search = snes.line_search_is_shell().map_err(|e| e.to_string())?;
            let mut step = newton::FsiStep::new(self, t_new, own_search);
            let outcome = snes.solve(&mut step, &mut x);
            internal = step.mismatch.take();
            outcome.map(|o| (o, std::mem::take(&mut step.report)))
        });
        self.forget_structure_step();
        self.snes = Some(snes);
        if let Some(why) = internal {
            // Not a failure a smaller step could cure: no cuts.
            return Err(Error::internal(why));
        }
        let (outcome, mut report) = solved.map_err(Error::runtime)?;
        self.jacobian_at_state = false;
        self.state.vector_mut().copy_from(&x)?;
        self.state.update_ghosts()?;
        if !outcome.converged() {
            return Err(newton::not_converged(t_new, &outcome));
        }
        report.solve_seconds =
            (clock.elapsed().as_secs_f64() - report.residual_seconds - report.jacobian_seconds).max(0.0);
        report.newton_iterations = outcome.iterations;
        report.ksp_iterations = outcome.linear_per_iteration;
        report.residuals = outcome.residuals;
        Ok(report)
    }

    /// Operators, options and field splits of the linear solver, once: the
    /// splits need an assembled operator, so the first iterate's Jacobian
    /// is assembled here (and used by the first Newton iteration).
    pub(super) fn configure(&mut self, snes: &mut Snes) -> Result<()> {
        if self.configured {
            return Ok(());
        }
        let mut local = Vec::new();
        self.state.read_local_into(&mut local)?;
        self.assemble_jacobian(&local, true)?;
        let ksp = snes.ksp();
        let jac = self.jac.as_ref().expect("Jacobian present").matrix();
        ksp.set_operators(jac, jac)?;
        ksp.set_from_options()?;
        self.linear_max_iterations = Some(ksp.max_iterations()?);
        self.define_splits(ksp)?;
        // The PCD preconditioner the splits may have created is built from
        // the same state as the Jacobian.
        self.update_pcd(&local)?;
        self.jacobian_at_state = true;
        self.refactor = true;
        self.configured = true;
        Ok(())
    }

    /// Assemble the Jacobian at `inputs` and factor it (set up the solver),
    /// with the old level and Δt it was built with.
    pub(super) fn refactor_at(&mut self, inputs: &JacobianInputs) -> Result<()> {
        let tr = self.transient.as_mut().expect("a transient FSI run");
        let old = std::mem::replace(&mut tr.old, inputs.old.clone());
        let dt = std::mem::replace(&mut tr.dt, inputs.dt);
        let result = self.assemble_and_factor(&inputs.iterate);
        let tr = self.transient.as_mut().expect("a transient FSI run");
        (tr.old, tr.dt) = (old, dt);
        result?;
        self.assembled_at = Some(inputs.clone());
        self.factored_at = Some(inputs.clone());
        Ok(())
    }

    pub(super) fn assemble_and_factor(&mut self, iterate: &[f64]) -> Result<()> {
        self.assemble_jacobian(iterate, true)?;
        let mut snes = self.snes.take().expect("the FSI solver's SNES");
        let result = (|| -> Result<()> {
            let ksp = snes.ksp();
            let jac = self.jac.as_ref().expect("Jacobian present").matrix();
            ksp.set_operators(jac, jac)?;
            ksp.set_from_options()?;
            self.linear_max_iterations = Some(ksp.max_iterations()?);
            let had_pcd = self.pcd.is_some();
            self.define_splits(ksp)?;
            if !had_pcd {
                // A PCD the splits have just created is built from this
                // iterate too (a kept preconditioner keeps it unchanged).
                self.update_pcd(iterate)?;
            }
            ksp.set_reuse_preconditioner(false)?;
            // The inner preconditioners too are built from this Jacobian,
            // as in the run that kept them.
            ksp.set_up_everything()?;
            Ok(())
        })();
        self.snes = Some(snes);
        self.configured = true;
        result
    }
}

/// Rigid-body modes of the displacement split (structure and fluid mesh,
/// in the split's row order) from the owned nodes' reference coordinates:
/// the near-null space with which GAMG coarsens the elasticity block well.
fn displacement_rigid_body_modes(mesh: &LocalMesh, layout: &DofLayout, comm: &SimpleCommunicator) -> Result<NullSpace> {
    let disp = &layout.fields[DISPLACEMENT];
    let d = mesh.dim;
    let mut coords = Vector::new(comm, disp.owned_len)?;
    coords.write(|v| {
        for n in (0..mesh.n_owned_nodes).filter(|&n| disp.node_dof[n] >= 0) {
            let row = disp.node_dof[n] as usize - disp.owned_start;
            v[row..row + d].copy_from_slice(mesh.node(n));
        }
    })?;
    coords.set_block_size(d)?;
    Ok(NullSpace::rigid_body(&coords)?)
}
