//! Simulated SemanticPOSS end to end: `lode synth --dataset semantic-poss` writes a sequence
//! with tags and `kind = "semantic-poss"` that `lode inspect` and `DatasetIndex::open` read
//! back with 12 classes; `lode voxelize --dataset semantic-poss` over its files gives the
//! voxel files the generator made in memory with the same configuration; and the POSS
//! checks of `lode voxelize` fail clearly on a sequence without tags or poses, or with
//! SemanticKITTI labels.

use std::path::Path;

use lode_data::{DatasetIndex, DatasetKind, PossSequence};
use lode_e2e::{lode, lode_ok, workspace_root};
use serde_json::Value;

/// Writes configs/voxelize-semanticposs.toml with `past_scans` replaced: the preset, with a
/// window small enough for a test.
fn poss_preset_with_past_scans(dir: &Path, past: u32) -> std::path::PathBuf {
    let text = std::fs::read_to_string(workspace_root().join("configs/voxelize-semanticposs.toml")).unwrap();
    assert!(text.contains("\npast_scans = 70\n"));
    let path = dir.join("voxelize-poss.toml");
    std::fs::write(
        &path,
        text.replace("\npast_scans = 70\n", &format!("\npast_scans = {past}\n")),
    )
    .unwrap();
    path
}

/// `lode synth --dataset semantic-poss` of one sequence of `frames` frames into `dir/poss`,
/// with the preset's ground-truth window cut to `past` following scans; `extra` arguments
/// appended. Returns the dataset root and the command's standard output.
fn synth_poss(dir: &Path, frames: u32, past: u32, extra: &[&str]) -> (std::path::PathBuf, String) {
    let data = dir.join("poss");
    let synth_cfg = dir.join("synth.toml");
    std::fs::write(&synth_cfg, format!("[truth]\npast_scans = {past}\n")).unwrap();
    let frames = frames.to_string();
    let mut args = vec![
        "synth",
        "--dataset",
        "semantic-poss",
        "--config",
        synth_cfg.to_str().unwrap(),
        "--out",
        data.to_str().unwrap(),
        "--sequences",
        "1",
        "--frames",
        &frames,
    ];
    args.extend_from_slice(extra);
    let out = lode_ok(&args);
    (data, out)
}

