//! Loader tests on synthetic scenes written in the real layouts (round trips, reprojection, stages, priors,
//! augmentation) and on broken copies of them (every error names its file).

use std::path::PathBuf;

use geometry::{Camera, reproject};

use super::discover::natural_sort;
use super::*;
use crate::formats::pair;
use crate::formats::{cam, pfm};
use crate::raster::{IMAGENET_MEAN, IMAGENET_STD, ImageF32};
use crate::synth::{PriorErrors, SynthConfig, SynthLayout, generate};
use crate::test_support::TempDir;

fn synth(dir: &TempDir, layout: SynthLayout, views: usize, size: [usize; 2], exact_priors: bool) -> PathBuf {
    let root = dir.path().join("data");
    let mut cfg = SynthConfig::new(layout, 1, views, size, 11);
    if exact_priors {
        cfg.prior_errors = PriorErrors::exact();
    }
    generate(&cfg, &root).unwrap();
    root
}

/// The sample whose reference is `view` (same light), loaded with `cfg`.
fn sample_with_ref(ds: &MvsDataset, view: usize, light: Option<usize>) -> MvsSample {
    let i = ds.entries().iter().position(|e| e.ref_view == view && e.light == light).unwrap();
    ds.load(i).unwrap()
}

/// Reprojects every valid reference pixel into `src` and compares with `src_depth` (bilinear where its four
/// neighbours agree, i.e. away from depth edges) where the point is not occluded. Returns (checked, within 0.5%).
fn reprojection_agreement(
    ref_cam: &Camera,
    ref_depth: &DepthMap,
    src_cam: &Camera,
    src_depth: &DepthMap,
) -> (usize, usize) {
    let (mut checked, mut good) = (0, 0);
    for y in 0..ref_depth.height {
        for x in 0..ref_depth.width {
            let d = ref_depth.at(x, y) as f64;
            if d <= 0.0 {
                continue;
            }
            let Some((uv, z)) = reproject(ref_cam, src_cam, x as f64, y as f64, d) else { continue };
            let (x0, y0) = (uv.x.floor(), uv.y.floor());
            if x0 < 0.0 || y0 < 0.0 || x0 + 1.0 >= src_depth.width as f64 || y0 + 1.0 >= src_depth.height as f64 {
                continue;
            }
            let (xi, yi) = (x0 as usize, y0 as usize);
            let n = [
                src_depth.at(xi, yi),
                src_depth.at(xi + 1, yi),
                src_depth.at(xi, yi + 1),
                src_depth.at(xi + 1, yi + 1),
            ];
            let (lo, hi) = n.iter().fold((f32::INFINITY, 0.0f32), |(a, b), &v| (a.min(v), b.max(v)));
            if lo <= 0.0 || hi / lo > 1.02 {
                continue;
            }
            let s = src_depth.bilinear(uv.x, uv.y) as f64;
            if z > s * 1.02 {
                continue; // occluded in the source
            }
            checked += 1;
            if ((s - z) / z).abs() < 0.005 {
                good += 1;
            }
        }
    }
    (checked, good)
}

/// `min_good`: fraction of the checked pixels that must agree within 0.5%.
fn assert_reprojection(ds: &MvsDataset, light: Option<usize>, min_good: f64) {
    let s = ds.load(ds.entries().iter().position(|e| e.light == light).unwrap()).unwrap();
    let ref_depth = &s.depth_gt.as_ref().unwrap()[3];
    for (k, &src) in s.src_views.iter().enumerate() {
        let other = sample_with_ref(ds, src, light);
        let src_depth = &other.depth_gt.as_ref().unwrap()[3];
        // The loaded cameras of the same view agree whichever sample they come from.
        assert!((other.cameras[0].intrinsics - s.cameras[k + 1].intrinsics).norm() < 1e-9);
        let (checked, good) = reprojection_agreement(&s.cameras[0], ref_depth, &s.cameras[k + 1], src_depth);
        let valid = ref_depth.data.iter().filter(|d| **d > 0.0).count();
        assert!(checked * 4 > valid, "too few overlapping pixels: {checked} of {valid}");
        assert!(good as f64 >= min_good * checked as f64, "{good} of {checked} within 0.5% (view {src})");
    }
}

