//! Run-time backend choice. The model is device-agnostic; only the binaries (and their recipes) name backends.

use std::fmt;
use std::str::FromStr;

use burn::tensor::{Device, DeviceKind};
use serde::{Deserialize, Serialize};

/// A compute backend compiled into this build.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// burn's pure-Rust CPU backend (im2col conv3d, SIMD + rayon): the fast CPU choice.
    #[default]
    Flex,
    /// burn's ndarray CPU backend (deprecated upstream, slow conv3d backward; kept as the user asked).
    Ndarray,
    /// wgpu (Vulkan/Metal/DX12; without a GPU it runs on a software Vulkan adapter such as lavapipe).
    Wgpu,
    /// CUDA through CubeCL; needs the `cuda` cargo feature.
    Cuda,
}

impl Backend {
    /// Every backend, in the order of the names (flex, ndarray, wgpu, cuda), compiled or not.
    pub const ALL: [Backend; 4] = [Backend::Flex, Backend::Ndarray, Backend::Wgpu, Backend::Cuda];

    /// Whether this build can create the backend's device.
    pub fn is_compiled(self) -> bool {
        match self {
            Backend::Flex | Backend::Ndarray | Backend::Wgpu => true,
            Backend::Cuda => cfg!(feature = "cuda"),
        }
    }

    /// The device of `index` (GPU ordinal; ignored on CPU backends), without autodiff.
    pub fn device(self, index: usize) -> Result<Device, BackendError> {
        match self {
            Backend::Flex => Ok(Device::flex()),
            Backend::Ndarray => Ok(ndarray_device()),
            Backend::Wgpu => {
                Ok(Device::wgpu(if index == 0 { DeviceKind::DefaultDevice } else { DeviceKind::DiscreteGpu(index) }))
            }
            Backend::Cuda => cuda_device(index),
        }
    }
}

/// The ndarray device. burn 0.22 deprecates its ndarray backend, which the project still supports (a user may
/// choose it) and tests on; the trainer's and the evaluation crate's code and tests name it through here, so this
/// is their one `#[allow(deprecated)]`.
#[allow(deprecated)]
pub fn ndarray_device() -> Device {
    Device::ndarray()
}

/// A backend that cannot be named or created.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum BackendError {
    /// Not one of the names.
    #[error("unknown backend `{0}` (expected flex, ndarray, wgpu or cuda)")]
    Unknown(String),
    /// Named, but not compiled into this build.
    #[error("this build has no {0} backend: rebuild with `--features cuda`")]
    NotCompiled(Backend),
}

#[cfg(feature = "cuda")]
fn cuda_device(index: usize) -> Result<Device, BackendError> {
    Ok(Device::cuda(index))
}

#[cfg(not(feature = "cuda"))]
fn cuda_device(_index: usize) -> Result<Device, BackendError> {
    Err(BackendError::NotCompiled(Backend::Cuda))
}

impl fmt::Display for Backend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let name = match self {
            Backend::Flex => "flex",
            Backend::Ndarray => "ndarray",
            Backend::Wgpu => "wgpu",
            Backend::Cuda => "cuda",
        };
        f.write_str(name)
    }
}

impl FromStr for Backend {
    type Err = BackendError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "flex" => Ok(Backend::Flex),
            "ndarray" => Ok(Backend::Ndarray),
            "wgpu" => Ok(Backend::Wgpu),
            "cuda" => Ok(Backend::Cuda),
            other => Err(BackendError::Unknown(other.into())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for b in Backend::ALL {
            assert_eq!(b.to_string().parse::<Backend>().unwrap(), b);
        }
        assert!("tch".parse::<Backend>().is_err());
    }

    #[test]
    fn cpu_backends_are_always_compiled() {
        assert!(Backend::Flex.is_compiled() && Backend::Ndarray.is_compiled() && Backend::Wgpu.is_compiled());
        assert!(Backend::Flex.device(0).is_ok());
        assert_eq!(Backend::Cuda.device(0).is_ok(), cfg!(feature = "cuda"));
    }
}
