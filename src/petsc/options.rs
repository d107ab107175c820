use super::{chk, sys, PetscError};
use std::ffi::CString;

/// The global PETSc options database.
pub struct Options;

impl Options {
    /// Insert options like `"-transport_ksp_type cg -transport_pc_type hypre"`.
    /// Options already given on the command line keep their command-line value.
    #[track_caller]
    pub fn insert_defaults(options: &str) -> Result<(), PetscError> {
        for (name, value) in parse_option_string(options)? {
            if !Self::has(&name)? {
                Self::set(&name, value.as_deref())?;
            }
        }
        Ok(())
    }

    #[track_caller]
    pub fn set(name: &str, value: Option<&str>) -> Result<(), PetscError> {
        let n = CString::new(name).map_err(|_| PetscError::other("NUL in option name"))?;
        let v = value.map(|v| CString::new(v).unwrap_or_default());
        chk(unsafe {
            sys::PetscOptionsSetValue(
                std::ptr::null_mut(),
                n.as_ptr(),
                v.as_ref().map_or(std::ptr::null(), |v| v.as_ptr()),
            )
        })
    }

    #[track_caller]
    pub fn has(name: &str) -> Result<bool, PetscError> {
        let n = CString::new(name).map_err(|_| PetscError::other("NUL in option name"))?;
        let mut set = sys::PETSC_FALSE;
        chk(unsafe { sys::PetscOptionsHasName(std::ptr::null_mut(), std::ptr::null(), n.as_ptr(), &mut set) })?;
        Ok(set == sys::PETSC_TRUE)
    }
}

impl Options {
    /// The value of option `name`, if given (a flag without a value gives
    /// an empty string).
    #[track_caller]
    pub fn value(name: &str) -> Result<Option<String>, PetscError> {
        let n = CString::new(name).map_err(|_| PetscError::other("NUL in option name"))?;
        let mut buf = vec![0 as std::os::raw::c_char; 256];
        let mut set = sys::PETSC_FALSE;
        chk(unsafe {
            sys::PetscOptionsGetString(
                std::ptr::null_mut(),
                std::ptr::null(),
                n.as_ptr(),
                buf.as_mut_ptr(),
                buf.len(),
                &mut set,
            )
        })?;
        if set != sys::PETSC_TRUE {
            return Ok(None);
        }
        let value = unsafe { std::ffi::CStr::from_ptr(buf.as_ptr()) };
        Ok(Some(value.to_string_lossy().into_owned()))
    }

    /// A boolean option: `default` when not given, true when given
    /// without a value; `true`/`false`, `yes`/`no`, `1`/`0` otherwise.
    #[track_caller]
    pub fn flag(name: &str, default: bool) -> Result<bool, PetscError> {
        match Self::value(name)?.as_deref() {
            None => Ok(default),
            Some("" | "true" | "yes" | "1") => Ok(true),
            Some("false" | "no" | "0") => Ok(false),
            Some(other) => Err(PetscError::other(format!("{name} {other}: the value is true or false"))),
        }
    }

    /// Whether every (option, value) of `pairs` is set so.
    #[track_caller]
    pub fn all_set(pairs: &[(&str, &str)]) -> Result<bool, PetscError> {
        for (name, value) in pairs {
            if Self::value(name)?.as_deref() != Some(*value) {
                return Ok(false);
            }
        }
        Ok(true)
    }

    /// Whether the operator of the solver under `prefix` is assembled in
    /// blocks ([`super::BlockMatrix`]): with `-<prefix>mat_type nest`, and by
    /// default when its preconditioner is PCFIELDSPLIT and each split of
    /// `nested` (e.g. `fieldsplit_fluid_`, a split of several fields) is a
    /// field split again: PCFIELDSPLIT then takes the blocks as they are
    /// instead of copying them out of one matrix. `-<prefix>mat_type aij`,
    /// and `-<prefix>snes_test_jacobian`, keep one matrix.
    #[track_caller]
    pub fn uses_block_matrix(prefix: &str, nested: &[&str]) -> Result<bool, PetscError> {
        let is_fieldsplit = |p: &str| -> Result<bool, PetscError> {
            Ok(Self::value(&format!("-{prefix}{p}pc_type"))?.as_deref() == Some("fieldsplit"))
        };
        let mut fieldsplit = is_fieldsplit("")?;
        for split in nested {
            fieldsplit &= is_fieldsplit(split)?;
        }
        let tested = Self::has(&format!("-{prefix}snes_test_jacobian"))?;
        match Self::value(&format!("-{prefix}mat_type"))?.as_deref() {
            None => Ok(fieldsplit && !tested),
            Some("aij") => Ok(false),
            Some("nest") if fieldsplit => Ok(true),
            Some("nest") => Err(PetscError::other(format!(
                "-{prefix}mat_type nest needs -{prefix}pc_type fieldsplit with field splits inside (a MATNEST cannot be factored); use -{prefix}mat_type aij"
            ))),
            Some(other) => Err(PetscError::other(format!(
                "-{prefix}mat_type {other}: the operator is `aij` or `nest`"
            ))),
        }
    }
}

impl Options {
    /// Options of the database that nothing has read, restricted to names
    /// starting with one of `prefixes` (without the leading `-`), as
    /// `-options_left` would list them.
    pub fn unused(prefixes: &[&str]) -> Vec<String> {
        let mut n: sys::PetscInt = 0;
        let mut names: *mut *mut std::os::raw::c_char = std::ptr::null_mut();
        let mut values: *mut *mut std::os::raw::c_char = std::ptr::null_mut();
        let code = unsafe { sys::PetscOptionsLeftGet(std::ptr::null_mut(), &mut n, &mut names, &mut values) };
        if code != 0 || n <= 0 {
            return Vec::new();
        }
        let mut out = Vec::new();
        for i in 0..n as usize {
            let name = unsafe { std::ffi::CStr::from_ptr(*names.add(i)) }
                .to_string_lossy()
                .into_owned();
            if prefixes.iter().any(|p| name.starts_with(p)) {
                out.push(name);
            }
        }
        unsafe { sys::PetscOptionsLeftRestore(std::ptr::null_mut(), &mut n, &mut names, &mut values) };
        out
    }
}

/// Split "-a 1 -b -c x" into [("-a", Some("1")), ("-b", None), ("-c", Some("x"))].
/// A token is a value when it does not start with '-' followed by a letter
/// (so negative numbers are values).
pub fn parse_option_string(s: &str) -> Result<Vec<(String, Option<String>)>, PetscError> {
    let is_name = |t: &str| t.starts_with('-') && t[1..].chars().next().is_some_and(|c| c.is_ascii_alphabetic());
    let mut out: Vec<(String, Option<String>)> = Vec::new();
    for tok in s.split_whitespace() {
        if is_name(tok) {
            out.push((tok.to_owned(), None));
        } else if let Some(last) = out.last_mut() {
            if last.1.is_some() {
                return Err(PetscError::other(format!("option value `{tok}` follows another value")));
            }
            last.1 = Some(tok.to_owned());
        } else {
            return Err(PetscError::other(format!(
                "`{tok}` is not a PETSc option (options start with -)"
            )));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn splits_names_and_values() {
        let v = parse_option_string("-a 1 -b -c -2.5 -d x").unwrap();
        assert_eq!(v.len(), 4);
        assert_eq!(v[0], ("-a".into(), Some("1".into())));
        assert_eq!(v[1], ("-b".into(), None));
        assert_eq!(v[2], ("-c".into(), Some("-2.5".into())));
        assert!(parse_option_string("x -a").is_err());
        assert!(parse_option_string("-a 1 2").is_err());
    }
}