#[test]
fn synthetic_dtu_round_trips_through_the_training_loader() {
    let dir = TempDir::new("ds-dtu");
    let root = synth(&dir, SynthLayout::Dtu, 6, [64, 80], true);
    let mut cfg = DatasetConfig::new(DatasetKind::Dtu, &root);
    cfg.views = 3;
    cfg.mono_prior = MonoPriorSource::Precomputed;
    let ds = MvsDataset::open(cfg).unwrap();
    assert_eq!(ds.scans()[0].name, "scan1");
    assert_eq!(ds.len() + ds.skipped(), 6 * 7, "49 → 6 views × 7 lights");
    let s = ds.load(0).unwrap();
    assert_eq!((s.views(), s.size(), s.light), (3, (64, 80), Some(0)));
    // K = the 1/4 cam file ×4: the crop's K.
    let file = cam::read(&root.join("Cameras/train/00000000_cam.txt")).unwrap();
    let k = s.cameras[0].intrinsics;
    assert!(
        (k[(0, 0)] - 4.0 * file.intrinsics[(0, 0)]).abs() < 1e-9
            && (k[(1, 2)] - 4.0 * file.intrinsics[(1, 2)]).abs() < 1e-9
    );
    // Ground truth = Depths_raw ×0.5 nearest, centre-cropped to the image (offsets (10, 6) here, (80, 44) for DTU).
    let raw = pfm::read_depth(&root.join("Depths_raw/scan1/depth_map_0000.pfm")).unwrap();
    assert_eq!((raw.width, raw.height), (200, 152));
    let gt = &s.depth_gt.as_ref().unwrap()[3];
    for (x, y) in [(0, 0), (40, 30), (79, 63)] {
        assert_eq!(gt.at(x, y), raw.at(2 * (x + 10), 2 * (y + 6)));
    }
    let range = file.depth_range(&DepthRangeRule::default(), Path::new("c")).unwrap();
    assert!((s.depth_min as f64 - range.min).abs() < 1e-3 && (s.depth_max as f64 - range.max).abs() < 1e-2);
    assert!(gt.data.iter().filter(|d| **d > 0.0).all(|d| (*d as f64) > range.min && (*d as f64) < range.max));
    // Exact priors, kept at the input size: read at the stage-1 pixels (every 8th) it is the stage-1 ground truth
    // wherever that is valid.
    let prior = s.mono_prior.as_ref().unwrap();
    let gt1 = &s.depth_gt.as_ref().unwrap()[0];
    assert_eq!((prior.width, prior.height), (80, 64));
    for (i, g) in gt1.data.iter().enumerate() {
        let p = prior.at(8 * (i % gt1.width), 8 * (i / gt1.width));
        if *g > 0.0 {
            assert!((p - g).abs() < 1e-3 * g, "{p} vs {g}");
        }
    }
    assert_reprojection(&ds, Some(0), 0.99);
}

#[test]
fn stage_ground_truth_and_intrinsics_agree_at_every_stage() {
    let dir = TempDir::new("ds-stage");
    let root = synth(&dir, SynthLayout::Dtu, 4, [64, 80], false);
    let mut cfg = DatasetConfig::new(DatasetKind::Dtu, &root);
    cfg.views = 2;
    let s = MvsDataset::open(cfg).unwrap().load(0).unwrap();
    let gt = s.depth_gt.as_ref().unwrap();
    let cam = &s.cameras[0];
    for (l, f) in crate::sample::STAGE_FACTORS.iter().enumerate() {
        assert_eq!((gt[l].width, gt[l].height), (80 / f, 64 / f));
        // Stage-l K: first two rows scaled by 1/f (DESIGN.md "Conventions").
        let stage_cam = cam.scaled(1.0 / *f as f64, 1.0 / *f as f64);
        for y in 0..gt[l].height {
            for x in 0..gt[l].width {
                let d = gt[l].at(x, y);
                assert_eq!(d, gt[3].at(f * x, f * y));
                if d > 0.0 {
                    let p = stage_cam.unproject(x as f64, y as f64, d as f64);
                    let (uv, z) = cam.project(&p).unwrap();
                    assert!((uv.x - (f * x) as f64).abs() < 1e-6 && (uv.y - (f * y) as f64).abs() < 1e-6);
                    assert!((z - d as f64).abs() < 1e-6 * z);
                }
            }
        }
    }
}

