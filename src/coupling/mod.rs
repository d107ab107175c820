//! Coupling algorithms between the fields and the time scales.

pub mod periodic;
