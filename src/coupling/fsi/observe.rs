//! What the FSI state reports: forces on bodies, interface stresses and
//! probes, owned values of the fields.

use super::*;
use crate::physics::by_dim;
use crate::physics::growth::{PressureReference, StressMeasure};

impl<'m> Fsi<'m> {
    /// Fluid force on the body made of the boundaries `tags` and the
    /// interface Γ (minus the fluid momentum residual summed over their nodes).
    pub fn force(&self, tags: &[String]) -> Result<Vec<f64>> {
        let d = self.mesh.dim;
        let ids: Vec<u32> = tags.iter().filter_map(|t| self.mesh.boundary_id(t)).collect();
        let vel = &self.layout.fields[VELOCITY];
        let no = self.mesh.n_owned_nodes;
        let mut on: Vec<bool> = (0..no).map(|n| self.on_structure[n] && vel.node_dof[n] >= 0).collect();
        for f in 0..self.mesh.n_faces() {
            if ids.contains(&self.mesh.face_tag[f]) {
                for &n in self.mesh.face(f) {
                    if n < no && vel.node_dof[n] >= 0 {
                        on[n] = true;
                    }
                }
            }
        }
        let mut local = Vec::new();
        self.state.read_local_into(&mut local)?;
        let (r, _) = by_dim!(d, assemble_residual(self, &local, Rows::FluidForces); 20; 56)?;
        let rv = crate::physics::local_to_global(self.comm, &self.layout, &r)?;
        crate::physics::reaction_force(self.comm, &rv, (vel, self.layout.rank_start), &on, d)
    }

    /// The fluid load on the structure at the owned nodes of the interface
    /// faces tagged `tag`, on the deformed configuration. The nodal fluid
    /// force f_a is minus the fluid momentum residual; the traction is
    /// t_a = f_a / ∫_Γ N_a, and n_a the area-weighted unit normal out of
    /// the structure into the fluid. The growth law's σ (tension positive)
    /// and τ are the normal part and the size of the tangential part of the
    /// traction, or of the nodal force, as `measure` says, with the
    /// reference pressure p_ref taken as zero load: f_a + p_ref ∫_Γ N_a n,
    /// the nodal force of the uniform pressure p_ref taken off, so that it
    /// cancels at corners too. `traction` and `force` are the physical
    /// load, without p_ref.
    pub fn interface_stress(&self, tag: &str, measure: &StressMeasure) -> Result<InterfaceStress> {
        let d = self.mesh.dim;
        let id = self.mesh.boundary_id(tag).ok_or_else(|| {
            Error::input(format!(
                "fsi: the mesh has no interface boundary `{tag}` (it has: {}); tag the fluid-structure faces",
                self.mesh.boundaries.join(", ")
            ))
        })?;
        let mut local = Vec::new();
        self.state.read_local_into(&mut local)?;
        let weights = self.interface_weights(&local, id)?;
        let (r, _) = by_dim!(d, assemble_residual(self, &local, Rows::FluidForces); 20; 56)?;
        let residual = crate::physics::local_to_global(self.comm, &self.layout, &r)?.read(|v| v.to_vec())?;
        let p_ref = self.reference_pressure(&measure.reference, &local, &weights)?;
        let slip_axes = self.slip_axes_of_owned_nodes()?;
        let mut out = InterfaceStress::zeros(self.mesh.n_owned_nodes, d);
        for n in 0..self.mesh.n_owned_nodes {
            let Some((area_normal, area)) = self.node_area_normal(n, &weights) else {
                continue;
            };
            let len = area_normal.iter().map(|x| x * x).sum::<f64>().sqrt();
            let normal: Vec<f64> = area_normal.iter().map(|x| x / len).collect();
            let slot = self.layout.fields[VELOCITY].node_dof[n] as usize - self.layout.rank_start;
            // Along the normal of a slip face the residual is that wall's
            // reaction (on a symmetry plane of a slab, the pressure on it),
            // not a load on Γ.
            let load = |i: usize| slip_axes[slot + i] == 0.0;
            let force: Vec<f64> = (0..d)
                .map(|i| if load(i) { -residual[slot + i] } else { 0.0 })
                .collect();
            let measured: Vec<f64> = (0..d)
                .map(|i| {
                    let relative = if load(i) {
                        force[i] + p_ref * area_normal[i]
                    } else {
                        0.0
                    };
                    measure.nodal_force_scale.map_or(relative / area, |s| relative * s)
                })
                .collect();
            let traction: Vec<f64> = force.iter().map(|f| f / area).collect();
            out.add_node(n, &traction, &measured, &normal, area);
        }
        out.reduce(self.comm);
        Ok(out)
    }

