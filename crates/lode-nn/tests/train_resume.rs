//! Training on a tiny dataset: metrics and checkpoints are written, validation runs, and a
//! run interrupted and resumed ends with exactly the parameters of an uninterrupted run.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use candle_core::Device;
use lode_data::{
    DatasetConfig, DatasetKind, SampleConfig, Split, Splits, VOLUME_VOXELS, read_voxel_labels,
    write_voxel_bits, write_voxel_labels,
};
use lode_geom::VoxelGrid;
use lode_nn::{
    Checkpoint, LodeConfig, MlpConfig, RealValidation, Selection, SemanticConfig, SemanticMode, StepMetrics,
    TrainConfig, TrainEvent, TrainSummary, UNetConfig, best_checkpoint, last_checkpoint, load_model, train,
};

fn write_frame(seq: &Path, frame: u32, shift: usize) {
    let g = VoxelGrid::SEMANTIC_KITTI;
    let mut labels = vec![0u16; VOLUME_VOXELS];
    let mut input = vec![false; VOLUME_VOXELS];
    for x in 20..60 {
        for y in (100 + shift)..(140 + shift) {
            // Road, and sidewalk along one side: two classes, so a semantic model has an mIoU.
            labels[g.linear([x, y, 5])] = if x < 50 { 40 } else { 48 };
            if (x + y) % 3 == 0 {
                input[g.linear([x, y, 5])] = true;
            }
        }
    }
    let dir = seq.join("voxels");
    write_voxel_bits(dir.join(format!("{frame:06}.bin")), &input).unwrap();
    write_voxel_bits(
        dir.join(format!("{frame:06}.invalid")),
        &vec![false; VOLUME_VOXELS],
    )
    .unwrap();
    write_voxel_labels(dir.join(format!("{frame:06}.label")), &labels).unwrap();
}

/// Trains `cfg` into `run` and stops it after step `at`, as Ctrl-C would.
fn train_stopped_after(cfg: &TrainConfig, data: &Path, run: &Path, at: usize) -> TrainSummary {
    let stop = AtomicBool::new(false);
    train(cfg, data, run, false, &Device::Cpu, &stop, |e| {
        if let TrainEvent::Step(m) = e
            && m.step == at
        {
            stop.store(true, Ordering::Relaxed);
        }
    })
    .unwrap()
}

/// Trains `cfg` into `run`, stopped after step 3, then resumed to the end.
fn interrupted_then_resumed(cfg: &TrainConfig, data: &Path, run: &Path) -> TrainSummary {
    train_stopped_after(cfg, data, run, 3);
    train(
        cfg,
        data,
        run,
        true,
        &Device::Cpu,
        &AtomicBool::new(false),
        |_| {},
    )
    .unwrap()
}

fn dataset(root: &Path) {
    DatasetConfig {
        kind: DatasetKind::SemanticKitti,
        splits: Splits {
            train: vec!["00".into()],
            valid: vec!["01".into()],
            test: vec![],
        },
    }
    .write(root)
    .unwrap();
    write_frame(&root.join("sequences/00"), 0, 0);
    write_frame(&root.join("sequences/00"), 5, 10);
    write_frame(&root.join("sequences/00"), 10, 20);
    write_frame(&root.join("sequences/01"), 0, 5);
}

fn config() -> TrainConfig {
    TrainConfig {
        model: LodeConfig {
            unet: UNetConfig {
                channels: vec![4, 8],
                res_blocks: 1,
                prune: vec![true],
                embedding_hidden: vec![],
                embedding_dim: 8,
                ..UNetConfig::default()
            },
            mlp: MlpConfig {
                embed_dim: 8,
                width: 16,
                hidden_layers: 2,
                ..MlpConfig::default()
            },
            ..LodeConfig::default()
        },
        samples: SampleConfig {
            on_surface: 400,
            off_uniform: 200,
            off_empty: 200,
            max_rotation_deg: 10,
            ..SampleConfig::default()
        },
        epochs: 3,
        batch_size: 2,
        checkpoint_every: 2,
        validate_every: 3,
        validation_frames: 1,
        ..TrainConfig::default()
    }
}

/// The steps a run logged in its `metrics.jsonl`.
fn metrics_of(run: &Path) -> Vec<StepMetrics> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn params_of(ck: &Path) -> Vec<Vec<f32>> {
    let m = load_model(ck, &Device::Cpu).unwrap();
    m.params()
        .vars()
        .iter()
        .map(|(_, v)| v.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap())
        .collect()
}

