//! Tests of the whole cascade on a rendered scene: a textured slanted plane seen by V cameras.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Gradients, Tensor, TensorData};
use geometry::Camera;
use nalgebra::{Matrix3, Matrix4, Point3, Rotation3, Vector3};

use super::*;
use crate::config::{CascadeConfig, M2DepthConfig};
use crate::dfm::DepthAnythingConfig;
use crate::features::{FpeConfig, FpeDepth, FpePlacement, SideViewAttentionConfig};
use crate::layers::BatchNormStatistics;

/// A rendered scene at one resolution, as the batcher would deliver it.
pub(crate) struct Scene {
    pub input: CascadeInput,
    /// Ground-truth depth of the reference at each stage, `[1, H_l, W_l]`.
    pub depth: Vec<Tensor<3>>,
}

/// The plane z = 4 + 0.3·x − 0.2·y (world = reference camera frame), textured by sines of (x, y).
fn plane_hit(centre: &Point3<f64>, dir: &Vector3<f64>) -> Point3<f64> {
    let (a, b, z0) = (0.3, -0.2, 4.0);
    let t = (z0 - (centre.z - a * centre.x - b * centre.y)) / (dir.z - a * dir.x - b * dir.y);
    centre + dir * t
}

fn texture(channel: usize, p: &Point3<f64>) -> f64 {
    let f = [7.0, 11.0, 5.0][channel];
    (f * p.x + 0.7 * channel as f64).sin() * (0.8 * f * p.y).cos() + 0.5 * (3.0 * (p.x - p.y)).sin()
}

fn cameras(views: usize, h: usize, w: usize) -> Vec<Camera> {
    let f = 0.9 * w as f64;
    let k = Matrix3::new(f, 0.0, (w as f64 - 1.0) / 2.0, 0.0, f, (h as f64 - 1.0) / 2.0, 0.0, 0.0, 1.0);
    (0..views)
        .map(|v| {
            if v == 0 {
                return Camera::new(k, Matrix4::identity()).unwrap();
            }
            // Sources on a small circle around the reference, turned to look at the plane's centre.
            let angle = v as f64 * 2.4;
            let centre = Vector3::new(0.5 * angle.cos(), 0.4 * angle.sin(), 0.1 * (v % 2) as f64);
            let yaw = -(centre.x / 4.0).atan();
            let pitch = (centre.y / 4.0).atan();
            let r = Rotation3::from_euler_angles(pitch, yaw, 0.0);
            let mut e = Matrix4::identity();
            e.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
            e.fixed_view_mut::<3, 1>(0, 3).copy_from(&(-(r * centre)));
            Camera::new(k, e).unwrap()
        })
        .collect()
}

/// Renders the scene: `views` images `[1, V, 3, h, w]`, cameras, depth range, a prior 5 % too far, GT depths.
pub(crate) fn scene(views: usize, h: usize, w: usize, device: &Device) -> Scene {
    let cams = cameras(views, h, w);
    let mut images = Vec::with_capacity(views * 3 * h * w);
    for cam in &cams {
        let centre = cam.center();
        for ch in 0..3 {
            for v in 0..h {
                for u in 0..w {
                    let p = plane_hit(&centre, &(cam.unproject(u as f64, v as f64, 1.0) - centre));
                    images.push(texture(ch, &p) as f32);
                }
            }
        }
    }
    let depth_at = |s: f64| -> Vec<f32> {
        let cam = cams[0].scaled(s, s);
        let (hs, ws) = ((h as f64 * s) as usize, (w as f64 * s) as usize);
        let centre = cam.center();
        (0..hs * ws)
            .map(|i| plane_hit(&centre, &(cam.unproject((i % ws) as f64, (i / ws) as f64, 1.0) - centre)).z as f32)
            .collect()
    };
    let depth: Vec<Tensor<3>> = STAGE_SCALES
        .iter()
        .map(|&s| {
            let (hs, ws) = ((h as f64 * s) as usize, (w as f64 * s) as usize);
            Tensor::from_data(TensorData::new(depth_at(s), [1, hs, ws]), device)
        })
        .collect();
    let prior = depth[0].clone().mul_scalar(1.05).reshape([1, 1, h / 8, w / 8]);
    let flat = |m: Vec<f64>, shape: [usize; 4]| {
        Tensor::<4>::from_data(TensorData::new(m.into_iter().map(|x| x as f32).collect::<Vec<_>>(), shape), device)
    };
    let k: Vec<f64> = cams.iter().flat_map(|c| c.intrinsics.transpose().iter().copied().collect::<Vec<_>>()).collect();
    let e: Vec<f64> = cams.iter().flat_map(|c| c.extrinsics.transpose().iter().copied().collect::<Vec<_>>()).collect();
    let input = CascadeInput {
        images: Tensor::from_data(TensorData::new(images, [1, views, 3, h, w]), device),
        intrinsics: flat(k, [1, views, 3, 3]),
        extrinsics: flat(e, [1, views, 4, 4]),
        depth_min: Tensor::from_floats([2.5], device),
        depth_max: Tensor::from_floats([6.5], device),
        mono_prior: Some(prior),
    };
    Scene { input, depth }
}

