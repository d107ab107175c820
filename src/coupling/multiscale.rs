//! Algorithm 1: the multi-scale loop of a growth run.
//!
//! Each growth step runs an inner (fast) loop of FSI and transport steps
//! on the current reference configuration, takes J, σ, τ on the interface
//! from it, computes the growth displacement on rank 0, moves the whole
//! mesh by a pseudo-elastic solve with that displacement on Γ_g, and makes
//! the moved mesh the new reference configuration (no residual stress).
//! The next inner loop starts from the last velocity, pressure and
//! concentration. Between the steps the state lives in whole-mesh arrays
//! (by node of the mesh as built), which is also what the checkpoint holds
//! and what lets the mesh be repartitioned between growth steps.

use crate::case::{GrowthAverage, GrowthFlow, GrowthSection, LoadedCase, Repartition, TransportForm};
use crate::coupling::fsi::{self, Fsi};
use crate::error::{Context, Error, Result};
use crate::fem::{DofLayout, FieldSpec};
use crate::info;
use crate::io::checkpoint::{self, Checkpoint, Fingerprint, InnerState, Record};
use crate::io::dense;
use crate::io::{write_atomic, FieldWriter};
use crate::log::Progress;
use crate::mesh::partition::{imbalance, partition_cells_weighted};
use crate::mesh::{LocalMesh, Mesh};
use crate::physics::ale::MeshMotion;
use crate::physics::growth::{self, GrowthLaw, GrowthTags, InterfaceData};
use crate::physics::transport::Transport;
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use serde_json::json;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

/// The FSI predictor's history in a checkpoint: the level before, by
/// field, and the step that led from it.
fn put_previous_level(
    r: &mut Record,
    world: &SimpleCommunicator,
    local: &LocalMesh,
    layout: &DofLayout,
    previous: Option<(Vec<f64>, f64)>,
    n_nodes: usize,
) {
    let Some((before, dt)) = previous else { return };
    let dense = dense::gather_layout(world, local, layout, &before, n_nodes);
    for (f, values) in layout.fields.iter().zip(dense) {
        r.put(&format!("inner/previous/{}", f.name), f.ncomp, values);
    }
    r.put_scalar("inner/previous_dt", dt);
}

fn previous_level(
    r: &Record,
    local: &LocalMesh,
    layout: &DofLayout,
    n_nodes: usize,
) -> Result<Option<(Vec<f64>, f64)>> {
    let Ok(dt) = r.scalar("inner/previous_dt") else {
        return Ok(None);
    };
    let dense: Vec<Vec<f64>> = layout
        .fields
        .iter()
        .map(|f| {
            r.reals(&format!("inner/previous/{}", f.name), n_nodes * f.ncomp)
                .map(<[f64]>::to_vec)
        })
        .collect::<std::result::Result<_, _>>()
        .map_err(Error::input)?;
    Ok(Some((dense::scatter_layout(local, layout, &dense), dt)))
}

/// The original ids of the interface nodes of all ranks, sorted (collective).
fn interface_ids(world: &SimpleCommunicator, local: &LocalMesh, on_interface: &[usize]) -> Vec<usize> {
    let mine: Vec<u64> = on_interface.iter().map(|&n| local.node_original[n] as u64).collect();
    let mut counts = vec![0i32; world.size() as usize];
    world.all_gather_into(&(mine.len() as i32), &mut counts[..]);
    let displs: Vec<i32> = counts
        .iter()
        .scan(0, |acc, &c| {
            let d = *acc;
            *acc += c;
            Some(d)
        })
        .collect();
    let mut all = vec![0u64; counts.iter().sum::<i32>() as usize];
    let mut partition = mpi::datatype::PartitionMut::new(&mut all[..], &counts[..], &displs[..]);
    world.all_gather_varcount_into(&mine[..], &mut partition);
    let mut ids: Vec<usize> = all.into_iter().map(|i| i as usize).collect();
    ids.sort_unstable();
    ids.dedup();
    ids
}

/// The periodic analysis' history (times, the monitored signal, and J, σ,
/// τ per step at the interface nodes, by original id) in a checkpoint.
fn save_periods(
    r: &mut Record,
    world: &SimpleCommunicator,
    local: &LocalMesh,
    on_interface: &[usize],
    ids: &[usize],
    (times, signal, history): &Periods,
) {
    let at: BTreeMap<usize, usize> = ids.iter().enumerate().map(|(i, &n)| (n, i)).collect();
    let mut rows = Vec::with_capacity(history.len() * ids.len() * 3);
    for h in history {
        let mut mine = vec![-0.0; ids.len() * 3];
        for (&n, v) in on_interface.iter().zip(h) {
            let k = at[&local.node_original[n]];
            mine[3 * k..3 * k + 3].copy_from_slice(v);
        }
        let mut all = vec![0.0; mine.len()];
        world.all_reduce_into(&mine[..], &mut all[..], SystemOperation::sum());
        rows.extend(all);
    }
    r.put("inner/periods/times", 1, times.clone());
    r.put("inner/periods/signal", 1, signal.clone());
    r.put("inner/periods/history", 3, rows);
}

type Periods = (Vec<f64>, Vec<f64>, Vec<Vec<[f64; 3]>>);

