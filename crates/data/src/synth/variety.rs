//! Scene-to-scene variety of the scene layout: what real data varies (intrinsics, camera distance and baseline,
//! the rig's shape, the cams' depth range, objects, light), drawn per scene, so that a network trained on the
//! scenes learns multi-view matching rather than one rig. Two presets: the training family and a held-out
//! `transfer` family whose field of view no training scene has; the stress families (`super::stress`) change
//! the training family further, through the knobs at the end of [`SynthVariety`] (off in both presets).

use nalgebra::Vector3;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::cameras::{self, ArcShape};
use super::scene::SceneStyle;
use super::texture::SurfaceTexture;

common::settings! {
/// Ranges the per-scene settings are drawn from (uniformly, `[lo, hi]`).
pub struct SynthVariety {
    /// Focal length over image width (fx = fy).
    pub f_over_w: [f64; 2] => with_f_over_w,
    /// Principal point offset from the image centre, as a fraction of the image size, per axis.
    pub principal_offset: [f64; 2] => with_principal_offset,
    /// Camera distance over the distance that frames the table's central 360 mm.
    pub distance: [f64; 2] => with_distance,
    /// Azimuth step between neighbouring views, degrees (the baseline; see `ArcShape::step_deg`).
    pub step_deg: [f64; 2] => with_step_deg,
    /// Rows of the rig (1: a single sweep).
    pub rows: [usize; 2] => with_rows,
    /// Elevation of the rig's centre, degrees.
    pub elevation_deg: [f64; 2] => with_elevation_deg,
    /// Margin of the cams' depth range below the nearest and above the farthest depth, as a fraction of it.
    pub depth_margin: [f64; 2] => with_depth_margin,
    /// Factor on every object's size.
    pub object_scale: [f64; 2] => with_object_scale,
    /// Objects added to the default 4 … 9.
    pub extra_objects: [usize; 2] => with_extra_objects,
    /// Factor on the radius of the table area the objects stand in.
    pub spread: [f64; 2] => with_spread,
    /// Texture detail over the pixel footprint (1.5 in the fixed rig).
    pub texture_detail: [f64; 2] => with_texture_detail,
    /// Ambient fraction of the light.
    pub ambient: [f64; 2] => with_ambient,
    /// Elevation of the light, degrees (its azimuth is uniform).
    pub light_elevation_deg: [f64; 2] => with_light_elevation_deg,
    /// Every surface's texture: `drawn` (the scene's own), or a stress family's replacement.
    #[serde(skip_serializing_if = "is_default")]
    pub texture: SurfaceTexture = Default::default() => with_texture,
    /// True: `step_deg` is the angle between neighbouring views of a row as seen from the rig's target (the
    /// azimuth step is derived at the drawn elevation, [`cameras::azimuth_step_for_angle`]); false: the azimuth
    /// step.
    #[serde(skip_serializing_if = "is_default")]
    pub step_is_view_angle: bool = Default::default() => with_step_is_view_angle,
    /// Jitter of each view's azimuth and elevation, ± degrees.
    #[serde(skip_serializing_if = "is_default_jitter")]
    pub view_jitter_deg: f64 = default_jitter() => with_view_jitter_deg,
    /// Least angle between the lights of neighbouring views, degrees (each view then has its own light, drawn
    /// from `light_elevation_deg` and a uniform azimuth); 0: one light for every view of a scene.
    #[serde(skip_serializing_if = "is_default")]
    pub light_change_deg: f64 = Default::default() => with_light_change_deg,
    /// Each view's light intensity is multiplied by a gain drawn from this range ([1, 1]: none).
    #[serde(skip_serializing_if = "is_unit_gain")]
    pub light_gain: [f64; 2] = unit_gain() => with_light_gain,
}
}

fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}
fn default_jitter() -> f64 {
    cameras::JITTER_DEG
}
fn is_default_jitter(v: &f64) -> bool {
    *v == cameras::JITTER_DEG
}
fn unit_gain() -> [f64; 2] {
    [1.0; 2]
}
fn is_unit_gain(v: &[f64; 2]) -> bool {
    *v == unit_gain()
}

/// One view's light when the views of a scene are lit differently ([`SynthVariety::view_lights`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewLight {
    /// Unit direction towards the light.
    pub direction: Vector3<f64>,
    /// Factor on the rendered image (the light's intensity).
    pub gain: f32,
}

