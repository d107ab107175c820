//! Coupling algorithms between the fields and the time scales.

pub mod anderson;
pub mod multiscale;
pub mod periodic;
