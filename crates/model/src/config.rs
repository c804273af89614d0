//! The network's knobs (paper §III, App. A-1; each detail the paper leaves
//! open is a field here, defaulting to our choice, DESIGN.md "Choices").

use crate::cost_crafter::{CostCrafterConfig, MultiViewVolume};
use crate::cost_volume::{DepthReadout, RangeSchedule};
use crate::dfm::{DepthAnythingConfig, MonoPriorConfig};
use crate::error::ModelError;
use crate::features::{FpeConfig, FpeDepth, FpePlacement, FpnConfig, SideViewAttentionConfig};
use crate::layers::BatchNormStatistics;
use crate::mdr::MdrConfig;

/// Which confidence map the cascade returns (the one fusion thresholds; our choice, DESIGN.md "Choices").
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FinalConfidence {
    /// Mean over the four stages of each stage's final confidence (C_K with MDR, C_0 without),
    /// nearest-upsampled to H × W.
    #[serde(alias = "StageMean")]
    StageMean,
    /// Mean over the stages of max_D PV (MVSFormer++), nearest-upsampled.
    #[serde(alias = "ProbabilityMaxMean")]
    ProbabilityMaxMean,
}

common::settings! {
/// The four cost-volume stages (paper §III, App. A-1).
pub struct CascadeConfig {
    /// D_l: hypotheses per stage.
    pub hypotheses: [usize; 4] = [8, 8, 4, 4] => with_hypotheses,
    /// G_l: correlation groups per stage (each must divide the stage's feature channels 64/32/16/8).
    pub groups: [usize; 4] = [8, 8, 4, 4] => with_groups,
    /// r of stages 2, 3, 4: the window from the previous stage's inverse-depth spacing (our choice: 0.5).
    pub interval_ratio: [f64; 3] = [0.5, 0.5, 0.5] => with_interval_ratio,
    /// How r sizes the window (MonoMVSNet's half-width, or literally the new spacing).
    pub range_schedule: RangeSchedule = RangeSchedule::HalfWidth => with_range_schedule,
    /// Temperature T of the visibility weights softmax_D(Σ_G corr / T).
    pub aggregation_temperature: f64 = 2.0 => with_aggregation_temperature,
    /// Base width of each stage's regulariser = the channels C of CV_reg.
    pub regularizer_channels: usize = 8 => with_regularizer_channels,
    /// D_0^mvs read-out.
    pub readout: DepthReadout = DepthReadout::Argmax => with_readout,
    /// Temperatures t_l of the `Expectation` read-out.
    pub readout_temperature: [f64; 4] = [5.0, 5.0, 5.0, 1.0] => with_readout_temperature,
    /// The returned confidence.
    pub final_confidence: FinalConfidence = FinalConfidence::StageMean => with_final_confidence,
}
}

common::settings! {
/// Configuration of the whole network, [`crate::cascade::M2Depth`].
pub struct M2DepthConfig {
    /// The feature pyramid.
    pub fpn: FpnConfig = FpnConfig::new() => with_fpn,
    /// The frustoconical positional encoding; `None` switches it off.
    #[serde(with = "common::settings::switch")]
    pub fpe: Option<FpeConfig> = Some(FpeConfig::new()) => with_fpe,
    /// Side-view attention on the reference DINOv2 tokens; `None` switches it off.
    #[serde(with = "common::settings::switch")]
    pub side_view_attention: Option<SideViewAttentionConfig> = Some(SideViewAttentionConfig::new()) => with_side_view_attention,
    /// The cost-volume stages.
    pub cascade: CascadeConfig = CascadeConfig::new() => with_cascade,
    /// The frozen depth foundation model run on the reference view (paper §III, App. A-1; frozen: App. A-2): the
    /// DINOv2 tokens of side-view attention and, when a batch has no precomputed prior, D_mono. `None`: every batch
    /// must bring its prior and side-view attention must be off.
    #[serde(with = "common::settings::switch")]
    pub dfm: Option<DepthAnythingConfig> = Some(DepthAnythingConfig::vits()) => with_dfm,
    /// How the DFM's relative inverse depth, or a precomputed prior, becomes D_mono at 1/8 (paper §III, App. A-2).
    pub mono_prior: MonoPriorConfig = MonoPriorConfig::new() => with_mono_prior,
    /// Cost-Crafter at stage 1 (paper §III-A); its `mono_volume` and `bin_attention` are the ablation's MV and BM
    /// (paper Table V). `None`, or both halves off, is row A's stage 1: the trunk's own probability head.
    #[serde(with = "common::settings::switch")]
    pub cost_crafter: Option<CostCrafterConfig> = Some(CostCrafterConfig::new()) => with_cost_crafter,
    /// Mutual Depth Refinement at every stage (paper §III-B; K per stage and the test-time K inside). `None`: the
    /// read-out is each stage's final depth (ablation rows A–D).
    #[serde(with = "common::settings::switch")]
    pub mdr: Option<MdrConfig> = Some(MdrConfig::new()) => with_mdr,
    /// What the network's batch norms normalise with outside training: the running statistics (default) or each
    /// batch's own, as in training (DESIGN.md "Choices"). The frozen DFM has none.
    pub batch_norm: BatchNormStatistics = BatchNormStatistics::Running => with_batch_norm,
}
}

