//! The two contributions inside the cascade: row A is exactly the MVS baseline, Cost-Crafter and MDR are wired
//! as paper §III-A–§III-B say, and every parameter learns under every ablation row of the paper's Table V.

use burn::module::Module;
use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Tensor, TensorData};

use super::tests::{scene, small_config, tokens};
use super::*;
use crate::cost_crafter::{BinSpacing, CostCrafterConfig, MultiViewVolume, mono_cost_volume};
use crate::features::{FpeConfig, FpeDepth};
use crate::mdr::{MdrConfig, MonoInit, MonoUpsampling};
use crate::recompute::Tape;
use crate::test_support::{assert_all_parameters_learn, to_vec};

/// Small MDR (hidden 8 at every stage) with K = 2 everywhere.
fn small_mdr() -> MdrConfig {
    MdrConfig::new().with_hidden([8; 4]).with_iterations([2; 4])
}

/// Row A plus the given Cost-Crafter and MDR.
fn row(cost_crafter: Option<CostCrafterConfig>, mdr: Option<MdrConfig>) -> M2DepthConfig {
    small_config().with_cost_crafter(cost_crafter).with_mdr(mdr)
}

fn max_abs_diff<const D: usize>(a: &Tensor<D>, b: &Tensor<D>) -> f32 {
    to_vec(a).iter().zip(to_vec(b)).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Table V's row A, the MVS baseline: the full model's FPE (the frustum's depths, no D_mono), no Cost-Crafter,
/// no MDR. Side-view attention of the DINOv2 reference tokens stays, as in MVSFormer++ and MonoMVSNet.
fn row_a() -> M2DepthConfig {
    small_config().with_fpe(Some(FpeConfig::new().with_depth(FpeDepth::Frustum)))
}

/// Every tensor the network computes for a batch (not D_mono's hand-over, `StageOutput::mono`, which only carries
/// the given prior along), named, as host vectors.
fn network_outputs(out: &CascadeOutput) -> Vec<(String, Vec<f32>)> {
    let mut all = vec![("depth".to_string(), to_vec(&out.depth)), ("confidence".to_string(), to_vec(&out.confidence))];
    for (l, s) in out.stages.iter().enumerate() {
        let named = [
            ("hypotheses", to_vec(&s.hypotheses)),
            ("cost_volume_raw", to_vec(&s.cost_volume_raw)),
            ("cost_volume_reg", to_vec(&s.cost_volume_reg)),
            ("logits", to_vec(&s.logits)),
            ("probability_volume", to_vec(&s.probability_volume)),
            ("depth_readout", to_vec(&s.depth_readout)),
            ("confidence_readout", to_vec(&s.confidence_readout)),
            ("depth", to_vec(&s.depth)),
            ("confidence", to_vec(&s.confidence)),
        ];
        all.extend(named.into_iter().map(|(n, v)| (format!("stage {}.{n}", l + 1), v)));
    }
    all
}

/// The outputs that differ in any bit between two runs.
fn differing(a: &CascadeOutput, b: &CascadeOutput) -> Vec<String> {
    network_outputs(a)
        .into_iter()
        .zip(network_outputs(b))
        .filter(|((_, x), (_, y))| x.iter().zip(y).any(|(p, q)| p.to_bits() != q.to_bits()))
        .map(|((name, _), _)| name)
        .collect()
}

#[test]
fn row_a_is_exactly_the_mvs_baseline() {
    for device in crate::test_support::devices() {
        let (h, w) = (64, 64);
        let s = scene(3, h, w, &device);
        let tok = tokens(h, w, 48, &device);
        assert!(!row_a().uses_the_prior());
        let a = row_a().init(&device).unwrap();
        assert!(a.cost_crafter.is_none() && a.stages.iter().all(|s| s.mdr.is_none() && s.regularizer.head.is_some()));
        assert!(a.parameter_counts().iter().all(|(n, _)| !n.contains("cost_crafter") && !n.contains("mdr")));
        let run = |prior: Option<Tensor<4>>| {
            let mut input = s.input.clone();
            input.mono_prior = prior;
            a.forward_with_tokens(input, Some(&tok)).unwrap()
        };
        let given = s.input.mono_prior.clone().unwrap();
        let out = run(Some(given.clone()));
        for (l, stage) in out.stages.iter().enumerate() {
            // Logits = the trunk's own head on CV_reg; the read-out is final.
            let head = a.stages[l].regularizer.head.as_ref().unwrap();
            assert_eq!(max_abs_diff(&stage.logits, &head.forward(stage.cost_volume_reg.clone())), 0.0, "stage {l}");
            assert!(stage.mdr.is_none());
            assert_eq!(max_abs_diff(&stage.depth, &stage.depth_readout), 0.0);
            assert_eq!(max_abs_diff(&stage.confidence, &stage.confidence_readout), 0.0);
        }
        // Another prior (mirrored and 30 % nearer) or none at all: not one bit of any output changes.
        let other = given.clone().flip([3]).mul_scalar(0.7);
        for (what, prior) in [("another prior", Some(other.clone())), ("no prior", None)] {
            let changed = differing(&out, &run(prior));
            assert!(changed.is_empty(), "row A, {what}: {changed:?} changed");
        }
        // The same comparison sees the prior where the network reads it: D_mono in the FPE (`mono`, ours) changes
        // stage 1's CV_raw.
        let mono_fpe = || small_config().with_fpe(Some(FpeConfig::new().with_depth(FpeDepth::Mono)));
        let with_fpe_depth = mono_fpe().init(&device).unwrap();
        assert!(mono_fpe().uses_the_prior());
        let run_fpe = |prior: Tensor<4>| {
            let mut input = s.input.clone();
            input.mono_prior = Some(prior);
            with_fpe_depth.forward_with_tokens(input, Some(&tok)).unwrap()
        };
        let changed = differing(&run_fpe(given), &run_fpe(other));
        assert!(changed.contains(&"stage 1.cost_volume_raw".to_string()), "{changed:?}");

        // The switches that turn the contributions off give the same network: Cost-Crafter with neither half
        // and MDR with K = 0, the baseline's parameters, the same outputs bit for bit.
        let off = row_a()
            .with_cost_crafter(Some(CostCrafterConfig::new().with_mono_volume(false).with_bin_attention(false)))
            .with_mdr(Some(small_mdr().with_iterations([0; 4])))
            .init(&device)
            .unwrap();
        assert!(off.cost_crafter.is_none(), "no half on: no Cost-Crafter");
        let mut same = a.clone();
        for (stage, other) in same.stages.iter_mut().zip(&off.stages) {
            stage.mdr = other.mdr.clone();
        }
        let out_off = same.forward_with_tokens(s.input.clone(), Some(&tok)).unwrap();
        assert!(differing(&out, &out_off).is_empty());
        assert!(out_off.stages.iter().all(|s| s.mdr.is_none()));
    }
}

#[test]
fn under_row_b_the_prior_reaches_stage_1_only_through_the_monocular_volume() {
    let device = Device::flex();
    let (h, w) = (64, 64);
    let s = scene(3, h, w, &device);
    let tok = tokens(h, w, 48, &device);
    let b_config = row_a().with_cost_crafter(Some(CostCrafterConfig::new().with_bin_attention(false)));
    assert!(b_config.uses_the_prior());
    let b = b_config.init(&device).unwrap();
    let run = |prior: Tensor<4>| {
        let mut input = s.input.clone();
        input.mono_prior = Some(prior);
        b.forward_with_tokens(input, Some(&tok)).unwrap()
    };
    let given = s.input.mono_prior.clone().unwrap();
    // Two different priors far beyond the depth range (6.5): both make CV_mono the one-hot of the farthest
    // hypothesis, so they give the same CV_mono and must give the same stage-1 probability volume.
    let (far1, far2) = (given.clone().mul_scalar(10.0).add_scalar(20.0), given.clone().flip([2]).mul_scalar(15.0));
    let (out1, out2, out_given) = (run(far1.clone()), run(far2.clone()), run(given.clone()));
    let hyp = out1.stages[0].hypotheses.clone();
    let cv_mono = |p: Tensor<4>| to_vec(&mono_cost_volume(hyp.clone(), p.reshape([1, h / 8, w / 8]), 0.5));
    assert_eq!(cv_mono(far1), cv_mono(far2.clone()), "the construction: one CV_mono for both far priors");
    assert_ne!(cv_mono(far2), cv_mono(given), "the construction: the given prior has another CV_mono");
    let (first1, first2, first_given) = (&out1.stages[0], &out2.stages[0], &out_given.stages[0]);
    assert_eq!(max_abs_diff(&first1.probability_volume, &first2.probability_volume), 0.0, "same CV_mono, same PV");
    // The given prior, another CV_mono: the multi-view volumes stay bit for bit, the probability volume moves.
    assert_eq!(max_abs_diff(&first1.cost_volume_raw, &first_given.cost_volume_raw), 0.0);
    assert_eq!(max_abs_diff(&first1.cost_volume_reg, &first_given.cost_volume_reg), 0.0);
    assert!(max_abs_diff(&first1.probability_volume, &first_given.probability_volume) > 1e-4);
}

/// Host ×2 bilinear upsampling with aligned corners (output pixel i samples input i·(n − 1)/(2n − 1)) of one
/// `[h, w]` map, in f64.
fn upsample2x_f64(x: &[f64], h: usize, w: usize) -> Vec<f64> {
    let taps = |i: usize, n: usize| {
        let pos = i as f64 * (n - 1) as f64 / (2 * n - 1) as f64;
        let i0 = (pos.floor() as usize).min(n - 1);
        let i1 = (i0 + 1).min(n - 1);
        (i0, i1, pos - i0 as f64)
    };
    let mut out = Vec::with_capacity(4 * h * w);
    for y in 0..2 * h {
        let (y0, y1, fy) = taps(y, h);
        for xx in 0..2 * w {
            let (x0, x1, fx) = taps(xx, w);
            let at = |yy: usize, xq: usize| x[yy * w + xq];
            let top = at(y0, x0) * (1.0 - fx) + at(y0, x1) * fx;
            let bottom = at(y1, x0) * (1.0 - fx) + at(y1, x1) * fx;
            out.push(top * (1.0 - fy) + bottom * fy);
        }
    }
    out
}

/// The same network whose MDR updates are zero: the last layer of both residual heads f_θ and f_φ zeroed.
fn without_mdr_updates(model: &M2Depth) -> M2Depth {
    let mut model = model.clone();
    for stage in &mut model.stages {
        let mdr = stage.mdr.as_mut().unwrap();
        for head in [&mut mdr.alignment.head, &mut mdr.refinement.head] {
            head.second.weight = head.second.weight.clone().map(|w| w.zeros_like());
            head.second.bias = head.second.bias.clone().map(|b| b.map(|t| t.zeros_like()));
        }
    }
    model
}

#[test]
fn cost_crafter_and_mdr_are_wired_as_the_paper_says() {
    let device = Device::flex();
    let (h, w) = (64, 64);
    let s = scene(3, h, w, &device);
    let tok = tokens(h, w, 48, &device);
    let full = row(Some(CostCrafterConfig::new()), Some(small_mdr().with_test_iterations(Some([3, 1, 1, 2]))))
        .init(&device)
        .unwrap();
    assert!(full.stages[0].regularizer.head.is_none(), "Cost-Crafter replaces stage 1's head");
    assert!(full.stages[1..].iter().all(|s| s.regularizer.head.is_some()));
    let out = full.forward_with_tokens(s.input.clone(), Some(&tok)).unwrap();

    // Stage 1's logits are Cost-Crafter's head output itself: its last 1×1×1 conv (no bias) doubled doubles them
    // exactly, zeroed gives a uniform PV of 1/D; the later stages keep their own heads.
    let mut doubled = full.clone();
    let head_out = &mut doubled.cost_crafter.as_mut().unwrap().head_out;
    head_out.weight = head_out.weight.clone().map(|w| w.mul_scalar(2.0));
    let out_doubled = doubled.forward_with_tokens(s.input.clone(), Some(&tok)).unwrap();
    let (a, b) = (to_vec(&out.stages[0].logits), to_vec(&out_doubled.stages[0].logits));
    assert!(a.iter().zip(&b).all(|(x, y)| 2.0 * x == *y), "stage-1 logits are not Cost-Crafter's head output");
    assert!(a.iter().any(|x| x.abs() > 1e-3));
    let mut zeroed = full.clone();
    let head_out = &mut zeroed.cost_crafter.as_mut().unwrap().head_out;
    head_out.weight = head_out.weight.clone().map(|w| w.zeros_like());
    let out_zeroed = zeroed.forward_with_tokens(s.input.clone(), Some(&tok)).unwrap();
    assert!(to_vec(&out_zeroed.stages[0].probability_volume).iter().all(|p| (p - 0.125).abs() < 1e-7));
    // Not a magnitude bound: an untrained stage-2 head can give logits under 1e-3 everywhere (seen once in 60
    // unseeded runs); Cost-Crafter's zeroed head would give exact zeros.
    assert!(to_vec(&out_zeroed.stages[1].logits).iter().any(|x| *x != 0.0), "stage 2 keeps its head");

    // A plain-device model is in inference mode: the test K applies; MDR's last iterate is the stage's result,
    // and it moved the read-out.
    for (l, stage) in out.stages.iter().enumerate() {
        let trace = stage.mdr.as_ref().unwrap();
        assert_eq!(trace.mvs.len(), [3, 1, 1, 2][l], "stage {l}: test-time K");
        assert_eq!(to_vec(&stage.depth), to_vec(trace.mvs.last().unwrap()));
        assert_eq!(to_vec(&stage.confidence), to_vec(trace.confidence.last().unwrap()));
        assert_eq!(to_vec(stage.mono.as_ref().unwrap()), to_vec(trace.mono.last().unwrap()));
        assert!(max_abs_diff(&stage.depth, &stage.depth_readout) > 1e-4, "stage {l}: MDR left the read-out");
    }

    // MDR's inputs and hand-over, computed by hand: with both residual heads zeroed every D_k^mvs is the stage's
    // read-out and every D_k^mono is D_0^mono, which is the least-squares fit (f64, here) of the incoming prior to
    // the read-out on its most confident 80 %: at stage 1 the given prior, later the previous stage's D_K^mono
    // upsampled ×2 (bilinear, aligned corners).
    let still = without_mdr_updates(&full);
    let out_still = still.forward_with_tokens(s.input.clone(), Some(&tok)).unwrap();
    let mut incoming: Vec<f64> = to_vec(&s.input.mono_prior.clone().unwrap()).into_iter().map(f64::from).collect();
    let mut size = (h / 8, w / 8);
    for (l, stage) in out_still.stages.iter().enumerate() {
        let trace = stage.mdr.as_ref().unwrap();
        let readout = to_vec(&stage.depth_readout);
        for (k, (mvs, mono)) in trace.mvs.iter().zip(&trace.mono).enumerate() {
            let rel = to_vec(mvs).iter().zip(&readout).map(|(a, b)| (a - b).abs() / b).fold(0f32, f32::max);
            assert!(rel < 1e-5, "stage {l}: D_{}^mvs is not the read-out ({rel})", k + 1);
            assert!(max_abs_diff(mono, &trace.mono_initial) < 1e-4, "stage {l}: D_{}^mono moved", k + 1);
        }
        let mono32: Vec<f32> = incoming.iter().map(|&v| v as f32).collect();
        let want = crate::test_support::aligned_prior_f64(
            &mono32,
            &readout,
            &to_vec(&stage.confidence_readout),
            0.8,
            (2.5, 6.5),
        );
        let got = to_vec(&trace.mono_initial);
        for (p, (g, w)) in got.iter().zip(&want).enumerate() {
            assert!((*g as f64 - w).abs() < 1e-4 * w, "stage {l}, pixel {p}: D_0^mono {g}, by hand {w}");
        }
        incoming = upsample2x_f64(
            &to_vec(trace.mono.last().unwrap()).into_iter().map(f64::from).collect::<Vec<_>>(),
            size.0,
            size.1,
        );
        size = (2 * size.0, 2 * size.1);
    }

    // Later hypotheses are centred on the previous stage's final (refined) depth: at every pixel the middle of the
    // window in inverse depth is 1/D_K^mvs upsampled ×2 (bilinear, aligned corners; by hand in f64), unless the
    // window had to be shifted to stay inside the depth range. (Every pixel, not a few: the untrained network's
    // depth can sit at the range limit at any one pixel, depending on the draw.)
    let (lo, hi) = (2.5f32, 6.5f32);
    let mut checked = 0;
    for l in 1..4 {
        let [_, hp, wp] = out.stages[l - 1].depth.dims();
        let inverse: Vec<f64> = to_vec(&out.stages[l - 1].depth).into_iter().map(|d| 1.0 / f64::from(d)).collect();
        let inverse_up = upsample2x_f64(&inverse, hp, wp);
        let [_, d, hl, wl] = out.stages[l].hypotheses.dims();
        assert_eq!((hl, wl), (2 * hp, 2 * wp));
        let hyp = to_vec(&out.stages[l].hypotheses);
        for (p, &up) in inverse_up.iter().enumerate() {
            let (near, far) = (hyp[p], hyp[(d - 1) * hl * wl + p]);
            let centre = 0.5 * (1.0 / near as f64 + 1.0 / far as f64);
            let shifted = (1.0 / near - 1.0 / lo).abs() < 1e-5 || (1.0 / far - 1.0 / hi).abs() < 1e-5;
            assert!(
                shifted || (centre / up - 1.0).abs() < 1e-4,
                "stage {l}, pixel {p}: window centre {centre} vs 1/D_K^mvs upsampled {up}"
            );
            checked += !shifted as usize;
        }
    }
    assert!(checked > 100, "only {checked} stage windows were free of the range clamp: the check saw little");
    // The final confidence is the mean of the stages' C_K, nearest-upsampled: one full-resolution pixel by hand.
    let (y, x) = (37, 21);
    let expect: f32 = out
        .stages
        .iter()
        .enumerate()
        .map(|(l, st)| {
            let f = 1 << (3 - l);
            to_vec(&st.confidence)[(y / f) * (w / f) + x / f]
        })
        .sum::<f32>()
        / 4.0;
    assert!((to_vec(&out.confidence)[y * w + x] - expect).abs() < 1e-6);

    // Without a prior, the contributions cannot run: a clear error instead of a silent baseline.
    let mut no_prior = s.input.clone();
    no_prior.mono_prior = None;
    let err = full.forward_with_tokens(no_prior, Some(&tok)).unwrap_err();
    assert!(matches!(err, ModelError::Missing { field: "CascadeInput.mono_prior", .. }), "{err}");
}

#[test]
fn prior_guided_upsampling_hands_on_mdrs_correction_and_the_priors_own_detail() {
    let device = Device::flex();
    let (h, w) = (64, 64);
    let s = scene(3, h, w, &device);
    let tok = tokens(h, w, 48, &device);
    // A prior at the input resolution with detail at every scale: uniform noise inside the depth range.
    let full = crate::test_support::Rng::new(11).uniform_vec(h * w, 3.0, 6.0);
    let at_input = Tensor::<4>::from_data(TensorData::new(full.clone(), [1, 1, h, w]), &device);
    // Stage l's pixels are every (8 >> l)-th input pixel, from 0.
    let at_stage = |l: usize| -> Vec<f64> {
        let (stride, wl) = (8 >> l, w >> (3 - l));
        (0..(h >> (3 - l)) * wl).map(|i| f64::from(full[(i / wl) * stride * w + (i % wl) * stride])).collect()
    };
    let with_prior = |prior: Tensor<4>| CascadeInput { mono_prior: Some(prior), ..s.input.clone() };

    // Bilinear, the paper's reading: a prior given at H × W is the same input as its stage-1 pixels given at 1/8.
    let plain = row(Some(CostCrafterConfig::new()), Some(small_mdr())).init(&device).unwrap();
    let eighth: Vec<f32> = at_stage(0).into_iter().map(|v| v as f32).collect();
    let eighth = Tensor::<4>::from_data(TensorData::new(eighth, [1, 1, h / 8, w / 8]), &device);
    let plain_out = plain.forward_with_tokens(with_prior(at_input.clone()), Some(&tok)).unwrap();
    let changed = differing(&plain_out, &plain.forward_with_tokens(with_prior(eighth.clone()), Some(&tok)).unwrap());
    assert!(changed.is_empty(), "a prior at H × W under bilinear hand-over changed {changed:?}");

    // Prior-guided needs the prior at H × W, and says so.
    let guided_config = small_mdr().with_mono_upsampling(MonoUpsampling::PriorGuided);
    let guided = row(Some(CostCrafterConfig::new()), Some(guided_config)).init(&device).unwrap();
    let err = guided.forward_with_tokens(with_prior(eighth), Some(&tok)).unwrap_err();
    assert!(matches!(err, ModelError::Missing { field: "CascadeInput.mono_prior", .. }), "{err}");

    // With MDR's updates zeroed, D_K^mono is D_0^mono, the fit (f64, by hand) of the incoming prior to the read-out;
    // stage l + 1's incoming prior is, by hand, up×2(D_K^mono / p_l) · p_(l+1) with p_l the prior at stage l.
    let out = without_mdr_updates(&guided).forward_with_tokens(with_prior(at_input.clone()), Some(&tok)).unwrap();
    let mut incoming = at_stage(0);
    for (l, stage) in out.stages.iter().enumerate() {
        let trace = stage.mdr.as_ref().unwrap();
        let incoming32: Vec<f32> = incoming.iter().map(|&v| v as f32).collect();
        let readout = to_vec(&stage.depth_readout);
        let confidence = to_vec(&stage.confidence_readout);
        let want = crate::test_support::aligned_prior_f64(&incoming32, &readout, &confidence, 0.8, (2.5, 6.5));
        let got = to_vec(&trace.mono_initial);
        for (p, (g, w)) in got.iter().zip(&want).enumerate() {
            assert!((*g as f64 - w).abs() < 1e-4 * w, "stage {l}, pixel {p}: D_0^mono {g}, by hand {w}");
        }
        if l < 3 {
            let [_, hl, wl] = stage.depth.dims();
            let mono = to_vec(trace.mono.last().unwrap());
            let ratio: Vec<f64> = mono.iter().zip(at_stage(l)).map(|(m, p)| f64::from(*m) / p).collect();
            incoming = upsample2x_f64(&ratio, hl, wl).into_iter().zip(at_stage(l + 1)).map(|(r, p)| r * p).collect();
        }
    }
    // Where MDR leaves D_mono as it came (D_0^mono the incoming prior, updates zero), the guided hand-over gives
    // every stage the prior itself at its pixels (ratio 1 carried up), detail and all; the bilinear one gives stage 4
    // an 8×8 map upsampled, nowhere near the prior's pixel noise.
    let unchanged = |upsampling| {
        let config = small_mdr().with_mono_init(MonoInit::Identity).with_mono_upsampling(upsampling);
        let model = without_mdr_updates(&row(Some(CostCrafterConfig::new()), Some(config)).init(&device).unwrap());
        let out = model.forward_with_tokens(with_prior(at_input.clone()), Some(&tok)).unwrap();
        let incoming: Vec<Vec<f32>> =
            out.stages.iter().map(|s| to_vec(&s.mdr.as_ref().unwrap().mono_initial)).collect();
        incoming
    };
    let largest_rel = |got: &[f32], want: &[f64]| {
        got.iter().zip(want).map(|(g, w)| (f64::from(*g) - w).abs() / w).fold(0f64, f64::max)
    };
    for (l, incoming) in unchanged(MonoUpsampling::PriorGuided).iter().enumerate() {
        assert!(largest_rel(incoming, &at_stage(l)) < 1e-5, "stage {l}: not the prior at its pixels");
    }
    let bilinear = unchanged(MonoUpsampling::Bilinear);
    assert!(largest_rel(&bilinear[3], &at_stage(3)) > 0.1, "bilinear: stage 4 would follow the prior's noise");
}

#[test]
fn training_mode_uses_the_trained_k() {
    let device = Device::flex().autodiff();
    let (h, w) = (64, 64);
    let s = scene(2, h, w, &device);
    let full = row(None, Some(small_mdr().with_iterations([2, 1, 1, 1]).with_test_iterations(Some([1; 4]))))
        .init(&device)
        .unwrap();
    let out = full.forward_with_tokens(s.input.clone(), Some(&tokens(h, w, 48, &device))).unwrap();
    assert_eq!(out.stages.iter().map(|s| s.mdr.as_ref().unwrap().mvs.len()).collect::<Vec<_>>(), vec![2, 1, 1, 1]);
    let valid = full.valid();
    let plain = device.clone().without_autodiff();
    let s = scene(2, h, w, &plain);
    let out = valid.forward_with_tokens(s.input, Some(&tokens(h, w, 48, &plain))).unwrap();
    assert!(out.stages.iter().all(|s| s.mdr.as_ref().unwrap().mvs.len() == 1));
}

/// CE on every stage's PV (target: the hypothesis nearest the GT) plus, with MDR, a decayed L1 on every D_k^mvs
/// (the shape of L_mut, paper §III-C) and an L1 on D_K^mono — a test loss only (the real ones are the trainer's).
fn loss(out: &CascadeOutput, depth: &[Tensor<3>]) -> Tensor<1> {
    let mut total: Option<Tensor<1>> = None;
    for (stage, gt) in out.stages.iter().zip(depth) {
        let target = (stage.hypotheses.clone() - gt.clone().unsqueeze_dim::<4>(1)).abs().argmin(1);
        let mut l = -log_softmax(stage.logits.clone(), 1).gather(1, target).mean();
        if let Some(trace) = &stage.mdr {
            let k = trace.mvs.len();
            for (i, d) in trace.mvs.iter().enumerate() {
                l = l + (d.clone() - gt.clone()).abs().mean().mul_scalar(0.9f64.powi((k - 1 - i) as i32) / k as f64);
            }
            l = l + (trace.mono.last().unwrap().clone() - gt.clone()).abs().mean();
        }
        total = Some(match total {
            Some(t) => t + l,
            None => l,
        });
    }
    total.unwrap()
}

/// Every trainable parameter of the network has a non-zero, finite gradient (the batch-norm running statistics
/// are no trainable parameters), Cost-Crafter's μ and MDR's α included.
fn assert_network_learns(model: &M2Depth, grads: &burn::tensor::Gradients, what: &str) {
    let census = crate::test_support::gradient_census(model, grads);
    let dead: Vec<_> = census
        .iter()
        .filter(|(p, _)| !p.ends_with("running_mean") && !p.ends_with("running_var"))
        .filter(|(_, g)| !matches!(g, Some(v) if *v > 0.0 && v.is_finite()))
        .map(|(p, g)| format!("{p} ({g:?})"))
        .collect();
    assert!(dead.is_empty(), "{what}: parameters without a usable gradient: {}", dead.join(", "));
    if let Some(cc) = &model.cost_crafter {
        assert_all_parameters_learn(cc, grads, &format!("{what}: Cost-Crafter"));
    }
}

/// How a Table V row supervises MDR's iterates (the row's `loss.mutual_form`).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Supervision {
    /// No MDR.
    None,
    /// "Mut off": an L1 on the final iterate D_K^mvs only (rows E, F).
    FinalIterate,
    /// L_mut: the decayed L1 on every iterate (rows G, H).
    Decayed,
}

/// Paper Table V's rows as `configs/ablation/table5-*.toml` define them, each on row A's FPE (rays only):
/// (row, MV, BM, MDR, supervision). H's network and MDR supervision are G's; it adds L_ord, a trainer loss.
fn table_v() -> [(&'static str, bool, bool, bool, Supervision); 8] {
    use Supervision::*;
    [
        ("A", false, false, false, None),
        ("B", true, false, false, None),
        ("C", false, true, false, None),
        ("D", true, true, false, None),
        ("E", false, false, true, FinalIterate),
        ("F", true, true, true, FinalIterate),
        ("G", true, true, true, Decayed),
        ("H", true, true, true, Decayed),
    ]
}

/// The ablation recipes, to check [`table_v`] against.
const ABLATION_RECIPES: [&str; 8] = [
    include_str!("../../../../configs/ablation/table5-A.toml"),
    include_str!("../../../../configs/ablation/table5-B.toml"),
    include_str!("../../../../configs/ablation/table5-C.toml"),
    include_str!("../../../../configs/ablation/table5-D.toml"),
    include_str!("../../../../configs/ablation/table5-E.toml"),
    include_str!("../../../../configs/ablation/table5-F.toml"),
    include_str!("../../../../configs/ablation/table5-G.toml"),
    include_str!("../../../../configs/ablation/table5-H.toml"),
];

/// Row A's network plus the row's Cost-Crafter halves and MDR.
fn table_v_config(mv: bool, bm: bool, mdr: bool) -> M2DepthConfig {
    let cost_crafter = (mv || bm).then(|| CostCrafterConfig::new().with_mono_volume(mv).with_bin_attention(bm));
    row_a().with_cost_crafter(cost_crafter).with_mdr(mdr.then(small_mdr))
}

/// CE on the PV of the stages in `stages` plus, with MDR, their iterates' L1 as `supervision` says and an L1 on
/// D_K^mono (a test loss).
fn row_loss(out: &CascadeOutput, depth: &[Tensor<3>], supervision: Supervision, stages: usize) -> Tensor<1> {
    let mut total: Option<Tensor<1>> = None;
    for (stage, gt) in out.stages.iter().zip(depth).take(stages) {
        let target = (stage.hypotheses.clone() - gt.clone().unsqueeze_dim::<4>(1)).abs().argmin(1);
        let mut l = -log_softmax(stage.logits.clone(), 1).gather(1, target).mean();
        if let Some(trace) = &stage.mdr {
            let k = trace.mvs.len();
            let l1 = |d: &Tensor<3>| (d.clone() - gt.clone()).abs().mean();
            match supervision {
                Supervision::None => unreachable!("a row with MDR supervises it"),
                Supervision::FinalIterate => l = l + l1(trace.mvs.last().unwrap()),
                Supervision::Decayed => {
                    for (i, d) in trace.mvs.iter().enumerate() {
                        l = l + l1(d).mul_scalar(0.9f64.powi((k - 1 - i) as i32) / k as f64);
                    }
                }
            }
            l = l + l1(trace.mono.last().unwrap());
        }
        total = Some(match total {
            Some(t) => t + l,
            None => l,
        });
    }
    total.unwrap()
}

/// The model with every float parameter under one of `prefixes` moved by `step` × its gradient in `grads`.
fn moved_along(model: &M2Depth, grads: &[(String, Option<Vec<f32>>)], prefixes: &[String], step: f32) -> M2Depth {
    struct Move<'a> {
        grads: std::collections::HashMap<&'a str, &'a Vec<f32>>,
        prefixes: &'a [String],
        step: f32,
        path: Vec<String>,
    }
    impl burn::module::ModuleMapper for Move<'_> {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn map_float<const D: usize>(
            &mut self,
            param: burn::module::Param<Tensor<D>>,
        ) -> burn::module::Param<Tensor<D>> {
            let path = self.path.join(".");
            let Some(g) = self.grads.get(path.as_str()).filter(|_| self.prefixes.iter().any(|p| path.starts_with(p)))
            else {
                return param;
            };
            let (g, step) = (*g, self.step);
            param.map(|v| {
                let shape = v.dims();
                let moved: Vec<f32> = to_vec(&v).iter().zip(g).map(|(x, d)| x + step * d).collect();
                Tensor::from_data(TensorData::new(moved, shape), &v.device())
            })
        }
    }
    let grads = grads.iter().filter_map(|(p, g)| g.as_ref().map(|g| (p.as_str(), g))).collect();
    model.clone().map(&mut Move { grads, prefixes, step, path: Vec::new() })
}

