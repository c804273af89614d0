//! Helpers for the tests of this crate and of the crates above it (not an API: hidden from the docs): the CPU
//! devices every test runs on, and reproducible host-side random data (the same values on every device, unlike a
//! device's own RNG).

use burn::tensor::{Device, Tensor, TensorData};

/// The CPU devices every kernel and model test runs on: ndarray, then flex.
pub fn devices() -> Vec<Device> {
    vec![ndarray(), Device::flex()]
}

/// The ndarray device: deprecated in burn 0.22 but a backend the project supports, so its tests name it here once.
#[allow(deprecated)]
pub fn ndarray() -> Device {
    Device::ndarray()
}

/// A small deterministic generator (SplitMix64), so tests see the same numbers on every device.
pub struct Rng(u64);

impl Rng {
    /// A generator with the given seed.
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * ((self.next_u64() >> 40) as f32 / (1u64 << 24) as f32)
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f32 {
        let u1 = self.uniform(1e-7, 1.0);
        let u2 = self.uniform(0.0, 1.0);
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f32::consts::PI * u2).cos()
    }

    /// `n` values uniform in [lo, hi).
    pub fn uniform_vec(&mut self, n: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..n).map(|_| self.uniform(lo, hi)).collect()
    }

    /// A tensor of the given shape, uniform in [lo, hi).
    pub fn tensor<const D: usize>(&mut self, shape: [usize; D], lo: f32, hi: f32, device: &Device) -> Tensor<D> {
        let n = shape.iter().product();
        Tensor::from_data(TensorData::new(self.uniform_vec(n, lo, hi), shape), device)
    }
}

/// Host copy of a float tensor.
pub fn to_vec<const D: usize>(t: &Tensor<D>) -> Vec<f32> {
    t.to_data().try_to_vec_as::<f32>().unwrap()
}

/// Host copy of an int tensor.
pub fn to_ints<const D: usize>(t: &Tensor<D, burn::tensor::Int>) -> Vec<i64> {
    t.to_data().try_to_vec_as::<i64>().unwrap()
}
