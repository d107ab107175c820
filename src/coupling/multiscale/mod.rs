//! Algorithm 1: the multi-scale loop of a growth run.
//!
//! Each growth step runs an inner (fast) loop of FSI and transport steps
//! on the current reference configuration, takes J, σ, τ on the interface
//! from it, computes the growth displacement on rank 0, moves the whole
//! mesh by a pseudo-elastic solve with that displacement on Γ_g, and makes
//! the moved mesh the new reference configuration (no residual stress).
//! The next inner loop starts from the last velocity, pressure and
//! concentration. Between the steps the state stays distributed: each
//! rank keeps its part of the mesh, moved in place, and the fields at its
//! owned nodes. The growth law sees only Γ: its faces and nodal data are
//! gathered at rank 0 ([`Surface`]). Whole-mesh arrays (by node of the
//! mesh as built) are made for the checkpoint (at rank 0) and for the
//! steps that work on the whole mesh: sloughing, remeshing and a new
//! partition. Each growth step's record in the summary says how many
//! bytes each of these took.

use crate::case::{GrowthAverage, GrowthFlow, GrowthSection, LoadedCase, Repartition, TransportForm};
use crate::coupling::fsi::{self, Fsi};
use crate::error::{Context, Error, Result};
use crate::fem::assembly::region_integrals_in;
use crate::fem::{DofLayout, FieldSpec};
use crate::info;
use crate::io::checkpoint::{self, Checkpoint, Fingerprint, InnerState, Record};
use crate::io::dense;
use crate::io::{write_atomic, FieldWriter};
use crate::log::Progress;
use crate::mesh::partition::{imbalance, partition_cells_weighted};
use crate::mesh::{LocalMesh, Mesh};
use crate::physics::ale::MeshMotion;
use crate::physics::growth::surface::OwnedData;
use crate::physics::growth::{self, GrowthLaw, GrowthTags, InterfaceData, StressMeasure, Surface};
use crate::physics::transport::Transport;
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use serde_json::json;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

mod detachment;
mod inner;
mod mesh_update;
mod remeshing;
mod surface;

use inner::inner_loop;
use mesh_update::{move_mesh, Moved};
use surface::gather_surface;

/// Wall seconds of rank 0 in each phase of a growth run.
#[derive(Debug, Default, Clone, Copy)]
pub struct Timers {
    /// Partitions and the solvers of every inner loop built.
    pub setup: f64,
    /// FSI (or fluid) steps of the inner loops, interface stresses included.
    pub fsi: f64,
    /// Transport steps of the inner loops.
    pub transport: f64,
    /// Growth law and mesh-motion solves.
    pub growth: f64,
    /// Fields, interface.csv and checkpoints written.
    pub io: f64,
}

/// What a growth run reports: the final mesh's size, the results by name
/// and the phase timers.
pub struct GrowthReport {
    pub dim: usize,
    pub cells: usize,
    pub nodes: usize,
    pub results: serde_json::Map<String, serde_json::Value>,
    pub timers: Timers,
}

/// The state between growth steps.
struct State {
    /// The whole mesh: its topology, on every rank, and its coordinates as
    /// of the last step on the whole mesh ([`State::gather_whole`]); the
    /// part `local` holds the current reference configuration.
    mesh: Mesh,
    part: Vec<usize>,
    /// This rank's part of the mesh under `part`.
    local: LocalMesh,
    step: usize,
    t_bio: f64,
    /// Hydrodynamic time, continued from one inner loop to the next (so
    /// that a start-up ramp of the boundary data acts only once).
    t_fast: f64,
    has_flow: bool,
    /// The warm start at the owned nodes of `local`.
    velocity: Vec<f64>,
    pressure: Vec<f64>,
    phi: Option<Vec<f64>>,
    /// The fields as whole-mesh arrays, during the steps on the whole mesh.
    whole: Option<Whole>,
    /// Bytes each rank received for whole-mesh arrays in this growth step.
    whole_bytes: usize,
    /// Restarted inside an inner loop: where it stopped.
    resume: Option<InnerState>,
    /// The case and initial mesh, for the checkpoints.
    fingerprint: Fingerprint,
    /// What the summary reports of the growth steps so far.
    totals: Totals,
    /// The checkpoint restarted from inside an inner loop (its solver state).
    resume_extra: Option<Record>,
    /// The number of Γ's nodes.
    interface_nodes: usize,
    /// Which regions are biofilm, and the tagged faces whose own cell is
    /// not but whose cell across is (for the mesh motion's zeros).
    is_biofilm: Vec<bool>,
    across: std::collections::HashSet<[usize; 4]>,
    /// The repartition weight of each cell.
    weights: Vec<i32>,
    /// What `interface_nodes` and `weights` are made from: Γ's tag and the weight
    /// of each region.
    interface_tag: u32,
    region_weights: Vec<i32>,
    /// The MSH text of the last remesh (the topology the checkpoints must
    /// carry once the mesh is no longer the one built from the case).
    msh_text: Option<String>,
    /// Cells changed region (detachment): the checkpoints carry the
    /// regions and the tagged faces.
    topology_changed: bool,
}

/// The fields as whole-mesh arrays, by node of the mesh as built.
struct Whole {
    velocity: Vec<f64>,
    pressure: Vec<f64>,
    phi: Option<Vec<f64>>,
}

/// The summary's record of the growth steps done, kept in checkpoints so
/// that a continued run reports the whole run.
#[derive(Debug, Clone)]
struct Totals {
    records: Vec<serde_json::Value>,
    balance_end_max: f64,
    sub_steps: usize,
    repartitions: usize,
    jacobian_ratio_min: f64,
    aspect_max: f64,
    /// One record per remesh, and per detachment.
    remeshes: Vec<serde_json::Value>,
    detachments: Vec<serde_json::Value>,
}

