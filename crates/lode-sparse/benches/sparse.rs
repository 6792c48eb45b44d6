//! Criterion benches on a real SemanticKITTI scan (`../shared/data/semantickitti-mini`).
//!
//! Names are fixed so that results can be compared over time (issue 4):
//! `kernel_map/submanifold_k3/kitti_{0.2m,0.05m}` (throughput = input voxels, so criterion
//! prints voxels per second; ns per voxel = 1e9 / that), `conv_fwd/submanifold_k3/c{32,64,128}/
//! kitti_0.05m`, `conv_bwd/submanifold_k3/c64/kitti_0.05m`, `conv_fwd/generative_t2/c32/
//! kitti_0.05m` (throughput = FLOPs, 2 x pairs x C_in x C_out, both gradients counted for the
//! backward, so criterion's "elem/s" is FLOP/s).
//!
//! `conv_isa/{cpu-avx512,cpu-avx2,cpu-portable}/{fwd,bwd}_c{16,64}/kitti_0.05m`: the same
//! submanifold convolution on each kernel set this CPU supports, side by side.
//!
//! The benches skip, with a message, when the data directory is absent.

use std::path::{Path, PathBuf};
use std::time::Duration;

use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};
use lode_sparse::{
    Backend, ConvGradsMut, ConvOperands, Coord, CoordSet, CpuBackend, Isa, KernelMap, VoxelGrid, voxelize,
};

fn data_dir() -> Option<PathBuf> {
    let p =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/semantickitti-mini/sequences/00");
    p.is_dir().then_some(p)
}

/// `voxels/000000.bin`: 256 x 256 x 32 bits, MSB first; voxel k = x * 8192 + y * 32 + z.
fn read_voxels(dir: &Path) -> Vec<Coord> {
    let bytes = std::fs::read(dir.join("voxels/000000.bin")).expect("voxels/000000.bin");
    assert_eq!(bytes.len(), 256 * 256 * 32 / 8, "voxels/000000.bin size");
    let mut v = Vec::new();
    for k in 0..256 * 256 * 32usize {
        if bytes[k / 8] >> (7 - k % 8) & 1 == 1 {
            v.push([0, (k / 8192) as i32, (k / 32 % 256) as i32, (k % 32) as i32]);
        }
    }
    v // k order is (x, y, z) order, so already sorted
}

/// `velodyne/000000.bin` (f32 x, y, z, remission) voxelised at 0.05 m on the completion grid.
fn read_scan_voxels(dir: &Path, voxel_size: f32) -> CoordSet {
    let bytes = std::fs::read(dir.join("velodyne/000000.bin")).expect("velodyne/000000.bin");
    let xyz: Vec<f32> = bytes
        .chunks_exact(16)
        .flat_map(|p| (0..3).map(move |a| f32::from_le_bytes(p[4 * a..4 * a + 4].try_into().unwrap())))
        .collect();
    voxelize(&xyz, &VoxelGrid::semantic_kitti_at(voxel_size), 0)
        .expect("voxelise")
        .set
}

fn features(n: usize, seed: u32) -> Vec<f32> {
    // A cheap deterministic pattern in [-1, 1); the kernels' speed does not depend on values.
    (0..n)
        .map(|i| {
            ((i as u32).wrapping_mul(2_654_435_761).wrapping_add(seed) >> 8) as f32 / (1u32 << 23) as f32
                - 1.0
        })
        .collect()
}

/// `group/name`: forward of the `ch -> ch` convolution `map` on `be` (throughput: FLOPs).
fn bench_fwd(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: String,
    be: &CpuBackend,
    map: &KernelMap,
    ch: usize,
    seed: u32,
) {
    let x = features(map.in_len() * ch, seed);
    let w = features(map.kernel_volume() * ch * ch, seed + 1);
    let mut y = vec![0.0f32; map.out_len() * ch];
    g.throughput(Throughput::Elements((2 * map.num_pairs() * ch * ch) as u64));
    g.bench_function(name, |b| {
        b.iter(|| {
            be.conv_forward(ConvOperands::new(map, &x, &w, ch, ch), &mut y)
                .unwrap()
        })
    });
}

