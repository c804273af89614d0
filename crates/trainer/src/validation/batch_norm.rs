//! BatchNorm statistics recomputed at fixed weights before a validation ("precise BN": Wu & Johnson, *Rethinking
//! "Batch" in BatchNorm*, 2021; detectron2's `update_bn_stats`, PyTorch's `swa_utils.update_bn`).
//!
//! Training keeps each BatchNorm's running mean and variance as an exponential average with momentum 0.1, i.e. over
//! the last ~10 batches, taken while the weights still move. With batch size 1 and varied scenes that average is
//! the statistics of whichever few samples came last, and the validation figures (which use it) swing with them.
//! Here the weights are held fixed and every layer's statistics become the plain mean of its batch statistics over
//! a fixed set of training samples. Only the running statistics change: the weights, the optimizer and the training
//! forward pass (which normalises with the batch's own statistics) do not.
//!
//! burn offers no hook into a layer's batch statistics; a training-mode forward pass writes
//! `r ← (1 − m)·r + m·s` into each layer's `RunningState`, so `s = (r_after − (1 − m)·r_before) / m` with the
//! network's [`BATCH_NORM_MOMENTUM`] `m`. That holds for a layer applied once per forward pass, which every
//! BatchNorm of M2Depth is (the FPN runs over all views as one batch); a test checks it on the network.

use std::collections::HashMap;
use std::sync::Arc;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::tensor::{Device, Tensor, TensorData};
use data::{MvsBatcher, MvsDataset};
use model::layers::BATCH_NORM_MOMENTUM;

use crate::data_pipeline::{LoadFailure, Loader};
use crate::error::TrainerError;
use crate::step::train_step::{TrainingModel, forward};

/// Every BatchNorm running statistic of a module, by parameter id (host copies, f64).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunningStats(HashMap<ParamId, Stat>);

/// One running statistic.
#[derive(Clone, Debug, PartialEq)]
struct Stat {
    values: Vec<f64>,
    shape: Vec<usize>,
    /// `running_mean` or `running_var`.
    field: String,
}

impl RunningStats {
    /// Reads them (after merging the pending per-thread updates: `valid()` does that).
    pub fn read<M: Module>(module: &M) -> Self {
        let mut reader = Reader { path: Vec::new(), stats: HashMap::new() };
        module.valid().visit(&mut reader);
        Self(reader.stats)
    }

    /// Number of statistics tensors (two per BatchNorm).
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Whether the module has no BatchNorm.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The same statistics, every value set to `value`.
    pub fn filled(&self, value: f64) -> Self {
        Self(self.0.iter().map(|(id, s)| (*id, Stat { values: vec![value; s.values.len()], ..s.clone() })).collect())
    }

    /// One statistic's values.
    pub fn get(&self, id: &ParamId) -> Option<&[f64]> {
        self.0.get(id).map(|s| s.values.as_slice())
    }

    /// The values of the statistics whose field is `name` (`running_mean` or `running_var`), in no particular
    /// order.
    pub fn named(&self, name: &str) -> Vec<&[f64]> {
        self.0.values().filter(|s| s.field == name).map(|s| s.values.as_slice()).collect()
    }

    /// The ids, in no particular order.
    pub fn ids(&self) -> impl Iterator<Item = &ParamId> {
        self.0.keys()
    }

    /// Writes them into `module`'s running statistics (shared with its clones, as burn's `RunningState` is).
    pub fn write<M: Module>(&self, module: M) -> M {
        module.map(&mut Writer { path: Vec::new(), stats: &self.0 })
    }
}

pub(crate) fn is_running_stat(path: &[String]) -> bool {
    path.last().is_some_and(|name| model::layers::is_running_stat(name))
}

struct Reader {
    path: Vec<String>,
    stats: HashMap<ParamId, Stat>,
}

impl ModuleVisitor for Reader {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if is_running_stat(&self.path) {
            let tensor = param.val();
            let shape = tensor.dims().to_vec();
            let values = tensor.to_data().convert::<f64>().try_to_vec::<f64>().unwrap_or_default();
            let field = self.path.last().cloned().unwrap_or_default();
            self.stats.insert(param.id, Stat { values, shape, field });
        }
    }
}

