//! Remeshing between growth steps: when `[remesh]` asks for it, the moved
//! mesh (the new reference configuration) is meshed afresh by Gmsh on rank
//! 0, every rank reads the same MSH text, and the warm-start fields move
//! to the new nodes: velocity and pressure interpolated, the substrate
//! conservatively (its mass in every region kept to round-off).

use super::*;
use crate::case::RemeshSection;
use crate::fem::transfer::Transfer;
use crate::mesh::remesh::{self, RemeshOptions};

/// Why the mesh after growth step `st.step` is to be remeshed, if it is:
/// every `remesh.every` steps (`true`), or because a cell's scaled
/// Jacobian fell below `remesh.min_quality`; with that worst Jacobian over
/// every rank's cells. Collective.
pub(super) fn remesh_due(lc: &LoadedCase, st: &State, world: &SimpleCommunicator) -> Option<(bool, f64)> {
    let r = lc.case.remesh.as_ref()?;
    let local = &st.local;
    let mine = (0..local.n_cells())
        .map(|c| {
            let x: Vec<&[f64]> = local.cell(c).iter().map(|&n| local.node(n)).collect();
            crate::mesh::scaled_corner_jacobian_min(local.dim, &x)
        })
        .fold(f64::INFINITY, f64::min);
    let mut quality = 0.0;
    world.all_reduce_into(&mine, &mut quality, SystemOperation::min());
    let due = r.every > 0 && st.step % r.every == 0;
    (due || quality < r.min_quality).then_some((due, quality))
}

/// Remesh `st` (its fields gathered whole) for the reason `due` gives
/// ([`remesh_due`]). The record of what it did goes into the totals.
pub(super) fn remesh(
    lc: &LoadedCase,
    st: &mut State,
    (due, quality): (bool, f64),
    out_dir: &Path,
    world: &SimpleCommunicator,
) -> Result<()> {
    let Some(r) = &lc.case.remesh else {
        return Ok(());
    };
    let t0 = Instant::now();
    let dir = out_dir.join(format!("remesh-{:04}", st.step));
    // Every rank makes the plan (it says where the outline nodes go); rank 0 runs Gmsh.
    let plan = remesh::plan(&st.mesh, r.max_size)
        .map_err(|e| Error::runtime(format!("remeshing after growth step {}: {e}", st.step)))?;
    let text = gmsh_on_rank_0(&plan, r, &dir, world)?;
    let file = dir.join("remesh.msh").display().to_string();
    let new = remesh::read_back(&text, &file, &st.mesh, Some(&plan))
        .map_err(|e| Error::runtime(format!("remeshing after growth step {}: {e}", st.step)))?;
    let record = carry_over(st, new, world)?;
    st.msh_text = Some(text);
    let seconds = t0.elapsed().as_secs_f64();
    info!(
        "remesh after growth step {}: worst scaled Jacobian {quality:.3} → {:.3}, {} → {} cells, substrate mass kept to {:.1e}, {seconds:.2} s",
        st.step, record.quality_after, record.cells.0, record.cells.1, record.mass_change
    );
    st.totals.remeshes.push(json!({
        "after_growth_step": st.step,
        "reason": if due { "every" } else { "min_quality" },
        "quality_before": quality,
        "quality_after": record.quality_after,
        "cells_before": record.cells.0,
        "cells_after": record.cells.1,
        "interface_nodes_before": record.interface_nodes.0,
        "interface_nodes_after": record.interface_nodes.1,
        "substrate_before": record.mass.0,
        "substrate_after": record.mass.1,
        "substrate_rel_change": record.mass_change,
        "substrate_correction": record.correction,
        "seconds": seconds,
    }));
    Ok(())
}

/// What moving the state to the new mesh changed.
struct CarriedOver {
    quality_after: f64,
    cells: (usize, usize),
    interface_nodes: (usize, usize),
    /// Substrate mass per region before and after, the largest relative
    /// difference, and the largest relative correction of the interpolant.
    mass: (Vec<f64>, Vec<f64>),
    mass_change: f64,
    correction: f64,
}

