//! Depth-bin tokenisation and the bidirectional pixel–bin attention of Cost-Crafter (paper §III-A).
//!
//! S = D·H1·W1 pixel features attend to M ≪ S bin tokens and back; every matrix is S × M, never S × S.
//! The ordinal bias enters through augmented Q/K/V channels, so the attention itself stays a plain softmax.

use burn::module::{Module, Param};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::{log_softmax, softmax, softplus};
use burn::tensor::{Int, Tensor};

/// Score given to masked keys: far below any real score, and finite, so no inf − inf arises.
const MASKED_SCORE: f64 = -1e9;

/// How the ordinal bias between a pixel's bin m_p and bin j enters the attention scores (our choice).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OrdinalBias {
    /// −μ(m_p − j)² (up to a per-row constant softmax cancels): favours bins near the pixel's own. One more
    /// augmented channel than `Product` (Q̃ gets 1, K̃ gets −μ·k², Ṽ gets 0, k the key's bin).
    #[serde(alias = "Quadratic")]
    Quadratic,
    /// The paper's literal 2μ·m_p·j, from b_pix = m_p·√(2μ) and b_bin = j·√(2μ): monotone in j, so it pushes
    /// every pixel toward the last bin.
    #[serde(alias = "Product")]
    Product,
}

/// How pass 2's bin → pixel weights W [M, S] are broadcast back to the pixels (our choice, DESIGN.md "Choices").
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Broadcast {
    /// Each pixel's column of W divided by its sum over the (non-empty) bins: a convex combination of the bin
    /// outputs, independent of the resolution.
    #[serde(alias = "Renormalised")]
    Renormalised,
    /// The paper's literal F̃ = Wᵀ F_b→p: each pixel's weights sum to about M/S.
    #[serde(alias = "Literal")]
    Literal,
}

common::settings! {
/// Configuration of [`BinAttention`].
pub struct BinAttentionConfig {
    /// Form of the ordinal bias.
    pub ordinal_bias: OrdinalBias = OrdinalBias::Quadratic => with_ordinal_bias,
    /// Form of the bin → pixel broadcast.
    pub broadcast: Broadcast = Broadcast::Renormalised => with_broadcast,
    /// Initial bias strength μ = softplus(ρ) (the paper's μ_rel).
    pub mu_init: f64 = 0.1 => with_mu_init,
    /// One set of LP_Q, LP_K, LP_V for both passes (the paper's "shared cross-attention"); `false` gives each
    /// pass its own.
    pub shared_projections: bool = true => with_shared_projections,
    /// ε of the masked average pooling, (one-hotᵀ F)/(counts + ε).
    pub epsilon: f64 = 1e-6 => with_epsilon,
}
}

/// LP_Q, LP_K, LP_V: the learned linear projections of one attention pass.
#[derive(Module, Debug)]
pub struct Projections {
    /// LP_Q, weight `[C, C]`.
    pub query: Linear,
    /// LP_K, weight `[C, C]`.
    pub key: Linear,
    /// LP_V, weight `[C, C]`.
    pub value: Linear,
}

/// Pixel → bin and bin → pixel cross-attention with residual LayerNorms (paper §III-A passes 1 and 2).
#[derive(Module, Debug)]
pub struct BinAttention {
    /// Projections of pass 1 (and of pass 2 when shared).
    pub pixel_to_bin: Projections,
    /// Projections of pass 2 when not shared.
    pub bin_to_pixel: Option<Projections>,
    /// ρ, `[1]`; μ = softplus(ρ) ≥ 0.
    pub rho: Param<Tensor<1>>,
    /// LN of the bin-token update T' = LN(T + …), over C.
    pub token_norm: LayerNorm,
    /// LN of the output F_attn = LN(F + F̃), over C.
    pub pixel_norm: LayerNorm,
    #[module(skip)]
    ordinal_bias: OrdinalBias,
    #[module(skip)]
    broadcast: Broadcast,
    #[module(skip)]
    epsilon: f64,
}

/// What one augmented attention computed.
#[derive(Clone, Debug)]
pub struct Attended {
    /// `[B, Nq, C]`: softmax(Q̃K̃ᵀ/√(C+1))Ṽ, sliced to the first C channels.
    pub output: Tensor<3>,
    /// `[B, Nq, Nk]`: log of the attention weights (each row a log-softmax over the keys).
    pub log_weights: Tensor<3>,
}

