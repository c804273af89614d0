//! Fusion on analytic scenes: a plane seen by a ring of cameras, with exact ray–plane depth maps.

use geometry::{Camera, reproject};
use nalgebra::{Matrix3, Matrix4, Vector3};

use super::*;
use crate::metrics::cloud::dtu::{DtuOptions, ObsMask, evaluate_dtu};

const W: usize = 64;
const H: usize = 48;
const F: f64 = 100.0;

/// A camera at `center` looking at `target` (y down, as image rows), K with focal F and centred principal point.
fn look_at(center: Vector3<f64>, target: Vector3<f64>) -> Camera {
    let z = (target - center).normalize();
    let x = Vector3::new(0.0, 1.0, 0.0).cross(&z).normalize();
    let y = z.cross(&x);
    let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    let mut e = Matrix4::identity();
    e.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    e.fixed_view_mut::<3, 1>(0, 3).copy_from(&(-(r * center)));
    let k = Matrix3::new(F, 0.0, (W as f64 - 1.0) / 2.0, 0.0, F, (H as f64 - 1.0) / 2.0, 0.0, 0.0, 1.0);
    Camera::new(k, e).unwrap()
}

/// Depth map of the plane n·X = c seen by `cam` (0 where the ray misses it or hits behind).
fn plane_depth(cam: &Camera, n: Vector3<f64>, c: f64) -> Vec<f32> {
    let center = cam.center().coords;
    let r_t = cam.extrinsics.fixed_view::<3, 3>(0, 0).transpose();
    let mut out = vec![0f32; W * H];
    for y in 0..H {
        for x in 0..W {
            // World direction of the ray whose camera-frame z is 1: depth = t.
            let dir = r_t * cam.ray_camera(x as f64, y as f64);
            let t = (c - n.dot(&center)) / n.dot(&dir);
            if t > 0.0 {
                out[y * W + x] = t as f32;
            }
        }
    }
    out
}

/// Five cameras around (0, 0, 0) at distance ≈ 500, all looking at the origin.
fn ring() -> Vec<Camera> {
    [(0.0, 0.0), (30.0, 0.0), (-30.0, 5.0), (0.0, 25.0), (10.0, -30.0)]
        .iter()
        .map(|&(x, y)| look_at(Vector3::new(x, y, -500.0), Vector3::zeros()))
        .collect()
}

fn all_pairs(n: usize) -> Vec<(usize, Vec<usize>)> {
    (0..n).map(|r| (r, (0..n).filter(|&s| s != r).collect())).collect()
}

fn views<'a>(cams: &'a [Camera], depths: &'a [Vec<f32>], conf: &'a [f32]) -> Vec<FusionView<'a>> {
    cams.iter()
        .zip(depths)
        .map(|(camera, depth)| FusionView { camera, width: W, height: H, depth, confidence: Some(conf), rgb: None })
        .collect()
}

/// Exact surface samples: every pixel of every view lifted at its true depth.
fn surface_samples(cams: &[Camera], depths: &[Vec<f32>]) -> Vec<[f32; 3]> {
    let mut out = Vec::new();
    for (cam, depth) in cams.iter().zip(depths) {
        for y in 0..H {
            for x in 0..W {
                let d = depth[y * W + x];
                if d > 0.0 {
                    let p = cam.unproject(x as f64, y as f64, d as f64);
                    out.push([p.x as f32, p.y as f32, p.z as f32]);
                }
            }
        }
    }
    out
}

#[test]
fn pair_maps_agree_with_geometry_reproject() {
    let cams = ring();
    let maps = pair_maps(&cams[1], &cams[3]).unwrap();
    for (x, y, d) in [(3.0, 4.0, 480.0), (60.5, 40.25, 530.0), (31.5, 23.5, 500.0)] {
        let (uv, z) = reproject(&cams[1], &cams[3], x, y, d).unwrap();
        let h = maps.a * Vector3::new(x, y, 1.0) * d + maps.b;
        assert!((h.x / h.z - uv.x).abs() < 1e-9 && (h.y / h.z - uv.y).abs() < 1e-9);
        // And back: the source point at depth z lifts to the reference frame point at depth d.
        let back = maps.c * Vector3::new(uv.x, uv.y, 1.0) * z + maps.e;
        assert!((back.z - d).abs() < 1e-6, "{back:?} vs {d}");
    }
}

