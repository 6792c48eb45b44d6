//! `lode complete` on a real SemanticKITTI input with the shipped model: the default query
//! region writes exactly the prediction of `--full-grid` (the reference's every-voxel query),
//! and `--band` writes a prediction that only keeps voxels near the pruning's.

use lode_e2e::{kitti_mini, lode_ok};

fn complete(input: &std::path::Path, out: &std::path::Path, extra: &[&str]) -> Vec<u8> {
    let mut args = vec![
        "complete",
        input.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--threshold",
        "0.004",
    ];
    args.extend_from_slice(extra);
    lode_ok(&args);
    std::fs::read(out.join("000000.label")).unwrap()
}

#[test]
fn default_region_writes_the_full_grid_prediction() {
    let Some(mini) = kitti_mini() else { return };
    let input = mini.join("sequences/00/voxels/000000.bin");
    let d = tempfile::tempdir().unwrap();
    let fast = complete(&input, &d.path().join("fast"), &[]);
    let full = complete(&input, &d.path().join("full"), &["--full-grid"]);
    let band = complete(&input, &d.path().join("band"), &["--band", "2"]);
    assert_eq!(fast.len(), 256 * 256 * 32 * 2);
    let occupied = |b: &[u8]| b.chunks(2).filter(|c| c != &[0, 0]).count();
    assert!(occupied(&full) > 10_000, "the shipped model completes the scan");
    assert!(fast == full, "default and --full-grid predictions differ");
    // The band keeps a subset of the full grid's voxels.
    let extra = band
        .chunks(2)
        .zip(full.chunks(2))
        .filter(|(b, f)| b != &[0, 0] && f == &[0, 0])
        .count();
    assert_eq!(extra, 0);
    assert!(occupied(&band) > 0 && occupied(&band) <= occupied(&full));
}
