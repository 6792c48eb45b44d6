//! The training loop of the reference recipe (the paper's §IV-F, the reference code's `opt.yaml`): Adam, step decay of
//! the learning rate per epoch, gradient-norm clipping, batches prepared on a background
//! thread, validation IoU, JSON-lines metrics, atomic checkpoints and exact resumption.
//!
//! Determinism and resumption: the frame order of epoch `e` and the sample drawn for step
//! `s` come from RNGs seeded by `(seed, e)` and `(seed, s)`, never from a stream that would
//! have to be replayed, so a run resumed from the checkpoint of step `s` draws exactly the
//! batches the uninterrupted run would have drawn. The checkpoint holds the parameters, the
//! batch-norm statistics and the optimiser moments.

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::sync_channel;
use std::time::Instant;

use candle_core::{Device, Result};
use lode_data::{DatasetIndex, FrameGeometry, SampleConfig, Split, TrainingSample, VoxelFrame, draw_sample};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::adam::Adam;
use crate::checkpoint::{Checkpoint, save_checkpoint};
use crate::error::{NnError, NnResult};
use crate::eval::{EvalReport, REFERENCE_THRESHOLDS, ThresholdScores, evaluate_frames};
use crate::lode::{Lode, LodeBatch, LodeConfig, QueryRegion, SemanticMode};
use crate::loss::SdfLossValues;
use crate::optim::{AdamConfig, StepLr, clip_grad_norm};

/// Optimiser settings; the defaults are the reference's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OptimConfig {
    /// Adam.
    pub adam: AdamConfig,
    /// Learning-rate decay per `step_epochs` epochs.
    pub schedule: StepLr,
    /// Global gradient-norm clipping (1.0).
    pub clip_grad_norm: f64,
}

impl Default for OptimConfig {
    fn default() -> Self {
        Self {
            adam: AdamConfig::default(),
            schedule: StepLr::default(),
            clip_grad_norm: 1.0,
        }
    }
}

/// A training configuration (`configs/*.toml`); the defaults are the reference's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// The model.
    pub model: LodeConfig,
    /// The sample recipe.
    pub samples: SampleConfig,
    /// Optimiser and schedule.
    pub optim: OptimConfig,
    /// Epochs over the training frames (200).
    pub epochs: usize,
    /// Frames per step (2).
    pub batch_size: usize,
    /// Seed of frame order and samples.
    pub seed: u64,
    /// Steps between checkpoints (and one at the end).
    pub checkpoint_every: usize,
    /// Steps between validations (0: only at the end).
    pub validate_every: usize,
    /// Validation frames (the first ones of the validation split).
    pub validation_frames: usize,
    /// Thresholds of the validation sweep.
    pub thresholds: Vec<f32>,
    /// A second validation set, judged beside the first (the real-frame proxy
    /// `../shared/data/semantickitti-proxy`); when present, it selects the best checkpoint
    /// (unless `select_by = "miou"`).
    pub real_validation: Option<RealValidation>,
    /// What selects the best checkpoint: the completion IoU (`"iou"`, the default: of the real
    /// set when there is one) or, for a semantic model, the mIoU of the training data's
    /// validation split (`"miou"`; a real set, which has no classes, is then only logged).
    #[serde(skip_serializing_if = "Selection::is_default")]
    pub select_by: Selection,
    /// Training frames kept in memory with their geometry (about 18 MB each; 400, about
    /// 7 GB); beyond it the oldest is dropped and read again when drawn. It does not change
    /// what is trained, so it is not part of the configuration a resumed run must match.
    #[serde(skip_serializing_if = "is_default_cache")]
    pub cache_frames: usize,
    /// Start from this checkpoint's weights instead of the random initialisation (fine-tuning;
    /// the optimiser starts fresh). Its model configuration must equal `[model]`. A resumed
    /// run continues from its own checkpoint.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub init: Option<PathBuf>,
}

