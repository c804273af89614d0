//! `pair.txt` for synthetic scenes by MVSNet's view-selection score (geometry::view_selection): the "sparse
//! points" are samples of every view's exact depth map, and a point counts for a pair when both views see it
//! (it projects inside the view and agrees with that view's depth to 1%).

use geometry::Camera;
use geometry::view_selection::{angle_weight, baseline_angle_deg};
use nalgebra::Point3;
use rayon::prelude::*;

use crate::formats::pair::{PairEntry, PairFile};
use crate::raster::DepthMap;

/// Relative depth agreement that makes a point visible in a view.
const VISIBLE_REL: f64 = 0.01;

/// Views (indices) that see world point `p`.
fn visible_in(p: &Point3<f64>, cams: &[Camera], depths: &[DepthMap]) -> Vec<usize> {
    let mut out = Vec::new();
    for (j, (cam, depth)) in cams.iter().zip(depths).enumerate() {
        let Some((uv, z)) = cam.project(p) else { continue };
        let (x, y) = (uv.x.round(), uv.y.round());
        if x < 0.0 || y < 0.0 || x >= depth.width as f64 || y >= depth.height as f64 {
            continue;
        }
        let d = depth.at(x as usize, y as usize) as f64;
        if d > 0.0 && ((d - z) / z).abs() < VISIBLE_REL {
            out.push(j);
        }
    }
    out
}

/// Symmetric score matrix over all views; `depths[k]` is at the resolution of `cams[k]`.
pub fn pair_scores(cams: &[Camera], depths: &[DepthMap], points_per_view: usize) -> Vec<Vec<f64>> {
    let n = cams.len();
    let centres: Vec<Point3<f64>> = cams.iter().map(Camera::center).collect();
    let partial: Vec<Vec<f64>> = (0..n)
        .into_par_iter()
        .map(|k| {
            let mut s = vec![0.0; n * n];
            let depth = &depths[k];
            let stride = ((depth.width * depth.height) as f64 / points_per_view.max(1) as f64).sqrt().max(1.0) as usize;
            for y in (stride / 2..depth.height).step_by(stride) {
                for x in (stride / 2..depth.width).step_by(stride) {
                    let d = depth.at(x, y) as f64;
                    if d <= 0.0 {
                        continue;
                    }
                    let p = cams[k].unproject(x as f64, y as f64, d);
                    let vis = visible_in(&p, cams, depths);
                    for (a, &i) in vis.iter().enumerate() {
                        for &j in &vis[a + 1..] {
                            let g = angle_weight(baseline_angle_deg(&p, &centres[i], &centres[j]));
                            s[i * n + j] += g;
                            s[j * n + i] += g;
                        }
                    }
                }
            }
            s
        })
        .collect();
    let mut scores = vec![vec![0.0; n]; n];
    for s in partial {
        for i in 0..n {
            for j in 0..n {
                scores[i][j] += s[i * n + j];
            }
        }
    }
    scores
}

/// Every view as a reference with its `max_sources` best-scored sources (positive scores only), best first.
pub fn pair_file(scores: &[Vec<f64>], max_sources: usize) -> PairFile {
    let entries = scores
        .iter()
        .enumerate()
        .map(|(i, row)| {
            let mut cand: Vec<(usize, f64)> =
                row.iter().copied().enumerate().filter(|&(j, s)| j != i && s > 0.0).collect();
            cand.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
            cand.truncate(max_sources);
            // Two decimals, as the published pair files.
            PairEntry {
                ref_view: i,
                sources: cand.into_iter().map(|(j, s)| (j, (s * 100.0).round() / 100.0)).collect(),
            }
        })
        .collect();
    PairFile { entries }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::render::render_depth;
    use crate::synth::scene::{Object, Scene, Shape};
    use crate::synth::texture::{Pattern, Texture};
    use geometry::look_at;
    use nalgebra::{Matrix3, Vector3};

    #[test]
    fn closer_baselines_near_theta0_score_higher() {
        let texture = Texture {
            pattern: Pattern::Noise,
            colour_a: [0.5; 3],
            colour_b: [0.5; 3],
            fine: 1.0,
            coarse: 8.0,
            seed: 0,
        };
        let scene = Scene {
            objects: vec![Object::new(
                Shape::Rect {
                    centre: Point3::origin(),
                    normal: Vector3::z(),
                    u: Vector3::x(),
                    v: Vector3::y(),
                    half: [400.0, 400.0],
                },
                texture,
            )],
            unit: 1.0,
            ambient: 0.3,
            background: [0.0; 3],
        };
        let k = Matrix3::new(60.0, 0.0, 31.5, 0.0, 60.0, 23.5, 0.0, 0.0, 1.0);
        // Views on an arc at 0°, 7°, 20°, 45°. G peaks at θ₀ = 5° and falls fast below it (σ₁ = 1°), slowly above
        // (σ₂ = 10°): view 0 ranks view 1 (θ ≈ 6–7° over the plane) first, then 2, then 3.
        let cams: Vec<Camera> = [0.0f64, 7.0, 20.0, 45.0]
            .iter()
            .map(|a| {
                let a = a.to_radians();
                let eye = Point3::new(600.0 * a.sin(), -600.0 * a.cos() * 0.7, 420.0);
                Camera::new(k, look_at(&eye, &Point3::origin(), &Vector3::z()).unwrap()).unwrap()
            })
            .collect();
        let depths: Vec<DepthMap> = cams.iter().map(|c| render_depth(&scene, c, 64, 48)).collect();
        let scores = pair_scores(&cams, &depths, 300);
        for i in 0..4 {
            assert_eq!(scores[i][i], 0.0);
            for j in 0..4 {
                assert_eq!(scores[i][j], scores[j][i]);
            }
        }
        let pair = pair_file(&scores, 10);
        let order: Vec<usize> = pair.entries[0].sources.iter().map(|s| s.0).collect();
        assert_eq!(order[0], 1, "{:?}", pair.entries[0]);
        assert!(scores[0][1] > scores[0][2] && scores[0][2] > scores[0][3]);
        assert_eq!(pair_file(&scores, 2).entries[0].sources.len(), 2);
    }
}
