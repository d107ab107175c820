//! Assembly loops of the fluid: the residual and Jacobian over cells,
//! traction (Neumann) faces, the pressure Schur approximation, error
//! integrals.

use super::*;

/// The faces of the slip conditions and the velocity component each holds at zero.
pub(super) fn slip_components(mesh: &LocalMesh, bcs: &[Bc], file: &str) -> Result<Vec<(usize, usize)>> {
    let tags: Vec<u32> = bcs
        .iter()
        .filter(|b| b.kind == BcKind::Slip)
        .flat_map(|b| b.tags.iter().copied())
        .collect();
    crate::physics::axis_aligned_faces(mesh, &tags, file)
}

/// The assembled Schur approximation for `-fluid_pc_fieldsplit_schur_precondition user`:
///
/// ```text
///   S ≈ ∫ q p / (μ + ρ|c|h/2) + ∫ τ_M ∇q·∇p
/// ```
///
/// a mass matrix weighted by an effective viscosity (μ for Stokes flow,
/// where S ~ μ⁻¹M, plus the convective ρ|c|h/2 where F ~ ρ c·∇) and the
/// PSPG block itself (the A11 block of the Jacobian), with c from the local
/// state `local`. Mesh-independent for Stokes flow (the first Newton step
/// from rest: 32, 36, 35 GMRES iterations on DFG N = 8, 16, 32 with exact
/// sub-solves); at Re = 20 it grows like the SIMPLE default (114, 195, 302).
pub(super) fn schur_approximation<const D: usize, const N: usize, const NF: usize, const M: usize>(
    s: &Fluid,
    local: &[f64],
    m: &mut Matrix,
) -> Result<()> {
    let e = Q1::<D, N>::new(2);
    let mesh = s.mesh;
    let vel = s.velocity_field();
    let mut x = vec![0.0; N * D];
    let mut dofs = vec![0 as Int; N];
    let mut me = vec![0.0; N * N];
    let mut g = [[0.0; D]; N];
    for c in 0..mesh.n_cells() {
        let Some((rho, mu)) = gather_pressure_cell::<D>(s, c, &mut dofs, &mut x) else {
            continue;
        };
        let nodes = mesh.cell(c);
        let volume: f64 = (0..e.rule.len())
            .map(|q| e.gradients(q, &x, &mut g) * e.rule.weights[q])
            .sum();
        let h = volume.abs().powf(1.0 / D as f64);
        me.fill(0.0);
        for q in 0..e.rule.len() {
            let w = e.gradients(q, &x, &mut g) * e.rule.weights[q];
            let nq = &e.values[q];
            let mut cc = 0.0;
            for i in 0..D {
                let ci: f64 = nodes
                    .iter()
                    .enumerate()
                    .map(|(a, &n)| nq[a] * (local[vel.node_local[n] as usize + i] - s.grid_velocity[n * D + i]))
                    .sum();
                cc += ci * ci;
            }
            let speed = cc.sqrt();
            let inv_viscosity = 1.0 / (mu + 0.5 * rho * speed * h);
            let tau = 1.0 / ((2.0 * rho * speed / h).powi(2) + (12.0 * mu / (h * h)).powi(2)).sqrt();
            for a in 0..N {
                for b in 0..N {
                    let grad_dot: f64 = (0..D).map(|i| g[a][i] * g[b][i]).sum();
                    me[a * N + b] += w * (inv_viscosity * nq[a] * nq[b] + tau * grad_dot);
                }
            }
        }
        m.add_values(&dofs, &dofs, &me)?;
    }
    Ok(())
}

/// For a fluid cell `c`: its pressure-split dofs and step-configuration
/// coordinates into `dofs` and `x`; returns (ρ, μ), or None off the fluid.
pub(super) fn gather_pressure_cell<const D: usize>(
    s: &Fluid,
    c: usize,
    dofs: &mut [Int],
    x: &mut [f64],
) -> Option<(f64, f64)> {
    let reg = s.mesh.cell_region[c];
    let field = &s.pressure.fields[0];
    if !field.lives_on(reg) {
        return None;
    }
    for (a, &n) in s.mesh.cell(c).iter().enumerate() {
        dofs[a] = field.node_dof[n];
        x[a * D..(a + 1) * D].copy_from_slice(&s.x_step[n * D..(n + 1) * D]);
    }
    Some((s.density[reg as usize], s.viscosity[reg as usize]))
}

