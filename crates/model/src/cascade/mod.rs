//! The four cascade stages and the top-level network, M2Depth (paper §III, Fig. 2).
//!
//! Per forward pass: FPN on all views; FPE and side-view attention on the 1/8 map; then for l = 1..4:
//! hypotheses → warping → group-wise correlation → visibility-weighted aggregation (CV_raw) → regulariser trunk
//! (CV_reg) → probability head (logits) → PV → read-out and confidence; D_mono is carried from stage to stage
//! (×2 bilinear, or guided by the prior at the input resolution: `M2Depth::hand_over_mono`). Cost-Crafter replaces
//! the stage-1 probability head and MDR refines each stage's read-out; both enter in [`M2Depth::stage_logits`] and
//! [`M2Depth::refine_stage`].

use burn::module::Module;
use burn::tensor::{Device, Tensor};

use crate::cameras::BatchCameras;
use crate::config::{CascadeConfig, FinalConfidence, M2DepthConfig};
use crate::cost_crafter::{CostCrafter, MultiViewVolume};
use crate::cost_volume::{
    Regularizer, RegularizerConfig, cost_volume, initial_hypotheses, read_out, refined_hypotheses,
};
use crate::dfm::preprocess::resize_for_dfm;
use crate::dfm::{DinoTokens, FrozenDepthAnything, MonoPriorConfig};
use crate::error::ModelError;
use crate::features::{FpeDepth, FpePlacement, Fpn, FrustoconicalEncoding, SideViewAttention, ViewDepth};
use crate::layers::trainable_parameter_count;
use crate::mdr::{Mdr, MdrInput, MdrStageShape, MonoUpsampling};
use crate::outputs::{CascadeInput, CascadeOutput, StageOutput};
use crate::recompute::{Cuttable, Tape};
use kernels::profile::section;
use kernels::resize::upsample2x;

/// Resolution of stage l (0-based) relative to the input: 1/8, 1/4, 1/2, 1.
pub const STAGE_SCALES: [f64; 4] = [0.125, 0.25, 0.5, 1.0];

/// The stages' names in [`kernels::profile`] records.
const STAGE_NAMES: [&str; 4] = ["stage1", "stage2", "stage3", "stage4"];

/// One cascade stage's learnt parts.
#[derive(Module, Debug)]
pub struct Stage {
    /// Trunk (CV_raw → CV_reg) and probability head (CV_reg → logits).
    pub regularizer: Regularizer,
    /// Mutual Depth Refinement of the stage's read-out (paper §III-B), when on.
    pub mdr: Option<Mdr>,
}

/// The M2Depth network (paper Fig. 2).
#[derive(Module, Debug)]
pub struct M2Depth {
    /// The feature pyramid, shared by all views.
    pub fpn: Fpn,
    /// Frustoconical positional encoding (on the 1/8 features or on the stage-1 volume).
    pub fpe: Option<FrustoconicalEncoding>,
    /// Side-view attention fusing the reference DINOv2 tokens into every view's 1/8 map.
    pub side_view_attention: Option<SideViewAttention>,
    /// The four stages, coarse to fine.
    pub stages: Vec<Stage>,
    /// Cost-Crafter, replacing stage 1's probability head (paper §III-A), when on.
    pub cost_crafter: Option<CostCrafter>,
    /// The frozen DFM on the reference view: DINOv2 tokens and, without a precomputed prior, D_mono.
    pub dfm: Option<FrozenDepthAnything>,
    /// Hypotheses, groups, read-out and confidence settings.
    #[module(skip)]
    pub cascade: CascadeConfig,
    /// How D_mono is formed from the DFM output or a precomputed prior.
    #[module(skip)]
    pub mono_prior: MonoPriorConfig,
}

