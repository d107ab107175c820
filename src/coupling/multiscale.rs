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
    let interface = lc.case.mesh.interface.clone();
    let tags = GrowthTags {
        interface: tag_id(&mesh, lc, "mesh.interface", &interface)?,
        grow: tag_id(
            &mesh,
            lc,
            "growth.grow_tag",
            g.grow_tag.as_deref().unwrap_or(&interface),
        )?,
        fixed: g
            .fixed
            .iter()
            .map(|t| tag_id(&mesh, lc, "growth.fixed", t))
            .collect::<Result<_>>()?,
        slip: g
            .slip
            .iter()
            .map(|t| tag_id(&mesh, lc, "growth.slip", t))
            .collect::<Result<_>>()?,
    };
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
        let rec = Record::read(path).map_err(Error::input)?;
        rec.check_origin(path, "growth", &fingerprint).map_err(Error::input)?;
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
        // Keep the interface rows of the steps before the checkpoint.
        if let Ok(text) = std::fs::read_to_string(&csv_path) {
            csv_rows = text
                .lines()
                .skip(1)
                .filter(|l| {
                    l.split(',')
                        .next()
                        .and_then(|s| s.parse::<usize>().ok())
                        .is_some_and(|s| s < st.step)
                })
                .map(str::to_string)
                .collect();
        }
        info!(
            "restart from {} after growth step {} (t_bio = {:.4e} s)",
            path.display(),
            st.step,
            st.t_bio
        );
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
        let mut constraints: (Vec<u64>, Vec<f64>) = (Vec::new(), Vec::new());
        let mut speeds = BTreeMap::new();
        if rank == 0 {
            speeds = growth::speeds(&st.mesh, tags.grow, &law, &inner.data, g.smoothing);
            let d_growth = growth::growth_displacement(&st.mesh, &speeds, g.dt_bio, &tags, &is_biofilm);
            let c = growth::mesh_motion_constraints(&st.mesh, &tags, &is_biofilm, &d_growth);
            constraints = (c.keys().map(|&k| k as u64).collect(), c.values().copied().collect());
        }
        let mut count = constraints.0.len() as u64;
        world.process_at_rank(0).broadcast_into(&mut count);
        constraints.0.resize(count as usize, 0);
        constraints.1.resize(count as usize, 0.0);
        world.process_at_rank(0).broadcast_into(&mut constraints.0[..]);
        world.process_at_rank(0).broadcast_into(&mut constraints.1[..]);
        let constraint_map: BTreeMap<usize, f64> = constraints
            .0
            .iter()
            .map(|&k| k as usize)
            .zip(constraints.1.iter().copied())
            .collect();
        if rank == 0 && crate::log::enabled() {
            let largest = speeds.iter().max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()));
            if let Some((&n, &v)) = largest {
                crate::log::debug(&format!(
                    "growth step {}: largest |speed| {v:.3e} m/s at {:?} (J {:.3e}, σ {:.3e}, τ {:.3e})",
                    step + 1,
                    st.mesh.node(n),
                    inner.data.flux[n],
                    inner.data.normal_stress[n],
                    inner.data.shear_stress[n]
                ));
            }
        }
        let moved = move_mesh(lc, g, &st.mesh, &st.part, &constraint_map, step, out_dir, world)?;
        timers.growth += tg.elapsed().as_secs_f64();

        // Interface rows of this step: the shape the inner loop ran on.
        if rank == 0 {
            for &n in &order {
                let x = st.mesh.node(n);
                let mut row = format!("{step},{:.12e},{n}", st.t_bio);
                for xi in x {
                    write!(row, ",{xi:.15e}").ok();
                }
                let (j, s, t) = (
                    inner.data.flux[n],
                    inner.data.normal_stress[n],
                    inner.data.shear_stress[n],
                );
                let v = speeds.get(&n).copied().unwrap_or(0.0);
                write!(row, ",{j:.12e},{s:.12e},{t:.12e},{v:.12e}").ok();
                csv_rows.push(row);
            }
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
        let mut max_speed_all = if rank == 0 { max_speed } else { 0.0 };
        let mut min_speed_all = if rank == 0 { min_speed } else { 0.0 };
        world.process_at_rank(0).broadcast_into(&mut max_speed_all);
        world.process_at_rank(0).broadcast_into(&mut min_speed_all);
        st.totals.records.push(json!({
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
            "speed_max": max_speed_all,
            "speed_min": min_speed_all,
            "sub_steps": moved.sub_steps,
            "jacobian_ratio": moved.jacobian_ratio,
            "aspect_ratio": moved.aspect,
        }));

        // The moved mesh is the new reference configuration.
        st.mesh.coords = moved.coords;
        st.t_bio += g.dt_bio;
        st.t_fast = inner.t_end;
        st.step += 1;
        st.has_flow = g.flow == GrowthFlow::Fsi;
        st.velocity = inner.velocity;
        st.pressure = inner.pressure;
        st.phi = Some(inner.phi);
        let load = imbalance(&st.part, &weights, size);
        if size > 1 && (g.repartition == Repartition::Always || (g.repartition == Repartition::Auto && load > 1.1)) {
            let new_part = partition_cells_weighted(&st.mesh, Some(&weights), world).map_err(Error::input)?;
            let moved_cells = new_part.iter().zip(&st.part).filter(|(a, b)| a != b).count();
            info!(
                "repartition: load imbalance {load:.3} → {:.3}, {moved_cells} cells change rank",
                imbalance(&new_part, &weights, size)
            );
            st.part = new_part;
            st.totals.repartitions += 1;
        }

        let tio = Instant::now();
        if rank == 0 && st.step == g.steps {
            // The final shape (no inner loop ran on it).
            for &n in &order {
                let mut row = format!("{},{:.12e},{n}", st.step, st.t_bio);
                for xi in st.mesh.node(n) {
                    write!(row, ",{xi:.15e}").ok();
                }
                row.push_str(",,,,");
                csv_rows.push(row);
            }
        }
        let ck = Checkpoint {
            growth_step: st.step,
            t_bio: st.t_bio,
            t_fast: st.t_fast,
            dim,
            coords: st.mesh.coords.clone(),
            has_flow: st.has_flow,
            velocity: st.velocity.clone(),
            pressure: st.pressure.clone(),
            phi: st.phi.clone().expect("set above"),
            partition: st.part.clone(),
            inner: None,
        };
        let ck_path = checkpoint::path_for(out_dir, st.step);
        let mut extra = Record::default();
        st.totals.save(&mut extra);
        ck.into_record(fingerprint.clone(), extra)
            .write(&ck_path, world)
            .map_err(|e| Error::runtime(format!("writing {}: {}", ck_path.display(), e.0)))?;
        if rank == 0 && st.step > g.keep_checkpoints {
            // Only once the new one is complete.
            let _ = std::fs::remove_file(checkpoint::path_for(out_dir, st.step - g.keep_checkpoints));
        }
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
    let final_mesh = &st.mesh;
    let ys: Vec<f64> = order.iter().map(|&n| final_mesh.node(n)[1]).collect();
    let xs: Vec<f64> = order.iter().map(|&n| final_mesh.node(n)[0]).collect();
    let span = |v: &[f64]| {
        v.iter().cloned().fold(f64::NEG_INFINITY, f64::max) - v.iter().cloned().fold(f64::INFINITY, f64::min)
    };
    Ok(json!({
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
    }))
}

