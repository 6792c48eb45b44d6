//! Property tests on random coordinate sets (proptest), plus determinism and error handling.

mod common;

use std::collections::{BTreeMap, BTreeSet};

use common::*;
use lode_sparse::{
    Backend, ConvGradsMut, ConvOperands, Coord, CoordSet, CpuBackend, DenseGrid, KernelMap, KernelMapCache,
    PoolMap, SparseError, densify, gather_dense, gather_rows, sparsify,
};
use proptest::prelude::*;

fn coords_strategy(max_len: usize) -> impl Strategy<Value = Vec<Coord>> {
    prop::collection::vec(
        (0..3i32, -6..6i32, -6..6i32, -6..6i32).prop_map(|(b, x, y, z)| [b, x, y, z]),
        0..max_len,
    )
}

fn set_of(coords: &[Coord], stride: i32) -> CoordSet {
    let scaled: Vec<Coord> = coords
        .iter()
        .map(|c| [c[0], c[1] * stride, c[2] * stride, c[3] * stride])
        .collect();
    CoordSet::from_unsorted(&scaled, stride).unwrap()
}

proptest! {
    // No failure-persistence files: a failing case is printed and can be pasted into a test.
    #![proptest_config(ProptestConfig { cases: 64, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn sets_are_sorted_unique_and_findable(coords in coords_strategy(200)) {
        let set = CoordSet::from_unsorted(&coords, 1).unwrap();
        let want: BTreeSet<Coord> = coords.iter().copied().collect();
        prop_assert_eq!(set.coords(), want.iter().copied().collect::<Vec<_>>());
        // `new` accepts exactly the sorted unique list.
        prop_assert_eq!(CoordSet::new(&set.coords(), 1).unwrap(), set.clone());
        for (i, c) in want.iter().enumerate() {
            prop_assert_eq!(set.find(*c), Some(i));
            prop_assert_eq!(set.find([c[0], c[1], c[2], c[3] + 100]), None);
        }
    }

    #[test]
    fn submanifold_map_is_symmetric_and_complete(coords in coords_strategy(150), stride in prop::sample::select(vec![1, 2, 4])) {
        let set = set_of(&coords, stride);
        let map = KernelMap::submanifold(&set, 3).unwrap();
        let index: BTreeMap<Coord, usize> = set.iter().enumerate().map(|(i, c)| (c, i)).collect();
        let offsets = lode_sparse::kernel_offsets(3);
        let mut pairs = 0;
        for (o, u) in set.iter().enumerate() {
            for (k, d) in offsets.iter().enumerate() {
                let q = [u[0], u[1] + d[0] * stride, u[2] + d[1] * stride, u[3] + d[2] * stride];
                let want = index.get(&q).copied();
                prop_assert_eq!(map.input_of(o, k), want);
                if let Some(i) = want {
                    pairs += 1;
                    prop_assert_eq!(map.input_of(i, 26 - k), Some(o));
                    prop_assert_eq!(map.output_of(i, k), Some(o));
                }
            }
        }
        prop_assert_eq!(map.num_pairs(), pairs);
        // The centre offset is the identity.
        for o in 0..set.len() {
            prop_assert_eq!(map.input_of(o, 13), Some(o));
        }
    }

    #[test]
    fn strided_and_transposed_maps_are_transposes(coords in coords_strategy(150), kernel in 2usize..4) {
        let fine = set_of(&coords, 1);
        let (coarse, sm) = KernelMap::strided(&fine, kernel).unwrap();
        let tm = KernelMap::transposed_onto(&coarse, &fine, kernel).unwrap();
        let mut sp: Vec<_> = sm.pairs().into_iter().map(|(i, o, k)| (o, i, k)).collect();
        let mut tp = tm.pairs();
        sp.sort();
        tp.sort();
        prop_assert_eq!(sp, tp);
        for (i, o, k) in sm.pairs() {
            prop_assert_eq!(sm.output_of(i, k), Some(o));
            prop_assert_eq!(sm.input_of(o, k), Some(i));
        }
        if kernel == 2 {
            // Every fine voxel has exactly one parent.
            prop_assert_eq!(sm.num_pairs(), fine.len());
        }
    }

    #[test]
    fn generative_children_have_one_parent(coords in coords_strategy(100)) {
        let coarse = set_of(&coords, 2);
        let (fine, map) = KernelMap::generative_transposed(&coarse).unwrap();
        prop_assert_eq!(fine.len(), 8 * coarse.len());
        for o in 0..fine.len() {
            prop_assert_eq!((0..8).filter(|&k| map.input_of(o, k).is_some()).count(), 1);
        }
    }

    #[test]
    fn union_maps_rows_onto_equal_coordinates(a in coords_strategy(100), b in coords_strategy(100)) {
        let (sa, sb) = (set_of(&a, 1), set_of(&b, 1));
        let u = sa.union(&sb).unwrap();
        let want: BTreeSet<Coord> = sa.iter().chain(sb.iter()).collect();
        prop_assert_eq!(u.set.coords(), want.into_iter().collect::<Vec<_>>());
        for (i, &r) in u.a_rows.iter().enumerate() {
            prop_assert_eq!(u.set.coord(r as usize), sa.coord(i));
        }
        for (i, &r) in u.b_rows.iter().enumerate() {
            prop_assert_eq!(u.set.coord(r as usize), sb.coord(i));
        }
        let fa: Vec<f32> = (0..sa.len()).map(|i| i as f32 + 1.0).collect();
        let fb: Vec<f32> = (0..sb.len()).map(|i| 1000.0 * (i as f32 + 1.0)).collect();
        let sum = u.add(&fa, &fb, 1).unwrap();
        prop_assert_eq!(sum.iter().sum::<f32>(), fa.iter().sum::<f32>() + fb.iter().sum::<f32>());
        let (ga, gb) = u.add_backward(&sum, 1).unwrap();
        prop_assert_eq!(ga.len(), sa.len());
        prop_assert_eq!(gb.len(), sb.len());
    }

    #[test]
    fn pruning_keeps_masked_rows(coords in coords_strategy(100), seed in 0u64..1000) {
        let set = set_of(&coords, 1);
        let mask: Vec<bool> = (0..set.len()).map(|i| !(i as u64 * 7 + seed).is_multiple_of(3)).collect();
        let (kept, rows) = set.prune(&mask).unwrap();
        prop_assert_eq!(kept.len(), mask.iter().filter(|&&m| m).count());
        for (j, &r) in rows.iter().enumerate() {
            prop_assert!(mask[r as usize]);
            prop_assert_eq!(kept.coord(j), set.coord(r as usize));
        }
        let f: Vec<f32> = (0..set.len() * 2).map(|v| v as f32).collect();
        let g = gather_rows(&f, &rows, 2).unwrap();
        for (j, &r) in rows.iter().enumerate() {
            prop_assert_eq!(g[2 * j + 1], f[2 * r as usize + 1]);
        }
    }

    #[test]
    fn pooling_partitions_inputs(coords in coords_strategy(150), factor in 1i32..5) {
        let set = set_of(&coords, 1);
        let (out, pool) = PoolMap::new(&set, factor).unwrap();
        let mut seen = vec![0; set.len()];
        for o in 0..out.len() {
            for &i in pool.children(o) {
                seen[i as usize] += 1;
                prop_assert_eq!(floor_to(set.coord(i as usize), factor), out.coord(o));
                prop_assert_eq!(pool.parents()[i as usize] as usize, o);
            }
        }
        prop_assert!(seen.iter().all(|&n| n == 1));
    }

    #[test]
    fn densify_round_trips(coords in coords_strategy(100)) {
        let set = set_of(&coords, 2);
        let grid = DenseGrid { batches: 3, origin: [-12, -12, -12], dims: [12, 12, 12] };
        let c = 2;
        let f: Vec<f32> = (0..set.len() * c).map(|v| v as f32 + 1.0).collect();
        let dense = densify(&set, &f, c, &grid).unwrap();
        prop_assert_eq!(gather_dense(&set, &dense, c, &grid).unwrap(), f.clone());
        let (back, bf) = sparsify(&dense, c, &grid, 2).unwrap();
        prop_assert_eq!(back, set);
        prop_assert_eq!(bf, f);
    }
}

