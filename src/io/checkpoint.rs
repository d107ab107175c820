//! Checkpoints: everything a run needs to continue exactly, in one HDF5
//! file.
//!
//! A checkpoint is a [`Record`]: named real, integer and text arrays, the
//! problem kind that wrote it and the fingerprints of its case and mesh. It
//! is written under a temporary name and renamed when complete, so a run
//! killed while writing leaves the previous checkpoint intact: by rank 0
//! (which holds every array whole), or, for a record with node rows, by
//! rank 0 for everything else and by every rank for its rows of the node
//! arrays (parallel HDF5). The file's first bytes hold a digest of the
//! rest; every dataset rank 0 writes carries a Fletcher-32 checksum and
//! the file's metadata its own (the rows written in parallel have only the
//! digest), so a damaged file is refused, never read as data. Reading checks that the file is complete and was written
//! by the same case and mesh.

use super::hdf5::{H5Error, H5File};
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Bump when the layout changes: older files are refused by name.
const FORMAT: i64 = 2;
/// The format of a checkpoint with node arrays written by rows.
const FORMAT_ROWS: i64 = 3;

/// The case and the mesh a checkpoint was written with.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Fingerprint {
    /// `key = value` lines of the solution-relevant case values.
    pub case: String,
    /// The mesh as built (size and digest).
    pub mesh: String,
}

/// A checkpoint's contents.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Record {
    /// The problem kind that wrote it.
    pub kind: String,
    pub fingerprint: Fingerprint,
    /// Real arrays: (columns, row-major values).
    pub reals: BTreeMap<String, (usize, Vec<f64>)>,
    pub ints: BTreeMap<String, Vec<i64>>,
    pub texts: BTreeMap<String, String>,
    /// Node arrays each rank writes by rows (this rank's rows), and which
    /// rows they are; read back as whole arrays in `reals`.
    pub node_reals: BTreeMap<String, (usize, Vec<f64>)>,
    pub node_rows: Option<NodeRows>,
}

/// The rows of node arrays a rank writes: the mesh ids (as built) of its
/// owned nodes, from row `at` of `total`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NodeRows {
    pub total: usize,
    pub at: usize,
    pub ids: Vec<usize>,
}

impl NodeRows {
    /// The owned nodes of `local`, at their global ids.
    pub fn of(local: &crate::mesh::LocalMesh) -> NodeRows {
        NodeRows {
            total: local.n_global_nodes(),
            at: local.node_offsets[local.rank],
            ids: local.node_original[..local.n_owned_nodes].to_vec(),
        }
    }
}

impl Record {
    pub fn new(kind: &str, fingerprint: Fingerprint) -> Record {
        Record {
            kind: kind.to_owned(),
            fingerprint,
            ..Record::default()
        }
    }

    pub fn put(&mut self, name: &str, cols: usize, values: Vec<f64>) {
        self.reals.insert(name.to_owned(), (cols.max(1), values));
    }

    pub fn put_scalar(&mut self, name: &str, value: f64) {
        self.put(name, 1, vec![value]);
    }

    pub fn put_ints(&mut self, name: &str, values: Vec<i64>) {
        self.ints.insert(name.to_owned(), values);
    }

    pub fn put_text(&mut self, name: &str, text: String) {
        self.texts.insert(name.to_owned(), text);
    }

    /// This rank's rows (`cols` values per owned node of `rows`) of the
    /// node array `name`: written collectively, each rank its own, and
    /// read back as the whole array by mesh id.
    pub fn put_node_rows(&mut self, name: &str, cols: usize, values: Vec<f64>) {
        self.reals.remove(name);
        self.node_reals.insert(name.to_owned(), (cols.max(1), values));
    }

    /// The real array `name` of exactly `len` values.
    pub fn reals(&self, name: &str, len: usize) -> Result<&[f64], String> {
        match self.reals.get(name) {
            Some((_, v)) if v.len() == len => Ok(v),
            Some((_, v)) => Err(format!("{name} has {} values, expected {len}", v.len())),
            None => Err(format!("{name} is missing")),
        }
    }

    /// The real array `name`, whatever its length.
    pub fn reals_any(&self, name: &str) -> Result<&[f64], String> {
        self.reals
            .get(name)
            .map(|(_, v)| v.as_slice())
            .ok_or_else(|| format!("{name} is missing"))
    }

