//! Each rank's part of a mesh built from slices, without any rank holding
//! the whole mesh: each rank starts with a contiguous run of the nodes, of
//! the cells and of the tagged faces (in the order of the mesh as read),
//! the cells are partitioned in parallel, and every rank ends with exactly
//! the part that [`super::partition::scatter`] gives it under the same
//! partition.
//!
//! The steps, each one exchange between all ranks: the cells' face
//! adjacency (cells meet at the rank a hash of their shared face names);
//! the partition (a callback, e.g. PT-Scotch through PETSc); cells to their
//! new rank; the nodes' owners (the lowest rank among their cells, decided
//! at the rank whose slice holds the node); the global node ids (contiguous
//! per owner); the halo cells (to the owners of their nodes); coordinates
//! and ids of every local node; the tagged faces (to the rank of their
//! cell).

use super::partition::LocalMesh;
use super::{cell_faces, holder, nodes_per_cell, nodes_per_face, Mesh};
use crate::parallel::{exchange, receive_bytes, send_bytes, Pack, Unpack};
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use std::collections::HashMap;

/// One rank's run of a mesh as read. Node and cell numbers are original
/// (file order) indices.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Slice {
    pub dim: usize,
    /// Original index of the first node of the run, and their coordinates.
    pub first_node: usize,
    pub coords: Vec<f64>,
    /// Original index of the first cell; the cells' nodes and regions.
    pub first_cell: usize,
    pub cells: Vec<usize>,
    pub cell_region: Vec<u32>,
    /// Original index of the first tagged face; the faces' nodes (in the
    /// order of their cell's face), tags and cells.
    pub first_face: usize,
    pub faces: Vec<usize>,
    pub face_tag: Vec<u32>,
    pub face_cell: Vec<usize>,
    pub regions: Vec<String>,
    pub boundaries: Vec<String>,
}

/// The run `rank` of `size` of `n` items: its first and its end.
fn run(n: usize, rank: usize, size: usize) -> (usize, usize) {
    (n * rank / size, n * (rank + 1) / size)
}

impl Slice {
    /// Rank `rank`'s run of a whole mesh cut into `size` runs.
    pub fn of(mesh: &Mesh, rank: usize, size: usize) -> Slice {
        let (d, npc, npf) = (mesh.dim, nodes_per_cell(mesh.dim), nodes_per_face(mesh.dim));
        let (n0, n1) = run(mesh.n_nodes(), rank, size);
        let (c0, c1) = run(mesh.n_cells(), rank, size);
        let (f0, f1) = run(mesh.n_faces(), rank, size);
        Slice {
            dim: d,
            first_node: n0,
            coords: mesh.coords[n0 * d..n1 * d].to_vec(),
            first_cell: c0,
            cells: mesh.cells[c0 * npc..c1 * npc].to_vec(),
            cell_region: mesh.cell_region[c0..c1].to_vec(),
            first_face: f0,
            faces: mesh.faces[f0 * npf..f1 * npf].to_vec(),
            face_tag: mesh.face_tag[f0..f1].to_vec(),
            face_cell: mesh.face_cell[f0..f1].to_vec(),
            regions: mesh.regions.clone(),
            boundaries: mesh.boundaries.clone(),
        }
    }

    /// Each rank's run of the mesh that rank 0 holds (`Some` there, `None`
    /// elsewhere): rank 0 cuts and sends them one at a time. Collective.
    pub fn scatter(mesh: Option<&Mesh>, world: &SimpleCommunicator) -> Slice {
        let size = world.size() as usize;
        match mesh {
            Some(mesh) => {
                for r in 1..size {
                    send_bytes(world, r, &Slice::of(mesh, r, size).pack());
                }
                Slice::of(mesh, 0, size)
            }
            None => Slice::unpack(&receive_bytes(world, 0)),
        }
    }

    fn pack(&self) -> Vec<u8> {
        let mut p = Pack::default();
        p.usizes(&[self.dim, self.first_node, self.first_cell, self.first_face]);
        p.f64s(&self.coords);
        p.usizes(&self.cells);
        p.u32s(&self.cell_region);
        p.usizes(&self.faces);
        p.u32s(&self.face_tag);
        p.usizes(&self.face_cell);
        p.strings(&self.regions);
        p.strings(&self.boundaries);
        p.0
    }

