//! `voxel_io/read_frame`: reading one frame's `.bin` + `.invalid` + `.label`.
//!
//! The real `.bin` and `.invalid` of `../shared/data/semantickitti-mini` frame 000000, with a
//! `.label` volume written next to copies of them (the mini set has no ground truth): every
//! occupied input voxel labelled road, so the file has the real size and a realistic
//! byte pattern. Skips with a message when the shared data is absent.

use std::path::PathBuf;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use lode_data::{VoxelFrame, read_voxel_bits, write_voxel_bits, write_voxel_labels};

fn read_frame(c: &mut Criterion) {
    let src = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/semantickitti-mini/sequences/00");
    if !src.is_dir() {
        eprintln!("skipping voxel_io benches: {} not found", src.display());
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("00");
    let input = read_voxel_bits(src.join("voxels/000000.bin")).unwrap();
    let invalid = read_voxel_bits(src.join("voxels/000000.invalid")).unwrap();
    write_voxel_bits(seq.join("voxels/000000.bin"), &input).unwrap();
    write_voxel_bits(seq.join("voxels/000000.invalid"), &invalid).unwrap();
    let labels: Vec<u16> = input.iter().map(|&b| if b { 40 } else { 0 }).collect();
    write_voxel_labels(seq.join("voxels/000000.label"), &labels).unwrap();

    let mut g = c.benchmark_group("voxel_io");
    g.throughput(Throughput::Elements(1));
    g.bench_function("read_frame", |b| {
        b.iter(|| {
            let f = VoxelFrame::read(&seq, 0).unwrap();
            assert!(f.labels.is_some());
            f
        })
    });
    g.finish();
}

criterion_group!(benches, read_frame);
criterion_main!(benches);
