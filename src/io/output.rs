//! Results of a run: XDMF + HDF5 field time series, `summary.json`,
//! `timeseries.csv` and the resolved case. Text files are written to a
//! temporary name and renamed, so a killed run never leaves half a file.

use super::hdf5::{H5Error, H5File};
use crate::mesh::LocalMesh;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Write `text` to `path` atomically (a temporary name of this run, then
/// rename), so that a reader never sees half a file.
pub fn write_atomic(path: &Path, text: &str) -> std::io::Result<()> {
    let tmp = super::run_dir::temporary_name(path);
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)
}

struct StepEntry {
    time: f64,
    geometry: String,
    fields: Vec<(String, usize, String)>,
}

/// XDMF/HDF5 time series of nodal fields on a (possibly moving) mesh.
pub struct FieldWriter {
    h5: H5File,
    h5_name: String,
    xdmf: PathBuf,
    steps: Vec<StepEntry>,
    dim: usize,
    n_nodes: usize,
    n_cells: usize,
    node_offset: usize,
    n_owned_nodes: usize,
    geometry_version: usize,
    current_geometry: String,
    rank: usize,
    /// Rows of a file begun under another partition (a run continued on
    /// another rank count): where this rank's owned nodes go.
    rows: Option<Rows>,
    comm: SimpleCommunicator,
}

/// The rows of a field file written under another partition, so that a run
/// continued on another rank count keeps the file's node order (its
/// topology and `original_node_id` stay valid): each rank writes one
/// contiguous block of rows and receives the values of those rows from
/// the ranks that own their nodes.
struct Rows {
    /// Per rank: this rank's owned nodes whose rows that rank writes.
    send: Vec<Vec<usize>>,
    /// This rank's block of rows: the first, the count, and the row (less
    /// the first) of each value received, in the order of arrival.
    first: usize,
    len: usize,
    slot: Vec<usize>,
}

impl Rows {
    /// The plan for the file `h5`, or `None` where its node order is this
    /// partition's (every rank's owned nodes in its rows). Collective;
    /// every rank gets the same verdict.
    fn if_needed(h5: &H5File, mesh: &LocalMesh, comm: &SimpleCommunicator) -> Result<Option<Rows>, String> {
        let ids = h5.read_i64("/mesh/original_node_id").map(|(_, v)| v).map_err(|e| e.0);
        let first = mesh.node_offsets[comm.rank() as usize];
        let mine = match &ids {
            Ok(ids) => {
                let owned = ids.get(first..first + mesh.n_owned_nodes);
                let same = owned.is_some_and(|o| o.iter().zip(&mesh.node_original).all(|(&a, &b)| a == b as i64));
                u8::from(same && ids.len() == mesh.n_global_nodes())
            }
            Err(_) => 2,
        };
        let mut verdicts = vec![0u8; comm.size() as usize];
        comm.all_gather_into(&mine, &mut verdicts[..]);
        if verdicts.contains(&2) {
            return Err(ids
                .err()
                .unwrap_or_else(|| "another rank could not read /mesh/original_node_id".into()));
        }
        let ids = ids?;
        if verdicts.iter().all(|&v| v == 1) {
            return Ok(None);
        }
        // Every rank read the same ids: the same verdict on them.
        Rows::new(&ids, mesh, comm).map(Some)
    }

    /// The plan from the file's `original_node_id` (row → node of the mesh
    /// as built). Collective.
    fn new(file_ids: &[i64], mesh: &LocalMesh, comm: &SimpleCommunicator) -> Result<Rows, String> {
        let n = mesh.n_global_nodes();
        if file_ids.len() != n {
            return Err(format!(
                "its /mesh/original_node_id has {} rows for the mesh's {n} nodes",
                file_ids.len()
            ));
        }
        let mut row_of = vec![usize::MAX; n];
        for (row, &id) in file_ids.iter().enumerate() {
            match usize::try_from(id).ok().filter(|&i| i < n) {
                Some(i) if row_of[i] == usize::MAX => row_of[i] = row,
                _ => {
                    return Err(format!(
                        "its /mesh/original_node_id is not a numbering of the mesh's {n} nodes"
                    ))
                }
            }
        }
        let (size, rank) = (comm.size() as usize, comm.rank() as usize);
        let chunk = n.div_ceil(size).max(1);
        let (mut send, mut rows) = (vec![Vec::new(); size], vec![Vec::new(); size]);
        for l in 0..mesh.n_owned_nodes {
            let row = row_of[mesh.node_original[l]];
            send[row / chunk].push(l);
            rows[row / chunk].push(row as u64);
        }
        let first = (rank * chunk).min(n);
        let len = ((rank + 1) * chunk).min(n) - first;
        let slot = crate::parallel::exchange(comm, &rows)
            .concat()
            .into_iter()
            .map(|r| r as usize - first)
            .collect();
        Ok(Rows { send, first, len, slot })
    }

