//! Pseudo-elastic mesh motion (paper eqs. 5–10): the fluid mesh (and, in a
//! growth step, the structure mesh) is a linear elastic body driven by
//! prescribed boundary displacements,
//!
//! ```text
//!   ∇·σ_G = 0,   σ_G = λ_c tr(ε) I + 2 μ_c ε,   ε = ½(∇d + ∇dᵀ),
//! ```
//!
//! with Jacobian-based stiffening: cell c gets (λ, μ) × (V̄ / V_c)^χ
//! (V̄ the mean cell volume, χ = `ale.stiffening`), so small cells, usually
//! those at the moving interface, deform less and stay valid. χ = 0 is
//! plain linear elasticity. Young's modulus drops out (only the ratio of
//! the coefficients matters); the Poisson ratio is `ale.poisson`. Solved by
//! CG under the prefix `-ale_` (GAMG with the rigid-body near-null space).

use crate::error::{Error, Result};
use crate::fem::sparsity::preallocate;
use crate::fem::{DofLayout, Q1};
use crate::mesh::LocalMesh;
use crate::petsc::{Int, Ksp, Matrix, NullSpace, Options, Vector};
use crate::physics::materials::lame;
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

pub const DEFAULT_OPTIONS: &str =
    "-ale_ksp_type cg -ale_pc_type gamg -ale_ksp_rtol 1e-12 -ale_ksp_atol 1e-300 -ale_ksp_max_it 2000";

pub mod kernels {
    //! Element stiffness of linear elasticity.
    use crate::fem::Q1;

    /// `k[(a*D+i)*(N*D) + b*D+j] = ∫ λ ∂_i N_a ∂_j N_b + μ (δ_ij ∇N_a·∇N_b + ∂_j N_a ∂_i N_b)`
    /// for node coordinates `x` (N × D).
    pub fn stiffness<const D: usize, const N: usize>(e: &Q1<D, N>, x: &[f64], lambda: f64, mu: f64, k: &mut [f64]) {
        let nd = N * D;
        k[..nd * nd].fill(0.0);
        let mut g = [[0.0; D]; N];
        for q in 0..e.rule.len() {
            let w = e.gradients(q, x, &mut g) * e.rule.weights[q];
            for a in 0..N {
                for b in 0..N {
                    let dot: f64 = (0..D).map(|l| g[a][l] * g[b][l]).sum();
                    for i in 0..D {
                        let row = (a * D + i) * nd + b * D;
                        for j in 0..D {
                            let mut v = lambda * g[a][i] * g[b][j] + mu * g[a][j] * g[b][i];
                            if i == j {
                                v += mu * dot;
                            }
                            k[row + j] += w * v;
                        }
                    }
                }
            }
        }
    }
}

/// Cell volume (reference configuration).
fn volume<const D: usize, const N: usize>(e: &Q1<D, N>, x: &[f64]) -> f64 {
    let mut g = [[0.0; D]; N];
    (0..e.rule.len())
        .map(|q| e.gradients(q, x, &mut g) * e.rule.weights[q])
        .sum()
}

/// The mesh-motion operator of a distributed mesh and its solver.
pub struct MeshMotion<'m> {
    mesh: &'m LocalMesh,
    comm: &'m SimpleCommunicator,
    layout: DofLayout,
    stiffness: Matrix,
    ksp: Ksp,
    _near_null: NullSpace,
    pub last_iterations: usize,
}

impl<'m> MeshMotion<'m> {
    /// `layout` has one field with D components on every node.
    pub fn new(
        mesh: &'m LocalMesh,
        layout: DofLayout,
        comm: &'m SimpleCommunicator,
        poisson: f64,
        stiffening: f64,
    ) -> Result<Self> {
        Options::insert_defaults(DEFAULT_OPTIONS)?;
        let n = layout.n_owned;
        let pre = preallocate(mesh, &layout, |_, _, _| true);
        let mut stiffness = Matrix::aij(comm, n, n, &pre.diag, &pre.offdiag)?;
        stiffness.set_block_size(mesh.dim)?;
        if mesh.dim == 2 {
            assemble::<2, 4>(mesh, &layout, comm, poisson, stiffening, &mut stiffness)?;
        } else {
            assemble::<3, 8>(mesh, &layout, comm, poisson, stiffening, &mut stiffness)?;
        }
        stiffness.assemble()?;
        let near_null = super::rigid_body_modes(comm, mesh, &layout)?;
        stiffness.set_near_null_space(&near_null)?;
        let ksp = Ksp::new(comm, "ale_")?;
        Ok(MeshMotion {
            mesh,
            comm,
            layout,
            stiffness,
            ksp,
            _near_null: near_null,
            last_iterations: 0,
        })
    }

