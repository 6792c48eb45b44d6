//! `lode eval`: the official protocol over a split, one confusion matrix per threshold.

use std::path::PathBuf;

use anyhow::{Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use lode_data::{DatasetIndex, Split, prediction_path, write_voxel_labels};
use lode_nn::{
    Method, REFERENCE_THRESHOLDS, evaluate_frames, load_model, prediction_volume, semantic_prediction_volume,
};

/// What `lode eval` evaluates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EvalMethod {
    /// A LODE checkpoint (`--checkpoint`).
    Lode,
    /// SIREN fitted to each frame.
    Siren,
    /// Fourier Features fitted to each frame.
    Ff,
    /// BACON fitted to each frame.
    Bacon,
    /// DiGS fitted to each frame.
    Digs,
}

impl EvalMethod {
    fn baseline(self) -> Option<Method> {
        match self {
            EvalMethod::Lode => None,
            EvalMethod::Siren => Some(Method::Siren),
            EvalMethod::Ff => Some(Method::Ff),
            EvalMethod::Bacon => Some(Method::Bacon),
            EvalMethod::Digs => Some(Method::Digs),
        }
    }
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// What to evaluate: a LODE checkpoint, or a per-scene baseline fitted to every frame.
    #[arg(long, value_enum, default_value = "lode")]
    method: EvalMethod,
    /// Model checkpoint (`run/model.safetensors` or any training checkpoint) for `--method
    /// lode`; default the shipped geometry model of the dataset's kind
    /// (models/lode-cpu-small.safetensors for SemanticKITTI, whose figures docs/RESULTS.md
    /// reports; models/lode-cpu-small-semantic.safetensors, `lode complete`'s default, adds
    /// per-class scores).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Baselines: where each frame's fitted SDF is cached (a rerun skips cached frames);
    /// default `baselines/<method>`.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Baselines: frames fitted in parallel.
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Baselines: configuration file (default the papers' values; `configs/baselines/`
    /// holds the values chosen on the synthetic training split).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Baselines: iterations per frame (overrides the configuration).
    #[arg(long)]
    iters: Option<usize>,
    /// Baselines: seed of every fit.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Dataset root.
    #[arg(long)]
    data: PathBuf,
    /// Split to evaluate.
    #[arg(long, default_value = "valid")]
    split: Split,
    /// Evaluate these sequences instead of a split (comma separated, e.g. `01,04,06,09,10`:
    /// the real proxy's report half when `[real_validation] sequences` selected on the rest).
    #[arg(long, value_delimiter = ',')]
    sequences: Option<Vec<String>>,
    /// Thresholds v_th on abs(f) (comma separated); default the reference's sweep.
    #[arg(long, value_delimiter = ',')]
    thresholds: Option<Vec<f32>>,
    /// Evaluate only the first N frames.
    #[arg(long)]
    limit: Option<usize>,
    /// Write prediction files (at the best threshold) under this root, laid out for
    /// `lode score`: `DIR/sequences/XX/predictions/NNNNNN.label`.
    #[arg(long, value_name = "DIR", num_args = 0..=1, default_missing_value = "predictions")]
    write_predictions: Option<PathBuf>,
    /// Raw label id written for predicted-occupied voxels of a geometry-only model (the
    /// completion IoU does not look at the class; a semantic model writes each voxel's class);
    /// default one the dataset's learning map keeps (SemanticKITTI 40 road, SemanticPOSS 22
    /// ground).
    #[arg(long)]
    occupied_label: Option<u16>,
    /// Where to write the IoU-versus-threshold PNG.
    #[arg(long, default_value = "eval-iou.png")]
    plot: PathBuf,
    #[command(flatten)]
    region: crate::RegionArgs,
    #[command(flatten)]
    carve: crate::CarveArgs,
    #[command(flatten)]
    label_bias: crate::LabelBiasArgs,
    /// Write the best threshold of this evaluation, and the carving it used, into the
    /// checkpoint's metadata as its operating point (`lode complete` and `lode demo` use it by
    /// default). `--method lode` only.
    #[arg(long)]
    save_operating_point: bool,
    /// Device.
    #[arg(long, value_enum, default_value = "cpu")]
    device: crate::DeviceArg,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// Also print, per z-layer of the grid at the best threshold, the true and false
    /// positives and false negatives (in `--json`: `per_layer`): where in height a model
    /// adds or misses voxels.
    #[arg(long)]
    per_layer: bool,
}

/// A frame's SDF (and, for a semantic model, its classes) kept to write its prediction file
/// at the best threshold: `(sequence dir, frame, sdf, classes)`.
type KeptFrame = (PathBuf, u32, Vec<f32>, Option<Vec<u8>>);

pub fn run(a: Args) -> Result<()> {
    let index = DatasetIndex::open(&a.data)?;
    let map = index.config.kind.label_map();
    let seqs = index.sequences_or_split(a.sequences.as_deref(), a.split)?;
    let names: Vec<&str> = seqs.iter().map(|s| s.name.as_str()).collect();
    let scope = match &a.sequences {
        Some(n) if !n.is_empty() => format!("sequences {}", names.join(", ")),
        _ => format!("the {:?} split", a.split),
    };
    let mut frames = lode_data::labelled_frames(&seqs);
    if let Some(n) = a.limit {
        frames.truncate(n);
    }
    if frames.is_empty() {
        bail!("{}: {scope} has no frames with ground truth", a.data.display());
    }
    let thresholds = a
        .thresholds
        .clone()
        .unwrap_or_else(|| REFERENCE_THRESHOLDS.to_vec());
    let bar = ProgressBar::new(frames.len() as u64).with_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} frames  {per_sec}  ETA {eta}").expect("template"),
    );
    if a.json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    // Keep each frame's SDF only when predictions are wanted (at the best threshold, known
    // at the end): 8 MB per frame.
    let mut kept: Vec<KeptFrame> = Vec::new();
    if a.save_operating_point && a.method != EvalMethod::Lode {
        bail!("--save-operating-point: only a LODE checkpoint has an operating point");
    }
    let checkpoint = match (&a.checkpoint, a.method) {
        (Some(c), _) => Some(c.clone()),
        (None, EvalMethod::Lode) => Some(crate::output::shipped_model_for(index.config.kind)?),
        (None, _) => None,
    };
    let carving = a.carve.carving(checkpoint.as_deref())?;
    let mut semantic_model = false;
    let mut label_bias: Option<Vec<f32>> = None;
    let mut label_scale: Option<Vec<f32>> = None;
    let report = match a.method.baseline() {
        None => {
            let checkpoint = checkpoint.as_ref().expect("a LODE checkpoint");
            let device = crate::device(a.device)?;
            let mut model = load_model(checkpoint, &device)?;
            a.label_bias.apply(&mut model, a.json)?;
            label_bias = model.label_bias().map(<[f32]>::to_vec);
            label_scale = model.label_scale().map(<[f32]>::to_vec);
            semantic_model = model.is_semantic();
            let region = a.region.region();
            crate::prepare_background(&model, checkpoint, 1, region)?;
            evaluate_frames(
                &model,
                &frames,
                &thresholds,
                map,
                region,
                carving.as_ref(),
                |dir, f, _, sdf, classes| {
                    if a.write_predictions.is_some() {
                        kept.push((dir.to_path_buf(), f, sdf.to_vec(), classes.map(<[u8]>::to_vec)));
                    }
                    bar.inc(1);
                    Ok(())
                },
            )?
        }
        Some(method) => {
            let e = lode_nn::BaselineEval {
                config: lode_nn::BaselineConfig::load(method, a.config.as_deref(), a.iters)?,
                out: a
                    .out
                    .clone()
                    .unwrap_or_else(|| PathBuf::from("baselines").join(method.name())),
                jobs: a.jobs,
                seed: a.seed,
                thresholds: &thresholds,
                keep: a.write_predictions.is_some(),
                carving,
            };
            let (report, k, fitted) = lode_nn::evaluate_baseline(&e, &frames, map, &|| bar.inc(1))?;
            kept = k.into_iter().map(|(d, f, sdf)| (d, f, sdf, None)).collect();
            if !a.json {
                eprintln!(
                    "{method}: {fitted} frames fitted, {} from the cache in {}",
                    frames.len() - fitted,
                    e.out.display()
                );
            }
            report
        }
    };
    bar.finish_and_clear();
    let best = &report.thresholds[report.best];
    if a.save_operating_point {
        let ck = checkpoint.as_ref().expect("a LODE checkpoint");
        lode_nn::update_checkpoint_extras(
            ck,
            &[
                ("threshold", Some(best.threshold.to_string())),
                ("carving", carving.map(|c| c.to_string())),
            ],
        )?;
        eprintln!(
            "{}: operating point v_th {}{} (best IoU {:.2} % on {} frames of {})",
            ck.display(),
            best.threshold,
            carving.map_or(String::new(), |c| format!(", carving {c}")),
            100.0 * best.scores.iou,
            report.frames,
            a.data.display()
        );
    }
    if let Some(root) = &a.write_predictions {
        for (dir, f, sdf, classes) in &kept {
            let seq = dir.file_name().and_then(|n| n.to_str()).unwrap_or("00");
            let volume = match classes {
                Some(c) => semantic_prediction_volume(sdf, c, best.threshold, map),
                None => prediction_volume(
                    sdf,
                    best.threshold,
                    a.occupied_label.unwrap_or_else(|| map.default_occupied_raw()),
                ),
            };
            write_voxel_labels(prediction_path(root, seq, *f), &volume)?;
        }
        eprintln!(
            "wrote {} prediction files under {} (v_th {})",
            kept.len(),
            root.display(),
            best.threshold
        );
    }
    let pts: Vec<(f64, f64)> = report
        .thresholds
        .iter()
        .map(|t| (t.threshold as f64, 100.0 * t.scores.iou))
        .collect();
    let name = a.method.baseline().map_or("LODE", |m| m.label());
    crate::plot::iou_chart(&a.plot, &[(name, pts)], 100.0 * report.input.iou, 600, 400)?;
    if a.json {
        let mut v = report.to_json(map, a.per_layer);
        v.sequences = Some(names.iter().map(|n| n.to_string()).collect());
        v.carving = carving.as_ref().map(lode_nn::CarvingJson::from);
        v.checkpoint = checkpoint.as_ref().map(|ck| ck.display().to_string());
        if let Some(s) = v.semantic.as_mut() {
            s.label_bias = label_bias;
            s.label_scale = label_scale;
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "{} frames of {scope} of {}{}",
        report.frames,
        a.data.display(),
        match carving {
            Some(c) => format!(
                "; the space each scan saw empty carved out ({c}; --no-carve for the paper's protocol)"
            ),
            None => String::new(),
        }
    );
    println!();
    crate::output::print_report_table(&report);
    println!();
    if a.per_layer {
        crate::output::print_layer_table(&report);
        println!();
    }
    if report.semantic {
        crate::output::print_semantic_table(&report, map);
        println!();
    } else if semantic_model {
        println!(
            "per class: not scored, the ground truth holds one class at most (geometry only, as the real-frame proxy's)"
        );
        println!();
    }
    println!(
        "IoU versus threshold: {} (red: {}, grey: input)",
        a.plot.display(),
        a.method.baseline().map_or("LODE", |m| m.name())
    );
    Ok(())
}