    pub fn scalar(&self, name: &str) -> Result<f64, String> {
        self.reals(name, 1).map(|v| v[0])
    }

    pub fn ints(&self, name: &str) -> Result<&[i64], String> {
        self.ints
            .get(name)
            .map(Vec::as_slice)
            .ok_or_else(|| format!("{name} is missing"))
    }

    /// A count stored as an integer: not negative.
    pub fn count(&self, name: &str) -> Result<usize, String> {
        match self.ints(name)? {
            [v] if *v >= 0 => Ok(*v as usize),
            [v] => Err(format!("{name} is {v}, not a count")),
            v => Err(format!("{name} has {} values, expected 1", v.len())),
        }
    }

    pub fn text(&self, name: &str) -> Result<&str, String> {
        self.texts
            .get(name)
            .map(String::as_str)
            .ok_or_else(|| format!("{name} is missing"))
    }

    /// Collective: rank 0 writes its copy under a temporary name, renames
    /// it to `path` and names it in `checkpoint.latest`.
    pub fn write(&self, path: &Path, comm: &SimpleCommunicator) -> Result<(), H5Error> {
        if self.node_rows.is_some() {
            return self.write_by_rows(path, comm);
        }
        on_rank_0(comm, path, || self.write_file(path))
    }

    /// Collective, for a record with node rows: rank 0 writes the rest
    /// under a temporary name, every rank then its rows of the node arrays
    /// (parallel HDF5), and rank 0 seals the file, renames it to `path`
    /// and names it in `checkpoint.latest`. No rank holds a whole node
    /// array.
    fn write_by_rows(&self, path: &Path, comm: &SimpleCommunicator) -> Result<(), H5Error> {
        let rows = self.node_rows.as_ref().expect("a record with node rows");
        let mut tmp = super::run_dir::temporary_name(path)
            .to_string_lossy()
            .into_owned()
            .into_bytes();
        crate::parallel::broadcast_bytes(comm, &mut tmp);
        let tmp = std::path::PathBuf::from(String::from_utf8_lossy(&tmp).into_owned());
        on_rank_0(comm, path, || self.write_contents(&tmp))?;
        // Every rank has the file open before any starts the collective writes.
        let opened = H5File::reopen(&tmp, comm);
        let mine = opened
            .as_ref()
            .map(|_| ())
            .map_err(|e| crate::error::Error::runtime(e.0.clone()));
        if let Err(e) = crate::parallel::first_error(comm, mine) {
            // Closing is collective: a rank that did open it keeps it open
            // rather than wait for ranks that did not.
            std::mem::forget(opened);
            if comm.rank() == 0 {
                let _ = std::fs::remove_file(&tmp);
            }
            return Err(H5Error(e.to_string()));
        }
        let written = (|| {
            let f = opened?;
            self.write_node_rows(&f, rows)?;
            // Written last: a file without it was not finished.
            let me = if comm.rank() == 0 { &[FORMAT_ROWS][..] } else { &[] };
            f.write_rows_i64("/complete", 1, 1, 0, me)?;
            f.flush()
        })();
        crate::parallel::first_error(comm, written.map_err(|e| crate::error::Error::runtime(e.0)))
            .map_err(|e| H5Error(e.to_string()))?;
        on_rank_0(comm, path, || finish(&tmp, path))
    }

    /// This process's rows of the node arrays and their mesh ids.
    fn write_node_rows(&self, f: &H5File, rows: &NodeRows) -> Result<(), H5Error> {
        let ids: Vec<i64> = rows.ids.iter().map(|&m| m as i64).collect();
        f.write_rows_i64("/node_ids", rows.total, 1, rows.at, &ids)?;
        for (name, (cols, v)) in &self.node_reals {
            f.write_rows_f64(&format!("/node/{name}"), rows.total, *cols, rows.at, v)?;
        }
        Ok(())
    }

    /// Write the file by this process alone (what rank 0 does in
    /// [`Record::write`]); node rows only when this process holds them all.
    pub fn write_file(&self, path: &Path) -> Result<(), H5Error> {
        if let Some(rows) = &self.node_rows {
            if rows.at != 0 || rows.ids.len() != rows.total {
                return Err(H5Error(format!(
                    "{}: this process holds {} of the {} node rows; a record of one rank's part is written by all ranks together",
                    path.display(),
                    rows.ids.len(),
                    rows.total
                )));
            }
        }
        let tmp = super::run_dir::temporary_name(path);
        self.write_contents(&tmp)?;
        {
            let f = H5File::reopen_serial(&tmp)?;
            let format = match &self.node_rows {
                Some(rows) => {
                    self.write_node_rows(&f, rows)?;
                    FORMAT_ROWS
                }
                None => FORMAT,
            };
            // Written last: a file without it was not finished.
            f.write_rows_i64("/complete", 1, 1, 0, &[format])?;
            f.flush()?;
        }
        finish(&tmp, path)
    }