/// Reference tokens on the ⌊h/14⌋ × ⌊w/14⌋ grid, pseudo-random but the same on every device.
pub(crate) fn tokens(h: usize, w: usize, dim: usize, device: &Device) -> DinoTokens {
    let grid = (h / 14, w / 14);
    let n = grid.0 * grid.1 * dim;
    let layers = (0..4u32)
        .map(|l| {
            let values: Vec<f32> =
                (0..n as u32).map(|i| ((i * 7919 + l * 104_729) % 1000) as f32 / 500.0 - 1.0).collect();
            Tensor::from_data(TensorData::new(values, [1, grid.0 * grid.1, dim]), device)
        })
        .collect();
    DinoTokens { layers, grid }
}

/// No Cost-Crafter, no MDR, a narrow side-view attention (so the tests stay fast), and an FPE that reads the prior
/// (`mono`, ours: so that a prior that is not used shows, and one-scene training converges fast); the frustum FPE
/// of the full model is tested through the Table V rows.
pub(crate) fn small_config() -> M2DepthConfig {
    M2DepthConfig::new()
        .with_fpe(Some(FpeConfig::new().with_depth(FpeDepth::Mono)))
        .with_side_view_attention(Some(SideViewAttentionConfig::new().with_token_dim(48).with_heads(4)))
        .with_dfm(Some(DepthAnythingConfig::small(48, 4, 16, [8, 8, 16, 16])))
        .with_cost_crafter(None)
        .with_mdr(None)
}

/// Cross-entropy of each stage's PV against the hypothesis nearest the ground truth (a test loss only).
fn cross_entropy(output: &CascadeOutput, depth: &[Tensor<3>]) -> Tensor<1> {
    output
        .stages
        .iter()
        .zip(depth)
        .map(|(stage, gt)| {
            let target = (stage.hypotheses.clone() - gt.clone().unsqueeze_dim::<4>(1)).abs().argmin(1);
            -log_softmax(stage.logits.clone(), 1).gather(1, target).mean()
        })
        .reduce(|a, b| a + b)
        .unwrap()
}

fn mean_abs_error(a: &Tensor<3>, b: &Tensor<3>) -> f32 {
    (a.clone() - b.clone()).abs().mean().into_scalar::<f32>()
}

/// The batch with the source views in another order (the reference stays first): `order` lists the sources.
fn reorder_sources(input: &CascadeInput, order: &[usize]) -> CascadeInput {
    let device = input.images.device();
    let views: Vec<i64> = std::iter::once(0).chain(order.iter().map(|&v| v as i64)).collect();
    let index = Tensor::<1, burn::tensor::Int>::from_data(TensorData::new(views, [order.len() + 1]), &device);
    CascadeInput {
        images: input.images.clone().select(1, index.clone()),
        intrinsics: input.intrinsics.clone().select(1, index.clone()),
        extrinsics: input.extrinsics.clone().select(1, index),
        ..input.clone()
    }
}

fn max_abs_diff<const D: usize>(a: &Tensor<D>, b: &Tensor<D>) -> f32 {
    (a.clone() - b.clone()).abs().max().into_scalar::<f32>()
}

