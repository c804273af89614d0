//! Cost-Crafter: prior depth-guided cost volume refinement at stage 1 (paper §III-A, Fig. 4).
//!
//! CV_multi (the stage-1 trunk's CV_reg) and CV_mono (the prior as a soft one-hot over the hypotheses) are
//! projected by separate 3D convolutions (each followed by a ReLU by default, `ProjectionActivation`; the paper
//! names only the convolutions) and
//! fused by a third; the fused volume attends to M depth-bin tokens and back; the head gives the logits of the
//! refined probability volume. The head is 1×1×1 conv → LayerNorm over channels → 1×1×1 conv to one channel
//! (our choice): the paper's literal "1×1×1 convolution, 3D LayerNorm, softmax" would normalise a single
//! channel to zero.
//!
//! The ablation rows of the paper's Table V: `mono_volume` (MV) and `bin_attention` (BM) switch the two halves.
//! Row A (neither) is the cascade without a Cost-Crafter at all; B = MV only, C = BM only, D = both.

pub mod bin_attention;
pub mod mono_volume;
#[cfg(test)]
pub(crate) mod reference;

use burn::module::Module;
use burn::nn::conv::{Conv3d, Conv3dConfig};
use burn::nn::{LayerNorm, LayerNormConfig, PaddingConfig3d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use crate::error::ModelError;
use kernels::conv::Convolve;

pub use bin_attention::{BinAttention, BinAttentionConfig, Broadcast, OrdinalBias};
pub use mono_volume::{BinSpacing, bin_mask, mono_cost_volume};

/// Which volume Cost-Crafter refines as CV_multi (our choice, DESIGN.md "Choices").
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MultiViewVolume {
    /// CV_reg: the stage-1 regulariser trunk's output before its probability head (C = 8).
    #[serde(alias = "Regularized")]
    Regularized,
    /// CV_raw: the aggregated correlation volume itself (C = G_1). With `stage1_regularizer` the stage-1 trunk then
    /// regularises Cost-Crafter's refined volume before its head; without, stage 1 has no regulariser at all.
    #[serde(alias = "Raw")]
    Raw,
}

/// The activation after each of Cost-Crafter's separate projections (paper §III-A names only the convolutions).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProjectionActivation {
    /// ReLU after each projection (our choice, DESIGN.md "Choices").
    Relu,
    /// None: the projections are linear, as the paper writes.
    None,
}

impl ProjectionActivation {
    fn apply(self, x: Tensor<5>) -> Tensor<5> {
        match self {
            Self::Relu => relu(x),
            Self::None => x,
        }
    }
}

common::settings! {
/// Configuration of [`CostCrafter`].
pub struct CostCrafterConfig {
    /// C: channels of CV_multi (CV_reg's C, or G_1 for `Raw`), and of every Cost-Crafter feature volume.
    pub channels: usize = 8 => with_channels,
    /// The volume refined as CV_multi: `regularized` (CV_reg, our choice) or `raw` (CV_raw).
    pub multi_view_volume: MultiViewVolume = MultiViewVolume::Regularized => with_multi_view_volume,
    /// Whether the stage-1 regulariser trunk runs: before Cost-Crafter (`regularized`, where it must) or, with
    /// `raw`, on Cost-Crafter's refined volume before the head; off (only with `raw`): no stage-1 regulariser.
    pub stage1_regularizer: bool = true => with_stage1_regularizer,
    /// The activation after the separate projections of CV_multi and CV_mono: `relu` (our choice) or `none`.
    pub projection_activation: ProjectionActivation = ProjectionActivation::Relu => with_projection_activation,
    /// M: number of depth bins of the mask M_bin, over D_mono's range in the image.
    pub num_bins: usize = 10 => with_num_bins,
    /// In what the bins are uniform.
    pub bin_spacing: BinSpacing = BinSpacing::Depth => with_bin_spacing,
    /// MV: fuse CV_mono with CV_multi (ablation rows B, D). Off: F is the projected CV_multi alone.
    pub mono_volume: bool = true => with_mono_volume,
    /// BM: depth-bin tokenisation and the pixel ↔ bin attention (ablation rows C, D). Off: F_fused → head.
    pub bin_attention: bool = true => with_bin_attention,
    /// σ of CV_mono's Gaussian as a multiple of the mean adjacent hypothesis interval (default: half).
    pub sigma_scale: f64 = 0.5 => with_sigma_scale,
    /// The pixel ↔ bin attention's settings (used when `bin_attention` is on; its C is `channels`): the ordinal
    /// bias and broadcast forms (our choices, DESIGN.md "Choices"), μ's initial value, shared projections.
    pub attention: BinAttentionConfig = BinAttentionConfig::new() => with_attention,
    /// Kernel of the projection and fusion 3D convolutions (odd; same padding).
    pub kernel_size: usize = 3 => with_kernel_size,
}
}

