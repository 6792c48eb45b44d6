//! Synthetic SemanticKITTI: procedural streets, a simulated Velodyne HDL-64E, and completion
//! ground truth made the way SemanticKITTI's voxelizer makes it.
//!
//! [`generate`] writes `OUT/sequences/XX/` with `velodyne/`, `labels/`, `voxels/` (`.bin`,
//! `.label`, `.invalid`, `.occluded` for every 5th frame), `poses.txt` (camera frame),
//! `calib.txt` (with `Tr`), `times.txt`, and `OUT/lode-dataset.toml` with the last sequence
//! as the validation split. The same seed and configuration give the same bytes: every
//! random draw comes from a ChaCha stream seeded from (seed, sequence, frame, beam), and no
//! output depends on thread scheduling or hash-map order.
//!
//! ```no_run
//! use lode_data::synth::{SequenceSim, SynthConfig};
//!
//! let cfg = SynthConfig { frames: 10, ..SynthConfig::default() };
//! let sim = SequenceSim::new(&cfg, 0);
//! let scan = sim.scan(0);
//! println!("{} points from {} rays", scan.points.len(), scan.rays);
//! ```

mod classes;
mod config;
mod render;
mod sensor;
mod truth;
mod world;

#[cfg(test)]
mod tests;

use std::path::Path;

use lode_geom::{Bvh, Transform, VoxelGrid};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

pub use classes::{base_remission, class, is_moving, moving_class};
pub use config::{
    EgoConfig, InvalidMode, Range, SensorConfig, SynthConfig, TruthConfig, WorldConfig, hdl64e_elevations,
};
pub use render::{Picture, birds_eye, class_colour};
pub use sensor::{EGO_BODY, SimScan, simulate_scan};
pub use truth::{FrameTruth, VoxelBits, WindowScan, frame_truth, line_of_sight};
pub use world::{Crown, Material, Mover, Route, RoutePoint, World};

use crate::error::{DataError, Result};
use crate::index::{DatasetConfig, Splits};
use crate::labelmap::DatasetKind;
use crate::poses::{Calib, camera_pose_from_lidar, write_calib, write_poses, write_times};
use crate::scan::{PointLabels, write_point_labels, write_scan};
use crate::voxels::{voxel_path, write_voxel_bits, write_voxel_labels};

/// Seconds between scans (the HDL-64E spins at 10 Hz).
pub const SCAN_PERIOD: f64 = 0.1;

/// Metres of route before the first pose (so the first scans see a street behind them).
const LEAD_IN: f64 = 90.0;
/// Metres of route after the last pose.
const LEAD_OUT: f64 = 110.0;

impl SynthConfig {
    /// Reads a TOML configuration file.
    pub fn load(path: impl AsRef<Path>) -> Result<SynthConfig> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| DataError::Io {
            path: path.to_path_buf(),
            source: e,
        })?;
        SynthConfig::from_toml(&text).map_err(|e| DataError::Config {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
    }
}

/// The ego vehicle's drive along the route: speed `mean + amp cos(2 pi t / period + phase)`.
#[derive(Debug, Clone, Copy)]
struct Ego {
    s0: f64,
    mean: f64,
    amp: f64,
    period: f64,
    phase: f64,
    lateral: f64,
}

impl Ego {
    fn s_at(&self, t: f64) -> f64 {
        let w = std::f64::consts::TAU / self.period;
        self.s0 + self.mean * t + self.amp / w * ((w * t + self.phase).sin() - self.phase.sin())
    }
}

/// One simulated sequence: its world, the ego drive and the sensor. Scans and ground truth
/// are computed on demand, so tests and benchmarks can take single frames.
#[derive(Debug)]
pub struct SequenceSim {
    cfg: SynthConfig,
    seed: u64,
    world: World,
    ego: Ego,
    /// Sensor tilt against the car: (pitch, roll), radians.
    tilt: (f64, f64),
}

