//! A multi-field system matrix assembled straight into its blocks.
//!
//! PCFIELDSPLIT takes each split's matrix from the operator with
//! `MatCreateSubMatrix`. From one AIJ matrix that is a copy: the split's
//! diagonal block, and for the multiplicative composition its rows too. From
//! a MATNEST whose blocks are the splits it is the block itself. A
//! [`BlockMatrix`] holds one AIJ matrix per pair of fields and nests them by
//! groups of fields (the top-level splits): a group of one field is its
//! block, a group of several fields is a nest of theirs, so that a split
//! that is a field split itself finds its blocks the same way.

use super::{chk, raw_comm, sys, GhostedVector, Int, Matrix, PetscError, Vector};
use crate::fem::sparsity::Preallocation;
use crate::fem::DofLayout;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

/// Where the global dofs of a field-blocked numbering live: each rank owns
/// a contiguous range ordered `[field 0, field 1, ...]`, as [`DofLayout`]
/// numbers them. Maps a global dof to its field and its index in that
/// field's own numbering (the field's dofs of all ranks, rank by rank).
#[derive(Debug, Clone)]
pub struct FieldNumbering {
    /// First global dof of each rank, and the total at the end.
    rank_starts: Vec<Int>,
    /// Per rank and field: the rank's dofs of the field, and the index of
    /// the first of them in the field's numbering.
    counts: Vec<Vec<Int>>,
    offsets: Vec<Vec<Int>>,
    rank: usize,
}

impl FieldNumbering {
    /// Gathered from every rank's layout (collective; O(ranks × fields)).
    pub fn gather(comm: &SimpleCommunicator, layout: &DofLayout) -> FieldNumbering {
        let (size, nf) = (comm.size() as usize, layout.fields.len());
        let mine: Vec<Int> = layout.fields.iter().map(|f| f.owned_len as Int).collect();
        let mut all = vec![0 as Int; size * nf];
        comm.all_gather_into(&mine[..], &mut all[..]);
        let counts: Vec<Vec<Int>> = all.chunks(nf.max(1)).map(<[Int]>::to_vec).collect();
        let mut rank_starts = vec![0 as Int; size + 1];
        let mut offsets = vec![vec![0 as Int; nf]; size];
        let mut field_total = vec![0 as Int; nf];
        for r in 0..size {
            rank_starts[r + 1] = rank_starts[r] + counts[r].iter().sum::<Int>();
            offsets[r].copy_from_slice(&field_total);
            for (total, count) in field_total.iter_mut().zip(&counts[r]) {
                *total += count;
            }
        }
        FieldNumbering {
            rank_starts,
            counts,
            offsets,
            rank: comm.rank() as usize,
        }
    }

    fn n_fields(&self) -> usize {
        self.counts.first().map_or(0, Vec::len)
    }

    /// The field of global dof `g` and its index in the field's numbering;
    /// None for a negative (dropped) index.
    #[inline]
    fn route(&self, g: Int) -> Option<(usize, Int)> {
        if g < 0 || g >= *self.rank_starts.last()? {
            return None;
        }
        let r = self.rank_starts.partition_point(|&s| s <= g) - 1;
        let mut local = g - self.rank_starts[r];
        for (f, &count) in self.counts[r].iter().enumerate() {
            if local < count {
                return Some((f, self.offsets[r][f] + local));
            }
            local -= count;
        }
        None
    }

    /// This rank's dofs of field `f`, and the first of them in the global numbering.
    fn owned(&self, f: usize) -> (Int, Int) {
        let r = self.rank;
        let before: Int = self.counts[r][..f].iter().sum();
        (self.counts[r][f], self.rank_starts[r] + before)
    }
}

/// Global dofs of one add, sorted into fields: per field the positions in
/// the caller's list and the indices in the field's numbering.
#[derive(Default)]
struct Routed {
    positions: Vec<Vec<usize>>,
    indices: Vec<Vec<Int>>,
}

