//! One step: the θ-scheme problem that SNES solves, the step itself and
//! its mass balance (fluxes recovered from the residual).

use super::*;

/// The last residual of a step's nonlinear solve: its state (local
/// values), the residual with the Dirichlet rows (for the balance) and
/// the step's integrals.
pub(super) struct LastResidual {
    x: Vec<f64>,
    f: Vector,
    ints: [f64; 4],
}

/// One step's nonlinear problem for SNES: the θ-scheme residual in Φⁿ⁺¹
/// (zero on Dirichlet rows, whose Jacobian rows are the identity).
pub(super) struct StepProblem<'a, 'm> {
    pub(super) tr: &'a mut Transport<'m>,
    pub(super) r_old: &'a [f64],
    /// The values of the owned Dirichlet rows at the new level.
    pub(super) constrained: Vec<f64>,
    pub(super) t: f64,
    pub(super) t_new: f64,
    pub(super) last: Option<LastResidual>,
    pub(super) first_jacobian: bool,
}

impl StepProblem<'_, '_> {
    /// Φ = x, with the Dirichlet values, in the solver's ghosted vector;
    /// its local values.
    pub(super) fn local_of(&mut self, x: &Vector) -> Result<Vec<f64>> {
        let rows = (&self.tr.dirichlet_rows[..], &self.constrained[..]);
        crate::physics::constrained_local(&mut self.tr.phi, x, rows, self.tr.layout.rank_start)
    }

    pub(super) fn residual_into(&mut self, x: &Vector, f: &mut Vector) -> Result<Eval> {
        let local = self.local_of(x)?;
        let tr = &mut *self.tr;
        let t0 = std::time::Instant::now();
        let (fl, jv, ints, min_det) = by_dim!(
            tr.mesh.dim,
            assemble_implicit(tr, &local, self.r_old, self.t, self.t_new, false, None); 2, true; 4, true
        );
        debug_assert!(jv.is_none());
        let mut md = 0.0f64;
        tr.comm.all_reduce_into(&min_det, &mut md, SystemOperation::min());
        tr.min_jacobian = tr.min_jacobian.min(md);
        if md <= 0.0 {
            return Ok(Eval::Outside(format!(
                "a cell is inverted at t = {:.6e} (Jacobian {md:.3e}): the mesh motion is too large",
                self.t_new
            )));
        }
        let full = tr.local_to_global(&fl)?;
        f.copy_from(&full)?;
        let start = tr.layout.rank_start;
        crate::physics::constraint_residual(f, x, &tr.dirichlet_rows, &self.constrained, start)?;
        tr.timings.assembly += t0.elapsed().as_secs_f64();
        self.last = Some(LastResidual {
            x: local,
            f: full,
            ints,
        });
        Ok(Eval::Ok)
    }

    pub(super) fn jacobian_into(&mut self, x: &Vector) -> Result<()> {
        let local = self.local_of(x)?;
        let tr = &mut *self.tr;
        tr.assemble_jacobian(&local, self.r_old, self.t, self.t_new)?;
        if std::mem::take(&mut self.first_jacobian) {
            // Size of the terms that cancel in F: |J Φ| on the free rows;
            // its round-off level is the absolute tolerance.
            let mut jphi = Vector::new(tr.comm, tr.layout.n_owned)?;
            tr.jac.mult(x, &mut jphi)?;
            tr.zero_dirichlet(&mut jphi)?;
            tr.residual_scale = tr.residual_scale.max(jphi.norm2()?);
        }
        let zero = Vector::new(tr.comm, tr.layout.n_owned)?;
        let mut b = Vector::new(tr.comm, tr.layout.n_owned)?;
        tr.jac.zero_rows_columns(&tr.dirichlet_rows, 1.0, &zero, &mut b)?;
        Ok(())
    }
}

impl NonlinearProblem for StepProblem<'_, '_> {
    fn residual(&mut self, x: &Vector, f: &mut Vector) -> std::result::Result<Eval, String> {
        self.residual_into(x, f).map_err(|e| e.0)
    }

    fn jacobian(&mut self, x: &Vector, _j: &mut Matrix) -> std::result::Result<Eval, String> {
        self.jacobian_into(x).map(|_| Eval::Ok).map_err(|e| e.0)
    }

    fn absolute_tolerance(&self) -> Option<f64> {
        // The round-off level of the largest terms of the run (a state that
        // is already converged, or has decayed to nothing); never 0, so an
        // exact state converges at once.
        Some((1e-14 * self.tr.residual_scale).max(f64::MIN_POSITIVE))
    }
}