/// The Cost-Crafter module (paper §III-A).
#[derive(Module, Debug)]
pub struct CostCrafter {
    /// CV_multi → F_multi (then ReLU), weight `[C, C, k, k, k]`.
    pub multi_projection: Conv3d,
    /// CV_mono → F_mono (then ReLU), weight `[C, 1, k, k, k]`; MV only.
    pub mono_projection: Option<Conv3d>,
    /// [F_multi, F_mono] → F_fused, weight `[C, 2C, k, k, k]`; MV only.
    pub fusion: Option<Conv3d>,
    /// Depth-bin tokenisation and the two attention passes; BM only.
    pub bin_attention: Option<BinAttention>,
    /// Head 1×1×1 conv, weight `[C, C, 1, 1, 1]`.
    pub head_in: Conv3d,
    /// Head 3D LayerNorm over the C channels.
    pub head_norm: LayerNorm,
    /// Head 1×1×1 conv to the logits, weight `[1, C, 1, 1, 1]`, no bias: one constant added to every hypothesis's
    /// logit leaves the softmax over D unchanged, so a bias there would get no gradient.
    pub head_out: Conv3d,
    #[module(skip)]
    num_bins: usize,
    #[module(skip)]
    activation: ProjectionActivation,
    /// Whether the stage-1 trunk regularises the refined volume between [`CostCrafter::refine`] and
    /// [`CostCrafter::head`] (`raw` input with `stage1_regularizer`).
    #[module(skip)]
    pub regularizer_after: bool,
    #[module(skip)]
    bin_spacing: BinSpacing,
    #[module(skip)]
    sigma_scale: f64,
}

impl CostCrafterConfig {
    /// Whether any half is on; with neither (ablation row A) the cascade has no Cost-Crafter.
    pub fn enabled(&self) -> bool {
        self.mono_volume || self.bin_attention
    }

