//! The one call into `gemm`'s pointer-and-strides API, with its bounds checked: every GEMM of the host kernels
//! (the pixel-major convolution lowering and its backward pass, the attention).

/// One operand of [`gemm_strided`]: `(buffer, offset, row stride, column stride)`.
pub(crate) type Operand<'a> = (&'a [f32], usize, usize, usize);

/// `dst[i·rs + j·cs] (+)= Σ_l lhs[i, l]·rhs[l, j]` for `[m, n, k]` (accumulated into `dst` where `accumulate`,
/// overwritten otherwise), every operand addressed through its strides: the one checked entry to `gemm::gemm`
/// (a pointer-and-strides API) for the host kernels.
#[allow(unsafe_code)]
pub(crate) fn gemm_strided(
    dst: &mut [f32],
    [m, n, k]: [usize; 3],
    (dst_rs, dst_cs): (usize, usize),
    (lhs, lhs_at, lhs_rs, lhs_cs): Operand<'_>,
    (rhs, rhs_at, rhs_rs, rhs_cs): Operand<'_>,
    accumulate: bool,
    parallelism: gemm::Parallelism,
) {
    let last = |at: usize, rs: usize, cs: usize, rows: usize, cols: usize| at + (rows - 1) * rs + (cols - 1) * cs;
    if m == 0 || n == 0 {
        return;
    }
    assert!(last(0, dst_rs, dst_cs, m, n) < dst.len(), "output bounds");
    assert!(k == 0 || last(lhs_at, lhs_rs, lhs_cs, m, k) < lhs.len(), "left operand bounds");
    assert!(k == 0 || last(rhs_at, rhs_rs, rhs_cs, k, n) < rhs.len(), "right operand bounds");
    // SAFETY: the asserts keep every access in bounds (the largest index of each operand is checked, strides are
    // non-negative). `dst` is a distinct mutable borrow, so it aliases neither operand; unless `accumulate`,
    // `read_dst = false`, so `dst` need not be initialised.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            dst_cs as isize,
            dst_rs as isize,
            accumulate,
            lhs.as_ptr().add(lhs_at),
            lhs_cs as isize,
            lhs_rs as isize,
            rhs.as_ptr().add(rhs_at),
            rhs_cs as isize,
            rhs_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}