#[test]
fn train_validate_checkpoint_and_resume_exactly() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    dataset(&data);
    let cfg = config();
    let never = AtomicBool::new(false);

    // Uninterrupted: 3 frames / batch 2 = 2 steps per epoch, 3 epochs = 6 steps.
    let run_a = d.path().join("a");
    let mut validations = 0;
    let s = train(&cfg, &data, &run_a, false, &Device::Cpu, &never, |e| {
        if let TrainEvent::Validation { report, .. } = e {
            validations += 1;
            assert_eq!(report.frames, 1);
            assert_eq!(report.thresholds.len(), 8);
        }
    })
    .unwrap();
    assert_eq!(s.steps, 6);
    assert!(!s.interrupted);
    assert_eq!(validations, 2, "steps 3 and 6");
    let lines = metrics_of(&run_a);
    assert_eq!(
        lines.iter().map(|m| m.step).collect::<Vec<_>>(),
        vec![1, 2, 3, 4, 5, 6]
    );
    assert!(
        lines
            .iter()
            .all(|m| m.loss.is_finite() && m.grad_norm.is_finite())
    );
    assert!(lines[2].val_iou.is_some());

    // Interrupted after 3 steps (Ctrl-C), then resumed.
    let run_b = d.path().join("b");
    let s = train_stopped_after(&cfg, &data, &run_b, 3);
    assert!(s.interrupted);
    assert_eq!(s.steps, 3);
    let s = train(&cfg, &data, &run_b, true, &Device::Cpu, &never, |_| {}).unwrap();
    assert_eq!(s.steps, 6);
    let lines = std::fs::read_to_string(run_b.join("metrics.jsonl")).unwrap();
    assert_eq!(lines.lines().count(), 6, "the resumed log has each step once");
    assert_eq!(
        params_of(&last_checkpoint(&run_a)),
        params_of(&last_checkpoint(&run_b))
    );

    // A frame cache of one frame (every draw of another frame reads it again) trains exactly
    // the same, and is no reason to refuse a resume.
    let run_c = d.path().join("c");
    let tiny_cache = TrainConfig {
        cache_frames: 1,
        ..cfg.clone()
    };
    train(&tiny_cache, &data, &run_c, false, &Device::Cpu, &never, |_| {}).unwrap();
    assert_eq!(
        params_of(&last_checkpoint(&run_a)),
        params_of(&last_checkpoint(&run_c))
    );
    train(&tiny_cache, &data, &run_b, true, &Device::Cpu, &never, |_| {}).unwrap();

    // Another number of epochs moves the end only: a 2-epoch run resumed with 3 epochs ends
    // with the weights of the uninterrupted 3-epoch run.
    let run_d = d.path().join("d");
    let short = TrainConfig {
        epochs: 2,
        ..cfg.clone()
    };
    assert_eq!(
        train(&short, &data, &run_d, false, &Device::Cpu, &never, |_| {})
            .unwrap()
            .steps,
        4
    );
    let s = train(&cfg, &data, &run_d, true, &Device::Cpu, &never, |_| {}).unwrap();
    assert_eq!(s.steps, 6);
    assert_eq!(
        params_of(&last_checkpoint(&run_a)),
        params_of(&last_checkpoint(&run_d))
    );
    // A checkpoint beyond the new end is an error naming it.
    let e = train(&short, &data, &run_a, true, &Device::Cpu, &never, |_| {}).unwrap_err();
    assert!(
        e.to_string().contains("step 6") && e.to_string().contains("last.safetensors"),
        "{e}"
    );

    // Resuming with another configuration is refused.
    let mut other = cfg.clone();
    other.seed = 5;
    let e = train(&other, &data, &run_b, true, &Device::Cpu, &never, |_| {}).unwrap_err();
    assert!(e.to_string().contains("another training configuration"), "{e}");
}

