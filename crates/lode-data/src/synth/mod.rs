//! Synthetic SemanticKITTI and SemanticPOSS: procedural streets (or campus roads), a
//! simulated Velodyne HDL-64E (or Hesai Pandar40), and completion ground truth made by
//! SemanticKITTI's voxelizer (the port in [`crate::voxelize`]).
//!
//! `cfg.dataset` picks the dataset: the world's generator classes become that dataset's raw
//! ids ([`dataset_label`]), and a SemanticPOSS sequence also gets `tag/NNNNNN.tag`, the
//! range-image mask of each scan ([`crate::poss`]); [`SynthConfig::semantic_poss`] is the
//! campus and sensor preset. Everything else (poses, calibration, voxels) is the same code.
//!
//! [`generate`] writes each sequence as a SemanticKITTI (or SemanticPOSS) sequence,
//! `OUT/sequences/XX/` with `velodyne/`, `labels/` (and `tag/`), `poses.txt` (camera frame), `calib.txt` (with `Tr`: lidar pose =
//! `inv(Tr) * P * Tr`), `times.txt`, and `voxels/` (`.bin`, `.label`, `.invalid`,
//! `.occluded`) made from those scans by the voxelizer with `cfg.truth` (SemanticKITTI's
//! configuration: the frame's scan and the 70 following ones); `OUT/lode-dataset.toml` names
//! the last sequence the validation split. A sequence holds `frames + truth.past_scans` scans,
//! so that every frame below `frames` has its full window; the voxelizer takes the scans from
//! memory, so `write_scans = false` simulates them without writing them. Running
//! `lode voxelize` on a written sequence gives the same voxel files. The same seed and
//! configuration give the same bytes: every random draw comes from a ChaCha stream seeded
//! from (seed, sequence, frame, beam), and no output depends on thread scheduling or
//! hash-map order.
//!
//! ```no_run
//! use lode_data::synth::{SequenceSim, SynthConfig};
//!
//! let cfg = SynthConfig { frames: 10, ..SynthConfig::default() };
//! let sim = SequenceSim::new(&cfg, 0);
//! let scan = sim.scan(0);
//! println!("{} points from {} rays of {} scans", scan.points.len(), scan.rays, sim.scans());
//! ```

mod classes;
mod config;
mod render;
mod sensor;
mod world;

#[cfg(test)]
mod tests;

use std::path::Path;

use lode_geom::{Bvh, Transform, VoxelGrid};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

pub use classes::{base_remission, class, dataset_label, is_moving, moving_class, palette_id, poss};
pub use config::{
    EgoConfig, Range, SensorConfig, SynthConfig, WorldConfig, hdl64e_elevations, pandar40_azimuth_offsets,
    pandar40_elevations,
};
pub use render::{Picture, birds_eye, class_colour};
pub use sensor::{EGO_BODY, SimScan, simulate_scan};
pub use world::{Crown, Material, Mover, Route, RoutePoint, World};

use crate::error::{DataError, Result};
use crate::index::{DatasetConfig, Splits};
use crate::labelmap::DatasetKind;
use crate::poses::{Calib, calib_text, camera_pose_from_lidar, poses_text, write_times};
use crate::poss::{tag_of_pixels, write_tag};
use crate::scan::{PointLabels, write_point_labels, write_scan};
use crate::voxelize::{FrameVoxels, LabelledScan, ScanSource, SequencePoses, voxelize_frame_in_memory};
use crate::voxels::{voxel_path, write_voxel_bits, write_voxel_labels};
use crate::write_atomic;

/// Seconds between scans (the HDL-64E spins at 10 Hz).
pub const SCAN_PERIOD: f64 = 0.1;

/// Metres of route before the first pose (so the first scans see a street behind them).
const LEAD_IN: f64 = 90.0;
/// Metres of route after the last pose.
const LEAD_OUT: f64 = 110.0;

impl SynthConfig {
    /// Reads a TOML configuration file.
    pub fn load(path: impl AsRef<Path>) -> Result<SynthConfig> {
        Self::load_for(path, None)
    }

