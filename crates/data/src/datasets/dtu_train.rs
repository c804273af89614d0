//! DTU training set as preprocessed by MVSNet, plus the full-resolution `Depths_raw`:
//!
//! ```text
//! Cameras/pair.txt                                   shared by all scans
//! Cameras/train/{id:08}_cam.txt                      K at 1/4 of the 640×512 images (160×128)
//! Rectified/scan{N}_train/rect_{id+1:03}_{light}_r5000.png   640×512, lights 0 … 6
//! Depths/scan{N}_train/depth_map_{id:04}.pfm         160×128 (not used: too coarse for stages 3–4)
//! Depths_raw/scan{N}/depth_map_{id:04}.pfm           1600×1200, required
//! Depths_raw/scan{N}/depth_visual_{id:04}.png        optional mask (> 10 = valid)
//! ```
//!
//! The 640×512 ground truth is the raw map ×0.5 nearest (800×600) centre-cropped to the image size (offsets
//! (80, 44)), the same crop the images had (CasMVSNet / MVSFormer++ / MonoMVSNet; the paper does not say).

use std::path::{Path, PathBuf};

use super::{Layout, subfolders};
use crate::error::{DataError, Result};
use crate::formats::cam::DepthRange;
use crate::formats::{image, pfm};
use crate::raster::{DepthMap, MaskMap};

#[derive(Debug)]
pub(crate) struct DtuTrain {
    root: PathBuf,
    lights: Vec<usize>,
}

impl DtuTrain {
    pub(crate) fn new(root: &Path, lights: &[usize]) -> Self {
        Self { root: root.to_path_buf(), lights: lights.to_vec() }
    }

    fn raw_dir(&self, scan: &str) -> PathBuf {
        self.root.join("Depths_raw").join(scan)
    }

    fn raw_depth_path(&self, scan: &str, view: usize) -> PathBuf {
        self.raw_dir(scan).join(format!("depth_map_{view:04}.pfm"))
    }
}

/// The window of the half-resolution raw map that the `w`×`h` images were cropped to: centred.
pub(crate) fn crop_offsets(half_w: usize, half_h: usize, w: usize, h: usize) -> (usize, usize) {
    ((half_w - w) / 2, (half_h - h) / 2)
}

impl Layout for DtuTrain {
    fn discover_scans(&self) -> Result<Vec<String>> {
        let dir = self.root.join("Rectified");
        if !dir.is_dir() {
            return Err(DataError::Missing {
                path: dir,
                why: "the DTU training images (Rectified/scan{N}_train/)".into(),
            });
        }
        let mut names = subfolders(&dir, |p| {
            p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with("scan") && n.ends_with("_train"))
        })?;
        for n in &mut names {
            n.truncate(n.len() - "_train".len());
        }
        Ok(names)
    }

    fn pair_path(&self, _scan: &str) -> PathBuf {
        self.root.join("Cameras/pair.txt")
    }

    fn cam_path(&self, _scan: &str, view: usize) -> PathBuf {
        self.root.join("Cameras/train").join(format!("{view:08}_cam.txt"))
    }

    fn cam_scale(&self) -> f64 {
        4.0
    }

    fn image_path(&self, scan: &str, view: usize, light: Option<usize>) -> Result<PathBuf> {
        let light = light.unwrap_or(3);
        let p = self
            .root
            .join("Rectified")
            .join(format!("{scan}_train"))
            .join(format!("rect_{:03}_{light}_r5000.png", view + 1));
        if p.is_file() { Ok(p) } else { Err(DataError::Missing { path: p, why: "a DTU training image".into() }) }
    }

    fn lights(&self) -> Vec<Option<usize>> {
        self.lights.iter().map(|&l| Some(l)).collect()
    }

    fn depth_path(&self, scan: &str, view: usize) -> Option<PathBuf> {
        Some(self.raw_depth_path(scan, view))
    }

    fn load_depth(
        &self,
        scan: &str,
        view: usize,
        w: usize,
        h: usize,
        _range: &DepthRange,
    ) -> Result<Option<(DepthMap, MaskMap)>> {
        let path = self.raw_depth_path(scan, view);
        if !path.is_file() {
            return Err(DataError::Missing {
                path,
                why: "the full-resolution ground truth of this view (Depths_raw)".into(),
            });
        }
        let raw = pfm::read_depth(&path)?;
        let half = raw.downsample_nearest(2);
        if half.width < w || half.height < h {
            return Err(DataError::WrongSize {
                path,
                found_w: raw.width,
                found_h: raw.height,
                expected: format!("at least twice the {w}×{h} images (1600×1200 for 640×512)"),
            });
        }
        let (x0, y0) = crop_offsets(half.width, half.height, w, h);
        let depth = half.crop(x0, y0, w, h);
        let mut mask = depth.valid_mask();
        let visual = self.raw_dir(scan).join(format!("depth_visual_{view:04}.png"));
        if visual.is_file() {
            let vis = image::read_mask(&visual, 10)?;
            if (vis.width, vis.height) != (raw.width, raw.height) {
                return Err(DataError::WrongSize {
                    path: visual,
                    found_w: vis.width,
                    found_h: vis.height,
                    expected: format!("{}×{} like {}", raw.width, raw.height, path.display()),
                });
            }
            let vis = vis.downsample_nearest(2).crop(x0, y0, w, h);
            for (m, v) in mask.data.iter_mut().zip(vis.data) {
                *m &= v;
            }
        }
        Ok(Some((depth, mask)))
    }

    fn check_ground_truth(&self) -> Result<()> {
        let dir = self.root.join("Depths_raw");
        if dir.is_dir() {
            return Ok(());
        }
        Err(DataError::Missing {
            path: dir,
            why: "DTU training needs the full-resolution depth maps Depths_raw/scan{N}/depth_map_{id:04}.pfm \
                  (1600×1200): the 160×128 Depths/ maps cannot supervise stages 3 and 4. Download Depths_raw.zip \
                  (see datasets/dtu/README.md) and unpack it into the DTU training root"
                .into(),
        })
    }
}
