//! Small MPI helpers shared by the layers above.

use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

use crate::error::{Error, ErrorKind};

/// Each rank's count `n` on every rank, and the displacements of a
/// gather of those counts (exclusive prefix sums).
pub fn gathered_counts(comm: &SimpleCommunicator, n: usize) -> (Vec<i32>, Vec<i32>) {
    let mut counts = vec![0i32; comm.size() as usize];
    comm.all_gather_into(&(n as i32), &mut counts[..]);
    let displs = counts
        .iter()
        .scan(0, |acc, &c| {
            let d = *acc;
            *acc += c;
            Some(d)
        })
        .collect();
    (counts, displs)
}

/// Largest message sent at once: MPI counts are 32-bit.
const CHUNK: usize = 1 << 30;

/// Send `bytes` to rank `to` (any length: long messages go in chunks).
pub fn send_bytes(comm: &SimpleCommunicator, to: usize, bytes: &[u8]) {
    let peer = comm.process_at_rank(to as i32);
    peer.send(&(bytes.len() as u64));
    for chunk in bytes.chunks(CHUNK) {
        peer.send(chunk);
    }
}

/// Receive what [`send_bytes`] sent from rank `from`.
pub fn receive_bytes(comm: &SimpleCommunicator, from: usize) -> Vec<u8> {
    let peer = comm.process_at_rank(from as i32);
    let (len, _) = peer.receive::<u64>();
    let mut bytes = Vec::with_capacity(len as usize);
    while bytes.len() < len as usize {
        let (chunk, _) = peer.receive_vec::<u8>();
        bytes.extend_from_slice(&chunk);
    }
    bytes
}

/// Rank 0's `bytes` on every rank.
pub fn broadcast_bytes(comm: &SimpleCommunicator, bytes: &mut Vec<u8>) {
    let root = comm.process_at_rank(0);
    let mut len = bytes.len() as u64;
    root.broadcast_into(&mut len);
    bytes.resize(len as usize, 0);
    for chunk in bytes.chunks_mut(CHUNK) {
        root.broadcast_into(chunk);
    }
}

/// Every rank's `bytes` at rank 0 (`Some`, in rank order; `None`
/// elsewhere). For small gathers: one message of at most 2^31 bytes per rank.
pub fn gather_bytes(comm: &SimpleCommunicator, bytes: &[u8]) -> Option<Vec<Vec<u8>>> {
    let root = comm.process_at_rank(0);
    let n = i32::try_from(bytes.len()).expect("a gather of less than 2 GiB per rank");
    if comm.rank() != 0 {
        root.gather_into(&n);
        root.gather_varcount_into(bytes);
        return None;
    }
    let mut counts = vec![0i32; comm.size() as usize];
    root.gather_into_root(&n, &mut counts[..]);
    let displs: Vec<i32> = counts
        .iter()
        .scan(0, |acc, &c| {
            let d = *acc;
            *acc += c;
            Some(d)
        })
        .collect();
    let mut all = vec![0u8; counts.iter().sum::<i32>() as usize];
    {
        let mut partition = mpi::datatype::PartitionMut::new(&mut all[..], &counts[..], &displs[..]);
        root.gather_varcount_into_root(bytes, &mut partition);
    }
    Some(
        counts
            .iter()
            .zip(&displs)
            .map(|(&c, &d)| all[d as usize..(d + c) as usize].to_vec())
            .collect(),
    )
}

/// Rank 0's outcome on every rank: `Ok` or rank 0's error, with its kind
/// and message. For work that only rank 0 does (reading the mesh), so
/// that every rank stops the same way on bad input.
pub fn root_outcome(comm: &SimpleCommunicator, mine: Result<(), Error>) -> Result<(), Error> {
    let mut wire = match &mine {
        Ok(()) => vec![0u8],
        Err(Error(msg, kind)) => {
            let code = match kind {
                ErrorKind::Input => 1u8,
                ErrorKind::Runtime => 2,
                ErrorKind::Interrupted => 3,
                ErrorKind::Internal => 4,
            };
            std::iter::once(code).chain(msg.bytes()).collect()
        }
    };
    broadcast_bytes(comm, &mut wire);
    let kind = match wire[0] {
        0 => return Ok(()),
        1 => ErrorKind::Input,
        2 => ErrorKind::Runtime,
        4 => ErrorKind::Internal,
        _ => ErrorKind::Interrupted,
    };
    Err(Error(String::from_utf8_lossy(&wire[1..]).into_owned(), kind))
}

/// All-to-all of variable-length lists: `outgoing[r]` goes to rank `r`;
/// returns what each rank sent here. Lists too long for MPI's 32-bit
/// counts go in several rounds.
pub fn exchange(comm: &SimpleCommunicator, outgoing: &[Vec<u64>]) -> Vec<Vec<u64>> {
    // Per round at most this many words from each rank to each: every
    // count and displacement of a round fits in an i32.
    exchange_in_rounds(comm, outgoing, i32::MAX as usize / comm.size().max(1) as usize)
}

