//! Tanks and Temples precision / recall / F-score (Knapitsch et al. 2017), as the official toolbox's
//! `python_toolbox/evaluation/run.py` and `evaluation.py` (`EvaluateHisto`) compute them: the reconstruction is
//! mapped into the GT frame by a 4×4 transform, both clouds are cropped by the scene's `{scene}.json` selection
//! volume (Open3D's `SelectionPolygonVolume`, [`CropVolume`]) and voxel-down-sampled at τ/2 (Open3D's
//! `voxel_down_sample`, [`super::voxel_downsample`]); the distances from each point to the nearest point of the
//! other cloud are taken both ways; precision = % of reconstructed points with distance < τ, recall = % of GT points
//! with distance < τ, F = 2PR / (P + R) (all 0 when either cloud is empty). τ is the scene's threshold
//! ([`scene_threshold`]).
//!
//! Deviations from the official script (docs/EVALUATION.md lists them too):
//! - the transform is `{scene}_trans.txt` as given: the script instead registers the reconstruction's camera
//!   trajectory (a `.log` file) to the COLMAP reference trajectory `{scene}_COLMAP_SfM.log` mapped by
//!   `{scene}_trans.txt` (RANSAC on the camera centres), which comes to `{scene}_trans.txt` only for a
//!   reconstruction in the frame of that COLMAP reference;
//! - no ICP refinement: the script refines that alignment by three rounds of point-to-point ICP with scale (voxel
//!   τ and threshold 80τ, voxel τ/2 and 20τ, then 2τ on the uniformly down-sampled clouds, 20 iterations each), so
//!   the alignment must already be right;
//! - coordinates are f32 after the transform (Open3D keeps f64), which moves points by ~1e-7 of their magnitude.

use std::path::Path;

use nalgebra::{Matrix4, Vector4};
use serde::{Deserialize, Serialize};

use super::voxel_downsample;
use crate::error::EvalError;
use crate::kdtree::PointIndex;
use crate::ply::PointCloud;

/// The official τ of the Tanks and Temples training scenes (the ones with public GT), in scene units.
pub fn scene_threshold(scene: &str) -> Option<f32> {
    Some(match scene.to_ascii_lowercase().as_str() {
        "barn" => 0.01,
        "caterpillar" => 0.005,
        "church" => 0.025,
        "courthouse" => 0.025,
        "ignatius" => 0.003,
        "meetingroom" => 0.01,
        "truck" => 0.005,
        _ => return None,
    })
}

/// Open3D's `SelectionPolygonVolume` as stored in the scenes' crop files: a polygon in the plane orthogonal
/// to one axis, extruded between two values of that axis.
#[derive(Clone, Debug, PartialEq)]
pub struct CropVolume {
    /// 0, 1 or 2 for `orthogonal_axis` X, Y, Z.
    pub axis: usize,
    /// The lower end of the extrusion along `axis`.
    pub axis_min: f64,
    /// The upper end of the extrusion along `axis`.
    pub axis_max: f64,
    /// Polygon vertices in the two remaining coordinates (in x, y, z order with `axis` left out).
    pub polygon: Vec<[f64; 2]>,
}

