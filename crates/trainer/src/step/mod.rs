//! One optimizer step, what the loop of `run/training_loop.rs` calls for each group of batches: the forward pass,
//! the losses of paper §III-C ([`losses`]) and the backward pass on one device ([`train_step`]), on one or several
//! devices with the gradients accumulated ([`executor`]), the NaN/inf guard ([`nonfinite`]), global-norm clipping
//! and the update ([`optimizer`]), and the learning rate of the step ([`schedule`]).

pub mod executor;
pub mod losses;
pub mod nonfinite;
pub mod optimizer;
pub mod schedule;
pub mod train_step;
