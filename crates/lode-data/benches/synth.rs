//! Benchmarks of the synthetic SemanticKITTI generator, on its default configuration.
//!
//! - `synth/raycast_scan`: one HDL-64E revolution (64 x 2160 rays) against the street scene
//!   of sequence 0, frame 0; throughput in rays.
//! - `synth/ground_truth_frame`: the completion ground truth of frame 0 by the voxelizer from
//!   its full window of scans (the frame's own and the 70 following ones), already simulated
//!   and held in memory, on the current rayon pool's one thread per frame.
//!
//! One 5th frame in `lode synth` costs one `ground_truth_frame` plus five `raycast_scan`s.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use lode_data::synth::{SequenceSim, SimScans, SynthConfig};
use lode_geom::Bvh;
use rayon::prelude::*;

fn synth(c: &mut Criterion) {
    let cfg = SynthConfig {
        frames: 30,
        ..SynthConfig::default()
    };
    let sim = SequenceSim::new(&cfg, 0);
    let mut g = c.benchmark_group("synth");
    g.sample_size(10);

    let pose = sim.lidar_pose(0);
    let dynamic = Bvh::new(sim.world().movers_at(0.0));
    let rays = cfg.sensor.azimuth_steps * cfg.sensor.elevations_deg.len();
    g.throughput(Throughput::Elements(rays as u64));
    g.bench_function("raycast_scan", |b| {
        b.iter(|| lode_data::synth::simulate_scan(sim.world(), &dynamic, &pose, &cfg.sensor, 1))
    });

    let frames: Vec<usize> = sim.window(0).collect();
    let mut scans = SimScans::new(sim.scans());
    for (f, scan) in frames.par_iter().map(|&f| (f, sim.scan(f))).collect::<Vec<_>>() {
        scans.insert(f, scan);
    }
    let poses = sim.voxelizer_poses().unwrap();
    g.throughput(Throughput::Elements(1));
    g.bench_function("ground_truth_frame", |b| {
        b.iter(|| sim.truth(&poses, &scans, 0).unwrap())
    });
    g.finish();
}

criterion_group!(benches, synth);
criterion_main!(benches);