#[test]
fn every_stage_output_has_its_shape_and_the_sources_enter_alike_for_any_view_count() {
    for (device, views) in [(crate::test_support::ndarray(), vec![2, 5]), (Device::flex(), vec![2, 3, 5, 7, 10, 11])] {
        let model = small_config().init(&device).unwrap();
        let (h, w) = (64, 128);
        let tok = tokens(h, w, 48, &device);
        let mut stage1_raw: Vec<Tensor<5>> = Vec::new();
        for v in views {
            let s = scene(v, h, w, &device);
            let out = model.forward_with_tokens(s.input.clone(), Some(&tok)).unwrap();
            assert_eq!(out.stages.len(), 4);
            for (l, stage) in out.stages.iter().enumerate() {
                let (hl, wl) = (h >> (3 - l), w >> (3 - l));
                let d = [8, 8, 4, 4][l];
                let g = [8, 8, 4, 4][l];
                assert_eq!(stage.hypotheses.dims(), [1, d, hl, wl]);
                assert_eq!(stage.cost_volume_raw.dims(), [1, g, d, hl, wl]);
                assert_eq!(stage.cost_volume_reg.dims(), [1, 8, d, hl, wl]);
                assert_eq!(stage.logits.dims(), [1, d, hl, wl]);
                assert_eq!(stage.probability_volume.dims(), [1, d, hl, wl]);
                assert_eq!(stage.depth.dims(), [1, hl, wl]);
                assert_eq!(stage.confidence.dims(), [1, hl, wl]);
                assert_eq!(stage.mono.as_ref().unwrap().dims(), [1, hl, wl], "D_mono carried to stage {l}");
            }
            assert_eq!(out.depth.dims(), [1, h, w]);
            assert_eq!(out.confidence.dims(), [1, h, w]);
            // Stage 1 samples D = 8 planes uniformly in inverse depth from dmin = 2.5 to dmax = 6.5 at every
            // pixel, nearest first: d_i = 1/(1/2.5 + (1/6.5 − 1/2.5)·i/7).
            let hyp: Vec<f32> = out.stages[0].hypotheses.to_data().try_to_vec().unwrap();
            for (j, got) in hyp.iter().enumerate() {
                let i = j / (8 * 16);
                let want = 1.0 / (1.0 / 2.5 + (1.0 / 6.5 - 1.0 / 2.5) * i as f64 / 7.0);
                assert!((*got as f64 - want).abs() < 1e-5 * want, "plane {i}: {got}, by hand {want}");
            }
            // The sources enter alike: the cost volume aggregates over them, so their order changes nothing (a
            // network that used only the first source, or weighted the sources by position, would fail this).
            if v >= 3 {
                let order: Vec<usize> = (1..v).rev().collect();
                let swapped = model.forward_with_tokens(reorder_sources(&s.input, &order), Some(&tok)).unwrap();
                let mut last_stage_agrees = Vec::new();
                for (l, (a, b)) in out.stages.iter().zip(&swapped.stages).enumerate() {
                    // From stage 2 on the hypotheses follow the previous stage's argmax, which may flip at a
                    // near-tie (rounding differs with the order of the sum over sources, and with how the threads
                    // split reductions): compare the pixels whose hypotheses agree, and require nearly all to.
                    let host = |t: &Tensor<4>| -> Vec<f32> { t.to_data().try_to_vec().unwrap() };
                    let (ha, hb) = (host(&a.hypotheses), host(&b.hypotheses));
                    let [_, d, hl, wl] = a.hypotheses.dims();
                    let n = hl * wl;
                    let same: Vec<bool> = (0..n)
                        .map(|p| (0..d).all(|k| (ha[k * n + p] - hb[k * n + p]).abs() <= 1e-6 * ha[k * n + p].abs()))
                        .collect();
                    let agreeing = same.iter().filter(|s| **s).count();
                    assert!(
                        if l == 0 { agreeing == n } else { agreeing * 100 >= 95 * n },
                        "V = {v}, stage {l}: the hypotheses agree at only {agreeing} of {n} pixels"
                    );
                    let worst = |x: Vec<f32>, y: Vec<f32>| {
                        let at = |i: usize| same[i % n];
                        x.iter()
                            .zip(&y)
                            .enumerate()
                            .filter(|(i, _)| at(*i))
                            .fold(0f32, |m, (_, (p, q))| m.max((p - q).abs()))
                    };
                    let host5 = |t: &Tensor<5>| -> Vec<f32> { t.to_data().try_to_vec().unwrap() };
                    let raw = worst(host5(&a.cost_volume_raw), host5(&b.cost_volume_raw));
                    let pv = worst(host(&a.probability_volume), host(&b.probability_volume));
                    assert!(
                        raw < 1e-4 && pv < 1e-4,
                        "V = {v}, stage {l}: the source order moves CV_raw by {raw}, PV by {pv}"
                    );
                    last_stage_agrees = same;
                }
                // The final argmax may flip where two hypotheses of the untrained network tie to within rounding;
                // where stage 4's hypotheses already differ (an earlier flip), its depth differs with them.
                let (a, b): (Vec<f32>, Vec<f32>) =
                    (out.depth.to_data().try_to_vec().unwrap(), swapped.depth.to_data().try_to_vec().unwrap());
                let flips = a
                    .iter()
                    .zip(&b)
                    .zip(&last_stage_agrees)
                    .filter(|((x, y), agrees)| **agrees && (*x - *y).abs() > 1e-4)
                    .count();
                assert!(flips * 100 < a.len(), "V = {v}: the source order moves the depth at {flips} pixels");
            }
            stage1_raw.push(out.stages[0].cost_volume_raw.clone());
        }
        // Every added source counts: each view count gives another stage-1 CV_raw.
        for pair in stage1_raw.windows(2) {
            assert!(max_abs_diff(&pair[0], &pair[1]) > 1e-3, "another source changed nothing");
        }
    }
}