impl Totals {
    fn new() -> Totals {
        Totals {
            records: Vec::new(),
            balance_end_max: 0.0,
            sub_steps: 0,
            repartitions: 0,
            jacobian_ratio_min: f64::INFINITY,
            aspect_max: 1.0,
            remeshes: Vec::new(),
            detachments: Vec::new(),
        }
    }

    fn save(&self, r: &mut Record) {
        r.put_text(
            "totals/records",
            serde_json::Value::Array(self.records.clone()).to_string(),
        );
        for (name, list) in [
            ("totals/remeshes", &self.remeshes),
            ("totals/detachments", &self.detachments),
        ] {
            r.put_text(name, serde_json::Value::Array(list.clone()).to_string());
        }
        r.put(
            "totals/scalars",
            5,
            vec![
                self.balance_end_max,
                self.sub_steps as f64,
                self.repartitions as f64,
                self.jacobian_ratio_min,
                self.aspect_max,
            ],
        );
    }

    fn restore(r: &Record) -> std::result::Result<Totals, String> {
        let records: serde_json::Value =
            serde_json::from_str(r.text("totals/records")?).map_err(|_| "totals/records is damaged".to_string())?;
        let v = r.reals("totals/scalars", 5)?;
        // Lists a checkpoint of a run without remeshing or detachment may lack.
        let list = |name: &str| -> std::result::Result<Vec<serde_json::Value>, String> {
            match r.text(name) {
                Ok(text) => serde_json::from_str::<serde_json::Value>(text)
                    .ok()
                    .and_then(|v| v.as_array().cloned())
                    .ok_or(format!("{name} is damaged")),
                Err(_) => Ok(Vec::new()),
            }
        };
        Ok(Totals {
            records: records.as_array().cloned().ok_or("totals/records is damaged")?,
            remeshes: list("totals/remeshes")?,
            detachments: list("totals/detachments")?,
            balance_end_max: v[0],
            sub_steps: v[1] as usize,
            repartitions: v[2] as usize,
            jacobian_ratio_min: v[3],
            aspect_max: v[4],
        })
    }
}

/// What an inner loop leaves behind.
struct Inner {
    steps: usize,
    t_end: f64,
    /// J, σ, τ that drive growth, the last step's (owned nodes), and what
    /// the first are averaged over.
    data: InterfaceData,
    last: InterfaceData,
    averaging: inner::Averaging,
    /// At the owned nodes; Φ also at every local node (ghosts included).
    velocity: Vec<f64>,
    pressure: Vec<f64>,
    phi: Vec<f64>,
    phi_local: Vec<f64>,
    /// The structure's displacement at the end of the loop (zero when
    /// rigid or without flow), owned nodes; and on the whole mesh when
    /// detachment needs the deformed configuration.
    displacement: Vec<f64>,
    displacement_whole: Option<Vec<f64>>,
    /// The last step's mass balance: |sum| / largest term, and the terms.
    balance_rel: f64,
    balance: crate::physics::transport::Balance,
    fsi_newton_max: usize,
    transport_newton_max: usize,
    /// Relative change per step of velocity and concentration at the end.
    last_change: f64,
}

/// Unknowns each region carries per node: the cell weights of a repartition.
fn region_weights(lc: &LoadedCase, mesh: &Mesh) -> Vec<i32> {
    let flow = lc.case.growth.as_ref().is_some_and(|g| g.flow == GrowthFlow::Fsi);
    let d = mesh.dim as i32;
    mesh.regions
        .iter()
        .map(|r| match (flow, lc.case.materials[r].law.is_some()) {
            (false, _) => 1,
            (true, true) => d + 1,
            (true, false) => 2 * d + 2,
        })
        .collect()
}

fn tag_id(mesh: &Mesh, lc: &LoadedCase, key: &str, tag: &str) -> Result<u32> {
    mesh.boundary_id(tag).ok_or_else(|| {
        Error::input(format!(
            "{}: {key}: the mesh has no boundary `{tag}` (it has: {}); fix the tag",
            lc.file(),
            mesh.boundaries.join(", ")
        ))
    })
}

/// What every growth step of a run uses: the case, the law, the tags and
/// the output.
struct Growth<'a> {
    lc: &'a LoadedCase,
    g: &'a GrowthSection,
    law: GrowthLaw,
    tags: GrowthTags,
    is_biofilm: Vec<bool>,
    /// Sloughing: the substratum's tags and the region detached cells join.
    substratum: Vec<u32>,
    fluid_region: u32,
    /// The header of interface.csv.
    header: String,
    out_dir: &'a Path,
    world: &'a SimpleCommunicator,
}

