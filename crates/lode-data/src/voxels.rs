//! Voxel files of the semantic scene completion benchmark (`voxels/NNNNNN.*`) and prediction
//! files (`predictions/NNNNNN.label`).
//!
//! Every volume is the 256 x 256 x 32 grid of [`lode_geom::VoxelGrid::SEMANTIC_KITTI`],
//! linearised as `k = x * 8192 + y * 32 + z` (z fastest).

use std::path::{Path, PathBuf};

use lode_geom::VoxelGrid;

use crate::error::{DataError, Result};
use crate::fsutil::{expect_len, read_all, write_atomic};

/// Number of voxels of a completion volume (256 * 256 * 32).
pub const VOLUME_VOXELS: usize = VoxelGrid::SEMANTIC_KITTI.len();
/// Bytes of a bit-packed volume (`.bin`, `.invalid`, `.occluded`).
pub const BITS_BYTES: usize = VOLUME_VOXELS / 8;
/// Bytes of a label volume (`.label`, u16 per voxel).
pub const LABEL_BYTES: usize = VOLUME_VOXELS * 2;

/// Unpacks a bit-packed volume: voxel `k` is bit `7 - k % 8` of byte `k / 8` (MSB first).
pub fn unpack_bits(packed: &[u8]) -> Vec<bool> {
    let mut out = vec![false; packed.len() * 8];
    for (chunk, &b) in out.chunks_exact_mut(8).zip(packed) {
        for (j, o) in chunk.iter_mut().enumerate() {
            *o = (b >> (7 - j)) & 1 == 1;
        }
    }
    out
}

/// Packs a volume of bools MSB first; the inverse of [`unpack_bits`]. A length that is not a
/// multiple of 8 is padded with zero bits.
pub fn pack_bits(bits: &[bool]) -> Vec<u8> {
    bits.chunks(8)
        .map(|c| {
            c.iter()
                .enumerate()
                .fold(0u8, |acc, (j, &b)| acc | ((b as u8) << (7 - j)))
        })
        .collect()
}

/// Reads a bit-packed volume (`.bin` input occupancy, `.invalid`, `.occluded`) into one bool
/// per voxel. Errors unless the file has exactly 262,144 bytes.
pub fn read_voxel_bits(path: impl AsRef<Path>) -> Result<Vec<bool>> {
    let path = path.as_ref();
    let bytes = read_all(path, "voxel bit mask")?;
    expect_len(path, "a bit-packed 256x256x32 voxel volume", &bytes, BITS_BYTES)?;
    Ok(unpack_bits(&bytes))
}

/// Writes a bit-packed volume atomically. `bits` must hold 2,097,152 values.
pub fn write_voxel_bits(path: impl AsRef<Path>, bits: &[bool]) -> Result<()> {
    let path = path.as_ref();
    check_volume_len(path, bits.len())?;
    write_atomic(path, &pack_bits(bits))
}

/// Reads a label volume (`voxels/*.label` ground truth or `predictions/*.label`): raw class
/// ids, u16 little-endian per voxel. Errors unless the file has exactly 4,194,304 bytes.
pub fn read_voxel_labels(path: impl AsRef<Path>) -> Result<Vec<u16>> {
    let path = path.as_ref();
    let bytes = read_all(path, "voxel labels")?;
    expect_len(path, "a 256x256x32 u16 voxel label volume", &bytes, LABEL_BYTES)?;
    Ok(bytes
        .chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect())
}

/// Writes a label volume atomically (ground truth, or a prediction: raw class ids, not
/// learning ids). `labels` must hold 2,097,152 values.
pub fn write_voxel_labels(path: impl AsRef<Path>, labels: &[u16]) -> Result<()> {
    let path = path.as_ref();
    check_volume_len(path, labels.len())?;
    let mut bytes = Vec::with_capacity(LABEL_BYTES);
    for &l in labels {
        bytes.extend_from_slice(&l.to_le_bytes());
    }
    write_atomic(path, &bytes)
}

fn check_volume_len(path: &Path, n: usize) -> Result<()> {
    if n != VOLUME_VOXELS {
        return Err(DataError::invalid(
            path,
            format!("a volume to write must have {VOLUME_VOXELS} voxels (256x256x32), got {n}"),
        ));
    }
    Ok(())
}