/// The loss's central difference along the gradient of the parameters under `prefixes` against the gradient's
/// squared norm: (L(θ + t·g) − L(θ − t·g))/2t = |g|² up to O(t²) when the gradient is the loss's derivative. A
/// missing or extra path, a wrong backward, a gradient scaled or given to the wrong parameter breaks it.
fn assert_gradient_is_the_derivative(
    model: &M2Depth,
    loss: &dyn Fn(&M2Depth) -> Tensor<1>,
    prefixes: &[String],
    what: &str,
) {
    let grads = crate::test_support::summed_gradients(model, &[loss(model).backward()]);
    let squared: f64 = grads
        .iter()
        .filter(|(p, _)| prefixes.iter().any(|q| p.starts_with(q)))
        .filter_map(|(_, g)| g.as_ref())
        .flat_map(|g| g.iter().map(|v| (*v as f64).powi(2)))
        .sum();
    assert!(squared > 0.0, "{what}: no gradient under {prefixes:?}");
    // A step of norm 0.0025 in parameter space. The central difference's error is O(t²): at norm 0.02 it was
    // 1–25 % depending on the init, which the seed does not fix (burn's RNG is one per process, and the tests
    // running beside this one draw from it between the seed and the init). At 0.0025 it is 64 times smaller
    // (≤ 1.2 % measured in every row), and the loss's rounding is still ≤ 10⁻³ of the difference.
    let step = (0.0025 / squared.sqrt()) as f32;
    let value = |m: &M2Depth| loss(m).into_scalar::<f32>() as f64;
    let (up, down) =
        (value(&moved_along(model, &grads, prefixes, step)), value(&moved_along(model, &grads, prefixes, -step)));
    let slope = (up - down) / (2.0 * step as f64);
    // 5 %: a detached path or a missing term (the breaks this test was checked with) is ≥ 20 % off.
    assert!(
        (slope - squared).abs() < 0.05 * squared,
        "{what}: along the gradient of {prefixes:?} the loss changes at {slope}, the gradient says {squared}"
    );
}