#[test]
fn batch_items_are_independent() {
    // Two different samples in one batch give what each gives alone (inference mode: batch norms use their
    // running statistics), so no tensor mixes the items or the views of different items.
    let device = Device::flex();
    let model = small_config().init(&device).unwrap();
    let a = scene(3, 64, 64, &device).input;
    let mut b = scene(3, 64, 64, &device).input;
    b.depth_min = Tensor::from_floats([2.0], &device);
    b.depth_max = Tensor::from_floats([8.0], &device);
    b.images = b.images.mul_scalar(0.8);
    let both = CascadeInput {
        images: Tensor::cat(vec![a.images.clone(), b.images.clone()], 0),
        intrinsics: Tensor::cat(vec![a.intrinsics.clone(), b.intrinsics.clone()], 0),
        extrinsics: Tensor::cat(vec![a.extrinsics.clone(), b.extrinsics.clone()], 0),
        depth_min: Tensor::cat(vec![a.depth_min.clone(), b.depth_min.clone()], 0),
        depth_max: Tensor::cat(vec![a.depth_max.clone(), b.depth_max.clone()], 0),
        mono_prior: Some(Tensor::cat(vec![a.mono_prior.clone().unwrap(), b.mono_prior.clone().unwrap()], 0)),
    };
    let together = model.forward(both).unwrap();
    for (i, alone) in [a, b].into_iter().enumerate() {
        let alone = model.forward(alone).unwrap();
        for (l, (t, s)) in together.stages.iter().zip(&alone.stages).enumerate() {
            let item = t.probability_volume.clone().narrow(0, i, 1);
            let diff = (item - s.probability_volume.clone()).abs().max().into_scalar::<f32>();
            assert!(diff < 1e-4, "item {i}, stage {l}: PV differs by {diff}");
        }
        assert!(mean_abs_error(&together.depth.clone().narrow(0, i, 1), &alone.depth) < 1e-5);
    }
}

