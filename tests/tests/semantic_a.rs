//! Semantic LODE, extension A (`[model.semantic] mode = "a"`): `lode train` trains the
//! segmentation U-Net, the dense SSC decoder and LODE on it (two stages), `lode eval` reports
//! per-class IoU and mIoU that the official scorer reproduces from the files it wrote, `lode
//! compare` shows them, `lode complete` writes raw class ids and a class-coloured mesh, and a
//! resumed run continues exactly.

use std::path::Path;

use lode_e2e::{Wall, lode, lode_ok, write_street_frame, write_two_split_dataset};
use serde_json::Value;

/// A tiny extension-A model on the full 256 x 256 x 32 grid (the decoder's widths 2 and 3),
/// one frame per step, two steps of the first stage.
const CONFIG: &str = r#"
epochs = 2
batch_size = 1
checkpoint_every = 2
validate_every = 0
validation_frames = 1
[model.unet]
in_channels = 20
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
[model.semantic]
mode = "a"
[model.semantic.a]
seg_channels = [4, 8]
seg_res_blocks = 1
ssc_stem = 2
ssc_width = 3
ssc_res_blocks = 0
dilations = [1, 2]
ssc_head = 4
pretrain_steps = 2
"#;

#[test]
fn extension_a_trains_evaluates_completes_and_resumes() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    write_two_split_dataset(&data);
    write_street_frame(&data.join("sequences/00"), 0, 0, Wall::HalfSeen, false);
    write_street_frame(&data.join("sequences/00"), 5, 12, Wall::HalfSeen, false);
    write_street_frame(&data.join("sequences/01"), 0, 6, Wall::HalfSeen, true);
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let cfg = d.path().join("a.toml");
    std::fs::write(&cfg, CONFIG).unwrap();
    let run = d.path().join("run");
    let train = |run: &Path, extra: &[&str]| {
        let mut args = vec![
            "train".to_string(),
            "--config".into(),
            s(&cfg),
            "--data".into(),
            s(&data),
            "--run".into(),
            s(run),
        ];
        args.extend(extra.iter().map(|a| a.to_string()));
        lode_ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    };
    train(&run, &[]);
    // Both cross-entropies are logged; the first two steps are the first stage (no SDF loss).
    let metrics = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    let lines: Vec<Value> = metrics
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 4, "{metrics}");
    for (i, m) in lines.iter().enumerate() {
        assert!(
            m["seg"].as_f64().unwrap() > 0.0 && m["ssc"].as_f64().unwrap() > 0.0,
            "{m}"
        );
        assert_eq!(m["pretrain"].as_bool().unwrap_or(false), i < 2, "{m}");
        assert_eq!(m["sdf"]["total"].as_f64().unwrap() == 0.0, i < 2, "{m}");
    }

    // Interrupted after step 1 (still the first stage) and resumed: the same steps.
    let run2 = d.path().join("run2");
    train(&run2, &["--until", "1"]);
    train(&run2, &["--resume"]);
    let again = std::fs::read_to_string(run2.join("metrics.jsonl")).unwrap();
    let strip = |t: &str| -> Vec<Value> {
        t.lines()
            .map(|l| {
                let mut v: Value = serde_json::from_str(l).unwrap();
                v.as_object_mut().unwrap().remove("seconds");
                v
            })
            .collect()
    };
    assert_eq!(strip(&again), strip(&metrics));

    // lode eval: per-class IoU and mIoU, and lode score agrees on the files it wrote.
    let ck = s(&run.join("model.safetensors"));
    let json = lode_e2e::semantic_eval_agrees_with_score(&ck, &data, d.path());
    // lode compare shows the semantic columns.
    let ev = d.path().join("a.json");
    std::fs::write(&ev, &json).unwrap();
    let plot = d.path().join("compare.png");
    let table = lode_ok(&["compare", &format!("ext-a={}", s(&ev)), "--plot", &s(&plot)]);
    assert!(table.contains("mIoU"), "{table}");

    // lode complete: raw class ids, the mesh coloured by class.
    let vox = data.join("sequences/01/voxels/000000.bin");
    lode_e2e::semantic_completion_is_labelled(&ck, &vox, &d.path().join("complete"));

    // A section for another mode, or the U-Net still reading occupancy: errors naming the key.
    let bad = |text: &str| {
        std::fs::write(&cfg, text).unwrap();
        let out = lode(&[
            "train",
            "--config",
            &s(&cfg),
            "--data",
            &s(&data),
            "--run",
            &s(&d.path().join("bad")),
        ]);
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let e = bad(&CONFIG.replace("in_channels = 20", "in_channels = 1"));
    assert!(e.contains("in_channels = 1") && e.contains("a.toml"), "{e}");
    let e = bad(&CONFIG.replace("mode = \"a\"", "mode = \"b\""));
    assert!(e.contains("[model.semantic.a]"), "{e}");
}
