//! The original tool's float32 arithmetic, rounding step for rounding step.
//!
//! SemanticKITTI's voxelizer does its geometry with Eigen 3.4 `Matrix4f` / `Vector4f` built
//! with SSE (the x86-64 default, no FMA). A voxel index is `floor` of a float, so one ulp
//! anywhere in a pose can move a point into the neighbouring voxel: every product, inverse
//! and norm here performs the same IEEE operations, in the same order, as that build:
//!
//! - a 4x4 product (and a matrix times a 4-vector) sums each entry left to right,
//!   `((a0 b0 + a1 b1) + a2 b2) + a3 b3`, one rounding per multiply and per add (Eigen's
//!   lazy product, vectorised along columns);
//! - the 4x4 inverse is Eigen's SSE block-wise adjugate (`InverseSize4.h`): 2x2 blocks, their
//!   adjugate products and determinants, one reciprocal of the determinant, sign flips;
//! - the norm of a 3-vector is `sqrt(x x + (y y + z z))` (Eigen's unrolled reduction halves
//!   3 terms as 1 + 2).
//!
//! Matrices are column-major `[f32; 16]` (entry (r, c) at `c * 4 + r`), as in Eigen.

/// A 4x4 float matrix, column-major.
pub(crate) type Mat4 = [f32; 16];

/// Four float lanes (one SSE register).
type Lanes = [f32; 4];

/// The identity.
pub(crate) const IDENTITY: Mat4 = [
    1.0, 0.0, 0.0, 0.0, //
    0.0, 1.0, 0.0, 0.0, //
    0.0, 0.0, 1.0, 0.0, //
    0.0, 0.0, 0.0, 1.0,
];

/// The 4x4 matrix of a 3x4 row-major row (`poses.txt`, `calib.txt`), bottom row `0 0 0 1`.
pub(crate) fn from_row_major_3x4(v: &[f32; 12]) -> Mat4 {
    let mut m = IDENTITY;
    for r in 0..3 {
        for c in 0..4 {
            m[c * 4 + r] = v[r * 4 + c];
        }
    }
    m
}

/// `a * b`.
pub(crate) fn mul(a: &Mat4, b: &Mat4) -> Mat4 {
    let mut out = [0.0f32; 16];
    for c in 0..4 {
        for r in 0..4 {
            let mut s = a[r] * b[c * 4];
            for k in 1..4 {
                s += a[k * 4 + r] * b[c * 4 + k];
            }
            out[c * 4 + r] = s;
        }
    }
    out
}

/// `m * (x, y, z, 1)`: the first three coordinates.
#[inline(always)]
pub(crate) fn transform_point(m: &Mat4, p: [f32; 3]) -> [f32; 3] {
    std::array::from_fn(|r| ((m[r] * p[0] + m[4 + r] * p[1]) + m[8 + r] * p[2]) + m[12 + r])
}

/// The translation column of `m`.
pub(crate) fn translation(m: &Mat4) -> [f32; 3] {
    [m[12], m[13], m[14]]
}

/// Euclidean norm of a 3-vector, summed as Eigen does.
#[inline(always)]
pub(crate) fn norm3(v: [f32; 3]) -> f32 {
    squared_norm3(v).sqrt()
}

/// Squared norm of a 3-vector, summed as Eigen does: `x x + (y y + z z)`.
#[inline(always)]
fn squared_norm3(v: [f32; 3]) -> f32 {
    v[0] * v[0] + (v[1] * v[1] + v[2] * v[2])
}

// Lane helpers with the semantics of the SSE instructions they stand for.

