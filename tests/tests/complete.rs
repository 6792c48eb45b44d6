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

/// The background field is cached per checkpoint: a second run reads it and writes the same
/// prediction, and a damaged cache file is recomputed, not trusted.
#[test]
fn background_cache_is_reused_and_a_damaged_one_recomputed() {
    let Some(mini) = kitti_mini() else { return };
    let input = mini.join("sequences/00/voxels/000000.bin");
    let d = tempfile::tempdir().unwrap();
    let cache = d.path().join("cache");
    let run = |out: &str| {
        let o = std::process::Command::new(lode_e2e::lode_bin())
            .args(["complete", input.to_str().unwrap(), "--out"])
            .arg(d.path().join(out))
            .env("LODE_CACHE_DIR", &cache)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        (
            std::fs::read(d.path().join(out).join("000000.label")).unwrap(),
            String::from_utf8_lossy(&o.stderr).to_string(),
        )
    };
    let (first, log) = run("a");
    assert!(
        log.contains("background field"),
        "first run computes and caches it: {log}"
    );
    let files: Vec<_> = std::fs::read_dir(&cache)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    assert_eq!(std::fs::metadata(&files[0]).unwrap().len(), 256 * 256 * 32 * 4);
    let (second, log) = run("b");
    assert!(
        !log.contains("computed the model's background"),
        "second run reads the cache: {log}"
    );
    assert!(first == second);
    std::fs::write(&files[0], [0u8; 100]).unwrap();
    let (third, log) = run("c");
    assert!(
        log.contains("computed the model's background"),
        "damaged cache recomputed: {log}"
    );
    assert!(first == third);
}