    /// Everything but the node rows and `/complete`, into a new file
    /// `tmp` (by this process alone).
    fn write_contents(&self, tmp: &Path) -> Result<(), H5Error> {
        {
            let f = H5File::create_checksummed(tmp)?;
            f.write_text("/kind", &self.kind, true)?;
            f.write_text("/fingerprint/case", &self.fingerprint.case, true)?;
            f.write_text("/fingerprint/mesh", &self.fingerprint.mesh, true)?;
            let mut index = String::new();
            for (name, (cols, v)) in &self.reals {
                f.write_rows_f64(&format!("/real/{name}"), v.len() / cols, *cols, 0, v)?;
                index.push_str(&format!("real {name}\n"));
            }
            for (name, v) in &self.ints {
                f.write_rows_i64(&format!("/int/{name}"), v.len(), 1, 0, v)?;
                index.push_str(&format!("int {name}\n"));
            }
            for (name, t) in &self.texts {
                f.write_text(&format!("/text/{name}"), t, true)?;
                index.push_str(&format!("text {name}\n"));
            }
            for name in self.node_reals.keys() {
                index.push_str(&format!("node {name}\n"));
            }
            f.write_text("/index", &index, true)?;
            f.flush()?;
        }
        Ok(())
    }

    /// Read `path` (every rank reads it whole); errors name the file.
    pub fn read(path: &Path) -> Result<Record, String> {
        let name = path.display();
        let damaged = |what: String| format!("{name}: not a usable checkpoint ({what}); restart from an earlier one");
        // The seal first: the HDF5 library never parses a damaged file.
        super::hdf5::verify_seal(path).map_err(damaged)?;
        let f = H5File::open(path).map_err(|e| damaged(e.0))?;
        match f.read_i64("/complete") {
            Ok((_, v)) if v == [FORMAT] || v == [FORMAT_ROWS] => {}
            Ok((_, v)) => {
                return Err(format!(
                    "{name}: written in checkpoint format {v:?}, this biofilm reads formats {FORMAT} and {FORMAT_ROWS}; restart with the version that wrote it"
                ))
            }
            Err(_) => return Err(damaged("incomplete, or not a biofilm checkpoint".into())),
        }
        let text = |key: &str| f.read_text(key).map_err(|e| damaged(e.0));
        let mut r = Record::new(
            &text("/kind")?,
            Fingerprint {
                case: text("/fingerprint/case")?,
                mesh: text("/fingerprint/mesh")?,
            },
        );
        // The mesh id of each node row, read once for all node arrays.
        let mut ids: Option<Vec<i64>> = None;
        for line in text("/index")?.lines() {
            let Some((kind, key)) = line.split_once(' ') else {
                return Err(damaged("a damaged index".into()));
            };
            match kind {
                "real" => {
                    let (dims, v) = f.read_f64(&format!("/real/{key}")).map_err(|e| damaged(e.0))?;
                    r.put(key, dims.get(1).copied().unwrap_or(1), v);
                }
                "int" => {
                    let (_, v) = f.read_i64(&format!("/int/{key}")).map_err(|e| damaged(e.0))?;
                    r.put_ints(key, v);
                }
                "text" => {
                    r.put_text(key, text(&format!("/text/{key}"))?);
                }
                "node" => {
                    let (dims, rows) = f.read_f64(&format!("/node/{key}")).map_err(|e| damaged(e.0))?;
                    if ids.is_none() {
                        ids = Some(f.read_i64("/node_ids").map_err(|e| damaged(e.0))?.1);
                    }
                    let ids = ids.as_deref().unwrap_or_default();
                    let whole = by_mesh_id(ids, dims.get(1).copied().unwrap_or(1), &rows)
                        .ok_or_else(|| damaged(format!("the rows of {key} do not fit its node ids")))?;
                    r.put(key, dims.get(1).copied().unwrap_or(1), whole);
                }
                _ => return Err(damaged("a damaged index".into())),
            }
        }
        Ok(r)
    }

