//! What the commands do: set up a case (mesh, partition, dofs), check it,
//! or run it and write the results.

use crate::case::{self, KineticsKind, LoadedCase, MeshKind, Partitioner, ProblemKind};
use crate::error::{Error, Result};
use crate::fem::{DofLayout, FieldSpec};
use crate::info;
use crate::io::run_dir::Mode;
use crate::mesh::distributed::{self, dual_graph, Slice};
use crate::mesh::generator::{self, Axis, BlockSpec, BoxRegion};
use crate::mesh::partition::{partition_here, scatter};
use crate::mesh::{gmsh, gmsh_runs, LocalMesh, Mesh};
use crate::parallel::{Pack, Unpack};
use mpi::collective::SystemOperation;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use std::path::{Path, PathBuf};
use std::time::Instant;

mod fluid;
mod fsi;
mod mesh_motion;
mod restart;
mod runner;
mod solid;
pub mod summary;
mod sweep;
mod transport;

pub use crate::io::run_dir::Output;
pub use sweep::{sweep, SweepRequest};

/// Bytes per cell that setting up a box mesh takes on each rank (the whole
/// mesh, its faces, the partition and the dof layout; measured with
/// `biofilm check` at 2.5e5–1e6 cells: about 200 B in 2D, 320 B in 3D,
/// doubled for margin).
fn setup_bytes_per_cell(dim: usize) -> f64 {
    if dim == 2 {
        400.0
    } else {
        640.0
    }
}

/// Refuse a box mesh whose set-up would not fit into this node's memory
/// (`ranks_here` ranks on the node each holding the whole mesh), before
/// allocating any of it.
fn check_box_mesh_memory(lc: &LoadedCase, ranks_here: usize) -> Result<()> {
    let m = &lc.case.mesh;
    if m.kind != MeshKind::Box {
        return Ok(()); // a mesh file's size bounds what reading it allocates
    }
    let axes = [&m.x, &m.y, &m.z];
    let cells: f64 = axes
        .iter()
        .filter_map(|a| a.as_ref())
        .map(|a| a.cells.iter().map(|&c| c as f64).sum::<f64>() * f64::from(1u32 << m.refine.min(20)))
        .product();
    let need = cells * setup_bytes_per_cell(lc.dim()) * ranks_here as f64;
    let available = available_memory_bytes();
    if need > available {
        return Err(Error::input(format!(
            "{}: mesh: the box mesh has {cells:.3e} cells; setting it up takes about {:.1} GB on this node ({} B per cell on each of {ranks_here} ranks), more than the {:.1} GB available; use fewer cells or more nodes",
            lc.file(),
            need / 1e9,
            setup_bytes_per_cell(lc.dim()),
            available / 1e9
        )));
    }
    Ok(())
}

/// MemAvailable of /proc/meminfo (all of f64::MAX where it is unknown).
fn available_memory_bytes() -> f64 {
    std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("MemAvailable:"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse::<f64>().ok()))
        })
        .map_or(f64::MAX, |kib| kib * 1024.0)
}

