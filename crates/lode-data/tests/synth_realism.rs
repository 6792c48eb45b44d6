//! The realism of `lode synth`'s completion ground truth against real SemanticKITTI: per z
//! layer, the share of the grid marked `.invalid` (median over frames) must stay within 7
//! points of the real frames' median on average over z = 0..20 and within 15 points in every
//! one of those layers (issue 12). Real: `../shared/data/semantickitti-proxy/
//! real_invalid_by_layer.json`, the dataset's own masks of 46 real frames. The input's
//! completion IoU against the synthetic ground truth is checked too: at most 15 % (the
//! official SemanticKITTI input scores 10.3 %).
//!
//! The synthetic set: the default configuration, 12 sequences of one frame each (every
//! frame with its 70 following scans), so that the median runs over 12 independent streets.
//! `cargo test -p lode-data --release --test synth_realism -- --nocapture` prints the table
//! of docs/RESULTS.md.

mod common;

use lode_data::synth::{SynthConfig, generate, sequence_name};
use lode_data::{CompletionEvaluator, LabelMap, VoxelFrame};

/// Layers compared (the real masks above z = 20 are almost empty).
const LAYERS: usize = 21;

/// Share (%) of each z layer's voxels that are set.
fn layer_shares(bits: &[bool]) -> [f64; 32] {
    let mut n = [0usize; 32];
    for (k, &b) in bits.iter().enumerate() {
        if b {
            n[k % 32] += 1;
        }
    }
    n.map(|c| 100.0 * c as f64 / (256.0 * 256.0))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

#[test]
fn invalid_layers_match_real_semantickitti() {
    let Some(dir) = common::shared_data("semantickitti-proxy", "real_invalid_by_layer.json") else {
        return;
    };
    let path = dir.join("real_invalid_by_layer.json");
    let real: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let real: Vec<f64> = real["median"]
        .as_array()
        .unwrap_or_else(|| panic!("{}: no `median` array", path.display()))
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(real.len(), 32, "{}: 32 layers", path.display());

    let cfg = SynthConfig {
        sequences: 12,
        frames: 1,
        write_scans: false,
        ..SynthConfig::default()
    };
    let out = tempfile::tempdir().unwrap();
    let summary = generate(&cfg, out.path(), &mut |_| {}).unwrap();
    assert_eq!(summary.voxel_frames.len(), 12);

    let map = LabelMap::semantic_kitti();
    let lut = map.completion_lut();
    let mut input_score = CompletionEvaluator::for_label_map(map);
    let mut per_frame = Vec::new();
    for s in 0..cfg.sequences {
        let frame = VoxelFrame::read(out.path().join("sequences").join(sequence_name(s)), 0).unwrap();
        per_frame.push(layer_shares(&frame.invalid));
        let target: Vec<u8> = frame
            .labels
            .as_ref()
            .unwrap()
            .iter()
            .map(|&l| lut.map(l))
            .collect();
        let input: Vec<u8> = frame.input.iter().map(|&b| b as u8).collect();
        input_score.add_mapped(&input, &target, &frame.invalid).unwrap();
    }
    let synth: Vec<f64> = (0..32)
        .map(|z| median(per_frame.iter().map(|f| f[z]).collect()))
        .collect();

    println!("| z | real median % | synthetic median % | difference |");
    println!("|---|---|---|---|");
    let mut diffs = Vec::new();
    for z in 0..LAYERS {
        let d = synth[z] - real[z];
        diffs.push(d.abs());
        println!("| {z} | {:.1} | {:.1} | {d:+.1} |", real[z], synth[z]);
    }
    let mean = diffs.iter().sum::<f64>() / LAYERS as f64;
    let max = diffs.iter().copied().fold(0.0, f64::max);
    let iou = input_score.scores().iou;
    println!(
        "mean |difference| {mean:.2} points, max {max:.2} points; input IoU against the ground truth {:.1} %",
        100.0 * iou
    );
    assert!(
        mean <= 7.0 && max <= 15.0,
        "synthetic .invalid layers off the real ones: mean {mean:.2} points (at most 7), max {max:.2} (at most 15)"
    );
    assert!(
        iou <= 0.15,
        "the input scores {:.1} % against the synthetic ground truth (at most 15 %)",
        100.0 * iou
    );
}
