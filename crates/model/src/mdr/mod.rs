//! Mutual Depth Refinement (paper §III-B, Fig. 5), run at every cascade stage.
//!
//! Two ConvGRU branches update each other's depth K times: MVS-GA moves D^mono toward the multi-view geometry,
//! Mono-GR moves D^mvs toward the aligned monocular structure; a persistent EMA confidence gates the discrepancy
//! and anchors confident MVS pixels. Inside, depths are normalised by the sample's global range.

pub mod conv_gru;
pub mod encoders;
pub mod mono_guided_refinement;
pub mod mvs_guided_alignment;
pub mod scale_shift;

use burn::module::{Module, Param};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::activation::{sigmoid, tanh};
use burn::tensor::{Device, Gradients, Tensor};

use crate::error::ModelError;
use crate::outputs::MdrTrace;
use crate::recompute::{AnyTensor, CutId, Cuts, Cuttable, Replay, Tape, surrogate};
use encoders::{TwoLayerCnn, head};
use kernels::conv::Convolve;
use kernels::profile::section;
use kernels::readback::{Readback, sorted};
use mono_guided_refinement::{MonoGuidedRefinement, MonoGuidedRefinementConfig};
use mvs_guided_alignment::{MvsGuidedAlignment, MvsGuidedAlignmentConfig, geometry_volume};
use scale_shift::align_inverse_scale_shift;

/// How D_0^mono is made from the incoming prior (the init is our choice, DESIGN.md "Choices").
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MonoInit {
    /// A global least-squares scale–shift in inverse depth fitted to D_0^mvs on the most confident pixels.
    #[serde(alias = "ScaleShift")]
    ScaleShift,
    /// The incoming prior as it is.
    #[serde(alias = "Identity")]
    Identity,
}

/// How D_K^mono becomes the next stage's monocular prior (paper §III-B: "D_K^mono is upsampled and reused as the
/// monocular prior"; the upsampling is not specified).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MonoUpsampling {
    /// ×2 bilinear of D_K^mono: the prior's detail finer than stage 1's grid never reaches a later stage.
    #[serde(alias = "Bilinear")]
    Bilinear,
    /// ×2 bilinear of the correction D_K^mono / D_prior^l, times the prior sampled at the next stage's pixels: the
    /// scale MDR found is carried up smoothly and the prior's own detail at every resolution (our choice; needs the
    /// prior at the input resolution, DESIGN.md "Choices").
    #[serde(alias = "PriorGuided")]
    PriorGuided,
}

/// Where MDR's working depth u is centred (with `normalise_depth`; the scale is always dmax − dmin).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthCentre {
    /// u = (d − dmin)/(dmax − dmin): the encoders see where in the scene range each pixel lies.
    #[serde(alias = "RangeMin")]
    RangeMin,
    /// u = (d − m)/(dmax − dmin) with m the median of the stage's read-out D_0^mvs (detached): the encoders see
    /// depth relative to the image's own level, not its place in the range (our choice, DESIGN.md "Choices").
    #[serde(alias = "ReadoutMedian")]
    ReadoutMedian,
}