impl M2DepthConfig {
    /// Builds the network on `device`, after [`M2DepthConfig::validate`].
    pub fn init(&self, device: &Device) -> Result<M2Depth, ModelError> {
        self.validate()?;
        let channels = self.fpn.stage_channels();
        let fpe = self.fpe.as_ref().map(|f| {
            let out = match f.placement {
                FpePlacement::Features => channels[0],
                FpePlacement::CostVolume => self.cascade.groups[0],
            };
            f.init(out, device)
        });
        let cost_crafter = self.cost_crafter.as_ref().filter(|c| c.enabled());
        let cost_crafter_on = cost_crafter.is_some();
        // Cost-Crafter on CV_raw without the stage-1 regulariser: stage 1 has no trunk.
        let no_trunk_at_stage_1 =
            cost_crafter.is_some_and(|c| c.multi_view_volume == MultiViewVolume::Raw && !c.stage1_regularizer);
        let stages = (0..4)
            .map(|l| Stage {
                regularizer: RegularizerConfig::new(self.cascade.groups[l])
                    .with_base_channels(self.cascade.regularizer_channels)
                    .with_probability_head(l > 0 || !cost_crafter_on)
                    .with_trunk(l > 0 || !no_trunk_at_stage_1)
                    .init(self.batch_norm, device),
                mdr: self.mdr.as_ref().map(|m| {
                    let shape = MdrStageShape {
                        groups: self.cascade.groups[l],
                        hypotheses: self.cascade.hypotheses[l],
                        feature_channels: channels[l],
                    };
                    m.init(l, shape, device)
                }),
            })
            .collect();
        Ok(M2Depth {
            fpn: self.fpn.init(self.batch_norm, device),
            fpe,
            side_view_attention: self.side_view_attention.as_ref().map(|c| c.init(self.batch_norm, device)),
            stages,
            cost_crafter: cost_crafter.map(|c| c.init(device)),
            dfm: self.dfm.as_ref().map(|c| FrozenDepthAnything::new(c.init(device))),
            cascade: self.cascade.clone(),
            mono_prior: self.mono_prior.clone(),
        })
    }
}

/// Nearest upsampling of `[B, h, w]` by an integer factor → `[B, f·h, f·w]`.
fn nearest_upsample(x: Tensor<3>, factor: usize) -> Tensor<3> {
    if factor == 1 {
        return x;
    }
    let [b, h, w] = x.dims();
    x.reshape([b, h, 1, w, 1]).expand([b, h, factor, w, factor]).reshape([b, h * factor, w * factor])
}

/// The prior at the input resolution `[B, H, W]` read at stage `l`'s pixels: every 2^(3−l)-th input pixel in
/// each direction, starting at 0 (stage pixel i is input pixel 2^(3−l)·i, as the intrinsics are scaled and as the
/// data loader samples the prior) → `[B, H_l, W_l]`.
fn prior_at_stage(prior: &Tensor<3>, l: usize) -> Tensor<3> {
    let stride = 1 << (STAGE_SCALES.len() - 1 - l);
    if stride == 1 {
        return prior.clone();
    }
    let [b, h, w] = prior.dims();
    let (hl, wl) = (h / stride, w / stride);
    prior.clone().reshape([b, hl, stride, wl, stride]).narrow(2, 0, 1).narrow(4, 0, 1).reshape([b, hl, wl])
}

/// The per-forward-pass context every stage reads.
#[derive(Clone, Copy)]
struct StageContext<'s> {
    views: usize,
    cameras: &'s BatchCameras,
    input: &'s CascadeInput,
    device: &'s Device,
}

/// `t` cut on the tape, or `t` itself without one.
fn cut<T: Cuttable>(tape: &mut Option<&mut Tape<'_>>, t: T) -> T {
    match tape {
        Some(tape) => tape.cut(t),
        None => t,
    }
}

/// Per-view FPN features of one stage split into the reference and the sources.
fn split_views(features: Tensor<4>, views: usize) -> (Tensor<4>, Vec<Tensor<4>>) {
    let [n, c, h, w] = features.dims();
    let per_item = features.reshape([n / views, views, c, h, w]);
    let view = |v: usize| per_item.clone().narrow(1, v, 1).reshape([n / views, c, h, w]);
    (view(0), (1..views).map(view).collect())
}

impl M2Depth {
    /// The whole network for a batch (paper Fig. 2): the frozen DFM on the reference view gives the DINOv2 tokens
    /// (when side-view attention is on) and D_mono (unless `input.mono_prior` brings a precomputed one, which
    /// is validated and used instead), then the cascade.
    pub fn forward(&self, input: CascadeInput) -> Result<CascadeOutput, ModelError> {
        self.forward_taped(input, None)
    }

    /// [`Self::forward`] for training with MDR recomputed in the backward pass ([`crate::recompute`]): the
    /// outputs and the tape whose [`Tape::backward`] takes the place of `loss.backward()`. Same gradients, at
    /// most one MDR iteration's autodiff graph alive instead of every stage's K; MDR's forward runs once more.
    pub fn forward_recomputing(&self, input: CascadeInput) -> Result<(CascadeOutput, Tape<'_>), ModelError> {
        let mut tape = Tape::new();
        let output = self.forward_taped(input, Some(&mut tape))?;
        Ok((output, tape))
    }

