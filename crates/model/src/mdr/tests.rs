//! MDR tests: iterate bookkeeping, the EMA and the anchoring, gradients, and a short training run on synthetic
//! scenes that shows both refinements work.

use super::*;
use crate::test_support::{Rng, assert_all_parameters_learn, devices, to_vec};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::TensorData;
use burn::tensor::activation::softmax;

const DMIN: f32 = 400.0;
const DMAX: f32 = 800.0;

/// A batch of synthetic stage inputs with ground truth (host-made, so every device sees the same data).
struct Scene {
    input: MdrInput,
    /// `[B, H, W]`.
    gt: Tensor<3>,
}

/// A smooth random field on an h × w grid: a sum of three random plane waves, values in about [−1, 1].
fn smooth_field(rng: &mut Rng, h: usize, w: usize) -> Vec<f32> {
    let waves: Vec<[f32; 4]> = (0..3)
        .map(|_| [rng.uniform(0.5, 2.5), rng.uniform(0.5, 2.5), rng.uniform(0.0, 6.3), rng.uniform(0.3, 1.0)])
        .collect();
    let norm: f32 = waves.iter().map(|v| v[3]).sum();
    (0..h * w)
        .map(|i| {
            let (y, x) = ((i / w) as f32 / h as f32, (i % w) as f32 / w as f32);
            waves
                .iter()
                .map(|[fx, fy, ph, a]| a * (std::f32::consts::TAU * (fx * x + fy * y) / 2.0 + ph).sin())
                .sum::<f32>()
                / norm
        })
        .collect()
}

/// Smooth GT depth; D = 8 hypotheses uniform in inverse depth; where the scene is "textured" (about 60%) a PV
/// peaked at the GT with a sub-bin jitter, elsewhere a flat PV with a random peak; CV_raw = noisy log PV per group;
/// a prior = GT × a smooth spatially varying scale error (±15%) × a global scale; features = the texture map and
/// noise. Read-out = argmax PV (paper §III), confidence = max PV (C_0 "obtained from PV", §III-B).
fn scene(rng: &mut Rng, b: usize, h: usize, w: usize, device: &Device) -> Scene {
    let (d, g, c) = (8usize, 4usize, 4usize);
    let n = h * w;
    let hyps: Vec<f32> =
        (0..d).map(|i| 1.0 / (1.0 / DMAX + (1.0 / DMIN - 1.0 / DMAX) * (d - 1 - i) as f32 / (d - 1) as f32)).collect();
    let (mut gt, mut pv, mut cv, mut mono, mut feats) =
        (vec![], vec![0f32; b * d * n], vec![0f32; b * g * d * n], vec![], vec![]);
    for bi in 0..b {
        let shape = smooth_field(rng, h, w);
        let texture = smooth_field(rng, h, w);
        let scale_error = smooth_field(rng, h, w);
        let global = rng.uniform(0.7, 1.3);
        for p in 0..n {
            let depth = DMIN + (DMAX - DMIN) * (0.5 + 0.4 * shape[p]);
            gt.push(depth);
            mono.push(depth * (1.0 + 0.15 * scale_error[p]) * global);
            let textured = texture[p] > -0.25;
            let logits: Vec<f32> = if textured {
                let jitter = rng.normal() * 5.0;
                let sigma = 0.35 * (hyps[d - 1] - hyps[0]) / (d - 1) as f32;
                hyps.iter().map(|hd| -(depth + jitter - hd).powi(2) / (2.0 * sigma * sigma)).collect()
            } else {
                let peak = (rng.next_u64() % d as u64) as usize;
                (0..d).map(|i| rng.uniform(0.0, 0.4) + if i == peak { 0.5 } else { 0.0 }).collect()
            };
            let max = logits.iter().copied().fold(f32::MIN, f32::max);
            let z: f32 = logits.iter().map(|l| (l - max).exp()).sum();
            for i in 0..d {
                let prob = (logits[i] - max).exp() / z;
                pv[(bi * d + i) * n + p] = prob;
                for gi in 0..g {
                    cv[((bi * g + gi) * d + i) * n + p] = (prob + 1e-3).ln() * 0.2 + 0.1 * rng.normal();
                }
            }
            feats.push(if textured { 1.0 } else { 0.0 });
        }
        for _ in 1..c {
            feats.extend((0..n).map(|_| rng.normal() * 0.5));
        }
    }
    let pv = Tensor::<4>::from_data(TensorData::new(pv, [b, d, h, w]), device);
    let idx = pv.clone().argmax(1).squeeze_dim::<3>(1);
    let hyp_t = Tensor::<1>::from_data(TensorData::new(hyps, [d]), device);
    let depth = hyp_t.select(0, idx.reshape([b * n])).reshape([b, h, w]);
    let confidence = pv.clone().max_dim(1).squeeze_dim::<3>(1);
    let input = MdrInput {
        cost_volume_raw: Tensor::from_data(TensorData::new(cv, [b, g, d, h, w]), device),
        probability_volume: pv,
        depth,
        confidence,
        mono: Tensor::from_data(TensorData::new(mono, [b, h, w]), device),
        features: Tensor::from_data(TensorData::new(feats, [b, c, h, w]), device),
        depth_min: Tensor::from_data(TensorData::new(vec![DMIN; b], [b]), device),
        depth_max: Tensor::from_data(TensorData::new(vec![DMAX; b], [b]), device),
        iterations: 4,
    };
    Scene { input, gt: Tensor::from_data(TensorData::new(gt, [b, h, w]), device) }
}

