//! Helpers shared by the model's unit tests: the devices and reproducible data of [`kernels::test_support`], and a
//! gradient census of a module.

pub use kernels::test_support::*;

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Gradients, Tensor};

/// Every trainable (not frozen) float parameter of a module, by path, with the largest absolute value of its
/// gradient (`None`: no gradient at all).
pub fn gradient_census<M: Module>(module: &M, grads: &Gradients) -> Vec<(String, Option<f32>)> {
    summed_gradients(module, std::slice::from_ref(grads))
        .into_iter()
        .map(|(path, g)| (path, g.map(|g| g.iter().fold(0f32, |m, v| m.max(v.abs())))))
        .collect()
}

/// Every trainable (not frozen) parameter's gradient summed over several backward passes (`None`: no pass
/// reached it), by path.
pub fn summed_gradients<M: Module>(module: &M, passes: &[Gradients]) -> Vec<(String, Option<Vec<f32>>)> {
    struct Sum<'a> {
        passes: &'a [Gradients],
        path: Vec<String>,
        out: Vec<(String, Option<Vec<f32>>)>,
    }
    impl ModuleVisitor for Sum<'_> {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if !param.is_require_grad() {
                return; // frozen (the DFM): not trained
            }
            let parts = self.passes.iter().filter_map(|g| param.val().grad(g)).map(|g| to_vec(&g));
            let sum = parts.reduce(|a, b| a.iter().zip(&b).map(|(x, y)| x + y).collect());
            self.out.push((self.path.join("."), sum));
        }
    }
    let mut sum = Sum { passes, path: Vec::new(), out: Vec::new() };
    module.visit(&mut sum);
    sum.out
}

/// Panics naming every parameter whose gradient is missing, zero or not finite.
pub fn assert_all_parameters_learn<M: Module>(module: &M, grads: &Gradients, what: &str) {
    let census = gradient_census(module, grads);
    assert!(!census.is_empty(), "{what}: no parameters");
    let dead: Vec<_> = census
        .iter()
        .filter(|(_, g)| !matches!(g, Some(v) if *v > 0.0 && v.is_finite()))
        .map(|(p, g)| format!("{p} ({g:?})"))
        .collect();
    assert!(dead.is_empty(), "{what}: parameters without a usable gradient: {}", dead.join(", "));
}

/// D_0^mono by hand in f64: 1/D_mvs ≈ s·(1/D_mono) + t by least squares over the pixels whose confidence is at or
/// above the ⌊(1 − fraction)·n⌋-th smallest, then 1/(s/D_mono + t) with the inverse depth kept within
/// [1/(2·dmax), 2/dmin]. `mono`, `mvs`, `conf` are one image's `[H·W]`.
pub fn aligned_prior_f64(mono: &[f32], mvs: &[f32], conf: &[f32], fraction: f64, range: (f64, f64)) -> Vec<f64> {
    let n = mono.len();
    let mut sorted: Vec<f32> = conf.to_vec();
    sorted.sort_by(f32::total_cmp);
    let threshold = sorted[(((1.0 - fraction) * n as f64).floor() as usize).min(n - 1)];
    let used: Vec<usize> = (0..n).filter(|&i| conf[i] >= threshold).collect();
    let x: Vec<f64> = used.iter().map(|&i| 1.0 / mono[i] as f64).collect();
    let y: Vec<f64> = used.iter().map(|&i| 1.0 / mvs[i] as f64).collect();
    let m = used.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / m, y.iter().sum::<f64>() / m);
    let cov = x.iter().zip(&y).map(|(a, b)| (a - mx) * (b - my)).sum::<f64>() / m;
    let var = x.iter().map(|a| (a - mx).powi(2)).sum::<f64>() / m;
    let scale = cov / var;
    let shift = my - scale * mx;
    mono.iter().map(|&d| 1.0 / (scale / d as f64 + shift).clamp(0.5 / range.1, 2.0 / range.0)).collect()
}
