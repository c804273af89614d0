//! BlendedMVS low-res (768×576):
//!
//! ```text
//! {PID}/blended_images/{id:08}.jpg      (the `_masked.jpg` variants are not used)
//! {PID}/cams/{id:08}_cam.txt            K at the image resolution, four-value depth lines
//! {PID}/cams/pair.txt
//! {PID}/rendered_depth_maps/{id:08}.pfm
//! ```
//!
//! Scenes come in arbitrary units, so depths and translations are rescaled per scan by 100 / depth_min (as
//! MonoMVSNet's `datasets/blendedmvs.py`; the paper does not say), which makes the depth-unit losses comparable with
//! DTU's millimetres. MonoMVSNet takes depth_min
//! from whichever cam it reads first; this loader fixes it to the scan's first reference view in `pair.txt`, so
//! the factor does not depend on the sample order. The mask keeps pixels whose depth lies in the reference's range.

use std::path::{Path, PathBuf};

use super::{Layout, subfolders};
use crate::error::{DataError, Result};
use crate::formats::cam::{self, DepthRange, DepthRangeRule};
use crate::formats::pfm;
use crate::raster::{DepthMap, MaskMap};

#[derive(Debug)]
pub(crate) struct BlendedMvs {
    root: PathBuf,
}

impl BlendedMvs {
    pub(crate) fn new(root: &Path) -> Self {
        Self { root: root.to_path_buf() }
    }

    fn rendered_depth_path(&self, scan: &str, view: usize) -> PathBuf {
        self.root.join(scan).join("rendered_depth_maps").join(format!("{view:08}.pfm"))
    }
}

/// 100 / depth_min of the given cam file.
pub(crate) fn depth_scale(cam_path: &Path, rule: &DepthRangeRule) -> Result<f64> {
    let range = cam::read(cam_path)?.depth_range(rule, cam_path)?;
    Ok(100.0 / range.min)
}

impl Layout for BlendedMvs {
    fn discover_scans(&self) -> Result<Vec<String>> {
        subfolders(&self.root, |p| p.join("cams/pair.txt").is_file())
    }

    fn pair_path(&self, scan: &str) -> PathBuf {
        self.root.join(scan).join("cams/pair.txt")
    }

    fn cam_path(&self, scan: &str, view: usize) -> PathBuf {
        self.root.join(scan).join("cams").join(format!("{view:08}_cam.txt"))
    }

    fn image_path(&self, scan: &str, view: usize, _light: Option<usize>) -> Result<PathBuf> {
        let p = self.root.join(scan).join("blended_images").join(format!("{view:08}.jpg"));
        if p.is_file() { Ok(p) } else { Err(DataError::Missing { path: p, why: "a BlendedMVS image".into() }) }
    }

    fn depth_path(&self, scan: &str, view: usize) -> Option<PathBuf> {
        Some(self.rendered_depth_path(scan, view))
    }

    fn load_depth(
        &self,
        scan: &str,
        view: usize,
        w: usize,
        h: usize,
        range: &DepthRange,
    ) -> Result<Option<(DepthMap, MaskMap)>> {
        let path = self.rendered_depth_path(scan, view);
        let depth = pfm::read_depth(&path)?;
        if (depth.width, depth.height) != (w, h) {
            return Err(DataError::WrongSize {
                path,
                found_w: depth.width,
                found_h: depth.height,
                expected: format!("{w}×{h}, the size of the view's image"),
            });
        }
        let (lo, hi) = (range.min as f32, range.max as f32);
        let mask = depth.map(|d| d.is_finite() && d > 0.0 && d >= lo && d <= hi);
        Ok(Some((depth, mask)))
    }

    fn check_ground_truth(&self) -> Result<()> {
        Ok(())
    }
}