    /// Reads a TOML configuration file for `dataset` ([`SynthConfig::from_toml_for`]).
    pub fn load_for(path: impl AsRef<Path>, dataset: Option<DatasetKind>) -> Result<SynthConfig> {
        let path = path.as_ref();
        let text =
            std::fs::read_to_string(path).map_err(|e| DataError::io(path, "synth configuration", e))?;
        SynthConfig::from_toml_for(&text, dataset).map_err(|e| DataError::Config {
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
    /// `cfg.seed`, `index`, `cfg.frames` and `cfg.truth.past_scans`).
    pub fn new(cfg: &SynthConfig, index: usize) -> SequenceSim {
        let seed = sensor::mix(cfg.seed ^ sensor::mix(index as u64 + 0x5EED));
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let e = &cfg.ego;
        let mean = world::uniform(&mut rng, e.mean_speed) as f64;
        let amp = (e.speed_variation as f64).min(mean - 1.0).max(0.0);
        let travel = scans_of(cfg) as f64 * SCAN_PERIOD * (mean + amp);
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

    /// Scans of the sequence: `frames` plus the `truth.past_scans` that follow the last.
    pub fn scans(&self) -> usize {
        scans_of(&self.cfg)
    }

    /// The pose of scan `frame` as `poses.txt` records it: [`SequenceSim::lidar_pose`] with a
    /// registration error of `sensor.pose_noise_m` and `sensor.pose_noise_deg` (seeded per
    /// frame), as real poses from a SLAM system.
    pub fn recorded_pose(&self, frame: usize) -> Transform {
        let mut rng = ChaCha8Rng::seed_from_u64(sensor::mix(self.seed ^ 0x905E ^ sensor::mix(frame as u64)));
        let (sm, sd) = (
            self.cfg.sensor.pose_noise_m as f64,
            (self.cfg.sensor.pose_noise_deg as f64).to_radians(),
        );
        let mut g = || sensor::gauss(&mut rng) as f64;
        let t = [sm * g(), sm * g(), sm * g()];
        let (roll, pitch, yaw) = (sd * g(), sd * g(), sd * g());
        let err = Transform::from_yaw_translation(yaw, t) * tilt(pitch, roll);
        self.lidar_pose(frame) * err
    }

    /// `poses.txt` of the sequence: the recorded pose of every scan relative to the first
    /// scan's, in KITTI's camera frame (`Tr * L * inv(Tr)`, `Tr` of
    /// [`SequenceSim::calib_text`]).
    pub fn poses_text(&self) -> String {
        let tr = Calib::nominal_tr();
        let first_inv = self.recorded_pose(0).inverse();
        let poses: Vec<Transform> = (0..self.scans())
            .map(|f| camera_pose_from_lidar(&(first_inv * self.recorded_pose(f)), &tr))
            .collect();
        poses_text(&poses)
    }

    /// `calib.txt` of the sequence: a nominal stereo rig and the nominal `Tr`.
    pub fn calib_text(&self) -> String {
        calib_text(&Calib::with_tr(Calib::nominal_tr()))
    }

    /// The poses as the voxelizer reads them from [`SequenceSim::poses_text`] and
    /// [`SequenceSim::calib_text`] (float32, as from the written files).
    pub fn voxelizer_poses(&self) -> Result<SequencePoses> {
        SequencePoses::parse(
            Path::new("calib.txt"),
            &self.calib_text(),
            Path::new("poses.txt"),
            &self.poses_text(),
        )
    }

    /// The frames that get voxel ground truth: the voxelizer's choice among the first
    /// `frames` scans (every `truth.stride_num`-th, at least `truth.stride_distance` apart).
    pub fn truth_frames(&self, poses: &SequencePoses) -> Vec<usize> {
        let mut frames = poses.frames(self.scans(), &self.cfg.truth);
        frames.retain(|&t| t < self.cfg.frames);
        frames
    }

    /// The scans frame `t`'s ground truth reads: `t - truth.prior_scans ..= t +
    /// truth.past_scans`, within the sequence.
    pub fn window(&self, t: usize) -> std::ops::RangeInclusive<usize> {
        let tr = &self.cfg.truth;
        t.saturating_sub(tr.prior_scans as usize)..=(t + tr.past_scans as usize).min(self.scans().max(1) - 1)
    }

    /// Ground truth of frame `t` by the voxelizer, from simulated scans held in `scans` (every
    /// scan of [`SequenceSim::window`]); `None` when the voxelizer skips the frame (no
    /// labelled point in its following scans).
    pub fn truth(&self, poses: &SequencePoses, scans: &SimScans, t: usize) -> Result<Option<FrameVoxels>> {
        voxelize_frame_in_memory(poses, scans, &self.cfg.truth, t)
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
        let pitch = (self.cfg.sensor.mount_pitch_deg as f64).to_radians()
            + self.tilt.0
            + jitter * sensor::gauss(&mut rng) as f64;
        let roll = self.tilt.1 + jitter * sensor::gauss(&mut rng) as f64;
        car * tilt(pitch, roll)
    }

    /// Simulates scan `frame` (at time `frame * 0.1` s), labelled with the raw ids of
    /// `cfg.dataset`.
    pub fn scan(&self, frame: usize) -> SimScan {
        let dynamic = Bvh::new(self.world.movers_at(frame as f64 * SCAN_PERIOD));
        let mut scan = simulate_scan(
            &self.world,
            &dynamic,
            &self.lidar_pose(frame),
            &self.cfg.sensor,
            sensor::mix(self.seed ^ sensor::mix(frame as u64 + 1)),
        );
        let kind = self.cfg.dataset;
        for l in &mut scan.semantic {
            *l = dataset_label(kind, *l);
        }
        scan
    }
}

/// Scans of a sequence of `cfg`: `frames` and the `truth.past_scans` after them.
fn scans_of(cfg: &SynthConfig) -> usize {
    if cfg.frames == 0 {
        0
    } else {
        cfg.frames + cfg.truth.past_scans as usize
    }
}

/// Simulated scans held for the voxelizer: scan index -> points and raw labels.
#[derive(Debug, Clone, Default)]
pub struct SimScans {
    len: usize,
    held: std::collections::BTreeMap<usize, LabelledScan>,
}

impl SimScans {
    /// None held yet, of a sequence of `len` scans.
    pub fn new(len: usize) -> SimScans {
        SimScans {
            len,
            held: Default::default(),
        }
    }

    /// Holds scan `s` (its points and semantic labels).
    pub fn insert(&mut self, s: usize, scan: SimScan) {
        self.held.insert(
            s,
            LabelledScan {
                points: scan.points,
                labels: scan.semantic,
            },
        );
    }

    /// Whether scan `s` is held.
    pub fn contains(&self, s: usize) -> bool {
        self.held.contains_key(&s)
    }

    /// Drops the scans before `s`.
    pub fn drop_before(&mut self, s: usize) {
        self.held = self.held.split_off(&s);
    }
}

impl ScanSource for SimScans {
    fn len(&self) -> usize {
        self.len
    }

    fn scan(&self, s: usize) -> Option<&LabelledScan> {
        self.held.get(&s)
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
    /// The figures of a frame from its scan's points and its ground truth.
    pub fn of(sequence: usize, frame: usize, points: &[[f32; 3]], truth: &FrameVoxels) -> FrameStats {
        let grid = VoxelGrid::SEMANTIC_KITTI;
        let n = grid.len() as f64;
        FrameStats {
            sequence,
            frame,
            points: points.len(),
            points_in_grid: points.iter().filter(|p| grid.voxel_of(**p).is_some()).count(),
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
    /// Scans simulated (written unless `write_scans` is false).
    pub scans: usize,
    /// Points of those scans, all together.
    pub points: usize,
    /// Frames with voxel ground truth.
    pub voxel_frames: Vec<FrameStats>,
}

/// Progress of [`generate`]: called after each voxel frame is written.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Sequence index.
    pub sequence: usize,
    /// Frame just written.
    pub frame: usize,
    /// Voxel frames written so far, all sequences together.
    pub done: usize,
    /// Voxel frames to write in all (an upper bound when `truth.stride_distance` > 0).
    pub total: usize,
}

/// Sequence directory name of index `i` (`00`, `01`, ...).
pub fn sequence_name(i: usize) -> String {
    format!("{i:02}")
}

/// Voxel frames per sequence: `frames` in steps of `truth.stride_num` (fewer when
/// `truth.stride_distance` skips some).
fn max_truth_frames(cfg: &SynthConfig) -> usize {
    cfg.frames.div_ceil(cfg.truth.stride_num.max(1) as usize)
}

/// Writes the whole dataset under `out`.
pub fn generate(
    cfg: &SynthConfig,
    out: impl AsRef<Path>,
    progress: &mut dyn FnMut(Progress),
) -> Result<SynthSummary> {
    let out = out.as_ref();
    let config_error = |message: String| DataError::Config {
        path: "<synthetic data configuration>".into(),
        message,
    };
    cfg.check_truth().map_err(config_error)?;
    cfg.check_sensor().map_err(config_error)?;
    if cfg.frames == 0 {
        return Err(config_error("frames must be at least 1".into()));
    }
    let mut summary = SynthSummary::default();
    let total = cfg.sequences * max_truth_frames(cfg);
    for seq in 0..cfg.sequences {
        let name = sequence_name(seq);
        let dir = out.join("sequences").join(&name);
        let (seq_cfg, style) = cfg.for_sequence(seq);
        let sim = SequenceSim::new(&seq_cfg, seq);
        summary.styles.push(style.unwrap_or_default());
        let before = summary.voxel_frames.len();
        write_sequence(&sim, seq, &dir, &mut summary, &mut |frame, done_in_seq| {
            progress(Progress {
                sequence: seq,
                frame,
                done: before + done_in_seq,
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
        kind: cfg.dataset,
        splits: Splits {
            train,
            valid,
            test: vec![],
        },
    }
    .write(out)?;
    Ok(summary)
}

/// Writes one sequence: its poses and calibration, then the voxel frames a batch at a time
/// (as many as the rayon pool has threads, in parallel), each from the scans of its window,
/// simulated when first needed (in parallel), written if `write_scans`, and dropped once no
/// later window needs them.
fn write_sequence(
    sim: &SequenceSim,
    seq: usize,
    dir: &Path,
    summary: &mut SynthSummary,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<()> {
    let cfg = &sim.cfg;
    let n = sim.scans();
    // The files the voxelizer would read, and the poses exactly as it reads them.
    let (calib, poses_txt) = (sim.calib_text(), sim.poses_text());
    std::fs::create_dir_all(dir).map_err(|e| DataError::io(dir, "sequence directory", e))?;
    write_atomic(&dir.join("calib.txt"), calib.as_bytes())?;
    write_atomic(&dir.join("poses.txt"), poses_txt.as_bytes())?;
    let times: Vec<f64> = (0..n).map(|f| f as f64 * SCAN_PERIOD).collect();
    write_times(dir.join("times.txt"), &times)?;
    let poses = SequencePoses::parse(&dir.join("calib.txt"), &calib, &dir.join("poses.txt"), &poses_txt)?;

    let frames = sim.truth_frames(&poses);
    let mut scans = SimScans::new(n);
    // Scans below `next` are simulated (and written) or never needed.
    let mut next = 0usize;
    let simulate = |scans: &mut SimScans, wanted: Vec<usize>, summary: &mut SynthSummary| -> Result<()> {
        let made: Vec<(usize, SimScan)> = wanted
            .into_par_iter()
            .filter(|&f| !scans.contains(f))
            .map(|f| (f, sim.scan(f)))
            .collect();
        for (f, scan) in made {
            if cfg.write_scans {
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
                if cfg.dataset == DatasetKind::SemanticPoss {
                    write_tag(
                        dir.join("tag").join(format!("{f:06}.tag")),
                        &tag_of_pixels(&scan.pixels),
                    )?;
                }
            }
            summary.scans += 1;
            summary.points += scan.points.len();
            scans.insert(f, scan);
        }
        Ok(())
    };
    let batch = rayon::current_num_threads().max(1);
    let mut done = 0;
    for chunk in frames.chunks(batch) {
        let (first, last) = (chunk[0], chunk[chunk.len() - 1]);
        let lo = *sim.window(first).start();
        let hi = *sim.window(last).end();
        // With scans written, every scan up to the window's end is made in order; without,
        // only the windows' scans.
        let from = if cfg.write_scans { next } else { lo.max(next) };
        let wanted: Vec<usize> = chunk
            .iter()
            .flat_map(|&t| sim.window(t))
            .chain(from..=hi)
            .collect::<std::collections::BTreeSet<_>>()
            .into_iter()
            .collect();
        simulate(&mut scans, wanted, summary)?;
        next = next.max(hi + 1);
        let truths: Vec<Result<Option<FrameVoxels>>> =
            chunk.par_iter().map(|&t| sim.truth(&poses, &scans, t)).collect();
        for (&t, truth) in chunk.iter().zip(truths) {
            // The voxelizer skips a frame without labelled points after it (never for our
            // fully labelled scans): no files, as the original.
            if let Some(v) = truth? {
                write_voxel_bits(voxel_path(dir, t as u32, "bin"), &v.input)?;
                write_voxel_labels(voxel_path(dir, t as u32, "label"), &v.labels)?;
                write_voxel_bits(voxel_path(dir, t as u32, "invalid"), &v.invalid)?;
                write_voxel_bits(voxel_path(dir, t as u32, "occluded"), &v.occluded)?;
                let own = scans.scan(t).map_or(&[][..], |s| &s.points[..]);
                summary.voxel_frames.push(FrameStats::of(seq, t, own, &v));
            }
            done += 1;
            progress(t, done);
        }
        // Later windows start at or after the next frame's first scan.
        if let Some(&following) = frames.get(frames.partition_point(|&f| f <= last)) {
            scans.drop_before(*sim.window(following).start());
        }
    }
    if cfg.write_scans {
        // The scans after the last window (only when the voxelizer's windows leave some).
        for start in (next..n).step_by(batch * 4) {
            let wanted: Vec<usize> = (start..(start + batch * 4).min(n)).collect();
            simulate(&mut scans, wanted, summary)?;
            scans.drop_before(n);
        }
    }
    Ok(())
}
