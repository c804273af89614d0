//! The DTU point-cloud protocol (Aanæs et al. 2016, the official MATLAB `BaseEvalMain_web.m` /
//! `PointCompareMain.m`, as also re-implemented by DTUeval-python):
//! 1. thin the reconstruction to 0.2 mm ([`super::downsample_min_distance`]);
//! 2. accuracy = mean distance from the reconstruction's points inside the observation mask
//!    (`ObsMask{N}_10.mat`: voxel grid `ObsMask`, its bounding box `BB`, voxel size `Res`) to the GT points;
//! 3. completeness = mean distance from the GT points above the ground plane (`Plane{N}.mat`: `P`, with
//!    Pᵀ[x; y; z; 1] > 0 above) to the thinned reconstruction;
//! 4. both means drop distances of 20 mm or more (the official `MaxDist` outlier cut); overall = their mean.
//!
//! Without the mask (or the plane) every point counts, which is what synthetic scenes use.

use std::path::Path;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::{downsample_min_distance, mean_below};
use crate::error::EvalError;
use crate::kdtree::PointIndex;
use crate::mat::{MatData, MatFile};

/// A DTU observation mask: the voxels of the scan's bounding box that the structured-light scanner observed.
#[derive(Clone, Debug, PartialEq)]
pub struct ObsMask {
    /// Column-major voxel flags (MATLAB order: x fastest).
    pub mask: Vec<bool>,
    /// Grid size along x, y, z.
    pub dims: [usize; 3],
    /// Minimum corner of the bounding box `BB(1, :)`, in mm.
    pub bb_min: [f64; 3],
    /// Voxel size `Res`, in mm.
    pub res: f64,
}

impl ObsMask {
    /// Reads `ObsMask`, `BB` and `Res` from an official `ObsMask{N}_10.mat`.
    pub fn read(path: &Path) -> Result<Self, EvalError> {
        Self::from_mat(&MatFile::read(path)?, path)
    }

    pub fn from_mat(file: &MatFile, path: &Path) -> Result<Self, EvalError> {
        let var_err =
            |name: &str, reason: String| EvalError::MatVariable { path: path.into(), name: name.into(), reason };
        let get = |name: &str| file.get(name).ok_or_else(|| var_err(name, "missing".into()));
        let obs = get("ObsMask")?;
        let mask = match &obs.data {
            MatData::Logical(v) => v.clone(),
            MatData::Numeric(v) => v.iter().map(|&x| x != 0.0).collect(),
            MatData::Unsupported => return Err(var_err("ObsMask", format!("class {:?} is not a mask", obs.class))),
        };
        let mut dims = [1usize; 3];
        if obs.dims.len() > 3 || obs.dims.iter().skip(3).any(|&d| d != 1) {
            return Err(var_err("ObsMask", format!("dimensions {:?}, expected three", obs.dims)));
        }
        for (k, &d) in obs.dims.iter().take(3).enumerate() {
            dims[k] = d;
        }
        let bb = match &get("BB")?.data {
            MatData::Numeric(v) if v.len() == 6 => v.clone(),
            _ => return Err(var_err("BB", "expected a 2×3 double matrix".into())),
        };
        let res = match &get("Res")?.data {
            MatData::Numeric(v) if v.len() == 1 && v[0] > 0.0 => v[0],
            _ => return Err(var_err("Res", "expected a positive scalar".into())),
        };
        // BB is 2×3, stored column-major: [min_x, max_x, min_y, max_y, min_z, max_z].
        Ok(Self { mask, dims, bb_min: [bb[0], bb[2], bb[4]], res })
    }

    /// Whether the voxel holding `p` (nearest voxel centre, as MATLAB's `round`) was observed.
    pub fn contains(&self, p: &[f32; 3]) -> bool {
        let mut idx = [0usize; 3];
        for k in 0..3 {
            let v = ((p[k] as f64 - self.bb_min[k]) / self.res).round();
            if !(v >= 0.0 && v < self.dims[k] as f64) {
                return false;
            }
            idx[k] = v as usize;
        }
        self.mask[idx[0] + self.dims[0] * (idx[1] + self.dims[1] * idx[2])]
    }
}

