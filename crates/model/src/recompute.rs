//! Backpropagation with MDR recomputed in the backward pass (DESIGN.md "Training memory").
//!
//! MDR's K iterations per stage hold most of a training step's autodiff graph. With a [`Tape`], the forward
//! pass runs MDR without autodiff and keeps only each iteration's input state; the backward pass rebuilds one
//! iteration's graph at a time, in reverse, as RAFT-style trainers do with a checkpoint per iteration. The
//! gradients are those of one `backward()` over the whole network (tested), up to float summation order.
//!
//! How, without a custom autodiff op (written before we used burn's `#[backend_extension]`, see
//! `kernels::flex_autodiff`): the network is cut into
//! segments at the tensors one part hands to the next. A cut tensor's consumers get a fresh leaf of the same
//! values. The loss's own `backward()` stops at those leaves; then the segments run backward in reverse order,
//! each on the surrogate Σ_outputs ⟨output, ∂L/∂output⟩, whose gradients with respect to the segment's parameters
//! and input leaves are exactly the chain rule's. Kept segments (everything but MDR) keep their forward graph
//! until their turn; replayed ones (MDR) rebuild theirs.
//!
//! Every replayed segment's outputs should reach the loss: burn frees a graph only when a backward pass consumes
//! it, and a tape whose MDR iterates get no gradient leaves parts of the step's graph behind (measured: ~260 MB
//! per step at 128×192 with a loss on the logits only). The trainer therefore uses a tape only while L_mut
//! weighs every iterate.

use burn::tensor::{Gradients, Tensor};

/// A tensor of one of the ranks found at the network's cuts.
#[derive(Clone, Debug)]
pub enum AnyTensor {
    /// `[B, H, W]` maps.
    R3(Tensor<3>),
    /// `[B, C, H, W]` features, volumes without groups, hypotheses.
    R4(Tensor<4>),
    /// `[B, G, D, H, W]` cost volumes.
    R5(Tensor<5>),
}

/// The tensor ranks a [`Tape`] can cut.
pub trait Cuttable: Clone {
    /// Wraps the tensor.
    fn into_any(self) -> AnyTensor;
    /// Unwraps a tensor of this rank.
    fn from_any(any: AnyTensor) -> Self;
}

macro_rules! cuttable {
    ($($d:literal => $v:ident),*) => {$(
        impl Cuttable for Tensor<$d> {
            fn into_any(self) -> AnyTensor {
                AnyTensor::$v(self)
            }
            fn from_any(any: AnyTensor) -> Self {
                match any {
                    AnyTensor::$v(t) => t,
                    _ => unreachable!("a cut returns the rank it was given"),
                }
            }
        }
    )*};
}
cuttable!(3 => R3, 4 => R4, 5 => R5);

impl AnyTensor {
    /// Whether the tensor is part of a recorded autodiff graph.
    pub fn is_tracked(&self) -> bool {
        match self {
            AnyTensor::R3(t) => t.is_tracked(),
            AnyTensor::R4(t) => t.is_tracked(),
            AnyTensor::R5(t) => t.is_tracked(),
        }
    }

    /// The retained gradient of this leaf in `grads` (without autodiff), if any.
    pub fn grad(&self, grads: &Gradients) -> Option<AnyTensor> {
        match self {
            AnyTensor::R3(t) => t.grad(grads).map(AnyTensor::R3),
            AnyTensor::R4(t) => t.grad(grads).map(AnyTensor::R4),
            AnyTensor::R5(t) => t.grad(grads).map(AnyTensor::R5),
        }
    }

    /// ⟨self, weight⟩ = Σ self ⊙ weight, `[1]`, differentiable in `self`; `weight` is a constant of the same rank.
    pub fn dot(&self, weight: &AnyTensor) -> Tensor<1> {
        match (self, weight) {
            (AnyTensor::R3(a), AnyTensor::R3(w)) => (a.clone() * w.clone()).sum(),
            (AnyTensor::R4(a), AnyTensor::R4(w)) => (a.clone() * w.clone()).sum(),
            (AnyTensor::R5(a), AnyTensor::R5(w)) => (a.clone() * w.clone()).sum(),
            _ => unreachable!("a cut's gradient has the cut's rank"),
        }
    }

    /// Adds `grad` to the running sum `sum`.
    pub fn accumulate(sum: &mut Option<AnyTensor>, grad: AnyTensor) {
        *sum = Some(match sum.take() {
            Some(s) => s.add(grad),
            None => grad,
        });
    }

    fn add(self, other: AnyTensor) -> AnyTensor {
        match (self, other) {
            (AnyTensor::R3(a), AnyTensor::R3(b)) => AnyTensor::R3(a + b),
            (AnyTensor::R4(a), AnyTensor::R4(b)) => AnyTensor::R4(a + b),
            (AnyTensor::R5(a), AnyTensor::R5(b)) => AnyTensor::R5(a + b),
            _ => unreachable!("a cut's gradients share its rank"),
        }
    }
}