/// Run the growth case `lc` on the mesh `mesh` (every rank holds it), from the start or
/// from the checkpoint `restart`.
pub fn run(
    lc: &LoadedCase,
    mesh: Mesh,
    out: &mut crate::io::run_dir::Output,
    restart: Option<&Path>,
    world: &SimpleCommunicator,
) -> Result<GrowthReport> {
    let g = lc.case.growth.as_ref().expect("validated: growth cases have [growth]");
    let tags = growth_tags(lc, g, &mesh)?;
    let is_biofilm: Vec<bool> = mesh
        .regions
        .iter()
        .map(|r| lc.case.materials[r].form == TransportForm::Conservative)
        .collect();
    let substratum = match &lc.case.detachment {
        Some(d) => d
            .substratum
            .iter()
            .map(|t| tag_id(&mesh, lc, "detachment.substratum", t))
            .collect::<Result<Vec<u32>>>()?,
        None => Vec::new(),
    };
    remeshing::check_gmsh(lc, world)?;
    let t0 = Instant::now();
    let mut timers = Timers::default();
    let mut st = State::initial(lc, mesh, tags.interface, world)?;
    timers.setup = t0.elapsed().as_secs_f64();
    let csv_path = out.path().join("interface.csv");
    let mut csv_rows: Vec<String> = Vec::new();
    if let Some(path) = restart {
        csv_rows = restore(&mut st, path, g, world, &csv_path)?;
    }
    let out_dir = &out.open(lc)?;
    let coord_names = ["x", "y", "z"];
    let header = format!(
        "step,t_bio,node,{},flux,normal_stress,shear_stress,speed,{}",
        coord_names[..st.mesh.dim].join(","),
        ["dx", "dy", "dz"][..st.mesh.dim].join(",")
    );
    let run = Growth {
        lc,
        g,
        law: GrowthLaw::of_case(g, lc.case.detachment.as_ref()),
        tags,
        substratum,
        fluid_region: sloughing_fluid_region(lc, &st.mesh, &is_biofilm)?,
        is_biofilm,
        header,
        out_dir,
        world,
    };
    while st.step < g.steps && detachment::any_biofilm(&st.mesh, &run.is_biofilm) {
        run.step(&mut st, &mut csv_rows, &mut timers)?;
        let tio = Instant::now();
        let ck_path = run.save(&st, &mut csv_rows, &csv_path)?;
        timers.io += tio.elapsed().as_secs_f64();
        if st.step < g.steps && crate::signals::stop_requested(world) {
            return Err(Error::interrupted(format!(
                "stop requested; growth step {} is complete and saved in {}: continue with --restart {}",
                st.step,
                ck_path.display(),
                ck_path.display()
            )));
        }
    }
    let shape = final_shape(&st, &run.tags, &run.is_biofilm, world);
    Ok(growth_report(g, &run.law, &st, shape, timers))
}

/// Γ's node count, largest height, height span and width at the end (on
/// every rank).
fn final_shape(st: &State, tags: &GrowthTags, is_biofilm: &[bool], world: &SimpleCommunicator) -> [f64; 4] {
    let mut shape = [0.0; 4];
    if let Some(s) = final_surface(st, tags, is_biofilm, world) {
        let order: Vec<usize> = s.node_order(tags.interface);
        let coord =
            |k: usize| -> Vec<f64> { order.iter().map(|&n| s.node(s.index_of(n).expect("on Γ"))[k]).collect() };
        let (ys, xs) = (coord(1), coord(0));
        let largest = |v: &[f64]| v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let span = |v: &[f64]| largest(v) - v.iter().cloned().fold(f64::INFINITY, f64::min);
        shape = [order.len() as f64, largest(&ys), span(&ys), span(&xs)];
    }
    world.process_at_rank(0).broadcast_into(&mut shape[..]);
    shape
}

impl State {
    /// The state before the first growth step: the mesh partitioned, no
    /// flow, no substrate field yet.
    fn initial(lc: &LoadedCase, mesh: Mesh, interface_tag: u32, world: &SimpleCommunicator) -> Result<State> {
        let (dim, n_nodes) = (mesh.dim, mesh.n_nodes());
        let fingerprint = Fingerprint {
            case: crate::case::case_fingerprint(&lc.case),
            mesh: mesh.fingerprint(),
        };
        let part = crate::mesh::partition::partition_cells(&mesh, world).map_err(Error::input)?;
        let region_weights = region_weights(lc, &mesh);
        let local = LocalMesh::distribute(&mesh, &part, world.rank() as usize, world.size() as usize);
        let is_biofilm = mesh
            .regions
            .iter()
            .map(|r| lc.case.materials[r].form == TransportForm::Conservative)
            .collect();
        let mut st = State {
            mesh,
            part,
            local,
            step: 0,
            t_bio: 0.0,
            t_fast: 0.0,
            has_flow: false,
            velocity: Vec::new(),
            pressure: Vec::new(),
            phi: None,
            whole: None,
            whole_bytes: 0,
            resume: None,
            fingerprint,
            totals: Totals::new(),
            resume_extra: None,
            interface_nodes: 0,
            is_biofilm,
            across: Default::default(),
            weights: Vec::new(),
            interface_tag,
            region_weights,
            msh_text: None,
            topology_changed: false,
        };
        st.mesh_changed();
        let at_rest = Whole {
            velocity: vec![0.0; n_nodes * dim],
            pressure: vec![0.0; n_nodes],
            phi: None,
        };
        st.distribute(at_rest, world);
        Ok(st)
    }

    /// This rank's part under the current mesh and partition, with the
    /// fields of `whole` at its owned nodes (after set-up, a restart or
    /// a step on the whole mesh).
    fn distribute(&mut self, whole: Whole, world: &SimpleCommunicator) {
        let (rank, size) = (world.rank() as usize, world.size() as usize);
        self.local = LocalMesh::distribute(&self.mesh, &self.part, rank, size);
        let d = self.mesh.dim;
        let own = |v: &[f64], nc: usize| dense::scatter_nodes(&self.local, v, nc, false);
        self.velocity = own(&whole.velocity, d);
        self.pressure = own(&whole.pressure, 1);
        self.phi = whole.phi.as_deref().map(|p| own(p, 1));
    }

    /// The current coordinates into `mesh` (every rank). Collective.
    fn sync_coords(&mut self, world: &SimpleCommunicator) {
        let (d, n) = (self.mesh.dim, self.mesh.n_nodes());
        let owned = &self.local.coords[..self.local.n_owned_nodes * d];
        self.mesh.coords = dense::gather_nodes(world, &self.local, owned, d, n);
        self.whole_bytes += 8 * n * d;
    }

    /// The current coordinates into `mesh` and the fields as whole-mesh
    /// arrays, on every rank: for the steps on the whole mesh. Collective.
    fn gather_whole(&mut self, world: &SimpleCommunicator) -> Whole {
        self.sync_coords(world);
        let (d, n) = (self.mesh.dim, self.mesh.n_nodes());
        let gather = |v: &[f64], nc: usize| dense::gather_nodes(world, &self.local, v, nc, n);
        let whole = Whole {
            velocity: gather(&self.velocity, d),
            pressure: gather(&self.pressure, 1),
            phi: self.phi.as_deref().map(|p| gather(p, 1)),
        };
        self.whole_bytes += 8 * n * (d + 1 + usize::from(self.phi.is_some()));
        whole
    }

