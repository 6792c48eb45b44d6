//! `lode train` on the portable sparse path (`LODE_SPARSE_PATH=portable`: candle tensor ops,
//! what a GPU build runs) and on the fast CPU path: the same losses step by step and the same
//! weights after training, within rounding.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use lode_e2e::{
    TINY_TRAIN_CONFIG, Wall, lode_bin, workspace_root, write_street_frame, write_two_split_dataset,
};
use serde_json::Value;

/// The f32 tensors of a safetensors file by name.
fn tensors(path: &Path) -> BTreeMap<String, Vec<f32>> {
    let bytes = std::fs::read(path).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let data = &bytes[8 + n..];
    let mut out = BTreeMap::new();
    for (name, t) in header.as_object().unwrap() {
        if name == "__metadata__" || t["dtype"] != "F32" {
            continue;
        }
        let [a, b] = [0, 1].map(|i| t["data_offsets"][i].as_u64().unwrap() as usize);
        let v = data[a..b]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        out.insert(name.clone(), v);
    }
    out
}

fn losses(run: &Path) -> Vec<f64> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            serde_json::from_str::<Value>(l).unwrap()["loss"]
                .as_f64()
                .unwrap()
        })
        .collect()
}

#[test]
fn training_on_the_portable_path_matches_the_fast_path() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    write_two_split_dataset(&data);
    for (seq, frame, shift) in [("00", 0, 0), ("00", 5, 12), ("01", 0, 6)] {
        write_street_frame(
            &data.join("sequences").join(seq),
            frame,
            shift,
            Wall::Unseen,
            true,
        );
    }
    let cfg = d.path().join("tiny.toml");
    std::fs::write(&cfg, TINY_TRAIN_CONFIG).unwrap();
    let train = |path: &str| {
        let run = d.path().join(path);
        let out = Command::new(lode_bin())
            .args(["train", "--config"])
            .arg(&cfg)
            .arg("--data")
            .arg(&data)
            .arg("--run")
            .arg(&run)
            .env("LODE_SPARSE_PATH", path)
            .env("LODE_CACHE_DIR", workspace_root().join("target/e2e-cache"))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{path}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        run
    };
    let (fast, portable) = (train("auto"), train("portable"));
    let (lf, lp) = (losses(&fast), losses(&portable));
    assert_eq!(lf.len(), 2);
    assert_eq!(lf.len(), lp.len());
    for (i, (a, b)) in lf.iter().zip(&lp).enumerate() {
        assert!(
            (a - b).abs() <= 1e-4 * a.abs(),
            "step {}: loss {a} (fast) vs {b} (portable)",
            i + 1
        );
    }
    let (tf, tp) = (
        tensors(&fast.join("model.safetensors")),
        tensors(&portable.join("model.safetensors")),
    );
    assert_eq!(tf.keys().collect::<Vec<_>>(), tp.keys().collect::<Vec<_>>());
    assert!(tf.len() > 10, "{} tensors", tf.len());
    let mut moved = false;
    for (name, a) in &tf {
        let b = &tp[name];
        // Two Adam steps of at most about lr = 1e-4 each: rounding can flip the sign of a
        // near-zero gradient, so a weight may differ by a few lr, never by more.
        for (x, y) in a.iter().zip(b) {
            assert!(
                (x - y).abs() <= 5e-4 + 1e-4 * x.abs(),
                "{name}: {x} (fast) vs {y} (portable)"
            );
        }
        moved |= a != b;
    }
    // Rounding differs between the paths; identical weights would mean the switch did nothing.
    assert!(moved, "the portable run's weights are bitwise the fast run's");
}
