//! Our readers against independently computed statistics of real SemanticKITTI files.

mod common;

use lode_data::{
    DatasetIndex, LabelMap, Split, lidar_poses, read_calib, read_point_labels, read_poses, read_scan,
    read_times, read_voxel_bits,
};
use serde_json::Value;

fn expected(dir: &std::path::Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("expected_stats.json")).unwrap()).unwrap()
}

#[test]
fn scans_match_expected_stats() {
    let Some(dir) = common::kitti_mini() else { return };
    let exp = expected(&dir);
    let vel = exp["velodyne"].as_object().unwrap();
    assert_eq!(vel.len(), 10);
    for (name, e) in vel {
        let scan = read_scan(dir.join("sequences/00/velodyne").join(name)).unwrap();
        assert_eq!(scan.len() as u64, e["points"].as_u64().unwrap(), "{name}");
        assert!(scan.dropped_non_finite.is_empty());
        let (mut xmin, mut xmax, mut zmin, mut zmax) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
        for p in &scan.points {
            xmin = xmin.min(p[0]);
            xmax = xmax.max(p[0]);
            zmin = zmin.min(p[2]);
            zmax = zmax.max(p[2]);
        }
        // The expected values are rounded to millimetres.
        for (got, key) in [(xmin, "x_min"), (xmax, "x_max"), (zmin, "z_min"), (zmax, "z_max")] {
            let want = e[key].as_f64().unwrap();
            assert!(
                (got as f64 - want).abs() <= 0.0006,
                "{name} {key}: {got} vs {want}"
            );
        }
    }
}

#[test]
fn point_labels_match_expected_histograms() {
    let Some(dir) = common::kitti_mini() else { return };
    let exp = expected(&dir);
    let labels = exp["labels"].as_object().unwrap();
    assert_eq!(labels.len(), 10);
    let map = LabelMap::semantic_kitti();
    for (name, e) in labels {
        let l = read_point_labels(dir.join("sequences/00/labels").join(name)).unwrap();
        assert_eq!(l.len() as u64, e["points"].as_u64().unwrap(), "{name}");
        let mut hist = std::collections::BTreeMap::<u16, u64>::new();
        for &s in &l.semantic {
            *hist.entry(s).or_default() += 1;
        }
        let want = e["semantic_histogram"].as_object().unwrap();
        assert_eq!(hist.len(), want.len(), "{name}: number of classes");
        for (id, count) in want {
            let id: u16 = id.parse().unwrap();
            assert_eq!(hist.get(&id).copied(), count.as_u64(), "{name}: class {id}");
            assert!(
                map.raw_name(id).is_some(),
                "{name}: raw id {id} is in our label map"
            );
        }
    }
}

#[test]
fn voxel_masks_match_expected_counts() {
    let Some(dir) = common::kitti_mini() else { return };
    let exp = expected(&dir);
    let vox = exp["voxels"].as_object().unwrap();
    assert_eq!(vox.len(), 10);
    for (frame, e) in vox {
        for (ext, key) in [
            ("bin", "bin_set"),
            ("invalid", "invalid_set"),
            ("occluded", "occluded_set"),
        ] {
            let bits = read_voxel_bits(dir.join(format!("sequences/00/voxels/{frame}.{ext}"))).unwrap();
            let set = bits.iter().filter(|&&b| b).count() as u64;
            assert_eq!(set, e[key].as_u64().unwrap(), "{frame}.{ext}");
        }
    }
}

#[test]
fn pose_chain_moves_forward_about_6_7_m() {
    let Some(dir) = common::kitti_mini() else { return };
    let seq = dir.join("sequences/00");
    let poses = read_poses(seq.join("poses.txt")).unwrap();
    let times = read_times(seq.join("times.txt")).unwrap();
    assert_eq!(poses.len(), times.len());
    assert_eq!(poses.len(), 4541);
    let calib = read_calib(seq.join("calib.txt")).unwrap();
    let tr = calib.get("Tr").unwrap();
    let lp = lidar_poses(&poses[..10], tr);
    assert!(lp.iter().all(|p| p.is_finite()));
    // Scan 9's origin in scan 0's lidar frame: straight ahead (+x), about 6.7 m.
    let rel = lp[0].inverse() * lp[9];
    let t = rel.translation();
    let dist = (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt();
    assert!((dist - 6.7).abs() < 0.3, "moved {dist} m");
    assert!(t[0] > 0.95 * dist, "forward is +x in the lidar frame: {t:?}");
    assert!(t[2].abs() < 0.2, "no vertical drift: {t:?}");
}

#[test]
fn index_lists_voxel_frames() {
    let Some(dir) = common::kitti_mini() else { return };
    let index = DatasetIndex::open(&dir).unwrap();
    let s = index.sequence("00").unwrap();
    assert_eq!(s.scans, (0..10).collect::<Vec<_>>());
    assert_eq!(s.voxel_frames, (0..10).map(|i| i * 5).collect::<Vec<_>>());
    assert!(
        s.label_frames.is_empty(),
        "the mini set has no completion ground truth"
    );
    assert_eq!(index.split_sequences(Split::Train).unwrap().len(), 1);
    assert!(
        index.split_sequences(Split::Valid).is_err(),
        "sequence 08 is absent"
    );
}

/// The ground-ring fingerprint of `lode inspect` on the real scans: the figures of the
/// realism table in docs/RESULTS.md (first ring ahead 4.62-4.66 m, behind 4.96-5.11 m, left
/// 4.39-4.47 m, right 3.09-3.90 m, rings 0.17-0.21 m apart 6 m ahead).
#[test]
fn ground_rings_of_the_real_scans() {
    let Some(dir) = common::kitti_mini() else { return };
    for f in 0..10 {
        let p = dir.join(format!("sequences/00/velodyne/{f:06}.bin"));
        let r = lode_data::scan_stats(&p).unwrap().ground_rings;
        let within = |v: Option<f32>, lo: f32, hi: f32, what: &str| {
            let v = v.unwrap_or_else(|| panic!("{f}: no {what} ring"));
            assert!(
                (lo..=hi).contains(&v),
                "{f}: {what} ring at {v} m, expected {lo}..{hi}"
            );
        };
        within(r.ahead, 4.5, 4.8, "ahead");
        within(r.behind, 4.9, 5.2, "behind");
        within(r.left, 4.3, 4.6, "left");
        within(r.right, 3.0, 4.0, "right");
        within(r.spacing_ahead_6m, 0.15, 0.25, "spacing of the");
    }
}
