//! One module per physical field.

pub mod diffusion;
