//! The datasets: DTU training (MVSNet-preprocessed), the scene layout (DTU test, Tanks and Temples, user scenes)
//! and BlendedMVS low-res. One loader ([`MvsDataset`]) runs the same code path on all of them; a [`Layout`] only
//! says where the files are and how ground truth is read. Synthetic scenes are written in these same layouts.

mod blendedmvs;
mod describe;
mod discover;
mod dtu_train;
mod load;
mod scene;
mod views;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};

pub use describe::SampleDescription;
pub(crate) use discover::subfolders;

use crate::augment::AugmentConfig;
use crate::error::{DataError, OptionsError, Result};
use crate::formats::cam::{DepthRange, DepthRangeRule};
use crate::formats::{image, lists, pair};
use crate::raster::{DepthMap, MaskMap};
use crate::sample::MvsSample;

/// Which layout a root folder has. `dtu-test`, `tnt` and `scene` are the same layout under three names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum DatasetKind {
    /// DTU training set as preprocessed by MVSNet, plus `Depths_raw`.
    #[serde(rename = "dtu")]
    Dtu,
    /// DTU test set: `scan{N}/images`, `scan{N}/cams`, `scan{N}/pair.txt`.
    #[serde(rename = "dtu-test")]
    DtuTest,
    /// MVSNet-preprocessed Tanks and Temples: the DTU test layout.
    #[serde(rename = "tnt")]
    Tnt,
    /// Any scene in the DTU test layout.
    #[serde(rename = "scene")]
    Scene,
    /// BlendedMVS low-res: `{PID}/blended_images`, `{PID}/cams`, `{PID}/rendered_depth_maps`.
    #[serde(rename = "blendedmvs")]
    BlendedMvs,
}

impl DatasetKind {
    /// The kinds' names in recipes and on the command line, in the order of the variants.
    pub const NAMES: [&'static str; 5] = ["dtu", "dtu-test", "tnt", "scene", "blendedmvs"];

    /// The kind named `name` (one of [`DatasetKind::NAMES`]).
    pub fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "dtu" => Self::Dtu,
            "dtu-test" => Self::DtuTest,
            "tnt" => Self::Tnt,
            "scene" => Self::Scene,
            "blendedmvs" => Self::BlendedMvs,
            _ => return None,
        })
    }
}

/// Command-line form: one of [`DatasetKind::NAMES`]; anything else is an error listing them.
impl std::str::FromStr for DatasetKind {
    type Err = DataError;

    fn from_str(name: &str) -> Result<Self> {
        Self::from_name(name)
            .ok_or_else(|| OptionsError::UnknownDataset { name: name.to_string(), names: &Self::NAMES }.into())
    }
}

/// How the V − 1 sources are picked among a reference's paired views.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SourceChoice {
    /// The V − 1 best-scored (evaluation).
    #[default]
    Best,
    /// V − 1 drawn at random among all paired sources (training, as MVSFormer++ and MonoMVSNet; the paper does not
    /// say).
    Random,
}

/// Where the monocular prior comes from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MonoPriorSource {
    /// No prior in the sample (the network runs its DFM).
    #[default]
    None,
    /// Per-view PFM files at [`mono_prior_path`], for every layout.
    Precomputed,
}

/// The precomputed-prior convention, one rule for every layout: `{root}/mono_priors/{scan}/{view:08}.pfm`, a
/// one-channel depth map (dataset units) over the whole stored image (any resolution of the same aspect ratio;
/// DTU training: the 640×512 `Rectified` frame). The loader applies the reference view's resize and crop to it
/// and samples it at every pixel of the H × W input (bilinear).
pub fn mono_prior_path(root: &Path, scan: &str, view: usize) -> PathBuf {
    root.join("mono_priors").join(scan).join(format!("{view:08}.pfm"))
}

fn default_views() -> usize {
    5
}
fn all_lights() -> Vec<usize> {
    (0..7).collect()
}