    /// Γ's node count and the cell weights of the current mesh (after it was
    /// built, restored or remeshed).
    fn mesh_changed(&mut self) {
        let mut nodes: Vec<usize> = (0..self.mesh.n_faces())
            .filter(|&f| self.mesh.face_tag[f] == self.interface_tag)
            .flat_map(|f| self.mesh.face(f).to_vec())
            .collect();
        nodes.sort_unstable();
        nodes.dedup();
        self.interface_nodes = nodes.len();
        self.across = growth::faces_across_from_biofilm(&self.mesh, &self.is_biofilm);
        self.weights = self
            .mesh
            .cell_region
            .iter()
            .map(|&r| self.region_weights[r as usize])
            .collect();
    }

    /// What a checkpoint holds besides [`Checkpoint`]: the totals, and the
    /// mesh's topology once it was remeshed.
    fn extra_record(&self) -> Record {
        let mut extra = Record::default();
        self.totals.save(&mut extra);
        if let Some(text) = &self.msh_text {
            extra.put_text("mesh/msh", text.clone());
        }
        if self.topology_changed {
            let m = &self.mesh;
            let ints = |v: &[usize]| v.iter().map(|&x| x as i64).collect::<Vec<i64>>();
            extra.put_ints(
                "mesh/cell_region",
                m.cell_region.iter().map(|&r| i64::from(r)).collect(),
            );
            extra.put_ints("mesh/faces", ints(&m.faces));
            extra.put_ints("mesh/face_tag", m.face_tag.iter().map(|&t| i64::from(t)).collect());
            extra.put_ints("mesh/face_cell", ints(&m.face_cell));
        }
        extra
    }

    /// The regions and tagged faces a checkpoint after a detachment holds.
    fn restore_topology(&mut self, rec: &Record) -> std::result::Result<(), String> {
        let Ok(regions) = rec.ints("mesh/cell_region") else {
            return Ok(());
        };
        let (faces, tags, cells) = (
            rec.ints("mesh/faces")?,
            rec.ints("mesh/face_tag")?,
            rec.ints("mesh/face_cell")?,
        );
        let m = &mut self.mesh;
        let npf = crate::mesh::nodes_per_face(m.dim);
        let fits = regions.len() == m.n_cells()
            && regions.iter().all(|&r| r >= 0 && (r as usize) < m.regions.len())
            && faces.len() == tags.len() * npf
            && cells.len() == tags.len()
            && faces.iter().all(|&n| n >= 0 && (n as usize) < m.n_nodes())
            && tags.iter().all(|&t| t >= 0 && (t as usize) < m.boundaries.len())
            && cells.iter().all(|&c| c >= 0 && (c as usize) < m.n_cells());
        if !fits {
            return Err("mesh/cell_region and the tagged faces do not fit the mesh".into());
        }
        m.cell_region = regions.iter().map(|&r| r as u32).collect();
        m.faces = faces.iter().map(|&n| n as usize).collect();
        m.face_tag = tags.iter().map(|&t| t as u32).collect();
        m.face_cell = cells.iter().map(|&c| c as usize).collect();
        self.topology_changed = true;
        Ok(())
    }
}

/// What the growth of one step did.
struct Grown {
    moved: mesh_update::Moved,
    compared: SpeedComparison,
    /// The `gathered` part of the step's record.
    gathered: serde_json::Value,
}

