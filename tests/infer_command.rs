//! `m2depth infer` end to end: an exported checkpoint (written here as `trainer export` writes one: the
//! SafeTensors weights and the `M2DepthConfig` JSON beside them) on a synthetic DTU-test scene, then `fuse` and
//! `eval-depth` on its output. The CLI's depth maps must equal the library's forward pass on the same sample.

use std::path::Path;
use std::process::Command;

use burn::config::Config;
use burn::tensor::Device;
use data::formats::{cam, pfm};
use data::synth::{SynthConfig, SynthLayout, generate};
use data::{DatasetConfig, DatasetKind, MonoPriorSource, MvsDataset};
use eval::infer::cascade_input;
use eval::infer::network::Network;
use eval::predictions::{MapKind, PredictionDir};
use model::M2DepthConfig;

mod support;
use support::{TempDir, export_checkpoint};

const BIN: &str = env!("CARGO_BIN_EXE_m2depth");

fn m2depth(args: &[&str]) -> (String, String) {
    let out = Command::new(BIN).args(args).output().expect("run m2depth");
    let (stdout, stderr) =
        (String::from_utf8_lossy(&out.stdout).into_owned(), String::from_utf8_lossy(&out.stderr).into_owned());
    assert!(out.status.success(), "m2depth {args:?} failed:\n{stderr}");
    (stdout, stderr)
}

/// The arguments every `infer` run here starts with: the checkpoint on a dtu-test scene at `root`, written to `out`.
fn infer_args<'a>(checkpoint: &'a Path, root: &'a Path, out: &'a Path) -> Vec<&'a str> {
    vec![
        "infer",
        "--checkpoint",
        checkpoint.to_str().unwrap(),
        "--dataset",
        "dtu-test",
        "--root",
        root.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]
}

#[test]
fn infer_writes_what_the_network_computes_and_feeds_fuse_and_eval_depth() {
    let tmp = TempDir::new("infer-e2e");
    let root = tmp.0.join("synth");
    generate(&SynthConfig::new(SynthLayout::DtuTest, 1, 5, [96, 128], 11), &root).unwrap();
    // Side-view attention off so that precomputed priors need no DFM; Cost-Crafter and MDR on.
    let checkpoint = export_checkpoint(&tmp.0, &M2DepthConfig::new().with_side_view_attention(None));
    let out = tmp.0.join("pred");
    let mut args = infer_args(&checkpoint, &root, &out);
    args.extend_from_slice(&[
        "--views",
        "3",
        "--size",
        "64x128",
        "--mono-prior",
        "precomputed",
        "--iters",
        "2,2,1,1",
        "--max-views",
        "2",
        "--save-stages",
    ]);
    let (stdout, _) = m2depth(&args);
    assert!(stdout.contains("s/view") && stdout.contains("peak memory"), "{stdout}");
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("infer.json")).unwrap()).unwrap();
    assert_eq!(run["views"].as_u64(), Some(2));
    assert!(run["seconds_per_view"].as_f64().unwrap() > 0.0);
    assert!(run["peak_memory_bytes"].as_u64().unwrap() > 1 << 20);
    assert_eq!(run["size"], serde_json::json!([64, 128]));

    let pred = PredictionDir::new(out.join("scan1"));
    let views = pred.views().unwrap();
    assert_eq!(views.len(), 2);
    // The same sample through the library, with the same weights and K.
    let device = Device::flex();
    let network = Network::load(&checkpoint, Some([2, 2, 1, 1]), None, &device).unwrap();
    let mut cfg = DatasetConfig::new(DatasetKind::DtuTest, &root);
    cfg.views = 3;
    cfg.size = Some([64, 128]);
    cfg.mono_prior = MonoPriorSource::Precomputed;
    let ds = MvsDataset::open(cfg).unwrap();
    let index = ds.entries().iter().position(|e| e.ref_view == views[0]).unwrap();
    let sample = ds.load(index).unwrap();
    let expected = network.forward(cascade_input(sample, &device).unwrap()).unwrap();
    let expected: Vec<f32> = expected.depth.into_data().try_into_vec_as::<f32>().unwrap();
    let written = pfm::read_depth(&pred.map(MapKind::Depth, None, views[0])).unwrap();
    assert_eq!((written.width, written.height), (128, 64));
    for (a, b) in written.data.iter().zip(&expected) {
        assert!((a - b).abs() <= 1e-4 * b.abs().max(1.0), "CLI {a} vs library {b}");
    }
    // The library's way in, `runtime::Network::infer`, is the path `infer` runs: the same maps, bit for bit.
    let options = runtime::LoadOptions { test_iterations: Some([2, 2, 1, 1]), dfm_weights: None };
    let maps = runtime::Network::load_with(&checkpoint, &options, &device)
        .unwrap()
        .infer(ds.load(index).unwrap(), &device)
        .unwrap();
    assert_eq!(maps.depth, written);
    assert_eq!(maps.confidence, pfm::read_depth(&pred.map(MapKind::Confidence, None, views[0])).unwrap());
    assert_eq!(maps.stages[0].0, pfm::read_depth(&pred.map(MapKind::Depth, Some(1), views[0])).unwrap());
    let conf = pfm::read_depth(&pred.map(MapKind::Confidence, None, views[0])).unwrap();
    assert!(conf.data.iter().all(|c| (0.0..=1.0).contains(c)));
    for (l, size) in [(1, (16, 8)), (4, (128, 64))] {
        let d = pfm::read_depth(&pred.map(MapKind::Depth, Some(l), views[0])).unwrap();
        assert_eq!((d.width, d.height), size);
    }
    let before = pfm::read_depth(&pred.map(MapKind::MonoBefore, None, views[0])).unwrap();
    assert_eq!((before.width, before.height), (16, 8));
    assert!(pred.vis(views[0], "depth").is_file() && pred.vis(views[0], "mono_after").is_file());
    // The written camera is the loader's: K of the 128×96 image cropped to 64 rows (cy − 16).
    let raw = cam::read(&root.join("scan1/cams").join(format!("{:08}_cam.txt", views[0]))).unwrap();
    let k = cam::read(&pred.cam(views[0])).unwrap().intrinsics;
    assert!((k[(1, 2)] - (raw.intrinsics[(1, 2)] - 16.0)).abs() < 1e-9 && k[(0, 0)] == raw.intrinsics[(0, 0)]);

    // The outputs feed the other commands.
    let cloud = tmp.0.join("cloud.ply");
    m2depth(&[
        "fuse",
        "--depths",
        pred.root.to_str().unwrap(),
        "--dataset",
        "dtu-test",
        "--root",
        root.to_str().unwrap(),
        "--out",
        cloud.to_str().unwrap(),
        "--conf",
        "0",
    ]);
    assert!(cloud.is_file());
    let metrics = tmp.0.join("depth.json");
    m2depth(&[
        "eval-depth",
        "--depths",
        out.to_str().unwrap(),
        "--dataset",
        "dtu-test",
        "--root",
        root.to_str().unwrap(),
        "--out",
        metrics.to_str().unwrap(),
    ]);
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&metrics).unwrap()).unwrap();
    for row in ["final", "stage1", "stage4", "mono_before", "mono_after"] {
        assert_eq!(m["views"][row].as_u64(), Some(2), "{row}: {m}");
        assert!(m["metrics"][row]["absrel"].as_f64().unwrap().is_finite());
    }
}

