//! Float64 host references of Cost-Crafter and its bin attention (paper §III-A), written out loop by loop from the
//! modules' weights, for the tests: no burn op is used beyond reading the weights back.

use burn::nn::conv::Conv3d;
use burn::nn::{LayerNorm, Linear};

use super::bin_attention::{BinAttention, Broadcast, OrdinalBias, Projections};
use super::{CostCrafter, ProjectionActivation};
use crate::test_support::to_vec;

fn f64s(v: Vec<f32>) -> Vec<f64> {
    v.into_iter().map(f64::from).collect()
}

/// A `[B, C, D, H, W]` volume, row-major.
#[derive(Clone, Debug)]
pub struct Volume {
    pub dims: [usize; 5],
    pub data: Vec<f64>,
}

impl Volume {
    pub fn new(dims: [usize; 5], data: Vec<f64>) -> Self {
        assert_eq!(dims.iter().product::<usize>(), data.len());
        Self { dims, data }
    }

    fn at(&self, b: usize, c: usize, d: usize, y: usize, x: usize) -> f64 {
        let [_, cs, ds, hs, ws] = self.dims;
        self.data[(((b * cs + c) * ds + d) * hs + y) * ws + x]
    }
}

/// A 3-D convolution with zero "same" padding k/2, stride 1: weight `[C_out, C_in, k, k, k]`, bias `[C_out]`.
pub fn conv3d(x: &Volume, conv: &Conv3d) -> Volume {
    let [co, ci, k, _, _] = conv.weight.dims();
    let w = f64s(to_vec(&conv.weight.val()));
    let bias = conv.bias.as_ref().map(|b| f64s(to_vec(&b.val()))).unwrap_or(vec![0.0; co]);
    let [b, c, d, h, wd] = x.dims;
    assert_eq!(c, ci);
    let p = (k / 2) as isize;
    let mut out = vec![0.0; b * co * d * h * wd];
    for bi in 0..b {
        for o in 0..co {
            for z in 0..d {
                for y in 0..h {
                    for xx in 0..wd {
                        let mut acc = bias[o];
                        for i in 0..ci {
                            for kz in 0..k {
                                for ky in 0..k {
                                    for kx in 0..k {
                                        let (sz, sy, sx) = (
                                            z as isize + kz as isize - p,
                                            y as isize + ky as isize - p,
                                            xx as isize + kx as isize - p,
                                        );
                                        if sz < 0
                                            || sy < 0
                                            || sx < 0
                                            || sz >= d as isize
                                            || sy >= h as isize
                                            || sx >= wd as isize
                                        {
                                            continue;
                                        }
                                        let wi = (((o * ci + i) * k + kz) * k + ky) * k + kx;
                                        acc += w[wi] * x.at(bi, i, sz as usize, sy as usize, sx as usize);
                                    }
                                }
                            }
                        }
                        out[(((bi * co + o) * d + z) * h + y) * wd + xx] = acc;
                    }
                }
            }
        }
    }
    Volume::new([b, co, d, h, wd], out)
}

fn relu(v: Volume) -> Volume {
    Volume { data: v.data.into_iter().map(|x| x.max(0.0)).collect(), ..v }
}

/// LayerNorm of one C-vector: (x − mean)/√(var + ε)·γ + β, the population variance, ε = 1e-5 (burn's default).
pub fn layer_norm(x: &[f64], norm: &LayerNorm) -> Vec<f64> {
    let gamma = f64s(to_vec(&norm.gamma.val()));
    let beta = norm.beta.as_ref().map(|b| f64s(to_vec(&b.val()))).unwrap_or(vec![0.0; x.len()]);
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    x.iter().enumerate().map(|(i, v)| (v - mean) / (var + 1e-5).sqrt() * gamma[i] + beta[i]).collect()
}

/// y = x·W + b for one row (burn's `Linear`, weight `[in, out]`).
fn linear(x: &[f64], l: &Linear) -> Vec<f64> {
    let [din, dout] = l.weight.dims();
    let w = f64s(to_vec(&l.weight.val()));
    let b = l.bias.as_ref().map(|b| f64s(to_vec(&b.val()))).unwrap_or(vec![0.0; dout]);
    (0..dout).map(|o| b[o] + (0..din).map(|i| x[i] * w[i * dout + o]).sum::<f64>()).collect()
}

