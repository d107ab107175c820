//! Assembly loops over cells and faces: residuals, Jacobian (CSR image),
//! natural-condition terms and integrals.

use super::*;

/// Element data of one cell, gathered from local arrays into buffers
/// reused from cell to cell.
pub(super) struct Gathered<const D: usize, const N: usize> {
    /// Local positions of the cell's unknowns.
    pub pos: [Int; N],
    /// Node coordinates (N × D).
    pub x: Vec<f64>,
    pub phi: [f64; N],
    /// Fluid and grid velocity at the nodes (zero without flow or motion).
    pub u: [[f64; D]; N],
    pub ug: [[f64; D]; N],
}

impl<const D: usize, const N: usize> Gathered<D, N> {
    pub fn new() -> Self {
        Gathered {
            pos: [0; N],
            x: vec![0.0; N * D],
            phi: [0.0; N],
            u: [[0.0; D]; N],
            ug: [[0.0; D]; N],
        }
    }

    /// Cell `c` at coordinates `xs`, with Φ from `phi_local` and the
    /// velocities `u`, `ug` (empty: no flow or mesh motion).
    #[inline]
    pub fn cell(&mut self, s: &Transport, c: usize, xs: &[f64], phi_local: &[f64], (u, ug): (&[f64], &[f64])) {
        let mesh = s.mesh;
        cell_local_into(mesh, s.field(), c, &mut self.pos);
        let kinematics = !u.is_empty();
        for (a, &n) in mesh.cell(c).iter().enumerate() {
            for i in 0..D {
                self.x[a * D + i] = xs[n * D + i];
                if kinematics {
                    self.u[a][i] = u[n * D + i];
                    self.ug[a][i] = ug[n * D + i];
                }
            }
            self.phi[a] = phi_local[self.pos[a] as usize];
        }
    }

    pub fn state(&self) -> kernels::CellState<'_, D, N> {
        kernels::CellState {
            x: &self.x,
            phi: &self.phi,
            u: &self.u,
            ug: &self.ug,
        }
    }

    /// Add the element vector `re` to the local vector `r`.
    pub fn scatter(&self, re: &[f64; N], r: &mut [f64]) {
        for a in 0..N {
            r[self.pos[a] as usize] += re[a];
        }
    }
}