common::settings! {
/// Configuration of MDR at every stage (paper §III-B). Each detail we chose (DESIGN.md "Choices") is a field.
pub struct MdrConfig {
    /// K_l: refinement iterations per stage in training (the paper, §IV-A: 12, 8, 5, 3).
    pub iterations: [usize; 4] = [12, 8, 5, 3] => with_iterations,
    /// K_l at test time, i.e. in forward passes without autodiff (the paper's Table VII varies K, as a trade of
    /// accuracy against inference time); `None`: as in training.
    pub test_iterations: Option<[usize; 4]> = None => with_test_iterations,
    /// Width of both hidden states and of every encoder, per stage (our choice, DESIGN.md "Choices").
    pub hidden: [usize; 4] = [64, 48, 32, 16] => with_hidden,
    /// D_0^mono from the incoming prior (our choice: the least-squares scale–shift).
    pub mono_init: MonoInit = MonoInit::ScaleShift => with_mono_init,
    /// Fraction of the most confident pixels the scale–shift fit uses.
    pub fit_fraction: f64 = 0.8 => with_fit_fraction,
    /// Initial EMA rate α = sigmoid(a) of the confidence update.
    pub alpha_init: f64 = 0.2 => with_alpha_init,
    /// τ_conf: pixels with C_k ≥ τ are anchors (our choice, DESIGN.md "Choices").
    pub anchor_threshold: f64 = 0.5 => with_anchor_threshold,
    /// β_anchor: factor on ΔD^mvs at anchors (our choice, DESIGN.md "Choices").
    pub anchor_factor: f64 = 0.1 => with_anchor_factor,
    /// Mono-GR sees D_{k+1}^mono, the depth MVS-GA just updated (our choice, DESIGN.md "Choices"); off: D_k^mono.
    pub refine_with_updated_mono: bool = true => with_refine_with_updated_mono,
    /// Work in u = (d − dmin)/(dmax − dmin) (our choice, DESIGN.md "Choices"); off: in dataset units.
    pub normalise_depth: bool = true => with_normalise_depth,
    /// Where u is centred when `normalise_depth` is on: at dmin (our default) or at the read-out's median.
    pub depth_centre: DepthCentre = DepthCentre::RangeMin => with_depth_centre,
    /// Detach D^mvs and D^mono between iterations, so each update learns from its own residual (RAFT/MonSter
    /// practice; the paper does not say). The hidden states and the confidence stay attached.
    pub detach_iterates: bool = true => with_detach_iterates,
    /// Both branches' update heads (f_θ of ΔD^mono and of ΔD^mvs) start with a zero output layer, so MDR starts as
    /// the identity on both depths (zero-initialised residual updates; the paper does not say); off: the layers'
    /// default initialisation, under which the untrained updates move the depths by a seed-dependent amount.
    pub zero_init_updates: bool = false => with_zero_init_updates,
    /// How D_K^mono is upsampled into the next stage's incoming prior (the paper: upsampled; our default bilinear).
    pub mono_upsampling: MonoUpsampling = MonoUpsampling::Bilinear => with_mono_upsampling,
}
}

/// `head` with its output layer's weight and bias zero: its output is 0 until training moves them.
fn zeroed_output(mut head: TwoLayerCnn) -> TwoLayerCnn {
    head.second.weight = head.second.weight.map(|w| w.zeros_like().require_grad());
    head.second.bias = head.second.bias.map(|b| b.map(|b| b.zeros_like().require_grad()));
    head
}

/// The sizes of one stage that MDR's layers depend on (from the cascade's configuration).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MdrStageShape {
    /// G_l: correlation groups of CV_raw.
    pub groups: usize,
    /// D_l: hypotheses of the stage.
    pub hypotheses: usize,
    /// C_l: channels of the stage's reference FPN feature F_FPN^l.
    pub feature_channels: usize,
}

/// MDR at one stage.
#[derive(Module, Debug)]
pub struct Mdr {
    /// The MVS-GA branch (updates D^mono).
    pub alignment: MvsGuidedAlignment,
    /// The Mono-GR branch (updates D^mvs).
    pub refinement: MonoGuidedRefinement,
    /// Context conv on F_FPN^l giving both initial hidden states through tanh, weight `[2·hidden, C_l, 3, 3]`.
    pub context: Conv2d,
    /// g_ψ: [h_mvs, h_mono] → Ĉ logit (3×3, ReLU, 3×3; sigmoid after).
    pub confidence_head: TwoLayerCnn,
    /// a, `[1]`: α = sigmoid(a).
    pub alpha_logit: Param<Tensor<1>>,
    /// K in training.
    #[module(skip)]
    pub train_iterations: usize,
    /// K at test time (no autodiff).
    #[module(skip)]
    pub test_iterations: usize,
    #[module(skip)]
    hidden: usize,
    #[module(skip)]
    mono_init: MonoInit,
    #[module(skip)]
    fit_fraction: f64,
    #[module(skip)]
    anchor_threshold: f64,
    #[module(skip)]
    anchor_factor: f64,
    #[module(skip)]
    refine_with_updated_mono: bool,
    #[module(skip)]
    normalise_depth: bool,
    #[module(skip)]
    depth_centre: DepthCentre,
    #[module(skip)]
    detach_iterates: bool,
    #[module(skip)]
    mono_upsampling: MonoUpsampling,
}

/// The inputs of MDR at one stage (DESIGN.md "Model"). Depths are in dataset units.
#[derive(Clone, Debug)]
pub struct MdrInput {
    /// `[B, G, D, H, W]`, CV_raw.
    pub cost_volume_raw: Tensor<5>,
    /// `[B, D, H, W]`, PV.
    pub probability_volume: Tensor<4>,
    /// `[B, H, W]`, D_0^mvs (the read-out).
    pub depth: Tensor<3>,
    /// `[B, H, W]`, C_0 = max_D PV.
    pub confidence: Tensor<3>,
    /// `[B, H, W]`, the incoming monocular depth (stage 1: the prior; later: the previous D_K^mono upsampled).
    pub mono: Tensor<3>,
    /// `[B, C_l, H, W]`, the reference view's F_FPN^l.
    pub features: Tensor<4>,
    /// `[B]`, the sample's dmin.
    pub depth_min: Tensor<1>,
    /// `[B]`, the sample's dmax.
    pub depth_max: Tensor<1>,
    /// K: refinement iterations (the test-time K may differ from the trained one).
    pub iterations: usize,
}