/// The old level's part of a θ-step: the explicit residual (local
/// vector), its balance integrals and the natural inflow per condition.
pub(super) struct OldLevel {
    residual: Vec<f64>,
    ints: [f64; 4],
    natural: Vec<f64>,
}

/// A converged step: the solve, Φ's local values, the residual with the
/// Dirichlet rows (for the balance) and the new level's integrals.
pub(super) struct Solved {
    outcome: crate::petsc::SnesOutcome,
    local: Vec<f64>,
    residual: Vector,
    ints: [f64; 4],
}

impl<'m> Transport<'m> {
    /// Solve the steady problem, or advance one step from `t` to `t + dt`.
    pub fn step(&mut self, t: f64) -> Result<TransportStep> {
        let (t_new, dt) = match self.dt {
            Some(dt) => (t + dt, Some(dt)),
            None => (t, None),
        };
        self.begin_step(t_new, dt)?;
        let old = self.explicit_part(t, dt)?;
        let solved = self.solve_step(t, t_new, &old.residual)?;
        let report = self.step_report(t, t_new, dt, &old, solved)?;
        self.phi.read_local_into(&mut self.phi_old)?;
        info_step(&report);
        Ok(report)
    }

    /// The configuration of the step: old and new positions and velocities
    /// (with external kinematics `set_flow` has set them), the interface
    /// areas on a moving mesh, and the θ-weighted evaluation positions.
    fn begin_step(&mut self, t_new: f64, dt: Option<f64>) -> Result<()> {
        if !self.external {
            if dt.is_some() {
                self.x_old = self.x_new.clone();
                self.u_old = self.u_new.clone();
            }
            self.set_kinematics(t_new, dt);
        }
        if self.mesh_moves() {
            self.interface_areas()?;
        }
        let th = if dt.is_some() { self.theta } else { 1.0 };
        self.x_eval = self
            .x_new
            .iter()
            .zip(&self.x_old)
            .map(|(n, o)| th * n + (1.0 - th) * o)
            .collect();
        Ok(())
    }

    /// The explicit part of the θ-scheme (old configuration, Φⁿ): its
    /// residual, balance integrals and natural inflow.
    fn explicit_part(&mut self, t: f64, dt: Option<f64>) -> Result<OldLevel> {
        let t0 = std::time::Instant::now();
        let explicit = dt.is_some() && self.theta < 1.0;
        let (residual, ints) = if explicit {
            by_dim!(self.mesh.dim, assemble_explicit(self, t, None); 2; 4)?
        } else {
            (vec![0.0; self.layout.n_local()], [0.0; 4])
        };
        let natural = if explicit {
            self.natural_inflow(&self.x_eval, &self.phi_old, t)?
        } else {
            vec![0.0; self.bcs.len()]
        };
        self.timings.assembly += t0.elapsed().as_secs_f64();
        Ok(OldLevel {
            residual,
            ints,
            natural,
        })
    }

    /// Newton (SNES) from Φⁿ with the new Dirichlet values; the solution
    /// (with its constrained values exactly) in Φ.
    fn solve_step(&mut self, t: f64, t_new: f64, r_old: &[f64]) -> Result<Solved> {
        let dv = self.dirichlet_values(t_new)?;
        self.impose(&dv)?;
        self.phi.update_ghosts()?;
        let mut snes = self.snes.take().expect("the transport's SNES");
        let mut x = Vector::new(self.comm, self.layout.n_owned)?;
        x.copy_from(self.phi.vector())?;
        let clock = std::time::Instant::now();
        let (assembly_before, jacobian_before) = (self.timings.assembly, self.timings.jacobian_assembly);
        let start = self.layout.rank_start;
        let constrained: Vec<f64> =
            dv.read(|v| self.dirichlet_rows.iter().map(|&r| v[r as usize - start]).collect())?;
        let mut problem = StepProblem {
            tr: self,
            r_old,
            constrained,
            t,
            t_new,
            last: None,
            first_jacobian: true,
        };
        let solved = snes.solve(&mut problem, &mut x);
        let last = problem.last.take();
        let constrained = std::mem::take(&mut problem.constrained);
        self.snes = Some(snes);
        let outcome = solved.map_err(Error::runtime)?;
        let callbacks = (self.timings.assembly - assembly_before) + (self.timings.jacobian_assembly - jacobian_before);
        self.timings.solve += (clock.elapsed().as_secs_f64() - callbacks).max(0.0);
        if !outcome.converged() {
            return Err(Error::runtime(
                outcome.failure(&format!("transport: the nonlinear solve at t = {t_new:.6e}")),
            ));
        }
        // The solution holds its constrained values exactly (the solve
        // meets them to its tolerance only); so does the state of the last
        // residual evaluation, which is then the solution's.
        self.phi.vector_mut().copy_from(&x)?;
        crate::physics::impose_rows(self.phi.vector_mut(), &self.dirichlet_rows, &constrained, start)?;
        self.phi.update_ghosts()?;
        let mut local = Vec::new();
        self.phi.read_local_into(&mut local)?;
        let reusable = crate::physics::on_every_rank(self.comm, matches!(&last, Some(l) if l.x == local));
        let (residual, ints) = match last {
            Some(l) if reusable => (l.f, l.ints),
            _ => {
                let (f, _, ints, _) = by_dim!(
                    self.mesh.dim,
                    assemble_implicit(self, &local, r_old, t, t_new, false, None); 2, true; 4, true
                );
                (self.local_to_global(&f)?, ints)
            }
        };
        Ok(Solved {
            outcome,
            local,
            residual,
            ints,
        })
    }

