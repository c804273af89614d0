//! Element-wise exp, sigmoid, tanh and GELU written so the compiler vectorises them (no libm call per element):
//! the host kernels' softmax ([`crate::attention`]), activations ([`crate::activation`]) and ConvGRU gates
//! ([`crate::gru`]). flex and libm evaluate these one scalar call at a time (`perf`: `expf`, `tanhf`, `erff`
//! together 6–11 % of an inference).

/// Defines `fn name(args) -> ret { body }` that runs `body` compiled for AVX2 where the CPU has it (checked at run
/// time, like gemm's kernels), so its loops vectorise 8 lanes wide instead of x86-64's baseline 4 (SSE2). Same
/// operations in the same order (no FMA contraction), so both versions give bit-identical results; anything the
/// body calls must be `#[inline(always)]` to be compiled into the AVX2 version.
macro_rules! wide_simd {
    ($(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn body($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                fn avx2($($arg: $ty),*) $(-> $ret)? {
                    body($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU has AVX2, checked just above.
                    #[allow(unsafe_code)]
                    return unsafe { avx2($($arg),*) };
                }
            }
            body($($arg),*)
        }
    };
}
pub(crate) use wide_simd;

wide_simd! {
/// `e^x` in place, written so the compiler vectorises it: 2^n·e^r with n = round(x·log₂e) and a degree-6
/// polynomial for e^r on |r| ≤ ln2/2 (Cephes `expf`: ≤ 2 ulp); e^x = 0 below −87.3, ∞ above 88.7. Only the
/// tests call it (the kernels call [`exp_approx`] inside their own loops); it checks that the AVX2 build of a
/// slice loop gives the baseline's bits.
#[cfg(test)]
pub fn exp_in_place(xs: &mut [f32]) {
    for x in xs.iter_mut() {
        *x = exp_approx(*x);
    }
}
}

/// `e^x` of one value by the same steps as [`exp_in_place`] (≤ 2 ulp; 0 below −87.3, ∞ above 88.7).
#[inline(always)]
pub fn exp_approx(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // 1.5·2²³: adding and subtracting it rounds to the nearest integer without a branch.
    const ROUND: f32 = 12_582_912.0;
    let clamped = x.clamp(-87.0, 88.0);
    let n = (clamped * LOG2E + ROUND) - ROUND;
    let r = clamped - n * LN2_HI - n * LN2_LO;
    let poly = ((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r + 1.666_666_5e-1)
        * r
        + 0.5;
    let er = r * r * poly + r + 1.0;
    let scale = f32::from_bits(((n as i32 + 127) as u32) << 23);
    let y = er * scale;
    if x < -87.3 {
        0.0
    } else if x > 88.7 {
        f32::INFINITY
    } else {
        y
    }
}

wide_simd! {
/// GELU with the exact (erf) form, `x·½(1 + erf(x/√2))`, in place; erf by Abramowitz & Stegun 7.1.26 (absolute
/// error ≤ 1.5·10⁻⁷) with the vectorised exponential.
pub fn gelu_in_place(xs: &mut [f32]) {
    for x in xs.iter_mut() {
        let z = *x * std::f32::consts::FRAC_1_SQRT_2;
        let a = z.abs();
        let t = 1.0 / (1.0 + 0.327_591_1 * a);
        let poly = ((((1.061_405_4 * t - 1.453_152_1) * t + 1.421_413_7) * t - 0.284_496_74) * t + 0.254_829_6) * t;
        let erf_abs = 1.0 - poly * exp_approx(-a * a);
        let erf = if z < 0.0 { -erf_abs } else { erf_abs };
        *x *= 0.5 * (1.0 + erf);
    }
}
}

/// σ(x) = 1 / (1 + e^−x) with [`exp_approx`].
#[inline(always)]
pub fn sigmoid_approx(x: f32) -> f32 {
    1.0 / (1.0 + exp_approx(-x))
}

/// tanh(x) = 1 − 2 / (e^{2x} + 1) with [`exp_approx`] (absolute error ~10⁻⁷; ±1 in the limits).
#[inline(always)]
pub fn tanh_approx(x: f32) -> f32 {
    1.0 - 2.0 / (exp_approx(2.0 * x) + 1.0)
}

wide_simd! {
/// x·σ(x) (SiLU, Swish) in place.
pub fn silu_in_place(xs: &mut [f32]) {
    for x in xs.iter_mut() {
        *x *= sigmoid_approx(*x);
    }
}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_exponential_is_within_two_ulp_and_saturates() {
        let mut worst = 0.0f64;
        for i in 0..200_000 {
            let x = -87.0 + 175.0 * i as f32 / 200_000.0;
            let (got, want) = (exp_approx(x) as f64, (x as f64).exp());
            worst = worst.max(((got - want) / want).abs());
        }
        assert!(worst < 2.5e-7, "relative error {worst:e}");
        assert_eq!(exp_approx(-100.0), 0.0);
        assert_eq!(exp_approx(0.0), 1.0);
        assert!(exp_approx(100.0).is_infinite());
    }

    #[test]
    fn the_wide_builds_give_the_baseline_bits() {
        // Where the CPU has AVX2 the slice functions run their AVX2 build; the scalar functions called here are
        // compiled for the x86-64 baseline: same operations, same order, so the same bits.
        let xs: Vec<f32> = (0..10_007).map(|i| -30.0 + i as f32 * 0.006).collect();
        let (mut e, mut s) = (xs.clone(), xs.clone());
        exp_in_place(&mut e);
        silu_in_place(&mut s);
        for (i, &x) in xs.iter().enumerate() {
            assert_eq!(e[i].to_bits(), exp_approx(x).to_bits(), "exp({x})");
            assert_eq!(s[i].to_bits(), (x * sigmoid_approx(x)).to_bits(), "silu({x})");
        }
    }

    #[test]
    fn gelu_matches_the_erf_form() {
        let mut xs: Vec<f32> = (0..4001).map(|i| -10.0 + i as f32 * 0.005).collect();
        let want: Vec<f64> =
            xs.iter().map(|&x| 0.5 * x as f64 * (1.0 + libm::erf(x as f64 / std::f64::consts::SQRT_2))).collect();
        gelu_in_place(&mut xs);
        for (g, w) in xs.iter().zip(&want) {
            assert!((*g as f64 - w).abs() < 2e-6 * (1.0 + w.abs()), "{g} vs {w}");
        }
    }

    #[test]
    fn sigmoid_tanh_and_silu_match_float64() {
        let xs: Vec<f32> = (0..8001).map(|i| -20.0 + i as f32 * 0.005).collect();
        let mut silu = xs.clone();
        silu_in_place(&mut silu);
        for (&x, s) in xs.iter().zip(&silu) {
            let xd = x as f64;
            let sig = 1.0 / (1.0 + (-xd).exp());
            assert!((sigmoid_approx(x) as f64 - sig).abs() < 2e-7, "sigmoid({x})");
            assert!((tanh_approx(x) as f64 - xd.tanh()).abs() < 3e-7, "tanh({x}): {}", tanh_approx(x));
            assert!((*s as f64 - xd * sig).abs() < 2e-6 * (1.0 + xd.abs()), "silu({x})");
        }
        assert_eq!((tanh_approx(100.0), tanh_approx(-100.0)), (1.0, -1.0));
    }
}
