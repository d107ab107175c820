//! Input and output: HDF5/XDMF fields, CSV time series, JSON summaries.

pub mod checkpoint;
pub mod dense;
pub mod hdf5;
mod hdf5_sys;
pub mod output;
pub mod run_dir;

pub use output::{write_atomic, FieldWriter, TimeSeries};