const DEFAULT_CACHE_FRAMES: usize = 400;

/// The figure that selects a run's best checkpoint (`select_by`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Selection {
    /// The completion IoU at the best threshold (of the real set when there is one).
    #[default]
    Iou,
    /// A semantic model's mIoU on the training data's validation frames, at the threshold of the
    /// best completion IoU (the figure `lode eval` reports).
    Miou,
}

impl Selection {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

fn is_default_cache(n: &usize) -> bool {
    *n == DEFAULT_CACHE_FRAMES
}

/// A second validation set judged during training, logged beside the first
/// (`real_val_*` in `metrics.jsonl`) and used for checkpoint selection: training on synthetic
/// streets is judged on real scans.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealValidation {
    /// Dataset root (with `sequences/` and `lode-dataset.toml`), relative to the working
    /// directory.
    pub data: PathBuf,
    /// Its split to judge.
    #[serde(default = "valid_split")]
    pub split: Split,
    /// Judge these sequences instead of the split (empty: the split). With the proxy, a
    /// subset selects the checkpoint and the other sequences stay unseen for the report
    /// (`lode eval --sequences`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sequences: Vec<String>,
    /// Frames judged, spread evenly over the split (0: all of them).
    #[serde(default)]
    pub frames: usize,
    /// Steps between its validations (0: `validate_every`).
    #[serde(default)]
    pub every: usize,
    /// Carve the space each scan saw empty out of the completion before scoring
    /// ([`lode_geom::Carving::DEFAULT`], as `lode eval --carve`): the selection then judges
    /// the operating point the shipped model is used at, and the selected model records
    /// `carving` in its metadata.
    #[serde(default)]
    pub carve: bool,
}

fn valid_split() -> Split {
    Split::Valid
}

/// `n` of `frames` spread evenly (every frame when `n` is 0 or at least their number), so that
/// a few frames of a split still cover all its sequences.
fn spread<T: Clone>(frames: &[T], n: usize) -> Vec<T> {
    if n == 0 || n >= frames.len() {
        return frames.to_vec();
    }
    (0..n).map(|i| frames[i * frames.len() / n].clone()).collect()
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            model: LodeConfig::default(),
            samples: SampleConfig::default(),
            optim: OptimConfig::default(),
            epochs: 200,
            batch_size: 2,
            seed: 0,
            checkpoint_every: 500,
            validate_every: 2000,
            validation_frames: 4,
            thresholds: REFERENCE_THRESHOLDS.to_vec(),
            real_validation: None,
            select_by: Selection::Iou,
            cache_frames: DEFAULT_CACHE_FRAMES,
            init: None,
        }
    }
}

impl TrainConfig {
    /// Parses a TOML configuration; unknown or mistyped keys are errors naming the file.
    pub fn load(path: impl AsRef<Path>) -> NnResult<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| NnError::io(path, e))?;
        let config: Self = toml::from_str(&text)
            .map_err(|e| NnError::config(path, format!("invalid training configuration: {e}")))?;
        // Semantic settings that contradict the rest of the model (extension A's U-Net input,
        // a section for another mode), named with the file.
        config
            .model
            .check_semantic()
            .map_err(|e| NnError::config(path, e))?;
        if config.select_by == Selection::Miou && config.model.semantic.mode == SemanticMode::None {
            return Err(NnError::config(
                path,
                "select_by = \"miou\" needs a semantic model ([model.semantic] mode = \"a\" or \"b\")",
            ));
        }
        let extra = config.samples.label_on_surface
            + config.samples.label_off_empty
            + config.samples.label_near_empty;
        if extra > 0 && config.model.semantic.mode != SemanticMode::B {
            return Err(NnError::config(
                path,
                "[samples] label_on_surface, label_off_empty and label_near_empty are points of \
                 extension B's label head: they need [model.semantic] mode = \"b\"",
            ));
        }
        // The step schedule sets the learning rate of every epoch; Adam's own `lr` is only its
        // initial value. Two different numbers would silently train with the schedule's.
        let (adam, base) = (config.optim.adam.lr, config.optim.schedule.base_lr);
        if adam != base {
            return Err(NnError::config(
                path,
                format!(
                    "optim.adam.lr ({adam}) and optim.schedule.base_lr ({base}) differ; \
                     the schedule's base_lr is the learning rate of epoch 0: set both to it"
                ),
            ));
        }
        Ok(config)
    }
}

