//! Semantic LODE, extension B (`[model.semantic] mode = "b"`): `lode train` trains the label
//! head, `lode eval` reports per-class IoU and mIoU, and the official scorer (`lode score`)
//! agrees exactly with it on the semantic prediction files it wrote.

use std::path::Path;

use lode_e2e::{Wall, lode, lode_ok, write_street_frame, write_two_split_dataset};
use serde_json::Value;

/// A road (raw 40, class 9) with a building wall (raw 50, class 13) on it.
fn write_frame(seq: &Path, frame: u32, shift: usize) {
    write_street_frame(seq, frame, shift, Wall::HalfSeen, false);
}

const CONFIG: &str = r#"
epochs = 4
batch_size = 2
checkpoint_every = 4
validate_every = 0
validation_frames = 1
[model.unet]
channels = [4, 8]
res_blocks = 1
prune = [true]
embedding_hidden = []
embedding_dim = 8
[model.mlp]
embed_dim = 8
width = 16
hidden_layers = 2
[samples]
on_surface = 300
off_uniform = 150
off_empty = 150
"#;

#[test]
fn semantic_train_eval_score_agree() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    write_two_split_dataset(&data);
    write_frame(&data.join("sequences/00"), 0, 0);
    write_frame(&data.join("sequences/00"), 5, 12);
    write_frame(&data.join("sequences/01"), 0, 6);
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let cfg = d.path().join("semantic.toml");
    std::fs::write(&cfg, format!("{CONFIG}[model.semantic]\nmode = \"b\"\n")).unwrap();
    let run = d.path().join("run");
    lode_ok(&[
        "train",
        "--config",
        &s(&cfg),
        "--data",
        &s(&data),
        "--run",
        &s(&run),
    ]);
    // The label loss is logged.
    let metrics = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    let first: Value = serde_json::from_str(metrics.lines().next().unwrap()).unwrap();
    assert!(first["label"].as_f64().unwrap() > 0.0, "{first}");

    let ck = s(&run.join("model.safetensors"));
    let v: Value =
        serde_json::from_str(&lode_e2e::semantic_eval_agrees_with_score(&ck, &data, d.path())).unwrap();
    assert_eq!(v["semantic"]["class_iou"][8]["name"], "road");
    // lode calibrate: label biases and v_th scales chosen on the validation split and written into a copy
    // of the checkpoint. lode eval applies them and scores exactly the mIoU calibrate
    // reported; --no-label-bias scores the plain argmax's; lode score agrees with the
    // predictions written with them.
    let cal = d.path().join("calibrated.safetensors");
    std::fs::copy(&ck, &cal).unwrap();
    let out = lode_ok(&[
        "calibrate",
        "--checkpoint",
        &s(&cal),
        "--data",
        &s(&data),
        "--threshold",
        "0.01",
        "--no-carve",
    ]);
    let row = out.lines().find(|l| l.starts_with("| **mIoU**")).expect(&out);
    let m: Vec<f64> = row.split("**").filter_map(|x| x.trim().parse().ok()).collect();
    assert!(m.len() == 2 && m[1] >= m[0], "{out}");
    let plot_path = d.path().join("cal-iou.png");
    let eval = |extra: &[&str]| -> Value {
        let mut args = vec![
            "eval",
            "--checkpoint",
            cal.to_str().unwrap(),
            "--data",
            data.to_str().unwrap(),
            "--thresholds",
            "0.01",
            "--no-carve",
            "--json",
            "--plot",
            plot_path.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        serde_json::from_str(&lode_ok(&args)).unwrap()
    };
    let v = eval(&[]);
    let miou = |v: &Value| format!("{:.2}", 100.0 * v["semantic"]["miou"].as_f64().unwrap());
    assert_eq!(miou(&v), format!("{:.2}", m[1]), "{out}\n{v}");
    assert_eq!(
        v["semantic"]["label_bias"].as_array().map(Vec::len),
        Some(20),
        "{v}"
    );
    // The v_th scales, where the fit chose any: one per class, class 0's 1.
    if let Some(sc) = v["semantic"].get("label_scale") {
        let sc: Vec<f64> = sc
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert!(
            sc.len() == 20 && sc[0] == 1.0 && sc.iter().all(|&x| x > 0.0 && x <= 1.0),
            "{v}"
        );
        assert!(out.contains("v_th scales written"), "{out}");
    }
    let plain = eval(&["--no-label-bias"]);
    assert_eq!(miou(&plain), format!("{:.2}", m[0]), "{out}\n{plain}");
    assert!(plain["semantic"].get("label_bias").is_none(), "{plain}");
    assert!(plain["semantic"].get("label_scale").is_none(), "{plain}");
    let cal_dir = d.path().join("cal");
    std::fs::create_dir_all(&cal_dir).unwrap();
    lode_e2e::semantic_eval_agrees_with_score(&s(&cal), &data, &cal_dir);
    // --reset restores the reference's argmax.
    lode_ok(&["calibrate", "--checkpoint", &s(&cal), "--reset"]);
    assert_eq!(miou(&eval(&[])), miou(&plain));
    // A model without a label head: a clear error, nothing written.
    let geometry = lode_e2e::workspace_root().join("models/lode-cpu-small.safetensors");
    let before = std::fs::read(&geometry).unwrap();
    let o = lode(&[
        "calibrate",
        "--checkpoint",
        geometry.to_str().unwrap(),
        "--data",
        &s(&data),
        "--threshold",
        "0.01",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("has none"), "{err}");
    assert!(std::fs::read(&geometry).unwrap() == before);

    // The table names the classes.
    let plot = s(&d.path().join("iou.png"));
    let table = lode_ok(&["eval", "--checkpoint", &ck, "--data", &s(&data), "--plot", &plot]);
    assert!(table.contains("mIoU") && table.contains("building"), "{table}");

    // lode complete: the label file in raw class ids, the mesh coloured by class.
    let vox = data.join("sequences/01/voxels/000000.bin");
    let (log, meshed) = lode_e2e::semantic_completion_is_labelled(&ck, &vox, &d.path().join("complete"));
    if meshed {
        assert!(log.contains("classes in the completion"), "{log}");
    }

    // A class count that is not the dataset's, and extension A with a U-Net that still reads
    // occupancy: clear errors naming the keys.
    let train_error = |semantic: &str, run: &str| {
        std::fs::write(&cfg, format!("{CONFIG}[model.semantic]\n{semantic}")).unwrap();
        let out = lode(&[
            "train",
            "--config",
            &s(&cfg),
            "--data",
            &s(&data),
            "--run",
            &s(&d.path().join(run)),
        ]);
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let err = train_error("mode = \"b\"\nclasses = 12\n", "r2");
    assert!(
        err.contains("classes = 12") && err.contains("20 learning classes"),
        "{err}"
    );
    let err = train_error("mode = \"a\"\n", "r3");
    assert!(
        err.contains("in_channels = 1") && err.contains("mode = \"a\""),
        "{err}"
    );
}

/// The shipped semantic model, `lode complete`'s default, completes a real scan into several
/// classes, written as raw SemanticKITTI ids, with a class-coloured mesh.
#[test]
fn shipped_semantic_model_labels_a_real_scan() {
    let Some(mini) = lode_e2e::kitti_mini() else {
        return;
    };
    let d = tempfile::tempdir().unwrap();
    let model = lode_e2e::workspace_root().join("models/lode-cpu-small-semantic.safetensors");
    let scan = mini.join("sequences/00/velodyne/000000.bin");
    let o = lode(&[
        "complete",
        scan.to_str().unwrap(),
        "--checkpoint",
        model.to_str().unwrap(),
        "--out",
        d.path().to_str().unwrap(),
    ]);
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{log}");
    assert!(log.contains("classes in the completion: "), "{log}");
    let p = lode_data::read_voxel_labels(d.path().join("000000.label")).unwrap();
    let mut ids: Vec<u16> = p.iter().copied().filter(|&l| l != 0).collect();
    ids.sort_unstable();
    ids.dedup();
    assert!(ids.len() >= 3, "{ids:?}");
    let map = lode_data::LabelMap::semantic_kitti();
    assert!(
        ids.iter()
            .all(|&l| map.raw_of_class(map.learning(l).unwrap()) == l),
        "{ids:?}"
    );
    // Road and building among them: the classes that dominate a street.
    assert!(ids.contains(&40) && ids.contains(&50), "{ids:?}");
    let mesh = lode_geom::read_ply(d.path().join("000000.ply")).unwrap();
    assert_eq!(mesh.colors.as_ref().map(Vec::len), Some(mesh.vertices.len()));
    // The real-frame proxy's ground truth is geometry only (one class): lode calibrate
    // refuses it and leaves the checkpoint as it was.
    if let Some(proxy) = lode_e2e::kitti_proxy() {
        let copy = d.path().join("semantic.safetensors");
        std::fs::copy(&model, &copy).unwrap();
        let o = lode(&[
            "calibrate",
            "--checkpoint",
            copy.to_str().unwrap(),
            "--data",
            proxy.to_str().unwrap(),
            "--limit",
            "1",
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains("cannot judge labels"),
            "{err}"
        );
        assert!(std::fs::read(&copy).unwrap() == std::fs::read(&model).unwrap());
    }
    // It is `lode complete`'s default for SemanticKITTI: the same prediction without
    // --checkpoint.
    let default = d.path().join("default");
    let o = lode(&[
        "complete",
        scan.to_str().unwrap(),
        "--out",
        default.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        std::fs::read(default.join("000000.label")).unwrap()
            == std::fs::read(d.path().join("000000.label")).unwrap(),
        "the default model's prediction differs from the semantic model's"
    );
}