impl MdrConfig {
    /// Checks the values `init` and the forward pass rely on.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |field, reason: String| Err(ModelError::Config { field, reason });
        if self.hidden.contains(&0) {
            return bad("mdr.hidden", format!("{:?}: each stage needs a positive width", self.hidden));
        }
        if !(self.fit_fraction > 0.0 && self.fit_fraction <= 1.0) {
            return bad("mdr.fit_fraction", format!("{} must be in (0, 1]", self.fit_fraction));
        }
        if !(self.alpha_init > 0.0 && self.alpha_init < 1.0) {
            return bad("mdr.alpha_init", format!("{} must be in (0, 1)", self.alpha_init));
        }
        if !(self.anchor_factor.is_finite() && self.anchor_factor >= 0.0) {
            return bad("mdr.anchor_factor", format!("{} must be finite and ≥ 0", self.anchor_factor));
        }
        if !self.anchor_threshold.is_finite() {
            return bad("mdr.anchor_threshold", format!("{} must be finite", self.anchor_threshold));
        }
        Ok(())
    }

    /// Builds the MDR of stage `stage` (0-based) with the stage's sizes on `device`.
    pub fn init(&self, stage: usize, shape: MdrStageShape, device: &Device) -> Mdr {
        let h = self.hidden[stage];
        let alpha = self.alpha_init.clamp(1e-6, 1.0 - 1e-6);
        let mut alignment = MvsGuidedAlignmentConfig::new(shape.groups, shape.hypotheses, h).init(device);
        let mut refinement = MonoGuidedRefinementConfig::new(shape.feature_channels, h).init(device);
        if self.zero_init_updates {
            alignment.head = zeroed_output(alignment.head);
            refinement.head = zeroed_output(refinement.head);
        }
        Mdr {
            alignment,
            refinement,
            context: Conv2dConfig::new([shape.feature_channels, 2 * h], [3, 3])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(device),
            confidence_head: head(2 * h, h, 1, device),
            alpha_logit: Param::from_tensor(Tensor::from_floats([(alpha / (1.0 - alpha)).ln() as f32], device)),
            train_iterations: self.iterations[stage],
            test_iterations: self.test_iterations.map_or(self.iterations[stage], |k| k[stage]),
            hidden: h,
            mono_init: self.mono_init,
            fit_fraction: self.fit_fraction,
            anchor_threshold: self.anchor_threshold,
            anchor_factor: self.anchor_factor,
            refine_with_updated_mono: self.refine_with_updated_mono,
            normalise_depth: self.normalise_depth,
            depth_centre: self.depth_centre,
            detach_iterates: self.detach_iterates,
            mono_upsampling: self.mono_upsampling,
        }
    }
}

impl Mdr {
    /// How this stage's D_K^mono is handed to the next stage.
    pub fn mono_upsampling(&self) -> MonoUpsampling {
        self.mono_upsampling
    }

    /// K for a forward pass: the training K with autodiff, the test K without.
    pub fn iterations(&self, autodiff: bool) -> usize {
        if autodiff { self.train_iterations } else { self.test_iterations }
    }

    /// K for this module's mode: the training K while its parameters are on an autodiff device, the test K
    /// once it is in inference mode (`Module::valid`, or built on a plain device).
    pub fn mode_iterations(&self) -> usize {
        self.iterations(self.alpha_logit.val().is_autodiff())
    }

    /// α = sigmoid(a), `[1]`.
    pub fn alpha(&self) -> Tensor<1> {
        sigmoid(self.alpha_logit.val())
    }

    /// K refinement iterations; every iterate in dataset units (paper §III-B).
    pub fn forward(&self, input: MdrInput) -> MdrTrace {
        let iterations = input.iterations;
        let setup = self.setup(input);
        let mut trace = MdrTrace {
            mvs: Vec::new(),
            mono: Vec::new(),
            confidence: Vec::new(),
            mono_initial: setup.mono_initial.clone(),
        };
        let mut state = setup.state.clone();
        for _ in 0..iterations {
            let (next, iterate) = self.iterate(&setup.gates, &setup.codec, state);
            trace.push(iterate);
            state = next;
        }
        trace
    }