    fn unpack(bytes: &[u8]) -> Slice {
        let mut u = Unpack::new(bytes);
        let firsts = u.usizes();
        Slice {
            dim: firsts[0],
            first_node: firsts[1],
            first_cell: firsts[2],
            first_face: firsts[3],
            coords: u.f64s(),
            cells: u.usizes(),
            cell_region: u.u32s(),
            faces: u.usizes(),
            face_tag: u.u32s(),
            face_cell: u.usizes(),
            regions: u.strings(),
            boundaries: u.strings(),
        }
    }

    pub fn n_cells(&self) -> usize {
        self.cell_region.len()
    }

    /// The fingerprint of the whole mesh of the runs, equal to
    /// [`Mesh::fingerprint`] of that mesh: rank 0 digests the runs' arrays
    /// in order as they arrive, one run at a time. Collective.
    pub fn fingerprint(&self, world: &SimpleCommunicator) -> String {
        let le64 = |v: &mut dyn Iterator<Item = u64>| v.flat_map(u64::to_le_bytes).collect::<Vec<u8>>();
        let arrays: [Vec<u8>; 5] = [
            le64(&mut self.coords.iter().map(|x| x.to_bits())),
            le64(&mut self.cells.iter().map(|&n| n as u64)),
            self.cell_region.iter().flat_map(|r| r.to_le_bytes()).collect(),
            le64(&mut self.faces.iter().map(|&n| n as u64)),
            self.face_tag.iter().flat_map(|t| t.to_le_bytes()).collect(),
        ];
        let mut totals = [0u64; 2];
        world.all_reduce_into(
            &[self.n_nodes() as u64, self.n_cells() as u64][..],
            &mut totals[..],
            mpi::collective::SystemOperation::sum(),
        );
        let mut text = String::new();
        if world.rank() == 0 {
            let mut h = super::Fnv::default();
            for a in &arrays {
                h.write(a);
                (1..world.size() as usize).for_each(|r| h.write(&receive_bytes(world, r)));
            }
            self.regions
                .iter()
                .chain(&self.boundaries)
                .for_each(|n| h.write(n.as_bytes()));
            text = super::fingerprint_text(self.dim, totals[0] as usize, totals[1] as usize, h.0);
        } else {
            arrays.iter().for_each(|a| send_bytes(world, 0, a));
        }
        let mut bytes = text.into_bytes();
        crate::parallel::broadcast_bytes(world, &mut bytes);
        String::from_utf8_lossy(&bytes).into_owned()
    }
    fn n_nodes(&self) -> usize {
        self.coords.len() / self.dim
    }
}

/// This rank's rows of the cells' face adjacency, for a partitioner:
/// CSR offsets and neighbours (original cell indices), rows in the order
/// of the slice's cells.
pub struct DualGraph {
    pub n_global: usize,
    pub xadj: Vec<usize>,
    pub adjncy: Vec<usize>,
}

/// Where each rank's runs start, plus the totals (the same on every rank).
struct Starts {
    nodes: Vec<usize>,
    cells: Vec<usize>,
}

impl Starts {
    fn new(s: &Slice, world: &SimpleCommunicator) -> Starts {
        let size = world.size() as usize;
        let mut all = vec![0u64; 2 * size];
        world.all_gather_into(&[s.n_nodes() as u64, s.n_cells() as u64][..], &mut all[..]);
        let prefix = |k: usize| -> Vec<usize> {
            let mut v = vec![0usize; size + 1];
            for r in 0..size {
                v[r + 1] = v[r] + all[2 * r + k] as usize;
            }
            v
        };
        Starts {
            nodes: prefix(0),
            cells: prefix(1),
        }
    }
    fn holder(starts: &[usize], i: usize) -> usize {
        holder(starts, i)
    }
}

/// The rank at which the cells sharing the face `key` (sorted nodes) meet.
fn meeting_rank(key: &[u64], size: usize) -> usize {
    let h = key.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &k| {
        (h ^ k).wrapping_mul(0x0000_0100_0000_01b3)
    });
    (h % size as u64) as usize
}

fn sorted_face(cell: &[usize], face: &[usize]) -> Vec<u64> {
    let mut key: Vec<u64> = face.iter().map(|&l| cell[l] as u64).collect();
    key.sort_unstable();
    key
}