#[test]
fn bilinear_sampling_refuses_missing_neighbours() {
    let map = [1.0, 2.0, 3.0, 4.0];
    assert_eq!(sample_bilinear(&map, 2, 2, 0.5, 0.5), Some(2.5));
    assert_eq!(sample_bilinear(&map, 2, 2, 1.0, 1.0), Some(4.0));
    assert_eq!(sample_bilinear(&map, 2, 2, 1.0, 0.25), Some(2.5));
    // Half a pixel past the border, or next to a pixel without depth: refused.
    assert_eq!(sample_bilinear(&map, 2, 2, 1.5, 0.0), None);
    assert_eq!(sample_bilinear(&map, 2, 2, -0.5, 0.0), None);
    assert_eq!(sample_bilinear(&[1.0, 0.0, 3.0, 4.0], 2, 2, 0.5, 0.0), None);
    assert_eq!(sample_bilinear(&[1.0, 0.0, 3.0, 4.0], 2, 2, 0.0, 0.5), Some(2.0));
}

#[test]
fn ground_truth_depths_fuse_onto_the_surface_with_both_rules() {
    let cams = ring();
    let (n, c) = (Vector3::new(0.2, -0.1, 1.0).normalize(), 10.0);
    let depths: Vec<Vec<f32>> = cams.iter().map(|cam| plane_depth(cam, n, c)).collect();
    let conf = vec![0.9f32; W * H];
    let gt = surface_samples(&cams, &depths);
    // One pixel covers about 500 / F = 5 units on the plane.
    let footprint = 5.0;
    for method in [FusionMethod::Dynamic, FusionMethod::Geometric] {
        let opts = FusionOptions { method, ..Default::default() };
        let (cloud, stats) = fuse(&views(&cams, &depths, &conf), &all_pairs(5), &opts).unwrap();
        let kept: usize = stats.iter().map(|s| s.kept).sum();
        assert_eq!(kept, cloud.len());
        assert!(cloud.len() > 5 * W * H * 7 / 10, "{method:?}: only {} of {} pixels kept", cloud.len(), 5 * W * H);
        for p in &cloud.points {
            let dist = n.dot(&Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)) - c;
            assert!(dist.abs() < 2e-3, "{method:?}: point {p:?} is {dist} off the plane");
        }
        let m = evaluate_dtu(&cloud.points, &gt, None, None, &DtuOptions::default()).unwrap();
        assert!(m.accuracy.unwrap() < 2e-3, "{method:?}: {m:?}");
        assert!(m.completeness.unwrap() < 0.5 * footprint, "{method:?}: {m:?}");
    }
}

#[test]
fn a_known_depth_offset_gives_that_error() {
    // Parallel cameras facing +z and a fronto-parallel plane: adding δ to every depth map is the same scene with
    // the plane moved by δ, so the views stay consistent and the cloud lies δ from the true plane.
    let cams: Vec<Camera> = [(0.0, 0.0), (20.0, 0.0), (-20.0, 0.0), (0.0, 15.0), (0.0, -15.0)]
        .iter()
        .map(|&(x, y)| look_at(Vector3::new(x, y, -500.0), Vector3::new(x, y, 0.0)))
        .collect();
    let n = Vector3::z();
    let truth: Vec<Vec<f32>> = cams.iter().map(|cam| plane_depth(cam, n, 0.0)).collect();
    let delta = 2.0f32;
    let shifted: Vec<Vec<f32>> = truth.iter().map(|d| d.iter().map(|v| v + delta).collect()).collect();
    let conf = vec![1.0f32; W * H];
    // (With progress reporting: the same cloud, one call per reference.)
    let done = std::sync::atomic::AtomicUsize::new(0);
    let count = || {
        done.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    };
    let (cloud, _) =
        fuse_with_progress(&views(&cams, &shifted, &conf), &all_pairs(5), &FusionOptions::default(), &count).unwrap();
    assert_eq!(done.into_inner(), 5, "one progress call per reference view");
    let (plain, _) = fuse(&views(&cams, &shifted, &conf), &all_pairs(5), &FusionOptions::default()).unwrap();
    assert_eq!(plain.points, cloud.points);
    assert!(!cloud.is_empty());
    // Dense GT samples (0.25 apart) on the central 60 × 60 of the plane, and an observation mask of that
    // square, so accuracy measures the offset and not the sampling: √(δ² + 0.18²) at most.
    let gt: Vec<[f32; 3]> = (0..=240)
        .flat_map(|i| (0..=240).map(move |j| [-30.0 + 0.25 * i as f32, -30.0 + 0.25 * j as f32, 0.0]))
        .collect();
    let mask = ObsMask {
        mask: vec![true; 6 * 6 * 2],
        dims: [6, 6, 2],
        bb_min: [-25.0, -25.0, -5.0],
        bb_max: [25.0, 25.0, 5.0],
        res: 10.0,
    };
    let m = evaluate_dtu(&cloud.points, &gt, Some(&mask), None, &DtuOptions::default()).unwrap();
    assert!(m.points_in_mask > 100, "{m:?}");
    assert!((m.accuracy.unwrap() - delta as f64).abs() < 0.01, "{m:?}");
    let comp = m.completeness.unwrap();
    assert!(comp >= delta as f64 - 1e-3 && comp < delta as f64 + 1.5, "{m:?}");
}