impl Growth<'_> {
    /// One growth step: the inner loop of fast steps on the current mesh,
    /// the growth displacement on rank 0, the mesh motion, and the moved
    /// mesh as the new reference configuration.
    fn step(&self, st: &mut State, csv_rows: &mut Vec<String>, timers: &mut Timers) -> Result<()> {
        let (g, world) = (self.g, self.world);
        let step = st.step;
        let inner = inner_loop(self.lc, g, st, &st.local, self.out_dir, world, timers)?;
        st.resume = None;
        // Sloughing is judged on the configuration the inner loop ran on.
        let strength = self.lc.case.detachment.as_ref().and_then(|d| d.attachment_strength);
        let pieces = match (strength, &inner.displacement_whole) {
            (Some(_), Some(u)) => {
                st.sync_coords(world);
                detachment::pieces(self.lc, st, &self.is_biofilm, &self.substratum, u)
            }
            _ => Vec::new(),
        };
        st.totals.balance_end_max = st.totals.balance_end_max.max(inner.balance_rel);
        let tg = Instant::now();
        let grown = self.grow(st, &inner, csv_rows)?;
        timers.growth += tg.elapsed().as_secs_f64();
        let (moved, compared) = (&grown.moved, &grown.compared);
        let finite = |v: f64| if v.is_finite() { v } else { 0.0 };
        st.totals.jacobian_ratio_min = st.totals.jacobian_ratio_min.min(moved.jacobian_ratio);
        st.totals.aspect_max = st.totals.aspect_max.max(moved.aspect);
        st.totals.sub_steps += moved.sub_steps;
        info!(
            "growth step {}/{}: inner loop {} steps (change {:.2e}), balance {:.2e}, growth speed {:.3e}..{:.3e} m/s, {} sub-step(s), Jacobian ratio {:.3}",
            step + 1,
            g.steps,
            inner.steps,
            inner.last_change,
            inner.balance_rel,
            finite(compared.range.0),
            finite(compared.range.1),
            moved.sub_steps,
            moved.jacobian_ratio
        );
        // Φ is kept per node while the mesh moves, so the substrate mass changes.
        let substrate = [&st.local.coords, &moved.coords]
            .map(|coords| region_integrals_over_ranks(&st.local, coords, &inner.phi_local, world));
        let mut record = step_record(step, &inner, moved, compared, substrate, &st.mesh.regions);
        record["gathered"] = grown.gathered;
        if strength.is_some() {
            record["attachment_traction_max"] = json!(detachment::largest_traction(&pieces));
        }
        st.totals.records.push(record);

        // The moved mesh is the new reference configuration.
        st.local.coords = grown.moved.coords;
        st.t_bio += g.dt_bio;
        st.t_fast = inner.t_end;
        st.step += 1;
        st.has_flow = g.flow == GrowthFlow::Fsi;
        st.velocity = inner.velocity;
        st.pressure = inner.pressure;
        st.phi = Some(inner.phi);
        self.on_the_whole_mesh(st, &pieces, strength)?;
        let gathered = &mut st.totals.records.last_mut().expect("pushed above")["gathered"];
        gathered["whole_mesh_bytes_per_rank"] = json!(st.whole_bytes);
        st.whole_bytes = 0;
        Ok(())
    }

    /// The growth law on Γ's data at rank 0, broadcast as mesh-motion
    /// constraints with the zeros on the other boundaries from each
    /// rank's own part, and the mesh motion; this step's interface rows.
    fn grow(&self, st: &State, inner: &Inner, csv_rows: &mut Vec<String>) -> Result<Grown> {
        let world = self.world;
        let owned = OwnedData {
            data: &inner.data,
            last: &inner.last,
            displacement: &inner.displacement,
        };
        let gathered = gather_surface(&st.local, &self.tags, &self.is_biofilm, Some(&owned), world);
        let surface = gathered.surface.as_ref();
        let (speeds, on_interface) = growth_constraints(surface, self.g, &self.tags, &self.law, st.step, world);
        let zeros = growth::mesh_motion_zeros(&st.local, &self.tags, &self.is_biofilm, &st.across);
        let moved = move_mesh(
            self.lc,
            self.g,
            &st.local,
            [&on_interface, &zeros],
            st.step,
            self.out_dir,
            world,
        )?;
        // Interface rows of this step: the shape the inner loop ran on.
        if let Some(s) = surface {
            csv_rows.extend(interface_rows(st, s, self.tags.interface, Some(&speeds)));
        }
        let compared = SpeedComparison::on_rank_0(surface, self.g, &self.tags, &self.law, &speeds, world);
        let gathered = json!({
            "interface_nodes": gathered.nodes,
            "interface_bytes_gathered_at_rank_0": gathered.bytes_received,
            "interface_bytes_broadcast": gathered.bytes_broadcast + 16 * on_interface.len(),
        });
        Ok(Grown {
            moved,
            compared,
            gathered,
        })
    }

    /// The steps after growth that work on the whole mesh: sloughing,
    /// remeshing and a new partition. The fields are gathered as
    /// whole-mesh arrays for them, and the parts made again after.
    fn on_the_whole_mesh(&self, st: &mut State, pieces: &[detachment::Piece], strength: Option<f64>) -> Result<()> {
        let world = self.world;
        let remesh = remeshing::remesh_due(self.lc, st, world);
        if strength.is_none() && remesh.is_none() && !repartition_due(st, self.g, world) {
            return Ok(());
        }
        st.whole = Some(st.gather_whole(world));
        if let Some(s) = strength {
            if let Some(r) = detachment::slough(st, pieces, s, &self.is_biofilm, self.fluid_region) {
                st.totals.detachments.push(r);
            }
        }
        if let Some(due) = remesh {
            remeshing::remesh(self.lc, st, due, self.out_dir, world)?;
        }
        repartition_if_unbalanced(st, self.g, world)?;
        let whole = st.whole.take().expect("gathered above");
        st.distribute(whole, world);
        Ok(())
    }

    /// The checkpoint after a growth step and interface.csv so far; the
    /// checkpoint's path.
    fn save(&self, st: &State, csv_rows: &mut Vec<String>, csv_path: &Path) -> Result<std::path::PathBuf> {
        let rank = self.world.rank();
        if st.step == self.g.steps {
            // The final shape (no inner loop ran on it).
            if let Some(s) = final_surface(st, &self.tags, &self.is_biofilm, self.world) {
                csv_rows.extend(interface_rows(st, &s, self.tags.interface, None));
            }
        }
        let ck_path = save_growth_step(st, self.g, self.out_dir, self.world)?;
        if rank == 0 {
            let text = format!("{}\n{}\n", self.header, csv_rows.join("\n"));
            write_atomic(csv_path, &text).context("writing interface.csv")?;
        }
        Ok(ck_path)
    }
}

/// The region sloughed cells join: the one fluid region (several would
/// leave it open which; refused).
fn sloughing_fluid_region(lc: &LoadedCase, mesh: &Mesh, is_biofilm: &[bool]) -> Result<u32> {
    let fluids: Vec<usize> = (0..mesh.regions.len())
        .filter(|&r| !is_biofilm[r] && lc.case.materials[&mesh.regions[r]].law.is_none())
        .collect();
    let sloughs = lc
        .case
        .detachment
        .as_ref()
        .is_some_and(|d| d.attachment_strength.is_some());
    match fluids.as_slice() {
        [r] => Ok(*r as u32),
        _ if !sloughs => Ok(0),
        _ => Err(Error::input(format!(
            "{}: detachment.attachment_strength: sloughed cells join the fluid, and the mesh has {} fluid regions; use one",
            lc.file(),
            fluids.len()
        ))),
    }
}

/// The boundary ids the growth step needs, from the case's tag names.
fn growth_tags(lc: &LoadedCase, g: &GrowthSection, mesh: &Mesh) -> Result<GrowthTags> {
    let interface = &lc.case.mesh.interface;
    let ids =
        |key: &str, names: &[String]| -> Result<Vec<u32>> { names.iter().map(|t| tag_id(mesh, lc, key, t)).collect() };
    Ok(GrowthTags {
        interface: tag_id(mesh, lc, "mesh.interface", interface)?,
        grow: tag_id(mesh, lc, "growth.grow_tag", g.grow_tag.as_deref().unwrap_or(interface))?,
        fixed: ids("growth.fixed", &g.fixed)?,
        slip: ids("growth.slip", &g.slip)?,
    })
}