    /// The owned part of a layout vector that is nonzero in the velocity
    /// slot of each axis normal to a slip face the node lies on. Summed
    /// over ranks: a face belongs to the rank of its cell, which need not
    /// own the node.
    fn slip_axes_of_owned_nodes(&self) -> Result<Vec<f64>> {
        let vel = &self.layout.fields[VELOCITY];
        let mut idx = Vec::new();
        for &(f, axis) in &self.slip_faces {
            let nodes = self.mesh.face(f).iter().filter(|&&n| vel.node_dof[n] >= 0);
            idx.extend(nodes.map(|&n| vel.node_dof[n] + axis as Int));
        }
        let mut acc = Vector::new(self.comm, self.layout.n_owned)?;
        acc.set_all(0.0)?;
        acc.add_values(&idx, &vec![1.0; idx.len()])?;
        acc.assemble()?;
        Ok(acc.read(|v| v.to_vec())?)
    }

    /// Area-weighted normals (in the displacement slots) and lumped areas
    /// (in the first velocity slot) of the interface nodes, summed over
    /// ranks: the owned part of a layout vector.
    fn interface_weights(&self, local: &[f64], id: u32) -> Result<Vec<f64>> {
        let mut acc = Vector::new(self.comm, self.layout.n_owned)?;
        acc.set_all(0.0)?;
        let (idx, val) = if self.mesh.dim == 2 {
            face_normals::<2, 2>(self, local, id)
        } else {
            face_normals::<3, 4>(self, local, id)
        };
        acc.add_values(&idx, &val)?;
        acc.assemble()?;
        Ok(acc.read(|v| v.to_vec())?)
    }

    /// ∫_Γ N_a n and the lumped area ∫_Γ N_a of owned node `n` when it
    /// lies on the interface.
    fn node_area_normal<'w>(&self, n: usize, weights: &'w [f64]) -> Option<(&'w [f64], f64)> {
        let (fields, start) = (&self.layout.fields, self.layout.rank_start);
        let vel = fields[VELOCITY].node_dof[n];
        if vel < 0 || weights[vel as usize - start] <= 0.0 {
            return None;
        }
        let ad = fields[DISPLACEMENT].node_dof[n] as usize - start;
        Some((&weights[ad..ad + self.mesh.dim], weights[vel as usize - start]))
    }

    /// The pressure that counts as zero normal stress (same on all ranks).
    fn reference_pressure(&self, reference: &PressureReference, local: &[f64], weights: &[f64]) -> Result<f64> {
        let pres = &self.layout.fields[PRESSURE];
        let with_pressure = (0..self.mesh.n_owned_nodes).filter(|&n| pres.node_local[n] >= 0);
        match reference {
            PressureReference::Level(p) => Ok(*p),
            PressureReference::InterfaceMean => {
                let mut sums = [0.0f64; 2];
                for n in with_pressure {
                    if let Some((_, area)) = self.node_area_normal(n, weights) {
                        sums[0] += area * local[pres.node_local[n] as usize];
                        sums[1] += area;
                    }
                }
                let mut all = [0.0f64; 2];
                self.comm
                    .all_reduce_into(&sums[..], &mut all[..], SystemOperation::sum());
                Ok(all[0] / all[1].max(f64::MIN_POSITIVE))
            }
            PressureReference::Point(x) => {
                let d = self.mesh.dim;
                let (mut coords, mut values) = (Vec::new(), Vec::new());
                for n in with_pressure {
                    coords.extend_from_slice(&self.mesh.node(n)[..d]);
                    values.push(local[pres.node_local[n] as usize]);
                }
                let (p, _) = crate::physics::nearest_node_value(self.comm, d, &coords, &values, 1, x);
                Ok(p[0])
            }
        }
    }

    /// Displacement (node-major), velocity and pressure at the owned nodes
    /// (zero where a field does not live).
    pub fn owned_values(&self) -> Result<(Vec<f64>, Vec<f64>, Vec<f64>)> {
        let mut local = Vec::new();
        self.state.read_local_into(&mut local)?;
        let d = self.mesh.dim;
        let no = self.mesh.n_owned_nodes;
        let f = &self.layout.fields;
        let (mut disp, mut vel, mut p) = (vec![0.0; no * d], vec![0.0; no * d], vec![0.0; no]);
        for n in 0..no {
            for i in 0..d {
                disp[n * d + i] = local[f[DISPLACEMENT].node_local[n] as usize + i];
                if f[VELOCITY].node_local[n] >= 0 {
                    vel[n * d + i] = local[f[VELOCITY].node_local[n] as usize + i];
                }
            }
            if f[PRESSURE].node_local[n] >= 0 {
                p[n] = local[f[PRESSURE].node_local[n] as usize];
            }
        }
        Ok((disp, vel, p))
    }

    /// Positions x = X + d and velocities of every local node (node-major):
    /// the fluid velocity where it lives, the structure velocity elsewhere
    /// (equal on Γ). What the transport step reads.
    pub fn local_kinematics(&self) -> Result<(Vec<f64>, Vec<f64>)> {
        let mut local = Vec::new();
        self.state.read_local_into(&mut local)?;
        let d = self.mesh.dim;
        let f = &self.layout.fields;
        let nn = self.mesh.n_nodes();
        let (mut x, mut u) = (vec![0.0; nn * d], vec![0.0; nn * d]);
        for n in 0..nn {
            let k = f[DISPLACEMENT].node_local[n] as usize;
            for i in 0..d {
                x[n * d + i] = self.mesh.node(n)[i] + local[k + i];
                u[n * d + i] = if f[VELOCITY].node_local[n] >= 0 {
                    local[f[VELOCITY].node_local[n] as usize + i]
                } else {
                    self.transient.as_ref().map_or(0.0, |tr| tr.velocity[k + i])
                };
            }
        }
        Ok((x, u))
    }

    /// Displacement at the node closest to `point` (reference positions).
    pub fn displacement_at(&self, point: &[f64]) -> Result<(Vec<f64>, f64)> {
        let (disp, _, _) = self.owned_values()?;
        let d = self.mesh.dim;
        let coords = &self.mesh.coords[..self.mesh.n_owned_nodes * d];
        Ok(crate::physics::nearest_node_value(
            self.comm, d, coords, &disp, d, point,
        ))
    }
}

