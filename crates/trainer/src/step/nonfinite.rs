//! The NaN/inf guard, all its rules: a batch whose loss or gradient is not finite is skipped, and nothing of it may
//! reach the parameters or a checkpoint — not even BatchNorm's running statistics, which the forward pass already
//! updated. The run aborts after `checkpoint.max_nonfinite` such batches in a row.
//!
//! Where it acts: a worker checks the loss terms before backward ([`losses_finite`]: a non-finite loss gets no
//! backward and no gradients); the run checks the global gradient norm of the summed gradients, restores the
//! [`Snapshot`] taken before the step and counts the skip ([`NonFiniteGuard`]).

use burn::module::Module;

use crate::error::TrainerError;
use crate::step::losses::LossValues;

/// Whether every loss term of a batch is finite (else the batch must not reach backward).
pub fn losses_finite(values: &LossValues) -> bool {
    values.total.is_finite() && values.stages.iter().flatten().all(|v| v.is_finite())
}

/// Counts skipped batches.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NonFiniteGuard {
    /// Skipped batches in a row.
    pub consecutive: usize,
    /// Skipped batches over the run.
    pub total: u64,
    /// `checkpoint.max_nonfinite`.
    pub limit: usize,
}

impl NonFiniteGuard {
    /// A guard resumed at `consecutive` / `total`.
    pub fn new(limit: usize, consecutive: usize, total: u64) -> Self {
        Self { consecutive, total, limit }
    }

    /// A finite step: the streak ends.
    pub fn finite(&mut self) {
        self.consecutive = 0;
    }

    /// The warning of a batch skipped at `step` (0-based: the step it would have been) for a non-finite `what`.
    pub fn warning(&self, step: u64, what: &str, value: f64) -> String {
        format!(
            "warning: step {}: non-finite {what} ({value}); batch skipped ({} in a row, limit {})",
            step + 1,
            self.consecutive,
            self.limit
        )
    }

    /// A skipped batch at `step`; the error once the streak reaches the limit.
    pub fn skipped(&mut self, step: u64) -> Result<(), TrainerError> {
        self.consecutive += 1;
        self.total += 1;
        if self.consecutive >= self.limit {
            return Err(TrainerError::NonFinite { step, count: self.consecutive, limit: self.limit });
        }
        Ok(())
    }
}

/// The module as it is before a step, to fall back to when the step is skipped: a validation snapshot (burn's
/// `valid()` merges the pending BatchNorm statistics and detaches them from the live module, whose
/// `RunningState`s the next forward pass keeps updating in place).
pub struct Snapshot<M: Module> {
    module: M,
}

impl<M: Module> Snapshot<M> {
    /// Takes the snapshot.
    pub fn take(module: &M) -> Self {
        Self { module: module.valid() }
    }

    /// The module as it was, back in training mode (same parameter ids, so the optimizer state still applies).
    pub fn restore(self) -> M {
        self.module.train()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{BatchNorm, BatchNormConfig};
    use burn::tensor::{Device, Tensor, TensorData};

    fn running_mean(bn: &BatchNorm) -> Vec<f32> {
        bn.valid().running_mean.value().to_data().try_to_vec::<f32>().unwrap()
    }

    #[test]
    fn a_nan_batch_leaves_batchnorm_statistics_untouched_after_restore() {
        let device = Device::flex().autodiff();
        let bn: BatchNorm = BatchNormConfig::new(2).init(&device);
        // One finite batch: the statistics move off their initial zeros.
        let x = Tensor::<4>::from_data(TensorData::new(vec![1.0f32, 3.0, 5.0, 7.0], [1, 2, 2, 1]), &device);
        let _ = bn.forward(x);
        let good = running_mean(&bn);
        assert!(good.iter().all(|v| v.is_finite()) && good.iter().any(|v| *v != 0.0), "{good:?}");
        // A NaN batch poisons the live statistics…
        let snapshot = Snapshot::take(&bn);
        let nan = Tensor::<4>::from_data(TensorData::new(vec![f32::NAN; 4], [1, 2, 2, 1]), &device);
        let _ = bn.forward(nan);
        assert!(running_mean(&bn).iter().any(|v| v.is_nan()), "the check needs the NaN to reach the statistics");
        // …the restored module has the statistics of before, and trains on.
        let bn = snapshot.restore();
        assert_eq!(running_mean(&bn), good);
        let x =
            Tensor::<4>::from_data(TensorData::new(vec![1.0f32, 3.0, 5.0, 7.0], [1, 2, 2, 1]), &device).require_grad();
        let y = bn.forward(x.clone()).sum();
        assert!(x.grad(&y.backward()).is_some());
        assert!(bn.gamma.val().is_require_grad(), "restored parameters still train");
    }

    #[test]
    fn the_streak_aborts_at_the_limit_and_resets_on_a_finite_step() {
        let mut g = NonFiniteGuard::new(3, 0, 0);
        g.skipped(10).unwrap();
        g.skipped(10).unwrap();
        g.finite();
        g.skipped(11).unwrap();
        g.skipped(11).unwrap();
        let err = g.skipped(11).unwrap_err().to_string();
        assert!(err.contains("step 11") && err.contains("max_nonfinite"), "{err}");
        assert_eq!((g.consecutive, g.total), (3, 5));
    }
}