/// The face adjacency of this rank's slice cells (collective).
pub fn dual_graph(s: &Slice, world: &SimpleCommunicator) -> DualGraph {
    let size = world.size() as usize;
    let starts = Starts::new(s, world);
    let (npc, npf) = (nodes_per_cell(s.dim), nodes_per_face(s.dim));
    let mut out = vec![Vec::new(); size];
    for c in 0..s.n_cells() {
        let cell = &s.cells[c * npc..(c + 1) * npc];
        for f in cell_faces(s.dim) {
            let key = sorted_face(cell, f);
            let to = &mut out[meeting_rank(&key, size)];
            to.extend_from_slice(&key);
            to.push((s.first_cell + c) as u64);
        }
    }
    // At the meeting rank: cells with the same face are neighbours.
    let mut by_face: HashMap<&[u64], Vec<u64>> = HashMap::new();
    let got = exchange(world, &out);
    for rec in got.iter().flat_map(|v| v.chunks(npf + 1)) {
        by_face.entry(&rec[..npf]).or_default().push(rec[npf]);
    }
    let mut pairs = vec![Vec::new(); size];
    for cells in by_face.values().filter(|c| c.len() == 2) {
        for (a, b) in [(cells[0], cells[1]), (cells[1], cells[0])] {
            pairs[Starts::holder(&starts.cells, a as usize)].extend([a, b]);
        }
    }
    let mut neighbours = vec![Vec::new(); s.n_cells()];
    for rec in exchange(world, &pairs).iter().flat_map(|v| v.chunks(2)) {
        neighbours[rec[0] as usize - s.first_cell].push(rec[1] as usize);
    }
    let mut xadj = vec![0];
    let mut adjncy = Vec::new();
    for mut n in neighbours {
        n.sort_unstable();
        adjncy.extend(n);
        xadj.push(adjncy.len());
    }
    DualGraph {
        n_global: starts.cells[size],
        xadj,
        adjncy,
    }
}

/// A cell on the wire: original index, region, nodes.
fn put_cell(to: &mut Vec<u64>, g: usize, region: u32, nodes: &[usize]) {
    to.push(g as u64);
    to.push(u64::from(region));
    to.extend(nodes.iter().map(|&n| n as u64));
}

/// Cells received, sorted by original index: (index, region, nodes).
fn take_cells(got: Vec<Vec<u64>>, npc: usize) -> Vec<(usize, u32, Vec<usize>)> {
    let mut cells: Vec<(usize, u32, Vec<usize>)> = got
        .iter()
        .flat_map(|v| v.chunks(npc + 2))
        .map(|r| (r[0] as usize, r[1] as u32, r[2..].iter().map(|&n| n as usize).collect()))
        .collect();
    cells.sort_unstable_by_key(|c| c.0);
    cells
}