#[test]
fn sizes_that_are_not_multiples_of_64_are_refused() {
    let device = Device::flex();
    let model = small_config().init(&device).unwrap();
    let mut s = scene(2, 64, 64, &device);
    s.input.images = Tensor::zeros([1, 2, 3, 64, 96], &device);
    s.input.mono_prior = None;
    let err = model.forward_with_tokens(s.input, Some(&tokens(64, 96, 48, &device))).unwrap_err();
    assert_eq!(err, ModelError::InputSize { height: 64, width: 96 });
    assert!(err.to_string().contains("multiples of 64"));

    let mut s = scene(2, 64, 64, &device);
    s.input.depth_min = Tensor::from_floats([7.0], &device);
    let err = model.forward_with_tokens(s.input, Some(&tokens(64, 64, 48, &device))).unwrap_err();
    assert!(matches!(err, ModelError::DepthRange { batch: 0, .. }), "{err}");

    let s = scene(2, 64, 64, &device);
    let err = model.forward_with_tokens(s.input, None).unwrap_err();
    assert!(matches!(err, ModelError::Missing { field: "DinoTokens", .. }), "{err}");
}

#[test]
fn later_stages_bracket_the_previous_depth() {
    let device = Device::flex();
    let model = small_config().init(&device).unwrap();
    let s = scene(3, 64, 64, &device);
    let out = model.forward_with_tokens(s.input, Some(&tokens(64, 64, 48, &device))).unwrap();
    for l in 1..4 {
        let prev = &out.stages[l - 1].depth;
        let [b, h, w] = prev.dims();
        // The previous depth at the coarse pixel positions (the ×2 map's even pixels align with them only at
        // the corners; compare there).
        let hyp = &out.stages[l].hypotheses;
        let dims = hyp.dims();
        let near = hyp.clone().narrow(1, 0, 1).reshape([b, dims[2], dims[3]]);
        let far = hyp.clone().narrow(1, dims[1] - 1, 1).reshape([b, dims[2], dims[3]]);
        let corner =
            |t: &Tensor<3>, y: usize, x: usize| t.clone().slice([0..1, y..y + 1, x..x + 1]).into_scalar::<f32>();
        for (y, x) in [(0, 0), (h - 1, w - 1), (0, w - 1), (h - 1, 0)] {
            let d = corner(prev, y, x);
            let (fy, fx) = (2 * y + (y > 0) as usize, 2 * x + (x > 0) as usize);
            assert!(corner(&near, fy, fx) <= d * 1.0001 && d <= corner(&far, fy, fx) * 1.0001, "stage {l}");
        }
    }
}

/// One float parameter after a backward pass.
struct ParamGradient {
    path: String,
    /// It requires a gradient (false for frozen parameters and batch-norm statistics).
    trainable: bool,
    /// It received a non-zero, finite gradient.
    learns: bool,
}

fn gradient_report<M: Module>(module: &M, grads: &Gradients) -> Vec<ParamGradient> {
    struct Report<'a> {
        grads: &'a Gradients,
        path: Vec<String>,
        out: Vec<ParamGradient>,
    }
    impl ModuleVisitor for Report<'_> {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let value = param.val();
            let learns = value.grad(self.grads).is_some_and(|g| {
                let m = g.abs().max().into_scalar::<f32>();
                m > 0.0 && m.is_finite()
            });
            self.out.push(ParamGradient { path: self.path.join("."), trainable: value.is_require_grad(), learns });
        }
    }
    let mut report = Report { grads, path: Vec::new(), out: Vec::new() };
    module.visit(&mut report);
    report.out
}

/// Paths of the trainable parameters that got no gradient.
fn dead_parameters<M: Module>(module: &M, grads: &Gradients) -> Vec<String> {
    gradient_report(module, grads).into_iter().filter(|p| p.trainable && !p.learns).map(|p| p.path).collect()
}

#[test]
fn gradients_reach_every_trainable_parameter() {
    let placements = [FpePlacement::Features, FpePlacement::CostVolume];
    for (device, placement) in [(crate::test_support::ndarray(), placements[0]), (Device::flex(), placements[1])] {
        let device = device.autodiff();
        let depth = if placement == FpePlacement::Features { FpeDepth::Mono } else { FpeDepth::Hypotheses };
        let config = small_config().with_fpe(Some(FpeConfig::new().with_placement(placement).with_depth(depth)));
        let model = config.init(&device).unwrap();
        let s = scene(3, 64, 64, &device);
        let out = model.forward_with_tokens(s.input, Some(&tokens(64, 64, 48, &device))).unwrap();
        let grads = cross_entropy(&out, &s.depth).backward();
        let report = gradient_report(&model, &grads);
        let trainable = report.iter().filter(|p| p.trainable).count();
        assert!(trainable > 100, "{trainable} trainable parameters");
        let dead = dead_parameters(&model, &grads);
        assert!(dead.is_empty(), "{placement:?}: no gradient for {dead:?}");
    }
}

