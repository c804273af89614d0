//! Nearest-neighbour queries on 3-D point clouds, on `kiddo`'s immutable k-d tree: the cloud metrics ask for
//! millions of nearest distances (DTU GT clouds have a few million points), so no brute force.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

use crate::error::EvalError;

/// A static k-d tree over a point set; query results index into that set.
pub struct PointIndex {
    /// `None` for an empty set (every query then finds nothing).
    tree: Option<ImmutableKdTree<f32, 3>>,
    len: usize,
}

impl PointIndex {
    /// Builds the tree over `points` (non-finite coordinates are refused).
    pub fn new(points: &[[f32; 3]]) -> Result<Self, EvalError> {
        if let Some(i) = points.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(EvalError::invalid("point cloud", format!("point {i} has a non-finite coordinate")));
        }
        if points.is_empty() {
            return Ok(Self { tree: None, len: 0 });
        }
        let tree = ImmutableKdTree::new_from_slice(points).map_err(|e| {
            EvalError::invalid("k-d tree", format!("cannot be built over {} points: {e}", points.len()))
        })?;
        Ok(Self { tree: Some(tree), len: points.len() })
    }

    /// Number of points in the tree.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the tree holds no point.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The index of the point nearest to `q` and its Euclidean distance; `None` for an empty set.
    pub fn nearest(&self, q: &[f32; 3]) -> Option<(usize, f32)> {
        let tree = self.tree.as_ref()?;
        let nn = tree.query(q).nearest_one::<SquaredEuclidean<f32>>().execute();
        Some((nn.item as usize, nn.distance.sqrt()))
    }

    /// Euclidean distance from each query to its nearest point (in parallel); `f32::INFINITY` for an empty set.
    pub fn nearest_distances(&self, queries: &[[f32; 3]]) -> Vec<f32> {
        queries.par_iter().map(|q| self.nearest(q).map_or(f32::INFINITY, |(_, d)| d)).collect()
    }

    /// Indices of the points within `radius` of `q` (inclusive), in no particular order.
    pub fn within(&self, q: &[f32; 3], radius: f32) -> Vec<usize> {
        match &self.tree {
            None => Vec::new(),
            Some(tree) => tree
                .query(q)
                .within::<SquaredEuclidean<f32>>(radius * radius)
                .unsorted()
                .execute()
                .into_iter()
                .map(|r| r.item as usize)
                .collect(),
        }
    }
}

/// Nearest distances by exhaustive search, the reference the tree is tested against.
pub fn brute_force_nearest_distances(points: &[[f32; 3]], queries: &[[f32; 3]]) -> Vec<f32> {
    queries
        .iter()
        .map(|q| {
            points
                .iter()
                .map(|p| (0..3).map(|k| (p[k] - q[k]) * (p[k] - q[k])).sum::<f32>())
                .fold(f32::INFINITY, f32::min)
                .sqrt()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_cloud(rng: &mut ChaCha8Rng, n: usize, scale: f32) -> Vec<[f32; 3]> {
        (0..n).map(|_| [0; 3].map(|_: i32| rng.random_range(-scale..scale))).collect()
    }

    #[test]
    fn nearest_distances_equal_brute_force_on_random_clouds() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for (n, m) in [(1, 50), (33, 200), (5000, 2000)] {
            let points = random_cloud(&mut rng, n, 100.0);
            // Queries both inside and well outside the cloud's extent.
            let queries = random_cloud(&mut rng, m, 150.0);
            let index = PointIndex::new(&points).unwrap();
            let fast = index.nearest_distances(&queries);
            let slow = brute_force_nearest_distances(&points, &queries);
            for (f, s) in fast.iter().zip(&slow) {
                assert!((f - s).abs() <= 1e-4 * s.max(1.0), "tree {f} vs brute force {s}");
            }
        }
    }

    #[test]
    fn radius_queries_match_a_linear_scan_and_duplicates_are_kept() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut points = random_cloud(&mut rng, 3000, 10.0);
        points.extend(std::iter::repeat_n([1.0, 1.0, 1.0], 100));
        let index = PointIndex::new(&points).unwrap();
        for q in random_cloud(&mut rng, 30, 10.0).iter().chain([[1.0, 1.0, 1.0]].iter()) {
            let mut got = index.within(q, 1.5);
            got.sort_unstable();
            let expected: Vec<usize> = (0..points.len())
                .filter(|&i| (0..3).map(|k| (points[i][k] - q[k]).powi(2)).sum::<f32>() <= 1.5 * 1.5)
                .collect();
            assert_eq!(got, expected);
        }
    }

    #[test]
    fn empty_sets_and_bad_points() {
        let index = PointIndex::new(&[]).unwrap();
        assert_eq!(index.nearest(&[0.0; 3]), None);
        assert_eq!(index.nearest_distances(&[[0.0; 3]]), vec![f32::INFINITY]);
        assert!(PointIndex::new(&[[0.0, f32::NAN, 0.0]]).is_err());
    }
}
