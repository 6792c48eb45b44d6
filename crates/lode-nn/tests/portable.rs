//! The portable sparse path (candle tensor ops, for any device) against the fast CPU path
//! (lode-sparse's kernels as custom ops): forward values and the gradients of every input, for
//! every kernel-map kind, pooling, union, densify and the trilinear sampler with its Jacobian
//! term. One test function: the path is a process-wide switch, so the comparisons run in turn.

mod sparse_support;

use std::sync::Arc;

use candle_core::{Device, Tensor, Var};
use lode_nn::{
    SampleMode, SamplingPlan, SparsePath, SparseTensor, densify, embedding_jacobian_term, sample_embeddings,
    set_sparse_path, sparse_avg_pool, sparse_conv, sparse_path, union_add,
};
use lode_sparse::{CoordSet, DenseGrid, KernelMap, PoolMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sparse_support::{random_cells, random_set};

fn var(r: &mut ChaCha8Rng, shape: &[usize]) -> Var {
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| r.random_range(-1.0f32..1.0)).collect();
    Var::from_tensor(&Tensor::from_vec(v, shape, &Device::Cpu).unwrap()).unwrap()
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

/// Runs `f` (which returns an output and the variables to differentiate) on the fast path
/// and on the portable one, and checks the outputs and the gradients of `<out, R>` agree.
fn same_on_both_paths(what: &str, f: &dyn Fn() -> (Tensor, Vec<Var>)) {
    let run = |path| {
        set_sparse_path(path);
        assert_eq!(sparse_path(), path);
        let (out, vars) = f();
        let mut r = ChaCha8Rng::seed_from_u64(99);
        let n = out.elem_count();
        let weights: Vec<f32> = (0..n).map(|_| r.random_range(-1.0f32..1.0)).collect();
        let rt = Tensor::from_vec(weights, out.shape(), &Device::Cpu).unwrap();
        let grads = (&out * &rt).unwrap().sum_all().unwrap().backward().unwrap();
        let g: Vec<Vec<f32>> = vars
            .iter()
            .map(|v| grads.get(v.as_tensor()).map(values).unwrap_or_default())
            .collect();
        (out.dims().to_vec(), values(&out), g)
    };
    let (fast_dims, fast, fast_g) = run(SparsePath::Auto);
    let (port_dims, port, port_g) = run(SparsePath::Portable);
    set_sparse_path(SparsePath::Auto);
    assert_eq!(fast_dims, port_dims, "{what}: output shapes");
    let close = |a: &[f32], b: &[f32], part: &str| {
        assert_eq!(a.len(), b.len(), "{what} {part}: lengths");
        let scale = a.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= 1e-5 * scale,
                "{what} {part}[{i}]: fast {x} vs portable {y}"
            );
        }
    };
    close(&fast, &port, "output");
    assert!(
        fast.iter().any(|&v| v != 0.0),
        "{what}: an all-zero output tests nothing"
    );
    for (i, (a, b)) in fast_g.iter().zip(&port_g).enumerate() {
        assert!(!a.is_empty(), "{what}: no gradient for input {i}");
        close(a, b, &format!("gradient of input {i}"));
    }
}