/// [`exchange`] in rounds of at most `round` words from each rank to each.
pub fn exchange_in_rounds(comm: &SimpleCommunicator, outgoing: &[Vec<u64>], round: usize) -> Vec<Vec<u64>> {
    let size = comm.size() as usize;
    let round = round.max(1);
    let longest = outgoing.iter().map(Vec::len).max().unwrap_or(0);
    let mut rounds = 0u64;
    comm.all_reduce_into(
        &(longest.div_ceil(round) as u64),
        &mut rounds,
        mpi::collective::SystemOperation::max(),
    );
    if rounds <= 1 {
        return exchange_once(comm, outgoing);
    }
    let mut got = vec![Vec::new(); size];
    for k in 0..rounds as usize {
        let part: Vec<Vec<u64>> = outgoing
            .iter()
            .map(|v| v[(k * round).min(v.len())..((k + 1) * round).min(v.len())].to_vec())
            .collect();
        for (g, p) in got.iter_mut().zip(exchange_once(comm, &part)) {
            g.extend(p);
        }
    }
    got
}

/// One all-to-all whose counts fit MPI's.
fn exchange_once(comm: &SimpleCommunicator, outgoing: &[Vec<u64>]) -> Vec<Vec<u64>> {
    let size = comm.size() as usize;
    let send_counts: Vec<i32> = outgoing.iter().map(|v| v.len() as i32).collect();
    let mut recv_counts = vec![0i32; size];
    comm.all_to_all_into(&send_counts[..], &mut recv_counts[..]);
    let displs = |counts: &[i32]| -> Vec<i32> {
        counts
            .iter()
            .scan(0, |acc, &c| {
                let d = *acc;
                *acc += c;
                Some(d)
            })
            .collect()
    };
    let (send_displs, recv_displs) = (displs(&send_counts), displs(&recv_counts));
    let flat: Vec<u64> = outgoing.concat();
    let mut received = vec![0u64; recv_counts.iter().sum::<i32>() as usize];
    {
        let send = mpi::datatype::Partition::new(&flat[..], &send_counts[..], &send_displs[..]);
        let mut recv = mpi::datatype::PartitionMut::new(&mut received[..], &recv_counts[..], &recv_displs[..]);
        comm.all_to_all_varcount_into(&send, &mut recv);
    }
    (0..size)
        .map(|r| {
            let start = recv_displs[r] as usize;
            received[start..start + recv_counts[r] as usize].to_vec()
        })
        .collect()
}

/// Values packed into bytes for one message, read back by [`Unpack`] in
/// the same order (native byte order: both ends run the same binary).
#[derive(Default)]
pub struct Pack(pub Vec<u8>);

impl Pack {
    pub fn usize(&mut self, v: usize) {
        self.0.extend_from_slice(&(v as u64).to_ne_bytes());
    }
    pub fn usizes(&mut self, v: &[usize]) {
        self.usize(v.len());
        v.iter()
            .for_each(|&x| self.0.extend_from_slice(&(x as u64).to_ne_bytes()));
    }
    pub fn u32s(&mut self, v: &[u32]) {
        self.usize(v.len());
        v.iter().for_each(|x| self.0.extend_from_slice(&x.to_ne_bytes()));
    }
    pub fn f64s(&mut self, v: &[f64]) {
        self.usize(v.len());
        v.iter().for_each(|x| self.0.extend_from_slice(&x.to_ne_bytes()));
    }
    pub fn strings(&mut self, v: &[String]) {
        self.usize(v.len());
        for s in v {
            self.usize(s.len());
            self.0.extend_from_slice(s.as_bytes());
        }
    }
}

/// Reads what a [`Pack`] wrote.
pub struct Unpack<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Unpack<'a> {
    pub fn new(bytes: &'a [u8]) -> Self {
        Unpack { bytes, at: 0 }
    }
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let out = self.bytes[self.at..self.at + N].try_into().expect("N bytes");
        self.at += N;
        out
    }
    pub fn usize(&mut self) -> usize {
        u64::from_ne_bytes(self.take()) as usize
    }
    pub fn usizes(&mut self) -> Vec<usize> {
        let n = self.usize();
        (0..n).map(|_| self.usize()).collect()
    }
    pub fn u32s(&mut self) -> Vec<u32> {
        let n = self.usize();
        (0..n).map(|_| u32::from_ne_bytes(self.take())).collect()
    }
    pub fn f64s(&mut self) -> Vec<f64> {
        let n = self.usize();
        (0..n).map(|_| f64::from_ne_bytes(self.take())).collect()
    }
    pub fn strings(&mut self) -> Vec<String> {
        let n = self.usize();
        (0..n)
            .map(|_| {
                let len = self.usize();
                let s = String::from_utf8_lossy(&self.bytes[self.at..self.at + len]).into_owned();
                self.at += len;
                s
            })
            .collect()
    }
}

/// The error of the lowest rank that has one, on every rank (`Ok` when no
/// rank has): for work in which each rank checks its own share.
pub fn first_error(comm: &SimpleCommunicator, mine: Result<(), Error>) -> Result<(), Error> {
    let mut failed = vec![0u8; comm.size() as usize];
    comm.all_gather_into(&u8::from(mine.is_err()), &mut failed[..]);
    let Some(first) = failed.iter().position(|&f| f != 0) else {
        return Ok(());
    };
    let mut wire = match &mine {
        Err(Error(msg, _)) if comm.rank() as usize == first => msg.clone().into_bytes(),
        _ => Vec::new(),
    };
    let root = comm.process_at_rank(first as i32);
    let mut len = wire.len() as u64;
    root.broadcast_into(&mut len);
    wire.resize(len as usize, 0);
    root.broadcast_into(&mut wire[..]);
    Err(Error::input(String::from_utf8_lossy(&wire).into_owned()))
}
