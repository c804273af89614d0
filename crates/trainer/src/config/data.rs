//! `[data]`: which dataset, where, at which size, mapped onto `data::DatasetConfig` for the training and the
//! validation split. `synthetic` generates its scenes (`data::synth`) on first use.

use std::path::{Path, PathBuf};

use data::augment::AugmentConfig;
use data::datasets::{DatasetConfig, MonoPriorSource, SourceChoice};
use data::synth::{PriorErrors, StressFamily, SynthConfig, SynthLayout, SynthVariety};
use serde::{Deserialize, Serialize};

use crate::error::FieldError;

/// The dataset a recipe trains on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DatasetKind {
    /// DTU training set in the MVSNet layout (`Cameras/`, `Rectified/`; paper §IV-A: the standard splits) with the
    /// full-resolution `Depths_raw/` that MVSFormer++ and MonoMVSNet train on.
    Dtu,
    /// BlendedMVS low-res (`<scan>/{blended_images,cams,rendered_depth_maps}`), depths rescaled per scan.
    Blendedmvs,
    /// Synthetic scenes with exact ground truth and controlled-error priors (`data::synth`), in
    /// `<root>/train` and `<root>/val`, generated there on first use when `synthetic.generate_if_missing`.
    Synthetic,
}

common::settings! {
/// `[data]`.
pub struct DataConfig {
    /// `dtu`, `blendedmvs` or `synthetic`.
    pub kind: DatasetKind => with_kind,
    /// The dataset's root folder.
    pub root: PathBuf => with_root,
    /// Training scan list (e.g. MVSNet's `lists/dtu/train.txt`); absent = every scan under `root`.
    pub train_list: Option<PathBuf> = Default::default() => with_train_list,
    /// Validation scan list; absent: no validation for `dtu`/`blendedmvs` (`synthetic` validates on `<root>/val`).
    pub val_list: Option<PathBuf> = Default::default() => with_val_list,
    /// Views per sample including the reference (paper §IV-A: DTU 5, BlendedMVS fine-tuning 11).
    pub views: usize => with_views,
    /// Input height (a multiple of 64).
    pub height: usize => with_height,
    /// Input width (a multiple of 64).
    pub width: usize => with_width,
    /// Training augmentation of paper §IV-A, MVSFormer++'s (colour jitter, gamma, resize-and-crop, scene scale),
    /// and random source views (MVSFormer++/MonoMVSNet); validation never augments.
    pub augment: bool = yes() => with_augment,
    /// DTU lighting indices of the training samples (each light is its own sample; all 7, as MVSNet, MVSFormer++
    /// and MonoMVSNet train; the paper does not say).
    pub lights: Vec<usize> = all_lights() => with_lights,
    /// DTU lighting indices of the validation samples (MVSNet validates on light 3).
    pub val_lights: Vec<usize> = val_lights() => with_val_lights,
    /// Threads loading samples ahead of the training step (0 = load on the training thread).
    pub workers: usize = default_workers() => with_workers,
    /// `synthetic` only: what to generate.
    pub synthetic: SyntheticConfig = Default::default() => with_synthetic,
    /// A training sample that fails to load mid-run (a truncated image, a corrupt PFM, a missing file): `stop`
    /// (save a checkpoint, then end naming the file) or `skip` (drop its batch, log the file once, count it in
    /// `summary.json` and TensorBoard's `data/bad_samples`).
    pub on_bad_sample: BadSamplePolicy = Default::default() => with_on_bad_sample,
    /// With `skip`: the run stops (after a checkpoint) once more than this fraction of the training samples
    /// are bad.
    pub max_bad_fraction: f64 = default_max_bad_fraction() => with_max_bad_fraction,
}
}

/// What a training sample that fails to load does to the run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BadSamplePolicy {
    /// Save a checkpoint and end with the file named.
    #[default]
    Stop,
    /// Skip the sample's batch and go on, up to `data.max_bad_fraction`.
    Skip,
}

fn default_max_bad_fraction() -> f64 {
    0.01
}

