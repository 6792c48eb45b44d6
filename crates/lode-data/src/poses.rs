//! `poses.txt`, `calib.txt` and `times.txt`, and the lidar-frame pose chain.

use std::fmt::Write as _;
use std::path::Path;

use lode_geom::Transform;

use crate::error::{DataError, Result};
use crate::fsutil::{read_text, write_atomic};

/// Parses one row of 12 numbers (a 3x4 row-major matrix) as `T`, straight from the text
/// (an f32 row is rounded once, like a C++ reader that parses floats).
fn parse_row<T: std::str::FromStr + Copy + Default>(
    path: &Path,
    line_no: usize,
    text: &str,
    is_finite: fn(T) -> bool,
) -> Result<[T; 12]> {
    let mut v = [T::default(); 12];
    let mut n = 0;
    for tok in text.split_whitespace() {
        if n == 12 {
            return Err(DataError::Parse {
                path: path.to_path_buf(),
                line: line_no,
                message: format!(
                    "expected 12 numbers (a 3x4 row-major matrix), found more: {:?}",
                    text.trim()
                ),
            });
        }
        let x: T = tok.parse().map_err(|_| DataError::Parse {
            path: path.to_path_buf(),
            line: line_no,
            message: format!("expected a number, found {tok:?}"),
        })?;
        if !is_finite(x) {
            return Err(DataError::Parse {
                path: path.to_path_buf(),
                line: line_no,
                message: format!("matrix entry {} is not finite ({tok})", n + 1),
            });
        }
        v[n] = x;
        n += 1;
    }
    if n != 12 {
        return Err(DataError::Parse {
            path: path.to_path_buf(),
            line: line_no,
            message: format!("expected 12 numbers (a 3x4 row-major matrix), found {n}"),
        });
    }
    Ok(v)
}

fn format_12(out: &mut String, t: &Transform) {
    let v = t.to_row_major();
    for (i, x) in v.iter().enumerate() {
        if i > 0 {
            out.push(' ');
        }
        // Scientific notation like KITTI's own files, with the shortest digits that read back
        // to the same f64, so write -> read is exact.
        let _ = write!(out, "{x:e}");
    }
}

/// Reads `poses.txt`: one 3x4 row-major camera-frame pose per scan. Blank lines are errors
/// (they would shift every later pose onto the wrong scan), except trailing ones.
pub fn read_poses(path: impl AsRef<Path>) -> Result<Vec<Transform>> {
    let rows = read_pose_rows::<f64>(path.as_ref(), f64::is_finite)?;
    Ok(rows.into_iter().map(Transform::from_row_major).collect())
}

/// `poses.txt` as rows of 12 `T`, parsed straight from the text (the voxelizer reads f32
/// rows, as the original tool does, so that no f64 rounding step comes between).
pub(crate) fn read_pose_rows<T: std::str::FromStr + Copy + Default>(
    path: &Path,
    is_finite: fn(T) -> bool,
) -> Result<Vec<[T; 12]>> {
    parse_pose_rows(path, &read_text(path, "poses")?, is_finite)
}

/// The text of a `poses.txt` as rows of 12 `T`; `path` names it in errors.
pub(crate) fn parse_pose_rows<T: std::str::FromStr + Copy + Default>(
    path: &Path,
    text: &str,
    is_finite: fn(T) -> bool,
) -> Result<Vec<[T; 12]>> {
    let body = text.trim_end();
    if body.is_empty() {
        return Err(DataError::invalid(path, "poses file is empty"));
    }
    body.lines()
        .enumerate()
        .map(|(i, line)| parse_row(path, i + 1, line, is_finite))
        .collect()
}

/// Writes `poses.txt` atomically ([`poses_text`]).
pub fn write_poses(path: impl AsRef<Path>, poses: &[Transform]) -> Result<()> {
    write_atomic(path.as_ref(), poses_text(poses).as_bytes())
}

