//! Pinhole camera in the MVSNet conventions (DESIGN.md "Conventions"):
//! pixel (u, v) at integer coordinates is the ray K⁻¹[u, v, 1]ᵀ, the extrinsic maps world to camera,
//! depth is the camera-frame z, resizing by s scales the first two rows of K, cropping shifts (cx, cy).

use crate::GeometryError;
use nalgebra::{Matrix3, Matrix4, Point3, Vector2, Vector3, Vector4};

/// A calibrated view: intrinsics K (3×3) and world→camera extrinsics E (4×4, last row 0 0 0 1).
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// K, in pixels of the image this camera belongs to.
    pub intrinsics: Matrix3<f64>,
    /// E, world → camera, rigid (rotation + translation).
    pub extrinsics: Matrix4<f64>,
}

impl Camera {
    /// Builds a camera, refusing singular K or E (they could not be inverted for back-projection).
    pub fn new(intrinsics: Matrix3<f64>, extrinsics: Matrix4<f64>) -> Result<Self, GeometryError> {
        if !intrinsics.iter().chain(extrinsics.iter()).all(|v| v.is_finite()) {
            return Err(GeometryError::NonFinite);
        }
        if intrinsics.determinant().abs() < 1e-12 {
            return Err(GeometryError::SingularIntrinsics);
        }
        if extrinsics.fixed_view::<3, 3>(0, 0).determinant().abs() < 1e-12 {
            return Err(GeometryError::SingularExtrinsics);
        }
        Ok(Self { intrinsics, extrinsics })
    }

    /// Focal length along x, in pixels (K₀₀).
    pub fn fx(&self) -> f64 {
        self.intrinsics[(0, 0)]
    }
    /// Focal length along y, in pixels (K₁₁).
    pub fn fy(&self) -> f64 {
        self.intrinsics[(1, 1)]
    }
    /// Principal point x, in pixels (K₀₂).
    pub fn cx(&self) -> f64 {
        self.intrinsics[(0, 2)]
    }
    /// Principal point y, in pixels (K₁₂).
    pub fn cy(&self) -> f64 {
        self.intrinsics[(1, 2)]
    }

    /// The camera of the same view after resizing the image by `sx` horizontally and `sy` vertically
    /// (MVSNet convention: the first two rows of K are scaled, no half-pixel shift).
    pub fn scaled(&self, sx: f64, sy: f64) -> Self {
        let mut k = self.intrinsics;
        for c in 0..3 {
            k[(0, c)] *= sx;
            k[(1, c)] *= sy;
        }
        Self { intrinsics: k, extrinsics: self.extrinsics }
    }

    /// The camera after cropping the image at offset (`x0`, `y0`) (the crop's top-left pixel).
    pub fn cropped(&self, x0: f64, y0: f64) -> Self {
        let mut k = self.intrinsics;
        k[(0, 2)] -= x0;
        k[(1, 2)] -= y0;
        Self { intrinsics: k, extrinsics: self.extrinsics }
    }

    /// The same camera in a world whose lengths are multiplied by `s` (scene-scale augmentation):
    /// the translation scales, the rotation does not; depths scale by `s` too.
    pub fn with_scene_scale(&self, s: f64) -> Self {
        let mut e = self.extrinsics;
        for r in 0..3 {
            e[(r, 3)] *= s;
        }
        Self { intrinsics: self.intrinsics, extrinsics: e }
    }