/// MDR for the synthetic scenes (G = 4, D = 8, C_l = 4) with the given hidden width.
fn small(hidden: usize, device: &Device) -> Mdr {
    let shape = MdrStageShape { groups: 4, hypotheses: 8, feature_channels: 4 };
    MdrConfig::new().with_hidden([hidden; 4]).init(0, shape, device)
}

fn mae(a: &Tensor<3>, b: &Tensor<3>) -> f32 {
    to_vec(&(a.clone() - b.clone()).abs().mean())[0]
}

fn max_rel_diff(a: &[f32], b: &[f32], scale: f32) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x * scale - y).abs() / y.abs().max(1e-6)).fold(0f32, f32::max)
}

#[test]
fn returns_k_iterates_in_depth_units_and_the_aligned_prior() {
    for device in devices() {
        let s = scene(&mut Rng::new(1), 2, 8, 10, &device);
        let mdr = small(6, &device);
        let run = |mdr: &Mdr, input: &MdrInput, k: usize| mdr.forward(MdrInput { iterations: k, ..input.clone() });
        let three = run(&mdr, &s.input, 3);
        for k in [0, 1, 3] {
            let trace = run(&mdr, &s.input, k);
            assert_eq!((trace.mvs.len(), trace.mono.len(), trace.confidence.len()), (k, k, k));
            // Iteration i does not depend on how many follow: K = 1 and 3 share their first iterates bit for bit.
            for (i, (a, b)) in trace.mvs.iter().zip(&three.mvs).enumerate() {
                assert_eq!(to_vec(a), to_vec(b), "K = {k}, D_{}^mvs", i + 1);
            }
            for t in trace.mvs.iter().chain(&trace.mono).chain(&trace.confidence) {
                assert_eq!(t.dims(), [2, 8, 10]);
            }
            for c in &trace.confidence {
                assert!(to_vec(c).iter().all(|v| (0.0..=1.0).contains(v)));
            }
        }
        // The construction: the untrained updates move the depths (else the checks below see nothing).
        assert!(mae(three.mvs.last().unwrap(), &s.input.depth) > 1e-3 * (DMAX - DMIN));
        assert!(mae(three.mono.last().unwrap(), &three.mono_initial) > 1e-3 * (DMAX - DMIN));

        // Depth units: MDR works in u = (d − dmin)/(dmax − dmin), so the same scene in millimetres (every depth and
        // the range × 1000) gives every iterate × 1000 and the same confidences; a decode that forgets the range
        // or the offset, or an update added in the wrong units, breaks this.
        let unit = 1000.0f32;
        let scaled = MdrInput {
            depth: s.input.depth.clone().mul_scalar(unit),
            mono: s.input.mono.clone().mul_scalar(unit),
            depth_min: s.input.depth_min.clone().mul_scalar(unit),
            depth_max: s.input.depth_max.clone().mul_scalar(unit),
            ..s.input.clone()
        };
        let in_mm = run(&mdr, &scaled, 3);
        let pairs = three.mvs.iter().zip(&in_mm.mvs).chain(three.mono.iter().zip(&in_mm.mono));
        for (i, (m, mm)) in pairs.chain([(&three.mono_initial, &in_mm.mono_initial)]).enumerate() {
            let rel = max_rel_diff(&to_vec(m), &to_vec(mm), unit);
            assert!(rel < 1e-4, "iterate {i}: in mm it is not 1000 × the one in m ({rel})");
        }
        for (c, c_mm) in three.confidence.iter().zip(&in_mm.confidence) {
            let diff = to_vec(c).iter().zip(to_vec(c_mm)).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
            assert!(diff < 1e-4, "the confidence depends on the depth unit ({diff})");
        }
        // And an offset (every depth and the range + 300) shifts every iterate by 300 when D_0^mono is the prior
        // itself (the scale–shift fit in inverse depth is not shift-equivariant).
        let identity = MdrConfig::new().with_hidden([6; 4]).with_mono_init(MonoInit::Identity);
        let identity = identity.init(0, MdrStageShape { groups: 4, hypotheses: 8, feature_channels: 4 }, &device);
        let base = run(&identity, &s.input, 3);
        let shifted = MdrInput {
            depth: s.input.depth.clone().add_scalar(300.0),
            mono: s.input.mono.clone().add_scalar(300.0),
            depth_min: s.input.depth_min.clone().add_scalar(300.0),
            depth_max: s.input.depth_max.clone().add_scalar(300.0),
            ..s.input.clone()
        };
        let moved = run(&identity, &shifted, 3);
        for (i, (a, b)) in base.mvs.iter().zip(&moved.mvs).chain(base.mono.iter().zip(&moved.mono)).enumerate() {
            let diff = to_vec(a).iter().zip(to_vec(b)).map(|(x, y)| (x + 300.0 - y).abs()).fold(0f32, f32::max);
            assert!(diff < 2e-3, "iterate {i}: the offset is not carried through ({diff})");
        }

        // D_0^mono is the least-squares fit, as computed by hand in f64 …
        let (mono, mvs, conf) = (to_vec(&s.input.mono), to_vec(&s.input.depth), to_vec(&s.input.confidence));
        let got = to_vec(&three.mono_initial);
        let n = 80;
        for item in 0..2 {
            let r = item * n..(item + 1) * n;
            let want = crate::test_support::aligned_prior_f64(
                &mono[r.clone()],
                &mvs[r.clone()],
                &conf[r.clone()],
                0.8,
                (400.0, 800.0),
            );
            for (p, (g, w)) in got[r].iter().zip(&want).enumerate() {
                assert!((*g as f64 - w).abs() < 1e-4 * w, "item {item}, pixel {p}: D_0^mono {g}, by hand {w}");
            }
        }
        // … and the global fit removes the prior's global scale error, so it is closer to the GT than the raw prior.
        assert!(mae(&three.mono_initial, &s.gt) < mae(&s.input.mono, &s.gt));
    }
}

