//! A run from its start to its summary, the outermost layer of the loop: [`setup`] turns a recipe (or a run
//! directory to resume) into a set-up run — its directory and lock, devices, splits, the network a recipe asks for
//! ([`model_build`]), optimizer and schedule, the newest good checkpoint — and [`training_loop`] runs it: the
//! initial validation, the epochs of steps (each one `step/`), validation, checkpoints and logging between steps,
//! the final validation and `summary.json`. [`progress`] draws it on the console.

pub mod model_build;
pub mod progress;
pub mod setup;
pub mod training_loop;
