//! An exported network at test time, and the one way to run it: [`Network::load`] reads what `trainer export`
//! wrote (the weights and the `.json` beside them, [`crate::export`]); [`Network::infer`] runs it on one sample, a
//! reference view and its sources, and returns the maps on the host ([`ViewMaps`]). A sample comes from a dataset
//! (`data::MvsDataset::load` / `load_views`, with the prior [`Network::prior_source`] names) or from plain arrays
//! ([`Views::into_sample`]). `m2depth infer` runs the same steps ([`sample_input`], [`Network::forward`],
//! [`ViewMaps::from_output`]) on every reference of a test set and writes the maps to files.

use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor};
use data::{DataError, DepthMap, ImageF32, MonoPriorSource, MvsBatcher, MvsSample};
use geometry::{Camera, GeometryError};
use model::dfm::{DepthAnythingConfig, DfmError, FrozenDepthAnything};
use model::{CascadeInput, CascadeOutput, M2Depth, M2DepthConfig, ModelError};

use crate::export::{self, ConfigReadError, WeightsError};

/// Tensor-name prefix of M2Depth's frozen DFM (the `dfm` field).
const DFM_PREFIX: &str = "dfm.";

/// An exported M2Depth, ready for inference.
#[derive(Debug)]
pub struct Network {
    /// The network, its frozen DFM (when it has one) inside.
    pub net: M2Depth,
    /// Its configuration, with the test-time K of [`LoadOptions::test_iterations`] applied.
    pub config: M2DepthConfig,
}

/// What [`Network::load_with`] changes in an export (`m2depth infer --iters`, `--dfm-weights`).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LoadOptions {
    /// Test-time MDR iterations K per stage 1..4; `None`: the export's own.
    pub test_iterations: Option<[usize; 4]>,
    /// Depth Anything V2-Small weights (official `.pth` or Hugging Face `.safetensors`) to use for the DFM instead
    /// of the export's; an export without a DFM gains a DAv2-Small one.
    pub dfm_weights: Option<PathBuf>,
}

/// Where D_mono comes from at test time (`m2depth infer --mono-prior`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Prior {
    /// The network's frozen Depth Anything V2 on the reference image.
    #[default]
    Dfm,
    /// The dataset's precomputed prior, `mono_priors/{scan}/{id:08}.pfm` (or [`Views::mono_prior`]).
    Precomputed,
}

impl Network {
    /// Loads the exported weights `weights` (a `.safetensors` file) and the network configuration beside them
    /// (same stem, `.json`) onto `device`, with the export's test-time K.
    pub fn load(weights: &Path, device: &Device) -> Result<Self, NetworkError> {
        Self::load_with(weights, &LoadOptions::default(), device)
    }

    /// [`Network::load`] with the changes of `options`.
    pub fn load_with(weights: &Path, options: &LoadOptions, device: &Device) -> Result<Self, NetworkError> {
        let config_path = export::config_path(weights);
        let mut config = export::load_config(&config_path).map_err(|source| NetworkError::Config {
            path: config_path.clone(),
            weights: weights.to_path_buf(),
            source,
        })?;
        if let Some(k) = options.test_iterations {
            let mdr = config.mdr.take().ok_or(NetworkError::NoMdr)?;
            config.mdr = Some(mdr.with_test_iterations(Some(k)));
        }
        let replace_dfm = options.dfm_weights.is_some();
        if replace_dfm && config.dfm.is_none() {
            config.dfm = Some(DepthAnythingConfig::vits());
        }
        let net = config.init(device)?;
        // The DFM's tensors may be absent when other weights replace them.
        let net = export::load_weights(net, weights, |name| replace_dfm && name.starts_with(DFM_PREFIX))?;
        let mut network = Self { net, config };
        if let Some(path) = &options.dfm_weights {
            network.load_dfm_weights(path)?;
        }
        Ok(network)
    }

    /// A network already in memory (benchmarks, tests: a freshly initialised one).
    pub fn from_parts(net: M2Depth, config: M2DepthConfig) -> Self {
        Self { net, config }
    }

    /// Replaces the weights of the network's DFM by the Depth Anything V2 file `path` (every tensor required).
    pub fn load_dfm_weights(&mut self, path: &Path) -> Result<(), NetworkError> {
        replace_dfm_weights(&mut self.net, path)
    }

