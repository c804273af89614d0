//! Tests of the bin attention against explicit computations (paper §III-A).

use super::*;
use crate::test_support::{Rng, devices, to_vec};
use burn::tensor::{Device, TensorData};

fn config(bias: OrdinalBias, broadcast: Broadcast) -> BinAttentionConfig {
    BinAttentionConfig::new().with_ordinal_bias(bias).with_broadcast(broadcast)
}

fn ints(vals: Vec<i64>, shape: [usize; 2], device: &Device) -> Tensor<2, Int> {
    Tensor::from_data(TensorData::new(vals, shape), device)
}

fn floats<const D: usize>(vals: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(vals, shape), device)
}

/// Host y = x·W + b for a burn `Linear` (weight `[in, out]`), x `[n, in]` row-major.
fn host_linear(x: &[f32], n: usize, linear: &Linear) -> Vec<f32> {
    let w = to_vec(&linear.weight.val());
    let b = to_vec(&linear.bias.as_ref().unwrap().val());
    let (d_in, d_out) = (linear.weight.dims()[0], linear.weight.dims()[1]);
    let mut y = vec![0f32; n * d_out];
    for i in 0..n {
        for o in 0..d_out {
            y[i * d_out + o] = b[o] + (0..d_in).map(|k| x[i * d_in + k] * w[k * d_out + o]).sum::<f32>();
        }
    }
    y
}

#[test]
fn augmented_channels_equal_an_explicit_bias_matrix_added_to_the_scores() {
    let (c, nq, nk) = (4, 5, 3);
    for device in devices() {
        for bias in [OrdinalBias::Product, OrdinalBias::Quadratic] {
            let attention = config(bias, Broadcast::Renormalised).with_mu_init(0.7).init(c, &device);
            let mu = to_vec(&attention.mu())[0];
            assert!((mu - 0.7).abs() < 1e-6, "μ init {mu}");
            let mut rng = Rng::new(7);
            let qx = rng.uniform_vec(nq * c, -1.0, 1.0);
            let kx = rng.uniform_vec(nk * c, -1.0, 1.0);
            let q_ord = vec![1.0f32, 2.0, 3.0, 3.0, 1.0];
            let k_ord = vec![1.0f32, 2.0, 3.0];
            // Key 1 is masked.
            let penalty = vec![0.0f32, MASKED_SCORE as f32, 0.0];
            let got = attention.attend(
                &attention.pixel_to_bin,
                floats(qx.clone(), [1, nq, c], &device),
                floats(kx.clone(), [1, nk, c], &device),
                floats(q_ord.clone(), [1, nq], &device),
                floats(k_ord.clone(), [1, nk], &device),
                Some(floats(penalty, [1, 1, nk], &device)),
            );
            assert_eq!(got.output.dims(), [1, nq, c], "the output keeps C channels");
            let weights = to_vec(&got.log_weights.exp());
            let output = to_vec(&got.output);

            // Explicit: softmax over unmasked keys of (Q·K + B)/√(C+1), then · V.
            let p = &attention.pixel_to_bin;
            let (q, k, v) =
                (host_linear(&qx, nq, &p.query), host_linear(&kx, nk, &p.key), host_linear(&kx, nk, &p.value));
            for i in 0..nq {
                let scores: Vec<f32> = (0..nk)
                    .map(|j| {
                        let dot: f32 = (0..c).map(|t| q[i * c + t] * k[j * c + t]).sum();
                        let b = match bias {
                            OrdinalBias::Product => 2.0 * mu * q_ord[i] * k_ord[j],
                            OrdinalBias::Quadratic => -mu * (q_ord[i] - k_ord[j]).powi(2),
                        };
                        (dot + b) / ((c + 1) as f32).sqrt()
                    })
                    .collect();
                let live = [0usize, 2];
                let max = live.iter().map(|&j| scores[j]).fold(f32::MIN, f32::max);
                let z: f32 = live.iter().map(|&j| (scores[j] - max).exp()).sum();
                let mut expect_w = [0f32; 3];
                for &j in &live {
                    expect_w[j] = (scores[j] - max).exp() / z;
                }
                for j in 0..nk {
                    let w = weights[i * nk + j];
                    assert!((w - expect_w[j]).abs() < 1e-5, "{bias:?} w[{i},{j}] = {w}, explicit {}", expect_w[j]);
                }
                for t in 0..c {
                    let expect: f32 = (0..nk).map(|j| expect_w[j] * v[j * c + t]).sum();
                    let o = output[i * c + t];
                    assert!((o - expect).abs() < 1e-5, "{bias:?} out[{i},{t}] = {o}, explicit {expect}");
                }
            }
        }
    }
}

