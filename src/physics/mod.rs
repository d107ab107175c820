//! One module per physical field.

pub mod kinetics;
pub mod materials;
pub mod transport;