#[test]
fn every_parameter_learns_under_every_ablation_row() {
    let flex = Device::flex().autodiff();
    let s = scene(2, 64, 64, &flex);
    let tok = tokens(64, 64, 48, &flex);
    for ((name, mv, bm, mdr, supervision), recipe) in table_v().into_iter().zip(ABLATION_RECIPES) {
        // The rows are the recipes' rows.
        let has = |line: &str| recipe.lines().any(|l| l.trim() == line);
        assert!(recipe.starts_with(&format!("# Paper Table V, model {name}:")), "row {name}: another recipe");
        assert!(!has("[model.fpe]"), "row {name}: the full model's FPE (configs/dtu.toml's), not one of its own");
        assert_eq!(has("mdr = true"), mdr, "row {name}: MDR");
        assert_eq!(has("cost_crafter = false"), !(mv || bm), "row {name}: Cost-Crafter");
        if mv || bm {
            assert_eq!(has("mono_volume = true"), mv, "row {name}: MV");
            assert_eq!(has("bin_attention = true"), bm, "row {name}: BM");
        }
        let form = if supervision == Supervision::Decayed { "decayed" } else { "final_iterate" };
        assert!(has(&format!("mutual_form = \"{form}\"")), "row {name}: the MDR supervision");

        // The network has exactly the row's parts.
        let model = table_v_config(mv, bm, mdr).init(&flex).unwrap();
        let cc = model.cost_crafter.as_ref();
        assert_eq!(cc.is_some(), mv || bm, "row {name}");
        assert_eq!(cc.is_some_and(|c| c.mono_projection.is_some() && c.fusion.is_some()), mv, "row {name}: MV");
        assert_eq!(cc.is_some_and(|c| c.bin_attention.is_some()), bm, "row {name}: BM");
        assert_eq!(model.stages[0].regularizer.head.is_some(), !(mv || bm), "row {name}: stage 1's head");
        assert!(model.stages.iter().all(|st| st.mdr.is_some() == mdr), "row {name}: MDR at every stage");
        assert_eq!(model.fpe.as_ref().map(|f| f.depth), Some(FpeDepth::Frustum), "row {name}: the frustum's FPE");

        // Every trainable parameter gets a usable gradient from the row's loss …
        let out = model.forward_with_tokens(s.input.clone(), Some(&tok)).unwrap();
        assert_network_learns(&model, &row_loss(&out, &s.depth, supervision, 4).backward(), &format!("row {name}"));

        // … and it is the loss's derivative: central differences along the gradient of the last stage (its
        // regulariser and MDR) and of Cost-Crafter (on stage 1's loss, which the later stages' detached hypotheses
        // do not enter), on the same row made differentiable end to end (expectation read-out, MDR iterates
        // attached, D_0^mono the prior itself rather than the detached fit).
        let mut smooth = table_v_config(mv, bm, mdr);
        smooth.cascade.readout = crate::cost_volume::DepthReadout::Expectation;
        smooth.mdr = smooth.mdr.map(|m| m.with_detach_iterates(false).with_mono_init(MonoInit::Identity));
        // Seeded, so that a run alone checks the same init each time; beside other tests the shared RNG can still
        // move it (gradients from 2.5 to 276 were seen unseeded), which the check's small step allows for.
        flex.seed(17);
        let smooth = smooth.init(&flex).unwrap();
        let run = |m: &M2Depth| m.forward_with_tokens(s.input.clone(), Some(&tok)).unwrap();
        let all = |m: &M2Depth| row_loss(&run(m), &s.depth, supervision, 4);
        let mut last = vec!["stages.3.regularizer".to_string()];
        if mdr {
            last.push("stages.3.mdr".to_string());
        }
        assert_gradient_is_the_derivative(&smooth, &all, &last, &format!("row {name}"));
        if mv || bm {
            let first = |m: &M2Depth| row_loss(&run(m), &s.depth, supervision, 1);
            assert_gradient_is_the_derivative(&smooth, &first, &["cost_crafter".to_string()], &format!("row {name}"));
        }
    }
}