/// S = 10 pixels, two in each of the bins 0..5, with all-zero features: no feature carries a preference.
fn featureless(device: &Device) -> (Tensor<3>, Tensor<2, Int>) {
    let bins: Vec<i64> = (0..10).map(|i| i / 2).collect();
    (Tensor::zeros([1, 10, 6], device), ints(bins, [1, 10], device))
}

#[test]
fn quadratic_attention_peaks_at_the_pixels_own_bin_and_product_at_the_last() {
    for device in devices() {
        let (f, bins) = featureless(&device);
        for (bias, own) in [(OrdinalBias::Quadratic, true), (OrdinalBias::Product, false)] {
            let attention = config(bias, Broadcast::Renormalised).init(6, &device);
            let trace = attention.forward_traced(f.clone(), bins.clone(), 5);
            let w = to_vec(&trace.pixel_to_bin_weights);
            for p in 0..10 {
                let row = &w[p * 5..(p + 1) * 5];
                let argmax = (0..5).max_by(|a, b| row[*a].total_cmp(&row[*b])).unwrap();
                let expect = if own { p / 2 } else { 4 };
                assert_eq!(argmax, expect, "{bias:?}, pixel {p}: weights {row:?}");
            }
        }
    }
}

#[test]
fn empty_bins_change_nothing() {
    for device in devices() {
        let mut rng = Rng::new(3);
        let f = rng.tensor([2, 12, 4], -1.0, 1.0, &device);
        // Bins 0..4 only: with M = 4 every bin is used, with M = 9 bins 4..8 are empty.
        let bins = ints((0..24).map(|i| (i * 7 % 4) as i64).collect(), [2, 12], &device);
        for bias in [OrdinalBias::Quadratic, OrdinalBias::Product] {
            for broadcast in [Broadcast::Renormalised, Broadcast::Literal] {
                let attention = config(bias, broadcast).init(4, &device);
                let used = to_vec(&attention.forward(f.clone(), bins.clone(), 4));
                let padded = attention.forward_traced(f.clone(), bins.clone(), 9);
                let out = to_vec(&padded.features);
                assert!(out.iter().all(|v| v.is_finite()), "{bias:?}/{broadcast:?}: NaN with empty bins");
                for (a, b) in used.iter().zip(&out) {
                    assert!((a - b).abs() < 1e-5, "{bias:?}/{broadcast:?}: {a} vs {b}");
                }
                // No pixel attends to, or receives from, an empty bin.
                for w in [to_vec(&padded.pixel_to_bin_weights), to_vec(&padded.broadcast_weights)] {
                    for p in 0..24 {
                        assert!(w[p * 9 + 4..p * 9 + 9].iter().all(|v| *v == 0.0));
                    }
                }
            }
        }
    }
}

#[test]
fn renormalised_broadcast_weights_sum_to_one_per_pixel_and_literal_ones_do_not() {
    for device in devices() {
        let mut rng = Rng::new(11);
        let (s, m) = (40, 6);
        let f = rng.tensor([1, s, 5], -2.0, 2.0, &device);
        // Bin 3 stays empty.
        let bins = ints((0..s).map(|i| [0, 1, 2, 4, 5][i % 5] as i64).collect(), [1, s], &device);
        let renorm = config(OrdinalBias::Quadratic, Broadcast::Renormalised).init(5, &device);
        let w = to_vec(&renorm.forward_traced(f.clone(), bins.clone(), m).broadcast_weights);
        for p in 0..s {
            let sum: f32 = w[p * m..(p + 1) * m].iter().sum();
            assert!((sum - 1.0).abs() < 1e-5, "pixel {p}: {sum}");
        }
        // Literal: each non-empty bin's row of W sums to 1 over the S pixels, so all weights sum to 5, and a
        // pixel gets about 5/S.
        let literal = config(OrdinalBias::Quadratic, Broadcast::Literal).init(5, &device);
        let w = to_vec(&literal.forward_traced(f, bins, m).broadcast_weights);
        let total: f32 = w.iter().sum();
        assert!((total - 5.0).abs() < 1e-4, "literal total {total}");
    }
}