/// The cells (and their region's model) that an assembly restricted to
/// `only` visits.
fn cells<'s>(s: &'s Transport, only: Option<Form>) -> impl Iterator<Item = (usize, &'s RegionModel)> + 's {
    (0..s.mesh.n_cells())
        .map(move |c| (c, &s.regions[s.mesh.cell_region[c] as usize]))
        .filter(move |(_, m)| only.map_or(true, |f| f == m.form))
}

/// Add one cell's balance integrals to `ints` (reaction, source,
/// convection, dilatation).
fn accumulate(ints: &mut [f64; 4], ci: &kernels::CellIntegrals) {
    for (sum, v) in ints
        .iter_mut()
        .zip([ci.reaction, ci.source, ci.convection, ci.dilatation])
    {
        *sum += v;
    }
}

/// Explicit residual (local vector) and old-level balance integrals.
pub(super) fn assemble_explicit<const D: usize, const N: usize, const NF: usize>(
    s: &Transport,
    t_old: f64,
    only: Option<Form>,
) -> Result<(Vec<f64>, [f64; 4])> {
    let e = Q1::<D, N>::new(2);
    let face = FaceQ1::<D, NF>::new(2);
    let theta = s.theta;
    let mut r = vec![0.0; s.layout.n_local()];
    let mut g = Gathered::<D, N>::new();
    let mut re = [0.0; N];
    let mut ints = [0.0; 4];
    for (c, model) in cells(s, only) {
        g.cell(s, c, &s.x_eval, &s.phi_old, (s.kin(&s.u_old), s.kin(&s.ug)));
        let src = |p: &[f64]| model.source.eval(p, t_old);
        let ci = kernels::cell_explicit(&e, &g.state(), model, &src, theta, &mut re);
        g.scatter(&re, &mut r);
        accumulate(&mut ints, &ci);
    }
    if only.is_none() {
        natural_terms::<D, NF>(s, &face, &s.x_eval, &s.phi_old, t_old, 1.0 - theta, &mut r, None);
    }
    Ok((r, ints))
}

/// Natural-condition contributions (scaled by `weight`) into the local
/// residual `r`, and their Jacobian into `jac` (CSR values) when given.
#[allow(clippy::too_many_arguments)]
pub(super) fn natural_terms<const D: usize, const NF: usize>(
    s: &Transport,
    face: &FaceQ1<D, NF>,
    xs: &[f64],
    phi_local: &[f64],
    t: f64,
    weight: f64,
    r: &mut [f64],
    mut jac: Option<&mut [f64]>,
) -> Vec<f64> {
    let mesh = s.mesh;
    let field = s.field();
    let mut inflow = vec![0.0; s.bcs.len()];
    let mut xf = vec![0.0; NF * D];
    let mut kf = vec![0.0; NF * NF];
    let mut lf = vec![0.0; NF];
    for f in 0..mesh.n_faces() {
        for (bi, b) in s.bcs.iter().enumerate() {
            let alpha = match b.kind {
                BcKind::Dirichlet => continue,
                BcKind::Neumann => 0.0,
                BcKind::Robin(a) => a,
            };
            if !b.tags.contains(&mesh.face_tag[f]) {
                continue;
            }
            for (a, &n) in mesh.face(f).iter().enumerate() {
                xf[a * D..(a + 1) * D].copy_from_slice(&xs[n * D..(n + 1) * D]);
            }
            let scale = if alpha > 0.0 { alpha } else { 1.0 };
            let h = kernels::face_terms(
                face,
                &xf,
                alpha,
                |p| scale * b.value.eval(&p[..D], t),
                Some(&mut kf[..]),
                &mut lf,
            );
            let nodes = mesh.face(f);
            let mut robin_total = 0.0;
            for (a, &na) in nodes.iter().enumerate() {
                let pa = field.node_local[na] as usize;
                // −∫ h N_a, plus Robin α ∫ Φ N_a.
                let mut robin = 0.0;
                for (bb, &nb) in nodes.iter().enumerate() {
                    robin += kf[a * NF + bb] * phi_local[field.node_local[nb] as usize];
                }
                robin_total += robin;
                r[pa] += weight * (robin - lf[a]);
            }
            // Inflow through this face: ∫ h − α ∫ Φ (Robin), ∫ h (Neumann).
            inflow[bi] += h - robin_total;
            if let Some(j) = jac.as_deref_mut() {
                if alpha > 0.0 {
                    let scaled: Vec<f64> = kf.iter().map(|v| v * weight).collect();
                    s.pattern.add_block(nodes, &scaled, j);
                }
            }
        }
    }
    inflow
}

/// ∫_Γ N_a over this rank's faces with tag `tag`: (global dofs, values).
pub(super) fn face_areas<const D: usize, const N: usize, const NF: usize>(
    s: &Transport,
    tag: u32,
) -> (Vec<Int>, Vec<f64>) {
    let face = FaceQ1::<D, NF>::new(2);
    let mesh = s.mesh;
    let field = s.field();
    let mut xf = vec![0.0; NF * D];
    let mut kf = vec![0.0; NF * NF];
    let mut lf = vec![0.0; NF];
    let (mut idx, mut val) = (Vec::new(), Vec::new());
    for f in 0..mesh.n_faces() {
        if mesh.face_tag[f] != tag {
            continue;
        }
        for (a, &n) in mesh.face(f).iter().enumerate() {
            xf[a * D..(a + 1) * D].copy_from_slice(&s.x_new[n * D..(n + 1) * D]);
        }
        kernels::face_terms(&face, &xf, 0.0, |_| 1.0, Some(&mut kf[..]), &mut lf);
        for (a, &n) in mesh.face(f).iter().enumerate() {
            idx.push(field.node_dof[n]);
            val.push(lf[a]);
        }
    }
    (idx, val)
}

pub(super) type Implicit = (Vec<f64>, Option<Vec<f64>>, [f64; 4], f64);

/// Full residual (local vector: implicit + `r_old`), Jacobian values (CSR
/// image), new-level balance integrals and the smallest cell Jacobian.
#[allow(clippy::too_many_arguments)]
/// `RES`: compute the residual (else only the Jacobian, which the
/// compiler then assembles without any residual work).
pub(super) fn assemble_implicit<const D: usize, const N: usize, const NF: usize, const RES: bool>(
    s: &Transport,
    phi_local: &[f64],
    r_old: &[f64],
    t_old: f64,
    t_new: f64,
    with_jacobian: bool,
    only: Option<Form>,
) -> Implicit {
    let with_residual = RES;
    let e = Q1::<D, N>::new(2);
    let face = FaceQ1::<D, NF>::new(2);
    let mesh = s.mesh;
    let mut r = if with_residual {
        r_old.to_vec()
    } else {
        vec![0.0; s.layout.n_local()]
    };
    let mut jv = if with_jacobian {
        vec![0.0; s.pattern.n_values()]
    } else {
        Vec::new()
    };
    let mut g = Gathered::<D, N>::new();
    let mut phio = [0.0; N];
    let mut re = [0.0; N];
    let mut je = vec![0.0; N * N];
    let mut ints = [0.0; 4];
    let mut min_det = f64::INFINITY;
    for (c, model) in cells(s, only) {
        g.cell(s, c, &s.x_eval, phi_local, (s.kin(&s.u_new), s.kin(&s.ug)));
        if RES {
            for a in 0..N {
                phio[a] = s.phi_old[g.pos[a] as usize];
            }
        }
        let src_new = |p: &[f64]| model.source.eval(p, t_new);
        let src_old = |p: &[f64]| model.source.eval(p, t_old);
        let (ci, det) = kernels::cell_implicit(
            &e,
            &g.state(),
            &phio,
            model,
            &src_new,
            &src_old,
            s.dt,
            s.theta,
            s.supg,
            with_residual.then_some(&mut re),
            with_jacobian.then_some(&mut je[..]),
        );
        min_det = min_det.min(det);
        if with_residual {
            g.scatter(&re, &mut r);
        }
        if with_jacobian {
            s.pattern.add_cell(mesh, c, &je, &mut jv);
        }
        accumulate(&mut ints, &ci);
    }
    let theta = if s.dt.is_some() { s.theta } else { 1.0 };
    if only.is_none() {
        natural_terms::<D, NF>(
            s,
            &face,
            &s.x_eval,
            phi_local,
            t_new,
            theta,
            &mut r,
            with_jacobian.then_some(&mut jv[..]),
        );
    }
    (r, with_jacobian.then_some(jv), ints, min_det)
}

/// ∫ (Neumann/Robin inflow) per boundary condition on this rank's faces for
/// configuration `xs`.
pub(super) fn natural_flux<const D: usize, const N: usize, const NF: usize>(
    s: &Transport,
    xs: &[f64],
    phi_local: &[f64],
    t: f64,
) -> Vec<f64> {
    let face = FaceQ1::<D, NF>::new(2);
    let mut scratch = vec![0.0; s.layout.n_local()];
    natural_terms::<D, NF>(s, &face, xs, phi_local, t, 0.0, &mut scratch, None)
}

/// ∫ Σ N_a v_a over owned cells (optionally one region) for a local vector `v`.
pub(super) fn integrate_local<const D: usize, const N: usize, const NF: usize>(
    s: &Transport,
    xs: &[f64],
    v: &[f64],
    region: Option<u32>,
) -> f64 {
    let e = Q1::<D, N>::new(2);
    let mesh = s.mesh;
    let mut g = Gathered::<D, N>::new();
    let mut total = 0.0;
    for c in 0..mesh.n_cells() {
        if region.is_some_and(|r| r != mesh.cell_region[c]) {
            continue;
        }
        g.cell(s, c, xs, v, (&[], &[]));
        total += kernels::cell_mass_times(&e, &g.x, &g.phi);
    }
    total
}

pub(super) fn error_integrals<const D: usize, const N: usize, const NF: usize>(
    s: &Transport,
    local: &[f64],
    exact: &Expr,
    grads: &[Expr],
    t: f64,
) -> (f64, f64) {
    let e = Q1::<D, N>::new(4);
    let mut cell = Gathered::<D, N>::new();
    let mut g = [[0.0; D]; N];
    let (mut l2, mut h1) = (0.0, 0.0);
    for c in 0..s.mesh.n_cells() {
        cell.cell(s, c, &s.x_new, local, (&[], &[]));
        let x = &cell.x;
        for q in 0..e.rule.len() {
            let det = e.gradients(q, x, &mut g);
            let w = det * e.rule.weights[q];
            let p = e.position(q, x);
            let mut uh = 0.0;
            let mut guh = [0.0; D];
            for a in 0..N {
                let ua = cell.phi[a];
                uh += e.values[q][a] * ua;
                for i in 0..D {
                    guh[i] += g[a][i] * ua;
                }
            }
            let du = uh - exact.eval(&p[..D], t);
            l2 += w * du * du;
            for i in 0..D {
                let dg = guh[i] - grads[i].eval(&p[..D], t);
                h1 += w * dg * dg;
            }
        }
    }
    (l2, h1)
}