/// Build the whole mesh the case describes (`ranks_here`: the ranks on
/// this node that do the same).
pub fn build_mesh(lc: &LoadedCase, ranks_here: usize) -> Result<Mesh> {
    check_box_mesh_memory(lc, ranks_here)?;
    let m = &lc.case.mesh;
    let mesh = match m.kind {
        MeshKind::Gmsh => gmsh::read(&lc.mesh_file().expect("validated"))?,
        MeshKind::Box => {
            let axis = |a: &case::AxisSection| Axis {
                points: a.points.clone(),
                cells: a.cells.clone(),
                grading: if a.grading.is_empty() {
                    vec![1.0; a.cells.len()]
                } else {
                    a.grading.clone()
                },
            };
            let mut axes = vec![axis(m.x.as_ref().unwrap()), axis(m.y.as_ref().unwrap())];
            if let Some(z) = &m.z {
                axes.push(axis(z));
            }
            let boxes = |v: &[case::BoxSection]| -> Vec<BoxRegion> {
                v.iter()
                    .map(|b| BoxRegion {
                        name: b.name.clone(),
                        min: b.min.clone(),
                        max: b.max.clone(),
                    })
                    .collect()
            };
            generator::build(&BlockSpec {
                axes,
                refine: m.refine,
                default_region: m.default_region.clone(),
                regions: boxes(&m.region),
                holes: boxes(&m.hole),
                interface_name: m.interface.clone(),
            })
        }
    };
    if mesh.regions.len() > 64 {
        return Err(Error::input(format!(
            "{}: the mesh has {} regions; at most 64 are supported",
            lc.file(),
            mesh.regions.len()
        )));
    }
    if let Some((c, j)) = mesh.worst_cell().filter(|(_, j)| *j <= 0.0) {
        let source = lc
            .mesh_file()
            .map_or_else(|| "the box mesh".to_string(), |f| f.display().to_string());
        return Err(Error::input(format!(
            "{}: mesh: {} of {source} is inverted, degenerate or has a non-finite coordinate (corner Jacobian {j:.3e}); fix the mesh",
            lc.file(),
            mesh.cell_name(c)
        )));
    }
    // Boundaries that no face carries (e.g. an unused side) are still valid tags.
    case::validate_against_mesh(lc, mesh.dim, &mesh.regions, &mesh.boundaries)?;
    case::check_expressions_on_mesh(lc, &mesh.view())?;
    Ok(mesh)
}

/// A case distributed over the ranks, with its dof layout.
pub struct Setup {
    pub mesh: LocalMesh,
    pub layout: DofLayout,
    pub global_cells: usize,
    pub global_nodes: usize,
    pub region_cells: Vec<(String, usize)>,
    pub boundary_faces: Vec<(String, usize)>,
    /// The case and the mesh as built, for checkpoints.
    pub fingerprint: crate::io::checkpoint::Fingerprint,
    /// Mesh data held: the whole mesh on the reader, each rank's part.
    pub mesh_memory: summary::MeshMemory,
}

/// What only the reader knows of the whole mesh, for every rank.
struct WholeMesh {
    cells: usize,
    nodes: usize,
    region_cells: Vec<(String, usize)>,
    boundary_faces: Vec<(String, usize)>,
    fingerprint: String,
    bytes: usize,
}

impl WholeMesh {
    fn of(mesh: &Mesh) -> WholeMesh {
        WholeMesh {
            cells: mesh.n_cells(),
            nodes: mesh.n_nodes(),
            region_cells: mesh.region_cell_counts(),
            boundary_faces: mesh.boundary_face_counts(),
            fingerprint: mesh.fingerprint(),
            bytes: mesh.bytes(),
        }
    }

    /// The description of the whole mesh of the runs (collective).
    fn of_runs(s: &Slice, world: &SimpleCommunicator) -> WholeMesh {
        let sum = |v: Vec<u64>| -> Vec<usize> {
            let mut all = vec![0u64; v.len()];
            world.all_reduce_into(&v[..], &mut all[..], SystemOperation::sum());
            all.into_iter().map(|x| x as usize).collect()
        };
        let per = |ids: &[u32], n: usize| -> Vec<u64> {
            let mut c = vec![0u64; n];
            ids.iter().for_each(|&i| c[i as usize] += 1);
            c
        };
        let (npc, npf) = (crate::mesh::nodes_per_cell(s.dim), crate::mesh::nodes_per_face(s.dim));
        let n_faces = s.face_tag.len();
        // As the whole mesh would hold them (with the file's element tags).
        let bytes = s.coords.len() * 8 + s.n_cells() * (npc * 8 + 4 + 8) + n_faces * (npf * 8 + 4 + 8);
        let totals = sum(vec![(s.coords.len() / s.dim) as u64, s.n_cells() as u64, bytes as u64]);
        let (nodes, cells, bytes) = (totals[0], totals[1], totals[2]);
        let names: usize = s.regions.iter().chain(&s.boundaries).map(|n| n.len() + 8).sum();
        let pairs = |names: &[String], counts: Vec<usize>| names.iter().cloned().zip(counts).collect();
        WholeMesh {
            cells,
            nodes,
            region_cells: pairs(&s.regions, sum(per(&s.cell_region, s.regions.len()))),
            boundary_faces: pairs(&s.boundaries, sum(per(&s.face_tag, s.boundaries.len()))),
            fingerprint: s.fingerprint(world),
            bytes: bytes + names,
        }
    }