/// The text [`write_poses`] writes: one pose per line, 12 numbers.
pub fn poses_text(poses: &[Transform]) -> String {
    let mut s = String::with_capacity(poses.len() * 200);
    for p in poses {
        format_12(&mut s, p);
        s.push('\n');
    }
    s
}

/// The calibration of a sequence: named 3x4 matrices (`P0`..`P3` camera projections, `Tr`
/// lidar-to-camera), in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct Calib {
    /// `(name, matrix)` in file order.
    pub entries: Vec<(String, Transform)>,
}

impl Calib {
    /// A calibration with a nominal KITTI-like stereo rig (P0..P3: focal length 720 px,
    /// principal point (620, 188), 0.54 m baseline) and the given lidar-to-camera `Tr`.
    /// Written by the synthetic generator; only `Tr` matters for the pose chain.
    pub fn with_tr(tr: Transform) -> Calib {
        let cam = |tx: f64| {
            Transform::from_row_major([720.0, 0.0, 620.0, tx, 0.0, 720.0, 188.0, 0.0, 0.0, 0.0, 1.0, 0.0])
        };
        Calib {
            entries: vec![
                ("P0".into(), cam(0.0)),
                ("P1".into(), cam(-0.54 * 720.0)),
                ("P2".into(), cam(0.06 * 720.0)),
                ("P3".into(), cam(-0.48 * 720.0)),
                ("Tr".into(), tr),
            ],
        }
    }

    /// The nominal lidar-to-camera transform: camera x = -lidar y, camera y = -lidar z,
    /// camera z = lidar x, with the camera 0.27 m ahead of and 0.08 m below the lidar.
    pub fn nominal_tr() -> Transform {
        Transform::from_row_major([
            0.0, -1.0, 0.0, 0.0, //
            0.0, 0.0, -1.0, -0.08, //
            1.0, 0.0, 0.0, -0.27,
        ])
    }

    /// The matrix called `name`, if present.
    pub fn get(&self, name: &str) -> Option<&Transform> {
        self.entries.iter().find(|(n, _)| n == name).map(|(_, t)| t)
    }
}

/// Reads `calib.txt` (`NAME: 12 numbers` per line) and checks that `Tr` is present and
/// invertible.
pub fn read_calib(path: impl AsRef<Path>) -> Result<Calib> {
    let path = path.as_ref();
    let entries = read_calib_rows::<f64>(path, f64::is_finite)?;
    let calib = Calib {
        entries: entries
            .into_iter()
            .map(|(n, v)| (n, Transform::from_row_major(v)))
            .collect(),
    };
    match calib.get("Tr") {
        None => Err(missing_tr(path)),
        Some(tr) if tr.try_inverse().is_none() => Err(DataError::invalid(path, "`Tr` is singular")),
        Some(_) => Ok(calib),
    }
}

/// The error of a `calib.txt` without a `Tr` line.
pub(crate) fn missing_tr(path: &Path) -> DataError {
    DataError::invalid(path, "no `Tr:` line (the lidar-to-camera transform)")
}

/// The `(name, 12 numbers)` lines of `calib.txt`, in file order, parsed as `T`.
pub(crate) fn read_calib_rows<T: std::str::FromStr + Copy + Default>(
    path: &Path,
    is_finite: fn(T) -> bool,
) -> Result<Vec<(String, [T; 12])>> {
    parse_calib_rows(path, &read_text(path, "calibration")?, is_finite)
}

/// The text of a `calib.txt` as `(name, 12 numbers)` lines; `path` names it in errors.
pub(crate) fn parse_calib_rows<T: std::str::FromStr + Copy + Default>(
    path: &Path,
    text: &str,
    is_finite: fn(T) -> bool,
) -> Result<Vec<(String, [T; 12])>> {
    let mut entries = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let Some((name, rest)) = line.split_once(':') else {
            return Err(DataError::Parse {
                path: path.to_path_buf(),
                line: i + 1,
                message: format!("expected `NAME: 12 numbers`, found {:?}", line.trim()),
            });
        };
        entries.push((name.trim().to_string(), parse_row(path, i + 1, rest, is_finite)?));
    }
    Ok(entries)
}

