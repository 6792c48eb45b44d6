//! The README's main command: `lode demo` runs end to end on built-in defaults with the
//! shipped model, and the shipped model completes better than the input alone.

use lode_e2e::{lode_ok, workspace_root};

#[test]
fn demo_runs_and_beats_the_input() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("demo-out");
    let model = workspace_root().join("models/lode-cpu-small.safetensors");
    // Fewer scans than the default to keep CI short: 2 ground-truth frames per sequence.
    let text = lode_ok(&[
        "demo",
        "--out",
        out.to_str().unwrap(),
        "--frames",
        "10",
        "--checkpoint",
        model.to_str().unwrap(),
    ]);
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for f in [
        "pictures/input.png",
        "pictures/completed.png",
        "pictures/ground_truth.png",
        "scene.ply",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
        assert!(report.contains(f), "report links {f}");
    }
    // "IoU 53.4 % (input 30.4 %) ..."
    let nums: Vec<f64> = text
        .split(|c: char| !(c.is_ascii_digit() || c == '.'))
        .filter_map(|t| t.parse().ok())
        .collect();
    let (lode, input) = (nums[0], nums[1]);
    assert!(lode > input + 5.0, "LODE {lode} % vs input {input} %: {text}");
}
