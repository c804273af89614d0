//! Helpers shared by this crate's unit tests.

use std::path::PathBuf;

use burn::tensor::Device;

/// The two CPU devices every tensor test runs on. ndarray is deprecated upstream but still a backend the
/// project supports: keep testing it.
pub fn devices() -> [Device; 2] {
    [runtime::ndarray_device(), Device::flex()]
}

/// The package's folder, read at run time first: a test binary built by another checkout that shares the target
/// folder (CI's clone) still finds this checkout's files; the compile-time path is the fallback.
pub fn manifest_dir() -> PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR").map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from)
}
