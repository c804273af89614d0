//! Ray casting (rayon over rows). Pixel (u, v) is the ray K⁻¹[u, v, 1]ᵀ (DESIGN.md "Conventions"); with that ray's
//! camera-frame z equal to 1, the ray parameter of a hit *is* its z-depth, so depth maps are exact.

use geometry::Camera;
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use super::scene::Scene;
use crate::raster::{DepthMap, ImageF32};

/// World origin and direction of pixel (u, v)'s ray, scaled so that t = camera z.
struct RayGen {
    origin: Point3<f64>,
    /// R^T K⁻¹: camera pixel → world direction.
    m: nalgebra::Matrix3<f64>,
}

impl RayGen {
    fn new(cam: &Camera) -> Self {
        let k_inv = cam.intrinsics.try_inverse().unwrap_or_else(nalgebra::Matrix3::identity);
        let r = cam.extrinsics.fixed_view::<3, 3>(0, 0).into_owned();
        Self { origin: cam.center(), m: r.transpose() * k_inv }
    }

    fn dir(&self, u: f64, v: f64) -> Vector3<f64> {
        self.m * Vector3::new(u, v, 1.0)
    }
}

/// Exact z-depth at every pixel centre of a `w`×`h` image; 0 where the ray misses everything.
pub fn render_depth(scene: &Scene, cam: &Camera, w: usize, h: usize) -> DepthMap {
    let rays = RayGen::new(cam);
    let mut data = vec![0.0f32; w * h];
    data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, d) in row.iter_mut().enumerate() {
            if let Some(hit) = scene.trace(&rays.origin, &rays.dir(x as f64, y as f64)) {
                *d = hit.t as f32;
            }
        }
    });
    DepthMap { width: w, height: h, data }
}

/// One image per light (unit directions towards the lights), `ss`×`ss` samples per pixel spread over the pixel's
/// footprint around its centre. Values in [0, 1].
pub fn render_images(
    scene: &Scene,
    cam: &Camera,
    w: usize,
    h: usize,
    lights: &[Vector3<f64>],
    ss: usize,
) -> Vec<ImageF32> {
    let rays = RayGen::new(cam);
    let nl = lights.len();
    // Row-major [y][x][light][rgb], gathered per row in parallel.
    let mut buf = vec![0.0f32; h * w * nl * 3];
    buf.par_chunks_mut(w * nl * 3).enumerate().for_each(|(y, row)| {
        for x in 0..w {
            let px = &mut row[x * nl * 3..(x + 1) * nl * 3];
            for j in 0..ss {
                for i in 0..ss {
                    let u = x as f64 + (i as f64 + 0.5) / ss as f64 - 0.5;
                    let v = y as f64 + (j as f64 + 0.5) / ss as f64 - 0.5;
                    let d = rays.dir(u, v);
                    match scene.trace(&rays.origin, &d) {
                        Some(hit) => {
                            let p = rays.origin + d * hit.t;
                            // The texture is the expensive part: once per sample, whatever the number of lights.
                            let albedo = scene.objects[hit.object].texture.albedo(&p);
                            for (l, light) in lights.iter().enumerate() {
                                let f = scene.light_factor(&p, &hit, light);
                                for k in 0..3 {
                                    px[l * 3 + k] += albedo[k] * f;
                                }
                            }
                        }
                        None => {
                            for l in 0..nl {
                                for k in 0..3 {
                                    px[l * 3 + k] += scene.background[k];
                                }
                            }
                        }
                    }
                }
            }
            let n = (ss * ss) as f32;
            for v in px.iter_mut() {
                *v /= n;
            }
        }
    });
    (0..nl)
        .map(|l| {
            let mut img = ImageF32::new(3, h, w, 0.0);
            for y in 0..h {
                for x in 0..w {
                    for k in 0..3 {
                        img.set(k, y, x, buf[((y * w + x) * nl + l) * 3 + k]);
                    }
                }
            }
            img
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::scene::{Object, Shape};
    use crate::synth::texture::{Pattern, Texture};
    use approx::assert_relative_eq;
    use geometry::look_at;
    use nalgebra::Matrix3;

    fn plane_scene() -> Scene {
        let texture = Texture {
            pattern: Pattern::Checker,
            colour_a: [0.2; 3],
            colour_b: [0.8; 3],
            fine: 1.0,
            coarse: 8.0,
            seed: 1,
        };
        Scene {
            objects: vec![Object::new(
                Shape::Rect {
                    centre: Point3::origin(),
                    normal: Vector3::z(),
                    u: Vector3::x(),
                    v: Vector3::y(),
                    half: [100.0, 100.0],
                },
                texture,
            )],
            unit: 1.0,
            ambient: 0.3,
            background: [0.0; 3],
        }
    }

    #[test]
    fn depth_is_the_exact_camera_z_of_the_surface() {
        let scene = plane_scene();
        let k = Matrix3::new(40.0, 0.0, 15.5, 0.0, 40.0, 11.5, 0.0, 0.0, 1.0);
        let e = look_at(&Point3::new(10.0, -60.0, 80.0), &Point3::new(0.0, 0.0, 0.0), &Vector3::z()).unwrap();
        let cam = Camera::new(k, e).unwrap();
        let depth = render_depth(&scene, &cam, 32, 24);
        for (x, y) in [(0usize, 0usize), (15, 11), (31, 23), (7, 20)] {
            let d = depth.at(x, y) as f64;
            let p = cam.unproject(x as f64, y as f64, d);
            assert_relative_eq!(p.z, 0.0, epsilon = 1e-3);
        }
    }

    #[test]
    fn images_are_shaded_and_lights_differ() {
        let scene = plane_scene();
        let k = Matrix3::new(40.0, 0.0, 15.5, 0.0, 40.0, 11.5, 0.0, 0.0, 1.0);
        let e = look_at(&Point3::new(0.0, -30.0, 100.0), &Point3::origin(), &Vector3::z()).unwrap();
        let cam = Camera::new(k, e).unwrap();
        let lights = [Vector3::z(), Vector3::new(1.0, 0.0, 1.0).normalize()];
        let imgs = render_images(&scene, &cam, 32, 24, &lights, 2);
        assert_eq!(imgs.len(), 2);
        let mean = |img: &ImageF32| img.data.iter().sum::<f32>() / img.data.len() as f32;
        // Overhead light: full Lambert; the 45° light gives 0.3 + 0.7·cos 45° of it.
        let ratio = mean(&imgs[1]) / mean(&imgs[0]);
        assert_relative_eq!(ratio, 0.3 + 0.7 * std::f32::consts::FRAC_1_SQRT_2, epsilon = 1e-3);
        assert!(imgs[0].data.iter().all(|v| (0.0..=1.0).contains(v)));
    }
}