#[test]
fn the_full_network_learns_on_the_second_device_too() {
    let cc = CostCrafterConfig::new;
    let ndarray = crate::test_support::ndarray().autodiff();
    let s = scene(2, 64, 64, &ndarray);
    // (K ≥ 2 at every stage: with K = 1 the updated confidence C_1, hence α and g_ψ, reaches no output.)
    let model = row(Some(cc()), Some(small_mdr())).init(&ndarray).unwrap();
    let out = model.forward_with_tokens(s.input.clone(), Some(&tokens(64, 64, 48, &ndarray))).unwrap();
    assert_network_learns(&model, &loss(&out, &s.depth).backward(), "row H on ndarray");
}

#[test]
fn cost_crafter_on_the_raw_volume_replaces_the_whole_stage_1_regulariser() {
    let device = Device::flex().autodiff();
    let (h, w) = (64, 64);
    let s = scene(2, h, w, &device);
    let raw = CostCrafterConfig::new()
        .with_multi_view_volume(MultiViewVolume::Raw)
        .with_stage1_regularizer(false)
        .with_bin_spacing(BinSpacing::InverseDepth);
    let model = row(Some(raw.clone()), None).init(&device).unwrap();
    let stage1 = &model.stages[0].regularizer;
    assert!(stage1.trunk.is_none() && stage1.head.is_none());
    assert!(model.stages[1..].iter().all(|s| s.regularizer.trunk.is_some() && s.regularizer.head.is_some()));
    let out = model.forward_with_tokens(s.input.clone(), Some(&tokens(h, w, 48, &device))).unwrap();
    let first = &out.stages[0];
    assert_eq!(max_abs_diff(&first.cost_volume_reg, &first.cost_volume_raw), 0.0, "CV_reg is CV_raw");
    let prior = s.input.mono_prior.clone().unwrap().reshape([1, h / 8, w / 8]);
    let expect =
        model.cost_crafter.as_ref().unwrap().forward(first.cost_volume_raw.clone(), first.hypotheses.clone(), prior);
    assert_eq!(max_abs_diff(&first.logits, &expect), 0.0);
    assert_network_learns(&model, &loss(&out, &s.depth).backward(), "Cost-Crafter on CV_raw");
    // CV_raw has G_1 channels: a Cost-Crafter of another width is refused, naming the field.
    let err = row(Some(raw.with_channels(4)), None).validate().unwrap_err();
    assert!(err.to_string().starts_with("M2DepthConfig.cost_crafter.channels"), "{err}");
}