#[test]
fn pass_2_uses_its_own_projections_when_they_are_separate() {
    for device in devices() {
        let (c, s, m) = (4, 12, 3);
        let mut rng = Rng::new(21);
        let f = rng.tensor([2, s, c], -1.0, 1.0, &device);
        let bins = ints((0..2 * s).map(|i| (i * 5 % m) as i64).collect(), [2, s], &device);
        for bias in [OrdinalBias::Quadratic, OrdinalBias::Product] {
            for broadcast in [Broadcast::Renormalised, Broadcast::Literal] {
                let shared = config(bias, broadcast).init(c, &device);
                assert!(shared.bin_to_pixel.is_none());
                let separate = config(bias, broadcast).with_shared_projections(false).init(c, &device);
                assert!(separate.bin_to_pixel.is_some());
                // The separate model with the shared one's weights and a copy of LP_Q/K/V as its pass-2
                // projections is the shared model, bit for bit.
                let mut copied = separate.clone();
                copied.pixel_to_bin = shared.pixel_to_bin.clone();
                copied.bin_to_pixel = Some(shared.pixel_to_bin.clone());
                copied.rho = shared.rho.clone();
                copied.token_norm = shared.token_norm.clone();
                copied.pixel_norm = shared.pixel_norm.clone();
                let want = to_vec(&shared.forward(f.clone(), bins.clone(), m));
                let got = to_vec(&copied.forward(f.clone(), bins.clone(), m));
                assert_eq!(want, got, "{bias:?}/{broadcast:?}: a copy of the pass-1 projections");
                // Another pass-2 projection changes the output and pass 2's weights, not pass 1's.
                for which in ["query", "key", "value"] {
                    let mut other = copied.clone();
                    let p = other.bin_to_pixel.as_mut().unwrap();
                    let linear = match which {
                        "query" => &mut p.query,
                        "key" => &mut p.key,
                        _ => &mut p.value,
                    };
                    linear.weight = linear.weight.clone().map(|w| w.mul_scalar(-1.5));
                    let trace = other.forward_traced(f.clone(), bins.clone(), m);
                    let base = copied.forward_traced(f.clone(), bins.clone(), m);
                    let moved = to_vec(&(trace.features - base.features)).iter().fold(0f32, |a, d| a.max(d.abs()));
                    assert!(moved > 1e-3, "{bias:?}/{broadcast:?}: pass 2's LP_{which} changes nothing ({moved})");
                    assert_eq!(
                        to_vec(&trace.pixel_to_bin_weights),
                        to_vec(&base.pixel_to_bin_weights),
                        "{bias:?}/{broadcast:?}: pass 2's LP_{which} reached pass 1"
                    );
                }
            }
        }
    }
}

#[test]
fn forward_matches_a_float64_reference_in_every_form() {
    for device in devices() {
        let (c, s, m) = (5, 14, 6);
        let mut rng = Rng::new(41);
        let f = rng.tensor([1, s, c], -1.5, 1.5, &device);
        // Bin 3 stays empty.
        let bins: Vec<usize> = (0..s).map(|i| [0, 1, 2, 4, 5, 5, 1][i % 7]).collect();
        let bins_t = ints(bins.iter().map(|&b| b as i64).collect(), [1, s], &device);
        let host: Vec<f64> = to_vec(&f).into_iter().map(f64::from).collect();
        let rows: Vec<Vec<f64>> = host.chunks(c).map(<[f64]>::to_vec).collect();
        for bias in [OrdinalBias::Quadratic, OrdinalBias::Product] {
            for broadcast in [Broadcast::Renormalised, Broadcast::Literal] {
                for shared in [true, false] {
                    let attention =
                        config(bias, broadcast).with_shared_projections(shared).with_mu_init(0.6).init(c, &device);
                    let got = to_vec(&attention.forward(f.clone(), bins_t.clone(), m));
                    let want =
                        crate::cost_crafter::reference::bin_attention(&attention, &rows, &bins, m, bias, broadcast);
                    for (i, (g, w)) in got.iter().zip(want.iter().flatten()).enumerate() {
                        assert!(
                            (*g as f64 - w).abs() < 1e-4,
                            "{bias:?}/{broadcast:?}/shared {shared}: F_attn[{}, {}] = {g}, the f64 reference {w}",
                            i / c,
                            i % c
                        );
                    }
                }
            }
        }
    }
}
