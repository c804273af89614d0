//! Save → load round trips continue training exactly.

use super::*;
use crate::config::OptimConfig;
use crate::step::optimizer::build_optimizer;
use crate::step::schedule::build_schedule;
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
    TrainState { step, batches_in_epoch: step as usize, samples_seen: step, ..TrainState::fresh(rng) }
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
    let err = resolve(&run).unwrap_err();
    assert!(matches!(err.checkpoint_problem(), Some(CheckpointError::NotACheckpoint)), "{err:?}");
    assert!(err.to_string().contains("neither a checkpoint folder"), "{err}");
    let err = load_model(&run, toy(&Device::flex())).unwrap_err();
    assert!(
        matches!(&err, TrainerError::Checkpoint { path, problem: CheckpointError::NoWeights } if path == &run),
        "{err:?}"
    );
    assert!(err.to_string().contains("no model weights"), "{err}");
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

#[test]
fn file_sums_match_sha256sum() {
    let run = tmp_run("sum");
    fs::create_dir_all(&run).unwrap();
    let path = run.join("bytes.bin");
    let bytes: Vec<u8> = (0..3_000_000u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8).collect();
    fs::write(&path, &bytes).unwrap();
    // The independent reference: coreutils' sha256sum.
    let out = std::process::Command::new("sha256sum").arg(&path).output().expect("sha256sum runs");
    let expected = String::from_utf8(out.stdout).unwrap().split_whitespace().next().unwrap().to_string();
    let sum = file_sum(&path).unwrap();
    assert_eq!((sum.bytes, sum.sha256), (bytes.len() as u64, expected));
    fs::remove_dir_all(&run).unwrap();
}

fn flip_byte(path: &Path, at: u64) {
    let mut bytes = fs::read(path).unwrap();
    let i = at as usize % bytes.len();
    bytes[i] ^= 0x10;
    fs::write(path, bytes).unwrap();
}

#[test]
fn damaged_checkpoints_are_refused_and_the_newest_good_one_found() {
    let device = Device::flex().autodiff();
    let run = tmp_run("damaged");
    let dir = CheckpointDir::new(&run);
    let c = config();
    let (model, optim, sched) = (toy(&device), build_optimizer(&c), build_schedule(&c, 3).unwrap());
    let rng = ChaCha8Rng::seed_from_u64(0);
    for s in [10, 20, 30] {
        dir.save(&CheckpointDir::step_name(s), &model, &optim, &sched, &state(s, &rng)).unwrap();
    }
    let st = read_state(&dir.root.join("step-000000030")).unwrap();
    assert_eq!(st.files.len(), 3, "a checksum per file: {:?}", st.files);
    // Newest truncated (a half-copied file): refused, the next one is good.
    let model30 = dir.root.join("step-000000030").join(MODEL_FILE);
    let len = fs::metadata(&model30).unwrap().len();
    fs::OpenOptions::new().write(true).open(&model30).unwrap().set_len(len - 7).unwrap();
    let err = verify(&dir.root.join("step-000000030")).unwrap_err();
    match &err {
        TrainerError::Checkpoint { path, problem: CheckpointError::Size { found, recorded } } => {
            assert!(path.ends_with(MODEL_FILE) && *found == len - 7 && *recorded == len, "{err:?}");
        }
        other => panic!("not a size mismatch: {other:?}"),
    }
    let err = err.to_string();
    assert!(err.contains("model.bpk") && err.contains("truncated"), "{err}");
    assert!(
        load(&dir.root.join("step-000000030"), toy(&device), build_optimizer(&c), build_schedule(&c, 3).unwrap())
            .is_err()
    );
    assert!(load_model(&dir.root.join("step-000000030"), toy(&device)).is_err());
    let (good, st, skipped) = dir.newest_good().unwrap();
    assert_eq!((good.file_name().unwrap().to_str().unwrap(), st.step), ("step-000000020", 20));
    assert_eq!(skipped.len(), 1);
    // One bit flipped in the optimizer state (same length): the SHA-256 catches it.
    flip_byte(&dir.root.join("step-000000020").join(OPTIMIZER_FILE), 100);
    let (good, _, skipped) = dir.newest_good().unwrap();
    assert_eq!(good.file_name().unwrap().to_str().unwrap(), "step-000000010");
    assert!(
        matches!(&skipped[1].1, TrainerError::Checkpoint { path, problem: CheckpointError::Sha256 { .. } } if path.ends_with(OPTIMIZER_FILE)),
        "{skipped:?}"
    );
    let why = skipped[1].1.to_string();
    assert!(why.contains("SHA-256") && why.contains("optimizer.bpk"), "{why}");
    // The resolver of `trainer export`: a run directory falls back, a named damaged checkpoint is refused.
    let (found, skipped) = resolve_verified(&run).unwrap();
    assert_eq!((found, skipped.len()), (dir.root.join("step-000000010"), 2));
    assert!(resolve_verified(&run.join("20")).is_err());
    // A state file that is not JSON any more: no good checkpoint left, every one named.
    fs::write(dir.root.join("step-000000010").join(STATE_FILE), "{\"step\": 1").unwrap();
    let err = dir.newest_good().unwrap_err();
    match err.checkpoint_problem() {
        Some(CheckpointError::NoneGood { faults }) => {
            assert_eq!(faults.len(), 3, "{faults:?}");
            assert!(matches!(faults[2].checkpoint_problem(), Some(CheckpointError::State(_))), "{faults:?}");
        }
        other => panic!("not `no checkpoint passes`: {other:?}"),
    }
    let err = err.to_string();
    for s in ["step-000000010", "step-000000020", "step-000000030"] {
        assert!(err.contains(s), "{s} not named: {err}");
    }
    // A checkpoint folder set aside leaves the step list.
    let aside = set_aside(&dir.root.join("step-000000030")).unwrap();
    assert!(aside.is_dir() && dir.steps().len() == 2);
    fs::remove_dir_all(&run).unwrap();
}

#[test]
fn leftovers_of_a_killed_writer_are_cleaned() {
    let device = Device::flex().autodiff();
    let run = tmp_run("leftovers");
    let dir = CheckpointDir::new(&run);
    let c = config();
    let (model, optim, sched) = (toy(&device), build_optimizer(&c), build_schedule(&c, 3).unwrap());
    let rng = ChaCha8Rng::seed_from_u64(0);
    dir.save(BEST, &model, &optim, &sched, &state(5, &rng)).unwrap();
    // Killed between the two renames of a `best` replacement, and in the middle of a step checkpoint.
    fs::rename(dir.root.join(BEST), dir.root.join(".best.old-99999")).unwrap();
    fs::create_dir_all(dir.root.join(".step-000000007.tmp-99999")).unwrap();
    let done = dir.clean_leftovers();
    assert_eq!(done.len(), 2, "{done:?}");
    assert_eq!(verify(&dir.root.join(BEST)).unwrap().step, 5);
    let names: Vec<String> =
        fs::read_dir(&dir.root).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert_eq!(names, vec![BEST.to_string()]);
    fs::remove_dir_all(&run).unwrap();
}
