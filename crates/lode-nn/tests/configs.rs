//! The shipped configurations parse, and `configs/semantickitti.toml` is exactly the
//! reference (`TrainConfig::default()`).

use std::path::PathBuf;

use lode_nn::{Lode, TrainConfig};

/// Every training configuration in configs/ (the others are `lode synth`'s, `lode
/// voxelize`'s and the baselines').
const TRAINING_CONFIGS: &[&str] = &[
    "semantickitti.toml",
    "semanticposs.toml",
    "cpu-small.toml",
    "cpu-small-400.toml",
    "cpu-small-realsel.toml",
    "finetune-partial.toml",
    "cpu-small-b.toml",
    "cpu-small-b-400.toml",
    "cpu-small-b-400-wide.toml",
    "cpu-small-b-400-e32.toml",
    "cpu-small-b-400-e32-labels.toml",
    "cpu-small-b-1000-labels.toml",
    "cpu-small-b-800-labels.toml",
    "cpu-small-b-near.toml",
    "cpu-small-g-400-e32.toml",
    "cpu-small-g-400-e32-more.toml",
    "cpu-small-g-1000.toml",
    "cpu-small-g-800.toml",
    "cpu-small-a.toml",
    "cpu-small-a-400-e32.toml",
    "semantickitti-a.toml",
    "semantickitti-b.toml",
];

fn configs() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs")
}

/// The configuration `before` of the stage that `c` continues, checked to be where `c`
/// starts: `init` is `before`'s run's model, `runs/<before's stem>/model.safetensors`.
fn stage_after(c: &TrainConfig, before: &str) -> TrainConfig {
    let stem = before.strip_suffix(".toml").expect("a .toml name");
    assert_eq!(
        c.init,
        Some(PathBuf::from(format!("runs/{stem}/model.safetensors"))),
        "the stage after {before}"
    );
    TrainConfig::load(configs().join(before)).unwrap()
}

#[test]
fn semantickitti_config_is_the_reference() {
    let c = TrainConfig::load(configs().join("semantickitti.toml")).unwrap();
    assert_eq!(c, TrainConfig::default());
}