fn lmul(a: Lanes, b: Lanes) -> Lanes {
    std::array::from_fn(|i| a[i] * b[i])
}
fn ladd(a: Lanes, b: Lanes) -> Lanes {
    std::array::from_fn(|i| a[i] + b[i])
}
fn lsub(a: Lanes, b: Lanes) -> Lanes {
    std::array::from_fn(|i| a[i] - b[i])
}
/// `shufps`: two lanes of `a`, then two of `b`.
fn shuffle(a: Lanes, b: Lanes, p: usize, q: usize, r: usize, s: usize) -> Lanes {
    [a[p], a[q], b[r], b[s]]
}
/// `movlhps`: the low halves of `a` and `b`.
fn low_halves(a: Lanes, b: Lanes) -> Lanes {
    [a[0], a[1], b[0], b[1]]
}
/// `movhlps a, b`: the high half of `b`, then the high half of `a`.
fn high_halves(a: Lanes, b: Lanes) -> Lanes {
    [b[2], b[3], a[2], a[3]]
}
fn splat(a: Lanes, p: usize) -> Lanes {
    [a[p]; 4]
}

/// The inverse of `m`, as Eigen 3.4's SSE `Matrix4f::inverse()` rounds it. Not checked for
/// singularity (neither is the original); callers check the determinant of their inputs.
pub(crate) fn inverse(m: &Mat4) -> Mat4 {
    let col = |c: usize| -> Lanes { [m[c * 4], m[c * 4 + 1], m[c * 4 + 2], m[c * 4 + 3]] };
    let (l1, l2, l3, l4) = (col(0), col(1), col(2), col(3));
    // The four 2x2 blocks, each as lanes (m_rc, m_(r+1)c, m_r(c+1), m_(r+1)(c+1)).
    let a = low_halves(l1, l2);
    let b = high_halves(l2, l1);
    let c = low_halves(l3, l4);
    let d = high_halves(l4, l3);

    // Adjugate products of blocks.
    let ab = lsub(
        lmul(shuffle(a, a, 3, 3, 0, 0), b),
        lmul(shuffle(a, a, 1, 1, 2, 2), shuffle(b, b, 2, 3, 0, 1)),
    );
    let dc = lsub(
        lmul(shuffle(d, d, 3, 3, 0, 0), c),
        lmul(shuffle(d, d, 1, 1, 2, 2), shuffle(c, c, 2, 3, 0, 1)),
    );
    // Block determinants (in lane 0).
    let det2 = |x: Lanes| {
        let p = lmul(shuffle(x, x, 3, 3, 1, 1), x);
        lsub(p, high_halves(p, p))
    };
    let (da, db, dc_det, dd) = (det2(a), det2(b), det2(c), det2(d));

    let mut t = lmul(shuffle(dc, dc, 0, 2, 1, 3), ab);
    t = ladd(t, high_halves(t, t));
    t = ladd(t, shuffle(t, t, 1, 0, 0, 0));
    let d1 = lmul(da, dd);
    let d2 = lmul(db, dc_det);
    let det = splat(lsub(ladd(d1, d2), t), 0);
    let rd = lanes_div([1.0; 4], det);

    let mut id = lmul(shuffle(c, c, 0, 0, 2, 2), low_halves(ab, ab));
    id = ladd(id, lmul(shuffle(c, c, 1, 1, 3, 3), high_halves(ab, ab)));
    id = lsub(lmul(d, splat(da, 0)), id);

    let mut ia = lmul(shuffle(b, b, 0, 0, 2, 2), low_halves(dc, dc));
    ia = ladd(ia, lmul(shuffle(b, b, 1, 1, 3, 3), high_halves(dc, dc)));
    ia = lsub(lmul(a, splat(dd, 0)), ia);

    let mut ib = lmul(d, shuffle(ab, ab, 3, 0, 3, 0));
    ib = lsub(ib, lmul(shuffle(d, d, 1, 0, 3, 2), shuffle(ab, ab, 2, 1, 2, 1)));
    ib = lsub(lmul(c, splat(db, 0)), ib);

    let mut ic = lmul(a, shuffle(dc, dc, 3, 0, 3, 0));
    ic = lsub(ic, lmul(shuffle(a, a, 1, 0, 3, 2), shuffle(dc, dc, 2, 1, 2, 1)));
    ic = lsub(lmul(b, splat(dc_det, 0)), ic);

    // Signs + - - + (a sign-bit flip, exact).
    let rd = [rd[0], -rd[1], -rd[2], rd[3]];
    let (ia, ib, ic, id) = (lmul(ia, rd), lmul(ib, rd), lmul(ic, rd), lmul(id, rd));

    let cols = [
        shuffle(ia, ib, 3, 1, 3, 1),
        shuffle(ia, ib, 2, 0, 2, 0),
        shuffle(ic, id, 3, 1, 3, 1),
        shuffle(ic, id, 2, 0, 2, 0),
    ];
    let mut out = [0.0f32; 16];
    for (c, lanes) in cols.iter().enumerate() {
        out[c * 4..c * 4 + 4].copy_from_slice(lanes);
    }
    out
}