/// One line of `metrics.jsonl`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StepMetrics {
    /// Global step (1-based: after this many optimiser steps).
    pub step: usize,
    /// Epoch of the step (0-based).
    pub epoch: usize,
    /// Learning rate used.
    pub lr: f64,
    /// Weighted total loss.
    pub loss: f64,
    /// Unweighted mean pruning BCE.
    pub prune: f64,
    /// The SDF terms.
    pub sdf: SdfLossValues,
    /// The label head's class-weighted cross-entropy (unweighted), for a semantic model.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub label: Option<f64>,
    /// Extension A's segmentation cross-entropy (unweighted).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub seg: Option<f64>,
    /// Extension A's SSC cross-entropy (unweighted).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub ssc: Option<f64>,
    /// Whether the step was in extension A's first stage (`D_seg` and `D_ssc` alone).
    #[serde(skip_serializing_if = "std::ops::Not::not", default)]
    pub pretrain: bool,
    /// Gradient norm before clipping.
    pub grad_norm: f64,
    /// Seconds of this step (forward, backward, update).
    pub seconds: f64,
    /// Best validation IoU, on steps that validated.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub val_iou: Option<f64>,
    /// A semantic model's validation mIoU at the threshold of `val_iou`.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub val_miou: Option<f64>,
    /// Best IoU on the second (real) validation set, on steps that judged it.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub real_val_iou: Option<f64>,
    /// Precision at that best threshold.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub real_val_precision: Option<f64>,
    /// That best threshold.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub real_val_threshold: Option<f32>,
}

/// What the trainer reports as it goes.
#[derive(Debug, Clone)]
pub enum TrainEvent {
    /// Training starts (or resumes) at `step` of `total` steps.
    Start {
        /// First step to run.
        step: usize,
        /// Total steps of the run.
        total: usize,
        /// Training frames.
        frames: usize,
    },
    /// A step finished.
    Step(StepMetrics),
    /// A validation finished.
    Validation {
        /// After this step.
        step: usize,
        /// Which set: `"dataset"` (the training data's own validation split, synthetic or real)
        /// or `"real"` (`[real_validation]`).
        set: &'static str,
        /// The report.
        report: EvalReport,
    },
    /// A checkpoint was written.
    Checkpoint {
        /// Its step.
        step: usize,
        /// Its path.
        path: PathBuf,
    },
}

/// How a run ended.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    /// Steps completed.
    pub steps: usize,
    /// Whether it stopped early (interrupted).
    pub interrupted: bool,
    /// The last checkpoint.
    pub checkpoint: PathBuf,
    /// The last validation, if any.
    pub validation: Option<EvalReport>,
    /// The selected checkpoint (best validation IoU, on the real set when there is one), if
    /// any validation ran.
    pub best: Option<BestCheckpoint>,
}

/// The checkpoint with the best validation IoU so far (`checkpoints/best.safetensors`).
#[derive(Debug, Clone, PartialEq)]
pub struct BestCheckpoint {
    /// Its path.
    pub path: PathBuf,
    /// Its step.
    pub step: usize,
    /// Its IoU (0..1) on the selecting set.
    pub iou: f64,
    /// Its mIoU (0..1) there, when the mIoU selected it (`select_by = "miou"`).
    pub miou: Option<f64>,
    /// The threshold of that IoU: the model's operating point.
    pub threshold: f32,
    /// The selecting set (`"real"` or `"dataset"`; checkpoints of older runs say
    /// `"synthetic"` for the latter).
    pub set: String,
}

