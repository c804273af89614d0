//! Analytic scenes: a textured ground rectangle with boxes, spheres and slanted rectangles on it, in a DTU-like
//! world (z up, millimetres times `unit`), lit by directional lights with Lambertian shading and hard shadows.

use nalgebra::{Matrix3, Point3, Rotation3, Vector3};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::texture::{Pattern, SurfaceTexture, Texture};

#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    /// A finite rectangle: centre, unit normal, unit in-plane axes and half extents along them.
    Rect {
        centre: Point3<f64>,
        normal: Vector3<f64>,
        u: Vector3<f64>,
        v: Vector3<f64>,
        half: [f64; 2],
    },
    Sphere {
        centre: Point3<f64>,
        radius: f64,
    },
    /// An oriented box: `rot`'s columns are its axes in the world, `half` its half sizes along them.
    Cuboid {
        centre: Point3<f64>,
        rot: Matrix3<f64>,
        half: Vector3<f64>,
    },
}

/// Smallest ray parameter accepted (world units), so a shadow ray does not hit its own surface.
const T_MIN: f64 = 1e-6;

impl Shape {
    /// Nearest hit of the ray o + t·d with t > `t_min` (d need not be unit): t and the outward normal.
    pub fn intersect(&self, o: &Point3<f64>, d: &Vector3<f64>, t_min: f64) -> Option<(f64, Vector3<f64>)> {
        match self {
            Shape::Rect { centre, normal, u, v, half } => {
                let denom = d.dot(normal);
                if denom.abs() < 1e-12 {
                    return None;
                }
                let t = (centre - o).dot(normal) / denom;
                if t <= t_min {
                    return None;
                }
                let q = o + d * t - centre;
                (q.dot(u).abs() <= half[0] && q.dot(v).abs() <= half[1]).then_some((t, *normal))
            }
            Shape::Sphere { centre, radius } => {
                let oc = o - centre;
                let a = d.dot(d);
                let b = oc.dot(d);
                let c = oc.dot(&oc) - radius * radius;
                let disc = b * b - a * c;
                if disc < 0.0 {
                    return None;
                }
                let s = disc.sqrt();
                let t = [(-b - s) / a, (-b + s) / a].into_iter().find(|&t| t > t_min)?;
                Some((t, (o + d * t - centre) / *radius))
            }
            Shape::Cuboid { centre, rot, half } => {
                // Slabs in the box frame.
                let ol = rot.transpose() * (o - centre);
                let dl = rot.transpose() * d;
                let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
                let (mut axis0, mut axis1) = (0usize, 0usize);
                for a in 0..3 {
                    if dl[a].abs() < 1e-15 {
                        if ol[a].abs() > half[a] {
                            return None;
                        }
                        continue;
                    }
                    let (mut ta, mut tb) = ((-half[a] - ol[a]) / dl[a], (half[a] - ol[a]) / dl[a]);
                    if ta > tb {
                        std::mem::swap(&mut ta, &mut tb);
                    }
                    if ta > t0 {
                        t0 = ta;
                        axis0 = a;
                    }
                    if tb < t1 {
                        t1 = tb;
                        axis1 = a;
                    }
                }
                if t0 > t1 {
                    return None;
                }
                let (t, axis) = if t0 > t_min {
                    (t0, axis0)
                } else if t1 > t_min {
                    (t1, axis1)
                } else {
                    return None;
                };
                let p = ol + dl * t;
                let mut n = Vector3::zeros();
                n[axis] = p[axis].signum();
                Some((t, rot * n))
            }
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Object {
    pub shape: Shape,
    pub texture: Texture,
    /// Bounding sphere (centre, radius²): most rays miss most objects, and this test is cheaper than the shape's.
    bound: (Point3<f64>, f64),
}

impl Object {
    pub fn new(shape: Shape, texture: Texture) -> Self {
        let (c, r) = match &shape {
            Shape::Rect { centre, half, .. } => (*centre, (half[0] * half[0] + half[1] * half[1]).sqrt()),
            Shape::Sphere { centre, radius } => (*centre, *radius),
            Shape::Cuboid { centre, half, .. } => (*centre, half.norm()),
        };
        Self { shape, texture, bound: (c, r * r * (1.0 + 1e-9)) }
    }

    /// False only when the ray o + t·d (t > 0) surely misses the bounding sphere.
    #[inline]
    fn may_hit(&self, o: &Point3<f64>, d: &Vector3<f64>, dd: f64) -> bool {
        let oc = o - self.bound.0;
        let b = oc.dot(d);
        let c = oc.norm_squared() - self.bound.1;
        // Outside the sphere and moving away, or the line passes beside it.
        !(c > 0.0 && (b > 0.0 || b * b < dd * c))
    }

    #[inline]
    fn intersect(&self, o: &Point3<f64>, d: &Vector3<f64>, dd: f64, t_min: f64) -> Option<(f64, Vector3<f64>)> {
        if self.may_hit(o, d, dd) { self.shape.intersect(o, d, t_min) } else { None }
    }
}

/// A ray's nearest hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    pub t: f64,
    /// Unit normal facing the ray's origin.
    pub normal: Vector3<f64>,
    pub object: usize,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    pub objects: Vec<Object>,
    /// Length of one millimetre in scene units (BlendedMVS-like scenes use arbitrary units).
    pub unit: f64,
    /// Ambient fraction of the light.
    pub ambient: f32,
    /// Colour where no ray hits.
    pub background: [f32; 3],
}

impl Scene {
    pub fn trace(&self, o: &Point3<f64>, d: &Vector3<f64>) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let dd = d.norm_squared();
        for (i, obj) in self.objects.iter().enumerate() {
            if let Some((t, n)) = obj.intersect(o, d, dd, T_MIN * self.unit)
                && best.is_none_or(|b| t < b.t)
            {
                let normal = if n.dot(d) > 0.0 { -n } else { n };
                best = Some(Hit { t, normal, object: i });
            }
        }
        best
    }

    /// True when something lies between `p` and the light in direction `to_light`.
    pub fn shadowed(&self, p: &Point3<f64>, to_light: &Vector3<f64>) -> bool {
        let dd = to_light.norm_squared();
        self.objects.iter().any(|obj| obj.intersect(p, to_light, dd, T_MIN * self.unit).is_some())
    }

    /// Lambertian colour at a hit for one light (unit direction towards the light); the renderer sums
    /// [`Scene::light_factor`] over its lights itself, so only the tests call this.
    #[cfg(test)]
    pub fn shade(&self, p: &Point3<f64>, hit: &Hit, to_light: &Vector3<f64>) -> [f32; 3] {
        let albedo = self.objects[hit.object].texture.albedo(p);
        let k = self.light_factor(p, hit, to_light);
        albedo.map(|a| a * k)
    }

    /// ambient + (1 − ambient) · max(0, n·l) · visible: the factor a light applies to the albedo at a hit.
    pub fn light_factor(&self, p: &Point3<f64>, hit: &Hit, to_light: &Vector3<f64>) -> f32 {
        let lambert = hit.normal.dot(to_light).max(0.0) as f32;
        let lit = if lambert > 0.0 && !self.shadowed(&(p + hit.normal * (1e-3 * self.unit)), to_light) {
            lambert
        } else {
            0.0
        };
        self.ambient + (1.0 - self.ambient) * lit
    }

    /// Every object's texture replaced as `surface` says (`footprint`: one pixel's size at the rig's distance).
    pub fn retexture(&mut self, surface: SurfaceTexture, footprint: f64) {
        for obj in &mut self.objects {
            obj.texture = surface.apply(&obj.texture, footprint);
        }
    }

    /// A random DTU-like table-top scene around the origin. `fine` is the texture's finest detail in scene units
    /// (about 1.5 pixels at the typical depth).
    pub fn random(rng: &mut ChaCha8Rng, unit: f64, fine: f64) -> Self {
        Self::random_styled(rng, unit, fine, &SceneStyle::default())
    }

    /// [`Scene::random`] with object sizes, count, spread and light varied by `style` (the default style draws
    /// exactly what `random` does).
    pub fn random_styled(rng: &mut ChaCha8Rng, unit: f64, fine: f64, style: &SceneStyle) -> Self {
        let mm = |v: f64| v * unit;
        let size = style.object_scale;
        let mut objects = Vec::new();
        let texture = |rng: &mut ChaCha8Rng, coarse_mm: f64| {
            let pattern = [Pattern::Noise, Pattern::Checker, Pattern::Stripes][rng.random_range(0..3)];
            let colour = |rng: &mut ChaCha8Rng| std::array::from_fn(|_| rng.random_range(0.15f32..0.85));
            Texture {
                pattern,
                colour_a: colour(rng),
                colour_b: colour(rng),
                fine,
                coarse: mm(coarse_mm).max(4.0 * fine),
                seed: rng.random(),
            }
        };
        let yaw = |rng: &mut ChaCha8Rng| {
            Rotation3::from_axis_angle(&Vector3::z_axis(), rng.random_range(0.0..std::f64::consts::TAU))
        };

        let ground_rot = yaw(rng);
        let ground = Shape::Rect {
            centre: Point3::origin(),
            normal: Vector3::z(),
            u: ground_rot * Vector3::x(),
            v: ground_rot * Vector3::y(),
            half: [mm(rng.random_range(260.0..320.0)), mm(rng.random_range(260.0..320.0))],
        };
        objects.push(Object::new(ground, texture(rng, 45.0)));
        // Footprints (x, y, radius) of what stands on the table, to keep objects apart.
        let mut footprints: Vec<(f64, f64, f64)> = Vec::new();
        let mut place = |rng: &mut ChaCha8Rng, radius: f64| -> Option<(f64, f64)> {
            for _ in 0..50 {
                let (r, phi) = (rng.random_range(0.0..110.0), rng.random_range(0.0..std::f64::consts::TAU));
                let r = r * style.spread;
                let (x, y) = (r * phi.cos(), r * phi.sin());
                if footprints
                    .iter()
                    .all(|&(fx, fy, fr)| ((fx - x).powi(2) + (fy - y).powi(2)).sqrt() > 0.8 * (fr + radius))
                {
                    footprints.push((x, y, radius));
                    return Some((x, y));
                }
            }
            None
        };
        let cuboids = rng.random_range(2..=4);
        for i in 0..cuboids + style.extra_objects {
            // The extra objects (past the default count) alternate between boxes and spheres.
            if i >= cuboids && (i - cuboids) % 2 == 1 {
                let radius = rng.random_range(12.0..35.0) * size;
                if let Some((x, y)) = place(rng, radius) {
                    let sphere = Shape::Sphere { centre: Point3::new(mm(x), mm(y), mm(radius)), radius: mm(radius) };
                    objects.push(Object::new(sphere, texture(rng, 20.0)));
                }
                continue;
            }
            let half: Vector3<f64> =
                Vector3::new(rng.random_range(15.0..45.0), rng.random_range(15.0..45.0), rng.random_range(12.0..50.0))
                    * size;
            if let Some((x, y)) = place(rng, half.x.max(half.y) * 1.2) {
                let cuboid = Shape::Cuboid {
                    centre: Point3::new(mm(x), mm(y), mm(half.z)),
                    rot: *yaw(rng).matrix(),
                    half: half * unit,
                };
                objects.push(Object::new(cuboid, texture(rng, 25.0)));
            }
        }
        for _ in 0..rng.random_range(1..=3) {
            let radius = rng.random_range(18.0..45.0) * size;
            if let Some((x, y)) = place(rng, radius) {
                let lift = if rng.random_bool(0.3) { rng.random_range(5.0..40.0) * size } else { 0.0 };
                let sphere = Shape::Sphere { centre: Point3::new(mm(x), mm(y), mm(radius + lift)), radius: mm(radius) };
                objects.push(Object::new(sphere, texture(rng, 20.0)));
            }
        }
        for _ in 0..rng.random_range(1..=2) {
            let half: [f64; 2] = [rng.random_range(30.0..60.0) * size, rng.random_range(20.0..45.0) * size];
            if let Some((x, y)) = place(rng, half[0]) {
                let rot = yaw(rng)
                    * Rotation3::from_axis_angle(&Vector3::x_axis(), rng.random_range(25f64..65.0).to_radians());
                let z = (rng.random_range(30.0f64..80.0) * size).max(half[1] + 5.0);
                let slanted = Shape::Rect {
                    centre: Point3::new(mm(x), mm(y), mm(z)),
                    normal: rot * Vector3::z(),
                    u: rot * Vector3::x(),
                    v: rot * Vector3::y(),
                    half: [mm(half[0]), mm(half[1])],
                };
                objects.push(Object::new(slanted, texture(rng, 30.0)));
            }
        }
        Self { objects, unit, ambient: style.ambient, background: [0.04, 0.04, 0.05] }
    }
}

/// What [`Scene::random_styled`] varies.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneStyle {
    /// Factor on every object's size.
    pub object_scale: f64,
    /// Objects added to the default 4 … 9.
    pub extra_objects: usize,
    /// Factor on the radius of the table area the objects stand in.
    pub spread: f64,
    /// Ambient fraction of the light.
    pub ambient: f32,
}