impl Routed {
    /// `dofs` of `nf` fields sorted by `route` (None: dropped).
    fn fill(&mut self, nf: usize, dofs: &[Int], route: impl Fn(Int) -> Option<(usize, Int)>) {
        self.positions.resize_with(nf, Vec::new);
        self.indices.resize_with(nf, Vec::new);
        self.positions.iter_mut().for_each(Vec::clear);
        self.indices.iter_mut().for_each(Vec::clear);
        for (i, &g) in dofs.iter().enumerate() {
            if let Some((f, k)) = route(g) {
                self.positions[f].push(i);
                self.indices[f].push(k);
            }
        }
    }
}

/// The fields' blocks, nested by groups of fields into one MATNEST.
pub struct BlockMatrix {
    /// The top-level nest (one block row and column per group).
    top: Matrix,
    /// One AIJ matrix per field pair, row-major by field.
    blocks: Vec<Matrix>,
    /// The nests of groups of several fields (kept for their handles).
    _nests: Vec<Matrix>,
    numbering: FieldNumbering,
    nonzeros: usize,
    /// Constrained global dofs among this rank's local ones (sorted): their
    /// rows and columns are dropped while adding, and the owned ones get a
    /// unit diagonal when assembled.
    constrained: Vec<Int>,
    owned_constrained: Vec<(usize, Int)>,
    rows: Routed,
    cols: Routed,
    values: Vec<f64>,
}

impl BlockMatrix {
    /// Blocks preallocated by `blocks` (per field pair `f * F + g`, rows of
    /// `f`), with block sizes `ncomp` per field, nested by `groups` (each a
    /// run of consecutive fields; together all of them in order). The
    /// diagonal block of a field with `amg[f]` is a MATHYPRE: BoomerAMG
    /// then works on it as it is, instead of on a copy.
    pub fn new(
        comm: &SimpleCommunicator,
        numbering: FieldNumbering,
        blocks: &[Preallocation],
        (ncomp, amg): (&[usize], &[bool]),
        groups: &[Vec<usize>],
    ) -> Result<BlockMatrix, PetscError> {
        let nf = numbering.n_fields();
        let grouped: Vec<usize> = groups.iter().flatten().copied().collect();
        let per_field = ncomp.len() == nf && amg.len() == nf;
        if grouped != (0..nf).collect::<Vec<_>>() || blocks.len() != nf * nf || !per_field {
            return Err(PetscError::other(format!(
                "block matrix: groups {groups:?} must list the {nf} fields in order, once each, with their blocks"
            )));
        }
        let mut aij = Vec::with_capacity(nf * nf);
        for f in 0..nf {
            for g in 0..nf {
                let p = &blocks[f * nf + g];
                let (m, n) = (numbering.owned(f).0 as usize, numbering.owned(g).0 as usize);
                let hypre = f == g && amg[f];
                aij.push(Matrix::preallocated(
                    comm,
                    (m, n),
                    Some((ncomp[f], ncomp[g])),
                    hypre,
                    &p.diag,
                    &p.offdiag,
                )?);
            }
        }
        let (mut nests, mut top_entries) = (Vec::new(), Vec::new());
        for rows in groups {
            for cols in groups {
                if let ([f], [g]) = (&rows[..], &cols[..]) {
                    top_entries.push(aij[f * nf + g].raw);
                    continue;
                }
                let entries: Vec<sys::Mat> = rows
                    .iter()
                    .flat_map(|&f| cols.iter().map(move |&g| f * nf + g))
                    .map(|k| aij[k].raw)
                    .collect();
                let nest = Matrix::nest(comm, None, (rows.len(), cols.len()), &entries)?;
                top_entries.push(nest.raw);
                nests.push(nest);
            }
        }
        let group_sets: Vec<(Int, Int)> = groups
            .iter()
            .map(|group| {
                let len = group.iter().map(|&f| numbering.owned(f).0).sum();
                (len, numbering.owned(group[0]).1)
            })
            .collect();
        let top = Matrix::nest(comm, Some(&group_sets), (groups.len(), groups.len()), &top_entries)?;
        Ok(BlockMatrix {
            top,
            blocks: aij,
            _nests: nests,
            numbering,
            nonzeros: blocks
                .iter()
                .flat_map(|p| p.diag.iter().chain(&p.offdiag))
                .map(|&n| n as usize)
                .sum(),
            constrained: Vec::new(),
            owned_constrained: Vec::new(),
            rows: Routed::default(),
            cols: Routed::default(),
            values: Vec::new(),
        })
    }