/// Cell data gathered from the local arrays.
pub(super) struct Gathered<const D: usize, const N: usize> {
    x: Vec<f64>,
    ug: Vec<f64>,
    old: Vec<f64>,
    up: Vec<f64>,
    pos: Vec<usize>,
    dofs: Vec<Int>,
}

impl<const D: usize, const N: usize> Gathered<D, N> {
    fn new() -> Self {
        let nv = D + 1;
        Gathered {
            x: vec![0.0; N * D],
            ug: vec![0.0; N * D],
            old: vec![0.0; N * nv],
            up: vec![0.0; N * nv],
            pos: vec![0; N * nv],
            dofs: vec![0; N * nv],
        }
    }

    fn gather(&mut self, s: &Fluid, c: usize, local: &[f64]) {
        let nv = D + 1;
        let (vel, pres) = (s.velocity_field(), s.pressure_field());
        for (a, &n) in s.mesh.cell(c).iter().enumerate() {
            for i in 0..D {
                self.x[a * D + i] = s.x_step[n * D + i];
                self.ug[a * D + i] = s.grid_velocity[n * D + i];
                self.pos[a * nv + i] = vel.node_local[n] as usize + i;
                self.dofs[a * nv + i] = vel.node_dof[n] + i as Int;
            }
            self.pos[a * nv + D] = pres.node_local[n] as usize;
            self.dofs[a * nv + D] = pres.node_dof[n];
        }
        for k in 0..N * nv {
            self.up[k] = local[self.pos[k]];
            self.old[k] = s.old[self.pos[k]];
        }
    }
}

/// Residual (local vector) at time `t_new`; with `jacobian`, the exact
/// tangent into `s.jac`.
pub(super) fn assemble<const D: usize, const N: usize, const NF: usize, const M: usize>(
    s: &mut Fluid,
    local: &[f64],
    t_new: f64,
    jacobian: bool,
) -> Result<Vec<f64>> {
    let e = Q1::<D, N>::new(2);
    let mesh = s.mesh;
    let nv = D + 1;
    let t_old = t_new - s.dt.unwrap_or(0.0);
    let mut r = vec![0.0; s.layout.n_local()];
    let mut cell = Gathered::<D, N>::new();
    let mut force_new = [[0.0; D]; MAX_POINTS];
    let mut force_old = [[0.0; D]; MAX_POINTS];
    let mut re = vec![0.0; M];
    let mut rd = vec![Dual::<M>::from_f64(0.0); M];
    let mut ud = vec![Dual::<M>::from_f64(0.0); M];
    let mut ke = vec![0.0; M * M];
    let mut xd = vec![Dual::<M>::from_f64(0.0); N * D];
    let mut ugd = vec![Dual::<M>::from_f64(0.0); N * D];
    for c in 0..mesh.n_cells() {
        let reg = mesh.cell_region[c] as usize;
        cell.gather(s, c, local);
        if !s.body_force.is_empty() {
            for q in 0..e.rule.len() {
                let p = e.position(q, &cell.x);
                for i in 0..D {
                    force_new[q][i] = s.body_force[i].eval(&p[..D], t_new);
                    force_old[q][i] = s.body_force[i].eval(&p[..D], t_old);
                }
            }
        }
        let k = Coefficients {
            density: s.density[reg],
            viscosity: s.viscosity[reg],
            dt: s.dt,
            theta: s.theta,
            laplacian: s.laplacian,
            mesh_moves: s.moves(),
        };
        if jacobian {
            for j in 0..M {
                ud[j] = Dual::variable(cell.up[j], j);
            }
            // The mesh is given here: its coordinates enter as constants.
            for j in 0..N * D {
                xd[j] = Dual::from_f64(cell.x[j]);
                ugd[j] = Dual::from_f64(cell.ug[j]);
            }
            let data = CellData {
                x: &xd,
                grid_velocity: &ugd,
                old: &cell.old,
                force_new: &force_new,
                force_old: &force_old,
            };
            kernels::cell_residual(&e, &data, &k, &ud, &mut rd);
            for i in 0..M {
                re[i] = rd[i].v;
                ke[i * M..(i + 1) * M].copy_from_slice(&rd[i].d);
            }
            s.jac.add_values(&cell.dofs, &cell.dofs, &ke)?;
        } else {
            let data = CellData {
                x: &cell.x,
                grid_velocity: &cell.ug,
                old: &cell.old,
                force_new: &force_new,
                force_old: &force_old,
            };
            kernels::cell_residual(&e, &data, &k, &cell.up, &mut re);
        }
        for i in 0..M {
            r[cell.pos[i]] += re[i];
        }
    }
    debug_assert_eq!(M, N * nv);
    neumann_terms::<D, NF>(s, t_new, t_old, &mut r);
    Ok(r)
}