impl SequenceSim {
    /// Builds sequence number `index` of the configuration (its world depends on
    /// `cfg.seed`, `index` and `cfg.frames`).
    pub fn new(cfg: &SynthConfig, index: usize) -> SequenceSim {
        let seed = sensor::mix(cfg.seed ^ sensor::mix(index as u64 + 0x5EED));
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let e = &cfg.ego;
        let mean = world::uniform(&mut rng, e.mean_speed) as f64;
        let amp = (e.speed_variation as f64).min(mean - 1.0).max(0.0);
        let travel = cfg.frames as f64 * SCAN_PERIOD * (mean + amp);
        let world = World::generate(&cfg.world, LEAD_IN + travel + LEAD_OUT, &mut rng);
        let ego = Ego {
            s0: LEAD_IN,
            mean,
            amp,
            period: rng.random_range(15.0..40.0),
            phase: rng.random_range(0.0..std::f64::consts::TAU),
            // The inner lane of the right-hand carriageway.
            lateral: -0.5 * world.lane_width,
        };
        let max_tilt = (cfg.sensor.mount_tilt_deg as f64).to_radians();
        let tilt = if max_tilt > 0.0 {
            (
                rng.random_range(-max_tilt..max_tilt),
                rng.random_range(-max_tilt..max_tilt),
            )
        } else {
            (0.0, 0.0)
        };
        SequenceSim {
            cfg: cfg.clone(),
            seed,
            world,
            ego,
            tilt,
        }
    }

    /// The generated world.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The configuration.
    pub fn config(&self) -> &SynthConfig {
        &self.cfg
    }

    /// Sensor-to-world pose of scan `frame`: on the ego lane, `mount_height` above the road,
    /// heading along the road and pitched with its grade.
    pub fn lidar_pose(&self, frame: usize) -> Transform {
        let s = self.ego.s_at(frame as f64 * SCAN_PERIOD);
        let p = self.world.route.at(s);
        let pos = self.world.route.point(
            s,
            self.ego.lateral,
            self.cfg.sensor.mount_height as f64 + self.world.crown.dz(self.ego.lateral),
        );
        let (sy, cy) = p.heading.sin_cos();
        // R = Rz(heading) * Ry(-atan(grade)): the x axis climbs with the road.
        let a = p.grade.atan();
        let (sb, cb) = (-a).sin_cos();
        let car = Transform {
            m: [
                [cy * cb, -sy, cy * sb, pos[0] as f64],
                [sy * cb, cy, sy * sb, pos[1] as f64],
                [-sb, 0.0, cb, pos[2] as f64],
            ],
        };
        // Mount tilt plus the body's per-scan pitch and roll, about the sensor's origin.
        let mut rng = ChaCha8Rng::seed_from_u64(sensor::mix(self.seed ^ 0xB0D1 ^ sensor::mix(frame as u64)));
        let jitter = (self.cfg.sensor.body_jitter_deg as f64).to_radians();
        let pitch = self.tilt.0 + jitter * sensor::gauss(&mut rng) as f64;
        let roll = self.tilt.1 + jitter * sensor::gauss(&mut rng) as f64;
        car * tilt(pitch, roll)
    }

    /// Simulates scan `frame` (at time `frame * 0.1` s).
    pub fn scan(&self, frame: usize) -> SimScan {
        let dynamic = Bvh::new(self.world.movers_at(frame as f64 * SCAN_PERIOD));
        simulate_scan(
            &self.world,
            &dynamic,
            &self.lidar_pose(frame),
            &self.cfg.sensor,
            sensor::mix(self.seed ^ sensor::mix(frame as u64 + 1)),
        )
    }

    /// The frames whose scans the ground truth of `frame` accumulates.
    pub fn window(&self, frame: usize) -> std::ops::RangeInclusive<usize> {
        let t = &self.cfg.truth;
        frame.saturating_sub(t.window_past)..=(frame + t.window_future).min(self.cfg.frames.max(1) - 1)
    }

