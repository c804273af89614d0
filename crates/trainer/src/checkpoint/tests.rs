//! Save → load round trips continue training exactly.

use super::*;
use crate::config::OptimConfig;
use crate::optimizer::build_optimizer;
use crate::schedule::build_schedule;
use burn::module::Param;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use rand::RngExt;
use rand_chacha::rand_core::SeedableRng;

#[derive(Module, Debug)]
struct Toy {
    w: Param<Tensor<2>>,
}

fn toy(device: &Device) -> Toy {
    Toy { w: Param::from_tensor(Tensor::from_data(TensorData::new(vec![1.0f32, -2.0, 3.0, 0.5], [2, 2]), device)) }
}

fn step(model: Toy, optim: &mut ModuleOptimizer, lr: f64) -> Toy {
    let loss = (model.w.val() * model.w.val()).sum() + model.w.val().sum() * 0.3;
    let grads = GradientsParams::from_grads(loss.backward(), &model);
    optim.step(lr, model, grads)
}

fn values(m: &Toy) -> Vec<f32> {
    m.w.val().to_data().try_to_vec::<f32>().unwrap()
}

fn config() -> OptimConfig {
    toml::from_str("lr = 0.05\nepochs = 4\nbatch_size = 1\n[schedule]\nkind = \"multistep\"\nmilestones = [1, 2]")
        .unwrap()
}

fn state(step: u64, rng: &ChaCha8Rng) -> TrainState {
    TrainState {
        step,
        epoch: 0,
        batches_in_epoch: step as usize,
        samples_seen: step,
        rng: RngState::capture(rng),
        consecutive_nonfinite: 0,
        skipped_total: 0,
        best: None,
        initial_val: None,
        last_val: None,
    }
}

fn tmp_run(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("m2depth-ckpt-{tag}-{}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    dir
}

#[test]
fn resumed_training_matches_uninterrupted_training() {
    let device = Device::flex().autodiff();
    let run = tmp_run("resume");
    let dir = CheckpointDir::new(&run);
    let c = config();
    // Uninterrupted: 6 steps (3 per epoch: lr 0.05, then 0.025 from step 3).
    let mut model = toy(&device);
    let mut optim = build_optimizer(&c);
    let mut sched = build_schedule(&c, 3).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut draws = Vec::new();
    for s in 0..6 {
        model = step(model, &mut optim, sched.step().base());
        draws.push(rng.random::<u32>());
        if s == 3 {
            dir.save(&CheckpointDir::step_name(4), &model, &optim, &sched, &state(4, &rng)).unwrap();
        }
    }
    let expect = values(&model);
    // Interrupted after 4 steps: fresh objects (new parameter ids) loaded from the checkpoint.
    let (mut resumed, mut optim2, mut sched2, st) =
        load(&dir.latest().unwrap(), toy(&device), build_optimizer(&c), build_schedule(&c, 3).unwrap()).unwrap();
    assert_eq!(st.step, 4);
    let mut rng2 = st.rng.restore().unwrap();
    for _ in 4..6 {
        resumed = step(resumed, &mut optim2, sched2.step().base());
        draws.push(rng2.random::<u32>());
    }
    assert_eq!(values(&resumed), expect);
    assert_eq!(draws[4..6], draws[6..8]);
    fs::remove_dir_all(&run).unwrap();
}

#[test]
fn prune_keeps_the_newest_and_resolve_finds_them() {
    let device = Device::flex().autodiff();
    let run = tmp_run("prune");
    let dir = CheckpointDir::new(&run);
    let c = config();
    let (model, optim, sched) = (toy(&device), build_optimizer(&c), build_schedule(&c, 3).unwrap());
    let rng = ChaCha8Rng::seed_from_u64(0);
    for s in [10, 20, 30] {
        dir.save(&CheckpointDir::step_name(s), &model, &optim, &sched, &state(s, &rng)).unwrap();
    }
    dir.save(BEST, &model, &optim, &sched, &state(20, &rng)).unwrap();
    // Saving under an existing name replaces it.
    dir.save(BEST, &model, &optim, &sched, &state(30, &rng)).unwrap();
    dir.prune(2).unwrap();
    let steps: Vec<u64> = dir.steps().into_iter().map(|(s, _)| s).collect();
    assert_eq!(steps, vec![20, 30]);
    assert_eq!(read_state(&resolve(&run).unwrap()).unwrap().step, 30);
    assert_eq!(read_state(&resolve(&run.join("best")).unwrap()).unwrap().step, 30);
    assert_eq!(read_state(&resolve(&run.join("20")).unwrap()).unwrap().step, 20);
    assert!(resolve(&run.join("10")).is_err());
    // No temporary folder is left behind.
    let leftovers: Vec<_> = fs::read_dir(run.join("checkpoints"))
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
        .collect();
    assert!(leftovers.is_empty());
    fs::remove_dir_all(&run).unwrap();
}

#[test]
fn missing_checkpoint_is_a_clear_error() {
    let run = tmp_run("missing");
    let err = resolve(&run).unwrap_err().to_string();
    assert!(err.contains("neither a checkpoint folder"), "{err}");
    let err = load_model(&run, toy(&Device::flex())).unwrap_err().to_string();
    assert!(err.contains("no model weights"), "{err}");
}

#[test]
fn rng_state_round_trips_through_json() {
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let _: u64 = rng.random();
    let s = RngState::capture(&rng);
    let json = serde_json::to_string(&s).unwrap();
    let mut back = serde_json::from_str::<RngState>(&json).unwrap().restore().unwrap();
    assert_eq!(back.random::<u64>(), rng.random::<u64>());
    assert!(RngState { seed: "zz".into(), ..s }.restore().is_err());
}