    /// The step's report: its solve and its mass balance, with the
    /// boundary and interface fluxes recovered from the residual.
    fn step_report(
        &mut self,
        t: f64,
        t_new: f64,
        dt: Option<f64>,
        old: &OldLevel,
        solved: Solved,
    ) -> Result<TransportStep> {
        let Solved {
            outcome,
            local,
            residual,
            ints: new_ints,
        } = solved;
        let mut report = TransportStep {
            solve: crate::physics::StepReport::of_solve(outcome),
            ..TransportStep::default()
        };
        // Dirichlet inflow = Δt Σ_D F_i.
        let scale = dt.unwrap_or(1.0);
        let theta = if dt.is_some() { self.theta } else { 1.0 };
        let (inflow_d, per_bc_d) = self.dirichlet_inflow(&residual)?;
        let natural_new = self.natural_inflow(&self.x_eval, &local, t_new)?;
        // Natural inflow per condition over the step.
        let natural: Vec<f64> = natural_new
            .iter()
            .zip(&old.natural)
            .map(|(n, o)| scale * (theta * n + (1.0 - theta) * o))
            .collect();
        // The kernels return θ-weighted integrals.
        let ints: Vec<f64> = (0..4).map(|i| new_ints[i] + old.ints[i]).collect();
        let mut reduced = [0.0; 4];
        self.comm
            .all_reduce_into(&ints[..], &mut reduced[..], SystemOperation::sum());
        let [reaction, source, convection, dilatation] = reduced;
        let mass_change = if dt.is_some() {
            self.mass_change(&local)? + scale * dilatation
        } else {
            0.0
        };
        report.balance = Balance {
            mass_change,
            inflow: scale * inflow_d + natural.iter().sum::<f64>() - scale * convection,
            reaction: scale * reaction,
            source: scale * source,
        };
        report.boundary_inflow = self
            .bcs
            .iter()
            .enumerate()
            .map(|(i, b)| {
                let v = if matches!(b.kind, BcKind::Dirichlet) {
                    scale * per_bc_d[i]
                } else {
                    natural[i]
                };
                (self.mesh.boundaries[b.tags[0] as usize].clone(), v)
            })
            .collect();
        if let Some(flux) = self.biofilm_inflow(&local, t, t_new)? {
            self.interface_flux = flux;
            report.interface_inflow = Some(scale * self.interface_total()?);
        }
        Ok(report)
    }

