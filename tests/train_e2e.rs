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
    let o = trainer(&["export", "--run", run_dir.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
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
fn the_transfer_family_is_validated_and_reported_next_to_the_prior() {
    let dir = scratch("transfer");
    let path = recipe(&dir, "transfer", |t| {
        set(t, "optim", "max_steps", toml::Value::Integer(2));
        set(t, "data.synthetic", "transfer_scenes", toml::Value::Integer(1));
        let families = toml::Value::Array(vec!["local_field".into(), "textureless".into()]);
        set(t, "data.synthetic", "stress_families", families);
    });
    let out = trainer(&["--config", path.to_str().unwrap()]);
    assert!(out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("held-out at step 2: absrel") && stdout.contains("transfer family at step 2: absrel"),
        "{stdout}"
    );
    assert!(stdout.contains("given prior") && stdout.contains("before training"), "{stdout}");
    let s = summary(&dir.join("transfer"));
    assert!(stdout.contains("after a per-image median scale (structure alone): network"), "{stdout}");
    for key in ["final_val_prior", "transfer_val_prior"] {
        let prior = s[key]["absrel"].as_f64().unwrap();
        assert!(prior > 0.0 && prior < 50.0, "{key}: {prior}");
        // The synthetic prior's global scale error is gone after the median scale: less error, never more.
        let aligned = s[format!("{key}_median_aligned")]["absrel"].as_f64().unwrap();
        assert!(aligned > 0.0 && aligned < prior, "{key}: {aligned} after the median scale, {prior} as given");
    }
    for key in ["final_val", "transfer_val"] {
        assert!(s[key]["final_median_aligned"]["absrel"].as_f64().unwrap().is_finite(), "{key}");
    }
    for key in ["initial_transfer_val", "transfer_val"] {
        assert!(s[key]["absrel"].as_f64().unwrap().is_finite(), "{key}");
        assert_eq!(s[key]["samples"].as_u64(), Some(2), "{key}: validation.samples images");
    }
    assert_ne!(s["transfer_val"]["absrel"], s["final_val"]["absrel"], "another split than the held-out one");
    // Every family in one place: held-out, transfer and each stress family, before and after, next to its prior.
    let families = s["families"].as_object().unwrap();
    let names: Vec<&str> = families.keys().map(String::as_str).collect();
    assert_eq!(names, ["held_out", "local_field", "textureless", "transfer"]);
    assert_eq!(s["families"]["transfer"]["final"], s["transfer_val"]);
    assert_eq!(s["families"]["held_out"]["prior"], s["final_val_prior"]);
    for name in ["local_field", "textureless"] {
        let f = &s["families"][name];
        for key in ["initial", "final"] {
            assert!(f[key]["absrel"].as_f64().unwrap().is_finite(), "{name}.{key}");
            let worse = f[key]["worse_than_prior"].as_f64().unwrap();
            assert!((0.0..=100.0).contains(&worse), "{name}.{key}: {worse}");
            assert_eq!(f[key]["stages"].as_array().unwrap().len(), 4, "{name}.{key}");
            assert!(f[key]["mono_after_mdr"]["absrel"].as_f64().is_some(), "{name}.{key}: D_mono after MDR");
        }
        assert!(stdout.contains(&format!("`{name}` stress family at step 2: absrel")), "{stdout}");
    }
    // local_field's prior has no global error and is at most ~10 % off; the textureless scenes' prior is the
    // default realistic one: the two families' priors differ.
    let prior = |name: &str| s["families"][name]["prior"]["absrel"].as_f64().unwrap();
    assert!(prior("local_field") > 0.5 && prior("local_field") < 10.0, "{}", prior("local_field"));
    assert_ne!(prior("local_field"), prior("textureless"));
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
    // loads it (weights and the network configuration beside them) without a missing tensor: through `runtime`'s
    // export format, as `m2depth infer` loads it (`eval::infer::network::Network::load`; the trainer does not depend
    // on eval).
    assert!(tensors(&dir.join("parts.safetensors")).iter().any(|(name, _)| name.starts_with("dfm.")));
    let weights = dir.join("parts.safetensors");
    let config = runtime::export::load_config(&runtime::export::config_path(&weights)).expect("the export's config");
    let net = config.init(&burn::tensor::Device::flex()).unwrap();
    let net = runtime::export::load_weights(net, &weights, |_| false).expect("the inference side loads the export");
    assert!(net.dfm.is_some() && config.mdr.is_some());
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
fn mdr_recompute_trains_like_the_plain_backward_pass() {
    // `run.mdr_recompute` changes how the gradients are computed (model::recompute; every gradient is compared
    // with one plain backward pass in the model's tests), not what the run learns: two steps each, the same
    // held-out figures up to float rounding (the untracked MDR pass sums its convolutions in another order, and
    // Adam's normalised steps amplify that on near-zero gradients).
    let dir = scratch("recompute");
    let steps = |t: &mut toml::Table| set(t, "optim", "max_steps", toml::Value::Integer(2));
    let plain = recipe(&dir, "plain", steps);
    let recomputed = recipe(&dir, "recomputed", |t| {
        steps(t);
        set(t, "run", "mdr_recompute", toml::Value::Boolean(true));
    });
    assert!(trainer(&["--config", plain.to_str().unwrap()]).status.success());
    let out = trainer(&["--config", recomputed.to_str().unwrap()]);
    assert!(out.status.success());
    assert!(stderr_of(&out).contains("MDR is recomputed in the backward pass"), "{}", stderr_of(&out));
    let (a, b) = (summary(&dir.join("plain")), summary(&dir.join("recomputed")));
    assert_eq!(b["steps"].as_u64(), Some(2));
    for (run, key) in [("initial", "initial_val"), ("final", "final_val")] {
        let (x, y) = (a[key]["absrel"].as_f64().unwrap(), b[key]["absrel"].as_f64().unwrap());
        // Measured: identical initially, 15.209 vs 15.230 % after the two steps (the steps move it by 3.5 points).
        assert!((x - y).abs() <= 5e-3 * x.abs(), "{run} abs-rel {x} plain, {y} recomputed");
    }
    let moved = (a["initial_val"]["absrel"].as_f64().unwrap() - a["final_val"]["absrel"].as_f64().unwrap()).abs();
    assert!(moved > 1e-3 * a["final_val"]["absrel"].as_f64().unwrap(), "two steps must move the figures ({moved})");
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
    // BlendedMVS depths are rescaled per scan to depth_min = 100 (as MonoMVSNet): errors in those units are finite.
    assert!(
        s["initial_val"]["mae"].as_f64().unwrap().is_finite() && s["final_val"]["absrel"].as_f64().unwrap().is_finite()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn trainer_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut cmd = Command::new(TRAINER);
    cmd.args(args);
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.output().expect("the trainer binary runs")
}

fn stderr_of(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn step_dirs(run: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(run.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.starts_with("step-") || n.starts_with('.'))
        .collect();
    names.sort();
    names
}

#[test]
fn resume_and_export_fall_back_past_a_damaged_checkpoint() {
    let dir = scratch("fallback");
    let path = recipe(&dir, "fb", |t| {
        set(t, "optim", "max_steps", toml::Value::Integer(6));
        set(t, "checkpoint", "keep_last", toml::Value::Integer(3));
        set(t, "validation", "at_start", toml::Value::Boolean(false));
    });
    assert!(trainer(&["--config", path.to_str().unwrap()]).status.success());
    let run = dir.join("fb");
    assert_eq!(step_dirs(&run), ["step-000000002", "step-000000004", "step-000000006"]);
    // The newest checkpoint's weights half-copied.
    let model = run.join("checkpoints/step-000000006/model.bpk");
    let len = std::fs::metadata(&model).unwrap().len();
    std::fs::OpenOptions::new().write(true).open(&model).unwrap().set_len(len / 2).unwrap();
    // export: the named checkpoint is refused, the run directory gives the newest good one with a warning.
    for flag in ["--run", "--checkpoint"] {
        let named = trainer(&["export", flag, run.join("6").to_str().unwrap(), "--out", "/dev/null/x"]);
        assert!(!named.status.success() && stderr_of(&named).contains("truncated"), "{flag}: {}", stderr_of(&named));
    }
    let out = dir.join("fb.safetensors");
    let e = trainer(&["export", "--run", run.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(e.status.success(), "{}", stderr_of(&e));
    assert!(stderr_of(&e).contains("skipped checkpoint") && stderr_of(&e).contains("step-000000006"));
    assert!(String::from_utf8_lossy(&e.stdout).contains("step-000000004"));
    // `--checkpoint`, the flag's earlier name, takes the same and writes the same file.
    let old = dir.join("fb-old.safetensors");
    let e = trainer(&["export", "--checkpoint", run.to_str().unwrap(), "--out", old.to_str().unwrap()]);
    assert!(e.status.success() && String::from_utf8_lossy(&e.stdout).contains("step-000000004"), "{}", stderr_of(&e));
    assert_eq!(tensors(&old), tensors(&out));
    // One of the two, not both; and an exported file is refused with what to pass instead.
    let both =
        trainer(&["export", "--run", run.to_str().unwrap(), "--checkpoint", run.to_str().unwrap(), "--out", "x"]);
    assert!(!both.status.success() && stderr_of(&both).contains("cannot be used with"), "{}", stderr_of(&both));
    let none = trainer(&["export", "--out", "x"]);
    assert!(!none.status.success() && stderr_of(&none).contains("--run"), "{}", stderr_of(&none));
    let exported = trainer(&["export", "--run", out.to_str().unwrap(), "--out", "/dev/null/x"]);
    let err = stderr_of(&exported);
    assert!(
        !exported.status.success() && err.contains("exported weights file") && err.contains("fb.safetensors"),
        "{err}"
    );
    // --resume: step 6 skipped (named, with the reason) and set aside; training continues from step 4.
    let r = trainer(&["--resume", run.to_str().unwrap()]);
    assert!(r.status.success());
    let err = stderr_of(&r);
    assert!(
        err.contains("skipping checkpoint") && err.contains("step-000000006") && err.contains("truncated"),
        "{err}"
    );
    assert!(err.contains("resuming from") && err.contains("step-000000004 (step 4"), "{err}");
    assert_eq!(summary(&run)["steps"].as_u64(), Some(6));
    // The exported weights hold no NaN/inf.
    assert!(tensors(&out).iter().all(|(_, v)| v.iter().all(|x| x.is_finite())));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn one_trainer_per_run_directory() {
    let dir = scratch("lock");
    let path = recipe(&dir, "locked", |t| {
        set(t, "optim", "max_steps", toml::Value::Integer(1));
        set(t, "validation", "at_start", toml::Value::Boolean(false));
    });
    assert!(trainer(&["--config", path.to_str().unwrap()]).status.success());
    let run = dir.join("locked");
    assert!(!run.join("trainer.lock").exists(), "the lock goes when the trainer ends");
    // A live holder (a sleeping process of this host): refused, naming its PID, whether resuming or starting
    // a run of the same name.
    let mut holder = Command::new("sleep").arg("60").spawn().unwrap();
    let live = trainer::lock::LockInfo {
        pid: holder.id(),
        host: trainer::lock::host_name(),
        start_ticks: trainer::lock::process_start_ticks(holder.id()),
        since_unix: 0,
    };
    std::fs::write(run.join("trainer.lock"), serde_json::to_string(&live).unwrap()).unwrap();
    for args in [vec!["--resume", run.to_str().unwrap()], vec!["--config", path.to_str().unwrap()]] {
        let o = trainer(&args);
        assert!(!o.status.success());
        assert!(stderr_of(&o).contains(&format!("PID {}", holder.id())), "{}", stderr_of(&o));
    }
    assert!(!dir.join("locked-1").exists(), "no second run directory beside a running one");
    // The holder killed: the lock is stale and taken over with a message.
    holder.kill().unwrap();
    holder.wait().unwrap();
    let o = trainer(&["--resume", run.to_str().unwrap()]);
    assert!(o.status.success());
    assert!(stderr_of(&o).contains("taking over the stale lock"), "{}", stderr_of(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A private copy of the shared scenes (tests that damage files), and the first training scan's folder.
fn scenes_copy(dir: &Path) -> (PathBuf, PathBuf) {
    let root = dir.join("scenes");
    assert!(
        Command::new("cp")
            .args(["-r", scenes_root().to_str().unwrap(), root.to_str().unwrap()])
            .status()
            .unwrap()
            .success()
    );
    let scans = std::fs::read_to_string(root.join("train/scans.txt")).unwrap();
    let first =
        scans.lines().map(str::trim).find(|l| !l.is_empty() && l.parse::<usize>().is_err()).unwrap().to_string();
    let scan = root.join("train").join(first);
    (root, scan)
}

#[test]
fn a_bad_sample_mid_run_stops_with_a_checkpoint_or_is_skipped_and_counted() {
    let dir = scratch("badsample");
    let (root, scan) = scenes_copy(&dir);
    // A truncated ground-truth depth map, met mid-run (`--no-preflight`: as if damaged after the start).
    let depth = scan.join("depths/00000000.pfm");
    let bytes = std::fs::read(&depth).unwrap();
    std::fs::write(&depth, &bytes[..bytes.len() / 2]).unwrap();
    let base = |t: &mut toml::Table| {
        set(t, "data", "root", toml::Value::String(root.display().to_string()));
        set(t, "optim", "max_steps", toml::Value::Integer(8));
        set(t, "validation", "at_start", toml::Value::Boolean(false));
    };
    let stop = recipe(&dir, "stop", base);
    let o = trainer(&["--config", stop.to_str().unwrap(), "--no-preflight"]);
    assert!(!o.status.success());
    let err = stderr_of(&o);
    assert!(err.contains("00000000.pfm") && err.contains("checkpoint") && err.contains("saved"), "{err}");
    assert!(!step_dirs(&dir.join("stop")).is_empty(), "the last checkpoint is saved first");
    let skip = recipe(&dir, "skip", |t| {
        base(t);
        set(t, "data", "on_bad_sample", toml::Value::String("skip".into()));
        set(t, "data", "max_bad_fraction", toml::Value::Float(0.9));
        set(t, "optim", "epochs", toml::Value::Integer(3));
    });
    let o = trainer(&["--config", skip.to_str().unwrap(), "--no-preflight"]);
    assert!(o.status.success(), "{}", stderr_of(&o));
    let err = stderr_of(&o);
    // Met once per epoch, logged once per file.
    assert_eq!(
        (err.matches("warning: skipping training sample").count(), err.matches("00000000.pfm").count()),
        (1, 1),
        "{err}"
    );
    assert!(err.contains("00000000.pfm"), "{err}");
    let s = summary(&dir.join("skip"));
    let bad = s["bad_samples"].as_u64().unwrap();
    assert!(bad >= 1 && s["bad_files"][0].as_str().unwrap().ends_with("00000000.pfm"), "{s}");
    let tb = std::fs::read_dir(dir.join("skip/tensorboard")).unwrap().next().unwrap().unwrap().path();
    let tagged = trainer::tensorboard::read_events(&tb).unwrap().iter().any(|e| match &e.what {
        trainer::tensorboard::proto::What::Summary(v) => v.iter().any(|v| v.tag() == "data/bad_samples"),
        _ => false,
    });
    assert!(tagged, "data/bad_samples is logged");
    // The same bad file past `data.max_bad_fraction`: the run stops, saying so.
    let strict = recipe(&dir, "strict", |t| {
        base(t);
        set(t, "data", "on_bad_sample", toml::Value::String("skip".into()));
        set(t, "data", "max_bad_fraction", toml::Value::Float(0.0));
    });
    let o = trainer(&["--config", strict.to_str().unwrap(), "--no-preflight"]);
    assert!(!o.status.success() && stderr_of(&o).contains("data.max_bad_fraction"), "{}", stderr_of(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_preflight_names_a_damaged_file_before_the_first_step() {
    let dir = scratch("preflight");
    let (root, scan) = scenes_copy(&dir);
    // A truncated depth map: its header states more pixels than the file holds (no decode needed to see it).
    let depth = scan.join("depths/00000001.pfm");
    let bytes = std::fs::read(&depth).unwrap();
    std::fs::write(&depth, &bytes[..bytes.len() - 40]).unwrap();
    let path = recipe(&dir, "pre", |t| {
        set(t, "data", "root", toml::Value::String(root.display().to_string()));
        set(t, "optim", "max_steps", toml::Value::Integer(2));
        set(t, "validation", "at_start", toml::Value::Boolean(false));
    });
    let o = trainer(&["--config", path.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = stderr_of(&o);
    assert!(err.contains("pre-flight") && err.contains("00000001.pfm"), "{err}");
    assert!(!err.lines().any(|l| l.starts_with("step ")), "stopped before the first step: {err}");
    // --no-preflight: the same file is met while loading instead (and skipped here).
    let skip = recipe(&dir, "nopre", |t| {
        set(t, "data", "root", toml::Value::String(root.display().to_string()));
        set(t, "data", "on_bad_sample", toml::Value::String("skip".into()));
        set(t, "data", "max_bad_fraction", toml::Value::Float(0.9));
        set(t, "optim", "max_steps", toml::Value::Integer(2));
        set(t, "validation", "at_start", toml::Value::Boolean(false));
    });
    let o = trainer(&["--config", skip.to_str().unwrap(), "--no-preflight"]);
    assert!(o.status.success() && !stderr_of(&o).contains("pre-flight:"), "{}", stderr_of(&o));
    let s = summary(&dir.join("nopre"));
    assert!(s["bad_files"].as_array().unwrap().iter().any(|f| f.as_str().unwrap().ends_with("00000001.pfm")), "{s}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn write_failures_end_naming_the_file_and_keep_the_previous_checkpoint() {
    let dir = scratch("enospc");
    let path = recipe(&dir, "full", |t| {
        set(t, "optim", "max_steps", toml::Value::Integer(6));
        set(t, "validation", "at_start", toml::Value::Boolean(false));
    });
    let o =
        trainer_env(&["--config", path.to_str().unwrap()], &[("M2DEPTH_FAIL_WRITES", "step-000000004/optimizer.bpk")]);
    assert!(!o.status.success());
    let err = stderr_of(&o);
    assert!(err.contains("step-000000004/optimizer.bpk") && err.contains("No space left on device"), "{err}");
    assert!(err.contains("step-000000002 is intact"), "{err}");
    let run = dir.join("full");
    assert_eq!(step_dirs(&run), ["step-000000002"], "no half-written checkpoint, no temporary folder");
    // The previous checkpoint loads: the run resumes from it and finishes.
    let r = trainer(&["--resume", run.to_str().unwrap()]);
    assert!(r.status.success() && stderr_of(&r).contains("step-000000002 (step 2"), "{}", stderr_of(&r));
    // A refused TensorBoard write ends the run naming the event file.
    let tb = recipe(&dir, "tb", |t| set(t, "optim", "max_steps", toml::Value::Integer(2)));
    let o = trainer_env(&["--config", tb.to_str().unwrap()], &[("M2DEPTH_FAIL_WRITES", "tfevents=eacces")]);
    assert!(!o.status.success());
    let err = stderr_of(&o);
    assert!(err.contains("events.out.tfevents") && err.contains("Permission denied"), "{err}");
    // `trainer export` to a failing disk leaves no file under the final name.
    let out = dir.join("full.safetensors");
    let o = trainer_env(
        &["export", "--checkpoint", run.to_str().unwrap(), "--out", out.to_str().unwrap()],
        &[("M2DEPTH_FAIL_WRITES", "full.safetensors")],
    );
    assert!(!o.status.success() && stderr_of(&o).contains("No space left on device"), "{}", stderr_of(&o));
    let left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .filter(|n| n.to_string_lossy().contains("safetensors"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn print_config_prints_the_resolved_recipe_and_touches_nothing() {
    // configs/dtu.toml's data root does not exist here: --print-config must not look at it, nor create anything.
    let dir = scratch("print-config");
    let row_h = support::repo_root().join("configs/ablation/table5-H.toml");
    let out = Command::new(TRAINER)
        .current_dir(&dir)
        .args(["--config", row_h.to_str().unwrap(), "--backend", "ndarray", "--print-config"])
        .output()
        .expect("the trainer binary runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let printed = String::from_utf8(out.stdout).unwrap();
    // `extends` applied (the DTU recipe's data and optimiser), the row's own keys, --backend, and defaults that no
    // recipe in the chain names.
    for line in [
        "name = \"table5-H\"",
        "root = \"datasets/dtu_training\"",
        "milestones = [4, 6, 8]",
        "backend = \"ndarray\"",
        "lambda_ord = 0.02",
        "[model.fpe]",
        "depth = \"frustum\"",
        "frustum_depths = 8",
        "[model.cascade]",
    ] {
        assert!(printed.lines().any(|l| l.trim() == line), "missing `{line}` in:\n{printed}");
    }
    let got = trainer::config::TrainConfig::from_toml_unchecked(&printed, "printed").unwrap();
    let mut want = trainer::config::TrainConfig::resolve(&row_h).unwrap();
    want.run.backend = "ndarray".parse().unwrap();
    assert_eq!(got, want, "the printed recipe reads back as the resolved one");
    assert!(std::fs::read_dir(&dir).unwrap().next().is_none(), "--print-config wrote into the working folder");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `m2depth`, built beside `trainer` by the workspace's test build (`cargo test --workspace`).
fn m2depth_binary() -> PathBuf {
    let path = Path::new(TRAINER).with_file_name(format!("m2depth{}", std::env::consts::EXE_SUFFIX));
    assert!(path.is_file(), "{} is missing: build it with `cargo build --release -p eval`", path.display());
    path
}

#[test]
fn validation_and_eval_depth_report_the_same_numbers() {
    // The trainer's held-out report and `m2depth infer` + `eval-depth` on the same scene, views and weights: every
    // stage, D_mono before and after MDR, the given prior and the share of pixels worse than it.
    let dir = scratch("same-numbers");
    let path = recipe(&dir, "same", |t| {
        set(t, "optim", "max_steps", toml::Value::Integer(2));
        set(t, "validation", "samples", toml::Value::Integer(0));
    });
    assert!(trainer(&["--config", path.to_str().unwrap()]).status.success());
    let run = dir.join("same");
    let s = summary(&run);
    let model = dir.join("same.safetensors");
    export(&run, &model);
    let val_root = scenes_root().join("val");
    let (pred, report) = (dir.join("pred"), dir.join("depth.json"));
    let m2depth = |args: &[&str]| {
        let o = Command::new(m2depth_binary()).args(args).output().unwrap();
        assert!(o.status.success(), "m2depth {args:?}: {}", String::from_utf8_lossy(&o.stderr));
    };
    let (model, val_root, pred_s) = (model.to_str().unwrap(), val_root.to_str().unwrap(), pred.to_str().unwrap());
    m2depth(&[
        "infer",
        "--checkpoint",
        model,
        "--dataset",
        "scene",
        "--root",
        val_root,
        "--out",
        pred_s,
        "--views",
        "2",
        "--size",
        "64x64",
        "--mono-prior",
        "precomputed",
        "--save-stages",
    ]);
    m2depth(&[
        "eval-depth",
        "--depths",
        pred_s,
        "--dataset",
        "scene",
        "--root",
        val_root,
        "--out",
        report.to_str().unwrap(),
    ]);
    let e: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let val = &s["final_val"];
    let absrel = |v: &serde_json::Value| v["absrel"].as_f64().unwrap();
    let close = |what: &str, ours: f64, theirs: f64, tol: f64| {
        assert!((ours - theirs).abs() <= tol, "{what}: validation {ours}, eval-depth {theirs}");
    };
    assert_eq!(val["samples"].as_u64(), e["views"]["final"].as_u64(), "the same images");
    close("final", absrel(val), absrel(&e["metrics"]["final"]), 1e-3);
    for l in 0..4 {
        close(
            &format!("stage {}", l + 1),
            absrel(&val["stages"][l]),
            absrel(&e["metrics"][format!("stage{}", l + 1)]),
            1e-3,
        );
    }
    close("D_mono before MDR", absrel(&val["mono_before_mdr"]), absrel(&e["metrics"]["mono_before"]), 1e-3);
    close("D_mono after MDR", absrel(&val["mono_after_mdr"]), absrel(&e["metrics"]["mono_after"]), 1e-3);
    close("the given prior", absrel(&s["final_val_prior"]), absrel(&e["metrics"]["prior"]), 1e-3);
    let worse = val["worse_than_prior"].as_f64().unwrap();
    assert!(worse > 0.0 && worse < 100.0, "{worse}");
    close("worse than the prior", worse, e["worse_than_prior"].as_f64().unwrap(), 0.5);
    let _ = std::fs::remove_dir_all(&dir);
}