#[test]
fn cost_crafter_on_the_raw_volume_with_the_stage_1_regulariser_regularises_its_refined_volume() {
    let (h, w) = (64, 64);
    let raw = CostCrafterConfig::new().with_multi_view_volume(MultiViewVolume::Raw);
    assert!(raw.stage1_regularizer, "the default keeps the stage-1 regulariser");
    let device = Device::flex();
    let s = scene(2, h, w, &device);
    let tok = tokens(h, w, 48, &device);
    let model = row(Some(raw.clone()), None).init(&device).unwrap();
    let stage1 = &model.stages[0].regularizer;
    assert!(stage1.trunk.is_some() && stage1.head.is_none());
    let out = model.forward_with_tokens(s.input.clone(), Some(&tok)).unwrap();
    let first = &out.stages[0];
    let prior = s.input.mono_prior.clone().unwrap().reshape([1, h / 8, w / 8]);
    let cc = model.cost_crafter.as_ref().unwrap();
    // CV_raw → Cost-Crafter's refined volume → the stage-1 trunk (CV_reg) → Cost-Crafter's head.
    let refined = cc.refine(first.cost_volume_raw.clone(), first.hypotheses.clone(), prior);
    let regularised = stage1.regularize(refined.clone());
    assert_eq!(max_abs_diff(&first.cost_volume_reg, &regularised), 0.0);
    assert_eq!(max_abs_diff(&first.logits, &cc.head(regularised)), 0.0);
    // Flipping the switch on the same weights (no trunk: the head on the refined volume) changes the logits.
    let mut without = model.clone();
    without.stages[0].regularizer.trunk = None;
    without.cost_crafter.as_mut().unwrap().regularizer_after = false;
    let out_without = without.forward_with_tokens(s.input.clone(), Some(&tok)).unwrap();
    assert_eq!(max_abs_diff(&out_without.stages[0].logits, &cc.head(refined)), 0.0);
    assert!(max_abs_diff(&out_without.stages[0].logits, &first.logits) > 1e-4);
    // The trunk, between Cost-Crafter and its head, learns.
    let ad = Device::flex().autodiff();
    let s = scene(2, h, w, &ad);
    let model = row(Some(raw), None).init(&ad).unwrap();
    let out = model.forward_with_tokens(s.input.clone(), Some(&tokens(h, w, 48, &ad))).unwrap();
    assert_network_learns(&model, &loss(&out, &s.depth).backward(), "Cost-Crafter on CV_raw, then the trunk");
}