    /// The constrained dofs: `owned_rows` (global) of this rank, whose
    /// ghost copies `layout` names on the other ranks (collective).
    pub fn constrain(
        &mut self,
        comm: &SimpleCommunicator,
        layout: &DofLayout,
        owned_rows: &[Int],
    ) -> Result<(), PetscError> {
        let mut marker = GhostedVector::new(comm, layout.n_owned, &layout.ghosts)?;
        let start = layout.rank_start as Int;
        marker.vector_mut().write(|v| {
            v.fill(0.0);
            for &r in owned_rows {
                v[(r - start) as usize] = 1.0;
            }
        })?;
        marker.update_ghosts()?;
        let mut local = Vec::new();
        marker.read_local_into(&mut local)?;
        let global = |i: usize| {
            if i < layout.n_owned {
                start + i as Int
            } else {
                layout.ghosts[i - layout.n_owned]
            }
        };
        self.constrained = (0..local.len()).filter(|&i| local[i] != 0.0).map(global).collect();
        self.constrained.sort_unstable();
        self.owned_constrained = owned_rows.iter().filter_map(|&r| self.numbering.route(r)).collect();
        Ok(())
    }

    /// Add a dense block `values` (row-major, rows × cols) with global
    /// indices; negative indices and constrained dofs are dropped.
    pub fn add_values(&mut self, rows: &[Int], cols: &[Int], values: &[f64]) -> Result<(), PetscError> {
        let (numbering, nf, constrained) = (&self.numbering, self.numbering.n_fields(), &self.constrained);
        let route = |g: Int| numbering.route(g).filter(|_| constrained.binary_search(&g).is_err());
        self.rows.fill(nf, rows, route);
        self.cols.fill(nf, cols, route);
        self.scatter(cols.len(), values)
    }

    /// Put entries (rows × cols) in the pattern, constrained dofs included;
    /// `zeros` holds rows × cols zeros.
    pub fn insert_pattern(&mut self, rows: &[Int], cols: &[Int], zeros: &[f64]) -> Result<(), PetscError> {
        let (numbering, nf) = (&self.numbering, self.numbering.n_fields());
        self.rows.fill(nf, rows, |g| numbering.route(g));
        self.cols.fill(nf, cols, |g| numbering.route(g));
        self.scatter(cols.len(), zeros)
    }

    /// Add the routed rows × cols of `values` (row length `n_cols`) to their blocks.
    fn scatter(&mut self, n_cols: usize, values: &[f64]) -> Result<(), PetscError> {
        let nf = self.numbering.n_fields();
        for f in 0..nf {
            let (row_pos, row_idx) = (&self.rows.positions[f], &self.rows.indices[f]);
            if row_pos.is_empty() {
                continue;
            }
            for g in 0..nf {
                let (col_pos, col_idx) = (&self.cols.positions[g], &self.cols.indices[g]);
                if col_pos.is_empty() {
                    continue;
                }
                self.values.clear();
                for &i in row_pos {
                    let row = &values[i * n_cols..(i + 1) * n_cols];
                    self.values.extend(col_pos.iter().map(|&j| row[j]));
                }
                self.blocks[f * nf + g].add_values(row_idx, col_idx, &self.values)?;
            }
        }
        Ok(())
    }