    /// Rank 0's description on every rank.
    fn broadcast(mine: Option<WholeMesh>, world: &SimpleCommunicator) -> WholeMesh {
        let mut p = Pack::default();
        if let Some(w) = &mine {
            let (mut names, mut counts): (Vec<String>, Vec<usize>) = w.region_cells.iter().cloned().unzip();
            let (bn, bc): (Vec<String>, Vec<usize>) = w.boundary_faces.iter().cloned().unzip();
            names.extend(bn);
            counts.extend(bc);
            p.usizes(&[w.cells, w.nodes, w.bytes, w.region_cells.len()]);
            p.strings(&names);
            p.usizes(&counts);
            p.strings(std::slice::from_ref(&w.fingerprint));
        }
        crate::parallel::broadcast_bytes(world, &mut p.0);
        let mut u = Unpack::new(&p.0);
        let (sizes, names, counts) = (u.usizes(), u.strings(), u.usizes());
        let pairs = |r: std::ops::Range<usize>| {
            names[r.clone()]
                .iter()
                .cloned()
                .zip(counts[r].iter().copied())
                .collect()
        };
        WholeMesh {
            cells: sizes[0],
            nodes: sizes[1],
            bytes: sizes[2],
            region_cells: pairs(0..sizes[3]),
            boundary_faces: pairs(sizes[3]..names.len()),
            fingerprint: u.strings().remove(0),
        }
    }
}

/// On the reader (rank 0): the whole mesh, checked there, with the
/// verdict on every rank.
fn read_on_root(lc: &LoadedCase, world: &SimpleCommunicator) -> Result<Option<Mesh>> {
    let mine = (world.rank() == 0).then(|| build_mesh(lc, 1));
    let outcome = match &mine {
        Some(Err(e)) => Err(Error::clone(e)),
        _ => Ok(()),
    };
    crate::parallel::root_outcome(world, outcome)?;
    Ok(mine.map(|r| r.expect("checked above")))
}

/// Each rank's part of the mesh that rank 0 holds, partitioned as the
/// case says: METIS on rank 0, which sends each rank its part; or PT-Scotch
/// in parallel on runs of the mesh that rank 0 sends, the parts then built
/// from the runs. Rank 0 drops the whole mesh here.
fn distribute(lc: &LoadedCase, whole: Option<Mesh>, world: &SimpleCommunicator) -> Result<LocalMesh> {
    let size = world.size() as usize;
    let local = match lc.case.mesh.partitioner {
        Partitioner::Metis => {
            let part = whole.as_ref().map(|m| partition_here(m, size, None));
            let outcome = match &part {
                Some(Err(e)) => Err(Error::input(format!("{}: mesh: {e}", lc.file()))),
                _ => Ok(()),
            };
            crate::parallel::root_outcome(world, outcome)?;
            let part = part.map(|p| p.expect("checked above")).unwrap_or_default();
            scatter(whole.as_ref(), &part, world)
        }
        Partitioner::Ptscotch => {
            let slice = Slice::scatter(whole.as_ref(), world);
            drop(whole);
            partition_in_parallel(&slice, world)?
        }
    };
    every_rank_has_cells(lc, local, world)
}

