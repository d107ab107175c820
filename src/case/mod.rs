//! Case files: TOML in SI units, one typed table per concern.
//!
//! Unknown keys are rejected, values are range-checked, and every error is
//! one line naming the file, the key (or line) and what to change.

// `!(x > 0.0)` is deliberate: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

mod fingerprint;
mod finite;
pub mod kinds;
pub use fingerprint::{case_fingerprint, first_difference};
pub use finite::check_expressions_on_mesh;
pub use kinds::*;

use crate::error::clip;
use crate::expr::Expr;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Case {
    pub problem: Problem,
    #[serde(default)]
    pub constants: BTreeMap<String, f64>,
    pub mesh: MeshSection,
    #[serde(default)]
    pub materials: BTreeMap<String, Material>,
    #[serde(default)]
    pub boundary: Vec<Boundary>,
    #[serde(default)]
    pub initial: Initial,
    #[serde(default)]
    pub time: Time,
    #[serde(default)]
    pub solver: Solver,
    #[serde(default)]
    pub output: Output,
    #[serde(default)]
    pub verification: Option<Verification>,
    #[serde(default)]
    pub transport: TransportSection,
    #[serde(default)]
    pub mesh_motion: Option<MeshMotion>,
    #[serde(default)]
    pub solid: SolidSection,
    #[serde(default)]
    pub fluid: FluidSection,
    #[serde(default)]
    pub ale: AleSection,
    #[serde(default)]
    pub fsi: FsiSection,
    #[serde(default)]
    pub growth: Option<GrowthSection>,
}

/// The slow time scale (`kind = "growth"`): the growth law (19) on the
/// interface, the inner (fast) loop that feeds it, and the mesh update.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GrowthSection {
    /// "none": diffusion–reaction only (no flow, σ = τ = 0); "fsi": the
    /// monolithic FSI step before each transport step.
    #[serde(default = "flow_fsi")]
    pub flow: GrowthFlow,
    /// Hold the biofilm fixed in the flow (a rigid body; still grows).
    #[serde(default)]
    pub rigid: bool,
    /// Number of growth steps and the biological step Δt_bio (s).
    pub steps: usize,
    pub dt_bio: f64,
    /// Growth law v = K1 J − K2 |σ| − K3 |τ| (m/s); K2 for tension
    /// (σ > 0) and `k2_compression` for compression (defaults to `k2`).
    #[serde(default)]
    pub k1: f64,
    #[serde(default)]
    pub k2: f64,
    #[serde(default)]
    pub k2_compression: Option<f64>,
    #[serde(default)]
    pub k3: f64,
    /// The part Γ_g of the interface that may move (default: all of Γ).
    #[serde(default)]
    pub grow_tag: Option<String>,
    /// Inner loop length: the first loop and the later (warm-started) ones.
    pub inner_steps_first: usize,
    pub inner_steps: usize,
    /// Stop an inner loop early once the relative change per step of the
    /// velocity and the concentration falls below this (0: fixed length).
    #[serde(default)]
    pub steady_tolerance: f64,
    /// Which J, σ, τ drive growth: "last" inner step, the "mean" over the
    /// inner loop, or the mean over the last `fsi.periods` "periods" of the
    /// fluid force on the interface (flapping streamers). With
    /// "periods" the inner loop also stops once those periods agree to
    /// `steady_tolerance`.
    #[serde(default = "last")]
    pub average: GrowthAverage,
    /// Sweeps of neighbour averaging of the growth speed along Γ_g (0:
    /// none; convex corners, where nodal stresses are singular, need some).
    #[serde(default)]
    pub smoothing: usize,
    /// Boundaries whose nodes stay put in the growth step (besides the
    /// biofilm's own outer boundary, always fixed), and boundaries along
    /// which nodes may slide (axis-aligned; normal displacement zero).
    #[serde(default)]
    pub fixed: Vec<String>,
    #[serde(default)]
    pub slip: Vec<String>,
    /// Smallest allowed ratio of a cell's corner Jacobian after a growth
    /// step to its value before; below it the step is split in halves.
    #[serde(default = "default_min_jacobian_ratio")]
    pub min_jacobian_ratio: f64,
    #[serde(default = "default_max_splits")]
    pub max_splits: usize,
    /// Repartition after each growth step: "auto" (when the owned-cell
    /// imbalance exceeds 10 %), "always" or "never".
    #[serde(default = "auto")]
    pub repartition: Repartition,
    /// Checkpoints kept (the newest); older ones are deleted.
    #[serde(default = "default_keep")]
    pub keep_checkpoints: usize,
}