    /// Checks the values `init` and the forward pass rely on.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |field, reason: String| Err(ModelError::Config { field, reason });
        if self.channels == 0 {
            return bad("cost_crafter.channels", "must be positive".into());
        }
        if self.num_bins == 0 {
            return bad("cost_crafter.num_bins", "must be positive".into());
        }
        if !(self.sigma_scale.is_finite() && self.sigma_scale > 0.0) {
            return bad("cost_crafter.sigma_scale", format!("{} must be positive", self.sigma_scale));
        }
        let mu_init = self.attention.mu_init;
        if !(mu_init.is_finite() && mu_init > 0.0) {
            return bad("cost_crafter.attention.mu_init", format!("{mu_init} must be positive (μ = softplus(ρ) > 0)"));
        }
        if self.multi_view_volume == MultiViewVolume::Regularized && !self.stage1_regularizer {
            return bad(
                "cost_crafter.stage1_regularizer",
                "CV_reg needs the stage-1 regulariser: set it, or multi_view_volume = \"raw\"".into(),
            );
        }
        if self.kernel_size.is_multiple_of(2) {
            return bad("cost_crafter.kernel_size", format!("{} must be odd", self.kernel_size));
        }
        Ok(())
    }

    /// A [`CostCrafter`] with the enabled halves.
    pub fn init(&self, device: &Device) -> CostCrafter {
        let c = self.channels;
        let k = self.kernel_size;
        let conv = |c_in: usize, c_out: usize, k: usize| {
            Conv3dConfig::new([c_in, c_out], [k, k, k])
                .with_padding(PaddingConfig3d::Explicit(k / 2, k / 2, k / 2))
                .init(device)
        };
        CostCrafter {
            multi_projection: conv(c, c, k),
            mono_projection: self.mono_volume.then(|| conv(1, c, k)),
            fusion: self.mono_volume.then(|| conv(2 * c, c, k)),
            bin_attention: self.bin_attention.then(|| self.attention.init(c, device)),
            head_in: conv(c, c, 1),
            head_norm: LayerNormConfig::new(c).init(device),
            head_out: Conv3dConfig::new([c, 1], [1, 1, 1]).with_bias(false).init(device),
            num_bins: self.num_bins,
            activation: self.projection_activation,
            regularizer_after: self.multi_view_volume == MultiViewVolume::Raw && self.stage1_regularizer,
            bin_spacing: self.bin_spacing,
            sigma_scale: self.sigma_scale,
        }
    }
}

impl CostCrafter {
    /// Refined stage-1 logits (softmax over D gives PV).
    ///
    /// `cv_reg [B, C, D, H1, W1]` (CV_multi), `hypotheses [B, D, H1, W1]`, `d_mono [B, H1, W1]` (depth units)
    /// -> `[B, D, H1, W1]`.
    pub fn forward(&self, cv_reg: Tensor<5>, hypotheses: Tensor<4>, d_mono: Tensor<3>) -> Tensor<4> {
        self.head(self.refine(cv_reg, hypotheses, d_mono))
    }

    /// The refined volume before the head: projections, fusion with CV_mono (MV), bin attention (BM).
    ///
    /// `cv_multi [B, C, D, H1, W1]`, `hypotheses [B, D, H1, W1]`, `d_mono [B, H1, W1]` -> `[B, C, D, H1, W1]`.
    pub fn refine(&self, cv_multi: Tensor<5>, hypotheses: Tensor<4>, d_mono: Tensor<3>) -> Tensor<5> {
        let [b, c, d, h, w] = cv_multi.dims();
        let f_multi = self.activation.apply(self.multi_projection.convolve(cv_multi));
        let fused = match (&self.mono_projection, &self.fusion) {
            (Some(mono_projection), Some(fusion)) => {
                let cv_mono = mono_cost_volume(hypotheses, d_mono.clone(), self.sigma_scale);
                let f_mono = self.activation.apply(mono_projection.convolve(cv_mono));
                fusion.convolve(Tensor::cat(vec![f_multi, f_mono], 1))
            }
            _ => f_multi,
        };
        match &self.bin_attention {
            Some(attention) => {
                // F_flatten [B, S, C] with S = D·H1·W1 (D outermost); M_flatten = the bin mask replicated along D.
                let flat = fused.permute([0, 2, 3, 4, 1]).reshape([b, d * h * w, c]);
                let bins = bin_mask(d_mono, self.num_bins, self.bin_spacing)
                    .unsqueeze_dim::<4>(1)
                    .repeat_dim(1, d)
                    .reshape([b, d * h * w]);
                attention.forward(flat, bins, self.num_bins).reshape([b, d, h, w, c]).permute([0, 4, 1, 2, 3])
            }
            None => fused,
        }
    }

