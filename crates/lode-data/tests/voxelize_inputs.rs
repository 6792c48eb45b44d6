//! `voxelize_sequence` on small hand-made sequences: its errors name the file and the fault,
//! it never writes into its input, it skips unlabelled frames like the original, and its
//! bytes do not depend on the number of threads.

use std::path::Path;

use lode_data::voxelize::{VoxelizeConfig, voxelize_sequence};
use lode_data::{Calib, DataError, PointLabels, write_calib, write_point_labels, write_poses, write_scan};
use lode_geom::Transform;

/// A sequence of `n` scans driving 1 m a scan along lidar x: a wall 20 m ahead, ground
/// points, labels `label` (0 = unlabelled).
fn make_sequence(dir: &Path, n: usize, label: u16) {
    let tr = Calib::nominal_tr();
    let mut poses = Vec::new();
    for s in 0..n {
        let mut points = Vec::new();
        for i in 0..40 {
            for j in 0..10 {
                // Wall at x = 20 - s (it stays put while the car moves), ground at z = -1.7.
                points.push([20.0 - s as f32, -4.0 + 0.2 * i as f32, -1.5 + 0.3 * j as f32]);
                points.push([5.0 + 0.4 * j as f32, -4.0 + 0.2 * i as f32, -1.7]);
            }
        }
        let remission = vec![0.5; points.len()];
        write_scan(dir.join(format!("velodyne/{s:06}.bin")), &points, &remission).unwrap();
        let labels = PointLabels {
            semantic: vec![label; points.len()],
            instance: vec![0; points.len()],
        };
        write_point_labels(dir.join(format!("labels/{s:06}.label")), &labels).unwrap();
        let lidar = Transform::from_yaw_translation(0.0, [s as f64, 0.0, 0.0]);
        poses.push(lode_data::camera_pose_from_lidar(&lidar, &tr));
    }
    write_poses(dir.join("poses.txt"), &poses).unwrap();
    write_calib(dir.join("calib.txt"), &Calib::with_tr(tr)).unwrap();
}

fn small_config() -> VoxelizeConfig {
    VoxelizeConfig {
        past_scans: 4,
        stride_num: 2,
        ..VoxelizeConfig::default()
    }
}

fn run(seq: &Path, out: &Path) -> lode_data::Result<lode_data::voxelize::VoxelizeSummary> {
    voxelize_sequence(seq, out, &small_config(), &|_, _| {})
}

#[test]
fn missing_tr_line() {
    let d = tempfile::tempdir().unwrap();
    make_sequence(d.path(), 3, 40);
    let calib = Calib {
        entries: Calib::with_tr(Calib::nominal_tr())
            .entries
            .into_iter()
            .filter(|(n, _)| n != "Tr")
            .collect(),
    };
    write_calib(d.path().join("calib.txt"), &calib).unwrap();
    let e = run(d.path(), &d.path().join("../out-tr")).unwrap_err();
    let m = e.to_string();
    assert!(m.contains("calib.txt") && m.contains("Tr"), "{m}");
}

#[test]
fn missing_poses() {
    let d = tempfile::tempdir().unwrap();
    make_sequence(d.path(), 3, 40);
    let text = std::fs::read_to_string(d.path().join("poses.txt")).unwrap();
    let two: Vec<&str> = text.lines().take(2).collect();
    std::fs::write(d.path().join("poses.txt"), two.join("\n")).unwrap();
    let out = tempfile::tempdir().unwrap();
    let m = run(d.path(), out.path()).unwrap_err().to_string();
    assert!(
        m.contains("poses.txt") && m.contains("2 poses for 3 scans"),
        "{m}"
    );
    std::fs::remove_file(d.path().join("poses.txt")).unwrap();
    let e = run(d.path(), out.path()).unwrap_err();
    assert!(
        matches!(e, DataError::Missing { .. }) && e.to_string().contains("poses.txt"),
        "{e}"
    );
}

#[test]
fn label_count_mismatch() {
    let d = tempfile::tempdir().unwrap();
    make_sequence(d.path(), 3, 40);
    let labels = PointLabels {
        semantic: vec![40; 7],
        instance: vec![0; 7],
    };
    write_point_labels(d.path().join("labels/000002.label"), &labels).unwrap();
    let out = tempfile::tempdir().unwrap();
    let m = run(d.path(), out.path()).unwrap_err().to_string();
    assert!(
        m.contains("000002.label") && m.contains("count mismatch") && m.contains("7 labels"),
        "{m}"
    );
    assert!(
        !out.path().join("voxels/000000.bin").exists(),
        "nothing written before the check"
    );
}

#[test]
fn never_writes_into_its_input() {
    let d = tempfile::tempdir().unwrap();
    make_sequence(d.path(), 3, 40);
    std::fs::remove_file(d.path().join("labels/000001.label")).unwrap();
    let before = listing(d.path());
    for out in [
        d.path().to_path_buf(),
        d.path().join("voxels-out"),
        d.path().join("labels/x"),
    ] {
        let m = run(d.path(), &out).unwrap_err().to_string();
        assert!(m.contains("inside the input"), "{m}");
    }
    // A scan without labels is read as unlabelled; no label file appears (the original
    // writes one into its input).
    let out = tempfile::tempdir().unwrap();
    let s = run(d.path(), out.path()).unwrap();
    assert_eq!(s.missing_labels, 1);
    assert_eq!(listing(d.path()), before);
}

fn listing(dir: &Path) -> Vec<String> {
    let mut v = Vec::new();
    for sub in ["", "velodyne", "labels"] {
        for e in std::fs::read_dir(dir.join(sub)).unwrap() {
            v.push(format!("{sub}/{}", e.unwrap().file_name().to_string_lossy()));
        }
    }
    v.sort();
    v
}

#[test]
fn unlabelled_frames_are_skipped() {
    let d = tempfile::tempdir().unwrap();
    make_sequence(d.path(), 5, 0);
    let out = tempfile::tempdir().unwrap();
    let s = run(d.path(), out.path()).unwrap();
    assert!(s.frames.is_empty());
    assert_eq!(s.skipped, [0, 2, 4]);
    assert_eq!(std::fs::read_dir(out.path().join("voxels")).unwrap().count(), 0);
}

#[test]
fn same_bytes_for_any_thread_count() {
    let d = tempfile::tempdir().unwrap();
    make_sequence(d.path(), 9, 50);
    let mut outputs = Vec::new();
    for threads in [1, 3] {
        let out = tempfile::tempdir().unwrap();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let s = pool.install(|| run(d.path(), out.path())).unwrap();
        let frames: Vec<usize> = s.frames.iter().map(|f| f.frame).collect();
        assert_eq!(frames, [0, 2, 4, 6, 8]);
        // The wall is in every frame's input and target; what is behind it is invalid.
        assert!(
            s.frames
                .iter()
                .all(|f| f.input_voxels > 0 && f.invalid_voxels > 0),
            "{s:?}"
        );
        let mut bytes = Vec::new();
        for f in &frames {
            for ext in ["bin", "label", "invalid", "occluded"] {
                bytes.push(std::fs::read(out.path().join(format!("voxels/{f:06}.{ext}"))).unwrap());
            }
        }
        outputs.push(bytes);
    }
    assert!(outputs[0] == outputs[1], "1 and 3 threads wrote different bytes");
}
