//! A DTU-like camera rig: views on rows of a spherical cap around the table, looking at its centre, ordered as a
//! serpentine (row by row, alternating direction) so that neighbouring ids are neighbouring positions, as in DTU.
//! Neighbours are about 8° apart, near MVSNet's preferred baseline angle θ₀ = 5°.

use geometry::{Camera, look_at};
use nalgebra::{Matrix3, Point3, Vector3};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

/// Azimuth and elevation step between neighbouring views, degrees.
pub const STEP_DEG: f64 = 8.0;

/// Unit direction from the scene centre at azimuth `az` (0 = the −y side) and elevation `el` (degrees).
pub fn direction(az_deg: f64, el_deg: f64) -> Vector3<f64> {
    let (az, el) = (az_deg.to_radians(), el_deg.to_radians());
    Vector3::new(el.cos() * az.sin(), -el.cos() * az.cos(), el.sin())
}

/// (rows, views per row) for `views` cameras: about 2.5 times as wide as tall, like DTU's 49.
pub fn grid(views: usize) -> (usize, usize) {
    let rows = ((views as f64 / 2.5).sqrt().round() as usize).max(1);
    (rows, views.div_ceil(rows))
}

/// The layout of a rig: rows of views on a spherical cap, `step_deg` apart, centred on elevation `elevation_deg`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArcShape {
    pub rows: usize,
    /// Azimuth step between neighbours in a row and elevation step between rows, degrees (neighbours in a row
    /// are the azimuth step times cos(elevation) apart).
    pub step_deg: [f64; 2],
    pub elevation_deg: f64,
    /// Each view's azimuth and elevation are jittered by up to ± this, degrees ([`JITTER_DEG`] in DTU's).
    pub jitter_deg: f64,
}

/// The rigs' default jitter of each view's azimuth and elevation, degrees.
pub const JITTER_DEG: f64 = 0.5;

/// Highest elevation of a rig's row, degrees: up is never the viewing direction.
pub const MAX_ELEVATION_DEG: f64 = 85.0;

impl ArcShape {
    /// DTU's: [`grid`] rows, [`STEP_DEG`] apart, around 50° of elevation.
    pub fn dtu(views: usize) -> Self {
        Self { rows: grid(views).0, step_deg: [STEP_DEG; 2], elevation_deg: 50.0, jitter_deg: JITTER_DEG }
    }
}

/// The azimuth step that puts two views at elevation `el_deg` `angle_deg` apart as seen from the target (from
/// cos θ = cos²el · cos Δaz + sin²el; the largest step, 180°, where the elevation allows no wider angle).
pub fn azimuth_step_for_angle(angle_deg: f64, el_deg: f64) -> f64 {
    let (theta, el) = (angle_deg.to_radians(), el_deg.min(MAX_ELEVATION_DEG).to_radians());
    let cos_az = (theta.cos() - el.sin().powi(2)) / el.cos().powi(2);
    cos_az.clamp(-1.0, 1.0).acos().to_degrees()
}

/// `views` cameras at about `radius` from `target`, with intrinsics `k`; small jitter of position and aim.
pub fn dtu_arc(views: usize, radius: f64, target: Point3<f64>, k: Matrix3<f64>, rng: &mut ChaCha8Rng) -> Vec<Camera> {
    arc(views, &ArcShape::dtu(views), radius, target, k, rng)
}

