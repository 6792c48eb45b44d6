//! Helpers for the end-to-end tests: the `lode` binary and the real-data directory.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The IoU at the best threshold of a `lode eval --json` report (its `best_threshold` row).
pub fn best_iou(report: &serde_json::Value) -> f64 {
    let best = report["best_threshold"].as_f64().expect("best_threshold");
    report["thresholds"]
        .as_array()
        .expect("thresholds")
        .iter()
        .find(|t| t["threshold"].as_f64() == Some(best))
        .expect("the best threshold's row")["iou"]
        .as_f64()
        .expect("iou")
}

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Path of the `lode` binary, built once per test process with the same profile as the
/// tests (`cargo test` of this package alone does not build other packages' binaries).
pub fn lode_bin() -> PathBuf {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        // target/<profile>/deps/<test-binary> -> target/<profile>/lode
        let exe = std::env::current_exe().expect("test executable path");
        let profile_dir = exe.parent().and_then(|d| d.parent()).expect("target/<profile>");
        let bin = profile_dir.join(format!("lode{}", std::env::consts::EXE_SUFFIX));
        let profile = profile_dir
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("debug");
        let mut cmd = Command::new(env!("CARGO"));
        cmd.current_dir(workspace_root())
            .args(["build", "--quiet", "-p", "lode-cli", "--bin", "lode"]);
        if profile != "debug" {
            cmd.args([
                "--profile",
                if profile == "release" { "release" } else { profile },
            ]);
        }
        let status = cmd.status().expect("run cargo build for the lode binary");
        assert!(status.success(), "building the lode binary failed");
        assert!(bin.exists(), "{} missing after the build", bin.display());
        bin
    })
    .clone()
}

/// Runs `lode ARGS` and returns its output.
pub fn lode(args: &[&str]) -> Output {
    Command::new(lode_bin())
        .args(args)
        .env("LODE_CACHE_DIR", workspace_root().join("target/e2e-cache"))
        .output()
        .expect("run lode")
}

/// Runs `lode ARGS`, asserts success, and returns stdout.
pub fn lode_ok(args: &[&str]) -> String {
    let out = lode(args);
    assert!(
        out.status.success(),
        "lode {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 stdout")
}

/// `../shared/data/semantickitti-mini`, or `None` with a message when absent, unless
/// `LODE_REQUIRE_SHARED_DATA=1` (CI), where absence fails the test.
pub fn kitti_mini() -> Option<PathBuf> {
    shared_data("semantickitti-mini")
}

/// `../shared/data/semantickitti-proxy` (real frames judged where the answer is known), like
/// [`kitti_mini`].
pub fn kitti_proxy() -> Option<PathBuf> {
    shared_data("semantickitti-proxy")
}

fn shared_data(name: &str) -> Option<PathBuf> {
    let dir = workspace_root().join("../shared/data").join(name);
    if dir.join("sequences/00").is_dir() {
        return Some(dir);
    }
    if std::env::var("LODE_REQUIRE_SHARED_DATA").as_deref() == Ok("1") {
        panic!("LODE_REQUIRE_SHARED_DATA=1 but {} is missing", dir.display());
    }
    eprintln!(
        "skipping: {} not found (set LODE_REQUIRE_SHARED_DATA=1 to fail instead)",
        dir.display()
    );
    None
}

/// A LODE small enough to train two steps in seconds (two frames a step, two epochs over a
/// two-frame training split, no validation before the end), for the hand-made datasets.
pub const TINY_TRAIN_CONFIG: &str = r#"
epochs = 2
batch_size = 2
checkpoint_every = 2
validate_every = 0
validation_frames = 1
thresholds = [0.004, 0.002]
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

/// Writes `lode-dataset.toml` for a SemanticKITTI-kind root with sequence 00 as the training
/// split and 01 as the validation split (the hand-made datasets of the tests).
pub fn write_two_split_dataset(data: &Path) {
    use lode_data::{DatasetConfig, DatasetKind, Splits};
    DatasetConfig {
        kind: DatasetKind::SemanticKitti,
        splits: Splits {
            train: vec!["00".into()],
            valid: vec!["01".into()],
            test: vec![],
        },
    }
    .write(data)
    .unwrap();
}

/// The building wall of a [`write_street_frame`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Wall {
    /// No wall.
    None,
    /// A wall in the ground truth that the input does not see.
    Unseen,
    /// A wall half of whose voxels (a checkerboard) are in the input.
    HalfSeen,
}