#[test]
fn results_are_bitwise_identical_across_thread_counts() {
    let set = random_set(&mut rng(90), 2, 14, 0.3, 1);
    let (coarse, strided) = KernelMap::strided(&set, 2).unwrap();
    let sub = KernelMap::submanifold(&set, 3).unwrap();
    let generative = KernelMap::generative_transposed(&coarse).unwrap().1;
    let be = CpuBackend::new();
    for (map, cin, cout) in [(&sub, 19, 24), (&strided, 24, 17), (&generative, 16, 64)] {
        let mut r = rng(91);
        let x = random_vec(&mut r, map.in_len() * cin);
        let w = random_vec(&mut r, map.kernel_volume() * cin * cout);
        let g = random_vec(&mut r, map.out_len() * cout);
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let mut y = vec![0.0; map.out_len() * cout];
                be.conv_forward(ConvOperands::new(map, &x, &w, cin, cout), &mut y)
                    .unwrap();
                let mut gx = vec![0.0; x.len()];
                let mut gw = vec![0.0; w.len()];
                be.conv_backward(
                    ConvOperands::new(map, &x, &w, cin, cout),
                    &g,
                    ConvGradsMut {
                        input: Some(&mut gx),
                        weights: Some(&mut gw),
                    },
                )
                .unwrap();
                (y, gx, gw)
            })
        };
        let one = run(1);
        for t in [2, 3, 4] {
            let other = run(t);
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&one.0), bits(&other.0), "forward, {t} threads");
            assert_eq!(bits(&one.1), bits(&other.1), "grad input, {t} threads");
            assert_eq!(bits(&one.2), bits(&other.2), "grad weights, {t} threads");
        }
    }
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let c = |z| [0, 0, 0, z];
    assert!(matches!(
        CoordSet::new(&[c(1), c(0)], 1),
        Err(SparseError::Unsorted { index: 1, .. })
    ));
    assert!(matches!(
        CoordSet::new(&[c(1), c(1)], 1),
        Err(SparseError::Duplicate { index: 1, .. })
    ));
    assert!(matches!(
        CoordSet::new(&[c(1 << 20)], 1),
        Err(SparseError::OutOfRange { index: 0, .. })
    ));
    assert!(matches!(
        CoordSet::new(&[[-1, 0, 0, 0]], 1),
        Err(SparseError::OutOfRange { .. })
    ));
    assert!(matches!(
        CoordSet::new(&[c(3)], 2),
        Err(SparseError::NotOnStride { stride: 2, .. })
    ));
    assert!(matches!(
        CoordSet::new(&[c(0)], 0),
        Err(SparseError::InvalidStride { .. })
    ));
    assert!(matches!(
        CoordSet::from_unsorted(&[c(0), [0, 1 << 17, 0, 0]], 1),
        Err(SparseError::OutOfRange { index: 1, .. })
    ));

    let set = CoordSet::new(&[c(0), c(1), c(2)], 1).unwrap();
    let map = KernelMap::submanifold(&set, 3).unwrap();
    let e = lode_sparse::conv_forward(&map, &[0.0; 5], &[0.0; 27], 1, 1).unwrap_err();
    assert!(
        matches!(
            e,
            SparseError::LengthMismatch {
                expected: 3,
                actual: 5,
                ..
            }
        ),
        "{e}"
    );
    let e = lode_sparse::conv_forward(&map, &[0.0; 3], &[0.0; 26], 1, 1).unwrap_err();
    assert!(matches!(
        e,
        SparseError::LengthMismatch {
            expected: 27,
            actual: 26,
            ..
        }
    ));
    let e = lode_sparse::conv_backward(&map, &[0.0; 3], &[0.0; 27], &[0.0; 2], 1, 1).unwrap_err();
    assert!(matches!(e, SparseError::LengthMismatch { .. }));
    assert!(matches!(
        KernelMap::submanifold(&set, 2),
        Err(SparseError::UnsupportedKernel { .. })
    ));
    assert!(matches!(
        KernelMap::generative_transposed(&set),
        Err(SparseError::InvalidParameter { .. })
    ));
    assert!(matches!(
        KernelMapCache::new().submanifold(&set, 259),
        Err(SparseError::UnsupportedKernel { .. })
    ));
    let mut out = [0.0f32; 2];
    assert!(matches!(
        lode_sparse::scatter_add_rows(&[1.0], &[2], 1, &mut out),
        Err(SparseError::LengthMismatch { .. })
    ));
    let dense = [0.0f32; 2];
    let grid = DenseGrid {
        batches: 1,
        origin: [1, 0, 0],
        dims: [1, 1, 2],
    };
    assert!(matches!(
        sparsify(&dense, 1, &grid, 2),
        Err(SparseError::InvalidParameter { .. })
    ));
    let other = CoordSet::new(&[c(0)], 2).unwrap();
    assert!(matches!(
        set.union(&other),
        Err(SparseError::StrideMismatch { .. })
    ));
    assert!(matches!(
        set.prune(&[true]),
        Err(SparseError::LengthMismatch { .. })
    ));
    assert!(map.check_sets(&set, &set.clone()).is_ok());
    assert!(matches!(
        map.check_sets(&set, &CoordSet::new(&[c(0), c(1), c(2)], 1).unwrap()),
        Err(SparseError::MapMismatch(_))
    ));
    let grid = DenseGrid {
        batches: 1,
        origin: [0, 0, 0],
        dims: [1, 1, 2],
    };
    assert!(matches!(
        densify(&set, &[0.0; 3], 1, &grid),
        Err(SparseError::OutOfRange { index: 2, .. })
    ));
    let e = lode_sparse::voxelize(&[0.0; 4], &lode_sparse::VoxelGrid::SEMANTIC_KITTI, 0).unwrap_err();
    assert!(matches!(e, SparseError::LengthMismatch { .. }));
}