impl M2DepthConfig {
    /// Whether any part of the network reads the monocular prior D_mono: the FPE's depth coordinate (`mono`),
    /// Cost-Crafter (either half), MDR. `false` is the pure MVS network of Table V's row A (side-view attention of
    /// the DINOv2 tokens may stay: it reads the reference image, not the prior, as in MVSFormer++ and MonoMVSNet).
    pub fn uses_the_prior(&self) -> bool {
        self.fpe.as_ref().is_some_and(|f| f.placement == FpePlacement::Features && f.depth == FpeDepth::Mono)
            || self.cost_crafter.as_ref().is_some_and(CostCrafterConfig::enabled)
            || self.mdr.is_some()
    }

    /// Checks the values `init` relies on (the first inconsistency found is the error).
    pub fn validate(&self) -> Result<(), ModelError> {
        self.validate_cascade()?;
        self.validate_tokens()?;
        if self.mono_prior.downsample != 8 {
            return bad("mono_prior.downsample", format!("{}: stage 1 is at 1/8", self.mono_prior.downsample));
        }
        self.validate_fpe()?;
        self.validate_cost_crafter()?;
        if let Some(mdr) = &self.mdr {
            mdr.validate()?;
        }
        Ok(())
    }

    /// The cascade's planes, groups (they divide the FPN's channels), interval ratios, temperature and widths.
    fn validate_cascade(&self) -> Result<(), ModelError> {
        let channels = self.fpn.stage_channels();
        let c = &self.cascade;
        for l in 0..4 {
            if c.hypotheses[l] < 2 {
                return bad(
                    "cascade.hypotheses",
                    format!("stage {} has {} planes; at least 2", l + 1, c.hypotheses[l]),
                );
            }
            if c.groups[l] == 0 || !channels[l].is_multiple_of(c.groups[l]) {
                return bad(
                    "cascade.groups",
                    format!("stage {}: {} groups do not divide {} channels", l + 1, c.groups[l], channels[l]),
                );
            }
        }
        if c.interval_ratio.iter().any(|r| !(r.is_finite() && *r > 0.0)) {
            return bad("cascade.interval_ratio", format!("{:?}: each must be positive", c.interval_ratio));
        }
        if !(c.aggregation_temperature.is_finite() && c.aggregation_temperature > 0.0) {
            return bad("cascade.aggregation_temperature", format!("{} must be positive", c.aggregation_temperature));
        }
        if c.regularizer_channels == 0 {
            return bad("cascade.regularizer_channels", "must be positive".into());
        }
        Ok(())
    }

    /// Side-view attention and the DFM whose tokens it reads: head counts, widths, layer indices.
    fn validate_tokens(&self) -> Result<(), ModelError> {
        let channels = self.fpn.stage_channels();
        if let Some(sva) = &self.side_view_attention {
            if sva.token_dim % sva.heads != 0 {
                return bad(
                    "side_view_attention.heads",
                    format!("{} heads do not divide the token width {}", sva.heads, sva.token_dim),
                );
            }
            if sva.feature_channels != channels[0] {
                return bad(
                    "side_view_attention.feature_channels",
                    format!("{} differs from the FPN's 1/8 channels {}", sva.feature_channels, channels[0]),
                );
            }
        }
        if let Some(dfm) = &self.dfm {
            let (enc, head) = (&dfm.encoder, &dfm.head);
            if enc.num_heads == 0 || enc.embed_dim % enc.num_heads != 0 {
                return bad(
                    "dfm.encoder",
                    format!("{} heads do not divide the width {}", enc.num_heads, enc.embed_dim),
                );
            }
            if head.in_channels != enc.embed_dim || head.patch_size != enc.patch_size {
                return bad(
                    "dfm.head",
                    format!(
                        "in_channels {} / patch_size {} must equal the encoder's {} / {}",
                        head.in_channels, head.patch_size, enc.embed_dim, enc.patch_size
                    ),
                );
            }
            if dfm.intermediate_layers.iter().any(|&i| i >= enc.depth) {
                return bad(
                    "dfm.intermediate_layers",
                    format!("{:?} exceed the depth {}", dfm.intermediate_layers, enc.depth),
                );
            }
            if let Some(sva) = &self.side_view_attention
                && sva.token_dim != enc.embed_dim
            {
                return bad(
                    "side_view_attention.token_dim",
                    format!("{} differs from the DFM's token width {}", sva.token_dim, enc.embed_dim),
                );
            }
        } else if self.side_view_attention.is_some() {
            return bad("dfm", "side-view attention needs the DFM's tokens: set dfm or switch it off".into());
        }
        if self.side_view_attention.as_ref().is_some_and(|s| s.token_layers.iter().any(|&i| i > 3)) {
            return bad(
                "side_view_attention.token_layers",
                "indices into the DFM's four token levels are 0..=3".into(),
            );
        }
        Ok(())
    }