    /// Whether samples without a precomputed prior can run: the network holds its DFM.
    pub fn has_dfm(&self) -> bool {
        self.net.dfm.is_some()
    }

    /// What a dataset must load for `prior` (`data::DatasetConfig::mono_prior`); [`Prior::Dfm`] needs the
    /// network's DFM ([`NetworkError::NoDfmForPrior`] otherwise).
    pub fn prior_source(&self, prior: Prior) -> Result<MonoPriorSource, NetworkError> {
        match prior {
            Prior::Dfm if !self.has_dfm() => Err(NetworkError::NoDfmForPrior),
            Prior::Dfm => Ok(MonoPriorSource::None),
            Prior::Precomputed => Ok(MonoPriorSource::Precomputed),
        }
    }

    /// The whole network, [`M2Depth::forward`]: `[B, V, 3, H, W]` images etc. → [`CascadeOutput`].
    pub fn forward(&self, input: CascadeInput) -> Result<CascadeOutput, ModelError> {
        self.net.forward(input)
    }

    /// Depth and confidence of one sample's reference view, on the host, depths in the units of the sample's
    /// files (its `depth_scale` divided out). `device` is the one the network was loaded on.
    pub fn infer(&self, sample: MvsSample, device: &Device) -> Result<ViewMaps, NetworkError> {
        let depth_scale = sample.depth_scale;
        let output = self.forward(sample_input(sample, device)?)?;
        ViewMaps::from_output(&output, 0, depth_scale)
    }
}

/// Replaces the weights of `net`'s DFM by the Depth Anything V2 file `path` (every tensor required).
pub fn replace_dfm_weights(net: &mut M2Depth, path: &Path) -> Result<(), NetworkError> {
    let frozen = net.dfm.take().ok_or(NetworkError::NoDfm)?;
    let (dav2, report) = model::dfm::load_weights(frozen.model, path)?;
    report.require_complete(path)?;
    net.dfm = Some(FrozenDepthAnything::new(dav2));
    Ok(())
}

/// The network's input for one sample: a batch of one on `device` ([`MvsBatcher::try_batch`], then
/// [`crate::cascade_input`]).
pub fn sample_input(sample: MvsSample, device: &Device) -> Result<CascadeInput, DataError> {
    let batch = MvsBatcher.try_batch(vec![sample], device)?;
    Ok(crate::cascade_input(&batch))
}

/// One view's maps on the host, depths in file units (the loader's per-scan factor divided out).
#[derive(Clone, Debug, PartialEq)]
pub struct ViewMaps {
    /// Final D (stage 4 D_K^mvs), H × W.
    pub depth: DepthMap,
    /// Final confidence in [0, 1], H × W.
    pub confidence: DepthMap,
    /// D_mono entering stage 1, H/8 × W/8.
    pub mono_before: Option<DepthMap>,
    /// D_mono after the last stage's MDR, H × W.
    pub mono_after: Option<DepthMap>,
    /// Per stage l = 1..4: (depth, confidence) at H_l × W_l.
    pub stages: Vec<(DepthMap, DepthMap)>,
}

/// `[B, h, w]` → item `b` as a map, times `scale`.
fn host_map(t: &Tensor<3>, b: usize, scale: f32) -> Result<DepthMap, NetworkError> {
    let [_, h, w] = t.dims();
    let data: Vec<f32> = t
        .clone()
        .narrow(0, b, 1)
        .into_data()
        .try_into_vec_as::<f32>()
        .map_err(|e| NetworkError::Readback { what: format!("a [{}, {h}, {w}] output", t.dims()[0]), error: e })?;
    Ok(DepthMap { width: w, height: h, data: data.into_iter().map(|v| v * scale).collect() })
}

impl ViewMaps {
    /// Item `b` of a batch's outputs; `depth_scale` is the sample's factor (BlendedMVS 100 / d_min; else 1).
    pub fn from_output(out: &CascadeOutput, b: usize, depth_scale: f32) -> Result<Self, NetworkError> {
        let unscale = 1.0 / depth_scale;
        let stages = out
            .stages
            .iter()
            .map(|s| Ok((host_map(&s.depth, b, unscale)?, host_map(&s.confidence, b, 1.0)?)))
            .collect::<Result<Vec<_>, NetworkError>>()?;
        Ok(Self {
            depth: host_map(&out.depth, b, unscale)?,
            confidence: host_map(&out.confidence, b, 1.0)?,
            mono_before: out.mono_prior.as_ref().map(|m| host_map(m, b, unscale)).transpose()?,
            mono_after: out.stages.last().and_then(|s| s.mono.as_ref()).map(|m| host_map(m, b, unscale)).transpose()?,
            stages,
        })
    }
}

