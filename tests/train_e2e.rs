//! End-to-end training through the real `trainer` binary on tiny synthetic scenes: learning, resume,
//! multi-device, export, Ctrl-C and config errors. The full network (Cost-Crafter, MDR, side-view attention on
//! a random DAv2-Small, precomputed priors) at the smallest size it takes (64×64, V = 2, K = 1).

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use safetensors::SafeTensors;

mod support;
use support::scratch;

const TRAINER: &str = env!("CARGO_BIN_EXE_trainer");

/// Synthetic scenes shared by the tests of this process, generated once before the first run (tests run in
/// parallel: letting each trainer generate on first use would race).
fn scenes_root() -> PathBuf {
    static SCENES: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    SCENES
        .get_or_init(|| {
            let root = std::env::temp_dir().join(format!("m2depth-e2e-scenes-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&root);
            let dir = scratch("scenes-recipe");
            let text =
                RECIPE.replace("{out}", &dir.display().to_string()).replace("{root}", &root.display().to_string());
            let config = trainer::TrainConfig::from_toml(&text.replace("{name}", "scenes"), "e2e recipe").unwrap();
            for validation in [false, true] {
                data::synth::generate(&config.data.synth_config(validation), &config.data.split_root(validation))
                    .unwrap();
            }
            root
        })
        .clone()
}

const RECIPE: &str = r#"
[run]
name = "{name}"
out_dir = "{out}"
seed = 3

[data]
kind = "synthetic"
root = "{root}"
views = 2
height = 64
width = 64
augment = false
workers = 1

[data.synthetic]
train_scenes = 2
val_scenes = 1
views_per_scene = 4
supersampling = 1

[model]
mdr_iterations = [1, 1, 1, 1]
mono_prior = "precomputed"

[loss]
ordinal_pairs = 64

[optim]
lr = 0.002
epochs = 4
batch_size = 1

[checkpoint]
every_steps = 2
keep_last = 2

[validation]
samples = 2

[logging]
scalar_every = 1
image_every = 0
progress = "plain"
"#;

/// A tiny recipe: 64×64, two views, K = 1, lr high enough to move in a few steps; `edit` changes it.
fn recipe(dir: &Path, name: &str, edit: impl FnOnce(&mut toml::Table)) -> PathBuf {
    let text = RECIPE
        .replace("{name}", name)
        .replace("{out}", &dir.display().to_string())
        .replace("{root}", &scenes_root().display().to_string());
    let mut table: toml::Table = toml::from_str(&text).unwrap();
    edit(&mut table);
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, toml::to_string(&table).unwrap()).unwrap();
    path
}

/// `table[section][key] = value`.
fn set(table: &mut toml::Table, section: &str, key: &str, value: toml::Value) {
    let mut t = table;
    for part in section.split('.') {
        t = t.entry(part).or_insert_with(|| toml::Value::Table(Default::default())).as_table_mut().unwrap();
    }
    t.insert(key.into(), value);
}

fn trainer(args: &[&str]) -> Output {
    let out = Command::new(TRAINER).args(args).output().expect("the trainer binary runs");
    if !out.status.success() {
        eprintln!(
            "--- trainer {args:?} failed:\n{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    out
}

fn summary(run_dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json")).unwrap()).unwrap()
}

/// Every tensor of an exported file, by name.
fn tensors(path: &Path) -> Vec<(String, Vec<f32>)> {
    let bytes = std::fs::read(path).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut out: Vec<(String, Vec<f32>)> = st
        .tensors()
        .into_iter()
        .map(|(name, view)| {
            let v = view.data().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
            (name, v)
        })
        .collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

fn export(run_dir: &Path, out: &Path) {
    let o = trainer(&["export", "--checkpoint", run_dir.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success());
    assert!(out.with_extension("json").is_file(), "the network configuration is written beside the weights");
}

/// BatchNorm running statistics, which burn's multi-device mode averages over the worker threads instead of
/// chaining them batch after batch: not comparable between the two modes.
fn is_running_stat(name: &str) -> bool {
    name.ends_with("running_mean") || name.ends_with("running_var")
}

fn max_abs_diff(a: &[(String, Vec<f32>)], b: &[(String, Vec<f32>)]) -> f32 {
    max_abs_diff_where(a, b, |_| true)
}

fn max_abs_diff_where(a: &[(String, Vec<f32>)], b: &[(String, Vec<f32>)], keep: impl Fn(&str) -> bool) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .filter(|((name, _), _)| keep(name))
        .flat_map(|((na, va), (nb, vb))| {
            assert_eq!(na, nb);
            assert_eq!(va.len(), vb.len(), "{na}");
            va.iter().zip(vb).map(|(x, y)| (x - y).abs())
        })
        .fold(0.0, f32::max)
}

#[test]
fn wrong_configs_fail_fast_naming_the_field() {
    let dir = scratch("bad");
    let cases = [
        ("optim", "lr", toml::Value::Float(-1.0), "optim.lr"),
        ("optim", "batch_size", toml::Value::Integer(0), "optim.batch_size"),
        ("data", "height", toml::Value::Integer(100), "data.height"),
        ("optim.schedule", "kind", toml::Value::String("multistep".into()), "optim.schedule.milestones"),
    ];
    for (i, (section, key, value, field)) in cases.into_iter().enumerate() {
        let path = recipe(&dir, &format!("bad{i}"), |t| set(t, section, key, value));
        let out = trainer(&["--config", path.to_str().unwrap()]);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(&format!("`{field}`")), "{field}: {err}");
        assert!(!dir.join(format!("bad{i}")).exists(), "a refused recipe creates no run directory");
    }
    let missing = dir.join("dtu.toml");
    std::fs::write(&missing, std::fs::read_to_string(support::manifest_dir().join("../../configs/dtu.toml")).unwrap())
        .unwrap();
    let out = trainer(&["--config", missing.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("`data.root`") && err.contains("datasets/dtu_training"), "{err}");
    let out = trainer(&["--config", "no-such-recipe"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("configs/no-such-recipe"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_short_run_reduces_the_validation_error_and_writes_its_files() {
    let dir = scratch("learn");
    let path = recipe(&dir, "learn", |t| {
        set(t, "optim", "max_steps", toml::Value::Integer(12));
        set(t, "logging", "image_every", toml::Value::Integer(4));
    });
    let out = trainer(&["--config", path.to_str().unwrap()]);
    assert!(out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("initial validation: absrel") && stdout.contains("final validation: absrel"), "{stdout}");
    let run = dir.join("learn");
    let s = summary(&run);
    let (a0, a1) = (s["initial_val"]["absrel"].as_f64().unwrap(), s["final_val"]["absrel"].as_f64().unwrap());
    let (i0, i1) = (s["initial_val"]["inlier_1.03"].as_f64().unwrap(), s["final_val"]["inlier_1.03"].as_f64().unwrap());
    assert!(a1 < a0, "abs-rel did not drop: {a0} → {a1}");
    assert!(i1 >= i0, "inlier ratio fell: {i0} → {i1}");
    assert!(Path::new(s["checkpoint"].as_str().unwrap()).join("model.bpk").is_file());
    assert_eq!(s["final_val"]["stages"].as_array().unwrap().len(), 4);
    // TensorBoard: loss terms per stage, the learning rate, validation metrics and pictures.
    let tb = std::fs::read_dir(run.join("tensorboard")).unwrap().next().unwrap().unwrap().path();
    let events = trainer::tensorboard::read_events(&tb).unwrap();
    let tags: std::collections::BTreeSet<String> = events
        .iter()
        .filter_map(|e| match &e.what {
            trainer::tensorboard::proto::What::Summary(v) => {
                Some(v.iter().map(|v| v.tag().to_string()).collect::<Vec<_>>())
            }
            _ => None,
        })
        .flatten()
        .collect();
    for tag in [
        "train/loss",
        "train/stage1/ce",
        "train/stage4/mutual",
        "train/stage2/ordinal",
        "train/lr",
        "train/samples_per_sec",
        "val/absrel",
        "val/inlier_1.03",
        "val/stage1/absrel",
        "val/reference",
        "val/depth_gt",
        "val/depth_pred",
        "val/confidence",
        "preview/depth_pred",
    ] {
        assert!(tags.contains(tag), "missing TensorBoard tag {tag}: {tags:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn resume_and_fine_tuning_restore_the_exact_state() {
    let dir = scratch("resume");
    let whole = recipe(&dir, "whole", |t| set(t, "optim", "max_steps", toml::Value::Integer(6)));
    let parts = recipe(&dir, "parts", |t| set(t, "optim", "max_steps", toml::Value::Integer(6)));
    assert!(trainer(&["--config", whole.to_str().unwrap()]).status.success());
    // Interrupted after 3 steps (mid-epoch: 4 samples per epoch), then resumed to the end.
    let first = trainer(&["--config", parts.to_str().unwrap(), "--interrupt-after", "3"]);
    assert_eq!(first.status.code(), Some(130));
    let run = dir.join("parts");
    let s = summary(&run);
    assert_eq!((s["steps"].as_u64(), s["interrupted"].as_bool()), (Some(3), Some(true)));
    let second = trainer(&["--resume", run.to_str().unwrap()]);
    assert!(second.status.success());
    assert!(String::from_utf8_lossy(&second.stderr).contains("resuming from"));
    assert_eq!(summary(&run)["steps"].as_u64(), Some(6));
    export(&dir.join("whole"), &dir.join("whole.safetensors"));
    export(&run, &dir.join("parts.safetensors"));
    let diff = max_abs_diff(&tensors(&dir.join("whole.safetensors")), &tensors(&dir.join("parts.safetensors")));
    assert!(diff <= 1e-6, "resumed parameters differ from the uninterrupted run's by {diff}");
    // The export holds the frozen DFM too (side-view attention's tokens come from it), and the inference side
    // loads it (weights and the network configuration beside them) without a missing tensor.
    assert!(tensors(&dir.join("parts.safetensors")).iter().any(|(name, _)| name.starts_with("dfm.")));
    let loaded =
        eval::infer::network::Network::load(&dir.join("parts.safetensors"), None, None, &burn::tensor::Device::flex())
            .expect("eval loads the export");
    assert!(loaded.net.dfm.is_some() && loaded.config.mdr.is_some());
    // Fine-tuning (`run.init_from`, as the BlendedMVS recipe starts from DTU): a new run from the finished run's
    // weights validates, before its first step, exactly as that run did after its last.
    let whole_dir = dir.join("whole");
    let tuned = recipe(&dir, "tuned", |t| {
        set(t, "run", "init_from", toml::Value::String(whole_dir.display().to_string()));
        set(t, "run", "seed", toml::Value::Integer(11));
        set(t, "optim", "max_steps", toml::Value::Integer(1));
    });
    assert!(trainer(&["--config", tuned.to_str().unwrap()]).status.success());
    let (before, after) =
        (summary(&dir.join("tuned"))["initial_val"].clone(), summary(&whole_dir)["final_val"].clone());
    assert_eq!(before["absrel"], after["absrel"]);
    assert_eq!(before["stages"], after["stages"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn two_devices_train_like_gradient_accumulation_over_the_same_batches() {
    // Two CPU device entries (burn-train's multi-device step) against one device accumulating two batches:
    // the same samples, the same L_ord seeds, the mean gradient of the same two batches.
    let dir = scratch("multi");
    let multi = recipe(&dir, "multi", |t| {
        set(t, "run", "devices", toml::Value::Array(vec![toml::Value::Integer(0), toml::Value::Integer(1)]));
        set(t, "optim", "max_steps", toml::Value::Integer(2));
    });
    let accum = recipe(&dir, "accum", |t| {
        set(t, "optim", "grad_accumulation", toml::Value::Integer(2));
        set(t, "optim", "max_steps", toml::Value::Integer(2));
    });
    let single = recipe(&dir, "single", |t| set(t, "optim", "max_steps", toml::Value::Integer(2)));
    for r in [&multi, &accum, &single] {
        assert!(trainer(&["--config", r.to_str().unwrap()]).status.success());
    }
    for name in ["multi", "accum", "single"] {
        export(&dir.join(name), &dir.join(format!("{name}.safetensors")));
    }
    let (m, a, s) = (
        tensors(&dir.join("multi.safetensors")),
        tensors(&dir.join("accum.safetensors")),
        tensors(&dir.join("single.safetensors")),
    );
    let trainable = |name: &str| !is_running_stat(name);
    let same = max_abs_diff_where(&m, &a, trainable);
    let other = max_abs_diff_where(&m, &s, trainable);
    assert!(same <= 1e-6, "multi-device parameters differ from accumulation's by {same}");
    assert!(other > 1e-4, "the check cannot tell runs apart ({other})");
    assert!(m.iter().filter(|(n, _)| is_running_stat(n)).all(|(_, v)| v.iter().all(|x| x.is_finite())));
    assert_eq!(summary(&dir.join("multi"))["steps"].as_u64(), Some(2));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn ctrl_c_saves_a_checkpoint_and_exits() {
    use std::io::{BufRead, BufReader};
    let dir = scratch("sigint");
    let path = recipe(&dir, "sigint", |t| {
        set(t, "optim", "epochs", toml::Value::Integer(50));
        set(t, "checkpoint", "every_steps", toml::Value::Integer(1000));
        set(t, "validation", "at_start", toml::Value::Boolean(false));
    });
    let mut child = Command::new(TRAINER)
        .args(["--config", path.to_str().unwrap()])
        .stderr(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let mut lines = BufReader::new(stderr).lines();
    // Wait for the first training step to be reported, then interrupt.
    for line in lines.by_ref() {
        if line.unwrap().starts_with("step ") {
            break;
        }
    }
    assert!(Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap().success());
    let rest: Vec<String> = lines.map(|l| l.unwrap()).collect();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{rest:?}");
    let s = summary(&dir.join("sigint"));
    assert_eq!(s["interrupted"].as_bool(), Some(true));
    let ckpt = PathBuf::from(s["checkpoint"].as_str().unwrap());
    assert!(ckpt.join("model.bpk").is_file() && ckpt.join("optimizer.bpk").is_file());
    assert!(s["steps"].as_u64().unwrap() >= 1);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn dtu_layout_trains_and_blendedmvs_fine_tunes_from_it() {
    // The recipes' data paths on synthetic scenes written in the real layouts (the same loaders as the real
    // data): DTU training (`Rectified/`, `Cameras/train` at 1/4, `Depths_raw`), then BlendedMVS fine-tuning from
    // the DTU run (`run.init_from`, per-scan depth rescaling), with augmentation on.
    let dir = scratch("layouts");
    let (dtu, bmvs) = (dir.join("dtu_training"), dir.join("BlendedMVS"));
    let mut synth = data::synth::SynthConfig::new(data::synth::SynthLayout::Dtu, 2, 4, [64, 64], 7);
    synth.lights = 2;
    synth.supersampling = 1;
    data::synth::generate(&synth, &dtu).unwrap();
    let mut synth = data::synth::SynthConfig::new(data::synth::SynthLayout::BlendedMvs, 2, 4, [64, 64], 8);
    synth.supersampling = 1;
    data::synth::generate(&synth, &bmvs).unwrap();
    let layout = |t: &mut toml::Table, kind: &str, root: &Path| {
        let data = t["data"].as_table_mut().unwrap();
        data.remove("synthetic");
        for (key, value) in [
            ("kind", toml::Value::String(kind.into())),
            ("root", toml::Value::String(root.display().to_string())),
            ("train_list", toml::Value::String(root.join("scans.txt").display().to_string())),
            ("val_list", toml::Value::String(root.join("scans.txt").display().to_string())),
            ("augment", toml::Value::Boolean(true)),
        ] {
            data.insert(key.into(), value);
        }
        set(t, "optim", "max_steps", toml::Value::Integer(2));
        set(t, "validation", "samples", toml::Value::Integer(1));
    };
    let dtu_recipe = recipe(&dir, "dtu", |t| {
        layout(t, "dtu", &dtu);
        let data = t["data"].as_table_mut().unwrap();
        data.insert("lights".into(), toml::Value::Array(vec![toml::Value::Integer(0), toml::Value::Integer(1)]));
        data.insert("val_lights".into(), toml::Value::Array(vec![toml::Value::Integer(1)]));
    });
    assert!(trainer(&["--config", dtu_recipe.to_str().unwrap()]).status.success());
    let s = summary(&dir.join("dtu"));
    assert_eq!(s["steps"].as_u64(), Some(2));
    assert!(s["final_val"]["absrel"].as_f64().unwrap().is_finite());
    let dtu_run = dir.join("dtu");
    let tuned = recipe(&dir, "blendedmvs", |t| {
        layout(t, "blendedmvs", &bmvs);
        set(t, "run", "init_from", toml::Value::String(dtu_run.join("checkpoints/best").display().to_string()));
    });
    let out = trainer(&["--config", tuned.to_str().unwrap()]);
    assert!(out.status.success());
    let s = summary(&dir.join("blendedmvs"));
    assert_eq!(s["steps"].as_u64(), Some(2));
    // BlendedMVS depths are rescaled per scan to depth_min = 100 (paper §III-C): errors in those units are finite.
    assert!(
        s["initial_val"]["mae"].as_f64().unwrap().is_finite() && s["final_val"]["absrel"].as_f64().unwrap().is_finite()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
