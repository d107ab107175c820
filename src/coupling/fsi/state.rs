//! The FSI state across restarts and growth steps: warm starts, the
//! previous time level, snapshots for checkpoints.

use super::*;

impl<'m> Fsi<'m> {
    /// Warm start after the reference configuration changed: fluid velocity
    /// and pressure from owned-node values (node-major), displacement and
    /// structure velocity zero (no residual stress).
    pub fn set_flow_state(&mut self, velocity: &[f64], pressure: &[f64]) -> Result<()> {
        if let Some(tr) = self.transient.as_mut() {
            tr.previous = None;
        }
        self.refactor = true;
        let d = self.mesh.dim;
        let f = &self.layout.fields;
        let start = self.layout.rank_start;
        let no = self.mesh.n_owned_nodes;
        self.state.vector_mut().write(|v| {
            v.iter_mut().for_each(|x| *x = 0.0);
            for n in 0..no {
                if f[VELOCITY].node_dof[n] >= 0 {
                    for i in 0..d {
                        v[f[VELOCITY].node_dof[n] as usize - start + i] = velocity[n * d + i];
                    }
                }
                if f[PRESSURE].node_dof[n] >= 0 {
                    v[f[PRESSURE].node_dof[n] as usize - start] = pressure[n];
                }
            }
        })?;
        self.state.update_ghosts()?;
        if let Some(tr) = self.transient.as_mut() {
            tr.velocity.iter_mut().for_each(|x| *x = 0.0);
        }
        Ok(())
    }

    /// Node velocity of the displacement field (the structure velocity; the
    /// grid velocity in the fluid) at the owned nodes: with the state, what
    /// a time step starts from.
    pub fn owned_structure_velocity(&self) -> Vec<f64> {
        let d = self.mesh.dim;
        let disp = &self.layout.fields[DISPLACEMENT];
        let tr = self.transient.as_ref();
        (0..self.mesh.n_owned_nodes)
            .flat_map(|n| (0..d).map(move |i| (n, i)))
            .map(|(n, i)| tr.map_or(0.0, |tr| tr.velocity[disp.node_local[n] as usize + i]))
            .collect()
    }

    /// Continue from a saved state: displacement, velocity, pressure at the
    /// owned nodes and the structure velocity at every local node (all
    /// node-major).
    pub fn restore(
        &mut self,
        displacement: &[f64],
        velocity: &[f64],
        pressure: &[f64],
        structure_velocity: &[f64],
    ) -> Result<()> {
        self.set_flow_state(velocity, pressure)?;
        self.refactor = true;
        let d = self.mesh.dim;
        let disp = self.layout.fields[DISPLACEMENT].clone();
        let start = self.layout.rank_start;
        let no = self.mesh.n_owned_nodes;
        self.state.vector_mut().write(|v| {
            for n in 0..no {
                for i in 0..d {
                    v[disp.node_dof[n] as usize - start + i] = displacement[n * d + i];
                }
            }
        })?;
        self.state.update_ghosts()?;
        if let Some(tr) = self.transient.as_mut() {
            tr.previous = None;
            for n in 0..self.mesh.n_nodes() {
                for i in 0..d {
                    tr.velocity[disp.node_local[n] as usize + i] = structure_velocity[n * d + i];
                }
            }
        }
        Ok(())
    }

    /// The level before the current one and the step that led from it
    /// (the predictor's history), as local vectors of the layout.
    pub fn previous_level(&self) -> Option<(Vec<f64>, f64)> {
        self.transient.as_ref().and_then(|t| t.previous.clone())
    }

    pub fn set_previous_level(&mut self, previous: Option<(Vec<f64>, f64)>) {
        if let Some(t) = self.transient.as_mut() {
            t.previous = previous;
        }
    }

    /// What a checkpoint needs to continue this transient run exactly.
    pub fn snapshot(&self) -> Result<FsiSnapshot> {
        let tr = self.transient.as_ref().expect("a transient FSI run");
        let mut state = Vec::new();
        self.state.read_local_into(&mut state)?;
        Ok(FsiSnapshot {
            state,
            velocity: tr.velocity.clone(),
            previous: tr.previous.clone(),
            time: self.time,
            refactor: self.refactor,
            factored_dt: self.factored_dt,
            fresh_iterations: self.fresh_iterations,
            factored_at: if self.refactor { None } else { self.factored_at.clone() },
        })
    }

    /// Continue from `snap` as if the steps before had just been taken: the
    /// kept Jacobian is assembled and factored again from the inputs it was
    /// built from, so the next Newton iterations are those of the
    /// uninterrupted run.
    pub fn resume(&mut self, snap: FsiSnapshot) -> Result<()> {
        let n = self.layout.n_owned;
        self.state.vector_mut().write(|v| v.copy_from_slice(&snap.state[..n]))?;
        self.state.update_ghosts()?;
        self.time = snap.time;
        let tr = self.transient.as_mut().expect("a transient FSI run");
        tr.old.clone_from(&snap.state);
        tr.velocity = snap.velocity;
        tr.previous = snap.previous;
        self.refactor = snap.refactor;
        self.factored_dt = snap.factored_dt;
        self.fresh_iterations = snap.fresh_iterations;
        if let (false, Some(inputs)) = (snap.refactor, snap.factored_at) {
            self.refactor_at(&inputs)?;
        }
        Ok(())
    }
}