struct Writer<'a> {
    path: Vec<String>,
    stats: &'a HashMap<ParamId, Stat>,
}

impl ModuleMapper for Writer<'_> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        match self.stats.get(&param.id) {
            Some(stat) if is_running_stat(&self.path) && stat.shape.len() == D => {
                let id = param.id;
                let old = param.val();
                let device = old.device();
                let data = TensorData::new(stat.values.clone(), stat.shape.clone()).convert_dtype(old.dtype());
                Param::initialized(id, Tensor::from_data(data, &device))
            }
            _ => param,
        }
    }
}

/// The batch statistics one training-mode forward pass produced, from the running statistics before and after it.
pub fn batch_statistics(before: &RunningStats, after: &RunningStats, momentum: f64) -> RunningStats {
    let mut out = HashMap::new();
    for (id, b) in &before.0 {
        if let Some(a) = after.0.get(id) {
            let values = b.values.iter().zip(&a.values).map(|(b, a)| (a - (1.0 - momentum) * b) / momentum).collect();
            out.insert(*id, Stat { values, ..b.clone() });
        }
    }
    RunningStats(out)
}

/// Replaces every BatchNorm's running statistics of `module` by the mean of the batch statistics that `run` (one
/// training-mode forward pass of the module on one input) produces over `inputs`, at fixed weights and without
/// tracking a gradient. Returns the number of inputs averaged (0: nothing changed).
pub fn average_batch_statistics<M: Module, T>(
    module: &M,
    inputs: impl IntoIterator<Item = T>,
    mut run: impl FnMut(&M, T) -> Result<(), TrainerError>,
) -> Result<usize, TrainerError> {
    // Parameters untracked: no graph is kept, while the layers still take their training path. The running
    // statistics are shared between a module and its clones, so what `probe`'s forward passes write, and what is
    // written through it at the end, is `module`'s.
    let probe = module.clone().no_grad();
    let mut sums: Option<RunningStats> = None;
    let mut count = 0usize;
    for input in inputs {
        let before = RunningStats::read(&probe);
        run(&probe, input)?;
        let s = batch_statistics(&before, &RunningStats::read(&probe), BATCH_NORM_MOMENTUM);
        sums = Some(match sums {
            None => s,
            Some(mut acc) => {
                for (id, stat) in s.0 {
                    if let Some(sum) = acc.0.get_mut(&id) {
                        sum.values.iter_mut().zip(stat.values).for_each(|(a, b)| *a += b);
                    }
                }
                acc
            }
        });
        count += 1;
    }
    if let Some(mut mean) = sums {
        for stat in mean.0.values_mut() {
            stat.values.iter_mut().for_each(|x| *x /= count as f64);
        }
        let _ = mean.write(probe);
    }
    Ok(count)
}

/// [`average_batch_statistics`] of the network over the training samples `indices` of `dataset`, in batches of
/// `batch`, on `device` (an autodiff device: BatchNorm normalises with batch statistics only there). Samples that
/// fail to load are left out (training reports them); returns the number of batches averaged.
pub fn recompute_statistics(
    model: &TrainingModel,
    dataset: &Arc<MvsDataset>,
    indices: &[usize],
    batch: usize,
    workers: usize,
    device: &Device,
) -> Result<usize, TrainerError> {
    let loaded = Loader::start(dataset.clone(), crate::data_pipeline::chunks(indices, batch, true), workers);
    let usable = loaded.filter(|l| !matches!(l, Err(LoadFailure::Bad(_))));
    average_batch_statistics(model, usable, |probe, loaded| {
        let samples = match loaded {
            Ok(samples) => samples,
            Err(LoadFailure::Fatal(e)) => return Err(e),
            Err(LoadFailure::Bad(_)) => return Ok(()),
        };
        let input = MvsBatcher.try_batch(samples, device)?;
        drop(forward(probe, &input)?);
        Ok(())
    })
}