/// `local`, unless some rank got no cell (collective).
fn every_rank_has_cells(lc: &LoadedCase, local: LocalMesh, world: &SimpleCommunicator) -> Result<LocalMesh> {
    let mut fewest = 0u64;
    world.all_reduce_into(&(local.n_cells() as u64), &mut fewest, SystemOperation::min());
    if fewest == 0 {
        return Err(Error::input(format!(
            "{}: mesh: {} cells are too few for {} ranks (a rank got none); use fewer ranks or a finer mesh",
            lc.file(),
            local.n_global_cells(),
            world.size()
        )));
    }
    Ok(local)
}

/// The ranks' parts of the mesh of the runs `slice`: the cells' face
/// adjacency partitioned by PT-Scotch, the parts built from the runs.
fn partition_in_parallel(slice: &Slice, world: &SimpleCommunicator) -> Result<LocalMesh> {
    let graph = dual_graph(slice, world);
    let ints = |v: &[usize]| v.iter().map(|&x| x as crate::petsc::Int).collect::<Vec<_>>();
    let part = crate::petsc::partitioning::partition_graph(
        world,
        graph.n_global,
        &ints(&graph.xadj),
        &ints(&graph.adjncy),
        None,
        world.size() as usize,
    )
    .map_err(|e| Error::runtime(format!("PT-Scotch: {e}")))
    .and_then(|p| match p.iter().all(|&r| r < world.size() as usize) {
        true => Ok(p),
        false => Err(Error::runtime("PT-Scotch gave a part outside 0..ranks")),
    });
    // A failure on one rank stops every rank before the parts are built.
    let outcome = part.as_ref().map(|_| ()).map_err(Error::clone);
    crate::parallel::first_error(world, outcome)?;
    Ok(distributed::build(slice, &part?, world))
}

/// Every rank reads its runs of the Gmsh file, checks them with the
/// others, and the parts are built from the runs: no rank reads or holds
/// the whole mesh.
fn read_in_runs(lc: &LoadedCase, world: &SimpleCommunicator) -> Result<(LocalMesh, WholeMesh)> {
    let path = lc.mesh_file().expect("validated");
    let slice = gmsh_runs::read_runs(&path, world).map_err(|e| Error::input(e.0))?;
    if slice.regions.len() > 64 {
        return Err(Error::input(format!(
            "{}: the mesh has {} regions; at most 64 are supported",
            lc.file(),
            slice.regions.len()
        )));
    }
    case::validate_against_mesh(lc, slice.dim, &slice.regions, &slice.boundaries)?;
    let facts = WholeMesh::of_runs(&slice, world);
    let local = every_rank_has_cells(lc, partition_in_parallel(&slice, world)?, world)?;
    let check = case::check_expressions_on_mesh(lc, &local.view()).map_err(Error::from);
    crate::parallel::first_error(world, check)?;
    Ok((local, facts))
}

/// Rank 0 reads or generates the mesh and checks it; the cells are
/// partitioned and each rank gets its part ([`distribute`]); the dofs are
/// then numbered from the parts alone, so no other rank ever holds the
/// whole mesh.
pub fn setup(lc: &LoadedCase, world: &SimpleCommunicator) -> Result<Setup> {
    let in_runs = lc.case.mesh.partitioner == Partitioner::Ptscotch && lc.case.mesh.kind == MeshKind::Gmsh;
    let (local, facts) = if in_runs {
        read_in_runs(lc, world)?
    } else {
        let whole = read_on_root(lc, world)?;
        let facts = WholeMesh::broadcast(whole.as_ref().map(WholeMesh::of), world);
        (distribute(lc, whole, world)?, facts)
    };
    // Give the whole mesh's pages back: the reader then holds what the others do.
    unsafe { libc::malloc_trim(0) };
    // The solid carries a displacement vector, the scalar problems one field.
    let field = |name: &str, ncomp: usize| FieldSpec {
        name: name.into(),
        ncomp,
        regions: vec![],
    };
    let dim = local.dim;
    let specs = match lc.case.problem.kind {
        ProblemKind::Solid | ProblemKind::Mesh => vec![field("displacement", dim)],
        ProblemKind::Fluid => vec![field("velocity", dim), field("pressure", 1)],
        ProblemKind::Fsi => crate::coupling::fsi::field_specs(lc, dim, &local.regions),
        ProblemKind::Diffusion | ProblemKind::Transport | ProblemKind::Growth => vec![field("u", 1)],
    };
    let layout = DofLayout::distributed(&local, &specs, world).map_err(Error::input)?;
    Ok(Setup {
        fingerprint: crate::io::checkpoint::Fingerprint {
            case: case::case_fingerprint(&lc.case),
            mesh: facts.fingerprint,
        },
        mesh_memory: summary::MeshMemory::of(facts.bytes, &local, world),
        global_cells: facts.cells,
        global_nodes: facts.nodes,
        region_cells: facts.region_cells,
        boundary_faces: facts.boundary_faces,
        mesh: local,
        layout,
    })
}