#[test]
fn scene_layout_reprojects_after_cover_resize_and_crop() {
    let dir = TempDir::new("ds-scene");
    let root = synth(&dir, SynthLayout::DtuTest, 5, [96, 128], false);
    for (size, kind) in [(None, DatasetKind::DtuTest), (Some([64, 80]), DatasetKind::Tnt)] {
        let mut cfg = DatasetConfig::new(kind, &root);
        cfg.views = 3;
        cfg.size = size;
        let ds = MvsDataset::open(cfg).unwrap();
        let s = ds.load(0).unwrap();
        assert_eq!(s.size(), size.map(|[h, w]| (h, w)).unwrap_or((96, 128)));
        assert!(s.light.is_none() && s.depth_gt.is_some());
        // Native size: exact. Resized: nearest-resampled ground truth sits up to half an input pixel off the
        // output pixel's ray (as cv2 INTER_NEAREST in the MVSNet family), which steep surfaces turn into > 0.5%.
        assert_reprojection(&ds, None, if size.is_none() { 0.99 } else { 0.8 });
    }
}

#[test]
fn blendedmvs_is_rescaled_by_100_over_depth_min() {
    let dir = TempDir::new("ds-bmvs");
    let root = synth(&dir, SynthLayout::BlendedMvs, 5, [48, 64], false);
    let mut cfg = DatasetConfig::new(DatasetKind::BlendedMvs, &root);
    cfg.views = 3;
    let ds = MvsDataset::open(cfg).unwrap();
    let pid = &ds.scans()[0].name;
    assert_eq!(pid.len(), 24);
    // The scale comes from the first reference of pair.txt.
    let first_ref = pair::read(&root.join(pid).join("cams/pair.txt")).unwrap().entries[0].ref_view;
    let first_cam = cam::read(&root.join(pid).join(format!("cams/{first_ref:08}_cam.txt"))).unwrap();
    assert_eq!(first_cam.depth_line.len(), 4);
    let scale = 100.0 / first_cam.depth_line[0];
    assert!((ds.scans()[0].depth_scale - scale).abs() < 1e-9 * scale);
    let first = ds.entries()[0].ref_view;
    let file = cam::read(&root.join(pid).join(format!("cams/{first:08}_cam.txt"))).unwrap();
    let s = ds.load(0).unwrap();
    assert!((s.depth_min as f64 - file.depth_line[0] * scale).abs() < 1e-3, "{}", s.depth_min);
    assert!((s.depth_scale as f64 - scale).abs() < 1e-6 * scale);
    let raw = pfm::read_depth(&root.join(pid).join(format!("rendered_depth_maps/{first:08}.pfm"))).unwrap();
    let gt = &s.depth_gt.as_ref().unwrap()[3];
    assert!(gt.at(32, 24) > 0.0);
    assert!((gt.at(32, 24) as f64 - raw.at(32, 24) as f64 * scale).abs() <= 1e-5 * gt.at(32, 24) as f64);
    let t = |c: &Camera| c.extrinsics.fixed_view::<3, 1>(0, 3).into_owned();
    assert!(
        (t(&s.cameras[0]) - t(&file.camera(Path::new("c")).unwrap()) * scale).norm() < 1e-6 * t(&s.cameras[0]).norm()
    );
    assert_reprojection(&ds, None, 0.99);
}

