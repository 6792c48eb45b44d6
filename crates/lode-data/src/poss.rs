//! SemanticPOSS sequences as they ship: `velodyne/*.bin` and `labels/*.label` as in
//! SemanticKITTI, plus `tag/*.tag`, one byte per pixel of the Pandar40's 40 x 1800 range
//! image saying whether that pixel holds a point. The N points of a scan fill the N true
//! pixels in row-major order (row = laser line from the top, column = firing), so a tag
//! rebuilds the range image ([`point_pixels`]). KITTI-style `poses.txt` + `calib.txt` are
//! read where present; whether the official release ships poses is not known, and a
//! completion ground truth cannot be made without them ([`PossSequence::require_poses`]).
//!
//! ```no_run
//! use lode_data::PossSequence;
//!
//! # fn main() -> lode_data::Result<()> {
//! let seq = PossSequence::open("SemanticPOSS/dataset/sequences/02")?;
//! let frame = seq.read_frame(0)?;
//! let (row, col) = (frame.pixels[0][0], frame.pixels[0][1]);
//! println!("{} points; the first at line {row}, firing {col}", frame.points.len());
//! # Ok(())
//! # }
//! ```

use std::path::{Path, PathBuf};

use crate::error::{DataError, Result};
use crate::fsutil::{expect_len, read_all, write_atomic};
use crate::labelmap::LabelMap;
use crate::poses::{lidar_poses, read_calib, read_poses};
use crate::scan::{PointLabels, SCAN_POINT_BYTES, list_scans, read_point_labels, read_scan_xyz};

/// Rows of SemanticPOSS's range image: the Pandar40's 40 laser lines, top line first.
pub const POSS_ROWS: usize = 40;
/// Columns of SemanticPOSS's range image: 1800 firings per revolution (0.2 degrees).
pub const POSS_COLUMNS: usize = 1800;
/// Bytes of a `.tag` file: one per pixel, `POSS_ROWS * POSS_COLUMNS`.
pub const TAG_BYTES: usize = POSS_ROWS * POSS_COLUMNS;

/// Raw ids that appear in some SemanticPOSS label files without a class ("unknown / wrong
/// label"): 1 and 18-20. They are accepted by the reader (the completion metric ignores
/// them, as every id its learning map does not define).
pub const POSS_UNKNOWN_IDS: [u16; 4] = [1, 18, 19, 20];

/// The largest SemanticPOSS raw id (22, ground).
pub const POSS_MAX_ID: u16 = 22;

/// Reads a `.tag` file: exactly [`TAG_BYTES`] bytes, each 0 or 1; pixel `row * 1800 + col`.
pub fn read_tag(path: impl AsRef<Path>) -> Result<Vec<bool>> {
    let path = path.as_ref();
    let bytes = read_all(path, "range-image tag")?;
    expect_len(
        path,
        "a SemanticPOSS tag (40 x 1800 one-byte pixels)",
        &bytes,
        TAG_BYTES,
    )?;
    if let Some(i) = bytes.iter().position(|&b| b > 1) {
        return Err(DataError::invalid(
            path,
            format!(
                "tag byte {i} (line {}, firing {}) is {}: a tag holds only 0 and 1",
                i / POSS_COLUMNS,
                i % POSS_COLUMNS,
                bytes[i]
            ),
        ));
    }
    Ok(bytes.into_iter().map(|b| b == 1).collect())
}

/// Writes a `.tag` file atomically; `mask` must have [`TAG_BYTES`] pixels.
pub fn write_tag(path: impl AsRef<Path>, mask: &[bool]) -> Result<()> {
    let path = path.as_ref();
    if mask.len() != TAG_BYTES {
        return Err(DataError::invalid(
            path,
            format!(
                "a tag has {TAG_BYTES} pixels (40 x 1800), got a mask of {}",
                mask.len()
            ),
        ));
    }
    let bytes: Vec<u8> = mask.iter().map(|&b| b as u8).collect();
    write_atomic(path, &bytes)
}

/// The (row, column) of each of a scan's `points` points: the true pixels of `mask` in
/// row-major order. Errors, naming `tag_path`, when the mask's true count is not the point
/// count (a tag of another scan, or a scan that lost or gained points).
pub fn point_pixels(tag_path: &Path, mask: &[bool], points: usize) -> Result<Vec<[u16; 2]>> {
    let set = mask.iter().filter(|&&b| b).count();
    if set != points {
        return Err(DataError::invalid(
            tag_path,
            format!("tag/scan count mismatch: {set} pixels are set for a scan of {points} points"),
        ));
    }
    Ok(mask
        .iter()
        .enumerate()
        .filter(|(_, b)| **b)
        .map(|(i, _)| [(i / POSS_COLUMNS) as u16, (i % POSS_COLUMNS) as u16])
        .collect())
}