/// The best checkpoint of a run directory.
pub fn best_checkpoint(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints").join("best.safetensors")
}

/// The last checkpoint of a run directory.
pub fn last_checkpoint(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints").join("last.safetensors")
}

fn mix(a: u64, b: u64) -> u64 {
    // splitmix64 of a combined key: independent streams per (seed, index).
    let mut z = a ^ b.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The frames of a step: frame order of each epoch is a seeded shuffle.
fn step_frames(n_frames: usize, batch: usize, seed: u64, step: usize) -> (usize, Vec<usize>) {
    let steps_per_epoch = n_frames.div_ceil(batch).max(1);
    let epoch = step / steps_per_epoch;
    let mut order: Vec<usize> = (0..n_frames).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(mix(seed, epoch as u64)));
    let i = (step % steps_per_epoch) * batch;
    (epoch, order[i..(i + batch).min(n_frames)].to_vec())
}

/// Voxel counts of every learning class over the training frames (valid, not ignored), for
/// the label cross-entropy's class weights.
fn training_class_counts(frames: &[(PathBuf, u32)], map: &lode_data::LabelMap) -> NnResult<Vec<u64>> {
    let lut = map.completion_lut();
    let mut counts = vec![0u64; map.num_classes()];
    for (dir, f) in frames {
        let frame = VoxelFrame::read(dir, *f)?;
        let Some(labels) = &frame.labels else {
            return Err(NnError::dataset(dir, format!("frame {f:06} has no labels")));
        };
        for (&l, &inv) in labels.iter().zip(&frame.invalid) {
            let c = lut.map(l);
            if !inv && c != lode_data::IGNORED {
                counts[c as usize] += 1;
            }
        }
    }
    Ok(counts)
}