/// `biofilm check`: everything up to the solve.
pub fn check(path: &Path, overrides: &[String], petsc_options: &[String], world: &SimpleCommunicator) -> Result<()> {
    let lc = case::load(path, overrides)?;
    let s = setup(&lc, world)?;
    crate::petsc::check_solver_options(&lc.case.solver.options, solver_prefixes(lc.case.problem.kind), world)
        .map_err(|e| Error::input(format!("{}: solver options: {e}", lc.file())))?;
    // Sub-solvers (field splits, multigrid levels, block solvers, PCD) read
    // their options only when the solver is set up, which `check` does not.
    let unused: Vec<String> = unused_user_options(&lc, petsc_options)
        .into_iter()
        .filter(|n| {
            // (and the FSI Jacobian its matrix options when it is made)
            ![
                "fieldsplit_",
                "mg_levels_",
                "mg_coarse_",
                "sub_",
                "pcd_",
                "redundant_",
                "fsi_mat_",
            ]
            .iter()
            .any(|p| n.contains(p))
        })
        .collect();
    if let Some(first) = unused.first() {
        return Err(Error::input(format!(
            "{}: PETSc option -{first} is read by no solver of this case (misspelled, or for another problem kind); fix or remove it",
            lc.file()
        )));
    }
    let owned = s.layout.n_owned as u64;
    let mut min_owned = 0u64;
    let mut max_owned = 0u64;
    world.all_reduce_into(&owned, &mut min_owned, SystemOperation::min());
    world.all_reduce_into(&owned, &mut max_owned, SystemOperation::max());
    let peak = summary::peak_memory_mib_by_rank(world);
    let now = summary::resident_memory_mib_by_rank(world);
    if world.rank() == 0 {
        println!("case      {}", lc.file());
        println!("problem   {} ({}D)", lc.case.problem.kind, s.mesh.dim);
        println!("mesh      {} cells, {} nodes", s.global_cells, s.global_nodes);
        for (r, n) in &s.region_cells {
            println!("  region   {r}: {n} cells");
        }
        for (b, n) in &s.boundary_faces {
            println!("  boundary {b}: {n} faces");
        }
        println!(
            "dofs      {} ({})",
            s.layout.n_global,
            s.layout
                .fields
                .iter()
                .map(|f| f.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
        println!(
            "ranks     {} (owned dofs per rank {min_owned}..{max_owned})",
            world.size()
        );
        let m = &s.mesh_memory;
        println!(
            "mesh data {} B whole (on rank 0 during set-up only)",
            m.whole_mesh_bytes
        );
        for (r, (part, halo)) in m.part_bytes_by_rank.iter().zip(&m.halo_bytes_by_rank).enumerate() {
            println!(
                "  rank {r:<4} part {part} B (halo {halo} B), peak RSS {:.1} MiB, RSS after set-up {:.1} MiB",
                peak[r], now[r]
            );
        }
        println!("ok");
    }
    Ok(())
}

/// What `biofilm run` was asked to do beyond the case itself.
pub struct RunRequest<'a> {
    pub output: Option<&'a Path>,
    pub overrides: &'a [String],
    pub restart: Option<&'a Path>,
    /// A checkpoint whose state a transient FSI run starts from.
    pub start_from: Option<&'a Path>,
    pub overwrite: bool,
    /// The PETSc options of the command line (after `--`).
    pub petsc_options: &'a [String],
}

/// The option prefixes of the solvers a problem kind runs.
fn solver_prefixes(kind: ProblemKind) -> &'static [&'static str] {
    match kind {
        ProblemKind::Solid => &["solid_"],
        ProblemKind::Fluid => &["fluid_"],
        ProblemKind::Fsi => &["fsi_"],
        ProblemKind::Mesh => &["ale_"],
        ProblemKind::Growth => &["fsi_", "fluid_", "transport_", "ale_"],
        ProblemKind::Diffusion | ProblemKind::Transport => &["transport_"],
    }
}

