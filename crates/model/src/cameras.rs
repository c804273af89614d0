//! The batch's cameras, read once per forward pass and turned into the small matrices the warping and the
//! frustoconical encoding need at each stage (DESIGN.md "Conventions"; paper §III).
//!
//! Cameras are tiny (`[B, V, 3, 3]`, `[B, V, 4, 4]`), so they are read to the host and composed in f64:
//! inverting P_ref there is exact to double precision and keeps a 4×4 inverse out of the tensor graph
//! (no gradient flows into cameras).

use burn::tensor::{Device, Tensor, TensorData};
use kernels::readback::{Readback, read_f32_together};

use crate::error::ModelError;

type Mat3 = [[f64; 3]; 3];
type Mat4 = [[f64; 4]; 4];

/// Intrinsics (at the input resolution) and world→camera extrinsics of every view of a batch.
#[derive(Clone, Debug)]
pub struct BatchCameras {
    batch: usize,
    views: usize,
    /// K per (b, v), row-major, index b·V + v.
    intrinsics: Vec<Mat3>,
    /// E per (b, v), index b·V + v.
    extrinsics: Vec<Mat4>,
}

impl BatchCameras {
    /// Reads `intrinsics [B, V, 3, 3]` and `extrinsics [B, V, 4, 4]`, refusing non-finite or singular matrices.
    pub fn from_tensors(intrinsics: &Tensor<4>, extrinsics: &Tensor<4>) -> Result<Self, ModelError> {
        let [b, v, r, c] = intrinsics.dims();
        if (r, c) != (3, 3) {
            return Err(ModelError::Shape {
                field: "CascadeInput.intrinsics",
                got: intrinsics.dims().to_vec(),
                expected: "[B, V, 3, 3]".into(),
            });
        }
        if extrinsics.dims() != [b, v, 4, 4] {
            return Err(ModelError::Shape {
                field: "CascadeInput.extrinsics",
                got: extrinsics.dims().to_vec(),
                expected: format!("[{b}, {v}, 4, 4]"),
            });
        }
        // Cameras may arrive as f64 on some backends: read as f32.
        let [k, e] = read_f32_together(
            [intrinsics.clone().reshape([b * v * 9]), extrinsics.clone().reshape([b * v * 16])],
            Readback::Cameras,
        );
        let mut cams = Self { batch: b, views: v, intrinsics: Vec::new(), extrinsics: Vec::new() };
        for i in 0..b * v {
            let (bi, vi) = (i / v, i % v);
            let km: Mat3 = std::array::from_fn(|r| std::array::from_fn(|c| k[i * 9 + r * 3 + c] as f64));
            let em: Mat4 = std::array::from_fn(|r| std::array::from_fn(|c| e[i * 16 + r * 4 + c] as f64));
            let bad = |field, reason| ModelError::Camera { field, batch: bi, view: vi, reason };
            if !km.iter().flatten().all(|x| x.is_finite()) {
                return Err(bad("CascadeInput.intrinsics", "non-finite value"));
            }
            if !em.iter().flatten().all(|x| x.is_finite()) {
                return Err(bad("CascadeInput.extrinsics", "non-finite value"));
            }
            if det3(&km).abs() < 1e-12 {
                return Err(bad("CascadeInput.intrinsics", "K is singular"));
            }
            if invert4(&em).is_none() {
                return Err(bad("CascadeInput.extrinsics", "E is singular"));
            }
            cams.intrinsics.push(km);
            cams.extrinsics.push(em);
        }
        Ok(cams)
    }

    /// Number of batch items B.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Number of views V (reference included).
    pub fn views(&self) -> usize {
        self.views
    }

    /// K of view `v` of item `b` for an image resized by `scale` (first two rows scaled, DESIGN.md "Conventions").
    pub fn scaled_intrinsics(&self, b: usize, v: usize, scale: f64) -> Mat3 {
        let mut k = self.intrinsics[b * self.views + v];
        for row in k.iter_mut().take(2) {
            for x in row.iter_mut() {
                *x *= scale;
            }
        }
        k
    }

    /// `[B·V, 3, 3]`: K⁻¹ of every view at `scale` (item-major), for the rays of the positional encoding.
    pub fn inverse_intrinsics(&self, scale: f64, device: &Device) -> Tensor<3> {
        let mut data = Vec::with_capacity(self.batch * self.views * 9);
        for b in 0..self.batch {
            for v in 0..self.views {
                let k = self.scaled_intrinsics(b, v, scale);
                let inv = invert3(&k).expect("K was checked to be invertible");
                data.extend(inv.iter().flatten().map(|x| *x as f32));
            }
        }
        Tensor::from_data(TensorData::new(data, [self.batch * self.views, 3, 3]), device)
    }

    /// The reference→source maps at `scale`: one `[B, 3, 4]` tensor per source view s = 1..V−1,
    /// the top rows of P_s·P_ref⁻¹ with P = [K 0; 0 1]·E (paper §III). A reference pixel (u, v) at depth d lands at
    /// `M[:, :3]·(u, v, 1)ᵀ·d + M[:, 3]` in homogeneous source pixels.
    pub fn warp_matrices(&self, scale: f64, device: &Device) -> Vec<Tensor<3>> {
        (1..self.views)
            .map(|s| {
                let mut data = Vec::with_capacity(self.batch * 12);
                for b in 0..self.batch {
                    let m = self.reference_to_source(b, s, scale);
                    data.extend(m.iter().take(3).flatten().map(|x| *x as f32));
                }
                Tensor::from_data(TensorData::new(data, [self.batch, 3, 4]), device)
            })
            .collect()
    }