/// [`BinAttention::forward_traced`]'s result: the features and the weights that made them.
#[derive(Clone, Debug)]
pub struct BinAttentionTrace {
    /// `[B, S, C]`: F_attn.
    pub features: Tensor<3>,
    /// `[B, S, M]`: pass 1's weights of each pixel over the bins (empty bins 0).
    pub pixel_to_bin_weights: Tensor<3>,
    /// `[B, S, M]`: the weights with which each pixel receives the bin outputs F_b→p (empty bins 0).
    pub broadcast_weights: Tensor<3>,
}

impl ProjectionsConfig {
    /// LP_Q, LP_K, LP_V, each C → C.
    pub fn init(&self, device: &burn::tensor::Device) -> Projections {
        let linear = || LinearConfig::new(self.channels, self.channels).init(device);
        Projections { query: linear(), key: linear(), value: linear() }
    }
}

common::settings! {
/// Configuration of [`Projections`].
pub struct ProjectionsConfig {
    /// C.
    pub channels: usize => with_channels,
}
}

impl BinAttentionConfig {
    /// A [`BinAttention`] over `channels` = C, the channels of the flattened volume F `[S, C]`, with μ = `mu_init`.
    pub fn init(&self, channels: usize, device: &burn::tensor::Device) -> BinAttention {
        let projections = ProjectionsConfig::new(channels);
        // softplus⁻¹(μ) = ln(e^μ − 1).
        let rho = (self.mu_init.exp() - 1.0).ln();
        BinAttention {
            pixel_to_bin: projections.init(device),
            bin_to_pixel: (!self.shared_projections).then(|| projections.init(device)),
            rho: Param::from_tensor(Tensor::from_floats([rho as f32], device)),
            token_norm: LayerNormConfig::new(channels).init(device),
            pixel_norm: LayerNormConfig::new(channels).init(device),
            ordinal_bias: self.ordinal_bias,
            broadcast: self.broadcast,
            epsilon: self.epsilon,
        }
    }
}

impl BinAttention {
    /// μ = softplus(ρ), `[1]`.
    pub fn mu(&self) -> Tensor<1> {
        softplus(self.rho.val(), 1.0)
    }

    /// F_attn from F and the pixels' bins (paper §III-A).
    ///
    /// `features [B, S, C]`, `bins [B, S]` (0-based bin ids < `num_bins`) -> `[B, S, C]`.
    pub fn forward(&self, features: Tensor<3>, bins: Tensor<2, Int>, num_bins: usize) -> Tensor<3> {
        self.forward_traced(features, bins, num_bins).features
    }

    /// [`forward`](Self::forward), also returning the attention weights of both passes.
    pub fn forward_traced(&self, features: Tensor<3>, bins: Tensor<2, Int>, num_bins: usize) -> BinAttentionTrace {
        let [b, s, _] = features.dims();
        let device = features.device();
        let bins = bins.float();
        // [B, S, M] one-hot, [B, M, S] its transpose, [B, M, 1] counts. By comparison with the bin ids rather
        // than burn's `one_hot`, whose range check reads the ids back to the host twice (a device sync on a GPU);
        // `bin_mask` already clamps them to 0..M.
        let ids = Tensor::<1, Int>::arange(0..num_bins as i64, &device).float().reshape([1, 1, num_bins]);
        let one_hot: Tensor<3> =
            bins.clone().unsqueeze_dim::<3>(2).expand([b, s, num_bins]).equal(ids.expand([b, s, num_bins])).float();
        let one_hot_t = one_hot.swap_dims(1, 2);
        let counts = one_hot_t.clone().sum_dim(2);
        // [B, 1, M]: MASKED_SCORE at empty bins, 0 elsewhere (added to scores, broadcast over the queries).
        let empty_penalty = counts.clone().lower_equal_elem(0.0).float().swap_dims(1, 2).mul_scalar(MASKED_SCORE);
        let denominator = counts.add_scalar(self.epsilon);
        // T_bin = (one-hotᵀ F)/(counts + ε), [B, M, C]; empty bins are 0.
        let tokens = one_hot_t.clone().matmul(features.clone()).div(denominator.clone());

        // Ordinal coordinates: the paper's 1-based m_p [B, S] and j = 1..M [B, M].
        let pixel_ord = bins.add_scalar(1.0);
        let bin_ord =
            Tensor::<1, Int>::arange(1..num_bins as i64 + 1, &device).float().unsqueeze_dim::<2>(0).repeat_dim(0, b);

        // Pass 1, pixel → bin: F_p→b = Attn(F, T, T); empty bins are no key.
        let pass1 = self.attend(
            &self.pixel_to_bin,
            features.clone(),
            tokens.clone(),
            pixel_ord.clone(),
            bin_ord.clone(),
            Some(empty_penalty.clone()),
        );
        // T' = LN(T + (one-hotᵀ F_p→b)/(counts + ε)).
        let tokens = self.token_norm.forward(tokens + one_hot_t.matmul(pass1.output).div(denominator));

        // Pass 2, bin → pixel: F_b→p = Attn(T', F, F), weights W [B, M, S].
        let projections = self.bin_to_pixel.as_ref().unwrap_or(&self.pixel_to_bin);
        let pass2 = self.attend(projections, tokens, features.clone(), bin_ord, pixel_ord, None);
        // Empty bins are no query: their rows of W are dropped before the broadcast.
        let log_w_t = pass2.log_weights.swap_dims(1, 2); // [B, S, M]
        let broadcast_weights = match self.broadcast {
            // W[j, p]/Σ_j' W[j', p] = softmax over j of log W[j, p]: exact, with no underflowing sum.
            Broadcast::Renormalised => softmax(log_w_t + empty_penalty, 2),
            Broadcast::Literal => log_w_t.exp().mul(empty_penalty.equal_elem(0.0).float()),
        };
        let spread = broadcast_weights.clone().matmul(pass2.output); // F̃ = Wᵀ F_b→p, [B, S, C]
        BinAttentionTrace {
            features: self.pixel_norm.forward(features + spread),
            pixel_to_bin_weights: pass1.log_weights.exp(),
            broadcast_weights,
        }
    }