/// The range image of a scan: `POSS_ROWS x POSS_COLUMNS` values, row-major, `value(i)` at
/// each point's pixel and `empty` elsewhere (e.g. the range of each point, or its label).
pub fn range_image<T: Copy>(pixels: &[[u16; 2]], empty: T, value: impl Fn(usize) -> T) -> Vec<T> {
    let mut img = vec![empty; TAG_BYTES];
    for (i, p) in pixels.iter().enumerate() {
        img[p[0] as usize * POSS_COLUMNS + p[1] as usize] = value(i);
    }
    img
}

/// The tag of a scan whose points lie at `pixels` (row, column).
pub fn tag_of_pixels(pixels: &[[u16; 2]]) -> Vec<bool> {
    range_image(pixels, false, |_| true)
}

/// Checks that every raw id of a SemanticPOSS label file lies in SemanticPOSS's range, 0-22
/// (its label map's ids, [`POSS_UNKNOWN_IDS`], and the unassigned 2 and 3, which no file is
/// known to hold but which no other dataset's labels would give away either). An id above 22
/// is another dataset's (SemanticKITTI's road is 40, its vegetation 70), and the error says so.
pub fn check_poss_labels(path: &Path, semantic: &[u16]) -> Result<()> {
    let known = |id: u16| id <= POSS_MAX_ID;
    let Some(&bad) = semantic.iter().find(|&&id| !known(id)) else {
        return Ok(());
    };
    let count = semantic.iter().filter(|&&id| id == bad).count();
    let kitti = LabelMap::semantic_kitti()
        .raw_name(bad)
        .map(|n| format!(" (SemanticKITTI's {n:?}: labels of another dataset?)"))
        .unwrap_or_default();
    Err(DataError::invalid(
        path,
        format!(
            "raw id {bad} ({count} points) is not a SemanticPOSS class{kitti}; SemanticPOSS ids are 0-22"
        ),
    ))
}

/// One SemanticPOSS scan with its labels and range-image pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct PossFrame {
    /// (N, 3) points in the sensor frame, metres, every record of the file.
    pub points: Vec<[f32; 3]>,
    /// (N,) raw SemanticPOSS labels and instances.
    pub labels: PointLabels,
    /// (N,) (row, column) of each point in the 40 x 1800 range image.
    pub pixels: Vec<[u16; 2]>,
}

/// A SemanticPOSS sequence directory: every scan with its label file and tag, checked to
/// exist when opened; poses if present.
#[derive(Debug, Clone)]
pub struct PossSequence {
    /// The sequence directory.
    pub dir: PathBuf,
    /// Scan file stems (`000000`, ...), in file-name order.
    pub stems: Vec<String>,
}

impl PossSequence {
    /// Lists `velodyne/*.bin` and checks that each scan has `labels/<stem>.label` and
    /// `tag/<stem>.tag` (a SemanticPOSS sequence without tags cannot rebuild its range
    /// images: an error naming the first missing file).
    pub fn open(dir: impl AsRef<Path>) -> Result<PossSequence> {
        let dir = dir.as_ref().to_path_buf();
        let vel = dir.join("velodyne");
        let mut stems: Vec<String> = list_scans(&vel)?
            .iter()
            .map(|p| {
                let name = p.file_name().unwrap_or_default().to_string_lossy();
                name.strip_suffix(".bin").unwrap_or(&name).to_string()
            })
            .collect();
        // Sorted by stem, which is not always file-name order (`a.b.bin` < `a.bin`, `a` < `a.b`).
        stems.sort();
        if stems.is_empty() {
            return Err(DataError::invalid(
                &vel,
                "no scans (*.bin) in the velodyne directory",
            ));
        }
        let seq = PossSequence { dir, stems };
        for i in 0..seq.len() {
            let label = seq.label_path(i);
            if !label.is_file() {
                return Err(DataError::Missing {
                    path: label,
                    what: "SemanticPOSS point labels",
                });
            }
            let tag = seq.tag_path(i);
            if !tag.is_file() {
                return Err(DataError::Missing {
                    path: tag,
                    what: "SemanticPOSS range-image tag (tag/*.tag)",
                });
            }
        }
        Ok(seq)
    }

    /// Number of scans.
    pub fn len(&self) -> usize {
        self.stems.len()
    }

    /// Whether there are no scans (never, for an opened sequence).
    pub fn is_empty(&self) -> bool {
        self.stems.is_empty()
    }

    /// `velodyne/<stem>.bin` of scan `i`.
    pub fn scan_path(&self, i: usize) -> PathBuf {
        self.dir.join("velodyne").join(format!("{}.bin", self.stems[i]))
    }