#[test]
fn alpha_starts_at_0_2_and_the_confidence_is_an_ema() {
    let device = Device::flex();
    let s = scene(&mut Rng::new(2), 1, 6, 6, &device);
    let mdr = small(4, &device);
    assert!((to_vec(&mdr.alpha())[0] - 0.2).abs() < 1e-6);
    // With α → 0 (a = −30) the confidence never moves from C_0.
    let mut frozen = mdr.clone();
    frozen.alpha_logit = frozen.alpha_logit.map(|a| a.full_like(-30.0));
    let trace = frozen.forward(s.input.clone());
    let c0 = to_vec(&s.input.confidence);
    for c in &trace.confidence {
        assert!(to_vec(c).iter().zip(&c0).all(|(a, b)| (a - b).abs() < 1e-6));
    }
    // The exact EMA C_k = (1 − α)C_{k−1} + α·Ĉ_k, on values computed here.
    let sigmoid = |x: f64| 1.0 / (1.0 + (-x).exp());
    let c0: Vec<f64> = c0.iter().map(|&c| c as f64).collect();
    // (1) A head whose estimate is one known constant: zero the last layer's weights, bias b → Ĉ_k = σ(b) at every
    // pixel and iteration; with a = 0.7 (α = σ(0.7), not the initial 0.2) C_k = (1 − α)^k C_0 + (1 − (1 − α)^k)σ(b).
    let (a, b) = (0.7f64, 0.9f64);
    let mut constant = mdr.clone();
    constant.alpha_logit = constant.alpha_logit.map(|t| t.full_like(a));
    let second = &mut constant.confidence_head.second;
    second.weight = second.weight.clone().map(|w| w.zeros_like());
    second.bias = second.bias.clone().map(|p| p.map(|t| t.full_like(b)));
    let (alpha, estimate) = (sigmoid(a), sigmoid(b));
    assert!((to_vec(&constant.alpha())[0] as f64 - alpha).abs() < 1e-7, "α = sigmoid(a)");
    let trace = constant.forward(MdrInput { iterations: 4, ..s.input.clone() });
    for (k, c) in trace.confidence.iter().enumerate() {
        let keep = (1.0 - alpha).powi(k as i32 + 1);
        for (p, (got, c0)) in to_vec(c).iter().zip(&c0).enumerate() {
            let want = keep * c0 + (1.0 - keep) * estimate;
            assert!((*got as f64 - want).abs() < 2e-6, "C_{} at pixel {p}: {got}, the EMA gives {want}", k + 1);
        }
    }
    // (2) The trained head's own estimate Ĉ_1: with α → 1 (a = 40, σ(a) = 1 in f32) C_1 is Ĉ_1 itself, and Ĉ_1 does
    // not depend on α (iteration 1's hidden states see C_0 only); at the initial α = 0.2, C_1 = 0.8·C_0 + 0.2·Ĉ_1.
    let mut replaced = mdr.clone();
    replaced.alpha_logit = replaced.alpha_logit.map(|t| t.full_like(40.0));
    let input = MdrInput { iterations: 1, ..s.input };
    let estimate = to_vec(&replaced.forward(input.clone()).confidence[0]);
    let c1 = to_vec(&mdr.forward(input).confidence[0]);
    let alpha = to_vec(&mdr.alpha())[0] as f64;
    let mut moved = 0f64;
    for (p, ((got, e), c0)) in c1.iter().zip(&estimate).zip(&c0).enumerate() {
        let want = (1.0 - alpha) * c0 + alpha * *e as f64;
        assert!((*got as f64 - want).abs() < 2e-6, "C_1 at pixel {p}: {got}, the EMA gives {want}");
        moved = moved.max((*e as f64 - c0).abs());
    }
    assert!(moved > 1e-2, "the construction: Ĉ_1 must differ from C_0 ({moved})");
}