impl SynthVariety {
    /// The training family: fx/W from 1.0 to 2.2 (BlendedMVS-like to DTU-like and narrower), loose and tight
    /// depth ranges (2–15% margins), one- to three-row rigs with 5–12° baselines.
    pub fn training() -> Self {
        Self {
            f_over_w: [1.0, 2.2],
            principal_offset: [-0.06, 0.06],
            distance: [0.75, 1.35],
            step_deg: [5.0, 12.0],
            rows: [1, 3],
            elevation_deg: [30.0, 65.0],
            depth_margin: [0.02, 0.15],
            object_scale: [0.6, 1.6],
            extra_objects: [0, 4],
            spread: [0.7, 1.3],
            texture_detail: [1.0, 3.0],
            ambient: [0.2, 0.55],
            light_elevation_deg: [30.0, 80.0],
            texture: SurfaceTexture::Drawn,
            step_is_view_angle: false,
            view_jitter_deg: cameras::JITTER_DEG,
            light_change_deg: 0.0,
            light_gain: unit_gain(),
        }
    }

    /// The held-out family: the training family's other ranges with a narrower field of view (fx/W 2.5–3.0)
    /// than any training scene has.
    pub fn transfer() -> Self {
        Self { f_over_w: [2.5, 3.0], ..Self::training() }
    }

    /// The settings of one scene.
    pub fn draw(&self, rng: &mut ChaCha8Rng) -> SceneSettings {
        let real = |rng: &mut ChaCha8Rng, [lo, hi]: [f64; 2]| if hi > lo { rng.random_range(lo..=hi) } else { lo };
        let int = |rng: &mut ChaCha8Rng, [lo, hi]: [usize; 2]| if hi > lo { rng.random_range(lo..=hi) } else { lo };
        let f_over_w = real(rng, self.f_over_w);
        let principal_offset = [real(rng, self.principal_offset), real(rng, self.principal_offset)];
        let distance = real(rng, self.distance);
        let step = real(rng, self.step_deg);
        let mut arc = ArcShape {
            rows: int(rng, self.rows).max(1),
            // Rows a little closer than neighbours in a row, as in DTU's rig.
            step_deg: [step, step * real(rng, [0.7, 1.0])],
            elevation_deg: real(rng, self.elevation_deg),
            jitter_deg: self.view_jitter_deg,
        };
        if self.step_is_view_angle {
            arc.step_deg[0] = cameras::azimuth_step_for_angle(step, arc.elevation_deg);
        }
        let depth_margin = [real(rng, self.depth_margin), real(rng, self.depth_margin)];
        let style = SceneStyle {
            object_scale: real(rng, self.object_scale),
            extra_objects: int(rng, self.extra_objects),
            spread: real(rng, self.spread),
            ambient: real(rng, self.ambient) as f32,
        };
        let texture_detail = real(rng, self.texture_detail);
        let light = cameras::direction(rng.random_range(-180.0..180.0), real(rng, self.light_elevation_deg));
        SceneSettings { f_over_w, principal_offset, distance, arc, depth_margin, style, texture_detail, light }
    }

    /// Each view's light when the views are lit differently (`light_change_deg` > 0 or a `light_gain` other than
    /// [1, 1]), `None` otherwise. View 0 keeps `first` (the scene's drawn light); every later view's light is
    /// drawn until it is at least `light_change_deg` from the previous view's (of 256 draws, the farthest where
    /// none is: the elevation range may not allow the angle).
    pub fn view_lights(&self, first: Vector3<f64>, views: usize, rng: &mut ChaCha8Rng) -> Option<Vec<ViewLight>> {
        if self.light_change_deg <= 0.0 && self.light_gain == unit_gain() {
            return None;
        }
        let [lo, hi] = self.light_gain;
        let gain = |rng: &mut ChaCha8Rng| if hi > lo { rng.random_range(lo..=hi) } else { lo } as f32;
        let [el_lo, el_hi] = self.light_elevation_deg;
        let mut lights = vec![ViewLight { direction: first, gain: gain(rng) }];
        for _ in 1..views {
            let previous = lights[lights.len() - 1].direction;
            let mut best = previous;
            if self.light_change_deg > 0.0 {
                let mut best_angle = -1.0;
                for _ in 0..256 {
                    let el = if el_hi > el_lo { rng.random_range(el_lo..=el_hi) } else { el_lo };
                    let d = cameras::direction(rng.random_range(-180.0..180.0), el);
                    let angle = d.angle(&previous).to_degrees();
                    if angle > best_angle {
                        (best, best_angle) = (d, angle);
                    }
                    if angle >= self.light_change_deg {
                        break;
                    }
                }
            }
            lights.push(ViewLight { direction: best, gain: gain(rng) });
        }
        Some(lights)
    }
}

