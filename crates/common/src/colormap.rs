//! Colour maps for depth pictures: Turbo (Google's perceptual rainbow) and a min–max colouriser that leaves
//! invalid pixels black.

/// Knots (index in the 256-entry reference table, RGB) of Google's Turbo table (Mikhailov 2019, Apache-2.0,
/// the table matplotlib ships as `turbo`): every 8th entry. Linear interpolation between them stays within
/// 0.007 of all 256 reference entries.
const TURBO_KNOTS: [(u8, [f32; 3]); 33] = [
    (0, [0.18995, 0.07176, 0.23217]),
    (8, [0.22500, 0.16354, 0.45096]),
    (16, [0.25107, 0.25237, 0.63374]),
    (24, [0.26816, 0.33825, 0.78050]),
    (32, [0.27628, 0.42118, 0.89123]),
    (40, [0.27543, 0.50115, 0.96594]),
    (48, [0.25862, 0.57958, 0.99876]),
    (56, [0.21382, 0.65886, 0.97959]),
    (64, [0.15844, 0.73551, 0.92305]),
    (72, [0.11167, 0.80569, 0.84525]),
    (80, [0.09267, 0.86554, 0.76230]),
    (88, [0.12014, 0.91193, 0.68660]),
    (96, [0.19659, 0.94901, 0.59466]),
    (104, [0.30513, 0.97697, 0.48987]),
    (112, [0.42778, 0.99419, 0.38575]),
    (120, [0.54658, 0.99907, 0.29581]),
    (128, [0.64362, 0.98999, 0.23356]),
    (135, [0.71577, 0.96875, 0.20815]),
    (143, [0.79524, 0.93025, 0.20386]),
    (151, [0.86709, 0.87968, 0.21391]),
    (159, [0.92666, 0.82025, 0.22570]),
    (167, [0.96931, 0.75519, 0.22663]),
    (175, [0.99163, 0.68408, 0.20706]),
    (183, [0.99644, 0.59846, 0.17376]),
    (191, [0.98590, 0.50479, 0.13367]),
    (199, [0.96187, 0.41093, 0.09310]),
    (207, [0.92623, 0.32473, 0.05837]),
    (215, [0.88066, 0.25334, 0.03521]),
    (223, [0.82399, 0.19182, 0.01966]),
    (231, [0.75556, 0.13731, 0.00942]),
    (239, [0.67535, 0.08980, 0.00449]),
    (247, [0.58336, 0.04931, 0.00486]),
    (255, [0.47960, 0.01583, 0.01055]),
];

/// Turbo at t ∈ [0, 1] (clamped; NaN gives the low end) as RGB in [0, 1]; 0 is dark blue, 1 dark red.
pub fn turbo(t: f32) -> [f32; 3] {
    let x = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) * 255.0 };
    let hi = TURBO_KNOTS.iter().position(|(i, _)| *i as f32 >= x).unwrap_or(TURBO_KNOTS.len() - 1).max(1);
    let ((i0, c0), (i1, c1)) = (TURBO_KNOTS[hi - 1], TURBO_KNOTS[hi]);
    let f = ((x - i0 as f32) / (i1 - i0) as f32).clamp(0.0, 1.0);
    std::array::from_fn(|c| c0[c] + f * (c1[c] - c0[c]))
}

/// Turbo as 8-bit RGB.
pub fn turbo_u8(t: f32) -> [u8; 3] {
    turbo(t).map(|v| (v * 255.0).round() as u8)
}

/// Colours a map with Turbo after min–max normalisation over its finite values (low = blue, high = red).
/// Non-finite values are black; a constant map is the middle colour. Returns interleaved RGB, one triple per value.
pub fn colorize(values: &[f32]) -> Vec<u8> {
    let (lo, hi) = values
        .iter()
        .filter(|v| v.is_finite())
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    let range = hi - lo;
    values
        .iter()
        .flat_map(|&v| {
            if !v.is_finite() {
                [0, 0, 0]
            } else if range > 0.0 {
                turbo_u8((v - lo) / range)
            } else {
                turbo_u8(0.5)
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Entries between the knots, from the reference table (matplotlib `_turbo_data`).
    const REFERENCE: [(usize, [f32; 3]); 4] = [
        (4, [0.20860, 0.11802, 0.34607]),
        (100, [0.24797, 0.96423, 0.54303]),
        (200, [0.95801, 0.39958, 0.08831]),
        (252, [0.51989, 0.02756, 0.00780]),
    ];

    #[test]
    fn turbo_follows_the_reference_table() {
        for (i, want) in REFERENCE {
            let got = turbo(i as f32 / 255.0);
            for c in 0..3 {
                assert!((got[c] - want[c]).abs() < 0.008, "entry {i} channel {c}: {} vs {}", got[c], want[c]);
            }
        }
        // The knots themselves come back (to float rounding of i/255·255), and the ends clamp.
        let close = |got: [f32; 3], want: [f32; 3]| got.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-5);
        assert!(close(turbo(64.0 / 255.0), [0.15844, 0.73551, 0.92305]));
        assert!(close(turbo(0.0), [0.18995, 0.07176, 0.23217]));
        assert_eq!(turbo(-1.0), turbo(0.0));
        assert_eq!(turbo(f32::NAN), turbo(0.0));
        assert!(close(turbo(2.0), [0.47960, 0.01583, 0.01055]));
    }

    #[test]
    fn colorize_normalises_and_marks_invalid_pixels() {
        let rgb = colorize(&[1.0, 3.0, f32::NAN, 2.0]);
        assert_eq!(rgb.len(), 12);
        assert_eq!(&rgb[0..3], &turbo_u8(0.0));
        assert_eq!(&rgb[3..6], &turbo_u8(1.0));
        assert_eq!(&rgb[6..9], &[0, 0, 0]);
        assert_eq!(&rgb[9..12], &turbo_u8(0.5));
        // Low values are blue-dominated, high values red-dominated.
        assert!(rgb[2] > rgb[0] && rgb[3] > rgb[5]);
        assert_eq!(colorize(&[4.0, 4.0]), [turbo_u8(0.5), turbo_u8(0.5)].concat());
    }
}