#[test]
fn synth_semantic_poss_reads_back_and_voxelize_agrees() {
    let d = tempfile::tempdir().unwrap();
    // Only the window is changed from the preset (5 following scans); the rest of [truth]
    // is configs/voxelize-semanticposs.toml's.
    let (data, out) = synth_poss(d.path(), 6, 5, &["--seed", "4", "--json"]);
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["summary"]["voxel_frames"].as_array().unwrap().len(), 2, "{v}");
    let seq = data.join("sequences/00");
    for f in [
        "tag/000000.tag",
        "tag/000010.tag",
        "poses.txt",
        "calib.txt",
        "voxels/000005.label",
    ] {
        assert!(seq.join(f).is_file(), "{f} missing");
    }
    let index = DatasetIndex::open(&data).unwrap();
    assert_eq!(index.config.kind, DatasetKind::SemanticPoss);
    assert_eq!(index.config.kind.label_map().num_classes(), 12);
    let ins: Value = serde_json::from_str(&lode_ok(&["inspect", "--json", data.to_str().unwrap()])).unwrap();
    assert_eq!(ins["config"]["kind"], "semantic-poss", "{ins}");
    let text = lode_ok(&["inspect", data.to_str().unwrap()]);
    assert!(text.contains("semantic-poss, 12 classes"), "{text}");
    // Every scan's tag holds as many pixels as the scan has points.
    let tag: Value = serde_json::from_str(&lode_ok(&[
        "inspect",
        "--json",
        seq.join("tag/000003.tag").to_str().unwrap(),
    ]))
    .unwrap();
    assert_eq!(tag["pixels"], tag["scan_points"], "{tag}");
    assert_eq!(tag["per_line"].as_array().unwrap().len(), 40);
    assert!(tag["pixels"].as_u64().unwrap() > 30_000, "{tag}");
    // Class names from the dataset's own label map, found through its lode-dataset.toml.
    let labels: Value = serde_json::from_str(&lode_ok(&[
        "inspect",
        "--json",
        seq.join("labels/000000.label").to_str().unwrap(),
    ]))
    .unwrap();
    let names: Vec<&str> = labels["histogram"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert!(
        names.contains(&"ground") && names.contains(&"1-person"),
        "{names:?}"
    );
    let poss = PossSequence::open(&seq).unwrap();
    assert_eq!(poss.len(), 11);
    poss.check().unwrap();

    // lode eval without --checkpoint takes the shipped SemanticPOSS model for a POSS dataset,
    // scores with POSS's 12-class map, and agrees with `lode score` on its predictions.
    let split = if index.config.splits.valid.is_empty() {
        "train"
    } else {
        "valid"
    };
    let pred = d.path().join("pred");
    let plot = d.path().join("iou.png");
    let e: Value = serde_json::from_str(&lode_ok(&[
        "eval",
        "--data",
        data.to_str().unwrap(),
        "--split",
        split,
        "--json",
        "--write-predictions",
        pred.to_str().unwrap(),
        "--plot",
        plot.to_str().unwrap(),
    ]))
    .unwrap();
    assert!(
        e["checkpoint"]
            .as_str()
            .unwrap()
            .ends_with("models/lode-cpu-small-semanticposs.safetensors"),
        "{e}"
    );
    assert_eq!(e["frames"], 2);
    let best_iou = lode_e2e::best_iou(&e);
    let sc: Value = serde_json::from_str(&lode_ok(&[
        "score",
        "--data",
        data.to_str().unwrap(),
        "--split",
        split,
        "--predictions",
        pred.to_str().unwrap(),
        "--json",
    ]))
    .unwrap();
    assert!(
        (sc["iou"].as_f64().unwrap() - best_iou).abs() < 1e-12,
        "{sc} vs {best_iou}"
    );

    // `lode voxelize` with the POSS preset (window as above) over the written files.
    let cfg = poss_preset_with_past_scans(d.path(), 5);
    let out = d.path().join("voxelized");
    let v: Value = serde_json::from_str(&lode_ok(&[
        "voxelize",
        seq.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--dataset",
        "semantic-poss",
        "--config",
        cfg.to_str().unwrap(),
        "--json",
    ]))
    .unwrap();
    assert_eq!(v["dataset"], "semantic-poss");
    assert_eq!(v["config"]["hide_car"], false);
    assert_eq!(v["config"]["ignore"], serde_json::json!([]));
    assert_eq!(v["config"]["join"]["0"], serde_json::json!([1, 18, 19, 20]));
    for t in ["000000", "000005"] {
        for ext in ["bin", "label", "invalid", "occluded"] {
            let a = std::fs::read(seq.join(format!("voxels/{t}.{ext}"))).unwrap();
            let b = std::fs::read(out.join(format!("voxels/{t}.{ext}"))).unwrap();
            assert!(
                a == b,
                "{t}.{ext}: lode voxelize differs from the generator's in-memory truth"
            );
        }
    }
    // The preset itself (no --config): 70 following scans, so frame 0 reads all 11 scans
    // and the result differs from the 5-scan window's.
    let out70 = d.path().join("voxelized70");
    let v: Value = serde_json::from_str(&lode_ok(&[
        "voxelize",
        seq.to_str().unwrap(),
        "--out",
        out70.to_str().unwrap(),
        "--json",
    ]))
    .unwrap();
    // No --dataset: the kind comes from the dataset's lode-dataset.toml.
    assert_eq!(v["dataset"], "semantic-poss");
    assert_eq!(
        v["config"],
        serde_json::to_value(lode_data::voxelize::VoxelizeConfig::semantic_poss()).unwrap()
    );
    assert_eq!(v["config"]["past_scans"], 70);
    assert_eq!(v["summary"]["frames"][0]["scans"], 11);
    let a = std::fs::read(out.join("voxels/000000.label")).unwrap();
    let b = std::fs::read(out70.join("voxels/000000.label")).unwrap();
    assert!(a != b);
}

#[test]
fn voxelize_semantic_poss_refuses_bad_sequences() {
    let d = tempfile::tempdir().unwrap();
    let (data, _) = synth_poss(d.path(), 1, 1, &[]);
    let seq = data.join("sequences/00");
    let run = |seq: &Path| {
        let out = lode(&[
            "voxelize",
            seq.to_str().unwrap(),
            "--out",
            d.path().join("out").to_str().unwrap(),
            "--dataset",
            "semantic-poss",
        ]);
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    // A tag of another scan: its set pixels do not match the point count.
    std::fs::copy(seq.join("tag/000000.tag"), seq.join("tag/000001.tag")).unwrap();
    let err = run(&seq);
    assert!(
        err.contains("000001.tag") && err.contains("tag/scan count mismatch"),
        "{err}"
    );
    // No tag at all.
    std::fs::remove_file(seq.join("tag/000001.tag")).unwrap();
    let err = run(&seq);
    assert!(err.contains("000001.tag") && err.contains("missing"), "{err}");
    // No poses.
    std::fs::remove_file(seq.join("velodyne/000001.bin")).unwrap();
    std::fs::remove_file(seq.join("labels/000001.label")).unwrap();
    std::fs::rename(seq.join("poses.txt"), seq.join("poses.bak")).unwrap();
    let err = run(&seq);
    assert!(
        err.contains("poses.txt") && err.contains("no KITTI-style poses"),
        "{err}"
    );
    std::fs::rename(seq.join("poses.bak"), seq.join("poses.txt")).unwrap();
    // SemanticKITTI labels (road, 40) in a POSS sequence.
    let n = std::fs::metadata(seq.join("velodyne/000000.bin")).unwrap().len() as usize / 16;
    let labels: Vec<u8> = (0..n).flat_map(|_| 40u32.to_le_bytes()).collect();
    std::fs::write(seq.join("labels/000000.label"), labels).unwrap();
    let err = run(&seq);
    assert!(
        err.contains("000000.label") && err.contains("raw id 40") && err.contains("road"),
        "{err}"
    );
}