/// CV_mono = softmax over D of −(D_mono − d_i)²/2σ², σ = `sigma_scale` · |d_{D−1} − d_0|/(D − 1).
/// `hypotheses [B, D, H, W]`, `mono [B, H, W]` → `[B, 1, D, H, W]`.
pub fn mono_volume(hypotheses: &[f64], mono: &[f64], dims: [usize; 4], sigma_scale: f64) -> Volume {
    let [b, d, h, w] = dims;
    let n = h * w;
    let mut out = vec![0.0; b * d * n];
    for bi in 0..b {
        for p in 0..n {
            let hyp = |i: usize| hypotheses[(bi * d + i) * n + p];
            let sigma = sigma_scale * (hyp(d - 1) - hyp(0)).abs() / (d - 1) as f64;
            let scores: Vec<f64> =
                (0..d).map(|i| -(mono[bi * n + p] - hyp(i)).powi(2) / (2.0 * sigma * sigma)).collect();
            let max = scores.iter().copied().fold(f64::MIN, f64::max);
            let z: f64 = scores.iter().map(|s| (s - max).exp()).sum();
            for (i, score) in scores.iter().enumerate() {
                out[(bi * d + i) * n + p] = (score - max).exp() / z;
            }
        }
    }
    Volume::new([b, 1, d, h, w], out)
}

/// M_bin: ⌊M·(v − lo)/(hi − lo)⌋ clamped to 0..M over each image's own D_mono range (bins uniform in depth).
pub fn bins(mono: &[f64], b: usize, num_bins: usize) -> Vec<usize> {
    let n = mono.len() / b;
    let mut out = Vec::with_capacity(mono.len());
    for bi in 0..b {
        let img = &mono[bi * n..(bi + 1) * n];
        let lo = img.iter().copied().fold(f64::MAX, f64::min);
        let hi = img.iter().copied().fold(f64::MIN, f64::max);
        out.extend(img.iter().map(|v| {
            (((v - lo) / (hi - lo).max(1e-12) * num_bins as f64).floor().max(0.0) as usize).min(num_bins - 1)
        }));
    }
    out
}

/// Softmax over the entries of `scores` whose `live` flag is set; 0 elsewhere.
fn masked_softmax(scores: &[f64], live: &[bool]) -> Vec<f64> {
    let max = scores.iter().zip(live).filter(|(_, l)| **l).map(|(s, _)| *s).fold(f64::MIN, f64::max);
    let e: Vec<f64> = scores.iter().zip(live).map(|(s, l)| if *l { (s - max).exp() } else { 0.0 }).collect();
    let z: f64 = e.iter().sum();
    e.into_iter().map(|v| v / z).collect()
}

/// One cross-attention with the ordinal bias added to the scores explicitly: softmax over the live keys of
/// (LP_Q(q)·LP_K(k) + bias(m_q, m_k))/√(C+1), times LP_V(k). bias = 2μ·m_q·m_k (product) or −μ(m_q − m_k)²
/// (quadratic; the per-query constant μ·m_q² that the augmented form adds cancels in the softmax).
/// Returns (outputs `[Nq][C]`, weights `[Nq][Nk]`).
#[allow(clippy::too_many_arguments)]
fn attend(
    p: &Projections,
    queries: &[Vec<f64>],
    keys: &[Vec<f64>],
    q_ord: &[f64],
    k_ord: &[f64],
    live: &[bool],
    mu: f64,
    form: OrdinalBias,
) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
    let c = queries[0].len();
    let q: Vec<Vec<f64>> = queries.iter().map(|x| linear(x, &p.query)).collect();
    let k: Vec<Vec<f64>> = keys.iter().map(|x| linear(x, &p.key)).collect();
    let v: Vec<Vec<f64>> = keys.iter().map(|x| linear(x, &p.value)).collect();
    let mut outs = Vec::new();
    let mut weights = Vec::new();
    for (i, qi) in q.iter().enumerate() {
        let scores: Vec<f64> = k
            .iter()
            .enumerate()
            .map(|(j, kj)| {
                let dot: f64 = qi.iter().zip(kj).map(|(a, b)| a * b).sum();
                let bias = match form {
                    OrdinalBias::Product => 2.0 * mu * q_ord[i] * k_ord[j],
                    OrdinalBias::Quadratic => -mu * (q_ord[i] - k_ord[j]).powi(2),
                };
                (dot + bias) / ((c + 1) as f64).sqrt()
            })
            .collect();
        let w = masked_softmax(&scores, live);
        outs.push((0..c).map(|t| w.iter().zip(&v).map(|(wj, vj)| wj * vj[t]).sum()).collect());
        weights.push(w);
    }
    (outs, weights)
}

