//! Every convolution type against a dense brute-force convolution on small random grids:
//! output coordinates, features, input gradients and weight gradients, on both kernel sets.

mod common;

use std::collections::BTreeSet;

use common::*;
use lode_sparse::{
    Backend, ConvGradsMut, ConvOperands, CoordSet, CpuBackend, Isa, KernelMap, kernel_offsets,
};

/// Channel pairs: tiny, odd, not multiples of 16, and one wider than a 64-column block.
const CHANNELS: [(usize, usize); 4] = [(1, 1), (3, 5), (17, 33), (70, 19)];

fn backends() -> [CpuBackend; 3] {
    [
        CpuBackend::with_isa(Isa::Avx512),
        CpuBackend::with_isa(Isa::Avx2),
        CpuBackend::with_isa(Isa::Portable),
    ]
}

/// Runs forward and backward of `map` on random data and compares with the dense reference.
fn check_against_dense(map: &KernelMap, input: &CoordSet, output: &CoordSet, deltas: &[[i32; 3]], seed: u64) {
    let incoords = input.coords();
    let outcoords = output.coords();
    let mut r = rng(seed);
    for (cin, cout) in CHANNELS {
        let k = map.kernel_volume();
        let x = random_vec(&mut r, input.len() * cin);
        let w = random_vec(&mut r, k * cin * cout);
        let gout = random_vec(&mut r, output.len() * cout);
        let want = ref_forward(&incoords, &x, &outcoords, deltas, &w, cin, cout);
        let (want_gx, want_gw) = ref_backward(&incoords, &x, &outcoords, deltas, &w, &gout, cin, cout);
        for be in backends() {
            let what = format!("{:?} {} c{cin}->{cout}", map.kind(), be.name());
            let mut out = vec![f32::NAN; output.len() * cout];
            be.conv_forward(ConvOperands::new(map, &x, &w, cin, cout), &mut out)
                .unwrap();
            assert_close(&format!("{what} forward"), &out, &want, 1e-4);
            let mut gx = vec![f32::NAN; input.len() * cin];
            let mut gw = vec![f32::NAN; w.len()];
            be.conv_backward(
                ConvOperands::new(map, &x, &w, cin, cout),
                &gout,
                ConvGradsMut {
                    input: Some(&mut gx),
                    weights: Some(&mut gw),
                },
            )
            .unwrap();
            assert_close(&format!("{what} grad input"), &gx, &want_gx, 1e-4);
            assert_close(&format!("{what} grad weights"), &gw, &want_gw, 1e-4);
        }
    }
}

#[test]
fn submanifold_matches_dense() {
    for (seed, (kernel, stride)) in [(1, 1), (3, 1), (3, 2), (3, 4), (1, 4)].into_iter().enumerate() {
        let set = random_set(&mut rng(seed as u64), 2, 7, 0.35, stride);
        let map = KernelMap::submanifold(&set, kernel).unwrap();
        let d = deltas(&kernel_offsets(kernel), stride);
        check_against_dense(&map, &set, &set, &d, 100 + seed as u64);
    }
}

#[test]
fn strided_matches_dense() {
    for (seed, (kernel, stride)) in [(2, 1), (3, 1), (2, 2), (3, 4)].into_iter().enumerate() {
        let input = random_set(&mut rng(10 + seed as u64), 2, 8, 0.3, stride);
        let (output, map) = KernelMap::strided(&input, kernel).unwrap();
        let want: BTreeSet<_> = input.iter().map(|c| floor_to(c, 2 * stride)).collect();
        assert_eq!(output.coords(), sorted(want));
        assert_eq!(output.stride(), 2 * stride);
        let d = deltas(&kernel_offsets(kernel), stride);
        check_against_dense(&map, &input, &output, &d, 200 + seed as u64);
    }
}

#[test]
fn generative_transposed_matches_dense() {
    for (seed, stride) in [2, 4, 8].into_iter().enumerate() {
        let input = random_set(&mut rng(20 + seed as u64), 2, 5, 0.3, stride);
        let (output, map) = KernelMap::generative_transposed(&input).unwrap();
        let s = stride / 2;
        let want: BTreeSet<_> = input
            .iter()
            .flat_map(|c| {
                kernel_offsets(2)
                    .into_iter()
                    .map(move |d| [c[0], c[1] + d[0] * s, c[2] + d[1] * s, c[3] + d[2] * s])
            })
            .collect();
        assert_eq!(output.coords(), sorted(want));
        assert_eq!(output.len(), 8 * input.len());
        assert_eq!(map.num_pairs(), 8 * input.len());
        // The transposed conv reads input `out - d_k * s`.
        let d: Vec<_> = deltas(&kernel_offsets(2), -s);
        check_against_dense(&map, &input, &output, &d, 300 + seed as u64);
    }
}

