//! Validation of a parsed case: each table checks itself; the errors are
//! one line naming the file, the key and the fix.

use super::*;

/// Every check that needs no mesh, table by table (the first failure is
/// the error).
pub(super) fn validate(lc: &LoadedCase) -> Result<(), CaseError> {
    validate_growth(lc)?;
    super::remesh::validate_remesh(lc)?;
    super::detachment::validate_detachment(lc)?;
    mesh(lc)?;
    fsi_and_ale(lc)?;
    materials(lc)?;
    boundaries(lc)?;
    fields(lc)?;
    time_and_solver(lc)?;
    verification(lc)?;
    Ok(())
}

/// `[mesh]`: a box with sane axes and boxes, or an existing Gmsh file.
fn mesh(lc: &LoadedCase) -> Result<(), CaseError> {
    let c = &lc.case;
    match c.mesh.kind {
        MeshKind::Box => {
            if c.mesh.x.is_none() || c.mesh.y.is_none() {
                return lc.bad("mesh", "a box mesh needs [mesh.x] and [mesh.y] (and [mesh.z] in 3D)");
            }
            for (name, axis) in [("x", &c.mesh.x), ("y", &c.mesh.y), ("z", &c.mesh.z)] {
                let Some(a) = axis else { continue };
                let key = format!("mesh.{name}");
                if a.points.len() < 2 || a.cells.len() != a.points.len() - 1 {
                    return lc.bad(&key, "give n+1 `points` and n `cells` (one count per segment)");
                }
                if a.points.windows(2).any(|w| w[1] <= w[0]) {
                    return lc.bad(&format!("{key}.points"), "points must increase strictly");
                }
                if a.cells.contains(&0) {
                    return lc.bad(&format!("{key}.cells"), "every segment needs at least one cell");
                }
                if !a.grading.is_empty() && a.grading.len() != a.cells.len() {
                    return lc.bad(
                        &format!("{key}.grading"),
                        "give one grading ratio per segment (or none)",
                    );
                }
                if a.grading.iter().any(|g| *g <= 0.0) {
                    return lc.bad(&format!("{key}.grading"), "grading ratios must be > 0");
                }
            }
            if c.mesh.refine > 6 {
                return lc.bad(
                    "mesh.refine",
                    "at most 6 refinements (each multiplies the cells by 2^dim)",
                );
            }
            for (what, list) in [("region", &c.mesh.region), ("hole", &c.mesh.hole)] {
                for (i, b) in list.iter().enumerate() {
                    let dim = lc.dim();
                    if b.min.len() != dim || b.max.len() != dim {
                        return lc.bad(
                            &format!("mesh.{what}[{i}]"),
                            &format!("min and max need {dim} coordinates"),
                        );
                    }
                    if b.min.iter().zip(&b.max).any(|(a, b)| a >= b) {
                        return lc.bad(&format!("mesh.{what}[{i}]"), "min must be below max in every direction");
                    }
                }
            }
        }
        MeshKind::Gmsh => {
            let Some(f) = lc.mesh_file() else {
                return lc.bad(
                    "mesh.file",
                    "a gmsh mesh needs `file = \"path.msh\"` (relative to the case file)",
                );
            };
            if !f.exists() {
                return lc.bad(
                    "mesh.file",
                    &format!(
                        "mesh file {} does not exist; check the path (relative to the case file)",
                        f.display()
                    ),
                );
            }
        }
    }
    Ok(())
}

/// `[fsi]` and `[ale]`: the ranges of the solver settings.
fn fsi_and_ale(lc: &LoadedCase) -> Result<(), CaseError> {
    let c = &lc.case;
    if !(0.0..1.0).contains(&c.fsi.jacobian_reuse_contraction) {
        return lc.bad(
            "fsi.jacobian_reuse_contraction",
            "the residual contraction that keeps the Jacobian must lie in [0, 1) (0: a fresh Jacobian every iteration)",
        );
    }
    let growth = c.fsi.fieldsplit_reuse_growth;
    if !(growth == 0.0 || (growth >= 1.0 && growth.is_finite())) {
        return lc.bad(
            "fsi.fieldsplit_reuse_growth",
            "the allowed growth of the outer iterations must be 0 (a new preconditioner every iteration) or a finite factor >= 1 (1.5 is the default)",
        );
    }
    if c.fsi.anderson_depth > 20 {
        return lc.bad(
            "fsi.anderson_depth",
            "at most 20 past iterations (5 is the default; 0 turns it off)",
        );
    }
    if !(c.ale.poisson > -1.0 && c.ale.poisson < 0.5) {
        return lc.bad("ale.poisson", "the pseudo-elastic Poisson ratio must lie in (-1, 0.5)");
    }
    if !(c.ale.stiffening >= 0.0 && c.ale.stiffening.is_finite()) {
        return lc.bad("ale.stiffening", "must be >= 0 (0: no stiffening)");
    }
    Ok(())
}