    /// This rank's block of `values` (owned-node-major, `ncomp` per node).
    /// Collective.
    fn block(&self, values: &[f64], ncomp: usize, comm: &SimpleCommunicator) -> Vec<f64> {
        let out: Vec<Vec<u64>> = self
            .send
            .iter()
            .map(|nodes| {
                nodes
                    .iter()
                    .flat_map(|&l| values[l * ncomp..(l + 1) * ncomp].iter().map(|x| x.to_bits()))
                    .collect()
            })
            .collect();
        let got = crate::parallel::exchange(comm, &out).concat();
        let mut block = vec![0.0; self.len * ncomp];
        for (k, &s) in self.slot.iter().enumerate() {
            for c in 0..ncomp {
                block[s * ncomp + c] = f64::from_bits(got[k * ncomp + c]);
            }
        }
        block
    }
}

impl FieldWriter {
    /// Create `<dir>/fields.h5` and write the mesh.
    pub fn create(dir: &Path, mesh: &LocalMesh, comm: &SimpleCommunicator) -> Result<FieldWriter, H5Error> {
        let h5_name = "fields.h5".to_string();
        let h5 = H5File::create(&dir.join(&h5_name), comm)?;
        let rank = comm.rank() as usize;
        let n_nodes = mesh.n_global_nodes();
        let n_cells = mesh.n_global_cells();
        let node_offset = mesh.node_offsets[rank];
        let cell_offset = mesh.cell_offsets[rank];
        let npc = mesh.nodes_per_cell();
        let topo: Vec<i64> = mesh.cells.iter().map(|&l| mesh.node_global[l] as i64).collect();
        h5.write_rows_i64("/mesh/topology", n_cells, npc, cell_offset, &topo)?;
        let orig: Vec<i64> = mesh.node_original[..mesh.n_owned_nodes]
            .iter()
            .map(|&n| n as i64)
            .collect();
        h5.write_rows_i64("/mesh/original_node_id", n_nodes, 1, node_offset, &orig)?;
        let corig: Vec<i64> = mesh.cell_original.iter().map(|&c| c as i64).collect();
        h5.write_rows_i64("/mesh/original_cell_id", n_cells, 1, cell_offset, &corig)?;
        let region: Vec<f64> = mesh.cell_region.iter().map(|&r| r as f64).collect();
        h5.write_rows_f64("/mesh/region", n_cells, 1, cell_offset, &region)?;
        let ranks: Vec<f64> = vec![rank as f64; mesh.n_cells()];
        h5.write_rows_f64("/mesh/rank", n_cells, 1, cell_offset, &ranks)?;
        let mut w = FieldWriter {
            h5,
            h5_name,
            xdmf: dir.join("fields.xdmf"),
            steps: Vec::new(),
            dim: mesh.dim,
            n_nodes,
            n_cells,
            node_offset,
            n_owned_nodes: mesh.n_owned_nodes,
            geometry_version: 0,
            current_geometry: String::new(),
            rank,
            rows: None,
            comm: comm.duplicate(),
        };
        w.write_geometry(&mesh.coords[..mesh.n_owned_nodes * mesh.dim])?;
        Ok(w)
    }

    /// What a checkpoint needs to continue this writer: its steps and
    /// geometries, one line each (times as exact bit patterns).
    pub fn state(&self) -> String {
        let mut s = format!("geometry {} {}\n", self.geometry_version, self.current_geometry);
        for st in &self.steps {
            let _ = write!(s, "step {:016x} {}", st.time.to_bits(), st.geometry);
            for (name, ncomp, path) in &st.fields {
                let _ = write!(s, " {name}:{ncomp}:{path}");
            }
            s.push('\n');
        }
        s
    }