#[test]
fn augmented_samples_are_reproducible_and_photo_consistent() {
    let dir = TempDir::new("ds-aug");
    let root = synth(&dir, SynthLayout::Dtu, 6, [64, 80], false);
    let mut cfg = DatasetConfig::training(DatasetKind::Dtu, &root);
    cfg.views = 3;
    cfg.size = Some([48, 64]);
    cfg.seed = 5;
    let ds = MvsDataset::open(cfg).unwrap();
    let a = ds.load(3).unwrap();
    let b = ds.load(3).unwrap();
    assert_eq!(a.images, b.images);
    assert_eq!(a.src_views, b.src_views);
    ds.set_epoch(1);
    let c = ds.load(3).unwrap();
    assert!(a.images != c.images || a.depth_scale != c.depth_scale);
    assert!((0.8..1.25).contains(&(a.depth_scale as f64)));
    // A 3D point from the reference ground truth shows the same colour in each source (Lambertian surfaces, one
    // jitter draw for all views) after every view's own random resize-and-crop and the scene scale.
    for s in [&a, &c] {
        let gt = &s.depth_gt.as_ref().unwrap()[3];
        let unnorm =
            |img: &ImageF32, ch: usize, u: f64, v: f64| img.bilinear(ch, u, v) * IMAGENET_STD[ch] + IMAGENET_MEAN[ch];
        for k in 1..s.views() {
            let mut diffs = Vec::new();
            for y in (0..48).step_by(2) {
                for x in (0..64).step_by(2) {
                    let d = gt.at(x, y) as f64;
                    if d <= 0.0 {
                        continue;
                    }
                    let Some((uv, _)) = reproject(&s.cameras[0], &s.cameras[k], x as f64, y as f64, d) else {
                        continue;
                    };
                    if uv.x < 0.0 || uv.y < 0.0 || uv.x > 63.0 || uv.y > 47.0 {
                        continue;
                    }
                    for ch in 0..3 {
                        diffs.push((unnorm(&s.images[k], ch, uv.x, uv.y) - s.ref_rgb.at(ch, y, x)).abs());
                    }
                }
            }
            diffs.sort_by(f32::total_cmp);
            assert!(diffs.len() > 60, "overlap {}", diffs.len());
            let median = diffs[diffs.len() / 2];
            assert!(median < 0.04, "median colour difference {median}");
        }
    }
}

#[test]
fn descriptions_name_the_files_and_keep_the_file_cameras() {
    let dir = TempDir::new("ds-desc");
    let root = synth(&dir, SynthLayout::Dtu, 4, [64, 80], false);
    let mut cfg = DatasetConfig::new(DatasetKind::Dtu, &root);
    cfg.views = 3;
    cfg.lights = vec![3];
    let ds = MvsDataset::open(cfg).unwrap();
    assert_eq!(ds.len(), 4);
    let d = ds.describe(0).unwrap();
    let file = cam::read(&root.join("Cameras/train/00000000_cam.txt")).unwrap();
    assert_eq!(d.intrinsics[0][0], file.intrinsics[(0, 0)]);
    assert_eq!(d.extrinsics[0][3], file.extrinsics[(0, 3)]);
    assert_eq!(d.image_paths[0], root.join("Rectified/scan1_train/rect_001_3_r5000.png"));
    assert_eq!(d.depth_path.as_ref().unwrap(), &root.join("Depths_raw/scan1/depth_map_0000.pfm"));
    assert_eq!(d.mono_prior_path.as_ref().unwrap(), &root.join("mono_priors/scan1/00000000.pfm"));
    assert_eq!((d.image_size, d.src_views.len(), d.light), ([80, 64], 2, Some(3)));
}

