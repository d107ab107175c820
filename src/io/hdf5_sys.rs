//! Raw bindgen output for HDF5; nothing else lives here.
#![allow(non_upper_case_globals, non_camel_case_types, non_snake_case, dead_code, clippy::all)]
use mpi::ffi::*;
include!(concat!(env!("OUT_DIR"), "/hdf5_bindings.rs"));
