//! Helpers shared by this crate's unit tests.

use burn::tensor::Device;

/// The two CPU devices every tensor test runs on. ndarray is deprecated upstream but still a backend the
/// project supports: keep testing it.
#[allow(deprecated)]
pub fn devices() -> [Device; 2] {
    [Device::ndarray(), Device::flex()]
}
