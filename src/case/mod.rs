//! Case files: TOML in SI units, one typed table per concern.
//!
//! Unknown keys are rejected, values are range-checked, and every error is
//! one line naming the file, the key (or line) and what to change.

// `!(x > 0.0)` is deliberate: it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

mod detachment;
mod fingerprint;
mod finite;
pub mod kinds;
mod remesh;
mod validate;
pub use detachment::DetachmentSection;
pub use fingerprint::{case_fingerprint, first_difference};
pub use finite::check_expressions_on_mesh;
pub use kinds::*;
pub use remesh::RemeshSection;
use validate::validate;
pub use validate::validate_against_mesh;

use crate::error::clip;
use crate::expr::Expr;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Case {
    /// `[problem]`: what is solved.
    pub problem: Problem,
    /// `[constants]`: named numbers that every expression may use.
    #[serde(default)]
    pub constants: BTreeMap<String, f64>,
    /// `[mesh]`: a built-in box or a Gmsh file.
    pub mesh: MeshSection,
    /// `[materials.<region>]`: the coefficients of each mesh region.
    #[serde(default)]
    pub materials: BTreeMap<String, Material>,
    /// `[[boundary]]`: the boundary conditions, each on a set of tags.
    #[serde(default)]
    pub boundary: Vec<Boundary>,
    /// `[initial]`: the initial value of scalar problems.
    #[serde(default)]
    pub initial: Initial,
    /// `[time]`: steady or transient, and the time step.
    #[serde(default)]
    pub time: Time,
    /// `[solver]`: Newton settings and PETSc options.
    #[serde(default)]
    pub solver: Solver,
    /// `[output]`: what is written, and how often.
    #[serde(default)]
    pub output: Output,
    /// `[verification]`: exact solutions and benchmark comparisons.
    #[serde(default)]
    pub verification: Option<Verification>,
    /// `[transport]`: the flow that carries the substrate.
    #[serde(default)]
    pub transport: TransportSection,
    /// `[mesh_motion]`: a prescribed motion of the mesh.
    #[serde(default)]
    pub mesh_motion: Option<MeshMotion>,
    /// `[solid]`: loads, probes and the initial velocity of structures.
    #[serde(default)]
    pub solid: SolidSection,
    /// `[fluid]`: forms, forces, initial state and probes of flows.
    #[serde(default)]
    pub fluid: FluidSection,
    /// `[ale]`: the motion of the fluid mesh.
    #[serde(default)]
    pub ale: AleSection,
    /// `[fsi]`: fluid–structure coupling and its solver.
    #[serde(default)]
    pub fsi: FsiSection,
    /// `[growth]`: growth cases only.
    #[serde(default)]
    pub growth: Option<GrowthSection>,
    /// `[remesh]`: growth cases only: when to mesh the domain afresh.
    #[serde(default)]
    pub remesh: Option<RemeshSection>,
    /// `[detachment]`: growth cases only: erosion and sloughing.
    #[serde(default)]
    pub detachment: Option<DetachmentSection>,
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
    /// Number of growth steps.
    pub steps: usize,
    /// The biological time step Δt_bio (s).
    pub dt_bio: f64,
    /// Growth law v = K1 J − K2 |σ| − K3 |τ| (m/s): K1, the factor of the
    /// substrate flux J into the biofilm.
    #[serde(default)]
    pub k1: f64,
    /// K2 for tension (σ > 0).
    #[serde(default)]
    pub k2: f64,
    /// K2 for compression (σ < 0); defaults to `k2`.
    #[serde(default)]
    pub k2_compression: Option<f64>,
    /// K3, the factor of the shear stress τ.
    #[serde(default)]
    pub k3: f64,
    /// What σ and τ are: the fluid "traction" on Γ (Pa; K2, K3 in
    /// m/(Pa s)) or the "nodal-force" of each Γ node (N; K2, K3 in m/(N s)),
    /// as the paper's code, whose Table I constants assume it.
    #[serde(default = "traction")]
    pub stress_measure: StressMeasureKind,
    /// Plane (2D) problems with nodal forces: the slab depth (m) that turns
    /// a line force into a force. Default: the paper's 0.01 mm.
    #[serde(default = "default_depth")]
    pub depth: f64,
    /// The pressure σ is measured from (see [`ReferencePressure`]).
    #[serde(default)]
    pub reference_pressure: ReferencePressure,
    /// The part Γ_g of the interface that may move (default: all of Γ).
    #[serde(default)]
    pub grow_tag: Option<String>,
    /// Inner loop length: the first loop.
    pub inner_steps_first: usize,
    /// Inner loop length: the later (warm-started) loops.
    pub inner_steps: usize,
    /// Stop an inner loop early once the relative change per step of the
    /// velocity and the concentration falls below this (0: fixed length).
    #[serde(default)]
    pub steady_tolerance: f64,
    /// Which J, σ, τ drive growth: "last" inner step, the "mean" over the
    /// inner loop, or the mean over the last `fsi.periods` "periods" of the
    /// fluid force on the interface across the flow (flapping streamers).
    #[serde(default = "last")]
    pub average: GrowthAverage,
    /// `average = "periods"`: stop an inner loop once its last periods
    /// agree (period and amplitude) to this relative variation (0: run
    /// the loop's length). Kept apart from `steady_tolerance`, because a
    /// flow that has not started to oscillate yet changes slowly too.
    #[serde(default)]
    pub period_tolerance: f64,
    /// `average = "periods"`: the inner steps at the start of each loop
    /// that the period analysis leaves out (a start-up or a forced
    /// transient that can look periodic over a few periods).
    #[serde(default)]
    pub period_skip: usize,
    /// `average = "mean"`: the inner steps at the start of each loop left
    /// out of the mean (the start-up transient); default half the loop.
    #[serde(default)]
    pub mean_skip: Option<usize>,
    /// Sweeps of neighbour averaging of the growth speed along Γ_g (0:
    /// none; convex corners, where nodal stresses are singular, need some).
    #[serde(default)]
    pub smoothing: usize,
    /// Boundaries whose nodes stay put in the growth step (besides the
    /// biofilm's own outer boundary, always fixed).
    #[serde(default)]
    pub fixed: Vec<String>,
    /// Boundaries along which nodes may slide in the growth step
    /// (axis-aligned; normal displacement zero).
    #[serde(default)]
    pub slip: Vec<String>,
    /// Smallest allowed ratio of a cell's corner Jacobian after a growth
    /// step to its value before; below it the step is split in halves.
    #[serde(default = "default_min_jacobian_ratio")]
    pub min_jacobian_ratio: f64,
    /// How often a growth step may be split (at most 2^max_splits
    /// sub-steps) before the run stops.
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

fn traction() -> StressMeasureKind {
    StressMeasureKind::Traction
}
fn default_depth() -> f64 {
    1e-5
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
#[serde(deny_unknown_fields, default)]
pub struct FsiSection {
    /// Boundaries where the displacement (structure and fluid mesh) is zero.
    pub fixed: Vec<String>,
    /// Points where the structure displacement is reported (`ux_<name>`, `uy_<name>`).
    pub probes: BTreeMap<String, Vec<f64>>,
    /// Transient runs: periods analysed at the end for `<key>_mean`,
    /// `<key>_amplitude`, `<key>_frequency` (when the signals are periodic).
    pub periods: usize,
    /// The linear solver preset under `-fsi_`: "lu" (MUMPS) or "fieldsplit"
    /// (FGMRES + block Gauss–Seidel with AMG); options override either.
    pub solver: FsiSolver,
    /// Transient runs with "lu": keep the factorisation (as GMRES's
    /// preconditioner for the current Jacobian) while solves take at most
    /// this many iterations; 0 factors at every Newton iteration.
    pub lu_reuse_iterations: usize,
    /// Transient runs with "fieldsplit": keep the preconditioner (the
    /// splits' blocks, AMG hierarchies and PCD operators) for the next
    /// Newton iterations and steps while a solve takes at most this factor
    /// times the outer iterations of the solve right after it was built (a
    /// solve that needs more stops there and is redone with a new one); 0
    /// builds it at every iteration.
    pub fieldsplit_reuse_growth: f64,
    /// Transient runs: keep the Jacobian itself (with "lu" with its
    /// factorisation, a Newton iteration is then one residual and one
    /// triangular solve; with "fieldsplit" within a step, the preconditioner
    /// following `fieldsplit_reuse_growth`) while the iterations since it was
    /// assembled reduce |R| at least by this factor each, on average;
    /// otherwise the next iteration assembles (and with "lu" factors) a
    /// fresh one (so does an iteration
    /// that contracts by less than 0.5, and one from which the tolerance is
    /// not reachable at that rate within `solver.newton_max_iterations`).
    /// 0: a fresh Jacobian at every iteration, preconditioned by the kept
    /// factorisation (see `lu_reuse_iterations`). Default 0.3, with
    /// "fieldsplit" [`FIELDSPLIT_JACOBIAN_REUSE`].
    pub jacobian_reuse_contraction: f64,
    /// With a kept Jacobian: Anderson acceleration of the Newton-chord
    /// iterations over this many past iterations (0: plain chord).
    pub anderson_depth: usize,
    /// 2D, with a kept Jacobian: apply it turned with the structure's
    /// rotation since it was assembled (the structure laws are objective),
    /// so that it stays close to the current Jacobian for longer.
    pub corotate: bool,
    /// Transient runs: Newton stops at `solver.newton_rtol` times |R| at
    /// the step's start ("step-start": the old level with the new boundary
    /// values) or at the predicted first iterate ("first-iterate"),
    /// whichever is larger.
    pub newton_reference: NewtonReference,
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
/// `fsi.jacobian_reuse_contraction` with "fieldsplit" when the case does
/// not set it: there a fresh Jacobian costs less than one outer solve, so
/// a kept one must contract |R| much faster to pay (at 5.4e5 unknowns in
/// 3D, 0.03 took 5 Newton iterations and 2 Jacobians, 0.3 took 8 and 1).
pub const FIELDSPLIT_JACOBIAN_REUSE: f64 = 0.03;

/// Defaults that depend on other values: `fsi.jacobian_reuse_contraction`
/// with the fieldsplit solver, unless `table` (the case as given, with
/// `--set`) sets it.
fn resolve_dependent_defaults(case: &mut Case, table: &toml::Table) {
    let given = table
        .get("fsi")
        .and_then(|f| f.as_table())
        .is_some_and(|f| f.contains_key("jacobian_reuse_contraction"));
    if !given && case.fsi.solver == FsiSolver::Fieldsplit {
        case.fsi.jacobian_reuse_contraction = FIELDSPLIT_JACOBIAN_REUSE;
    }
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
            fieldsplit_reuse_growth: 1.5,
            jacobian_reuse_contraction: default_jacobian_reuse(),
            anderson_depth: default_anderson_depth(),
            corotate: true,
            newton_reference: NewtonReference::StepStart,
        }
    }
}

/// Pseudo-elastic mesh motion (`kind = "mesh"`, and the fluid mesh of FSI).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AleSection {
    /// Poisson ratio of the pseudo-elastic material.
    pub poisson: f64,
    /// Cell stiffness × (mean volume / volume)^stiffening; 0 = none.
    pub stiffening: f64,
    /// The FSI fluid mesh: "linear" pseudo-elasticity or a "neo-hooke"
    /// pseudo-solid (nonlinear; resists collapsing cells).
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
#[serde(deny_unknown_fields, default)]
pub struct FluidSection {
    /// "stress": 2μ ε(u):ε(w), traction-free outflow, the form FSI needs;
    /// "laplacian": μ ∇u:∇w, the do-nothing outflow of the DFG benchmarks.
    pub viscous_form: ViscousForm,
    /// Body force per volume (N/m³), one expression per component.
    pub body_force: Vec<String>,
    /// Initial velocity (m/s), one expression per component; default rest.
    pub initial_velocity: Vec<String>,
    /// Initial pressure (Pa): only the first Newton guess.
    pub initial_pressure: String,
    /// Boundaries whose fluid force is reported as `drag` (x) and `lift` (y).
    pub force_tags: Vec<String>,
    /// If > 0, also report c_d and c_l = scale × (drag, lift), e.g. 2/(ρ Ū² D).
    pub force_coefficient_scale: f64,
    /// Points where the pressure is reported (`p_<name>`): name -> coordinates.
    pub pressure_probes: BTreeMap<String, Vec<f64>>,
    /// Two probe names: `delta_p` = p(first) − p(second).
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

/// Every key is optional.
#[derive(Debug, Clone, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SolidSection {
    /// Body force per mass (m/s²), one component per direction.
    pub gravity: Vec<f64>,
    /// Quasi-static load increments (the load is ramped linearly).
    pub load_steps: Option<usize>,
    /// Points where the displacement is reported: name -> coordinates.
    pub probes: BTreeMap<String, Vec<f64>>,
    /// Transient runs: initial velocity (m/s), one expression per component.
    pub initial_velocity: Vec<String>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TransportSection {
    /// Fluid velocity u (m/s), one expression per component; the convective
    /// velocity is u − u_G in "convective" regions.
    pub velocity: Vec<String>,
    /// Streamline-upwind Petrov–Galerkin stabilisation where c ≠ 0.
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
    /// Free text about the case (not part of the solution).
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
    /// Box mesh: the axes, `[mesh.z]` only in 3D.
    pub x: Option<AxisSection>,
    pub y: Option<AxisSection>,
    pub z: Option<AxisSection>,
    /// Each refinement halves every cell of a box mesh.
    #[serde(default)]
    pub refine: u32,
    /// Box mesh: the region of the cells in no `[[mesh.region]]`.
    #[serde(default = "default_region")]
    pub default_region: String,
    /// The boundary tag of the faces between two regions (the biofilm
    /// surface).
    #[serde(default = "default_interface")]
    pub interface: String,
    /// Box mesh: boxes of cells of a named region (later ones win).
    #[serde(default)]
    pub region: Vec<BoxSection>,
    /// Box mesh: boxes of removed cells; their faces get the hole's name.
    #[serde(default)]
    pub hole: Vec<BoxSection>,
    /// How the cells are divided among the ranks.
    #[serde(default = "metis")]
    pub partitioner: Partitioner,
}

fn metis() -> Partitioner {
    Partitioner::Metis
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
    /// Segment ends (m), increasing.
    pub points: Vec<f64>,
    /// Cells per segment.
    pub cells: Vec<usize>,
    /// Last over first cell size per segment; empty: uniform.
    #[serde(default)]
    pub grading: Vec<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSection {
    /// Region name, or for a hole the boundary tag of its faces.
    pub name: String,
    /// Lower and upper corner (m), one entry per direction.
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
    /// Solid: Young's modulus (Pa).
    #[serde(default)]
    pub young: f64,
    /// Solid: Poisson's ratio.
    #[serde(default)]
    pub poisson: f64,
    /// Density (kg/m³); a fluid needs one, for a solid it may be 0.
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
    /// The mesh boundary tags the condition holds on.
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
    /// Robin: the transfer coefficient (m/s).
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
    /// Expression in x, y, z.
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
    /// One steady solve (default) instead of time steps.
    #[serde(default = "yes")]
    pub steady: bool,
    /// Transient runs: the end time and the step Δt (s).
    #[serde(default)]
    pub t_end: f64,
    #[serde(default)]
    pub dt: f64,
    /// θ of the one-step-θ scheme: 0.5 Crank–Nicolson, 1 backward Euler.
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
    /// Newton iterations at most, per solve.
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
#[serde(deny_unknown_fields, default)]
pub struct Output {
    /// Write fields every this many steps (0 = only the last).
    pub every: usize,
    /// Write the fields (`fields.xdmf`) at all.
    pub fields: bool,
    /// Time-stepping runs: write a checkpoint every this many steps
    /// (0 = only when a stop is requested), so that a crashed job loses
    /// at most that many steps.
    pub checkpoint_every: usize,
    /// How many of those periodic checkpoints to keep (the newest).
    pub keep_checkpoints: usize,
}

impl Default for Output {
    fn default() -> Self {
        Output {
            every: 1,
            fields: true,
            checkpoint_every: 0,
            keep_checkpoints: 2,
        }
    }
}

/// Every key is optional.
#[derive(Debug, Clone, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Verification {
    /// Exact solution; L2 and H1 errors go to summary.json.
    pub exact: Option<String>,
    /// Compare with the exact kinetics solutions: "batch" (dΦ/dt = −R(Φ),
    /// Φ(0) = `initial`, at every step) or "column" (steady u dΦ/dx = −R(Φ),
    /// Φ(0) = `initial`, at every node).
    pub kinetics: Option<KineticsCheck>,
    /// Φ(0): the initial (batch) or inlet (column) concentration.
    pub initial: f64,
    /// Column velocity u (m/s).
    pub velocity: f64,
    /// Fluid: exact velocity (one expression per component); its L2 error
    /// at the final time goes to summary.json.
    pub exact_velocity: Vec<String>,
    /// Fluid: exact pressure, likewise.
    pub exact_pressure: Option<String>,
    /// Mesh motion: exact displacement (one expression per component); the
    /// largest nodal error goes to summary.json.
    pub exact_displacement: Vec<String>,
    /// Compare the Jacobian with central differences of the residual at
    /// the solution, block by block (tiny meshes only; FSI, fluid, solid,
    /// transport): `jacobian_fd_blocks` and `jacobian_fd_max_rel_error` in
    /// summary.json.
    pub check_jacobian: bool,
    /// A check of that check: scale the block "rows/cols" (names as in
    /// `jacobian_fd_blocks`) of the Jacobian by 1 + 1e-3 before comparing.
    pub perturb_jacobian: Option<String>,
    /// Run the case once per kinetics listed (all materials with kinetics),
    /// each in its own subdirectory; the summary gets max_rel_error_<kinetics>.
    pub sweep: Vec<KineticsKind>,
}

/// A case with its location and parsed expressions.
#[derive(Debug, Clone)]
pub struct LoadedCase {
    pub case: Case,
    /// The case file, and its folder (where relative paths start).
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
    let mut case: Case = if overrides.is_empty() {
        toml::from_str(&text).map_err(|e| toml_error(&file, &text, &e))?
    } else {
        let merged = toml::to_string(&value).map_err(|e| format!("{file}: {e}"))?;
        toml::from_str(&merged).map_err(|e| format!("{file} (after --set): {}", one_line(e.message())))?
    };
    resolve_dependent_defaults(&mut case, &value);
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
        Expr::parse(s, &self.case.constants).or_else(|e| self.bad(key, &e))
    }

    /// The error for case key `key`: `<file>: <key>: <msg>`.
    fn bad<T>(&self, key: &str, msg: &str) -> Result<T, CaseError> {
        Err(format!("{}: {key}: {msg}", self.file()))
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

#[cfg(test)]
mod tests {
    use super::*;

    fn contraction(sets: &[&str]) -> f64 {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("cases/fsi-block-3d.toml");
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        load(&path, &sets)
            .expect("the case loads")
            .case
            .fsi
            .jacobian_reuse_contraction
    }

    #[test]
    fn the_kept_jacobians_contraction_defaults_by_solver_unless_set() {
        assert_eq!(contraction(&[]), default_jacobian_reuse());
        assert_eq!(contraction(&["fsi.solver=\"fieldsplit\""]), FIELDSPLIT_JACOBIAN_REUSE);
        let both = ["fsi.solver=\"fieldsplit\"", "fsi.jacobian_reuse_contraction=0.3"];
        assert_eq!(contraction(&both), 0.3);
    }
}