/// `biofilm run`.
pub fn run(path: &Path, req: &RunRequest, world: &SimpleCommunicator) -> Result<()> {
    let t_start = Instant::now();
    let lc = case::load(path, req.overrides)?;
    let out_dir: PathBuf = match req.output {
        Some(o) => o.to_path_buf(),
        None => PathBuf::from("results").join(path.file_stem().unwrap_or_default()),
    };
    let is_growth = lc.case.problem.kind == ProblemKind::Growth;
    if req.restart.is_some() && !(is_growth || transient_kind(&lc)) {
        return Err(Error::input(format!(
            "{}: --restart continues time-stepping runs ([time] steady = false, or growth); drop it",
            lc.file()
        )));
    }
    check_start_from(&lc, req)?;
    let mode = match (req.restart.is_some(), req.overwrite) {
        (true, _) => Mode::Restart,
        (false, true) => Mode::Overwrite,
        (false, false) => Mode::Fresh,
    };
    let mut out = Output::new(out_dir, mode, world)?;
    crate::petsc::check_solver_options(&lc.case.solver.options, solver_prefixes(lc.case.problem.kind), world)
        .map_err(|e| Error::input(format!("{}: solver options: {e}", lc.file())))?;
    if is_growth {
        run_growth(&lc, &mut out, req.restart, world)?;
    } else {
        let start = match (req.restart, req.start_from) {
            (Some(path), _) => runner::Start::Restart(path),
            (None, Some(path)) => runner::Start::From(path),
            (None, None) => runner::Start::Initial,
        };
        run_fixed_mesh(&lc, &mut out, start, world)?;
    }
    report_unused_options(&lc, req.petsc_options);
    info!(
        "done in {:.2} s; results in {}",
        t_start.elapsed().as_secs_f64(),
        out.path().display()
    );
    Ok(())
}

/// `--start-from` takes a transient FSI run's state, and not with
/// `--restart`.
fn check_start_from(lc: &LoadedCase, req: &RunRequest) -> Result<()> {
    if req.start_from.is_none() {
        return Ok(());
    }
    if req.restart.is_some() {
        return Err(Error::input(format!(
            "{}: --restart continues this case's own run, --start-from starts a new one; give one of them",
            lc.file()
        )));
    }
    if lc.case.problem.kind != ProblemKind::Fsi || lc.case.time.steady {
        return Err(Error::input(format!(
            "{}: --start-from takes the state of transient FSI runs only ([problem] kind = \"fsi\", [time] steady = false); drop it",
            lc.file()
        )));
    }
    Ok(())
}

/// The user's PETSc options (command line and `[solver] options`) of the
/// solvers' prefixes that nothing used: misspelled, or for a solver this
/// run does not have (rank 0).
fn report_unused_options(lc: &LoadedCase, command_line: &[String]) {
    for name in unused_user_options(lc, command_line) {
        crate::log::warn(&format!(
            "{}: PETSc option -{name} was never used (misspelled, or for a solver this run does not have)",
            lc.file()
        ));
    }
}

