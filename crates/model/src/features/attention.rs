//! Multi-head attention (linear elu+1 as MVSFormer++, or softmax) and the pre-norm transformer block with
//! LayerScale that side-view attention stacks (paper App. A-1).

use burn::module::{Module, Param};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::elu;
use burn::tensor::{Device, Tensor};

/// How queries are matched to keys.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AttentionKind {
    /// φ(Q)(φ(K)ᵀV) / (φ(Q)·Σφ(K)) with φ = elu + 1: linear in the sequence lengths (MVSFormer++).
    #[serde(alias = "Linear")]
    Linear,
    /// softmax(QKᵀ/√d)V.
    #[serde(alias = "Softmax")]
    Softmax,
}

common::settings! {
/// Configuration of a [`MultiHeadAttention`].
pub struct MultiHeadAttentionConfig {
    /// Model width C.
    pub dim: usize => with_dim,
    /// Number of heads (C must divide by it).
    pub heads: usize => with_heads,
    /// Linear or softmax attention.
    pub kind: AttentionKind = AttentionKind::Linear => with_kind,
}
}

/// Multi-head attention with separate query, key and value projections.
#[derive(Module, Debug)]
pub struct MultiHeadAttention {
    /// Query projection, weight `[C, C]` (+ bias `[C]`).
    pub query: Linear,
    /// Key projection, weight `[C, C]`.
    pub key: Linear,
    /// Value projection, weight `[C, C]`.
    pub value: Linear,
    /// Output projection, weight `[C, C]`.
    pub output: Linear,
    /// Number of heads.
    pub heads: usize,
    /// Linear or softmax.
    #[module(skip)]
    pub kind: AttentionKind,
}

impl MultiHeadAttentionConfig {
    /// Builds the attention on `device`.
    pub fn init(&self, device: &Device) -> MultiHeadAttention {
        assert!(
            self.dim.is_multiple_of(self.heads),
            "attention width {} not divisible by {} heads",
            self.dim,
            self.heads
        );
        let lin = || LinearConfig::new(self.dim, self.dim).init(device);
        MultiHeadAttention { query: lin(), key: lin(), value: lin(), output: lin(), heads: self.heads, kind: self.kind }
    }
}

impl MultiHeadAttention {
    /// Queries `x [B, N_q, C]` attend to `context [B, N_k, C]` → `[B, N_q, C]`.
    pub fn forward(&self, x: Tensor<3>, context: Tensor<3>) -> Tensor<3> {
        let [b, nq, c] = x.dims();
        let nk = context.dims()[1];
        let (h, d) = (self.heads, c / self.heads);
        let split = |t: Tensor<3>, n: usize| t.reshape([b, n, h, d]).swap_dims(1, 2); // [B, h, n, d]
        let q = split(self.query.forward(x), nq);
        let k = split(self.key.forward(context.clone()), nk);
        let v = split(self.value.forward(context), nk);
        let out = match self.kind {
            AttentionKind::Linear => {
                let q = elu(q, 1.0).add_scalar(1.0);
                let k = elu(k, 1.0).add_scalar(1.0);
                // Σ_n φ(k_n) v_nᵀ per head: [B, h, d, d]; the normaliser φ(q)·Σ_n φ(k_n): [B, h, N_q, 1].
                let kv = k.clone().swap_dims(2, 3).matmul(v);
                let norm = q.clone().matmul(k.sum_dim(2).swap_dims(2, 3)).add_scalar(1e-6);
                q.matmul(kv).div(norm)
            }
            AttentionKind::Softmax => kernels::attention::attention(q, k, v),
        };
        self.output.forward(out.swap_dims(1, 2).reshape([b, nq, c]))
    }
}

common::settings! {
/// Configuration of an [`AttentionBlock`].
pub struct AttentionBlockConfig {
    /// Model width C.
    pub dim: usize => with_dim,
    /// Number of heads.
    pub heads: usize => with_heads,
    /// Whether queries attend to a separate context (cross-attention, with its own norm).
    pub cross: bool => with_cross,
    /// Linear or softmax attention.
    pub kind: AttentionKind = AttentionKind::Linear => with_kind,
    /// Hidden width of the MLP as a multiple of C.
    pub mlp_ratio: usize = 4 => with_mlp_ratio,
    /// Initial LayerScale value.
    pub layer_scale_init: f64 = 1.0 => with_layer_scale_init,
    /// LayerNorm epsilon.
    pub norm_eps: f64 = 1e-6 => with_norm_eps,
}
}

/// Pre-norm transformer block: x += γ₁·Attn(LN(x), LN(ctx)); x += γ₂·MLP(LN(x)).
#[derive(Module, Debug)]
pub struct AttentionBlock {
    /// Norm of the queries.
    pub norm_query: LayerNorm,
    /// Norm of the context (cross-attention only).
    pub norm_context: Option<LayerNorm>,
    /// The attention.
    pub attention: MultiHeadAttention,
    /// LayerScale γ₁, `[C]`.
    pub scale_attention: Param<Tensor<1>>,
    /// Norm before the MLP.
    pub norm_mlp: LayerNorm,
    /// MLP expansion, weight `[C, r·C]`.
    pub fc1: Linear,
    /// MLP contraction, weight `[r·C, C]`.
    pub fc2: Linear,
    /// LayerScale γ₂, `[C]`.
    pub scale_mlp: Param<Tensor<1>>,
}

