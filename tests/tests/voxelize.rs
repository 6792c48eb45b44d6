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
        assert!(
            got == want,
            "{} differs from the original's",
            name.to_string_lossy()
        );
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
    assert!(
        text.contains("wrote 2 frames") && text.contains("invalid"),
        "{text}"
    );
}

/// `--geometry-only` on an unlabelled copy of the real sequence writes exactly what the
/// voxelizer writes for the same scans all labelled 40, and refuses a labelled sequence.
#[test]
fn voxelize_geometry_only_is_one_class_for_every_point() {
    let Some(mini) = kitti_mini() else { return };
    let src = mini.join("sequences/00");
    let d = tempfile::tempdir().unwrap();
    let copy = |name: &str, labels: bool| {
        let seq = d.path().join(name);
        std::fs::create_dir_all(&seq).unwrap();
        for f in ["poses.txt", "calib.txt"] {
            std::fs::copy(src.join(f), seq.join(f)).unwrap();
        }
        std::os::unix::fs::symlink(src.join("velodyne"), seq.join("velodyne")).unwrap();
        if labels {
            std::fs::create_dir_all(seq.join("labels")).unwrap();
            for e in std::fs::read_dir(src.join("velodyne")).unwrap() {
                let p = e.unwrap().path();
                let points = std::fs::metadata(&p).unwrap().len() as usize / 16;
                let stem = p.file_stem().unwrap().to_string_lossy().to_string();
                let bytes: Vec<u8> = std::iter::repeat_n(40u32.to_le_bytes(), points)
                    .flatten()
                    .collect();
                std::fs::write(seq.join("labels").join(format!("{stem}.label")), bytes).unwrap();
            }
        }
        seq
    };
    let unlabelled = copy("unlabelled", false);
    let forty = copy("forty", true);
    let run = |seq: &std::path::Path, out: &str, extra: &[&str]| {
        let out = d.path().join(out);
        let mut args = vec![
            "voxelize",
            seq.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--jobs",
            "1",
        ];
        args.extend_from_slice(extra);
        (lode(&args), out.join("voxels"))
    };
    let (o, geometry) = run(&unlabelled, "g", &["--geometry-only"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("raw id 40"));
    let (o, labelled) = run(&forty, "f", &[]);
    assert!(o.status.success());
    let mut names: Vec<_> = std::fs::read_dir(&labelled)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    names.sort();
    assert_eq!(names.len(), 8, "frames 0 and 5, four files each");
    for n in &names {
        let (a, b) = (
            std::fs::read(geometry.join(n)).unwrap(),
            std::fs::read(labelled.join(n)).unwrap(),
        );
        assert!(a == b, "{} differs", n.to_string_lossy());
    }
    // Without the flag the unlabelled scans hold no class: no frame has a label ahead.
    let (o, _) = run(&unlabelled, "u", &["--json"]);
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["summary"]["frames"].as_array().unwrap().is_empty(), "{v}");
    let (o, _) = run(&forty, "e", &["--geometry-only"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("labels") && err.contains("--geometry-only"), "{err}");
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

/// `lode inspect` tells a real `.invalid` of the current layout from the same file written
/// as SemanticKITTI's first release did (every voxel at k + 1).
#[test]
fn inspect_tells_the_first_release_layout() {
    let Some(mini) = kitti_mini() else { return };
    let real = mini.join("sequences/00/voxels/000000.invalid");
    let inspect = |p: &std::path::Path| -> Value {
        serde_json::from_str(&lode_ok(&["inspect", "--json", p.to_str().unwrap()])).unwrap()
    };
    let v = inspect(&real);
    assert_eq!(v["first_release_layout"], false, "{v}");
    assert!(v["layer_fractions"][0].as_f64().unwrap() > 0.5);

    // Shift the whole bit stream by one voxel: what the first release's writer did.
    let bytes = std::fs::read(&real).unwrap();
    let mut shifted = vec![0u8; bytes.len()];
    for k in 0..bytes.len() * 8 - 1 {
        if bytes[k / 8] >> (7 - k % 8) & 1 == 1 {
            let j = k + 1;
            shifted[j / 8] |= 1 << (7 - j % 8);
        }
    }
    let d = tempfile::tempdir().unwrap();
    let old = d.path().join("000000.invalid");
    std::fs::write(&old, shifted).unwrap();
    assert_eq!(inspect(&old)["first_release_layout"], true);
    let text = lode_ok(&["inspect", old.to_str().unwrap()]);
    assert!(text.contains("FIRST release"), "{text}");
    // Other masks make no claim.
    let v = inspect(&mini.join("sequences/00/voxels/000000.bin"));
    assert!(v["first_release_layout"].is_null(), "{v}");
}