    /// Assemble the Jacobian at `local` into the PETSc matrix (timed as
    /// the matrix assembly: kernels, scatter, copy into PETSc).
    fn assemble_jacobian(&mut self, local: &[f64], r_old: &[f64], t: f64, t_new: f64) -> Result<()> {
        let t0 = std::time::Instant::now();
        let (_, jv, _, _) = by_dim!(
            self.mesh.dim,
            assemble_implicit(self, local, r_old, t, t_new, true, None); 2, false; 4, false
        );
        let p = &self.pattern;
        self.jac
            .update_from_local_csr(&p.row_dof, &p.row_start, &p.cols, &jv.expect("Jacobian requested"))?;
        self.timings.jacobian_assembly += t0.elapsed().as_secs_f64();
        self.timings.jacobian_assemblies += 1;
        Ok(())
    }
    /// Substrate flux into the conservative (biofilm) regions at the nodes of
    /// the interface Γ, recovered from the residual of the biofilm cells
    /// alone (rate per node); None without biofilm or interface.
    fn biofilm_inflow(&self, local: &[f64], t_old: f64, t_new: f64) -> Result<Option<Vec<f64>>> {
        let has_biofilm = self.regions.iter().any(|r| r.form == Form::Conservative);
        if !has_biofilm || self.interface_tag.is_none() {
            return Ok(None);
        }
        let only = Some(Form::Conservative);
        let (r_old, _) = if self.dt.is_some() && self.theta < 1.0 {
            by_dim!(self.mesh.dim, assemble_explicit(self, t_old, only); 2; 4)?
        } else {
            (vec![0.0; self.layout.n_local()], [0.0; 4])
        };
        let (r, _, _, _) = by_dim!(
            self.mesh.dim,
            assemble_implicit(self, local, &r_old, t_old, t_new, false, only); 2, true; 4, true
        );
        let global = self.local_to_global(&r)?;
        let field = self.field();
        let start = self.layout.rank_start;
        let flux = global.read(|v| {
            (0..self.mesh.n_owned_nodes)
                .map(|n| {
                    if self.interface_node[n] {
                        v[field.node_dof[n] as usize - start]
                    } else {
                        0.0
                    }
                })
                .collect()
        })?;
        Ok(Some(flux))
    }

    /// Σ over interface nodes of the nodal flux into the biofilm (all ranks).
    fn interface_total(&self) -> Result<f64> {
        let local: f64 = self.interface_flux.iter().sum();
        let mut g = 0.0f64;
        self.comm.all_reduce_into(&local, &mut g, SystemOperation::sum());
        Ok(g)
    }

    /// Flux density J (per unit area, into the biofilm) at the owned
    /// nodes: the nodal flux over the lumped interface area ∫_Γ N_a; zero
    /// away from Γ. This is what the growth law reads.
    pub fn interface_flux_density(&self) -> Vec<f64> {
        self.interface_flux
            .iter()
            .zip(&self.interface_area)
            .map(|(j, a)| if *a > 0.0 { j / a } else { 0.0 })
            .collect()
    }

    /// Inflow through the Dirichlet boundaries (rate), in total and per
    /// condition: the residual of a constrained row is ∮ D∇Φ·n N_a, the
    /// flux that holds the prescribed value.
    fn dirichlet_inflow(&self, f: &Vector) -> Result<(f64, Vec<f64>)> {
        let start = self.layout.rank_start;
        let mut per = vec![0.0; self.dirichlet_tag_names.len()];
        f.read(|v| {
            for (k, &r) in self.dirichlet_rows.iter().enumerate() {
                per[self.dirichlet_tag_of_row[k]] += v[r as usize - start];
            }
        })?;
        let mut total = vec![0.0; per.len()];
        self.comm
            .all_reduce_into(&per[..], &mut total[..], SystemOperation::sum());
        let sum: f64 = total.iter().sum();
        Ok((sum, total))
    }

    /// ∫ of the Neumann/Robin inflow per condition at time `t` on
    /// configuration `x` (rate, all ranks).
    fn natural_inflow(&self, x: &[f64], phi_local: &[f64], t: f64) -> Result<Vec<f64>> {
        let v = by_dim!(self.mesh.dim, natural_flux(self, x, phi_local, t); 2; 4);
        let mut g = vec![0.0; v.len()];
        self.comm.all_reduce_into(&v[..], &mut g[..], SystemOperation::sum());
        Ok(g)
    }

    /// 1ᵀ M (Φ − Φⁿ) on the new configuration.
    fn mass_change(&self, local: &[f64]) -> Result<f64> {
        let diff: Vec<f64> = local.iter().zip(&self.phi_old).map(|(a, b)| a - b).collect();
        let v = by_dim!(self.mesh.dim, integrate_local(self, &self.x_eval, &diff, None); 2; 4);
        let mut g = 0.0f64;
        self.comm.all_reduce_into(&v, &mut g, SystemOperation::sum());
        Ok(g)
    }
}

pub(super) fn info_step(r: &TransportStep) {
    crate::log::debug(&format!(
        "transport step: {} Newton, {} KSP its, balance sum {:.3e} (largest term {:.3e})",
        r.solve.newton_iterations,
        r.solve.ksp_total(),
        r.balance.sum(),
        r.balance.largest_term()
    ));
}
