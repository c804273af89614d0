//! Channel-major rows to pixel-major ones: the copy the stride-1 weight gradient ([`crate::conv`]) makes of every
//! input and output-gradient row. Written element by element it was a strided scalar store per value, ≈ 7 % of a
//! training step (`perf`, 512×640); here blocks of 8 channels × 8 pixels are transposed in AVX registers.

/// `out[x·c + ci] = src[ci·plane + offset + x]` for `x < w`, `ci < c`: row `offset` of each of the `c` planes of
/// `src` (`plane` values apart), interleaved pixel by pixel into `out` (`w·c` values).
///
/// # Panics
/// If `out` is shorter than `w·c` or a plane's row lies outside `src`.
pub fn interleave_channels(out: &mut [f32], src: &[f32], c: usize, w: usize, plane: usize, offset: usize) {
    assert!(out.len() >= w * c, "output length");
    if c == 0 || w == 0 {
        return;
    }
    assert!((c - 1) * plane + offset + w <= src.len(), "source rows");
    if c == 1 {
        out[..w].copy_from_slice(&src[offset..offset + w]);
        return;
    }
    let mut c0 = 0;
    #[cfg(target_arch = "x86_64")]
    if c >= 8 && w >= 8 && std::arch::is_x86_feature_detected!("avx") {
        while c0 + 8 <= c {
            let rows: [&[f32]; 8] = std::array::from_fn(|i| &src[(c0 + i) * plane + offset..][..w]);
            let mut x0 = 0;
            while x0 + 8 <= w {
                // SAFETY: the CPU has AVX, checked above.
                #[allow(unsafe_code)]
                unsafe {
                    transpose_8x8(
                        rows.map(|r| r[x0..x0 + 8].try_into().expect("8 values")),
                        &mut out[x0 * c + c0..],
                        c,
                    );
                }
                x0 += 8;
            }
            scalar(out, &rows, c, c0, x0..w);
            c0 += 8;
        }
    }
    let rest: Vec<&[f32]> = (c0..c).map(|ci| &src[ci * plane + offset..][..w]).collect();
    scalar(out, &rest, c, c0, 0..w);
}

/// `out[x·c + c0 + i] = rows[i][x]` for `x` in `xs`.
fn scalar(out: &mut [f32], rows: &[&[f32]], c: usize, c0: usize, xs: std::ops::Range<usize>) {
    for (i, row) in rows.iter().enumerate() {
        for x in xs.clone() {
            out[x * c + c0 + i] = row[x];
        }
    }
}

/// `out[j·stride + i] = rows[i][j]` for `i, j < 8`: the classic unpack / shuffle / lane-permute 8×8 transpose.
///
/// # Panics
/// If `out` is shorter than `7·stride + 8`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[allow(unsafe_code)]
fn transpose_8x8(rows: [&[f32; 8]; 8], out: &mut [f32], stride: usize) {
    use std::arch::x86_64::*;
    assert!(out.len() >= 7 * stride + 8, "output block");
    // SAFETY: every row is 8 values (its type), and out holds 8 values at each of 0, stride, …, 7·stride (asserted).
    unsafe {
        let r = rows.map(|row| _mm256_loadu_ps(row.as_ptr()));
        let t = [
            _mm256_unpacklo_ps(r[0], r[1]),
            _mm256_unpackhi_ps(r[0], r[1]),
            _mm256_unpacklo_ps(r[2], r[3]),
            _mm256_unpackhi_ps(r[2], r[3]),
            _mm256_unpacklo_ps(r[4], r[5]),
            _mm256_unpackhi_ps(r[4], r[5]),
            _mm256_unpacklo_ps(r[6], r[7]),
            _mm256_unpackhi_ps(r[6], r[7]),
        ];
        let s = [
            _mm256_shuffle_ps::<0x44>(t[0], t[2]),
            _mm256_shuffle_ps::<0xEE>(t[0], t[2]),
            _mm256_shuffle_ps::<0x44>(t[1], t[3]),
            _mm256_shuffle_ps::<0xEE>(t[1], t[3]),
            _mm256_shuffle_ps::<0x44>(t[4], t[6]),
            _mm256_shuffle_ps::<0xEE>(t[4], t[6]),
            _mm256_shuffle_ps::<0x44>(t[5], t[7]),
            _mm256_shuffle_ps::<0xEE>(t[5], t[7]),
        ];
        let columns = [
            _mm256_permute2f128_ps::<0x20>(s[0], s[4]),
            _mm256_permute2f128_ps::<0x20>(s[1], s[5]),
            _mm256_permute2f128_ps::<0x20>(s[2], s[6]),
            _mm256_permute2f128_ps::<0x20>(s[3], s[7]),
            _mm256_permute2f128_ps::<0x31>(s[0], s[4]),
            _mm256_permute2f128_ps::<0x31>(s[1], s[5]),
            _mm256_permute2f128_ps::<0x31>(s[2], s[6]),
            _mm256_permute2f128_ps::<0x31>(s[3], s[7]),
        ];
        for (j, column) in columns.into_iter().enumerate() {
            _mm256_storeu_ps(out.as_mut_ptr().add(j * stride), column);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interleaving_matches_the_definition_for_any_channel_and_pixel_count() {
        // Channel counts below, at and past the 8-block, pixel counts with and without a remainder, and a row
        // offset inside planes with a gap between them.
        for c in [1, 3, 8, 9, 16, 17, 64] {
            for w in [1, 7, 8, 13, 16, 642] {
                let (plane, offset) = (3 * w + 5, w + 2);
                let src: Vec<f32> = (0..c * plane).map(|i| i as f32 * 0.5 - 7.0).collect();
                let mut out = vec![f32::NAN; w * c + 3];
                interleave_channels(&mut out, &src, c, w, plane, offset);
                for x in 0..w {
                    for ci in 0..c {
                        assert_eq!(
                            out[x * c + ci],
                            src[ci * plane + offset + x],
                            "c {c}, w {w}, pixel {x}, channel {ci}"
                        );
                    }
                }
                assert!(out[w * c..].iter().all(|v| v.is_nan()), "wrote past w·c at c {c}, w {w}");
            }
        }
    }
}
