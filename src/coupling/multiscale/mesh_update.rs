//! The growth step's mesh motion: one pseudo-elastic solve on the
//! distributed mesh, split into sub-steps while cells would distort too
//! much.

use super::*;
use crate::petsc::GhostedVector;

/// The part after a growth step, and how the move went.
pub(super) struct Moved {
    /// Coordinates of every local node (owned and ghost) of the part.
    pub(super) coords: Vec<f64>,
    pub(super) sub_steps: usize,
    pub(super) jacobian_ratio: f64,
    pub(super) aspect: f64,
}

/// Pseudo-elastic motion of the mesh, solved on the part `local`, with the
/// prescribed components `constraints` (by mesh node × D + component;
/// where the first map, Γ's, and the second, this rank's zeros on the
/// other boundaries, both have a component, the first holds). When a cell
/// would shrink below `min_jacobian_ratio` of its Jacobian, the step is
/// split into 2, 4, … sub-steps, each solved on the mesh the previous one
/// left.
#[allow(clippy::too_many_arguments)]
pub(super) fn move_mesh(
    lc: &LoadedCase,
    g: &GrowthSection,
    local: &LocalMesh,
    constraints: [&BTreeMap<usize, f64>; 2],
    step: usize,
    out_dir: &Path,
    world: &SimpleCommunicator,
) -> Result<Moved> {
    let d = local.dim;
    let spec = [FieldSpec {
        name: "displacement".into(),
        ncomp: d,
        regions: vec![],
    }];
    let layout = DofLayout::distributed(local, &spec, world).map_err(Error::input)?;
    let field = layout.fields[0].clone();
    let (mut idx, mut prescribed) = (Vec::new(), Vec::new());
    for l in 0..local.n_nodes() {
        let m = local.node_original[l];
        for i in 0..d {
            let k = m * d + i;
            if let Some(v) = constraints[0].get(&k).or_else(|| constraints[1].get(&k)) {
                idx.push(field.node_dof[l] + i as crate::petsc::Int);
                prescribed.push(*v);
            }
        }
    }
    let mut worst_seen = f64::INFINITY;
    for splits in 0..=g.max_splits {
        let n_sub = 1usize << splits;
        let val: Vec<f64> = prescribed.iter().map(|v| v / n_sub as f64).collect();
        let mut cur = local.clone();
        let (mut ok, mut worst, mut aspect) = (true, f64::INFINITY, 1.0f64);
        for _ in 0..n_sub {
            let mut motion = MeshMotion::new(&cur, layout.clone(), world, lc.case.ale.poisson, lc.case.ale.stiffening)?;
            let disp = motion.solve(&idx, &val)?;
            let at_nodes = with_ghosts(world, &layout, &disp)?;
            let moved: Vec<f64> = cur.coords.iter().zip(&at_nodes).map(|(x, u)| x + u).collect();
            let (ratio, asp) = quality_over_ranks(&cur, &moved, world);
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

/// The smallest Jacobian ratio and largest aspect ratio over every rank's
/// cells after the move to `moved` (local node coordinates).
fn quality_over_ranks(local: &LocalMesh, moved: &[f64], world: &SimpleCommunicator) -> (f64, f64) {
    let (ratio, aspect) = growth::quality_after_move(&local.view(), moved);
    let (mut r, mut a) = (0.0, 0.0);
    world.all_reduce_into(&ratio, &mut r, SystemOperation::min());
    world.all_reduce_into(&aspect, &mut a, SystemOperation::max());
    (r, a)
}

/// The nodal values `owned` (by owned node, `ncomp` per node, the one
/// field of `layout`) at every local node, ghosts included. Collective.
fn with_ghosts(world: &SimpleCommunicator, layout: &DofLayout, owned: &[f64]) -> Result<Vec<f64>> {
    let f = &layout.fields[0];
    let nc = f.ncomp;
    let mut v = GhostedVector::new(world, layout.n_owned, &layout.ghosts)?;
    let start = layout.rank_start as crate::petsc::Int;
    v.vector_mut().write(|x| {
        for (l, values) in owned.chunks(nc).enumerate() {
            let k = (f.node_dof[l] - start) as usize;
            x[k..k + nc].copy_from_slice(values);
        }
    })?;
    v.update_ghosts()?;
    let mut local = Vec::new();
    v.read_local_into(&mut local)?;
    Ok(f.node_local
        .iter()
        .flat_map(|&k| local[k as usize..k as usize + nc].to_vec())
        .collect())
}
