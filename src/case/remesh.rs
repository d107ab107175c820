//! `[remesh]`: growth cases mesh their domain afresh with Gmsh at growth
//! steps, so that growth can run on after the initial mesh has distorted.

// `!(x > 0.0)` is deliberate: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::{CaseError, LoadedCase, ProblemKind};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RemeshSection {
    /// Remesh after every `every`-th growth step (0: only on quality).
    #[serde(default)]
    pub every: usize,
    /// Remesh after a growth step that leaves a cell whose scaled corner
    /// Jacobian (1 for a square, 0 for a degenerate corner) is below this
    /// (0: only every `every` steps).
    #[serde(default)]
    pub min_quality: f64,
    /// Largest cell size (m) inside the regions; the outline keeps its
    /// nodes. Default: sizes grow from the outline's spacing.
    #[serde(default)]
    pub max_size: Option<f64>,
    /// The Gmsh executable (default: `$BIOFILM_GMSH`, else `gmsh`).
    #[serde(default)]
    pub gmsh: Option<String>,
}

pub(super) fn validate_remesh(lc: &LoadedCase) -> Result<(), CaseError> {
    let Some(r) = &lc.case.remesh else {
        return Ok(());
    };
    if lc.case.problem.kind != ProblemKind::Growth {
        return lc.bad("remesh", "only problem.kind = \"growth\" remeshes; remove [remesh]");
    }
    if lc.case.mesh.z.is_some() {
        return lc.bad("remesh", "remeshing is implemented for 2D meshes only; remove [remesh]");
    }
    if r.every == 0 && r.min_quality == 0.0 {
        return lc.bad(
            "remesh",
            "say when to remesh: remesh.every (growth steps) or remesh.min_quality (0 to 1)",
        );
    }
    if !(r.min_quality >= 0.0 && r.min_quality < 1.0) {
        return lc.bad("remesh.min_quality", "a scaled Jacobian: give a value in [0, 1)");
    }
    if let Some(h) = r.max_size {
        if !(h > 0.0 && h.is_finite()) {
            return lc.bad("remesh.max_size", "a cell size in m: give a finite value > 0");
        }
    }
    if r.gmsh.as_deref().is_some_and(str::is_empty) {
        return lc.bad("remesh.gmsh", "the Gmsh executable: give a path or remove the key");
    }
    Ok(())
}

/// Against the mesh read: remeshing is 2D only (a Gmsh file's dimension
/// is known once it is read).
pub(super) fn validate_remesh_dim(lc: &LoadedCase, dim: usize) -> Result<(), CaseError> {
    if lc.case.remesh.is_some() && dim != 2 {
        return lc.bad(
            "remesh",
            &format!("the mesh is {dim}D and remeshing is implemented for 2D meshes only; remove [remesh]"),
        );
    }
    Ok(())
}