    /// Refuse a checkpoint of another problem kind, case or mesh.
    pub fn check_origin(&self, path: &Path, kind: &str, now: &Fingerprint) -> Result<(), String> {
        self.check_kind_and_mesh(path, kind, &now.mesh)?;
        if let Some(d) = crate::case::first_difference(&self.fingerprint.case, &now.case) {
            return Err(format!(
                "{}: written by another case: {d}; restart with the case that wrote it",
                path.display()
            ));
        }
        Ok(())
    }

    /// Refuse a checkpoint of another problem kind or mesh (a state taken
    /// over by another case).
    pub fn check_kind_and_mesh(&self, path: &Path, kind: &str, mesh: &str) -> Result<(), String> {
        let name = path.display();
        if self.kind != kind {
            return Err(format!(
                "{name}: a checkpoint of a {} run, this case is a {kind} run; restart with the case that wrote it",
                self.kind
            ));
        }
        if self.fingerprint.mesh != mesh {
            return Err(format!(
                "{name}: written on another mesh ({}; this case's: {mesh}); use the mesh that wrote it",
                self.fingerprint.mesh
            ));
        }
        Ok(())
    }
}

/// The file (next to the checkpoints) that names the newest one.
pub const LATEST: &str = "checkpoint.latest";

/// File work rank 0 alone does; its error on every rank.
fn on_rank_0(
    comm: &SimpleCommunicator,
    path: &Path,
    work: impl FnOnce() -> Result<(), H5Error>,
) -> Result<(), H5Error> {
    let result = if comm.rank() == 0 {
        work().map_err(|e| e.0)
    } else {
        Ok(())
    };
    let mut ok = u8::from(result.is_ok());
    comm.process_at_rank(0).broadcast_into(&mut ok);
    if ok == 0 {
        return Err(H5Error(result.err().unwrap_or_else(|| {
            format!("rank 0 could not write the checkpoint {}", path.display())
        })));
    }
    Ok(())
}

/// Seal the written file `tmp`, rename it to `path` and name it in
/// `checkpoint.latest`.
fn finish(tmp: &Path, path: &Path) -> Result<(), H5Error> {
    super::hdf5::seal(tmp)?;
    std::fs::rename(tmp, path)
        .map_err(|e| H5Error(format!("could not rename {} to {}: {e}", tmp.display(), path.display())))?;
    // Job scripts restart from the file named here.
    if let (Some(dir), Some(name)) = (path.parent(), path.file_name()) {
        let latest = dir.join(LATEST);
        super::write_atomic(&latest, &format!("{}\n", name.to_string_lossy()))
            .map_err(|e| H5Error(format!("writing {}: {e}", latest.display())))?;
    }
    Ok(())
}

/// Rows in file order (`cols` values each) as a whole array by mesh id,
/// with `ids` the mesh id of each row; `None` unless the ids are each row
/// of a whole array exactly once.
fn by_mesh_id(ids: &[i64], cols: usize, rows: &[f64]) -> Option<Vec<f64>> {
    let n = ids.len();
    if rows.len() != n * cols {
        return None;
    }
    let mut whole = vec![0.0; n * cols];
    let mut seen = vec![false; n];
    for (k, &m) in ids.iter().enumerate() {
        let m = usize::try_from(m).ok().filter(|&m| m < n && !seen[m])?;
        seen[m] = true;
        whole[m * cols..(m + 1) * cols].copy_from_slice(&rows[k * cols..(k + 1) * cols]);
    }
    Some(whole)
}

/// The checkpoint file after growth step `step`.
pub fn path_for(dir: &Path, step: usize) -> PathBuf {
    dir.join(format!("checkpoint-g{step:04}.h5"))
}

/// The checkpoint written `inner` steps into the inner loop after growth
/// step `step`.
pub fn inner_path_for(dir: &Path, step: usize, inner: usize) -> PathBuf {
    dir.join(format!("checkpoint-g{step:04}-i{inner:06}.h5"))
}

/// The checkpoint of a time-stepping run after step `step`.
pub fn step_path_for(dir: &Path, step: usize) -> PathBuf {
    dir.join(format!("checkpoint-s{step:07}.h5"))
}

