//! `lode train`, `lode eval` and `lode score` on a tiny hand-made dataset: training writes
//! its files, evaluation reports every threshold, and the official scorer agrees exactly
//! with the evaluation's IoU on the prediction files it wrote.

use std::path::Path;

use lode_e2e::{TINY_TRAIN_CONFIG, Wall, lode, lode_ok, write_street_frame, write_two_split_dataset};
use serde_json::Value;

fn write_frame(seq: &Path, frame: u32, shift: usize) {
    write_street_frame(seq, frame, shift, Wall::Unseen, true);
}

/// The `threshold` entry of a safetensors checkpoint's metadata (JSON header).
fn checkpoint_threshold(ckpt: &Path) -> Option<f64> {
    let bytes = std::fs::read(ckpt).ok()?;
    let n = u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?) as usize;
    let header: Value = serde_json::from_slice(bytes.get(8..8 + n)?).ok()?;
    header["__metadata__"]["lode.threshold"].as_str()?.parse().ok()
}

#[test]
fn train_eval_score_agree() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    write_two_split_dataset(&data);
    write_frame(&data.join("sequences/00"), 0, 0);
    write_frame(&data.join("sequences/00"), 5, 12);
    write_frame(&data.join("sequences/01"), 0, 6);
    write_frame(&data.join("sequences/01"), 5, 18);
    let cfg = d.path().join("tiny.toml");
    std::fs::write(&cfg, TINY_TRAIN_CONFIG).unwrap();
    let run = d.path().join("run");
    let s = |p: &Path| p.to_str().unwrap().to_string();

    let out = lode_ok(&[
        "train",
        "--config",
        &s(&cfg),
        "--data",
        &s(&data),
        "--run",
        &s(&run),
    ]);
    assert!(out.contains("finished after 2 steps"), "{out}");
    for f in [
        "metrics.jsonl",
        "loss.png",
        "model.safetensors",
        "checkpoints/last.safetensors",
    ] {
        assert!(run.join(f).exists(), "{f} missing");
    }

    // lode curves: the run's validation IoU against the step; no real set in this run.
    let curve = d.path().join("curves.png");
    let table = lode_ok(&[
        "curves",
        &format!("tiny={}", s(&run)),
        "--set",
        "dataset",
        "--plot",
        &s(&curve),
    ]);
    assert!(table.contains("| tiny | 2 |"), "{table}");
    assert!(curve.exists());
    // The set's earlier name still works.
    let old = lode_ok(&[
        "curves",
        &format!("tiny={}", s(&run)),
        "--set",
        "synthetic",
        "--plot",
        &s(&curve),
    ]);
    assert_eq!(old, table);
    let out = lode(&["curves", &format!("tiny={}", s(&run)), "--plot", &s(&curve)]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no real"));

    let pred = d.path().join("pred");
    let plot = d.path().join("iou.png");
    let eval_text = lode_ok(&[
        "eval",
        "--checkpoint",
        &s(&run.join("model.safetensors")),
        "--data",
        &s(&data),
        "--json",
        "--write-predictions",
        &s(&pred),
        "--plot",
        &s(&plot),
    ]);
    let v: Value = serde_json::from_str(&eval_text).unwrap();
    assert_eq!(v["frames"], 2);
    assert_eq!(v["thresholds"].as_array().unwrap().len(), 8);
    assert!(v["input"]["iou"].as_f64().unwrap() > 0.0);
    assert!(plot.exists());
    let best = v["best_threshold"].as_f64().unwrap();
    let best_iou = lode_e2e::best_iou(&v);
    let sc: Value = serde_json::from_str(&lode_ok(&[
        "score",
        "--data",
        &s(&data),
        "--predictions",
        &s(&pred),
        "--json",
    ]))
    .unwrap();
    assert_eq!(sc["frames"], 2);
    assert!(
        (sc["iou"].as_f64().unwrap() - best_iou).abs() < 1e-12,
        "score {} vs eval {best_iou}",
        sc["iou"]
    );

    // --per-layer: the z-layers' counts add up to the best threshold's confusion matrix.
    let layer_text = lode_ok(&[
        "eval",
        "--checkpoint",
        &s(&run.join("model.safetensors")),
        "--data",
        &s(&data),
        "--json",
        "--per-layer",
        "--plot",
        &s(&plot),
    ]);
    // `lode compare` reads back what `lode eval --json` wrote (one schema), with or without
    // the per-layer counts.
    let (ja, jb) = (d.path().join("eval.json"), d.path().join("layers.json"));
    std::fs::write(&ja, &eval_text).unwrap();
    std::fs::write(&jb, &layer_text).unwrap();
    let table = lode_ok(&[
        "compare",
        &format!("plain={}", s(&ja)),
        &format!("layers={}", s(&jb)),
        "--plot",
        &s(&d.path().join("compare.png")),
    ]);
    assert!(
        table.contains("| plain |") && table.contains("| layers |"),
        "{table}"
    );
    let v: Value = serde_json::from_str(&layer_text).unwrap();
    let layers = v["per_layer"]["layers"].as_array().unwrap();
    assert_eq!(layers.len(), 32);
    assert_eq!(v["per_layer"]["threshold"].as_f64().unwrap(), best);
    let sum = |k: &str| layers.iter().map(|l| l[k].as_u64().unwrap()).sum::<u64>();
    let (tp, fp, fn_) = (sum("true_positive"), sum("false_positive"), sum("false_negative"));
    assert!(layers.iter().all(|l| l["false_positive_at_ground"].as_u64().unwrap() <= l["false_positive"].as_u64().unwrap()));
    if tp + fp + fn_ > 0 {
        assert!((tp as f64 / (tp + fp + fn_) as f64 - best_iou).abs() < 1e-12);
    }
    // Whatever the model predicts, a layer's true positives and false negatives are its scored
    // ground truth: per validation frame 40 x 30 ground voxels in layer 5 and a 40-voxel wall
    // in each of layers 6..11 (the invalid voxels of layer 9 lie in front of it); two frames.
    for l in layers {
        let z = l["z"].as_u64().unwrap();
        let want = match z {
            5 => 2 * 1200,
            6..=11 => 2 * 40,
            _ => 0,
        };
        let got = l["true_positive"].as_u64().unwrap() + l["false_negative"].as_u64().unwrap();
        assert_eq!(got, want, "layer {z}");
    }
    // --sequences judges the named sequences instead of the split: the training sequence's two
    // frames, both sequences' four, whose matrix is the two halves' sum; an absent one is an
    // error naming its directory.
    let eval_seqs = |seqs: &str| -> Value {
        serde_json::from_str(&lode_ok(&[
            "eval",
            "--checkpoint",
            &s(&run.join("model.safetensors")),
            "--data",
            &s(&data),
            "--json",
            "--sequences",
            seqs,
            "--plot",
            &s(&plot),
        ]))
        .unwrap()
    };
    let (train_only, both, valid_only) = (eval_seqs("00"), eval_seqs("00,01"), eval_seqs("01"));
    assert_eq!(
        (train_only["frames"].clone(), both["frames"].clone()),
        (2.into(), 4.into())
    );
    assert_eq!(
        valid_only["thresholds"], v["thresholds"],
        "--sequences 01 is the valid split"
    );
    for k in ["true_positive", "false_positive", "false_negative"] {
        let at = |v: &Value, i: usize| v["thresholds"][i][k].as_u64().unwrap();
        for i in 0..8 {
            assert_eq!(
                at(&both, i),
                at(&train_only, i) + at(&valid_only, i),
                "{k} at threshold {i}"
            );
        }
    }
    let out = lode(&[
        "eval",
        "--checkpoint",
        &s(&run.join("model.safetensors")),
        "--data",
        &s(&data),
        "--sequences",
        "07",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("sequences/07"));
    let table = lode_ok(&[
        "eval",
        "--checkpoint",
        &s(&run.join("model.safetensors")),
        "--data",
        &s(&data),
        "--per-layer",
        "--plot",
        &s(&plot),
    ]);
    assert!(table.contains("per z-layer at v_th"), "{table}");

    // Complete a voxel input and a raw scan: prediction, mesh at resolution 2, pictures.
    let out_dir = d.path().join("complete");
    let model = run.join("model.safetensors");
    let vox = data.join("sequences/01/voxels/000000.bin");
    lode_ok(&[
        "complete",
        &s(&vox),
        "--checkpoint",
        &s(&model),
        "--out",
        &s(&out_dir),
        "--resolution",
        "2",
    ]);
    let pred = lode_data::read_voxel_labels(out_dir.join("000000.label")).unwrap();
    assert_eq!(pred.len(), lode_data::VOLUME_VOXELS);
    let mesh = lode_geom::read_ply(out_dir.join("000000.ply")).unwrap();
    mesh.validate().unwrap();
    for f in ["000000_input.png", "000000_completed.png"] {
        assert!(out_dir.join(f).exists(), "{f}");
    }
    // Without --threshold, `lode complete` uses the threshold the selecting validation chose
    // (the configuration sweeps only 0.004 and 0.002, so it is not the fallback 0.015).
    let selected = checkpoint_threshold(&model).expect("the selected threshold in model.safetensors");
    assert!(selected == 0.004 || selected == 0.002, "{selected}");
    let explicit = d.path().join("complete-explicit");
    lode_ok(&[
        "complete",
        &s(&vox),
        "--checkpoint",
        &s(&model),
        "--out",
        &s(&explicit),
        "--threshold",
        &format!("{selected}"),
    ]);
    let default_run = d.path().join("complete-default");
    let out = lode(&[
        "complete",
        &s(&vox),
        "--checkpoint",
        &s(&model),
        "--out",
        &s(&default_run),
    ]);
    assert!(out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!("at v_th {selected} (the checkpoint's)")),
        "{err}"
    );
    let read = |p: &Path| std::fs::read(p.join("000000.label")).unwrap();
    assert!(
        read(&default_run) == read(&explicit),
        "default and explicit threshold differ"
    );
    if let Some(real) = lode_e2e::kitti_mini() {
        let scan = real.join("sequences/00/velodyne/000000.bin");
        let out_real = d.path().join("complete-real");
        lode_ok(&[
            "complete",
            &s(&scan),
            "--checkpoint",
            &s(&model),
            "--out",
            &s(&out_real),
        ]);
        assert!(out_real.join("000000.label").exists());
    }

    // A missing dataset, and a config typo.
    let out = lode(&[
        "train",
        "--config",
        &s(&cfg),
        "--data",
        &s(&d.path().join("nowhere")),
        "--run",
        &s(&run),
    ]);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("lode synth"),
        "points to lode synth"
    );
    std::fs::write(&cfg, format!("{TINY_TRAIN_CONFIG}\nbatch_szie = 1\n")).unwrap();
    let out = lode(&[
        "train",
        "--config",
        &s(&cfg),
        "--data",
        &s(&data),
        "--run",
        &s(&run),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("tiny.toml") && err.contains("batch_szie"), "{err}");
}