#[test]
fn portable_path_matches_the_fast_path() {
    let mut r = ChaCha8Rng::seed_from_u64(3);
    let fine = Arc::new(random_set(&mut r, 300, 10, 2, 1));
    let coarse = Arc::new(random_set(&mut r, 90, 5, 2, 2));
    let (cin, cout) = (5, 7);

    // Every kind of kernel map, as the networks build them.
    let (down2, strided2) = KernelMap::strided(&fine, 2).unwrap();
    let (down3, strided3) = KernelMap::strided(&fine, 3).unwrap();
    let (children, generative) = KernelMap::generative_transposed(&coarse).unwrap();
    let maps: Vec<(&str, Arc<CoordSet>, Arc<KernelMap>)> = vec![
        (
            "submanifold k3",
            fine.clone(),
            Arc::new(KernelMap::submanifold(&fine, 3).unwrap()),
        ),
        (
            "submanifold k1",
            fine.clone(),
            Arc::new(KernelMap::submanifold(&fine, 1).unwrap()),
        ),
        (
            "dilated k3 d2",
            fine.clone(),
            Arc::new(KernelMap::submanifold_dilated(&fine, 3, 2).unwrap()),
        ),
        ("strided k2", fine.clone(), Arc::new(strided2)),
        ("strided k3", fine.clone(), Arc::new(strided3)),
        ("generative transposed", coarse.clone(), Arc::new(generative)),
        (
            "transposed onto k2",
            coarse.clone(),
            Arc::new(KernelMap::transposed_onto(&coarse, &fine, 2).unwrap()),
        ),
        (
            "transposed onto k3",
            coarse.clone(),
            Arc::new(KernelMap::transposed_onto(&coarse, &fine, 3).unwrap()),
        ),
        (
            "onto k3",
            fine.clone(),
            Arc::new(KernelMap::onto(&fine, &random_set(&mut r, 200, 10, 2, 1), 3).unwrap()),
        ),
    ];
    drop((down2, down3, children));
    for (name, input, map) in &maps {
        let x = var(&mut r, &[input.len(), cin]);
        let w = var(&mut r, &[map.kernel_volume(), cin, cout]);
        same_on_both_paths(name, &|| {
            (
                sparse_conv(map, x.as_tensor(), w.as_tensor()).unwrap(),
                vec![x.clone(), w.clone()],
            )
        });
    }
    // The same map used again on the portable path reads its kept index lists.
    let (_, _, map) = &maps[0];
    let x = var(&mut r, &[fine.len(), cin]);
    let w = var(&mut r, &[27, cin, cout]);
    same_on_both_paths("submanifold k3, second use", &|| {
        (
            sparse_conv(map, x.as_tensor(), w.as_tensor()).unwrap(),
            vec![x.clone(), w.clone()],
        )
    });

    // Average pooling.
    let (_, pool) = PoolMap::new(&fine, 2).unwrap();
    let pool = Arc::new(pool);
    let x = var(&mut r, &[fine.len(), cin]);
    same_on_both_paths("average pooling", &|| {
        (sparse_avg_pool(&pool, x.as_tensor()).unwrap(), vec![x.clone()])
    });

    // Union-add of two overlapping sets.
    let other = Arc::new(random_set(&mut r, 250, 10, 2, 1));
    let (a, b) = (var(&mut r, &[fine.len(), cin]), var(&mut r, &[other.len(), cin]));
    same_on_both_paths("union add", &|| {
        let sa = SparseTensor::new(fine.clone(), a.as_tensor().clone()).unwrap();
        let sb = SparseTensor::new(other.clone(), b.as_tensor().clone()).unwrap();
        (union_add(&sa, &sb).unwrap().features, vec![a.clone(), b.clone()])
    });

    // Densify at stride 2 into a grid with an offset origin.
    let x = var(&mut r, &[coarse.len(), cin]);
    let grid = DenseGrid {
        batches: 2,
        origin: [0, 0, 0],
        dims: [5, 5, 5],
    };
    same_on_both_paths("densify", &|| {
        let s = SparseTensor::new(coarse.clone(), x.as_tensor().clone()).unwrap();
        (densify(&s, grid).unwrap(), vec![x.clone()])
    });

    // Trilinear sampling and the Jacobian term, points of both batches, some outside the grid
    // (clamped) and some near cells without an embedding.
    let (s, h) = (4, 16.0f32);
    let cells = random_cells(&mut r, 70, s);
    let emb_set = CoordSet::from_unsorted(&cells, s).unwrap();
    let n = 60;
    let pts: Vec<[f32; 3]> = (0..n)
        .map(|_| {
            [
                r.random_range(-1.05f32..1.05),
                r.random_range(-1.0f32..1.0),
                r.random_range(-1.0f32..-0.5),
            ]
        })
        .collect();
    let batch: Vec<u32> = (0..n).map(|i| (i % 2) as u32).collect();
    let c = 6;
    let emb = var(&mut r, &[emb_set.len(), c]);
    let h_var = var(&mut r, &[n, c]);
    for mode in [SampleMode::Trilinear, SampleMode::Nearest] {
        let plan = Arc::new(SamplingPlan::new(&emb_set, [8, 8, 2], h, &pts, &batch, mode).unwrap());
        same_on_both_paths(&format!("sample {mode:?}"), &|| {
            (
                sample_embeddings(emb.as_tensor(), &plan).unwrap(),
                vec![emb.clone()],
            )
        });
        if mode == SampleMode::Trilinear {
            same_on_both_paths("jacobian term", &|| {
                (
                    embedding_jacobian_term(emb.as_tensor(), h_var.as_tensor(), &plan).unwrap(),
                    vec![emb.clone(), h_var.clone()],
                )
            });
        }
    }
}
