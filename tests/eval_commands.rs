//! End-to-end runs of `m2depth fuse`, `eval-cloud` and `eval-depth` through the real binary and real files, on a
//! synthetic scene written by `data::synth` in the DTU-test layout (exact ground-truth depth).
//!
//! The "predictions" are the ground-truth depth maps themselves (and a copy shifted by a known offset), so the
//! expected scores are known: fusing exact depth lands on the surface, an offset of δ gives an MAE of δ.

use std::path::{Path, PathBuf};
use std::process::Command;

use data::DepthMap;
use data::formats::{cam, pfm};
use data::synth::{SynthConfig, SynthLayout, generate};
use eval::mat::{MatArray, MatFile};
use eval::ply::{PointCloud, read_ply, write_ply};
use eval::predictions::{MapKind, PredictionDir, ScanRecord};

mod support;
use support::TempDir;

const BIN: &str = env!("CARGO_BIN_EXE_m2depth");
const SIZE: [usize; 2] = [96, 128];
const VIEWS: usize = 6;

fn m2depth(args: &[&str]) -> String {
    let out = Command::new(BIN).args(args).output().expect("run m2depth");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "m2depth {args:?} failed:\n{stderr}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A one-scan synthetic DTU-test scene; returns (root, scan name).
fn scene(dir: &Path) -> (PathBuf, String) {
    let root = dir.join("synth");
    let summary = generate(&SynthConfig::new(SynthLayout::DtuTest, 1, VIEWS, SIZE, 7), &root).unwrap();
    (root, summary.scans[0].clone())
}

/// Writes a prediction folder whose depth maps are the scene's ground truth plus `offset`, with full confidence.
fn predictions_from_gt(root: &Path, scan: &str, out: &Path, offset: f32) -> PredictionDir {
    let pred = PredictionDir::new(out.join(scan));
    for dir in [pred.map_dir(MapKind::Depth, None), pred.map_dir(MapKind::Confidence, None), pred.root.join("cams")] {
        std::fs::create_dir_all(dir).unwrap();
    }
    let mut sources = std::collections::BTreeMap::new();
    for v in 0..VIEWS {
        let gt = pfm::read_depth(&root.join(scan).join("depths").join(format!("{v:08}.pfm"))).unwrap();
        let shifted = gt.map(|d| if d > 0.0 { d + offset } else { 0.0 });
        pfm::write_depth(&pred.map(MapKind::Depth, None, v), &shifted).unwrap();
        pfm::write_depth(&pred.map(MapKind::Confidence, None, v), &DepthMap::new(gt.width, gt.height, 1.0)).unwrap();
        std::fs::copy(root.join(scan).join("cams").join(format!("{v:08}_cam.txt")), pred.cam(v)).unwrap();
        sources.insert(v, vec![]);
    }
    pred.write_record(&ScanRecord { scan: scan.into(), size: SIZE, views: 2, view_ids: None, sources }).unwrap();
    pred
}

/// The scene's surface samples: every valid GT pixel of every view lifted to the world; also the mean pixel
/// footprint (depth / focal length), the spacing of these samples.
fn surface_samples(root: &Path, scan: &str) -> (PointCloud, f64) {
    let mut points = Vec::new();
    let mut footprint = (0.0, 0usize);
    for v in 0..VIEWS {
        let gt = pfm::read_depth(&root.join(scan).join("depths").join(format!("{v:08}.pfm"))).unwrap();
        let path = root.join(scan).join("cams").join(format!("{v:08}_cam.txt"));
        let camera = cam::read(&path).unwrap().camera(&path).unwrap();
        for y in 0..gt.height {
            for x in 0..gt.width {
                let d = gt.at(x, y) as f64;
                if d > 0.0 {
                    let p = camera.unproject(x as f64, y as f64, d);
                    points.push([p.x as f32, p.y as f32, p.z as f32]);
                    footprint.0 += d / camera.fx();
                    footprint.1 += 1;
                }
            }
        }
    }
    (PointCloud { points, colors: None, normals: None }, footprint.0 / footprint.1 as f64)
}

#[test]
fn fusing_ground_truth_depth_lands_on_the_surface() {
    let tmp = TempDir::new("fuse");
    let (root, scan) = scene(&tmp.0);
    let pred = predictions_from_gt(&root, &scan, &tmp.0.join("pred"), 0.0);
    let (gt, footprint) = surface_samples(&root, &scan);
    let gt_path = tmp.0.join("gt.ply");
    write_ply(&gt_path, &gt).unwrap();
    let root_s = root.to_str().unwrap();
    for method in ["dynamic", "geometric"] {
        let cloud_path = tmp.0.join(format!("{method}.ply"));
        m2depth(&[
            "fuse",
            "--depths",
            pred.root.to_str().unwrap(),
            "--dataset",
            "dtu-test",
            "--root",
            root_s,
            "--out",
            cloud_path.to_str().unwrap(),
            "--method",
            method,
            "--min-views",
            "2",
        ]);
        let cloud = read_ply(&cloud_path).unwrap();
        assert!(cloud.len() > gt.len() / 4, "{method}: {} points of {} surface samples", cloud.len(), gt.len());
        assert!(cloud.colors.as_ref().is_some_and(|c| c.iter().any(|c| c != &[0, 0, 0])), "{method}: no colours");
        let out = tmp.0.join(format!("{method}.json"));
        // The samples are a pixel footprint apart, so thin at a tenth of it (not DTU's 0.2 mm).
        let table = m2depth(&[
            "eval-cloud",
            "--cloud",
            cloud_path.to_str().unwrap(),
            "--gt",
            gt_path.to_str().unwrap(),
            "--downsample",
            &format!("{}", footprint / 10.0),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(table.contains("| overall (mm) |") || table.contains("overall (mm)"), "{table}");
        let j = json(&out);
        let row = &j["scans"][0];
        let (acc, comp) = (row["accuracy"].as_f64().unwrap(), row["completeness"].as_f64().unwrap());
        assert!(acc < 0.05 * footprint, "{method}: accuracy {acc} vs footprint {footprint}");
        assert!(comp < footprint, "{method}: completeness {comp} vs footprint {footprint}");
        assert!(out.with_extension("md").is_file());
    }
}

#[test]
fn depth_metrics_of_exact_and_offset_predictions() {
    let tmp = TempDir::new("depth");
    let (root, scan) = scene(&tmp.0);
    let root_s = root.to_str().unwrap();
    let cases =
        [(0.0f32, 0.0, 0.0, 0.0), (3.0, 3.0, 100.0, 0.0), (-5.0, 5.0, 100.0, 100.0), (-50.0, 50.0, 100.0, 100.0)];
    for (offset, mae, e2, e4) in cases {
        let out_dir = tmp.0.join(format!("pred{offset}"));
        predictions_from_gt(&root, &scan, &out_dir, offset);
        let out = tmp.0.join(format!("depth{offset}.json"));
        m2depth(&[
            "eval-depth",
            "--depths",
            out_dir.to_str().unwrap(),
            "--dataset",
            "dtu-test",
            "--root",
            root_s,
            "--out",
            out.to_str().unwrap(),
        ]);
        let m = &json(&out)["metrics"]["final"];
        let close = |key: &str, want: f64, tol: f64| {
            let got = m[key].as_f64().unwrap();
            assert!((got - want).abs() <= tol, "offset {offset}: {key} = {got}, expected {want}");
        };
        close("mae", mae, 1e-3);
        close("e2", e2, 1e-9);
        close("e4", e4, 1e-9);
        if offset == 0.0 {
            close("absrel", 0.0, 1e-9);
            close("inlier_1.03", 100.0, 1e-9);
        } else {
            // δ / d for d in the scene's depth range (hundreds of mm): a small positive relative error.
            let rel = m["absrel"].as_f64().unwrap();
            assert!(rel > 0.0 && rel < 100.0 * offset.abs() as f64 / 100.0, "absrel {rel}");
        }
        assert_eq!(json(&out)["views"]["final"].as_u64(), Some(VIEWS as u64));
        // The scene's own prior (mono_priors/, the stored size = the inference size): its row and the share of
        // pixels where the prediction is worse than it by > 1 % of depth, both computed here from the files.
        let (mut prior_rel, mut worse) = (0.0, 0.0);
        for v in 0..VIEWS {
            let gt = pfm::read_depth(&root.join(&scan).join("depths").join(format!("{v:08}.pfm"))).unwrap();
            let prior = pfm::read_depth(&root.join("mono_priors").join(&scan).join(format!("{v:08}.pfm"))).unwrap();
            let valid: Vec<usize> = (0..gt.data.len()).filter(|&i| gt.data[i] > 0.0).collect();
            let err = |i: usize| (prior.data[i] as f64 - gt.data[i] as f64).abs();
            prior_rel += valid.iter().map(|&i| err(i) / gt.data[i] as f64).sum::<f64>() / valid.len() as f64;
            let bad = valid.iter().filter(|&&i| offset.abs() as f64 > err(i) + 0.01 * gt.data[i] as f64).count();
            worse += 100.0 * bad as f64 / valid.len() as f64;
        }
        let report = json(&out);
        let got = report["metrics"]["prior"]["absrel"].as_f64().unwrap();
        assert!((got - 100.0 * prior_rel / VIEWS as f64).abs() < 1e-3, "prior absrel {got}");
        let got = report["worse_than_prior"].as_f64().unwrap();
        assert!((got - worse / VIEWS as f64).abs() < 1e-6, "offset {offset}: worse than the prior on {got} %");
        // Exact: never worse; 50 mm nearer: worse than the prior on most pixels (the prior is within ~5 % and 1 %
        // of the hundreds of mm here is below 50).
        assert!(
            if offset == 0.0 {
                got == 0.0
            } else if offset == -50.0 {
                got > 50.0
            } else {
                true
            },
            "{offset}: {got}"
        );
    }
}

#[test]
fn dtu_batch_mode_reads_the_official_layout() {
    let tmp = TempDir::new("dtu");
    let (root, scan) = scene(&tmp.0);
    let pred = predictions_from_gt(&root, &scan, &tmp.0.join("pred"), 0.0);
    let (gt, footprint) = surface_samples(&root, &scan);
    let clouds = tmp.0.join("clouds");
    std::fs::create_dir_all(&clouds).unwrap();
    let cloud_path = clouds.join(format!("{scan}.ply"));
    m2depth(&[
        "fuse",
        "--depths",
        pred.root.to_str().unwrap(),
        "--dataset",
        "dtu-test",
        "--root",
        root.to_str().unwrap(),
        "--out",
        cloud_path.to_str().unwrap(),
    ]);
    // The official evaluation folder: the GT as stl{NNN}_total.ply, an observation mask over the cloud's box
    // that observes only the half x < (min + max) / 2, and a ground plane below everything.
    let n: u32 = scan.trim_start_matches(|c: char| !c.is_ascii_digit()).parse().unwrap();
    let eval_root = tmp.0.join("SampleSet");
    std::fs::create_dir_all(eval_root.join("Points/stl")).unwrap();
    std::fs::create_dir_all(eval_root.join("ObsMask")).unwrap();
    write_ply(&eval_root.join(format!("Points/stl/stl{n:03}_total.ply")), &gt).unwrap();
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in &gt.points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k] as f64);
            hi[k] = hi[k].max(p[k] as f64);
        }
    }
    let res = 4.0 * footprint;
    let dims: Vec<usize> = (0..3).map(|k| ((hi[k] - lo[k]) / res).ceil() as usize + 2).collect();
    let mut mask = vec![false; dims.iter().product()];
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] / 2 {
                mask[i + dims[0] * (j + dims[1] * k)] = true;
            }
        }
    }
    let bb = vec![lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]];
    MatFile {
        arrays: vec![
            MatArray::logical("ObsMask", dims.clone(), mask),
            MatArray::numeric("BB", vec![2, 3], bb),
            MatArray::numeric("Res", vec![1, 1], vec![res]),
        ],
    }
    .write(&eval_root.join(format!("ObsMask/ObsMask{n}_10.mat")), true)
    .unwrap();
    // P·[x y z 1] > 0 for every point: z − (min z − 1) > 0.
    MatFile { arrays: vec![MatArray::numeric("P", vec![4, 1], vec![0.0, 0.0, 1.0, -(lo[2] - 1.0)])] }
        .write(&eval_root.join(format!("ObsMask/Plane{n}.mat")), true)
        .unwrap();
    let out = tmp.0.join("dtu.json");
    m2depth(&[
        "eval-cloud",
        "--clouds",
        clouds.to_str().unwrap(),
        "--dtu-root",
        eval_root.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let row = &json(&out)["scans"][0];
    assert_eq!(row["scan"].as_str(), Some(scan.as_str()));
    let (points, in_mask) = (row["points_downsampled"].as_u64().unwrap(), row["points_in_mask"].as_u64().unwrap());
    // Half the box is observed: some but not all thinned points count for accuracy.
    assert!(in_mask > 0 && in_mask < points, "{row}");
    assert_eq!(row["gt_points"].as_u64(), Some(gt.len() as u64));
    assert!(row["accuracy"].as_f64().unwrap() < 0.05 * footprint, "{row}");
}

#[test]
fn a_failed_cloud_write_ends_naming_the_file_and_leaves_the_previous_one() {
    let tmp = TempDir::new("fuse-enospc");
    let (root, scan) = scene(&tmp.0);
    let pred = predictions_from_gt(&root, &scan, &tmp.0.join("pred"), 0.0);
    let cloud_path = tmp.0.join("cloud.ply");
    let args = [
        "fuse",
        "--depths",
        pred.root.to_str().unwrap(),
        "--dataset",
        "dtu-test",
        "--root",
        root.to_str().unwrap(),
        "--out",
        cloud_path.to_str().unwrap(),
        "--min-views",
        "2",
    ];
    m2depth(&args);
    let before = std::fs::read(&cloud_path).unwrap();
    // The same fusion onto a disk that fills up (fault injection: ENOSPC once the bytes are written).
    for (spec, reason) in [("cloud.ply", "No space left on device"), ("cloud.ply=eacces", "Permission denied")] {
        let out = Command::new(BIN).args(args).env("M2DEPTH_FAIL_WRITES", spec).output().unwrap();
        assert!(!out.status.success());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(cloud_path.to_str().unwrap()) && stderr.contains(reason), "{stderr}");
        assert_eq!(std::fs::read(&cloud_path).unwrap(), before, "the previous cloud is intact");
        let names: Vec<String> =
            std::fs::read_dir(&tmp.0).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
        assert!(!names.iter().any(|n| n.contains(".tmp-")), "a temporary file was left: {names:?}");
    }
}
