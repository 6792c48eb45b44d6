//! `voxelize/frame_70_scans`: one frame of `lode voxelize` with its full 70-scan window,
//! single-threaded (the original tool is), from reading the scans to the four volumes.
//!
//! The real sequence 00 of `../shared/data/semantickitti-mini` has 10 scans; the window needs
//! 71. The bench sequence (in a temporary directory, files linked, not copied) repeats the
//! 10 real scans with their labels 8 times, each repetition moved forward by the real
//! trajectory's displacement over 10 scans (pose 10 minus pose 0 of `poses.txt`, which holds
//! the whole sequence): 80 scans whose origins advance along the street like a real drive,
//! so the walks towards the 70 following origins do the work of a real frame. Skips with a
//! message when the shared data is absent.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use criterion::{Criterion, criterion_group, criterion_main};
use lode_data::voxelize::{VoxelizeConfig, VoxelizerInput, voxelize_frame};

/// Builds the 80-scan bench sequence under `dir` from the real mini sequence `src`.
fn cycled_sequence(src: &Path, dir: &Path) {
    let rows: Vec<Vec<f64>> = std::fs::read_to_string(src.join("poses.txt"))
        .unwrap()
        .lines()
        .take(11)
        .map(|l| l.split_whitespace().map(|t| t.parse().unwrap()).collect())
        .collect();
    let step: Vec<f64> = [3, 7, 11].iter().map(|&i| rows[10][i] - rows[0][i]).collect();
    std::fs::create_dir_all(dir.join("velodyne")).unwrap();
    std::fs::create_dir_all(dir.join("labels")).unwrap();
    let mut poses = String::new();
    for s in 0..80 {
        let (lap, real) = (s / 10, s % 10);
        for (sub, ext) in [("velodyne", "bin"), ("labels", "label")] {
            let from = src.join(sub).join(format!("{real:06}.{ext}"));
            std::os::unix::fs::symlink(from, dir.join(sub).join(format!("{s:06}.{ext}"))).unwrap();
        }
        let mut row = rows[real].clone();
        for (k, &i) in [3, 7, 11].iter().enumerate() {
            row[i] += lap as f64 * step[k];
        }
        let line: Vec<String> = row.iter().map(|v| format!("{v:e}")).collect();
        writeln!(poses, "{}", line.join(" ")).unwrap();
    }
    std::fs::write(dir.join("poses.txt"), poses).unwrap();
    std::fs::copy(src.join("calib.txt"), dir.join("calib.txt")).unwrap();
}

fn frame_70_scans(c: &mut Criterion) {
    let src = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/semantickitti-mini/sequences/00");
    if !src.is_dir() {
        eprintln!("skipping voxelize benches: {} not found", src.display());
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let seq = tmp.path().join("00");
    cycled_sequence(&src, &seq);
    let input = VoxelizerInput::open(&seq).unwrap();
    let cfg = VoxelizeConfig::default();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();

    let mut g = c.benchmark_group("voxelize");
    g.sample_size(10);
    g.bench_function("frame_70_scans", |b| {
        b.iter(|| {
            pool.install(|| {
                voxelize_frame(&input, &cfg, 0)
                    .unwrap()
                    .expect("frame 0 is labelled")
            })
        })
    });
    g.finish();
}

criterion_group!(benches, frame_70_scans);
criterion_main!(benches);