#[test]
fn expectation_readout_and_stage_mean_confidence_options() {
    let device = Device::flex();
    let cascade = CascadeConfig::new()
        .with_readout(crate::cost_volume::DepthReadout::Expectation)
        .with_final_confidence(FinalConfidence::ProbabilityMaxMean);
    let model = small_config().with_cascade(cascade).with_side_view_attention(None).init(&device).unwrap();
    let s = scene(2, 64, 64, &device);
    let out = model.forward_with_tokens(s.input, None).unwrap();
    for stage in &out.stages {
        // An expectation lies between the nearest and farthest hypothesis.
        let lo = stage.hypotheses.clone().min_dim(1).squeeze_dim::<3>(1);
        let hi = stage.hypotheses.clone().max_dim(1).squeeze_dim::<3>(1);
        assert!(stage.depth.clone().greater_equal(lo.sub_scalar(1e-3)).all().into_scalar::<bool>());
        assert!(stage.depth.clone().lower_equal(hi.add_scalar(1e-3)).all().into_scalar::<bool>());
    }
    // The mean of the stages' max-PV, nearest-upsampled: check one full-resolution pixel by hand.
    let expect: f32 = out
        .stages
        .iter()
        .enumerate()
        .map(|(l, st)| {
            let f = 1 << (3 - l);
            st.confidence_readout.clone().slice([0..1, 37 / f..37 / f + 1, 21 / f..21 / f + 1]).into_scalar::<f32>()
        })
        .sum::<f32>()
        / 4.0;
    let got = out.confidence.slice([0..1, 37..38, 21..22]).into_scalar::<f32>();
    assert!((got - expect).abs() < 1e-6);
}

/// Overfitting one scene (64×64, one source): 80 Adam steps on a per-stage cross-entropy must bring the stage-4
/// depth error well below its start (measured: ~1.0 → ~0.02 in 80 steps, ~0.01 in 120).
#[test]
fn training_on_one_scene_reduces_the_stage_four_error() {
    let plain = Device::flex();
    let device = plain.clone().autodiff();
    let (h, w) = (64, 64);
    let (train, eval) = (scene(2, h, w, &device), scene(2, h, w, &plain));
    let (train_tokens, eval_tokens) = (tokens(h, w, 48, &device), tokens(h, w, 48, &plain));
    device.seed(17);
    let mut model = small_config().init(&device).unwrap();
    let mut optim = AdamConfig::new().init();
    let error = |model: &M2Depth| {
        let out = model.valid().forward_with_tokens(eval.input.clone(), Some(&eval_tokens)).unwrap();
        mean_abs_error(&out.depth, &eval.depth[3])
    };
    let start = error(&model);
    for _ in 0..80 {
        let out = model.forward_with_tokens(train.input.clone(), Some(&train_tokens)).unwrap();
        let loss = cross_entropy(&out, &train.depth);
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(1e-3, model, grads);
    }
    let end = error(&model);
    eprintln!("stage-4 depth MAE before {start:.4}, after {end:.4}");
    assert!(end < 0.3 * start, "stage-4 MAE {start} → {end}");
}

#[test]
fn the_frozen_dfm_gives_tokens_and_prior_and_receives_no_gradient() {
    for device in crate::test_support::devices() {
        let device = device.autodiff();
        let model = small_config().init(&device).unwrap();
        let mut s = scene(2, 64, 64, &device);
        s.input.mono_prior = None;
        let out = model.forward(s.input.clone()).unwrap();
        // D_mono from the DFM lies in the scene range (the mapping of paper App. A-2).
        let prior = out.mono_prior.clone().expect("the DFM's prior");
        assert_eq!(prior.dims(), [1, 8, 8]);
        let p: Vec<f32> = prior.to_data().try_to_vec().unwrap();
        assert!(p.iter().all(|d| (2.5 - 1e-3..=6.5 + 1e-3).contains(d)), "{p:?}");

        let grads = cross_entropy(&out, &s.depth).backward();
        let dfm = gradient_report(model.dfm.as_ref().unwrap(), &grads);
        assert!(dfm.len() > 100 && dfm.iter().all(|p| !p.trainable), "the DFM is frozen");
        let reached: Vec<&String> = dfm.iter().filter(|p| p.learns).map(|p| &p.path).collect();
        assert!(reached.is_empty(), "gradient reached the frozen DFM: {reached:?}");
        let dead = dead_parameters(&model, &grads);
        assert!(dead.is_empty(), "no gradient for {dead:?}");
    }
}

