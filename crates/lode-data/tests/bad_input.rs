//! Every malformed input gives a typed error that names the file and what was wrong.

use std::path::Path;

use lode_data::{
    DataError, read_calib, read_labelled_scan, read_point_labels, read_poses, read_scan, read_times,
    read_voxel_bits, read_voxel_labels, write_scan,
};

fn write(path: &Path, bytes: &[u8]) {
    std::fs::write(path, bytes).unwrap();
}

fn msg(e: &DataError) -> String {
    e.to_string()
}

#[test]
fn truncated_scan() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("000000.bin");
    write(&p, &[0u8; 16 * 3 + 5]);
    let e = read_scan(&p).unwrap_err();
    assert!(matches!(e, DataError::WrongSize { found: 53, .. }), "{e:?}");
    assert!(
        msg(&e).contains("000000.bin") && msg(&e).contains("multiple of 16"),
        "{e}"
    );
}

#[test]
fn empty_scan() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("000001.bin");
    write(&p, &[]);
    let e = read_scan(&p).unwrap_err();
    assert!(
        msg(&e).contains("000001.bin") && msg(&e).contains("empty scan"),
        "{e}"
    );
}

#[test]
fn all_nan_scan_is_empty() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("000002.bin");
    let mut b = Vec::new();
    for v in [f32::NAN, 1.0, 2.0, 0.5, 1.0, f32::INFINITY, 2.0, 0.5] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    write(&p, &b);
    let e = read_scan(&p).unwrap_err();
    assert!(msg(&e).contains("all 2 points have NaN or infinite"), "{e}");
}

#[test]
fn nan_points_dropped_with_labels_aligned() {
    let d = tempfile::tempdir().unwrap();
    let s = d.path().join("000003.bin");
    let l = d.path().join("000003.label");
    let mut b = Vec::new();
    for v in [1.0f32, 0.0, 0.0, 0.1, f32::NAN, 0.0, 0.0, 0.1, 3.0, 0.0, 0.0, 0.1] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    write(&s, &b);
    let mut lb = Vec::new();
    for v in [40u32, 10, 50] {
        lb.extend_from_slice(&v.to_le_bytes());
    }
    write(&l, &lb);
    let (scan, labels) = read_labelled_scan(&s, &l).unwrap();
    assert_eq!(scan.dropped_non_finite, vec![1]);
    assert_eq!(labels.semantic, vec![40, 50]);
    // Labels for a different number of points.
    write(&l, &lb[..8]);
    let e = read_labelled_scan(&s, &l).unwrap_err();
    assert!(
        msg(&e).contains("000003.label") && msg(&e).contains("2 labels for a scan of 3 points"),
        "{e}"
    );
}

#[test]
fn writer_refuses_non_finite_points() {
    let d = tempfile::tempdir().unwrap();
    let e = write_scan(d.path().join("x.bin"), &[[0.0, f32::NAN, 0.0]], &[0.0]).unwrap_err();
    assert!(msg(&e).contains("not finite"), "{e}");
}

#[test]
fn truncated_point_labels() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("000000.label");
    write(&p, &[0u8; 7]);
    let e = read_point_labels(&p).unwrap_err();
    assert!(
        msg(&e).contains("000000.label") && msg(&e).contains("found 7 bytes"),
        "{e}"
    );
}

#[test]
fn voxel_files_of_wrong_size() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("000000.invalid");
    write(&p, &[0u8; 1000]);
    let e = read_voxel_bits(&p).unwrap_err();
    assert!(
        matches!(&e, DataError::WrongSize { expected, found: 1000, .. } if expected == "262144 bytes"),
        "{e:?}"
    );
    let p = d.path().join("000000.label");
    write(&p, &[0u8; 262_144]);
    let e = read_voxel_labels(&p).unwrap_err();
    assert!(
        msg(&e).contains("expected 4194304 bytes, found 262144 bytes"),
        "{e}"
    );
}

#[test]
fn missing_file_is_named() {
    let e = read_voxel_bits("/nonexistent/voxels/000000.bin").unwrap_err();
    assert!(matches!(e, DataError::Missing { .. }), "{e:?}");
    assert!(msg(&e).contains("/nonexistent/voxels/000000.bin"), "{e}");
}

#[test]
fn malformed_poses() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("poses.txt");
    let good = "1 0 0 0 0 1 0 0 0 0 1 0\n";
    write(&p, format!("{good}1 0 0 0 0 1 0 0 0 0 1\n").as_bytes());
    let e = read_poses(&p).unwrap_err();
    assert!(matches!(e, DataError::Parse { line: 2, .. }), "{e:?}");
    assert!(
        msg(&e).contains("poses.txt:2") && msg(&e).contains("found 11"),
        "{e}"
    );
    write(&p, format!("{good}1 0 0 0 0 1 0 x 0 0 1 0\n").as_bytes());
    assert!(msg(&read_poses(&p).unwrap_err()).contains("found \"x\""));
    write(&p, format!("{good}1 0 0 nan 0 1 0 0 0 0 1 0\n").as_bytes());
    assert!(msg(&read_poses(&p).unwrap_err()).contains("not finite"));
    write(&p, format!("{good}1 0 0 0 0 1 0 0 0 0 1 0 5\n").as_bytes());
    assert!(msg(&read_poses(&p).unwrap_err()).contains("found more"));
    write(&p, format!("{good}\n{good}").as_bytes());
    assert!(
        matches!(read_poses(&p).unwrap_err(), DataError::Parse { line: 2, .. }),
        "a blank line inside"
    );
}

#[test]
fn malformed_calib() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("calib.txt");
    write(&p, b"P0: 1 0 0 0 0 1 0 0 0 0 1 0\n");
    let e = read_calib(&p).unwrap_err();
    assert!(msg(&e).contains("calib.txt") && msg(&e).contains("Tr"), "{e}");
    write(&p, b"P0 1 0 0 0 0 1 0 0 0 0 1 0\n");
    let e = read_calib(&p).unwrap_err();
    assert!(matches!(e, DataError::Parse { line: 1, .. }), "{e:?}");
    write(&p, b"Tr: 1 0 0 0 0 1 0 0 0 0 1\n");
    assert!(msg(&read_calib(&p).unwrap_err()).contains("calib.txt:1"));
    write(&p, b"Tr: 0 0 0 0 0 0 0 0 0 0 0 0\n");
    assert!(msg(&read_calib(&p).unwrap_err()).contains("singular"));
}

#[test]
fn malformed_times() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("times.txt");
    write(&p, b"0.0\n0.1\nabc\n");
    assert!(matches!(
        read_times(&p).unwrap_err(),
        DataError::Parse { line: 3, .. }
    ));
    write(&p, b"0.0\n0.2\n0.1\n");
    assert!(msg(&read_times(&p).unwrap_err()).contains("backwards"));
}