/// BinAttention::forward for one batch item: `features [S][C]`, `bins [S]` → F_attn `[S][C]`. The paper's
/// passes (§III-A) written out: masked average pooling T_j = Σ_{m_p = j} F_p/(n_j + ε); pass 1 pixel → bin over
/// the non-empty bins; T' = LN(T + pooled pass-1 outputs); pass 2 bin → pixel with W [M, S] (its own projections
/// when they are separate); F̃_p = Σ_{non-empty j} w_jp F_b→p[j] with w_jp = W[j, p]/Σ_{non-empty j'} W[j', p]
/// (renormalised) or W[j, p] (literal); F_attn = LN(F + F̃).
pub fn bin_attention(
    attention: &BinAttention,
    features: &[Vec<f64>],
    bins: &[usize],
    num_bins: usize,
    form: OrdinalBias,
    broadcast: Broadcast,
) -> Vec<Vec<f64>> {
    let (s, c) = (features.len(), features[0].len());
    let rho = to_vec(&attention.rho.val())[0] as f64;
    let mu = (1.0 + rho.exp()).ln();
    let eps = 1e-6;
    let counts: Vec<f64> = (0..num_bins).map(|j| bins.iter().filter(|&&m| m == j).count() as f64).collect();
    let live: Vec<bool> = counts.iter().map(|n| *n > 0.0).collect();
    let pool = |rows: &[Vec<f64>]| -> Vec<Vec<f64>> {
        (0..num_bins)
            .map(|j| {
                (0..c)
                    .map(|t| (0..s).filter(|&p| bins[p] == j).map(|p| rows[p][t]).sum::<f64>() / (counts[j] + eps))
                    .collect()
            })
            .collect()
    };
    let tokens = pool(features);
    let pixel_ord: Vec<f64> = bins.iter().map(|&m| (m + 1) as f64).collect();
    let bin_ord: Vec<f64> = (1..=num_bins).map(|j| j as f64).collect();
    let (out1, _) = attend(&attention.pixel_to_bin, features, &tokens, &pixel_ord, &bin_ord, &live, mu, form);
    let pooled = pool(&out1);
    let tokens: Vec<Vec<f64>> = tokens
        .iter()
        .zip(&pooled)
        .map(|(t, u)| layer_norm(&t.iter().zip(u).map(|(a, b)| a + b).collect::<Vec<_>>(), &attention.token_norm))
        .collect();
    let pass2 = attention.bin_to_pixel.as_ref().unwrap_or(&attention.pixel_to_bin);
    let (out2, w) = attend(pass2, &tokens, features, &bin_ord, &pixel_ord, &vec![true; s], mu, form);
    (0..s)
        .map(|p| {
            let total: f64 = (0..num_bins).filter(|&j| live[j]).map(|j| w[j][p]).sum();
            let spread: Vec<f64> = (0..c)
                .map(|t| {
                    (0..num_bins)
                        .filter(|&j| live[j])
                        .map(|j| {
                            let weight = match broadcast {
                                Broadcast::Renormalised => w[j][p] / total,
                                Broadcast::Literal => w[j][p],
                            };
                            weight * out2[j][t]
                        })
                        .sum()
                })
                .collect();
            layer_norm(&features[p].iter().zip(&spread).map(|(a, b)| a + b).collect::<Vec<_>>(), &attention.pixel_norm)
        })
        .collect()
}