#[test]
fn inconsistent_views_and_low_confidence_are_filtered() {
    let cams = ring();
    let (n, c) = (Vector3::new(0.0, 0.0, 1.0), 0.0);
    let mut depths: Vec<Vec<f32>> = cams.iter().map(|cam| plane_depth(cam, n, c)).collect();
    // View 2 is 60 units off everywhere: none of its pixels agrees with any source.
    depths[2].iter_mut().for_each(|d| *d += 60.0);
    let mut confs = vec![vec![0.9f32; W * H]; 5];
    // View 4 is confident only in its left half.
    for y in 0..H {
        for x in W / 2..W {
            confs[4][y * W + x] = 0.3;
        }
    }
    let vs: Vec<FusionView<'_>> = cams
        .iter()
        .zip(&depths)
        .zip(&confs)
        .map(|((camera, depth), conf)| FusionView {
            camera,
            width: W,
            height: H,
            depth,
            confidence: Some(conf),
            rgb: None,
        })
        .collect();
    let (cloud, stats) = fuse(&vs, &all_pairs(5), &FusionOptions::default()).unwrap();
    assert_eq!(stats[2].kept, 0, "{:?}", stats[2]);
    assert_eq!(stats[4].photometric, W * H / 2);
    assert!(stats[4].kept <= W * H / 2 && stats[0].kept > W * H / 2, "{stats:?}");
    for p in &cloud.points {
        assert!((p[2] as f64 - c).abs() < 1e-3, "{p:?}");
    }
}

#[test]
fn two_views_fuse_and_colours_follow_the_reference() {
    let cams: Vec<Camera> = ring().into_iter().take(2).collect();
    let depths: Vec<Vec<f32>> = cams.iter().map(|cam| plane_depth(cam, Vector3::z(), 0.0)).collect();
    let rgb: Vec<Vec<[u8; 3]>> = vec![vec![[200, 10, 10]; W * H], vec![[10, 10, 200]; W * H]];
    let vs: Vec<FusionView<'_>> = (0..2)
        .map(|i| FusionView {
            camera: &cams[i],
            width: W,
            height: H,
            depth: &depths[i],
            confidence: None,
            rgb: Some(&rgb[i]),
        })
        .collect();
    let (cloud, stats) = fuse(&vs, &all_pairs(2), &FusionOptions::default()).unwrap();
    assert!(stats[0].kept > W * H / 2 && stats[1].kept > W * H / 2, "{stats:?}");
    let colors = cloud.colors.unwrap();
    assert_eq!(colors[0], [200, 10, 10]);
    assert_eq!(*colors.last().unwrap(), [10, 10, 200]);
    // The geometric rule with its default of 3 sources keeps nothing from two views; 1 source suffices.
    let geo = FusionOptions { method: FusionMethod::Geometric, ..Default::default() };
    assert!(fuse(&vs, &all_pairs(2), &geo).unwrap().0.is_empty());
    let geo1 = FusionOptions { geometric_min_views: 1, ..geo };
    assert!(!fuse(&vs, &all_pairs(2), &geo1).unwrap().0.is_empty());
}

#[test]
fn mismatched_inputs_are_refused() {
    let cams = ring();
    let short = vec![1.0f32; 10];
    let v = [FusionView { camera: &cams[0], width: W, height: H, depth: &short, confidence: None, rgb: None }];
    assert!(fuse(&v, &[(0, vec![])], &FusionOptions::default()).is_err());
    let depth = vec![1.0f32; W * H];
    let v = [FusionView { camera: &cams[0], width: W, height: H, depth: &depth, confidence: None, rgb: None }];
    assert!(fuse(&v, &[(0, vec![3])], &FusionOptions::default()).is_err());
}
