//! Helpers shared by the end-to-end tests of this folder (each test file includes this module with
//! `mod support;`; not every file uses every helper).
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use burn::config::Config;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Device;
use model::M2DepthConfig;

/// The package's folder, read at run time first: a test binary built by another checkout that shares the target
/// folder (CI's clone) still finds this checkout's files; the compile-time path is the fallback.
pub fn manifest_dir() -> PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR").map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from)
}

/// The repository root (the crates register these tests from `crates/<crate>/`).
pub fn repo_root() -> PathBuf {
    manifest_dir().join("../..")
}

/// The Depth Anything V2 parity fixtures of `tools/dav2_parity.py` (small random-weight model, its I/O).
pub fn dav2_fixtures() -> PathBuf {
    repo_root().join("tests/fixtures/dav2")
}

/// The two CPU devices the tests run on: ndarray, then flex. ndarray is deprecated upstream but still a backend
/// the project supports; the model crate's tests (`dav2_parity`) cannot reach `runtime::ndarray_device`, which
/// sits above the model, so the top-level tests name it here once.
#[allow(deprecated)]
pub fn cpu_devices() -> Vec<Device> {
    vec![Device::ndarray(), Device::flex()]
}

/// A fresh folder `m2depth-e2e-{tag}-{pid}` under the system temp folder, for the test to remove when it is done
/// (a failing test leaves it for inspection).
pub fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("m2depth-e2e-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create the scratch folder");
    dir
}

/// A [`scratch`] folder removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        Self(scratch(tag))
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A network of `config` with random weights, exported as `trainer export` writes one: `dir/model.safetensors` and
/// its configuration beside it as `dir/model.json`.
pub fn export_checkpoint(dir: &Path, config: &M2DepthConfig) -> PathBuf {
    let net = config.init(&Device::flex()).unwrap();
    let path = dir.join("model.safetensors");
    let mut store = SafetensorsStore::from_file(&path).overwrite(true);
    net.save_into(&mut store).unwrap();
    config.save(path.with_extension("json")).unwrap();
    path
}