    /// [`Self::forward`] for training with a [`Tape`]: runs without autodiff, keeps each iteration's input state
    /// and registers a replay that rebuilds one iteration's graph at a time in the backward pass. `input` holds
    /// the cut leaves of the stage's kept segment.
    pub fn forward_recomputing<'a>(&'a self, input: MdrInput, tape: &mut Tape<'a>) -> MdrTrace {
        let untracked = self.valid();
        let iterations = input.iterations;
        let setup = untracked.setup(input.clone().without_autodiff());
        let (mono_initial_id, mono_initial) = tape.replayed_output(setup.mono_initial.clone());
        let mut trace = MdrTrace { mvs: Vec::new(), mono: Vec::new(), confidence: Vec::new(), mono_initial };
        let mut states = Vec::with_capacity(iterations);
        let mut outputs = Vec::with_capacity(iterations);
        let mut state = setup.state.clone();
        for _ in 0..iterations {
            let (next, iterate) = untracked.iterate(&setup.gates, &setup.codec, state.clone());
            states.push(state);
            let leaves = iterate.into_array().map(|t| tape.replayed_output(t));
            let ids = leaves.each_ref().map(|(id, _)| *id);
            let [mvs, mono, confidence] = leaves.map(|(_, t)| t);
            trace.push(Iterate { mvs, mono, confidence });
            outputs.push(ids);
            state = next;
        }
        tape.push_replay(Box::new(MdrReplay {
            mdr: self,
            input,
            gates: setup.gates,
            states,
            outputs,
            mono_initial_id,
        }));
        trace
    }

    /// What the K iterations share, computed once per stage: the initial state, D_0^mono, the invariant gate
    /// inputs and the depth normalisation.
    fn setup(&self, input: MdrInput) -> MdrSetup {
        let [b, h, w] = input.depth.dims();
        let codec = self.codec(&input);
        let mono_initial = match self.mono_init {
            MonoInit::ScaleShift => align_inverse_scale_shift(
                input.mono,
                input.depth.clone(),
                input.confidence.clone(),
                input.depth_min.clone(),
                input.depth_max.clone(),
                self.fit_fraction,
            ),
            MonoInit::Identity => input.mono,
        };
        let device = input.features.device();
        // The iteration-invariant inputs' share of both GRUs' input gates, once per stage instead of K times.
        let (geometry, feature, context) = section("setup", &device, || {
            let geometry =
                self.alignment.encode_geometry(geometry_volume(input.cost_volume_raw, input.probability_volume));
            (
                self.alignment.geometry_gates(geometry),
                self.refinement.feature_gates(input.features.clone()),
                tanh(self.context.convolve(input.features.clone())),
            )
        });
        let state = MdrState {
            h_mono: context.clone().narrow(1, 0, self.hidden),
            h_mvs: context.narrow(1, self.hidden, self.hidden),
            mvs: codec.encode(input.depth),
            mono: codec.encode(mono_initial.clone()),
            confidence: input.confidence.reshape([b, 1, h, w]),
        };
        MdrSetup { gates: InvariantGates { geometry, feature }, state, mono_initial, codec }
    }

    /// u = (d − dmin)/(dmax − dmin) and back, per sample; the identity with `normalise_depth` off.
    fn codec(&self, input: &MdrInput) -> DepthCodec {
        let [b] = input.depth_min.dims();
        if self.normalise_depth {
            let lo = input.depth_min.clone().reshape([b, 1, 1, 1]);
            let hi = input.depth_max.clone().reshape([b, 1, 1, 1]);
            let offset = match self.depth_centre {
                DepthCentre::RangeMin => lo.clone(),
                DepthCentre::ReadoutMedian => {
                    // The lower median over the image, as `torch.median`.
                    let [_, h, w] = input.depth.dims();
                    let depth = input.depth.clone().detach().reshape([b, h * w]);
                    sorted(depth, 1, Readback::DepthMedian).narrow(1, (h * w - 1) / 2, 1).reshape([b, 1, 1, 1])
                }
            };
            DepthCodec { offset, range: hi - lo }
        } else {
            let device = input.depth.device();
            DepthCodec { offset: Tensor::zeros([b, 1, 1, 1], &device), range: Tensor::ones([b, 1, 1, 1], &device) }
        }
    }

    /// One refinement iteration k → k + 1: the next state and the iterate in dataset units.
    fn iterate(&self, gates: &InvariantGates, codec: &DepthCodec, state: MdrState) -> (MdrState, Iterate) {
        let MdrState { h_mono, h_mvs, mut mvs, mut mono, confidence } = state;
        let device = mvs.device();
        if self.detach_iterates {
            mvs = mvs.detach();
            mono = mono.detach();
        }
        // MVS-GA: D_{k+1}^mono = D_k^mono + f_θ(h_mono).
        let (h_mono, delta_mono) = section("mvs_guided_alignment", &device, || {
            self.alignment.step(h_mono, gates.geometry.clone(), mvs.clone(), confidence.clone(), mono.clone())
        });
        let mono_next = mono.clone() + delta_mono;
        // Mono-GR: D_{k+1}^mvs = D_k^mvs + anchoring ⊙ f_φ(h_mvs).
        let guide = if self.refine_with_updated_mono { mono_next.clone() } else { mono };
        let (h_mvs, delta_mvs) = section("mono_guided_refinement", &device, || {
            self.refinement.step(h_mvs, guide, mvs.clone(), confidence.clone(), gates.feature.clone())
        });
        // Anchors (C_k ≥ τ) take only β of the update.
        let anchors = confidence.clone().greater_equal_elem(self.anchor_threshold).float();
        let gate = anchors.mul_scalar(self.anchor_factor - 1.0).add_scalar(1.0);
        let mvs_next = mvs + delta_mvs * gate;
        // C_{k+1} = (1 − α)C_k + α·sigmoid(g_ψ([h_mvs, h_mono])).
        let alpha = self.alpha().reshape([1, 1, 1, 1]);
        let estimate = sigmoid(self.confidence_head.forward(Tensor::cat(vec![h_mvs.clone(), h_mono.clone()], 1)));
        let confidence = confidence.clone() + (estimate - confidence) * alpha;
        let iterate = Iterate {
            mvs: codec.decode(mvs_next.clone()),
            mono: codec.decode(mono_next.clone()),
            confidence: codec.squeeze(confidence.clone()),
        };
        (MdrState { h_mono, h_mvs, mvs: mvs_next, mono: mono_next, confidence }, iterate)
    }
}