/// `[materials.*]`: what each region carries (mechanics, transport or both) and its coefficients.
fn materials(lc: &LoadedCase) -> Result<(), CaseError> {
    let c = &lc.case;
    for (name, m) in &c.materials {
        let key = format!("materials.{name}");
        // FSI: a region with a law is structure, one without is fluid.
        let growth_flow = c.growth.as_ref().is_some_and(|g| g.flow == GrowthFlow::Fsi);
        // What the region carries: mechanics, transport or (growth with
        // flow) both.
        let (solid, fluid, transport) = match c.problem.kind {
            ProblemKind::Fsi => (m.law.is_some(), m.law.is_none(), false),
            ProblemKind::Growth if growth_flow => (m.law.is_some(), m.law.is_none(), true),
            ProblemKind::Solid => (true, false, false),
            ProblemKind::Fluid => (false, true, false),
            _ => (false, false, true),
        };
        if solid {
            if m.law.is_none() {
                return lc.bad(&format!("{key}.law"), "a solid needs law = \"svk\" or \"neo-hooke\"");
            }
            if !(m.young > 0.0 && m.young.is_finite()) {
                return lc.bad(&format!("{key}.young"), "Young's modulus must be > 0 (Pa)");
            }
            if !(m.poisson > -1.0 && m.poisson < 0.5) {
                return lc.bad(&format!("{key}.poisson"), "Poisson's ratio must lie in (-1, 0.5)");
            }
            if m.density < 0.0 {
                return lc.bad(&format!("{key}.density"), "density must be >= 0 (kg/m^3)");
            }
        }
        if fluid {
            if !(m.density > 0.0 && m.density.is_finite()) {
                return lc.bad(&format!("{key}.density"), "a fluid needs density > 0 (kg/m^3)");
            }
            if !(m.viscosity > 0.0 && m.viscosity.is_finite()) {
                return lc.bad(
                    &format!("{key}.viscosity"),
                    "a fluid needs a dynamic viscosity > 0 (Pa s)",
                );
            }
        }
        if !transport {
            continue;
        }
        if !(m.diffusivity > 0.0 && m.diffusivity.is_finite()) {
            return lc.bad(
                &format!("{key}.diffusivity"),
                &format!("{:e} must be a positive number (m^2/s)", m.diffusivity),
            );
        }
        if m.reaction_rate < 0.0 || !m.reaction_rate.is_finite() {
            return lc.bad(&format!("{key}.reaction_rate"), "must be >= 0 (1/s)");
        }
        match m.kinetics {
            KineticsKind::None => {}
            KineticsKind::Zero | KineticsKind::First | KineticsKind::Monod => {
                if m.reaction_rate != 0.0 {
                    return lc.bad(
                        &format!("{key}.reaction_rate"),
                        "give either reaction_rate or kinetics, not both",
                    );
                }
                if !(m.rate >= 0.0 && m.rate.is_finite()) {
                    return lc.bad(&format!("{key}.rate"), "the rate constant k must be >= 0");
                }
                if m.kinetics != KineticsKind::Zero && !(m.half_saturation > 0.0) {
                    return lc.bad(
                        &format!("{key}.half_saturation"),
                        &format!("{} kinetics need half_saturation K > 0", m.kinetics),
                    );
                }
                if m.kinetics == KineticsKind::Zero && m.zero_order_cutoff.is_none() && !(m.half_saturation > 0.0) {
                    return lc.bad(
                        &format!("{key}.zero_order_cutoff"),
                        "zero-order kinetics need zero_order_cutoff > 0 (or a half_saturation)",
                    );
                }
                if let Some(cut) = m.zero_order_cutoff {
                    if !(cut > 0.0) {
                        return lc.bad(&format!("{key}.zero_order_cutoff"), "must be > 0");
                    }
                }
            }
        }
        lc.expr(&format!("{key}.source"), &m.source)?;
    }
    Ok(())
}