impl CropVolume {
    /// Reads a crop file (`{"axis_max", "axis_min", "bounding_polygon": [[x, y, z], ...], "orthogonal_axis"}`).
    pub fn read_json(path: &Path) -> Result<Self, EvalError> {
        let text = std::fs::read_to_string(path).map_err(|e| EvalError::io(path, e))?;
        let err = |reason: String| EvalError::JsonContent { path: path.into(), reason };
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|source| EvalError::Json { path: path.into(), source })?;
        let num =
            |key: &str| v.get(key).and_then(serde_json::Value::as_f64).ok_or_else(|| err(format!("no number `{key}`")));
        let axis = match v.get("orthogonal_axis").and_then(|x| x.as_str()).map(str::to_ascii_uppercase).as_deref() {
            Some("X") => 0,
            Some("Y") => 1,
            Some("Z") => 2,
            other => return Err(err(format!("`orthogonal_axis` is {other:?}, expected X, Y or Z"))),
        };
        let keep: Vec<usize> = (0..3).filter(|&k| k != axis).collect();
        let polygon = v
            .get("bounding_polygon")
            .and_then(|p| p.as_array())
            .ok_or_else(|| err("no array `bounding_polygon`".into()))?
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let c: Option<Vec<f64>> =
                    p.as_array().map(|a| a.iter().filter_map(serde_json::Value::as_f64).collect());
                match c {
                    Some(c) if c.len() == 3 => Ok([c[keep[0]], c[keep[1]]]),
                    _ => Err(err(format!("`bounding_polygon[{i}]` is not three numbers"))),
                }
            })
            .collect::<Result<Vec<_>, _>>()?;
        if polygon.len() < 3 {
            return Err(err(format!("`bounding_polygon` has {} vertices, needs at least 3", polygon.len())));
        }
        Ok(Self { axis, axis_min: num("axis_min")?, axis_max: num("axis_max")?, polygon })
    }

    /// Whether `p` lies inside the volume, decided as Open3D's `SelectionPolygonVolume::CropInPolygon` does,
    /// boundaries included: `axis_min ≤ a ≤ axis_max` along the axis; in the polygon's plane (coordinates u, v),
    /// an edge counts when one end has v' < v and the other v' ≥ v, and the point is inside when an odd number of
    /// those edges cross the line v = const strictly left of u (so the bottom and left edges of a square are
    /// outside, its top and right edges inside).
    pub fn contains(&self, p: &[f32; 3]) -> bool {
        let a = p[self.axis] as f64;
        if a < self.axis_min || a > self.axis_max {
            return false;
        }
        let keep: Vec<usize> = (0..3).filter(|&k| k != self.axis).collect();
        let (u, v) = (p[keep[0]] as f64, p[keep[1]] as f64);
        let n = self.polygon.len();
        let mut left = 0usize;
        for i in 0..n {
            let [ui, vi] = self.polygon[i];
            let [uj, vj] = self.polygon[(i + 1) % n];
            if (vi < v && vj >= v) || (vj < v && vi >= v) {
                let node = ui + (v - vi) / (vj - vi) * (uj - ui);
                if node < u {
                    left += 1;
                }
            }
        }
        left % 2 == 1
    }
}

/// Reads a 4×4 matrix written as 16 whitespace-separated numbers, row by row (`{scene}_trans.txt`).
pub fn read_transform(path: &Path) -> Result<Matrix4<f64>, EvalError> {
    let text = std::fs::read_to_string(path).map_err(|e| EvalError::io(path, e))?;
    let values: Vec<f64> = text
        .split_whitespace()
        .map(str::parse::<f64>)
        .collect::<Result<_, _>>()
        .map_err(|e| EvalError::invalid(path.display().to_string(), format!("not a number: {e}")))?;
    if values.len() != 16 {
        return Err(EvalError::invalid(path.display().to_string(), format!("{} numbers, expected 16", values.len())));
    }
    Ok(Matrix4::from_row_slice(&values))
}

/// Precision, recall and F-score in percent at the threshold τ.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TntMetrics {
    /// τ, in the ground truth's units.
    pub threshold: f32,
    /// Percentage of reconstructed points within τ of the ground truth.
    pub precision: f64,
    /// Percentage of ground-truth points within τ of the reconstruction.
    pub recall: f64,
    /// Harmonic mean of precision and recall, percent.
    pub fscore: f64,
    /// Points of the reconstruction and of the GT after cropping and down-sampling.
    pub points: usize,
    /// Points of the ground truth after cropping and down-sampling.
    pub gt_points: usize,
}

