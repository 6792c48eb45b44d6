//! Developer workflows: `cargo xtask <command>`.
//!
//! - `ci`: exactly what CI runs (`.ci/run`: fmt check, clippy, the README test command).
//! - `bench`: every criterion bench of the workspace.
//! - `demo`: `lode demo` in a release build.
//! - `train`: the shipped model: its synthetic training data (`data/synth-campus`, made by
//!   `lode synth --config configs/synth-kitti-campus.toml` if absent), `lode train --config
//!   configs/cpu-small.toml`, then the weights copied to the shipped model (`SHIPPED`) and its
//!   operating point chosen on the real frames. Extra arguments go to `lode train`
//!   (`--resume`, `--until N`).
//! - `train-semantic`, `train-poss`: the same for the semantic model (four stages, each from
//!   the stage before's weights: `plan`) and the SemanticPOSS model.
//! - `eval`: `lode eval` of the shipped model on the real-frame proxy, on its own synthetic
//!   validation split and on the default streets' (`data/synth`); data made if absent.

use std::path::PathBuf;
use std::process::Command;

use anyhow::{Context, Result, bail};

/// The shipped model.
const SHIPPED: &str = "models/lode-cpu-small.safetensors";
const SHIPPED_SEMANTIC: &str = "models/lode-cpu-small-semantic.safetensors";
const SHIPPED_POSS: &str = "models/lode-cpu-small-semanticposs.safetensors";

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn run(cmd: &mut Command) -> Result<()> {
    eprintln!("xtask: {cmd:?}");
    let status = cmd
        .current_dir(root())
        .status()
        .with_context(|| format!("starting {cmd:?}"))?;
    if !status.success() {
        bail!("{cmd:?} failed with {status}");
    }
    Ok(())
}

/// `cargo run --release -p lode-cli -- ARGS`.
fn lode(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO"));
    c.args(["run", "--release", "--quiet", "-p", "lode-cli", "--"])
        .args(args);
    c
}

/// One training run of a shipped model: how its data is made, its config and run directory.
struct Stage {
    /// `lode synth` arguments (after `synth`) that make the training data when it is missing.
    synth: &'static [&'static str],
    /// The dataset root.
    data: &'static str,
    config: &'static str,
    run: &'static str,
}

/// A shipped model: its stages, each after the one before (a later stage's config's `init` is
/// the stage before's `run/model.safetensors`; the shipped weights are the last stage's), and
/// where its operating point (threshold and carving) is chosen.
struct ShippedRecipe {
    stages: &'static [Stage],
    shipped: &'static str,
    /// `lode eval` arguments choosing the operating point (`--data DIR` first; skipped where
    /// DIR is absent).
    operating_point: &'static [&'static str],
    /// Extension B's label biases and v_th scales, chosen after the operating point (`lode
    /// calibrate`). Chosen after them, the shipped semantic model's operating point would be
    /// v_th 0.006 (+0.14 points on the real frames) at 1.27-1.30x the geometry model's
    /// `lode complete` time, against 1.23x at 0.004 (docs/RESULTS.md).
    calibration: Option<Calibration>,
}

/// Where a semantic model's label biases and v_th scales are chosen: frames no stage trains on.
struct Calibration {
    /// `lode synth` arguments (after `synth`) that make the calibration data when it is missing.
    synth: &'static [&'static str],
    /// The dataset root.
    data: &'static str,
    /// `lode calibrate` arguments after `--checkpoint SHIPPED --data DATA`.
    args: &'static [&'static str],
}

impl Calibration {
    /// The sequences its `--sequences` argument names (none without one).
    fn sequences(&self) -> impl Iterator<Item = &'static str> {
        let list = self
            .args
            .iter()
            .position(|a| *a == "--sequences")
            .and_then(|i| self.args.get(i + 1).copied())
            .unwrap_or("");
        list.split(',').filter(|s| !s.is_empty())
    }
}

const PROXY: &str = "../shared/data/semantickitti-proxy";

const CAMPUS: &[&str] = &[
    "--config",
    "configs/synth-kitti-campus.toml",
    "--voxels-only",
    "--out",
    "data/synth-campus",
];

/// The default geometry model: trained on the campus-like streets (which judged best on the
/// real frames, docs/RESULTS.md), its operating point on the real frames.
const KITTI_GEOMETRY: ShippedRecipe = ShippedRecipe {
    stages: &[Stage {
        synth: CAMPUS,
        data: "data/synth-campus",
        config: "configs/cpu-small.toml",
        run: "runs/cpu-small",
    }],
    shipped: SHIPPED,
    operating_point: &["--data", PROXY],
    calibration: None,
};

