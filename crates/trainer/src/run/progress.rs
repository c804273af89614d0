//! Console progress: indicatif bars (epoch and step, loss, samples/s, ETA) on a terminal, plain log lines
//! otherwise (CI logs, pipes).

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::config::ProgressMode;

/// Reports training progress one way or the other.
pub struct Progress {
    bars: Option<(MultiProgress, ProgressBar, ProgressBar)>,
    total_steps: u64,
    epochs: usize,
    last_line: Instant,
    line_every: Duration,
}

/// What one progress update shows.
#[derive(Clone, Debug)]
pub struct ProgressUpdate {
    /// Optimizer steps done.
    pub step: u64,
    /// Current epoch (0-based) and batches into it.
    pub epoch: usize,
    /// Batches done in the epoch and the epoch's batch count.
    pub batch_in_epoch: usize,
    /// Batches in one epoch.
    pub batches_per_epoch: usize,
    /// The latest total loss.
    pub loss: f32,
    /// Training samples per second (a running average).
    pub samples_per_sec: f64,
    /// Current learning rate.
    pub lr: f64,
}

impl Progress {
    /// Bars when `mode` says so (`auto`: when stderr is a terminal).
    pub fn new(mode: ProgressMode, total_steps: u64, epochs: usize, start_step: u64) -> Self {
        let use_bars = match mode {
            ProgressMode::Bar => true,
            ProgressMode::Plain => false,
            ProgressMode::Auto => std::io::stderr().is_terminal(),
        };
        let bars = use_bars.then(|| {
            let multi = MultiProgress::with_draw_target(ProgressDrawTarget::stderr());
            let epoch_bar = multi.add(ProgressBar::new(epochs as u64));
            epoch_bar.set_style(
                ProgressStyle::with_template("epoch {pos}/{len} [{bar:30}] {msg}")
                    .expect("valid template")
                    .progress_chars("=> "),
            );
            let step_bar = multi.add(ProgressBar::new(total_steps).with_position(start_step));
            step_bar.set_style(
                ProgressStyle::with_template("step {pos}/{len} [{bar:30}] {msg} eta {eta}")
                    .expect("valid template")
                    .progress_chars("=> "),
            );
            step_bar.reset_eta();
            (multi, epoch_bar, step_bar)
        });
        Self {
            bars,
            total_steps,
            epochs,
            last_line: Instant::now() - Duration::from_secs(3600),
            line_every: Duration::from_secs(10),
        }
    }

    /// Shows a step's numbers (a plain line at most every 10 s).
    pub fn step(&mut self, r: &ProgressUpdate) {
        let msg = format!("loss {:.4}  {:.2} samples/s  lr {:.2e}", r.loss, r.samples_per_sec, r.lr);
        match &self.bars {
            Some((_, epoch_bar, step_bar)) => {
                epoch_bar.set_position(r.epoch as u64);
                epoch_bar.set_message(format!("batch {}/{}", r.batch_in_epoch, r.batches_per_epoch));
                step_bar.set_position(r.step);
                step_bar.set_message(msg);
            }
            None => {
                if self.last_line.elapsed() >= self.line_every || r.step == self.total_steps {
                    self.last_line = Instant::now();
                    eprintln!("step {}/{}  epoch {}/{}  {msg}", r.step, self.total_steps, r.epoch + 1, self.epochs);
                }
            }
        }
    }

    /// Prints a message above the bars (or as a line).
    pub fn println(&self, line: &str) {
        match &self.bars {
            Some((multi, _, _)) => {
                let _ = multi.println(line);
            }
            None => eprintln!("{line}"),
        }
    }

    /// Removes the bars.
    pub fn finish(&self) {
        if let Some((_, e, s)) = &self.bars {
            e.finish();
            s.finish();
        }
    }
}