/// This rank's part of the mesh of the slices, under the partition `part`
/// of this rank's slice cells (from [`dual_graph`] and a partitioner).
/// Collective.
pub fn build(s: &Slice, part: &[usize], world: &SimpleCommunicator) -> LocalMesh {
    let (size, rank) = (world.size() as usize, world.rank() as usize);
    let starts = Starts::new(s, world);
    let (d, npc) = (s.dim, nodes_per_cell(s.dim));
    // Cells to their ranks.
    let mut out = vec![Vec::new(); size];
    for c in 0..s.n_cells() {
        put_cell(
            &mut out[part[c]],
            s.first_cell + c,
            s.cell_region[c],
            &s.cells[c * npc..(c + 1) * npc],
        );
    }
    let own = take_cells(exchange(world, &out), npc);
    let (owner, node_offsets, global) = number_nodes(s, &starts, &own, world);
    // Halo cells: to the owners of their nodes.
    let mut out = vec![Vec::new(); size];
    let mut to = Vec::new();
    for (g, region, nodes) in &own {
        to.clear();
        to.extend(nodes.iter().map(|n| owner[n]).filter(|&o| o != rank));
        to.sort_unstable();
        to.dedup();
        to.iter().for_each(|&o| put_cell(&mut out[o], *g, *region, nodes));
    }
    let halo = take_cells(exchange(world, &out), npc);
    let nodes = node_data(s, &starts, &own, &halo, (&owner, &global), world);
    let mut local: Vec<usize> = nodes.keys().copied().collect();
    local.sort_unstable_by_key(|n| (nodes[n].1 != rank, nodes[n].2));
    let to_local: HashMap<usize, usize> = local.iter().enumerate().map(|(l, &n)| (n, l)).collect();
    let map_cells = |cs: &[(usize, u32, Vec<usize>)]| -> Vec<usize> {
        cs.iter().flat_map(|c| c.2.iter().map(|n| to_local[n])).collect()
    };
    let mut counts = vec![0u64; size];
    world.all_gather_into(&(own.len() as u64), &mut counts[..]);
    let mut cell_offsets = vec![0usize; size + 1];
    for r in 0..size {
        cell_offsets[r + 1] = cell_offsets[r] + counts[r] as usize;
    }
    let (faces, face_tag, face_cell) = route_faces(s, &starts, part, &own, &to_local, world);
    LocalMesh {
        dim: d,
        rank,
        size,
        n_owned_nodes: local.iter().filter(|n| nodes[n].1 == rank).count(),
        coords: local.iter().flat_map(|n| nodes[n].0.clone()).collect(),
        node_global: local.iter().map(|n| nodes[n].2).collect(),
        node_original: local.clone(),
        node_offsets,
        cells: map_cells(&own),
        cell_region: own.iter().map(|c| c.1).collect(),
        cell_original: own.iter().map(|c| c.0).collect(),
        cell_offsets,
        halo_cells: map_cells(&halo),
        halo_region: halo.iter().map(|c| c.1).collect(),
        regions: s.regions.clone(),
        faces,
        face_tag,
        face_cell,
        boundaries: s.boundaries.clone(),
    }
}

/// The owner (lowest rank among its cells) of every node of this rank's
/// cells, the first global node id of each rank, and the global id of
/// every owned node (contiguous per owner, by original index).
#[allow(clippy::type_complexity)]
fn number_nodes(
    s: &Slice,
    starts: &Starts,
    own: &[(usize, u32, Vec<usize>)],
    world: &SimpleCommunicator,
) -> (HashMap<usize, usize>, Vec<usize>, HashMap<usize, usize>) {
    let (size, rank) = (world.size() as usize, world.rank() as usize);
    let mut mine: Vec<usize> = own.iter().flat_map(|c| c.2.iter().copied()).collect();
    mine.sort_unstable();
    mine.dedup();
    let mut asked = vec![Vec::new(); size];
    mine.iter()
        .for_each(|&n| asked[Starts::holder(&starts.nodes, n)].push(n as u64));
    // At the slice holding the node: the lowest rank that asked.
    let got = exchange(world, &asked);
    let mut lowest = vec![usize::MAX; s.n_nodes()];
    for (r, ns) in got.iter().enumerate() {
        ns.iter().for_each(|&n| {
            let i = n as usize - s.first_node;
            lowest[i] = lowest[i].min(r);
        })
    }
    let replies: Vec<Vec<u64>> = got
        .iter()
        .map(|ns| ns.iter().map(|&n| lowest[n as usize - s.first_node] as u64).collect())
        .collect();
    let answers = exchange(world, &replies);
    let mut owner = HashMap::with_capacity(mine.len());
    for (r, ns) in asked.iter().enumerate() {
        for (&n, &o) in ns.iter().zip(&answers[r]) {
            owner.insert(n as usize, o as usize);
        }
    }
    let owned: Vec<usize> = mine.iter().copied().filter(|n| owner[n] == rank).collect();
    let mut counts = vec![0u64; size];
    world.all_gather_into(&(owned.len() as u64), &mut counts[..]);
    let mut offsets = vec![0usize; size + 1];
    for r in 0..size {
        offsets[r + 1] = offsets[r] + counts[r] as usize;
    }
    let global = owned.iter().enumerate().map(|(i, &n)| (n, offsets[rank] + i)).collect();
    (owner, offsets, global)
}