common::settings! {
own_new;
/// Everything that defines a dataset; embeddable in the trainer's TOML.
pub struct DatasetConfig {
    /// The layout of the files under `root`.
    pub kind: DatasetKind => with_kind,
    /// The dataset's folder (scans below it, `mono_priors/` beside them).
    pub root: PathBuf => with_root,
    /// Scan / scene list; `None`: every scan found under `root`.
    pub list: Option<PathBuf> = Default::default() => with_list,
    /// V, counting the reference (2 … 11).
    pub views: usize = default_views() => with_views,
    /// Output [H, W] (multiples of 8); `None`: the reference's stored size.
    pub size: Option<[usize; 2]> = Default::default() => with_size,
    /// Reading of the cam files' depth lines (the per-dataset override of the two-value rule).
    pub depth_range: DepthRangeRule = Default::default() => with_depth_range,
    /// DTU lighting indices to use (each makes its own samples).
    pub lights: Vec<usize> = all_lights() => with_lights,
    /// Which V − 1 of a reference's candidate sources a sample takes.
    pub sources: SourceChoice = Default::default() => with_sources,
    /// `None`: no augmentation (evaluation).
    pub augment: Option<AugmentConfig> = Default::default() => with_augment,
    /// Whether samples carry a precomputed monocular prior (`{root}/mono_priors/`).
    pub mono_prior: MonoPriorSource = Default::default() => with_mono_prior,
    /// Fail at open when the layout has no ground-truth depth (training).
    pub require_depth: bool = Default::default() => with_require_depth,
    /// Seed of every random draw (source choice, augmentation).
    pub seed: u64 = Default::default() => with_seed,
    /// More roots of the same layout whose scans (every scan found under each; `list` is `root`'s alone) join
    /// this dataset after `root`'s, each read from its own root (its files and its `mono_priors/`): one
    /// training split over several generated families.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub extra_roots: Vec<PathBuf> = Default::default() => with_extra_roots,
}
}

impl DatasetConfig {
    /// Evaluation defaults: V = 5, stored size, best sources, no augmentation, no prior.
    pub fn new(kind: DatasetKind, root: impl Into<PathBuf>) -> Self {
        Self {
            kind,
            root: root.into(),
            list: None,
            views: default_views(),
            size: None,
            depth_range: DepthRangeRule::default(),
            lights: all_lights(),
            sources: SourceChoice::Best,
            augment: None,
            mono_prior: MonoPriorSource::None,
            require_depth: false,
            seed: 0,
            extra_roots: Vec::new(),
        }
    }

    /// Training defaults on top of `new`: random sources (MVSFormer++/MonoMVSNet), the augmentation of paper §IV-A
    /// (MVSFormer++'s), ground truth required.
    pub fn training(kind: DatasetKind, root: impl Into<PathBuf>) -> Self {
        Self {
            sources: SourceChoice::Random,
            augment: Some(AugmentConfig::default()),
            require_depth: true,
            ..Self::new(kind, root)
        }
    }
}

/// Where a layout keeps its files and how it reads ground truth.
pub(crate) trait Layout: Send + Sync + std::fmt::Debug {
    /// Scans under the root, in a stable order, when no list is given.
    fn discover_scans(&self) -> Result<Vec<String>>;
    fn pair_path(&self, scan: &str) -> PathBuf;
    fn cam_path(&self, scan: &str, view: usize) -> PathBuf;
    /// Factor from the cam file's K to the stored image (DTU training cams are at 1/4: ×4).
    fn cam_scale(&self) -> f64 {
        1.0
    }
    /// The image of a view; an error names the file(s) looked for when it does not exist.
    fn image_path(&self, scan: &str, view: usize, light: Option<usize>) -> Result<PathBuf>;
    /// `[None]` except for DTU's lights.
    fn lights(&self) -> Vec<Option<usize>> {
        vec![None]
    }
    /// Where the layout keeps a view's ground-truth depth (the file may be absent in the scene layout).
    fn depth_path(&self, scan: &str, view: usize) -> Option<PathBuf>;
    /// Ground truth in the stored image's frame (`w`×`h`), in file units, with its mask.
    fn load_depth(
        &self,
        scan: &str,
        view: usize,
        w: usize,
        h: usize,
        range: &DepthRange,
    ) -> Result<Option<(DepthMap, MaskMap)>>;
    /// Checks at open that ground truth exists (for training).
    fn check_ground_truth(&self) -> Result<()>;
}

/// A scan and what is fixed per scan.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanInfo {
    /// The scan's folder name (DTU `scan1`, a BlendedMVS PID, a scene name).
    pub name: String,
    /// Which root holds it: 0 for `root`, i for `extra_roots[i − 1]`.
    pub part: usize,
    /// BlendedMVS: 100 / depth_min of the scan's first reference view (as MonoMVSNet; not in the paper); 1 elsewhere.
    pub depth_scale: f64,
}

