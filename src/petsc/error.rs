use super::sys;
use std::ffi::CStr;
use std::fmt;
use std::os::raw::c_char;
use std::panic::Location;

/// A failed PETSc call: PETSc's own message and where in our code it happened.
#[derive(Debug, Clone)]
pub struct PetscError {
    pub code: i32,
    pub message: String,
    pub location: &'static Location<'static>,
}

impl PetscError {
    #[track_caller]
    pub fn other(message: impl Into<String>) -> Self {
        PetscError {
            code: -1,
            message: message.into(),
            location: Location::caller(),
        }
    }
}

impl fmt::Display for PetscError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "PETSc error {} at {}:{}: {}",
            self.code,
            self.location.file(),
            self.location.line(),
            self.message
        )
    }
}

impl std::error::Error for PetscError {}

/// Check a PETSc return code; the error records the caller's location.
#[track_caller]
#[inline]
pub fn chk(code: sys::PetscErrorCode) -> Result<(), PetscError> {
    if code == 0 {
        return Ok(());
    }
    let location = Location::caller();
    let mut generic: *const c_char = std::ptr::null();
    let mut specific: *mut c_char = std::ptr::null_mut();
    let message = unsafe {
        sys::PetscErrorMessage(code, &mut generic, &mut specific);
        let g = if generic.is_null() {
            String::new()
        } else {
            CStr::from_ptr(generic).to_string_lossy().into_owned()
        };
        let s = if specific.is_null() {
            String::new()
        } else {
            CStr::from_ptr(specific).to_string_lossy().into_owned()
        };
        if s.is_empty() {
            g
        } else {
            format!("{g}: {s}")
        }
    };
    Err(PetscError {
        code,
        message,
        location,
    })
}

impl From<PetscError> for crate::error::Error {
    fn from(e: PetscError) -> Self {
        crate::error::Error::runtime(e.to_string())
    }
}
