//! Scene-to-scene variety of the scene layout: what real data varies (intrinsics, camera distance and baseline,
//! the rig's shape, the cams' depth range, objects, light), drawn per scene, so that a network trained on the
//! scenes learns multi-view matching rather than one rig. Two presets: the training family and a held-out
//! `transfer` family whose field of view no training scene has.

use nalgebra::Vector3;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::cameras::{self, ArcShape};
use super::scene::SceneStyle;

/// Ranges the per-scene settings are drawn from (uniformly, `[lo, hi]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthVariety {
    /// Focal length over image width (fx = fy).
    pub f_over_w: [f64; 2],
    /// Principal point offset from the image centre, as a fraction of the image size, per axis.
    pub principal_offset: [f64; 2],
    /// Camera distance over the distance that frames the table's central 360 mm.
    pub distance: [f64; 2],
    /// Azimuth step between neighbouring views, degrees (the baseline; see `ArcShape::step_deg`).
    pub step_deg: [f64; 2],
    /// Rows of the rig (1: a single sweep).
    pub rows: [usize; 2],
    /// Elevation of the rig's centre, degrees.
    pub elevation_deg: [f64; 2],
    /// Margin of the cams' depth range below the nearest and above the farthest depth, as a fraction of it.
    pub depth_margin: [f64; 2],
    /// Factor on every object's size.
    pub object_scale: [f64; 2],
    /// Objects added to the default 4 … 9.
    pub extra_objects: [usize; 2],
    /// Factor on the radius of the table area the objects stand in.
    pub spread: [f64; 2],
    /// Texture detail over the pixel footprint (1.5 in the fixed rig).
    pub texture_detail: [f64; 2],
    /// Ambient fraction of the light.
    pub ambient: [f64; 2],
    /// Elevation of the light, degrees (its azimuth is uniform).
    pub light_elevation_deg: [f64; 2],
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
        let arc = ArcShape {
            rows: int(rng, self.rows).max(1),
            // Rows a little closer than neighbours in a row, as in DTU's rig.
            step_deg: [step, step * real(rng, [0.7, 1.0])],
            elevation_deg: real(rng, self.elevation_deg),
        };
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
}

/// One scene's draw of [`SynthVariety`].
#[derive(Clone, Debug, PartialEq)]
pub struct SceneSettings {
    pub f_over_w: f64,
    pub principal_offset: [f64; 2],
    pub distance: f64,
    pub arc: ArcShape,
    /// Below the nearest and above the farthest depth.
    pub depth_margin: [f64; 2],
    pub style: SceneStyle,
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
    fn the_transfer_family_has_a_field_of_view_training_never_has() {
        let (train, transfer) = (SynthVariety::training(), SynthVariety::transfer());
        assert!(transfer.f_over_w[0] > train.f_over_w[1]);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        assert!((0..100).all(|_| transfer.draw(&mut rng).f_over_w > train.f_over_w[1]));
    }
}
