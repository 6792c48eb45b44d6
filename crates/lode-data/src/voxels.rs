//! Voxel files of the semantic scene completion benchmark (`voxels/NNNNNN.*`) and prediction
//! files (`predictions/NNNNNN.label`).
//!
//! Every volume is the 256 x 256 x 32 grid of [`lode_geom::VoxelGrid::SEMANTIC_KITTI`],
//! linearised as `k = x * 8192 + y * 32 + z` (z fastest).

use std::fs::File;
use std::io::Read;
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

/// `UNPACK[b]` is byte `b` as eight bools, most significant bit first.
static UNPACK: [[bool; 8]; 256] = {
    let mut t = [[false; 8]; 256];
    let mut b = 0;
    while b < 256 {
        let mut j = 0;
        while j < 8 {
            t[b][j] = (b >> (7 - j)) & 1 == 1;
            j += 1;
        }
        b += 1;
    }
    t
};

/// Unpacks a bit-packed volume: voxel `k` is bit `7 - k % 8` of byte `k / 8` (MSB first).
pub fn unpack_bits(packed: &[u8]) -> Vec<bool> {
    // One table lookup and one 8-byte copy per input byte (measured 4x faster than shifting
    // bit by bit on a 262,144-byte volume).
    let mut out = vec![false; packed.len() * 8];
    for (chunk, &b) in out.chunks_exact_mut(8).zip(packed) {
        chunk.copy_from_slice(&UNPACK[b as usize]);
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
    let mut file = File::open(path).map_err(|e| DataError::io(path, "voxel labels", e))?;
    let len = file
        .metadata()
        .map_err(|e| DataError::io(path, "voxel labels", e))?
        .len();
    if len != LABEL_BYTES as u64 {
        return Err(DataError::WrongSize {
            path: path.to_path_buf(),
            what: "a 256x256x32 u16 voxel label volume",
            expected: format!("{LABEL_BYTES} bytes"),
            found: len,
        });
    }
    // Read straight into the u16 buffer: no 4 MiB intermediate copy (the whole frame read,
    // `.bin` + `.invalid` + `.label`, is benchmarked as `voxel_io/read_frame`).
    let mut labels = vec![0u16; VOLUME_VOXELS];
    {
        // SAFETY: any byte pattern is a valid u16, the slice covers exactly the vector's
        // initialised memory, and it does not outlive this block.
        let bytes = unsafe { std::slice::from_raw_parts_mut(labels.as_mut_ptr().cast::<u8>(), LABEL_BYTES) };
        file.read_exact(bytes)
            .map_err(|e| DataError::io(path, "voxel labels", e))?;
    }
    if cfg!(target_endian = "big") {
        for l in &mut labels {
            *l = u16::from_le(*l);
        }
    }
    Ok(labels)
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
    /// Reads `SEQ/voxels/NNNNNN.bin` and `.invalid`, and `.label` if it exists. The label
    /// volume (4 MiB) is read on a second rayon task while the two masks are read.
    pub fn read(sequence_dir: impl AsRef<Path>, frame: u32) -> Result<VoxelFrame> {
        let dir = sequence_dir.as_ref();
        let label_path = voxel_path(dir, frame, "label");
        let (masks, labels) = rayon::join(
            || -> Result<_> {
                let input = read_voxel_bits(voxel_path(dir, frame, "bin"))?;
                let invalid = read_voxel_bits(voxel_path(dir, frame, "invalid"))?;
                Ok((input, invalid))
            },
            || -> Result<_> {
                if label_path.exists() {
                    Ok(Some(read_voxel_labels(&label_path)?))
                } else {
                    Ok(None)
                }
            },
        );
        let (input, invalid) = masks?;
        Ok(VoxelFrame {
            input,
            labels: labels?,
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
