//! The default mode: `trainer [--config FILE] [--backend BACKEND] [--resume RUN_DIR]`.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use clap::Args;
use runtime::Backend;
use trainer::config::{TrainConfig, resolve_config_path};
use trainer::run::training_loop::{RUN_CONFIG, SUMMARY};
use trainer::validation::families::versus_prior;
use trainer::validation::held_out::ValMetrics;
use trainer::{RunOptions, RunStart, train};

/// Training options.
#[derive(Args, Debug, Default)]
pub struct TrainArgs {
    /// Recipe (TOML). A name that is not a file resolves to `configs/NAME` (`dtu.toml`, `dtu`); default: the
    /// embedded `configs/quickstart.toml`.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Compute backend: flex, ndarray, wgpu or cuda (cuda in a build with `--features cuda`); overrides
    /// `run.backend`.
    #[arg(long, value_name = "BACKEND")]
    pub backend: Option<Backend>,
    /// Continue the run in RUN_DIR from its newest checkpoint (same step, same learning rate); uses the run's
    /// own `config.toml`.
    #[arg(long, value_name = "RUN_DIR", conflicts_with = "config")]
    pub resume: Option<PathBuf>,
    /// Stop with a checkpoint after this many optimizer steps, as Ctrl-C would (tests of resume).
    #[arg(long, hide = true)]
    pub interrupt_after: Option<u64>,
    /// Skip the start-up pre-flight (existence and header of every file the training and validation lists name).
    #[arg(long)]
    pub no_preflight: bool,
    /// Print the resolved recipe (`extends` applied, every default filled in, `--backend` applied) as TOML and
    /// exit without touching data or the run directory.
    #[arg(long)]
    pub print_config: bool,
}

/// The recipe a run with these arguments would use, resolved but not checked against the disk.
fn resolved_recipe(args: &TrainArgs) -> Result<TrainConfig> {
    let mut config = match (&args.resume, &args.config) {
        (Some(dir), _) => {
            let path = dir.join(RUN_CONFIG);
            let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
            TrainConfig::from_toml_unchecked(&text, &path.display().to_string())?
        }
        (None, Some(path)) => TrainConfig::resolve(&resolve_config_path(path)?)?,
        (None, None) => TrainConfig::quickstart(),
    };
    if let Some(backend) = args.backend {
        config.run.backend = backend;
    }
    Ok(config)
}

/// Runs training and prints the summary.
pub fn run(args: TrainArgs) -> Result<()> {
    if args.print_config {
        print!("{}", resolved_recipe(&args)?.to_toml());
        return Ok(());
    }
    let start = match (&args.resume, &args.config) {
        (Some(dir), _) => RunStart::Resume(dir.clone()),
        (None, Some(path)) => RunStart::New(Box::new(TrainConfig::load(&resolve_config_path(path)?)?)),
        (None, None) => RunStart::New(Box::new(TrainConfig::quickstart())),
    };
    let interrupt = Arc::new(AtomicBool::new(false));
    let flag = interrupt.clone();
    ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            // A second Ctrl-C while the checkpoint is written: give up at once.
            std::process::exit(130);
        }
        eprintln!("\nCtrl-C: finishing the current step and saving a checkpoint (press again to abort)");
    })
    .context("installing the Ctrl-C handler")?;
    let options = RunOptions {
        backend: args.backend,
        interrupt: Some(interrupt),
        interrupt_after: args.interrupt_after,
        no_preflight: args.no_preflight,
    };
    let summary = train(start, &options)?;
    let show = |name: &str, v: &Option<ValMetrics>| match v {
        Some(m) => println!(
            "{name}: absrel {:.3}%  inlier_1.03 {:.2}%  mae {:.4}  (stage 4, {} held-out images)",
            m.final_stage.absrel, m.final_stage.inlier_1_03, m.final_stage.mae, m.samples
        ),
        None => println!("{name}: (no validation)"),
    };
    show("initial validation", &summary.initial_val);
    show("final validation", &summary.final_val);
    if let Some(m) = &summary.final_val {
        println!("{}", versus_prior("held-out", summary.steps, m, summary.final_prior().as_ref()));
    }
    if let Some(m) = &summary.transfer_val {
        let before = summary
            .initial_transfer_val
            .as_ref()
            .map_or_else(String::new, |b| format!("; before training {:.3}%", b.final_stage.absrel));
        let prior = summary.transfer_prior();
        println!("{}{before}", versus_prior("transfer family", summary.steps, m, prior.as_ref()));
    }
    for (name, family) in summary.families.iter().filter(|(n, _)| !matches!(n.as_str(), "held_out" | "transfer")) {
        if let Some(m) = &family.final_val {
            let prior = family.prior_metrics();
            let what = format!("`{name}` stress family");
            println!("{}", versus_prior(&what, summary.steps, m, prior.as_ref()));
        }
    }
    println!(
        "{} steps ({:.3} steps/s, {:.2} samples/s){}; checkpoint {}",
        summary.steps,
        summary.steps_per_sec,
        summary.samples_per_sec,
        if summary.interrupted { ", interrupted" } else { "" },
        summary.checkpoint.display()
    );
    println!("summary: {}", summary.run_dir.join(SUMMARY).display());
    if summary.interrupted {
        std::process::exit(130);
    }
    Ok(())
}