    /// The head on a refined volume `[B, C, D, H1, W1]` -> logits `[B, D, H1, W1]`.
    pub fn head(&self, refined: Tensor<5>) -> Tensor<4> {
        let [b, _, d, h, w] = refined.dims();
        // Head: 1×1×1 conv → LayerNorm over channels (channels last) → 1×1×1 conv to one channel.
        let x = self.head_in.convolve(refined).permute([0, 2, 3, 4, 1]);
        let x = self.head_norm.forward(x).permute([0, 4, 1, 2, 3]);
        self.head_out.convolve(x).reshape([b, d, h, w])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{Rng, assert_all_parameters_learn, devices, to_ints, to_vec};
    use burn::tensor::TensorData;

    /// A tiny stage-1 input: B = 2, C = 4, D = 6, 4 × 5, hypotheses uniform in inverse depth on [400, 900],
    /// a prior spread over the range.
    fn inputs(device: &Device) -> (Tensor<5>, Tensor<4>, Tensor<3>) {
        let (b, c, d, h, w) = (2, 4, 6, 4, 5);
        let mut rng = Rng::new(5);
        let cv = rng.tensor([b, c, d, h, w], -1.0, 1.0, device);
        let inv: Vec<f32> =
            (0..d).map(|i| 1.0 / 900.0 + (1.0 / 400.0 - 1.0 / 900.0) * i as f32 / (d - 1) as f32).collect();
        let hyp: Vec<f32> =
            (0..b).flat_map(|_| inv.iter().rev().flat_map(|x| vec![1.0 / x; h * w]).collect::<Vec<_>>()).collect();
        let hyp = Tensor::from_data(TensorData::new(hyp, [b, d, h, w]), device);
        let mono = rng.tensor([b, h, w], 420.0, 880.0, device);
        (cv, hyp, mono)
    }

    fn rows() -> Vec<(&'static str, bool, bool)> {
        vec![("B (MV only)", true, false), ("C (BM only)", false, true), ("D (MV + BM)", true, true)]
    }

    #[test]
    fn defaults_are_the_spec_values_and_bad_values_are_refused() {
        let config = CostCrafterConfig::new();
        config.validate().unwrap();
        let attention = &config.attention;
        assert_eq!((config.channels, config.num_bins, config.sigma_scale, attention.mu_init), (8, 10, 0.5, 0.1));
        assert_eq!((attention.ordinal_bias, attention.broadcast), (OrdinalBias::Quadratic, Broadcast::Renormalised));
        assert!(attention.shared_projections);
        assert!(config.enabled() && !config.clone().with_mono_volume(false).with_bin_attention(false).enabled());
        let err = config.with_num_bins(0).validate().unwrap_err();
        assert!(err.to_string().starts_with("M2DepthConfig.cost_crafter.num_bins"), "{err}");
    }

    /// γ and β of a LayerNorm set to values away from 1 and 0, so a reference that ignores them, or swaps them,
    /// disagrees.
    fn jitter(norm: &mut LayerNorm, rng: &mut Rng) {
        let c = norm.gamma.dims()[0];
        norm.gamma = norm.gamma.clone().map(|g| rng.tensor([c], 0.5, 1.5, &g.device()));
        norm.beta = norm.beta.clone().map(|b| b.map(|t| rng.tensor([c], -0.5, 0.5, &t.device())));
    }

    fn host(t: Vec<f32>) -> Vec<f64> {
        t.into_iter().map(f64::from).collect()
    }

    #[test]
    fn logits_match_a_float64_reference_under_every_row() {
        use reference::{Settings, Volume};
        for device in devices() {
            let (cv, hyp, mono) = inputs(&device);
            let cv_host = Volume::new(cv.dims(), host(to_vec(&cv)));
            let (hyp_host, mono_host) = (host(to_vec(&hyp)), host(to_vec(&mono)));
            // The construction: some bins of each image are empty (20 pixels, 16 bins), so the masking is seen.
            let bins = reference::bins(&mono_host, 2, 16);
            for item in 0..2 {
                assert!((0..16).any(|j| !bins[item * 20..(item + 1) * 20].contains(&j)), "image {item}: no empty bin");
            }
            let mut rng = Rng::new(31);
            for (row, mv, bm) in rows() {
                for (activation, ordinal_bias, broadcast, shared) in [
                    (ProjectionActivation::Relu, OrdinalBias::Quadratic, Broadcast::Renormalised, true),
                    (ProjectionActivation::None, OrdinalBias::Product, Broadcast::Literal, false),
                ] {
                    let attention = BinAttentionConfig::new()
                        .with_ordinal_bias(ordinal_bias)
                        .with_broadcast(broadcast)
                        .with_shared_projections(shared)
                        .with_mu_init(0.8);
                    let config = CostCrafterConfig::new()
                        .with_channels(4)
                        .with_mono_volume(mv)
                        .with_bin_attention(bm)
                        .with_projection_activation(activation)
                        .with_num_bins(16)
                        .with_attention(attention);
                    // Seeded: an unlucky random init can leave the logits near zero (the guard below).
                    device.seed(7);
                    let mut cc = config.init(&device);
                    jitter(&mut cc.head_norm, &mut rng);
                    if let Some(a) = cc.bin_attention.as_mut() {
                        jitter(&mut a.token_norm, &mut rng);
                        jitter(&mut a.pixel_norm, &mut rng);
                    }
                    let logits = cc.forward(cv.clone(), hyp.clone(), mono.clone());
                    assert_eq!(logits.dims(), [2, 6, 4, 5], "row {row}");
                    let settings = Settings {
                        activation,
                        num_bins: config.num_bins,
                        sigma_scale: config.sigma_scale,
                        ordinal_bias,
                        broadcast,
                    };
                    let want = reference::cost_crafter(&cc, settings, &cv_host, &hyp_host, &mono_host);
                    let got = to_vec(&logits);
                    let scale = want.iter().fold(0f64, |m, v| m.max(v.abs()));
                    assert!(scale > 0.1, "row {row}: the construction gives logits near zero ({scale})");
                    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                        assert!(
                            (*g as f64 - w).abs() < 1e-4 * scale.max(1.0),
                            "row {row}, {activation:?}/{ordinal_bias:?}/{broadcast:?}/shared {shared}: logit {i} is \
                             {g}, the f64 reference {w}"
                        );
                    }
                }
            }
        }
    }