/// Reads the ground plane `P` (4 values) of an official `Plane{N}.mat`.
pub fn read_plane(path: &Path) -> Result<[f64; 4], EvalError> {
    let file = MatFile::read(path)?;
    match file.get("P").map(|a| &a.data) {
        Some(MatData::Numeric(v)) if v.len() == 4 => Ok([v[0], v[1], v[2], v[3]]),
        _ => Err(EvalError::MatVariable { path: path.into(), name: "P".into(), reason: "expected 4 doubles".into() }),
    }
}

/// The knobs of the DTU protocol.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DtuOptions {
    /// Thinning radius of the reconstruction, mm (official: 0.2).
    pub downsample: f32,
    /// Distances at or above this are dropped from both means, mm (official: 20).
    pub max_dist: f32,
}

impl Default for DtuOptions {
    fn default() -> Self {
        Self { downsample: 0.2, max_dist: 20.0 }
    }
}

/// DTU scores of one scan, in mm; `None` where no distance fell below the cap.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DtuMetrics {
    pub accuracy: Option<f64>,
    pub completeness: Option<f64>,
    pub overall: Option<f64>,
    /// Points in the reconstruction as given.
    pub points: usize,
    /// After the 0.2 mm thinning.
    pub points_downsampled: usize,
    /// Thinned points inside the observation mask (all of them without a mask).
    pub points_in_mask: usize,
    /// GT points above the plane (all of them without a plane).
    pub gt_points: usize,
}