    /// P_src·P_ref⁻¹ (4×4) of item `b`, source view `src`, at `scale`.
    pub fn reference_to_source(&self, b: usize, src: usize, scale: f64) -> Mat4 {
        let p_ref = self.projection(b, 0, scale);
        let p_src = self.projection(b, src, scale);
        let inv = invert4(&p_ref).expect("K and E were checked to be invertible");
        mul4(&p_src, &inv)
    }

    fn projection(&self, b: usize, v: usize, scale: f64) -> Mat4 {
        let k = self.scaled_intrinsics(b, v, scale);
        let mut k4 = identity4();
        for r in 0..3 {
            k4[r][..3].copy_from_slice(&k[r]);
        }
        mul4(&k4, &self.extrinsics[b * self.views + v])
    }
}

fn identity4() -> Mat4 {
    std::array::from_fn(|r| std::array::from_fn(|c| if r == c { 1.0 } else { 0.0 }))
}

fn mul4(a: &Mat4, b: &Mat4) -> Mat4 {
    std::array::from_fn(|r| std::array::from_fn(|c| (0..4).map(|k| a[r][k] * b[k][c]).sum()))
}

fn det3(m: &Mat3) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

/// Inverse of a 3×3 matrix by the adjugate; `None` when singular.
pub(crate) fn invert3(m: &Mat3) -> Option<Mat3> {
    let d = det3(m);
    if d.abs() < 1e-300 {
        return None;
    }
    let c = |r0: usize, r1: usize, c0: usize, c1: usize| m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0];
    let adj = [
        [c(1, 2, 1, 2), -c(0, 2, 1, 2), c(0, 1, 1, 2)],
        [-c(1, 2, 0, 2), c(0, 2, 0, 2), -c(0, 1, 0, 2)],
        [c(1, 2, 0, 1), -c(0, 2, 0, 1), c(0, 1, 0, 1)],
    ];
    Some(std::array::from_fn(|r| std::array::from_fn(|k| adj[r][k] / d)))
}

/// Inverse of a 4×4 matrix by Gauss–Jordan elimination with partial pivoting; `None` when singular.
pub(crate) fn invert4(m: &Mat4) -> Option<Mat4> {
    let mut a = *m;
    let mut inv = identity4();
    let scale = m.iter().flatten().fold(0f64, |s, x| s.max(x.abs())).max(1e-300);
    for col in 0..4 {
        let pivot = (col..4).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-12 * scale {
            return None;
        }
        a.swap(col, pivot);
        inv.swap(col, pivot);
        let p = a[col][col];
        for k in 0..4 {
            a[col][k] /= p;
            inv[col][k] /= p;
        }
        for r in 0..4 {
            if r != col {
                let f = a[r][col];
                for k in 0..4 {
                    a[r][k] -= f * a[col][k];
                    inv[r][k] -= f * inv[col][k];
                }
            }
        }
    }
    Some(inv)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverses_are_inverses() {
        let m: Mat4 = [[0.0, 2.0, 0.0, 1.0], [1.0, 0.0, 0.0, -3.0], [0.0, 0.0, 4.0, 2.0], [0.0, 0.0, 0.0, 1.0]];
        let p = mul4(&m, &invert4(&m).unwrap());
        for r in 0..4 {
            for c in 0..4 {
                assert!((p[r][c] - if r == c { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        let k: Mat3 = [[500.0, 1.0, 320.0], [0.0, 480.0, 256.0], [0.0, 0.0, 1.0]];
        let ki = invert3(&k).unwrap();
        let p: Mat3 = std::array::from_fn(|r| std::array::from_fn(|c| (0..3).map(|j| k[r][j] * ki[j][c]).sum()));
        for r in 0..3 {
            for c in 0..3 {
                assert!((p[r][c] - if r == c { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        assert!(invert4(&[[1.0; 4]; 4]).is_none());
    }

    #[test]
    fn singular_intrinsics_are_refused_naming_the_field() {
        let device = crate::test_support::ndarray();
        let k = Tensor::<4>::zeros([1, 2, 3, 3], &device);
        let e = Tensor::<2>::eye(4, &device).reshape([1, 1, 4, 4]).repeat_dim(1, 2);
        let err = BatchCameras::from_tensors(&k, &e).unwrap_err();
        assert!(err.to_string().contains("CascadeInput.intrinsics[batch 0, view 0]"), "{err}");
    }

    #[test]
    fn identical_cameras_give_the_identity_map_and_stage_scaling_scales_rows() {
        let device = crate::test_support::ndarray();
        let k = Tensor::<2>::from_floats([[400.0, 0.0, 320.0], [0.0, 410.0, 250.0], [0.0, 0.0, 1.0]], &device);
        let k = k.reshape([1, 1, 3, 3]).repeat_dim(1, 3);
        let e = Tensor::<2>::from_floats(
            [[0.0, -1.0, 0.0, 5.0], [1.0, 0.0, 0.0, 1.0], [0.0, 0.0, 1.0, 300.0], [0.0, 0.0, 0.0, 1.0]],
            &device,
        );
        let e = e.reshape([1, 1, 4, 4]).repeat_dim(1, 3);
        let cams = BatchCameras::from_tensors(&k, &e).unwrap();
        let ks = cams.scaled_intrinsics(0, 1, 0.125);
        assert_eq!(ks[0], [50.0, 0.0, 40.0]);
        assert_eq!(ks[2], [0.0, 0.0, 1.0]);
        let m = cams.warp_matrices(0.25, &device);
        assert_eq!(m.len(), 2);
        let got: Vec<f32> = m[1].to_data().try_to_vec().unwrap();
        let expect = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        for (g, e) in got.iter().zip(expect) {
            assert!((g - e).abs() < 1e-9, "{got:?}");
        }
    }
}