    /// `labels/<stem>.label` of scan `i`.
    pub fn label_path(&self, i: usize) -> PathBuf {
        self.dir.join("labels").join(format!("{}.label", self.stems[i]))
    }

    /// `tag/<stem>.tag` of scan `i`.
    pub fn tag_path(&self, i: usize) -> PathBuf {
        self.dir.join("tag").join(format!("{}.tag", self.stems[i]))
    }

    /// Reads scan `i`: its points, labels (one per point, SemanticPOSS ids) and pixels (the
    /// tag's true count must be the point count).
    pub fn read_frame(&self, i: usize) -> Result<PossFrame> {
        let (scan, label, tag) = (self.scan_path(i), self.label_path(i), self.tag_path(i));
        let points = read_scan_xyz(&scan)?;
        let labels = read_point_labels(&label)?;
        if labels.len() != points.len() {
            return Err(DataError::invalid(
                &label,
                format!(
                    "label/scan count mismatch: {} labels for the {} points of {}",
                    labels.len(),
                    points.len(),
                    scan.display()
                ),
            ));
        }
        check_poss_labels(&label, &labels.semantic)?;
        let pixels = point_pixels(&tag, &read_tag(&tag)?, points.len())?;
        Ok(PossFrame {
            points,
            labels,
            pixels,
        })
    }

    /// Checks every scan's files without keeping them: label and tag counts against the
    /// scan's point count (by file size and the tag's content) and the label ids.
    pub fn check(&self) -> Result<()> {
        for i in 0..self.len() {
            let scan = self.scan_path(i);
            let bytes = std::fs::metadata(&scan)
                .map_err(|e| DataError::io(&scan, "velodyne scan", e))?
                .len();
            if bytes % SCAN_POINT_BYTES as u64 != 0 {
                return Err(DataError::WrongSize {
                    path: scan,
                    what: "a velodyne scan",
                    expected: format!("a multiple of {SCAN_POINT_BYTES} bytes"),
                    found: bytes,
                });
            }
            let points = (bytes / SCAN_POINT_BYTES as u64) as usize;
            let label = self.label_path(i);
            let labels = read_point_labels(&label)?;
            if labels.len() != points {
                return Err(DataError::invalid(
                    &label,
                    format!(
                        "label/scan count mismatch: {} labels for the {points} points of {}",
                        labels.len(),
                        scan.display()
                    ),
                ));
            }
            check_poss_labels(&label, &labels.semantic)?;
            let tag = self.tag_path(i);
            point_pixels(&tag, &read_tag(&tag)?, points)?;
        }
        Ok(())
    }

    /// Whether the sequence has KITTI-style poses (`poses.txt` and `calib.txt`).
    pub fn has_poses(&self) -> bool {
        self.dir.join("poses.txt").is_file() && self.dir.join("calib.txt").is_file()
    }

    /// The lidar pose of every scan, from KITTI-style `poses.txt` (camera frame) and
    /// `calib.txt`'s `Tr` (`inv(Tr) * P * Tr`); errors as [`PossSequence::require_poses`]
    /// without them, and when there are fewer poses than scans.
    pub fn lidar_poses(&self) -> Result<Vec<lode_geom::Transform>> {
        self.require_poses()?;
        let calib = self.dir.join("calib.txt");
        let tr = *read_calib(&calib)?
            .get("Tr")
            .ok_or_else(|| crate::poses::missing_tr(&calib))?;
        let poses_path = self.dir.join("poses.txt");
        let poses = read_poses(&poses_path)?;
        if poses.len() < self.len() {
            return Err(DataError::invalid(
                &poses_path,
                format!("{} poses for {} scans", poses.len(), self.len()),
            ));
        }
        Ok(lidar_poses(&poses, &tr))
    }