/// One scene's draw of [`SynthVariety`].
#[derive(Clone, Debug, PartialEq)]
pub struct SceneSettings {
    /// Focal length over image width (fx = fy).
    pub f_over_w: f64,
    /// Principal point offset from the image centre, as a fraction of the image size, per axis.
    pub principal_offset: [f64; 2],
    /// Camera distance over the distance that frames the table's central 360 mm.
    pub distance: f64,
    /// The shape of the camera rig.
    pub arc: ArcShape,
    /// Below the nearest and above the farthest depth.
    pub depth_margin: [f64; 2],
    /// What the table holds and how it is textured.
    pub style: SceneStyle,
    /// Texture detail over the pixel footprint (1.5 in the fixed rig).
    pub texture_detail: f64,
    /// Unit direction towards the light.
    pub light: Vector3<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn draws_stay_in_their_ranges_and_cover_them() {
        let v = SynthVariety::training();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let draws: Vec<SceneSettings> = (0..400).map(|_| v.draw(&mut rng)).collect();
        let f: Vec<f64> = draws.iter().map(|d| d.f_over_w).collect();
        assert!(f.iter().all(|f| (1.0..=2.2).contains(f)));
        assert!(f.iter().any(|&f| f < 1.1) && f.iter().any(|&f| f > 2.1), "the whole range is drawn");
        assert!(draws.iter().any(|d| d.arc.rows == 1) && draws.iter().any(|d| d.arc.rows == 3));
        assert!(draws.iter().all(|d| d.depth_margin.iter().all(|m| (0.02..=0.15).contains(m))));
        assert!(draws.iter().all(|d| (d.light.norm() - 1.0).abs() < 1e-9 && d.light.z > 0.0));
        // Reproducible from the generator's state.
        assert_eq!(v.draw(&mut ChaCha8Rng::seed_from_u64(9)), v.draw(&mut ChaCha8Rng::seed_from_u64(9)));
    }

    #[test]
    fn the_stress_knobs_are_off_and_unwritten_in_the_presets() {
        for v in [SynthVariety::training(), SynthVariety::transfer()] {
            assert!(v.view_lights(Vector3::z(), 8, &mut ChaCha8Rng::seed_from_u64(1)).is_none(), "one light");
            let json = serde_json::to_string(&v).unwrap();
            for key in ["texture", "step_is_view_angle", "view_jitter_deg", "light_change_deg", "light_gain"] {
                assert!(!json.contains(&format!("\"{key}\"")), "{key} in {json}");
            }
            assert_eq!(serde_json::from_str::<SynthVariety>(&json).unwrap(), v);
        }
        // The jitter is the arc's default one, and `step_deg` is an azimuth step.
        let draw = SynthVariety::training().draw(&mut ChaCha8Rng::seed_from_u64(2));
        assert_eq!(draw.arc.jitter_deg, cameras::JITTER_DEG);
        let angled = SynthVariety { step_is_view_angle: true, ..SynthVariety::training() };
        let other = angled.draw(&mut ChaCha8Rng::seed_from_u64(2));
        let expected = cameras::azimuth_step_for_angle(draw.arc.step_deg[0], draw.arc.elevation_deg);
        assert_eq!(other.arc.step_deg[0], expected);
        assert!(
            other.arc.step_deg[0] > draw.arc.step_deg[0],
            "above the horizon a view angle needs a wider azimuth step"
        );
        assert_eq!(SceneSettings { arc: draw.arc, ..other }, draw, "nothing else changes, no extra draw");
    }

    #[test]
    fn view_lights_keep_the_first_and_part_neighbours_by_the_angle() {
        let v = SynthVariety { light_change_deg: 50.0, light_gain: [0.5, 0.8], ..SynthVariety::training() };
        let first = cameras::direction(10.0, 60.0);
        let lights = v.view_lights(first, 6, &mut ChaCha8Rng::seed_from_u64(4)).unwrap();
        assert_eq!(lights.len(), 6);
        assert_eq!(lights[0].direction, first);
        for w in lights.windows(2) {
            assert!(w[0].direction.angle(&w[1].direction).to_degrees() >= 50.0);
        }
        assert!(lights.iter().all(|l| (0.5..=0.8).contains(&l.gain)));
        // Gains alone: one direction for every view.
        let dim = SynthVariety { light_gain: [0.5, 0.5], ..SynthVariety::training() };
        let lights = dim.view_lights(first, 3, &mut ChaCha8Rng::seed_from_u64(4)).unwrap();
        assert!(lights.iter().all(|l| l.direction == first && l.gain == 0.5));
    }

    #[test]
    fn the_transfer_family_has_a_field_of_view_training_never_has() {
        let (train, transfer) = (SynthVariety::training(), SynthVariety::transfer());
        assert!(transfer.f_over_w[0] > train.f_over_w[1]);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        assert!((0..100).all(|_| transfer.draw(&mut rng).f_over_w > train.f_over_w[1]));
    }
}
