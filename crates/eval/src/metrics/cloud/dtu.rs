//! The DTU point-cloud protocol (Aanæs et al. 2016), step by step as the official MATLAB code
//! (`BaseEvalMain_web.m`, `PointCompareMain.m`, `MaxDistCP.m`, `ComputeStat_web.m`) and DTUeval-python's `eval.py`
//! run it:
//! 1. thin the reconstruction to 0.2 mm ([`super::downsample_min_distance`], `reducePts_haa`);
//! 2. `data_in`: the thinned points inside the mask's bounding box `BB` grown by the 60 mm patch,
//!    `BB_min − 60 ≤ p < BB_max + 120` per axis (DTUeval-python's `inbound`: the region `MaxDistCP.m` searches
//!    with its 60 mm blocks);
//! 3. `data_in_obs`: the `data_in` points whose voxel `round((p − BB_min) / Res + 1)` (MATLAB, 1-based) is set in
//!    `ObsMask` (`ObsMask{N}_10.mat`; `DataInMask` of `PointCompareMain.m`);
//! 4. accuracy = mean distance from `data_in_obs` to the nearest point of the *whole* STL cloud;
//! 5. `stl_above`: the STL points above the ground plane, Pᵀ[x y z 1] > 0 (`Plane{N}.mat`, `StlAbovePlane`);
//! 6. completeness = mean distance from `stl_above` to the nearest point of `data_in`;
//! 7. both means keep only distances below 20 mm (`MaxDist`, `ComputeStat_web.m`); overall = their mean.
//!
//! The plane only picks the STL points that count for completeness: accuracy is measured against every STL point,
//! the ground included. Without the mask there is no crop and every thinned point counts for accuracy; without the
//! plane every STL point counts for completeness (what synthetic scenes use).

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
    /// Maximum corner of the bounding box `BB(2, :)`, in mm.
    pub bb_max: [f64; 3],
    /// Voxel size `Res`, in mm.
    pub res: f64,
}

impl ObsMask {
    /// Reads `ObsMask`, `BB` and `Res` from an official `ObsMask{N}_10.mat`.
    pub fn read(path: &Path) -> Result<Self, EvalError> {
        Self::from_mat(&MatFile::read(path)?, path)
    }

    /// The same from a MAT file already read (`path` names it in errors).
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
        if obs.dims.iter().product::<usize>() != mask.len() {
            return Err(var_err("ObsMask", format!("{} values for dimensions {:?}", mask.len(), obs.dims)));
        }
        Ok(Self { mask, dims, bb_min: [bb[0], bb[2], bb[4]], bb_max: [bb[1], bb[3], bb[5]], res })
    }

    /// Whether the voxel holding `p` was observed. The voxel is MATLAB's `round((p − BB_min) / Res + 1)` (1-based;
    /// `round` rounds halves away from zero, as `f64::round`), which must lie in `1..=dims` on every axis.
    pub fn contains(&self, p: &[f32; 3]) -> bool {
        let mut idx = [0usize; 3];
        for k in 0..3 {
            let v = ((p[k] as f64 - self.bb_min[k]) / self.res + 1.0).round();
            if !(v >= 1.0 && v <= self.dims[k] as f64) {
                return false;
            }
            idx[k] = v as usize - 1;
        }
        self.mask[idx[0] + self.dims[0] * (idx[1] + self.dims[1] * idx[2])]
    }

    /// Whether `p` lies in the bounding box grown by `patch`: `BB_min − patch ≤ p < BB_max + 2·patch` on every
    /// axis (DTUeval-python's `inbound`).
    pub fn in_patch_box(&self, p: &[f32; 3], patch: f64) -> bool {
        (0..3).all(|k| {
            let v = p[k] as f64;
            v >= self.bb_min[k] - patch && v < self.bb_max[k] + 2.0 * patch
        })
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
    /// With a mask: the reconstruction is cropped to `BB_min − patch ≤ p < BB_max + 2·patch`, mm (official: 60).
    #[serde(default = "default_patch")]
    pub patch: f32,
}

fn default_patch() -> f32 {
    60.0
}

impl Default for DtuOptions {
    fn default() -> Self {
        Self { downsample: 0.2, max_dist: 20.0, patch: default_patch() }
    }
}