/// (dofs, values) adding, for every node of the faces tagged `tag`, the
/// face-area-weighted unit normal out of the structure (displacement
/// slots) and the lumped area ∫ N_a (first velocity slot), deformed
/// configuration.
pub(super) fn face_normals<const D: usize, const NF: usize>(s: &Fsi, local: &[f64], tag: u32) -> (Vec<Int>, Vec<f64>) {
    let face = crate::fem::FaceQ1::<D, NF>::new(2);
    let mesh = s.mesh;
    let (disp, vel) = (&s.layout.fields[DISPLACEMENT], &s.layout.fields[VELOCITY]);
    let (mut idx, mut val) = (Vec::new(), Vec::new());
    let mut x = vec![0.0; NF * D];
    for f in 0..mesh.n_faces() {
        if mesh.face_tag[f] != tag {
            continue;
        }
        let nodes = mesh.face(f);
        for (a, &n) in nodes.iter().enumerate() {
            for i in 0..D {
                x[a * D + i] = mesh.node(n)[i] + local[disp.node_local[n] as usize + i];
            }
        }
        // The face's cell decides the orientation: flip when it is fluid.
        let structure_cell = !s.is_fluid[mesh.cell_region[mesh.face_cell[f]] as usize];
        for q in 0..face.rule.len() {
            let (ds, normal) = face.measure_and_normal(q, &x);
            // Orientation from the reference cell (its centroid is inside it).
            let sign = crate::fem::assembly::outward_sign(mesh, f, &face.position(q, &x_ref(mesh, f)), &normal)
                * if structure_cell { 1.0 } else { -1.0 };
            let w = ds * face.rule.weights[q];
            for (a, &n) in nodes.iter().enumerate() {
                if vel.node_dof[n] < 0 {
                    continue;
                }
                let na = face.values[q][a];
                for i in 0..D {
                    idx.push(disp.node_dof[n] + i as Int);
                    val.push(sign * w * na * normal[i]);
                }
                idx.push(vel.node_dof[n]);
                val.push(w * na);
            }
        }
    }
    (idx, val)
}

/// Reference coordinates of the nodes of face `f`.
pub(super) fn x_ref(mesh: &LocalMesh, f: usize) -> Vec<f64> {
    mesh.face(f).iter().flat_map(|&n| mesh.node(n).to_vec()).collect()
}
