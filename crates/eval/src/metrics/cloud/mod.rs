//! Point-cloud metrics (paper §IV-B): the DTU protocol (accuracy, completeness, overall) and the Tanks and Temples
//! precision / recall / F-score, with the down-sampling steps both protocols start with.

pub mod cull;
pub mod dtu;
pub mod tnt;

use std::collections::HashMap;

use crate::error::EvalError;
use crate::kdtree::PointIndex;
use crate::ply::PointCloud;

/// Greedy minimum-distance thinning, as the DTU evaluation's `reducePts_haa`: visit the points in order; keep a
/// point unless an earlier kept point lies within `radius`, and drop every point within `radius` of it.
/// Returns the kept indices in ascending order. (The MATLAB code and DTUeval-python visit the points in a random
/// order; index order makes the result reproducible.)
pub fn downsample_min_distance(points: &[[f32; 3]], radius: f32) -> Result<Vec<usize>, EvalError> {
    if radius <= 0.0 {
        return Ok((0..points.len()).collect());
    }
    let index = PointIndex::new(points)?;
    let mut removed = vec![false; points.len()];
    let mut kept = Vec::new();
    for i in 0..points.len() {
        if removed[i] {
            continue;
        }
        kept.push(i);
        for j in index.within(&points[i], radius) {
            removed[j] = true;
        }
    }
    Ok(kept)
}

/// Voxel-grid down-sampling as Open3D's `voxel_down_sample` (used by the Tanks and Temples evaluation): the grid
/// starts half a voxel below the cloud's minimum corner, each occupied voxel becomes the mean of its points (and
/// of their colours). The output is ordered by voxel index, so it is reproducible.
pub fn voxel_downsample(cloud: &PointCloud, voxel: f32) -> PointCloud {
    if voxel <= 0.0 || cloud.is_empty() {
        return cloud.clone();
    }
    let mut min = [f64::INFINITY; 3];
    for p in &cloud.points {
        for k in 0..3 {
            min[k] = min[k].min(p[k] as f64);
        }
    }
    let origin = min.map(|m| m - 0.5 * voxel as f64);
    // Voxel key -> (sum of positions, sum of colours, count).
    let mut cells: HashMap<[i64; 3], ([f64; 3], [f64; 3], usize)> = HashMap::new();
    for (i, p) in cloud.points.iter().enumerate() {
        let key = [0, 1, 2].map(|k| ((p[k] as f64 - origin[k]) / voxel as f64).floor() as i64);
        let cell = cells.entry(key).or_insert(([0.0; 3], [0.0; 3], 0));
        for k in 0..3 {
            cell.0[k] += p[k] as f64;
        }
        if let Some(colors) = &cloud.colors {
            for k in 0..3 {
                cell.1[k] += colors[i][k] as f64;
            }
        }
        cell.2 += 1;
    }
    let mut keys: Vec<[i64; 3]> = cells.keys().copied().collect();
    keys.sort_unstable();
    let mut out = PointCloud { points: Vec::with_capacity(keys.len()), colors: None, normals: None };
    let mut colors = Vec::with_capacity(if cloud.colors.is_some() { keys.len() } else { 0 });
    for key in keys {
        let (sum, csum, n) = cells[&key];
        let n = n as f64;
        out.points.push(sum.map(|s| (s / n) as f32));
        colors.push(csum.map(|c| (c / n).round().clamp(0.0, 255.0) as u8));
    }
    if cloud.colors.is_some() {
        out.colors = Some(colors);
    }
    out
}

/// Mean of the distances below `cap` (the DTU protocol drops the rest as outliers); `None` when none is.
pub(crate) fn mean_below(distances: impl IntoIterator<Item = f32>, cap: f32) -> Option<f64> {
    let (sum, n) = distances.into_iter().filter(|&d| d < cap).fold((0.0f64, 0usize), |(s, n), d| (s + d as f64, n + 1));
    (n > 0).then(|| sum / n as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn min_distance_thinning_keeps_a_grid_at_its_spacing() {
        // A line of points 0.1 apart thinned at radius 0.25 keeps every third point (0, 0.3, 0.6, ...):
        // each kept point removes the next two (0.1, 0.2 ≤ 0.25) but not the third (0.3).
        let points: Vec<[f32; 3]> = (0..10).map(|i| [i as f32 * 0.1, 0.0, 0.0]).collect();
        assert_eq!(downsample_min_distance(&points, 0.25).unwrap(), vec![0, 3, 6, 9]);
        // Duplicates collapse to one point.
        let dup = vec![[1.0, 2.0, 3.0]; 5];
        assert_eq!(downsample_min_distance(&dup, 0.2).unwrap(), vec![0]);
        assert_eq!(downsample_min_distance(&dup, 0.0).unwrap().len(), 5);
    }

    #[test]
    fn voxel_downsampling_averages_points_and_colours() {
        let cloud = PointCloud {
            points: vec![[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [5.0, 5.0, 5.0]],
            colors: Some(vec![[0, 0, 0], [100, 50, 255], [7, 7, 7]]),
            normals: None,
        };
        let out = voxel_downsample(&cloud, 1.0);
        assert_eq!(out.points.len(), 2);
        assert!((out.points[0][0] - 0.1).abs() < 1e-6);
        assert_eq!(out.colors.as_ref().unwrap()[0], [50, 25, 128]);
        assert_eq!(out.points[1], [5.0, 5.0, 5.0]);
    }

    #[test]
    fn mean_below_drops_the_capped_distances() {
        assert_eq!(mean_below([1.0, 3.0, 25.0, 20.0], 20.0), Some(2.0));
        assert_eq!(mean_below([30.0], 20.0), None);
    }
}
