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

/// The residual only (no Jacobian) of the rows `rows`.
pub(super) fn assemble_residual<const D: usize, const N: usize, const M: usize>(
    s: &Fsi,
    local: &[f64],
    rows: Rows,
) -> Result<(Vec<f64>, f64)> {
    Assembly::<D, N, M>::new(s, local, rows).run(None)
}

pub(super) fn assemble<const D: usize, const N: usize, const M: usize>(
    s: &mut Fsi,
    local: &[f64],
    rows: Rows,
    jacobian: bool,
) -> Result<(Vec<f64>, f64)> {
    if !jacobian {
        return assemble_residual::<D, N, M>(s, local, rows);
    }
    let mut jac = s.jac.take();
    let out = Assembly::<D, N, M>::new(s, local, rows).run(jac.as_mut());
    s.jac = jac;
    out
}

/// The terms of the transient structure rows that one time step's Newton
/// iterations share, per structure cell: the scalar consistent mass M_ab
/// (N × N, fixed for the reference configuration) and the old-level part
/// −M vⁿ/(θΔt) + (1 − θ) f(dⁿ) (N·D). Valid only while `ready`: between
/// [`Fsi::prepare_structure_step`] and [`Fsi::forget_structure_step`], which
/// bracket the Newton solve (the old level, Δt and θ do not change inside).
#[derive(Default)]
pub(super) struct StructureStep {
    /// The structure-cell index of each mesh cell (`usize::MAX`: fluid).
    slot: Vec<usize>,
    mass: Vec<f64>,
    old_level: Vec<f64>,
    ready: bool,
}

impl StructureStep {
    /// M and the old-level part of cell `c`, when prepared.
    fn cell<const D: usize, const N: usize>(&self, c: usize) -> Option<(&[f64], &[f64])> {
        let k = *self.slot.get(c).filter(|_| self.ready)?;
        let (nn, nd) = (N * N, N * D);
        Some((&self.mass[k * nn..(k + 1) * nn], &self.old_level[k * nd..(k + 1) * nd]))
    }
}

impl Fsi<'_> {
    /// Compute the shared structure terms for the current old level.
    pub(super) fn prepare_structure_step(&mut self) {
        if self.mesh.dim == 2 {
            prepare_structure::<2, 4>(self);
        } else {
            prepare_structure::<3, 8>(self);
        }
    }

    pub(super) fn forget_structure_step(&mut self) {
        if let Some(tr) = self.transient.as_mut() {
            tr.structure.ready = false;
        }
    }
}

fn prepare_structure<const D: usize, const N: usize>(s: &mut Fsi) {
    let Some(mut st) = s.transient.as_mut().map(|tr| std::mem::take(&mut tr.structure)) else {
        return;
    };
    let tr = s.transient.as_ref().expect("transient");
    let e = Q1::<D, N>::new(2);
    let first = st.slot.is_empty();
    let mesh = s.mesh;
    if first {
        let mut k = 0;
        st.slot = (0..mesh.n_cells())
            .map(|c| {
                if s.is_fluid[mesh.cell_region[c] as usize] {
                    usize::MAX
                } else {
                    k += 1;
                    k - 1
                }
            })
            .collect();
        st.mass = vec![0.0; k * N * N];
        st.old_level = vec![0.0; k * N * D];
    }
    let disp = &s.layout.fields[DISPLACEMENT];
    let (mut x, mut d_old, mut r_old) = (vec![0.0; N * D], vec![0.0; N * D], vec![0.0; N * D]);
    let mut v_old = vec![0.0; N * D];
    for c in (0..mesh.n_cells()).filter(|&c| st.slot[c] != usize::MAX) {
        let (k, reg) = (st.slot[c], mesh.cell_region[c] as usize);
        mesh.cell_coords_into(c, &mut x);
        for (a, &n) in mesh.cell(c).iter().enumerate() {
            for i in 0..D {
                let l = disp.node_local[n] as usize + i;
                (d_old[a * D + i], v_old[a * D + i]) = (tr.old[l], tr.velocity[l]);
            }
        }
        let mass = &mut st.mass[k * N * N..(k + 1) * N * N];
        if first {
            solid::scalar_mass_into::<D, N>(&e, &x, s.density[reg], mass);
        }
        let law = s.laws[reg].as_ref().expect("structure regions have a law");
        solid::kernels::cell(&e, &x, &d_old, law, &[0.0; D], &mut r_old, None);
        let out = &mut st.old_level[k * N * D..(k + 1) * N * D];
        for a in 0..N {
            for i in 0..D {
                let mv: f64 = (0..N).map(|b| mass[a * N + b] * v_old[b * D + i]).sum();
                out[a * D + i] = -mv / (tr.theta * tr.dt) + (1.0 - tr.theta) * r_old[a * D + i];
            }
        }
    }
    st.ready = true;
    s.transient.as_mut().expect("transient").structure = st;
}