/// `[[boundary]]`: condition types allowed for the problem (and field), their data.
fn boundaries(lc: &LoadedCase) -> Result<(), CaseError> {
    let c = &lc.case;
    if c.problem.kind == ProblemKind::Mesh {
        for (i, b) in c.boundary.iter().enumerate() {
            if b.kind != BoundaryKind::Dirichlet {
                return lc.bad(
                    &format!("boundary[{i}].type"),
                    "mesh motion takes dirichlet (prescribed displacement) boundaries only",
                );
            }
        }
    }
    for (i, b) in c.boundary.iter().enumerate() {
        let key = format!("boundary[{i}]");
        use BoundaryKind::{Dirichlet, Neumann, Robin, Slip};
        let (allowed, what, hint): (&[BoundaryKind], &str, &str) = match (c.problem.kind, b.field) {
            (ProblemKind::Growth, Some(BoundaryField::Flow)) => (
                &[Dirichlet, Neumann, Slip],
                "flow",
                "dirichlet (velocity), neumann (do-nothing) or slip",
            ),
            (ProblemKind::Growth, Some(BoundaryField::Concentration)) => (
                &[Dirichlet, Neumann, Robin],
                "concentration",
                "dirichlet, neumann or robin",
            ),
            (ProblemKind::Growth, None) => {
                return lc.bad(
                    &format!("{key}.field"),
                    "a growth case needs field = \"flow\" or \"concentration\" on every boundary",
                )
            }
            (_, Some(_)) => {
                return lc.bad(
                    &format!("{key}.field"),
                    "only growth cases name the field of a boundary; remove the key",
                )
            }
            (ProblemKind::Fsi, None) => (
                &[Dirichlet, Neumann, Slip],
                "FSI fluid",
                "dirichlet (velocity), neumann (no values = do-nothing) or slip",
            ),
            (ProblemKind::Fluid, None) => (
                &[Dirichlet, Neumann, Slip],
                "fluid",
                "dirichlet (velocity), neumann (traction; no values = do-nothing) or slip",
            ),
            (ProblemKind::Solid, None) => (
                &[Dirichlet, Neumann],
                "solid",
                "dirichlet (displacement) or neumann (traction)",
            ),
            _ => (&[Dirichlet, Neumann, Robin], "scalar", "dirichlet, neumann or robin"),
        };
        if !allowed.contains(&b.kind) {
            return lc.bad(
                &format!("{key}.type"),
                &format!("`{}` is not a {what} condition; use {hint}", b.kind),
            );
        }
        if b.kind == Robin && !(b.coefficient > 0.0) {
            return lc.bad(
                &format!("{key}.coefficient"),
                "a robin condition needs a coefficient > 0",
            );
        }
        if b.tags.is_empty() {
            return lc.bad(&format!("{key}.tags"), "name at least one boundary tag");
        }
        lc.expr(&format!("{key}.value"), &b.value)?;
        for (j, v) in b.values.iter().enumerate() {
            lc.expr(&format!("{key}.values[{j}]"), v)?;
        }
    }
    Ok(())
}

/// `[initial]`, `[fluid]`, `[transport]`, `[mesh_motion]`: expressions and probes.
fn fields(lc: &LoadedCase) -> Result<(), CaseError> {
    let c = &lc.case;
    lc.expr("initial.value", &c.initial.value)?;
    let f = &c.fluid;
    for (i, v) in f.body_force.iter().enumerate() {
        lc.expr(&format!("fluid.body_force[{i}]"), v)?;
    }
    for (i, v) in f.initial_velocity.iter().enumerate() {
        lc.expr(&format!("fluid.initial_velocity[{i}]"), v)?;
    }
    lc.expr("fluid.initial_pressure", &f.initial_pressure)?;
    if f.force_coefficient_scale < 0.0 || !f.force_coefficient_scale.is_finite() {
        return lc.bad("fluid.force_coefficient_scale", "must be >= 0 (0: no coefficients)");
    }
    if !f.pressure_difference.is_empty() {
        if f.pressure_difference.len() != 2 {
            return lc.bad("fluid.pressure_difference", "name exactly two pressure probes");
        }
        for n in &f.pressure_difference {
            if !f.pressure_probes.contains_key(n) {
                return lc.bad(
                    "fluid.pressure_difference",
                    &format!("`{n}` is not a key of [fluid.pressure_probes]; add the probe"),
                );
            }
        }
    }
    for (i, v) in c.transport.velocity.iter().enumerate() {
        lc.expr(&format!("transport.velocity[{i}]"), v)?;
    }
    if let Some(mm) = &c.mesh_motion {
        for (i, v) in mm.displacement.iter().enumerate() {
            lc.expr(&format!("mesh_motion.displacement[{i}]"), v)?;
        }
        if c.time.steady {
            return lc.bad(
                "mesh_motion",
                "a moving mesh needs a transient run ([time] steady = false)",
            );
        }
    }
    Ok(())
}