/// One sample of the index: a reference, its candidate sources (self excluded, file order) and a light.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    /// Index of the scan in [`MvsDataset::scans`].
    pub scan: usize,
    /// The reference view id.
    pub ref_view: usize,
    /// The candidate source view ids in the pair file's order (best score first in published pair files).
    pub sources: Vec<usize>,
    /// DTU lighting index (0..6); `None` for other layouts.
    pub light: Option<usize>,
}

/// A multi-view-stereo dataset on disk, as a burn [`Dataset`](burn::data::dataset::Dataset) of [`MvsSample`].
#[derive(Debug)]
pub struct MvsDataset {
    config: DatasetConfig,
    /// One layout per root: `root`, then each of `extra_roots`.
    layouts: Vec<(PathBuf, Box<dyn Layout>)>,
    scans: Vec<ScanInfo>,
    entries: Vec<Entry>,
    /// References skipped for having fewer than V − 1 sources.
    skipped: usize,
    /// (H, W) of every sample burn's [`Dataset::get`](burn::data::dataset::Dataset::get) hands out: the
    /// configured size, else the first reference's stored size.
    sample_size: (usize, usize),
    epoch: Arc<AtomicU64>,
}

impl MvsDataset {
    /// Indexes the dataset: reads the list and the pair files and checks that every listed view has its cam and
    /// image files. Fails with the file's name on anything missing or malformed.
    pub fn open(config: DatasetConfig) -> Result<Self> {
        if !(2..=11).contains(&config.views) {
            return Err(OptionsError::Views { views: config.views }.into());
        }
        if let Some([h, w]) = config.size
            && (h == 0 || w == 0 || h % 8 != 0 || w % 8 != 0)
        {
            return Err(OptionsError::Size { h, w }.into());
        }
        if config.kind == DatasetKind::Dtu && (config.lights.is_empty() || config.lights.iter().any(|&l| l > 6)) {
            return Err(OptionsError::Lights { lights: config.lights.clone() }.into());
        }
        let mut layouts: Vec<(PathBuf, Box<dyn Layout>)> = Vec::new();
        let mut scans = Vec::new();
        let mut entries = Vec::new();
        let mut skipped = 0;
        for (part, root) in std::iter::once(&config.root).chain(&config.extra_roots).enumerate() {
            let layout = open_layout(&config, root)?;
            let list = if part == 0 { config.list.as_deref() } else { None };
            skipped += index_root(&config, layout.as_ref(), root, list, part, &mut scans, &mut entries)?;
            layouts.push((root.clone(), layout));
        }
        if entries.is_empty() {
            return Err(OptionsError::TooFewSources { root: config.root.clone(), views: config.views }.into());
        }
        let sample_size = match config.size {
            Some([h, w]) => (h, w),
            None => {
                let first = &entries[0];
                let scan = &scans[first.scan];
                let (w, h) =
                    image::dimensions(&layouts[scan.part].1.image_path(&scan.name, first.ref_view, first.light)?)?;
                (h, w)
            }
        };
        Ok(Self { config, layouts, scans, entries, skipped, sample_size, epoch: Arc::new(AtomicU64::new(0)) })
    }

    /// The layout that reads `scan`'s files.
    pub(crate) fn layout_of(&self, scan: &ScanInfo) -> &dyn Layout {
        self.layouts[scan.part].1.as_ref()
    }

    /// Where sample `index`'s reference keeps its precomputed prior ([`mono_prior_path`] under the scan's own root;
    /// the file may not exist).
    pub fn mono_prior_file(&self, index: usize) -> Result<PathBuf> {
        let entry = self.entries.get(index).ok_or(OptionsError::SampleIndex { index, len: self.entries.len() })?;
        let scan = &self.scans[entry.scan];
        Ok(mono_prior_path(self.root_of(scan), &scan.name, entry.ref_view))
    }

    /// The root that holds `scan` (`root` or one of `extra_roots`).
    pub fn root_of(&self, scan: &ScanInfo) -> &Path {
        &self.layouts[scan.part].0
    }

    /// The configuration the dataset was opened with.
    pub fn config(&self) -> &DatasetConfig {
        &self.config
    }

    /// The scans, in order (`root`'s, then each extra root's).
    pub fn scans(&self) -> &[ScanInfo] {
        &self.scans
    }

    /// The samples' index: one entry per (scan, reference, light), in sample order.
    pub fn entries(&self) -> &[Entry] {
        &self.entries
    }

    /// (H, W) of the samples burn's `Dataset::get` returns: the configured `size`, else the stored size of
    /// the first reference.
    pub fn sample_size(&self) -> (usize, usize) {
        self.sample_size
    }