/// Writes `voxels/FRAME.{bin,invalid,label}` under `seq`: a 40 x 30 road (raw 40) at z-layer 5,
/// from y = 100 + `shift`, every third road voxel in the input; a building wall (raw 50,
/// z-layers 6..12) along its far edge as `wall` says; with `invalid_strip`, the voxels at
/// z-layer 9 above the road's last 4 rows of x marked invalid.
pub fn write_street_frame(seq: &Path, frame: u32, shift: usize, wall: Wall, invalid_strip: bool) {
    use lode_data::{VOLUME_VOXELS, write_voxel_bits, write_voxel_labels};
    let mut labels = vec![0u16; VOLUME_VOXELS];
    let mut input = vec![false; VOLUME_VOXELS];
    let mut invalid = vec![false; VOLUME_VOXELS];
    let k = |x: usize, y: usize, z: usize| (x * 256 + y) * 32 + z;
    for x in 30..70 {
        for y in (100 + shift)..(130 + shift) {
            labels[k(x, y, 5)] = 40;
            input[k(x, y, 5)] = (x + y) % 3 == 0;
            invalid[k(x, y, 9)] = invalid_strip && x > 65;
        }
        if wall != Wall::None {
            for z in 6..12 {
                labels[k(x, 130 + shift, z)] = 50;
                input[k(x, 130 + shift, z)] = wall == Wall::HalfSeen && (x + z) % 2 == 0;
            }
        }
    }
    let dir = seq.join("voxels");
    write_voxel_bits(dir.join(format!("{frame:06}.bin")), &input).unwrap();
    write_voxel_bits(dir.join(format!("{frame:06}.invalid")), &invalid).unwrap();
    write_voxel_labels(dir.join(format!("{frame:06}.label")), &labels).unwrap();
}

/// Whether every id of a raw label volume is 0 or the raw id of a SemanticKITTI learning
/// class (what a semantic model writes, as the benchmark expects).
fn raw_learning_ids(labels: &[u16]) -> bool {
    let map = lode_data::LabelMap::semantic_kitti();
    labels
        .iter()
        .all(|&l| l == 0 || map.learning(l).is_some_and(|c| map.raw_of_class(c) == l))
}

/// `lode eval --json --write-predictions` of a semantic checkpoint on `data` (files under
/// `dir`), checked: 19 class IoUs, `lode score`'s mIoU on the written files equal to eval's,
/// and the prediction of `sequences/01/000000` in raw learning-class ids. Returns eval's JSON.
pub fn semantic_eval_agrees_with_score(checkpoint: &str, data: &Path, dir: &Path) -> String {
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let pred = dir.join("pred");
    let json = lode_ok(&[
        "eval",
        "--checkpoint",
        checkpoint,
        "--data",
        &s(data),
        "--json",
        "--write-predictions",
        &s(&pred),
        "--plot",
        &s(&dir.join("iou.png")),
    ]);
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["semantic"]["class_iou"].as_array().unwrap().len(), 19, "{v}");
    let miou = v["semantic"]["miou"].as_f64().unwrap();
    let sc: serde_json::Value = serde_json::from_str(&lode_ok(&[
        "score",
        "--data",
        &s(data),
        "--predictions",
        &s(&pred),
        "--json",
    ]))
    .unwrap();
    assert!(
        (sc["miou"].as_f64().unwrap() - miou).abs() < 1e-12,
        "score {} vs eval {miou}",
        sc["miou"]
    );
    assert!((sc["iou"].as_f64().unwrap() - best_iou(&v)).abs() < 1e-12);
    // Per class: IoU, precision, recall and the ground-truth voxels, the same in both.
    for c in v["semantic"]["class_iou"].as_array().unwrap() {
        let k = c["class"].as_u64().unwrap() as usize;
        for (eval_key, score_key) in [
            ("iou", "class_iou"),
            ("precision", "class_precision"),
            ("recall", "class_recall"),
            ("ground_truth_voxels", "class_voxels"),
        ] {
            let (a, b) = (c[eval_key].as_f64().unwrap(), sc[score_key][k].as_f64().unwrap());
            assert!((a - b).abs() < 1e-12, "class {k} {eval_key}: eval {a}, score {b}");
        }
    }
    let p = lode_data::read_voxel_labels(pred.join("sequences/01/predictions/000000.label")).unwrap();
    assert!(
        raw_learning_ids(&p),
        "the prediction holds ids that are not learning classes' raw ids"
    );
    json
}

/// `lode complete` of voxel frame `input` with a semantic checkpoint into `out`, checked: the
/// label file in raw learning-class ids and the mesh coloured per vertex. Returns its log and
/// whether the mesh has vertices.
pub fn semantic_completion_is_labelled(checkpoint: &str, input: &Path, out: &Path) -> (String, bool) {
    let o = lode(&[
        "complete",
        input.to_str().unwrap(),
        "--checkpoint",
        checkpoint,
        "--out",
        out.to_str().unwrap(),
    ]);
    let log = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{log}");
    let stem = input.file_stem().unwrap().to_str().unwrap();
    let c = lode_data::read_voxel_labels(out.join(format!("{stem}.label"))).unwrap();
    assert!(
        raw_learning_ids(&c),
        "the completion holds ids that are not learning classes' raw ids"
    );
    let mesh = lode_geom::read_ply(out.join(format!("{stem}.ply"))).unwrap();
    mesh.validate().unwrap();
    if !mesh.vertices.is_empty() {
        assert_eq!(mesh.colors.as_ref().map(Vec::len), Some(mesh.vertices.len()));
    }
    (log, !mesh.vertices.is_empty())
}
