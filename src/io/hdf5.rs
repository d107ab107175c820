//! A minimal safe layer over parallel HDF5: create a file on a
//! communicator, write row-distributed 2D datasets collectively, read back.

use super::hdf5_sys as h5;
use mpi::topology::SimpleCommunicator;
use mpi::traits::AsRaw;
use std::ffi::CString;
use std::path::Path;
use std::sync::{Mutex, MutexGuard};

/// Debian's parallel HDF5 is built without thread safety, and test binaries
/// read result files from several threads: every call into the library
/// holds this process-wide lock.
static LIBRARY_LOCK: Mutex<()> = Mutex::new(());

fn library_lock() -> MutexGuard<'static, ()> {
    LIBRARY_LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

type Hid = h5::hid_t;
const H5P_DEFAULT: Hid = 0;
const H5S_ALL: Hid = 0;
const H5F_ACC_RDONLY: u32 = 0x0000;
const H5F_ACC_TRUNC: u32 = 0x0002;

#[derive(Debug)]
pub struct H5Error(pub String);

impl std::fmt::Display for H5Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for H5Error {}

fn check(v: i64, what: &str) -> Result<i64, H5Error> {
    if v < 0 {
        Err(H5Error(format!("HDF5: {what} failed")))
    } else {
        Ok(v)
    }
}

fn cstr(s: &str) -> CString {
    CString::new(s).expect("no NUL in HDF5 names")
}

pub struct H5File {
    id: Hid,
    parallel: bool,
}

impl Drop for H5File {
    fn drop(&mut self) {
        let _guard = library_lock();
        unsafe {
            h5::H5Fclose(self.id);
        }
    }
}

#[derive(Clone, Copy)]
pub enum Kind {
    F64,
    I64,
}

impl H5File {
    /// Create (truncate) `path` for collective writing by all ranks of `comm`.
    pub fn create(path: &Path, comm: &SimpleCommunicator) -> Result<H5File, H5Error> {
        let _guard = library_lock();
        unsafe {
            check(h5::H5open() as i64, "H5open")?;
            h5::H5Eset_auto2(0, None, std::ptr::null_mut());
            let fapl = check(h5::H5Pcreate(h5::H5P_CLS_FILE_ACCESS_ID_g), "H5Pcreate")?;
            check(
                h5::H5Pset_fapl_mpio(fapl, comm.as_raw(), mpi::ffi::RSMPI_INFO_NULL) as i64,
                "H5Pset_fapl_mpio",
            )?;
            let name = cstr(&path.to_string_lossy());
            let id = h5::H5Fcreate(name.as_ptr(), H5F_ACC_TRUNC, H5P_DEFAULT, fapl);
            h5::H5Pclose(fapl);
            let id = check(id, &format!("creating {}", path.display()))?;
            Ok(H5File { id, parallel: true })
        }
    }

    /// Open for serial reading.
    pub fn open(path: &Path) -> Result<H5File, H5Error> {
        let _guard = library_lock();
        unsafe {
            check(h5::H5open() as i64, "H5open")?;
            h5::H5Eset_auto2(0, None, std::ptr::null_mut());
            let name = cstr(&path.to_string_lossy());
            let id = h5::H5Fopen(name.as_ptr(), H5F_ACC_RDONLY, H5P_DEFAULT);
            let id = check(id, &format!("opening {} (missing or not an HDF5 file)", path.display()))?;
            Ok(H5File { id, parallel: false })
        }
    }

    fn native(kind: Kind) -> Hid {
        unsafe {
            match kind {
                Kind::F64 => h5::H5T_NATIVE_DOUBLE_g,
                Kind::I64 => h5::H5T_NATIVE_LLONG_g,
            }
        }
    }