    /// Continue writing into `<dir>/fields.h5` after the steps of `state`
    /// (from [`FieldWriter::state`]); steps written later are replaced.
    /// Where the file's node order is not this partition's (another rank
    /// count or partitioner began it), values go to the file's rows of
    /// their nodes. Collective.
    pub fn resume(
        dir: &Path,
        mesh: &LocalMesh,
        comm: &SimpleCommunicator,
        state: &str,
    ) -> Result<FieldWriter, H5Error> {
        let bad = || H5Error(format!("{}: the checkpoint's output state is damaged", dir.display()));
        let h5 = H5File::reopen(&dir.join("fields.h5"), comm)?;
        let rank = comm.rank() as usize;
        let mut lines = state.lines();
        let head: Vec<&str> = lines.next().ok_or_else(bad)?.split(' ').collect();
        let (Some(version), Some(current)) = (head.get(1).and_then(|v| v.parse().ok()), head.get(2)) else {
            return Err(bad());
        };
        let mut steps = Vec::new();
        for line in lines {
            let parts: Vec<&str> = line.split(' ').collect();
            if parts.len() < 3 || parts[0] != "step" {
                return Err(bad());
            }
            let time = u64::from_str_radix(parts[1], 16)
                .map(f64::from_bits)
                .map_err(|_| bad())?;
            let mut fields = Vec::new();
            for f in &parts[3..] {
                let v: Vec<&str> = f.splitn(3, ':').collect();
                let ncomp = v.get(1).and_then(|n| n.parse().ok()).ok_or_else(bad)?;
                fields.push((v[0].to_string(), ncomp, v.get(2).ok_or_else(bad)?.to_string()));
            }
            steps.push(StepEntry {
                time,
                geometry: parts[2].to_string(),
                fields,
            });
        }
        let rows = Rows::if_needed(&h5, mesh, comm)
            .map_err(|e| H5Error(format!("{}: {e}", dir.join("fields.h5").display())))?;
        Ok(FieldWriter {
            rows,
            comm: comm.duplicate(),
            h5,
            h5_name: "fields.h5".into(),
            xdmf: dir.join("fields.xdmf"),
            steps,
            dim: mesh.dim,
            n_nodes: mesh.n_global_nodes(),
            n_cells: mesh.n_global_cells(),
            node_offset: mesh.node_offsets[rank],
            n_owned_nodes: mesh.n_owned_nodes,
            geometry_version: version,
            current_geometry: current.to_string(),
            rank,
        })
    }

    /// Write the owned node coordinates (again, after the mesh moved).
    pub fn write_geometry(&mut self, owned_coords: &[f64]) -> Result<(), H5Error> {
        let name = format!("/mesh/geometry/{}", self.geometry_version);
        debug_assert_eq!(owned_coords.len(), self.n_owned_nodes * self.dim);
        self.write_rows(&name, self.dim, owned_coords)?;
        self.geometry_version += 1;
        self.current_geometry = name;
        Ok(())
    }

    /// Write one output step. `fields`: (name, components, owned-node values,
    /// node-major).
    pub fn write_step(&mut self, time: f64, fields: &[(&str, usize, &[f64])]) -> Result<(), H5Error> {
        let idx = self.steps.len();
        let mut entry = StepEntry {
            time,
            geometry: self.current_geometry.clone(),
            fields: Vec::new(),
        };
        for (name, ncomp, values) in fields {
            let path = format!("/fields/{name}/{idx}");
            self.write_rows(&path, *ncomp, values)?;
            entry.fields.push((name.to_string(), *ncomp, path));
        }
        self.h5.flush()?;
        self.steps.push(entry);
        if self.rank == 0 {
            write_atomic(&self.xdmf, &self.xdmf_text())
                .map_err(|e| H5Error(format!("writing {}: {e}", self.xdmf.display())))?;
        }
        Ok(())
    }

    /// Owned-node values into dataset `name`: this rank's rows, or under
    /// another partition's order the block of rows it writes.
    fn write_rows(&self, name: &str, ncomp: usize, values: &[f64]) -> Result<(), H5Error> {
        match &self.rows {
            None => self
                .h5
                .write_rows_f64(name, self.n_nodes, ncomp, self.node_offset, values),
            Some(rows) => {
                let block = rows.block(values, ncomp, &self.comm);
                self.h5.write_rows_f64(name, self.n_nodes, ncomp, rows.first, &block)
            }
        }
    }

