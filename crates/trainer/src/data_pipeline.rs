//! Samples for the loop: the splits (generating synthetic scenes on first use), a reproducible order per epoch,
//! and a loader that reads the next batches on background threads while the current one trains.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use data::{MvsDataset, MvsSample};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::checkpoint::BadSample;
use crate::config::DatasetKind;
use crate::config::PriorSource;
use crate::config::TrainConfig;
use crate::config::data::has_scenes;
use crate::error::TrainerError;

/// The training split and, when configured, the validation split.
pub struct Splits {
    /// Training samples.
    pub train: Arc<MvsDataset>,
    /// Held-out samples.
    pub val: Option<Arc<MvsDataset>>,
    /// The held-out transfer family (`data.synthetic.transfer_scenes`).
    pub transfer: Option<Arc<MvsDataset>>,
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
                return Err(TrainerError::DataMismatch(format!("{} holds no synthetic scenes", root.display())));
            }
            log(&format!("generating {} synthetic scenes into {} (first run)", synth.scenes, root.display()));
            data::synth::generate(&synth, &root)?;
        }
    }
    let precomputed = config.model.mono_prior.source == PriorSource::Precomputed;
    let train = MvsDataset::open(d.train_dataset(config.run.seed, precomputed))?;
    let val = match d.val_dataset(config.run.seed, precomputed) {
        Some(c) => Some(Arc::new(MvsDataset::open(c)?)),
        None => None,
    };
    // The transfer family is opened by the caller (`transfer::open_transfer` builds on this module).
    Ok(Splits { train: Arc::new(train), val, transfer: None })
}