/// Depths to MDR's working units u = (d − offset)/range and back, per sample (`[B, 1, 1, 1]` each).
#[derive(Clone, Debug)]
struct DepthCodec {
    offset: Tensor<4>,
    range: Tensor<4>,
}

impl DepthCodec {
    /// `[B, H, W]` depth → `[B, 1, H, W]` u.
    fn encode(&self, d: Tensor<3>) -> Tensor<4> {
        let [b, h, w] = d.dims();
        (d.reshape([b, 1, h, w]) - self.offset.clone()).div(self.range.clone())
    }

    /// `[B, 1, H, W]` u → `[B, H, W]` depth.
    fn decode(&self, u: Tensor<4>) -> Tensor<3> {
        self.squeeze(u * self.range.clone() + self.offset.clone())
    }

    /// `[B, 1, H, W]` → `[B, H, W]`.
    fn squeeze(&self, x: Tensor<4>) -> Tensor<3> {
        let [b, _, h, w] = x.dims();
        x.reshape([b, h, w])
    }
}

/// Both GRUs' input-gate shares of the iteration-invariant inputs, `[B, 3·hidden, H, W]` each.
#[derive(Clone, Debug)]
struct InvariantGates {
    /// MVS-GA's, from Enc_g of the geometry volume.
    geometry: Tensor<4>,
    /// Mono-GR's, from F_FPN^l.
    feature: Tensor<4>,
}

/// The recurrent state between iterations, in working units (`[B, ·, H, W]`).
#[derive(Clone, Debug)]
struct MdrState {
    h_mono: Tensor<4>,
    h_mvs: Tensor<4>,
    mvs: Tensor<4>,
    mono: Tensor<4>,
    confidence: Tensor<4>,
}

impl MdrState {
    fn parts(&self) -> [&Tensor<4>; 5] {
        [&self.h_mono, &self.h_mvs, &self.mvs, &self.mono, &self.confidence]
    }

    fn from_parts([h_mono, h_mvs, mvs, mono, confidence]: [Tensor<4>; 5]) -> Self {
        Self { h_mono, h_mvs, mvs, mono, confidence }
    }
}

struct MdrSetup {
    gates: InvariantGates,
    state: MdrState,
    mono_initial: Tensor<3>,
    codec: DepthCodec,
}