#[test]
fn anchors_take_beta_of_the_mvs_update() {
    let device = Device::flex();
    let s = scene(&mut Rng::new(3), 1, 6, 7, &device);
    let mdr = small(4, &device);
    let mut no_anchors = mdr.clone();
    no_anchors.anchor_threshold = 2.0;
    let input = MdrInput { iterations: 1, ..s.input.clone() };
    let anchored = to_vec(&(mdr.forward(input.clone()).mvs[0].clone() - s.input.depth.clone()));
    let free = to_vec(&(no_anchors.forward(input).mvs[0].clone() - s.input.depth.clone()));
    let conf = to_vec(&s.input.confidence);
    let mut seen = [0, 0];
    for ((a, f), c) in anchored.iter().zip(&free).zip(&conf) {
        let expect = if *c >= 0.5 { 0.1 * f } else { *f };
        seen[(*c >= 0.5) as usize] += 1;
        assert!((a - expect).abs() < 1e-3 + 1e-4 * f.abs(), "conf {c}: {a} vs {expect}");
    }
    assert!(seen[0] > 0 && seen[1] > 0, "the scene must have anchors and free pixels: {seen:?}");
}

#[test]
fn every_parameter_gets_a_gradient_with_and_without_the_mutual_loss() {
    for device in devices() {
        let device = device.autodiff();
        // Seeded: with 4 channels on a 6×8 scene an unlucky random init can leave a ReLU dead on every pixel (then
        // a layer gets an exact zero gradient although it is wired in); the test is about the wiring.
        device.seed(4);
        let s = scene(&mut Rng::new(4), 2, 6, 8, &device);
        for (what, all_iterates, mono_loss) in [
            ("Mut: decayed L1 on every iterate", true, false),
            ("Mut off: L1 on the final iterate", false, false),
            ("Mut + auxiliary D_mono loss", true, true),
        ] {
            let mdr = small(4, &device);
            let trace = mdr.forward(MdrInput { iterations: 3, ..s.input.clone() });
            let l1 = |d: &Tensor<3>| (d.clone() - s.gt.clone()).abs().mean();
            let mut loss = l1(trace.mvs.last().unwrap());
            if all_iterates {
                loss = trace.mvs.iter().map(l1).reduce(|a, b| a + b).unwrap();
            }
            if mono_loss {
                loss = loss + trace.mono.iter().map(l1).reduce(|a, b| a + b).unwrap();
            }
            let grads = loss.backward();
            assert_all_parameters_learn(&mdr, &grads, what);
        }
    }
}