/// Per-cell work arrays of the assembly, allocated once per assembly.
struct Scratch<const M: usize> {
    /// Reference coordinates X, displacement d and dⁿ, structure velocity vⁿ.
    x: Vec<f64>,
    de: Vec<f64>,
    d_old: Vec<f64>,
    v_old: Vec<f64>,
    /// Displacement rows: element vector, matrix, old-level vector, mass.
    re: Vec<f64>,
    ke: Vec<f64>,
    r_old: Vec<f64>,
    mass: Vec<f64>,
    ddofs: Vec<Int>,
    /// Fluid rows: old (u, p), unknowns (u, p, d), residual, Jacobian row block.
    old: Vec<f64>,
    z: Vec<f64>,
    rf: Vec<f64>,
    kf: Vec<f64>,
    cols: Vec<Int>,
    row_pos: Vec<usize>,
    row_dof: Vec<Int>,
    /// Moved coordinates and grid velocity, f64 and dual.
    moved: Vec<f64>,
    ug: Vec<f64>,
    zd: Vec<Dual<M>>,
    moved_d: Vec<Dual<M>>,
    ug_d: Vec<Dual<M>>,
    rd: Vec<Dual<M>>,
}

impl<const M: usize> Scratch<M> {
    fn new(n: usize, d: usize) -> Self {
        let (nd, nu) = (n * d, n * (d + 1));
        let zero = Dual::<M>::from_f64(0.0);
        Scratch {
            x: vec![0.0; nd],
            de: vec![0.0; nd],
            d_old: vec![0.0; nd],
            v_old: vec![0.0; nd],
            re: vec![0.0; nd],
            ke: vec![0.0; nd * nd],
            r_old: vec![0.0; nd],
            mass: vec![0.0; nd * nd],
            ddofs: vec![0; nd],
            old: vec![0.0; nu],
            z: vec![0.0; M],
            rf: vec![0.0; nu],
            kf: vec![0.0; nu * M],
            cols: vec![0; M],
            row_pos: vec![0; nu],
            row_dof: vec![0; nu],
            moved: vec![0.0; nd],
            ug: vec![0.0; nd],
            zd: vec![zero; M],
            moved_d: vec![zero; nd],
            ug_d: vec![zero; nd],
            rd: vec![zero; nu],
        }
    }
}

/// The fluid cell's residual at the unknowns `z` = (u, p, d), in any
/// number type: the cell moves to x = X + θd + (1−θ)dⁿ with the grid
/// velocity (d − dⁿ)/Δt (transient) or to X + d (steady). With dual
/// numbers seeded in `z` this is the fluid–fluid block and the fluid–mesh
/// shape derivative in one evaluation.
#[allow(clippy::too_many_arguments)]
fn fluid_cell<T: Scalar, const D: usize, const N: usize>(
    e: &Q1<D, N>,
    k: &Coefficients,
    (x, d_old, old): (&[f64], &[f64], &[f64]),
    z: &[T],
    moved: &mut [T],
    ug: &mut [T],
    r: &mut [T],
) {
    let nu = N * (D + 1);
    let (theta, inv_dt) = (k.theta, k.dt.map_or(0.0, |dt| 1.0 / dt));
    for i in 0..N * D {
        moved[i] = z[nu + i] * theta + (x[i] + (1.0 - theta) * d_old[i]);
        ug[i] = (z[nu + i] - d_old[i]) * inv_dt;
    }
    let zero_force = [[0.0; D]; MAX_POINTS];
    let data = CellData {
        x: moved,
        grid_velocity: ug,
        old,
        force_new: &zero_force,
        force_old: &zero_force,
    };
    fluid_kernels::cell_residual(e, &data, k, &z[..nu], r);
}

/// One assembly of the monolithic residual (and Jacobian): the blocks by
/// field pair, cell by cell. `M` = N (2D + 1): velocity and pressure, then
/// displacement.
struct Assembly<'a, 'm, const D: usize, const N: usize, const M: usize> {
    s: &'a Fsi<'m>,
    local: &'a [f64],
    rows: Rows,
    e: Q1<D, N>,
    /// The Neo-Hooke mesh energy is integrated at the corners: its log J
    /// barrier then guards every corner Jacobian (the inversion check's
    /// measure), not only the Gauss points'.
    e_mesh: Q1<D, N>,
    r: Vec<f64>,
    min_j: f64,
    w: Scratch<M>,
}

