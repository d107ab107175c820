//! Numbers a case may not hold: non-finite values anywhere in the file
//! (TOML accepts `inf` and `nan`), and expressions that are not finite on
//! the mesh at the start of the run.

use super::{CaseError, LoadedCase};
use crate::error::clip;
use crate::mesh::{nodes_per_face, MeshView};

/// Every float of the (overridden) case table must be finite.
pub(super) fn check_table(file: &str, table: &toml::Table) -> Result<(), CaseError> {
    for (k, v) in table {
        check_value(file, &clip(k, 40), v)?;
    }
    Ok(())
}

fn check_value(file: &str, key: &str, v: &toml::Value) -> Result<(), CaseError> {
    match v {
        toml::Value::Float(x) if !x.is_finite() => Err(format!(
            "{file}: {key}: `{x}` is not a finite number; give a finite value"
        )),
        toml::Value::Array(items) => items
            .iter()
            .enumerate()
            .try_for_each(|(i, item)| check_value(file, &format!("{key}[{i}]"), item)),
        toml::Value::Table(t) => t
            .iter()
            .try_for_each(|(k, item)| check_value(file, &format!("{key}.{}", clip(k, 40)), item)),
        _ => Ok(()),
    }
}

/// Where an expression is evaluated at set-up: on every node, on the
/// nodes of one region, or on the nodes of faces with some tags.
enum Support {
    All,
    Region(String),
    Faces(Vec<String>),
}

/// The expressions that enter a solve, with their keys.
fn solve_expressions(lc: &LoadedCase) -> Vec<(String, &str, Support)> {
    let c = &lc.case;
    let mut out: Vec<(String, &str, Support)> = Vec::new();
    for (name, m) in &c.materials {
        out.push((
            format!("materials.{name}.source"),
            &m.source,
            Support::Region(name.clone()),
        ));
    }
    for (i, b) in c.boundary.iter().enumerate() {
        out.push((format!("boundary[{i}].value"), &b.value, Support::Faces(b.tags.clone())));
        for (j, v) in b.values.iter().enumerate() {
            out.push((format!("boundary[{i}].values[{j}]"), v, Support::Faces(b.tags.clone())));
        }
    }
    out.push(("initial.value".into(), &c.initial.value, Support::All));
    let lists: [(&str, &Vec<String>); 4] = [
        ("fluid.body_force", &c.fluid.body_force),
        ("fluid.initial_velocity", &c.fluid.initial_velocity),
        ("transport.velocity", &c.transport.velocity),
        ("solid.initial_velocity", &c.solid.initial_velocity),
    ];
    for (key, list) in lists {
        for (i, v) in list.iter().enumerate() {
            out.push((format!("{key}[{i}]"), v, Support::All));
        }
    }
    out.push(("fluid.initial_pressure".into(), &c.fluid.initial_pressure, Support::All));
    if let Some(mm) = &c.mesh_motion {
        for (i, v) in mm.displacement.iter().enumerate() {
            out.push((format!("mesh_motion.displacement[{i}]"), v, Support::All));
        }
    }
    out
}

/// Nodes on which `support` is evaluated (a mask over the mesh's nodes).
fn support_mask(mesh: &MeshView, support: &Support) -> Vec<bool> {
    let mut mask = vec![false; mesh.n_nodes()];
    match support {
        Support::All => mask.iter_mut().for_each(|m| *m = true),
        Support::Region(name) => {
            if let Some(r) = mesh.region_id(name) {
                for c in (0..mesh.n_cells()).filter(|&c| mesh.cell_region[c] == r) {
                    mesh.cell(c).iter().for_each(|&n| mask[n] = true);
                }
            }
        }
        Support::Faces(tags) => {
            let ids: Vec<u32> = tags.iter().filter_map(|t| mesh.boundary_id(t)).collect();
            let npf = nodes_per_face(mesh.dim);
            for f in (0..mesh.n_faces()).filter(|&f| ids.contains(&mesh.face_tag[f])) {
                mesh.faces[f * npf..(f + 1) * npf].iter().for_each(|&n| mask[n] = true);
            }
        }
    }
    mask
}

/// Every solve expression is finite where it is used, at t = 0 (on the
/// whole mesh, or on a rank's part).
pub fn check_expressions_on_mesh(lc: &LoadedCase, mesh: &MeshView) -> Result<(), CaseError> {
    for (key, source, support) in solve_expressions(lc) {
        let e = lc.expr(&key, source)?;
        let mask = support_mask(mesh, &support);
        let bad = (0..mesh.n_nodes())
            .filter(|&n| mask[n])
            .map(|n| (n, e.eval(mesh.node(n), 0.0)))
            .find(|(_, v)| !v.is_finite());
        if let Some((n, v)) = bad {
            let at: Vec<String> = mesh.node(n).iter().map(|x| format!("{x:.4e}")).collect();
            return Err(format!(
                "{}: {key}: `{}` is {v} at ({}), t = 0; fix the expression or its constants",
                lc.file(),
                clip(source, 60),
                at.join(", ")
            ));
        }
    }
    Ok(())
}