/// `[time]` and `[solver]`: step sizes, θ, Newton settings, PETSc options.
fn time_and_solver(lc: &LoadedCase) -> Result<(), CaseError> {
    let c = &lc.case;
    if !(c.solver.newton_rtol > 0.0 && c.solver.newton_rtol < 1.0) {
        return lc.bad("solver.newton_rtol", "must lie in (0, 1)");
    }
    if c.solver.newton_max_iterations == 0 {
        return lc.bad("solver.newton_max_iterations", "must be at least 1");
    }
    if c.output.checkpoint_every > 0 && c.problem.kind == ProblemKind::Growth {
        return lc.bad(
            "output.checkpoint_every",
            "growth runs checkpoint after every growth step (see growth.keep_checkpoints); remove the key",
        );
    }
    if c.output.keep_checkpoints == 0 {
        return lc.bad("output.keep_checkpoints", "keep at least the newest checkpoint (1)");
    }
    let t = &c.time;
    if !(t.theta >= 0.5 && t.theta <= 1.0) {
        return lc.bad(
            "time.theta",
            &format!("{} is outside [0.5, 1] (0.5 Crank–Nicolson, 1 backward Euler)", t.theta),
        );
    }
    if !t.steady {
        if !(t.dt > 0.0) {
            return lc.bad("time.dt", "a transient run needs dt > 0 (s)");
        }
        if !(t.t_end > 0.0) {
            return lc.bad("time.t_end", "a transient run needs t_end > 0 (s)");
        }
        if !(t.cut_factor > 0.0 && t.cut_factor < 1.0) {
            return lc.bad("time.cut_factor", "must lie in (0, 1), e.g. 0.5 (halve the step)");
        }
        if let Some(m) = t.min_dt {
            if !(m > 0.0 && m <= t.dt) {
                return lc.bad("time.min_dt", "must lie in (0, dt]");
            }
        }
        if t.t_end / t.dt > 1e8 {
            return lc.bad("time.dt", "more than 1e8 steps; increase dt or decrease t_end");
        }
    }
    crate::petsc::options::parse_option_string(&c.solver.options).or_else(|e| lc.bad("solver.options", &e.message))?;
    Ok(())
}

/// `[verification]`: exact solutions and the kinetics comparisons.
fn verification(lc: &LoadedCase) -> Result<(), CaseError> {
    let c = &lc.case;
    if let Some(v) = &c.verification {
        if let Some(e) = &v.exact {
            lc.expr("verification.exact", e)?;
        }
        for (i, e) in v.exact_velocity.iter().enumerate() {
            lc.expr(&format!("verification.exact_velocity[{i}]"), e)?;
        }
        for (i, e) in v.exact_displacement.iter().enumerate() {
            lc.expr(&format!("verification.exact_displacement[{i}]"), e)?;
        }
        if let Some(e) = &v.exact_pressure {
            lc.expr("verification.exact_pressure", e)?;
        }
        if v.kinetics.is_some() && !(v.initial > 0.0) {
            return lc.bad(
                "verification.initial",
                "the kinetics comparison needs the initial/inlet value > 0",
            );
        }
        if v.kinetics == Some(KineticsCheck::Column) && !(v.velocity > 0.0) {
            return lc.bad(
                "verification.velocity",
                "the column comparison needs the velocity u > 0 (m/s)",
            );
        }
        for k in &v.sweep {
            if *k == KineticsKind::None {
                return lc.bad(
                    "verification.sweep",
                    &format!("`{k}` is not a kinetics; use zero, first or monod"),
                );
            }
        }
        if !v.sweep.is_empty() && v.kinetics.is_none() {
            return lc.bad(
                "verification.sweep",
                "a sweep compares kinetics: set verification.kinetics too",
            );
        }
    }
    Ok(())
}