fn restore_periods(
    r: &Record,
    local: &LocalMesh,
    on_interface: &[usize],
    ids: &[usize],
) -> std::result::Result<Periods, String> {
    let times = r.reals_any("inner/periods/times")?.to_vec();
    let signal = r.reals("inner/periods/signal", times.len())?.to_vec();
    let rows = r.reals("inner/periods/history", times.len() * ids.len() * 3)?;
    let at: BTreeMap<usize, usize> = ids.iter().enumerate().map(|(i, &n)| (n, i)).collect();
    let history = rows
        .chunks(ids.len() * 3)
        .map(|row| {
            on_interface
                .iter()
                .map(|&n| {
                    let k = at[&local.node_original[n]];
                    [row[3 * k], row[3 * k + 1], row[3 * k + 2]]
                })
                .collect()
        })
        .collect();
    Ok((times, signal, history))
}

/// Seconds per phase.
#[derive(Debug, Default, Clone, Copy)]
struct Timers {
    setup: f64,
    fsi: f64,
    transport: f64,
    growth: f64,
    io: f64,
}

/// The state between growth steps (whole-mesh arrays, the same on all ranks).
struct State {
    mesh: Mesh,
    part: Vec<usize>,
    step: usize,
    t_bio: f64,
    /// Hydrodynamic time, continued from one inner loop to the next (so
    /// that a start-up ramp of the boundary data acts only once).
    t_fast: f64,
    has_flow: bool,
    velocity: Vec<f64>,
    pressure: Vec<f64>,
    phi: Option<Vec<f64>>,
    /// Restarted inside an inner loop: where it stopped.
    resume: Option<InnerState>,
    /// The case and initial mesh, for the checkpoints.
    fingerprint: Fingerprint,
    /// What the summary reports of the growth steps so far.
    totals: Totals,
    /// The checkpoint restarted from inside an inner loop (its solver state).
    resume_extra: Option<Record>,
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
        }
    }

    fn save(&self, r: &mut Record) {
        r.put_text(
            "totals/records",
            serde_json::Value::Array(self.records.clone()).to_string(),
        );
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
        Ok(Totals {
            records: records.as_array().cloned().ok_or("totals/records is damaged")?,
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
    data: InterfaceData,
    velocity: Vec<f64>,
    pressure: Vec<f64>,
    phi: Vec<f64>,
    /// The last step's mass balance: |sum| / largest term, and the terms.
    balance_rel: f64,
    balance: crate::physics::transport::Balance,
    fsi_newton_max: usize,
    transport_newton_max: usize,
    /// Relative change per step of velocity and concentration at the end.
    last_change: f64,
}

/// Unknowns a cell's region carries per node: the weights of a repartition.
fn cell_weights(lc: &LoadedCase, mesh: &Mesh) -> Vec<i32> {
    let flow = lc.case.growth.as_ref().is_some_and(|g| g.flow == GrowthFlow::Fsi);
    let d = mesh.dim as i32;
    let per_region: Vec<i32> = mesh
        .regions
        .iter()
        .map(|r| match (flow, lc.case.materials[r].law.is_some()) {
            (false, _) => 1,
            (true, true) => d + 1,
            (true, false) => 2 * d + 2,
        })
        .collect();
    mesh.cell_region.iter().map(|&r| per_region[r as usize]).collect()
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

/// Run the growth case `lc` on the whole mesh `mesh`, from the start or
/// from the checkpoint `restart`; returns the summary.
pub fn run(
    lc: &LoadedCase,
    mesh: Mesh,
    out: &mut crate::io::run_dir::Output,
    restart: Option<&Path>,
    world: &SimpleCommunicator,
) -> Result<serde_json::Value> {
    let t_start = Instant::now();
    let g = lc.case.growth.as_ref().expect("validated: growth cases have [growth]");
    let (rank, size) = (world.rank() as usize, world.size() as usize);
    let dim = mesh.dim;
    let law = GrowthLaw::of_case(g);
    let is_biofilm: Vec<bool> = mesh
        .regions
        .iter()
        .map(|r| lc.case.materials[r].form == TransportForm::Conservative)
        .collect();
    let tags = growth_tags(lc, g, &mesh)?;
    let weights = cell_weights(lc, &mesh);
    let n_nodes = mesh.n_nodes();
    let fingerprint = Fingerprint {
        case: crate::case::case_fingerprint(&lc.case),
        mesh: mesh.fingerprint(),
    };
    let t0 = Instant::now();
    let part = crate::mesh::partition::partition_cells(&mesh, world).map_err(Error::input)?;
    let mut timers = Timers {
        setup: t0.elapsed().as_secs_f64(),
        ..Timers::default()
    };
    let mut st = State {
        mesh,
        part,
        step: 0,
        t_bio: 0.0,
        t_fast: 0.0,
        has_flow: false,
        velocity: vec![0.0; n_nodes * dim],
        pressure: vec![0.0; n_nodes],
        phi: None,
        resume: None,
        fingerprint: fingerprint.clone(),
        totals: Totals::new(),
        resume_extra: None,
    };
    let csv_path = out.path().join("interface.csv");
    let mut csv_rows: Vec<String> = Vec::new();
    if let Some(path) = restart {
        csv_rows = restore(&mut st, path, g, size, &csv_path)?;
    }
    let out_dir = &out.open(lc)?;
    let order = growth::interface_node_order(&st.mesh, tags.interface);
    let coord_names = ["x", "y", "z"];
    let header = format!(
        "step,t_bio,node,{},flux,normal_stress,shear_stress,speed",
        coord_names[..dim].join(",")
    );
    while st.step < g.steps {
        let step = st.step;
        let local = LocalMesh::distribute(&st.mesh, &st.part, rank, size);
        let inner = inner_loop(lc, g, &st, &local, out_dir, world, &mut timers)?;
        st.resume = None;
        st.totals.balance_end_max = st.totals.balance_end_max.max(inner.balance_rel);

        // Growth displacement on rank 0, broadcast as mesh-motion constraints.
        let tg = Instant::now();
        let (speeds, constraint_map) = growth_constraints(&st, g, &tags, &law, &inner, &is_biofilm, world);
        let moved = move_mesh(lc, g, &st.mesh, &st.part, &constraint_map, step, out_dir, world)?;
        timers.growth += tg.elapsed().as_secs_f64();

        // Interface rows of this step: the shape the inner loop ran on.
        if rank == 0 {
            csv_rows.extend(interface_rows(&st, &order, Some((&inner.data, &speeds))));
        }
        let (max_speed, min_speed) = speeds
            .values()
            .fold((f64::NEG_INFINITY, f64::INFINITY), |(a, b), &v| (a.max(v), b.min(v)));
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
            if min_speed.is_finite() { min_speed } else { 0.0 },
            if max_speed.is_finite() { max_speed } else { 0.0 },
            moved.sub_steps,
            moved.jacobian_ratio
        );
        let record = step_record(step, &inner, &moved, (min_speed, max_speed), world);
        st.totals.records.push(record);

        // The moved mesh is the new reference configuration.
        st.mesh.coords = moved.coords;
        st.t_bio += g.dt_bio;
        st.t_fast = inner.t_end;
        st.step += 1;
        st.has_flow = g.flow == GrowthFlow::Fsi;
        st.velocity = inner.velocity;
        st.pressure = inner.pressure;
        st.phi = Some(inner.phi);
        repartition_if_unbalanced(&mut st, g, &weights, world)?;

        let tio = Instant::now();
        if rank == 0 && st.step == g.steps {
            // The final shape (no inner loop ran on it).
            csv_rows.extend(interface_rows(&st, &order, None));
        }
        let ck_path = save_growth_step(&st, g, out_dir, world)?;
        if rank == 0 {
            let text = format!("{header}\n{}\n", csv_rows.join("\n"));
            write_atomic(&csv_path, &text).context("writing interface.csv")?;
        }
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
    Ok(growth_summary(lc, g, &law, &st, &order, &timers, t_start, size))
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
fn restore(st: &mut State, path: &Path, g: &GrowthSection, size: usize, csv_path: &Path) -> Result<Vec<String>> {
    let (n_nodes, dim) = (st.mesh.n_nodes(), st.mesh.dim);
    let rec = Record::read(path).map_err(Error::input)?;
    rec.check_origin(path, "growth", &st.fingerprint)
        .map_err(Error::input)?;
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
    st.velocity = ck.velocity;
    st.pressure = ck.pressure;
    st.phi = Some(ck.phi);
    st.resume = ck.inner;
    st.totals = Totals::restore(&rec).map_err(|e| Error::input(format!("{}: {e}", path.display())))?;
    st.resume_extra = Some(rec);
    // The same partition when the rank count is the same.
    if ck.partition.iter().all(|&p| p < size) && (0..size).all(|r| ck.partition.contains(&r)) {
        st.part = ck.partition;
    }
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

/// The growth speeds on Γ_g (rank 0) and the mesh-motion constraints of
/// the growth displacement (every rank: broadcast from rank 0).
fn growth_constraints(
    st: &State,
    g: &GrowthSection,
    tags: &GrowthTags,
    law: &GrowthLaw,
    inner: &Inner,
    is_biofilm: &[bool],
    world: &SimpleCommunicator,
) -> (BTreeMap<usize, f64>, BTreeMap<usize, f64>) {
    let mut dofs: Vec<u64> = Vec::new();
    let mut values: Vec<f64> = Vec::new();
    let mut speeds = BTreeMap::new();
    if world.rank() == 0 {
        speeds = growth::speeds(&st.mesh, tags.grow, law, &inner.data, g.smoothing);
        let d_growth = growth::growth_displacement(&st.mesh, &speeds, g.dt_bio, tags, is_biofilm);
        let c = growth::mesh_motion_constraints(&st.mesh, tags, is_biofilm, &d_growth);
        dofs = c.keys().map(|&k| k as u64).collect();
        values = c.values().copied().collect();
        log_largest_speed(st, inner, &speeds);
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

fn log_largest_speed(st: &State, inner: &Inner, speeds: &BTreeMap<usize, f64>) {
    if !crate::log::enabled() {
        return;
    }
    if let Some((&n, &v)) = speeds.iter().max_by(|a, b| a.1.abs().total_cmp(&b.1.abs())) {
        crate::log::debug(&format!(
            "growth step {}: largest |speed| {v:.3e} m/s at {:?} (J {:.3e}, σ {:.3e}, τ {:.3e})",
            st.step + 1,
            st.mesh.node(n),
            inner.data.flux[n],
            inner.data.normal_stress[n],
            inner.data.shear_stress[n]
        ));
    }
}

/// Rows of interface.csv for the interface nodes `order` of `st` (with the
/// inner loop's J, σ, τ and the growth speed, or empty columns for the
/// final shape).
fn interface_rows(st: &State, order: &[usize], data: Option<(&InterfaceData, &BTreeMap<usize, f64>)>) -> Vec<String> {
    order
        .iter()
        .map(|&n| {
            let mut row = format!("{},{:.12e},{n}", st.step, st.t_bio);
            for xi in st.mesh.node(n) {
                write!(row, ",{xi:.15e}").ok();
            }
            match data {
                Some((d, speeds)) => {
                    let v = speeds.get(&n).copied().unwrap_or(0.0);
                    let (j, s, t) = (d.flux[n], d.normal_stress[n], d.shear_stress[n]);
                    write!(row, ",{j:.12e},{s:.12e},{t:.12e},{v:.12e}").ok();
                }
                None => row.push_str(",,,,"),
            }
            row
        })
        .collect()
}

/// The summary record of one growth step (speeds from rank 0).
fn step_record(
    step: usize,
    inner: &Inner,
    moved: &Moved,
    speed: (f64, f64),
    world: &SimpleCommunicator,
) -> serde_json::Value {
    let (mut min_speed, mut max_speed) = if world.rank() == 0 { speed } else { (0.0, 0.0) };
    world.process_at_rank(0).broadcast_into(&mut max_speed);
    world.process_at_rank(0).broadcast_into(&mut min_speed);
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
        "sub_steps": moved.sub_steps,
        "jacobian_ratio": moved.jacobian_ratio,
        "aspect_ratio": moved.aspect,
    })
}

/// A new partition of the moved mesh when `growth.repartition` asks for it.
fn repartition_if_unbalanced(
    st: &mut State,
    g: &GrowthSection,
    weights: &[i32],
    world: &SimpleCommunicator,
) -> Result<()> {
    let size = world.size() as usize;
    let load = imbalance(&st.part, weights, size);
    let wanted = match g.repartition {
        Repartition::Always => true,
        Repartition::Auto => load > 1.1,
        Repartition::Never => false,
    };
    if size > 1 && wanted {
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

/// Write the checkpoint after a growth step (and delete the oldest one
/// beyond `growth.keep_checkpoints`, once the new one is complete).
fn save_growth_step(
    st: &State,
    g: &GrowthSection,
    out_dir: &Path,
    world: &SimpleCommunicator,
) -> Result<std::path::PathBuf> {
    let ck = Checkpoint {
        growth_step: st.step,
        t_bio: st.t_bio,
        t_fast: st.t_fast,
        dim: st.mesh.dim,
        coords: st.mesh.coords.clone(),
        has_flow: st.has_flow,
        velocity: st.velocity.clone(),
        pressure: st.pressure.clone(),
        phi: st.phi.clone().expect("set after every inner loop"),
        partition: st.part.clone(),
        inner: None,
    };
    let ck_path = checkpoint::path_for(out_dir, st.step);
    let mut extra = Record::default();
    st.totals.save(&mut extra);
    ck.into_record(st.fingerprint.clone(), extra)
        .write(&ck_path, world)
        .map_err(|e| Error::runtime(format!("writing {}: {}", ck_path.display(), e.0)))?;
    if world.rank() == 0 && st.step > g.keep_checkpoints {
        let _ = std::fs::remove_file(checkpoint::path_for(out_dir, st.step - g.keep_checkpoints));
    }
    Ok(ck_path)
}

/// summary.json of a growth run.
#[allow(clippy::too_many_arguments)]
fn growth_summary(
    lc: &LoadedCase,
    g: &GrowthSection,
    law: &GrowthLaw,
    st: &State,
    order: &[usize],
    timers: &Timers,
    t_start: Instant,
    size: usize,
) -> serde_json::Value {
    let dim = st.mesh.dim;
    let n_nodes = st.mesh.n_nodes();
    let final_mesh = &st.mesh;
    let ys: Vec<f64> = order.iter().map(|&n| final_mesh.node(n)[1]).collect();
    let xs: Vec<f64> = order.iter().map(|&n| final_mesh.node(n)[0]).collect();
    let span = |v: &[f64]| {
        v.iter().cloned().fold(f64::NEG_INFINITY, f64::max) - v.iter().cloned().fold(f64::INFINITY, f64::min)
    };
    json!({
        "case": lc.file(),
        "problem": "growth",
        "dim": dim,
        "ranks": size,
        "cells": st.mesh.n_cells(),
        "nodes": n_nodes,
        "growth_steps": st.step,
        "t_bio": st.t_bio,
        "flow": g.flow,
        "rigid": g.rigid,
        "growth_law": { "k1": law.k1, "k2_tension": law.k2_tension, "k2_compression": law.k2_compression, "k3": law.k3 },
        "interface_nodes": order.len(),
        "interface_height_max": ys.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
        "interface_height_span": span(&ys),
        "interface_width": span(&xs),
        "balance_rel_end_of_inner_loops_max": st.totals.balance_end_max,
        "jacobian_ratio_min": st.totals.jacobian_ratio_min,
        "aspect_ratio_max": st.totals.aspect_max,
        "sub_steps": st.totals.sub_steps,
        "repartitions": st.totals.repartitions,
        "steps": st.totals.records,
        "wall_time": {
            "setup": timers.setup,
            "fsi": timers.fsi,
            "transport": timers.transport,
            "growth": timers.growth,
            "io": timers.io,
            "total": t_start.elapsed().as_secs_f64(),
        },
    })
}

/// The solvers of one inner loop on the reference configuration of `st`:
/// the FSI (with flow) and the transport, at the state the loop starts
/// from (the last loop's flow and concentration, or a checkpoint's state
/// inside this loop).
fn inner_solvers<'m>(
    lc: &LoadedCase,
    g: &GrowthSection,
    st: &State,
    local: &'m LocalMesh,
    world: &'m SimpleCommunicator,
) -> Result<(Option<Fsi<'m>>, Transport<'m>)> {
    let (dim, n_nodes) = (st.mesh.dim, st.mesh.n_nodes());
    let flow = g.flow == GrowthFlow::Fsi;
    let scalar = [FieldSpec {
        name: "concentration".into(),
        ncomp: 1,
        regions: vec![],
    }];
    let scalar_layout = DofLayout::build(&st.mesh, &st.part, local, &scalar).map_err(Error::input)?;
    let mut fsi = if flow {
        let layout =
            DofLayout::build(&st.mesh, &st.part, local, &fsi::field_specs(lc, &st.mesh)).map_err(Error::input)?;
        let mut f = Fsi::new(lc, local, layout, world)?;
        f.time = st.t_fast;
        if st.has_flow {
            f.set_flow_state(
                &dense::scatter_nodes(local, &st.velocity, dim, false),
                &dense::scatter_nodes(local, &st.pressure, 1, false),
            )?;
        }
        Some(f)
    } else {
        None
    };
    let mut tr = if flow {
        Transport::coupled(lc, local, scalar_layout, world)?
    } else {
        Transport::new(lc, local, scalar_layout, world)?
    };
    let extra = st.resume_extra.as_ref().filter(|_| st.resume.is_some());
    match (&st.phi, extra) {
        (Some(phi), Some(rec)) => {
            let hidden = rec.reals("inner/transport_hidden", 3).map_err(Error::input)?;
            tr.resume(
                &dense::scatter_nodes(local, phi, 1, false),
                st.t_fast,
                [hidden[0], hidden[1], hidden[2]],
            )?
        }
        (Some(phi), None) => tr.set_owned_node_values(&dense::scatter_nodes(local, phi, 1, false), st.t_fast)?,
        (None, _) => tr.set_initial(&lc.expr("initial.value", &lc.case.initial.value).map_err(Error::input)?)?,
    }
    // Restarted inside this loop: the FSI state and the transport's
    // kinematics of the step it stopped after.
    if let (Some(r), Some(f)) = (&st.resume, fsi.as_mut()) {
        f.restore(
            &dense::scatter_nodes(local, &r.displacement, dim, false),
            &dense::scatter_nodes(local, &st.velocity, dim, false),
            &dense::scatter_nodes(local, &st.pressure, 1, false),
            &dense::scatter_nodes(local, &r.structure_velocity, dim, true),
        )?;
        if let Some(rec) = extra {
            f.set_previous_level(previous_level(rec, local, &f.layout, n_nodes)?);
        }
        let (x, u) = f.local_kinematics()?;
        tr.set_flow(&x, &u);
    }
    Ok((fsi, tr))
}

/// The owned nodes on the interface Γ (sorted).
fn owned_interface_nodes(lc: &LoadedCase, local: &LocalMesh) -> Vec<usize> {
    let Some(tag) = local.boundary_id(&lc.case.mesh.interface) else {
        return Vec::new();
    };
    let no = local.n_owned_nodes;
    let mut v: Vec<usize> = (0..local.n_faces())
        .filter(|&f| local.face_tag[f] == tag)
        .flat_map(|f| local.face(f).to_vec())
        .filter(|&n| n < no)
        .collect();
    v.sort_unstable();
    v.dedup();
    v
}

/// What an inner loop carries from step to step (all of it goes into a
/// checkpoint inside the loop).
struct InnerProgress {
    t: f64,
    steps: usize,
    /// J, σ, τ of the last step and their sum over the steps (owned nodes).
    last: InterfaceData,
    sum: InterfaceData,
    /// For averages over periods: the monitored signal (the fluid force on
    /// the interface across the flow, or the substrate uptake without flow)
    /// and J, σ, τ at the owned interface nodes, per step.
    periods: Periods,
    periodic: Option<crate::coupling::periodic::Periodic>,
    fsi_newton_max: usize,
    transport_newton_max: usize,
    report: Option<crate::physics::transport::TransportStep>,
    /// Relative change per step of velocity and concentration.
    last_change: f64,
    prev_u: Vec<f64>,
    prev_phi: Vec<f64>,
}

/// Everything one inner loop works with.
struct InnerLoop<'a, 'm> {
    lc: &'a LoadedCase,
    g: &'a GrowthSection,
    st: &'a State,
    local: &'m LocalMesh,
    world: &'m SimpleCommunicator,
    fsi: Option<Fsi<'m>>,
    tr: Transport<'m>,
    on_interface: Vec<usize>,
    interface_ids: Vec<usize>,
    by_periods: bool,
}

impl InnerLoop<'_, '_> {
    /// The progress at the start: zero, or the checkpoint's inside this loop.
    fn start(&self) -> Result<InnerProgress> {
        let (local, st) = (self.local, self.st);
        let no = local.n_owned_nodes;
        let extra = st.resume_extra.as_ref().filter(|_| st.resume.is_some());
        let sum = match &st.resume {
            Some(r) => InterfaceData {
                flux: dense::scatter_nodes(local, &r.sums[0], 1, false),
                normal_stress: dense::scatter_nodes(local, &r.sums[1], 1, false),
                shear_stress: dense::scatter_nodes(local, &r.sums[2], 1, false),
            },
            None => InterfaceData::zeros(no),
        };
        let periods = match extra {
            Some(rec) if self.by_periods => {
                restore_periods(rec, local, &self.on_interface, &self.interface_ids).map_err(Error::input)?
            }
            _ => (Vec::new(), Vec::new(), Vec::new()),
        };
        let resumed = st.resume.as_ref();
        Ok(InnerProgress {
            t: st.t_fast,
            steps: resumed.map_or(0, |r| r.steps_done),
            last: InterfaceData::zeros(no),
            sum,
            periods,
            periodic: None,
            fsi_newton_max: resumed.map_or(0, |r| r.fsi_newton_max),
            transport_newton_max: resumed.map_or(0, |r| r.transport_newton_max),
            report: None,
            last_change: resumed.map_or(f64::INFINITY, |r| r.last_change),
            prev_u: self.owned_velocity()?,
            prev_phi: self.tr.owned_node_values()?,
        })
    }

    fn owned_velocity(&self) -> Result<Vec<f64>> {
        Ok(match self.fsi.as_ref() {
            Some(f) => f.owned_values()?.1,
            None => Vec::new(),
        })
    }

    /// One fast step: FSI (with flow), transport, then J, σ, τ on Γ.
    fn fast_step(&mut self, p: &mut InnerProgress, timers: &mut Timers) -> Result<()> {
        let case = &self.lc.case;
        if let Some(f) = self.fsi.as_mut() {
            let tf = Instant::now();
            // Restarts from a checkpoint between steps must reproduce the run.
            f.renew_jacobian();
            let r = f.step_recovering(case.time.cut_factor, case.time.smallest_dt())?;
            p.fsi_newton_max = p.fsi_newton_max.max(r.newton_iterations);
            let (x, u) = f.local_kinematics()?;
            self.tr.set_flow(&x, &u);
            timers.fsi += tf.elapsed().as_secs_f64();
        }
        let tt = Instant::now();
        let r = self.tr.step(p.t)?;
        timers.transport += tt.elapsed().as_secs_f64();
        p.t += case.time.dt;
        p.transport_newton_max = p.transport_newton_max.max(r.solve.newton_iterations);
        p.steps += 1;
        p.last.flux = self.tr.interface_flux_density();
        let mut monitored = r.interface_inflow.unwrap_or(0.0);
        if let Some(f) = self.fsi.as_ref() {
            let tf = Instant::now();
            let s = f.interface_stress(&case.mesh.interface)?;
            p.last.normal_stress = s.normal_stress;
            p.last.shear_stress = s.shear_stress;
            monitored = s.force[1];
            timers.fsi += tf.elapsed().as_secs_f64();
        }
        p.sum.add_scaled(1.0, &p.last);
        if self.by_periods {
            let (times, signal, history) = &mut p.periods;
            times.push(p.t);
            signal.push(monitored);
            let last = &p.last;
            history.push(
                self.on_interface
                    .iter()
                    .map(|&n| [last.flux[n], last.normal_stress[n], last.shear_stress[n]])
                    .collect(),
            );
            p.periodic = crate::coupling::periodic::analyse(times, signal, case.fsi.periods);
        }
        p.report = Some(r);
        self.measure_change(p)
    }

    /// The relative change per step of the velocity and the concentration
    /// (largest nodal change over the largest value, all ranks).
    fn measure_change(&self, p: &mut InnerProgress) -> Result<()> {
        let phi = self.tr.owned_node_values()?;
        let u = self.owned_velocity()?;
        let rel = |a: &[f64], b: &[f64]| -> (f64, f64) {
            let diff = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
            (diff, a.iter().map(|x| x.abs()).fold(0.0, f64::max))
        };
        let (dp, np) = rel(&phi, &p.prev_phi);
        let (du, nu) = if p.prev_u.len() == u.len() {
            rel(&u, &p.prev_u)
        } else {
            (f64::INFINITY, 1.0)
        };
        let mine = [dp, np, if u.is_empty() { 0.0 } else { du }, nu];
        let mut all = [0.0f64; 4];
        self.world
            .all_reduce_into(&mine[..], &mut all[..], SystemOperation::max());
        p.last_change = (all[0] / all[1].max(f64::MIN_POSITIVE)).max(all[2] / all[3].max(f64::MIN_POSITIVE));
        (p.prev_u, p.prev_phi) = (u, phi);
        Ok(())
    }

    /// Whether the loop may stop early: a steady state, or a periodic one
    /// whose periods agree.
    fn settled(&self, p: &InnerProgress) -> bool {
        let tol = self.g.steady_tolerance;
        tol > 0.0 && (p.last_change <= tol || p.periodic.is_some_and(|q| q.is_settled(tol)))
    }

    /// Write the state after inner step `p.steps` to a checkpoint; the
    /// error that ends the run with the command that continues it.
    fn save_and_stop(&self, p: &InnerProgress, out_dir: &Path, timers: &mut Timers) -> Result<Error> {
        let tio = Instant::now();
        let (st, local, world) = (self.st, self.local, self.world);
        let (dim, n_nodes, no) = (st.mesh.dim, st.mesh.n_nodes(), local.n_owned_nodes);
        let path = checkpoint::inner_path_for(out_dir, st.step, p.steps);
        let (d, u, pr, vs) = match self.fsi.as_ref() {
            Some(f) => {
                let (d, u, pr) = f.owned_values()?;
                (d, u, pr, f.owned_structure_velocity())
            }
            None => (
                vec![0.0; no * dim],
                vec![0.0; no * dim],
                vec![0.0; no],
                vec![0.0; no * dim],
            ),
        };
        let b = p.report.as_ref().map(|r| r.balance).unwrap_or_default();
        let gather = |v: &[f64], nc: usize| dense::gather_nodes(world, local, v, nc, n_nodes);
        let ck = Checkpoint {
            growth_step: st.step,
            t_bio: st.t_bio,
            t_fast: p.t,
            dim,
            coords: st.mesh.coords.clone(),
            has_flow: self.fsi.is_some(),
            velocity: gather(&u, dim),
            pressure: gather(&pr, 1),
            phi: gather(&self.tr.owned_node_values()?, 1),
            partition: st.part.clone(),
            inner: Some(InnerState {
                steps_done: p.steps,
                displacement: gather(&d, dim),
                structure_velocity: gather(&vs, dim),
                sums: [
                    gather(&p.sum.flux, 1),
                    gather(&p.sum.normal_stress, 1),
                    gather(&p.sum.shear_stress, 1),
                ],
                fsi_newton_max: p.fsi_newton_max,
                transport_newton_max: p.transport_newton_max,
                last_change: p.last_change.min(f64::MAX),
                balance: [b.mass_change, b.inflow, b.reaction, b.source],
            }),
        };
        let mut extra = Record::default();
        st.totals.save(&mut extra);
        extra.put("inner/transport_hidden", 1, self.tr.hidden_state().to_vec());
        if let Some(f) = self.fsi.as_ref() {
            put_previous_level(&mut extra, world, local, &f.layout, f.previous_level(), n_nodes);
        }
        if self.by_periods {
            save_periods(
                &mut extra,
                world,
                local,
                &self.on_interface,
                &self.interface_ids,
                &p.periods,
            );
        }
        ck.into_record(st.fingerprint.clone(), extra)
            .write(&path, world)
            .map_err(|e| Error::runtime(format!("writing {}: {}", path.display(), e.0)))?;
        timers.io += tio.elapsed().as_secs_f64();
        Ok(Error::interrupted(format!(
            "stop requested; state after inner step {} of growth step {} saved in {}: continue with --restart {}",
            p.steps,
            st.step + 1,
            path.display(),
            path.display()
        )))
    }

    /// The J, σ, τ that drive growth (`growth.average`), owned nodes.
    fn driving_data(&self, p: InnerProgress) -> InterfaceData {
        let no = self.local.n_owned_nodes;
        match (self.g.average, p.periodic) {
            (GrowthAverage::Mean, _) => {
                let mut m = InterfaceData::zeros(no);
                m.add_scaled(1.0 / p.steps as f64, &p.sum);
                m
            }
            (GrowthAverage::Periods, Some(q)) => {
                let (a, b) = q.window;
                let mut m = InterfaceData::zeros(no);
                for h in &p.periods.2[a..b] {
                    for (&n, v) in self.on_interface.iter().zip(h) {
                        m.flux[n] += v[0] / (b - a) as f64;
                        m.normal_stress[n] += v[1] / (b - a) as f64;
                        m.shear_stress[n] += v[2] / (b - a) as f64;
                    }
                }
                info!(
                    "inner loop: averaged over {} periods ({:.4e} Hz, variation {:.2e}) of the monitored interface signal",
                    q.periods, q.frequency, q.variation
                );
                m
            }
            (GrowthAverage::Periods, None) => {
                info!("inner loop: no periodic state detected; the last step's J, σ, τ drive growth");
                p.last
            }
            (GrowthAverage::Last, _) => p.last,
        }
    }

    /// The fields at the end of the loop, in `growth-<step>/` of `out_dir`.
    fn write_fields(
        &self,
        out_dir: &Path,
        t: f64,
        displacement: &[f64],
        fields: &[(&str, usize, &[f64])],
    ) -> Result<()> {
        let (local, world, dim) = (self.local, self.world, self.st.mesh.dim);
        let dir = out_dir.join(format!("growth-{:04}", self.st.step));
        let mut ok = 1u8;
        if world.rank() == 0 && std::fs::create_dir_all(&dir).is_err() {
            ok = 0;
        }
        world.process_at_rank(0).broadcast_into(&mut ok);
        if ok == 0 {
            return Err(Error::runtime(format!("cannot create {}", dir.display())));
        }
        let mut w = FieldWriter::create(&dir, local, world)?;
        let moved: Vec<f64> = (0..local.n_owned_nodes * dim)
            .map(|k| local.coords[k] + displacement[k])
            .collect();
        w.write_geometry(&moved)?;
        w.write_step(t, fields)?;
        Ok(())
    }
}

/// One inner loop on the reference configuration of `st`: fast steps until
/// the loop's length, a steady or a settled periodic state; what growth
/// needs from it.
fn inner_loop(
    lc: &LoadedCase,
    g: &GrowthSection,
    st: &State,
    local: &LocalMesh,
    out_dir: &Path,
    world: &SimpleCommunicator,
    timers: &mut Timers,
) -> Result<Inner> {
    let t0 = Instant::now();
    let (fsi, tr) = inner_solvers(lc, g, st, local, world)?;
    timers.setup += t0.elapsed().as_secs_f64();
    let on_interface = owned_interface_nodes(lc, local);
    let mut lp = InnerLoop {
        lc,
        g,
        st,
        local,
        world,
        fsi,
        tr,
        interface_ids: interface_ids(world, local, &on_interface),
        on_interface,
        by_periods: g.average == GrowthAverage::Periods,
    };
    let n_steps = if st.step == 0 {
        g.inner_steps_first
    } else {
        g.inner_steps
    };
    let mut p = lp.start()?;
    let progress = Progress::new(n_steps);
    for k in p.steps..n_steps {
        lp.fast_step(&mut p, timers)?;
        progress.step(k + 1, &format!("inner step, change {:.2e}", p.last_change));
        if lp.settled(&p) {
            break;
        }
        if k + 1 < n_steps && crate::signals::stop_requested(world) {
            return Err(lp.save_and_stop(&p, out_dir, timers)?);
        }
    }
    finish_inner_loop(&lp, p, out_dir, timers)
}

/// The end of an inner loop: its balance, the driving J, σ, τ and the
/// fields, gathered on every rank (the growth step runs on the whole mesh).
fn finish_inner_loop(lp: &InnerLoop, p: InnerProgress, out_dir: &Path, timers: &mut Timers) -> Result<Inner> {
    let (local, world) = (lp.local, lp.world);
    let (dim, n_nodes, no) = (lp.st.mesh.dim, lp.st.mesh.n_nodes(), local.n_owned_nodes);
    let balance = p.report.as_ref().expect("at least one inner step").balance;
    let balance_rel = balance.sum().abs() / balance.largest_term().max(f64::MIN_POSITIVE);
    let (velocity, pressure, displacement) = match lp.fsi.as_ref() {
        Some(f) => {
            let (d, u, pr) = f.owned_values()?;
            (u, pr, d)
        }
        None => (vec![0.0; no * dim], vec![0.0; no], vec![0.0; no * dim]),
    };
    let phi = lp.tr.owned_node_values()?;
    let tio = Instant::now();
    if lp.lc.case.output.fields {
        let j = lp.tr.interface_flux_density();
        let fields: [(&str, usize, &[f64]); 5] = [
            ("concentration", 1, &phi),
            ("velocity", dim, &velocity),
            ("pressure", 1, &pressure),
            ("displacement", dim, &displacement),
            ("interface_flux", 1, &j),
        ];
        lp.write_fields(out_dir, p.t, &displacement, &fields)?;
    }
    timers.io += tio.elapsed().as_secs_f64();
    let (steps, t_end, last_change) = (p.steps, p.t, p.last_change);
    let (fsi_newton_max, transport_newton_max) = (p.fsi_newton_max, p.transport_newton_max);
    let data = lp.driving_data(p);
    let gather = |v: &[f64], nc: usize| dense::gather_nodes(world, local, v, nc, n_nodes);
    Ok(Inner {
        steps,
        t_end,
        data: InterfaceData {
            flux: gather(&data.flux, 1),
            normal_stress: gather(&data.normal_stress, 1),
            shear_stress: gather(&data.shear_stress, 1),
        },
        velocity: gather(&velocity, dim),
        pressure: gather(&pressure, 1),
        phi: gather(&phi, 1),
        balance_rel,
        balance,
        fsi_newton_max,
        transport_newton_max,
        last_change,
    })
}

/// The mesh after a growth step, and how the move went.
struct Moved {
    coords: Vec<f64>,
    sub_steps: usize,
    jacobian_ratio: f64,
    aspect: f64,
}

/// Pseudo-elastic motion of the whole mesh with the prescribed components
/// `constraints` (by mesh node × D + component). When a cell would shrink
/// below `min_jacobian_ratio` of its Jacobian, the step is split into 2, 4,
/// … sub-steps, each solved on the mesh the previous one left.
#[allow(clippy::too_many_arguments)]
fn move_mesh(
    lc: &LoadedCase,
    g: &GrowthSection,
    mesh: &Mesh,
    part: &[usize],
    constraints: &BTreeMap<usize, f64>,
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
                    if let Some(v) = constraints.get(&(m * d + i)) {
                        idx.push(field.node_dof[l] + i as crate::petsc::Int);
                        val.push(v / n_sub as f64);
                    }
                }
            }
            let disp = motion.solve(&idx, &val)?;
            let dense = dense::gather_nodes(world, &local, &disp, d, cur.n_nodes());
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