/// Scores `recon` against `gt` at threshold `tau`; `transform` maps the reconstruction into the GT frame,
/// `crop` limits both clouds, `voxel` (official: τ/2) down-samples both.
pub fn evaluate_tnt(
    recon: &PointCloud,
    gt: &PointCloud,
    tau: f32,
    transform: Option<&Matrix4<f64>>,
    crop: Option<&CropVolume>,
    voxel: Option<f32>,
) -> Result<TntMetrics, EvalError> {
    if tau <= 0.0 {
        return Err(EvalError::invalid("threshold", format!("τ = {tau} must be positive")));
    }
    let mut source = PointCloud { points: recon.points.clone(), colors: None, normals: None };
    if let Some(t) = transform {
        for p in &mut source.points {
            let h = t * Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
            *p = [(h.x / h.w) as f32, (h.y / h.w) as f32, (h.z / h.w) as f32];
        }
    }
    let mut target = PointCloud { points: gt.points.clone(), colors: None, normals: None };
    if let Some(c) = crop {
        source.points.retain(|p| c.contains(p));
        target.points.retain(|p| c.contains(p));
    }
    if let Some(v) = voxel {
        source = voxel_downsample(&source, v);
        target = voxel_downsample(&target, v);
    }
    let share_within = |from: &[[f32; 3]], to: &[[f32; 3]]| -> Result<f64, EvalError> {
        if from.is_empty() {
            return Ok(0.0);
        }
        let d = PointIndex::new(to)?.nearest_distances(from);
        Ok(100.0 * d.iter().filter(|&&d| d < tau).count() as f64 / from.len() as f64)
    };
    let precision = share_within(&source.points, &target.points)?;
    let recall = share_within(&target.points, &source.points)?;
    let fscore = if precision + recall > 0.0 { 2.0 * precision * recall / (precision + recall) } else { 0.0 };
    Ok(TntMetrics { threshold: tau, precision, recall, fscore, points: source.len(), gt_points: target.len() })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(points: Vec<[f32; 3]>) -> PointCloud {
        PointCloud { points, colors: None, normals: None }
    }

    fn line(n: usize, y: f32) -> Vec<[f32; 3]> {
        (0..n).map(|i| [i as f32 * 0.01, y, 0.0]).collect()
    }

    #[test]
    fn precision_recall_and_fscore_by_hand() {
        // GT: 100 points on a line. Reconstruction: its first 50 points exactly, plus 50 points 1 unit away.
        let gt = cloud(line(100, 0.0));
        let mut pts = line(50, 0.0);
        pts.extend(line(50, 1.0));
        let m = evaluate_tnt(&cloud(pts), &gt, 0.005, None, None, None).unwrap();
        assert!((m.precision - 50.0).abs() < 1e-9);
        assert!((m.recall - 50.0).abs() < 1e-9);
        assert!((m.fscore - 50.0).abs() < 1e-9);
        // A transform that undoes a known shift makes the shifted copy perfect.
        let shifted = cloud(line(100, 0.0).into_iter().map(|p| [p[0] + 3.0, p[1], p[2] - 2.0]).collect());
        let mut t = Matrix4::identity();
        t[(0, 3)] = -3.0;
        t[(2, 3)] = 2.0;
        let m = evaluate_tnt(&shifted, &gt, 0.005, Some(&t), None, None).unwrap();
        assert!((m.fscore - 100.0).abs() < 1e-9, "{m:?}");
    }

    #[test]
    fn crop_volume_reads_open3d_json_and_selects() {
        let dir = std::env::temp_dir().join(format!("m2depth-tnt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("Barn.json");
        std::fs::write(
            &path,
            r#"{"axis_max": 1.0, "axis_min": -1.0, "bounding_polygon": [[0,0,0],[2,0,0],[2,2,0],[0,2,0]],
                "class_name": "SelectionPolygonVolume", "orthogonal_axis": "Z", "version_major": 1, "version_minor": 0}"#,
        )
        .unwrap();
        let crop = CropVolume::read_json(&path).unwrap();
        assert!(crop.contains(&[1.0, 1.0, 0.5]));
        assert!(!crop.contains(&[1.0, 1.0, 1.5]));
        assert!(!crop.contains(&[2.5, 1.0, 0.0]));
        // Open3D's boundaries: the axis range is closed, the square's top and right edges are in, its bottom and
        // left edges out.
        assert!(crop.contains(&[1.0, 1.0, 1.0]) && crop.contains(&[1.0, 1.0, -1.0]));
        assert!(crop.contains(&[1.0, 2.0, 0.0]) && crop.contains(&[2.0, 1.0, 0.0]));
        assert!(!crop.contains(&[1.0, 0.0, 0.0]) && !crop.contains(&[0.0, 1.0, 0.0]));
        // Points outside the crop do not count against precision.
        let gt = cloud(vec![[1.0, 1.0, 0.0]]);
        let recon = cloud(vec![[1.0, 1.0, 0.0], [5.0, 5.0, 0.0]]);
        let m = evaluate_tnt(&recon, &gt, 0.01, None, Some(&crop), None).unwrap();
        assert_eq!((m.precision, m.recall, m.points), (100.0, 100.0, 1));
        std::fs::write(dir.join("t.txt"), "1 0 0 5\n0 1 0 0\n0 0 1 0\n0 0 0 1\n").unwrap();
        assert_eq!(read_transform(&dir.join("t.txt")).unwrap()[(0, 3)], 5.0);
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(scene_threshold("Ignatius"), Some(0.003));
        assert_eq!(scene_threshold("Family"), None);
    }
}