/// Continue `st` from the checkpoint `path` (refused unless it is this
/// case's, on this mesh, before the last growth step); the interface rows
/// of `csv_path` before the checkpoint's step.
fn restore(
    st: &mut State,
    path: &Path,
    g: &GrowthSection,
    world: &SimpleCommunicator,
    csv_path: &Path,
) -> Result<Vec<String>> {
    let size = world.size() as usize;
    let rec = Record::read(path).map_err(Error::input)?;
    rec.check_origin(path, "growth", &st.fingerprint)
        .map_err(Error::input)?;
    // A remeshed run's checkpoint carries its mesh.
    let remeshed = rec.texts.get("mesh/msh").cloned();
    if let Some(text) = &remeshed {
        st.mesh = crate::mesh::remesh::read_back(text, &format!("{} (mesh/msh)", path.display()), &st.mesh, None)
            .map_err(|e| Error::input(format!("{}: its remeshed mesh cannot be read: {e}", path.display())))?;
        st.part = crate::mesh::partition::partition_cells(&st.mesh, world).map_err(Error::input)?;
        st.msh_text = remeshed;
    }
    st.restore_topology(&rec)
        .map_err(|e| Error::input(format!("{}: {e}; restart with the case that wrote it", path.display())))?;
    let (n_nodes, dim) = (st.mesh.n_nodes(), st.mesh.dim);
    let ck = Checkpoint::from_record(&rec, n_nodes, dim, st.mesh.n_cells())
        .map_err(|e| Error::input(format!("{}: {e}; restart with the case that wrote it", path.display())))?;
    if ck.growth_step >= g.steps {
        return Err(Error::input(format!(
            "{}: the checkpoint is after growth step {} and the case has growth.steps = {}; raise growth.steps to continue",
            path.display(),
            ck.growth_step,
            g.steps
        )));
    }
    st.mesh.coords = ck.coords;
    st.step = ck.growth_step;
    st.t_bio = ck.t_bio;
    st.t_fast = ck.t_fast;
    st.has_flow = ck.has_flow;
    let whole = Whole {
        velocity: ck.velocity,
        pressure: ck.pressure,
        phi: Some(ck.phi),
    };
    st.resume = ck.inner;
    st.totals = Totals::restore(&rec).map_err(|e| Error::input(format!("{}: {e}", path.display())))?;
    st.resume_extra = Some(rec);
    // The same partition when the rank count is the same.
    if ck.partition.iter().all(|&p| p < size) && (0..size).all(|r| ck.partition.contains(&r)) {
        st.part = ck.partition;
    }
    st.mesh_changed();
    st.distribute(whole, world);
    info!(
        "restart from {} after growth step {} (t_bio = {:.4e} s)",
        path.display(),
        st.step,
        st.t_bio
    );
    // Keep the interface rows of the steps before the checkpoint.
    let step_of = |l: &str| l.split(',').next().and_then(|s| s.parse::<usize>().ok());
    Ok(std::fs::read_to_string(csv_path)
        .map(|text| {
            text.lines()
                .skip(1)
                .filter(|l| step_of(l).is_some_and(|s| s < st.step))
                .map(str::to_string)
                .collect()
        })
        .unwrap_or_default())
}

/// The surface of the current mesh without nodal data (rank 0; collective).
fn final_surface(st: &State, tags: &GrowthTags, is_biofilm: &[bool], world: &SimpleCommunicator) -> Option<Surface> {
    gather_surface(&st.local, tags, is_biofilm, None, world).surface
}

/// The growth speeds on Γ_g (rank 0, by mesh node) and the mesh-motion
/// constraints on Γ and Γ_g (every rank: broadcast from rank 0).
fn growth_constraints(
    surface: Option<&Surface>,
    g: &GrowthSection,
    tags: &GrowthTags,
    law: &GrowthLaw,
    step: usize,
    world: &SimpleCommunicator,
) -> (BTreeMap<usize, f64>, BTreeMap<usize, f64>) {
    let mut dofs: Vec<u64> = Vec::new();
    let mut values: Vec<f64> = Vec::new();
    let mut speeds = BTreeMap::new();
    if let Some(s) = surface {
        speeds = s.speeds(tags.grow, law, &s.data, g.smoothing);
        let c = s.constraints(&s.growth_displacement(&speeds, g.dt_bio, tags));
        dofs = c.keys().map(|&k| k as u64).collect();
        values = c.values().copied().collect();
        log_largest_speed(s, step, &speeds);
    }
    let mut count = dofs.len() as u64;
    world.process_at_rank(0).broadcast_into(&mut count);
    dofs.resize(count as usize, 0);
    values.resize(count as usize, 0.0);
    world.process_at_rank(0).broadcast_into(&mut dofs[..]);
    world.process_at_rank(0).broadcast_into(&mut values[..]);
    let constraints = dofs.iter().map(|&k| k as usize).zip(values.iter().copied()).collect();
    (speeds, constraints)
}

fn log_largest_speed(s: &Surface, step: usize, speeds: &BTreeMap<usize, f64>) {
    if !crate::log::enabled() {
        return;
    }
    if let Some((&n, &v)) = speeds.iter().max_by(|a, b| a.1.abs().total_cmp(&b.1.abs())) {
        let i = s.index_of(n).expect("speeds are on the surface");
        crate::log::debug(&format!(
            "growth step {}: largest |speed| {v:.3e} m/s at {:?} (J {:.3e}, σ {:.3e}, τ {:.3e})",
            step + 1,
            s.node(i),
            s.data.flux[i],
            s.data.normal_stress[i],
            s.data.shear_stress[i]
        ));
    }
}

