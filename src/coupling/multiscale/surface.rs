//! Γ's data at rank 0 for the growth law, gathered from the distributed
//! mesh in two rounds (the faces; then, for the nodes and faces rank 0
//! names, what each rank knows of them), and the bytes that took.

use super::*;
use crate::parallel::{broadcast_bytes, gather_bytes, Pack, Unpack};
use crate::physics::growth::surface::{Answers, Faces, OwnedData};

/// The surface (on rank 0), its node count and the bytes rank 0 received
/// and sent for it (on every rank).
pub(super) struct Gathered {
    pub surface: Option<Surface>,
    pub nodes: usize,
    pub bytes_received: usize,
    pub bytes_broadcast: usize,
}

/// Γ and Γ_g of the part `local` (collective), with the nodal data `owned`
/// (by owned node) when given.
pub(super) fn gather_surface(
    local: &LocalMesh,
    tags: &GrowthTags,
    is_biofilm: &[bool],
    owned: Option<&OwnedData>,
    world: &SimpleCommunicator,
) -> Gathered {
    let mine = Faces::of(local, tags);
    let mut p = Pack::default();
    p.usizes(&mine.nodes);
    p.u32s(&mine.tag);
    let faces = gather_bytes(world, &p.0).map(|parts| {
        let received = parts.iter().map(Vec::len).sum::<usize>();
        let joined = Faces::join(
            parts
                .iter()
                .map(|b| {
                    let mut u = Unpack::new(b);
                    Faces {
                        nodes: u.usizes(),
                        tag: u.u32s(),
                    }
                })
                .collect(),
        );
        (joined, received)
    });
    // Round two: the surface's nodes and face keys, to every rank.
    let mut question = Pack::default();
    if let Some((f, _)) = &faces {
        let (nodes, keys) = f.skeleton();
        question.usizes(&nodes);
        question.usizes(&keys.iter().flatten().copied().collect::<Vec<usize>>());
    }
    broadcast_bytes(world, &mut question.0);
    let mut u = Unpack::new(&question.0);
    let nodes = u.usizes();
    let keys: Vec<[usize; 4]> = u.usizes().chunks(4).map(|k| k.try_into().expect("four ids")).collect();
    let answers = Answers::of(local, tags, is_biofilm, (&nodes, &keys), owned);
    let parts = gather_bytes(world, &pack_answers(&answers));
    let mut out = Gathered {
        surface: None,
        nodes: nodes.len(),
        bytes_received: 0,
        bytes_broadcast: question.0.len(),
    };
    let mut received = 0u64;
    if let (Some((faces, first)), Some(parts)) = (faces, parts) {
        received = (first + parts.iter().map(Vec::len).sum::<usize>()) as u64;
        let all = Answers::join(parts.iter().map(|b| unpack_answers(b)).collect());
        out.surface = Some(Surface::assemble(local.dim, &faces, &all, owned.is_some()));
    }
    world.process_at_rank(0).broadcast_into(&mut received);
    out.bytes_received = received as usize;
    out
}

fn pack_answers(a: &Answers) -> Vec<u8> {
    let mut p = Pack::default();
    p.usizes(&a.cell_face);
    p.usizes(&a.cell);
    p.f64s(&a.centroid);
    p.usizes(&a.flag_node);
    p.u32s(&a.flags);
    p.usizes(&a.node);
    p.f64s(&a.values);
    p.0
}

fn unpack_answers(bytes: &[u8]) -> Answers {
    let mut u = Unpack::new(bytes);
    Answers {
        cell_face: u.usizes(),
        cell: u.usizes(),
        centroid: u.f64s(),
        flag_node: u.usizes(),
        flags: u.u32s(),
        node: u.usizes(),
        values: u.f64s(),
    }
}