impl<'a, 'm, const D: usize, const N: usize, const M: usize> Assembly<'a, 'm, D, N, M> {
    fn new(s: &'a Fsi<'m>, local: &'a [f64], rows: Rows) -> Self {
        Assembly {
            s,
            local,
            rows,
            e: Q1::<D, N>::new(2),
            e_mesh: Q1::<D, N>::at_vertices(),
            r: vec![0.0; s.layout.n_local()],
            min_j: f64::INFINITY,
            w: Scratch::new(N, D),
        }
    }

    /// Residual (local vector) and smallest element Jacobian; with `jac`,
    /// the exact tangent.
    fn run(mut self, mut jac: Option<&mut SystemMatrix>) -> Result<(Vec<f64>, f64)> {
        for c in 0..self.s.mesh.n_cells() {
            let fluid = self.s.is_fluid[self.s.mesh.cell_region[c] as usize];
            if !fluid && self.rows == Rows::FluidForces {
                continue;
            }
            self.gather(c);
            if !fluid {
                self.structure_structure(c, jac.as_deref_mut())?;
                continue;
            }
            self.fluid_fluid_and_shape(c, jac.as_deref_mut())?;
            if self.rows != Rows::FluidForces {
                self.mesh_mesh(c, jac.as_deref_mut())?;
            }
        }
        if self.rows == Rows::Coupled {
            self.interface_kinematics(jac)?;
        }
        Ok((self.r, self.min_j))
    }

    /// X, d, dⁿ and the displacement dofs of cell `c`.
    fn gather(&mut self, c: usize) {
        let (s, w) = (self.s, &mut self.w);
        let disp = &s.layout.fields[DISPLACEMENT];
        s.mesh.cell_coords_into(c, &mut w.x);
        w.d_old.fill(0.0);
        for (a, &n) in s.mesh.cell(c).iter().enumerate() {
            for i in 0..D {
                let k = disp.node_local[n] as usize + i;
                w.de[a * D + i] = self.local[k];
                w.ddofs[a * D + i] = disp.node_dof[n] + i as Int;
                if let Some(tr) = &s.transient {
                    w.d_old[a * D + i] = tr.old[k];
                    w.v_old[a * D + i] = tr.velocity[k];
                }
            }
        }
    }

    /// Add the element vector `re` to the displacement rows of cell `c`.
    fn scatter_displacement(&mut self, c: usize) {
        let disp = &self.s.layout.fields[DISPLACEMENT];
        let nodes = self.s.mesh.cell(c);
        for k in 0..N * D {
            self.r[disp.node_local[nodes[k / D]] as usize + k % D] += self.w.re[k];
        }
    }

    /// Structure–structure block: the hyperelastic rows, with
    /// M (d − dⁿ)/(θΔt²) − M vⁿ/(θΔt) + θ f(d) + (1 − θ) f(dⁿ) in time.
    fn structure_structure(&mut self, c: usize, jac: Option<&mut SystemMatrix>) -> Result<()> {
        let s = self.s;
        let reg = s.mesh.cell_region[c] as usize;
        let law = s.laws[reg].as_ref().expect("structure regions have a law");
        let (e, w) = (&self.e, &mut self.w);
        let tangent = jac.is_some().then_some(&mut w.ke[..]);
        let mj = solid::kernels::cell(e, &w.x, &w.de, law, &[0.0; D], &mut w.re, tangent);
        self.min_j = self.min_j.min(mj);
        if let Some(tr) = &s.transient {
            let (theta, dt) = (tr.theta, tr.dt);
            let (mass, old_level) = match tr.structure.cell::<D, N>(c) {
                Some(prepared) => prepared,
                None => {
                    solid::scalar_mass_into::<D, N>(e, &w.x, s.density[reg], &mut w.mass);
                    solid::kernels::cell(e, &w.x, &w.d_old, law, &[0.0; D], &mut w.r_old, None);
                    for k in 0..N * D {
                        let (a, i) = (k / D, k % D);
                        let mv: f64 = (0..N).map(|b| w.mass[a * N + b] * w.v_old[b * D + i]).sum();
                        w.r_old[k] = -mv / (theta * dt) + (1.0 - theta) * w.r_old[k];
                    }
                    (&w.mass[..N * N], &w.r_old[..])
                }
            };
            // M (d − dⁿ)/(θΔt²) + θ f(d) + [−M vⁿ/(θΔt) + (1 − θ) f(dⁿ)]
            let (nd, c2) = (N * D, 1.0 / (theta * dt * dt));
            for k in 0..nd {
                let (a, i) = (k / D, k % D);
                let inertia: f64 = (0..N)
                    .map(|b| mass[a * N + b] * (w.de[b * D + i] - w.d_old[b * D + i]))
                    .sum();
                w.re[k] = inertia * c2 + theta * w.re[k] + old_level[k];
            }
            if jac.is_none() {
                return self.finish_structure(c, None);
            }
            for kk in w.ke.iter_mut() {
                *kk *= theta;
            }
            for a in 0..N {
                for b in 0..N {
                    for i in 0..D {
                        w.ke[(a * D + i) * nd + b * D + i] += mass[a * N + b] * c2;
                    }
                }
            }
        }
        self.finish_structure(c, jac)
    }