/// The wgpu device when this machine has an adapter (a GPU, or a software Vulkan driver such as lavapipe);
/// `None` with a visible message otherwise, so the suite still runs where there is none, except under
/// `M2DEPTH_REQUIRE_TOOLS=1` (`.ci/run` installs lavapipe), where a missing adapter fails the test.
fn wgpu_device(test: &str) -> Option<Device> {
    let probe = std::panic::catch_unwind(|| {
        let device = Device::wgpu(burn::tensor::DeviceKind::DefaultDevice);
        let one = Tensor::<1>::ones([1], &device).sum().into_scalar::<f32>();
        (one == 1.0).then_some(device)
    });
    match probe {
        Ok(Some(device)) => Some(device),
        _ => {
            common::test_tools::skip_or_fail(
                common::test_tools::Tool::WgpuAdapter,
                test,
                "no wgpu adapter on this machine",
            );
            None
        }
    }
}

#[test]
fn the_full_network_gives_the_same_outputs_and_learns_on_wgpu() {
    let test = "cascade::contributions_tests::the_full_network_gives_the_same_outputs_and_learns_on_wgpu";
    let Some(wgpu) = wgpu_device(test) else { return };
    let flex = Device::flex();
    let (h, w) = (64, 64);
    // The expectation read-out: argmax would flip wherever two hypotheses of the untrained network tie to within
    // rounding, and the later stages would then sample other hypotheses.
    let mut config = row(Some(CostCrafterConfig::new()), Some(small_mdr()));
    config.cascade.readout = crate::cost_volume::DepthReadout::Expectation;
    let model = config.init(&flex).unwrap();
    let on_flex = model.forward_with_tokens(scene(3, h, w, &flex).input, Some(&tokens(h, w, 48, &flex))).unwrap();
    let moved = model.clone().to_device(&wgpu);
    let on_wgpu = moved.forward_with_tokens(scene(3, h, w, &wgpu).input, Some(&tokens(h, w, 48, &wgpu))).unwrap();
    for (l, (a, b)) in on_flex.stages.iter().zip(&on_wgpu.stages).enumerate() {
        let pv = max_abs_diff(&a.probability_volume, &b.probability_volume.clone().to_device(&flex));
        assert!(pv < 1e-3, "stage {l}: probability volumes differ by {pv} between flex and wgpu");
        let depth = max_abs_diff(&a.depth, &b.depth.clone().to_device(&flex));
        assert!(depth < 1e-3, "stage {l}: depths differ by {depth} between flex and wgpu (depth range 2.5..6.5)");
    }
    let depth = max_abs_diff(&on_flex.depth, &on_wgpu.depth.clone().to_device(&flex));
    assert!(depth < 1e-3, "final depth differs by {depth} between flex and wgpu");

    // Training on wgpu: every bilinear resize has its backward there too, and every parameter gets a gradient.
    let wgpu = wgpu.autodiff();
    let model = row(Some(CostCrafterConfig::new()), Some(small_mdr())).init(&wgpu).unwrap();
    let s = scene(2, h, w, &wgpu);
    let out = model.forward_with_tokens(s.input.clone(), Some(&tokens(h, w, 48, &wgpu))).unwrap();
    assert_network_learns(&model, &loss(&out, &s.depth).backward(), "row H on wgpu");
}

#[test]
fn gradient_checkpointing_gives_the_same_gradients() {
    // The trainer's `run.gradient_checkpointing` recomputes activations in the backward pass: the network must
    // come out with the same gradient for every parameter.
    let plain = Device::flex().autodiff();
    let checkpointed = Device::flex().autodiff().gradient_checkpointing();
    assert_eq!(
        checkpointed.gradient_checkpointing_strategy(),
        Some(burn::tensor::GradientCheckpointingStrategy::Balanced)
    );
    // One set of weights for both, through a file: a device's autodiff tensors keep its strategy, so the weights
    // are loaded onto each device rather than moved.
    let config = row(Some(CostCrafterConfig::new()), Some(small_mdr()));
    let file = std::env::temp_dir().join(format!("m2depth-ckpt-test-{}.bpk", std::process::id()));
    config.init(&Device::flex()).unwrap().save_file(&file).unwrap();
    let gradients = |device: &Device| {
        let model = config.init(device).unwrap().try_load_file(&file).unwrap();
        let s = scene(2, 64, 64, device);
        let out = model.forward_with_tokens(s.input.clone(), Some(&tokens(64, 64, 48, device))).unwrap();
        crate::test_support::summed_gradients(&model, &[loss(&out, &s.depth).backward()])
    };
    let (a, b) = (gradients(&plain), gradients(&checkpointed));
    let _ = std::fs::remove_file(&file);
    assert_eq!(a.len(), b.len());
    // Every element of every parameter's gradient, not a summary: a recomputation that drops or doubles a
    // contribution to some elements (a wrong cut, a reused activation) moves those elements only.
    let (mut compared, mut bad) = (0, Vec::new());
    for ((path, ga), (path_b, gb)) in a.iter().zip(&b) {
        assert_eq!(path, path_b);
        let (Some(ga), Some(gb)) = (ga, gb) else {
            assert_eq!(ga.is_some(), gb.is_some(), "{path}: a gradient on one side only");
            continue;
        };
        assert_eq!(ga.len(), gb.len(), "{path}");
        let scale = ga.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-6);
        for (i, (x, y)) in ga.iter().zip(gb).enumerate() {
            if (x - y).abs() > 1e-4 * scale + 1e-7 {
                bad.push(format!("{path}[{i}]: {x} without, {y} with checkpointing (largest |gradient| {scale})"));
            }
        }
        compared += ga.len();
    }
    assert!(
        bad.is_empty(),
        "{} gradient elements differ: {}",
        bad.len(),
        bad.iter().take(10).cloned().collect::<Vec<_>>().join("; ")
    );
    assert!(compared > 10_000, "only {compared} gradient elements compared");
}