    /// Unit diagonals on the owned constrained rows, then assemble every block.
    pub fn assemble(&mut self) -> Result<(), PetscError> {
        let nf = self.numbering.n_fields();
        for &(f, k) in &self.owned_constrained {
            self.blocks[f * nf + f].add_values(&[k], &[k], &[1.0])?;
        }
        self.top.assemble()
    }

    #[track_caller]
    pub fn zero_entries(&mut self) -> Result<(), PetscError> {
        self.blocks.iter_mut().try_for_each(Matrix::zero_entries)
    }

    /// The nest, as PETSc sees it (operator of a KSP, Jacobian of a SNES).
    pub fn matrix(&self) -> &Matrix {
        &self.top
    }

    /// Nonzeros allocated in the blocks on this rank (as preallocated).
    pub fn nonzeros(&self) -> Result<f64, PetscError> {
        Ok(self.nonzeros as f64)
    }
}

/// The Jacobian of a multi-field system: one AIJ matrix, or its blocks
/// (see [`Options::uses_block_matrix`](super::Options::uses_block_matrix)).
pub enum SystemMatrix {
    Aij(Matrix),
    Blocks(Box<BlockMatrix>),
}

impl SystemMatrix {
    /// The matrix PETSc solves with.
    pub fn matrix(&self) -> &Matrix {
        match self {
            SystemMatrix::Aij(m) => m,
            SystemMatrix::Blocks(b) => b.matrix(),
        }
    }

    /// Add a dense block (row-major) at global indices; negative indices are
    /// dropped (and, with blocks, the constrained dofs).
    #[inline]
    pub fn add_values(&mut self, rows: &[Int], cols: &[Int], values: &[f64]) -> Result<(), PetscError> {
        match self {
            SystemMatrix::Aij(m) => m.add_values(rows, cols, values),
            SystemMatrix::Blocks(b) => b.add_values(rows, cols, values),
        }
    }

    /// Put rows × cols in the nonzero pattern (`zeros`: rows × cols zeros).
    pub fn insert_pattern(&mut self, rows: &[Int], cols: &[Int], zeros: &[f64]) -> Result<(), PetscError> {
        match self {
            SystemMatrix::Aij(m) => m.add_values(rows, cols, zeros),
            SystemMatrix::Blocks(b) => b.insert_pattern(rows, cols, zeros),
        }
    }

    pub fn zero_entries(&mut self) -> Result<(), PetscError> {
        match self {
            SystemMatrix::Aij(m) => m.zero_entries(),
            SystemMatrix::Blocks(b) => b.zero_entries(),
        }
    }

    /// Assemble, with identity rows and columns for the constrained dofs
    /// (`rows`, owned; the blocks know theirs from [`BlockMatrix::constrain`]).
    pub fn assemble_constrained(&mut self, rows: &[Int], comm: &SimpleCommunicator) -> Result<(), PetscError> {
        match self {
            SystemMatrix::Aij(m) => {
                m.assemble()?;
                let n = m.local_rows()?;
                let (zero, mut b) = (Vector::new(comm, n)?, Vector::new(comm, n)?);
                m.zero_rows_columns(rows, 1.0, &zero, &mut b)
            }
            SystemMatrix::Blocks(b) => b.assemble(),
        }
    }

    /// Assemble as added (the pattern's first assembly).
    pub fn assemble(&mut self) -> Result<(), PetscError> {
        match self {
            SystemMatrix::Aij(m) => m.assemble(),
            SystemMatrix::Blocks(b) => b.assemble(),
        }
    }

    /// y = A x
    pub fn mult(&self, x: &Vector, y: &mut Vector) -> Result<(), PetscError> {
        self.matrix().mult(x, y)
    }

