//! `lode voxelize` on the real sequence 00 of `../shared/data/semantickitti-mini`: the files
//! of the original SemanticKITTI voxelizer (`../shared/data/voxelizer-oracle`), byte for
//! byte, with the shipped configuration and one thread; and its errors.

use lode_e2e::{kitti_mini, lode, lode_ok, workspace_root};
use serde_json::Value;

#[test]
fn voxelize_real_sequence_like_the_original() {
    let Some(mini) = kitti_mini() else { return };
    let oracle = workspace_root().join("../shared/data/voxelizer-oracle/sequences/00/voxels");
    if !oracle.is_dir() {
        assert!(
            std::env::var("LODE_REQUIRE_SHARED_DATA").as_deref() != Ok("1"),
            "LODE_REQUIRE_SHARED_DATA=1 but {} is missing",
            oracle.display()
        );
        eprintln!("skipping: {} not found", oracle.display());
        return;
    }
    let out = tempfile::tempdir().unwrap();
    let config = workspace_root().join("configs/voxelize-semantickitti.toml");
    let v: Value = serde_json::from_str(&lode_ok(&[
        "voxelize",
        mini.join("sequences/00").to_str().unwrap(),
        "--out",
        out.path().to_str().unwrap(),
        "--config",
        config.to_str().unwrap(),
        "--jobs",
        "1",
        "--json",
    ]))
    .unwrap();
    assert_eq!(v["threads"], 1);
    let frames: Vec<u64> = v["summary"]["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["frame"].as_u64().unwrap())
        .collect();
    assert_eq!(frames, [0, 5]);
    let mut compared = 0;
    for e in std::fs::read_dir(&oracle).unwrap() {
        let name = e.unwrap().file_name();
        let want = std::fs::read(oracle.join(&name)).unwrap();
        let got = std::fs::read(out.path().join("voxels").join(&name)).unwrap();
        assert!(got == want, "{} differs from the original's", name.to_string_lossy());
        compared += 1;
    }
    assert_eq!(compared, 8);
    assert_eq!(std::fs::read_dir(out.path().join("voxels")).unwrap().count(), 8);

    // The text summary.
    let text = lode_ok(&[
        "voxelize",
        mini.join("sequences/00").to_str().unwrap(),
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert!(text.contains("wrote 2 frames") && text.contains("invalid"), "{text}");
}

#[test]
fn voxelize_errors_are_clear() {
    let d = tempfile::tempdir().unwrap();
    let cfg = d.path().join("bad.toml");
    std::fs::write(&cfg, "voxel_size = -0.2\n").unwrap();
    let out = lode(&[
        "voxelize",
        d.path().to_str().unwrap(),
        "--out",
        d.path().join("out").to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml") && err.contains("voxel_size"), "{err}");

    let out = lode(&[
        "voxelize",
        d.path().to_str().unwrap(),
        "--out",
        d.path().join("out").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("velodyne"), "{err}");
}