/// The `[growth]` section: present exactly for growth cases, and sane.
fn validate_growth(lc: &LoadedCase) -> Result<(), CaseError> {
    let c = &lc.case;
    let Some(g) = &c.growth else {
        if c.problem.kind == ProblemKind::Growth {
            return lc.bad(
                "growth",
                "a growth case needs a [growth] section (steps, dt_bio, inner_steps_first, inner_steps)",
            );
        }
        return Ok(());
    };
    if c.problem.kind != ProblemKind::Growth {
        return lc.bad(
            "growth",
            "only problem.kind = \"growth\" reads [growth]; remove it or change the kind",
        );
    }
    if g.steps == 0 {
        return lc.bad("growth.steps", "at least one growth step");
    }
    if !(g.dt_bio > 0.0 && g.dt_bio.is_finite()) {
        return lc.bad("growth.dt_bio", "the biological time step must be > 0 (s)");
    }
    for (key, v) in [
        ("k1", g.k1),
        ("k2", g.k2),
        ("k3", g.k3),
        ("k2_compression", g.k2_compression.unwrap_or(0.0)),
    ] {
        if !v.is_finite() || v < 0.0 {
            return lc.bad(&format!("growth.{key}"), "growth coefficients must be finite and >= 0");
        }
    }
    validate_stress_measure(lc, g)?;
    if g.inner_steps_first == 0 || g.inner_steps == 0 {
        return lc.bad(
            "growth.inner_steps",
            "inner loops need at least one step (inner_steps_first, inner_steps)",
        );
    }
    validate_mean_skip(lc, g)?;
    if !(g.steady_tolerance >= 0.0) {
        return lc.bad("growth.steady_tolerance", "must be >= 0 (0: fixed inner loop length)");
    }
    if !(g.period_tolerance >= 0.0) {
        return lc.bad("growth.period_tolerance", "must be >= 0 (0: fixed inner loop length)");
    }
    if g.period_tolerance > 0.0 && g.average != GrowthAverage::Periods {
        return lc.bad(
            "growth.period_tolerance",
            "applies to average = \"periods\" only: set average = \"periods\" or remove period_tolerance",
        );
    }
    if g.keep_checkpoints == 0 {
        return lc.bad("growth.keep_checkpoints", "keep at least the newest checkpoint (1)");
    }
    if !(g.min_jacobian_ratio > 0.0 && g.min_jacobian_ratio < 1.0) {
        return lc.bad("growth.min_jacobian_ratio", "must lie in (0, 1)");
    }
    if c.time.steady {
        return lc.bad(
            "time.steady",
            "a growth case runs transient inner loops: set steady = false and dt",
        );
    }
    if !c.materials.values().any(|m| m.form == TransportForm::Conservative) {
        return lc.bad(
            "materials",
            "a growth case needs a biofilm region: a material with form = \"conservative\"",
        );
    }
    if g.flow == GrowthFlow::Fsi {
        for (name, m) in &c.materials {
            if (m.form == TransportForm::Conservative) != m.law.is_some() {
                return lc.bad(
                    &format!("materials.{name}"),
                    "with flow the biofilm regions (form = \"conservative\") are the structure: give them a law, and only them",
                );
            }
        }
    }
    Ok(())
}