/// `group/name`: both gradients of the `ch -> ch` convolution `map` on `be` (throughput:
/// 2 x the forward's FLOPs).
fn bench_bwd(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: String,
    be: &CpuBackend,
    map: &KernelMap,
    ch: usize,
    seed: u32,
) {
    let x = features(map.in_len() * ch, seed);
    let w = features(map.kernel_volume() * ch * ch, seed + 1);
    let gy = features(map.out_len() * ch, seed + 2);
    let mut gx = vec![0.0f32; x.len()];
    let mut gw = vec![0.0f32; w.len()];
    g.throughput(Throughput::Elements((4 * map.num_pairs() * ch * ch) as u64));
    g.bench_function(name, |b| {
        b.iter(|| {
            be.conv_backward(
                ConvOperands::new(map, &x, &w, ch, ch),
                &gy,
                ConvGradsMut {
                    input: Some(&mut gx),
                    weights: Some(&mut gw),
                },
            )
            .unwrap()
        })
    });
}

fn benches(c: &mut Criterion) {
    let Some(dir) = data_dir() else {
        eprintln!("lode-sparse benches: ../shared/data/semantickitti-mini not found, skipping");
        return;
    };
    let coarse = read_voxels(&dir);
    let fine = read_scan_voxels(&dir, 0.05);
    eprintln!(
        "kitti_0.2m: {} voxels; kitti_0.05m: {} voxels",
        coarse.len(),
        fine.len()
    );
    let be = CpuBackend::new();
    eprintln!(
        "backend: {}, {} rayon threads",
        be.name(),
        rayon::current_num_threads()
    );

    let mut g = c.benchmark_group("kernel_map");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    for (name, coords) in [("kitti_0.2m", coarse.clone()), ("kitti_0.05m", fine.coords())] {
        g.throughput(Throughput::Elements(coords.len() as u64));
        // A fresh set per iteration, so the hash table build is part of the measurement.
        g.bench_function(format!("submanifold_k3/{name}"), |b| {
            b.iter_batched(
                || CoordSet::new(&coords, 1).unwrap(),
                |set| KernelMap::submanifold(&set, 3).unwrap(),
                BatchSize::LargeInput,
            )
        });
    }
    g.finish();

    let sub = KernelMap::submanifold(&fine, 3).unwrap();
    eprintln!(
        "submanifold k3 on kitti_0.05m: {} pairs ({:.1} per voxel)",
        sub.num_pairs(),
        sub.num_pairs() as f64 / fine.len() as f64
    );
    let mut g = c.benchmark_group("conv_fwd");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    for ch in [32usize, 64, 128] {
        bench_fwd(
            &mut g,
            format!("submanifold_k3/c{ch}/kitti_0.05m"),
            &be,
            &sub,
            ch,
            1,
        );
    }
    let (parents, _) = fine.downsample(2).unwrap();
    let (_, gen_map) = KernelMap::generative_transposed(&parents).unwrap();
    eprintln!(
        "generative t2 from {} stride-2 voxels: {} outputs",
        parents.len(),
        gen_map.out_len()
    );
    bench_fwd(
        &mut g,
        "generative_t2/c32/kitti_0.05m".into(),
        &be,
        &gen_map,
        32,
        3,
    );
    g.finish();

    let mut g = c.benchmark_group("conv_bwd");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    // Both gradients: 2 x (2 x pairs x C_in x C_out).
    bench_bwd(&mut g, "submanifold_k3/c64/kitti_0.05m".into(), &be, &sub, 64, 5);
    g.finish();

    // The kernel sets side by side (the shipped model's widths are 8 to 64).
    let mut g = c.benchmark_group("conv_isa");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(2));
    for isa in [Isa::Avx512, Isa::Avx2, Isa::Portable]
        .into_iter()
        .filter(|i| i.supported())
    {
        let be = CpuBackend::with_isa(isa);
        for ch in [16usize, 64] {
            bench_fwd(
                &mut g,
                format!("{}/fwd_c{ch}/kitti_0.05m", be.name()),
                &be,
                &sub,
                ch,
                8,
            );
            bench_bwd(
                &mut g,
                format!("{}/bwd_c{ch}/kitti_0.05m", be.name()),
                &be,
                &sub,
                ch,
                8,
            );
        }
    }
    g.finish();
}

criterion_group!(sparse, benches);
criterion_main!(sparse);