    /// Attn(Q, K, V) with the ordinal bias in augmented channels (paper §III-A):
    /// Q̃ = [LP_Q(Q), b_q, (1)], K̃ = [LP_K(K), b_k, (−μ·k²)], Ṽ = [LP_V(V), 0, (0)],
    /// softmax(Q̃K̃ᵀ/√(C+1))Ṽ sliced to its first C channels. b = ordinal coordinate × √(2μ); the bracketed
    /// channel is the `Quadratic` form's. The scale stays √(C+1) in both forms, so μ means the same in each.
    ///
    /// `queries [B, Nq, C]`, `keys_values [B, Nk, C]`, `query_ord [B, Nq]`, `key_ord [B, Nk]`,
    /// `key_penalty [B, 1, Nk]` (added to the scores: 0, or `MASKED_SCORE` for a masked key) -> output
    /// `[B, Nq, C]`, log-weights `[B, Nq, Nk]`.
    pub fn attend(
        &self,
        projections: &Projections,
        queries: Tensor<3>,
        keys_values: Tensor<3>,
        query_ord: Tensor<2>,
        key_ord: Tensor<2>,
        key_penalty: Option<Tensor<3>>,
    ) -> Attended {
        let [_, _, c] = queries.dims();
        let mu = self.mu().reshape([1, 1, 1]);
        let root = mu.clone().mul_scalar(2.0).sqrt();
        let q = projections.query.forward(queries);
        let k = projections.key.forward(keys_values.clone());
        let v = projections.value.forward(keys_values);
        let query_ord = query_ord.unsqueeze_dim::<3>(2); // [B, Nq, 1]
        let key_ord = key_ord.unsqueeze_dim::<3>(2); // [B, Nk, 1]
        let b_q = query_ord.clone().mul(root.clone());
        let b_k = key_ord.clone().mul(root);
        let (q_aug, k_aug) = match self.ordinal_bias {
            OrdinalBias::Product => (Tensor::cat(vec![q, b_q], 2), Tensor::cat(vec![k, b_k], 2)),
            OrdinalBias::Quadratic => {
                let quad = key_ord.square().mul(mu).neg();
                (Tensor::cat(vec![q, b_q, query_ord.ones_like()], 2), Tensor::cat(vec![k, b_k, quad], 2))
            }
        };
        let [bv, nk, _] = v.dims();
        let extra = q_aug.dims()[2] - c;
        let v_aug = Tensor::cat(vec![v.clone(), Tensor::zeros([bv, nk, extra], &v.device())], 2);

        let scores = q_aug.matmul(k_aug.swap_dims(1, 2)).div_scalar(((c + 1) as f64).sqrt());
        let scores = match key_penalty {
            Some(penalty) => scores + penalty,
            None => scores,
        };
        let log_weights = log_softmax(scores, 2);
        let output = log_weights.clone().exp().matmul(v_aug).narrow(2, 0, c);
        Attended { output, log_weights }
    }
}

#[cfg(test)]
mod tests;
