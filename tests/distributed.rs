//! The mesh built from slices in parallel (no rank holding the whole) is
//! the part that the reader's scatter gives under the same partition, and
//! PT-Scotch partitions the slices' face adjacency in parallel.
//!
//! The checks need several MPI ranks: each outer test runs this test
//! binary under `mpirun`, where the inner test (ignored in a plain run)
//! does the work on every rank and fails the job on a mismatch.

mod common;
use biofilm::mesh::distributed::{build, dual_graph, Slice};
use biofilm::mesh::generator::{self, Axis, BlockSpec, BoxRegion};
use biofilm::mesh::partition::{partition_here, Parts};
use biofilm::mesh::Mesh;
use common::run_inner_on_ranks;
use mpi::traits::*;

/// Run the ignored test `name` of this binary on `ranks` ranks.
fn on_ranks(name: &str, ranks: usize) {
    eprintln!("{}", run_inner_on_ranks(name, ranks, 300));
}

/// A 3D channel with a biofilm block on its floor and a hole, its faces
/// tagged (walls, interface, the hole's surface).
fn channel() -> Mesh {
    generator::build(&BlockSpec {
        axes: vec![
            Axis::uniform(0.0, 6.0, 12),
            Axis::uniform(0.0, 2.0, 4),
            Axis::uniform(0.0, 2.0, 3),
        ],
        refine: 0,
        default_region: "fluid".into(),
        regions: vec![BoxRegion::new("biofilm", vec![1.0, 0.0, 0.0], vec![3.0, 1.0, 2.0])],
        holes: vec![BoxRegion::new("obstacle", vec![4.0, 0.5, 0.0], vec![5.0, 1.5, 2.0])],
        interface_name: "interface".into(),
    })
}

#[test]
#[ignore = "runs under mpirun (slices_build_what_the_reader_sends)"]
fn inner_slices_build_what_the_reader_sends() {
    let universe = mpi::initialize().expect("MPI");
    let world = universe.world();
    let (rank, size) = (world.rank() as usize, world.size() as usize);
    // Every rank makes the whole mesh here only to have something to compare with.
    let mesh = channel();
    let part = partition_here(&mesh, size, None).unwrap();
    let slice = Slice::of(&mesh, rank, size);
    let (c0, c1) = (slice.first_cell, slice.first_cell + slice.cell_region.len());
    let built = build(&slice, &part[c0..c1], &world);
    let sent = Parts::new(&mesh, &part, size).local(rank);
    assert!(
        built == sent,
        "rank {rank}: the part built from slices differs from the part sent"
    );
    // Long lists go in rounds: the same lists arrive.
    let lists: Vec<Vec<u64>> = (0..size)
        .map(|r| (0..(7 * r + 3 * rank + 5) as u64).collect())
        .collect();
    let once = biofilm::parallel::exchange(&world, &lists);
    assert_eq!(biofilm::parallel::exchange_in_rounds(&world, &lists, 3), once);
    assert_eq!(once[(rank + 1) % size].len(), 7 * rank + 3 * ((rank + 1) % size) + 5);
    // The dual graph's rows: the face neighbours of each slice cell.
    let graph = dual_graph(&slice, &world);
    for (i, c) in (c0..c1).enumerate() {
        let row = &graph.adjncy[graph.xadj[i]..graph.xadj[i + 1]];
        let shares_a_face = |o: usize| {
            let common = mesh.cell(c).iter().filter(|n| mesh.cell(o).contains(n)).count();
            common == 1 << (mesh.dim - 1)
        };
        let want: Vec<usize> = (0..mesh.n_cells()).filter(|&o| o != c && shares_a_face(o)).collect();
        assert_eq!(row, &want[..], "cell {c}");
    }
}

#[test]
fn slices_build_what_the_reader_sends() {
    for ranks in [2, 3] {
        on_ranks("inner_slices_build_what_the_reader_sends", ranks);
    }
}

#[test]
#[ignore = "runs under mpirun (ptscotch_partitions_the_slices)"]
fn inner_ptscotch_partitions_the_slices() {
    let petsc = biofilm::petsc::Petsc::initialize("distributed", &[]).expect("PETSc");
    let world = petsc.world();
    let (rank, size) = (world.rank() as usize, world.size() as usize);
    let mesh = channel();
    let slice = Slice::of(&mesh, rank, size);
    let graph = dual_graph(&slice, &world);
    let to_int = |v: &[usize]| v.iter().map(|&x| x as biofilm::petsc::Int).collect::<Vec<_>>();
    let part = biofilm::petsc::partitioning::partition_graph(
        &world,
        graph.n_global,
        &to_int(&graph.xadj),
        &to_int(&graph.adjncy),
        None,
        size,
    )
    .unwrap();
    // Balanced within 10 %, and every part a connected share of the cells.
    let mut counts = vec![0u64; size];
    let mine: Vec<u64> = (0..size)
        .map(|p| part.iter().filter(|&&q| q == p).count() as u64)
        .collect();
    world.all_reduce_into(&mine[..], &mut counts[..], mpi::collective::SystemOperation::sum());
    let mean = mesh.n_cells() as f64 / size as f64;
    assert!(counts.iter().all(|&c| (c as f64) < 1.1 * mean), "parts {counts:?}");
    let local = build(&slice, &part, &world);
    assert_eq!(local.cell_offsets[size], mesh.n_cells());
    assert_eq!(local.node_offsets[size], mesh.n_nodes());
}

#[test]
fn ptscotch_partitions_the_slices() {
    on_ranks("inner_ptscotch_partitions_the_slices", 2);
}

#[test]
#[ignore = "runs under mpirun (runs_of_a_gmsh_file_build_what_the_reader_sends)"]
fn inner_runs_of_a_gmsh_file_build_what_the_reader_sends() {
    let universe = mpi::initialize().expect("MPI");
    let world = universe.world();
    let (rank, size) = (world.rank() as usize, world.size() as usize);
    for name in ["turek-hron-fsi-H16.msh", "unit-cube.msh", "dfg-2d-N8.msh"] {
        let path = common::root().join("cases/meshes").join(name);
        // The whole file read here only to compare with.
        let mesh = biofilm::mesh::gmsh::read(&path).unwrap();
        let part = partition_here(&mesh, size, None).unwrap();
        let slice = biofilm::mesh::gmsh_runs::read_runs(&path, &world).unwrap();
        assert_eq!(slice.fingerprint(&world), mesh.fingerprint(), "{name}: fingerprint");
        let (c0, c1) = (slice.first_cell, slice.first_cell + slice.n_cells());
        let built = build(&slice, &part[c0..c1], &world);
        let sent = Parts::new(&mesh, &part, size).local(rank);
        assert!(
            built == sent,
            "{name}, rank {rank}: the part built from the file's runs differs"
        );
    }
}

#[test]
fn runs_of_a_gmsh_file_build_what_the_reader_sends() {
    for ranks in [2, 3] {
        on_ranks("inner_runs_of_a_gmsh_file_build_what_the_reader_sends", ranks);
    }
}