/// −∫ t̄·w on traction faces (θ-weighted in time, step configuration).
pub(super) fn neumann_terms<const D: usize, const NF: usize>(s: &Fluid, t_new: f64, t_old: f64, r: &mut [f64]) {
    let face = FaceQ1::<D, NF>::new(2);
    let mesh = s.mesh;
    let vel = s.velocity_field();
    let theta = s.theta;
    let mut xf = vec![0.0; NF * D];
    let mut lf = vec![0.0; NF];
    for b in s.bcs.iter().filter(|b| b.kind == BcKind::Neumann) {
        if b.values.iter().all(|v| v.is_constant() && v.eval(&[], 0.0) == 0.0) {
            continue; // do-nothing
        }
        for f in 0..mesh.n_faces() {
            if !b.tags.contains(&mesh.face_tag[f]) {
                continue;
            }
            for (a, &n) in mesh.face(f).iter().enumerate() {
                xf[a * D..(a + 1) * D].copy_from_slice(&s.x_step[n * D..(n + 1) * D]);
            }
            for i in 0..D {
                crate::physics::transport::kernels::face_terms(
                    &face,
                    &xf,
                    0.0,
                    |p| theta * b.values[i].eval(&p[..D], t_new) + (1.0 - theta) * b.values[i].eval(&p[..D], t_old),
                    None,
                    &mut lf,
                );
                for (a, &n) in mesh.face(f).iter().enumerate() {
                    r[vel.node_local[n] as usize + i] -= lf[a];
                }
            }
        }
    }
}

/// Squared L2 errors of velocity and pressure over this rank's cells.
pub(super) fn error_integrals<const D: usize, const N: usize, const NF: usize, const M: usize>(
    s: &Fluid,
    local: &[f64],
    exact_u: &[Expr],
    exact_p: Option<&Expr>,
) -> (f64, f64) {
    let e = Q1::<D, N>::new(3);
    let (vel, pres) = (s.velocity_field(), s.pressure_field());
    let mut x = vec![0.0; N * D];
    let mut g = [[0.0; D]; N];
    let (mut eu, mut ep) = (0.0, 0.0);
    for c in 0..s.mesh.n_cells() {
        let nodes = s.mesh.cell(c);
        for (a, &n) in nodes.iter().enumerate() {
            x[a * D..(a + 1) * D].copy_from_slice(&s.x_new[n * D..(n + 1) * D]);
        }
        for q in 0..e.rule.len() {
            let w = e.gradients(q, &x, &mut g) * e.rule.weights[q];
            let pt = e.position(q, &x);
            for i in 0..D.min(exact_u.len()) {
                let uh: f64 = nodes
                    .iter()
                    .enumerate()
                    .map(|(a, &n)| e.values[q][a] * local[vel.node_local[n] as usize + i])
                    .sum();
                eu += w * (uh - exact_u[i].eval(&pt[..D], s.time)).powi(2);
            }
            if let Some(pe) = exact_p {
                let ph: f64 = nodes
                    .iter()
                    .enumerate()
                    .map(|(a, &n)| e.values[q][a] * local[pres.node_local[n] as usize])
                    .sum();
                ep += w * (ph - pe.eval(&pt[..D], s.time)).powi(2);
            }
        }
    }
    (eu, ep)
}
