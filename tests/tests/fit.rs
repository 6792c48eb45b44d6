//! `lode fit` and `lode eval --method`: the per-scene baselines write valid files on real
//! inputs, score a frame with ground truth, evaluate a split resumably, and reject a bad
//! configuration or input with a clear error.

use std::path::Path;

use lode_data::{VOLUME_VOXELS, write_voxel_bits};
use lode_e2e::{Wall, kitti_mini, lode, lode_ok, write_street_frame, write_two_split_dataset};
use serde_json::Value;

/// A small network, few points: the tests check plumbing, not quality.
const SMALL: &str = r#"
[fit]
iterations = 4
on_surface = 512
off_surface = 512
[siren]
width = 16
[ff]
features = 8
width = 16
[bacon]
width = 16
[digs.net]
width = 16
"#;

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

fn write_frame(seq: &Path, frame: u32, shift: usize) {
    write_street_frame(seq, frame, shift, Wall::None, false);
}

fn check_outputs(out: &Path, stem: &str) {
    let label = std::fs::read(out.join(format!("{stem}.label"))).unwrap();
    assert_eq!(label.len(), 2 * VOLUME_VOXELS, "a uint16 per voxel");
    let ply = std::fs::read(out.join(format!("{stem}.ply"))).unwrap();
    assert!(ply.starts_with(b"ply\n"), "a PLY header");
    let png = std::fs::read(out.join(format!("{stem}.png"))).unwrap();
    assert!(png.starts_with(b"\x89PNG"), "a PNG");
}

#[test]
fn fit_writes_valid_files_on_real_inputs() {
    let Some(mini) = kitti_mini() else { return };
    let d = tempfile::tempdir().unwrap();
    let cfg = d.path().join("small.toml");
    std::fs::write(&cfg, SMALL).unwrap();
    let seq = mini.join("sequences/00");
    for (method, input) in [
        ("siren", seq.join("voxels/000000.bin")),
        ("digs", seq.join("velodyne/000000.bin")),
    ] {
        let out = d.path().join(method);
        let v: Value = serde_json::from_str(&lode_ok(&[
            "fit",
            "--method",
            method,
            &s(&input),
            "--out",
            &s(&out),
            "--config",
            &s(&cfg),
            "--iters",
            "3",
            "--json",
        ]))
        .unwrap();
        assert_eq!(v["method"], method);
        assert_eq!(v["iterations"], 3);
        assert!(v["points"].as_u64().unwrap() > 1000, "{v}");
        assert!(v["scores"].is_null(), "no ground truth in the mini set");
        check_outputs(&out, "000000");
    }
}

#[test]
fn fit_scores_with_ground_truth_and_eval_resumes() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    write_two_split_dataset(&data);
    write_frame(&data.join("sequences/01"), 0, 0);
    write_frame(&data.join("sequences/01"), 5, 10);
    let cfg = d.path().join("small.toml");
    std::fs::write(&cfg, SMALL).unwrap();

    let out = d.path().join("fit");
    let v: Value = serde_json::from_str(&lode_ok(&[
        "fit",
        "--method",
        "ff",
        &s(&data.join("sequences/01/voxels/000005.bin")),
        "--out",
        &s(&out),
        "--config",
        &s(&cfg),
        "--json",
    ]))
    .unwrap();
    assert_eq!(v["iterations"], 4);
    assert_eq!(v["scores"]["frames"], 1);
    assert_eq!(v["scores"]["thresholds"].as_array().unwrap().len(), 8);
    assert!(v["scores"]["input"]["iou"].as_f64().unwrap() > 0.2);
    check_outputs(&out, "000005");

    let cache = d.path().join("cache");
    let eval_in = |json: bool, cache: &Path, jobs: &str| {
        let mut args = vec![
            "eval".to_string(),
            "--method".into(),
            "bacon".into(),
            "--data".into(),
            s(&data),
            "--out".into(),
            s(cache),
            "--config".into(),
            s(&cfg),
            "--jobs".into(),
            jobs.into(),
            "--plot".into(),
            s(&d.path().join("iou.png")),
        ];
        if json {
            args.push("--json".into());
        }
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = lode(&a);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        (
            String::from_utf8(o.stdout).unwrap(),
            String::from_utf8(o.stderr).unwrap(),
        )
    };
    let eval = |json: bool| eval_in(json, &cache, "2");
    let (first, _) = eval(true);
    let v: Value = serde_json::from_str(&first).unwrap();
    assert_eq!(v["frames"], 2);
    assert_eq!(v["thresholds"].as_array().unwrap().len(), 8);
    for f in ["01/000000.sdf", "01/000005.sdf", "config.toml"] {
        assert!(cache.join(f).exists(), "{f} not cached");
    }
    // A second run fits nothing and reports the same scores.
    let (table, err) = eval(false);
    assert!(err.contains("0 frames fitted, 2 from the cache"), "{err}");
    let (again, _) = eval(true);
    assert_eq!(first, again);
    assert!(table.contains("<- best"), "{table}");
    // Fitted one frame at a time (each job has its own thread pool), the scores are the same.
    let (one_job, _) = eval_in(true, &d.path().join("cache-1"), "1");
    assert_eq!(first, one_job);

    // Another configuration must not reuse those fits.
    let o = lode(&[
        "eval",
        "--method",
        "bacon",
        "--data",
        &s(&data),
        "--out",
        &s(&cache),
        "--config",
        &s(&cfg),
        "--iters",
        "2",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("another configuration"));
}

#[test]
fn bad_config_or_input_is_a_clear_error() {
    let d = tempfile::tempdir().unwrap();
    let bad = d.path().join("bad.toml");
    std::fs::write(&bad, "[fit]\niterations = 3\nlearning_rate = 0.1\n").unwrap();
    let input = d.path().join("voxels/000000.bin");
    let mut bits = vec![false; VOLUME_VOXELS];
    bits[12345] = true;
    write_voxel_bits(&input, &bits).unwrap();
    let o = lode(&[
        "fit",
        "--method",
        "siren",
        &s(&input),
        "--out",
        &s(&d.path().join("o")),
        "--config",
        &s(&bad),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("bad.toml") && err.contains("learning_rate"), "{err}");

    let o = lode(&[
        "fit",
        "--method",
        "siren",
        &s(&d.path().join("missing.bin")),
        "--out",
        &s(&d.path().join("o")),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing.bin"));

    let empty = d.path().join("voxels/000001.bin");
    write_voxel_bits(&empty, &vec![false; VOLUME_VOXELS]).unwrap();
    let o = lode(&[
        "fit",
        "--method",
        "digs",
        &s(&empty),
        "--out",
        &s(&d.path().join("o")),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("nothing to fit"));
}
