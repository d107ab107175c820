//! The growth step's mesh motion: one pseudo-elastic solve, split into
//! sub-steps while cells would distort too much.

use super::*;

/// The mesh after a growth step, and how the move went.
pub(super) struct Moved {
    pub(super) coords: Vec<f64>,
    pub(super) sub_steps: usize,
    pub(super) jacobian_ratio: f64,
    pub(super) aspect: f64,
    /// Bytes each rank received to build the moved mesh's coordinates.
    pub(super) whole_mesh_bytes: usize,
}

/// Pseudo-elastic motion of the whole mesh with the prescribed components
/// `constraints` (by mesh node × D + component; where the first map, Γ's,
/// and the second, this rank's zeros on the other boundaries, both have a
/// component, the first holds). When a cell would shrink
/// below `min_jacobian_ratio` of its Jacobian, the step is split into 2, 4,
/// … sub-steps, each solved on the mesh the previous one left.
#[allow(clippy::too_many_arguments)]
pub(super) fn move_mesh(
    lc: &LoadedCase,
    g: &GrowthSection,
    mesh: &Mesh,
    part: &[usize],
    constraints: [&BTreeMap<usize, f64>; 2],
    step: usize,
    out_dir: &Path,
    world: &SimpleCommunicator,
) -> Result<Moved> {
    let (rank, size) = (world.rank() as usize, world.size() as usize);
    let d = mesh.dim;
    let spec = [FieldSpec {
        name: "displacement".into(),
        ncomp: d,
        regions: vec![],
    }];
    let mut worst_seen = f64::INFINITY;
    let mut whole_mesh_bytes = 0;
    for splits in 0..=g.max_splits {
        let n_sub = 1usize << splits;
        let mut cur = mesh.clone();
        let (mut ok, mut worst, mut aspect) = (true, f64::INFINITY, 1.0f64);
        for _ in 0..n_sub {
            let local = LocalMesh::distribute(&cur, part, rank, size);
            let layout = DofLayout::build(&cur, part, &local, &spec).map_err(Error::input)?;
            let field = layout.fields[0].clone();
            let mut motion = MeshMotion::new(&local, layout, world, lc.case.ale.poisson, lc.case.ale.stiffening)?;
            let (mut idx, mut val) = (Vec::new(), Vec::new());
            for l in 0..local.n_nodes() {
                let m = local.node_original[l];
                for i in 0..d {
                    let k = m * d + i;
                    if let Some(v) = constraints[0].get(&k).or_else(|| constraints[1].get(&k)) {
                        idx.push(field.node_dof[l] + i as crate::petsc::Int);
                        val.push(v / n_sub as f64);
                    }
                }
            }
            let disp = motion.solve(&idx, &val)?;
            let dense = dense::gather_nodes(world, &local, &disp, d, cur.n_nodes());
            whole_mesh_bytes += 8 * dense.len();
            let moved: Vec<f64> = cur.coords.iter().zip(&dense).map(|(x, u)| x + u).collect();
            let (ratio, asp) = growth::quality_after_move(&cur, &moved);
            worst = worst.min(ratio);
            if ratio < g.min_jacobian_ratio {
                ok = false;
                break;
            }
            aspect = asp;
            cur.coords = moved;
        }
        worst_seen = worst;
        if ok {
            return Ok(Moved {
                coords: cur.coords,
                sub_steps: n_sub,
                jacobian_ratio: worst,
                aspect,
                whole_mesh_bytes,
            });
        }
        if splits < g.max_splits {
            info!(
                "growth step {}: a cell would keep {worst:.3e} of its Jacobian (limit {}); splitting into {} sub-steps",
                step + 1,
                g.min_jacobian_ratio,
                2 * n_sub
            );
        }
    }
    Err(Error::runtime(format!(
        "growth step {}: the mesh cannot follow the growth (a cell keeps {worst_seen:.3e} of its Jacobian even in {} sub-steps, limit growth.min_jacobian_ratio = {}); lower growth.dt_bio or the growth coefficients, or remesh. The last good state is {}",
        step + 1,
        1usize << g.max_splits,
        g.min_jacobian_ratio,
        if step == 0 {
            "the initial mesh (no checkpoint yet)".to_string()
        } else {
            checkpoint::path_for(out_dir, step).display().to_string()
        }
    )))
}
