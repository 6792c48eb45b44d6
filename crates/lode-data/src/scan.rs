//! LiDAR scans (`velodyne/NNNNNN.bin`) and their per-point labels (`labels/NNNNNN.label`).

use std::path::{Path, PathBuf};

use crate::error::{DataError, Result};
use crate::fsutil::{expect_multiple, read_all, write_atomic};

/// Bytes per point in a velodyne scan: f32 x, y, z, remission, little-endian.
pub const SCAN_POINT_BYTES: usize = 16;

/// A LiDAR scan in the sensor's own frame (metres).
///
/// Points with a NaN or infinite coordinate or remission are dropped when reading; their
/// original indices are kept in `dropped_non_finite` so the per-point labels of the same scan
/// can be aligned with [`PointLabels::without`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Scan {
    /// (N, 3) point coordinates in metres.
    pub points: Vec<[f32; 3]>,
    /// (N,) remission (reflectance), usually in 0..1.
    pub remission: Vec<f32>,
    /// Indices, in the file, of the points that were dropped as non-finite.
    pub dropped_non_finite: Vec<usize>,
}

impl Scan {
    /// Number of (finite) points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the scan has no finite point.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// The scans in a `velodyne` directory: its files `*.bin` (not hidden), sorted by path.
pub(crate) fn list_scans(vel: &Path) -> Result<Vec<PathBuf>> {
    let rd = std::fs::read_dir(vel).map_err(|e| DataError::io(vel, "velodyne directory", e))?;
    let mut scans = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|e| DataError::io(vel, "velodyne directory", e))?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name.ends_with(".bin") && !name.starts_with('.') && entry.path().is_file() {
            scans.push(entry.path());
        }
    }
    scans.sort();
    Ok(scans)
}

/// Every (x, y, z, remission) record of a velodyne scan, as stored. Errors on a missing file
/// or a size that is not a multiple of 16 bytes (a truncated file).
fn read_scan_records(path: &Path) -> Result<Vec<[f32; 4]>> {
    let bytes = read_all(path, "velodyne scan")?;
    expect_multiple(
        path,
        "a velodyne scan",
        &bytes,
        SCAN_POINT_BYTES,
        "f32 x, y, z, remission per point",
    )?;
    Ok(bytes
        .chunks_exact(SCAN_POINT_BYTES)
        .map(|rec| std::array::from_fn(|k| f32::from_le_bytes(rec[k * 4..k * 4 + 4].try_into().unwrap())))
        .collect())
}

/// Reads a velodyne scan. Errors on a missing file, a size that is not a multiple of 16 bytes
/// (a truncated file), or a scan with no finite point; drops non-finite points with a count.
pub fn read_scan(path: impl AsRef<Path>) -> Result<Scan> {
    let path = path.as_ref();
    let records = read_scan_records(path)?;
    let n = records.len();
    if n == 0 {
        return Err(DataError::invalid(path, "empty scan: the file holds no points"));
    }
    let mut scan = Scan {
        points: Vec::with_capacity(n),
        remission: Vec::with_capacity(n),
        dropped_non_finite: Vec::new(),
    };
    for (i, v) in records.into_iter().enumerate() {
        if v.iter().all(|x| x.is_finite()) {
            scan.points.push([v[0], v[1], v[2]]);
            scan.remission.push(v[3]);
        } else {
            scan.dropped_non_finite.push(i);
        }
    }
    if scan.points.is_empty() {
        return Err(DataError::invalid(
            path,
            format!("empty scan: all {n} points have NaN or infinite values"),
        ));
    }
    Ok(scan)
}

/// Reads a velodyne scan's coordinates exactly as stored: every record, non-finite ones
/// included, and an empty file is an empty scan. The voxelizer needs the file as it is:
/// SemanticKITTI's tool keeps every record (its range test is what drops non-finite points)
/// and counts every label. Errors on a missing file or a size that is not a multiple of 16.
pub fn read_scan_xyz(path: impl AsRef<Path>) -> Result<Vec<[f32; 3]>> {
    Ok(read_scan_records(path.as_ref())?
        .into_iter()
        .map(|[x, y, z, _]| [x, y, z])
        .collect())
}

/// Writes a velodyne scan atomically. `remission` must have one value per point, and every
/// value must be finite (a writer never produces a file our reader would have to repair).
pub fn write_scan(path: impl AsRef<Path>, points: &[[f32; 3]], remission: &[f32]) -> Result<()> {
    let path = path.as_ref();
    if points.len() != remission.len() {
        return Err(DataError::invalid(
            path,
            format!("{} points but {} remission values", points.len(), remission.len()),
        ));
    }
    if let Some(i) = points
        .iter()
        .zip(remission)
        .position(|(p, r)| !(p.iter().all(|x| x.is_finite()) && r.is_finite()))
    {
        return Err(DataError::invalid(
            path,
            format!("point {i} is not finite: {:?}", points[i]),
        ));
    }
    let mut bytes = Vec::with_capacity(points.len() * SCAN_POINT_BYTES);
    for (p, r) in points.iter().zip(remission) {
        for v in [p[0], p[1], p[2], *r] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    write_atomic(path, &bytes)
}

/// Per-point labels of a scan: semantic class (raw id) in the low 16 bits of each u32,
/// instance id in the high 16 bits.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PointLabels {
    /// (N,) raw semantic class ids.
    pub semantic: Vec<u16>,
    /// (N,) instance ids (0 = no instance).
    pub instance: Vec<u16>,
}