#[test]
fn every_config_parses_and_builds_a_model() {
    for &name in TRAINING_CONFIGS {
        let c = TrainConfig::load(configs().join(name)).unwrap_or_else(|e| panic!("{e}"));
        if name == "cpu-small-400.toml" {
            // The study recipe: the shipped architecture, judged on the real-frame proxy.
            let shipped = TrainConfig::load(configs().join("cpu-small.toml")).unwrap();
            assert_eq!(c.model, shipped.model);
            let rv = c.real_validation.as_ref().expect("[real_validation]");
            assert!(rv.data.ends_with("semantickitti-proxy") && rv.frames == 12);
        }
        if name == "cpu-small-realsel.toml" {
            // The shipped recipe exactly, its checkpoint chosen on the proxy's selection half.
            let shipped = TrainConfig::load(configs().join("cpu-small.toml")).unwrap();
            let rv = c.real_validation.clone().expect("[real_validation]");
            assert_eq!(
                TrainConfig {
                    real_validation: None,
                    ..c.clone()
                },
                shipped
            );
            assert!(rv.data.ends_with("semantickitti-proxy") && rv.carve);
            assert_eq!(rv.sequences, ["01", "04", "06", "09"]);
        }
        if name == "finetune-partial.toml" {
            // The shipped architecture (init needs it), from the shipped model, on a partial
            // ground truth.
            let shipped = TrainConfig::load(configs().join("cpu-small.toml")).unwrap();
            assert_eq!(c.model, shipped.model);
            assert_eq!(
                c.init.as_deref(),
                Some(std::path::Path::new("models/lode-cpu-small.safetensors"))
            );
            assert!(c.samples.partial_ground_truth && !shipped.samples.partial_ground_truth);
            let ck = lode_nn::Checkpoint::read(configs().join("..").join(c.init.as_ref().unwrap())).unwrap();
            let model = Lode::new(c.model.clone(), &candle_core::Device::Cpu).unwrap();
            ck.load_into(model.params(), &model.config_json(), &candle_core::Device::Cpu)
                .expect("the shipped model has the configuration's architecture");
        }
        if name == "cpu-small-b-400.toml" {
            // The shipped semantic model (configs/cpu-small-b.toml) on ten times the frames:
            // only the schedule differs.
            let shipped = TrainConfig::load(configs().join("cpu-small-b.toml")).unwrap();
            assert_eq!(c.model, shipped.model);
        }
        if name == "cpu-small-b-400-wide.toml" {
            // configs/cpu-small-b-400.toml with wider embeddings and heads, for 16 epochs.
            let narrow = TrainConfig::load(configs().join("cpu-small-b-400.toml")).unwrap();
            let mut same = c.clone();
            same.epochs = narrow.epochs;
            same.model.unet.embedding_hidden = narrow.model.unet.embedding_hidden.clone();
            same.model.unet.embedding_dim = narrow.model.unet.embedding_dim;
            same.model.mlp.embed_dim = narrow.model.mlp.embed_dim;
            same.model.mlp.width = narrow.model.mlp.width;
            assert_eq!(same, narrow);
            assert_eq!(
                (c.epochs, c.model.unet.embedding_dim, c.model.mlp.width),
                (16, 32, 128)
            );
        }
        if name == "cpu-small-b-400-e32.toml" {
            // The wider recipe with the geometry model's 64-wide heads.
            let wide = TrainConfig::load(configs().join("cpu-small-b-400-wide.toml")).unwrap();
            let mut same = c.clone();
            same.model.mlp.width = wide.model.mlp.width;
            assert_eq!(same, wide);
            assert_eq!((c.model.unet.embedding_dim, c.model.mlp.width), (32, 64));
        }
        if name == "cpu-small-b-400-e32-labels.toml" {
            // The second stage: the first stage's model (init), extra label-head points, a
            // lower learning rate, no validation (the last step).
            let first = stage_after(&c, "cpu-small-b-400-e32.toml");
            assert_eq!(c.model, first.model);
            assert_eq!(
                (c.samples.label_on_surface, c.samples.label_off_empty),
                (16_000, 16_000)
            );
            let mut same = c.clone();
            same.init = None;
            same.samples.label_on_surface = 0;
            same.samples.label_off_empty = 0;
            same.epochs = first.epochs;
            same.validate_every = first.validate_every;
            same.optim = first.optim.clone();
            assert_eq!(same, first);
            assert_eq!((c.epochs, c.validate_every), (12, 0));
        }
        if name == "cpu-small-b-1000-labels.toml" {
            // The third stage: the second stage's recipe from its model (init), 5 epochs of
            // the 980 frames of data/campus-1000.
            let second = stage_after(&c, "cpu-small-b-400-e32-labels.toml");
            assert_eq!(c.epochs, 5);
            let mut same = c.clone();
            same.init = second.init.clone();
            same.epochs = second.epochs;
            assert_eq!(same, second);
        }
        if name == "cpu-small-b-800-labels.toml" {
            // The fourth stage (the shipped semantic model's): the third stage's recipe from its
            // model (init), on the 780 frames of data/campus-800.
            let third = stage_after(&c, "cpu-small-b-1000-labels.toml");
            let mut same = c.clone();
            same.init = third.init.clone();
            assert_eq!(same, third);
        }
        if name == "cpu-small-b-near.toml" {
            // The fifth-stage experiment: the fourth stage's recipe from its model, 2 epochs at
            // a lower learning rate, half of the label head's empty points next to a surface.
            let fourth = stage_after(&c, "cpu-small-b-800-labels.toml");
            assert_eq!(
                (c.epochs, c.samples.label_off_empty, c.samples.label_near_empty),
                (2, 8_000, 8_000)
            );
            assert_eq!(c.optim.adam.lr, 1.3e-4);
            assert_eq!(c.optim.schedule.base_lr, c.optim.adam.lr);
            let mut same = c.clone();
            same.init = fourth.init.clone();
            same.epochs = fourth.epochs;
            same.samples.label_off_empty = fourth.samples.label_off_empty;
            same.samples.label_near_empty = fourth.samples.label_near_empty;
            same.optim = fourth.optim.clone();
            assert_eq!(same, fourth);
        }
        if let Some((semantic, init)) = match name {
            "cpu-small-g-400-e32.toml" => Some(("cpu-small-b-400-e32.toml", None)),
            "cpu-small-g-400-e32-more.toml" => {
                Some(("cpu-small-b-400-e32-labels.toml", Some("cpu-small-g-400-e32")))
            }
            "cpu-small-g-1000.toml" => {
                Some(("cpu-small-b-1000-labels.toml", Some("cpu-small-g-400-e32-more")))
            }
            "cpu-small-g-800.toml" => Some(("cpu-small-b-800-labels.toml", Some("cpu-small-g-1000"))),
            _ => None,
        } {
            // The equal-budget control: the semantic stage without the label head (its
            // networks, data, steps and learning rates), from the control's stage before,
            // selected by the completion IoU.
            let b = TrainConfig::load(configs().join(semantic)).unwrap();
            let m = Lode::new(c.model.clone(), &candle_core::Device::Cpu).unwrap();
            assert!(!m.is_semantic(), "{name}");
            assert_eq!(c.select_by, lode_nn::Selection::Iou, "{name}");
            assert_eq!(
                c.init,
                init.map(|r| PathBuf::from(format!("runs/{r}/model.safetensors"))),
                "{name}"
            );
            let mut same = c.clone();
            same.model.semantic = b.model.semantic.clone();
            same.samples.label_on_surface = b.samples.label_on_surface;
            same.samples.label_off_empty = b.samples.label_off_empty;
            same.select_by = b.select_by;
            same.init = b.init.clone();
            assert_eq!(same, b, "{name}");
        }
        if name == "cpu-small-a-400-e32.toml" {
            // Extension A with extension B's shipped embeddings and schedule.
            let a = TrainConfig::load(configs().join("cpu-small-a.toml")).unwrap();
            let b = TrainConfig::load(configs().join("cpu-small-b-400-e32.toml")).unwrap();
            assert_eq!(c.model.unet.embedding_dim, b.model.unet.embedding_dim);
            assert_eq!(c.model.unet.embedding_hidden, b.model.unet.embedding_hidden);
            assert_eq!(c.model.mlp, b.model.mlp);
            assert_eq!(
                (
                    c.epochs,
                    c.validate_every,
                    c.validation_frames,
                    c.select_by,
                    &c.optim
                ),
                (
                    b.epochs,
                    b.validate_every,
                    b.validation_frames,
                    b.select_by,
                    &b.optim
                )
            );
            let ext = c.model.semantic.a.clone().expect("[model.semantic.a]");
            assert_eq!(ext.pretrain_steps, 380);
            let mut same = c.clone();
            same.model.unet = a.model.unet.clone();
            same.model.mlp = a.model.mlp.clone();
            same.model.semantic.a = a.model.semantic.a.clone();
            same.epochs = a.epochs;
            same.validate_every = a.validate_every;
            same.validation_frames = a.validation_frames;
            same.select_by = a.select_by;
            same.optim = a.optim.clone();
            assert_eq!(same, a);
        }
        if name.starts_with("semantickitti-") {
            // The reference LODE plus the extension: only [model.semantic] (and, for A, the
            // U-Net's input channels) differ from configs/semantickitti.toml.
            let mut geometry = c.clone();
            geometry.model.semantic = Default::default();
            geometry.model.unet.in_channels = 1;
            assert_eq!(geometry, TrainConfig::default(), "{name}");
        }
        if ["cpu-small-a.toml", "cpu-small-b.toml", "cpu-small-b-400.toml"].contains(&name) {
            // Extension A and B at CPU size: the shipped geometry recipe plus the extension.
            let shipped = TrainConfig::load(configs().join("cpu-small.toml")).unwrap();
            let mut geometry = c.model.clone();
            geometry.semantic = Default::default();
            geometry.unet.in_channels = 1;
            assert_eq!(geometry, shipped.model, "{name}");
            let m = Lode::new(c.model.clone(), &candle_core::Device::Cpu).unwrap();
            assert!(m.is_semantic());
            assert!(m.params().count() * 4 < 20_000_000, "{name}");
        }
        if name == "cpu-small.toml" {
            let m = Lode::new(c.model.clone(), &candle_core::Device::Cpu).unwrap();
            let n = m.params().count();
            // Shipped as a checkpoint of at most 20 MB (4 bytes per parameter).
            assert!(n * 4 < 20_000_000, "{n} parameters");
        }
    }
}

