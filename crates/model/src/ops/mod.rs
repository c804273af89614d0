//! Tensor operations the modules share: resizing and the CPU lowering of convolutions.

pub mod conv;
pub mod resize;