    /// Collective: every rank writes `local_rows` rows starting at `row_offset`
    /// of a `global_rows × cols` dataset. Intermediate groups are created.
    #[allow(clippy::too_many_arguments)]
    fn write_rows_raw(
        &self,
        name: &str,
        kind: Kind,
        global_rows: usize,
        cols: usize,
        row_offset: usize,
        local_rows: usize,
        data: *const std::ffi::c_void,
    ) -> Result<(), H5Error> {
        let _guard = library_lock();
        unsafe {
            let dims = [global_rows as u64, cols as u64];
            let space = check(
                h5::H5Screate_simple(2, dims.as_ptr(), std::ptr::null()),
                "H5Screate_simple",
            )?;
            let lcpl = check(h5::H5Pcreate(h5::H5P_CLS_LINK_CREATE_ID_g), "H5Pcreate")?;
            h5::H5Pset_create_intermediate_group(lcpl, 1);
            let n = cstr(name);
            let dset = h5::H5Dcreate2(
                self.id,
                n.as_ptr(),
                Self::native(kind),
                space,
                lcpl,
                H5P_DEFAULT,
                H5P_DEFAULT,
            );
            h5::H5Pclose(lcpl);
            let dset = check(dset, &format!("creating dataset {name}"))?;
            let start = [row_offset as u64, 0u64];
            let count = [local_rows as u64, cols as u64];
            h5::H5Sselect_hyperslab(
                space,
                h5::H5S_SELECT_SET,
                start.as_ptr(),
                std::ptr::null(),
                count.as_ptr(),
                std::ptr::null(),
            );
            let mem = h5::H5Screate_simple(2, count.as_ptr(), std::ptr::null());
            if local_rows == 0 {
                h5::H5Sselect_none(space);
                h5::H5Sselect_none(mem);
            }
            let dxpl = h5::H5Pcreate(h5::H5P_CLS_DATASET_XFER_ID_g);
            if self.parallel {
                h5::H5Pset_dxpl_mpio(dxpl, h5::H5FD_MPIO_COLLECTIVE);
            }
            let r = h5::H5Dwrite(dset, Self::native(kind), mem, space, dxpl, data);
            h5::H5Pclose(dxpl);
            h5::H5Sclose(mem);
            h5::H5Sclose(space);
            h5::H5Dclose(dset);
            check(r as i64, &format!("writing dataset {name}"))?;
            Ok(())
        }
    }

    pub fn write_rows_f64(
        &self,
        name: &str,
        global_rows: usize,
        cols: usize,
        row_offset: usize,
        data: &[f64],
    ) -> Result<(), H5Error> {
        let local_rows = data.len().checked_div(cols).unwrap_or(0);
        self.write_rows_raw(
            name,
            Kind::F64,
            global_rows,
            cols,
            row_offset,
            local_rows,
            data.as_ptr().cast(),
        )
    }

    pub fn write_rows_i64(
        &self,
        name: &str,
        global_rows: usize,
        cols: usize,
        row_offset: usize,
        data: &[i64],
    ) -> Result<(), H5Error> {
        let local_rows = data.len().checked_div(cols).unwrap_or(0);
        self.write_rows_raw(
            name,
            Kind::I64,
            global_rows,
            cols,
            row_offset,
            local_rows,
            data.as_ptr().cast(),
        )
    }

    pub fn flush(&self) -> Result<(), H5Error> {
        let _guard = library_lock();
        check(
            unsafe { h5::H5Fflush(self.id, h5::H5F_SCOPE_GLOBAL) } as i64,
            "H5Fflush",
        )
        .map(|_| ())
    }

    fn dims(&self, name: &str) -> Result<(Hid, Vec<usize>), H5Error> {
        unsafe {
            let n = cstr(name);
            let dset = check(
                h5::H5Dopen2(self.id, n.as_ptr(), H5P_DEFAULT),
                &format!("opening dataset {name}"),
            )?;
            let space = h5::H5Dget_space(dset);
            let nd = h5::H5Sget_simple_extent_ndims(space).max(0) as usize;
            let mut dims = vec![0u64; nd];
            h5::H5Sget_simple_extent_dims(space, dims.as_mut_ptr(), std::ptr::null_mut());
            h5::H5Sclose(space);
            Ok((dset, dims.into_iter().map(|d| d as usize).collect()))
        }
    }

    /// Whole dataset: (dimensions, row-major values).
    pub fn read_f64(&self, name: &str) -> Result<(Vec<usize>, Vec<f64>), H5Error> {
        let _guard = library_lock();
        let (dset, dims) = self.dims(name)?;
        let mut data = vec![0f64; dims.iter().product()];
        let r = unsafe {
            h5::H5Dread(
                dset,
                Self::native(Kind::F64),
                H5S_ALL,
                H5S_ALL,
                H5P_DEFAULT,
                data.as_mut_ptr().cast(),
            )
        };
        unsafe { h5::H5Dclose(dset) };
        check(r as i64, &format!("reading {name}"))?;
        Ok((dims, data))
    }

    pub fn read_i64(&self, name: &str) -> Result<(Vec<usize>, Vec<i64>), H5Error> {
        let _guard = library_lock();
        let (dset, dims) = self.dims(name)?;
        let mut data = vec![0i64; dims.iter().product()];
        let r = unsafe {
            h5::H5Dread(
                dset,
                Self::native(Kind::I64),
                H5S_ALL,
                H5S_ALL,
                H5P_DEFAULT,
                data.as_mut_ptr().cast(),
            )
        };
        unsafe { h5::H5Dclose(dset) };
        check(r as i64, &format!("reading {name}"))?;
        Ok((dims, data))
    }
}