/// The path of frame `frame`'s voxel file with extension `ext` in a sequence directory:
/// `SEQ/voxels/NNNNNN.ext`.
pub fn voxel_path(sequence_dir: impl AsRef<Path>, frame: u32, ext: &str) -> PathBuf {
    sequence_dir
        .as_ref()
        .join("voxels")
        .join(format!("{frame:06}.{ext}"))
}

/// The path of a prediction file: `ROOT/sequences/XX/predictions/NNNNNN.label`.
pub fn prediction_path(pred_root: impl AsRef<Path>, sequence: &str, frame: u32) -> PathBuf {
    pred_root
        .as_ref()
        .join("sequences")
        .join(sequence)
        .join("predictions")
        .join(format!("{frame:06}.label"))
}

/// The voxel files of one frame: input occupancy, ground truth and masks.
#[derive(Debug, Clone)]
pub struct VoxelFrame {
    /// Single-scan input occupancy (`.bin`).
    pub input: Vec<bool>,
    /// Completion ground truth, raw class ids (`.label`); `None` where the dataset has none
    /// (the test split, or real inputs without ground truth).
    pub labels: Option<Vec<u16>>,
    /// Voxels never observed from any viewpoint (`.invalid`), excluded from the metric.
    pub invalid: Vec<bool>,
}

impl VoxelFrame {
    /// Reads `SEQ/voxels/NNNNNN.bin` and `.invalid`, and `.label` if it exists.
    pub fn read(sequence_dir: impl AsRef<Path>, frame: u32) -> Result<VoxelFrame> {
        let dir = sequence_dir.as_ref();
        let input = read_voxel_bits(voxel_path(dir, frame, "bin"))?;
        let invalid = read_voxel_bits(voxel_path(dir, frame, "invalid"))?;
        let label_path = voxel_path(dir, frame, "label");
        let labels = if label_path.exists() {
            Some(read_voxel_labels(&label_path)?)
        } else {
            None
        };
        Ok(VoxelFrame {
            input,
            labels,
            invalid,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn msb_first_layout() {
        // Voxel 0 is the most significant bit of byte 0; voxel 9 is bit 6 of byte 1.
        let mut bits = vec![false; 16];
        bits[0] = true;
        bits[9] = true;
        assert_eq!(pack_bits(&bits), vec![0b1000_0000, 0b0100_0000]);
    }

    proptest! {
        #[test]
        fn pack_unpack_round_trip(bytes in proptest::collection::vec(any::<u8>(), 0..64)) {
            let bits = unpack_bits(&bytes);
            prop_assert_eq!(bits.len(), bytes.len() * 8);
            prop_assert_eq!(pack_bits(&bits), bytes);
        }

        #[test]
        fn unpack_pack_round_trip(bits in proptest::collection::vec(any::<bool>(), 0..200)) {
            let mut padded = bits.clone();
            padded.resize(bits.len().div_ceil(8) * 8, false);
            prop_assert_eq!(unpack_bits(&pack_bits(&bits)), padded);
        }

        #[test]
        fn bit_k_matches_formula(bytes in proptest::collection::vec(any::<u8>(), 1..32), k in 0usize..256) {
            let k = k % (bytes.len() * 8);
            let bits = unpack_bits(&bytes);
            prop_assert_eq!(bits[k], (bytes[k / 8] >> (7 - k % 8)) & 1 == 1);
        }
    }

    #[test]
    fn volume_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let mut bits = vec![false; VOLUME_VOXELS];
        let mut labels = vec![0u16; VOLUME_VOXELS];
        for k in (0..VOLUME_VOXELS).step_by(9973) {
            bits[k] = true;
            labels[k] = (k % 260) as u16;
        }
        let p = dir.path().join("a.invalid");
        write_voxel_bits(&p, &bits).unwrap();
        assert_eq!(std::fs::metadata(&p).unwrap().len(), BITS_BYTES as u64);
        assert_eq!(read_voxel_bits(&p).unwrap(), bits);
        let p = dir.path().join("a.label");
        write_voxel_labels(&p, &labels).unwrap();
        assert_eq!(read_voxel_labels(&p).unwrap(), labels);
        assert!(write_voxel_labels(&p, &labels[1..]).is_err());
    }
}