/// The campus streets of the semantic model's first stages: 20 sequences, 400 frames.
const CAMPUS_400: &[&str] = &[
    "--config",
    "configs/synth-kitti-campus.toml",
    "--sequences",
    "20",
    "--seed",
    "11",
    "--voxels-only",
    "--out",
    "data/campus-400",
];

/// The semantic model (extension B, 32-dimensional embeddings): 6,080 steps on ten times the
/// campus streets (380 training frames; the 40 of the geometry model's data teach a label head
/// the streets more than the classes, docs/RESULTS.md), 4,560 more with 32,000 points a step
/// of the label head's own, then 4,900 of those on 980 new frames (25 times the streets) and
/// 3,900 on 780 more (45 times the streets). The geometry model's 64-wide heads (1.2x its
/// `lode complete` time; 128-wide heads: 1.70x for +0.5 points of mIoU), its operating point
/// on the real frames, its label biases and v_th scales on 400 frames of twenty streets no
/// stage trains on.
/// `lode complete`'s default for SemanticKITTI.
const KITTI_SEMANTIC: ShippedRecipe = ShippedRecipe {
    stages: &[
        Stage {
            synth: CAMPUS_400,
            data: "data/campus-400",
            config: "configs/cpu-small-b-400-e32.toml",
            run: "runs/cpu-small-b-400-e32",
        },
        Stage {
            synth: CAMPUS_400,
            data: "data/campus-400",
            config: "configs/cpu-small-b-400-e32-labels.toml",
            run: "runs/cpu-small-b-400-e32-labels",
        },
        Stage {
            synth: &[
                "--config",
                "configs/synth-kitti-campus.toml",
                "--sequences",
                "50",
                "--seed",
                "12",
                "--voxels-only",
                "--out",
                "data/campus-1000",
            ],
            data: "data/campus-1000",
            config: "configs/cpu-small-b-1000-labels.toml",
            run: "runs/cpu-small-b-1000-labels",
        },
        Stage {
            synth: &[
                "--config",
                "configs/synth-kitti-campus.toml",
                "--sequences",
                "40",
                "--seed",
                "14",
                "--voxels-only",
                "--out",
                "data/campus-800",
            ],
            data: "data/campus-800",
            config: "configs/cpu-small-b-800-labels.toml",
            run: "runs/cpu-small-b-800-labels",
        },
    ],
    shipped: SHIPPED_SEMANTIC,
    operating_point: &["--data", PROXY],
    // 400 frames of twenty new campus streets (a seed no stage uses), every sequence, at the
    // best completion threshold of these frames with the plain argmax (0.012 for the fourth
    // stage's model), as the paper's protocol scores them (no carving).
    calibration: Some(Calibration {
        synth: &[
            "--config",
            "configs/synth-kitti-campus.toml",
            "--sequences",
            "20",
            "--seed",
            "13",
            "--voxels-only",
            "--out",
            "data/campus-cal",
        ],
        data: "data/campus-cal",
        args: &[
            "--sequences",
            "00,01,02,03,04,05,06,07,08,09,10,11,12,13,14,15,16,17,18,19",
            "--threshold",
            "0.012",
            "--no-carve",
        ],
    }),
};

/// The SemanticPOSS model: no real POSS frames here, so its operating point is chosen on the
/// simulated training split.
const POSS_GEOMETRY: ShippedRecipe = ShippedRecipe {
    stages: &[Stage {
        synth: &[
            "--dataset",
            "semantic-poss",
            "--voxels-only",
            "--out",
            "data/poss-synth",
        ],
        data: "data/poss-synth",
        config: "configs/cpu-small.toml",
        run: "runs/cpu-small-poss",
    }],
    shipped: SHIPPED_POSS,
    operating_point: &["--data", "data/poss-synth", "--split", "train"],
    calibration: None,
};

/// The `lode train` arguments of each stage to train, in order. Without `--resume` every
/// stage trains from its start and `rest` goes to the first. With `--resume` training
/// continues at the last stage that has started (the ones before it are done: a later stage
/// starts from their weights), which gets `rest`. With `--until` the plan stops after the
/// stage that gets `rest`.
fn plan<'a>(
    stages: &'a [Stage],
    rest: &[&'a str],
    started: impl Fn(&str) -> bool,
) -> Vec<(&'a Stage, Vec<&'a str>)> {
    let first = if rest.contains(&"--resume") {
        (0..stages.len())
            .rev()
            .find(|&i| started(stages[i].run))
            .unwrap_or(0)
    } else {
        0
    };
    let last = if rest.contains(&"--until") {
        first + 1
    } else {
        stages.len()
    };
    (first..last.min(stages.len()))
        .map(|i| {
            let s = &stages[i];
            let mut args = vec!["train", "--config", s.config, "--data", s.data, "--run", s.run];
            if i == first {
                args.extend_from_slice(rest);
            }
            (s, args)
        })
        .collect()
}

