//! What the FSI state reports: forces on bodies, interface stresses and
//! probes, owned values of the fields.

use super::*;
use crate::physics::by_dim;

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

    /// The fluid traction on the structure at the owned nodes of the
    /// interface faces tagged `tag`, on the deformed configuration: the
    /// nodal fluid force (minus the fluid momentum residual) over the lumped
    /// area ∫_Γ N_a, split along the area-weighted unit normal n_a that
    /// points out of the structure into the fluid: σ = t·n (tension
    /// positive), τ = |t − σn|. These are the σ and τ of the growth law.
    pub fn interface_stress(&self, tag: &str) -> Result<InterfaceStress> {
        let d = self.mesh.dim;
        let id = self.mesh.boundary_id(tag).ok_or_else(|| {
            Error::input(format!(
                "fsi: the mesh has no interface boundary `{tag}` (it has: {}); tag the fluid-structure faces",
                self.mesh.boundaries.join(", ")
            ))
        })?;
        let mut local = Vec::new();
        self.state.read_local_into(&mut local)?;
        let (fields, no) = (&self.layout.fields, self.mesh.n_owned_nodes);
        let (disp, vel) = (&fields[DISPLACEMENT], &fields[VELOCITY]);
        // Area-weighted normals (D comps) and areas, summed over ranks in
        // the displacement and velocity slots of a layout vector.
        let mut acc = Vector::new(self.comm, self.layout.n_owned)?;
        acc.set_all(0.0)?;
        let (idx, val) = if d == 2 {
            face_normals::<2, 2>(self, &local, id)
        } else {
            face_normals::<3, 4>(self, &local, id)
        };
        acc.add_values(&idx, &val)?;
        acc.assemble()?;
        let (r, _) = by_dim!(d, assemble_residual(self, &local, Rows::FluidForces); 20; 56)?;
        let rv = crate::physics::local_to_global(self.comm, &self.layout, &r)?;
        let start = self.layout.rank_start;
        let mut out = InterfaceStress {
            traction: vec![0.0; no * d],
            normal_stress: vec![0.0; no],
            shear_stress: vec![0.0; no],
            on: vec![false; no],
            max_abs_normal: 0.0,
            max_shear: 0.0,
            area: 0.0,
            force: vec![0.0; d],
        };
        let mut force = vec![0.0; d];
        let (a, res) = (acc.read(|v| v.to_vec())?, rv.read(|v| v.to_vec())?);
        let mut area = 0.0;
        for n in 0..no {
            if vel.node_dof[n] < 0 {
                continue;
            }
            let (ad, weight) = (disp.node_dof[n] as usize - start, a[vel.node_dof[n] as usize - start]);
            if weight <= 0.0 {
                continue;
            }
            let mut normal: Vec<f64> = (0..d).map(|i| a[ad + i]).collect();
            let len = normal.iter().map(|x| x * x).sum::<f64>().sqrt();
            normal.iter_mut().for_each(|x| *x /= len);
            let t: Vec<f64> = (0..d)
                .map(|i| -res[vel.node_dof[n] as usize - start + i] / weight)
                .collect();
            let sigma: f64 = t.iter().zip(&normal).map(|(a, b)| a * b).sum();
            let tau = t
                .iter()
                .zip(&normal)
                .map(|(ti, ni)| (ti - sigma * ni).powi(2))
                .sum::<f64>()
                .sqrt();
            out.traction[n * d..(n + 1) * d].copy_from_slice(&t);
            out.normal_stress[n] = sigma;
            out.shear_stress[n] = tau;
            out.on[n] = true;
            out.max_abs_normal = out.max_abs_normal.max(sigma.abs());
            out.max_shear = out.max_shear.max(tau);
            area += weight;
            for i in 0..d {
                force[i] += t[i] * weight;
            }
        }
        let (mut gn, mut gs, mut ga) = (0.0f64, 0.0f64, 0.0f64);
        self.comm
            .all_reduce_into(&out.max_abs_normal, &mut gn, SystemOperation::max());
        self.comm
            .all_reduce_into(&out.max_shear, &mut gs, SystemOperation::max());
        self.comm.all_reduce_into(&area, &mut ga, SystemOperation::sum());
        (out.max_abs_normal, out.max_shear, out.area) = (gn, gs, ga);
        self.comm
            .all_reduce_into(&force[..], &mut out.force[..], SystemOperation::sum());
        Ok(out)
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