    /// Ground truth of `frame` from already simulated scans (`scans(i)` for every `i` of
    /// [`SequenceSim::window`]).
    pub fn truth<'a>(&self, frame: usize, scans: impl Fn(usize) -> &'a SimScan) -> FrameTruth {
        let poses: Vec<(usize, Transform)> = self.window(frame).map(|i| (i, self.lidar_pose(i))).collect();
        let window: Vec<WindowScan<'_>> = poses
            .iter()
            .map(|(i, pose)| WindowScan {
                offset: *i as isize - frame as isize,
                pose,
                scan: scans(*i),
            })
            .collect();
        frame_truth(&window, &self.cfg.truth)
    }
}

/// Rotation by `pitch` about y, then `roll` about x (small angles of the sensor mount).
fn tilt(pitch: f64, roll: f64) -> Transform {
    let (sp, cp) = pitch.sin_cos();
    let (sr, cr) = roll.sin_cos();
    // Ry(pitch) * Rx(roll)
    Transform {
        m: [
            [cp, sp * sr, sp * cr, 0.0],
            [0.0, cr, -sr, 0.0],
            [-sp, cp * sr, cp * cr, 0.0],
        ],
    }
}

/// Statistics of one generated frame with ground truth (the realism figures).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FrameStats {
    /// Sequence index.
    pub sequence: usize,
    /// Frame index.
    pub frame: usize,
    /// Points in the scan.
    pub points: usize,
    /// Points inside the completion grid.
    pub points_in_grid: usize,
    /// Occupied voxels of `.bin`.
    pub input_voxels: usize,
    /// Non-empty voxels of `.label`.
    pub label_voxels: usize,
    /// Fraction of the grid marked `.invalid`.
    pub invalid_fraction: f64,
    /// Fraction of the grid marked `.occluded`.
    pub occluded_fraction: f64,
}

impl FrameStats {
    /// The figures of a frame from its scan and ground truth.
    pub fn of(sequence: usize, frame: usize, scan: &SimScan, truth: &FrameTruth) -> FrameStats {
        let grid = VoxelGrid::SEMANTIC_KITTI;
        let n = grid.len() as f64;
        FrameStats {
            sequence,
            frame,
            points: scan.points.len(),
            points_in_grid: scan
                .points
                .iter()
                .filter(|p| grid.voxel_of(**p).is_some())
                .count(),
            input_voxels: truth.input.iter().filter(|&&b| b).count(),
            label_voxels: truth.labels.iter().filter(|&&l| l != 0).count(),
            invalid_fraction: truth.invalid.iter().filter(|&&b| b).count() as f64 / n,
            occluded_fraction: truth.occluded.iter().filter(|&&b| b).count() as f64 / n,
        }
    }
}

/// What [`generate`] wrote.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct SynthSummary {
    /// Sequence directory names.
    pub sequences: Vec<String>,
    /// The style of each sequence (empty: no styles).
    pub styles: Vec<String>,
    /// Scans written.
    pub scans: usize,
    /// Points written, all scans together.
    pub points: usize,
    /// Frames with voxel ground truth.
    pub voxel_frames: Vec<FrameStats>,
}

/// Progress of [`generate`]: called after each scan is written.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Sequence index.
    pub sequence: usize,
    /// Frame just written.
    pub frame: usize,
    /// Scans written so far, all sequences together.
    pub done: usize,
    /// Scans to write in all.
    pub total: usize,
}

/// Sequence directory name of index `i` (`00`, `01`, ...).
pub fn sequence_name(i: usize) -> String {
    format!("{i:02}")
}