impl PointLabels {
    /// Number of labelled points.
    pub fn len(&self) -> usize {
        self.semantic.len()
    }

    /// Whether there is no label.
    pub fn is_empty(&self) -> bool {
        self.semantic.is_empty()
    }

    /// The labels with the points at `dropped` (sorted indices, as in
    /// [`Scan::dropped_non_finite`]) removed, so they align with the finite points of a scan.
    pub fn without(&self, dropped: &[usize]) -> PointLabels {
        if dropped.is_empty() {
            return self.clone();
        }
        let mut out = PointLabels::default();
        let mut d = dropped.iter().peekable();
        for i in 0..self.len() {
            if d.peek() == Some(&&i) {
                d.next();
                continue;
            }
            out.semantic.push(self.semantic[i]);
            out.instance.push(self.instance[i]);
        }
        out
    }
}

/// Reads a point-label file (u32 per point). Errors on a size that is not a multiple of 4.
pub fn read_point_labels(path: impl AsRef<Path>) -> Result<PointLabels> {
    let path = path.as_ref();
    let bytes = read_all(path, "point labels")?;
    expect_multiple(path, "a point-label file", &bytes, 4, "one u32 per point")?;
    let mut labels = PointLabels {
        semantic: Vec::with_capacity(bytes.len() / 4),
        instance: Vec::with_capacity(bytes.len() / 4),
    };
    for rec in bytes.chunks_exact(4) {
        let v = u32::from_le_bytes(rec.try_into().unwrap());
        labels.semantic.push((v & 0xFFFF) as u16);
        labels.instance.push((v >> 16) as u16);
    }
    Ok(labels)
}

/// Writes a point-label file atomically.
pub fn write_point_labels(path: impl AsRef<Path>, labels: &PointLabels) -> Result<()> {
    let path = path.as_ref();
    if labels.semantic.len() != labels.instance.len() {
        return Err(DataError::invalid(
            path,
            format!(
                "{} semantic labels but {} instance ids",
                labels.semantic.len(),
                labels.instance.len()
            ),
        ));
    }
    let mut bytes = Vec::with_capacity(labels.len() * 4);
    for (&s, &i) in labels.semantic.iter().zip(&labels.instance) {
        bytes.extend_from_slice(&((s as u32) | ((i as u32) << 16)).to_le_bytes());
    }
    write_atomic(path, &bytes)
}

/// Reads a scan and its labels together, checks that they have the same number of points,
/// and drops the labels of non-finite points so both stay aligned.
pub fn read_labelled_scan(
    scan_path: impl AsRef<Path>,
    label_path: impl AsRef<Path>,
) -> Result<(Scan, PointLabels)> {
    let scan = read_scan(scan_path.as_ref())?;
    let labels = read_point_labels(label_path.as_ref())?;
    let in_file = scan.len() + scan.dropped_non_finite.len();
    if labels.len() != in_file {
        return Err(DataError::invalid(
            label_path.as_ref(),
            format!(
                "{} labels for a scan of {} points ({})",
                labels.len(),
                in_file,
                scan_path.as_ref().display()
            ),
        ));
    }
    let labels = labels.without(&scan.dropped_non_finite);
    Ok((scan, labels))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scan_round_trip_and_nan_drop() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("000000.bin");
        let pts = [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [-1.5, 0.0, 2.25]];
        write_scan(&p, &pts, &[0.1, 0.2, 0.3]).unwrap();
        let s = read_scan(&p).unwrap();
        assert_eq!(s.points, pts);
        assert_eq!(s.remission, vec![0.1, 0.2, 0.3]);

        // Patch a NaN into point 1 by hand: the reader drops it and says which.
        let mut bytes = std::fs::read(&p).unwrap();
        bytes[16..20].copy_from_slice(&f32::NAN.to_le_bytes());
        std::fs::write(&p, &bytes).unwrap();
        let s = read_scan(&p).unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!(s.dropped_non_finite, vec![1]);
        assert_eq!(s.points[1], [-1.5, 0.0, 2.25]);
    }

    #[test]
    fn labels_round_trip_and_alignment() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("000000.label");
        let l = PointLabels {
            semantic: vec![40, 10, 252, 0],
            instance: vec![0, 7, 65535, 1],
        };
        write_point_labels(&p, &l).unwrap();
        assert_eq!(read_point_labels(&p).unwrap(), l);
        let w = l.without(&[1, 3]);
        assert_eq!(w.semantic, vec![40, 252]);
        assert_eq!(w.instance, vec![0, 65535]);
    }
}