#[test]
fn broken_datasets_fail_with_the_file_named() {
    let dir = TempDir::new("ds-bad");
    let root = synth(&dir, SynthLayout::Dtu, 4, [64, 80], false);
    let open = |f: &dyn Fn(&mut DatasetConfig)| {
        let mut cfg = DatasetConfig::new(DatasetKind::Dtu, &root);
        cfg.views = 3;
        f(&mut cfg);
        MvsDataset::open(cfg).map(|_| ()).unwrap_err().to_string()
    };
    assert!(open(&|c| c.views = 12).contains("2 … 11"));
    assert!(open(&|c| c.size = Some([60, 80])).contains("multiples of 8"));
    assert!(open(&|c| c.views = 5).contains("no reference view has the 4 sources"));
    let mut cfg = DatasetConfig::new(DatasetKind::Dtu, &root);
    cfg.views = 12;
    let typed = MvsDataset::open(cfg).map(|_| ()).unwrap_err();
    assert!(matches!(typed, DataError::Options(OptionsError::Views { views: 12 })), "{typed:?}");
    let empty = root.join("empty.txt");
    std::fs::write(&empty, "\r\n").unwrap();
    assert_eq!(open(&|c| c.list = Some(empty.clone())), format!("{}: the list is empty", empty.display()));
    let list = root.join("list.txt");
    std::fs::write(&list, "scan1\nscan7\n").unwrap();
    let msg = open(&|c| c.list = Some(list.clone()));
    assert!(msg.contains("Cameras/pair.txt") && msg.contains("scan7_train/rect_001_0_r5000.png"), "{msg}");

    // A garbled cam fails at load with its name and line.
    let cam0 = root.join("Cameras/train/00000000_cam.txt");
    let good = std::fs::read_to_string(&cam0).unwrap();
    std::fs::write(&cam0, good.replacen("intrinsic", "intrinsics?", 1)).unwrap();
    let mut cfg = DatasetConfig::new(DatasetKind::Dtu, &root);
    cfg.views = 3;
    let ds = MvsDataset::open(cfg.clone()).unwrap();
    let i = ds.entries().iter().position(|e| e.ref_view == 0).unwrap();
    let msg = ds.load(i).unwrap_err().to_string();
    assert!(msg.contains("00000000_cam.txt") && msg.contains("expected \"intrinsic\""), "{msg}");
    assert!(ds.describe(i).unwrap_err().to_string().contains("00000000_cam.txt"));
    std::fs::write(&cam0, good).unwrap();

    // A truncated depth map, a ground truth of the wrong size, a missing Depths_raw.
    let raw0 = root.join("Depths_raw/scan1/depth_map_0000.pfm");
    let bytes = std::fs::read(&raw0).unwrap();
    std::fs::write(&raw0, &bytes[..bytes.len() / 2]).unwrap();
    let msg = ds.load(i).unwrap_err().to_string();
    assert!(msg.contains("depth_map_0000.pfm") && msg.contains("truncated"), "{msg}");
    pfm::write_depth(&raw0, &DepthMap::new(100, 70, 500.0)).unwrap();
    let msg = ds.load(i).unwrap_err().to_string();
    assert!(msg.contains("depth_map_0000.pfm: size 100×70"), "{msg}");
    std::fs::rename(root.join("Depths_raw"), root.join("Depths_gone")).unwrap();
    let msg = MvsDataset::open(cfg).map(|_| ()).unwrap_err().to_string();
    assert!(msg.contains("Depths_raw") && msg.contains("cannot supervise stages 3 and 4"), "{msg}");
}

