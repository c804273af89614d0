//! Samples for the loop: the splits (generating synthetic scenes on first use), a reproducible order per epoch,
//! and a loader that reads the next batches on background threads while the current one trains.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use data::{MvsDataset, MvsSample};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::config::DatasetKind;
use crate::config::PriorSource;
use crate::config::TrainConfig;
use crate::config::data::has_scenes;
use crate::error::{BadSampleError, DataMismatch, LoaderFault, TrainerError};
use crate::run_dir::checkpoint::BadSample;

/// The training split and, when configured, the validation split.
pub struct Splits {
    /// Training samples.
    pub train: Arc<MvsDataset>,
    /// Held-out samples.
    pub val: Option<Arc<MvsDataset>>,
    /// The held-out transfer family (`data.synthetic.transfer_scenes`).
    pub transfer: Option<Arc<MvsDataset>>,
    /// The stress families validated next to the prior (`data.synthetic.stress_families`).
    pub stress: Vec<(data::synth::StressFamily, Arc<MvsDataset>)>,
}

/// Opens both splits; `synthetic` scenes are generated first when their folder holds none.
pub fn open_splits(config: &TrainConfig, log: &dyn Fn(&str)) -> Result<Splits, TrainerError> {
    let d = &config.data;
    if d.kind == DatasetKind::Synthetic {
        for validation in [false, true] {
            generate_or_check(&d.split_root(validation), &d.synth_config(validation), "synthetic", config, log)?;
        }
        for &family in d.train_families() {
            let what = format!("`{family}` training");
            generate_or_check(&d.train_family_root(family), &d.train_family_synth_config(family), &what, config, log)?;
        }
    }
    let precomputed = config.model.mono_prior.source == PriorSource::Precomputed;
    let train = MvsDataset::open(d.train_dataset(config.run.seed, precomputed))?;
    let val = match d.val_dataset(config.run.seed, precomputed) {
        Some(c) => Some(Arc::new(MvsDataset::open(c)?)),
        None => None,
    };
    // The transfer and stress families are opened by the caller (`transfer::open_transfer`, `open_stress` build
    // on this module).
    Ok(Splits { train: Arc::new(train), val, transfer: None, stress: Vec::new() })
}

/// Generated scenes at `root`: their manifest checked against `synth`, or generated first when the folder holds
/// none (and the recipe allows it); `what` names them in the log line ("generating 2 {what} scenes into …").
pub(crate) fn generate_or_check(
    root: &std::path::Path,
    synth: &data::synth::SynthConfig,
    what: &str,
    config: &TrainConfig,
    log: &dyn Fn(&str),
) -> Result<(), TrainerError> {
    if has_scenes(root) {
        check_manifest(root, synth)
    } else if config.data.synthetic.generate_if_missing {
        log(&format!("generating {} {what} scenes into {} (first run)", synth.scenes, root.display()));
        data::synth::generate(synth, root)?;
        Ok(())
    } else {
        Err(DataMismatch::NoScenes { root: root.to_path_buf() }.into())
    }
}