/// DTU scores of one scan, in mm; `None` where no distance fell below the cap.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DtuMetrics {
    /// Mean distance from the reconstruction to the ground truth (capped), mm.
    pub accuracy: Option<f64>,
    /// Mean distance from the ground truth to the reconstruction (capped), mm.
    pub completeness: Option<f64>,
    /// The mean of accuracy and completeness, mm.
    pub overall: Option<f64>,
    /// Points in the reconstruction as given.
    pub points: usize,
    /// After the 0.2 mm thinning.
    pub points_downsampled: usize,
    /// Thinned points inside the bounding box grown by the patch (all of them without a mask): they count for
    /// completeness.
    #[serde(default)]
    pub points_in_bbox: usize,
    /// Of those, the points inside the observation mask (all of them without a mask): they count for accuracy.
    pub points_in_mask: usize,
    /// GT points above the plane (all of them without a plane): they count for completeness.
    pub gt_points: usize,
    /// All GT points: accuracy is measured against every one of them.
    #[serde(default)]
    pub gt_points_total: usize,
}

/// Scores the reconstruction `cloud` against the GT (STL) points `gt` by the DTU protocol (the steps of the
/// module documentation).
pub fn evaluate_dtu(
    cloud: &[[f32; 3]],
    gt: &[[f32; 3]],
    obs_mask: Option<&ObsMask>,
    plane: Option<[f64; 4]>,
    opts: &DtuOptions,
) -> Result<DtuMetrics, EvalError> {
    // 1. Thinning.
    let kept = downsample_min_distance(cloud, opts.downsample)?;
    let data: Vec<[f32; 3]> = kept.iter().map(|&i| cloud[i]).collect();
    // 2. The crop to the bounding box and its patch, 3. the observation mask.
    let (data_in, data_in_obs): (Vec<[f32; 3]>, Vec<[f32; 3]>) = match obs_mask {
        Some(m) => {
            let patch = opts.patch as f64;
            let data_in: Vec<[f32; 3]> = data.par_iter().copied().filter(|p| m.in_patch_box(p, patch)).collect();
            let data_in_obs = data_in.par_iter().copied().filter(|p| m.contains(p)).collect();
            (data_in, data_in_obs)
        }
        None => (data.clone(), data),
    };
    // 4. Accuracy: to the nearest point of the whole STL cloud.
    let stl_index = PointIndex::new(gt)?;
    let accuracy = mean_below(stl_index.nearest_distances(&data_in_obs), opts.max_dist);
    drop(stl_index);
    // 5. The STL points above the ground plane, 6. completeness: from them to the cropped reconstruction.
    let stl_above: Vec<[f32; 3]> = match plane {
        Some(pl) => gt
            .par_iter()
            .copied()
            .filter(|p| pl[0] * p[0] as f64 + pl[1] * p[1] as f64 + pl[2] * p[2] as f64 + pl[3] > 0.0)
            .collect(),
        None => gt.to_vec(),
    };
    let data_index = PointIndex::new(&data_in)?;
    let completeness = mean_below(data_index.nearest_distances(&stl_above), opts.max_dist);
    // 7. Overall.
    let overall = match (accuracy, completeness) {
        (Some(a), Some(c)) => Some(0.5 * (a + c)),
        _ => None,
    };
    Ok(DtuMetrics {
        accuracy,
        completeness,
        overall,
        points: cloud.len(),
        points_downsampled: kept.len(),
        points_in_bbox: data_in.len(),
        points_in_mask: data_in_obs.len(),
        gt_points: stl_above.len(),
        gt_points_total: gt.len(),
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
        let mask = ObsMask {
            mask: vec![true, true],
            dims: [2, 1, 1],
            bb_min: [0.0, 0.0, 0.0],
            bb_max: [5.0, 0.0, 0.0],
            res: 5.0,
        };
        assert!(
            mask.contains(&[7.4, 2.4, 2.4]) && !mask.contains(&[7.6, 0.0, 0.0]) && !mask.contains(&[0.0, 2.6, 0.0])
        );
        // A plane that keeps the GT points with x > 5.05: P = [1 0 0 -5.05].
        let m = evaluate_dtu(&cloud, &gt, Some(&mask), Some([1.0, 0.0, 0.0, -5.05]), &DtuOptions::default()).unwrap();
        assert_eq!((m.gt_points, m.gt_points_total), (50 * 101, 101 * 101));
        assert!(m.points_in_mask < m.points_downsampled);
        // The outlier (z = 100) is inside the crop (z < 0 + 2 · 60) but outside the mask.
        assert_eq!(m.points_in_bbox, m.points_downsampled);
        // The plane does not select the GT for accuracy: the reconstruction is the GT grid itself, so every masked
        // point, those with x < 5.05 included, is at distance 0 (against the GT above the plane, x > 5.05, the
        // points at x < 5.05 would score their distance to the line x = 5.1).
        assert!(m.accuracy.unwrap() < 1e-6, "{m:?}");
    }

    /// A table top (z = 5) standing over a ground (z = 0), both in the GT, the ground below the plane z = 1.
    /// The reconstruction: the table top lifted by 0.3 and the ground lifted by 0.5, each a 0.5 mm grid on
    /// [0, 10]² (no thinning at 0.2 mm), plus two points outside the crop.
    #[test]
    fn accuracy_is_measured_against_the_whole_stl_and_completeness_from_above_the_plane() {
        let grid = |z: f32| -> Vec<[f32; 3]> {
            (0..=20).flat_map(|i| (0..=20).map(move |j| [i as f32 * 0.5, j as f32 * 0.5, z])).collect()
        };
        let mut gt = grid(0.0);
        gt.extend(grid(5.0));
        let mut cloud = grid(5.3);
        cloud.extend(grid(0.5));
        // Outside BB_min − 60 ≤ x < BB_max + 120 = [−60, 130).
        cloud.push([-65.0, 5.0, 5.0]);
        cloud.push([200.0, 5.0, 5.0]);
        // BB = [0, 10] × [0, 10] × [0, 5], 1 mm voxels (11 × 11 × 6), all observed but the column x = 10: the
        // voxel of x is round(x + 1) (1-based), so x = 9.5 rounds (half away from zero) into it and is not observed
        // either; x = 9 is.
        let dims = [11, 11, 6];
        let mask: Vec<bool> = (0..11 * 11 * 6).map(|i| i % 11 != 10).collect();
        let obs = ObsMask { mask, dims, bb_min: [0.0; 3], bb_max: [10.0, 10.0, 5.0], res: 1.0 };
        assert!(obs.contains(&[9.0, 5.0, 5.3]) && !obs.contains(&[9.5, 5.0, 5.3]) && obs.contains(&[-0.5, 0.0, 0.5]));
        let plane = [0.0, 0.0, 1.0, -1.0];
        let m = evaluate_dtu(&cloud, &gt, Some(&obs), Some(plane), &DtuOptions::default()).unwrap();
        assert_eq!((m.points, m.points_downsampled, m.points_in_bbox), (884, 884, 882));
        // 19 of the 21 columns of x are observed, on both layers.
        assert_eq!(m.points_in_mask, 2 * 19 * 21);
        assert_eq!((m.gt_points, m.gt_points_total), (441, 882));
        // Accuracy: each table point is 0.3 from the GT table top, each ground point 0.5 from the GT ground, in
        // equal numbers: 0.4. (Against the GT above the plane only, the ground points would score 4.5: 2.4.)
        assert!((m.accuracy.unwrap() - 0.4).abs() < 1e-6, "{m:?}");
        // Completeness: each GT table-top point is 0.3 from the reconstructed table top (the ground's GT does not
        // count); the unobserved column still counts, only the mask's crop limits the reconstruction here.
        assert!((m.completeness.unwrap() - 0.3).abs() < 1e-6, "{m:?}");
        assert!((m.overall.unwrap() - 0.35).abs() < 1e-6, "{m:?}");
        // A patch of 0 crops the reconstruction to [0, 10)² × [0, 5): the table top (z = 5.3) and the ground's rows x = 10
        // and y = 10 leave it, so completeness is the distance from the GT table top to the reconstructed ground
        // on [0, 9.5]²: 4.5 below it, √(0.5² + 4.5²) from its 40 edge points, √(2 · 0.5² + 4.5²) from its corner.
        let opts = DtuOptions { patch: 0.0, ..DtuOptions::default() };
        let m = evaluate_dtu(&cloud, &gt, Some(&obs), Some(plane), &opts).unwrap();
        assert_eq!(m.points_in_bbox, 400);
        let expected = (400.0 * 4.5 + 40.0 * 20.5f64.sqrt() + 20.75f64.sqrt()) / 441.0;
        assert!((m.completeness.unwrap() - expected).abs() < 1e-5, "{m:?}");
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
        assert_eq!((mask.bb_min, mask.bb_max), ([-1.0, -2.0, -3.0], [9.0, 9.0, 9.0]));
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