/// One reference view and its sources as plain arrays, in the MVSNet conventions (DESIGN.md "Camera
/// conventions"); [`Views::into_sample`] makes the network's sample of them. H and W must be multiples of 64.
#[derive(Clone, Debug, PartialEq)]
pub struct Views {
    /// H, in pixels.
    pub height: usize,
    /// W, in pixels.
    pub width: usize,
    /// V ≥ 2 images, the reference first: each H · W · 3 values, RGB in [0, 1], interleaved (pixel by pixel,
    /// rows top to bottom), as `image::Rgb32FImage::into_raw` gives them.
    pub images: Vec<Vec<f32>>,
    /// V intrinsic matrices K (row-major, in pixels of the H × W images).
    pub intrinsics: Vec<[[f64; 3]; 3]>,
    /// V extrinsic matrices E (row-major), world → camera, rigid, last row 0 0 0 1.
    pub extrinsics: Vec<[[f64; 4]; 4]>,
    /// The reference view's depth range [d_min, d_max], in the units of the extrinsics' translations.
    pub depth_range: [f32; 2],
    /// A monocular prior of the reference view, H · W depths row-major in the same units; `None`: the network's
    /// DFM computes D_mono.
    pub mono_prior: Option<Vec<f32>>,
}

impl Views {
    /// The network's sample of these views (scan `"views"`, reference 0, sources 1..V, no ground truth): the
    /// images ImageNet-normalised as the dataset loaders do.
    pub fn into_sample(self) -> Result<MvsSample, NetworkError> {
        let (h, w, v) = (self.height, self.width, self.images.len());
        let bad = |field, reason: String| Err(NetworkError::Input { field, reason });
        if v != self.intrinsics.len() || v != self.extrinsics.len() {
            return bad(
                "images",
                format!("{v} images, {} intrinsics, {} extrinsics", self.intrinsics.len(), self.extrinsics.len()),
            );
        }
        if let Some(i) = self.images.iter().position(|img| img.len() != h * w * 3) {
            return bad(
                "images",
                format!("image {i} holds {} values, not H·W·3 = {}", self.images[i].len(), h * w * 3),
            );
        }
        if let Some(p) = self.mono_prior.as_ref().filter(|p| p.len() != h * w) {
            return bad("mono_prior", format!("{} values, not H·W = {}", p.len(), h * w));
        }
        let cameras = self
            .intrinsics
            .iter()
            .zip(&self.extrinsics)
            .map(|(k, e)| {
                let k = nalgebra::Matrix3::from_fn(|r, c| k[r][c]);
                let e = nalgebra::Matrix4::from_fn(|r, c| e[r][c]);
                Camera::new(k, e)
            })
            .collect::<Result<Vec<Camera>, GeometryError>>()
            .map_err(|e| NetworkError::Input { field: "cameras", reason: e.to_string() })?;
        let planar: Vec<ImageF32> = self
            .images
            .iter()
            .map(|rgb| {
                let mut img = ImageF32::new(3, h, w, 0.0);
                for (c, plane) in img.data.chunks_exact_mut(h * w).enumerate() {
                    for (p, value) in plane.iter_mut().enumerate() {
                        *value = rgb[3 * p + c];
                    }
                }
                img
            })
            .collect();
        Ok(MvsSample {
            scan: "views".into(),
            ref_view: 0,
            src_views: (1..v).collect(),
            light: None,
            images: planar.iter().map(data::raster::normalise_imagenet).collect(),
            ref_rgb: planar.into_iter().next().unwrap_or_else(|| ImageF32::new(3, h, w, 0.0)),
            cameras,
            depth_min: self.depth_range[0],
            depth_max: self.depth_range[1],
            num_hypotheses: None,
            depth_gt: None,
            mask: None,
            mono_prior: self.mono_prior.map(|data| DepthMap { width: w, height: h, data }),
            depth_scale: 1.0,
        })
    }
}