/// Writes `calib.txt` atomically ([`calib_text`]).
pub fn write_calib(path: impl AsRef<Path>, calib: &Calib) -> Result<()> {
    write_atomic(path.as_ref(), calib_text(calib).as_bytes())
}

/// The text [`write_calib`] writes: `NAME: 12 numbers` per matrix.
pub fn calib_text(calib: &Calib) -> String {
    let mut s = String::new();
    for (name, t) in &calib.entries {
        s.push_str(name);
        s.push_str(": ");
        format_12(&mut s, t);
        s.push('\n');
    }
    s
}

/// Reads `times.txt`: one timestamp in seconds per scan, non-decreasing.
pub fn read_times(path: impl AsRef<Path>) -> Result<Vec<f64>> {
    let path = path.as_ref();
    let text = read_text(path, "timestamps")?;
    let mut out: Vec<f64> = Vec::new();
    for (i, line) in text.trim_end().lines().enumerate() {
        let t: f64 = line.trim().parse().map_err(|_| DataError::Parse {
            path: path.to_path_buf(),
            line: i + 1,
            message: format!("expected a timestamp in seconds, found {:?}", line.trim()),
        })?;
        if !t.is_finite() || out.last().is_some_and(|&p| t < p) {
            return Err(DataError::Parse {
                path: path.to_path_buf(),
                line: i + 1,
                message: format!("timestamp {t} is not finite or goes backwards"),
            });
        }
        out.push(t);
    }
    Ok(out)
}

/// Writes `times.txt` atomically.
pub fn write_times(path: impl AsRef<Path>, times: &[f64]) -> Result<()> {
    let mut s = String::new();
    for t in times {
        let _ = writeln!(s, "{t:e}");
    }
    write_atomic(path.as_ref(), s.as_bytes())
}

/// The pose of each scan in the lidar frame of scan 0's camera world:
/// `lidar_pose = inv(Tr) * P * Tr`, where `P` is the camera pose of `poses.txt` and `Tr` the
/// lidar-to-camera calibration. Maps points of scan i's lidar frame into a common frame.
pub fn lidar_poses(camera_poses: &[Transform], tr: &Transform) -> Vec<Transform> {
    let tr_inv = tr.inverse();
    camera_poses.iter().map(|p| tr_inv * *p * *tr).collect()
}

/// The camera-frame pose that [`lidar_poses`] maps back to `lidar_pose`: `Tr * L * inv(Tr)`.
pub fn camera_pose_from_lidar(lidar_pose: &Transform, tr: &Transform) -> Transform {
    *tr * *lidar_pose * tr.inverse()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_calib_times_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let poses: Vec<_> = (0..5)
            .map(|i| Transform::from_yaw_translation(0.01 * i as f64, [0.3 * i as f64, -0.1, 1234.5]))
            .collect();
        let p = dir.path().join("poses.txt");
        write_poses(&p, &poses).unwrap();
        let back = read_poses(&p).unwrap();
        for (a, b) in poses.iter().zip(&back) {
            for (x, y) in a.to_row_major().iter().zip(b.to_row_major()) {
                assert!((x - y).abs() < 1e-9);
            }
        }
        let c = Calib::with_tr(Calib::nominal_tr());
        let p = dir.path().join("calib.txt");
        write_calib(&p, &c).unwrap();
        assert_eq!(read_calib(&p).unwrap(), c);
        let t = vec![0.0, 0.1036, 0.2073];
        let p = dir.path().join("times.txt");
        write_times(&p, &t).unwrap();
        assert_eq!(read_times(&p).unwrap(), t);
    }

    #[test]
    fn pose_chain_inverts() {
        let tr = Calib::nominal_tr();
        let l = Transform::from_yaw_translation(0.2, [5.0, 1.0, 0.1]);
        let back = lidar_poses(&[camera_pose_from_lidar(&l, &tr)], &tr)[0];
        for (x, y) in l.to_row_major().iter().zip(back.to_row_major()) {
            assert!((x - y).abs() < 1e-12);
        }
    }
}
