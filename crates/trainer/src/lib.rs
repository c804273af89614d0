//! M2Depth training: losses (paper §III-C), TOML recipes, the training loop with checkpoints and resume,
//! TensorBoard logs, and model export.

pub mod checkpoint;
pub mod config;
pub mod data_config;
pub mod data_pipeline;
pub mod error;
pub mod executor;
pub mod export;
pub mod lock;
pub mod losses;
pub mod model_build;
pub mod model_config;
pub mod nonfinite;
pub mod optim_config;
pub mod optimizer;
pub mod progress;
pub mod run;
pub mod schedule;
pub mod tensorboard;
pub mod train_loop;
pub mod train_step;
pub mod transfer;
pub mod validation;
pub mod visuals;

#[cfg(test)]
pub(crate) mod test_support;

pub use config::TrainConfig;
pub use error::TrainerError;
pub use run::{RunOptions, Summary};
pub use train_loop::train;