#[test]
fn recomputing_mdr_gives_every_gradient_of_one_backward_pass() {
    // `M2Depth::forward_recomputing` + `Tape::backward` (the trainer's `run.mdr_recompute`) against one plain
    // `backward()`: every element of every parameter's gradient, with MDR's iterates detached (the default)
    // and attached, on both CPU devices. The expectation read-out keeps rounding from flipping an argmax.
    for device in crate::test_support::devices() {
        let device = device.autodiff();
        for detach in [true, false] {
            let mut config = row(Some(CostCrafterConfig::new()), Some(small_mdr().with_detach_iterates(detach)));
            config.cascade.readout = crate::cost_volume::DepthReadout::Expectation;
            let model = config.init(&device).unwrap();
            let s = scene(2, 64, 64, &device);
            let tok = tokens(64, 64, 48, &device);
            // burn's kernels on both sides (the host convolution of the trained layers and the untracked pass's
            // lowering sum in their own order; kernels::flex_autodiff's tests compare those with burn's).
            let plain = [kernels::without_host_kernels(|| {
                let out = model.forward_with_tokens(s.input.clone(), Some(&tok)).unwrap();
                loss(&out, &s.depth).backward()
            })];
            let mut passes = Vec::new();
            kernels::without_host_kernels(|| {
                let mut tape = Tape::new();
                let out = model.cascade_validated(s.input.clone(), Some(&tok), Some(&mut tape)).unwrap();
                tape.backward(loss(&out, &s.depth), &mut |g| passes.push(g));
            });
            // The loss, five kept segments (features, four stages), and per stage K = 2 iterations + the setup.
            assert_eq!(passes.len(), 1 + 5 + 4 * 3, "backward passes");
            let want = crate::test_support::summed_gradients(&model, &plain);
            let got = crate::test_support::summed_gradients(&model, &passes);
            assert_eq!(want.len(), got.len());
            let mut compared = 0;
            let mut bad = Vec::new();
            for ((path, w), (_, g)) in want.iter().zip(&got) {
                let (Some(w), Some(g)) = (w, g) else {
                    assert_eq!(w.is_some(), g.is_some(), "{path} (detach {detach}): a gradient on one side only");
                    continue;
                };
                let scale = w.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-6);
                let worst = w.iter().zip(g).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
                // The absolute floor: rayon's reductions split by the threads that happen to be free, so sums of
                // tiny gradients (≈ 1e-6) differ by ~1e-7 between two runs of the same pass under load.
                if worst > 1e-4 * scale + 5e-7 {
                    bad.push(format!("{path}: differs by {worst}, largest |gradient| {scale}"));
                }
                compared += 1;
            }
            assert!(bad.is_empty(), "detach {detach}: {}", bad.join("; "));
            assert!(compared > 50, "only {compared} parameters compared");
        }
    }
}

/// Every tensor of a cascade output, by name, for comparisons across runs.
fn output_tensors(out: &CascadeOutput) -> Vec<(String, Vec<f32>)> {
    let mut all = vec![("depth".to_string(), to_vec(&out.depth)), ("confidence".to_string(), to_vec(&out.confidence))];
    for (l, s) in out.stages.iter().enumerate() {
        let mut add = |name: &str, v: Vec<f32>| all.push((format!("stage {}: {name}", l + 1), v));
        add("cost_volume_raw", to_vec(&s.cost_volume_raw));
        add("cost_volume_reg", to_vec(&s.cost_volume_reg));
        add("logits", to_vec(&s.logits));
        add("depth", to_vec(&s.depth));
        add("confidence", to_vec(&s.confidence));
        if let Some(mono) = &s.mono {
            add("mono", to_vec(mono));
        }
    }
    all
}

/// Names of the elements of `want` and `got` that differ by more than `rel` of the tensor's largest value (plus
/// `floor`).
fn differing_tensors(want: &[(String, Vec<f32>)], got: &[(String, Vec<f32>)], rel: f32, floor: f32) -> Vec<String> {
    assert_eq!(want.len(), got.len());
    let mut bad = Vec::new();
    for ((name, w), (name_g, g)) in want.iter().zip(got) {
        assert_eq!((name, w.len()), (name_g, g.len()));
        let scale = w.iter().fold(0f32, |m, v| m.max(v.abs()));
        let worst = w.iter().zip(g).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        if worst > rel * scale + floor {
            bad.push(format!("{name}: differs by {worst} (largest |value| {scale})"));
        }
    }
    bad
}