/// Rows of interface.csv for the nodes of Γ (faces tagged `tag`) in order
/// along it: with the inner loop's J, σ, τ, the growth speed and the
/// structure's displacement at the end of the loop when `speeds` are
/// given, empty columns for the final shape.
fn interface_rows(st: &State, s: &Surface, tag: u32, speeds: Option<&BTreeMap<usize, f64>>) -> Vec<String> {
    let dim = s.dim;
    s.node_order(tag)
        .into_iter()
        .map(|n| {
            let i = s.index_of(n).expect("ordered nodes are on the surface");
            let mut row = format!("{},{:.12e},{n}", st.step, st.t_bio);
            for xi in s.node(i) {
                write!(row, ",{xi:.15e}").ok();
            }
            match speeds {
                Some(speeds) => {
                    let v = speeds.get(&n).copied().unwrap_or(0.0);
                    let d = &s.data;
                    let (j, sg, t) = (d.flux[i], d.normal_stress[i], d.shear_stress[i]);
                    write!(row, ",{j:.12e},{sg:.12e},{t:.12e},{v:.12e}").ok();
                    for di in &s.displacement[i * dim..(i + 1) * dim] {
                        write!(row, ",{di:.12e}").ok();
                    }
                }
                None => row.push_str(&",".repeat(4 + dim)),
            }
            row
        })
        .collect()
}

/// The growth speeds of a step next to those the last inner step's J, σ,
/// τ alone would give, and the largest |J|, |σ|, |τ| on Γ (computed on
/// rank 0, known on all ranks).
struct SpeedComparison {
    /// Smallest and largest growth speed on Γ_g.
    range: (f64, f64),
    /// The same from the last inner step.
    last_range: (f64, f64),
    /// Largest difference between the two at a node.
    largest_difference: f64,
    /// Largest |J|, |σ|, |τ| that drive growth, then the last step's.
    extremes: [f64; 6],
}

impl SpeedComparison {
    fn on_rank_0(
        surface: Option<&Surface>,
        g: &GrowthSection,
        tags: &GrowthTags,
        law: &GrowthLaw,
        speeds: &BTreeMap<usize, f64>,
        world: &SimpleCommunicator,
    ) -> Self {
        let range = |v: &BTreeMap<usize, f64>| {
            v.values()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)))
        };
        let largest = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let mut values = [0.0f64; 11];
        if let Some(s) = surface {
            let last = s.speeds(tags.grow, law, &s.last, g.smoothing);
            let difference = speeds
                .iter()
                .map(|(n, v)| (v - last.get(n).copied().unwrap_or(0.0)).abs())
                .fold(0.0, f64::max);
            let ((a, b), (c, d)) = (range(speeds), range(&last));
            let (x, y) = (&s.data, &s.last);
            values = [
                a,
                b,
                c,
                d,
                difference,
                largest(&x.flux),
                largest(&x.normal_stress),
                largest(&x.shear_stress),
                largest(&y.flux),
                largest(&y.normal_stress),
                largest(&y.shear_stress),
            ];
        }
        world.process_at_rank(0).broadcast_into(&mut values[..]);
        SpeedComparison {
            range: (values[0], values[1]),
            last_range: (values[2], values[3]),
            largest_difference: values[4],
            extremes: values[5..].try_into().expect("six values"),
        }
    }
}

/// What a growth step's J, σ, τ were averaged over, for the summary.
fn averaging_record(a: &inner::Averaging) -> serde_json::Value {
    let mut r = json!({
        "kind": a.kind.name(),
        "first_step": a.first_step,
        "last_step": a.last_step,
    });
    if let Some(q) = a.periodic {
        r["frequency"] = json!(q.frequency);
        r["periods"] = json!(q.periods);
        r["variation"] = json!(q.variation);
        r["signal_mean"] = json!(q.mean);
        r["signal_amplitude"] = json!(q.amplitude);
    }
    r
}

/// Largest |J|, |σ|, |τ| on Γ: those that drive growth and the last inner
/// step's.
fn interface_extremes(c: &SpeedComparison) -> serde_json::Value {
    let e = c.extremes;
    json!({
        "flux": e[0],
        "flux_last_step": e[3],
        "normal_stress": e[1],
        "normal_stress_last_step": e[4],
        "shear_stress": e[2],
        "shear_stress_last_step": e[5],
    })
}

/// The summary record of one growth step.
fn step_record(
    step: usize,
    inner: &Inner,
    moved: &Moved,
    speeds: &SpeedComparison,
    substrate: [Vec<f64>; 2],
    regions: &[String],
) -> serde_json::Value {
    let ((min_speed, max_speed), (min_last, max_last)) = (speeds.range, speeds.last_range);
    let [before, after] = [substrate[0].iter().sum::<f64>(), substrate[1].iter().sum::<f64>()];
    let by_region = |m: &[f64]| -> serde_json::Map<String, serde_json::Value> {
        regions.iter().cloned().zip(m.iter().map(|&v| json!(v))).collect()
    };
    json!({
        "step": step + 1,
        "inner_steps": inner.steps,
        "inner_last_change": inner.last_change,
        "balance_rel": inner.balance_rel,
        "balance": {
            "mass_change": inner.balance.mass_change,
            "inflow": inner.balance.inflow,
            "reaction": inner.balance.reaction,
            "sum": inner.balance.sum(),
        },
        "fsi_newton_max": inner.fsi_newton_max,
        "transport_newton_max": inner.transport_newton_max,
        "speed_max": max_speed,
        "speed_min": min_speed,
        "averaging": averaging_record(&inner.averaging),
        "interface_largest": interface_extremes(speeds),
        "speed_last_step_max": max_last,
        "speed_last_step_min": min_last,
        "speed_difference_to_last_step": speeds.largest_difference,
        "sub_steps": moved.sub_steps,
        "jacobian_ratio": moved.jacobian_ratio,
        "aspect_ratio": moved.aspect,
        "substrate_mass_before": before,
        "substrate_mass_after": after,
        "substrate_mass_change_rel": (after - before) / before.abs().max(f64::MIN_POSITIVE),
        "substrate_mass_by_region_before": by_region(&substrate[0]),
        "substrate_mass_by_region_after": by_region(&substrate[1]),
    })
}