common::settings! {
/// `[data.synthetic]`: the generated scenes.
pub struct SyntheticConfig {
    /// Generate `<root>/train` and `<root>/val` when they hold no scenes.
    pub generate_if_missing: bool = true => with_generate_if_missing,
    /// Training scenes.
    pub train_scenes: usize = 4 => with_train_scenes,
    /// Held-out scenes (generated with another seed: different objects and textures).
    pub val_scenes: usize = 1 => with_val_scenes,
    /// Cameras per scene.
    pub views_per_scene: usize = 8 => with_views_per_scene,
    /// Generator seed (the validation scenes use `seed + 1`).
    pub seed: u64 = 0 => with_seed,
    /// Anti-aliasing samples per pixel along each axis.
    pub supersampling: usize = 2 => with_supersampling,
    /// Training and held-out scenes with per-scene intrinsics, rig, depth range, objects and light
    /// (`data::synth::SynthVariety::training`); false: one fixed DTU-like rig.
    pub varied: bool = false => with_varied,
    /// Scenes of the held-out transfer family (`SynthVariety::transfer`: a field of view no training scene
    /// has, seed `seed + 2`) in `<root>/transfer`, validated at the start and the end (`transfer_val` of
    /// `summary.json`); 0: none.
    pub transfer_scenes: usize = 0 => with_transfer_scenes,
    /// Stress families (`data::synth::StressFamily`: `textureless`, `local_field`, `tight_range`, …) validated
    /// next to the given prior at the start and the end, each in `<root>/stress/<name>` (`families` of
    /// `summary.json`); empty: none.
    pub stress_families: Vec<StressFamily> = Vec::new() => with_stress_families,
    /// Scenes per stress family.
    pub stress_scenes: usize = 1 => with_stress_scenes,
    /// Stress families whose scenes join the training split: `train_family_scenes` scenes of each, generated with
    /// the training split's settings changed as the family says and a seed of their own (`seed + 100 + its index
    /// in StressFamily::ALL`: other scenes than the family's validation ones), in `<root>/train-families/<name>`;
    /// empty: none.
    pub train_families: Vec<StressFamily> = Vec::new() => with_train_families,
    /// Scenes per training family.
    pub train_family_scenes: usize = 1 => with_train_family_scenes,
}
}

fn yes() -> bool {
    true
}
fn default_workers() -> usize {
    1
}
fn all_lights() -> Vec<usize> {
    (0..7).collect()
}
fn val_lights() -> Vec<usize> {
    vec![3]
}

impl DataConfig {
    /// Checks sizes and that the dataset exists (synthetic scenes may be generated instead).
    pub fn validate(&self) -> Result<(), FieldError> {
        if !(2..=11).contains(&self.views) {
            return Err(FieldError::new(
                "data.views",
                format!("must be 2 … 11 (the reference and its sources), got {}", self.views),
            ));
        }
        for (name, v) in [("height", self.height), ("width", self.width)] {
            if v == 0 || v % 64 != 0 {
                return Err(FieldError::new(
                    format!("data.{name}"),
                    format!(
                        "must be a positive multiple of 64 (the FPN has three stride-2 levels down to 1/8), got {v}"
                    ),
                ));
            }
        }
        if !(0.0..=1.0).contains(&self.max_bad_fraction) {
            return Err(FieldError::new(
                "data.max_bad_fraction",
                format!("must be 0 … 1 (a fraction of the training samples), got {}", self.max_bad_fraction),
            ));
        }
        for (name, lights) in [("lights", &self.lights), ("val_lights", &self.val_lights)] {
            if lights.is_empty() || lights.iter().any(|&l| l > 6) {
                return Err(FieldError::new(
                    format!("data.{name}"),
                    format!("must be a non-empty subset of 0 … 6, got {lights:?}"),
                ));
            }
        }
        if self.kind == DatasetKind::Synthetic {
            let s = &self.synthetic;
            if s.train_scenes == 0 || s.val_scenes == 0 {
                return Err(FieldError::new(
                    "data.synthetic.train_scenes",
                    "and `data.synthetic.val_scenes` must be ≥ 1",
                ));
            }
            if !s.train_families.is_empty() && s.train_family_scenes == 0 {
                return Err(FieldError::new(
                    "data.synthetic.train_family_scenes",
                    "must be ≥ 1 when train_families are named",
                ));
            }
            if !s.stress_families.is_empty() && s.stress_scenes == 0 {
                return Err(FieldError::new(
                    "data.synthetic.stress_scenes",
                    "must be ≥ 1 when stress_families are named",
                ));
            }
            if s.views_per_scene < self.views {
                return Err(FieldError::new(
                    "data.synthetic.views_per_scene",
                    format!("({}) must be at least data.views ({})", s.views_per_scene, self.views),
                ));
            }
            if !(1..=4).contains(&s.supersampling) {
                return Err(FieldError::new(
                    "data.synthetic.supersampling",
                    format!("must be 1 … 4, got {}", s.supersampling),
                ));
            }
            if !s.generate_if_missing && !self.split_root(false).is_dir() {
                return Err(FieldError::new(
                    "data.root",
                    format!(
                        "{} holds no generated scenes (run `trainer synth` or set data.synthetic.generate_if_missing)",
                        self.root.display()
                    ),
                ));
            }
        } else if !self.root.is_dir() {
            return Err(FieldError::new(
                "data.root",
                format!(
                    "{} is not a folder (download the dataset there or point `data.root` at it)",
                    self.root.display()
                ),
            ));
        }
        for (name, list) in [("train_list", &self.train_list), ("val_list", &self.val_list)] {
            if let Some(p) = list
                && !p.is_file()
            {
                return Err(FieldError::new(format!("data.{name}"), format!("{} does not exist", p.display())));
            }
        }
        Ok(())
    }

