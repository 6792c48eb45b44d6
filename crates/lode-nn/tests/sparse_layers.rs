//! The candle wrappers of the sparse kernels, batch norm, pruning targets and the trilinear
//! sampler, against dense references and finite differences.

mod sparse_support;

use std::sync::Arc;

use candle_core::{D, Device, Tensor, Var};
use lode_nn::{
    BatchNorm, CellTable, Params, SampleMode, SamplingPlan, SparseTensor, densify, embedding_jacobian_term,
    prune, prune_targets, sample_embeddings, sparse_avg_pool, sparse_conv, union_add,
};
use lode_sparse::{CoordSet, DenseGrid, KernelMap, PoolMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sparse_support::{random_cells, random_set};

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn randn(r: &mut ChaCha8Rng, shape: &[usize]) -> Tensor {
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| r.random_range(-1.0f32..1.0)).collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

/// Central finite differences of a scalar function of `var` at a few entries, against the
/// gradient from one `backward()`. f32 throughout; `tol` is relative to the gradient scale.
fn check_grad(var: &Var, loss: &dyn Fn() -> Tensor, entries: usize, eps: f32, tol: f32) {
    let l = loss();
    let grads = l.backward().unwrap();
    let g = grads
        .get(var.as_tensor())
        .map(|g| g.flatten_all().unwrap().to_vec1::<f32>().unwrap())
        .unwrap_or_else(|| vec![0.0; var.elem_count()]);
    let base = var.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let scale = g.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
    let mut r = rng(99);
    for _ in 0..entries {
        let i = r.random_range(0..base.len());
        let eval = |delta: f32| {
            let mut v = base.clone();
            v[i] += delta;
            var.set(&Tensor::from_vec(v, var.shape(), &Device::Cpu).unwrap())
                .unwrap();
            loss().to_scalar::<f32>().unwrap()
        };
        let fd = (eval(eps) - eval(-eps)) / (2.0 * eps);
        var.set(&Tensor::from_vec(base.clone(), var.shape(), &Device::Cpu).unwrap())
            .unwrap();
        assert!(
            (fd - g[i]).abs() <= tol * scale,
            "entry {i}: finite difference {fd} vs backward {}",
            g[i]
        );
    }
}

/// The backward computes only what candle asks for: with constant features (the U-Net's first
/// input) the weight gradient is the one of the tracked case to the bit, and the features get
/// none; with constant weights the feature gradient is unchanged.
#[test]
fn conv_backward_skips_gradients_nobody_asks_for() {
    let mut r = rng(7);
    let set = random_set(&mut r, 80, 6, 2, 1);
    let map = Arc::new(KernelMap::submanifold(&set, 3).unwrap());
    let x = randn(&mut r, &[set.len(), 4]);
    let w = randn(&mut r, &[27, 4, 6]);
    let proj = randn(&mut r, &[set.len(), 6]);
    let grads = |x: &Tensor, w: &Tensor| {
        sparse_conv(&map, x, w)
            .unwrap()
            .mul(&proj)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap()
    };
    let (xv, wv) = (Var::from_tensor(&x).unwrap(), Var::from_tensor(&w).unwrap());
    let both = grads(xv.as_tensor(), wv.as_tensor());
    let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let only_w = grads(&x, wv.as_tensor());
    assert!(only_w.get(&x).is_none());
    assert_eq!(
        flat(only_w.get(wv.as_tensor()).unwrap()),
        flat(both.get(wv.as_tensor()).unwrap())
    );
    let only_x = grads(xv.as_tensor(), &w);
    assert!(only_x.get(&w).is_none());
    assert_eq!(
        flat(only_x.get(xv.as_tensor()).unwrap()),
        flat(both.get(xv.as_tensor()).unwrap())
    );
}

#[test]
fn conv_op_gradients_match_finite_differences() {
    let mut r = rng(1);
    let set = random_set(&mut r, 60, 6, 2, 1);
    for (name, map) in [
        ("submanifold k3", KernelMap::submanifold(&set, 3).unwrap()),
        ("strided k2", KernelMap::strided(&set, 2).unwrap().1),
        ("strided k3", KernelMap::strided(&set, 3).unwrap().1),
    ] {
        let map = Arc::new(map);
        let (cin, cout) = (3, 5);
        let x = Var::from_tensor(&randn(&mut r, &[set.len(), cin])).unwrap();
        let w = Var::from_tensor(&randn(&mut r, &[map.kernel_volume(), cin, cout])).unwrap();
        let proj = randn(&mut r, &[map.out_len(), cout]);
        let loss = || {
            sparse_conv(&map, x.as_tensor(), w.as_tensor())
                .unwrap()
                .mul(&proj)
                .unwrap()
                .sum_all()
                .unwrap()
        };
        eprintln!("{name}");
        check_grad(&x, &loss, 12, 1e-2, 2e-3);
        check_grad(&w, &loss, 12, 1e-2, 2e-3);
    }
    // Generative transposed from stride 2.
    let coarse = random_set(&mut r, 20, 4, 2, 2);
    let (_, map) = KernelMap::generative_transposed(&coarse).unwrap();
    let map = Arc::new(map);
    let x = Var::from_tensor(&randn(&mut r, &[coarse.len(), 4])).unwrap();
    let w = Var::from_tensor(&randn(&mut r, &[8, 4, 3])).unwrap();
    let proj = randn(&mut r, &[map.out_len(), 3]);
    let loss = || {
        sparse_conv(&map, x.as_tensor(), w.as_tensor())
            .unwrap()
            .mul(&proj)
            .unwrap()
            .sum_all()
            .unwrap()
    };
    check_grad(&x, &loss, 10, 1e-2, 2e-3);
    check_grad(&w, &loss, 10, 1e-2, 2e-3);
}

#[test]
fn union_pool_densify_prune_against_dense_references() {
    let mut r = rng(2);
    let a_set = Arc::new(random_set(&mut r, 40, 5, 1, 1));
    let b_set = Arc::new(random_set(&mut r, 40, 5, 1, 1));
    let c = 3;
    let grid = DenseGrid {
        batches: 1,
        origin: [0, 0, 0],
        dims: [5, 5, 5],
    };
    let a = Var::from_tensor(&randn(&mut r, &[a_set.len(), c])).unwrap();
    let b = Var::from_tensor(&randn(&mut r, &[b_set.len(), c])).unwrap();
    let sa = SparseTensor::new(a_set.clone(), a.as_tensor().clone()).unwrap();
    let sb = SparseTensor::new(b_set.clone(), b.as_tensor().clone()).unwrap();
    // union-add == densify(a) + densify(b) on the dense grid.
    let u = union_add(&sa, &sb).unwrap();
    let dense_u = densify(&u, grid).unwrap();
    let dense_ab = (densify(&sa, grid).unwrap() + densify(&sb, grid).unwrap()).unwrap();
    let diff = (dense_u - &dense_ab)
        .unwrap()
        .abs()
        .unwrap()
        .max_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(diff < 1e-6);
    let proj = randn(&mut r, &[u.len(), c]);
    let loss = || {
        let sa = SparseTensor::new(a_set.clone(), a.as_tensor().clone()).unwrap();
        let sb = SparseTensor::new(b_set.clone(), b.as_tensor().clone()).unwrap();
        union_add(&sa, &sb)
            .unwrap()
            .features
            .mul(&proj)
            .unwrap()
            .sum_all()
            .unwrap()
    };
    check_grad(&a, &loss, 10, 1e-2, 2e-3);
    check_grad(&b, &loss, 10, 1e-2, 2e-3);

    // Average pooling by 2 == mean over the present voxels of each 2-cell.
    let (pset, pmap) = PoolMap::new(&a_set, 2).unwrap();
    let pmap = Arc::new(pmap);
    let pooled = sparse_avg_pool(&pmap, a.as_tensor())
        .unwrap()
        .to_vec2::<f32>()
        .unwrap();
    let av = a.as_tensor().to_vec2::<f32>().unwrap();
    for (o, pc) in pset.iter().enumerate() {
        let members: Vec<usize> = (0..a_set.len())
            .filter(|&i| {
                let q = a_set.coord(i);
                q[0] == pc[0] && (1..4).all(|d| q[d].div_euclid(2) * 2 == pc[d])
            })
            .collect();
        assert!(!members.is_empty());
        for ch in 0..c {
            let mean = members.iter().map(|&i| av[i][ch]).sum::<f32>() / members.len() as f32;
            assert!((pooled[o][ch] - mean).abs() < 1e-5);
        }
    }
    let proj = randn(&mut r, &[pset.len(), c]);
    let loss = || {
        sparse_avg_pool(&pmap, a.as_tensor())
            .unwrap()
            .mul(&proj)
            .unwrap()
            .sum_all()
            .unwrap()
    };
    check_grad(&a, &loss, 10, 1e-2, 2e-3);

    // Pruning keeps the masked rows and routes gradients to them only.
    let keep: Vec<bool> = (0..a_set.len()).map(|i| i % 3 != 0).collect();
    let p = prune(&sa, &keep).unwrap();
    assert_eq!(p.len(), keep.iter().filter(|&&k| k).count());
    let proj = randn(&mut r, &[p.len(), c]);
    let loss = || {
        let sa = SparseTensor::new(a_set.clone(), a.as_tensor().clone()).unwrap();
        prune(&sa, &keep)
            .unwrap()
            .features
            .mul(&proj)
            .unwrap()
            .sum_all()
            .unwrap()
    };
    check_grad(&a, &loss, 10, 1e-2, 2e-3);

    // Densify gradient.
    let proj = randn(&mut r, &[1, c, 5, 5, 5]);
    let loss = || {
        let sa = SparseTensor::new(a_set.clone(), a.as_tensor().clone()).unwrap();
        densify(&sa, grid).unwrap().mul(&proj).unwrap().sum_all().unwrap()
    };
    check_grad(&a, &loss, 10, 1e-2, 2e-3);
}

#[test]
fn batch_norm_train_and_eval() {
    let mut r = rng(3);
    let mut p = Params::new();
    let bn = BatchNorm::new(&mut p, "bn", 4, &Device::Cpu).unwrap();
    let x = (randn(&mut r, &[200, 4]) * 3.0)
        .unwrap()
        .broadcast_add(&Tensor::new(&[1f32, -2.0, 0.5, 4.0], &Device::Cpu).unwrap())
        .unwrap();
    let y = bn.forward(&x, true).unwrap();
    let mean = y.mean(0).unwrap().to_vec1::<f32>().unwrap();
    let var = y.sqr().unwrap().mean(0).unwrap().to_vec1::<f32>().unwrap();
    for c in 0..4 {
        assert!(
            mean[c].abs() < 1e-5 && (var[c] - 1.0).abs() < 1e-3,
            "channel {c}: {} {}",
            mean[c],
            var[c]
        );
    }
    // Running mean moved 10 % towards the batch mean (momentum 0.1).
    let rm = p.buffers()[0].1.lock().unwrap().to_vec1::<f32>().unwrap();
    let bm = x.mean(0).unwrap().to_vec1::<f32>().unwrap();
    for c in 0..4 {
        assert!((rm[c] - 0.1 * bm[c]).abs() < 1e-5);
    }
    // Eval mode uses the running statistics: a different affine map than train mode.
    let ye = bn.forward(&x, false).unwrap();
    let d = (ye - &y)
        .unwrap()
        .abs()
        .unwrap()
        .max_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(d > 0.1);
    // Gradient through the batch statistics.
    let xv = Var::from_tensor(&randn(&mut r, &[30, 4])).unwrap();
    let proj = randn(&mut r, &[30, 4]);
    let (_, w) = &p.vars()[0];
    let loss = || {
        bn.forward(xv.as_tensor(), true)
            .unwrap()
            .mul(&proj)
            .unwrap()
            .sum_all()
            .unwrap()
    };
    check_grad(&xv, &loss, 12, 1e-2, 5e-3);
    check_grad(w, &loss, 4, 1e-2, 5e-3);
}

#[test]
fn prune_targets_match_brute_force() {
    let mut r = rng(4);
    let gt = random_set(&mut r, 300, 32, 2, 1);
    for s in [1, 2, 4, 8] {
        let level = random_set(&mut r, 100, 32 / s, 2, s);
        let t = prune_targets(&level, &gt).unwrap();
        for (i, c) in level.iter().enumerate() {
            let brute = gt
                .iter()
                .any(|g| g[0] == c[0] && (1..4).all(|d| g[d] >= c[d] && g[d] < c[d] + s));
            assert_eq!(t[i], brute, "stride {s}, voxel {c:?}");
        }
    }
}

/// `grid_sample` (align_corners = false, border padding) of a dense `(C, X, Y, Z)` grid,
/// written independently of the library: the reference for the sampler.
fn grid_sample_reference(dense: &[Vec<Vec<Vec<f32>>>], p: [f32; 3], h: f32, s: f32) -> Vec<f32> {
    let dims = [dense[0].len(), dense[0][0].len(), dense[0][0][0].len()];
    let mut lo = [0usize; 3];
    let mut t = [0f32; 3];
    for a in 0..3 {
        // Normalised -> fine index -> coarse index: the coarse cell j spans fine s*j..s*j+s-1.
        let fine = (p[a] + 1.0) * h - 0.5;
        let u = ((fine + 0.5) / s - 0.5).clamp(0.0, (dims[a] - 1) as f32);
        lo[a] = u.floor() as usize;
        t[a] = u - u.floor();
    }
    (0..dense.len())
        .map(|c| {
            let mut acc = 0.0;
            for corner in 0..8 {
                let mut w = 1.0;
                let mut idx = [0usize; 3];
                for a in 0..3 {
                    let up = (corner >> (2 - a)) & 1 == 1;
                    idx[a] = if up { (lo[a] + 1).min(dims[a] - 1) } else { lo[a] };
                    w *= if up { t[a] } else { 1.0 - t[a] };
                }
                acc += w * dense[c][idx[0]][idx[1]][idx[2]];
            }
            acc
        })
        .collect()
}

#[test]
fn trilinear_sampling_matches_grid_sample_and_its_derivatives() {
    let mut r = rng(5);
    let (s, h) = (4, 16.0f32); // a 32 x 32 x 8 fine grid -> 8 x 8 x 2 coarse cells
    let coarse = [8usize, 8, 2];
    let set = Arc::new(random_set(&mut r, 90, 2, 1, s).clone());
    let set = {
        // Random cells within the coarse grid (extent 8 on x, y and 2 on z).
        let coords: Vec<[i32; 4]> = (0..90)
            .map(|_| {
                [
                    0,
                    r.random_range(0..8) * s,
                    r.random_range(0..8) * s,
                    r.random_range(0..2) * s,
                ]
            })
            .collect();
        drop(set);
        Arc::new(CoordSet::from_unsorted(&coords, s).unwrap())
    };
    let c = 5;
    let emb = Var::from_tensor(&randn(&mut r, &[set.len(), c])).unwrap();
    let n = 40;
    let pts: Vec<[f32; 3]> = (0..n)
        .map(|_| {
            [
                r.random_range(-1.05f32..1.05),
                r.random_range(-1.0f32..1.0),
                r.random_range(-1.0f32..-0.5),
            ]
        })
        .collect();
    let batch = vec![0u32; n];
    let plan = Arc::new(SamplingPlan::new(&set, coarse, h, &pts, &batch, SampleMode::Trilinear).unwrap());
    let e = sample_embeddings(emb.as_tensor(), &plan)
        .unwrap()
        .to_vec2::<f32>()
        .unwrap();
    // Dense reference grid.
    let ev = emb.as_tensor().to_vec2::<f32>().unwrap();
    let mut dense = vec![vec![vec![vec![0f32; coarse[2]]; coarse[1]]; coarse[0]]; c];
    for (i, q) in set.iter().enumerate() {
        for ch in 0..c {
            dense[ch][(q[1] / s) as usize][(q[2] / s) as usize][(q[3] / s) as usize] = ev[i][ch];
        }
    }
    for (q, p) in pts.iter().enumerate() {
        let want = grid_sample_reference(&dense, *p, h, s as f32);
        for ch in 0..c {
            assert!(
                (e[q][ch] - want[ch]).abs() < 1e-5,
                "point {p:?} channel {ch}: {} vs {}",
                e[q][ch],
                want[ch]
            );
        }
    }
    // Gradient to the embeddings.
    let proj = randn(&mut r, &[n, c]);
    let loss = || {
        sample_embeddings(emb.as_tensor(), &plan)
            .unwrap()
            .mul(&proj)
            .unwrap()
            .sum_all()
            .unwrap()
    };
    check_grad(&emb, &loss, 15, 1e-2, 2e-3);

    // The Jacobian term equals (df/de) . finite differences of e(x) in x.
    let hvec = randn(&mut r, &[n, c]);
    let jt = embedding_jacobian_term(emb.as_tensor(), &hvec, &plan)
        .unwrap()
        .to_vec2::<f32>()
        .unwrap();
    let hv = hvec.to_vec2::<f32>().unwrap();
    let eps = 1e-3f32;
    for (q, p) in pts.iter().enumerate() {
        for a in 0..3 {
            let mut pp = *p;
            pp[a] += eps;
            let mut pm = *p;
            pm[a] -= eps;
            let ep = grid_sample_reference(&dense, pp, h, s as f32);
            let em = grid_sample_reference(&dense, pm, h, s as f32);
            let fd: f32 = (0..c).map(|ch| hv[q][ch] * (ep[ch] - em[ch]) / (2.0 * eps)).sum();
            // Skip points within eps of a cell boundary or the clamp edge (kinks).
            let fine = (p[a] + 1.0) * h - 0.5;
            let u = (fine - 1.5) / s as f32;
            let near_kink = (u - u.round()).abs() < 0.01 || u < 0.01 || u > (coarse[a] - 1) as f32 - 0.01;
            if !near_kink {
                assert!(
                    (fd - jt[q][a]).abs() < 2e-2 * (1.0 + fd.abs()),
                    "point {q} axis {a}: fd {fd} vs {}",
                    jt[q][a]
                );
            }
        }
    }
    // And its gradients with respect to the embeddings and to df/de.
    let hv = Var::from_tensor(&hvec).unwrap();
    let proj = randn(&mut r, &[n, 3]);
    let loss = || {
        embedding_jacobian_term(emb.as_tensor(), hv.as_tensor(), &plan)
            .unwrap()
            .mul(&proj)
            .unwrap()
            .sum_all()
            .unwrap()
    };
    check_grad(&emb, &loss, 15, 1e-2, 2e-3);
    check_grad(&hv, &loss, 15, 1e-2, 2e-3);

    // Nearest mode picks one cell.
    let plan = Arc::new(SamplingPlan::new(&set, coarse, h, &pts, &batch, SampleMode::Nearest).unwrap());
    let e = sample_embeddings(emb.as_tensor(), &plan).unwrap();
    let norms = e.sqr().unwrap().sum(D::Minus1).unwrap().to_vec1::<f32>().unwrap();
    assert!(norms.iter().all(|v| v.is_finite()));
}

/// A cell table built once says which points read an embedding exactly as each point's
/// sampling plan does, and a plan made from it samples what `SamplingPlan::new` samples, in
/// both modes, over two batches, on cells at the grid's edges and off them.
#[test]
fn cell_table_agrees_with_the_sampling_plan() {
    let mut r = rng(12);
    let (s, h) = (4, 16.0f32);
    let coarse = [8usize, 8, 2];
    let coords = random_cells(&mut r, 40, s);
    let set = Arc::new(CoordSet::from_unsorted(&coords, s).unwrap());
    let emb = randn(&mut r, &[set.len(), 3]);
    let n = 3000;
    let pts: Vec<[f32; 3]> = (0..n)
        .map(|_| std::array::from_fn(|_| r.random_range(-1.1f32..1.1)))
        .collect();
    let batch: Vec<u32> = (0..n).map(|_| r.random_range(0..2)).collect();
    for mode in [SampleMode::Trilinear, SampleMode::Nearest] {
        let plan = SamplingPlan::new(&set, coarse, h, &pts, &batch, mode).unwrap();
        let table = CellTable::new(&set, coarse, h, 2, mode).unwrap();
        let touched = (0..n).filter(|&q| plan.touches_embedding(q)).count();
        assert!(
            touched > n / 10 && touched < n,
            "{mode:?}: {touched} of {n} points read an embedding"
        );
        for q in 0..n {
            assert_eq!(
                table.touches(pts[q], batch[q]),
                plan.touches_embedding(q),
                "{mode:?} point {q}"
            );
        }
        let from_table = Arc::new(SamplingPlan::with_table(&table, &pts, &batch).unwrap());
        let a = sample_embeddings(&emb, &Arc::new(plan))
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        let b = sample_embeddings(&emb, &from_table)
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        assert_eq!(a, b, "{mode:?}");
    }
}