    /// Errors, naming the missing file, when the sequence has no KITTI-style poses: what a
    /// command that accumulates scans (the completion ground truth) needs.
    pub fn require_poses(&self) -> Result<()> {
        for name in ["poses.txt", "calib.txt"] {
            let p = self.dir.join(name);
            if !p.is_file() {
                return Err(DataError::invalid(
                    &p,
                    "missing: this SemanticPOSS sequence has no KITTI-style poses (poses.txt with \
                     one 3x4 camera pose per scan, and calib.txt with its Tr line); the completion \
                     ground truth accumulates scans and cannot be made without them",
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scan::{write_point_labels, write_scan};

    /// A sequence directory with one scan of `n` points, labels `labels` and a tag with
    /// `tagged` true pixels (every 7th pixel).
    fn sequence(dir: &Path, n: usize, labels: &[u16], tagged: usize) -> Vec<[u16; 2]> {
        let points: Vec<[f32; 3]> = (0..n).map(|i| [i as f32, 1.0, 0.5]).collect();
        write_scan(dir.join("velodyne/000000.bin"), &points, &vec![0.5; n]).unwrap();
        write_point_labels(
            dir.join("labels/000000.label"),
            &PointLabels {
                semantic: labels.to_vec(),
                instance: vec![0; labels.len()],
            },
        )
        .unwrap();
        let pixels: Vec<[u16; 2]> = (0..tagged)
            .map(|k| {
                let i = k * 7;
                [(i / POSS_COLUMNS) as u16, (i % POSS_COLUMNS) as u16]
            })
            .collect();
        write_tag(dir.join("tag/000000.tag"), &tag_of_pixels(&pixels)).unwrap();
        pixels
    }

    #[test]
    fn tag_round_trip_rebuilds_the_range_image() {
        let d = tempfile::tempdir().unwrap();
        let pixels = sequence(d.path(), 300, &[22; 300], 300);
        let tag = read_tag(d.path().join("tag/000000.tag")).unwrap();
        assert_eq!(tag.iter().filter(|&&b| b).count(), 300);
        let seq = PossSequence::open(d.path()).unwrap();
        let f = seq.read_frame(0).unwrap();
        assert_eq!(f.pixels, pixels);
        // Point 1 is pixel 7, point 299 pixel 2093 = line 1, firing 293.
        assert_eq!(f.pixels[1], [0, 7]);
        assert_eq!(f.pixels[299], [1, 293]);
        let img = range_image(&f.pixels, -1.0f32, |i| f.points[i][0]);
        assert_eq!((img[7], img[2093], img[8]), (1.0, 299.0, -1.0));
        seq.check().unwrap();
        assert!(!seq.has_poses());
    }

    #[test]
    fn tag_faults_name_the_file() {
        let d = tempfile::tempdir().unwrap();
        sequence(d.path(), 300, &[22; 300], 299);
        let seq = PossSequence::open(d.path()).unwrap();
        let tag = d.path().join("tag/000000.tag");
        for e in [seq.read_frame(0).unwrap_err(), seq.check().unwrap_err()] {
            let m = e.to_string();
            assert!(m.contains(&tag.display().to_string()), "{m}");
            assert!(m.contains("299 pixels are set for a scan of 300 points"), "{m}");
        }
        // Wrong size.
        std::fs::write(&tag, vec![0u8; TAG_BYTES - 1]).unwrap();
        let m = read_tag(&tag).unwrap_err().to_string();
        assert!(m.contains("000000.tag") && m.contains("71999"), "{m}");
        // Not a boolean.
        let mut bytes = vec![0u8; TAG_BYTES];
        bytes[1805] = 2;
        std::fs::write(&tag, bytes).unwrap();
        let m = read_tag(&tag).unwrap_err().to_string();
        assert!(m.contains("byte 1805 (line 1, firing 5) is 2"), "{m}");
        // Missing.
        std::fs::remove_file(&tag).unwrap();
        let m = PossSequence::open(d.path()).unwrap_err().to_string();
        assert!(m.contains("000000.tag") && m.contains("missing"), "{m}");
        // A writer refuses a mask of the wrong size.
        assert!(write_tag(&tag, &[true; 10]).is_err());
    }

    #[test]
    fn foreign_labels_and_missing_poses_are_clear_errors() {
        let d = tempfile::tempdir().unwrap();
        // SemanticKITTI ids: road (40) and vegetation (70).
        let mut labels = vec![40u16; 200];
        labels[10] = 70;
        sequence(d.path(), 200, &labels, 200);
        let seq = PossSequence::open(d.path()).unwrap();
        let m = seq.read_frame(0).unwrap_err().to_string();
        assert!(
            m.contains("000000.label") && m.contains("raw id 40 (199 points)") && m.contains("\"road\""),
            "{m}"
        );
        assert!(seq.check().is_err());
        // The "unknown / wrong label" ids are accepted.
        let ok = [0u16, 1, 4, 14, 16, 18, 19, 20, 21, 22];
        check_poss_labels(Path::new("x.label"), &ok).unwrap();
        assert!(check_poss_labels(Path::new("x.label"), &[22, 23]).is_err());
        // A label file of another length.
        write_point_labels(
            d.path().join("labels/000000.label"),
            &PointLabels {
                semantic: vec![22; 199],
                instance: vec![0; 199],
            },
        )
        .unwrap();
        let m = seq.read_frame(0).unwrap_err().to_string();
        assert!(m.contains("199 labels for the 200 points"), "{m}");
        let m = seq.require_poses().unwrap_err().to_string();
        assert!(
            m.contains("poses.txt") && m.contains("no KITTI-style poses"),
            "{m}"
        );
    }
}