#[test]
fn cache_reuses_maps_and_derived_sets() {
    let cache = KernelMapCache::new();
    let set = random_set(&mut rng(95), 1, 8, 0.3, 1);
    let a = cache.submanifold(&set, 3).unwrap();
    let b = cache.submanifold(&set.clone(), 3).unwrap();
    assert!(std::sync::Arc::ptr_eq(&a, &b));
    let (o2, m2) = cache.strided(&set, 2).unwrap();
    let (o3, m3) = cache.strided(&set, 3).unwrap();
    assert!(
        std::sync::Arc::ptr_eq(&o2, &o3),
        "k2 and k3 strided convs share the output set"
    );
    assert!(!std::sync::Arc::ptr_eq(&m2, &m3));
    let (p2, _) = cache.avg_pool(&set, 2).unwrap();
    assert!(std::sync::Arc::ptr_eq(&o2, &p2));
    let (g, gm) = cache.generative_transposed(&o2).unwrap();
    let (g2, gm2) = cache.generative_transposed(&o2).unwrap();
    assert!(std::sync::Arc::ptr_eq(&g, &g2) && std::sync::Arc::ptr_eq(&gm, &gm2));
    assert_eq!(gm.kind(), lode_sparse::MapKind::GenerativeTransposed);
    let t = cache.transposed_onto(&o2, &set, 2).unwrap();
    assert_eq!(t.num_pairs(), set.len());
    assert_eq!(cache.len(), 5);
    // A different set with equal coordinates is a different identity: a new map.
    let twin = CoordSet::new(&set.coords(), 1).unwrap();
    let c = cache.submanifold(&twin, 3).unwrap();
    assert!(!std::sync::Arc::ptr_eq(&a, &c));
    cache.clear();
    assert!(cache.is_empty());
}