/// The depth `infer` wrote for `view` next to what the library computes with `network` on the same sample.
fn cli_and_library_depth(out: &Path, root: &Path, network: &Network, view: usize) -> (Vec<f32>, Vec<f32>) {
    let device = Device::flex();
    let mut cfg = DatasetConfig::new(DatasetKind::DtuTest, root);
    cfg.views = 3;
    cfg.size = Some([64, 128]);
    let ds = MvsDataset::open(cfg).unwrap();
    let index = ds.entries().iter().position(|e| e.ref_view == view).unwrap();
    let expected = network.forward(cascade_input(ds.load(index).unwrap(), &device).unwrap()).unwrap();
    let written = pfm::read_depth(&PredictionDir::new(out.join("scan1")).map(MapKind::Depth, None, view)).unwrap();
    (written.data, expected.depth.into_data().try_into_vec_as::<f32>().unwrap())
}

fn assert_close(a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len());
    for (a, b) in a.iter().zip(b) {
        assert!((a - b).abs() <= 1e-4 * b.abs().max(1.0), "CLI {a} vs library {b}");
    }
}

#[test]
fn infer_runs_the_exported_dfm_and_dfm_weights_replace_it() {
    let tmp = TempDir::new("infer-dfm");
    let root = tmp.0.join("synth");
    generate(&SynthConfig::new(SynthLayout::DtuTest, 1, 3, [96, 128], 5), &root).unwrap();
    // D_mono from the network's own DFM (no precomputed prior), a small DAv2 so that the test stays fast; the
    // export holds its (random) weights.
    let fixtures = support::dav2_fixtures();
    let small = model::dfm::DepthAnythingConfig::load(fixtures.join("small_model_config.json")).unwrap();
    let checkpoint =
        export_checkpoint(&tmp.0, &M2DepthConfig::new().with_side_view_attention(None).with_dfm(Some(small)));
    let run = |out: &Path, extra: &[&str]| {
        let mut args = infer_args(&checkpoint, &root, out);
        args.extend_from_slice(&[
            "--views",
            "3",
            "--size",
            "64x128",
            "--iters",
            "1,1,1,1",
            "--max-views",
            "1",
            "--no-png",
        ]);
        args.extend_from_slice(extra);
        m2depth(&args);
    };
    let device = Device::flex();
    let (exported, replaced) = (tmp.0.join("exported"), tmp.0.join("replaced"));
    run(&exported, &[]);
    let view = PredictionDir::new(exported.join("scan1")).views().unwrap()[0];
    let network = Network::load(&checkpoint, Some([1, 1, 1, 1]), None, &device).unwrap();
    let (cli, lib) = cli_and_library_depth(&exported, &root, &network, view);
    assert_close(&cli, &lib);
    // --dfm-weights: the fixture's trained-shape weights instead of the exported ones.
    let weights = fixtures.join("small.pth");
    run(&replaced, &["--dfm-weights", weights.to_str().unwrap()]);
    let network = Network::load(&checkpoint, Some([1, 1, 1, 1]), Some(&weights), &device).unwrap();
    let (cli_replaced, lib_replaced) = cli_and_library_depth(&replaced, &root, &network, view);
    assert_close(&cli_replaced, &lib_replaced);
    let moved = cli.iter().zip(&cli_replaced).filter(|(a, b)| a != b).count();
    assert!(
        moved > cli.len() / 2,
        "other DFM weights change D_mono and so the depth ({moved} of {} pixels)",
        cli.len()
    );
}