/// Trains `config` on the training split of `data_root`, writing into `run_dir`. With
/// `resume`, continues from `run_dir/checkpoints/last.safetensors`. `stop` ends the run
/// early with a checkpoint (Ctrl-C).
pub fn train(
    config: &TrainConfig,
    data_root: &Path,
    run_dir: &Path,
    resume: bool,
    device: &Device,
    stop: &AtomicBool,
    mut on_event: impl FnMut(&TrainEvent),
) -> NnResult<TrainSummary> {
    let index = DatasetIndex::open(data_root)?;
    let frames = lode_data::labelled_frames(&index.split_sequences(Split::Train)?);
    if frames.is_empty() {
        return Err(NnError::dataset(
            data_root,
            "the training split has no frames with voxels/*.label",
        ));
    }
    let valid: Vec<(PathBuf, u32)> = index
        .split_sequences(Split::Valid)
        .map(|seqs| {
            let mut v = lode_data::labelled_frames(&seqs);
            v.truncate(config.validation_frames);
            v
        })
        .unwrap_or_default();
    let real = match &config.real_validation {
        None => None,
        Some(rv) => {
            let idx = DatasetIndex::open(&rv.data)
                .map_err(|source| NnError::RealValidation { key: "data", source })?;
            let all = lode_data::labelled_frames(
                &idx.sequences_or_split(Some(&rv.sequences), rv.split)
                    .map_err(|source| NnError::RealValidation {
                        key: "sequences",
                        source,
                    })?,
            );
            if all.is_empty() {
                return Err(NnError::dataset(
                    &rv.data,
                    format!(
                        "real_validation: no frames with voxels/*.label in its {:?} split",
                        rv.split
                    ),
                ));
            }
            let every = if rv.every == 0 {
                config.validate_every
            } else {
                rv.every
            };
            Some((spread(&all, rv.frames), every, idx.config.kind.label_map()))
        }
    };
    std::fs::create_dir_all(run_dir.join("checkpoints")).map_err(|e| NnError::io(run_dir, e))?;
    let model = Lode::new(config.model.clone(), device)?;
    if let (Some(init), false) = (&config.init, resume) {
        Checkpoint::read(init)?.load_into(model.params(), &model.config_json(), device)?;
    }
    let train_map = index.config.kind.label_map();
    let semantic = model.is_semantic();
    if semantic {
        let sem = &config.model.semantic;
        if sem.classes != train_map.num_classes() {
            return Err(NnError::dataset(
                data_root,
                format!(
                    "[model.semantic] classes = {}, but this is a {:?} dataset with {} learning classes",
                    sem.classes,
                    index.config.kind,
                    train_map.num_classes()
                ),
            ));
        }
        if sem.class_weights.is_empty() {
            let counts = training_class_counts(&frames, train_map)?;
            model.set_class_weights(&crate::lode::class_weights_from_counts(&counts))?;
        }
    }
    let vars: Vec<_> = model.params().vars().iter().map(|(_, v)| v.clone()).collect();
    let mut opt = Adam::new(vars.clone(), &config.optim.adam)?;
    // The configuration a resumed run must match: everything that decides what is trained.
    let config_json = serde_json::to_string(&TrainConfig {
        cache_frames: DEFAULT_CACHE_FRAMES,
        ..config.clone()
    })
    .map_err(NnError::Json)?;
    let model_json = model.config_json();
    let steps_per_epoch = frames.len().div_ceil(config.batch_size.max(1));
    let total = steps_per_epoch * config.epochs;
    let mut start = 0;
    let mut best: Option<BestCheckpoint> = None;
    let metrics_path = run_dir.join("metrics.jsonl");
    if resume {
        let ck_path = last_checkpoint(run_dir);
        let ck = Checkpoint::read(&ck_path)?;
        let recorded = ck.extra("train_config");
        if recorded != Some(config_json.as_str()) {
            // Another number of epochs only moves the end of the run: the learning rate, the
            // frame order and every draw are functions of the step, so the steps before both
            // ends are the same either way.
            let other_length = recorded
                .and_then(|j| serde_json::from_str::<TrainConfig>(j).ok())
                .is_some_and(|r| {
                    TrainConfig {
                        epochs: config.epochs,
                        cache_frames: DEFAULT_CACHE_FRAMES,
                        ..r
                    } == TrainConfig {
                        cache_frames: DEFAULT_CACHE_FRAMES,
                        ..config.clone()
                    }
                });
            if !other_length {
                return Err(NnError::config(
                    &ck_path,
                    "the run was started with another training configuration; resume with the same one (only `epochs` may change)",
                ));
            }
        }
        ck.load_into(model.params(), &model_json, device)?;
        opt.load_state(&ck, device)?;
        start = ck.extra("step").and_then(|s| s.parse().ok()).unwrap_or(0);
        if start > total {
            return Err(NnError::config(
                &ck_path,
                format!(
                    "the run's checkpoint is at step {start}, beyond the {total} steps of {} epochs; resume with more epochs",
                    config.epochs
                ),
            ));
        }
        best = best_from(&ck, run_dir);
        // Keep the metrics of the steps the checkpoint covers; later lines are redone.
        if let Ok(text) = std::fs::read_to_string(&metrics_path) {
            let kept: String = text
                .lines()
                .filter(|l| serde_json::from_str::<StepMetrics>(l).is_ok_and(|m| m.step <= start))
                .map(|l| format!("{l}\n"))
                .collect();
            lode_data::write_atomic(&metrics_path, kept.as_bytes())?;
        }
    } else if metrics_path.exists() {
        std::fs::remove_file(&metrics_path).map_err(|e| NnError::io(&metrics_path, e))?;
    }
    let mut metrics = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&metrics_path)
        .map_err(|e| NnError::io(&metrics_path, e))?;
    on_event(&TrainEvent::Start {
        step: start,
        total,
        frames: frames.len(),
    });

    // Batches are drawn on a background thread, two steps ahead; geometry (normals) is cached
    // per frame.
    let (tx, rx) = sync_channel::<std::result::Result<LodeBatch, String>>(2);
    let producer = {
        let frames = frames.clone();
        let samples = config.samples.clone();
        let lut = semantic.then(|| train_map.completion_lut());
        let (seed, batch) = (config.seed, config.batch_size.max(1));
        let stop_early = Arc::new(AtomicBool::new(false));
        let stop_flag = stop_early.clone();
        let cache_frames = config.cache_frames.max(1);
        let handle = std::thread::spawn(move || {
            let mut cache: HashMap<usize, (Arc<VoxelFrame>, Arc<FrameGeometry>)> = HashMap::new();
            let mut cached_order: std::collections::VecDeque<usize> = Default::default();
            for step in start..total {
                if stop_flag.load(Ordering::Relaxed) {
                    break;
                }
                let (_, chosen) = step_frames(frames.len(), batch, seed, step);
                let mut drawn: Vec<TrainingSample> = Vec::new();
                for (j, &fi) in chosen.iter().enumerate() {
                    let entry = match cache.get(&fi) {
                        Some(e) => e.clone(),
                        None => {
                            let (dir, f) = &frames[fi];
                            let frame = match VoxelFrame::read(dir, *f) {
                                Ok(fr) => fr,
                                Err(e) => {
                                    let _ = tx.send(Err(e.to_string()));
                                    return;
                                }
                            };
                            let Some(labels) = frame.labels.as_ref() else {
                                let _ =
                                    tx.send(Err(format!("{}: frame {f:06} has no labels", dir.display())));
                                return;
                            };
                            let g = FrameGeometry::new(labels, &samples);
                            let e = (Arc::new(frame), Arc::new(g));
                            if cache.len() >= cache_frames
                                && let Some(old) = cached_order.pop_front()
                            {
                                cache.remove(&old);
                            }
                            cache.insert(fi, e.clone());
                            cached_order.push_back(fi);
                            e
                        }
                    };
                    let mut rng = ChaCha8Rng::seed_from_u64(mix(mix(seed, 1 << 40 | step as u64), j as u64));
                    drawn.push(draw_sample(&entry.0, &entry.1, &samples, &mut rng));
                }
                let b = LodeBatch::from_samples(&drawn)
                    .and_then(|mut b| {
                        if let Some(lut) = &lut {
                            b.set_classes(lut)?;
                        }
                        Ok(b)
                    })
                    .map_err(|e| e.to_string());
                if tx.send(b).is_err() {
                    return;
                }
            }
        });
        (handle, stop_early)
    };

    let mut last_val = None;
    let mut step = start;
    let mut interrupted = false;
    let save = |step: usize, model: &Lode, opt: &Adam, best: &Option<BestCheckpoint>| -> NnResult<PathBuf> {
        let mut extra = vec![("step", step.to_string()), ("train_config", config_json.clone())];
        if let Some(b) = best {
            extra.extend(best_metadata(b));
        }
        extra.extend(opt.state_metadata());
        let last = last_checkpoint(run_dir);
        let mut params = model.params().clone();
        opt.add_state_tensors(&mut params)?;
        save_checkpoint(&last, &params, &model_json, &extra)?;
        Ok(last)
    };
    let by_miou = config.select_by == Selection::Miou;
    while step < total {
        if stop.load(Ordering::Relaxed) {
            interrupted = true;
            break;
        }
        let batch = rx
            .recv()
            .map_err(|_| NnError::Worker("its channel closed".into()))?
            .map_err(NnError::Worker)?;
        let (epoch, _) = step_frames(frames.len(), config.batch_size.max(1), config.seed, step);
        let lr = config.optim.schedule.lr_at(epoch);
        opt.set_learning_rate(lr);
        let t = Instant::now();
        // The stage is a function of the step, so a resumed run is in the stage the
        // uninterrupted one would be in.
        let stage = model.stage_at(step);
        let (losses, mut grads) = model.step_gradients(&batch, stage)?;
        let grad_norm = clip_grad_norm(&mut grads, &vars, config.optim.clip_grad_norm)?;
        opt.step(&grads)?;
        step += 1;
        let sdf = losses.sdf.values()?;
        let scalar = |t: &Option<candle_core::Tensor>| -> Result<Option<f64>> {
            match t {
                Some(l) => Ok(Some(l.to_dtype(candle_core::DType::F64)?.to_scalar()?)),
                None => Ok(None),
            }
        };
        let mut m = StepMetrics {
            step,
            epoch,
            lr,
            loss: losses.total.to_dtype(candle_core::DType::F64)?.to_scalar()?,
            prune: losses.prune.to_dtype(candle_core::DType::F64)?.to_scalar()?,
            sdf,
            label: scalar(&losses.label)?,
            seg: scalar(&losses.seg)?,
            ssc: scalar(&losses.ssc)?,
            pretrain: stage == crate::lode::TrainStage::SscPretrain,
            grad_norm,
            seconds: t.elapsed().as_secs_f64(),
            val_iou: None,
            val_miou: None,
            real_val_iou: None,
            real_val_precision: None,
            real_val_threshold: None,
        };
        let due = |every: usize| (every > 0 && step % every == 0) || step == total;
        let validate = !valid.is_empty() && due(config.validate_every);
        let validate_real = real.as_ref().is_some_and(|r| due(r.1));
        if validate || validate_real {
            // The parameters changed since the last validation: recompute the background
            // field once, then query the MLP only where an embedding is read (the same SDF
            // as the full grid, several times faster).
            model.forget_background();
        }
        // The best threshold's scores of the set that selects checkpoints: the real one when
        // the configuration has it, else the training data's own.
        let mut selected: Option<(&'static str, ThresholdScores)> = None;
        if validate {
            let map = index.config.kind.label_map();
            let report = evaluate_frames(
                &model,
                &valid,
                &config.thresholds,
                map,
                QueryRegion::Support,
                None,
                |_, _, _, _, _| Ok(()),
            )?;
            let b = &report.thresholds[report.best];
            m.val_iou = Some(b.scores.iou);
            if report.semantic {
                m.val_miou = Some(b.scores.miou);
            } else if by_miou {
                return Err(NnError::dataset(
                    data_root,
                    "select_by = \"miou\": the validation split's ground truth holds one class at most, so it has no mIoU to select by",
                ));
            }
            if real.is_none() || by_miou {
                selected = Some(("dataset", b.clone()));
            }
            on_event(&TrainEvent::Validation {
                step,
                set: "dataset",
                report: report.clone(),
            });
            last_val = Some(report);
        }
        if let (true, Some((frames, _, map))) = (validate_real, &real) {
            let report = evaluate_frames(
                &model,
                frames,
                &config.thresholds,
                map,
                QueryRegion::Support,
                config
                    .real_validation
                    .as_ref()
                    .is_some_and(|r| r.carve)
                    .then_some(&lode_geom::Carving::DEFAULT),
                |_, _, _, _, _| Ok(()),
            )?;
            let b = &report.thresholds[report.best];
            m.real_val_iou = Some(b.scores.iou);
            m.real_val_precision = Some(b.scores.precision);
            m.real_val_threshold = Some(b.threshold);
            if !by_miou {
                selected = Some(("real", b.clone()));
            }
            on_event(&TrainEvent::Validation {
                step,
                set: "real",
                report,
            });
        }
        if validate || validate_real {
            model.forget_background();
        }
        if let Some((set, b)) = selected
            && best.as_ref().is_none_or(|x| {
                if by_miou {
                    x.miou.is_none_or(|y| b.scores.miou > y)
                } else {
                    b.scores.iou > x.iou
                }
            })
        {
            let candidate = BestCheckpoint {
                path: best_checkpoint(run_dir),
                step,
                iou: b.scores.iou,
                miou: by_miou.then_some(b.scores.miou),
                threshold: b.threshold,
                set: set.to_string(),
            };
            let mut extra = vec![("step", step.to_string())];
            extra.extend(best_metadata(&candidate));
            save_checkpoint(&candidate.path, model.params(), &model_json, &extra)?;
            best = Some(candidate);
        }
        writeln!(metrics, "{}", serde_json::to_string(&m)?).map_err(|e| NnError::io(&metrics_path, e))?;
        on_event(&TrainEvent::Step(m));
        if step % config.checkpoint_every.max(1) == 0 || step == total {
            let p = save(step, &model, &opt, &best)?;
            on_event(&TrainEvent::Checkpoint { step, path: p });
        }
    }
    producer.1.store(true, Ordering::Relaxed);
    drop(rx);
    let _ = producer.0.join();
    let checkpoint = if interrupted || step % config.checkpoint_every.max(1) != 0 && step != total {
        let p = save(step, &model, &opt, &best)?;
        on_event(&TrainEvent::Checkpoint {
            step,
            path: p.clone(),
        });
        p
    } else {
        last_checkpoint(run_dir)
    };
    Ok(TrainSummary {
        steps: step,
        interrupted,
        checkpoint,
        validation: last_val,
        best,
    })
}