/// `samples` training indices spread evenly over a split of `len` (the same ones at every call).
pub fn spread_indices(len: usize, samples: usize) -> Vec<usize> {
    let n = samples.min(len);
    (0..n).map(|i| i * len / n.max(1)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::BatchNorm;

    use crate::config::TrainConfig;
    use crate::data_pipeline::open_splits;
    use crate::run::model_build::build_training_model;

    fn channel_moments(x: &[f32], shape: [usize; 4], c: usize) -> (f64, f64) {
        let [b, ch, h, w] = shape;
        let vals: Vec<f64> = (0..b).flat_map(|n| (0..h * w).map(move |i| x[(n * ch + c) * h * w + i] as f64)).collect();
        let mean = vals.iter().sum::<f64>() / vals.len() as f64;
        let var = vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / vals.len() as f64;
        (mean, var)
    }

    #[test]
    fn the_recomputed_statistics_are_the_mean_of_every_batchs_own() {
        let device = Device::flex().autodiff();
        let bn: BatchNorm = model::layers::batch_norm(3, &device);
        let shape = [2, 3, 4, 5];
        let n = shape.iter().product::<usize>();
        // Four batches with different means and spreads per channel.
        let batches: Vec<Vec<f32>> = (0..4)
            .map(|k| (0..n).map(|i| ((i * 37 + k * 11) % 17) as f32 * (1.0 + k as f32) - 3.0 * k as f32).collect())
            .collect();
        let count = average_batch_statistics(&bn, batches.clone(), |bn, x| {
            let _ = bn.forward(Tensor::<4>::from_data(TensorData::new(x, shape), &device));
            Ok(())
        })
        .unwrap();
        assert_eq!(count, 4);
        let stats = RunningStats::read(&bn);
        let (mean, var) = (stats.named("running_mean")[0], stats.named("running_var")[0]);
        for c in 0..3 {
            let moments: Vec<(f64, f64)> = batches.iter().map(|x| channel_moments(x, shape, c)).collect();
            let want_mean = moments.iter().map(|m| m.0).sum::<f64>() / 4.0;
            // burn's running variance is the biased one (PyTorch keeps the unbiased m / (m − 1) times it).
            let want_var = moments.iter().map(|m| m.1).sum::<f64>() / 4.0;
            assert!((mean[c] - want_mean).abs() < 1e-4 * (1.0 + want_mean.abs()), "{c}: {} vs {want_mean}", mean[c]);
            assert!((var[c] - want_var).abs() < 1e-4 * (1.0 + want_var), "{c}: {} vs {want_var}", var[c]);
        }
    }

    #[test]
    fn every_batch_norm_of_the_network_runs_once_per_forward_pass() {
        let root = std::env::temp_dir().join(format!("m2depth-precise-bn-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let mut config = TrainConfig::quickstart();
        config.data.root = root.clone();
        config.data.synthetic.train_scenes = 1;
        config.data.synthetic.views_per_scene = 3;
        config.data.synthetic.supersampling = 1;
        config.data.synthetic.transfer_scenes = 0;
        let splits = open_splits(&config, &|_| {}).unwrap();
        let device = Device::flex().autodiff();
        let model = build_training_model(&config, &device).unwrap().no_grad();
        let stats = RunningStats::read(&model);
        assert!(stats.len() >= 40, "the network's BatchNorms are found: {}", stats.len());
        let sample = splits.train.load(0).unwrap();
        let input = MvsBatcher.try_batch(vec![sample], &device).unwrap();
        let after_from = |value: f64| {
            let _ = stats.filled(value).write(model.clone());
            drop(forward(&model, &input).unwrap());
            RunningStats::read(&model)
        };
        let (from0, from1) = (after_from(0.0), after_from(1.0));
        // Applied k times, r ← (1 − m)^k·r + …: starting one higher leaves it (1 − m)^k higher.
        for id in stats.ids() {
            for (a, b) in from0.get(id).unwrap().iter().zip(from1.get(id).unwrap()) {
                assert!((b - a - (1.0 - BATCH_NORM_MOMENTUM)).abs() < 1e-4, "{id}: {a} → {b}");
            }
        }
        let _ = std::fs::remove_dir_all(&root);
    }
}