    fn forward_taped<'a>(
        &'a self,
        mut input: CascadeInput,
        tape: Option<&mut Tape<'a>>,
    ) -> Result<CascadeOutput, ModelError> {
        input.validate()?;
        let [b, _, c, h, w] = input.images.dims();
        // A given prior is checked here; the DFM's own is made in range.
        if let Some(prior) = input.mono_prior.take() {
            input.mono_prior = Some(self.mono_prior.precomputed(prior, (h, w))?);
        }
        let needs_tokens = self.side_view_attention.is_some();
        let tokens = match (&self.dfm, needs_tokens || input.mono_prior.is_none()) {
            (_, false) => None,
            (None, true) => {
                return Err(ModelError::Missing {
                    field: "M2Depth.dfm",
                    reason: "side-view attention and batches without a precomputed prior need the DFM",
                });
            }
            (Some(dfm), true) => {
                let reference = resize_for_dfm(input.images.clone().narrow(1, 0, 1).reshape([b, c, h, w]))?;
                if input.mono_prior.is_some() {
                    // Tokens only: the DPT head is not needed.
                    let tokens = section("dfm", &reference.device(), || dfm.model.forward_tokens(reference.detach()));
                    Some(DinoTokens { layers: tokens.layers.into_iter().map(Tensor::detach).collect(), ..tokens })
                } else {
                    let (tokens, inverse_depth) = section("dfm", &reference.device(), || dfm.forward(reference));
                    let (lo, hi) = (input.depth_min.clone(), input.depth_max.clone());
                    // At 1/8, or at H × W where every stage reads the prior.
                    let size = if self.prior_guided_upsampling() { (h, w) } else { self.mono_prior.prior_size((h, w)) };
                    input.mono_prior = Some(self.mono_prior.from_dfm_at(inverse_depth, size, lo, hi)?);
                    Some(tokens)
                }
            }
        };
        self.cascade_validated(input, tokens.as_ref().filter(|_| needs_tokens), tape)
    }

    /// The whole cascade for a batch whose monocular prior arrives in `input.mono_prior` and whose reference
    /// DINOv2 tokens are `tokens` (needed when side-view attention is on).
    pub fn forward_with_tokens(
        &self,
        input: CascadeInput,
        tokens: Option<&DinoTokens>,
    ) -> Result<CascadeOutput, ModelError> {
        input.validate()?;
        self.cascade_validated(input, tokens, None)
    }

    /// [`Self::forward_with_tokens`] for an input that [`CascadeInput::validate`] has accepted: the input is
    /// checked (and its depth range read back to the host) once per forward pass, not once per entry point.
    /// With a tape, the features and every stage are kept segments and each MDR a replayed one.
    fn cascade_validated<'a>(
        &'a self,
        input: CascadeInput,
        tokens: Option<&DinoTokens>,
        mut tape: Option<&mut Tape<'a>>,
    ) -> Result<CascadeOutput, ModelError> {
        let cameras = BatchCameras::from_tensors(&input.intrinsics, &input.extrinsics)?;
        let [b, v, _, h, w] = input.images.dims();
        let device = input.images.device();
        if let (Some(sva), Some(tokens)) = (&self.side_view_attention, tokens) {
            sva.check_tokens(tokens, b)?;
        }
        // A prior at the input resolution is read at each stage's pixels; one at 1/8 serves stage 1 only.
        let prior_at_input =
            input.mono_prior.as_ref().filter(|p| p.dims()[2..] == [h, w]).map(|p| p.clone().reshape([b, h, w]));
        let mono_prior = match &prior_at_input {
            Some(full) => Some(prior_at_stage(full, 0)),
            None => input.mono_prior.clone().map(|p| p.reshape([b, h / 8, w / 8])),
        };
        if mono_prior.is_none() && (self.cost_crafter.is_some() || self.stages.iter().any(|s| s.mdr.is_some())) {
            return Err(ModelError::Missing {
                field: "CascadeInput.mono_prior",
                reason: "Cost-Crafter and MDR need the monocular prior D_mono",
            });
        }
        if prior_at_input.is_none() && self.prior_guided_upsampling() {
            return Err(ModelError::Missing {
                field: "CascadeInput.mono_prior",
                reason: "mono_upsampling = \"prior_guided\" reads the prior at every stage: give it at H × W",
            });
        }

        tape.as_deref_mut().map(Tape::open_kept);
        let features = section("features", &device, || self.features(&input, &cameras, mono_prior.clone(), tokens))?;
        let features: Vec<Tensor<4>> = features.into_iter().map(|f| cut(&mut tape, f)).collect();
        let mut stages: Vec<StageOutput> = Vec::with_capacity(4);
        let mut mono = mono_prior.clone();
        for (l, feature) in features.into_iter().enumerate() {
            tape.as_deref_mut().map(Tape::open_kept);
            let output = section(STAGE_NAMES[l], &device, || {
                let stage = StageContext { views: v, cameras: &cameras, input: &input, device: &device };
                self.forward_stage(l, feature, &stage, stages.last(), mono.clone(), tape.as_deref_mut())
            });
            if l + 1 < STAGE_SCALES.len() {
                mono = output.mono.clone().map(|m| self.hand_over_mono(l, m, prior_at_input.as_ref()));
            }
            stages.push(output);
        }

        let confidence = self.final_confidence(&stages);
        let depth = stages.last().expect("four stages").depth.clone();
        Ok(CascadeOutput { stages, depth, confidence, mono_prior })
    }

    /// Whether MDR hands D_K^mono on by [`MonoUpsampling::PriorGuided`] (one setting for every stage).
    fn prior_guided_upsampling(&self) -> bool {
        self.stages.iter().any(|s| s.mdr.as_ref().is_some_and(|m| m.mono_upsampling() == MonoUpsampling::PriorGuided))
    }

    /// Stage `l`'s D_mono `[B, H_l, W_l]` → stage l + 1's incoming prior `[B, 2·H_l, 2·W_l]` (paper §III-B,
    /// "D_K^mono is upsampled"): ×2 bilinear, or with [`MonoUpsampling::PriorGuided`] ×2 bilinear of
    /// D_mono / D_prior^l times D_prior^(l+1), the prior at the input resolution `[B, H, W]` read at each stage's
    /// pixels.
    fn hand_over_mono(&self, l: usize, mono: Tensor<3>, prior_at_input: Option<&Tensor<3>>) -> Tensor<3> {
        let up = |m: Tensor<3>| {
            let [b, hl, wl] = m.dims();
            upsample2x(m.reshape([b, 1, hl, wl])).reshape([b, 2 * hl, 2 * wl])
        };
        let guided = self.stages[l].mdr.as_ref().is_some_and(|m| m.mono_upsampling() == MonoUpsampling::PriorGuided);
        match prior_at_input.filter(|_| guided) {
            Some(full) => up(mono / prior_at_stage(full, l)) * prior_at_stage(full, l + 1),
            None => up(mono),
        }
    }

    /// F_FPN^l for l = 1..4, `[B·V, C_l, H_l, W_l]` (item-major views), with FPE and side-view attention at 1/8.
    fn features(
        &self,
        input: &CascadeInput,
        cameras: &BatchCameras,
        mono_prior: Option<Tensor<3>>,
        tokens: Option<&DinoTokens>,
    ) -> Result<Vec<Tensor<4>>, ModelError> {
        let [b, v, c, h, w] = input.images.dims();
        let device = input.images.device();
        let levels =
            section("fpn_encoder", &device, || self.fpn.encode(input.images.clone().reshape([b * v, c, h, w])));
        let mut top = levels.eighth.clone();
        if let Some(fpe) = self.fpe.as_ref().filter(|f| f.placement == FpePlacement::Features) {
            let depth = match fpe.depth {
                FpeDepth::Frustum => {
                    ViewDepth::Frustum { depth_min: input.depth_min.clone(), depth_max: input.depth_max.clone() }
                }
                // z of the reference = (D_mono − dmin)/(dmax − dmin) (ours); zero without a prior.
                FpeDepth::Mono => mono_prior.map_or(ViewDepth::None, |m| {
                    let lo = input.depth_min.clone().reshape([b, 1, 1]);
                    let range = input.depth_max.clone().reshape([b, 1, 1]) - lo.clone();
                    ViewDepth::Reference((m - lo).div(range))
                }),
                FpeDepth::None | FpeDepth::Hypotheses => ViewDepth::None,
            };
            let inverse_k = cameras.inverse_intrinsics(STAGE_SCALES[0], &device);
            top = top + section("fpe", &device, || fpe.encode_views(inverse_k, depth, v, h / 8, w / 8));
        }
        if let Some(sva) = &self.side_view_attention {
            let tokens = tokens.ok_or(ModelError::Missing {
                field: "DinoTokens",
                reason: "side-view attention is on but no reference tokens were given",
            })?;
            top = top.clone() + section("side_view_attention", &device, || sva.forward(top, tokens, v));
        }
        Ok(section("fpn_decoder", &device, || self.fpn.decode(&levels, top)))
    }

    /// One stage from its features `[B·V, C_l, H_l, W_l]`, the previous stage's output and the incoming D_mono.
    /// With a tape, the stage's outputs are cut before MDR.
    fn forward_stage<'a>(
        &'a self,
        l: usize,
        features: Tensor<4>,
        stage: &StageContext<'_>,
        previous: Option<&StageOutput>,
        mono: Option<Tensor<3>>,
        mut tape: Option<&mut Tape<'a>>,
    ) -> StageOutput {
        let StageContext { views, cameras, input, device } = *stage;
        let [_, _, hl, wl] = features.dims();
        let cfg = &self.cascade;
        let hypotheses = match previous {
            None => initial_hypotheses(input.depth_min.clone(), input.depth_max.clone(), cfg.hypotheses[0], hl, wl),
            Some(prev) => refined_hypotheses(
                prev.depth.clone(),
                prev.hypotheses.clone(),
                input.depth_min.clone(),
                input.depth_max.clone(),
                cfg.hypotheses[l],
                cfg.interval_ratio[l - 1],
                cfg.range_schedule,
            ),
        };
        let (reference, sources) = split_views(features, views);
        let matrices = cameras.warp_matrices(STAGE_SCALES[l], device);
        let mut cost_volume_raw = section("cost_volume", device, || {
            cost_volume(
                reference.clone(),
                &sources,
                &matrices,
                hypotheses.clone(),
                cfg.groups[l],
                cfg.aggregation_temperature,
            )
        });
        if let Some(fpe) = self.fpe.as_ref().filter(|f| l == 0 && f.placement == FpePlacement::CostVolume) {
            let inverse_k = cameras.inverse_intrinsics(STAGE_SCALES[0], device);
            let [n, _, _] = inverse_k.dims();
            let reference_k = inverse_k.reshape([n / views, views, 3, 3]).narrow(1, 0, 1).reshape([n / views, 3, 3]);
            cost_volume_raw = cost_volume_raw
                + fpe.encode_volume(reference_k, hypotheses.clone(), input.depth_min.clone(), input.depth_max.clone());
        }
        let regularizer = &self.stages[l].regularizer;
        let (cost_volume_reg, logits) = match (&self.cost_crafter, mono.as_ref()) {
            // Cost-Crafter on CV_raw with the stage-1 regulariser: refine, regularise the refined volume, head.
            (Some(cc), Some(mono)) if l == 0 && cc.regularizer_after => {
                let refined = section("cost_crafter", device, || {
                    cc.refine(cost_volume_raw.clone(), hypotheses.clone(), mono.clone())
                });
                let cost_volume_reg = section("regularizer", device, || regularizer.regularize(refined));
                let logits = section("cost_crafter", device, || cc.head(cost_volume_reg.clone()));
                (cost_volume_reg, logits)
            }
            _ => {
                let cost_volume_reg =
                    section("regularizer", device, || regularizer.regularize(cost_volume_raw.clone()));
                let probability =
                    if self.stages[l].regularizer.head.is_some() { "probability_head" } else { "cost_crafter" };
                let logits = section(probability, device, || {
                    self.stage_logits(l, cost_volume_reg.clone(), &hypotheses, mono.as_ref())
                });
                (cost_volume_reg, logits)
            }
        };
        let readout = section("readout", device, || {
            read_out(logits.clone(), hypotheses.clone(), cfg.readout, cfg.readout_temperature[l])
        });
        let depth = cut(&mut tape, readout.depth);
        let confidence = cut(&mut tape, readout.confidence);
        let stage = StageOutput {
            hypotheses: cut(&mut tape, hypotheses),
            cost_volume_raw: cut(&mut tape, cost_volume_raw),
            cost_volume_reg: cut(&mut tape, cost_volume_reg),
            logits: cut(&mut tape, logits),
            probability_volume: cut(&mut tape, readout.probability_volume),
            depth_readout: depth.clone(),
            confidence_readout: confidence.clone(),
            mdr: None,
            depth,
            confidence,
            mono: mono.map(|m| cut(&mut tape, m)),
        };
        let reference = cut(&mut tape, reference);
        self.refine_stage(l, stage, reference, input, tape)
    }

    /// The logits of stage `l` from CV_reg `[B, C, D, H_l, W_l]`: the stage's probability head, or at stage 1
    /// Cost-Crafter (paper §III-A) given the hypotheses and D_mono (the forward pass checked the prior is there).
    fn stage_logits(
        &self,
        l: usize,
        cost_volume_reg: Tensor<5>,
        hypotheses: &Tensor<4>,
        mono: Option<&Tensor<3>>,
    ) -> Tensor<4> {
        match (&self.stages[l].regularizer.head, &self.cost_crafter, mono) {
            (Some(head), _, _) => head.forward(cost_volume_reg),
            (None, Some(cost_crafter), Some(mono)) => {
                cost_crafter.forward(cost_volume_reg, hypotheses.clone(), mono.clone())
            }
            (None, _, _) => unreachable!("a stage without a probability head has Cost-Crafter and a checked prior"),
        }
    }

    /// MDR's place (paper §III-B): given the stage's read-out and the reference features `[B, C_l, H_l, W_l]`,
    /// returns the stage with its final depth, confidence and D_mono. Without MDR the read-out is final.
    fn refine_stage<'a>(
        &'a self,
        l: usize,
        mut stage: StageOutput,
        reference: Tensor<4>,
        input: &CascadeInput,
        tape: Option<&mut Tape<'a>>,
    ) -> StageOutput {
        let (Some(mdr), Some(mono)) = (&self.stages[l].mdr, stage.mono.clone()) else {
            return stage;
        };
        let iterations = mdr.mode_iterations();
        if iterations == 0 {
            return stage;
        }
        let device = reference.device();
        let mdr_input = MdrInput {
            cost_volume_raw: stage.cost_volume_raw.clone(),
            probability_volume: stage.probability_volume.clone(),
            depth: stage.depth_readout.clone(),
            confidence: stage.confidence_readout.clone(),
            mono,
            features: reference,
            depth_min: input.depth_min.clone(),
            depth_max: input.depth_max.clone(),
            iterations,
        };
        let trace = section("mdr", &device, || match tape {
            Some(tape) => mdr.forward_recomputing(mdr_input, tape),
            None => mdr.forward(mdr_input),
        });
        // D_K^mvs sets the next hypotheses; D_K^mono is the next stage's prior (upsampled by the caller).
        stage.depth = trace.mvs.last().expect("K > 0").clone();
        stage.confidence = trace.confidence.last().expect("K > 0").clone();
        stage.mono = trace.mono.last().cloned();
        stage.mdr = Some(trace);
        stage
    }

    /// The returned confidence `[B, H, W]` (our choice, DESIGN.md "Choices").
    fn final_confidence(&self, stages: &[StageOutput]) -> Tensor<3> {
        let n = stages.len();
        let upsampled = stages.iter().enumerate().map(|(l, s)| {
            let map = match self.cascade.final_confidence {
                FinalConfidence::StageMean => s.confidence.clone(),
                FinalConfidence::ProbabilityMaxMean => s.confidence_readout.clone(),
            };
            nearest_upsample(map, 1 << (n - 1 - l))
        });
        upsampled.reduce(|a, b| a + b).expect("four stages").div_scalar(n as f64)
    }

    /// Trainable parameter count of each part, for reports.
    pub fn parameter_counts(&self) -> Vec<(String, usize)> {
        let mut counts = vec![("fpn".to_string(), trainable_parameter_count(&self.fpn))];
        if let Some(fpe) = &self.fpe {
            counts.push(("fpe".into(), trainable_parameter_count(fpe)));
        }
        if let Some(sva) = &self.side_view_attention {
            counts.push(("side_view_attention".into(), trainable_parameter_count(sva)));
        }
        if let Some(cc) = &self.cost_crafter {
            counts.push(("cost_crafter".into(), trainable_parameter_count(cc)));
        }
        if let Some(dfm) = &self.dfm {
            counts.push(("dfm (frozen)".into(), dfm.num_params()));
        }
        for (l, stage) in self.stages.iter().enumerate() {
            counts.push((format!("stage{}.regularizer", l + 1), trainable_parameter_count(&stage.regularizer)));
            if let Some(mdr) = &stage.mdr {
                counts.push((format!("stage{}.mdr", l + 1), trainable_parameter_count(mdr)));
            }
        }
        counts
    }
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod contributions_tests;
