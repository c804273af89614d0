//! Synthetic scenes: the project's offline ground truth. Analytic table-top scenes are ray-cast from a DTU-like
//! rig into the *real* layouts (DTU training, the DTU-test scene layout, BlendedMVS), with exact z-depth, cams,
//! a `pair.txt` by MVSNet's view-selection score and monocular priors with controlled errors, so that the loaders
//! run the same code on synthetic and real data.

pub(crate) mod cameras;
pub(crate) mod pairs;
pub mod priors;
pub(crate) mod render;
pub(crate) mod scene;
pub mod stress;
pub(crate) mod texture;
pub mod variety;
mod writer;

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

pub use priors::PriorErrors;
pub use stress::StressFamily;
pub use texture::SurfaceTexture;
pub use variety::{SynthVariety, ViewLight};
pub use writer::{generate, generate_with_progress};

/// Which real layout to write.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum SynthLayout {
    /// DTU training: `Cameras/`, `Rectified/` (×0.5 and cropped), `Depths/`, `Depths_raw/` (original size).
    #[serde(rename = "dtu")]
    Dtu,
    /// The DTU test / scene layout, with ground truth in `{scan}/depths/`.
    #[serde(rename = "dtu-test")]
    DtuTest,
    /// BlendedMVS low-res, in arbitrary scene units.
    #[serde(rename = "blendedmvs")]
    BlendedMvs,
}

impl SynthLayout {
    /// The layout named `name` (`dtu`, `dtu-test`, `blendedmvs`).
    pub fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "dtu" => Self::Dtu,
            "dtu-test" => Self::DtuTest,
            "blendedmvs" => Self::BlendedMvs,
            _ => return None,
        })
    }

    /// The real data's stored image size [H, W]: DTU training crops 512×640, DTU test 1200×1600, BlendedMVS
    /// low-res 576×768.
    pub fn default_size(self) -> [usize; 2] {
        match self {
            Self::Dtu => [512, 640],
            Self::DtuTest => [1200, 1600],
            Self::BlendedMvs => [576, 768],
        }
    }
}

common::settings! {
own_new;
/// What [`generate`] writes (`trainer synth`; `synth.json` beside the scenes holds it).
pub struct SynthConfig {
    /// The real layout to write.
    pub layout: SynthLayout => with_layout,
    /// Number of scenes (scans).
    pub scenes: usize => with_scenes,
    /// Cameras per scene (DTU: 49).
    pub views: usize => with_views,
    /// Stored image size [H, W] (DTU training: the cropped `Rectified` size; multiples of 8).
    pub size: [usize; 2] => with_size,
    /// Seed of every draw (scenes, textures, priors).
    pub seed: u64 => with_seed,
    /// DTU training: lighting conditions rendered per view (real data: 7). Other layouts render one.
    pub lights: usize => with_lights,
    /// Samples per pixel along each axis (anti-aliasing).
    pub supersampling: usize => with_supersampling,
    /// The errors of the written monocular priors.
    pub prior_errors: PriorErrors => with_prior_errors,
    /// `dtu-test` only: per-scene intrinsics, rig, depth range, objects and light drawn from these ranges;
    /// `None`: one fixed DTU-like rig for every scene.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub variety: Option<SynthVariety> = Default::default() => with_variety,
}
}

impl SynthConfig {
    /// `scenes` scenes of `views` views at [H, W] = `size` in `layout`, from `seed`: 7 lights (DTU training),
    /// 2×2 supersampling, the default prior errors, one fixed rig.
    pub fn new(layout: SynthLayout, scenes: usize, views: usize, size: [usize; 2], seed: u64) -> Self {
        Self {
            layout,
            scenes,
            views,
            size,
            seed,
            lights: 7,
            supersampling: 2,
            prior_errors: PriorErrors::default(),
            variety: None,
        }
    }
}

/// What `generate` wrote.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SynthSummary {
    /// The folder written.
    pub root: PathBuf,
    /// The scans written, in order.
    pub scans: Vec<String>,
    /// `{root}/scans.txt`, the list of every scan written.
    pub list: PathBuf,
    /// The depth range the cams carry, over all views (scene units).
    pub depth_min: f64,
    /// The upper end of that range.
    pub depth_max: f64,
}

/// File written next to the scenes with the configuration that produced them.
pub const SYNTH_MANIFEST: &str = "synth.json";