/// Scores the reconstruction `cloud` against the GT points `gt` by the DTU protocol.
pub fn evaluate_dtu(
    cloud: &[[f32; 3]],
    gt: &[[f32; 3]],
    obs_mask: Option<&ObsMask>,
    plane: Option<[f64; 4]>,
    opts: &DtuOptions,
) -> Result<DtuMetrics, EvalError> {
    let kept = downsample_min_distance(cloud, opts.downsample)?;
    let data: Vec<[f32; 3]> = kept.iter().map(|&i| cloud[i]).collect();
    let in_mask: Vec<[f32; 3]> = match obs_mask {
        Some(m) => data.par_iter().copied().filter(|p| m.contains(p)).collect(),
        None => data.clone(),
    };
    let gt_used: Vec<[f32; 3]> = match plane {
        Some(pl) => gt
            .par_iter()
            .copied()
            .filter(|p| pl[0] * p[0] as f64 + pl[1] * p[1] as f64 + pl[2] * p[2] as f64 + pl[3] > 0.0)
            .collect(),
        None => gt.to_vec(),
    };
    let gt_index = PointIndex::new(&gt_used)?;
    let accuracy = mean_below(gt_index.nearest_distances(&in_mask), opts.max_dist);
    let data_index = PointIndex::new(&data)?;
    let completeness = mean_below(data_index.nearest_distances(&gt_used), opts.max_dist);
    let overall = match (accuracy, completeness) {
        (Some(a), Some(c)) => Some(0.5 * (a + c)),
        _ => None,
    };
    Ok(DtuMetrics {
        accuracy,
        completeness,
        overall,
        points: cloud.len(),
        points_downsampled: data.len(),
        points_in_mask: in_mask.len(),
        gt_points: gt_used.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mat::MatArray;

    /// A 0.1 mm grid on the square [0, 10]² of the plane z = 0.
    fn plane_grid(z: f32) -> Vec<[f32; 3]> {
        (0..=100).flat_map(|i| (0..=100).map(move |j| [i as f32 * 0.1, j as f32 * 0.1, z])).collect()
    }

    #[test]
    fn identical_clouds_score_zero_and_an_offset_scores_the_offset() {
        let gt = plane_grid(0.0);
        let m = evaluate_dtu(&gt, &gt, None, None, &DtuOptions::default()).unwrap();
        assert!(m.accuracy.unwrap() < 1e-6 && m.completeness.unwrap() < 0.2, "{m:?}");
        // Lifting the reconstruction by 1.5 mm: every reconstructed point is 1.5 mm from the GT plane, and every
        // GT point 1.5 mm (plus at most the 0.3 mm spacing of the thinned grid, in-plane) from the reconstruction.
        let lifted = plane_grid(1.5);
        let m = evaluate_dtu(&lifted, &gt, None, None, &DtuOptions::default()).unwrap();
        assert!((m.accuracy.unwrap() - 1.5).abs() < 1e-5, "{m:?}");
        let c = m.completeness.unwrap();
        // Every thinned-away point lies within 0.2 mm of a kept one: √(1.5² + 0.2²) bounds the distances.
        assert!((1.5..1.5134).contains(&c), "{m:?}");
        assert!((m.overall.unwrap() - 0.5 * (m.accuracy.unwrap() + c)).abs() < 1e-12);
        assert!(m.points_downsampled < m.points / 4, "{m:?}");
    }

    #[test]
    fn far_points_are_dropped_and_mask_and_plane_select() {
        let gt = plane_grid(0.0);
        let mut cloud = plane_grid(0.0);
        cloud.push([5.0, 5.0, 100.0]); // an outlier 100 mm above: beyond the 20 mm cut
        let m = evaluate_dtu(&cloud, &gt, None, None, &DtuOptions::default()).unwrap();
        assert!(m.accuracy.unwrap() < 1e-6);
        // An observation mask of two voxels of 5 mm along x: only x < 7.5 is observed (voxel centres 0 and 5).
        let mask = ObsMask { mask: vec![true, true], dims: [2, 1, 1], bb_min: [0.0, 0.0, 0.0], res: 5.0 };
        assert!(
            mask.contains(&[7.4, 2.4, 2.4]) && !mask.contains(&[7.6, 0.0, 0.0]) && !mask.contains(&[0.0, 2.6, 0.0])
        );
        // A plane that keeps the GT points with x > 5.05: P = [1 0 0 -5.05].
        let m = evaluate_dtu(&cloud, &gt, Some(&mask), Some([1.0, 0.0, 0.0, -5.05]), &DtuOptions::default()).unwrap();
        assert_eq!(m.gt_points, 50 * 101);
        assert!(m.points_in_mask < m.points_downsampled);
    }

    #[test]
    fn reads_the_official_variable_layout() {
        let dir = std::env::temp_dir().join(format!("m2depth-dtu-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // 3×2×2 grid, only voxel (2, 1, 1) observed; BB min (-1, -2, -3), Res 0.5.
        let mut flags = vec![false; 12];
        flags[2 + 3 * (1 + 2)] = true;
        let obs = MatFile {
            arrays: vec![
                MatArray::logical("ObsMask", vec![3, 2, 2], flags),
                MatArray::numeric("BB", vec![2, 3], vec![-1.0, 9.0, -2.0, 9.0, -3.0, 9.0]),
                MatArray::numeric("Res", vec![1, 1], vec![0.5]),
            ],
        };
        let path = dir.join("ObsMask1_10.mat");
        obs.write(&path, true).unwrap();
        let mask = ObsMask::read(&path).unwrap();
        assert_eq!(mask.dims, [3, 2, 2]);
        assert_eq!(mask.bb_min, [-1.0, -2.0, -3.0]);
        assert!(mask.contains(&[0.0, -1.5, -2.5]));
        assert!(!mask.contains(&[-0.5, -1.5, -2.5]));
        let plane = MatFile { arrays: vec![MatArray::numeric("P", vec![4, 1], vec![0.0, 0.0, 1.0, -2.0])] };
        let ppath = dir.join("Plane1.mat");
        plane.write(&ppath, false).unwrap();
        assert_eq!(read_plane(&ppath).unwrap(), [0.0, 0.0, 1.0, -2.0]);
        assert!(read_plane(&path).unwrap_err().to_string().contains("`P`"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