    /// The FPE: a depth coordinate that goes with its placement, enough frustum depths.
    fn validate_fpe(&self) -> Result<(), ModelError> {
        if let Some(fpe) = &self.fpe {
            if fpe.frequencies == 0 {
                return bad("fpe.frequencies", "must be positive".into());
            }
            let fits = match fpe.placement {
                FpePlacement::Features => matches!(fpe.depth, FpeDepth::Frustum | FpeDepth::Mono | FpeDepth::None),
                FpePlacement::CostVolume => fpe.depth == FpeDepth::Hypotheses,
            };
            if fpe.depth == FpeDepth::Frustum && fpe.frustum_depths < 2 {
                return bad(
                    "fpe.frustum_depths",
                    format!("{}: the frustum needs at least 2 depths", fpe.frustum_depths),
                );
            }
            if !fits {
                return bad(
                    "fpe.depth",
                    format!(
                        "{:?} does not go with the {:?} placement (features: frustum, mono or none; cost_volume: hypotheses)",
                        fpe.depth, fpe.placement
                    ),
                );
            }
        }
        Ok(())
    }

    /// Cost-Crafter's own settings and its width against the volume it refines.
    fn validate_cost_crafter(&self) -> Result<(), ModelError> {
        let c = &self.cascade;
        if let Some(cc) = &self.cost_crafter {
            cc.validate()?;
            let (volume, expected) = match cc.multi_view_volume {
                MultiViewVolume::Regularized => ("CV_reg's (regularizer_channels)", c.regularizer_channels),
                MultiViewVolume::Raw => ("CV_raw's (groups[0])", c.groups[0]),
            };
            if cc.channels != expected {
                return bad("cost_crafter.channels", format!("{} differs from {volume} {expected}", cc.channels));
            }
            if cc.multi_view_volume == MultiViewVolume::Raw
                && cc.stage1_regularizer
                && cc.channels != c.regularizer_channels
            {
                return bad(
                    "cost_crafter.stage1_regularizer",
                    format!(
                        "the trunk between Cost-Crafter and its head gives regularizer_channels {}, not C = {}",
                        c.regularizer_channels, cc.channels
                    ),
                );
            }
        }
        Ok(())
    }
}

/// A configuration error at `field`.
fn bad(field: &'static str, reason: String) -> Result<(), ModelError> {
    Err(ModelError::Config { field, reason })
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::config::Config;

    #[test]
    fn defaults_are_the_spec_values_and_pass_validation() {
        let config = M2DepthConfig::new();
        config.validate().unwrap();
        assert_eq!(config.cascade.hypotheses, [8, 8, 4, 4]);
        assert_eq!(config.cascade.groups, [8, 8, 4, 4]);
        assert_eq!(config.fpn.stage_channels(), [64, 32, 16, 8]);
    }

    #[test]
    fn inconsistent_groups_are_refused_naming_the_field() {
        let config = M2DepthConfig::new().with_cascade(CascadeConfig::new().with_groups([8, 8, 4, 3]));
        let err = config.validate().unwrap_err();
        assert!(err.to_string().starts_with("M2DepthConfig.cascade.groups: stage 4"), "{err}");
    }

    #[test]
    fn config_round_trips_through_json() {
        let config = M2DepthConfig::new().with_fpe(None);
        let json = burn::config::config_to_json(&config);
        let back = M2DepthConfig::load_binary(json.as_bytes()).unwrap();
        assert!(back.fpe.is_none());
        assert_eq!(back.cascade.readout, DepthReadout::Argmax);
    }
}