fn default_keep() -> usize {
    2
}

fn flow_fsi() -> GrowthFlow {
    GrowthFlow::Fsi
}
fn last() -> GrowthAverage {
    GrowthAverage::Last
}
fn auto() -> Repartition {
    Repartition::Auto
}
fn default_min_jacobian_ratio() -> f64 {
    0.05
}
fn default_max_splits() -> usize {
    4
}

/// Fluid–structure interaction (`kind = "fsi"`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FsiSection {
    /// Boundaries where the displacement (structure and fluid mesh) is zero.
    #[serde(default)]
    pub fixed: Vec<String>,
    /// Points where the structure displacement is reported (`ux_<name>`, `uy_<name>`).
    #[serde(default)]
    pub probes: BTreeMap<String, Vec<f64>>,
    /// Transient runs: periods analysed at the end for `<key>_mean`,
    /// `<key>_amplitude`, `<key>_frequency` (when the signals are periodic).
    #[serde(default = "default_periods")]
    pub periods: usize,
    /// The linear solver preset under `-fsi_`: "lu" (MUMPS) or "fieldsplit"
    /// (FGMRES + block Gauss–Seidel with AMG); options override either.
    #[serde(default = "lu")]
    pub solver: FsiSolver,
    /// Transient runs with "lu": keep the factorisation (as GMRES's
    /// preconditioner for the current Jacobian) while solves take at most
    /// this many iterations; 0 factors at every Newton iteration.
    #[serde(default = "default_lu_reuse")]
    pub lu_reuse_iterations: usize,
    /// Transient runs with "lu": keep the Jacobian itself with its
    /// factorisation (a Newton iteration is then one residual and one
    /// triangular solve) while the iterations since it was assembled reduce
    /// |R| at least by this factor each, on average; otherwise the next
    /// iteration assembles and factors a fresh one (so does an iteration
    /// that contracts by less than 0.5, and one from which the tolerance is
    /// not reachable at that rate within `solver.newton_max_iterations`).
    /// 0: a fresh Jacobian at every iteration, preconditioned by the kept
    /// factorisation (see `lu_reuse_iterations`).
    #[serde(default = "default_jacobian_reuse")]
    pub jacobian_reuse_contraction: f64,
    /// With a kept Jacobian: Anderson acceleration of the Newton-chord
    /// iterations over this many past iterations (0: plain chord).
    #[serde(default = "default_anderson_depth")]
    pub anderson_depth: usize,
}

fn default_periods() -> usize {
    3
}
fn default_lu_reuse() -> usize {
    10
}
fn default_jacobian_reuse() -> f64 {
    0.3
}
fn default_anderson_depth() -> usize {
    5
}
fn lu() -> FsiSolver {
    FsiSolver::Lu
}

impl Default for FsiSection {
    fn default() -> Self {
        FsiSection {
            fixed: Vec::new(),
            probes: BTreeMap::new(),
            periods: default_periods(),
            solver: lu(),
            lu_reuse_iterations: default_lu_reuse(),
            jacobian_reuse_contraction: default_jacobian_reuse(),
            anderson_depth: default_anderson_depth(),
        }
    }
}

/// Pseudo-elastic mesh motion (`kind = "mesh"`, and the fluid mesh of FSI).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AleSection {
    /// Poisson ratio of the pseudo-elastic material.
    #[serde(default = "default_ale_poisson")]
    pub poisson: f64,
    /// Cell stiffness × (mean volume / volume)^stiffening; 0 = none.
    #[serde(default = "one_f64")]
    pub stiffening: f64,
    /// The FSI fluid mesh: "linear" pseudo-elasticity or a "neo-hooke"
    /// pseudo-solid (nonlinear; resists collapsing cells).
    #[serde(default = "linear")]
    pub model: AleModel,
}

fn linear() -> AleModel {
    AleModel::Linear
}

fn default_ale_poisson() -> f64 {
    0.3
}
fn one_f64() -> f64 {
    1.0
}