    /// P = [K 0; 0 1]·E, the 4×4 projection used by the MVSNet family's homography code.
    pub fn projection(&self) -> Matrix4<f64> {
        let mut k4 = Matrix4::identity();
        k4.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.intrinsics);
        k4 * self.extrinsics
    }

    /// Camera centre in world coordinates.
    pub fn center(&self) -> Point3<f64> {
        let r = self.extrinsics.fixed_view::<3, 3>(0, 0);
        let t = self.extrinsics.fixed_view::<3, 1>(0, 3);
        Point3::from(-(r.transpose() * t))
    }

    /// World point → camera frame.
    pub fn world_to_camera(&self, p: &Point3<f64>) -> Point3<f64> {
        let h = self.extrinsics * Vector4::new(p.x, p.y, p.z, 1.0);
        Point3::new(h.x, h.y, h.z)
    }

    /// Camera-frame point → world.
    pub fn camera_to_world(&self, p: &Point3<f64>) -> Point3<f64> {
        let r = self.extrinsics.fixed_view::<3, 3>(0, 0);
        let t = self.extrinsics.fixed_view::<3, 1>(0, 3);
        Point3::from(r.transpose() * (p.coords - t))
    }

    /// Projects a world point: pixel (u, v) and camera-frame depth z. `None` when the point is not in front.
    pub fn project(&self, p: &Point3<f64>) -> Option<(Vector2<f64>, f64)> {
        let pc = self.world_to_camera(p);
        if pc.z <= 1e-12 {
            return None;
        }
        let h = self.intrinsics * pc.coords;
        Some((Vector2::new(h.x / h.z, h.y / h.z), pc.z))
    }

    /// Back-projects pixel (u, v) at camera-frame depth `depth` to a world point.
    pub fn unproject(&self, u: f64, v: f64, depth: f64) -> Point3<f64> {
        let ray = self.ray_camera(u, v);
        self.camera_to_world(&Point3::from(ray * depth))
    }

    /// Camera-frame ray K⁻¹[u, v, 1]ᵀ (its z is 1, so `ray * depth` has z = depth).
    pub fn ray_camera(&self, u: f64, v: f64) -> Vector3<f64> {
        // K is upper triangular in every real cam file; the general inverse keeps skew correct.
        let k_inv = self.intrinsics.try_inverse().unwrap_or_else(Matrix3::identity);
        let r = k_inv * Vector3::new(u, v, 1.0);
        r / r.z
    }

    /// World-frame unit direction of the optical axis.
    pub fn viewing_direction(&self) -> Vector3<f64> {
        let r = self.extrinsics.fixed_view::<3, 3>(0, 0);
        r.transpose() * Vector3::z()
    }
}

/// World → camera extrinsics of a camera at `eye` looking at `target`, in the OpenCV axes of the MVSNet cams
/// (x right, y down, z forward), with the world direction `up` appearing upward in the image. `None` when `up`
/// is parallel to the viewing direction or `eye == target`.
pub fn look_at(eye: &Point3<f64>, target: &Point3<f64>, up: &Vector3<f64>) -> Option<Matrix4<f64>> {
    let z = (target - eye).try_normalize(1e-12)?;
    let x = z.cross(up).try_normalize(1e-12)?;
    let y = z.cross(&x);
    let mut e = Matrix4::identity();
    for c in 0..3 {
        e[(0, c)] = x[c];
        e[(1, c)] = y[c];
        e[(2, c)] = z[c];
    }
    let r = e.fixed_view::<3, 3>(0, 0).into_owned();
    e.fixed_view_mut::<3, 1>(0, 3).copy_from(&(-(r * eye.coords)));
    Some(e)
}

