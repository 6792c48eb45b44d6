//! `voxelize_sequence` against the original SemanticKITTI voxelizer: every file it wrote for
//! the real sequence 00 of `../shared/data/semantickitti-mini` (`../shared/data/voxelizer-oracle`)
//! must come out byte for byte.

mod common;

use std::collections::BTreeSet;
use std::path::Path;

use lode_data::voxelize::{VoxelizeConfig, voxelize_sequence};

fn file_names(dir: &Path) -> BTreeSet<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| !n.starts_with('.'))
        .collect()
}

/// Differing voxels (bits, or u16 labels) between two files of the same kind.
fn differing_voxels(name: &str, a: &[u8], b: &[u8]) -> usize {
    if a.len() != b.len() {
        return usize::MAX;
    }
    if name.ends_with(".label") {
        a.chunks_exact(2)
            .zip(b.chunks_exact(2))
            .filter(|(x, y)| x != y)
            .count()
    } else {
        a.iter().zip(b).map(|(x, y)| (x ^ y).count_ones() as usize).sum()
    }
}

#[test]
fn matches_the_original_bit_for_bit() {
    let Some(mini) = common::kitti_mini() else { return };
    let Some(oracle) = common::shared_data("voxelizer-oracle", "sequences/00/voxels") else {
        return;
    };
    let want_dir = oracle.join("sequences/00/voxels");
    let out = tempfile::tempdir().unwrap();
    let t0 = std::time::Instant::now();
    let summary = voxelize_sequence(
        mini.join("sequences/00"),
        out.path(),
        &VoxelizeConfig::default(),
        &|_, _| {},
    )
    .unwrap();
    eprintln!(
        "voxelized {} frames in {:.1} s",
        summary.frames.len(),
        t0.elapsed().as_secs_f64()
    );
    let frames: Vec<usize> = summary.frames.iter().map(|f| f.frame).collect();
    assert_eq!(frames, [0, 5]);
    assert!(summary.skipped.is_empty());

    let got_dir = out.path().join("voxels");
    let want = file_names(&want_dir);
    assert_eq!(want.len(), 8, "the oracle holds 2 frames x 4 files");
    assert_eq!(file_names(&got_dir), want, "the same files");
    let mut report = Vec::new();
    for name in &want {
        let a = std::fs::read(got_dir.join(name)).unwrap();
        let b = std::fs::read(want_dir.join(name)).unwrap();
        let d = differing_voxels(name, &a, &b);
        if d != 0 {
            report.push(format!("{name}: {d} voxels differ"));
        }
    }
    assert!(
        report.is_empty(),
        "differences from the original:\n{}",
        report.join("\n")
    );
}