/// Σ ⟨output, gradient⟩ over the tracked outputs that have a gradient; `None` when none has (nothing flows
/// back through this segment).
pub fn surrogate<'t>(pairs: impl IntoIterator<Item = (&'t AnyTensor, Option<&'t AnyTensor>)>) -> Option<Tensor<1>> {
    pairs
        .into_iter()
        .filter(|(output, _)| output.is_tracked())
        .filter_map(|(output, grad)| grad.map(|g| output.dot(g)))
        .reduce(|a, b| a + b)
}

/// A fresh leaf (requires grad) with the values of `t`, for the consumers of a cut.
fn leaf<T: Cuttable>(t: T) -> (T, AnyTensor) {
    let fresh = match t.clone().into_any() {
        AnyTensor::R3(x) => AnyTensor::R3(x.autodiff().detach().require_grad()),
        AnyTensor::R4(x) => AnyTensor::R4(x.autodiff().detach().require_grad()),
        AnyTensor::R5(x) => AnyTensor::R5(x.autodiff().detach().require_grad()),
    };
    (T::from_any(fresh.clone()), fresh)
}

/// Identifies one cut of a [`Tape`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CutId(usize);

struct Cut {
    segment: usize,
    /// The tracked tensor the segment produced; `None` for a replayed segment's outputs (the replay rebuilds it).
    source: Option<AnyTensor>,
    leaf: AnyTensor,
    grad: Option<AnyTensor>,
}

/// The cuts of a tape and their gradients so far: what a [`Replay`] reads and adds to.
pub struct Cuts {
    cuts: Vec<Cut>,
}

impl Cuts {
    /// ∂L/∂(cut `id`) accumulated from every backward pass so far.
    pub fn grad(&self, id: CutId) -> Option<&AnyTensor> {
        self.cuts[id.0].grad.as_ref()
    }

    /// Adds the gradients `grads` holds for every cut's leaf.
    pub fn absorb(&mut self, grads: &Gradients) {
        for cut in &mut self.cuts {
            if let Some(g) = cut.leaf.grad(grads) {
                AnyTensor::accumulate(&mut cut.grad, g);
            }
        }
    }
}

/// A segment whose graph is rebuilt in the backward pass.
pub trait Replay {
    /// Rebuilds the segment's graph, runs its backward passes with the gradients of its outputs in `cuts`, adds
    /// the gradients of its input leaves to `cuts` and hands every pass's gradients to `sink`.
    fn backward(&self, cuts: &mut Cuts, sink: &mut dyn FnMut(Gradients));
}

enum Segment<'a> {
    Kept,
    Replayed(Box<dyn Replay + 'a>),
}

/// The segments of one forward pass, in order, and the cuts between them (see the module docs).
pub struct Tape<'a> {
    cuts: Cuts,
    segments: Vec<Segment<'a>>,
}

impl Default for Tape<'_> {
    fn default() -> Self {
        Self::new()
    }
}

impl<'a> Tape<'a> {
    /// An empty tape.
    pub fn new() -> Self {
        Self { cuts: Cuts { cuts: Vec::new() }, segments: Vec::new() }
    }

    /// Opens a segment whose forward graph is kept until its backward pass.
    pub fn open_kept(&mut self) {
        self.segments.push(Segment::Kept);
    }

    /// Cuts `t`, an output of the open kept segment: returns the leaf its consumers use instead (`t` itself
    /// when no gradient can flow through it: it has no graph).
    pub fn cut<T: Cuttable>(&mut self, t: T) -> T {
        assert!(matches!(self.segments.last(), Some(Segment::Kept)), "a cut needs an open kept segment");
        let segment = self.segments.len() - 1;
        let source = t.clone().into_any();
        if !source.is_tracked() {
            return t;
        }
        let (consumer, leaf) = leaf(t);
        self.cuts.cuts.push(Cut { segment, source: Some(source), leaf, grad: None });
        consumer
    }

    /// A leaf holding `value` (computed without autodiff; it joins autodiff with the default strategy, so a tape
    /// and burn's gradient checkpointing do not mix) as an output of the replayed segment about to be
    /// pushed: its consumers use the returned leaf, the replay reads its gradient through the id.
    pub fn replayed_output<T: Cuttable>(&mut self, value: T) -> (CutId, T) {
        let segment = self.segments.len();
        let (consumer, leaf) = leaf(value);
        self.cuts.cuts.push(Cut { segment, source: None, leaf, grad: None });
        (CutId(self.cuts.cuts.len() - 1), consumer)
    }

    /// Appends a replayed segment (after its outputs were registered with [`Self::replayed_output`]).
    pub fn push_replay(&mut self, replay: Box<dyn Replay + 'a>) {
        self.segments.push(Segment::Replayed(replay));
    }