#[test]
fn zero_initialised_updates_start_as_the_identity_and_still_learn() {
    for device in devices() {
        let device = device.autodiff();
        let s = scene(&mut Rng::new(5), 2, 6, 8, &device);
        let shape = MdrStageShape { groups: 4, hypotheses: 8, feature_channels: 4 };
        let mdr = MdrConfig::new().with_hidden([4; 4]).with_zero_init_updates(true).init(0, shape, &device);
        let trace = mdr.forward(MdrInput { iterations: 3, ..s.input.clone() });
        // Every iterate is the initial depth (up to the codec's round trip); the default init moves them (above).
        for (d, want) in
            trace.mvs.iter().map(|d| (d, &s.input.depth)).chain(trace.mono.iter().map(|d| (d, &trace.mono_initial)))
        {
            assert!(mae(d, want) < 1e-5 * (DMAX - DMIN), "an update moved a depth: {}", mae(d, want));
        }
        // The zeroed output layers get a gradient, so they leave zero at the first step.
        let loss = trace
            .mvs
            .iter()
            .chain(&trace.mono)
            .map(|d| (d.clone() - s.gt.clone()).abs().mean())
            .reduce(|a, b| a + b)
            .unwrap();
        let grads = loss.backward();
        for (name, head) in [("ΔD^mvs", &mdr.refinement.head), ("ΔD^mono", &mdr.alignment.head)] {
            let g = head.second.weight.grad(&grads).expect("the output layer is trained");
            assert!(to_vec(&g).iter().any(|v| v.abs() > 0.0), "{name}: no gradient");
            assert!(to_vec(&head.second.weight.val()).iter().all(|v| *v == 0.0), "{name}: starts at zero");
        }
    }
}