    /// The PETSc type of the operator: "aij" or "nest".
    pub fn kind(&self) -> &'static str {
        match self {
            SystemMatrix::Aij(_) => "aij",
            SystemMatrix::Blocks(_) => "nest",
        }
    }

    /// Nonzeros allocated on this rank.
    pub fn nonzeros(&self) -> Result<f64, PetscError> {
        match self {
            SystemMatrix::Aij(m) => m.nonzeros(),
            SystemMatrix::Blocks(b) => b.nonzeros(),
        }
    }
}

impl Matrix {
    /// A MATNEST of `shape` (block rows, block cols) with `entries`
    /// row-major. `row_sets`: per block row, this rank's (count, first
    /// global index) of a contiguous index set (the same for the columns);
    /// without them each block's rows follow the previous ones on every rank.
    fn nest(
        comm: &SimpleCommunicator,
        row_sets: Option<&[(Int, Int)]>,
        shape: (usize, usize),
        entries: &[sys::Mat],
    ) -> Result<Matrix, PetscError> {
        let mut sets: Vec<sys::IS> = Vec::new();
        for &(n, first) in row_sets.unwrap_or(&[]) {
            let mut is: sys::IS = std::ptr::null_mut();
            chk(unsafe { sys::ISCreateStride(raw_comm(comm), n, first, 1, &mut is) })?;
            sets.push(is);
        }
        let ptr = if sets.is_empty() {
            std::ptr::null()
        } else {
            sets.as_ptr()
        };
        let mut raw: sys::Mat = std::ptr::null_mut();
        let made = chk(unsafe {
            sys::MatCreateNest(
                raw_comm(comm),
                shape.0 as Int,
                ptr,
                shape.1 as Int,
                ptr,
                entries.as_ptr(),
                &mut raw,
            )
        });
        for is in &mut sets {
            unsafe { sys::ISDestroy(is) };
        }
        made?;
        let m = Matrix { raw };
        // Work vectors of the solvers are plain vectors, as the state is.
        chk(unsafe { sys::MatNestSetVecType(m.raw, c"standard".as_ptr()) })?;
        Ok(m)
    }

    /// Owned rows (local size).
    pub(crate) fn local_rows(&self) -> Result<usize, PetscError> {
        let (mut m, mut n): (Int, Int) = (0, 0);
        chk(unsafe { sys::MatGetLocalSize(self.raw, &mut m, &mut n) })?;
        Ok(m as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two ranks, three fields: rank 0 owns 6 + 6 + 2 dofs, rank 1 3 + 3 + 1.
    fn two_ranks(rank: usize) -> FieldNumbering {
        FieldNumbering {
            rank_starts: vec![0, 14, 21],
            counts: vec![vec![6, 6, 2], vec![3, 3, 1]],
            offsets: vec![vec![0, 0, 0], vec![6, 6, 2]],
            rank,
        }
    }

    #[test]
    fn a_global_dof_goes_to_its_field_and_its_place_in_the_field() {
        let n = two_ranks(1);
        let expected = [
            (0, Some((0, 0))),
            (5, Some((0, 5))),
            (6, Some((1, 0))),
            (12, Some((2, 0))),
            (13, Some((2, 1))),
            (14, Some((0, 6))),
            (17, Some((1, 6))),
            (20, Some((2, 2))),
            (21, None),
            (-1, None),
        ];
        for (g, want) in expected {
            assert_eq!(n.route(g), want, "global dof {g}");
        }
        // Rank 1's pressure dof is global dof 20.
        assert_eq!(n.owned(2), (1, 20));
        assert_eq!(two_ranks(0).owned(1), (6, 6));
    }

    #[test]
    fn an_add_keeps_each_fields_positions_and_drops_the_constrained() {
        let n = two_ranks(0);
        let mut routed = Routed::default();
        routed.fill(3, &[14, 7, -1, 20, 3], |g| n.route(g).filter(|_| g != 3));
        assert_eq!(routed.positions, vec![vec![0], vec![1], vec![3]]);
        assert_eq!(routed.indices, vec![vec![6], vec![1], vec![2]]);
    }
}