/// Move the state's fields to `new` and make it the state's mesh (new
/// partition, interface order and weights).
fn carry_over(st: &mut State, new: Mesh, world: &SimpleCommunicator) -> Result<CarriedOver> {
    let old = &st.mesh;
    let dim = old.dim;
    let t = Transfer::new(old, &new);
    let whole = st.whole.as_mut().expect("gathered for the whole-mesh steps");
    let phi_old = whole.phi.as_ref().expect("set after every inner loop");
    let (phi, correction) = t.conserve(old, &new, phi_old);
    let before = crate::fem::assembly::region_integrals_of_nodal_field(old, &old.coords, phi_old);
    let after = crate::fem::assembly::region_integrals_of_nodal_field(&new, &new.coords, &phi);
    let mass_change = before
        .iter()
        .zip(&after)
        .map(|(b, a)| if *b == 0.0 { a.abs() } else { ((a - b) / b).abs() })
        .fold(0.0, f64::max);
    whole.velocity = t.interpolate(old, &whole.velocity, dim);
    whole.pressure = t.interpolate(old, &whole.pressure, 1);
    whole.phi = Some(phi);
    let record = CarriedOver {
        quality_after: new.min_scaled_jacobian(),
        cells: (old.n_cells(), new.n_cells()),
        interface_nodes: (st.interface_nodes, 0),
        mass: (before, after),
        mass_change,
        correction,
    };
    st.part = crate::mesh::partition::partition_cells(&new, world).map_err(Error::input)?;
    st.mesh = new;
    st.mesh_changed();
    Ok(CarriedOver {
        interface_nodes: (record.interface_nodes.0, st.interface_nodes),
        ..record
    })
}

/// Gmsh's text of the new mesh, made on rank 0 and broadcast; every rank
/// fails alike when rank 0 could not make it.
fn gmsh_on_rank_0(plan: &remesh::Plan, r: &RemeshSection, dir: &Path, world: &SimpleCommunicator) -> Result<String> {
    let opts = RemeshOptions {
        max_size: r.max_size,
        gmsh: r
            .gmsh
            .as_ref()
            .map_or_else(remesh::default_gmsh, std::path::PathBuf::from),
    };
    let result = if world.rank() == 0 {
        remesh::gmsh_text(plan, &opts, dir)
    } else {
        Ok(String::new())
    };
    let (ok, mut bytes) = match result {
        Ok(text) => (1u8, text.into_bytes()),
        Err(e) => (0u8, e.into_bytes()),
    };
    let root = world.process_at_rank(0);
    let (mut ok, mut len) = (ok, bytes.len() as u64);
    root.broadcast_into(&mut ok);
    root.broadcast_into(&mut len);
    bytes.resize(len as usize, 0);
    root.broadcast_into(&mut bytes[..]);
    let text = String::from_utf8(bytes).map_err(|_| Error::runtime("remeshing: gmsh wrote a file that is not text"))?;
    if ok == 0 {
        return Err(Error::runtime(format!("remeshing: {text}")));
    }
    Ok(text)
}

/// Before the first growth step: the Gmsh executable runs (rank 0), so
/// that a missing one stops the run before it starts, not at its first
/// remesh.
pub(super) fn check_gmsh(lc: &LoadedCase, world: &SimpleCommunicator) -> Result<()> {
    let Some(r) = &lc.case.remesh else {
        return Ok(());
    };
    let gmsh = r
        .gmsh
        .as_ref()
        .map_or_else(remesh::default_gmsh, std::path::PathBuf::from);
    let mut ok = 1u8;
    if world.rank() == 0 {
        let ran = std::process::Command::new(&gmsh).arg("--version").output();
        ok = u8::from(ran.is_ok_and(|o| o.status.success()));
    }
    world.process_at_rank(0).broadcast_into(&mut ok);
    if ok == 0 {
        return Err(Error::input(format!(
            "{}: remesh.gmsh: cannot run `{}`; install Gmsh (scripts/install-deps) or give its path in remesh.gmsh",
            lc.file(),
            gmsh.display()
        )));
    }
    Ok(())
}