#[test]
fn the_whole_network_gives_the_same_outputs_and_gradients_with_host_kernels_on_and_off() {
    use kernels::{Kernel, host_runs, without_host_kernels};
    let mut config = row(Some(CostCrafterConfig::new()), Some(small_mdr()));
    // The expectation read-out: rounding cannot flip an argmax between the two runs.
    config.cascade.readout = crate::cost_volume::DepthReadout::Expectation;
    let runs = || -> Vec<u64> {
        [
            Kernel::Convolution,
            Kernel::TransposedConvolution,
            Kernel::LoweredConvolution,
            Kernel::Resize,
            Kernel::TrackedResize,
            Kernel::Attention,
            Kernel::Activation,
            Kernel::CostVolume,
            Kernel::GruGates,
            Kernel::LeakyRelu,
            Kernel::TrackedGru,
        ]
        .map(host_runs)
        .to_vec()
    };
    let delta = |before: &[u64], after: &[u64]| -> Vec<u64> { after.iter().zip(before).map(|(a, b)| a - b).collect() };

    // Inference on flex: the DFM (attention, GELU), FPN, cost volumes, Cost-Crafter and MDR.
    // Seeded (both parts): unseeded, 1 draw in 25 put a strided layer of stage 2's regulariser, on maps of 2×2
    // pixels whose batch statistics amplify rounding, past the gradient bound below (0.56 % against 0.2 %), while
    // each host op's gradients equal burn's on those very shapes (`kernels` tests).
    let device = Device::flex();
    device.seed(3);
    let model = config.init(&device).unwrap();
    let s = scene(3, 64, 64, &device);
    let before = runs();
    let with_host = output_tensors(&model.forward(s.input.clone()).unwrap());
    let on = delta(&before, &runs());
    let without = without_host_kernels(|| output_tensors(&model.forward(s.input.clone()).unwrap()));
    let off = delta(&before, &runs());
    // Every untracked host kernel ran (the tracked ones are for training below); none with the switch off.
    for (i, name) in
        // On flex every convolution takes the op of `flex_autodiff` (the copying lowering is ndarray's).
        [
            "convolution",
            "transposed convolution",
            "",
            "resize",
            "",
            "attention",
            "activation",
            "cost volume",
            "GRU gates",
            "leaky ReLU",
        ]
        .iter()
        .enumerate()
    {
        if !name.is_empty() {
            assert!(on[i] > 0, "inference: the host {name} did not run ({on:?})");
        }
    }
    assert_eq!(on, off, "no host kernel runs with the switch off");
    let bad = differing_tensors(&without, &with_host, 1e-3, 1e-5);
    assert!(bad.is_empty(), "inference, host kernels on vs off: {}", bad.join("; "));

    // One training step on flex's autodiff device: every output and every parameter's gradient. The host kernels sum
    // in their own order, and this random network amplifies rounding: its gradients move by 5e-5 to 2.5 % (relative
    // L2, by draw) when the images move by 1e-6. So the gradients with host kernels on must differ from burn's by no
    // more than a 1e-6 perturbation of the input moves burn's own (×20, + 1e-3). That catches a backward pass off by
    // 10 % only on draws that amplify little (on this test's usual draw, every convolution's weight gradient scaled by
    // 0.9 passes); each host op's own tests (`kernels`, `mdr::conv_gru`) compare its gradients with burn's on their
    // own and are the sharp check. The rounding can also set off a step of its own (which pixels MDR's fit takes, an
    // anchor) that the perturbation does not: 1 draw in 12 failed the bound that way (seeds 0–11 measured), while each
    // host op's gradients equal burn's (`kernels` tests). So a draw may fail, three in a row may not (the seed does
    // not fix a draw: the tests beside this one draw from the same RNG).
    let device = device.autodiff();
    let draw = |seed: u64| -> Result<(), String> {
        device.seed(seed);
        let model = config.init(&device).unwrap();
        let s = scene(3, 64, 64, &device);
        let step = |input: CascadeInput| {
            let out = model.forward(input).unwrap();
            let grads = loss(&out, &s.depth).backward();
            (output_tensors(&out), crate::test_support::summed_gradients(&model, &[grads]))
        };
        let before = runs();
        let (outputs_on, grads_on) = step(s.input.clone());
        let on = delta(&before, &runs());
        assert!(
            on[0] > 0 && on[1] > 0 && on[4] > 0 && on[10] > 0,
            "training: the tracked convolution, transposed convolution, resize and GRU ops ran ({on:?})"
        );
        let (outputs_off, grads_off) = without_host_kernels(|| step(s.input.clone()));
        let mut perturbed = s.input.clone();
        perturbed.images = perturbed.images.mul_scalar(1.0 + 1e-6);
        let (_, grads_perturbed) = without_host_kernels(|| step(perturbed));
        assert_eq!(delta(&before, &runs()), on, "no host kernel runs with the switch off");
        let bad = differing_tensors(&outputs_off, &outputs_on, 1e-3, 1e-5);
        if !bad.is_empty() {
            return Err(format!("training outputs, host kernels on vs off: {}", bad.join("; ")));
        }
        let named = |g: Vec<(String, Option<Vec<f32>>)>| -> Vec<(String, Vec<f32>)> {
            g.into_iter().filter_map(|(name, v)| v.map(|v| (name, v))).collect()
        };
        let (grads_on, grads_off, grads_perturbed) = (named(grads_on), named(grads_off), named(grads_perturbed));
        assert!(grads_on.len() > 50, "only {} parameters with a gradient", grads_on.len());
        let norm = |v: &[f32]| v.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt();
        // The largest relative L2 difference over the parameters, and where (gradients of ~0, such as a bias
        // before a batch norm, are rounding alone: left out).
        let largest = |a: &[(String, Vec<f32>)], b: &[(String, Vec<f32>)]| -> (f64, String) {
            a.iter()
                .zip(b)
                .filter(|(w, _)| norm(&w.1) > 1e-4)
                .map(|((name, w), (_, g))| {
                    let diff: Vec<f32> = w.iter().zip(g).map(|(x, y)| x - y).collect();
                    (norm(&diff) / norm(w), name.clone())
                })
                .fold((0.0, String::new()), |m, r| if r.0 > m.0 { r } else { m })
        };
        let (host, at) = largest(&grads_off, &grads_on);
        let (sensitivity, _) = largest(&grads_off, &grads_perturbed);
        if host > 1e-3 + 20.0 * sensitivity {
            return Err(format!(
                "gradients, host kernels on vs off: {at} differs by {host} (relative L2); a 1e-6 input \
                 perturbation moves burn's by {sensitivity}"
            ));
        }
        Ok(())
    };
    let mut failed = Vec::new();
    for seed in [3, 4, 5] {
        match draw(seed) {
            Ok(()) => return,
            Err(why) => failed.push(format!("draw {}: {why}", failed.len() + 1)),
        }
    }
    panic!("three draws in a row: {}", failed.join("\n"));
}

/// The reads of `f` per reason of [`kernels::readback::Readback`] (ALL's order).
fn reads_of<R>(f: impl FnOnce() -> R) -> (R, Vec<u64>) {
    use kernels::readback::{Readback, readbacks};
    let before = Readback::ALL.map(readbacks);
    let r = f();
    (r, Readback::ALL.map(readbacks).iter().zip(before).map(|(a, b)| a - b).collect())
}

#[test]
fn a_pass_reads_the_device_only_for_its_listed_inputs() {
    // On a GPU each read copies across the bus and waits for everything queued before it, so the network reads
    // its inputs once each before the first kernel — the depth ranges, the cameras, the precomputed prior (to
    // refuse a non-positive depth) — and inside the stages only MDR's least-squares initialisation, which ranks the
    // confidence with burn's sort (a host sort on every backend), once per stage. Nothing in the backward pass.
    // Order: depth range, cameras, prior check, prior from the DFM, confidence rank, depth median.
    let config = row(Some(CostCrafterConfig::new()), Some(small_mdr()));
    for device in crate::test_support::devices() {
        let model = config.init(&device).unwrap();
        let s = scene(3, 64, 64, &device);
        let (out, reads) = reads_of(|| model.forward(s.input.clone()).unwrap());
        assert_eq!(reads, vec![1, 1, 1, 0, 4, 0], "inference on {device:?}: the listed reads, once each");
        drop(out);
        // Without a precomputed prior the DFM's relative depth and both ranges are read once, together.
        let mut input = s.input.clone();
        input.mono_prior = None;
        let (_, reads) = reads_of(|| model.forward(input).unwrap());
        assert_eq!(reads, vec![1, 1, 0, 1, 4, 0], "inference from the DFM's prior on {device:?}");
    }
    let device = Device::flex().autodiff();
    let model = config.init(&device).unwrap();
    let s = scene(3, 64, 64, &device);
    let (out, forward) = reads_of(|| model.forward(s.input.clone()).unwrap());
    let (_, backward) = reads_of(|| loss(&out, &s.depth).backward());
    assert_eq!(forward, vec![1, 1, 1, 0, 4, 0], "a training step's forward: the same reads");
    assert_eq!(backward, vec![0; 6], "the backward pass reads nothing");
}

#[test]
fn the_network_reads_tensors_back_only_through_the_readback_module() {
    // The count above holds only if nothing reads around it: no `.into_data()`, `.to_data()`, `.into_scalar`,
    // a tensor's `.sort(` (burn's sort reads to the host) or `.one_hot(` (its range check reads twice) in the
    // network's code outside its tests (the host kernels' own copies are in `kernels`). Found by counting burn's
    // reads on wgpu (docs/BENCHMARKS.md, issue 30).
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut offenders = Vec::new();
    let mut stack = vec![root.clone()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            if path.is_dir() {
                stack.push(path);
            } else if name.ends_with(".rs")
                && !name.ends_with("tests.rs")
                && !matches!(name.as_str(), "test_support.rs" | "reference.rs")
            {
                let text = std::fs::read_to_string(&path).unwrap();
                // A file's own tests come after its `#[cfg(test)]` module.
                let code = text.split("\n#[cfg(test)]\nmod tests").next().unwrap();
                for (i, line) in code.lines().enumerate() {
                    let line = line.trim_start();
                    // A tensor's sort takes its dimension; `Vec::sort()` takes none.
                    let tensor_sort = line.replace(".sort()", "").contains(".sort(")
                        || [".argsort(", ".sort_with_indices(", ".sort_descending"].iter().any(|p| line.contains(p));
                    // burn's `one_hot` checks its indices' range with two reads.
                    let checked = line.contains(".one_hot(");
                    let read = [".into_data()", ".to_data()", ".into_scalar"].iter().any(|p| line.contains(p));
                    if !line.starts_with("//") && (read || tensor_sort || checked) {
                        offenders.push(format!("{}:{}: {line}", path.strip_prefix(&root).unwrap().display(), i + 1));
                    }
                }
            }
        }
    }
    assert!(offenders.is_empty(), "tensor reads outside kernels::readback:\n{}", offenders.join("\n"));
}
