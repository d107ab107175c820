//! One module per physical field.

pub mod kinetics;
pub mod materials;
pub mod solid;
pub mod transport;