/// Coordinates, owner and global id of every node of this rank's cells and
/// halo cells, from the slices that hold them. Collective.
#[allow(clippy::type_complexity)]
fn node_data(
    s: &Slice,
    starts: &Starts,
    own: &[(usize, u32, Vec<usize>)],
    halo: &[(usize, u32, Vec<usize>)],
    (owner, global): (&HashMap<usize, usize>, &HashMap<usize, usize>),
    world: &SimpleCommunicator,
) -> HashMap<usize, (Vec<f64>, usize, usize)> {
    let (size, d) = (world.size() as usize, s.dim);
    let holder = |n: usize| Starts::holder(&starts.nodes, n);
    // Owners tell the holders the ids of their nodes.
    let mut ids = vec![Vec::new(); size];
    for (&n, &g) in global {
        ids[holder(n)].extend([n as u64, g as u64]);
    }
    let mut id_of = vec![(usize::MAX, usize::MAX); s.n_nodes()];
    for (r, v) in exchange(world, &ids).iter().enumerate() {
        v.chunks(2)
            .for_each(|p| id_of[p[0] as usize - s.first_node] = (r, p[1] as usize));
    }
    let mut wanted: Vec<usize> = own.iter().chain(halo).flat_map(|c| c.2.iter().copied()).collect();
    wanted.sort_unstable();
    wanted.dedup();
    let mut asked = vec![Vec::new(); size];
    wanted.iter().for_each(|&n| asked[holder(n)].push(n as u64));
    let replies: Vec<Vec<u64>> = exchange(world, &asked)
        .iter()
        .map(|ns| {
            ns.iter()
                .flat_map(|&n| {
                    let i = n as usize - s.first_node;
                    let (o, g) = id_of[i];
                    s.coords[i * d..(i + 1) * d]
                        .iter()
                        .map(|x| x.to_bits())
                        .chain([o as u64, g as u64])
                })
                .collect()
        })
        .collect();
    let answers = exchange(world, &replies);
    let mut out = HashMap::with_capacity(wanted.len());
    for (r, ns) in asked.iter().enumerate() {
        for (&n, rec) in ns.iter().zip(answers[r].chunks(d + 2)) {
            let x = rec[..d].iter().map(|&b| f64::from_bits(b)).collect();
            out.insert(n as usize, (x, rec[d] as usize, rec[d + 1] as usize));
        }
    }
    debug_assert!(out.iter().all(|(n, v)| owner.get(n).map_or(true, |&o| o == v.1)));
    out
}

/// The tagged faces of this rank's cells, in original order: nodes (local),
/// tags and local cells. A face goes to the holder of its cell's slice,
/// which knows the cell's rank, and on to that rank.
fn route_faces(
    s: &Slice,
    starts: &Starts,
    part: &[usize],
    own: &[(usize, u32, Vec<usize>)],
    to_local: &HashMap<usize, usize>,
    world: &SimpleCommunicator,
) -> (Vec<usize>, Vec<u32>, Vec<usize>) {
    let size = world.size() as usize;
    let npf = nodes_per_face(s.dim);
    let mut out = vec![Vec::new(); size];
    for f in 0..s.face_tag.len() {
        let to = &mut out[Starts::holder(&starts.cells, s.face_cell[f])];
        to.extend([
            (s.first_face + f) as u64,
            u64::from(s.face_tag[f]),
            s.face_cell[f] as u64,
        ]);
        to.extend(s.faces[f * npf..(f + 1) * npf].iter().map(|&n| n as u64));
    }
    let mut out2 = vec![Vec::new(); size];
    for rec in exchange(world, &out).iter().flat_map(|v| v.chunks(npf + 3)) {
        out2[part[rec[2] as usize - s.first_cell]].extend_from_slice(rec);
    }
    let mut got: Vec<Vec<u64>> = exchange(world, &out2)
        .iter()
        .flat_map(|v| v.chunks(npf + 3).map(<[u64]>::to_vec))
        .collect();
    got.sort_unstable_by_key(|r| r[0]);
    let cell_local: HashMap<usize, usize> = own.iter().enumerate().map(|(l, c)| (c.0, l)).collect();
    let faces = got
        .iter()
        .flat_map(|r| r[3..].iter().map(|&n| to_local[&(n as usize)]))
        .collect();
    let face_tag = got.iter().map(|r| r[1] as u32).collect();
    let face_cell = got.iter().map(|r| cell_local[&(r[2] as usize)]).collect();
    (faces, face_tag, face_cell)
}