/// The metadata that records a best checkpoint (in it and in `last.safetensors`).
fn best_metadata(b: &BestCheckpoint) -> Vec<(&'static str, String)> {
    let mut out = vec![
        ("best_step", b.step.to_string()),
        ("best_iou", format!("{:e}", b.iou)),
        ("threshold", b.threshold.to_string()),
        ("best_set", b.set.clone()),
    ];
    if let Some(miou) = b.miou {
        out.push(("best_miou", format!("{miou:e}")));
    }
    out
}

/// The best checkpoint as of the resumed checkpoint `ck` (the best file may be newer when a
/// run was killed after a validation: then it is redone, identically, and rewritten).
fn best_from(ck: &Checkpoint, run_dir: &Path) -> Option<BestCheckpoint> {
    Some(BestCheckpoint {
        path: best_checkpoint(run_dir),
        step: ck.extra("best_step")?.parse().ok()?,
        iou: ck.extra("best_iou")?.parse().ok()?,
        miou: match ck.extra("best_miou") {
            Some(m) => Some(m.parse().ok()?),
            None => None,
        },
        threshold: ck.extra("threshold")?.parse().ok()?,
        set: ck.extra("best_set")?.to_string(),
    })
}

/// Loads a trained model from a checkpoint (its embedded configuration decides the
/// architecture).
pub fn load_model(path: impl AsRef<Path>, device: &Device) -> NnResult<Lode> {
    let ck = Checkpoint::read(path.as_ref())?;
    let config: LodeConfig = serde_json::from_str(ck.config_json())
        .map_err(|e| NnError::config(path.as_ref(), format!("model configuration: {e}")))?;
    let mut model = Lode::new(config, device)?;
    ck.load_into(model.params(), &model.config_json(), device)?;
    if let Some(b) = ck.extra("label_bias") {
        let bias =
            crate::calibrate::parse_label_bias(b).map_err(|e| NnError::Checkpoint(ck.metadata_error(e)))?;
        model
            .set_label_bias(Some(bias))
            .map_err(|e| NnError::Checkpoint(ck.metadata_error(format!("label_bias: {e}"))))?;
    }
    if let Some(s) = ck.extra("label_scale") {
        let scale =
            crate::calibrate::parse_label_scale(s).map_err(|e| NnError::Checkpoint(ck.metadata_error(e)))?;
        model
            .set_label_scale(Some(scale))
            .map_err(|e| NnError::Checkpoint(ck.metadata_error(format!("label_scale: {e}"))))?;
    }
    Ok(model)
}