#[test]
fn infer_refuses_a_training_run_folder_and_says_to_export_it() {
    let tmp = TempDir::new("infer-folder");
    let run = tmp.0.join("run");
    std::fs::create_dir_all(&run).unwrap();
    let out = Command::new(BIN).args(infer_args(&run, &tmp.0, &tmp.0.join("pred"))).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains("is a folder") && stderr.contains("trainer export --run"), "{stderr}");
    assert!(!tmp.0.join("pred").exists(), "nothing written");
}

#[test]
fn infer_without_a_dfm_needs_precomputed_priors() {
    let tmp = TempDir::new("infer-nodfm");
    let root = tmp.0.join("synth");
    generate(&SynthConfig::new(SynthLayout::DtuTest, 1, 3, [64, 64], 5), &root).unwrap();
    let checkpoint = export_checkpoint(&tmp.0, &M2DepthConfig::new().with_side_view_attention(None).with_dfm(None));
    let pred = tmp.0.join("pred");
    let out = Command::new(BIN)
        .args(infer_args(&checkpoint, &root, &pred))
        .args(["--size", "64x64", "--views", "3"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("has no DFM") && stderr.contains("--mono-prior precomputed"),
        "{stderr}"
    );
}

#[test]
fn without_size_infer_keeps_the_stored_size_rounded_to_64_and_says_so() {
    let tmp = TempDir::new("infer-size");
    let root = tmp.0.join("synth");
    // DTU-test layout, but 96×160 images: not DTU's 1200×1600, so not the 832×1152 protocol size.
    generate(&SynthConfig::new(SynthLayout::DtuTest, 1, 3, [96, 160], 12), &root).unwrap();
    let checkpoint = export_checkpoint(&tmp.0, &M2DepthConfig::new().with_side_view_attention(None));
    let out = tmp.0.join("pred");
    let mut args = infer_args(&checkpoint, &root, &out);
    args.extend_from_slice(&["--views", "2", "--mono-prior", "precomputed", "--iters", "1,1,1,1", "--max-views", "1"]);
    let (stdout, _) = m2depth(&args);
    let first = stdout.lines().next().unwrap_or_default();
    assert!(first.starts_with("input 64x128 (stored 96x160, scale 0.800"), "{stdout}");
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("infer.json")).unwrap()).unwrap();
    assert_eq!(run["size"], serde_json::json!([64, 128]));
}

#[test]
fn a_failed_prediction_write_ends_naming_the_file_and_leaves_no_half_file() {
    let tmp = TempDir::new("infer-enospc");
    let root = tmp.0.join("synth");
    let scan = generate(&SynthConfig::new(SynthLayout::DtuTest, 1, 3, [64, 64], 5), &root).unwrap().scans[0].clone();
    let checkpoint = export_checkpoint(&tmp.0, &M2DepthConfig::new().with_side_view_attention(None));
    let out = tmp.0.join("pred");
    let mut args = infer_args(&checkpoint, &root, &out);
    args.extend_from_slice(&["--views", "2", "--mono-prior", "precomputed", "--iters", "1,1,1,1", "--max-views", "1"]);
    // The final depth map onto a full disk (fault injection: ENOSPC once the bytes are written).
    let o = Command::new(BIN).args(&args).env("M2DEPTH_FAIL_WRITES", "/depth/0000").output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{stderr}");
    let depth_dir = PredictionDir::new(out.join(&scan)).map_dir(MapKind::Depth, None);
    assert!(
        stderr.contains(&depth_dir.display().to_string()) && stderr.contains("No space left on device"),
        "{stderr}"
    );
    let names: Vec<String> = std::fs::read_dir(&depth_dir)
        .map(|d| d.map(|e| e.unwrap().file_name().into_string().unwrap()).collect())
        .unwrap_or_default();
    assert!(names.is_empty(), "nothing stays behind under a final or temporary name: {names:?}");
}
