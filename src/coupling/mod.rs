//! Coupling algorithms between the fields and the time scales.

pub mod anderson;
pub mod fsi;
pub mod multiscale;
pub mod periodic;
