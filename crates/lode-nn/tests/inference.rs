//! The faster query regions of inference against the full grid of the reference: the support
//! region gives the same prediction at every threshold (the shipped model on a real
//! SemanticKITTI frame, and a random model), the band region equals the full grid inside the
//! band and is `OUTSIDE_BAND` elsewhere, and the band is the dilation it claims to be.

use std::path::PathBuf;

use candle_core::Device;
use lode_data::{VOLUME_VOXELS, VoxelFrame, read_voxel_bits};
use lode_geom::VoxelGrid;
use lode_nn::{
    Lode, LodeConfig, MlpConfig, OUTSIDE_BAND, QueryRegion, REFERENCE_THRESHOLDS, UNetConfig, input_coords,
    load_model,
};

/// The real frame 000000 of `../shared/data/semantickitti-mini` (None when absent outside CI).
fn real_input() -> Option<Vec<bool>> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/semantickitti-mini/sequences/00/voxels/000000.bin");
    if !p.exists() {
        assert!(
            std::env::var("LODE_REQUIRE_SHARED_DATA").as_deref() != Ok("1"),
            "{} is missing and LODE_REQUIRE_SHARED_DATA=1",
            p.display()
        );
        eprintln!("skipping: {} not found", p.display());
        return None;
    }
    Some(read_voxel_bits(&p).unwrap())
}

/// A scene by hand: ground and a wall, one voxel in three kept.
fn toy_input() -> Vec<bool> {
    let g = VoxelGrid::SEMANTIC_KITTI;
    let mut input = vec![false; VOLUME_VOXELS];
    for x in 40..200 {
        for y in 60..180 {
            if (x + 2 * y) % 3 == 0 {
                input[g.linear([x, y, 5])] = true;
            }
        }
        for z in 6..20 {
            if (x + z) % 3 == 0 {
                input[g.linear([x, 170, z])] = true;
            }
        }
    }
    input
}

fn frame(input: Vec<bool>) -> VoxelFrame {
    VoxelFrame {
        input,
        labels: None,
        invalid: vec![false; VOLUME_VOXELS],
    }
}

fn same_prediction(full: &[f32], other: &[f32], what: &str) {
    assert_eq!(full.len(), other.len());
    for &th in &REFERENCE_THRESHOLDS {
        let differ = full
            .iter()
            .zip(other)
            .filter(|(a, b)| (a.abs() < th) != (b.abs() < th))
            .count();
        assert_eq!(
            differ, 0,
            "{what}: {differ} voxels differ from the full grid at v_th = {th}"
        );
    }
    let occupied = full.iter().filter(|f| f.abs() < REFERENCE_THRESHOLDS[0]).count();
    assert!(
        occupied > 0,
        "{what}: the full grid predicts nothing, a vacuous comparison"
    );
    // Not necessarily bitwise (a GEMM's tail rows may round differently), but close.
    let worst = full
        .iter()
        .zip(other)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-6, "{what}: values differ by up to {worst}");
}

fn check_regions(model: &Lode, input: Vec<bool>, what: &str) {
    let encoded = model.encode(&input_coords(&frame(input)).unwrap()).unwrap();
    assert!(!encoded.completed.is_empty(), "{what}: the pruning kept nothing");
    let full = model.sdf_on_lattice(&encoded, 1).unwrap();
    let support = model
        .sdf_on_lattice_in(&encoded, 1, QueryRegion::Support)
        .unwrap();
    same_prediction(&full, &support, what);
    // Twice: the second call reuses the cached background field.
    let again = model
        .sdf_on_lattice_in(&encoded, 1, QueryRegion::Support)
        .unwrap();
    assert_eq!(support, again, "{what}: the cached background changed the result");

    let radius = 1;
    let band_set = model.band_voxels(&encoded, radius);
    let band = model
        .sdf_on_lattice_in(&encoded, 1, QueryRegion::Band { radius })
        .unwrap();
    let mut in_band = vec![false; VOLUME_VOXELS];
    for &k in &band_set {
        in_band[k as usize] = true;
    }
    for (k, (&f, &b)) in full.iter().zip(&band).enumerate() {
        if in_band[k] {
            assert!((f - b).abs() < 1e-6, "{what}: band voxel {k}: {b} vs full {f}");
        } else {
            assert_eq!(b, OUTSIDE_BAND, "{what}: voxel {k} outside the band");
        }
    }
    // The band is the Chebyshev dilation of the kept voxels: brute force on a sample.
    let g = VoxelGrid::SEMANTIC_KITTI;
    let kept: Vec<[i64; 3]> = encoded
        .completed
        .iter()
        .map(|c| [c[1] as i64, c[2] as i64, c[3] as i64])
        .collect();
    for k in (0..VOLUME_VOXELS).step_by(997) {
        let v = g.unlinear(k).map(|a| a as i64);
        let near = kept
            .iter()
            .any(|c| (0..3).all(|a| (c[a] - v[a]).abs() <= radius as i64));
        assert_eq!(near, in_band[k], "{what}: band membership of voxel {v:?}");
    }
}

#[test]
fn support_region_equals_full_grid_for_the_shipped_model_on_a_real_frame() {
    let Some(input) = real_input() else { return };
    let ckpt = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/lode-cpu-small.safetensors");
    let model = load_model(&ckpt, &Device::Cpu).unwrap();
    check_regions(&model, input, "shipped model, real frame 000000");
}

#[test]
fn support_region_equals_full_grid_for_a_random_model() {
    let config = LodeConfig {
        unet: UNetConfig {
            channels: vec![8, 16, 16, 32],
            res_blocks: 1,
            prune: vec![true; 3],
            embedding_hidden: vec![16],
            embedding_dim: 16,
            ..UNetConfig::default()
        },
        mlp: MlpConfig {
            embed_dim: 16,
            width: 32,
            hidden_layers: 2,
            ..MlpConfig::default()
        },
        ..LodeConfig::default()
    };
    let model = Lode::new(config, &Device::Cpu).unwrap();
    check_regions(&model, toy_input(), "random model, toy scene");
}
