//! Object-mask culling of the sparse-view protocol (SparseNeuS → UFORecon → SparseRecon, Table IV): before the
//! DTU scoring, a point is kept when it projects inside the (dilated) object mask of enough of the input views.
//! The reference scripts dilate each mask with an 11 × 11 ellipse, count the views whose mask holds the point's
//! rounded projection (a point projecting outside an image counts for none), and keep counts > 1, i.e. at least
//! two of the three views.

use data::MaskMap;
use geometry::Camera;
use rayon::prelude::*;

/// The mask dilated by a disc of diameter `kernel` pixels (OpenCV's `MORPH_ELLIPSE` of that size is the same
/// disc up to its rim pixels).
pub fn dilate(mask: &MaskMap, kernel: usize) -> MaskMap {
    let r = (kernel.saturating_sub(1) / 2) as i64;
    if r == 0 {
        return mask.clone();
    }
    let offsets: Vec<(i64, i64)> = (-r..=r)
        .flat_map(|dy| (-r..=r).map(move |dx| (dx, dy)))
        .filter(|(dx, dy)| dx * dx + dy * dy <= r * r)
        .collect();
    let (w, h) = (mask.width as i64, mask.height as i64);
    let data = (0..mask.height * mask.width)
        .into_par_iter()
        .map(|i| {
            let (x, y) = ((i % mask.width) as i64, (i / mask.width) as i64);
            offsets.iter().any(|(dx, dy)| {
                let (xx, yy) = (x + dx, y + dy);
                xx >= 0 && yy >= 0 && xx < w && yy < h && mask.data[(yy * w + xx) as usize]
            })
        })
        .collect();
    MaskMap { width: mask.width, height: mask.height, data }
}

fn holds(mask: &MaskMap, u: f64, v: f64) -> bool {
    let (x, y) = (u.round(), v.round());
    x >= 0.0 && y >= 0.0 && (x as usize) < mask.width && (y as usize) < mask.height && mask.at(x as usize, y as usize)
}

/// Which points lie inside the masks of at least `min_views` of the `(camera, mask)` views (cameras at the
/// masks' resolution).
pub fn inside_masks(points: &[[f32; 3]], views: &[(Camera, MaskMap)], min_views: usize) -> Vec<bool> {
    points
        .par_iter()
        .map(|p| {
            let q = nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            let count = views
                .iter()
                .filter(|(cam, mask)| cam.project(&q).is_some_and(|(uv, _)| holds(mask, uv.x, uv.y)))
                .count();
            count >= min_views
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Matrix4};

    #[test]
    fn dilation_grows_a_pixel_into_a_disc() {
        let mut m = MaskMap::new(11, 11, false);
        m.set(5, 5, true);
        let d = dilate(&m, 5);
        // Radius 2: 13 pixels (the 5×5 square minus its 12 outer pixels beyond distance 2).
        assert_eq!(d.data.iter().filter(|&&b| b).count(), 13);
        assert!(d.data[5 * 11 + 7] && !d.data[7 * 11 + 7]);
    }

    #[test]
    fn points_need_enough_views_with_them_inside() {
        // A camera at the origin looking down +z; its 10×10 mask holds only the left half.
        let k = Matrix3::new(10.0, 0.0, 4.5, 0.0, 10.0, 4.5, 0.0, 0.0, 1.0);
        let cam = Camera::new(k, Matrix4::identity()).unwrap();
        let mut mask = MaskMap::new(10, 10, false);
        for y in 0..10 {
            for x in 0..5 {
                mask.set(x, y, true);
            }
        }
        // Projections: u = 10·x/z + 4.5 → x = −0.2 lands at u = 2.5 (inside), x = +0.2 at 6.5 (outside),
        // x = −2 at u = −15.5 (outside the image), and a point behind the camera projects nowhere.
        let points = [[-0.2, 0.0, 1.0], [0.2, 0.0, 1.0], [-2.0, 0.0, 1.0], [-0.2, 0.0, -1.0]];
        let views = vec![(cam.clone(), mask.clone()), (cam, mask)];
        assert_eq!(inside_masks(&points, &views, 2), vec![true, false, false, false]);
        assert_eq!(inside_masks(&points, &views[..1], 2), vec![false; 4]);
    }
}