    /// Scatter the structure cell's rows, and its block with `jac`.
    fn finish_structure(&mut self, c: usize, jac: Option<&mut SystemMatrix>) -> Result<()> {
        self.scatter_displacement(c);
        if let Some(j) = jac {
            j.add_values(&self.w.ddofs, &self.w.ddofs, &self.w.ke)?;
        }
        Ok(())
    }

    /// The fluid unknowns of cell `c`, their columns, and the rows the
    /// fluid equations go to. Γ: the momentum rows join the structure's
    /// displacement rows (the traction balance, weakly).
    fn fluid_dofs(&mut self, c: usize) {
        let (s, w, local) = (self.s, &mut self.w, self.local);
        let f = &s.layout.fields;
        let (disp, vel, pres) = (&f[DISPLACEMENT], &f[VELOCITY], &f[PRESSURE]);
        let (nv, nu) = (D + 1, N * (D + 1));
        for (a, &n) in s.mesh.cell(c).iter().enumerate() {
            let redirect = self.rows == Rows::Coupled && s.on_structure[n];
            for i in 0..D {
                w.z[a * nv + i] = local[vel.node_local[n] as usize + i];
                w.cols[a * nv + i] = vel.node_dof[n] + i as Int;
                let (pos, dof) = if redirect {
                    (disp.node_local[n] as usize + i, disp.node_dof[n] + i as Int)
                } else {
                    (vel.node_local[n] as usize + i, vel.node_dof[n] + i as Int)
                };
                w.row_pos[a * nv + i] = pos;
                w.row_dof[a * nv + i] = dof;
                w.cols[nu + a * D + i] = disp.node_dof[n] + i as Int;
                w.z[nu + a * D + i] = w.de[a * D + i];
            }
            w.z[a * nv + D] = local[pres.node_local[n] as usize];
            w.cols[a * nv + D] = pres.node_dof[n];
            w.row_pos[a * nv + D] = pres.node_local[n] as usize;
            w.row_dof[a * nv + D] = pres.node_dof[n];
            w.old[a * nv..(a + 1) * nv].fill(0.0);
            if let Some(tr) = &s.transient {
                for i in 0..D {
                    w.old[a * nv + i] = tr.old[vel.node_local[n] as usize + i];
                }
                w.old[a * nv + D] = tr.old[pres.node_local[n] as usize];
            }
        }
    }

    /// Fluid–fluid block and the fluid–mesh ALE shape derivative: the
    /// stabilised Navier–Stokes rows of cell `c` on the moved cell,
    /// differentiated (with dual numbers) in u, p and d at once.
    fn fluid_fluid_and_shape(&mut self, c: usize, jac: Option<&mut SystemMatrix>) -> Result<()> {
        let s = self.s;
        let reg = s.mesh.cell_region[c] as usize;
        let (dt, theta) = s.transient.as_ref().map_or((None, 1.0), |t| (Some(t.dt), t.theta));
        let k = Coefficients {
            density: s.density[reg],
            viscosity: s.viscosity[reg],
            dt,
            theta,
            laplacian: s.laplacian,
            mesh_moves: true,
        };
        self.fluid_dofs(c);
        let (e, w) = (&self.e, &mut self.w);
        let nu = N * (D + 1);
        let known = (&w.x[..], &w.d_old[..], &w.old[..]);
        match jac {
            Some(j) => {
                for (i, zi) in w.zd.iter_mut().enumerate() {
                    *zi = Dual::variable(w.z[i], i);
                }
                fluid_cell(e, &k, known, &w.zd, &mut w.moved_d, &mut w.ug_d, &mut w.rd);
                for i in 0..nu {
                    w.rf[i] = w.rd[i].v;
                    w.kf[i * M..(i + 1) * M].copy_from_slice(&w.rd[i].d);
                }
                for i in 0..N * D {
                    w.moved[i] = w.moved_d[i].v;
                }
                j.add_values(&w.row_dof, &w.cols, &w.kf)?;
                self.interface_velocity_diagonal(c, j)?;
            }
            None => fluid_cell(e, &k, known, &w.z, &mut w.moved, &mut w.ug, &mut w.rf),
        }
        let corners: [&[f64]; N] = std::array::from_fn(|a| &self.w.moved[a * D..(a + 1) * D]);
        self.min_j = self.min_j.min(crate::mesh::corner_jacobian_min(D, &corners));
        for i in 0..nu {
            self.r[self.w.row_pos[i]] += self.w.rf[i];
        }
        Ok(())
    }