/// Makes the data if missing, trains (`rest`: e.g. `--resume`, `--until N`; see [`plan`]),
/// copies the last stage's selected weights to `models/` and writes their operating point into
/// them.
fn train_and_ship(r: &ShippedRecipe, name: &str, rest: &[&str]) -> Result<()> {
    let started = |run_dir: &str| {
        root()
            .join(run_dir)
            .join("checkpoints/last.safetensors")
            .is_file()
    };
    for (stage, args) in plan(r.stages, rest, started) {
        if !root().join(stage.data).join("lode-dataset.toml").is_file() {
            run(&mut lode(&[["synth"].as_slice(), stage.synth].concat()))?;
        }
        run(&mut lode(&args))?;
    }
    if rest.contains(&"--until") {
        eprintln!("xtask: stopped with --until; `cargo xtask {name} --resume` continues, models/ unchanged");
        return Ok(());
    }
    let last_run = r.stages.last().context("a recipe has at least one stage")?.run;
    std::fs::create_dir_all(root().join("models"))?;
    std::fs::copy(
        root().join(last_run).join("model.safetensors"),
        root().join(r.shipped),
    )
    .context("copying the trained weights to models/")?;
    eprintln!("xtask: {} updated", r.shipped);
    // The operating point `lode complete`, `eval` and `demo` use by default.
    let op_data = r.operating_point[1];
    if root().join(op_data).join("lode-dataset.toml").is_file() {
        let eval = [
            "eval",
            "--checkpoint",
            r.shipped,
            "--carve",
            "--save-operating-point",
        ];
        run(&mut lode(&[eval.as_slice(), r.operating_point].concat()))?;
    } else {
        eprintln!(
            "xtask: {op_data} not found: {} keeps the threshold of its synthetic validation and no carving",
            r.shipped
        );
    }
    if let Some(c) = &r.calibration {
        // Made afresh when missing or when it lacks a sequence the calibration reads (data
        // from an older recipe with fewer streets): the same seed makes the same streets.
        let dir = root().join(c.data);
        let complete = dir.join("lode-dataset.toml").is_file()
            && c.sequences().all(|s| dir.join("sequences").join(s).is_dir());
        if !complete {
            run(&mut lode(&[["synth"].as_slice(), c.synth].concat()))?;
        }
        let calibrate = ["calibrate", "--checkpoint", r.shipped, "--data", c.data];
        run(&mut lode(&[calibrate.as_slice(), c.args].concat()))?;
    }
    Ok(())
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let rest: Vec<&str> = args.iter().skip(1).map(String::as_str).collect();
    match args.first().map(String::as_str) {
        Some("ci") => run(Command::new("bash").arg(".ci/run")),
        Some("bench") => run(Command::new(env!("CARGO"))
            .args(["bench", "--workspace"])
            .args(&rest)),
        Some("demo") => run(&mut lode(&[&["demo"], rest.as_slice()].concat())),
        Some("train") => train_and_ship(&KITTI_GEOMETRY, "train", &rest),
        Some("train-semantic") => train_and_ship(&KITTI_SEMANTIC, "train-semantic", &rest),
        Some("train-poss") => train_and_ship(&POSS_GEOMETRY, "train-poss", &rest),
        Some("eval") => {
            for (data, synth) in [
                (KITTI_GEOMETRY.stages[0].data, KITTI_GEOMETRY.stages[0].synth),
                ("data/synth", ["--out", "data/synth"].as_slice()),
            ] {
                if !root().join(data).join("lode-dataset.toml").is_file() {
                    run(&mut lode(&[["synth"].as_slice(), synth].concat()))?;
                }
            }
            for data in [PROXY, KITTI_GEOMETRY.stages[0].data, "data/synth"] {
                run(&mut lode(
                    &[
                        ["eval", "--checkpoint", SHIPPED, "--data", data].as_slice(),
                        rest.as_slice(),
                    ]
                    .concat(),
                ))?;
            }
            Ok(())
        }
        Some(other) => {
            bail!(
                "unknown xtask command {other:?}; expected one of: ci, bench, demo, train, train-semantic, train-poss, eval"
            )
        }
        None => {
            eprintln!("usage: cargo xtask <ci|bench|demo|train|train-semantic|train-poss|eval> [ARGS...]");
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn runs(p: &[(&Stage, Vec<&str>)]) -> Vec<String> {
        p.iter().map(|(_, a)| a.join(" ")).collect()
    }

    #[test]
    fn a_fresh_recipe_trains_every_stage_with_the_arguments_on_the_first() {
        let p = plan(KITTI_SEMANTIC.stages, &[], |_| true);
        assert_eq!(p.len(), 4);
        let p = plan(KITTI_SEMANTIC.stages, &["--until", "7"], |_| false);
        assert_eq!(
            runs(&p),
            [
                "train --config configs/cpu-small-b-400-e32.toml --data data/campus-400 --run runs/cpu-small-b-400-e32 --until 7"
            ]
        );
        let p = plan(KITTI_GEOMETRY.stages, &[], |_| false);
        assert_eq!(
            runs(&p),
            ["train --config configs/cpu-small.toml --data data/synth-campus --run runs/cpu-small"]
        );
    }

    #[test]
    fn resume_continues_at_the_last_started_stage_and_starts_the_later_ones() {
        let started = |runs: &'static [&'static str]| move |r: &str| runs.contains(&r);
        // The second stage has started: the first is done.
        let p = plan(
            KITTI_SEMANTIC.stages,
            &["--resume"],
            started(&["runs/cpu-small-b-400-e32", "runs/cpu-small-b-400-e32-labels"]),
        );
        assert_eq!(
            runs(&p),
            [
                "train --config configs/cpu-small-b-400-e32-labels.toml --data data/campus-400 --run runs/cpu-small-b-400-e32-labels --resume",
                "train --config configs/cpu-small-b-1000-labels.toml --data data/campus-1000 --run runs/cpu-small-b-1000-labels",
                "train --config configs/cpu-small-b-800-labels.toml --data data/campus-800 --run runs/cpu-small-b-800-labels",
            ]
        );
        // Only the first has started; --until stops after it.
        let p = plan(
            KITTI_SEMANTIC.stages,
            &["--resume", "--until", "9"],
            started(&["runs/cpu-small-b-400-e32"]),
        );
        assert_eq!(
            runs(&p),
            [
                "train --config configs/cpu-small-b-400-e32.toml --data data/campus-400 --run runs/cpu-small-b-400-e32 --resume --until 9"
            ]
        );
        // The last has started.
        let p = plan(KITTI_SEMANTIC.stages, &["--resume"], |_| true);
        assert_eq!(p.len(), 1);
        assert_eq!(p[0].0.run, "runs/cpu-small-b-800-labels");
    }

    #[test]
    fn every_stage_config_and_dataset_is_named_consistently() {
        for r in [&KITTI_GEOMETRY, &KITTI_SEMANTIC, &POSS_GEOMETRY] {
            for (i, s) in r.stages.iter().enumerate() {
                let config = std::fs::read_to_string(root().join(s.config)).expect(s.config);
                if i > 0 {
                    // A later stage starts from the stage before's weights.
                    let init = format!("init = \"{}/model.safetensors\"", r.stages[i - 1].run);
                    assert!(config.lines().any(|l| l == init), "{}: {init}", s.config);
                }
                let out = s.synth.iter().position(|a| *a == "--out").expect("--out");
                assert_eq!(s.synth[out + 1], s.data);
            }
            if let Some(c) = &r.calibration {
                let out = c.synth.iter().position(|a| *a == "--out").expect("--out");
                assert_eq!(c.synth[out + 1], c.data);
                // Calibrated on frames no stage trains on: another dataset, another seed.
                let seed = |synth: &[&str]| {
                    synth
                        .iter()
                        .position(|a| *a == "--seed")
                        .map(|i| synth[i + 1].to_string())
                };
                for st in r.stages {
                    assert_ne!(st.data, c.data);
                    assert_ne!(seed(st.synth), seed(c.synth), "{}", st.data);
                }
                // Every sequence it makes is calibrated on.
                let arg = |args: &[&str], key: &str| {
                    args.iter()
                        .position(|a| *a == key)
                        .map(|i| args[i + 1].to_string())
                };
                let made: usize = arg(c.synth, "--sequences").expect("--sequences").parse().unwrap();
                let used: Vec<&str> = c.sequences().collect();
                let expected: Vec<String> = (0..made).map(|k| format!("{k:02}")).collect();
                assert_eq!(used, expected);
            }
        }
    }
}