#[test]
fn scene_layout_errors_name_the_file() {
    let dir = TempDir::new("ds-scene-bad");
    let root = synth(&dir, SynthLayout::DtuTest, 4, [48, 64], false);
    let mut cfg = DatasetConfig::new(DatasetKind::Scene, &root);
    cfg.views = 2;
    // A depth map that does not match its image.
    pfm::write_depth(&root.join("scan1/depths/00000000.pfm"), &DepthMap::new(32, 24, 1.0)).unwrap();
    let ds = MvsDataset::open(cfg.clone()).unwrap();
    let i = ds.entries().iter().position(|e| e.ref_view == 0).unwrap();
    let msg = ds.load(i).unwrap_err().to_string();
    assert!(msg.contains("scan1/depths/00000000.pfm") && msg.contains("the size of the view's image"), "{msg}");
    assert!(ds.describe(i).unwrap_err().to_string().contains("00000000.pfm"));
    // A pair file naming a view that has no cam.
    std::fs::remove_file(root.join("scan1/cams/00000003_cam.txt")).unwrap();
    let msg = MvsDataset::open(cfg).map(|_| ()).unwrap_err().to_string();
    assert!(
        msg.contains("scan1/pair.txt: view 3 is listed but") && msg.contains("00000003_cam.txt does not exist"),
        "{msg}"
    );
}

#[test]
fn burn_dataloader_batches_on_worker_threads() {
    use burn::data::dataloader::DataLoaderBuilder;
    let dir = TempDir::new("ds-loader");
    let root = synth(&dir, SynthLayout::Dtu, 4, [64, 80], false);
    let mut cfg = DatasetConfig::training(DatasetKind::Dtu, &root);
    cfg.views = 3;
    cfg.lights = vec![0, 3];
    cfg.size = Some([64, 80]);
    cfg.mono_prior = MonoPriorSource::Precomputed;
    let ds = Arc::new(MvsDataset::open(cfg).unwrap());
    let n = ds.len();
    let device = burn::tensor::Device::flex();
    let loader =
        DataLoaderBuilder::new(crate::MvsBatcher).batch_size(3).num_workers(2).set_device(device).build(ds.clone());
    let mut seen = Vec::new();
    for batch in loader.iter() {
        let batch = batch.unwrap();
        let b = batch.meta.len();
        assert_eq!(batch.images.dims(), [b, 3, 3, 64, 80]);
        assert_eq!(batch.intrinsics.dims(), [b, 3, 3, 3]);
        assert_eq!(batch.extrinsics.dims(), [b, 3, 4, 4]);
        assert_eq!(batch.depth_min.dims(), [b]);
        let gt = batch.depth_gt.as_ref().unwrap();
        assert_eq!(
            gt.iter().map(burn::Tensor::dims).collect::<Vec<_>>(),
            vec![[b, 8, 10], [b, 16, 20], [b, 32, 40], [b, 64, 80]]
        );
        assert_eq!(batch.mono_prior.as_ref().unwrap().dims(), [b, 1, 64, 80]);
        assert_eq!(batch.ref_rgb.dims(), [b, 3, 64, 80]);
        // Row-major K: fx at [0,0], cx at [0,2], 1 at [2,2].
        let k: Vec<f32> = batch.intrinsics.clone().to_data().try_to_vec::<f32>().unwrap();
        assert!(k[0] > 50.0 && k[2] > 10.0 && k[8] == 1.0);
        // Masks are 0/1 and agree with depth > 0.
        let m: Vec<f32> = batch.mask.as_ref().unwrap()[3].clone().to_data().try_to_vec::<f32>().unwrap();
        let d: Vec<f32> = gt[3].clone().to_data().try_to_vec::<f32>().unwrap();
        assert!(m.iter().zip(&d).all(|(m, d)| (*m == 1.0) == (*d > 0.0)));
        seen.extend(batch.meta.iter().map(|m| (m.ref_view, m.light)));
    }
    seen.sort();
    let mut all: Vec<_> = ds.entries().iter().map(|e| (e.ref_view, e.light)).collect();
    all.sort();
    assert_eq!(seen.len(), n);
    assert_eq!(seen, all);
}