impl AttentionBlockConfig {
    /// Builds the block on `device`.
    pub fn init(&self, device: &Device) -> AttentionBlock {
        let norm = || LayerNormConfig::new(self.dim).with_epsilon(self.norm_eps).init(device);
        let scale = || Param::from_tensor(Tensor::full([self.dim], self.layer_scale_init, device));
        AttentionBlock {
            norm_query: norm(),
            norm_context: self.cross.then(norm),
            attention: MultiHeadAttentionConfig::new(self.dim, self.heads).with_kind(self.kind).init(device),
            scale_attention: scale(),
            norm_mlp: norm(),
            fc1: LinearConfig::new(self.dim, self.dim * self.mlp_ratio).init(device),
            fc2: LinearConfig::new(self.dim * self.mlp_ratio, self.dim).init(device),
            scale_mlp: scale(),
        }
    }
}

impl AttentionBlock {
    /// `x [B, N_q, C]`, `context [B, N_k, C]` (ignored by a self-attention block) → `[B, N_q, C]`.
    pub fn forward(&self, x: Tensor<3>, context: Option<Tensor<3>>) -> Tensor<3> {
        let q = self.norm_query.forward(x.clone());
        let ctx = match (&self.norm_context, context) {
            (Some(norm), Some(ctx)) => norm.forward(ctx),
            _ => q.clone(),
        };
        let gamma1 = self.scale_attention.val().unsqueeze::<3>();
        let x = x + self.attention.forward(q, ctx).mul(gamma1);
        let hidden = kernels::activation::gelu(self.fc1.forward(self.norm_mlp.forward(x.clone())));
        let gamma2 = self.scale_mlp.val().unsqueeze::<3>();
        x + self.fc2.forward(hidden).mul(gamma2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    /// Explicit per-element reference of elu+1 linear attention for one head.
    fn linear_attention_reference(q: &[f32], k: &[f32], v: &[f32], nq: usize, nk: usize, d: usize) -> Vec<f32> {
        let phi = |x: f32| if x > 0.0 { x + 1.0 } else { x.exp() };
        let mut out = vec![0f32; nq * d];
        for i in 0..nq {
            let weights: Vec<f32> =
                (0..nk).map(|j| (0..d).map(|c| phi(q[i * d + c]) * phi(k[j * d + c])).sum()).collect();
            let total: f32 = weights.iter().sum::<f32>() + 1e-6;
            for c in 0..d {
                out[i * d + c] = (0..nk).map(|j| weights[j] * v[j * d + c]).sum::<f32>() / total;
            }
        }
        out
    }

    #[test]
    fn linear_attention_matches_its_definition() {
        for device in crate::test_support::devices() {
            let mut attn = MultiHeadAttentionConfig::new(4, 1).init(&device);
            // Identity projections without bias expose the kernel itself.
            let eye = || Param::from_tensor(Tensor::<2>::eye(4, &device));
            let zero = || Some(Param::from_tensor(Tensor::<1>::zeros([4], &device)));
            for lin in [&mut attn.query, &mut attn.key, &mut attn.value, &mut attn.output] {
                lin.weight = eye();
                lin.bias = zero();
            }
            let x = Tensor::<3>::random([1, 3, 4], Distribution::Normal(0.0, 1.0), &device);
            let ctx = Tensor::<3>::random([1, 5, 4], Distribution::Normal(0.0, 1.0), &device);
            let got: Vec<f32> = attn.forward(x.clone(), ctx.clone()).to_data().try_to_vec().unwrap();
            let xv: Vec<f32> = x.to_data().try_to_vec().unwrap();
            let cv: Vec<f32> = ctx.to_data().try_to_vec().unwrap();
            let expect = linear_attention_reference(&xv, &cv, &cv, 3, 5, 4);
            for (g, e) in got.iter().zip(&expect) {
                assert!((g - e).abs() < 1e-4, "{got:?} vs {expect:?}");
            }
        }
    }

    #[test]
    fn softmax_attention_of_identical_keys_returns_their_value() {
        let device = Device::flex();
        let attn = MultiHeadAttentionConfig::new(8, 2).with_kind(AttentionKind::Softmax).init(&device);
        // One context token repeated: every query's output is Out(Value(token)), whatever the scores.
        let token = Tensor::<3>::random([1, 1, 8], Distribution::Default, &device);
        let ctx = token.clone().repeat_dim(1, 6);
        let x = Tensor::<3>::random([1, 3, 8], Distribution::Default, &device);
        let got = attn.forward(x, ctx);
        let expect = attn.output.forward(attn.value.forward(token)).repeat_dim(1, 3);
        got.to_data().assert_approx_eq::<f32>(&expect.to_data(), burn::tensor::Tolerance::absolute(1e-5));
    }

    #[test]
    fn block_with_zero_layer_scale_is_the_identity() {
        let device = crate::test_support::ndarray();
        let block = AttentionBlockConfig::new(8, 2, true).with_layer_scale_init(0.0).init(&device);
        let x = Tensor::<3>::random([2, 5, 8], Distribution::Default, &device);
        let ctx = Tensor::<3>::random([2, 7, 8], Distribution::Default, &device);
        let y = block.forward(x.clone(), Some(ctx));
        y.to_data().assert_approx_eq::<f32>(&x.to_data(), burn::tensor::Tolerance::absolute(1e-6));
    }
}