/// The user's options (command line, `[solver] options`) of the solvers'
/// prefixes that nothing has read so far.
fn unused_user_options(lc: &LoadedCase, command_line: &[String]) -> Vec<String> {
    let all: Vec<&str> = ["transport_", "solid_", "fluid_", "fsi_", "ale_"].to_vec();
    let mut given: Vec<String> = command_line
        .iter()
        .filter_map(|a| a.strip_prefix('-'))
        .map(str::to_owned)
        .collect();
    if let Ok(case_options) = crate::petsc::options::parse_option_string(&lc.case.solver.options) {
        given.extend(
            case_options
                .into_iter()
                .map(|(n, _)| n.trim_start_matches('-').to_owned()),
        );
    }
    crate::petsc::Options::unused(&all)
        .into_iter()
        .filter(|n| given.contains(n))
        .collect()
}

fn run_growth(lc: &LoadedCase, out: &mut Output, restart: Option<&Path>, world: &SimpleCommunicator) -> Result<()> {
    let t_start = Instant::now();
    // The growth loop keeps the whole mesh on every rank.
    let mesh = build_mesh(lc, world.split_shared(0).size() as usize)?;
    let setup_seconds = t_start.elapsed().as_secs_f64();
    let size = format!("{} cells, {} nodes", mesh.n_cells(), mesh.n_nodes());
    info!(
        "{}: growth, {}D, {size} on {} rank(s)",
        lc.file(),
        mesh.dim,
        world.size()
    );
    let report = crate::coupling::multiscale::run(lc, mesh, out, restart, world)?;
    let tm = report.timers;
    let parts = [("fsi", tm.fsi), ("transport", tm.transport), ("growth", tm.growth)];
    let wall_time = summary::WallTime {
        setup: setup_seconds,
        solver_setup: tm.setup,
        solve: tm.fsi + tm.transport + tm.growth,
        output: tm.io,
        results: 0.0,
        total: t_start.elapsed().as_secs_f64(),
        parts: parts.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
    };
    let summary = summary::Summary {
        case: lc.file(),
        problem: ProblemKind::Growth,
        dim: report.dim,
        ranks: world.size(),
        cells: report.cells,
        nodes: report.nodes,
        dofs: None,
        solver: None,
        work: None,
        results: summary::Results::from(report.results),
        wall_time,
        peak_memory_mib_per_rank: peak_memory_mib(world),
        peak_memory_mib_by_rank: summary::peak_memory_mib_by_rank(world),
        mesh_memory: None,
    };
    summary.write(&out.open(lc)?, world.rank() as usize)
}

/// Whether a problem kind other than growth steps in time here (and can
/// therefore stop on a signal and continue from its checkpoint).
fn transient_kind(lc: &LoadedCase) -> bool {
    let sweep = lc.case.verification.as_ref().is_some_and(|v| !v.sweep.is_empty());
    !lc.case.time.steady && lc.case.problem.kind != ProblemKind::Mesh && !sweep
}

/// Every problem kind but growth: one distributed set-up, then the runner
/// with the problem's hooks.
fn run_fixed_mesh(lc: &LoadedCase, out: &mut Output, start: runner::Start, world: &SimpleCommunicator) -> Result<()> {
    let t0 = Instant::now();
    let s = setup(lc, world)?;
    let setup_seconds = t0.elapsed().as_secs_f64();
    let size = format!(
        "{} cells, {} nodes, {} dofs",
        s.global_cells, s.global_nodes, s.layout.n_global
    );
    info!("{}: {}D, {size} on {} rank(s)", lc.file(), s.mesh.dim, world.size());
    let sweep = lc
        .case
        .verification
        .as_ref()
        .map(|v| v.sweep.clone())
        .unwrap_or_default();
    let cx = runner::Inputs { lc, s: &s, world };
    let steady = lc.case.time.steady;
    let summary = match lc.case.problem.kind {
        ProblemKind::Solid if steady => runner::run(&cx, out, setup_seconds, start, solid::LoadSteps::new)?,
        ProblemKind::Solid => runner::run(&cx, out, setup_seconds, start, solid::Dynamics::new)?,
        ProblemKind::Fsi => runner::run(&cx, out, setup_seconds, start, fsi::FsiRun::new)?,
        ProblemKind::Mesh => runner::run(&cx, out, setup_seconds, start, mesh_motion::MeshRun::new)?,
        ProblemKind::Fluid => runner::run(&cx, out, setup_seconds, start, fluid::FluidRun::new)?,
        _ if sweep.is_empty() => runner::run(&cx, out, setup_seconds, start, transport::TransportRun::new)?,
        _ => run_kinetics_sweep(&cx, out, &sweep, setup_seconds)?,
    };
    summary.write(out.path(), world.rank() as usize)
}

