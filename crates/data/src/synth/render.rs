//! Ray casting (rayon over rows). Pixel (u, v) is the ray K⁻¹[u, v, 1]ᵀ (DESIGN.md "Conventions"); with that ray's
//! camera-frame z equal to 1, the ray parameter of a hit *is* its z-depth, so depth maps are exact.

use geometry::Camera;
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use super::scene::Scene;
use crate::raster::{DepthMap, ImageF32, Map};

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

/// Which object ([`Scene::objects`] index) each pixel centre sees, [`NO_OBJECT`] where the ray misses.
pub type ObjectMap = Map<u32>;

/// An [`ObjectMap`]'s value where no object is seen.
pub const NO_OBJECT: u32 = u32::MAX;

/// The object seen at every pixel centre of a `w`×`h` image (the rays of [`render_depth`]).
pub fn render_objects(scene: &Scene, cam: &Camera, w: usize, h: usize) -> ObjectMap {
    let rays = RayGen::new(cam);
    let mut data = vec![NO_OBJECT; w * h];
    data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, o) in row.iter_mut().enumerate() {
            if let Some(hit) = scene.trace(&rays.origin, &rays.dir(x as f64, y as f64)) {
                *o = u32::try_from(hit.object).unwrap_or(NO_OBJECT - 1);
            }
        }
    });
    Map { width: w, height: h, data }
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
    fn a_textureless_plane_renders_one_value_and_object_ids_follow_the_hits() {
        let mut scene = plane_scene();
        scene.retexture(crate::synth::texture::SurfaceTexture::Constant, 1.0);
        let k = Matrix3::new(40.0, 0.0, 15.5, 0.0, 40.0, 11.5, 0.0, 0.0, 1.0);
        let e = look_at(&Point3::new(10.0, -30.0, 100.0), &Point3::origin(), &Vector3::z()).unwrap();
        let cam = Camera::new(k, e).unwrap();
        // A light 60° from the plane's normal: albedo 0.2 · (0.3 + 0.7 · cos 60°) at every pixel.
        let light = Vector3::new(3f64.sqrt() / 2.0, 0.0, 0.5);
        let img = render_images(&scene, &cam, 32, 24, &[light], 2).remove(0);
        let expected = 0.2 * (0.3 + 0.7 * 0.5);
        assert!(img.data.iter().all(|v| (v - expected).abs() < 1e-6), "zero variance over the plane");
        // Object ids: the plane everywhere, none beside a 10-unit square seen from straight above.
        assert!(render_objects(&scene, &cam, 32, 24).data.iter().all(|&o| o == 0));
        let mut small = plane_scene();
        small.objects[0] = Object::new(
            Shape::Rect {
                centre: Point3::origin(),
                normal: Vector3::z(),
                u: Vector3::x(),
                v: Vector3::y(),
                half: [5.0; 2],
            },
            small.objects[0].texture.clone(),
        );
        let above =
            Camera::new(k, look_at(&Point3::new(0.0, 0.0, 40.0), &Point3::origin(), &Vector3::y()).unwrap()).unwrap();
        let (ids, depth) = (render_objects(&small, &above, 32, 24), render_depth(&small, &above, 32, 24));
        // 10 units at depth 40 with f = 40: 10 pixels across, centred on (15.5, 11.5).
        assert_eq!(ids.data.iter().filter(|&&o| o == 0).count(), 100);
        assert!((0..ids.data.len()).all(|i| (ids.data[i] == 0) == (depth.data[i] > 0.0)));
        assert_eq!((ids.at(15, 11), ids.at(2, 2)), (0, NO_OBJECT));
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
