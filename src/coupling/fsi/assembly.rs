//! Assembly of the monolithic residual and Jacobian over cells: the
//! structure, fluid (with the ALE shape derivative) and fluid-mesh rows.

use super::*;

/// Pseudo-elastic Lamé parameters per local cell, stiffened by
/// (mean fluid cell volume / volume)^χ.
pub(super) fn ale_coefficients(
    mesh: &LocalMesh,
    comm: &SimpleCommunicator,
    is_fluid: &[bool],
    poisson: f64,
    stiffening: f64,
) -> Vec<(f64, f64)> {
    let d = mesh.dim;
    let npc = mesh.nodes_per_cell();
    let mut x = vec![0.0; npc * d];
    let volumes: Vec<f64> = (0..mesh.n_cells())
        .map(|c| {
            mesh.cell_coords_into(c, &mut x);
            if d == 2 {
                cell_volume::<2, 4>(&x)
            } else {
                cell_volume::<3, 8>(&x)
            }
        })
        .collect();
    let fluid = |c: usize| is_fluid[mesh.cell_region[c] as usize];
    let (mut total, mut count) = (0.0f64, 0u64);
    let mine: f64 = (0..mesh.n_cells()).filter(|&c| fluid(c)).map(|c| volumes[c]).sum();
    let mine_n = (0..mesh.n_cells()).filter(|&c| fluid(c)).count() as u64;
    comm.all_reduce_into(&mine, &mut total, SystemOperation::sum());
    comm.all_reduce_into(&mine_n, &mut count, SystemOperation::sum());
    let mean = total / count.max(1) as f64;
    let (lambda, mu) = lame(1.0, poisson);
    volumes
        .iter()
        .map(|v| {
            let f = (mean / v).powf(stiffening);
            (f * lambda, f * mu)
        })
        .collect()
}

pub(super) fn cell_volume<const D: usize, const N: usize>(x: &[f64]) -> f64 {
    let e = Q1::<D, N>::new(2);
    let mut g = [[0.0; D]; N];
    (0..e.rule.len())
        .map(|q| e.gradients(q, x, &mut g) * e.rule.weights[q])
        .sum()
}

pub(super) fn assemble_ref<const D: usize, const N: usize, const M: usize>(
    s: &Fsi,
    local: &[f64],
    rows: Rows,
) -> Result<(Vec<f64>, f64)> {
    assemble_impl::<D, N, M>(s, local, rows, None)
}

pub(super) fn assemble<const D: usize, const N: usize, const M: usize>(
    s: &mut Fsi,
    local: &[f64],
    rows: Rows,
    jacobian: bool,
) -> Result<(Vec<f64>, f64)> {
    if !jacobian {
        return assemble_impl::<D, N, M>(s, local, rows, None);
    }
    let mut jac = s.jac.take();
    let out = assemble_impl::<D, N, M>(s, local, rows, jac.as_mut());
    s.jac = jac;
    out
}