/// The state between two growth steps, by node of the whole mesh.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// Growth steps done, and the biological time reached (s).
    pub growth_step: usize,
    pub t_bio: f64,
    /// Hydrodynamic time reached (s).
    pub t_fast: f64,
    pub dim: usize,
    /// Node positions of the current reference configuration (n × dim).
    pub coords: Vec<f64>,
    /// Warm-start fields: fluid velocity (n × dim), pressure and
    /// concentration (n); `has_flow` false when the run has no flow yet.
    pub has_flow: bool,
    pub velocity: Vec<f64>,
    pub pressure: Vec<f64>,
    pub phi: Vec<f64>,
    /// The cell partition in use (so a restart redistributes the same way).
    pub partition: Vec<usize>,
    /// Written inside an inner loop (on a stop request): where it was.
    pub inner: Option<InnerState>,
}

/// The part of an inner loop's state that the whole-mesh fields above do
/// not hold.
#[derive(Debug, Clone, PartialEq)]
pub struct InnerState {
    pub steps_done: usize,
    /// FSI displacement and structure (displacement-rate) velocity (n × dim).
    pub displacement: Vec<f64>,
    pub structure_velocity: Vec<f64>,
    /// Running sums of J, σ, τ over the loop's steps (n each).
    pub sums: [Vec<f64>; 3],
    pub fsi_newton_max: usize,
    pub transport_newton_max: usize,
    /// Relative change of the last step, and its mass balance (change,
    /// inflow, reaction, source).
    pub last_change: f64,
    pub balance: [f64; 4],
}

/// The running sums of J, σ, τ in a checkpoint inside an inner loop.
pub const SUM_NAMES: [&str; 3] = ["inner/sum_flux", "inner/sum_normal_stress", "inner/sum_shear_stress"];

impl Checkpoint {
    /// The growth state as a record (plus whatever `extra` the run adds).
    pub fn into_record(self, fingerprint: Fingerprint, mut r: Record) -> Record {
        r.kind = "growth".into();
        r.fingerprint = fingerprint;
        let d = self.dim;
        r.put_ints("growth_step", vec![self.growth_step as i64]);
        r.put_ints("dim", vec![d as i64]);
        r.put_ints("has_flow", vec![i64::from(self.has_flow)]);
        r.put("time", 2, vec![self.t_bio, self.t_fast]);
        r.put("coords", d, self.coords);
        r.put("velocity", d, self.velocity);
        r.put("pressure", 1, self.pressure);
        r.put("phi", 1, self.phi);
        r.put_ints("partition", self.partition.iter().map(|&p| p as i64).collect());
        if let Some(inner) = self.inner {
            r.put_ints(
                "inner/meta",
                vec![
                    inner.steps_done as i64,
                    inner.fsi_newton_max as i64,
                    inner.transport_newton_max as i64,
                ],
            );
            r.put("inner/displacement", d, inner.displacement);
            r.put("inner/structure_velocity", d, inner.structure_velocity);
            for (name, v) in SUM_NAMES.iter().zip(inner.sums) {
                r.put(name, 1, v);
            }
            let mut scalars = vec![inner.last_change];
            scalars.extend(inner.balance);
            r.put("inner/scalars", 5, scalars);
        }
        r
    }