/// No training configuration in configs/ escapes `every_config_parses_and_builds_a_model`.
#[test]
fn every_training_config_is_checked() {
    let mut missing = Vec::new();
    for entry in std::fs::read_dir(configs()).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        let other = name.starts_with("synth") || name.starts_with("voxelize-");
        if name.ends_with(".toml") && !other && !TRAINING_CONFIGS.contains(&name.as_str()) {
            missing.push(name);
        }
    }
    assert!(missing.is_empty(), "add to TRAINING_CONFIGS: {missing:?}");
}

#[test]
fn a_typo_in_a_config_is_an_error_naming_the_file_and_key() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("bad.toml");
    std::fs::write(&p, "epochs = 3\nbatch_szie = 2\n").unwrap();
    let e = TrainConfig::load(&p).unwrap_err().to_string();
    assert!(e.contains("bad.toml") && e.contains("batch_szie"), "{e}");
}

#[test]
fn two_different_learning_rates_are_an_error() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("lr.toml");
    std::fs::write(
        &p,
        "[optim.adam]\nlr = 0.001\n[optim.schedule]\nbase_lr = 0.0001\n",
    )
    .unwrap();
    let e = TrainConfig::load(&p).unwrap_err().to_string();
    assert!(
        e.contains("lr.toml") && e.contains("base_lr") && e.contains("0.001"),
        "{e}"
    );
    std::fs::write(
        &p,
        "[optim.adam]\nlr = 0.001\n[optim.schedule]\nbase_lr = 0.001\n",
    )
    .unwrap();
    assert_eq!(TrainConfig::load(&p).unwrap().optim.schedule.lr_at(0), 0.001);
}