    fn xdmf_text(&self) -> String {
        let (topo, npc) = if self.dim == 2 {
            ("Quadrilateral", 4)
        } else {
            ("Hexahedron", 8)
        };
        let geo = if self.dim == 2 { "XY" } else { "XYZ" };
        let h5 = &self.h5_name;
        let (nn, nc, d) = (self.n_nodes, self.n_cells, self.dim);
        let mut s = String::new();
        let _ = writeln!(s, "<?xml version=\"1.0\"?>\n<Xdmf Version=\"3.0\">\n<Domain>");
        let _ = writeln!(
            s,
            "<Grid Name=\"fields\" GridType=\"Collection\" CollectionType=\"Temporal\">"
        );
        for (i, st) in self.steps.iter().enumerate() {
            let _ = writeln!(
                s,
                "<Grid Name=\"step{i}\" GridType=\"Uniform\">\n<Time Value=\"{:.17e}\"/>",
                st.time
            );
            let _ = writeln!(s, "<Topology TopologyType=\"{topo}\" NumberOfElements=\"{nc}\">\n<DataItem Dimensions=\"{nc} {npc}\" NumberType=\"Int\" Precision=\"8\" Format=\"HDF\">{h5}:/mesh/topology</DataItem>\n</Topology>");
            let _ = writeln!(s, "<Geometry GeometryType=\"{geo}\">\n<DataItem Dimensions=\"{nn} {d}\" NumberType=\"Float\" Precision=\"8\" Format=\"HDF\">{h5}:{}</DataItem>\n</Geometry>", st.geometry);
            for (cname, path) in [("region", "/mesh/region"), ("rank", "/mesh/rank")] {
                let _ = writeln!(s, "<Attribute Name=\"{cname}\" AttributeType=\"Scalar\" Center=\"Cell\">\n<DataItem Dimensions=\"{nc} 1\" NumberType=\"Float\" Precision=\"8\" Format=\"HDF\">{h5}:{path}</DataItem>\n</Attribute>");
            }
            for (name, ncomp, path) in &st.fields {
                let at = if *ncomp == 1 { "Scalar" } else { "Vector" };
                let _ = writeln!(s, "<Attribute Name=\"{name}\" AttributeType=\"{at}\" Center=\"Node\">\n<DataItem Dimensions=\"{nn} {ncomp}\" NumberType=\"Float\" Precision=\"8\" Format=\"HDF\">{h5}:{path}</DataItem>\n</Attribute>");
            }
            let _ = writeln!(s, "</Grid>");
        }
        let _ = writeln!(s, "</Grid>\n</Domain>\n</Xdmf>");
        s
    }
}

/// `timeseries.csv`: one row per step, written on rank 0 and rewritten
/// atomically at each flush.
pub struct TimeSeries {
    path: PathBuf,
    columns: Vec<String>,
    rows: Vec<Vec<f64>>,
    rank: usize,
}

impl TimeSeries {
    pub fn new(path: PathBuf, columns: &[&str], rank: usize) -> TimeSeries {
        TimeSeries {
            path,
            columns: columns.iter().map(|c| c.to_string()).collect(),
            rows: Vec::new(),
            rank,
        }
    }
    pub fn push(&mut self, row: Vec<f64>) {
        debug_assert_eq!(row.len(), self.columns.len());
        self.rows.push(row);
    }
    /// The rows so far (a checkpoint keeps them exactly).
    pub fn rows(&self) -> &[Vec<f64>] {
        &self.rows
    }

    pub fn columns(&self) -> &[String] {
        &self.columns
    }

    /// Where [`TimeSeries::flush`] writes.
    pub fn set_path(&mut self, path: PathBuf) {
        self.path = path;
    }

    /// Continue after `rows` (a restart): they replace what is held.
    pub fn restore_rows(&mut self, rows: Vec<Vec<f64>>) {
        self.rows = rows;
    }

    pub fn flush(&self) -> std::io::Result<()> {
        if self.rank != 0 {
            return Ok(());
        }
        let mut s = self.columns.join(",");
        s.push('\n');
        for r in &self.rows {
            let line: Vec<String> = r.iter().map(|v| format!("{v:.15e}")).collect();
            s.push_str(&line.join(","));
            s.push('\n');
        }
        write_atomic(&self.path, &s)
    }
}
