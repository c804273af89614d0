//! The total loss against hand-computed terms.

use super::*;
use burn::tensor::{Device, TensorData};
use model::MdrTrace;
use model::cost_volume::DepthReadout;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::test_support::devices;

fn t3(v: Vec<f32>, device: &Device) -> Tensor<3> {
    let n = v.len();
    Tensor::from_data(TensorData::new(v, [1, 1, n]), device)
}

/// A two-pixel stage with hypotheses (10, 20, 40) and uniform logits: CE = ln 3 at each valid pixel.
fn stage(depth: Vec<f32>, mdr: Option<Vec<Vec<f32>>>, device: &Device) -> StageOutput {
    let hyp: Vec<f32> = [10.0f32, 20.0, 40.0].iter().flat_map(|d| [*d, *d]).collect();
    let hypotheses = Tensor::<4>::from_data(TensorData::new(hyp, [1, 3, 1, 2]), device);
    let logits = Tensor::<4>::zeros([1, 3, 1, 2], device);
    let depth = t3(depth, device);
    let mdr = mdr.map(|its| MdrTrace {
        mvs: its.iter().map(|v| t3(v.clone(), device)).collect(),
        mono: its.iter().map(|v| t3(v.iter().map(|x| x + 1.0).collect(), device)).collect(),
        confidence: its.iter().map(|_| t3(vec![0.5, 0.5], device)).collect(),
        mono_initial: t3(vec![0.0, 0.0], device),
    });
    StageOutput {
        hypotheses,
        cost_volume_raw: Tensor::zeros([1, 1, 3, 1, 2], device),
        cost_volume_reg: Tensor::zeros([1, 1, 3, 1, 2], device),
        probability_volume: Tensor::full([1, 3, 1, 2], 1.0 / 3.0, device),
        logits,
        depth_readout: depth.clone(),
        confidence_readout: t3(vec![1.0 / 3.0; 2], device),
        mdr,
        depth,
        confidence: t3(vec![0.5, 0.5], device),
        mono: None,
    }
}

fn output(stages: Vec<StageOutput>) -> CascadeOutput {
    let last = stages.last().unwrap();
    CascadeOutput { depth: last.depth.clone(), confidence: last.confidence.clone(), mono_prior: None, stages }
}