#[test]
fn a_precomputed_prior_is_used_as_given_with_the_dfm_tokens() {
    let device = Device::flex();
    // small_config reads the prior (D_mono in the FPE), so a prior that is not used would show.
    assert!(small_config().uses_the_prior());
    let model = small_config().init(&device).unwrap();
    let s = scene(2, 64, 64, &device);
    let given = s.input.mono_prior.clone().unwrap();
    let run = |prior: Option<Tensor<4>>| {
        let mut input = s.input.clone();
        input.mono_prior = prior;
        model.forward(input).unwrap()
    };
    let out = run(Some(given.clone()));
    // As given: the prior that entered stage 1 is the precomputed one, bit for bit.
    let values = |t: &Tensor<3>| -> Vec<f32> { t.to_data().try_to_vec().unwrap() };
    let given_values: Vec<f32> = given.to_data().try_to_vec().unwrap();
    assert_eq!(values(out.mono_prior.as_ref().unwrap()), given_values);
    // With the DFM's tokens: the same as feeding them and the prior by hand, every output bit for bit.
    let reference = resize_for_dfm(s.input.images.clone().narrow(1, 0, 1).reshape([1, 3, 64, 64]));
    let tok = model.dfm.as_ref().unwrap().model.forward_tokens(reference.unwrap());
    let by_hand = model.forward_with_tokens(s.input.clone(), Some(&tok)).unwrap();
    for (l, (a, b)) in out.stages.iter().zip(&by_hand.stages).enumerate() {
        assert_eq!(max_abs_diff(&a.cost_volume_raw, &b.cost_volume_raw), 0.0, "stage {l}: CV_raw");
        assert_eq!(max_abs_diff(&a.probability_volume, &b.probability_volume), 0.0, "stage {l}: PV");
    }
    assert_eq!(values(&out.depth), values(&by_hand.depth));
    assert_eq!(values(&out.confidence), values(&by_hand.confidence));
    // Used: another precomputed prior is what enters stage 1, and it changes what the prior feeds (CV_raw of
    // stage 1, through the FPE) …
    let other = given.clone().flip([3]).mul_scalar(0.8);
    let out_other = run(Some(other.clone()));
    assert_eq!(values(out_other.mono_prior.as_ref().unwrap()), other.to_data().try_to_vec::<f32>().unwrap());
    assert!(max_abs_diff(&out.stages[0].cost_volume_raw, &out_other.stages[0].cost_volume_raw) > 1e-4);
    // … and the DFM's own prior (no precomputed one) is another D_mono with other outputs: the precomputed prior
    // replaces it rather than being mixed with it or overridden.
    let from_dfm = run(None);
    let dfm_prior = from_dfm.mono_prior.as_ref().unwrap();
    assert!(max_abs_diff(dfm_prior, &given.reshape([1, 8, 8])) > 1e-2, "the construction: the DFM's prior differs");
    assert!(max_abs_diff(&out.stages[0].cost_volume_raw, &from_dfm.stages[0].cost_volume_raw) > 1e-4);
    // Without a DFM the network cannot run side-view attention.
    let err = small_config().with_dfm(None).validate().unwrap_err();
    assert!(err.to_string().starts_with("M2DepthConfig.dfm"), "{err}");
}

