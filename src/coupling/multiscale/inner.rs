//! One inner loop of fast steps (FSI, transport) on a reference
//! configuration, with its checkpoints inside the loop.

use super::*;
use crate::physics::Discrete;

/// The FSI predictor's history in a checkpoint: the level before, by
/// field (this rank's rows), and the step that led from it.
pub(super) fn put_previous_level(
    r: &mut Record,
    local: &LocalMesh,
    layout: &DofLayout,
    previous: Option<(Vec<f64>, f64)>,
) {
    let Some((before, dt)) = previous else { return };
    for f in &layout.fields {
        let owned = dense::owned_field(local, f, &before);
        r.put_node_rows(&format!("inner/previous/{}", f.name), f.ncomp, owned);
    }
    r.put_scalar("inner/previous_dt", dt);
}

pub(super) fn previous_level(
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

/// The original ids of the interface nodes, sorted (collective): the nodes
/// of the Γ faces every rank holds.
pub(super) fn interface_ids(world: &SimpleCommunicator, local: &LocalMesh, interface: &str) -> Vec<usize> {
    let mine: Vec<u64> = match local.boundary_id(interface) {
        Some(tag) => (0..local.n_faces())
            .filter(|&f| local.face_tag[f] == tag)
            .flat_map(|f| local.face(f).iter().map(|&n| local.node_original[n] as u64))
            .collect(),
        None => Vec::new(),
    };
    let (counts, displs) = crate::parallel::gathered_counts(world, mine.len());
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
pub(super) fn save_periods(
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

pub(super) type Periods = (Vec<f64>, Vec<f64>, Vec<Vec<[f64; 3]>>);

pub(super) fn restore_periods(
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

/// The inner steps whose J, σ, τ drive a growth step (1-based, inclusive),
/// and the oscillation they span when averaged over periods.
#[derive(Debug, Clone, Copy)]
pub(super) struct Averaging {
    pub kind: GrowthAverage,
    pub first_step: usize,
    pub last_step: usize,
    pub periodic: Option<crate::coupling::periodic::Periodic>,
}

impl Averaging {
    fn over(kind: GrowthAverage, first_step: usize, last_step: usize) -> Self {
        Averaging {
            kind,
            first_step,
            last_step,
            periodic: None,
        }
    }
}

/// The solvers of one inner loop on the reference configuration of `st`:
/// the FSI (with flow) and the transport, at the state the loop starts
/// from (the last loop's flow and concentration, or a checkpoint's state
/// inside this loop).
pub(super) fn inner_solvers<'m>(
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
        let layout = DofLayout::build(
            &st.mesh,
            &st.part,
            local,
            &fsi::field_specs(lc, st.mesh.dim, &st.mesh.regions),
        )
        .map_err(Error::input)?;
        let mut f = Fsi::new(
            lc,
            Discrete {
                mesh: local,
                layout,
                comm: world,
            },
        )?;
        f.time = st.t_fast;
        if st.has_flow {
            f.set_flow_state(&st.velocity, &st.pressure)?;
        }
        Some(f)
    } else {
        None
    };
    let mut tr = if flow {
        Transport::coupled(
            lc,
            Discrete {
                mesh: local,
                layout: scalar_layout,
                comm: world,
            },
        )?
    } else {
        Transport::new(
            lc,
            Discrete {
                mesh: local,
                layout: scalar_layout,
                comm: world,
            },
        )?
    };
    let extra = st.resume_extra.as_ref().filter(|_| st.resume.is_some());
    match (&st.phi, extra) {
        (Some(phi), Some(rec)) => {
            let hidden = rec.reals("inner/transport_hidden", 3).map_err(Error::input)?;
            tr.resume(phi, st.t_fast, [hidden[0], hidden[1], hidden[2]])?
        }
        (Some(phi), None) => tr.set_owned_node_values(phi, st.t_fast)?,
        (None, _) => tr.set_initial(&lc.expr("initial.value", &lc.case.initial.value).map_err(Error::input)?)?,
    }
    // Restarted inside this loop: the FSI state and the transport's
    // kinematics of the step it stopped after.
    if let (Some(r), Some(f)) = (&st.resume, fsi.as_mut()) {
        f.restore(
            &dense::scatter_nodes(local, &r.displacement, dim, false),
            &st.velocity,
            &st.pressure,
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

/// The owned nodes on the interface Γ (sorted), from Γ's node ids: a face
/// belongs to its cell's rank, which need not own the face's nodes.
pub(super) fn owned_interface_nodes(local: &LocalMesh, ids: &[usize]) -> Vec<usize> {
    (0..local.n_owned_nodes)
        .filter(|&l| ids.binary_search(&local.node_original[l]).is_ok())
        .collect()
}

/// What an inner loop carries from step to step (all of it goes into a
/// checkpoint inside the loop).
pub(super) struct InnerProgress {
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
pub(super) struct InnerLoop<'a, 'm> {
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
    stress_measure: StressMeasure,
    /// `average = "mean"`: the first steps of the loop left out (start-up).
    mean_skip: usize,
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
            let s = f.interface_stress(&case.mesh.interface, &self.stress_measure)?;
            p.last.normal_stress = s.normal_stress;
            p.last.shear_stress = s.shear_stress;
            monitored = s.force[1];
            timers.fsi += tf.elapsed().as_secs_f64();
        }
        if p.steps > self.mean_skip {
            p.sum.add_scaled(1.0, &p.last);
        }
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
            let skip = self.g.period_skip.min(times.len());
            p.periodic =
                crate::coupling::periodic::analyse(&times[skip..], &signal[skip..], case.fsi.periods).map(|mut q| {
                    q.window = (q.window.0 + skip, q.window.1 + skip);
                    q
                });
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
        let (steady, periodic) = (self.g.steady_tolerance, self.g.period_tolerance);
        (steady > 0.0 && p.last_change <= steady)
            || (periodic > 0.0 && p.periodic.is_some_and(|q| q.is_settled(periodic)))
    }

    /// Write the state after inner step `p.steps` to a checkpoint; the
    /// error that ends the run with the command that continues it.
    fn save_and_stop(&self, p: &InnerProgress, out_dir: &Path, timers: &mut Timers) -> Result<Error> {
        let tio = Instant::now();
        let (st, local, world) = (self.st, self.local, self.world);
        let (dim, no) = (st.mesh.dim, local.n_owned_nodes);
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
        let ck = Checkpoint {
            growth_step: st.step,
            t_bio: st.t_bio,
            t_fast: p.t,
            dim,
            coords: Vec::new(),
            has_flow: self.fsi.is_some(),
            velocity: Vec::new(),
            pressure: Vec::new(),
            phi: Vec::new(),
            partition: st.part.clone(),
            inner: Some(InnerState {
                steps_done: p.steps,
                displacement: Vec::new(),
                structure_velocity: Vec::new(),
                sums: [Vec::new(), Vec::new(), Vec::new()],
                fsi_newton_max: p.fsi_newton_max,
                transport_newton_max: p.transport_newton_max,
                last_change: p.last_change.min(f64::MAX),
                balance: [b.mass_change, b.inflow, b.reaction, b.source],
            }),
        };
        let mut extra = st.extra_record();
        extra.put("inner/transport_hidden", 1, self.tr.hidden_state().to_vec());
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
        let mut r = ck.into_record(st.fingerprint.clone(), extra);
        // The node arrays by rows: each rank writes its owned nodes'.
        r.node_rows = Some(checkpoint::NodeRows::of(local));
        let mut rows: Vec<(&str, usize, Vec<f64>)> = vec![
            ("coords", dim, local.coords[..no * dim].to_vec()),
            ("velocity", dim, u),
            ("pressure", 1, pr),
            ("phi", 1, self.tr.owned_node_values()?),
            ("inner/displacement", dim, d),
            ("inner/structure_velocity", dim, vs),
        ];
        let sums = [&p.sum.flux, &p.sum.normal_stress, &p.sum.shear_stress];
        rows.extend(
            checkpoint::SUM_NAMES
                .iter()
                .zip(sums)
                .map(|(name, v)| (*name, 1, v.clone())),
        );
        for (name, nc, v) in rows {
            r.put_node_rows(name, nc, v);
        }
        if let Some(f) = self.fsi.as_ref() {
            put_previous_level(&mut r, local, &f.layout, f.previous_level());
        }
        r.write(&path, world)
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

    /// The J, σ, τ that drive growth (`growth.average`), owned nodes, and
    /// the inner steps they were averaged over.
    fn driving_data(&self, p: InnerProgress) -> (InterfaceData, Averaging) {
        let no = self.local.n_owned_nodes;
        let last_only = Averaging::over(GrowthAverage::Last, p.steps, p.steps);
        match (self.g.average, p.periodic) {
            (GrowthAverage::Mean, _) if p.steps > self.mean_skip => {
                let mut m = InterfaceData::zeros(no);
                m.add_scaled(1.0 / (p.steps - self.mean_skip) as f64, &p.sum);
                info!(
                    "inner loop: J, σ, τ averaged over steps {}..{} (the first {} left out)",
                    self.mean_skip + 1,
                    p.steps,
                    self.mean_skip
                );
                (m, Averaging::over(GrowthAverage::Mean, self.mean_skip + 1, p.steps))
            }
            (GrowthAverage::Mean, _) => {
                info!("inner loop: it ended before the averaging window; the last step's J, σ, τ drive growth");
                (p.last, last_only)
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
                let tol = self.g.period_tolerance;
                if tol > 0.0 && !q.is_settled(tol) {
                    crate::log::warn(&format!(
                        "inner loop ended before its periods agreed to growth.period_tolerance = {tol:e} (variation {:.2e}): raise growth.inner_steps or inner_steps_first",
                        q.variation
                    ));
                }
                // History sample k is the loop's step k + 1.
                let mut avg = Averaging::over(GrowthAverage::Periods, a + 1, b);
                avg.periodic = Some(q);
                (m, avg)
            }
            (GrowthAverage::Periods, None) => {
                info!("inner loop: no periodic state detected; the last step's J, σ, τ drive growth");
                (p.last, last_only)
            }
            (GrowthAverage::Last, _) => (p.last, last_only),
        }
    }

    /// `average = "periods"`: the monitored signal of the loop, by step, in
    /// `growth-<step>/monitored.csv` of `out_dir` (written by rank 0).
    fn write_monitored(&self, out_dir: &Path, (times, signal, _): &Periods) -> Result<()> {
        if !self.by_periods {
            return Ok(());
        }
        let path = out_dir
            .join(format!("growth-{:04}", self.st.step))
            .join("monitored.csv");
        on_rank_0(self.world, &format!("cannot write {}", path.display()), || {
            let mut text = String::from("step,time,signal\n");
            for (k, (t, y)) in times.iter().zip(signal).enumerate() {
                writeln!(text, "{},{t:.12e},{y:.12e}", k + 1).ok();
            }
            std::fs::create_dir_all(path.parent().expect("a file in a directory"))?;
            write_atomic(&path, &text)
        })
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
        on_rank_0(world, &format!("cannot create {}", dir.display()), || {
            std::fs::create_dir_all(&dir)
        })?;
        let mut w = FieldWriter::create(&dir, local, world)?;
        let moved: Vec<f64> = (0..local.n_owned_nodes * dim)
            .map(|k| local.coords[k] + displacement[k])
            .collect();
        w.write_geometry(&moved)?;
        w.write_step(t, fields)?;
        Ok(())
    }
}

/// File work done by rank 0 alone; every rank returns the same error if it
/// failed (so that none waits in a collective the others left).
fn on_rank_0(world: &SimpleCommunicator, failure: &str, work: impl FnOnce() -> std::io::Result<()>) -> Result<()> {
    let mut ok = 1u8;
    if world.rank() == 0 && work().is_err() {
        ok = 0;
    }
    world.process_at_rank(0).broadcast_into(&mut ok);
    if ok == 0 {
        return Err(Error::runtime(failure.to_string()));
    }
    Ok(())
}

/// One inner loop on the reference configuration of `st`: fast steps until
/// the loop's length, a steady or a settled periodic state; what growth
/// needs from it.
pub(super) fn inner_loop(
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
    let interface_ids = interface_ids(world, local, &lc.case.mesh.interface);
    let on_interface = owned_interface_nodes(local, &interface_ids);
    let mut lp = InnerLoop {
        lc,
        g,
        st,
        local,
        world,
        fsi,
        tr,
        interface_ids,
        on_interface,
        by_periods: g.average == GrowthAverage::Periods,
        stress_measure: StressMeasure::of_case(g, local.dim),
        mean_skip: 0,
    };
    let n_steps = if st.step == 0 {
        g.inner_steps_first
    } else {
        g.inner_steps
    };
    lp.mean_skip = g.mean_skip.unwrap_or(n_steps / 2).min(n_steps - 1);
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
/// fields at the owned nodes (the state between growth steps stays
/// distributed).
pub(super) fn finish_inner_loop(
    lp: &InnerLoop,
    p: InnerProgress,
    out_dir: &Path,
    timers: &mut Timers,
) -> Result<Inner> {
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
    lp.write_monitored(out_dir, &p.periods)?;
    timers.io += tio.elapsed().as_secs_f64();
    let (steps, t_end, last_change) = (p.steps, p.t, p.last_change);
    let (fsi_newton_max, transport_newton_max) = (p.fsi_newton_max, p.transport_newton_max);
    let last = p.last.clone();
    let (data, averaging) = lp.driving_data(p);
    // Sloughing works on the whole mesh, in the deformed configuration.
    let detaches = lp
        .lc
        .case
        .detachment
        .as_ref()
        .is_some_and(|d| d.attachment_strength.is_some());
    let displacement_whole = detaches.then(|| dense::gather_nodes(world, local, &displacement, dim, n_nodes));
    let phi_local = lp.tr.local_node_values()?;
    Ok(Inner {
        steps,
        t_end,
        data,
        last,
        averaging,
        velocity,
        pressure,
        phi,
        phi_local,
        displacement,
        displacement_whole,
        balance_rel,
        balance,
        fsi_newton_max,
        transport_newton_max,
        last_change,
    })
}
