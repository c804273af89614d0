//! The learning-rate schedule, composed from burn's schedulers (burn has no multi-step decay): an optional linear
//! warm-up, then constant, multi-step (one constant scheduler per interval between epoch milestones, chained by
//! burn's `SequentialLrScheduler`) or cosine annealing. The scheduler's state is saved in checkpoints with
//! burn's own `LrSchedulerRecord`, so a resumed run continues with the same learning rate.

use burn::optim::lr_scheduler::LrSchedulerConfig;
use burn::optim::lr_scheduler::cosine::CosineAnnealingLrSchedulerConfig;
use burn::optim::lr_scheduler::linear::LinearLrSchedulerConfig;
use burn::optim::lr_scheduler::module_lr_scheduler::ModuleLrScheduler;
use burn::optim::lr_scheduler::sequential::SequentialLrSchedulerConfig;

use crate::config::{OptimConfig, ScheduleKind};
use crate::error::FieldError;

/// Builds the schedule of `optim` for a run of `steps_per_epoch` optimizer steps per epoch.
/// Each `step()` of the result gives the learning rate of the next optimizer step.
pub fn build_schedule(optim: &OptimConfig, steps_per_epoch: u64) -> Result<ModuleLrScheduler, FieldError> {
    let s = &optim.schedule;
    let lr = optim.lr;
    if lr > 1.0 {
        return Err(FieldError::new(
            "optim.lr",
            format!("must be ≤ 1 (burn's schedulers reject larger rates), got {lr}"),
        ));
    }
    let total = total_steps(optim, steps_per_epoch);
    let mut schedulers: Vec<LrSchedulerConfig> = Vec::new();
    let mut milestones: Vec<usize> = Vec::new();
    if s.warmup_steps > 0 {
        if s.warmup_steps >= total {
            return Err(FieldError::new(
                "optim.schedule.warmup_steps",
                format!("({}) must be shorter than the run ({total} optimizer steps)", s.warmup_steps),
            ));
        }
        schedulers.push(LinearLrSchedulerConfig::new(lr * s.warmup_start_factor, lr, s.warmup_steps as usize).into());
        milestones.push(s.warmup_steps as usize);
    }
    match s.kind {
        ScheduleKind::Constant => schedulers.push(LrSchedulerConfig::Constant(lr)),
        ScheduleKind::Multistep => {
            schedulers.push(LrSchedulerConfig::Constant(lr));
            let mut factor = 1.0;
            for &epoch in &s.milestones {
                let step = epoch as u64 * steps_per_epoch;
                if step <= s.warmup_steps {
                    return Err(FieldError::new(
                        "optim.schedule.milestones",
                        format!("epoch {epoch} (step {step}) falls inside the warm-up ({} steps)", s.warmup_steps),
                    ));
                }
                factor *= s.gamma;
                schedulers.push(LrSchedulerConfig::Constant(lr * factor));
                milestones.push(step as usize);
            }
        }
        ScheduleKind::Cosine => {
            let span = (total - s.warmup_steps).max(1) as usize;
            schedulers.push(CosineAnnealingLrSchedulerConfig::new(lr, span).with_min_lr(s.min_lr).into());
        }
    }
    SequentialLrSchedulerConfig::new(schedulers, milestones)
        .init()
        .map_err(|e| FieldError::new("optim.schedule", format!("is not a valid schedule: {e}")))
}

/// Optimizer steps of the whole run: epochs × steps per epoch, capped by `max_steps`.
pub fn total_steps(optim: &OptimConfig, steps_per_epoch: u64) -> u64 {
    let full = optim.epochs as u64 * steps_per_epoch;
    optim.max_steps.map_or(full, |m| m.min(full))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ScheduleConfig;

    fn optim(schedule: ScheduleConfig) -> OptimConfig {
        toml::from_str::<OptimConfig>("lr = 0.001\nepochs = 10\nbatch_size = 1")
            .map(|o| OptimConfig { schedule, ..o })
            .unwrap()
    }

    fn lrs(mut s: ModuleLrScheduler, n: usize) -> Vec<f64> {
        (0..n).map(|_| s.step().base()).collect()
    }

    #[test]
    fn multistep_halves_at_epoch_milestones_after_warmup() {
        // 3 steps per epoch, warm-up 2 steps from 0.5·lr; halve at epochs 2 and 3 (steps 6 and 9).
        let s = ScheduleConfig {
            kind: ScheduleKind::Multistep,
            warmup_steps: 2,
            warmup_start_factor: 0.5,
            milestones: vec![2, 3],
            gamma: 0.5,
            ..Default::default()
        };
        let got = lrs(build_schedule(&optim(s), 3).unwrap(), 11);
        let e = [0.0005, 0.00075, 0.001, 0.001, 0.001, 0.001, 0.0005, 0.0005, 0.0005, 0.00025, 0.00025];
        for (g, e) in got.iter().zip(e) {
            assert!((g - e).abs() < 1e-12, "{got:?}");
        }
    }

    #[test]
    fn cosine_ends_at_min_lr() {
        let s = ScheduleConfig { kind: ScheduleKind::Cosine, min_lr: 1e-5, ..Default::default() };
        // 10 epochs × 2 steps: cos from 1e-3 at step 0 to 1e-5 at step 20.
        let got = lrs(build_schedule(&optim(s), 2).unwrap(), 21);
        assert!((got[0] - 1e-3).abs() < 1e-12);
        assert!((got[10] - (1e-5 + 0.5 * (1e-3 - 1e-5))).abs() < 1e-12);
        assert!((got[20] - 1e-5).abs() < 1e-12);
    }

    #[test]
    fn saved_state_continues_the_same_sequence() {
        let s = ScheduleConfig {
            kind: ScheduleKind::Multistep,
            warmup_steps: 3,
            milestones: vec![1, 2],
            ..Default::default()
        };
        let o = optim(s);
        let full = lrs(build_schedule(&o, 4).unwrap(), 12);
        let mut first = build_schedule(&o, 4).unwrap();
        let head: Vec<f64> = (0..5).map(|_| first.step().base()).collect();
        let record = first.to_record();
        let bytes = record.into_bytes().unwrap();
        let resumed = build_schedule(&o, 4)
            .unwrap()
            .load_record(burn::optim::lr_scheduler::LrSchedulerRecord::from_bytes(bytes).unwrap());
        let tail = lrs(resumed, 7);
        assert_eq!([head, tail].concat(), full);
    }

    #[test]
    fn milestone_inside_warmup_names_the_field() {
        let s = ScheduleConfig {
            kind: ScheduleKind::Multistep,
            warmup_steps: 10,
            milestones: vec![1],
            ..Default::default()
        };
        assert_eq!(build_schedule(&optim(s), 4).err().map(|e| e.field).as_deref(), Some("optim.schedule.milestones"));
        let s = ScheduleConfig { warmup_steps: 100, ..Default::default() };
        assert_eq!(build_schedule(&optim(s), 4).err().map(|e| e.field).as_deref(), Some("optim.schedule.warmup_steps"));
    }
}