    /// Backpropagates `loss` (a function of the cut leaves and of tensors past the last segment) through every
    /// segment; each backward pass's gradients go to `sink`, in order. Summing the parameters' gradients over
    /// them gives `loss.backward()`'s.
    pub fn backward(mut self, loss: Tensor<1>, sink: &mut dyn FnMut(Gradients)) {
        let grads = loss.backward();
        drop(loss);
        self.cuts.absorb(&grads);
        sink(grads);
        while let Some(segment) = self.segments.pop() {
            let index = self.segments.len();
            match segment {
                Segment::Kept => {
                    let pairs = self.cuts.cuts.iter().filter(|c| c.segment == index);
                    let loss = surrogate(pairs.filter_map(|c| c.source.as_ref().map(|s| (s, c.grad.as_ref()))));
                    // The segment's outputs are done with: their graph goes with this backward pass.
                    for cut in self.cuts.cuts.iter_mut().filter(|c| c.segment == index) {
                        cut.source = None;
                    }
                    if let Some(loss) = loss {
                        let grads = loss.backward();
                        self.cuts.absorb(&grads);
                        sink(grads);
                    }
                }
                Segment::Replayed(replay) => replay.backward(&mut self.cuts, sink),
            }
            // Later segments' cuts are read no more.
            for cut in self.cuts.cuts.iter_mut().filter(|c| c.segment >= index) {
                cut.grad = None;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{Rng, to_vec};
    use burn::tensor::Device;

    /// A replayed segment y = x² · p (p a parameter leaf), rebuilt in the backward pass.
    struct Square {
        x: Tensor<3>,
        p: Tensor<3>,
        y: CutId,
    }

    impl Replay for Square {
        fn backward(&self, cuts: &mut Cuts, sink: &mut dyn FnMut(Gradients)) {
            let y = (self.x.clone() * self.x.clone() * self.p.clone()).into_any();
            if let Some(loss) = surrogate([(&y, cuts.grad(self.y))]) {
                let grads = loss.backward();
                cuts.absorb(&grads);
                sink(grads);
            }
        }
    }

    #[test]
    fn segments_give_the_gradients_of_one_backward_pass() {
        // a → (kept: b = sin(a)·q, c = b + a) → (replayed: y = c²·p) → loss = Σ (y·b + c); a, p, q parameters.
        // The hand-derived chain rule against the tape, and both against one plain backward pass.
        let device = Device::flex().autodiff();
        let mut rng = Rng::new(3);
        let a = rng.tensor([1, 2, 3], -1.0, 1.0, &device).require_grad();
        let p = rng.tensor([1, 2, 3], 0.5, 1.5, &device).require_grad();
        let q = rng.tensor([1, 2, 3], 0.5, 1.5, &device).require_grad();
        let forward = |tape: Option<&mut Tape<'_>>| {
            let b = a.clone().sin() * q.clone();
            let c = b.clone() + a.clone();
            match tape {
                None => {
                    let y = c.clone() * c.clone() * p.clone();
                    (y * b.clone() + c).sum()
                }
                Some(tape) => {
                    tape.open_kept();
                    let (b, c) = (tape.cut(b), tape.cut(c));
                    let (id, y) = tape.replayed_output((c.clone() * c.clone() * p.clone()).inner());
                    tape.push_replay(Box::new(Square { x: c.clone(), p: p.clone(), y: id }));
                    (y * b + c).sum()
                }
            }
        };
        let plain = forward(None).backward();
        let mut tape = Tape::new();
        let loss = forward(Some(&mut tape));
        let mut passes = Vec::new();
        tape.backward(loss, &mut |g| passes.push(g));
        assert_eq!(passes.len(), 3, "the loss, the replayed segment, the kept segment");
        let summed = |t: &Tensor<3>| {
            let parts: Vec<Vec<f32>> = passes.iter().filter_map(|g| t.grad(g)).map(|g| to_vec(&g)).collect();
            (0..6).map(|i| parts.iter().map(|v| v[i]).sum::<f32>()).collect::<Vec<f32>>()
        };
        let (av, pv, qv) = (to_vec(&a), to_vec(&p), to_vec(&q));
        let (ga, gp, gq) = (summed(&a), summed(&p), summed(&q));
        for i in 0..6 {
            let (a, p, q) = (av[i] as f64, pv[i] as f64, qv[i] as f64);
            let (b, c) = (a.sin() * q, a.sin() * q + a);
            // L = c²·p·b + c: ∂L/∂c = 2c·p·b + 1, ∂L/∂b = c²·p; b = sin(a)·q, c = b + a.
            let (dc, db) = (2.0 * c * p * b + 1.0, c * c * p);
            let want = [(dc + db) * a.cos() * q + dc, c * c * b, (dc + db) * a.sin()];
            for (name, w, g) in [("a", want[0], ga[i]), ("p", want[1], gp[i]), ("q", want[2], gq[i])] {
                assert!(
                    (w - g as f64).abs() <= 1e-5 * w.abs().max(1.0),
                    "∂L/∂{name}[{i}]: {g} with the tape, {w} by hand"
                );
            }
        }
        for (name, t) in [("a", &a), ("p", &p), ("q", &q)] {
            let want = to_vec(&t.grad(&plain).unwrap());
            for (w, g) in want.iter().zip(summed(t)) {
                assert!((w - g).abs() <= 1e-5 * w.abs().max(1.0), "∂L/∂{name}: {g} with the tape, {w} without");
            }
        }
    }
}