#[test]
fn with_prior_guided_upsampling_the_dfms_prior_is_formed_at_the_input_resolution() {
    let device = Device::flex();
    let (h, w) = (64, 64);
    let mdr = crate::mdr::MdrConfig::new().with_hidden([8; 4]).with_iterations([1; 4]);
    let s = scene(2, h, w, &device);
    let input = CascadeInput { mono_prior: None, ..s.input.clone() };
    let reference = resize_for_dfm(s.input.images.clone().narrow(1, 0, 1).reshape([1, 3, h, w])).unwrap();
    let (lo, hi) = (s.input.depth_min.clone(), s.input.depth_max.clone());
    // One network (one random DFM) for both hand-overs: only the MDRs, which hold the setting, are swapped.
    let mut guided = small_config()
        .with_mdr(Some(mdr.clone().with_mono_upsampling(MonoUpsampling::PriorGuided)))
        .init(&device)
        .unwrap();
    // The random DFM's last ReLU may zero its whole output (a constant prior, the same either way): a positive bias
    // on the last conv keeps it varied.
    let last = &mut guided.dfm.as_mut().unwrap().model.depth_head.scratch.output_conv2.conv1x1;
    last.bias = last.bias.clone().map(|b| b.map(|t| t.add_scalar(1.0)));
    let with_bilinear = small_config().with_mdr(Some(mdr.clone())).init(&device).unwrap();
    let mut bilinear = guided.clone();
    for (stage, other) in bilinear.stages.iter_mut().zip(with_bilinear.stages) {
        stage.mdr = other.mdr;
    }
    let mut seen = Vec::new();
    for (model, at_input) in [(&bilinear, false), (&guided, true)] {
        let out = model.forward(input.clone()).unwrap();
        let (_, inverse_depth) = model.dfm.as_ref().unwrap().forward(reference.clone());
        let prior = &model.mono_prior;
        // Stage 1's prior, by hand: the DFM's map at 1/8, or at H × W read at every 8th pixel.
        let want = if at_input {
            let full = prior.from_dfm_at(inverse_depth, (h, w), lo.clone(), hi.clone()).unwrap();
            full.reshape([1, h / 8, 8, w / 8, 8]).narrow(2, 0, 1).narrow(4, 0, 1).reshape([1, h / 8, w / 8])
        } else {
            prior.from_dfm(inverse_depth, (h, w), lo.clone(), hi.clone()).unwrap().reshape([1, h / 8, w / 8])
        };
        assert_eq!(max_abs_diff(out.mono_prior.as_ref().unwrap(), &want), 0.0, "prior-guided: {at_input}");
        seen.push(want);
    }
    // The construction: the two ways give different stage-1 priors (resized to 8×8, or to 64×64 and sampled).
    assert!(max_abs_diff(&seen[0], &seen[1]) > 1e-4);
}

#[test]
fn under_batch_statistics_inference_normalises_as_training_does() {
    let device = Device::flex();
    let (h, w) = (64, 64);
    let s = scene(3, h, w, &device);
    let tok = tokens(h, w, 48, &device);
    // Training mode: on the autodiff device every batch norm reads the batch's statistics.
    let trainable = small_config().init(&device.clone().autodiff()).unwrap();
    let in_training = trainable.forward_with_tokens(s.input.clone().to_device(&device.clone().autodiff()), Some(&tok));
    let in_training = in_training.unwrap();
    let pv = |out: &CascadeOutput, l: usize| -> Vec<f32> {
        out.stages[l].probability_volume.clone().to_data().convert::<f32>().try_to_vec().unwrap()
    };
    let largest = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
    for (statistics, same) in [(BatchNormStatistics::Batch, true), (BatchNormStatistics::Running, false)] {
        // The same weights in a network built with this setting (the batch norms take it at init).
        let inference = small_config().with_batch_norm(statistics).init(&device).unwrap();
        let inference = inference.load_record(trainable.valid().into_record());
        let out = inference.forward_with_tokens(s.input.clone(), Some(&tok)).unwrap();
        // Stage 1 (the later stages' hypotheses follow argmax read-outs, which rounding may flip at ties).
        let gap = largest(&pv(&out, 0), &pv(&in_training, 0));
        if same {
            assert!(gap < 1e-4, "{statistics:?}: stage-1 PV differs from training mode's by {gap}");
        } else {
            assert!(gap > 1e-2, "{statistics:?}: the construction: running statistics give another PV ({gap})");
        }
    }
}