    /// The fluid momentum rows of Γ went to the displacement rows; the Γ
    /// velocity rows get their own equation (identity when steady, the
    /// kinematic row in time), so their diagonal must exist.
    fn interface_velocity_diagonal(&self, c: usize, j: &mut SystemMatrix) -> Result<()> {
        if self.rows != Rows::Coupled {
            return Ok(());
        }
        let nv = D + 1;
        for (a, &n) in self.s.mesh.cell(c).iter().enumerate() {
            if self.s.on_structure[n] {
                for i in 0..D {
                    let col = self.w.cols[a * nv + i];
                    j.add_values(&[col], &[col], &[0.0])?;
                }
            }
        }
        Ok(())
    }

    /// Mesh–mesh block on the displacement rows of fluid-only nodes: linear
    /// pseudo-elasticity K d, or a Neo-Hooke pseudo-solid (its energy grows
    /// without bound as a cell collapses).
    fn mesh_mesh(&mut self, c: usize, mut jac: Option<&mut SystemMatrix>) -> Result<()> {
        let s = self.s;
        let (lambda, mu) = s.ale_lame[c];
        let nd = N * D;
        let w = &mut self.w;
        if s.ale_neo_hooke {
            let law = Law::NeoHooke { lambda, mu };
            let tangent = jac.is_some().then_some(&mut w.ke[..]);
            solid::kernels::cell(&self.e_mesh, &w.x, &w.de, &law, &[0.0; D], &mut w.re, tangent);
        } else {
            ale::kernels::stiffness(&self.e, &w.x, lambda, mu, &mut w.ke);
            for row in 0..nd {
                w.re[row] = w.ke[row * nd..(row + 1) * nd]
                    .iter()
                    .zip(&w.de)
                    .map(|(k, d)| k * d)
                    .sum::<f64>();
            }
        }
        let disp = &s.layout.fields[DISPLACEMENT];
        for (a, &n) in s.mesh.cell(c).iter().enumerate() {
            if s.on_structure[n] {
                continue;
            }
            for i in 0..D {
                let row = a * D + i;
                self.r[disp.node_local[n] as usize + i] += w.re[row];
                if let Some(j) = jac.as_deref_mut() {
                    j.add_values(&[w.ddofs[row]], &w.ddofs, &w.ke[row * nd..(row + 1) * nd])?;
                }
            }
        }
        Ok(())
    }

    /// Interface rows in time: on Γ, w (u − v_S(d)) = 0 with
    /// v_S = (d − dⁿ)/(θΔt) − (1 − θ)/θ vⁿ (the kinematic condition) and
    /// w the size of the momentum row it replaces (`kinematic_weights`).
    fn interface_kinematics(&mut self, mut jac: Option<&mut SystemMatrix>) -> Result<()> {
        let (s, local) = (self.s, self.local);
        let Some(tr) = &s.transient else {
            return Ok(()); // steady: u = 0 on Γ, a Dirichlet row
        };
        let (vel, disp) = (&s.layout.fields[VELOCITY], &s.layout.fields[DISPLACEMENT]);
        let c = 1.0 / (tr.theta * tr.dt);
        for n in (0..s.mesh.n_owned_nodes).filter(|&n| s.on_structure[n] && vel.node_dof[n] >= 0) {
            let [mass, stiffness] = s.kinematic_weights[n];
            let w = mass * c + stiffness;
            for i in 0..D {
                let (ku, kd) = (vel.node_local[n] as usize + i, disp.node_local[n] as usize + i);
                let v_s = (local[kd] - tr.old[kd]) * c - (1.0 - tr.theta) / tr.theta * tr.velocity[kd];
                self.r[ku] += w * (local[ku] - v_s);
                if let Some(j) = jac.as_deref_mut() {
                    let (du, dd) = (vel.node_dof[n] + i as Int, disp.node_dof[n] + i as Int);
                    j.add_values(&[du], &[du, dd], &[w, -w * c])?;
                }
            }
        }
        Ok(())
    }
}
