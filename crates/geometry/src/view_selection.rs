//! MVSNet's view-selection score (Yao et al. 2018, §4.1), which produced every published `pair.txt`:
//! score(i, j) = Σ_p G(θ_ij(p)) over the sparse points p seen by both views, where θ_ij(p) is the angle in degrees
//! between the rays from p to the two camera centres, and G is a piecewise Gaussian around θ₀ = 5°.

use nalgebra::Point3;

/// θ₀ of MVSNet's score, the preferred baseline angle, in degrees.
pub const THETA0_DEG: f64 = 5.0;
/// σ₁, the width of G below θ₀, in degrees.
pub const SIGMA1_DEG: f64 = 1.0;
/// σ₂, the width of G above θ₀, in degrees.
pub const SIGMA2_DEG: f64 = 10.0;

/// G(θ): the contribution of one shared point seen with baseline angle `theta_deg`.
pub fn angle_weight(theta_deg: f64) -> f64 {
    let sigma = if theta_deg <= THETA0_DEG { SIGMA1_DEG } else { SIGMA2_DEG };
    (-(theta_deg - THETA0_DEG).powi(2) / (2.0 * sigma * sigma)).exp()
}

/// Baseline angle (degrees) at `point` between the camera centres `ci` and `cj`.
pub fn baseline_angle_deg(point: &Point3<f64>, ci: &Point3<f64>, cj: &Point3<f64>) -> f64 {
    let a = ci - point;
    let b = cj - point;
    let denom = a.norm() * b.norm();
    if denom <= 0.0 {
        return 0.0;
    }
    (a.dot(&b) / denom).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Score of the pair (i, j) over the points both views see.
pub fn pair_score<'a>(
    shared_points: impl IntoIterator<Item = &'a Point3<f64>>,
    ci: &Point3<f64>,
    cj: &Point3<f64>,
) -> f64 {
    shared_points.into_iter().map(|p| angle_weight(baseline_angle_deg(p, ci, cj))).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn weight_peaks_at_theta0_and_is_asymmetric() {
        assert_relative_eq!(angle_weight(5.0), 1.0);
        // One σ away on each side gives e^{-1/2}; σ differs by side.
        assert_relative_eq!(angle_weight(4.0), (-0.5f64).exp(), epsilon = 1e-12);
        assert_relative_eq!(angle_weight(15.0), (-0.5f64).exp(), epsilon = 1e-12);
        assert!(angle_weight(0.0) < angle_weight(10.0));
    }

    #[test]
    fn baseline_angle_of_a_right_angle() {
        let p = Point3::origin();
        let a = Point3::new(1.0, 0.0, 0.0);
        let b = Point3::new(0.0, 3.0, 0.0);
        assert_relative_eq!(baseline_angle_deg(&p, &a, &b), 90.0, epsilon = 1e-12);
    }

    #[test]
    fn score_sums_the_points() {
        let ci = Point3::new(-1.0, 0.0, 0.0);
        let cj = Point3::new(1.0, 0.0, 0.0);
        // Point on the bisector at distance d sees the baseline at 2·atan(1/d).
        let d = 1.0 / (2.5f64.to_radians()).tan();
        let pts = vec![Point3::new(0.0, 0.0, d); 3];
        assert_relative_eq!(pair_score(&pts, &ci, &cj), 3.0, epsilon = 1e-9);
    }
}
