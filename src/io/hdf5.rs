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
const H5F_ACC_RDWR: u32 = 0x0001;
const H5F_ACC_TRUNC: u32 = 0x0002;
/// Bytes before the HDF5 data of a checksummed file, where [`seal`] puts
/// the digest of the rest.
pub const USER_BLOCK: usize = 512;
const SEAL_TAG: &str = "biofilm-sealed-hdf5";

/// Put the digest of everything after the user block into the user block
/// of a closed file made by [`H5File::create_checksummed`]: any change to
/// the file is then found before the HDF5 library parses it.
pub fn seal(path: &Path) -> Result<(), H5Error> {
    use std::io::{Seek, SeekFrom, Write};
    let fail = |e: std::io::Error| H5Error(format!("sealing {}: {e}", path.display()));
    let (len, digest) = digest_after_user_block(path).map_err(fail)?;
    let head = seal_block(len, digest);
    let mut f = std::fs::OpenOptions::new().write(true).open(path).map_err(fail)?;
    f.seek(SeekFrom::Start(0)).map_err(fail)?;
    f.write_all(&head).map_err(fail)?;
    f.sync_all().map_err(fail)
}

/// The user block of a sealed file with `len` bytes after it of `digest`.
fn seal_block(len: u64, digest: u64) -> Vec<u8> {
    let mut head = format!("{SEAL_TAG} {len} {digest:016x}\n").into_bytes();
    head.resize(USER_BLOCK, 0);
    head
}

/// Check a sealed file's digest; the error says what is wrong.
pub fn verify_seal(path: &Path) -> Result<(), String> {
    use std::io::Read;
    let mut head = vec![0u8; USER_BLOCK];
    let mut f = std::fs::File::open(path).map_err(|e| format!("cannot read it: {e}"))?;
    f.read_exact(&mut head)
        .map_err(|_| "too short to be a checkpoint".to_string())?;
    if !head.starts_with(SEAL_TAG.as_bytes()) {
        return Err("no checkpoint seal: not a biofilm checkpoint".into());
    }
    let (len, digest) = digest_after_user_block(path).map_err(|e| format!("cannot read it: {e}"))?;
    if head == seal_block(len, digest) {
        return Ok(());
    }
    let text = String::from_utf8_lossy(&head);
    let written = text.split(' ').nth(1).and_then(|l| l.parse::<u64>().ok());
    match written {
        Some(l) if l != len => Err(format!("{len} bytes where {l} were written: truncated or extended")),
        _ => Err("its contents changed after it was written (digest mismatch)".into()),
    }
}

/// (length, 64-bit FNV-1a digest) of the bytes after the user block.
fn digest_after_user_block(path: &Path) -> std::io::Result<(u64, u64)> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = std::io::BufReader::with_capacity(1 << 20, std::fs::File::open(path)?);
    f.seek(SeekFrom::Start(USER_BLOCK as u64))?;
    let (mut h, mut len) = (0xcbf2_9ce4_8422_2325u64, 0u64);
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            return Ok((len, h));
        }
        for &b in &buf[..n] {
            h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
        len += n as u64;
    }
}

/// Rows per chunk of a checksummed dataset.
const CHUNK_ROWS: usize = 1 << 16;

#[derive(Debug)]
pub struct H5Error(pub String);

crate::error::message_error!(H5Error);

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
    mode: Mode,
}

/// How a file was opened, which decides how it is written.
#[derive(Clone, Copy, PartialEq)]
enum Mode {
    /// Serial reading.
    Read,
    /// Collective writing by the ranks of a communicator; with `replace`,
    /// datasets that exist are replaced (a run continued in place).
    Parallel { replace: bool },
    /// Writing by one process; datasets get Fletcher-32 checksums (and the
    /// file's metadata its own): a damaged file is an error on reading,
    /// never data.
    Checksummed,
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
    U8,
}

/// The Rust types of dataset elements, by their [`Kind`].
trait Element: Default + Clone {
    const KIND: Kind;
}

impl Element for f64 {
    const KIND: Kind = Kind::F64;
}

impl Element for i64 {
    const KIND: Kind = Kind::I64;
}

impl Element for u8 {
    const KIND: Kind = Kind::U8;
}

impl H5File {
    /// Create (truncate) `path` for collective writing by all ranks of `comm`.
    pub fn create(path: &Path, comm: &SimpleCommunicator) -> Result<H5File, H5Error> {
        Self::open_parallel(path, comm, false)
    }

    /// Open `path`, written by [`H5File::create`], for collective writing
    /// again; datasets written anew replace those of the same name.
    pub fn reopen(path: &Path, comm: &SimpleCommunicator) -> Result<H5File, H5Error> {
        Self::open_parallel(path, comm, true)
    }