/// A second (real) validation set: judged on its own schedule, logged as `real_val_*`, and the
/// best checkpoint is the step with the highest IoU on it; an interrupted and resumed run
/// selects the same step with the same weights.
#[test]
fn real_validation_selects_the_best_checkpoint_and_resumes() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    dataset(&data);
    let mut cfg = config();
    cfg.real_validation = Some(RealValidation {
        data: data.clone(),
        split: Split::Valid,
        sequences: vec![],
        frames: 0,
        every: 2,
        carve: true,
    });
    let never = AtomicBool::new(false);
    let run_a = d.path().join("a");
    let mut sets = Vec::new();
    let a = train(&cfg, &data, &run_a, false, &Device::Cpu, &never, |e| {
        if let TrainEvent::Validation { step, set, .. } = e {
            sets.push((*step, *set));
        }
    })
    .unwrap();
    assert_eq!(
        sets,
        vec![
            (2, "real"),
            (3, "dataset"),
            (4, "real"),
            (6, "dataset"),
            (6, "real")
        ]
    );
    let lines = metrics_of(&run_a);
    let real: Vec<(usize, f64)> = lines
        .iter()
        .filter_map(|m| Some((m.step, m.real_val_iou?)))
        .collect();
    assert_eq!(real.iter().map(|r| r.0).collect::<Vec<_>>(), vec![2, 4, 6]);
    assert!(
        lines
            .iter()
            .all(|m| m.real_val_iou.is_some() == m.real_val_threshold.is_some())
    );
    // The first step with the highest real IoU.
    let top = real.iter().map(|r| r.1).fold(f64::NEG_INFINITY, f64::max);
    let want = real.iter().find(|r| r.1 == top).unwrap().0;
    let best = a.best.clone().expect("a best checkpoint");
    assert_eq!(best.set, "real");
    assert_eq!(best.step, want);
    assert_eq!(best.iou, top);
    assert_eq!(best.path, best_checkpoint(&run_a));
    let th = lines
        .iter()
        .find(|m| m.step == want)
        .unwrap()
        .real_val_threshold
        .unwrap();
    assert_eq!(best.threshold, th);
    let ck = Checkpoint::read(&best.path).unwrap();
    assert_eq!(ck.extra("best_step"), Some(want.to_string().as_str()));
    assert_eq!(ck.extra("threshold"), Some(th.to_string().as_str()));

    // Interrupted after step 3 (one real validation done), then resumed: the same selection.
    let run_b = d.path().join("b");
    let b = interrupted_then_resumed(&cfg, &data, &run_b);
    let best_b = b.best.expect("a best checkpoint after resuming");
    assert_eq!(
        (best_b.step, best_b.iou, best_b.threshold),
        (best.step, best.iou, best.threshold)
    );
    assert_eq!(
        params_of(&best_checkpoint(&run_a)),
        params_of(&best_checkpoint(&run_b))
    );

    // A missing real set is an error naming the key.
    cfg.real_validation.as_mut().unwrap().data = d.path().join("nowhere");
    let e = train(
        &cfg,
        &data,
        &d.path().join("c"),
        false,
        &Device::Cpu,
        &never,
        |_| {},
    )
    .unwrap_err();
    assert!(e.to_string().contains("real_validation.data"), "{e}");
}

/// `[real_validation] sequences` judges the named sequences instead of the split (a selection
/// half of the real proxy, the rest kept for the report), and an absent one is an error naming
/// its directory before anything is trained.
#[test]
fn real_validation_judges_the_named_sequences() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    dataset(&data);
    let mut cfg = config();
    cfg.epochs = 1;
    let rv = |sequences: Vec<String>| RealValidation {
        data: data.clone(),
        split: Split::Valid,
        sequences,
        frames: 0,
        every: 1,
        carve: false,
    };
    let never = AtomicBool::new(false);
    for (sequences, want) in [
        (vec![], 1),
        (vec!["00".to_string()], 3),
        (vec!["00".into(), "01".into()], 4),
    ] {
        cfg.real_validation = Some(rv(sequences.clone()));
        let mut judged = Vec::new();
        let run = d.path().join(format!("run-{}", sequences.join("-")));
        train(&cfg, &data, &run, false, &Device::Cpu, &never, |e| {
            if let TrainEvent::Validation {
                set: "real", report, ..
            } = e
            {
                judged.push(report.frames);
            }
        })
        .unwrap();
        assert!(!judged.is_empty(), "{sequences:?}: no real validation");
        assert!(
            judged.iter().all(|&n| n == want),
            "{sequences:?}: {judged:?} frames, want {want}"
        );
    }
    cfg.real_validation = Some(rv(vec!["07".into()]));
    let e = train(
        &cfg,
        &data,
        &d.path().join("bad"),
        false,
        &Device::Cpu,
        &never,
        |_| {},
    )
    .unwrap_err();
    assert!(e.to_string().contains("sequences/07"), "{e}");
    assert!(!d.path().join("bad/metrics.jsonl").exists());
}