/// The settings of a Cost-Crafter the reference needs (the module keeps them private).
#[derive(Clone, Copy, Debug)]
pub struct Settings {
    pub activation: ProjectionActivation,
    pub num_bins: usize,
    pub sigma_scale: f64,
    pub ordinal_bias: OrdinalBias,
    pub broadcast: Broadcast,
}

/// CostCrafter::forward: `cv [B, C, D, H, W]`, `hypotheses [B, D, H, W]`, `mono [B, H, W]` → logits `[B, D, H, W]`.
/// F_multi = act(conv(CV_multi)); with MV F = conv([F_multi, act(conv(CV_mono))]) (F_multi's channels first),
/// else F = F_multi; with BM F ← the bin attention over the D·H·W positions (D outermost, each position in its
/// pixel's bin); logits = conv_1×1(LN_C(conv_1×1(F))) to one channel.
pub fn cost_crafter(cc: &CostCrafter, settings: Settings, cv: &Volume, hypotheses: &[f64], mono: &[f64]) -> Vec<f64> {
    let act = |v: Volume| match settings.activation {
        ProjectionActivation::Relu => relu(v),
        ProjectionActivation::None => v,
    };
    let [b, c, d, h, w] = cv.dims;
    let f_multi = act(conv3d(cv, &cc.multi_projection));
    let mut fused = match (&cc.mono_projection, &cc.fusion) {
        (Some(mono_projection), Some(fusion)) => {
            let cv_mono = mono_volume(hypotheses, mono, [b, d, h, w], settings.sigma_scale);
            let f_mono = act(conv3d(&cv_mono, mono_projection));
            let per_item = c * d * h * w;
            let mut cat = Vec::with_capacity(2 * f_multi.data.len());
            for bi in 0..b {
                cat.extend_from_slice(&f_multi.data[bi * per_item..(bi + 1) * per_item]);
                cat.extend_from_slice(&f_mono.data[bi * per_item..(bi + 1) * per_item]);
            }
            conv3d(&Volume::new([b, 2 * c, d, h, w], cat), fusion)
        }
        _ => f_multi,
    };
    if let Some(attention) = &cc.bin_attention {
        let pixel_bins = bins(mono, b, settings.num_bins);
        let n = h * w;
        for bi in 0..b {
            let positions: Vec<(usize, usize, usize)> =
                (0..d).flat_map(|z| (0..h).flat_map(move |y| (0..w).map(move |x| (z, y, x)))).collect();
            let rows: Vec<Vec<f64>> =
                positions.iter().map(|&(z, y, x)| (0..c).map(|t| fused.at(bi, t, z, y, x)).collect()).collect();
            let row_bins: Vec<usize> = positions.iter().map(|&(_, y, x)| pixel_bins[bi * n + y * w + x]).collect();
            let out = bin_attention(
                attention,
                &rows,
                &row_bins,
                settings.num_bins,
                settings.ordinal_bias,
                settings.broadcast,
            );
            for (&(z, y, x), row) in positions.iter().zip(&out) {
                for (t, v) in row.iter().enumerate() {
                    fused.data[(((bi * c + t) * d + z) * h + y) * w + x] = *v;
                }
            }
        }
    }
    let x = conv3d(&fused, &cc.head_in);
    let out_w = f64s(to_vec(&cc.head_out.weight.val()));
    let mut logits = vec![0.0; b * d * h * w];
    for bi in 0..b {
        for z in 0..d {
            for y in 0..h {
                for xx in 0..w {
                    let v: Vec<f64> = (0..c).map(|t| x.at(bi, t, z, y, xx)).collect();
                    let normed = layer_norm(&v, &cc.head_norm);
                    logits[((bi * d + z) * h + y) * w + xx] = normed.iter().zip(&out_w).map(|(a, b)| a * b).sum();
                }
            }
        }
    }
    logits
}