    fn open_parallel(path: &Path, comm: &SimpleCommunicator, existing: bool) -> Result<H5File, H5Error> {
        let action = if existing {
            "opening (to continue it)"
        } else {
            "creating"
        };
        let what = format!("{action} {}", path.display());
        Self::open_with(path, &what, Mode::Parallel { replace: existing }, |name| unsafe {
            let fapl = check(h5::H5Pcreate(h5::H5P_CLS_FILE_ACCESS_ID_g), "H5Pcreate")?;
            check(
                h5::H5Pset_fapl_mpio(fapl, comm.as_raw(), mpi::ffi::RSMPI_INFO_NULL) as i64,
                "H5Pset_fapl_mpio",
            )?;
            let id = if existing {
                h5::H5Fopen(name.as_ptr(), H5F_ACC_RDWR, fapl)
            } else {
                h5::H5Fcreate(name.as_ptr(), H5F_ACC_TRUNC, H5P_DEFAULT, fapl)
            };
            h5::H5Pclose(fapl);
            Ok(id)
        })
    }

    /// Create (truncate) `path` for writing by this process alone, with
    /// checksums on every dataset and on the file's metadata.
    pub fn create_checksummed(path: &Path) -> Result<H5File, H5Error> {
        let what = format!("creating {}", path.display());
        Self::open_with(path, &what, Mode::Checksummed, |name| unsafe {
            let fapl = check(h5::H5Pcreate(h5::H5P_CLS_FILE_ACCESS_ID_g), "H5Pcreate")?;
            check(
                h5::H5Pset_libver_bounds(fapl, h5::H5F_LIBVER_V110, h5::H5F_LIBVER_V110) as i64,
                "H5Pset_libver_bounds",
            )?;
            let fcpl = check(h5::H5Pcreate(h5::H5P_CLS_FILE_CREATE_ID_g), "H5Pcreate")?;
            check(h5::H5Pset_userblock(fcpl, USER_BLOCK as u64) as i64, "H5Pset_userblock")?;
            let id = h5::H5Fcreate(name.as_ptr(), H5F_ACC_TRUNC, fcpl, fapl);
            h5::H5Pclose(fapl);
            h5::H5Pclose(fcpl);
            Ok(id)
        })
    }

    /// Open a file made by [`H5File::create_checksummed`] for writing by
    /// this process alone again.
    pub fn reopen_serial(path: &Path) -> Result<H5File, H5Error> {
        let what = format!("opening {}", path.display());
        Self::open_with(path, &what, Mode::Checksummed, |name| unsafe {
            Ok(h5::H5Fopen(name.as_ptr(), H5F_ACC_RDWR, H5P_DEFAULT))
        })
    }

    /// Open for serial reading.
    pub fn open(path: &Path) -> Result<H5File, H5Error> {
        let what = format!("opening {} (missing or not an HDF5 file)", path.display());
        Self::open_with(path, &what, Mode::Read, |name| unsafe {
            Ok(h5::H5Fopen(name.as_ptr(), H5F_ACC_RDONLY, H5P_DEFAULT))
        })
    }

    /// Start the library, then open or create `path` with `open` (given its
    /// C name), which returns the file id; `what` is the error when that
    /// id is negative.
    fn open_with(
        path: &Path,
        what: &str,
        mode: Mode,
        open: impl FnOnce(&CString) -> Result<Hid, H5Error>,
    ) -> Result<H5File, H5Error> {
        let _guard = library_lock();
        unsafe {
            check(h5::H5open() as i64, "H5open")?;
            h5::H5Eset_auto2(0, None, std::ptr::null_mut());
        }
        let id = open(&cstr(&path.to_string_lossy()))?;
        Ok(H5File {
            id: check(id, what)?,
            mode,
        })
    }

    /// Whether a dataset (or group) `name` exists.
    pub fn exists(&self, name: &str) -> bool {
        let _guard = library_lock();
        self.exists_unlocked(name)
    }

    fn exists_unlocked(&self, name: &str) -> bool {
        // Every parent must exist before the last component can be asked about.
        let mut path = String::new();
        for part in name.trim_start_matches('/').split('/') {
            path.push('/');
            path.push_str(part);
            let n = cstr(&path);
            if unsafe { h5::H5Lexists(self.id, n.as_ptr(), H5P_DEFAULT) } <= 0 {
                return false;
            }
        }
        true
    }

    /// Dataset creation properties: chunked with Fletcher-32 when checksummed.
    unsafe fn creation_properties(&self, global_rows: usize, cols: usize) -> Result<Hid, H5Error> {
        if self.mode != Mode::Checksummed || global_rows == 0 {
            return Ok(H5P_DEFAULT); // (an empty dataset has nothing to check)
        }
        let dcpl = check(h5::H5Pcreate(h5::H5P_CLS_DATASET_CREATE_ID_g), "H5Pcreate")?;
        let chunk = [global_rows.clamp(1, CHUNK_ROWS) as u64, cols.max(1) as u64];
        check(h5::H5Pset_chunk(dcpl, 2, chunk.as_ptr()) as i64, "H5Pset_chunk")?;
        check(h5::H5Pset_fletcher32(dcpl) as i64, "H5Pset_fletcher32")?;
        Ok(dcpl)
    }