/// One run per kinetics, each in its own directory with its own summary;
/// the summary of the whole has every run's under `runs`.
fn run_kinetics_sweep(
    cx: &runner::Inputs,
    out: &mut Output,
    sweep: &[KineticsKind],
    setup_seconds: f64,
) -> Result<summary::Summary> {
    let t_start = Instant::now();
    let (lc, rank) = (cx.lc, cx.world.rank() as usize);
    let (mut balance, mut work, mut solver) = (0.0f64, summary::Work::default(), String::new());
    let mut results = summary::Results::default();
    let mut runs = serde_json::Map::new();
    out.open(lc)?;
    for kin in sweep {
        let mut lk = lc.clone();
        for m in lk.case.materials.values_mut() {
            if m.kinetics != KineticsKind::None {
                m.kinetics = *kin;
            }
        }
        let mut sub = out.child(kin.name());
        info!("kinetics sweep: {kin}");
        let sub_cx = runner::Inputs { lc: &lk, ..*cx };
        let one = runner::run(
            &sub_cx,
            &mut sub,
            setup_seconds,
            runner::Start::Initial,
            transport::TransportRun::new,
        )?;
        one.write(sub.path(), rank)?;
        results.set(format!("max_rel_error_{kin}"), one.results.get("max_rel_error"));
        balance = balance.max(one.results.f64("mass_balance_max_rel").unwrap_or(0.0));
        if let Some(w) = &one.work {
            work.merge(w);
        }
        solver = one.solver.clone().unwrap_or_default();
        runs.insert(kin.name().to_string(), serde_json::to_value(&one).unwrap_or_default());
    }
    results.set("mass_balance_max_rel", balance);
    results.set("runs", runs);
    let wall = summary::WallTime {
        setup: setup_seconds,
        total: t_start.elapsed().as_secs_f64() + setup_seconds,
        ..summary::WallTime::default()
    };
    Ok(runner::header(cx, solver, work, results, wall))
}

/// |F| of a Newton history, for the log.
fn residual_list(residuals: &[f64]) -> String {
    let list: Vec<String> = residuals.iter().map(|v| format!("{v:.2e}")).collect();
    list.join(" ")
}

/// The per-block Jacobian check into the summary and the log.
fn report_jacobian_blocks(results: &mut summary::Results, errors: &[crate::petsc::jacobian_check::BlockError]) {
    for e in errors {
        info!(
            "Jacobian vs central differences, block {}/{}: {:.3e} (largest entry {:.3e})",
            e.rows, e.cols, e.error, e.size
        );
    }
    let worst = crate::petsc::jacobian_check::worst(errors);
    info!("Jacobian vs central differences: largest block error {worst:.3e}");
    results.set("jacobian_fd_blocks", crate::physics::block_errors_json(errors));
    results.set("jacobian_fd_max_rel_error", worst);
}

/// Largest peak resident memory of a rank (MiB), over all ranks.
pub(crate) fn peak_memory_mib(world: &SimpleCommunicator) -> f64 {
    summary::peak_memory_mib_by_rank(world).into_iter().fold(0.0, f64::max)
}