/// `select_by = "miou"`: a semantic model's synthetic validation mIoU is logged and selects
/// the best checkpoint even with a real set (which has no classes and is only logged), and a
/// resumed run selects the same one.
#[test]
fn miou_selects_the_best_checkpoint_of_a_semantic_model() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    dataset(&data);
    let mut cfg = config();
    cfg.model.semantic = SemanticConfig {
        mode: SemanticMode::B,
        ..SemanticConfig::default()
    };
    cfg.validate_every = 2;
    cfg.select_by = Selection::Miou;
    cfg.real_validation = Some(RealValidation {
        data: data.clone(),
        split: Split::Valid,
        sequences: vec![],
        frames: 0,
        every: 3,
        carve: false,
    });
    let never = AtomicBool::new(false);
    let run_a = d.path().join("a");
    let a = train(&cfg, &data, &run_a, false, &Device::Cpu, &never, |_| {}).unwrap();
    let lines = metrics_of(&run_a);
    let miou: Vec<(usize, f64)> = lines.iter().filter_map(|m| Some((m.step, m.val_miou?))).collect();
    assert_eq!(miou.iter().map(|r| r.0).collect::<Vec<_>>(), vec![2, 4, 6]);
    assert!(lines.iter().all(|m| m.val_miou.is_some() == m.val_iou.is_some()));
    assert_eq!(lines.iter().filter(|m| m.real_val_iou.is_some()).count(), 2);
    let top = miou.iter().map(|r| r.1).fold(f64::NEG_INFINITY, f64::max);
    let want = miou.iter().find(|r| r.1 == top).unwrap().0;
    let best = a.best.clone().expect("a best checkpoint");
    assert_eq!(
        (best.set.as_str(), best.step, best.miou),
        ("dataset", want, Some(top))
    );
    let at = lines.iter().find(|m| m.step == want).unwrap();
    assert_eq!(Some(best.iou), at.val_iou);
    let ck = Checkpoint::read(&best.path).unwrap();
    assert_eq!(ck.extra("best_miou"), Some(format!("{top:e}").as_str()));

    // Interrupted after step 3, then resumed: the same selection, the same weights.
    let run_b = d.path().join("b");
    let b = interrupted_then_resumed(&cfg, &data, &run_b);
    let best_b = b.best.expect("a best checkpoint after resuming");
    assert_eq!(
        (best_b.step, best_b.miou, best_b.iou),
        (best.step, best.miou, best.iou)
    );
    assert_eq!(
        params_of(&best_checkpoint(&run_a)),
        params_of(&best_checkpoint(&run_b))
    );
}

/// `select_by = "miou"` on a validation split whose ground truth holds one class (as the
/// real-frame proxy's): an error naming the dataset, not a selection by an mIoU of nothing.
#[test]
fn miou_selection_on_a_ground_truth_of_one_class_is_an_error() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    dataset(&data);
    let path = data.join("sequences/01/voxels/000000.label");
    let road: Vec<u16> = read_voxel_labels(&path)
        .unwrap()
        .into_iter()
        .map(|l| if l == 0 { 0 } else { 40 })
        .collect();
    write_voxel_labels(&path, &road).unwrap();
    let mut cfg = config();
    cfg.model.semantic = SemanticConfig {
        mode: SemanticMode::B,
        ..SemanticConfig::default()
    };
    cfg.validate_every = 2;
    cfg.select_by = Selection::Miou;
    let never = AtomicBool::new(false);
    let e = train(
        &cfg,
        &data,
        &d.path().join("run"),
        false,
        &Device::Cpu,
        &never,
        |_| {},
    )
    .unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("one class") && msg.contains(data.to_str().unwrap()),
        "{msg}"
    );
}

/// `init` starts from a checkpoint's weights: with a learning rate of 0 a run ends exactly
/// where its init checkpoint was (and without `init` it does not); a checkpoint of another
/// model is an error naming the file. A run with a partial ground truth trains and resumes
/// exactly.
#[test]
fn init_starts_from_a_checkpoint_and_partial_ground_truth_trains() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    dataset(&data);
    let never = AtomicBool::new(false);
    let run = |cfg: &TrainConfig, dir: &str| {
        let r = d.path().join(dir);
        train(cfg, &data, &r, false, &Device::Cpu, &never, |_| {}).map(|_| r)
    };
    let trained = run(&config(), "a").unwrap();
    let init = last_checkpoint(&trained);
    let mut frozen = TrainConfig {
        init: Some(init.clone()),
        validate_every: 0,
        ..config()
    };
    frozen.optim.adam.lr = 0.0;
    frozen.optim.schedule.base_lr = 0.0;
    let from_init = run(&frozen, "b").unwrap();
    assert_eq!(params_of(&last_checkpoint(&from_init)), params_of(&init));
    let scratch = run(
        &TrainConfig {
            init: None,
            ..frozen.clone()
        },
        "c",
    )
    .unwrap();
    assert_ne!(params_of(&last_checkpoint(&scratch)), params_of(&init));

    let mut other = frozen.clone();
    other.model.mlp.width = 24;
    let err = run(&other, "d").unwrap_err().to_string();
    assert!(err.contains(&init.display().to_string()), "{err}");

    let partial = TrainConfig {
        samples: SampleConfig {
            partial_ground_truth: true,
            ..config().samples
        },
        ..config()
    };
    let straight = run(&partial, "e").unwrap();
    let resumed = d.path().join("f");
    interrupted_then_resumed(&partial, &data, &resumed);
    assert_eq!(
        params_of(&last_checkpoint(&straight)),
        params_of(&last_checkpoint(&resumed))
    );
    // The rotated-in corners are unknown, so the pruning loss is not the reference's.
    assert_ne!(
        params_of(&last_checkpoint(&straight)),
        params_of(&last_checkpoint(&trained))
    );
}
