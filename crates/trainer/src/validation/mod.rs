//! What the loop measures between steps, at fixed weights: the held-out split's metrics, loss and pictures
//! ([`held_out`]), the generated transfer and stress families and the given prior's own error next to them
//! ([`families`]), the BatchNorm statistics recomputed before each validation ([`batch_norm`]), and the
//! TensorBoard pictures ([`visuals`]).

pub mod batch_norm;
pub mod families;
pub mod held_out;
pub mod visuals;