impl Default for SceneStyle {
    fn default() -> Self {
        Self { object_scale: 1.0, extra_objects: 0, spread: 1.0, ambient: 0.35 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use rand::SeedableRng;

    fn tex() -> Texture {
        Texture { pattern: Pattern::Noise, colour_a: [0.5; 3], colour_b: [0.5; 3], fine: 1.0, coarse: 10.0, seed: 0 }
    }

    #[test]
    fn shapes_intersect_where_expected() {
        let o = Point3::new(0.0, 0.0, 10.0);
        let d = Vector3::new(0.0, 0.0, -2.0); // not unit: t is in units of d
        let sphere = Shape::Sphere { centre: Point3::origin(), radius: 2.0 };
        let (t, n) = sphere.intersect(&o, &d, 0.0).unwrap();
        assert_relative_eq!(t, 4.0, epsilon = 1e-12);
        assert_relative_eq!(n, Vector3::z(), epsilon = 1e-12);
        let rot = *Rotation3::from_axis_angle(&Vector3::z_axis(), 0.3).matrix();
        let cuboid = Shape::Cuboid { centre: Point3::new(0.0, 0.0, 1.0), rot, half: Vector3::new(1.0, 1.0, 1.0) };
        let (t, n) = cuboid.intersect(&o, &d, 0.0).unwrap();
        assert_relative_eq!(t, 4.0, epsilon = 1e-12);
        assert_relative_eq!(n, Vector3::z(), epsilon = 1e-12);
        let rect = Shape::Rect {
            centre: Point3::origin(),
            normal: Vector3::z(),
            u: Vector3::x(),
            v: Vector3::y(),
            half: [1.0, 1.0],
        };
        assert_relative_eq!(rect.intersect(&o, &d, 0.0).unwrap().0, 5.0, epsilon = 1e-12);
        // Outside the rectangle's extent: no hit.
        assert!(rect.intersect(&Point3::new(1.5, 0.0, 10.0), &d, 0.0).is_none());
        // From inside a box the exit face is found.
        // From inside a box the exit face is found: 1/cos(0.3) along x for a box turned by 0.3 rad.
        let (t, _) = cuboid.intersect(&Point3::new(0.0, 0.0, 1.0), &Vector3::x(), 0.0).unwrap();
        assert_relative_eq!(t, 1.0 / 0.3f64.cos(), epsilon = 1e-12);
    }

    #[test]
    fn the_bounding_sphere_never_loses_a_hit() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let scene = Scene::random(&mut rng, 1.0, 0.6);
        let mut hits = 0;
        for _ in 0..20_000 {
            let o = Point3::new(
                rng.random_range(-400.0..400.0),
                rng.random_range(-400.0..400.0),
                rng.random_range(-50.0..400.0),
            );
            let d = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0))
                * 3.0;
            for obj in &scene.objects {
                let direct = obj.shape.intersect(&o, &d, 0.0);
                assert_eq!(obj.intersect(&o, &d, d.norm_squared(), 0.0), direct);
                hits += direct.is_some() as usize;
            }
        }
        assert!(hits > 1000, "{hits}");
    }

    #[test]
    fn nearest_object_wins_and_normals_face_the_ray() {
        let scene = Scene {
            objects: vec![
                Object::new(
                    Shape::Rect {
                        centre: Point3::origin(),
                        normal: Vector3::z(),
                        u: Vector3::x(),
                        v: Vector3::y(),
                        half: [9.0, 9.0],
                    },
                    tex(),
                ),
                Object::new(Shape::Sphere { centre: Point3::new(0.0, 0.0, 1.0), radius: 1.0 }, tex()),
            ],
            unit: 1.0,
            ambient: 0.2,
            background: [0.0; 3],
        };
        let hit = scene.trace(&Point3::new(0.0, 0.0, 10.0), &-Vector3::z()).unwrap();
        assert_eq!(hit.object, 1);
        assert_relative_eq!(hit.t, 8.0, epsilon = 1e-12);
        // The ground seen from below still gets a normal facing the viewer.
        let below = scene.trace(&Point3::new(5.0, 5.0, -3.0), &Vector3::z()).unwrap();
        assert_relative_eq!(below.normal, -Vector3::z());
        // Under the sphere the ground is in shadow for a light straight above.
        let ground = Hit { t: 0.0, normal: Vector3::z(), object: 0 };
        let p = Point3::new(0.0, 0.0, 0.0);
        let albedo = scene.objects[0].texture.albedo(&p)[0];
        assert_relative_eq!(scene.shade(&p, &ground, &Vector3::z())[0], albedo * 0.2, epsilon = 1e-6);
        let q = Point3::new(5.0, 5.0, 0.0);
        let albedo = scene.objects[0].texture.albedo(&q)[0];
        assert_relative_eq!(scene.shade(&q, &ground, &Vector3::z())[0], albedo, epsilon = 1e-6);
        // A light at 60° from the normal gives ambient + (1 − ambient)·cos 60°.
        let oblique = Vector3::new(3f64.sqrt() / 2.0, 0.0, 0.5);
        assert_relative_eq!(scene.shade(&q, &ground, &oblique)[0], albedo * (0.2 + 0.8 * 0.5), epsilon = 1e-6);
    }

    #[test]
    fn random_scenes_are_reproducible_and_populated() {
        let a = Scene::random(&mut ChaCha8Rng::seed_from_u64(5), 1.0, 0.6);
        let b = Scene::random(&mut ChaCha8Rng::seed_from_u64(5), 1.0, 0.6);
        assert_eq!(a, b);
        assert!(a.objects.len() >= 3, "ground plus objects");
        let c = Scene::random(&mut ChaCha8Rng::seed_from_u64(6), 1.0, 0.6);
        assert_ne!(a, c);
    }

    #[test]
    fn a_style_scales_and_adds_objects_and_the_default_style_is_random() {
        let draw = |style: &SceneStyle| Scene::random_styled(&mut ChaCha8Rng::seed_from_u64(5), 1.0, 0.6, style);
        assert_eq!(draw(&SceneStyle::default()), Scene::random(&mut ChaCha8Rng::seed_from_u64(5), 1.0, 0.6));
        let radius = |scene: &Scene| {
            scene.objects[1..].iter().map(|o| o.bound.1.sqrt()).sum::<f64>() / (scene.objects.len() - 1) as f64
        };
        let (plain, small) =
            (draw(&SceneStyle::default()), draw(&SceneStyle { object_scale: 0.5, ..Default::default() }));
        assert!(radius(&small) < 0.7 * radius(&plain), "{} vs {}", radius(&small), radius(&plain));
        let crowded = draw(&SceneStyle { extra_objects: 4, ambient: 0.5, ..Default::default() });
        assert!(crowded.objects.len() > plain.objects.len());
        assert_eq!(crowded.ambient, 0.5);
    }
}