/// `views` cameras laid out as `shape` (serpentine order), at about `radius` from `target`, with intrinsics `k`.
pub fn arc(
    views: usize,
    shape: &ArcShape,
    radius: f64,
    target: Point3<f64>,
    k: Matrix3<f64>,
    rng: &mut ChaCha8Rng,
) -> Vec<Camera> {
    let rows = shape.rows.clamp(1, views.max(1));
    let per_row = views.div_ceil(rows);
    let [az_step, el_step] = shape.step_deg;
    let az_span = az_step * (per_row - 1) as f64;
    let el_span = el_step * (rows - 1) as f64;
    let mut cams = Vec::with_capacity(views);
    'rows: for r in 0..rows {
        // Below 85°: up is never the viewing direction.
        let el = (shape.elevation_deg - el_span / 2.0 + el_step * r as f64).min(MAX_ELEVATION_DEG);
        for c in 0..per_row {
            if cams.len() == views {
                break 'rows;
            }
            let c = if r % 2 == 0 { c } else { per_row - 1 - c };
            let az = -az_span / 2.0 + az_step * c as f64;
            let jitter = |rng: &mut ChaCha8Rng, s: f64| if s > 0.0 { rng.random_range(-s..s) } else { 0.0 };
            let dist = radius * (1.0 + jitter(rng, 0.03));
            let eye = target + direction(az + jitter(rng, shape.jitter_deg), el + jitter(rng, shape.jitter_deg)) * dist;
            let aim = target + Vector3::new(jitter(rng, 0.01), jitter(rng, 0.01), jitter(rng, 0.01)) * radius;
            let e = look_at(&eye, &aim, &Vector3::z())
                .expect("elevations are below 90°: up is never the viewing direction");
            cams.push(Camera::new(k, e).expect("look_at gives a rotation and K is non-singular"));
        }
    }
    cams
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn rig_looks_at_the_target_and_neighbours_are_close() {
        let k = Matrix3::new(300.0, 0.0, 79.5, 0.0, 300.0, 63.5, 0.0, 0.0, 1.0);
        let target = Point3::new(0.0, 0.0, 30.0);
        let cams = dtu_arc(49, 650.0, target, k, &mut ChaCha8Rng::seed_from_u64(1));
        assert_eq!(cams.len(), 49);
        assert_eq!(grid(49), (4, 13));
        for cam in &cams {
            let (uv, z) = cam.project(&target).unwrap();
            assert!((uv.x - 79.5).abs() < 8.0 && (uv.y - 63.5).abs() < 8.0, "{uv:?}");
            assert!((600.0..700.0).contains(&z));
        }
        for w in cams.windows(2) {
            let (a, b) = (w[0].center() - target, w[1].center() - target);
            let angle = a.angle(&b).to_degrees();
            assert!(angle < 12.0, "neighbouring ids are neighbouring positions: {angle}");
        }
        assert_eq!(dtu_arc(5, 650.0, target, k, &mut ChaCha8Rng::seed_from_u64(1)).len(), 5);
    }

    #[test]
    fn an_arc_has_the_rows_and_baseline_it_is_asked_for() {
        let k = Matrix3::new(100.0, 0.0, 31.5, 0.0, 100.0, 31.5, 0.0, 0.0, 1.0);
        let target = Point3::new(0.0, 0.0, 30.0);
        let shape = ArcShape { rows: 1, step_deg: [11.0, 7.0], elevation_deg: 35.0, jitter_deg: JITTER_DEG };
        let cams = arc(6, &shape, 500.0, target, k, &mut ChaCha8Rng::seed_from_u64(2));
        assert_eq!(cams.len(), 6);
        for cam in &cams {
            let el = (cam.center() - target).normalize().z.asin().to_degrees();
            assert!((el - 35.0).abs() < 1.0, "one row: every view at the rig's elevation ({el})");
        }
        for w in cams.windows(2) {
            let angle = (w[0].center() - target).angle(&(w[1].center() - target)).to_degrees();
            // An azimuth step of 11° at 35° of elevation.
            let expected = 11.0 * 35f64.to_radians().cos();
            assert!((angle - expected).abs() < 1.0, "{angle} vs {expected}");
        }
        // Views 15° apart as seen from the target at 60° of elevation: cos Δaz = (cos 15° − sin²60°) / cos²60°.
        let step = azimuth_step_for_angle(15.0, 60.0);
        let expected = ((15f64.to_radians().cos() - 0.75) / 0.25).acos().to_degrees();
        assert!((step - expected).abs() < 1e-12 && (step - 30.27).abs() < 0.01, "{step}");
        assert!((azimuth_step_for_angle(7.0, 0.0) - 7.0).abs() < 1e-9, "on the horizon the two are one");
        let still = ArcShape { rows: 1, step_deg: [step, 0.0], elevation_deg: 60.0, jitter_deg: 0.0 };
        let cams = arc(4, &still, 500.0, target, k, &mut ChaCha8Rng::seed_from_u64(3));
        for w in cams.windows(2) {
            let angle = (w[0].center() - target).angle(&(w[1].center() - target)).to_degrees();
            assert!((angle - 15.0).abs() < 1e-6, "no jitter: exactly the angle asked for ({angle})");
        }
        // DTU's shape is what `dtu_arc` lays out.
        let dtu = ArcShape::dtu(49);
        assert_eq!(
            arc(49, &dtu, 650.0, target, k, &mut ChaCha8Rng::seed_from_u64(1)),
            dtu_arc(49, 650.0, target, k, &mut ChaCha8Rng::seed_from_u64(1))
        );
    }
}