/// Why an exported network cannot be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum NetworkError {
    /// The network configuration beside the weights is missing or is not an `M2DepthConfig`.
    #[error("{}: not the network configuration `trainer export` writes beside {}: {source}", path.display(), weights.display())]
    Config {
        /// The `.json` file.
        path: PathBuf,
        /// The weights file it belongs to.
        weights: PathBuf,
        /// What is wrong with it.
        source: ConfigReadError,
    },
    /// Exported weights that do not fit the network.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// The network refused its configuration or its input.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The DFM's weights file ([`LoadOptions::dfm_weights`]).
    #[error(transparent)]
    Dfm(#[from] DfmError),
    /// A sample that cannot be batched (or a dataset file, for callers that load through here).
    #[error(transparent)]
    Data(#[from] DataError),
    /// Test-time iterations for a network without MDR (ablation rows A–D).
    #[error("the network has no MDR (ablation rows A–D): test-time iterations do not apply")]
    NoMdr,
    /// DFM weights for a network configured without a DFM.
    #[error("the network is configured without a DFM")]
    NoDfm,
    /// [`Prior::Dfm`] asked of a network without a DFM (trained on precomputed priors without side-view attention).
    #[error(
        "the network has no DFM (trained on precomputed priors without side-view attention): give a precomputed \
         prior, or load DAv2-Small weights (LoadOptions::dfm_weights)"
    )]
    NoDfmForPrior,
    /// An output tensor could not be read back to the host.
    #[error("reading {what} back from the device: {error:?}")]
    Readback {
        /// Which tensor, by shape.
        what: String,
        /// burn's reason.
        error: burn::tensor::DataError,
    },
    /// [`Views`] whose arrays disagree with each other or hold an invalid camera.
    #[error("{field}: {reason}")]
    Input {
        /// The field of [`Views`] at fault.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two 2×3 views whose RGB values encode (view, pixel, channel).
    fn views() -> Views {
        let (h, w) = (2, 3);
        let k = [[10.0, 0.0, 1.0], [0.0, 10.0, 1.0], [0.0, 0.0, 1.0]];
        let e = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
        Views {
            height: h,
            width: w,
            images: (0..2).map(|v| (0..h * w * 3).map(|i| (100 * v + i) as f32 / 1000.0).collect()).collect(),
            intrinsics: vec![k; 2],
            extrinsics: vec![e; 2],
            depth_range: [1.0, 5.0],
            mono_prior: Some(vec![2.0; h * w]),
        }
    }

    #[test]
    fn interleaved_rgb_becomes_the_loaders_planar_normalised_sample() {
        let sample = views().into_sample().unwrap();
        assert_eq!((sample.views(), sample.size(), sample.src_views.clone()), (2, (2, 3), vec![1]));
        // Pixel (x 1, y 1) = index 4, green: interleaved value 3·4 + 1 of view 1.
        let green = (100 + 13) as f32 / 1000.0;
        assert_eq!(sample.ref_rgb.at(1, 1, 1), 13.0 / 1000.0);
        let expected = (green - data::raster::IMAGENET_MEAN[1]) / data::raster::IMAGENET_STD[1];
        assert_eq!(sample.images[1].at(1, 1, 1), expected);
        assert_eq!(sample.cameras[0].intrinsics[(0, 2)], 1.0);
        assert_eq!((sample.depth_min, sample.depth_max, sample.depth_scale), (1.0, 5.0, 1.0));
        assert_eq!(sample.mono_prior.unwrap().data, vec![2.0; 6]);
    }

    #[test]
    fn arrays_that_disagree_are_refused_by_field() {
        let field = |views: Views| match views.into_sample() {
            Err(NetworkError::Input { field, .. }) => field,
            other => panic!("{other:?}"),
        };
        let mut v = views();
        v.extrinsics.pop();
        assert_eq!(field(v), "images");
        let mut v = views();
        v.images[1].pop();
        assert_eq!(field(v), "images");
        let mut v = views();
        v.mono_prior = Some(vec![1.0; 5]);
        assert_eq!(field(v), "mono_prior");
        let mut v = views();
        v.intrinsics[1] = [[0.0; 3]; 3];
        assert_eq!(field(v), "cameras");
    }
}
