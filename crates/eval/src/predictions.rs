//! The folder `m2depth infer` writes per scan, which `fuse` and `eval-depth` read:
//!
//! ```text
//! {out}/{scan}/depth/{id:08}.pfm              final depth (stage 4 D_K^mvs), dataset units, H × W
//! {out}/{scan}/confidence/{id:08}.pfm         final confidence in [0, 1], H × W
//! {out}/{scan}/cams/{id:08}_cam.txt           the camera of that H × W grid (K after resize/crop), depth range
//! {out}/{scan}/mono/before/{id:08}.pfm        D_mono entering stage 1 (H/8 × W/8)
//! {out}/{scan}/mono/after/{id:08}.pfm         D_mono after the last MDR iteration (H × W)
//! {out}/{scan}/stages/stage{l}/depth/…, confidence/…   per-stage outputs (H_l × W_l), with --save-stages
//! {out}/{scan}/vis/{id:08}_{depth,confidence,mono_before,mono_after}.png
//! {out}/{scan}/scan.json                      [`ScanRecord`]: size, V, the sources each reference used
//! {out}/infer.json                            the run: checkpoint, dataset, timings, peak memory
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::EvalError;

/// What one scan's inference used (`scan.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScanRecord {
    /// The scan's name.
    pub scan: String,
    /// Input resolution [H, W].
    pub size: [usize; 2],
    /// V, counting the reference.
    pub views: usize,
    /// The explicit view set of `--view-ids` (each the reference in turn, the others its sources), if given.
    pub view_ids: Option<Vec<usize>>,
    /// Reference view → the sources it was run with.
    pub sources: BTreeMap<usize, Vec<usize>>,
}

/// Paths inside one scan's prediction folder.
#[derive(Clone, Debug, PartialEq)]
pub struct PredictionDir {
    /// The scan's prediction folder (`OUT/{scan}`).
    pub root: PathBuf,
}

/// The kinds of per-view maps written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MapKind {
    /// The final depth D (`depth/`).
    Depth,
    /// The final confidence (`confidence/`).
    Confidence,
    /// D_mono entering stage 1, at H/8 × W/8 (`mono/before/`).
    MonoBefore,
    /// D_mono after the last stage's MDR (`mono/after/`).
    MonoAfter,
}

impl PredictionDir {
    /// The prediction folder at `root`.
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The folder of `kind` at the final resolution, or of stage `l` (1..=4) when given.
    pub fn map_dir(&self, kind: MapKind, stage: Option<usize>) -> PathBuf {
        let base = match stage {
            Some(l) => self.root.join("stages").join(format!("stage{l}")),
            None => self.root.clone(),
        };
        match kind {
            MapKind::Depth => base.join("depth"),
            MapKind::Confidence => base.join("confidence"),
            MapKind::MonoBefore => base.join("mono").join("before"),
            MapKind::MonoAfter => base.join("mono").join("after"),
        }
    }

    /// The PFM of `kind` for reference `view` (`{view:08}.pfm`), final or of stage `l` (1..=4).
    pub fn map(&self, kind: MapKind, stage: Option<usize>, view: usize) -> PathBuf {
        self.map_dir(kind, stage).join(format!("{view:08}.pfm"))
    }

    /// The camera of `view`'s depth-map grid, in file units (`cams/{view:08}_cam.txt`).
    pub fn cam(&self, view: usize) -> PathBuf {
        self.root.join("cams").join(format!("{view:08}_cam.txt"))
    }

    /// The colourised PNG of map `what` (`depth`, `confidence`, `mono_before`, `mono_after`) of `view`.
    pub fn vis(&self, view: usize, what: &str) -> PathBuf {
        self.root.join("vis").join(format!("{view:08}_{what}.png"))
    }

    /// Where the scan's [`ScanRecord`] is (`scan.json`).
    pub fn record_path(&self) -> PathBuf {
        self.root.join("scan.json")
    }

    /// The scan's record, when `infer` wrote one.
    pub fn record(&self) -> Result<Option<ScanRecord>, EvalError> {
        let path = self.record_path();
        if !path.is_file() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path).map_err(|e| EvalError::io(&path, e))?;
        serde_json::from_str(&text).map(Some).map_err(|source| EvalError::Json { path, source })
    }

    /// Writes the scan's record (creating the folder).
    pub fn write_record(&self, record: &ScanRecord) -> Result<(), EvalError> {
        let path = self.record_path();
        std::fs::create_dir_all(&self.root).map_err(|e| EvalError::io(&self.root, e))?;
        let text =
            serde_json::to_string_pretty(record).map_err(|source| EvalError::Json { path: path.clone(), source })?;
        common::atomic::write_file(&path, (text + "\n").as_bytes()).map_err(|e| EvalError::io(&path, e))
    }

    /// View ids with a final depth map, ascending.
    pub fn views(&self) -> Result<Vec<usize>, EvalError> {
        pfm_ids(&self.map_dir(MapKind::Depth, None))
    }
}

/// Ids of the `{id:08}.pfm` files of a folder, ascending.
pub fn pfm_ids(dir: &Path) -> Result<Vec<usize>, EvalError> {
    let rd = std::fs::read_dir(dir).map_err(|e| EvalError::io(dir, e))?;
    let mut ids = Vec::new();
    for entry in rd {
        let path = entry.map_err(|e| EvalError::io(dir, e))?.path();
        if path.extension().is_some_and(|e| e == "pfm")
            && let Some(id) = path.file_stem().and_then(|s| s.to_str()).and_then(|s| s.parse::<usize>().ok())
        {
            ids.push(id);
        }
    }
    ids.sort_unstable();
    Ok(ids)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_and_record_round_trip() {
        let dir = std::env::temp_dir().join(format!("m2depth-pred-{}", std::process::id()));
        let p = PredictionDir::new(dir.join("scan1"));
        assert_eq!(p.map(MapKind::Depth, None, 7), dir.join("scan1/depth/00000007.pfm"));
        assert_eq!(p.map(MapKind::Confidence, Some(2), 7), dir.join("scan1/stages/stage2/confidence/00000007.pfm"));
        assert_eq!(p.map(MapKind::MonoBefore, None, 0), dir.join("scan1/mono/before/00000000.pfm"));
        assert_eq!(p.record().unwrap(), None);
        let record = ScanRecord {
            scan: "scan1".into(),
            size: [64, 128],
            views: 3,
            view_ids: Some(vec![22, 25, 28]),
            sources: BTreeMap::from([(22, vec![25, 28])]),
        };
        p.write_record(&record).unwrap();
        assert_eq!(p.record().unwrap(), Some(record));
        std::fs::create_dir_all(p.map_dir(MapKind::Depth, None)).unwrap();
        for name in ["00000010.pfm", "00000002.pfm", "notes.txt", "x.pfm"] {
            std::fs::write(p.map_dir(MapKind::Depth, None).join(name), b"").unwrap();
        }
        assert_eq!(p.views().unwrap(), vec![2, 10]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