impl Default for AleSection {
    fn default() -> Self {
        AleSection {
            poisson: default_ale_poisson(),
            stiffening: one_f64(),
            model: linear(),
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FluidSection {
    /// "stress": 2μ ε(u):ε(w), traction-free outflow, the form FSI needs;
    /// "laplacian": μ ∇u:∇w, the do-nothing outflow of the DFG benchmarks.
    #[serde(default = "stress_form")]
    pub viscous_form: ViscousForm,
    /// Body force per volume (N/m³), one expression per component.
    #[serde(default)]
    pub body_force: Vec<String>,
    /// Initial velocity (m/s), one expression per component; default rest.
    #[serde(default)]
    pub initial_velocity: Vec<String>,
    /// Initial pressure (Pa): only the first Newton guess.
    #[serde(default = "zero_expr")]
    pub initial_pressure: String,
    /// Boundaries whose fluid force is reported as `drag` (x) and `lift` (y).
    #[serde(default)]
    pub force_tags: Vec<String>,
    /// If > 0, also report c_d and c_l = scale × (drag, lift), e.g. 2/(ρ Ū² D).
    #[serde(default)]
    pub force_coefficient_scale: f64,
    /// Points where the pressure is reported (`p_<name>`): name -> coordinates.
    #[serde(default)]
    pub pressure_probes: BTreeMap<String, Vec<f64>>,
    /// Two probe names: `delta_p` = p(first) − p(second).
    #[serde(default)]
    pub pressure_difference: Vec<String>,
}

fn stress_form() -> ViscousForm {
    ViscousForm::Stress
}

impl Default for FluidSection {
    fn default() -> Self {
        FluidSection {
            viscous_form: stress_form(),
            body_force: Vec::new(),
            initial_velocity: Vec::new(),
            initial_pressure: zero_expr(),
            force_tags: Vec::new(),
            force_coefficient_scale: 0.0,
            pressure_probes: BTreeMap::new(),
            pressure_difference: Vec::new(),
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct SolidSection {
    /// Body force per mass (m/s²), one component per direction.
    #[serde(default)]
    pub gravity: Vec<f64>,
    /// Quasi-static load increments (the load is ramped linearly).
    #[serde(default)]
    pub load_steps: Option<usize>,
    /// Points where the displacement is reported: name -> coordinates.
    #[serde(default)]
    pub probes: BTreeMap<String, Vec<f64>>,
    /// Transient runs: initial velocity (m/s), one expression per component.
    #[serde(default)]
    pub initial_velocity: Vec<String>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransportSection {
    /// Fluid velocity u (m/s), one expression per component; the convective
    /// velocity is u − u_G in "convective" regions.
    #[serde(default)]
    pub velocity: Vec<String>,
    /// Streamline-upwind Petrov–Galerkin stabilisation where c ≠ 0.
    #[serde(default = "yes")]
    pub supg: bool,
}

impl Default for TransportSection {
    fn default() -> Self {
        TransportSection {
            velocity: Vec::new(),
            supg: true,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshMotion {
    /// Prescribed mesh displacement d(X, t) (m), one expression per component.
    pub displacement: Vec<String>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Problem {
    /// What is solved: "diffusion" (scalar diffusion–reaction, field `u`)
    /// or "transport" (substrate transport, field `phi`).
    pub kind: ProblemKind,
    #[serde(default)]
    pub description: String,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshSection {
    /// "box" (built-in block-structured) or "gmsh" (MSH 4.1 file).
    pub kind: MeshKind,
    /// Gmsh file, relative to the case file.
    pub file: Option<PathBuf>,
    pub x: Option<AxisSection>,
    pub y: Option<AxisSection>,
    pub z: Option<AxisSection>,
    /// Each refinement halves every cell of a box mesh.
    #[serde(default)]
    pub refine: u32,
    #[serde(default = "default_region")]
    pub default_region: String,
    #[serde(default = "default_interface")]
    pub interface: String,
    #[serde(default)]
    pub region: Vec<BoxSection>,
    #[serde(default)]
    pub hole: Vec<BoxSection>,
}

fn default_region() -> String {
    "domain".into()
}
fn default_interface() -> String {
    "interface".into()
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisSection {
    pub points: Vec<f64>,
    pub cells: Vec<usize>,
    #[serde(default)]
    pub grading: Vec<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSection {
    pub name: String,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Material {
    /// m²/s (transport and diffusion problems).
    #[serde(default)]
    pub diffusivity: f64,
    /// Solid: "svk" (St. Venant–Kirchhoff) or "neo-hooke".
    #[serde(default)]
    pub law: Option<SolidLaw>,
    /// Solid: Young's modulus (Pa), Poisson's ratio, density (kg/m³).
    #[serde(default)]
    pub young: f64,
    #[serde(default)]
    pub poisson: f64,
    #[serde(default)]
    pub density: f64,
    /// Fluid: dynamic viscosity μ (Pa s).
    #[serde(default)]
    pub viscosity: f64,
    /// Linear reaction κ in κ·u (1/s).
    #[serde(default)]
    pub reaction_rate: f64,
    /// Substrate kinetics: "none", "zero", "first" or "monod".
    #[serde(default = "no_kinetics")]
    pub kinetics: KineticsKind,
    /// Rate constant k of the kinetics (concentration per second).
    #[serde(default)]
    pub rate: f64,
    /// Half-saturation K (concentration) of first-order and Monod kinetics.
    #[serde(default)]
    pub half_saturation: f64,
    /// Zero order switches off below this concentration (Monod limit);
    /// default 1e-6 × half_saturation.
    #[serde(default)]
    pub zero_order_cutoff: Option<f64>,
    /// "convective" (fluid: ∂Φ/∂t|χ + (u − u_G)·∇Φ) or "conservative"
    /// (biofilm: dΦ/dt + Φ ∇·u_S, the mesh moving with the material).
    #[serde(default = "convective")]
    pub form: TransportForm,
    /// Volume source (expression in x, y, z, t).
    #[serde(default = "zero_expr")]
    pub source: String,
}

fn no_kinetics() -> KineticsKind {
    KineticsKind::None
}
fn convective() -> TransportForm {
    TransportForm::Convective
}

fn zero_expr() -> String {
    "0".into()
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Boundary {
    pub tags: Vec<String>,
    /// "dirichlet": u = value; "neumann": D∇u·n = value (inflow positive);
    /// "robin": D∇u·n = coefficient·(value − u).
    #[serde(rename = "type")]
    pub kind: BoundaryKind,
    /// Scalar problems: the value (expression).
    #[serde(default = "zero_expr")]
    pub value: String,
    /// Solid: one expression per component, displacement (dirichlet) or
    /// traction in Pa (neumann); empty = all zero.
    #[serde(default)]
    pub values: Vec<String>,
    #[serde(default)]
    pub coefficient: f64,
    /// Growth cases: which field the condition is for, "flow" or
    /// "concentration" (other kinds: absent).
    #[serde(default)]
    pub field: Option<BoundaryField>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Initial {
    #[serde(default = "zero_expr")]
    pub value: String,
}

impl Default for Initial {
    fn default() -> Self {
        Initial { value: zero_expr() }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Time {
    #[serde(default = "yes")]
    pub steady: bool,
    #[serde(default)]
    pub t_end: f64,
    #[serde(default)]
    pub dt: f64,
    #[serde(default = "default_theta")]
    pub theta: f64,
    /// After a solver failure the step is redone in sub-steps of
    /// `cut_factor` × Δt (recursively) down to `min_dt` (default Δt/64).
    #[serde(default = "default_cut")]
    pub cut_factor: f64,
    #[serde(default)]
    pub min_dt: Option<f64>,
}

fn default_cut() -> f64 {
    0.5
}

impl Time {
    /// The smallest step a failing step may be cut to.
    pub fn smallest_dt(&self) -> f64 {
        self.min_dt.unwrap_or(self.dt / 64.0)
    }
}

fn yes() -> bool {
    true
}
fn default_theta() -> f64 {
    0.66
}

impl Default for Time {
    fn default() -> Self {
        Time {
            steady: true,
            t_end: 0.0,
            dt: 0.0,
            theta: default_theta(),
            cut_factor: default_cut(),
            min_dt: None,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Solver {
    /// PETSc options (with their prefixes, e.g. "-transport_ksp_rtol 1e-10");
    /// the command line wins over these.
    #[serde(default)]
    pub options: String,
    /// Newton stops when the residual falls by this factor.
    #[serde(default = "default_newton_rtol")]
    pub newton_rtol: f64,
    #[serde(default = "default_newton_max")]
    pub newton_max_iterations: usize,
}

fn default_newton_rtol() -> f64 {
    1e-10
}
fn default_newton_max() -> usize {
    25
}

impl Default for Solver {
    fn default() -> Self {
        Solver {
            options: String::new(),
            newton_rtol: default_newton_rtol(),
            newton_max_iterations: default_newton_max(),
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Output {
    /// Write fields every this many steps (0 = only the last).
    #[serde(default = "one")]
    pub every: usize,
    #[serde(default = "yes")]
    pub fields: bool,
}

fn one() -> usize {
    1
}

impl Default for Output {
    fn default() -> Self {
        Output { every: 1, fields: true }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Verification {
    /// Exact solution; L2 and H1 errors go to summary.json.
    #[serde(default)]
    pub exact: Option<String>,
    /// Compare with the exact kinetics solutions: "batch" (dΦ/dt = −R(Φ),
    /// Φ(0) = `initial`, at every step) or "column" (steady u dΦ/dx = −R(Φ),
    /// Φ(0) = `initial`, at every node).
    #[serde(default)]
    pub kinetics: Option<KineticsCheck>,
    #[serde(default)]
    pub initial: f64,
    /// Column velocity u (m/s).
    #[serde(default)]
    pub velocity: f64,
    /// Fluid: exact velocity (one expression per component) and pressure;
    /// their L2 errors at the final time go to summary.json.
    #[serde(default)]
    pub exact_velocity: Vec<String>,
    #[serde(default)]
    pub exact_pressure: Option<String>,
    /// Mesh motion: exact displacement (one expression per component); the
    /// largest nodal error goes to summary.json.
    #[serde(default)]
    pub exact_displacement: Vec<String>,
    /// Compare the Jacobian with central differences of the residual at
    /// the solution, block by block (tiny meshes only; FSI, fluid, solid,
    /// transport): `jacobian_fd_blocks` and `jacobian_fd_max_rel_error` in
    /// summary.json.
    #[serde(default)]
    pub check_jacobian: bool,
    /// A check of that check: scale the block "rows/cols" (names as in
    /// `jacobian_fd_blocks`) of the Jacobian by 1 + 1e-3 before comparing.
    #[serde(default)]
    pub perturb_jacobian: Option<String>,
    /// Run the case once per kinetics listed (all materials with kinetics),
    /// each in its own subdirectory; the summary gets max_rel_error_<kinetics>.
    #[serde(default)]
    pub sweep: Vec<KineticsKind>,
}

/// A case with its location and parsed expressions.
#[derive(Debug, Clone)]
pub struct LoadedCase {
    pub case: Case,
    pub path: PathBuf,
    pub dir: PathBuf,
}

pub type CaseError = String;

/// Read, apply `--set key=value` overrides, parse and validate.
pub fn load(path: &Path, overrides: &[String]) -> Result<LoadedCase, CaseError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| format!("{file}: cannot read case file: {e}"))?;
    let text = String::from_utf8(bytes).map_err(|_| format!("{file}: not a text file (UTF-8 TOML expected)"))?;
    parse(&text, path, overrides)
}

/// [`load`] from the text of `path`.
pub fn parse(text: &str, path: &Path, overrides: &[String]) -> Result<LoadedCase, CaseError> {
    let file = path.display().to_string();
    let text = text.to_owned();
    let mut value: toml::Table = toml::from_str(&text).map_err(|e| toml_error(&file, &text, &e))?;
    for o in overrides {
        apply_override(&mut value, o).map_err(|e| format!("{file}: --set {}: {e}", clip(o, 80)))?;
    }
    finite::check_table(&file, &value)?;
    let case: Case = if overrides.is_empty() {
        toml::from_str(&text).map_err(|e| toml_error(&file, &text, &e))?
    } else {
        let merged = toml::to_string(&value).map_err(|e| format!("{file}: {e}"))?;
        toml::from_str(&merged).map_err(|e| format!("{file} (after --set): {}", one_line(e.message())))?
    };
    let dir = path
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    let loaded = LoadedCase {
        case,
        path: path.to_path_buf(),
        dir,
    };
    validate(&loaded)?;
    Ok(loaded)
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

fn toml_error(file: &str, text: &str, e: &toml::de::Error) -> String {
    let msg = one_line(e.message());
    match e.span() {
        Some(span) => {
            let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
            let src = text.lines().nth(line - 1).unwrap_or("").trim();
            format!("{file}:{line}: {} (at `{}`)", clip(&msg, 160), clip(src, 60))
        }
        None => format!("{file}: {}", clip(&msg, 160)),
    }
}

/// `a.b.c=value`: value parsed as TOML (number, bool, array, quoted
/// string), else taken as a plain string.
fn apply_override(root: &mut toml::Table, o: &str) -> Result<(), String> {
    let (key, raw) = o.split_once('=').ok_or("expected key=value")?;
    let parsed: toml::Value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(mut t) => t.remove("v").unwrap(),
        Err(_) => toml::Value::String(raw.to_owned()),
    };
    let parts: Vec<&str> = key.trim().split('.').collect();
    let mut cur = root;
    for p in &parts[..parts.len() - 1] {
        cur = cur
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .ok_or_else(|| format!("`{p}` is not a table"))?;
    }
    cur.insert(parts[parts.len() - 1].to_owned(), parsed);
    Ok(())
}

impl LoadedCase {
    pub fn file(&self) -> String {
        self.path.display().to_string()
    }

    pub fn expr(&self, key: &str, s: &str) -> Result<Expr, CaseError> {
        Expr::parse(s, &self.case.constants).map_err(|e| format!("{}: {key}: {e}", self.file()))
    }

    pub fn dim(&self) -> usize {
        if self.case.mesh.z.is_some() {
            3
        } else {
            2
        }
    }

    pub fn mesh_file(&self) -> Option<PathBuf> {
        self.case.mesh.file.as_ref().map(|f| self.dir.join(f))
    }
}

fn validate(lc: &LoadedCase) -> Result<(), CaseError> {
    let c = &lc.case;
    let file = lc.file();
    let bad = |key: &str, msg: &str| Err(format!("{file}: {key}: {msg}"));
    validate_growth(lc)?;
    match c.mesh.kind {
        MeshKind::Box => {
            if c.mesh.x.is_none() || c.mesh.y.is_none() {
                return bad("mesh", "a box mesh needs [mesh.x] and [mesh.y] (and [mesh.z] in 3D)");
            }
            for (name, axis) in [("x", &c.mesh.x), ("y", &c.mesh.y), ("z", &c.mesh.z)] {
                let Some(a) = axis else { continue };
                let key = format!("mesh.{name}");
                if a.points.len() < 2 || a.cells.len() != a.points.len() - 1 {
                    return bad(&key, "give n+1 `points` and n `cells` (one count per segment)");
                }
                if a.points.windows(2).any(|w| w[1] <= w[0]) {
                    return bad(&format!("{key}.points"), "points must increase strictly");
                }
                if a.cells.contains(&0) {
                    return bad(&format!("{key}.cells"), "every segment needs at least one cell");
                }
                if !a.grading.is_empty() && a.grading.len() != a.cells.len() {
                    return bad(
                        &format!("{key}.grading"),
                        "give one grading ratio per segment (or none)",
                    );
                }
                if a.grading.iter().any(|g| *g <= 0.0) {
                    return bad(&format!("{key}.grading"), "grading ratios must be > 0");
                }
            }
            if c.mesh.refine > 6 {
                return bad(
                    "mesh.refine",
                    "at most 6 refinements (each multiplies the cells by 2^dim)",
                );
            }
            for (what, list) in [("region", &c.mesh.region), ("hole", &c.mesh.hole)] {
                for (i, b) in list.iter().enumerate() {
                    let dim = lc.dim();
                    if b.min.len() != dim || b.max.len() != dim {
                        return bad(
                            &format!("mesh.{what}[{i}]"),
                            &format!("min and max need {dim} coordinates"),
                        );
                    }
                    if b.min.iter().zip(&b.max).any(|(a, b)| a >= b) {
                        return bad(&format!("mesh.{what}[{i}]"), "min must be below max in every direction");
                    }
                }
            }
        }
        MeshKind::Gmsh => {
            let Some(f) = lc.mesh_file() else {
                return bad(
                    "mesh.file",
                    "a gmsh mesh needs `file = \"path.msh\"` (relative to the case file)",
                );
            };
            if !f.exists() {
                return bad(
                    "mesh.file",
                    &format!(
                        "mesh file {} does not exist; check the path (relative to the case file)",
                        f.display()
                    ),
                );
            }
        }
    }
    if !(0.0..1.0).contains(&c.fsi.jacobian_reuse_contraction) {
        return bad(
            "fsi.jacobian_reuse_contraction",
            "the residual contraction that keeps the Jacobian must lie in [0, 1) (0: a fresh Jacobian every iteration)",
        );
    }
    if c.fsi.anderson_depth > 20 {
        return bad(
            "fsi.anderson_depth",
            "at most 20 past iterations (5 is the default; 0 turns it off)",
        );
    }
    if !(c.ale.poisson > -1.0 && c.ale.poisson < 0.5) {
        return bad("ale.poisson", "the pseudo-elastic Poisson ratio must lie in (-1, 0.5)");
    }
    if !(c.ale.stiffening >= 0.0 && c.ale.stiffening.is_finite()) {
        return bad("ale.stiffening", "must be >= 0 (0: no stiffening)");
    }
    if c.problem.kind == ProblemKind::Mesh {
        for (i, b) in c.boundary.iter().enumerate() {
            if b.kind != BoundaryKind::Dirichlet {
                return bad(
                    &format!("boundary[{i}].type"),
                    "mesh motion takes dirichlet (prescribed displacement) boundaries only",
                );
            }
        }
    }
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
                return bad(&format!("{key}.law"), "a solid needs law = \"svk\" or \"neo-hooke\"");
            }
            if !(m.young > 0.0 && m.young.is_finite()) {
                return bad(&format!("{key}.young"), "Young's modulus must be > 0 (Pa)");
            }
            if !(m.poisson > -1.0 && m.poisson < 0.5) {
                return bad(&format!("{key}.poisson"), "Poisson's ratio must lie in (-1, 0.5)");
            }
            if m.density < 0.0 {
                return bad(&format!("{key}.density"), "density must be >= 0 (kg/m^3)");
            }
        }
        if fluid {
            if !(m.density > 0.0 && m.density.is_finite()) {
                return bad(&format!("{key}.density"), "a fluid needs density > 0 (kg/m^3)");
            }
            if !(m.viscosity > 0.0 && m.viscosity.is_finite()) {
                return bad(
                    &format!("{key}.viscosity"),
                    "a fluid needs a dynamic viscosity > 0 (Pa s)",
                );
            }
        }
        if !transport {
            continue;
        }
        if !(m.diffusivity > 0.0 && m.diffusivity.is_finite()) {
            return bad(
                &format!("{key}.diffusivity"),
                &format!("{:e} must be a positive number (m^2/s)", m.diffusivity),
            );
        }
        if m.reaction_rate < 0.0 || !m.reaction_rate.is_finite() {
            return bad(&format!("{key}.reaction_rate"), "must be >= 0 (1/s)");
        }
        match m.kinetics {
            KineticsKind::None => {}
            KineticsKind::Zero | KineticsKind::First | KineticsKind::Monod => {
                if m.reaction_rate != 0.0 {
                    return bad(
                        &format!("{key}.reaction_rate"),
                        "give either reaction_rate or kinetics, not both",
                    );
                }
                if !(m.rate >= 0.0 && m.rate.is_finite()) {
                    return bad(&format!("{key}.rate"), "the rate constant k must be >= 0");
                }
                if m.kinetics != KineticsKind::Zero && !(m.half_saturation > 0.0) {
                    return bad(
                        &format!("{key}.half_saturation"),
                        &format!("{} kinetics need half_saturation K > 0", m.kinetics),
                    );
                }
                if m.kinetics == KineticsKind::Zero && m.zero_order_cutoff.is_none() && !(m.half_saturation > 0.0) {
                    return bad(
                        &format!("{key}.zero_order_cutoff"),
                        "zero-order kinetics need zero_order_cutoff > 0 (or a half_saturation)",
                    );
                }
                if let Some(cut) = m.zero_order_cutoff {
                    if !(cut > 0.0) {
                        return bad(&format!("{key}.zero_order_cutoff"), "must be > 0");
                    }
                }
            }
        }
        lc.expr(&format!("{key}.source"), &m.source)?;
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
                return bad(
                    &format!("{key}.field"),
                    "a growth case needs field = \"flow\" or \"concentration\" on every boundary",
                )
            }
            (_, Some(_)) => {
                return bad(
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
            return bad(
                &format!("{key}.type"),
                &format!("`{}` is not a {what} condition; use {hint}", b.kind),
            );
        }
        if b.kind == Robin && !(b.coefficient > 0.0) {
            return bad(
                &format!("{key}.coefficient"),
                "a robin condition needs a coefficient > 0",
            );
        }
        if b.tags.is_empty() {
            return bad(&format!("{key}.tags"), "name at least one boundary tag");
        }
        lc.expr(&format!("{key}.value"), &b.value)?;
        for (j, v) in b.values.iter().enumerate() {
            lc.expr(&format!("{key}.values[{j}]"), v)?;
        }
    }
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
        return bad("fluid.force_coefficient_scale", "must be >= 0 (0: no coefficients)");
    }
    if !f.pressure_difference.is_empty() {
        if f.pressure_difference.len() != 2 {
            return bad("fluid.pressure_difference", "name exactly two pressure probes");
        }
        for n in &f.pressure_difference {
            if !f.pressure_probes.contains_key(n) {
                return bad(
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
            return bad(
                "mesh_motion",
                "a moving mesh needs a transient run ([time] steady = false)",
            );
        }
    }
    if !(c.solver.newton_rtol > 0.0 && c.solver.newton_rtol < 1.0) {
        return bad("solver.newton_rtol", "must lie in (0, 1)");
    }
    if c.solver.newton_max_iterations == 0 {
        return bad("solver.newton_max_iterations", "must be at least 1");
    }
    let t = &c.time;
    if !(t.theta >= 0.5 && t.theta <= 1.0) {
        return bad(
            "time.theta",
            &format!("{} is outside [0.5, 1] (0.5 Crank–Nicolson, 1 backward Euler)", t.theta),
        );
    }
    if !t.steady {
        if !(t.dt > 0.0) {
            return bad("time.dt", "a transient run needs dt > 0 (s)");
        }
        if !(t.t_end > 0.0) {
            return bad("time.t_end", "a transient run needs t_end > 0 (s)");
        }
        if !(t.cut_factor > 0.0 && t.cut_factor < 1.0) {
            return bad("time.cut_factor", "must lie in (0, 1), e.g. 0.5 (halve the step)");
        }
        if let Some(m) = t.min_dt {
            if !(m > 0.0 && m <= t.dt) {
                return bad("time.min_dt", "must lie in (0, dt]");
            }
        }
        if t.t_end / t.dt > 1e8 {
            return bad("time.dt", "more than 1e8 steps; increase dt or decrease t_end");
        }
    }
    crate::petsc::options::parse_option_string(&c.solver.options)
        .map_err(|e| format!("{file}: solver.options: {}", e.message))?;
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
            return bad(
                "verification.initial",
                "the kinetics comparison needs the initial/inlet value > 0",
            );
        }
        if v.kinetics == Some(KineticsCheck::Column) && !(v.velocity > 0.0) {
            return bad(
                "verification.velocity",
                "the column comparison needs the velocity u > 0 (m/s)",
            );
        }
        for k in &v.sweep {
            if *k == KineticsKind::None {
                return bad(
                    "verification.sweep",
                    &format!("`{k}` is not a kinetics; use zero, first or monod"),
                );
            }
        }
        if !v.sweep.is_empty() && v.kinetics.is_none() {
            return bad(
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
    let file = lc.file();
    let bad = |key: &str, msg: &str| Err(format!("{file}: {key}: {msg}"));
    let Some(g) = &c.growth else {
        if c.problem.kind == ProblemKind::Growth {
            return bad(
                "growth",
                "a growth case needs a [growth] section (steps, dt_bio, inner_steps_first, inner_steps)",
            );
        }
        return Ok(());
    };
    if c.problem.kind != ProblemKind::Growth {
        return bad(
            "growth",
            "only problem.kind = \"growth\" reads [growth]; remove it or change the kind",
        );
    }
    if g.steps == 0 {
        return bad("growth.steps", "at least one growth step");
    }
    if !(g.dt_bio > 0.0 && g.dt_bio.is_finite()) {
        return bad("growth.dt_bio", "the biological time step must be > 0 (s)");
    }
    for (key, v) in [
        ("k1", g.k1),
        ("k2", g.k2),
        ("k3", g.k3),
        ("k2_compression", g.k2_compression.unwrap_or(0.0)),
    ] {
        if !v.is_finite() || v < 0.0 {
            return bad(&format!("growth.{key}"), "growth coefficients must be finite and >= 0");
        }
    }
    if g.inner_steps_first == 0 || g.inner_steps == 0 {
        return bad(
            "growth.inner_steps",
            "inner loops need at least one step (inner_steps_first, inner_steps)",
        );
    }
    if !(g.steady_tolerance >= 0.0) {
        return bad("growth.steady_tolerance", "must be >= 0 (0: fixed inner loop length)");
    }
    if g.keep_checkpoints == 0 {
        return bad("growth.keep_checkpoints", "keep at least the newest checkpoint (1)");
    }
    if !(g.min_jacobian_ratio > 0.0 && g.min_jacobian_ratio < 1.0) {
        return bad("growth.min_jacobian_ratio", "must lie in (0, 1)");
    }
    if c.time.steady {
        return bad(
            "time.steady",
            "a growth case runs transient inner loops: set steady = false and dt",
        );
    }
    if !c.materials.values().any(|m| m.form == TransportForm::Conservative) {
        return bad(
            "materials",
            "a growth case needs a biofilm region: a material with form = \"conservative\"",
        );
    }
    if g.flow == GrowthFlow::Fsi {
        for (name, m) in &c.materials {
            if (m.form == TransportForm::Conservative) != m.law.is_some() {
                return bad(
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