/// Trains MDR for a few hundred steps on fresh synthetic scenes; returns (read-out, final D_mvs, initial D_mono,
/// refined D_mono) mean absolute errors in depth units on held-out scenes.
fn train_and_evaluate(mono_weight: f32) -> [f32; 4] {
    let device = Device::flex().autodiff();
    device.seed(0);
    let (steps, batch, size) = (200, 4, 8);
    let mut mdr = small(8, &device);
    let mut optim = AdamConfig::new().init();
    let mut rng = Rng::new(100);
    let norm = DMAX - DMIN;
    for _ in 0..steps {
        let s = scene(&mut rng, batch, size, size, &device);
        let trace = mdr.forward(s.input);
        let k = trace.mvs.len();
        // L_mut-like decayed L1 (paper §III-C), in normalised depth, plus the optional auxiliary D_mono term.
        let mut loss = Tensor::<1>::zeros([1], &device);
        for (i, (mvs, mono)) in trace.mvs.iter().zip(&trace.mono).enumerate() {
            let decay = 0.9f32.powi((k - 1 - i) as i32) / k as f32;
            loss = loss + (mvs.clone() - s.gt.clone()).abs().mean().mul_scalar(decay / norm);
            if mono_weight > 0.0 {
                loss = loss + (mono.clone() - s.gt.clone()).abs().mean().mul_scalar(mono_weight * decay / norm);
            }
        }
        let grads = GradientsParams::from_grads(loss.backward(), &mdr);
        mdr = optim.step(3e-3, mdr, grads);
    }
    let eval = scene(&mut Rng::new(999), 8, size, size, &device.clone().without_autodiff());
    let mdr = mdr.valid();
    let trace = mdr.forward(eval.input.clone());
    [
        mae(&eval.input.depth, &eval.gt),
        mae(trace.mvs.last().unwrap(), &eval.gt),
        mae(&trace.mono_initial, &eval.gt),
        mae(trace.mono.last().unwrap(), &eval.gt),
    ]
}

fn report(setting: &str, e: [f32; 4]) {
    println!(
        "MDR on synthetic scenes, {setting}: D_mvs MAE read-out {:.2} -> final {:.2}; D_mono MAE initial {:.2} -> refined {:.2}",
        e[0], e[1], e[2], e[3]
    );
}

#[test]
fn mdr_learns_to_refine_mvs_depth_with_the_mutual_loss_only() {
    let e = train_and_evaluate(0.0);
    report("L_mut only", e);
    assert!(e[1] < 0.8 * e[0], "final D_mvs {} not clearly below the read-out {}", e[1], e[0]);
}

#[test]
fn mdr_aligns_the_monocular_depth_with_the_auxiliary_loss() {
    let e = train_and_evaluate(1.0);
    report("L_mut + auxiliary D_mono L1", e);
    assert!(e[1] < 0.8 * e[0], "final D_mvs {} not clearly below the read-out {}", e[1], e[0]);
    assert!(e[3] < 0.8 * e[2], "refined D_mono {} not clearly below the initial {}", e[3], e[2]);
}

#[test]
fn the_geometry_volume_reaches_the_update() {
    // A sanity check that MVS-GA reads CV_raw and PV: changing them changes D_1^mono.
    let device = Device::flex();
    let s = scene(&mut Rng::new(5), 1, 6, 6, &device);
    let mdr = small(4, &device);
    let a = mdr.forward(MdrInput { iterations: 1, ..s.input.clone() });
    let pv = softmax(s.input.probability_volume.clone().flip([1]), 1);
    let b = mdr.forward(MdrInput { iterations: 1, probability_volume: pv, ..s.input.clone() });
    assert!(mae(&a.mono[0], &b.mono[0]) > 1e-4);
}