    /// Displacement of every owned node (node-major) for prescribed values
    /// `(global dof, value)` on the constrained dofs (every rank may name
    /// any of them; a rank's own rows are taken from where they are set).
    pub fn solve(&mut self, constrained: &[Int], values: &[f64]) -> Result<Vec<f64>> {
        let n = self.layout.n_owned;
        let mut x = Vector::new(self.comm, n)?;
        x.set_all(0.0)?;
        x.set_values(constrained, values)?;
        x.assemble()?;
        let rows = super::owned_rows_among(self.comm, &self.layout, constrained)?;
        // Over all ranks: a rank whose part touches no prescribed node has
        // none of its own, and every rank must reach the solve below.
        let mut prescribed = 0u64;
        self.comm
            .all_reduce_into(&(rows.len() as u64), &mut prescribed, SystemOperation::sum());
        if prescribed == 0 {
            return Err(Error::input(
                "mesh motion: no boundary displacement prescribed; add a dirichlet [[boundary]]".to_string(),
            ));
        }
        let mut a = self.stiffness.duplicate(true)?;
        let mut b = Vector::new(self.comm, n)?;
        b.set_all(0.0)?;
        // Rows and columns of the prescribed dofs out; b carries −K_fc d_c.
        a.zero_rows_columns(&rows, 1.0, &x, &mut b)?;
        self.ksp.set_operators(&a, &a)?;
        self.ksp.set_from_options()?;
        let mut d = Vector::new(self.comm, n)?;
        d.copy_from(&x)?;
        self.ksp.set_initial_guess_nonzero(true)?;
        let stats = self.ksp.solve(&b, &mut d)?;
        self.last_iterations = stats.iterations;
        let field = &self.layout.fields[0];
        let dim = self.mesh.dim;
        let start = self.layout.rank_start;
        let no = self.mesh.n_owned_nodes;
        Ok(d.read(|v| {
            let mut out = vec![0.0; no * dim];
            for l in 0..no {
                for i in 0..dim {
                    out[l * dim + i] = v[field.node_dof[l] as usize - start + i];
                }
            }
            out
        })?)
    }

    pub fn ksp_description(&self) -> Result<String> {
        Ok(format!("{} + {}", self.ksp.ksp_type()?, self.ksp.pc_type()?))
    }
}

fn assemble<const D: usize, const N: usize>(
    mesh: &LocalMesh,
    layout: &DofLayout,
    comm: &SimpleCommunicator,
    poisson: f64,
    stiffening: f64,
    k: &mut Matrix,
) -> Result<()> {
    let e = Q1::<D, N>::new(2);
    let field = &layout.fields[0];
    let nd = N * D;
    let mut x = vec![0.0; nd];
    let volumes: Vec<f64> = (0..mesh.n_cells())
        .map(|c| {
            mesh.cell_coords_into(c, &mut x);
            volume(&e, &x)
        })
        .collect();
    let (mut total, mut count) = (0.0f64, 0u64);
    comm.all_reduce_into(&volumes.iter().sum::<f64>(), &mut total, SystemOperation::sum());
    comm.all_reduce_into(&(volumes.len() as u64), &mut count, SystemOperation::sum());
    let mean = total / count.max(1) as f64;
    let (lambda, mu) = lame(1.0, poisson);
    let mut ke = vec![0.0; nd * nd];
    let mut dofs = vec![0 as Int; nd];
    for c in 0..mesh.n_cells() {
        mesh.cell_coords_into(c, &mut x);
        let factor = (mean / volumes[c]).powf(stiffening);
        kernels::stiffness(&e, &x, factor * lambda, factor * mu, &mut ke);
        for (a, &n) in mesh.cell(c).iter().enumerate() {
            for i in 0..D {
                dofs[a * D + i] = field.node_dof[n] + i as Int;
            }
        }
        k.add_values(&dofs, &dofs, &ke)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::kernels::stiffness;
    use crate::fem::Q1;

    /// Rigid translations and infinitesimal rotations cost no energy; the
    /// stiffness is symmetric.
    #[test]
    fn rigid_modes_are_in_the_kernel() {
        let e = Q1::<2, 4>::new(2);
        let x = [0.0, 0.0, 1.1, 0.1, 1.2, 1.3, -0.1, 0.9];
        let mut k = [0.0; 64];
        stiffness(&e, &x, 1.3, 0.7, &mut k);
        let modes: [[f64; 8]; 3] = [
            [1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0],
            [0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0],
            [-x[1], x[0], -x[3], x[2], -x[5], x[4], -x[7], x[6]],
        ];
        for m in &modes {
            for r in 0..8 {
                let f: f64 = (0..8).map(|c| k[r * 8 + c] * m[c]).sum();
                assert!(f.abs() < 1e-13, "{f}");
            }
        }
        for r in 0..8 {
            for c in 0..8 {
                assert!((k[r * 8 + c] - k[c * 8 + r]).abs() < 1e-14);
            }
        }
    }

    #[test]
    fn rigid_modes_are_in_the_kernel_3d() {
        let e = Q1::<3, 8>::new(2);
        // Unit cube in Gmsh order, perturbed.
        let mut x = [0.0; 24];
        for a in 0..8 {
            let corner = [
                (a % 4 == 1 || a % 4 == 2) as u8 as f64,
                (a % 4 >= 2) as u8 as f64,
                (a >= 4) as u8 as f64,
            ];
            for i in 0..3 {
                x[a * 3 + i] = corner[i] + 0.05 * ((a * 3 + i) % 4) as f64;
            }
        }
        let mut k = vec![0.0; 24 * 24];
        stiffness(&e, &x, 2.0, 0.5, &mut k);
        // Rotation about z.
        let mut m = [0.0; 24];
        for a in 0..8 {
            m[a * 3] = -x[a * 3 + 1];
            m[a * 3 + 1] = x[a * 3];
        }
        for r in 0..24 {
            let f: f64 = (0..24).map(|c| k[r * 24 + c] * m[c]).sum();
            assert!(f.abs() < 1e-13, "{f}");
        }
    }
}