    fn changed(a: &[f32], b: &[f32]) -> bool {
        a.iter().zip(b).any(|(x, y)| (x - y).abs() > 1e-4)
    }

    #[test]
    fn the_prior_changes_the_logits_only_through_the_enabled_halves() {
        for device in devices() {
            let (cv, hyp, mono) = inputs(&device);
            // Another prior: other bins and another CV_mono.
            let flipped = mono.clone().flip([2]);
            // An increasing affine map of the prior: every pixel keeps its place in its image's D_mono range, hence
            // its bin (bins uniform over that range), while CV_mono, which reads the values, changes.
            let affine = mono.clone().mul_scalar(0.5).add_scalar(37.0);
            let bins = |p: &Tensor<3>| to_ints(&bin_mask(p.clone(), 10, BinSpacing::Depth));
            assert_eq!(bins(&mono), bins(&affine), "the construction: the affine prior has the same bins");
            assert_ne!(bins(&mono), bins(&flipped), "the construction: the flipped prior has other bins");
            let cv_mono = |p: &Tensor<3>| to_vec(&mono_cost_volume(hyp.clone(), p.clone(), 0.5));
            assert!(changed(&cv_mono(&mono), &cv_mono(&affine)), "the construction: another CV_mono");
            let logits =
                |cc: &CostCrafter, prior: &Tensor<3>| to_vec(&cc.forward(cv.clone(), hyp.clone(), prior.clone()));
            for (row, mv, bm) in rows() {
                let cc =
                    CostCrafterConfig::new().with_channels(4).with_mono_volume(mv).with_bin_attention(bm).init(&device);
                let base = logits(&cc, &mono);
                assert!(changed(&base, &logits(&cc, &flipped)), "row {row}: the prior has no effect");
                let same_bins = logits(&cc, &affine);
                if mv {
                    assert!(changed(&base, &same_bins), "row {row}: MV does not see the prior's values");
                } else {
                    assert_eq!(base, same_bins, "row {row}: BM only, the same bins must give the same logits");
                }
                // With MV's projection of CV_mono zeroed, the prior's values reach nothing: the same bins give the
                // same logits in every row, and under MV only no prior changes anything.
                let mut blind = cc.clone();
                if let Some(p) = blind.mono_projection.as_mut() {
                    p.weight = p.weight.clone().map(|w| w.zeros_like());
                    p.bias = p.bias.clone().map(|b| b.map(|t| t.zeros_like()));
                }
                let blind_base = logits(&blind, &mono);
                assert_eq!(blind_base, logits(&blind, &affine), "row {row}: the prior leaks around MV's projection");
                if bm {
                    assert!(changed(&blind_base, &logits(&blind, &flipped)), "row {row}: the bins carry no prior");
                } else {
                    assert_eq!(
                        blind_base,
                        logits(&blind, &flipped),
                        "row {row}: the prior leaks around MV's projection"
                    );
                }
            }
        }
    }

