//! What a single-frame input file is: a voxel volume (`voxels/NNNNNN.bin`) or a raw scan
//! (`velodyne/NNNNNN.bin`), the two inputs `lode complete`, `lode fit` and `lode render` take.

use std::path::Path;

use lode_geom::VoxelGrid;

use crate::error::{DataError, Result};
use crate::scan::{Scan, read_scan};
use crate::voxels::{BITS_BYTES, VOLUME_VOXELS, read_voxel_bits};

/// A frame's input as read from one `.bin` file.
#[derive(Debug, Clone)]
pub enum FrameInput {
    /// A bit-packed occupancy volume of the completion grid.
    Volume(Vec<bool>),
    /// A raw scan.
    Scan(Scan),
}

/// Whether `path` is a voxel volume rather than a scan: it sits in a `voxels/` directory, or
/// it has a volume's size and does not sit under `velodyne/` (a scan of exactly that size is
/// possible, so the directory decides first).
pub fn is_voxel_volume(path: &Path) -> Result<bool> {
    let size = std::fs::metadata(path)
        .map_err(|e| DataError::io(path, "input file", e))?
        .len();
    let parent = path.parent().and_then(|p| p.file_name());
    Ok(parent.is_some_and(|n| n == "voxels")
        || (size == BITS_BYTES as u64 && parent.is_none_or(|n| n != "velodyne")))
}

impl FrameInput {
    /// Reads a voxel volume or a scan (see [`is_voxel_volume`]).
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        Ok(if is_voxel_volume(path)? {
            Self::Volume(read_voxel_bits(path)?)
        } else {
            Self::Scan(read_scan(path)?)
        })
    }

    /// The occupancy of the SemanticKITTI completion grid: the volume itself, or the voxels
    /// that hold a point of the scan.
    pub fn occupancy(&self) -> Vec<bool> {
        match self {
            Self::Volume(v) => v.clone(),
            Self::Scan(s) => {
                let g = VoxelGrid::SEMANTIC_KITTI;
                let mut occ = vec![false; VOLUME_VOXELS];
                for p in &s.points {
                    if let Some(v) = g.voxel_of(*p) {
                        occ[g.linear(v)] = true;
                    }
                }
                occ
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_directory_decides_before_the_size() {
        let d = tempfile::tempdir().unwrap();
        for dir in ["voxels", "velodyne", "elsewhere"] {
            std::fs::create_dir_all(d.path().join(dir)).unwrap();
        }
        // A file of a volume's size is a volume, except under velodyne/ (a scan of 16,384
        // points has exactly that size).
        let volume_sized = vec![0u8; BITS_BYTES];
        let small = vec![0u8; 16 * 10];
        let cases = [
            ("voxels/000000.bin", &small, true),
            ("velodyne/000000.bin", &volume_sized, false),
            ("elsewhere/a.bin", &volume_sized, true),
            ("elsewhere/b.bin", &small, false),
        ];
        for (name, bytes, want) in cases {
            let p = d.path().join(name);
            std::fs::write(&p, bytes).unwrap();
            assert_eq!(is_voxel_volume(&p).unwrap(), want, "{name}");
        }
        let e = is_voxel_volume(&d.path().join("missing.bin")).unwrap_err();
        assert!(e.to_string().contains("missing.bin"), "{e}");
        // A scan's occupancy holds the voxels of its points inside the grid.
        let mut scan = vec![];
        for p in [[1.0f32, 0.0, 0.0, 0.5], [100.0, 0.0, 0.0, 0.5]] {
            scan.extend(p.iter().flat_map(|v| v.to_le_bytes()));
        }
        let p = d.path().join("velodyne/000001.bin");
        std::fs::write(&p, scan).unwrap();
        let occ = FrameInput::read(&p).unwrap().occupancy();
        let g = VoxelGrid::SEMANTIC_KITTI;
        assert_eq!(occ.iter().filter(|&&b| b).count(), 1);
        assert!(occ[g.linear(g.voxel_of([1.0, 0.0, 0.0]).unwrap())]);
    }
}
