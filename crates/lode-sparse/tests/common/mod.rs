//! Shared helpers of the integration tests: random sparse tensors and a dense brute-force
//! convolution that does not use any of the crate's maps or hashing.

#![allow(dead_code)]

use std::collections::BTreeSet;

use lode_sparse::{Coord, CoordSet};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// A random set at stride `stride` in `batches` batches: each cell of a `cells^3` box starting
/// at `-cells / 2` (so negative coordinates occur) is occupied with probability `p`.
pub fn random_set(rng: &mut ChaCha8Rng, batches: i32, cells: i32, p: f64, stride: i32) -> CoordSet {
    let mut v = Vec::new();
    for b in 0..batches {
        for x in 0..cells {
            for y in 0..cells {
                for z in 0..cells {
                    if rng.random_bool(p) {
                        let lo = -cells / 2;
                        v.push([b, (lo + x) * stride, (lo + y) * stride, (lo + z) * stride]);
                    }
                }
            }
        }
    }
    CoordSet::new(&v, stride).unwrap()
}

pub fn random_vec(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

/// Row lookup through a dense array over the bounding box of the coordinates (margin 8).
pub struct Dense {
    lo: [i32; 4],
    dims: [usize; 4],
    rows: Vec<i64>,
}

impl Dense {
    pub fn new(coords: &[Coord]) -> Self {
        let mut lo = [i32::MAX; 4];
        let mut hi = [i32::MIN; 4];
        for c in coords {
            for a in 0..4 {
                lo[a] = lo[a].min(c[a]);
                hi[a] = hi[a].max(c[a]);
            }
        }
        if coords.is_empty() {
            lo = [0; 4];
            hi = [0; 4];
        }
        let m = 8;
        for a in 1..4 {
            lo[a] -= m;
            hi[a] += m;
        }
        let dims = [0, 1, 2, 3].map(|a| (hi[a] - lo[a] + 1) as usize);
        let mut rows = vec![-1i64; dims.iter().product()];
        let mut d = Self {
            lo,
            dims,
            rows: Vec::new(),
        };
        for (i, &c) in coords.iter().enumerate() {
            rows[d.cell(c).unwrap()] = i as i64;
        }
        d.rows = rows;
        d
    }

    fn cell(&self, c: Coord) -> Option<usize> {
        let mut idx = 0usize;
        for a in 0..4 {
            let v = c[a] - self.lo[a];
            if v < 0 || v as usize >= self.dims[a] {
                return None;
            }
            idx = idx * self.dims[a] + v as usize;
        }
        Some(idx)
    }

    pub fn get(&self, c: Coord) -> Option<usize> {
        let r = self.rows[self.cell(c)?];
        (r >= 0).then_some(r as usize)
    }
}

/// The spatial displacement from output to input of each kernel offset: a convolution reads
/// input `out + delta_k`.
pub fn deltas(offsets: &[[i32; 3]], scale: i32) -> Vec<[i32; 3]> {
    offsets
        .iter()
        .map(|d| [d[0] * scale, d[1] * scale, d[2] * scale])
        .collect()
}

fn shift(c: Coord, d: [i32; 3]) -> Coord {
    [c[0], c[1] + d[0], c[2] + d[1], c[3] + d[2]]
}

/// Dense brute-force convolution in f64: `out[o] = sum_k W_k^T x(out_o + delta_k)`.
pub fn ref_forward(
    incoords: &[Coord],
    x: &[f32],
    outcoords: &[Coord],
    deltas: &[[i32; 3]],
    w: &[f32],
    cin: usize,
    cout: usize,
) -> Vec<f64> {
    let dense = Dense::new(incoords);
    let mut out = vec![0.0f64; outcoords.len() * cout];
    for (o, &u) in outcoords.iter().enumerate() {
        for (k, &d) in deltas.iter().enumerate() {
            if let Some(i) = dense.get(shift(u, d)) {
                for ci in 0..cin {
                    for co in 0..cout {
                        out[o * cout + co] += x[i * cin + ci] as f64 * w[(k * cin + ci) * cout + co] as f64;
                    }
                }
            }
        }
    }
    out
}

/// Dense brute-force gradients of [`ref_forward`]: `(grad_x, grad_w)`.
pub fn ref_backward(
    incoords: &[Coord],
    x: &[f32],
    outcoords: &[Coord],
    deltas: &[[i32; 3]],
    w: &[f32],
    gout: &[f32],
    cin: usize,
    cout: usize,
) -> (Vec<f64>, Vec<f64>) {
    let dense = Dense::new(incoords);
    let mut gx = vec![0.0f64; incoords.len() * cin];
    let mut gw = vec![0.0f64; w.len()];
    for (o, &u) in outcoords.iter().enumerate() {
        for (k, &d) in deltas.iter().enumerate() {
            if let Some(i) = dense.get(shift(u, d)) {
                for ci in 0..cin {
                    for co in 0..cout {
                        let g = gout[o * cout + co] as f64;
                        gx[i * cin + ci] += g * w[(k * cin + ci) * cout + co] as f64;
                        gw[(k * cin + ci) * cout + co] += g * x[i * cin + ci] as f64;
                    }
                }
            }
        }
    }
    (gx, gw)
}

/// Asserts `|a - b| <= tol * (1 + |b|)` elementwise.
pub fn assert_close(what: &str, a: &[f32], b: &[f64], tol: f64) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (j, (&x, &y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x as f64 - y).abs() <= tol * (1.0 + y.abs()),
            "{what}: element {j}: got {x}, expected {y}"
        );
    }
}

pub fn floor_to(c: Coord, s: i32) -> Coord {
    [
        c[0],
        c[1].div_euclid(s) * s,
        c[2].div_euclid(s) * s,
        c[3].div_euclid(s) * s,
    ]
}

pub fn sorted(set: BTreeSet<Coord>) -> Vec<Coord> {
    set.into_iter().collect()
}