#[test]
fn transposed_onto_targets_matches_dense() {
    for (seed, (kernel, s)) in [(2, 1), (3, 1), (3, 2), (2, 4)].into_iter().enumerate() {
        let input = random_set(&mut rng(30 + seed as u64), 2, 5, 0.4, 2 * s);
        let targets = random_set(&mut rng(40 + seed as u64), 2, 9, 0.3, s);
        let map = KernelMap::transposed_onto(&input, &targets, kernel).unwrap();
        let d: Vec<_> = deltas(&kernel_offsets(kernel), -s);
        check_against_dense(&map, &input, &targets, &d, 400 + seed as u64);
    }
}

#[test]
fn transposed_onto_is_the_adjoint_of_strided() {
    // <strided(x), y> = <x, transposed(y)> with W_T[k] = W[k]^T.
    let fine = random_set(&mut rng(50), 2, 8, 0.3, 1);
    for kernel in [2, 3] {
        let (coarse, sm) = KernelMap::strided(&fine, kernel).unwrap();
        let tm = KernelMap::transposed_onto(&coarse, &fine, kernel).unwrap();
        assert_eq!(sm.num_pairs(), tm.num_pairs());
        let (cf, cc) = (3, 4);
        let mut r = rng(51);
        let x = random_vec(&mut r, fine.len() * cf);
        let y = random_vec(&mut r, coarse.len() * cc);
        let k = sm.kernel_volume();
        let w = random_vec(&mut r, k * cf * cc);
        let mut wt = vec![0.0f32; w.len()];
        for kk in 0..k {
            for a in 0..cf {
                for b in 0..cc {
                    wt[(kk * cc + b) * cf + a] = w[(kk * cf + a) * cc + b];
                }
            }
        }
        let sx = lode_sparse::conv_forward(&sm, &x, &w, cf, cc).unwrap();
        let ty = lode_sparse::conv_forward(&tm, &y, &wt, cc, cf).unwrap();
        let lhs: f64 = sx.iter().zip(&y).map(|(a, b)| (*a as f64) * (*b as f64)).sum();
        let rhs: f64 = x.iter().zip(&ty).map(|(a, b)| (*a as f64) * (*b as f64)).sum();
        assert!(
            (lhs - rhs).abs() < 1e-3 * (1.0 + lhs.abs()),
            "kernel {kernel}: {lhs} vs {rhs}"
        );
    }
}

#[test]
fn avg_pool_matches_brute_force() {
    for (seed, (factor, stride)) in [(2, 1), (4, 1), (2, 2)].into_iter().enumerate() {
        let input = random_set(&mut rng(60 + seed as u64), 2, 9, 0.3, stride);
        let (output, pool) = lode_sparse::PoolMap::new(&input, factor).unwrap();
        let c = 5;
        let mut r = rng(61);
        let x = random_vec(&mut r, input.len() * c);
        let y = pool.forward(&x, c).unwrap();
        let s = stride * factor;
        let ins = input.coords();
        for (o, u) in output.iter().enumerate() {
            let members: Vec<usize> = (0..ins.len()).filter(|&i| floor_to(ins[i], s) == u).collect();
            assert!(!members.is_empty());
            for ch in 0..c {
                let mean: f64 =
                    members.iter().map(|&i| x[i * c + ch] as f64).sum::<f64>() / members.len() as f64;
                assert!((y[o * c + ch] as f64 - mean).abs() < 1e-5);
            }
        }
        // Backward is the adjoint: <pool(x), g> = <x, pool^T(g)>.
        let g = random_vec(&mut r, output.len() * c);
        let gx = pool.backward(&g, c).unwrap();
        let lhs: f64 = y.iter().zip(&g).map(|(a, b)| (*a as f64) * (*b as f64)).sum();
        let rhs: f64 = x.iter().zip(&gx).map(|(a, b)| (*a as f64) * (*b as f64)).sum();
        assert!((lhs - rhs).abs() < 1e-4 * (1.0 + lhs.abs()));
    }
}