fn lanes_div(a: Lanes, b: Lanes) -> Lanes {
    std::array::from_fn(|i| a[i] / b[i])
}

/// `static_cast<int32_t>(x)` as x86-64 compiles it (`cvttss2si`): truncation towards zero,
/// and `i32::MIN` for NaN and for values out of range (where Rust's `as` would saturate).
#[inline(always)]
pub(crate) fn trunc_to_i32(x: f32) -> i32 {
    if (-2147483648.0..2147483648.0).contains(&x) {
        x as i32
    } else {
        i32::MIN
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_inverts() {
        // A rigid transform like a lidar pose, and a general well-conditioned matrix.
        let (s, c) = (0.3f32.sin(), 0.3f32.cos());
        let rigid = from_row_major_3x4(&[c, -s, 0.0, 12.5, s, c, 0.0, -3.25, 0.0, 0.0, 1.0, 0.75]);
        let general = from_row_major_3x4(&[2.0, 0.5, -1.0, 3.0, 0.25, 3.0, 0.5, -2.0, -0.5, 1.0, 4.0, 1.0]);
        for m in [rigid, general, IDENTITY] {
            let p = mul(&m, &inverse(&m));
            for r in 0..4 {
                for c in 0..4 {
                    let want = if r == c { 1.0 } else { 0.0 };
                    assert!((p[c * 4 + r] - want).abs() < 1e-5, "{r},{c}: {}", p[c * 4 + r]);
                }
            }
        }
        // The identity inverts exactly, a pure translation too.
        assert_eq!(inverse(&IDENTITY), IDENTITY);
        let t = from_row_major_3x4(&[1.0, 0.0, 0.0, 4.0, 0.0, 1.0, 0.0, -8.0, 0.0, 0.0, 1.0, 0.5]);
        assert_eq!(
            translation(&inverse(&t)),
            [-4.0, 8.0, -0.5],
            "translation inverts exactly"
        );
    }

    #[test]
    fn sums_in_eigen_order() {
        // Left to right, 1e8 - 1e8 cancels first and the translation 1 survives; summed in
        // halves, 1 is lost in -1e8 + 1.
        let m = from_row_major_3x4(&[1.0, 1.0, 1.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        assert_eq!(transform_point(&m, [1e8, 0.0, -1e8])[0], 1.0);
        // y^2 + z^2 first: two half-ulps of 1 add up to one ulp instead of rounding away.
        let h = 2.0f32.powi(-12);
        assert_eq!(squared_norm3([1.0, h, h]), 1.0 + 2.0f32.powi(-23));
        assert_eq!(norm3([3.0, 4.0, 0.0]), 5.0);
    }

    #[test]
    fn truncation_like_cvttss2si() {
        assert_eq!(trunc_to_i32(-0.5), 0);
        assert_eq!(trunc_to_i32(-1.5), -1);
        assert_eq!(trunc_to_i32(255.9), 255);
        assert_eq!(trunc_to_i32(f32::NAN), i32::MIN);
        assert_eq!(trunc_to_i32(3e9), i32::MIN);
        assert_eq!(trunc_to_i32(-3e9), i32::MIN);
    }
}