    /// Where a split's scenes are: `root` itself, or `<root>/train` and `<root>/val` for `synthetic`.
    pub fn split_root(&self, validation: bool) -> PathBuf {
        match self.kind {
            DatasetKind::Synthetic => self.root.join(if validation { "val" } else { "train" }),
            _ => self.root.clone(),
        }
    }

    fn data_kind(&self) -> data::DatasetKind {
        match self.kind {
            DatasetKind::Dtu => data::DatasetKind::Dtu,
            DatasetKind::Blendedmvs => data::DatasetKind::BlendedMvs,
            DatasetKind::Synthetic => data::DatasetKind::Scene,
        }
    }

    /// The loader settings of the training split (`precomputed_prior`: read `mono_priors/`).
    pub fn train_dataset(&self, seed: u64, precomputed_prior: bool) -> DatasetConfig {
        DatasetConfig {
            list: match self.kind {
                DatasetKind::Synthetic => Some(self.split_root(false).join("scans.txt")),
                _ => self.train_list.clone(),
            },
            views: self.views,
            size: Some([self.height, self.width]),
            lights: self.lights.clone(),
            sources: if self.augment { SourceChoice::Random } else { SourceChoice::Best },
            augment: self.augment.then(AugmentConfig::default),
            mono_prior: if precomputed_prior { MonoPriorSource::Precomputed } else { MonoPriorSource::None },
            require_depth: true,
            seed,
            extra_roots: self.train_families().iter().map(|&f| self.train_family_root(f)).collect(),
            ..DatasetConfig::new(self.data_kind(), self.split_root(false))
        }
    }

    /// The stress families whose scenes join the training split (none unless `synthetic`).
    pub fn train_families(&self) -> &[StressFamily] {
        if self.kind == DatasetKind::Synthetic { &self.synthetic.train_families } else { &[] }
    }

    /// Where a training family's scenes are generated: `<root>/train-families/<name>`.
    pub fn train_family_root(&self, family: StressFamily) -> PathBuf {
        self.root.join("train-families").join(family.name())
    }

    /// A training family's generator settings: the training split's, changed as the family says, with a seed of
    /// its own (`seed + 100 + its index in StressFamily::ALL`).
    pub fn train_family_synth_config(&self, family: StressFamily) -> SynthConfig {
        self.family_synth_config(family, 100, self.synthetic.train_family_scenes, false)
    }

