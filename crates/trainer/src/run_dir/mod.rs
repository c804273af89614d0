//! What a run leaves in its directory `RUN_DIR = <run.out_dir>/<run.name>`, written between steps and read on
//! `--resume`: checkpoints with their state ([`checkpoint`]), the one-trainer-per-directory lock ([`lock`]), the
//! TensorBoard event files ([`tensorboard`]); and `trainer export`, which reads a checkpoint back and writes the
//! network for inference ([`export`]). (`config.toml` and `summary.json` are written by `run/`.)

pub mod checkpoint;
pub mod export;
pub mod lock;
pub mod tensorboard;
