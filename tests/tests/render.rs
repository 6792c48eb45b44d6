//! `lode render` draws scans and voxel volumes, and refuses what it cannot draw.

use lode_e2e::{kitti_mini, lode, lode_ok};

fn png_size(path: &std::path::Path) -> (u32, u32) {
    let b = std::fs::read(path).unwrap();
    assert_eq!(&b[..8], b"\x89PNG\r\n\x1a\n", "a PNG file");
    let be = |o: usize| u32::from_be_bytes(b[o..o + 4].try_into().unwrap());
    (be(16), be(20))
}

#[test]
fn render_real_scan_and_voxels() {
    let Some(dir) = kitti_mini() else { return };
    let d = tempfile::tempdir().unwrap();
    let seq = dir.join("sequences/00");
    for (input, name) in [
        ("velodyne/000000.bin", "scan.png"),
        ("voxels/000000.bin", "voxels.png"),
        ("voxels/000000.invalid", "invalid.png"),
    ] {
        let out = d.path().join(name);
        lode_ok(&[
            "render",
            seq.join(input).to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        let (w, h) = png_size(&out);
        assert_eq!(w, 512, "{name}: 256 voxels at scale 2");
        assert!(h > 512, "{name}: the grid plus a legend");
    }
    let bad = d.path().join("x.txt");
    std::fs::write(&bad, "hello").unwrap();
    let out = lode(&[
        "render",
        bad.to_str().unwrap(),
        "--out",
        d.path().join("y.png").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot render"));
}
