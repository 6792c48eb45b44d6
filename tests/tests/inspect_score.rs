//! `lode inspect` on the real files, and `lode score` on crafted predictions.

use lode_data::{VOLUME_VOXELS, write_voxel_bits, write_voxel_labels};
use lode_e2e::{kitti_mini, lode, lode_ok, write_two_split_dataset};
use serde_json::Value;

#[test]
fn inspect_real_files_as_json() {
    let Some(dir) = kitti_mini() else { return };
    let seq = dir.join("sequences/00");
    let exp: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("expected_stats.json")).unwrap()).unwrap();

    let v: Value = serde_json::from_str(&lode_ok(&[
        "inspect",
        "--json",
        seq.join("velodyne/000000.bin").to_str().unwrap(),
    ]))
    .unwrap();
    assert_eq!(v["type"], "scan");
    assert_eq!(v["points"], exp["velodyne"]["000000.bin"]["points"]);

    for (ext, key) in [
        ("bin", "bin_set"),
        ("invalid", "invalid_set"),
        ("occluded", "occluded_set"),
    ] {
        let p = seq.join(format!("voxels/000045.{ext}"));
        let v: Value = serde_json::from_str(&lode_ok(&["inspect", "--json", p.to_str().unwrap()])).unwrap();
        assert_eq!(v["type"], "voxel_bits");
        assert_eq!(v["occupied"], exp["voxels"]["000045"][key], "{ext}");
    }

    let v: Value = serde_json::from_str(&lode_ok(&[
        "inspect",
        "--json",
        seq.join("labels/000003.label").to_str().unwrap(),
    ]))
    .unwrap();
    assert_eq!(v["type"], "point_labels");
    let road = v["histogram"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "road")
        .unwrap();
    assert_eq!(
        road["count"],
        exp["labels"]["000003.label"]["semantic_histogram"]["40"]
    );

    let v: Value = serde_json::from_str(&lode_ok(&["inspect", "--json", seq.to_str().unwrap()])).unwrap();
    assert_eq!(v["type"], "sequence");
    assert_eq!(v["voxel_frames"].as_array().unwrap().len(), 10);
    assert_eq!(v["poses"], 4541);

    let text = lode_ok(&["inspect", seq.join("labels/000000.label").to_str().unwrap()]);
    assert!(text.contains("sidewalk") && text.contains("26360"), "{text}");
}

#[test]
fn inspect_errors_name_the_file() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("000000.bin");
    std::fs::write(&p, [0u8; 17]).unwrap();
    let out = lode(&["inspect", p.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("000000.bin") && err.contains("multiple of 16") && err.contains("found 17"),
        "{err}"
    );
}

/// A two-frame dataset whose scores are known by hand.
#[test]
fn score_crafted_predictions() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    let pred = d.path().join("pred");
    write_two_split_dataset(&data);
    // Frame 0: 10 road voxels (raw 40), 4 other-structure (raw 52, ignored), 3 cars (raw 10)
    //   of which 1 invalid. Prediction: 8 of the road as road, 2 road as empty, all 3 cars as
    //   road (class wrong, occupied right), 5 empty voxels predicted building (raw 50).
    // Frame 5: 4 vegetation (raw 70); prediction: all 4 vegetation, 1 extra.
    let mut gt0 = vec![0u16; VOLUME_VOXELS];
    let mut inv0 = vec![false; VOLUME_VOXELS];
    let mut p0 = vec![0u16; VOLUME_VOXELS];
    for k in 0..10 {
        gt0[k] = 40;
        if k < 8 {
            p0[k] = 40;
        }
    }
    for k in 10..14 {
        gt0[k] = 52;
        p0[k] = 50; // predicted on ignored voxels: not counted
    }
    for k in 14..17 {
        gt0[k] = 10;
        p0[k] = 40;
    }
    inv0[16] = true;
    for k in 100..105 {
        p0[k] = 50;
    }
    let mut gt5 = vec![0u16; VOLUME_VOXELS];
    let mut p5 = vec![0u16; VOLUME_VOXELS];
    for k in 0..4 {
        gt5[k] = 70;
        p5[k] = 70;
    }
    p5[4] = 70;
    let seq = data.join("sequences/01/voxels");
    write_voxel_labels(seq.join("000000.label"), &gt0).unwrap();
    write_voxel_bits(seq.join("000000.invalid"), &inv0).unwrap();
    write_voxel_labels(seq.join("000005.label"), &gt5).unwrap();
    write_voxel_bits(seq.join("000005.invalid"), &vec![false; VOLUME_VOXELS]).unwrap();
    let pp = pred.join("sequences/01/predictions");
    write_voxel_labels(pp.join("000000.label"), &p0).unwrap();

    // A missing prediction file is an error naming it.
    let args = [
        "score",
        "--data",
        data.to_str().unwrap(),
        "--predictions",
        pred.to_str().unwrap(),
        "--json",
    ];
    let out = lode(&args);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("000005.label"));

    write_voxel_labels(pp.join("000005.label"), &p5).unwrap();
    let v: Value = serde_json::from_str(&lode_ok(&args)).unwrap();
    // Occupied in both: 8 road + 2 valid cars + 4 vegetation = 14.
    // Predicted occupied on empty: 5 building + 1 vegetation = 6. Missed: 2 road.
    assert_eq!(v["frames"], 2);
    assert_eq!(
        v["semantic"], true,
        "road, car and vegetation in the ground truth"
    );
    assert_eq!(v["true_positive"], 14);
    assert_eq!(v["false_positive"], 6);
    assert_eq!(v["false_negative"], 2);
    let iou = v["iou"].as_f64().unwrap();
    assert!((iou - 14.0 / 22.0).abs() < 1e-12, "{iou}");
    let class_iou = v["class_iou"].as_array().unwrap();
    assert_eq!(class_iou.len(), 20);
    // road (9): TP 8, FP 2 (the cars), FN 2.
    assert!((class_iou[9].as_f64().unwrap() - 8.0 / 12.0).abs() < 1e-12);
    // vegetation (15): TP 4, FP 1.
    assert!((class_iou[15].as_f64().unwrap() - 0.8).abs() < 1e-12);
    // car (1): TP 0.
    assert_eq!(class_iou[1].as_f64().unwrap(), 0.0);
    let miou = v["miou"].as_f64().unwrap();
    assert!((miou - (8.0 / 12.0 + 0.8) / 19.0).abs() < 1e-12);

    // Ground truth scored against itself is perfect.
    write_voxel_labels(
        pp.join("000000.label"),
        &gt0.iter()
            .map(|&l| if l == 52 { 0 } else { l })
            .collect::<Vec<_>>(),
    )
    .unwrap();
    write_voxel_labels(pp.join("000005.label"), &gt5).unwrap();
    let v: Value = serde_json::from_str(&lode_ok(&args)).unwrap();
    assert_eq!(v["iou"].as_f64().unwrap(), 1.0);

    // Explicit sequences, and the human-readable table.
    let text = lode_ok(&[
        "score",
        "--data",
        data.to_str().unwrap(),
        "--predictions",
        pred.to_str().unwrap(),
        "--sequences",
        "01",
    ]);
    assert!(
        text.contains("Completion IoU") && text.contains("100.00"),
        "{text}"
    );
    let out = lode(&[
        "score",
        "--data",
        data.to_str().unwrap(),
        "--predictions",
        pred.to_str().unwrap(),
        "--sequences",
        "07",
    ]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("sequences/07"));
}