/// Whether `growth.repartition` asks for a new partition of the moved mesh.
fn repartition_due(st: &State, g: &GrowthSection, world: &SimpleCommunicator) -> bool {
    let size = world.size() as usize;
    let wanted = match g.repartition {
        Repartition::Always => true,
        Repartition::Auto => imbalance(&st.part, &st.weights, size) > 1.1,
        Repartition::Never => false,
    };
    size > 1 && wanted
}

/// A new partition of the moved mesh when `growth.repartition` asks for it.
fn repartition_if_unbalanced(st: &mut State, g: &GrowthSection, world: &SimpleCommunicator) -> Result<()> {
    if repartition_due(st, g, world) {
        let (size, weights) = (world.size() as usize, &st.weights);
        let load = imbalance(&st.part, weights, size);
        let new_part = partition_cells_weighted(&st.mesh, Some(weights), world).map_err(Error::input)?;
        let moved_cells = new_part.iter().zip(&st.part).filter(|(a, b)| a != b).count();
        info!(
            "repartition: load imbalance {load:.3} → {:.3}, {moved_cells} cells change rank",
            imbalance(&new_part, weights, size)
        );
        st.part = new_part;
        st.totals.repartitions += 1;
    }
    Ok(())
}

/// The substrate mass per region of the nodal Φ `phi` (every local node)
/// at the local node positions `coords`, summed over ranks.
fn region_integrals_over_ranks(local: &LocalMesh, coords: &[f64], phi: &[f64], world: &SimpleCommunicator) -> Vec<f64> {
    let mine = region_integrals_in(&local.view(), coords, phi);
    let mut all = vec![0.0; mine.len()];
    world.all_reduce_into(&mine[..], &mut all[..], SystemOperation::sum());
    all
}

/// Write the checkpoint after a growth step (and delete the oldest one
/// beyond `growth.keep_checkpoints`, once the new one is complete).
fn save_growth_step(
    st: &State,
    g: &GrowthSection,
    out_dir: &Path,
    world: &SimpleCommunicator,
) -> Result<std::path::PathBuf> {
    let (local, d) = (&st.local, st.mesh.dim);
    let ck = Checkpoint {
        growth_step: st.step,
        t_bio: st.t_bio,
        t_fast: st.t_fast,
        dim: d,
        coords: Vec::new(),
        has_flow: st.has_flow,
        velocity: Vec::new(),
        pressure: Vec::new(),
        phi: Vec::new(),
        partition: st.part.clone(),
        inner: None,
    };
    let mut r = ck.into_record(st.fingerprint.clone(), st.extra_record());
    // The node arrays by rows: each rank writes its owned nodes'.
    let no = local.n_owned_nodes;
    r.node_rows = Some(checkpoint::NodeRows::of(local));
    r.put_node_rows("coords", d, local.coords[..no * d].to_vec());
    r.put_node_rows("velocity", d, st.velocity.clone());
    r.put_node_rows("pressure", 1, st.pressure.clone());
    r.put_node_rows("phi", 1, st.phi.clone().expect("set after every inner loop"));
    let ck_path = checkpoint::path_for(out_dir, st.step);
    r.write(&ck_path, world)
        .map_err(|e| Error::runtime(format!("writing {}: {}", ck_path.display(), e.0)))?;
    if world.rank() == 0 && st.step > g.keep_checkpoints {
        let _ = std::fs::remove_file(checkpoint::path_for(out_dir, st.step - g.keep_checkpoints));
    }
    Ok(ck_path)
}

/// The report of a finished growth run.
fn growth_report(g: &GrowthSection, law: &GrowthLaw, st: &State, shape: [f64; 4], timers: Timers) -> GrowthReport {
    let m = &st.mesh;
    let [nodes, height_max, height_span, width] = shape;
    let results = json!({
        "growth_steps": st.step,
        "t_bio": st.t_bio,
        "flow": g.flow,
        "rigid": g.rigid,
        "growth_law": { "k1": law.k1, "k2_tension": law.k2_tension, "k2_compression": law.k2_compression, "k3": law.k3 },
        "interface_nodes": nodes as usize,
        "interface_height_max": height_max,
        "interface_height_span": height_span,
        "interface_width": width,
        "balance_rel_end_of_inner_loops_max": st.totals.balance_end_max,
        "jacobian_ratio_min": st.totals.jacobian_ratio_min,
        "aspect_ratio_max": st.totals.aspect_max,
        "sub_steps": st.totals.sub_steps,
        "repartitions": st.totals.repartitions,
        "remeshes": st.totals.remeshes.len(),
        "remesh_records": st.totals.remeshes,
        "detachments": st.totals.detachments.len(),
        "detachment_records": st.totals.detachments,
        "all_detached": nodes == 0.0,
        "growth_records": st.totals.records,
    });
    GrowthReport {
        dim: m.dim,
        cells: m.n_cells(),
        nodes: m.n_nodes(),
        results: results.as_object().cloned().unwrap_or_default(),
        timers,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn totals_survive_a_checkpoint_bit_for_bit() {
        // Values whose shortest decimal form a fast float parser reads 1 ulp off.
        let values: [f64; 4] = [
            3.6107706639824165e-13,
            0.022360021997755858,
            -2.1377475030119066e-11,
            1.9605469961438451e-13,
        ];
        let mut t = Totals::new();
        t.records = values.iter().map(|v| json!({ "x": v })).collect();
        let mut r = Record::default();
        t.save(&mut r);
        let back = Totals::restore(&r).unwrap();
        for (v, rec) in values.iter().zip(&back.records) {
            assert_eq!(rec["x"].as_f64().unwrap().to_bits(), v.to_bits(), "{v:e}");
        }
    }
}
