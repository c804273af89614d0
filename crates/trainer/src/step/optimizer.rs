//! Optimizer construction and global-norm gradient clipping: the global gradient norm (for clipping, as
//! PyTorch's `clip_grad_norm_`, and for the NaN/inf guard of `nonfinite.rs`), computed in one device read.
//!
//! burn's own `GradientClipping::Norm` clips each tensor separately; the MVS recipes clip the norm over all
//! parameters together, so this module does that itself.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::decay::WeightDecayConfig;
use burn::optim::{AdamConfig, AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Tensor;

use crate::config::{OptimConfig, OptimizerKind};

/// The configured optimizer over the whole module. Frozen parameters (the DFM) produce no gradients, and the
/// optimizer creates state only for parameters that receive one, so they get none.
pub fn build_optimizer(config: &OptimConfig) -> ModuleOptimizer {
    match config.optimizer {
        OptimizerKind::Adam => {
            let decay = (config.weight_decay > 0.0).then(|| WeightDecayConfig::new(config.weight_decay));
            AdamConfig::new()
                .with_beta_1(config.beta1)
                .with_beta_2(config.beta2)
                .with_epsilon(config.epsilon)
                .with_weight_decay(decay)
                .init()
        }
        OptimizerKind::Adamw => AdamWConfig::new()
            .with_beta_1(config.beta1)
            .with_beta_2(config.beta2)
            .with_epsilon(config.epsilon)
            .with_weight_decay(config.weight_decay)
            .init(),
    }
}

struct SquaredNorm<'a> {
    grads: &'a GradientsParams,
    sum: Option<Tensor<1>>,
}

impl ModuleVisitor for SquaredNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            let s = g.powi_scalar(2).sum();
            self.sum = Some(match self.sum.take() {
                Some(acc) => acc + s,
                None => s,
            });
        }
    }
}

struct Scale<'a> {
    grads: &'a mut GradientsParams,
    factor: f64,
}

impl ModuleVisitor for Scale<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(param.id) {
            self.grads.register::<D>(param.id, g * self.factor);
        }
    }
}

/// The L2 norm over all of `module`'s gradients in `grads` (NaN or inf when any gradient is); 0 without any.
pub fn global_grad_norm<M: Module>(module: &M, grads: &GradientsParams) -> f64 {
    let mut v = SquaredNorm { grads, sum: None };
    module.visit(&mut v);
    match v.sum {
        Some(s) => (s.into_scalar::<f32>() as f64).sqrt(),
        None => 0.0,
    }
}

/// Multiplies every gradient by `factor`.
pub fn scale_grads<M: Module>(module: &M, grads: &mut GradientsParams, factor: f64) {
    module.visit(&mut Scale { grads, factor });
}

/// Clips to `max_norm` when the global norm exceeds it (factor `max_norm / (norm + 1e-6)`, as PyTorch);
/// returns the norm before clipping.
pub fn clip_global_norm<M: Module>(module: &M, grads: &mut GradientsParams, max_norm: f64, norm: f64) -> f64 {
    if norm.is_finite() && norm > max_norm {
        scale_grads(module, grads, max_norm / (norm + 1e-6));
    }
    norm
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Param;
    use burn::tensor::{Device, TensorData};

    #[derive(Module, Debug)]
    struct Pair {
        a: Param<Tensor<1>>,
        b: Param<Tensor<2>>,
    }

    use crate::test_support::devices;

    #[derive(Module, Debug)]
    struct WithFrozen {
        trained: Pair,
        frozen: Pair,
    }

    fn pair(device: &Device, a: [f32; 2], b: [f32; 4]) -> Pair {
        Pair {
            a: Param::from_tensor(Tensor::from_data(TensorData::new(a.to_vec(), [2]), device)),
            b: Param::from_tensor(Tensor::from_data(TensorData::new(b.to_vec(), [2, 2]), device)),
        }
    }

    fn loss(p: &Pair) -> Tensor<1> {
        // d/da = 3, d/db = 4 at every element: global norm = sqrt(2·9 + 4·16) = sqrt(82).
        p.a.val().sum() * 3.0 + p.b.val().sum() * 4.0
    }

    #[test]
    fn global_norm_and_clipping_match_hand_computation() {
        for device in devices() {
            let device = device.autodiff();
            let p = pair(&device, [1.0, 2.0], [0.0; 4]);
            let mut grads = GradientsParams::from_grads(loss(&p).backward(), &p);
            let norm = global_grad_norm(&p, &grads);
            assert!((norm - 82f64.sqrt()).abs() < 1e-5, "{norm}");
            clip_global_norm(&p, &mut grads, 1.0, norm);
            let after = global_grad_norm(&p, &grads);
            assert!((after - 1.0).abs() < 1e-4, "{after}");
            let ga: Vec<f32> = grads.get::<1>(p.a.id).unwrap().to_data().try_to_vec::<f32>().unwrap();
            assert!((ga[0] as f64 - 3.0 / (82f64.sqrt() + 1e-6)).abs() < 1e-5);
        }
    }

    #[test]
    fn nan_gradient_gives_nan_norm() {
        let device = Device::flex().autodiff();
        let p = pair(&device, [1.0, -1.0], [1.0; 4]);
        let l = p.a.val().sqrt().sum() + p.b.val().sum();
        let grads = GradientsParams::from_grads(l.backward(), &p);
        assert!(!global_grad_norm(&p, &grads).is_finite());
    }

    #[test]
    fn frozen_parameters_get_no_optimizer_state() {
        for kind in [OptimizerKind::Adam, OptimizerKind::Adamw] {
            let device = Device::flex().autodiff();
            let m = WithFrozen {
                trained: pair(&device, [1.0, 2.0], [0.0; 4]),
                frozen: pair(&device, [1.0, 2.0], [0.0; 4]).no_grad(),
            };
            let l = loss(&m.trained) + loss(&m.frozen);
            let grads = GradientsParams::from_grads(l.backward(), &m);
            assert_eq!(grads.len(), 2);
            let config: OptimConfig = toml::from_str(&format!(
                "optimizer = \"{}\"\nlr = 0.1\nepochs = 1\nbatch_size = 1",
                match kind {
                    OptimizerKind::Adam => "adam",
                    OptimizerKind::Adamw => "adamw",
                }
            ))
            .unwrap();
            let mut optim = build_optimizer(&config);
            let before: Vec<f32> = m.frozen.a.val().to_data().try_to_vec::<f32>().unwrap();
            let m = optim.step(0.1, m, grads);
            let after: Vec<f32> = m.frozen.a.val().to_data().try_to_vec::<f32>().unwrap();
            assert_eq!(before, after);
            // As much optimizer state as for the trained pair alone: none for the frozen one.
            let alone = pair(&device, [1.0, 2.0], [0.0; 4]);
            let alone_grads = GradientsParams::from_grads(loss(&alone).backward(), &alone);
            let mut alone_optim = build_optimizer(&config);
            let _ = alone_optim.step(0.1, alone, alone_grads);
            assert!(!optim.to_record().is_empty());
            assert_eq!(optim.to_record().len(), alone_optim.to_record().len());
            let trained: Vec<f32> = m.trained.a.val().to_data().try_to_vec::<f32>().unwrap();
            assert!(trained[0] < 1.0);
        }
    }
}