/// One inner loop on the reference configuration of `st`.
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
    let dim = st.mesh.dim;
    let n_nodes = st.mesh.n_nodes();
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
    timers.setup += t0.elapsed().as_secs_f64();

    let n_steps = if st.step == 0 {
        g.inner_steps_first
    } else {
        g.inner_steps
    };
    let dt = lc.case.time.dt;
    let no = local.n_owned_nodes;
    let mut sum = match &st.resume {
        Some(r) => InterfaceData {
            flux: dense::scatter_nodes(local, &r.sums[0], 1, false),
            normal_stress: dense::scatter_nodes(local, &r.sums[1], 1, false),
            shear_stress: dense::scatter_nodes(local, &r.sums[2], 1, false),
        },
        None => InterfaceData::zeros(no),
    };
    let mut last = InterfaceData::zeros(no);
    // For averages over periods: the monitored signal (the fluid force on
    // the interface across the flow, or the substrate uptake without flow)
    // and J, σ, τ at the owned interface nodes, per step.
    let on_interface: Vec<usize> = match local.boundary_id(&lc.case.mesh.interface) {
        Some(tag) => {
            let mut v: Vec<usize> = (0..local.n_faces())
                .filter(|&f| local.face_tag[f] == tag)
                .flat_map(|f| local.face(f).to_vec())
                .filter(|&n| n < no)
                .collect();
            v.sort_unstable();
            v.dedup();
            v
        }
        None => Vec::new(),
    };
    let by_periods = g.average == GrowthAverage::Periods;
    let interface_ids = interface_ids(world, local, &on_interface);
    let (mut times, mut signal, mut history) = match extra {
        Some(rec) if by_periods => restore_periods(rec, local, &on_interface, &interface_ids).map_err(Error::input)?,
        _ => (Vec::new(), Vec::new(), Vec::new()),
    };
    let mut periodic = None;
    let (mut fsi_newton_max, mut transport_newton_max) = st
        .resume
        .as_ref()
        .map_or((0, 0), |r| (r.fsi_newton_max, r.transport_newton_max));
    let mut report = None;
    let first_step = st.resume.as_ref().map_or(0, |r| r.steps_done);
    let mut steps = first_step;
    let mut last_change = st.resume.as_ref().map_or(f64::INFINITY, |r| r.last_change);
    let progress = Progress::new(n_steps);
    let mut t = st.t_fast;
    let mut prev_u = match fsi.as_ref() {
        Some(f) => f.owned_values()?.1,
        None => Vec::new(),
    };
    let mut prev_phi = tr.owned_node_values()?;
    for k in first_step..n_steps {
        if let Some(f) = fsi.as_mut() {
            let tf = Instant::now();
            // Restarts from a checkpoint between steps must reproduce the run.
            f.renew_jacobian();
            let r = f.step_recovering(lc.case.time.cut_factor, lc.case.time.smallest_dt())?;
            fsi_newton_max = fsi_newton_max.max(r.newton_iterations);
            let (x, u) = f.local_kinematics()?;
            tr.set_flow(&x, &u);
            timers.fsi += tf.elapsed().as_secs_f64();
        }
        let tt = Instant::now();
        let r = tr.step(t)?;
        timers.transport += tt.elapsed().as_secs_f64();
        t += dt;
        transport_newton_max = transport_newton_max.max(r.solve.newton_iterations);
        steps = k + 1;
        // J, σ, τ of this step at the owned nodes.
        last.flux = tr.interface_flux_density();
        let mut monitored = r.interface_inflow.unwrap_or(0.0);
        if let Some(f) = fsi.as_ref() {
            let tf = Instant::now();
            let s = f.interface_stress(&lc.case.mesh.interface)?;
            last.normal_stress = s.normal_stress;
            last.shear_stress = s.shear_stress;
            monitored = s.force[1];
            timers.fsi += tf.elapsed().as_secs_f64();
        }
        sum.add_scaled(1.0, &last);
        if by_periods {
            times.push(t);
            signal.push(monitored);
            history.push(
                on_interface
                    .iter()
                    .map(|&n| [last.flux[n], last.normal_stress[n], last.shear_stress[n]])
                    .collect::<Vec<_>>(),
            );
            periodic = crate::coupling::periodic::analyse(&times, &signal, lc.case.fsi.periods);
        }
        report = Some(r);
        // Relative change per step of the velocity and the concentration.
        let phi = tr.owned_node_values()?;
        let u = match fsi.as_ref() {
            Some(f) => f.owned_values()?.1,
            None => Vec::new(),
        };
        let rel = |a: &[f64], b: &[f64]| -> (f64, f64) {
            let diff = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
            (diff, a.iter().map(|x| x.abs()).fold(0.0, f64::max))
        };
        let (dp, np) = rel(&phi, &prev_phi);
        let (du, nu) = if prev_u.len() == u.len() {
            rel(&u, &prev_u)
        } else {
            (f64::INFINITY, 1.0)
        };
        let mine = [dp, np, if u.is_empty() { 0.0 } else { du }, nu];
        let mut all = [0.0f64; 4];
        world.all_reduce_into(&mine[..], &mut all[..], SystemOperation::max());
        last_change = (all[0] / all[1].max(f64::MIN_POSITIVE)).max(all[2] / all[3].max(f64::MIN_POSITIVE));
        (prev_u, prev_phi) = (u, phi);
        progress.step(k + 1, &format!("inner step, change {last_change:.2e}"));
        if g.steady_tolerance > 0.0 && last_change <= g.steady_tolerance {
            break;
        }
        // A periodic steady state: stop once its periods agree.
        if g.steady_tolerance > 0.0 && periodic.is_some_and(|p| p.is_settled(g.steady_tolerance)) {
            break;
        }
        if k + 1 < n_steps && crate::signals::stop_requested(world) {
            let tio = Instant::now();
            let path = checkpoint::inner_path_for(out_dir, st.step, k + 1);
            let (d, u, p, vs) = match fsi.as_ref() {
                Some(f) => {
                    let (d, u, p) = f.owned_values()?;
                    (d, u, p, f.owned_structure_velocity())
                }
                None => (
                    vec![0.0; no * dim],
                    vec![0.0; no * dim],
                    vec![0.0; no],
                    vec![0.0; no * dim],
                ),
            };
            let b = report
                .as_ref()
                .map_or(Default::default(), |r: &crate::physics::transport::TransportStep| {
                    r.balance
                });
            let ck = Checkpoint {
                growth_step: st.step,
                t_bio: st.t_bio,
                t_fast: t,
                dim,
                coords: st.mesh.coords.clone(),
                has_flow: flow,
                velocity: dense::gather_nodes(world, local, &u, dim, n_nodes),
                pressure: dense::gather_nodes(world, local, &p, 1, n_nodes),
                phi: dense::gather_nodes(world, local, &tr.owned_node_values()?, 1, n_nodes),
                partition: st.part.clone(),
                inner: Some(InnerState {
                    steps_done: k + 1,
                    displacement: dense::gather_nodes(world, local, &d, dim, n_nodes),
                    structure_velocity: dense::gather_nodes(world, local, &vs, dim, n_nodes),
                    sums: [
                        dense::gather_nodes(world, local, &sum.flux, 1, n_nodes),
                        dense::gather_nodes(world, local, &sum.normal_stress, 1, n_nodes),
                        dense::gather_nodes(world, local, &sum.shear_stress, 1, n_nodes),
                    ],
                    fsi_newton_max,
                    transport_newton_max,
                    last_change: last_change.min(f64::MAX),
                    balance: [b.mass_change, b.inflow, b.reaction, b.source],
                }),
            };
            let mut extra = Record::default();
            st.totals.save(&mut extra);
            extra.put("inner/transport_hidden", 1, tr.hidden_state().to_vec());
            if let Some(f) = fsi.as_ref() {
                put_previous_level(&mut extra, world, local, &f.layout, f.previous_level(), n_nodes);
            }
            if by_periods {
                let periods = (times, signal, history);
                save_periods(&mut extra, world, local, &on_interface, &interface_ids, &periods);
            }
            ck.into_record(st.fingerprint.clone(), extra)
                .write(&path, world)
                .map_err(|e| Error::runtime(format!("writing {}: {}", path.display(), e.0)))?;
            timers.io += tio.elapsed().as_secs_f64();
            return Err(Error::interrupted(format!(
                "stop requested; state after inner step {} of growth step {} saved in {}: continue with --restart {}",
                k + 1,
                st.step + 1,
                path.display(),
                path.display()
            )));
        }
    }
    let data_owned = match (g.average, periodic) {
        (GrowthAverage::Mean, _) => {
            let mut m = InterfaceData::zeros(no);
            m.add_scaled(1.0 / steps as f64, &sum);
            m
        }
        (GrowthAverage::Periods, Some(p)) => {
            let (a, b) = p.window;
            let mut m = InterfaceData::zeros(no);
            for h in &history[a..b] {
                for (&n, v) in on_interface.iter().zip(h) {
                    m.flux[n] += v[0] / (b - a) as f64;
                    m.normal_stress[n] += v[1] / (b - a) as f64;
                    m.shear_stress[n] += v[2] / (b - a) as f64;
                }
            }
            info!(
                "inner loop: averaged over {} periods ({:.4e} Hz, variation {:.2e}) of the monitored interface signal",
                p.periods, p.frequency, p.variation
            );
            m
        }
        (GrowthAverage::Periods, None) => {
            info!("inner loop: no periodic state detected; the last step's J, σ, τ drive growth");
            last
        }
        _ => last,
    };
    let report = report.expect("at least one inner step");
    let balance = report.balance;
    let balance_rel = balance.sum().abs() / balance.largest_term().max(f64::MIN_POSITIVE);
    let (velocity, pressure, displacement) = match fsi.as_ref() {
        Some(f) => {
            let (d, u, p) = f.owned_values()?;
            (u, p, d)
        }
        None => (vec![0.0; no * dim], vec![0.0; no], vec![0.0; no * dim]),
    };
    let phi = tr.owned_node_values()?;
    let tio = Instant::now();
    if lc.case.output.fields {
        let dir = out_dir.join(format!("growth-{:04}", st.step));
        let mut ok = 1u8;
        if world.rank() == 0 && std::fs::create_dir_all(&dir).is_err() {
            ok = 0;
        }
        world.process_at_rank(0).broadcast_into(&mut ok);
        if ok == 0 {
            return Err(Error::runtime(format!("cannot create {}", dir.display())));
        }
        let mut w = FieldWriter::create(&dir, local, world)?;
        let moved: Vec<f64> = (0..no * dim).map(|k| local.coords[k] + displacement[k]).collect();
        w.write_geometry(&moved)?;
        let j = tr.interface_flux_density();
        w.write_step(
            t,
            &[
                ("concentration", 1, &phi),
                ("velocity", dim, &velocity),
                ("pressure", 1, &pressure),
                ("displacement", dim, &displacement),
                ("interface_flux", 1, &j),
            ],
        )?;
    }
    timers.io += tio.elapsed().as_secs_f64();
    Ok(Inner {
        steps,
        t_end: t,
        data: InterfaceData {
            flux: dense::gather_nodes(world, local, &data_owned.flux, 1, n_nodes),
            normal_stress: dense::gather_nodes(world, local, &data_owned.normal_stress, 1, n_nodes),
            shear_stress: dense::gather_nodes(world, local, &data_owned.shear_stress, 1, n_nodes),
        },
        velocity: dense::gather_nodes(world, local, &velocity, dim, n_nodes),
        pressure: dense::gather_nodes(world, local, &pressure, 1, n_nodes),
        phi: dense::gather_nodes(world, local, &phi, 1, n_nodes),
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