#[test]
fn defaults_are_the_spec_values_and_the_test_k_may_differ() {
    let config = MdrConfig::new();
    config.validate().unwrap();
    assert_eq!((config.iterations, config.hidden), ([12, 8, 5, 3], [64, 48, 32, 16]));
    assert_eq!(
        (config.fit_fraction, config.alpha_init, config.anchor_threshold, config.anchor_factor),
        (0.8, 0.2, 0.5, 0.1)
    );
    assert_eq!(config.mono_init, MonoInit::ScaleShift);
    let device = Device::flex();
    let shape = MdrStageShape { groups: 4, hypotheses: 4, feature_channels: 8 };
    let mdr = config.clone().with_hidden([4; 4]).init(3, shape, &device);
    assert_eq!((mdr.iterations(true), mdr.iterations(false)), (3, 3));
    let mdr = config.clone().with_hidden([4; 4]).with_test_iterations(Some([3, 3, 3, 2])).init(3, shape, &device);
    assert_eq!((mdr.iterations(true), mdr.iterations(false)), (3, 2));
    assert_eq!(mdr.mode_iterations(), 2, "a module on a plain device is in inference mode");
    let trained = config.clone().with_hidden([4; 4]).with_test_iterations(Some([3, 3, 3, 2]));
    let trained = trained.init(3, shape, &device.clone().autodiff());
    assert_eq!(trained.mode_iterations(), 3, "training mode");
    assert_eq!(trained.valid().mode_iterations(), 2, "inference mode after valid()");
    let err = MdrConfig::new().with_alpha_init(1.0).validate().unwrap_err();
    assert!(err.to_string().starts_with("M2DepthConfig.mdr.alpha_init"), "{err}");
    let err = MdrConfig::new().with_hidden([64, 0, 32, 16]).validate().unwrap_err();
    assert!(err.to_string().starts_with("M2DepthConfig.mdr.hidden"), "{err}");
}

#[test]
fn centred_on_the_readout_median_mdr_does_not_see_where_the_depths_sit_in_the_range() {
    for device in devices() {
        let s = scene(&mut Rng::new(4), 2, 8, 10, &device);
        let shape = MdrStageShape { groups: 4, hypotheses: 8, feature_channels: 4 };
        // The scene range moved by 100 with its width (400) kept; the depths and volumes stay.
        let moved = MdrInput {
            depth_min: s.input.depth_min.clone().add_scalar(100.0),
            depth_max: s.input.depth_max.clone().add_scalar(100.0),
            ..s.input.clone()
        };
        // One set of weights for both centres; D_0^mono as given (the least-squares fit would clamp to the range).
        let weights = MdrConfig::new().with_hidden([6; 4]).with_mono_init(MonoInit::Identity).init(0, shape, &device);
        let run = |centre: DepthCentre, input: &MdrInput| {
            let mdr = Mdr { depth_centre: centre, ..weights.clone() };
            let trace = mdr.forward(input.clone());
            [to_vec(trace.mvs.last().unwrap()), to_vec(trace.mono.last().unwrap())]
        };
        // Centred on the read-out's median: u = (d − m)/(dmax − dmin) is the same, so is every iterate, bit for bit.
        assert_eq!(run(DepthCentre::ReadoutMedian, &s.input), run(DepthCentre::ReadoutMedian, &moved));
        // Centred at dmin (the default): u moves by 100/400 = 0.25 and the untrained updates move with it.
        let (a, b) = (run(DepthCentre::RangeMin, &s.input), run(DepthCentre::RangeMin, &moved));
        let largest = a[0].iter().zip(&b[0]).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
        assert!(largest > 1e-3 * (DMAX - DMIN), "range_min: the iterates did not move ({largest})");
        // The two centres are different codecs on the same input.
        assert_ne!(run(DepthCentre::ReadoutMedian, &s.input), a);
    }
}