/// Refuses scenes generated with other settings than the recipe's (a stale folder from another recipe would
/// otherwise be trained on silently).
pub(crate) fn check_manifest(root: &std::path::Path, expected: &data::synth::SynthConfig) -> Result<(), TrainerError> {
    let path = root.join(data::synth::SYNTH_MANIFEST);
    let text = std::fs::read_to_string(&path).map_err(|e| TrainerError::io(&path, e))?;
    let found: data::synth::SynthConfig =
        serde_json::from_str(&text).map_err(|source| TrainerError::Json { path: path.clone(), source })?;
    let variety = |c: &data::synth::SynthConfig| match &c.variety {
        Some(v) => format!(", varied (fx/W {} … {})", v.f_over_w[0], v.f_over_w[1]),
        None => ", one fixed rig".to_string(),
    };
    if &found != expected {
        return Err(TrainerError::DataMismatch(format!(
            "{} holds synthetic scenes generated with other settings than `[data]`/`[data.synthetic]` ask for \
             ({} scenes of {}×{} with seed {}{}, expected {} of {}×{} with seed {}{}): delete the folder to \
             regenerate it, or point `data.root` elsewhere",
            root.display(),
            found.scenes,
            found.size[0],
            found.size[1],
            found.seed,
            variety(&found),
            expected.scenes,
            expected.size[0],
            expected.size[1],
            expected.seed,
            variety(expected)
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

/// Why a batch did not load.
#[derive(Debug)]
pub enum LoadFailure {
    /// Samples whose files are missing or malformed (the run's `data.on_bad_sample` decides).
    Bad(Vec<BadSample>),
    /// Anything else (a loader thread that panicked).
    Fatal(TrainerError),
}

type Loaded = Result<Vec<MvsSample>, LoadFailure>;

impl From<LoadFailure> for TrainerError {
    /// A held-out batch cannot skip a sample: the first bad file ends the validation.
    fn from(f: LoadFailure) -> Self {
        match f {
            LoadFailure::Bad(bad) => {
                TrainerError::BadSample(bad.into_iter().next().map(|b| b.error).unwrap_or_default())
            }
            LoadFailure::Fatal(e) => e,
        }
    }
}

fn bad_sample(index: usize, e: &data::DataError) -> BadSample {
    BadSample { index, file: e.path().map(std::path::Path::to_path_buf), error: e.to_string() }
}

/// Loads `indices`, collecting every sample that fails.
fn load_indices(dataset: &MvsDataset, indices: &[usize]) -> Loaded {
    let mut out = Vec::with_capacity(indices.len());
    let mut bad = Vec::new();
    for &i in indices {
        match dataset.load(i) {
            Ok(s) => out.push(s),
            Err(e) => bad.push(bad_sample(i, &e)),
        }
    }
    if bad.is_empty() { Ok(out) } else { Err(LoadFailure::Bad(bad)) }
}

/// The start-up pre-flight: every sample of both splits described from its files (`MvsDataset::describe`:
/// each file exists, cams parsed, image and PFM headers read and their sizes compared; no pixel decoded), the
/// precomputed prior's presence when the recipe reads priors. Returns the bad training samples; a bad held-out
/// sample is an error (validation cannot skip one).
pub fn preflight(config: &TrainConfig, splits: &Splits, log: &dyn Fn(&str)) -> Result<Vec<BadSample>, TrainerError> {
    let started = std::time::Instant::now();
    let precomputed = config.model.mono_prior.source == PriorSource::Precomputed;
    let check = |ds: &MvsDataset| -> Vec<BadSample> {
        (0..ds.len())
            .filter_map(|i| match ds.describe(i) {
                Ok(d) if precomputed && d.mono_prior_path.is_none() => {
                    let path = data::datasets::mono_prior_path(&ds.config().root, &d.scan, d.ref_view);
                    let e = data::DataError::Missing {
                        path,
                        why: "the precomputed monocular prior of the reference view (mono_prior = \"precomputed\")"
                            .into(),
                    };
                    Some(bad_sample(i, &e))
                }
                Ok(_) => None,
                Err(e) => Some(bad_sample(i, &e)),
            })
            .collect()
    };
    let bad = check(&splits.train);
    let mut held_out = 0;
    if let Some(val) = &splits.val {
        let bad_val = check(val);
        if let Some(first) = bad_val.first() {
            return Err(TrainerError::BadSample(format!(
                "pre-flight: held-out sample {} is unreadable: {}{} (`--no-preflight` skips this check)",
                first.index,
                first.error,
                if bad_val.len() > 1 {
                    format!(" ({} bad held-out samples in all)", bad_val.len())
                } else {
                    String::new()
                }
            )));
        }
        held_out = val.len();
    }
    log(&format!(
        "pre-flight: {} training and {held_out} held-out samples checked (files exist, headers read) in {:.1} s{}",
        splits.train.len(),
        started.elapsed().as_secs_f64(),
        if bad.is_empty() { String::new() } else { format!("; {} bad training samples", bad.len()) }
    ));
    Ok(bad)
}

/// Loads index batches in order, `workers` samples at a time, up to two batches ahead.
pub struct Loader {
    rx: Option<Receiver<Loaded>>,
    handle: Option<JoinHandle<()>>,
    inline: Option<(Arc<MvsDataset>, std::vec::IntoIter<Vec<usize>>)>,
}

fn load_batch(dataset: &MvsDataset, indices: &[usize], workers: usize) -> Loaded {
    if workers <= 1 || indices.len() == 1 {
        return load_indices(dataset, indices);
    }
    std::thread::scope(|s| {
        let per = indices.len().div_ceil(workers);
        let handles: Vec<_> = indices.chunks(per).map(|part| s.spawn(move || load_indices(dataset, part))).collect();
        let mut out = Vec::with_capacity(indices.len());
        let mut bad = Vec::new();
        for h in handles {
            match h.join().map_err(|_| LoadFailure::Fatal(TrainerError::Invalid("a loader thread panicked".into())))? {
                Ok(samples) => out.extend(samples),
                Err(LoadFailure::Bad(b)) => bad.extend(b),
                Err(fatal) => return Err(fatal),
            }
        }
        if bad.is_empty() { Ok(out) } else { Err(LoadFailure::Bad(bad)) }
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