/// One iteration's outputs in dataset units, `[B, H, W]` each.
struct Iterate {
    mvs: Tensor<3>,
    mono: Tensor<3>,
    confidence: Tensor<3>,
}

impl Iterate {
    fn into_array(self) -> [Tensor<3>; 3] {
        [self.mvs, self.mono, self.confidence]
    }
}

impl MdrTrace {
    fn push(&mut self, iterate: Iterate) {
        self.mvs.push(iterate.mvs);
        self.mono.push(iterate.mono);
        self.confidence.push(iterate.confidence);
    }
}

impl MdrInput {
    fn without_autodiff(self) -> Self {
        Self {
            cost_volume_raw: self.cost_volume_raw.without_autodiff(),
            probability_volume: self.probability_volume.without_autodiff(),
            depth: self.depth.without_autodiff(),
            confidence: self.confidence.without_autodiff(),
            mono: self.mono.without_autodiff(),
            features: self.features.without_autodiff(),
            depth_min: self.depth_min.without_autodiff(),
            depth_max: self.depth_max.without_autodiff(),
            iterations: self.iterations,
        }
    }
}

/// MDR at one stage, rebuilt one iteration at a time in the backward pass (see [`crate::recompute`]).
struct MdrReplay<'a> {
    mdr: &'a Mdr,
    /// The stage's cut leaves: the setup is rebuilt from them last, giving their gradients.
    input: MdrInput,
    /// The gate shares as the untracked pass computed them (rebuilt only in the setup's backward pass).
    gates: InvariantGates,
    /// Iteration k's input state, k = 0..K, without autodiff.
    states: Vec<MdrState>,
    /// Iteration k's outputs (D^mvs, D^mono, C) as cuts.
    outputs: Vec<[CutId; 3]>,
    mono_initial_id: CutId,
}

impl Replay for MdrReplay<'_> {
    fn backward(&self, cuts: &mut Cuts, sink: &mut dyn FnMut(Gradients)) {
        let mdr = self.mdr;
        let leaf = |t: &Tensor<4>| Tensor::from_inner(t.clone()).require_grad();
        let gates = InvariantGates { geometry: leaf(&self.gates.geometry), feature: leaf(&self.gates.feature) };
        let codec = mdr.codec(&self.input);
        let (mut gate_grads, mut state_grads): ([Option<AnyTensor>; 2], [Option<AnyTensor>; 5]) = Default::default();
        for (state, ids) in self.states.iter().zip(&self.outputs).rev() {
            let leaves = MdrState::from_parts(state.parts().map(leaf));
            let (next, iterate) = mdr.iterate(&gates, &codec, leaves.clone());
            let outputs: Vec<AnyTensor> = iterate.into_array().into_iter().map(Cuttable::into_any).collect();
            let next: Vec<AnyTensor> = next.parts().map(|t| t.clone().into_any()).into_iter().collect();
            let pairs = outputs.iter().zip(ids.iter().map(|id| cuts.grad(*id)));
            let pairs = pairs.chain(next.iter().zip(state_grads.iter().map(Option::as_ref)));
            let Some(loss) = surrogate(pairs) else {
                state_grads = Default::default();
                continue;
            };
            drop((outputs, next));
            let grads = loss.backward();
            state_grads = leaves.parts().map(|t| t.clone().into_any().grad(&grads));
            for (sum, t) in gate_grads.iter_mut().zip([&gates.geometry, &gates.feature]) {
                if let Some(g) = t.clone().into_any().grad(&grads) {
                    AnyTensor::accumulate(sum, g);
                }
            }
            sink(grads);
        }
        // The setup last: from the stage's cut leaves to the gates, the initial state and D_0^mono.
        let setup = mdr.setup(self.input.clone());
        let outputs = [setup.gates.geometry.into_any(), setup.gates.feature.into_any()];
        let state: Vec<AnyTensor> = setup.state.parts().map(|t| t.clone().into_any()).into_iter().collect();
        let mono_initial = setup.mono_initial.into_any();
        let pairs = outputs.iter().zip(gate_grads.iter().map(Option::as_ref));
        let pairs = pairs.chain(state.iter().zip(state_grads.iter().map(Option::as_ref)));
        let pairs = pairs.chain([(&mono_initial, cuts.grad(self.mono_initial_id))]);
        if let Some(loss) = surrogate(pairs) {
            let grads = loss.backward();
            cuts.absorb(&grads);
            sink(grads);
        }
    }
}

#[cfg(test)]
mod tests;