#[test]
fn total_combines_hand_computed_terms() {
    for device in devices() {
        // GT (15, 30), both valid. Stage 1 with MDR iterates (13, 30) → L1 1, then (15, 34) → L1 2; r = 0.9, K = 2:
        // L_mut = (0.9·1 + 2)/2 = 1.45; the final depth (15, 34) is ordered as the GT: L_ord = 0.
        // L_mono: iterates +1: (14, 31) → 1, (16, 35) → 3: (0.9·1 + 3)/2 = 1.95.
        // Stage 2 without MDR, depth (31, 14) against GT (15, 30): L_mut = L1 = 16; order reversed.
        let gt = vec![t3(vec![15.0, 30.0], &device), t3(vec![15.0, 30.0], &device)];
        let mask = vec![t3(vec![1.0, 1.0], &device), t3(vec![1.0, 1.0], &device)];
        let out = output(vec![
            stage(vec![15.0, 34.0], Some(vec![vec![13.0, 30.0], vec![15.0, 34.0]]), &device),
            stage(vec![31.0, 14.0], None, &device),
        ]);
        let config = LossConfig {
            lambda_mono: 0.5,
            ordinal_pairs: 64,
            stage_weights: [1.0, 2.0, 1.0, 1.0],
            ..Default::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let v = cascade_loss(&out, &gt, &mask, &config, &mut rng).values();
        let ln3 = 3f32.ln();
        assert!((v.stages[0][0] - ln3).abs() < 1e-5 && (v.stages[1][0] - ln3).abs() < 1e-5, "{v:?}");
        assert!((v.stages[0][1] - 1.45).abs() < 1e-5, "{v:?}");
        assert_eq!(v.stages[0][2], 0.0);
        assert!((v.stages[0][3] - 1.95).abs() < 1e-5, "{v:?}");
        assert!((v.stages[1][1] - 16.0).abs() < 1e-5, "{v:?}");
        assert_eq!(v.stages[1][3], 0.0);
        // Stage 2's L_ord: a pair (p, q) of distinct pixels violates by |31 − 14| = 17; equal pixels give 0.
        // Recompute the sampled pairs with the same stream (stage 1 draws first).
        let mut replay = ChaCha8Rng::seed_from_u64(1);
        let _ = sample_pairs(&[15.0, 30.0], &[1.0, 1.0], 1, 64, &mut replay);
        let pairs = sample_pairs(&[15.0, 30.0], &[1.0, 1.0], 1, 64, &mut replay);
        let distinct = pairs.p.iter().zip(&pairs.q).filter(|(p, q)| p != q).count() as f32;
        assert!(distinct > 0.0);
        assert!((v.stages[1][2] - 17.0 * distinct / 64.0).abs() < 1e-4, "{v:?}");
        let stage_sum = |s: &[f32; 4]| s[0] + 0.02 * s[1] + 0.02 * s[2] + 0.5 * s[3];
        let expect = stage_sum(&v.stages[0]) + 2.0 * stage_sum(&v.stages[1]);
        assert!((v.total - expect).abs() < 1e-4, "{} vs {expect}", v.total);
    }
}

#[test]
fn switched_off_terms_do_not_enter_and_draw_no_pairs() {
    let device = Device::flex();
    let gt = vec![t3(vec![15.0, 30.0], &device)];
    let mask = vec![t3(vec![1.0, 1.0], &device)];
    let out = output(vec![stage(vec![31.0, 14.0], None, &device)]);
    let config = LossConfig { lambda_ord: 0.0, lambda_mut: 0.0, ..Default::default() };
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let v = cascade_loss(&out, &gt, &mask, &config, &mut rng).values();
    assert!((v.total - 3f32.ln()).abs() < 1e-5, "{v:?}");
    assert_eq!(v.stages[0][2], 0.0);
    assert_eq!(rng.get_word_pos(), ChaCha8Rng::seed_from_u64(9).get_word_pos());
}

#[test]
fn all_masked_batch_is_zero_with_finite_gradients() {
    let device = Device::flex().autodiff();
    let gt = vec![t3(vec![0.0, 0.0], &device)];
    let mask = vec![t3(vec![0.0, 0.0], &device)];
    let mut s = stage(vec![1.0, 2.0], Some(vec![vec![1.0, 2.0]]), &device);
    s.logits = s.logits.require_grad();
    let logits = s.logits.clone();
    let iterate = s.mdr.as_ref().unwrap().mvs[0].clone().require_grad();
    s.mdr.as_mut().unwrap().mvs[0] = iterate.clone();
    s.depth = iterate.clone();
    let loss = cascade_loss(&output(vec![s]), &gt, &mask, &LossConfig::default(), &mut ChaCha8Rng::seed_from_u64(0));
    let v = loss.values();
    assert_eq!(v.total, 0.0);
    let grads = loss.total.backward();
    for g in [logits.grad(&grads).unwrap().flatten::<1>(0, 3), iterate.grad(&grads).unwrap().flatten::<1>(0, 2)] {
        let g: Vec<f32> = g.to_data().try_to_vec::<f32>().unwrap();
        assert!(g.iter().all(|x| x.is_finite() && *x == 0.0), "{g:?}");
    }
}

#[test]
fn validation_names_the_field() {
    let bad = LossConfig { mutual_decay: 1.5, ..Default::default() };
    assert_eq!(bad.validate().unwrap_err().field, "loss.mutual_decay");
    let bad = LossConfig { lambda_ord: f64::NAN, ..Default::default() };
    assert_eq!(bad.validate().unwrap_err().field, "loss.lambda_ord");
    let bad = LossConfig { ordinal_pairs: 0, ..Default::default() };
    assert_eq!(bad.validate().unwrap_err().field, "loss.ordinal_pairs");
    assert!(LossConfig::default().validate().is_ok());
}

#[test]
fn the_l1_on_an_argmax_readout_gives_no_gradient() {
    // Table V rows A–D (no MDR) keep λ_mut × an L1 on each stage's read-out. With the arg-max read-out that depth
    // is the (detached) hypotheses gathered at an integer index: the term has a value, logged as `mutual`, but
    // adds nothing to the gradient that reaches the logits, hence to any weight. The expectation read-out's does.
    for device in devices() {
        let device = device.autodiff();
        let gt = vec![t3(vec![15.0, 30.0], &device)];
        let mask = vec![t3(vec![1.0, 1.0], &device)];
        let grad_of_logits = |readout: DepthReadout, lambda_mut: f64| {
            let mut s = stage(vec![0.0, 0.0], None, &device);
            // Per pixel over D: (0.3, 1.0, 2.0) and (−0.2, 0.5, −1.0).
            let data = TensorData::new(vec![0.3f32, -0.2, 1.0, 0.5, 2.0, -1.0], [1, 3, 1, 2]);
            let logits = Tensor::<4>::from_data(data, &device).require_grad();
            let read = model::cost_volume::read_out(logits.clone(), s.hypotheses.clone(), readout, 1.0);
            (s.logits, s.depth_readout, s.depth) = (logits.clone(), read.depth.clone(), read.depth);
            let config = LossConfig { lambda_mut, lambda_ord: 0.0, ..Default::default() };
            let loss = cascade_loss(&output(vec![s]), &gt, &mask, &config, &mut ChaCha8Rng::seed_from_u64(0));
            let mutual = loss.values().stages[0][1];
            let g: Vec<f32> = logits.grad(&loss.total.backward()).unwrap().to_data().try_to_vec::<f32>().unwrap();
            (mutual, g)
        };
        let (mutual, with) = grad_of_logits(DepthReadout::Argmax, 0.02);
        let (_, without) = grad_of_logits(DepthReadout::Argmax, 0.0);
        // Arg-max depths (40, 20) against (15, 30): L1 = (25 + 10) / 2.
        assert!((mutual - 17.5).abs() < 1e-4, "{mutual}");
        assert_eq!(with, without, "the L1 on the arg-max read-out moved the gradient");
        let (_, with) = grad_of_logits(DepthReadout::Expectation, 0.02);
        let (_, without) = grad_of_logits(DepthReadout::Expectation, 0.0);
        assert!(with.iter().zip(&without).any(|(a, b)| (a - b).abs() > 1e-4), "{with:?} {without:?}");
    }
}