/// Refuses scenes generated with other settings than the recipe's (a stale folder from another recipe would
/// otherwise be trained on silently).
pub(crate) fn check_manifest(root: &std::path::Path, expected: &data::synth::SynthConfig) -> Result<(), TrainerError> {
    let path = root.join(data::synth::SYNTH_MANIFEST);
    let text = std::fs::read_to_string(&path).map_err(|e| TrainerError::io(&path, e))?;
    let found: data::synth::SynthConfig =
        serde_json::from_str(&text).map_err(|source| TrainerError::Json { path: path.clone(), source })?;
    // Compared as read back: serde_json's float parsing may land one ulp off a value it wrote (ln 1.1 of the
    // `local_field` family does), so the recipe's settings go through the same write and read first.
    let json = |source| TrainerError::Json { path: path.clone(), source };
    let expected: data::synth::SynthConfig =
        serde_json::from_str(&serde_json::to_string(expected).map_err(json)?).map_err(json)?;
    let expected = &expected;
    if &found != expected {
        let (found, expected) = (Box::new(found), Box::new(expected.clone()));
        return Err(DataMismatch::OtherScenes { root: root.to_path_buf(), found, expected }.into());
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

/// A sample that failed to load: its index in its split and the data crate's error (which names the file).
#[derive(Debug)]
pub struct BadLoad {
    /// Index in the split.
    pub index: usize,
    /// Why it failed.
    pub error: data::DataError,
}

impl BadLoad {
    /// The record a run keeps of it (`state.json`: the index, the file and the message).
    pub fn record(&self) -> BadSample {
        BadSample {
            index: self.index,
            file: self.error.path().map(std::path::Path::to_path_buf),
            error: self.error.to_string(),
        }
    }
}

/// Why a batch did not load.
#[derive(Debug)]
pub enum LoadFailure {
    /// Samples whose files are missing or malformed (the run's `data.on_bad_sample` decides).
    Bad(Vec<BadLoad>),
    /// Anything else (a loader thread that panicked).
    Fatal(TrainerError),
}

type Loaded = Result<Vec<MvsSample>, LoadFailure>;

impl From<LoadFailure> for TrainerError {
    /// A held-out batch cannot skip a sample: the first bad file ends the validation.
    fn from(f: LoadFailure) -> Self {
        match f {
            LoadFailure::Bad(bad) => match bad.into_iter().next() {
                Some(BadLoad { index, error }) => BadSampleError::HeldOut { index, source: error }.into(),
                None => TrainerError::Loader(LoaderFault::EndedEarly),
            },
            LoadFailure::Fatal(e) => e,
        }
    }
}

/// Loads `indices`, collecting every sample that fails.
fn load_indices(dataset: &MvsDataset, indices: &[usize]) -> Loaded {
    let mut out = Vec::with_capacity(indices.len());
    let mut bad = Vec::new();
    for &i in indices {
        match dataset.load(i) {
            Ok(s) => out.push(s),
            Err(error) => bad.push(BadLoad { index: i, error }),
        }
    }
    if bad.is_empty() { Ok(out) } else { Err(LoadFailure::Bad(bad)) }
}

/// The start-up pre-flight: every sample of both splits described from its files (`MvsDataset::describe`:
/// each file exists, cams parsed, image and PFM headers read and their sizes compared; no pixel decoded), the
/// precomputed prior's presence when the recipe reads priors. Returns the bad training samples; a bad held-out
/// sample is an error (validation cannot skip one).
pub fn preflight(config: &TrainConfig, splits: &Splits, log: &dyn Fn(&str)) -> Result<Vec<BadLoad>, TrainerError> {
    let started = std::time::Instant::now();
    let precomputed = config.model.mono_prior.source == PriorSource::Precomputed;
    let check = |ds: &MvsDataset| -> Vec<BadLoad> {
        (0..ds.len())
            .filter_map(|i| match ds.describe(i) {
                Ok(d) if precomputed && d.mono_prior_path.is_none() => {
                    let path = match ds.mono_prior_file(i) {
                        Ok(path) => path,
                        Err(error) => return Some(BadLoad { index: i, error }),
                    };
                    let error = data::DataError::Missing {
                        path,
                        why: "the precomputed monocular prior of the reference view (mono_prior = \"precomputed\")"
                            .into(),
                    };
                    Some(BadLoad { index: i, error })
                }
                Ok(_) => None,
                Err(error) => Some(BadLoad { index: i, error }),
            })
            .collect()
    };
    let bad = check(&splits.train);
    let mut held_out = 0;
    if let Some(val) = &splits.val {
        let bad_val = check(val);
        let count = bad_val.len();
        if let Some(first) = bad_val.into_iter().next() {
            return Err(BadSampleError::HeldOutPreflight { index: first.index, source: first.error, count }.into());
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
            match h.join().map_err(|_| LoadFailure::Fatal(TrainerError::Loader(LoaderFault::Panicked)))? {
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
    fn training_families_join_the_training_split_in_folders_and_seeds_of_their_own() {
        use data::synth::StressFamily;
        let root = std::env::temp_dir().join(format!("m2depth-train-families-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let mut config = TrainConfig::quickstart();
        config.data.root = root.clone();
        let s = &mut config.data.synthetic;
        (s.train_scenes, s.views_per_scene, s.supersampling, s.transfer_scenes) = (1, 3, 1, 0);
        s.stress_families = vec![StressFamily::LocalField];
        s.train_families = vec![StressFamily::Textureless, StressFamily::LocalField];
        let logged = std::cell::RefCell::new(Vec::new());
        let log = |l: &str| logged.borrow_mut().push(l.to_string());
        let splits = open_splits(&config, &log).unwrap();
        assert_eq!(splits.train.len(), 3 * 3, "the training scene and one scene of each family, 3 references each");
        let local = config.data.train_family_root(StressFamily::LocalField);
        assert_eq!(local, root.join("train-families/local_field"));
        let written: data::synth::SynthConfig =
            serde_json::from_str(&std::fs::read_to_string(local.join(data::synth::SYNTH_MANIFEST)).unwrap()).unwrap();
        // The training split's settings, the family's changes, seed 0 + 100 + its index in StressFamily::ALL (4).
        let training = data::synth::SynthConfig { seed: 104, scenes: 1, ..config.data.synth_config(false) };
        let expect: data::synth::SynthConfig =
            serde_json::from_str(&serde_json::to_string(&StressFamily::LocalField.configure(training)).unwrap())
                .unwrap();
        assert_eq!(written, expect);
        // The last three samples are read from the family's folder, not from the training split's.
        let last = splits.train.describe(splits.train.len() - 1).unwrap();
        assert!(last.image_paths.iter().all(|p| p.starts_with(&local)), "{last:?}");
        // Other scenes than the family's validation scene (seed 0 + 10 + 4).
        let validation = root.join("stress/local_field");
        crate::validation::families::open_stress(&config, &|_| {}).unwrap();
        let prior = |r: &std::path::Path| std::fs::read(r.join("mono_priors/scan1/00000000.pfm")).unwrap();
        assert_ne!(prior(&local), prior(&validation));
        // Generated on first use only.
        let generated = logged.borrow().len();
        open_splits(&config, &log).unwrap();
        assert_eq!(logged.borrow().len(), generated, "{:?}", logged.borrow());
        let _ = std::fs::remove_dir_all(&root);
    }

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