    /// The growth state of `r`, checked against the mesh size.
    pub fn from_record(r: &Record, n_nodes: usize, dim: usize, n_cells: usize) -> Result<Checkpoint, String> {
        let d = r.count("dim")?;
        let n = r.reals_any("phi")?.len();
        if n != n_nodes || d != dim {
            return Err(format!(
                "the checkpoint is for a {d}D mesh of {n} nodes, the case's mesh is {dim}D with {n_nodes}"
            ));
        }
        let finite = |key: &str, len: usize| -> Result<Vec<f64>, String> {
            let v = r.reals(key, len)?;
            match v.iter().all(|x| x.is_finite()) {
                true => Ok(v.to_vec()),
                false => Err(format!("{key} holds non-finite values")),
            }
        };
        let part = r.ints("partition")?;
        if part.len() != n_cells || part.iter().any(|&p| p < 0) {
            return Err(format!("partition has {} cells, the mesh {n_cells}", part.len()));
        }
        let time = finite("time", 2)?;
        let inner = match r.ints("inner/meta") {
            Err(_) => None,
            Ok(meta) if meta.len() == 3 && meta.iter().all(|&m| m >= 0) => {
                let scalars = finite("inner/scalars", 5)?;
                Some(InnerState {
                    steps_done: meta[0] as usize,
                    fsi_newton_max: meta[1] as usize,
                    transport_newton_max: meta[2] as usize,
                    displacement: finite("inner/displacement", n * d)?,
                    structure_velocity: finite("inner/structure_velocity", n * d)?,
                    sums: [
                        finite(SUM_NAMES[0], n)?,
                        finite(SUM_NAMES[1], n)?,
                        finite(SUM_NAMES[2], n)?,
                    ],
                    last_change: scalars[0],
                    balance: [scalars[1], scalars[2], scalars[3], scalars[4]],
                })
            }
            Ok(_) => return Err("inner/meta is damaged".into()),
        };
        Ok(Checkpoint {
            inner,
            growth_step: r.count("growth_step")?,
            t_bio: time[0],
            t_fast: time[1],
            dim: d,
            coords: finite("coords", n * d)?,
            has_flow: r.count("has_flow")? != 0,
            velocity: finite("velocity", n * d)?,
            pressure: finite("pressure", n)?,
            phi: finite("phi", n)?,
            partition: part.iter().map(|&p| p as usize).collect(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn growth_record(step: i64) -> Record {
        let ck = Checkpoint {
            growth_step: 1,
            t_bio: 86400.0,
            t_fast: 0.5,
            dim: 2,
            coords: vec![0.0; 8],
            has_flow: false,
            velocity: vec![0.0; 8],
            pressure: vec![0.0; 4],
            phi: vec![1.0; 4],
            partition: vec![0],
            inner: None,
        };
        let mut r = ck.into_record(Fingerprint::default(), Record::default());
        r.put_ints("growth_step", vec![step]);
        r
    }

    #[test]
    fn one_process_writes_node_rows_only_when_it_holds_them_all() {
        let dir = std::env::temp_dir().join(format!("biofilm-rows-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let fp = Fingerprint::default();
        let mut r = Record::new("fsi", fp);
        r.node_rows = Some(NodeRows {
            total: 3,
            at: 0,
            ids: vec![2, 0, 1],
        });
        r.put_node_rows("u", 2, vec![2.0, 2.5, 0.0, 0.5, 1.0, 1.5]);
        let whole = dir.join("whole.h5");
        r.write_file(&whole).unwrap();
        let back = Record::read(&whole).unwrap();
        assert_eq!(back.reals("u", 6).unwrap(), &[0.0, 0.5, 1.0, 1.5, 2.0, 2.5]);
        // One rank's part of a mesh: refused, nothing written.
        r.node_rows = Some(NodeRows {
            total: 6,
            at: 0,
            ids: vec![2, 0, 1],
        });
        let part = dir.join("part.h5");
        let e = r.write_file(&part).unwrap_err();
        assert!(e.0.contains("3 of the 6 node rows"), "{}", e.0);
        assert!(!part.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn node_rows_go_back_to_their_mesh_ids_and_rows_that_do_not_fit_are_refused() {
        // Rows of two ranks, in file order: mesh ids 2, 0 then 3, 1.
        let rows = [20.0, 21.0, 0.0, 1.0, 30.0, 31.0, 10.0, 11.0];
        let whole = by_mesh_id(&[2, 0, 3, 1], 2, &rows).unwrap();
        assert_eq!(whole, [0.0, 1.0, 10.0, 11.0, 20.0, 21.0, 30.0, 31.0]);
        assert_eq!(by_mesh_id(&[2, 0, 2, 1], 2, &rows), None, "an id twice");
        assert_eq!(by_mesh_id(&[2, 0, 4, 1], 2, &rows), None, "an id past the end");
        assert_eq!(by_mesh_id(&[2, 0, -1, 1], 2, &rows), None, "a negative id");
        assert_eq!(by_mesh_id(&[2, 0, 3], 2, &rows), None, "rows without ids");
    }

    #[test]
    fn counts_in_a_record_must_not_be_negative() {
        assert_eq!(
            Checkpoint::from_record(&growth_record(3), 4, 2, 1).unwrap().growth_step,
            3
        );
        let e = Checkpoint::from_record(&growth_record(-5), 4, 2, 1).unwrap_err();
        assert!(e.contains("growth_step is -5, not a count"), "{e}");
        let e = Checkpoint::from_record(&growth_record(3), 5, 2, 1).unwrap_err();
        assert!(e.contains("4 nodes") && e.contains("5"), "{e}");
    }
}