#[test]
fn selection_by_miou_needs_a_semantic_model() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("sel.toml");
    std::fs::write(&p, "select_by = \"miou\"\n").unwrap();
    let e = TrainConfig::load(&p).unwrap_err().to_string();
    assert!(
        e.contains("sel.toml") && e.contains("select_by") && e.contains("semantic"),
        "{e}"
    );
    std::fs::write(&p, "select_by = \"miou\"\n[model.semantic]\nmode = \"b\"\n").unwrap();
    assert_eq!(TrainConfig::load(&p).unwrap().select_by, lode_nn::Selection::Miou);
    std::fs::write(&p, "select_by = \"miuo\"\n").unwrap();
    let e = TrainConfig::load(&p).unwrap_err().to_string();
    assert!(e.contains("sel.toml") && e.contains("miuo"), "{e}");
}

/// Prints the reference configuration as TOML (`cargo test -p lode-nn --test configs --
/// --ignored --nocapture print_reference`), the source of configs/semantickitti.toml.
#[test]
#[ignore]
fn print_reference() {
    println!("{}", toml::to_string(&TrainConfig::default()).unwrap());
}

#[test]
fn label_head_points_need_extension_b() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("labels.toml");
    let semantic = |mode: &str, inputs: usize| {
        format!(
            "[samples]\nlabel_on_surface = 100\n[model.unet]\nin_channels = {inputs}\n[model.semantic]\nmode = \"{mode}\"\nclasses = 20\n"
        )
    };
    std::fs::write(&p, "[samples]\nlabel_off_empty = 10\n").unwrap();
    let e = TrainConfig::load(&p).unwrap_err().to_string();
    assert!(
        e.contains("labels.toml") && e.contains("label_off_empty") && e.contains("mode = \"b\""),
        "{e}"
    );
    std::fs::write(&p, semantic("a", 20)).unwrap();
    let e = TrainConfig::load(&p).unwrap_err().to_string();
    assert!(e.contains("labels.toml") && e.contains("label_on_surface"), "{e}");
    std::fs::write(&p, semantic("b", 1)).unwrap();
    let c = TrainConfig::load(&p).unwrap();
    assert_eq!((c.samples.label_on_surface, c.samples.label_off_empty), (100, 0));
}