#[test]
fn names_sort_naturally() {
    let mut v: Vec<String> = ["scan10", "scan2", "scan1", "Family"].map(String::from).to_vec();
    natural_sort(&mut v);
    assert_eq!(v, ["Family", "scan1", "scan2", "scan10"]);
    assert_eq!(DatasetKind::from_name("tnt"), Some(DatasetKind::Tnt));
    assert_eq!(DatasetKind::NAMES.iter().filter_map(|n| DatasetKind::from_name(n)).count(), 5);
    assert_eq!("dtu-test".parse::<DatasetKind>().unwrap(), DatasetKind::DtuTest);
    let err = "kitti".parse::<DatasetKind>().unwrap_err();
    assert!(
        matches!(&err, DataError::Options(OptionsError::UnknownDataset { name, .. }) if name == "kitti"),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(msg.contains("unknown dataset `kitti`") && msg.contains("dtu, dtu-test, tnt, scene, blendedmvs"), "{msg}");
}

#[test]
fn burn_get_reports_a_sample_of_another_size_instead_of_a_batcher_panic() {
    use burn::data::dataloader::DataLoaderBuilder;
    use burn::data::dataset::Dataset;
    let dir = TempDir::new("ds-sizes");
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    generate(&SynthConfig::new(SynthLayout::DtuTest, 1, 3, [48, 64], 1), &a).unwrap();
    generate(&SynthConfig::new(SynthLayout::DtuTest, 1, 3, [32, 64], 2), &b).unwrap();
    std::fs::rename(b.join("scan1"), a.join("scan2")).unwrap();
    let mut cfg = DatasetConfig::new(DatasetKind::DtuTest, &a);
    cfg.views = 2;
    let ds = Arc::new(MvsDataset::open(cfg.clone()).unwrap());
    assert_eq!(ds.sample_size(), (48, 64));
    let second = ds.entries().iter().position(|e| ds.scans()[e.scan].name == "scan2").unwrap();
    assert_eq!(ds.load(second).unwrap().size(), (32, 64), "load serves any stored size");
    let msg = ds.get(second).unwrap_err().to_string();
    let image = format!("scan2/images/{:08}", ds.entries()[second].ref_view);
    assert!(msg.contains(&image) && msg.contains("size 64×32") && msg.contains("set the dataset's size"), "{msg}");
    // burn's loader yields the error through its iterator (and repeats it: a consumer stops at the first
    // error); the batcher never sees mixed shapes.
    let loader = DataLoaderBuilder::new(crate::MvsBatcher).batch_size(2).build(ds.clone());
    let mut iter = loader.iter();
    let mut ok = 0;
    let err = loop {
        match iter.next().expect("the loader reaches scan2") {
            Ok(_) => ok += 1,
            Err(e) => break e.to_string(),
        }
    };
    assert_eq!(ok, 1, "scan1's first two samples batch");
    assert!(err.contains("size 64×32"), "{err}");
    // With a size, every sample has it and every batch loads.
    cfg.size = Some([32, 64]);
    let ds = Arc::new(MvsDataset::open(cfg).unwrap());
    let loader = DataLoaderBuilder::new(crate::MvsBatcher).batch_size(2).build(ds);
    let shapes: Vec<[usize; 5]> = loader.iter().map(|r| r.unwrap().images.dims()).collect();
    assert_eq!(shapes, vec![[2, 2, 3, 32, 64]; 3]);
}

#[test]
fn non_finite_inputs_are_refused_naming_the_file_or_masked_in_the_ground_truth() {
    let dir = TempDir::new("ds-nonfinite");
    let root = synth(&dir, SynthLayout::DtuTest, 4, [64, 80], true);
    let mut cfg = DatasetConfig::new(DatasetKind::Scene, &root);
    cfg.views = 2;
    cfg.mono_prior = MonoPriorSource::Precomputed;
    let ds = MvsDataset::open(cfg).unwrap();
    let scan = ds.scans()[0].name.clone();
    let d = ds.describe(0).unwrap();
    // Ground truth: a NaN and an inf pixel are masked out (a depth map's invalid pixels), never passed on.
    let depth_path = d.depth_path.clone().unwrap();
    let mut depth = pfm::read_depth(&depth_path).unwrap();
    let (w, h) = (depth.width, depth.height);
    depth.set(w / 2, h / 2, f32::NAN);
    depth.set(w / 2 + 1, h / 2, f32::INFINITY);
    pfm::write_depth(&depth_path, &depth).unwrap();
    let s = ds.load(0).unwrap();
    let (gt, mask) = (&s.depth_gt.as_ref().unwrap()[3], &s.mask.as_ref().unwrap()[3]);
    assert!(gt.data.iter().zip(&mask.data).all(|(d, m)| !*m || d.is_finite()), "a non-finite depth is masked");
    assert!(mask.data.iter().any(|m| !*m) && mask.data.iter().any(|m| *m));
    // A prior has no mask: a NaN is refused with the file named.
    let prior_path = d.mono_prior_path.clone().unwrap();
    let mut prior = pfm::read_depth(&prior_path).unwrap();
    prior.set(1, 2, f32::NAN);
    pfm::write_depth(&prior_path, &prior).unwrap();
    let err = ds.load(0).unwrap_err().to_string();
    assert!(err.contains(&prior_path.display().to_string()) && err.contains("non-finite"), "{err}");
    // A camera with a NaN entry: refused by the cam parser, named.
    let cam_path = root.join(&scan).join("cams/00000000_cam.txt");
    let text = std::fs::read_to_string(&cam_path).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let row: Vec<&str> = lines[1].split_whitespace().collect();
    lines[1] = std::iter::once("nan").chain(row[1..].iter().copied()).collect::<Vec<_>>().join(" ");
    std::fs::write(&cam_path, lines.join("\n") + "\n").unwrap();
    let err = ds.load(0).unwrap_err().to_string();
    assert!(err.contains("00000000_cam.txt") && err.contains("finite"), "{err}");
}

#[test]
fn extra_roots_join_the_index_and_read_their_own_files() {
    let dir = TempDir::new("ds-union");
    let write = |name: &str, seed: u64| {
        let root = dir.path().join(name);
        generate(&SynthConfig::new(SynthLayout::DtuTest, 1, 4, [32, 40], seed), &root).unwrap();
        root
    };
    let (first, second) = (write("a", 11), write("b", 12));
    let config = |root: &PathBuf| DatasetConfig {
        views: 3,
        mono_prior: MonoPriorSource::Precomputed,
        require_depth: true,
        ..DatasetConfig::new(DatasetKind::Scene, root)
    };
    let alone = [MvsDataset::open(config(&first)).unwrap(), MvsDataset::open(config(&second)).unwrap()];
    let union = MvsDataset::open(DatasetConfig { extra_roots: vec![second.clone()], ..config(&first) }).unwrap();
    let n = alone[0].len();
    assert_eq!(union.len(), n + alone[1].len());
    assert_eq!(
        union.scans().iter().map(|s| (s.name.as_str(), s.part)).collect::<Vec<_>>(),
        [("scan1", 0), ("scan1", 1)]
    );
    for i in 0..alone[1].len() {
        // Each sample of the second root: every file named is that root's, and it loads as that root alone loads it.
        let d = union.describe(n + i).unwrap();
        let files = d.image_paths.iter().chain(&d.cam_paths).chain(&d.depth_path).chain(&d.mono_prior_path);
        assert!(files.clone().count() >= 8 && files.into_iter().all(|p| p.starts_with(&second)), "{d:?}");
        let (got, want) = (union.load(n + i).unwrap(), alone[1].load(i).unwrap());
        assert_eq!((&got.images, &got.cameras, &got.depth_gt), (&want.images, &want.cameras, &want.depth_gt));
        assert_eq!(got.mono_prior, want.mono_prior);
        assert_ne!(got.mono_prior, alone[0].load(i).unwrap().mono_prior, "the two roots hold other scenes");
    }
    let missing = dir.path().join("missing");
    let err = MvsDataset::open(DatasetConfig { extra_roots: vec![missing.clone()], ..config(&first) }).unwrap_err();
    assert!(err.to_string().contains(&missing.display().to_string()), "{err}");
}
