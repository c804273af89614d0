//! The scene layout of the DTU test set, of MVSNet-preprocessed Tanks and Temples and of any user scene:
//!
//! ```text
//! {scene}/images/{id:08}.jpg (or .png)
//! {scene}/cams/{id:08}_cam.txt        K at the image resolution
//! {scene}/pair.txt
//! {scene}/depths/{id:08}.pfm          optional ground truth at the image resolution (synthetic scenes have it)
//! ```

use std::path::{Path, PathBuf};

use super::{Layout, subfolders};
use crate::error::{DataError, Result};
use crate::formats::cam::DepthRange;
use crate::formats::pfm;
use crate::raster::{DepthMap, MaskMap};

#[derive(Debug)]
pub(crate) struct SceneLayout {
    root: PathBuf,
}

impl SceneLayout {
    pub(crate) fn new(root: &Path) -> Self {
        Self { root: root.to_path_buf() }
    }
}

impl Layout for SceneLayout {
    fn discover_scans(&self) -> Result<Vec<String>> {
        subfolders(&self.root, |p| p.join("pair.txt").is_file())
    }

    fn pair_path(&self, scan: &str) -> PathBuf {
        self.root.join(scan).join("pair.txt")
    }

    fn cam_path(&self, scan: &str, view: usize) -> PathBuf {
        self.root.join(scan).join("cams").join(format!("{view:08}_cam.txt"))
    }

    fn image_path(&self, scan: &str, view: usize, _light: Option<usize>) -> Result<PathBuf> {
        let dir = self.root.join(scan).join("images");
        for ext in ["jpg", "png"] {
            let p = dir.join(format!("{view:08}.{ext}"));
            if p.is_file() {
                return Ok(p);
            }
        }
        Err(DataError::Missing {
            path: dir.join(format!("{view:08}.jpg")),
            why: "the view's image (.jpg or .png)".into(),
        })
    }

    fn depth_path(&self, scan: &str, view: usize) -> Option<PathBuf> {
        Some(self.root.join(scan).join("depths").join(format!("{view:08}.pfm")))
    }

    fn load_depth(
        &self,
        scan: &str,
        view: usize,
        w: usize,
        h: usize,
        _range: &DepthRange,
    ) -> Result<Option<(DepthMap, MaskMap)>> {
        let Some(path) = self.depth_path(scan, view).filter(|p| p.is_file()) else { return Ok(None) };
        let depth = pfm::read_depth(&path)?;
        if (depth.width, depth.height) != (w, h) {
            return Err(DataError::WrongSize {
                path,
                found_w: depth.width,
                found_h: depth.height,
                expected: format!("{w}×{h}, the size of the view's image"),
            });
        }
        let mask = depth.valid_mask();
        Ok(Some((depth, mask)))
    }

    fn check_ground_truth(&self) -> Result<()> {
        let found = subfolders(&self.root, |p| p.join("depths").is_dir())?;
        if found.is_empty() {
            return Err(DataError::Missing {
                path: self.root.join("{scene}/depths"),
                why: "training on the scene layout needs ground-truth depth maps {scene}/depths/{id:08}.pfm".into(),
            });
        }
        Ok(())
    }
}