/// Checks that need the mesh: materials for every region, boundary tags.
pub fn validate_against_mesh(
    lc: &LoadedCase,
    dim: usize,
    regions: &[String],
    boundaries: &[String],
) -> Result<(), CaseError> {
    let file = lc.file();
    let c = &lc.case;
    super::remesh::validate_remesh_dim(lc, dim)?;
    if !c.transport.velocity.is_empty() && c.transport.velocity.len() != dim {
        return Err(format!(
            "{file}: transport.velocity: the mesh is {dim}D; give {dim} components"
        ));
    }
    let f = &c.fluid;
    for (key, n) in [
        ("fluid.body_force", f.body_force.len()),
        ("fluid.initial_velocity", f.initial_velocity.len()),
        (
            "verification.exact_velocity",
            c.verification.as_ref().map_or(0, |v| v.exact_velocity.len()),
        ),
    ] {
        if n != 0 && n != dim {
            return Err(format!("{file}: {key}: the mesh is {dim}D; give {dim} components"));
        }
    }
    for (name, p) in &f.pressure_probes {
        if p.len() != dim {
            return Err(format!(
                "{file}: fluid.pressure_probes.{name}: the mesh is {dim}D; give {dim} coordinates"
            ));
        }
    }
    for t in &f.force_tags {
        if !boundaries.contains(t) {
            return Err(format!(
                "{file}: fluid.force_tags: the mesh has no boundary `{t}` (it has: {}); fix the tag",
                boundaries.join(", ")
            ));
        }
    }
    if let Some(mm) = &c.mesh_motion {
        if mm.displacement.len() != dim {
            return Err(format!(
                "{file}: mesh_motion.displacement: the mesh is {dim}D; give {dim} components"
            ));
        }
    }
    for r in regions.iter().filter(|_| c.problem.kind != ProblemKind::Mesh) {
        if !lc.case.materials.contains_key(r) {
            return Err(format!(
                "{file}: materials: the mesh has region `{r}` but the case has no [materials.{r}]; add it"
            ));
        }
    }
    for name in lc.case.materials.keys() {
        if !regions.contains(name) {
            return Err(format!(
                "{file}: materials.{name}: the mesh has no region `{name}` (regions: {}); rename the table",
                regions.join(", ")
            ));
        }
    }
    if let Some(g) = &c.growth {
        for (key, tags) in [("growth.fixed", &g.fixed), ("growth.slip", &g.slip)] {
            for t in tags {
                if !boundaries.contains(t) {
                    return Err(format!(
                        "{file}: {key}: the mesh has no boundary `{t}` (it has: {}); fix the tag",
                        boundaries.join(", ")
                    ));
                }
            }
        }
        for t in g.grow_tag.iter().chain(std::iter::once(&c.mesh.interface)) {
            if !boundaries.contains(t) {
                return Err(format!(
                    "{file}: growth: the mesh has no interface boundary `{t}` (it has: {}); tag the biofilm surface",
                    boundaries.join(", ")
                ));
            }
        }
    }
    for (i, b) in lc.case.boundary.iter().enumerate() {
        let vector_problem = matches!(
            c.problem.kind,
            ProblemKind::Fluid | ProblemKind::Solid | ProblemKind::Mesh | ProblemKind::Fsi
        ) || b.field == Some(BoundaryField::Flow);
        if vector_problem && !b.values.is_empty() && b.values.len() != dim {
            return Err(format!(
                "{file}: boundary[{i}].values: the mesh is {dim}D; give {dim} components (or none)"
            ));
        }
        if b.kind == BoundaryKind::Slip && !b.values.is_empty() {
            return Err(format!(
                "{file}: boundary[{i}].values: a slip boundary takes no values; remove them"
            ));
        }
        for t in &b.tags {
            if !boundaries.contains(t) {
                return Err(format!(
                    "{file}: boundary[{i}].tags: the mesh has no boundary `{t}` (it has: {}); fix the tag",
                    boundaries.join(", ")
                ));
            }
        }
    }
    Ok(())
}

/// `growth.depth` and `growth.reference_pressure`.
fn validate_stress_measure(lc: &LoadedCase, g: &GrowthSection) -> Result<(), CaseError> {
    if !(g.depth > 0.0 && g.depth.is_finite()) {
        return lc.bad("growth.depth", "the slab depth must be > 0 (m; the paper's is 1e-5)");
    }
    match &g.reference_pressure {
        ReferencePressure::Level(p) if !p.is_finite() => {
            return lc.bad("growth.reference_pressure", "the pressure level must be finite (Pa)");
        }
        ReferencePressure::Point(x) if x.len() != lc.dim() || x.iter().any(|v| !v.is_finite()) => {
            return lc.bad(
                "growth.reference_pressure",
                &format!("the reference point needs {} finite coordinates", lc.dim()),
            );
        }
        _ => {}
    }
    if g.flow == GrowthFlow::None && g.reference_pressure != ReferencePressure::default() {
        return lc.bad(
            "growth.reference_pressure",
            "a growth case without flow has no pressure (σ = 0); remove the key",
        );
    }
    Ok(())
}

/// `growth.mean_skip`: only for the mean, and shorter than every loop.
fn validate_mean_skip(lc: &LoadedCase, g: &GrowthSection) -> Result<(), CaseError> {
    if g.period_skip > 0 {
        if g.average != GrowthAverage::Periods {
            return lc.bad("growth.period_skip", "only average = \"periods\" reads it; remove it");
        }
        if g.period_skip >= g.inner_steps_first.min(g.inner_steps) {
            return lc.bad(
                "growth.period_skip",
                "must be smaller than inner_steps_first and inner_steps (the analysis needs the periods after it)",
            );
        }
    }
    if let Some(skip) = g.mean_skip {
        if g.average != GrowthAverage::Mean {
            return lc.bad("growth.mean_skip", "only average = \"mean\" reads it; remove it");
        }
        if skip >= g.inner_steps_first.min(g.inner_steps) {
            return lc.bad(
                "growth.mean_skip",
                "must be smaller than inner_steps_first and inner_steps (the mean needs a step)",
            );
        }
    }
    Ok(())
}
