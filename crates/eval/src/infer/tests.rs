//! The inference loop on a synthetic DTU-test scene with a known forward function: a constant depth (the middle
//! of each sample's range) at every stage, so what lands on disk is predictable.

use burn::tensor::{Device, Tensor};
use data::formats::{cam, pfm};
use data::synth::{SynthConfig, SynthLayout, generate};
use data::{DatasetConfig, DatasetKind};
use model::outputs::{CascadeInput, CascadeOutput, StageOutput};

use super::*;
use crate::predictions::{MapKind, PredictionDir};

struct TempDir(std::path::PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn scene(tag: &str) -> (TempDir, std::path::PathBuf) {
    let dir = TempDir(std::env::temp_dir().join(format!("m2depth-infer-{tag}-{}", std::process::id())));
    let root = dir.0.join("synth");
    generate(&SynthConfig::new(SynthLayout::DtuTest, 1, 5, [96, 128], 3), &root).unwrap();
    (dir, root)
}

/// Outputs with depth (dmin + dmax) / 2 everywhere, confidence 0.75, D_mono = dmin.
fn constant_forward(input: CascadeInput) -> Result<CascadeOutput, EvalError> {
    let [b, _, _, h, w] = input.images.dims();
    let device = input.images.device();
    let mid = ((input.depth_min.clone() + input.depth_max.clone()) / 2.0).into_scalar();
    let lo = input.depth_min.clone().into_scalar();
    let stages: Vec<StageOutput> = (0..4)
        .map(|l| {
            let (hl, wl) = (h >> (3 - l), w >> (3 - l));
            let full = |v: f32| Tensor::<3>::full([b, hl, wl], v, &device);
            StageOutput {
                hypotheses: Tensor::zeros([b, 1, hl, wl], &device),
                cost_volume_raw: Tensor::zeros([b, 1, 1, hl, wl], &device),
                cost_volume_reg: Tensor::zeros([b, 1, 1, hl, wl], &device),
                logits: Tensor::zeros([b, 1, hl, wl], &device),
                probability_volume: Tensor::ones([b, 1, hl, wl], &device),
                depth_readout: full(mid),
                confidence_readout: full(0.75),
                mdr: None,
                depth: full(mid),
                confidence: full(0.75),
                mono: Some(full(lo)),
            }
        })
        .collect();
    Ok(CascadeOutput {
        depth: stages[3].depth.clone(),
        confidence: stages[3].confidence.clone(),
        mono_prior: Some(Tensor::full([b, h / 8, w / 8], lo, &device)),
        stages,
    })
}

#[test]
fn every_reference_is_run_and_written_with_the_adjusted_camera() {
    let (dir, root) = scene("entries");
    let out = dir.0.join("pred");
    let mut cfg = DatasetConfig::new(DatasetKind::DtuTest, &root);
    cfg.views = 3;
    cfg.size = Some([64, 64]);
    let mut seen_views = Vec::new();
    let mut forward = |input: CascadeInput| {
        seen_views.push(input.images.dims()[1]);
        constant_forward(input)
    };
    let opts = InferOptions { write: WriteOptions { stages: true, pngs: true }, ..Default::default() };
    let summary = run_dataset(cfg, &opts, &out, &Device::flex(), &mut forward).unwrap();
    assert_eq!(summary.views, 5);
    assert!(seen_views.iter().all(|&v| v == 3), "{seen_views:?}");
    let pred = PredictionDir::new(out.join("scan1"));
    let record = pred.record().unwrap().unwrap();
    assert_eq!((record.size, record.views, record.sources.len()), ([64, 64], 3, 5));
    assert!(record.sources.values().all(|s| s.len() == 2));
    for view in 0..5 {
        let raw = cam::read(&root.join("scan1/cams").join(format!("{view:08}_cam.txt"))).unwrap();
        let written = cam::read(&pred.cam(view)).unwrap();
        // 128×96 covers 64×64 at s = 2/3 (85.33×64), centred: crop x0 = floor(21.33 / 2) = 10.
        let s = 64.0 / 96.0;
        assert!((written.intrinsics[(0, 0)] - raw.intrinsics[(0, 0)] * s).abs() < 1e-9);
        assert!((written.intrinsics[(0, 2)] - (raw.intrinsics[(0, 2)] * s - 10.0)).abs() < 1e-9);
        assert!((written.intrinsics[(1, 2)] - raw.intrinsics[(1, 2)] * s).abs() < 1e-9);
        assert_eq!(written.extrinsics, raw.extrinsics);
        let (lo, hi) = (written.depth_line[0], written.depth_line[1]);
        let depth = pfm::read_depth(&pred.map(MapKind::Depth, None, view)).unwrap();
        assert_eq!((depth.width, depth.height), (64, 64));
        assert!(depth.data.iter().all(|&d| (d as f64 - (lo + hi) / 2.0).abs() < 1e-2 * hi), "view {view}");
        let before = pfm::read_depth(&pred.map(MapKind::MonoBefore, None, view)).unwrap();
        assert_eq!((before.width, before.height), (8, 8));
        let stage2 = pfm::read_depth(&pred.map(MapKind::Confidence, Some(2), view)).unwrap();
        assert_eq!((stage2.width, stage2.height, stage2.data[0]), (16, 16, 0.75));
        assert!(pred.vis(view, "depth").is_file() && pred.vis(view, "mono_after").is_file());
    }
    assert!(summary.seconds_per_view >= 0.0 && summary.peak_memory_bytes.is_some());
}

#[test]
fn explicit_view_sets_make_each_view_the_reference_in_turn() {
    let (dir, root) = scene("explicit");
    let out = dir.0.join("pred");
    let mut cfg = DatasetConfig::new(DatasetKind::DtuTest, &root);
    cfg.size = Some([64, 64]);
    let mut seen = Vec::new();
    let mut forward = |input: CascadeInput| {
        seen.push(input.images.dims()[1]);
        constant_forward(input)
    };
    let opts = InferOptions { view_ids: Some(vec![4, 1, 2]), ..Default::default() };
    let summary = run_dataset(cfg, &opts, &out, &Device::flex(), &mut forward).unwrap();
    assert_eq!(summary.views, 3);
    assert_eq!(seen, vec![3, 3, 3]);
    let record = PredictionDir::new(out.join("scan1")).record().unwrap().unwrap();
    assert_eq!(record.view_ids, Some(vec![4, 1, 2]));
    assert_eq!(record.sources[&4], vec![1, 2]);
    assert_eq!(record.sources[&1], vec![4, 2]);
    assert_eq!(PredictionDir::new(out.join("scan1")).views().unwrap(), vec![1, 2, 4]);
    // Errors name what is wrong.
    let bad = InferOptions { view_ids: Some(vec![1, 99]), ..Default::default() };
    let msg = run_dataset(
        DatasetConfig::new(DatasetKind::DtuTest, &root),
        &bad,
        &out,
        &Device::flex(),
        &mut constant_forward,
    )
    .unwrap_err()
    .to_string();
    assert!(msg.contains("view 99"), "{msg}");
}