    /// `family`'s changes to the training (`validation` false) or held-out split's settings, `scenes` of them, seed
    /// `seed + first_seed + its index in StressFamily::ALL`.
    fn family_synth_config(
        &self,
        family: StressFamily,
        first_seed: u64,
        scenes: usize,
        validation: bool,
    ) -> SynthConfig {
        let index = StressFamily::ALL.iter().position(|f| *f == family).unwrap_or_default() as u64;
        let seed = self.synthetic.seed + first_seed + index;
        family.configure(SynthConfig { seed, scenes, ..self.synth_config(validation) })
    }

    /// The loader settings of the validation split, when there is one.
    pub fn val_dataset(&self, seed: u64, precomputed_prior: bool) -> Option<DatasetConfig> {
        let list = match self.kind {
            DatasetKind::Synthetic => self.split_root(true).join("scans.txt"),
            _ => self.val_list.clone()?,
        };
        Some(DatasetConfig {
            list: Some(list),
            views: self.views,
            size: Some([self.height, self.width]),
            lights: self.val_lights.clone(),
            sources: SourceChoice::Best,
            augment: None,
            mono_prior: if precomputed_prior { MonoPriorSource::Precomputed } else { MonoPriorSource::None },
            require_depth: true,
            seed,
            ..DatasetConfig::new(self.data_kind(), self.split_root(true))
        })
    }

    /// The generator settings of a synthetic split, stored at the input size.
    pub fn synth_config(&self, validation: bool) -> SynthConfig {
        let s = &self.synthetic;
        let scenes = if validation { s.val_scenes } else { s.train_scenes };
        let seed = s.seed + validation as u64;
        SynthConfig {
            lights: 1,
            supersampling: s.supersampling,
            prior_errors: PriorErrors::default(),
            variety: s.varied.then(SynthVariety::training),
            ..SynthConfig::new(SynthLayout::DtuTest, scenes, s.views_per_scene, [self.height, self.width], seed)
        }
    }

    /// Where the transfer family's scenes are, when the recipe has them (`synthetic` with `transfer_scenes` > 0).
    pub fn transfer_root(&self) -> Option<PathBuf> {
        (self.kind == DatasetKind::Synthetic && self.synthetic.transfer_scenes > 0).then(|| self.root.join("transfer"))
    }

    /// The generator settings of the transfer family.
    pub fn transfer_synth_config(&self) -> SynthConfig {
        let s = &self.synthetic;
        SynthConfig {
            seed: s.seed + 2,
            scenes: s.transfer_scenes,
            variety: Some(SynthVariety::transfer()),
            ..self.synth_config(true)
        }
    }

    /// The stress families the recipe validates on (none unless `synthetic`).
    pub fn stress_families(&self) -> &[StressFamily] {
        if self.kind == DatasetKind::Synthetic { &self.synthetic.stress_families } else { &[] }
    }

    /// Where a stress family's scenes are generated: `<root>/stress/<name>`.
    pub fn stress_root(&self, family: StressFamily) -> PathBuf {
        self.root.join("stress").join(family.name())
    }

    /// A stress family's generator settings: the held-out split's, changed as the family says
    /// (`StressFamily::configure`), with a seed of the family's own (`seed + 10 + its index in StressFamily::ALL`).
    pub fn stress_synth_config(&self, family: StressFamily) -> SynthConfig {
        self.family_synth_config(family, 10, self.synthetic.stress_scenes, true)
    }

    /// The loader settings of a stress family: the validation split's, at its root.
    pub fn stress_dataset(&self, family: StressFamily, seed: u64, precomputed_prior: bool) -> Option<DatasetConfig> {
        let root = self.stress_root(family);
        let val = self.val_dataset(seed, precomputed_prior)?;
        Some(DatasetConfig { list: Some(root.join("scans.txt")), root, ..val })
    }

    /// The loader settings of the transfer family: the validation split's, at its root.
    pub fn transfer_dataset(&self, seed: u64, precomputed_prior: bool) -> Option<DatasetConfig> {
        let root = self.transfer_root()?;
        let val = self.val_dataset(seed, precomputed_prior)?;
        Some(DatasetConfig { list: Some(root.join("scans.txt")), root, ..val })
    }
}

/// Whether a synthetic split folder already holds generated scenes.
pub fn has_scenes(split_root: &Path) -> bool {
    split_root.join(data::synth::SYNTH_MANIFEST).is_file()
}