    #[test]
    fn without_the_projection_activation_the_projections_are_linear() {
        let device = Device::flex();
        let (cv, hyp, mono) = inputs(&device);
        for (row, mv, bm) in rows() {
            let config = CostCrafterConfig::new().with_channels(4).with_mono_volume(mv).with_bin_attention(bm);
            assert_eq!(config.projection_activation, ProjectionActivation::Relu);
            let relu_cc = config.clone().init(&device);
            // The same weights with `none`.
            let mut linear = relu_cc.clone();
            linear.activation = ProjectionActivation::None;
            assert_eq!(
                config.with_projection_activation(ProjectionActivation::None).init(&device).activation,
                linear.activation
            );
            let (a, b) = (
                relu_cc.forward(cv.clone(), hyp.clone(), mono.clone()),
                linear.forward(cv.clone(), hyp.clone(), mono.clone()),
            );
            assert!(to_vec(&(a - b)).iter().any(|d| d.abs() > 1e-4), "row {row}: the activation changes nothing");
        }
        // With neither half, the refined volume is the projected CV_multi itself: negative values stay without ReLU.
        let c = CostCrafterConfig::new()
            .with_channels(4)
            .with_mono_volume(false)
            .with_bin_attention(false)
            .with_projection_activation(ProjectionActivation::None)
            .init(&device);
        let refined = c.refine(cv.clone(), hyp.clone(), mono.clone());
        assert_eq!(to_vec(&refined), to_vec(&c.multi_projection.convolve(cv)));
        assert!(to_vec(&refined).iter().any(|v| *v < 0.0), "a linear projection keeps negative values");
    }

    #[test]
    fn every_parameter_gets_a_gradient_under_every_row_and_form() {
        for device in devices() {
            let device = device.autodiff();
            let (cv, hyp, mono) = inputs(&device);
            let target = Rng::new(9).tensor([2, 6, 4, 5], 0.0, 1.0, &device);
            for (row, mv, bm) in rows() {
                for (bias, broadcast, shared) in [
                    (OrdinalBias::Quadratic, Broadcast::Renormalised, true),
                    (OrdinalBias::Product, Broadcast::Literal, false),
                ] {
                    let cc = CostCrafterConfig::new()
                        .with_channels(4)
                        .with_mono_volume(mv)
                        .with_bin_attention(bm)
                        .with_attention(
                            BinAttentionConfig::new()
                                .with_ordinal_bias(bias)
                                .with_broadcast(broadcast)
                                .with_shared_projections(shared),
                        )
                        .init(&device);
                    let logits = cc.forward(cv.clone(), hyp.clone(), mono.clone());
                    let loss = (burn::tensor::activation::softmax(logits, 1) - target.clone()).abs().mean();
                    let grads = loss.backward();
                    assert_all_parameters_learn(
                        &cc,
                        &grads,
                        &format!("row {row}, {bias:?}/{broadcast:?}/shared {shared}"),
                    );
                }
            }
        }
    }
}