/// Writes the whole dataset under `out`.
pub fn generate(
    cfg: &SynthConfig,
    out: impl AsRef<Path>,
    progress: &mut dyn FnMut(Progress),
) -> Result<SynthSummary> {
    let out = out.as_ref();
    let mut summary = SynthSummary::default();
    let total = cfg.sequences * cfg.frames;
    for seq in 0..cfg.sequences {
        let name = sequence_name(seq);
        let dir = out.join("sequences").join(&name);
        let (seq_cfg, style) = cfg.for_sequence(seq);
        let sim = SequenceSim::new(&seq_cfg, seq);
        summary.styles.push(style.unwrap_or_default());
        write_sequence(&sim, seq, &dir, &mut summary, &mut |frame, done_in_seq| {
            progress(Progress {
                sequence: seq,
                frame,
                done: seq * cfg.frames + done_in_seq,
                total,
            })
        })?;
        summary.sequences.push(name);
    }
    let names = summary.sequences.clone();
    let (train, valid) = match names.split_last() {
        Some((last, rest)) if !rest.is_empty() => (rest.to_vec(), vec![last.clone()]),
        // A single sequence serves as both, so training and validation both find data.
        Some((last, _)) => (vec![last.clone()], vec![last.clone()]),
        None => (vec![], vec![]),
    };
    DatasetConfig {
        kind: DatasetKind::SemanticKitti,
        splits: Splits {
            train,
            valid,
            test: vec![],
        },
    }
    .write(out)?;
    Ok(summary)
}

/// Writes one sequence: scans are simulated as the ground truth windows need them (in
/// parallel, a batch at a time) and dropped once no later window needs them.
fn write_sequence(
    sim: &SequenceSim,
    seq: usize,
    dir: &Path,
    summary: &mut SynthSummary,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<()> {
    let cfg = &sim.cfg;
    let n = cfg.frames;
    let every = cfg.truth.every.max(1);
    let mut cache: std::collections::BTreeMap<usize, SimScan> = std::collections::BTreeMap::new();
    let ensure = |cache: &mut std::collections::BTreeMap<usize, SimScan>,
                  frames: std::ops::RangeInclusive<usize>| {
        let missing: Vec<usize> = frames.filter(|f| !cache.contains_key(f)).collect();
        let made: Vec<(usize, SimScan)> = missing.par_iter().map(|&f| (f, sim.scan(f))).collect();
        cache.extend(made);
    };
    for f in 0..n {
        if f % every == 0 {
            let w = sim.window(f);
            ensure(&mut cache, w.clone());
            let truth = sim.truth(f, |i| &cache[&i]);
            write_voxel_bits(voxel_path(dir, f as u32, "bin"), &truth.input)?;
            write_voxel_labels(voxel_path(dir, f as u32, "label"), &truth.labels)?;
            write_voxel_bits(voxel_path(dir, f as u32, "invalid"), &truth.invalid)?;
            write_voxel_bits(voxel_path(dir, f as u32, "occluded"), &truth.occluded)?;
            summary
                .voxel_frames
                .push(FrameStats::of(seq, f, &cache[&f], &truth));
        }
        if cfg.write_scans {
            ensure(&mut cache, f..=f);
            let scan = &cache[&f];
            write_scan(
                dir.join("velodyne").join(format!("{f:06}.bin")),
                &scan.points,
                &scan.remission,
            )?;
            write_point_labels(
                dir.join("labels").join(format!("{f:06}.label")),
                &PointLabels {
                    semantic: scan.semantic.clone(),
                    instance: scan.instance.clone(),
                },
            )?;
        }
        // Without scans written, a scan no window needed is never simulated.
        if let Some(scan) = cache.get(&f) {
            summary.scans += 1;
            summary.points += scan.points.len();
        }
        // Drop scans that no later window reaches.
        let next_gt = (f / every + 1) * every;
        let keep_from = next_gt.saturating_sub(cfg.truth.window_past).min(f + 1);
        cache.retain(|&i, _| i >= keep_from);
        progress(f, f + 1);
    }
    // Poses relative to the first scan, in the camera frame, as KITTI's poses.txt.
    let tr = Calib::nominal_tr();
    let first_inv = sim.lidar_pose(0).inverse();
    let poses: Vec<Transform> = (0..n)
        .map(|f| camera_pose_from_lidar(&(first_inv * sim.lidar_pose(f)), &tr))
        .collect();
    write_poses(dir.join("poses.txt"), &poses)?;
    write_calib(dir.join("calib.txt"), &Calib::with_tr(tr))?;
    let times: Vec<f64> = (0..n).map(|f| f as f64 * SCAN_PERIOD).collect();
    write_times(dir.join("times.txt"), &times)?;
    Ok(())
}