/// Reprojects reference pixel (u, v) at depth `depth` into `src`: source pixel and source-frame depth.
pub fn reproject(reference: &Camera, src: &Camera, u: f64, v: f64, depth: f64) -> Option<(Vector2<f64>, f64)> {
    src.project(&reference.unproject(u, v, depth))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Rotation3;

    fn sample_camera() -> Camera {
        let k = Matrix3::new(361.54, 0.0, 82.9, 0.0, 360.4, 66.4, 0.0, 0.0, 1.0);
        let r = Rotation3::from_euler_angles(0.1, -0.3, 0.05);
        let mut e = Matrix4::identity();
        e.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
        e.fixed_view_mut::<3, 1>(0, 3).copy_from(&Vector3::new(-191.0, 3.0, 22.0));
        Camera::new(k, e).unwrap()
    }

    #[test]
    fn project_inverts_unproject() {
        let cam = sample_camera();
        let p = cam.unproject(40.0, 100.5, 650.0);
        let (uv, z) = cam.project(&p).unwrap();
        assert_relative_eq!(uv.x, 40.0, epsilon = 1e-9);
        assert_relative_eq!(uv.y, 100.5, epsilon = 1e-9);
        assert_relative_eq!(z, 650.0, epsilon = 1e-9);
    }

    #[test]
    fn center_projects_to_origin_of_camera_frame() {
        let cam = sample_camera();
        let c = cam.world_to_camera(&cam.center());
        assert_relative_eq!(c.coords.norm(), 0.0, epsilon = 1e-9);
    }

    #[test]
    fn scaling_and_cropping_follow_the_pixel_grid() {
        // A point at pixel (u, v) lands at (s·u, s·v) after resizing and at (u − x0, v − y0) after cropping.
        let cam = sample_camera();
        let p = cam.unproject(100.0, 60.0, 700.0);
        let (uv, _) = cam.scaled(0.5, 0.25).project(&p).unwrap();
        assert_relative_eq!(uv.x, 50.0, epsilon = 1e-9);
        assert_relative_eq!(uv.y, 15.0, epsilon = 1e-9);
        let (uv, _) = cam.cropped(10.0, 20.0).project(&p).unwrap();
        assert_relative_eq!(uv.x, 90.0, epsilon = 1e-9);
        assert_relative_eq!(uv.y, 40.0, epsilon = 1e-9);
    }

    #[test]
    fn scene_scale_scales_depth_and_keeps_pixels() {
        let cam = sample_camera();
        let p = cam.unproject(30.0, 70.0, 500.0);
        let scaled = cam.with_scene_scale(1.25);
        let (uv, z) = scaled.project(&Point3::from(p.coords * 1.25)).unwrap();
        assert_relative_eq!(uv.x, 30.0, epsilon = 1e-9);
        assert_relative_eq!(uv.y, 70.0, epsilon = 1e-9);
        assert_relative_eq!(z, 625.0, epsilon = 1e-9);
    }

    #[test]
    fn projection_matrix_agrees_with_project() {
        let cam = sample_camera();
        let p = Point3::new(12.0, -40.0, 600.0);
        let h = cam.projection() * Vector4::new(p.x, p.y, p.z, 1.0);
        let (uv, z) = cam.project(&p).unwrap();
        assert_relative_eq!(h.x / h.z, uv.x, epsilon = 1e-9);
        assert_relative_eq!(h.y / h.z, uv.y, epsilon = 1e-9);
        assert_relative_eq!(h.z, z, epsilon = 1e-9);
    }

    #[test]
    fn look_at_puts_the_target_on_the_optical_axis_with_up_upward() {
        let eye = Point3::new(100.0, -600.0, 400.0);
        let target = Point3::new(5.0, 10.0, 20.0);
        let e = look_at(&eye, &target, &Vector3::z()).unwrap();
        let k = Matrix3::new(500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0);
        let cam = Camera::new(k, e).unwrap();
        assert_relative_eq!(cam.center().coords, eye.coords, epsilon = 1e-9);
        let (uv, z) = cam.project(&target).unwrap();
        assert_relative_eq!(uv.x, 320.0, epsilon = 1e-9);
        assert_relative_eq!(uv.y, 240.0, epsilon = 1e-9);
        assert_relative_eq!(z, (target - eye).norm(), epsilon = 1e-9);
        // A point above the target appears above the image centre (smaller v).
        let (above, _) = cam.project(&(target + Vector3::new(0.0, 0.0, 10.0))).unwrap();
        assert!(above.y < 240.0);
        assert!(look_at(&eye, &eye, &Vector3::z()).is_none());
        assert!(look_at(&Point3::origin(), &Point3::new(0.0, 0.0, 1.0), &Vector3::z()).is_none());
    }

    #[test]
    fn singular_matrices_are_refused() {
        assert!(Camera::new(Matrix3::zeros(), Matrix4::identity()).is_err());
        assert!(Camera::new(Matrix3::identity(), Matrix4::zeros()).is_err());
        let mut k = Matrix3::identity();
        k[(0, 0)] = f64::NAN;
        assert!(Camera::new(k, Matrix4::identity()).is_err());
    }
}
