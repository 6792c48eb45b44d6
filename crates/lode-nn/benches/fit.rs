//! `fit/siren_iteration`: one iteration of the SIREN baseline at 32,768 points (16,384 scan
//! points, 16,384 uniform points): batch drawing, forward with grad_x f, the SDF losses, their
//! gradients (the fused SDF step, as `lode fit` runs it) and Adam, f32 on the CPU;
//! `fit/siren_iteration_graph` is the same with the candle graph and one backward.
//! `fit/ff_iteration(_graph)` is Fourier Features the same way, `fit/digs_divergence_iteration`
//! one DiGS iteration while its divergence term is on (the fused forward-mode engine; `_graph`:
//! the jets and one backward), each at its configuration's defaults. The scan is a real voxelised frame from
//! `../shared/data/semantickitti-mini` when present (a synthetic plane otherwise).

use candle_core::{DType, Device};
use criterion::{Criterion, criterion_group, criterion_main};
use lode_geom::VoxelGrid;
use lode_nn::{
    Adam, AdamConfig, BaselineConfig, BaselineNet, FitBatch, Method, ScanPoints, baseline_loss, fit_gradients,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn scan(config: &BaselineConfig) -> ScanPoints {
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/semantickitti-mini/sequences/00/voxels/000000.bin");
    let occupied = match lode_data::read_voxel_bits(&path) {
        Ok(bits) => bits,
        Err(_) => {
            eprintln!("{} not found: benchmarking on a synthetic plane", path.display());
            (0..grid.len()).map(|k| k % 32 == 4).collect()
        }
    };
    ScanPoints::from_voxels(&occupied, &grid, &config.fit)
}

fn bench(c: &mut Criterion) {
    let dev = Device::Cpu;
    let mut group = c.benchmark_group("fit");
    group.sample_size(10);
    for (method, name, divergence) in [
        (Method::Siren, "siren_iteration", 0.0),
        (Method::Ff, "ff_iteration", 0.0),
        (Method::Digs, "digs_divergence_iteration", 100.0),
    ] {
        let mut config = BaselineConfig::for_method(method);
        config.fit.on_surface = 16_384;
        config.fit.off_surface = 16_384;
        let scan = scan(&config);
        for fused in [true, false] {
            let net = BaselineNet::new(&config, 0, DType::F32, &dev).unwrap();
            let mut adam = Adam::new(net.vars(), &AdamConfig::default()).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            let label = if fused {
                name.to_string()
            } else {
                format!("{name}_graph")
            };
            group.bench_function(label, |b| {
                b.iter(|| {
                    let batch = FitBatch::draw(&scan, &config.fit, &mut rng, DType::F32, &dev).unwrap();
                    let grads = if fused {
                        fit_gradients(&net, &batch, &config, divergence).unwrap().grads
                    } else {
                        baseline_loss(&net, &batch, &config, divergence)
                            .unwrap()
                            .total
                            .backward()
                            .unwrap()
                    };
                    adam.step(&grads).unwrap();
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
