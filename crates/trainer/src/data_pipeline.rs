//! Samples for the loop: the splits (generating synthetic scenes on first use), a reproducible order per epoch,
//! and a loader that reads the next batches on background threads while the current one trains.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use data::{MvsDataset, MvsSample};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::config::TrainConfig;
use crate::data_config::{DatasetKind, has_scenes};
use crate::error::TrainerError;
use crate::model_config::PriorSource;

/// The training split and, when configured, the validation split.
pub struct Splits {
    /// Training samples.
    pub train: Arc<MvsDataset>,
    /// Held-out samples.
    pub val: Option<Arc<MvsDataset>>,
}

fn data_err(e: data::DataError) -> TrainerError {
    TrainerError::Data(e.to_string())
}

/// Opens both splits; `synthetic` scenes are generated first when their folder holds none.
pub fn open_splits(config: &TrainConfig, log: &dyn Fn(&str)) -> Result<Splits, TrainerError> {
    let d = &config.data;
    if d.kind == DatasetKind::Synthetic {
        for validation in [false, true] {
            let root = d.split_root(validation);
            let synth = d.synth_config(validation);
            if has_scenes(&root) {
                check_manifest(&root, &synth)?;
                continue;
            }
            if !d.synthetic.generate_if_missing {
                return Err(TrainerError::Data(format!("{} holds no synthetic scenes", root.display())));
            }
            log(&format!("generating {} synthetic scenes into {} (first run)", synth.scenes, root.display()));
            data::synth::generate(&synth, &root).map_err(data_err)?;
        }
    }
    let precomputed = config.model.mono_prior == PriorSource::Precomputed;
    let train = MvsDataset::open(d.train_dataset(config.run.seed, precomputed)).map_err(data_err)?;
    let val = match d.val_dataset(config.run.seed, precomputed) {
        Some(c) => Some(Arc::new(MvsDataset::open(c).map_err(data_err)?)),
        None => None,
    };
    Ok(Splits { train: Arc::new(train), val })
}

/// Refuses scenes generated with other settings than the recipe's (a stale folder from another recipe would
/// otherwise be trained on silently).
fn check_manifest(root: &std::path::Path, expected: &data::synth::SynthConfig) -> Result<(), TrainerError> {
    let path = root.join(data::synth::SYNTH_MANIFEST);
    let text = std::fs::read_to_string(&path).map_err(|e| TrainerError::io(&path, e))?;
    let found: data::synth::SynthConfig =
        serde_json::from_str(&text).map_err(|e| TrainerError::Data(format!("{}: {e}", path.display())))?;
    if &found != expected {
        return Err(TrainerError::Data(format!(
            "{} holds synthetic scenes generated with other settings than `[data]`/`[data.synthetic]` ask for \
             ({} scenes of {}×{} with seed {}, expected {} of {}×{} with seed {}): delete the folder to regenerate \
             it, or point `data.root` elsewhere",
            root.display(),
            found.scenes,
            found.size[0],
            found.size[1],
            found.seed,
            expected.scenes,
            expected.size[0],
            expected.size[1],
            expected.seed
        )));
    }
    Ok(())
}

/// The order of the training samples in `epoch`: a permutation drawn from (seed, epoch) alone, so a resumed run
/// recomputes it.
pub fn epoch_order(len: usize, seed: u64, epoch: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..len).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (epoch as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    order.shuffle(&mut rng);
    order
}

/// Consecutive chunks of `batch` indices of `order`; a last incomplete chunk is dropped (training) or kept
/// (validation).
pub fn chunks(order: &[usize], batch: usize, keep_partial: bool) -> Vec<Vec<usize>> {
    order.chunks(batch).filter(|c| keep_partial || c.len() == batch).map(<[usize]>::to_vec).collect()
}

type Loaded = Result<Vec<MvsSample>, TrainerError>;

/// Loads index batches in order, `workers` samples at a time, up to two batches ahead.
pub struct Loader {
    rx: Option<Receiver<Loaded>>,
    handle: Option<JoinHandle<()>>,
    inline: Option<(Arc<MvsDataset>, std::vec::IntoIter<Vec<usize>>)>,
}

fn load_batch(dataset: &MvsDataset, indices: &[usize], workers: usize) -> Loaded {
    if workers <= 1 || indices.len() == 1 {
        return indices.iter().map(|&i| dataset.load(i).map_err(data_err)).collect();
    }
    std::thread::scope(|s| {
        let per = indices.len().div_ceil(workers);
        let handles: Vec<_> = indices
            .chunks(per)
            .map(|part| s.spawn(move || part.iter().map(|&i| dataset.load(i).map_err(data_err)).collect::<Loaded>()))
            .collect();
        let mut out = Vec::with_capacity(indices.len());
        for h in handles {
            out.extend(h.join().map_err(|_| TrainerError::Data("a loader thread panicked".into()))??);
        }
        Ok(out)
    })
}

impl Loader {
    /// Starts loading `batches` of `dataset` (with `workers` = 0 they are loaded when asked for).
    pub fn start(dataset: Arc<MvsDataset>, batches: Vec<Vec<usize>>, workers: usize) -> Self {
        if workers == 0 {
            return Self { rx: None, handle: None, inline: Some((dataset, batches.into_iter())) };
        }
        let (tx, rx): (SyncSender<Loaded>, Receiver<Loaded>) = sync_channel(2);
        let handle = std::thread::spawn(move || {
            for indices in batches {
                if tx.send(load_batch(&dataset, &indices, workers)).is_err() {
                    break;
                }
            }
        });
        Self { rx: Some(rx), handle: Some(handle), inline: None }
    }
}

impl Iterator for Loader {
    type Item = Loaded;

    fn next(&mut self) -> Option<Loaded> {
        if let Some((dataset, batches)) = &mut self.inline {
            let indices = batches.next()?;
            return Some(load_batch(dataset, &indices, 1));
        }
        self.rx.as_ref()?.recv().ok()
    }
}

impl Drop for Loader {
    fn drop(&mut self) {
        // Closing the channel stops the producer after its current batch.
        self.rx.take();
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epoch_orders_are_permutations_that_differ_by_epoch_and_repeat_by_seed() {
        let a = epoch_order(50, 7, 0);
        let mut sorted = a.clone();
        sorted.sort();
        assert_eq!(sorted, (0..50).collect::<Vec<_>>());
        assert_eq!(a, epoch_order(50, 7, 0));
        assert_ne!(a, epoch_order(50, 7, 1));
        assert_ne!(a, epoch_order(50, 8, 0));
    }

    #[test]
    fn chunks_drop_or_keep_the_partial_batch() {
        assert_eq!(chunks(&[1, 2, 3, 4, 5], 2, false), vec![vec![1, 2], vec![3, 4]]);
        assert_eq!(chunks(&[1, 2, 3, 4, 5], 2, true), vec![vec![1, 2], vec![3, 4], vec![5]]);
    }
}