/// Finite differences of `L = <conv(x, W), R>` with respect to a few entries of `x` and `W`,
/// in f64 around the f32 kernels (L is linear in each, so central differences are exact up to
/// rounding).
fn finite_difference_check(map: &KernelMap, cin: usize, cout: usize, seed: u64) {
    let mut r = rng(seed);
    let x = random_vec(&mut r, map.in_len() * cin);
    let w = random_vec(&mut r, map.kernel_volume() * cin * cout);
    let rr = random_vec(&mut r, map.out_len() * cout);
    let loss = |x: &[f32], w: &[f32]| -> f64 {
        let y = lode_sparse::conv_forward(map, x, w, cin, cout).unwrap();
        y.iter().zip(&rr).map(|(a, b)| *a as f64 * *b as f64).sum()
    };
    let grads = lode_sparse::conv_backward(map, &x, &w, &rr, cin, cout).unwrap();
    let eps = 1e-2f32;
    use rand::Rng;
    for _ in 0..20 {
        let j = r.random_range(0..x.len());
        let (mut xp, mut xm) = (x.clone(), x.clone());
        xp[j] += eps;
        xm[j] -= eps;
        let fd = (loss(&xp, &w) - loss(&xm, &w)) / (2.0 * eps as f64);
        assert!(
            (fd - grads.input[j] as f64).abs() < 2e-3 * (1.0 + fd.abs()),
            "dx[{j}]: fd {fd} vs {}",
            grads.input[j]
        );
        let j = r.random_range(0..w.len());
        let (mut wp, mut wm) = (w.clone(), w.clone());
        wp[j] += eps;
        wm[j] -= eps;
        let fd = (loss(&x, &wp) - loss(&x, &wm)) / (2.0 * eps as f64);
        assert!(
            (fd - grads.weights[j] as f64).abs() < 2e-3 * (1.0 + fd.abs()),
            "dw[{j}]: fd {fd} vs {}",
            grads.weights[j]
        );
    }
}

#[test]
fn backward_matches_finite_differences() {
    let set = random_set(&mut rng(70), 2, 6, 0.4, 1);
    finite_difference_check(&KernelMap::submanifold(&set, 3).unwrap(), 3, 5, 71);
    let (coarse, m) = KernelMap::strided(&set, 2).unwrap();
    finite_difference_check(&m, 4, 3, 72);
    finite_difference_check(&KernelMap::strided(&set, 3).unwrap().1, 2, 7, 73);
    finite_difference_check(&KernelMap::generative_transposed(&coarse).unwrap().1, 5, 3, 74);
    finite_difference_check(&KernelMap::transposed_onto(&coarse, &set, 3).unwrap(), 3, 3, 75);
}

#[test]
fn dilated_submanifold_matches_dense() {
    // Random sparse sets and a full grid (the dense convolution of extension A's decoder,
    // zero padding = dilation), at strides 1 and 2, dilations 1 to 4.
    for (seed, (dilation, stride, p)) in [(1, 1, 0.4), (2, 1, 0.4), (3, 2, 0.5), (4, 1, 1.0), (2, 2, 1.0)]
        .into_iter()
        .enumerate()
    {
        let set = random_set(&mut rng(80 + seed as u64), 2, 9, p, stride);
        let map = KernelMap::submanifold_dilated(&set, 3, dilation).unwrap();
        let scaled: Vec<[i32; 3]> = kernel_offsets(3)
            .into_iter()
            .map(|d| d.map(|v| v * dilation as i32))
            .collect();
        assert_eq!(map.offsets(), scaled.as_slice());
        let d = deltas(&scaled, stride);
        check_against_dense(&map, &set, &set, &d, 300 + seed as u64);
        finite_difference_check(&map, 3, 4, 310 + seed as u64);
    }
    // Dilation 1 is the plain submanifold map; dilation 0 and kernel 2 are errors.
    let set = random_set(&mut rng(90), 1, 6, 0.5, 1);
    let a = KernelMap::submanifold_dilated(&set, 3, 1).unwrap();
    let b = KernelMap::submanifold(&set, 3).unwrap();
    assert_eq!(a.pairs(), b.pairs());
    assert!(KernelMap::submanifold_dilated(&set, 3, 0).is_err());
    assert!(KernelMap::submanifold_dilated(&set, 2, 2).is_err());
}

#[test]
fn onto_matches_dense() {
    // From a sparse set onto another one (partly overlapping) and onto a full grid, at
    // strides 1 and 2: the dense convolution of the input scattered into the output's grid.
    for (seed, (kernel, stride, p_out)) in [(3, 1, 0.5), (3, 2, 1.0), (1, 1, 0.7), (3, 1, 1.0)]
        .into_iter()
        .enumerate()
    {
        let input = random_set(&mut rng(400 + seed as u64), 2, 7, 0.2, stride);
        let output = random_set(&mut rng(410 + seed as u64), 2, 7, p_out, stride);
        let map = KernelMap::onto(&input, &output, kernel).unwrap();
        let d = deltas(&kernel_offsets(kernel), stride);
        check_against_dense(&map, &input, &output, &d, 420 + seed as u64);
        finite_difference_check(&map, 2, 3, 430 + seed as u64);
    }
    let a = random_set(&mut rng(440), 1, 5, 0.5, 1);
    let b = random_set(&mut rng(441), 1, 5, 0.5, 2);
    assert!(KernelMap::onto(&a, &b, 3).is_err());
    assert!(KernelMap::onto(&a, &a, 2).is_err());
    // Onto its own set it is the submanifold map.
    assert_eq!(
        KernelMap::onto(&a, &a, 3).unwrap().pairs(),
        KernelMap::submanifold(&a, 3).unwrap().pairs()
    );
}