/// Residual (local vector) and smallest element Jacobian; with `jac`, the
/// exact tangent. `M` = N (2D + 1): velocity and pressure, then displacement.
pub(super) fn assemble_impl<const D: usize, const N: usize, const M: usize>(
    s: &Fsi,
    local: &[f64],
    rows: Rows,
    mut jac: Option<&mut Matrix>,
) -> Result<(Vec<f64>, f64)> {
    let e = Q1::<D, N>::new(2);
    // The Neo-Hooke mesh energy is integrated at the corners: its log J
    // barrier then guards every corner Jacobian (the inversion check's
    // measure), not only the Gauss points'.
    let e_mesh = Q1::<D, N>::at_vertices();
    let mesh = s.mesh;
    let nv = D + 1;
    let nu = N * nv;
    let f = &s.layout.fields;
    let (disp, vel, pres) = (&f[DISPLACEMENT], &f[VELOCITY], &f[PRESSURE]);
    let mut r = vec![0.0; s.layout.n_local()];
    let mut x = vec![0.0; N * D];
    let mut de = vec![0.0; N * D];
    let mut re = vec![0.0; N * D];
    let mut ke = vec![0.0; N * D * N * D];
    let mut ddofs = vec![0 as Int; N * D];
    let zero_force = [[0.0; D]; MAX_POINTS];
    let mut min_j = f64::INFINITY;
    // Per-cell scratch, allocated once.
    let (mut d_old, mut v_old, mut r_old) = (vec![0.0; N * D], vec![0.0; N * D], vec![0.0; N * D]);
    let (mut old, mut up, mut rf) = (vec![0.0; nu], vec![0.0; nu], vec![0.0; nu]);
    let (mut cols, mut row_pos, mut row_dof) = (vec![0 as Int; M], vec![0usize; nu], vec![0 as Int; nu]);
    let (mut moved, mut ug) = (vec![0.0; N * D], vec![0.0; N * D]);
    let mut kf = vec![0.0; nu * M];
    let mut rd = vec![Dual::<M>::from_f64(0.0); nu];
    for c in 0..mesh.n_cells() {
        let reg = mesh.cell_region[c] as usize;
        let nodes = mesh.cell(c);
        mesh.cell_coords_into(c, &mut x);
        for (a, &n) in nodes.iter().enumerate() {
            for i in 0..D {
                de[a * D + i] = local[disp.node_local[n] as usize + i];
                ddofs[a * D + i] = disp.node_dof[n] + i as Int;
            }
        }
        if !s.is_fluid[reg] {
            if rows == Rows::FluidForces {
                continue;
            }
            let law = s.laws[reg].as_ref().expect("structure regions have a law");
            let rho_b = [0.0; D];
            let mj = solid::kernels::cell(&e, &x, &de, law, &rho_b, &mut re, jac.is_some().then_some(&mut ke[..]));
            min_j = min_j.min(mj);
            if let Some(tr) = &s.transient {
                // M (d − dⁿ)/(θΔt²) − M vⁿ/(θΔt) + θ f(d) + (1 − θ) f(dⁿ)
                let (theta, dt) = (tr.theta, tr.dt);
                for (a, &n) in nodes.iter().enumerate() {
                    for i in 0..D {
                        d_old[a * D + i] = tr.old[disp.node_local[n] as usize + i];
                        v_old[a * D + i] = tr.velocity[disp.node_local[n] as usize + i];
                    }
                }
                solid::kernels::cell(&e, &x, &d_old, law, &rho_b, &mut r_old, None);
                let mass = solid::consistent_mass::<D, N>(&e, &x, s.density[reg]);
                for k in 0..N * D {
                    let mut inertia = 0.0;
                    for l in 0..N * D {
                        inertia +=
                            mass[k * N * D + l] * ((de[l] - d_old[l]) / (theta * dt * dt) - v_old[l] / (theta * dt));
                    }
                    re[k] = inertia + theta * re[k] + (1.0 - theta) * r_old[k];
                }
                for (kk, m) in ke.iter_mut().zip(&mass) {
                    *kk = theta * *kk + m / (theta * dt * dt);
                }
            }
            for k in 0..N * D {
                r[disp.node_local[nodes[k / D]] as usize + k % D] += re[k];
            }
            if let Some(j) = jac.as_deref_mut() {
                j.add_values(&ddofs, &ddofs, &ke)?;
            }
            continue;
        }
        // Fluid cell on the moved mesh: x^{n+θ} = X + θd + (1−θ)dⁿ with the
        // grid velocity (d − dⁿ)/Δt (transient), or X + d (steady).
        let (dt, theta) = s.transient.as_ref().map_or((None, 1.0), |t| (Some(t.dt), t.theta));
        let k = Coefficients {
            density: s.density[reg],
            viscosity: s.viscosity[reg],
            dt,
            theta,
            laplacian: s.laplacian,
        };
        d_old.fill(0.0);
        old.fill(0.0);
        if let Some(tr) = &s.transient {
            for (a, &n) in nodes.iter().enumerate() {
                for i in 0..D {
                    d_old[a * D + i] = tr.old[disp.node_local[n] as usize + i];
                    old[a * nv + i] = tr.old[vel.node_local[n] as usize + i];
                }
                old[a * nv + D] = tr.old[pres.node_local[n] as usize];
            }
        }
        let inv_dt = dt.map_or(0.0, |dt| 1.0 / dt);
        for (a, &n) in nodes.iter().enumerate() {
            let redirect = rows == Rows::Coupled && s.on_structure[n];
            for i in 0..D {
                up[a * nv + i] = local[vel.node_local[n] as usize + i];
                cols[a * nv + i] = vel.node_dof[n] + i as Int;
                // Γ: the momentum rows join the structure's displacement rows.
                let (pos, dof) = if redirect {
                    (disp.node_local[n] as usize + i, disp.node_dof[n] + i as Int)
                } else {
                    (vel.node_local[n] as usize + i, vel.node_dof[n] + i as Int)
                };
                row_pos[a * nv + i] = pos;
                row_dof[a * nv + i] = dof;
            }
            up[a * nv + D] = local[pres.node_local[n] as usize];
            cols[a * nv + D] = pres.node_dof[n];
            row_pos[a * nv + D] = pres.node_local[n] as usize;
            row_dof[a * nv + D] = pres.node_dof[n];
            for i in 0..D {
                cols[nu + a * D + i] = disp.node_dof[n] + i as Int;
            }
        }
        for k in 0..N * D {
            moved[k] = x[k] + theta * de[k] + (1.0 - theta) * d_old[k];
        }
        {
            let corners: [&[f64]; N] = std::array::from_fn(|a| &moved[a * D..(a + 1) * D]);
            min_j = min_j.min(crate::mesh::corner_jacobian_min(D, &corners));
        }
        if let Some(j) = jac.as_deref_mut() {
            let z: Vec<Dual<M>> = (0..M)
                .map(|k| Dual::variable(if k < nu { up[k] } else { de[k - nu] }, k))
                .collect();
            let xd: Vec<Dual<M>> = (0..N * D)
                .map(|k| z[nu + k] * theta + (x[k] + (1.0 - theta) * d_old[k]))
                .collect();
            let ug: Vec<Dual<M>> = (0..N * D).map(|k| (z[nu + k] - d_old[k]) * inv_dt).collect();
            let data = CellData {
                x: &xd,
                grid_velocity: &ug,
                old: &old,
                force_new: &zero_force,
                force_old: &zero_force,
            };
            fluid_kernels::cell_residual(&e, &data, &k, &z[..nu], &mut rd);
            for i in 0..nu {
                rf[i] = rd[i].v;
                kf[i * M..(i + 1) * M].copy_from_slice(&rd[i].d);
            }
            j.add_values(&row_dof, &cols, &kf)?;
            // The fluid momentum rows of Γ went to the displacement rows; the
            // Γ velocity rows get their own equation (identity when steady,
            // the kinematic row in time), so their diagonal must exist.
            for (a, &n) in nodes.iter().enumerate() {
                if rows == Rows::Coupled && s.on_structure[n] {
                    for i in 0..D {
                        j.add_values(&[cols[a * nv + i]], &[cols[a * nv + i]], &[0.0])?;
                    }
                }
            }
        } else {
            for k in 0..N * D {
                ug[k] = (de[k] - d_old[k]) * inv_dt;
            }
            let data = CellData {
                x: &moved,
                grid_velocity: &ug,
                old: &old,
                force_new: &zero_force,
                force_old: &zero_force,
            };
            fluid_kernels::cell_residual(&e, &data, &k, &up, &mut rf);
        }
        for i in 0..nu {
            r[row_pos[i]] += rf[i];
        }
        if rows == Rows::FluidForces {
            continue;
        }
        // Mesh equations on the displacement rows of fluid-only nodes:
        // linear pseudo-elasticity K d, or a Neo-Hooke pseudo-solid (its
        // energy grows without bound as a cell collapses).
        let (lambda, mu) = s.ale_lame[c];
        let nd = N * D;
        if s.ale_neo_hooke {
            let law = Law::NeoHooke { lambda, mu };
            let tangent = jac.is_some().then_some(&mut ke[..]);
            solid::kernels::cell(&e_mesh, &x, &de, &law, &[0.0; D], &mut re, tangent);
        } else {
            ale::kernels::stiffness(&e, &x, lambda, mu, &mut ke);
            for row in 0..nd {
                re[row] = ke[row * nd..(row + 1) * nd]
                    .iter()
                    .zip(&de)
                    .map(|(k, d)| k * d)
                    .sum::<f64>();
            }
        }
        for (a, &n) in nodes.iter().enumerate() {
            if s.on_structure[n] {
                continue;
            }
            for i in 0..D {
                let row = a * D + i;
                let kr = &ke[row * nd..(row + 1) * nd];
                r[disp.node_local[n] as usize + i] += re[row];
                if let Some(j) = jac.as_deref_mut() {
                    j.add_values(&[ddofs[row]], &ddofs, kr)?;
                }
            }
        }
    }
    // Transient: on Γ, u − v_S(d) = 0 with v_S = (d − dⁿ)/(θΔt) − (1 − θ)/θ vⁿ.
    if let (Some(tr), Rows::Coupled) = (&s.transient, rows) {
        let c = 1.0 / (tr.theta * tr.dt);
        for n in (0..mesh.n_owned_nodes).filter(|&n| s.on_structure[n] && vel.node_dof[n] >= 0) {
            for i in 0..D {
                let (ku, kd) = (vel.node_local[n] as usize + i, disp.node_local[n] as usize + i);
                let v_s = (local[kd] - tr.old[kd]) * c - (1.0 - tr.theta) / tr.theta * tr.velocity[kd];
                r[ku] += local[ku] - v_s;
                if let Some(j) = jac.as_deref_mut() {
                    let (du, dd) = (vel.node_dof[n] + i as Int, disp.node_dof[n] + i as Int);
                    j.add_values(&[du], &[du, dd], &[1.0, -c])?;
                }
            }
        }
    }
    Ok((r, min_j))
}