    /// References left out for having fewer than V − 1 sources.
    pub fn skipped(&self) -> usize {
        self.skipped
    }

    /// Number of samples (entries).
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether the dataset has no sample.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Sets the epoch that (with the seed and the index) seeds each sample's random draws, so that every epoch
    /// sees new augmentations and the run stays reproducible. Shared by clones of the handle.
    pub fn set_epoch(&self, epoch: u64) {
        self.epoch.store(epoch, Ordering::Relaxed);
    }

    /// The epoch last set by [`MvsDataset::set_epoch`] (0 at open).
    pub fn epoch(&self) -> u64 {
        self.epoch.load(Ordering::Relaxed)
    }

    /// Loads sample `index` (see `load.rs`).
    pub fn load(&self, index: usize) -> Result<MvsSample> {
        let entry = self.entries.get(index).ok_or(OptionsError::SampleIndex { index, len: self.entries.len() })?;
        load::load(self, entry, index)
    }

    /// Describes sample `index` from its files (for `trainer inspect`), checking every file it names.
    pub fn describe(&self, index: usize) -> Result<SampleDescription> {
        let entry = self.entries.get(index).ok_or(OptionsError::SampleIndex { index, len: self.entries.len() })?;
        describe::describe(self, entry)
    }
}

/// The layout of `config.kind` at `root`, its ground truth checked when the dataset needs it.
fn open_layout(config: &DatasetConfig, root: &Path) -> Result<Box<dyn Layout>> {
    if !root.is_dir() {
        return Err(DataError::Missing { path: root.to_path_buf(), why: "the dataset root folder".into() });
    }
    let layout: Box<dyn Layout> = match config.kind {
        DatasetKind::Dtu => Box::new(dtu_train::DtuTrain::new(root, &config.lights)),
        DatasetKind::DtuTest | DatasetKind::Tnt | DatasetKind::Scene => Box::new(scene::SceneLayout::new(root)),
        DatasetKind::BlendedMvs => Box::new(blendedmvs::BlendedMvs::new(root)),
    };
    if config.require_depth || config.kind == DatasetKind::Dtu {
        layout.check_ground_truth()?;
    }
    Ok(layout)
}

/// Indexes the scans of one root (those of `list`, else every scan found) into `scans` and `entries`, checking
/// that every listed view has its cam and image files. Returns the references skipped for too few sources.
fn index_root(
    config: &DatasetConfig,
    layout: &dyn Layout,
    root: &Path,
    list: Option<&Path>,
    part: usize,
    scans: &mut Vec<ScanInfo>,
    entries: &mut Vec<Entry>,
) -> Result<usize> {
    let names = match list {
        Some(list) => lists::read(list)?,
        None => {
            let found = layout.discover_scans()?;
            if found.is_empty() {
                return Err(DataError::Missing {
                    path: root.to_path_buf(),
                    why: format!("no scan in the {:?} layout under this folder (see datasets/README.md)", config.kind),
                });
            }
            found
        }
    };
    let mut skipped = 0;
    for name in names {
        let pair_path = layout.pair_path(&name);
        let pair = pair::read(&pair_path)?;
        for view in pair.views() {
            let cam = layout.cam_path(&name, view);
            if !cam.is_file() {
                return Err(DataError::MissingView { pair: pair_path, view, missing: cam });
            }
            for light in layout.lights() {
                layout.image_path(&name, view, light).map_err(|e| match e {
                    DataError::Missing { path, .. } => {
                        DataError::MissingView { pair: pair_path.clone(), view, missing: path }
                    }
                    other => other,
                })?;
            }
        }
        let depth_scale = match config.kind {
            DatasetKind::BlendedMvs => {
                let first =
                    pair.entries.first().ok_or_else(|| DataError::malformed(&pair_path, "no reference view"))?;
                blendedmvs::depth_scale(&layout.cam_path(&name, first.ref_view), &config.depth_range)?
            }
            _ => 1.0,
        };
        let scan = scans.len();
        scans.push(ScanInfo { name, part, depth_scale });
        for e in &pair.entries {
            let sources = e.sources_without_self();
            if sources.len() + 1 < config.views {
                skipped += layout.lights().len();
                continue;
            }
            for light in layout.lights() {
                entries.push(Entry { scan, ref_view: e.ref_view, sources: sources.clone(), light });
            }
        }
    }
    Ok(skipped)
}

#[cfg(test)]
mod tests;