    fn native(kind: Kind) -> Hid {
        unsafe {
            match kind {
                Kind::F64 => h5::H5T_NATIVE_DOUBLE_g,
                Kind::I64 => h5::H5T_NATIVE_LLONG_g,
                Kind::U8 => h5::H5T_NATIVE_UCHAR_g,
            }
        }
    }

    /// Collective: every rank writes its rows `data` (row-major) starting at
    /// `row_offset` of a `global_rows × cols` dataset. Intermediate groups
    /// are created.
    fn write_rows<T: Element>(
        &self,
        name: &str,
        global_rows: usize,
        cols: usize,
        row_offset: usize,
        data: &[T],
    ) -> Result<(), H5Error> {
        let kind = T::KIND;
        let local_rows = data.len().checked_div(cols).unwrap_or(0);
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
            if self.mode == (Mode::Parallel { replace: true }) && self.exists_unlocked(name) {
                check(
                    h5::H5Ldelete(self.id, n.as_ptr(), H5P_DEFAULT) as i64,
                    &format!("replacing {name}"),
                )?;
            }
            let dcpl = self.creation_properties(global_rows, cols)?;
            let dset = h5::H5Dcreate2(self.id, n.as_ptr(), Self::native(kind), space, lcpl, dcpl, H5P_DEFAULT);
            h5::H5Pclose(lcpl);
            if dcpl != H5P_DEFAULT {
                h5::H5Pclose(dcpl);
            }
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
            if matches!(self.mode, Mode::Parallel { .. }) {
                h5::H5Pset_dxpl_mpio(dxpl, h5::H5FD_MPIO_COLLECTIVE);
            }
            let r = h5::H5Dwrite(dset, Self::native(kind), mem, space, dxpl, data.as_ptr().cast());
            h5::H5Pclose(dxpl);
            h5::H5Sclose(mem);
            h5::H5Sclose(space);
            h5::H5Dclose(dset);
            check(r as i64, &format!("writing dataset {name}"))?;
            Ok(())
        }
    }

    /// Collective: this rank's rows `data` (`cols` values each) from row
    /// `at` on of the `rows × cols` dataset `name`.
    pub fn write_rows_f64(&self, name: &str, rows: usize, cols: usize, at: usize, data: &[f64]) -> Result<(), H5Error> {
        self.write_rows(name, rows, cols, at, data)
    }

    /// As [`H5File::write_rows_f64`], of integers.
    pub fn write_rows_i64(&self, name: &str, rows: usize, cols: usize, at: usize, data: &[i64]) -> Result<(), H5Error> {
        self.write_rows(name, rows, cols, at, data)
    }

    /// A text as a one-column byte dataset.
    pub fn write_text(&self, name: &str, text: &str, root: bool) -> Result<(), H5Error> {
        let bytes = text.as_bytes();
        let rows = if root { bytes.len() } else { 0 };
        self.write_rows(name, bytes.len(), 1, 0, &bytes[..rows])
    }

    pub fn read_text(&self, name: &str) -> Result<String, H5Error> {
        let (_, data) = self.read_raw::<u8>(name)?;
        String::from_utf8(data).map_err(|_| H5Error(format!("{name} is not text")))
    }

    /// A whole dataset of `T` values (dimensions, values).
    fn read_raw<T: Element>(&self, name: &str) -> Result<(Vec<usize>, Vec<T>), H5Error> {
        let _guard = library_lock();
        let (dset, dims) = self.dims(name)?;
        let n = self.checked_len(&dims, std::mem::size_of::<T>(), name);
        let n = n.inspect_err(|_| unsafe {
            h5::H5Dclose(dset);
        })?;
        let mut data = vec![T::default(); n];
        let r = unsafe {
            h5::H5Dread(
                dset,
                Self::native(T::KIND),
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

    /// Elements of a dataset of `dims`, refused when more than the file
    /// could hold (a damaged header must not make us allocate it).
    fn checked_len(&self, dims: &[usize], size: usize, name: &str) -> Result<usize, H5Error> {
        let mut bytes: u64 = 0;
        unsafe { h5::H5Fget_filesize(self.id, &mut bytes) };
        let n = dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
        match n {
            Some(n) if (n as u64).saturating_mul(size as u64) <= bytes.saturating_mul(4).max(1 << 20) => Ok(n),
            _ => Err(H5Error(format!("{name}: dimensions {dims:?} exceed the file's size"))),
        }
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
        self.read_raw(name)
    }

    pub fn read_i64(&self, name: &str) -> Result<(Vec<usize>, Vec<i64>), H5Error> {
        self.read_raw(name)
    }
}

impl From<H5Error> for crate::error::Error {
    fn from(e: H5Error) -> Self {
        crate::error::Error::runtime(e.0)
    }
}