/// `lode score --baseline`: the paired bootstrap of two prediction roots of a crafted
/// four-frame dataset. Each one's estimate is what `lode score` alone gives, the difference
/// is theirs, and every interval lies within what pooling four of the frames can give.
#[test]
fn score_compares_two_predictions_by_a_paired_bootstrap() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    write_two_split_dataset(&data);
    // Frame f: 20 road voxels (raw 40) and 4 sidewalk (raw 48). A finds 18 - f of the road,
    // B 14 + f; both find the sidewalk (B calls it road) and add 3 wrong voxels. A is ahead on
    // frames 0 and 1, B on frame 3, and they tie on frame 2.
    let seq = data.join("sequences/01/voxels");
    let (pa, pb) = (d.path().join("a"), d.path().join("b"));
    for f in 0..4usize {
        let mut gt = vec![0u16; VOLUME_VOXELS];
        gt[..20].fill(40);
        gt[100..104].fill(48);
        write_voxel_labels(seq.join(format!("{f:06}.label")), &gt).unwrap();
        write_voxel_bits(seq.join(format!("{f:06}.invalid")), &vec![false; VOLUME_VOXELS]).unwrap();
        for (root, found, sidewalk) in [(&pa, 18 - f, 48), (&pb, 14 + f, 40)] {
            let mut p = vec![0u16; VOLUME_VOXELS];
            p[..found].fill(40);
            p[100..104].fill(sidewalk);
            p[1000..1003].fill(40);
            let dir = root.join("sequences/01/predictions");
            write_voxel_labels(dir.join(format!("{f:06}.label")), &p).unwrap();
        }
    }
    let score = |root: &std::path::Path| -> Value {
        serde_json::from_str(&lode_ok(&[
            "score",
            "--data",
            data.to_str().unwrap(),
            "--predictions",
            root.to_str().unwrap(),
            "--json",
        ]))
        .unwrap()
    };
    let (sa, sb) = (score(&pa), score(&pb));
    let args = [
        "score",
        "--data",
        data.to_str().unwrap(),
        "--predictions",
        pa.to_str().unwrap(),
        "--baseline",
        pb.to_str().unwrap(),
        "--resamples",
        "3000",
        "--seed",
        "5",
        "--json",
    ];
    let v: Value = serde_json::from_str(&lode_ok(&args)).unwrap();
    assert_eq!(v["frames"], 4);
    assert_eq!(v["resamples"], 3000);
    let f = |v: &Value| v.as_f64().unwrap();
    // A: TP 82 of 96, FP 12: IoU 82 / 108. B: TP 78, IoU 78 / 108 (each frame's: 27 voxels).
    for (key, s) in [("a", &sa), ("b", &sb)] {
        assert!(
            (f(&v["iou"][key]["estimate"]) - f(&s["iou"])).abs() < 1e-12,
            "{key}"
        );
        assert!(
            (f(&v["miou"][key]["estimate"]) - f(&s["miou"])).abs() < 1e-12,
            "{key}"
        );
    }
    assert!((f(&v["iou"]["a"]["estimate"]) - 82.0 / 108.0).abs() < 1e-12);
    assert!((f(&v["iou"]["diff"]["estimate"]) - 4.0 / 108.0).abs() < 1e-12);
    assert!(
        f(&v["miou"]["diff"]["lo"]) > 0.0,
        "B never gets the sidewalk right"
    );
    // Pooling four draws of the frames: A's IoU lies between its worst frame's 19/27 and its
    // best's 22/27, the difference between frame 3's -2/27 and frame 0's 4/27.
    let (lo, hi) = (f(&v["iou"]["a"]["lo"]), f(&v["iou"]["a"]["hi"]));
    assert!(lo < 82.0 / 108.0 && 82.0 / 108.0 < hi, "{lo} {hi}");
    assert!((19.0 / 27.0 - 1e-12..=22.0 / 27.0 + 1e-12).contains(&lo));
    assert!((19.0 / 27.0 - 1e-12..=22.0 / 27.0 + 1e-12).contains(&hi));
    let (lo, hi) = (f(&v["iou"]["diff"]["lo"]), f(&v["iou"]["diff"]["hi"]));
    assert!(lo < 4.0 / 108.0 && 4.0 / 108.0 < hi, "{lo} {hi}");
    assert!((-2.0 / 27.0 - 1e-12..=4.0 / 27.0 + 1e-12).contains(&lo));
    assert!((-2.0 / 27.0 - 1e-12..=4.0 / 27.0 + 1e-12).contains(&hi));
    // A is ahead when the four drawn frames' differences (4, 2, 0, -2 voxels) sum above 0:
    // 190 of the 256 equally likely draws. 3,000 resamples land within 0.03 of it.
    let ahead = f(&v["iou"]["a_ahead"]);
    assert!((ahead - 190.0 / 256.0).abs() < 0.03, "{ahead}");
    // The same seed, the same numbers.
    assert_eq!(v, serde_json::from_str::<Value>(&lode_ok(&args)).unwrap());

    let text = lode_ok(&args[..args.len() - 1]);
    assert!(
        text.contains("Paired bootstrap over 4 frames") && text.contains("A ahead"),
        "{text}"
    );

    // Geometry-only ground truth (one class, as the real proxy's): no mIoU is compared or
    // scored, rather than a number that only counts the one class.
    for f in 0..4usize {
        let mut gt = vec![0u16; VOLUME_VOXELS];
        gt[..20].fill(40);
        gt[100..104].fill(40);
        write_voxel_labels(seq.join(format!("{f:06}.label")), &gt).unwrap();
    }
    let v: Value = serde_json::from_str(&lode_ok(&args)).unwrap();
    assert!(
        v["miou"].is_null() && v["iou"]["diff"]["estimate"].is_f64(),
        "{v}"
    );
    assert!(lode_ok(&args[..args.len() - 1]).contains("mIoU: not compared"));
    let plain = lode_ok(&[
        "score",
        "--data",
        data.to_str().unwrap(),
        "--predictions",
        pa.to_str().unwrap(),
    ]);
    assert!(
        plain.contains("mIoU: not scored") && !plain.contains("mIoU (SSC)"),
        "{plain}"
    );
    let plain: Value = serde_json::from_str(&lode_ok(&[
        "score",
        "--data",
        data.to_str().unwrap(),
        "--predictions",
        pa.to_str().unwrap(),
        "--json",
    ]))
    .unwrap();
    assert_eq!(plain["semantic"], false);

    // A baseline that lacks a frame is an error naming the file.
    std::fs::remove_file(pb.join("sequences/01/predictions/000002.label")).unwrap();
    let out = lode(&args);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("000002.label"));
    // Bootstrap options without a baseline are refused.
    let out = lode(&[
        "score",
        "--data",
        data.to_str().unwrap(),
        "--predictions",
        pa.to_str().unwrap(),
        "--resamples",
        "10",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--baseline"));
}

/// A reader that goes away early (`lode inspect --json FILE | head -c 0`) ends `lode` by SIGPIPE,
/// as it ends Unix tools, with nothing on stderr: no panic and backtrace from `println!`.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
#[test]
fn a_closed_stdout_ends_lode_quietly() {
    use std::os::unix::process::ExitStatusExt;
    use std::process::{Command, Stdio};

    let d = tempfile::tempdir().unwrap();
    let file = d.path().join("000000.bin");
    write_voxel_bits(&file, &vec![false; VOLUME_VOXELS]).unwrap();
    // The read end is closed before `lode` starts, so its first write meets no reader.
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = Command::new(lode_e2e::lode_bin())
        .args(["inspect", "--json", file.to_str().unwrap()])
        .stdout(writer)
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.signal(),
        Some(13),
        "not ended by SIGPIPE: {:?}\n{stderr}",
        out.status
    );
    assert!(stderr.is_empty(), "{stderr}");
}
