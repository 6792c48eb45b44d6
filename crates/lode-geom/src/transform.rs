//! Rigid (and general affine) 3D transforms stored as 3x4 row-major matrices in f64.

use std::ops::Mul;

/// An affine transform `p -> R p + t`, stored as a 3x4 row-major matrix `[R | t]` in f64.
///
/// SemanticKITTI's `poses.txt` and `calib.txt` store exactly this layout, one matrix per line.
/// f64 keeps the pose chain of a long sequence (thousands of metres from the origin) exact to
/// well below a voxel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    /// Row-major `[R | t]`: `m[r][c]`, `c == 3` is the translation.
    pub m: [[f64; 4]; 3],
}

impl Default for Transform {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Transform {
    /// The identity transform.
    pub const IDENTITY: Self = Self {
        m: [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]],
    };

    /// Builds a transform from the 12 values of a KITTI line (row-major 3x4).
    pub fn from_row_major(v: [f64; 12]) -> Self {
        let mut m = [[0.0; 4]; 3];
        for (r, row) in m.iter_mut().enumerate() {
            row.copy_from_slice(&v[r * 4..r * 4 + 4]);
        }
        Self { m }
    }

    /// The 12 values in KITTI's row-major order.
    pub fn to_row_major(&self) -> [f64; 12] {
        let mut v = [0.0; 12];
        for r in 0..3 {
            v[r * 4..r * 4 + 4].copy_from_slice(&self.m[r]);
        }
        v
    }

    /// A pure translation.
    pub fn from_translation(t: [f64; 3]) -> Self {
        let mut s = Self::IDENTITY;
        for (r, row) in s.m.iter_mut().enumerate() {
            row[3] = t[r];
        }
        s
    }

    /// A rotation by `yaw` radians about the z axis followed by a translation.
    pub fn from_yaw_translation(yaw: f64, t: [f64; 3]) -> Self {
        let (s, c) = yaw.sin_cos();
        Self {
            m: [[c, -s, 0.0, t[0]], [s, c, 0.0, t[1]], [0.0, 0.0, 1.0, t[2]]],
        }
    }

    /// The translation part `t`.
    pub fn translation(&self) -> [f64; 3] {
        [self.m[0][3], self.m[1][3], self.m[2][3]]
    }

    /// Applies the transform to a point: `R p + t`.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let mut out = [0.0; 3];
        for (r, o) in out.iter_mut().enumerate() {
            let row = &self.m[r];
            *o = row[0] * p[0] + row[1] * p[1] + row[2] * p[2] + row[3];
        }
        out
    }

    /// Applies the linear part only: `R v` (directions, normals of rigid transforms).
    pub fn apply_vector(&self, v: [f64; 3]) -> [f64; 3] {
        let mut out = [0.0; 3];
        for (r, o) in out.iter_mut().enumerate() {
            let row = &self.m[r];
            *o = row[0] * v[0] + row[1] * v[1] + row[2] * v[2];
        }
        out
    }

    /// The inverse of a general affine transform (Gauss-Jordan on the 3x3 part is not needed:
    /// the adjugate formula is exact enough for well-conditioned poses). Returns `None` when
    /// the linear part is singular.
    pub fn try_inverse(&self) -> Option<Self> {
        let a = &self.m;
        let det = a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
            - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
            + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
        if !det.is_finite() || det.abs() < 1e-300 {
            return None;
        }
        let inv_det = 1.0 / det;
        let mut r = [[0.0; 3]; 3];
        r[0][0] = (a[1][1] * a[2][2] - a[1][2] * a[2][1]) * inv_det;
        r[0][1] = (a[0][2] * a[2][1] - a[0][1] * a[2][2]) * inv_det;
        r[0][2] = (a[0][1] * a[1][2] - a[0][2] * a[1][1]) * inv_det;
        r[1][0] = (a[1][2] * a[2][0] - a[1][0] * a[2][2]) * inv_det;
        r[1][1] = (a[0][0] * a[2][2] - a[0][2] * a[2][0]) * inv_det;
        r[1][2] = (a[0][2] * a[1][0] - a[0][0] * a[1][2]) * inv_det;
        r[2][0] = (a[1][0] * a[2][1] - a[1][1] * a[2][0]) * inv_det;
        r[2][1] = (a[0][1] * a[2][0] - a[0][0] * a[2][1]) * inv_det;
        r[2][2] = (a[0][0] * a[1][1] - a[0][1] * a[1][0]) * inv_det;
        let t = [a[0][3], a[1][3], a[2][3]];
        let mut m = [[0.0; 4]; 3];
        for i in 0..3 {
            m[i][..3].copy_from_slice(&r[i]);
            m[i][3] = -(r[i][0] * t[0] + r[i][1] * t[1] + r[i][2] * t[2]);
        }
        Some(Self { m })
    }

    /// The inverse; panics only if the linear part is singular (never for a rigid transform).
    /// Use [`Transform::try_inverse`] for transforms read from files.
    pub fn inverse(&self) -> Self {
        self.try_inverse()
            .expect("Transform::inverse of a singular matrix; use try_inverse for untrusted input")
    }

    /// Whether all 12 entries are finite.
    pub fn is_finite(&self) -> bool {
        self.m.iter().flatten().all(|v| v.is_finite())
    }
}

impl Mul for Transform {
    type Output = Transform;

    /// Composition: `(a * b).apply(p) == a.apply(b.apply(p))`.
    fn mul(self, b: Transform) -> Transform {
        let a = &self.m;
        let mut m = [[0.0; 4]; 3];
        for r in 0..3 {
            for c in 0..4 {
                let mut s = a[r][0] * b.m[0][c] + a[r][1] * b.m[1][c] + a[r][2] * b.m[2][c];
                if c == 3 {
                    s += a[r][3];
                }
                m[r][c] = s;
            }
        }
        Transform { m }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn compose_and_invert() {
        let a = Transform::from_yaw_translation(0.3, [1.0, -2.0, 0.5]);
        let b = Transform::from_yaw_translation(-1.1, [4.0, 0.0, 2.0]);
        let p = [0.7, 1.9, -3.0];
        let ab = (a * b).apply(p);
        let a_b = a.apply(b.apply(p));
        for i in 0..3 {
            assert_relative_eq!(ab[i], a_b[i], epsilon = 1e-12);
        }
        let id = a * a.inverse();
        for r in 0..3 {
            for c in 0..4 {
                assert_relative_eq!(id.m[r][c], Transform::IDENTITY.m[r][c], epsilon = 1e-12);
            }
        }
    }

    #[test]
    fn singular_has_no_inverse() {
        let mut t = Transform::IDENTITY;
        t.m[2][2] = 0.0;
        assert!(t.try_inverse().is_none());
    }

    #[test]
    fn row_major_round_trip() {
        let v: [f64; 12] = std::array::from_fn(|i| i as f64 * 0.5 - 2.0);
        assert_eq!(Transform::from_row_major(v).to_row_major(), v);
    }
}
