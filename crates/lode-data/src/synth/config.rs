//! The generator's configuration: every parameter of a scene family, the sensor and the
//! ground truth, with defaults that give SemanticKITTI-like urban streets. Read from TOML
//! (`lode synth --config FILE`); missing keys take their defaults.

use serde::{Deserialize, Serialize};

use crate::labelmap::DatasetKind;
use crate::voxelize::VoxelizeConfig;

/// A closed interval `[min, max]` from which the generator draws uniformly.
pub type Range = [f32; 2];

/// Everything `lode synth` needs. `configs/synth.toml` lists every key with its default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SynthConfig {
    /// Master seed: the same seed and configuration give the same bytes.
    pub seed: u64,
    /// Number of sequences, named `00`, `01`, ...; the last one is the validation split.
    pub sequences: usize,
    /// Frames per sequence that may carry voxel ground truth (one scan every 0.1 s; the
    /// voxelizer writes every `truth.stride_num`-th). The sequence holds `truth.past_scans`
    /// more scans after them: the following scans the last frames' ground truth accumulates.
    pub frames: usize,
    /// Which dataset is simulated: `semantic-kitti` (an HDL-64E on a car in streets) or
    /// `semantic-poss` (a Pandar40 on a campus: [`SynthConfig::semantic_poss`]). It decides
    /// the raw label ids written, the files (SemanticPOSS adds `tag/`), `lode-dataset.toml`'s
    /// `kind`, and the defaults of every key a configuration file leaves out.
    pub dataset: DatasetKind,
    /// The procedural street scene.
    pub world: WorldConfig,
    /// The ego vehicle's motion.
    pub ego: EgoConfig,
    /// The simulated Velodyne HDL-64E.
    pub sensor: SensorConfig,
    /// Completion ground truth: the configuration of `lode voxelize` (the port of
    /// SemanticKITTI's voxelizer) that makes it from the simulated sequence; default
    /// SemanticKITTI's. Its grid must be SemanticKITTI's 256 x 256 x 32.
    pub truth: VoxelizeConfig,
    /// Whether the scans (`velodyne/`, `labels/`) are written; without them a dataset holds
    /// only what training and evaluation read (`voxels/`, poses, calibration): about a
    /// seventh of the bytes, for training sets of thousands of frames.
    pub write_scans: bool,
    /// Street styles: each sequence draws one (seeded, by `weight`) and takes its overrides
    /// of `world`, `ego` and `sensor` keys; none: every sequence uses the keys above.
    pub styles: Vec<Style>,
}

/// A street style (`[[styles]]`): a named set of overrides of `world`, `ego` and `sensor`
/// keys, e.g. an open country road (`world = { building_probability = 0.1 }`) or a lower
/// sensor mount (`sensor = { mount_height = 1.6 }`). Keys not named keep the base value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Style {
    /// Name, written into the summary of `lode synth`.
    pub name: String,
    /// Relative frequency among the styles (1).
    #[serde(default = "one")]
    pub weight: f32,
    /// Overrides of `[world]` keys.
    #[serde(default)]
    pub world: toml::Table,
    /// Overrides of `[ego]` keys.
    #[serde(default)]
    pub ego: toml::Table,
    /// Overrides of `[sensor]` keys.
    #[serde(default)]
    pub sensor: toml::Table,
}

fn one() -> f32 {
    1.0
}

/// `base` with the keys of `overrides` replaced; unknown or mistyped keys are errors.
fn overridden<T: Clone + Serialize + serde::de::DeserializeOwned>(
    base: &T,
    overrides: &toml::Table,
    section: &str,
    style: &str,
) -> Result<T, String> {
    if overrides.is_empty() {
        return Ok(base.clone());
    }
    let mut table = toml::Table::try_from(base).map_err(|e| e.to_string())?;
    for (k, v) in overrides {
        if !table.contains_key(k) {
            return Err(format!("style {style:?}: {section} has no key {k:?}"));
        }
        table.insert(k.clone(), v.clone());
    }
    toml::Value::Table(table)
        .try_into()
        .map_err(|e| format!("style {style:?}: {section}: {e}"))
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            sequences: 3,
            frames: 100,
            dataset: DatasetKind::SemanticKitti,
            world: WorldConfig::default(),
            ego: EgoConfig::default(),
            sensor: SensorConfig::default(),
            truth: VoxelizeConfig::default(),
            write_scans: true,
            styles: Vec::new(),
        }
    }
}

/// `base` with every key of `over` replaced, tables merged key by key.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

impl SynthConfig {
    /// The defaults of a dataset: [`SynthConfig::default`] or [`SynthConfig::semantic_poss`].
    pub fn for_dataset(kind: DatasetKind) -> SynthConfig {
        match kind {
            DatasetKind::SemanticKitti => SynthConfig::default(),
            DatasetKind::SemanticPoss => SynthConfig::semantic_poss(),
        }
    }

    /// Simulated SemanticPOSS: the Hesai Pandar40 (40 lines at their calibrated elevations
    /// and azimuth offsets, 1800 firings per revolution, 200 m) on a car roof, driving
    /// slowly through a campus: narrow roads with few cars, many pedestrians (some in
    /// groups), cyclists, parked bikes, trees and bushes, buildings behind them, fences,
    /// trash cans and cones; ground truth by the voxelizer with
    /// [`VoxelizeConfig::semantic_poss`]. `configs/synth-semanticposs.toml` lists every key.
    pub fn semantic_poss() -> SynthConfig {
        SynthConfig {
            dataset: DatasetKind::SemanticPoss,
            world: WorldConfig {
                lanes_per_direction: [1, 1],
                curve_probability: 0.5,
                curve_radius: [40.0, 200.0],
                max_grade: 0.03,
                intersection_spacing: [40.0, 120.0],
                cross_road_width: [5.0, 8.0],
                parking_probability: 0.6,
                curb_height: [0.08, 0.15],
                sidewalk_width: [2.5, 6.0],
                building_probability: 0.75,
                building_length: [15.0, 60.0],
                building_depth: [12.0, 30.0],
                building_height: [6.0, 24.0],
                building_gap: [2.0, 10.0],
                building_setback: [2.0, 8.0],
                fence_probability: 0.35,
                hedge_probability: 0.4,
                yard_shrub_probability: 0.5,
                tree_spacing: [4.0, 8.0],
                tree_probability: 0.95,
                pole_spacing: [20.0, 45.0],
                sign_probability: 0.25,
                parked_fill: 0.5,
                moving_vehicles_per_100m: 1.5,
                pedestrians_per_100m: 30.0,
                walking_fraction: 0.7,
                cyclists_per_100m: 2.0,
                two_wheelers_per_100m: 25.0,
                objects_per_100m: 0.5,
                trash_cans_per_100m: 2.0,
                cones_per_100m: 1.5,
                group_fraction: 0.3,
                ..WorldConfig::default()
            },
            ego: EgoConfig {
                mean_speed: [3.0, 6.0],
                speed_variation: 1.0,
            },
            sensor: SensorConfig {
                elevations_deg: pandar40_elevations(),
                azimuth_offsets_deg: pandar40_azimuth_offsets(),
                azimuth_steps: 1800,
                mount_height: 1.73,
                mount_pitch_deg: 0.0,
                max_range: 200.0,
                ..SensorConfig::default()
            },
            truth: VoxelizeConfig::semantic_poss(),
            ..SynthConfig::default()
        }
    }

    /// Parses a TOML configuration (missing keys take their defaults); every style's
    /// overrides are checked against the keys they replace.
    pub fn from_toml(text: &str) -> Result<Self, toml::de::Error> {
        Self::from_toml_for(text, None)
    }

    /// Parses a TOML configuration for `dataset` (`None`: the file's `dataset` key, default
    /// semantic-kitti): keys the file leaves out take that dataset's defaults
    /// ([`SynthConfig::for_dataset`]). A file whose `dataset` differs from `dataset` is an
    /// error.
    pub fn from_toml_for(text: &str, dataset: Option<DatasetKind>) -> Result<Self, toml::de::Error> {
        use serde::de::Error as _;
        let file: toml::Table = toml::from_str(text)?;
        let in_file: Option<DatasetKind> = match file.get("dataset") {
            Some(v) => Some(v.clone().try_into()?),
            None => None,
        };
        let kind = match (in_file, dataset) {
            (Some(f), Some(d)) if f != d => {
                return Err(toml::de::Error::custom(format!(
                    "the file says dataset = {f:?}, but {d:?} was asked for"
                )));
            }
            (f, d) => d.or(f).unwrap_or_default(),
        };
        let mut table =
            toml::Table::try_from(SynthConfig::for_dataset(kind)).map_err(toml::de::Error::custom)?;
        merge(&mut table, file);
        let cfg: Self = toml::Value::Table(table).try_into()?;
        cfg.check_truth()
            .map_err(<toml::de::Error as serde::de::Error>::custom)?;
        cfg.check_sensor()
            .map_err(<toml::de::Error as serde::de::Error>::custom)?;
        for i in 0..cfg.styles.len() {
            cfg.with_style(i)
                .map_err(<toml::de::Error as serde::de::Error>::custom)?;
        }
        let negative = cfg.styles.iter().any(|s| s.weight.is_nan() || s.weight < 0.0);
        let all_zero = cfg.styles.iter().all(|s| s.weight <= 0.0);
        if !cfg.styles.is_empty() && (negative || all_zero) {
            return Err(<toml::de::Error as serde::de::Error>::custom(
                "styles: weights must be non-negative and not all zero",
            ));
        }
        Ok(cfg)
    }

    /// Checks `[truth]`: a configuration the voxelizer accepts, on SemanticKITTI's grid (what
    /// the dataset readers and the models expect).
    pub fn check_truth(&self) -> Result<(), String> {
        self.truth.validate().map_err(|e| format!("truth: {e}"))?;
        let size = self.truth.grid()?.size;
        let want = lode_geom::VoxelGrid::SEMANTIC_KITTI.dims;
        if size != want {
            return Err(format!(
                "truth: the grid is {} x {} x {} voxels; synthetic ground truth must be on SemanticKITTI's {} x {} x {} (min_extent, max_extent, voxel_size)",
                size[0], size[1], size[2], want[0], want[1], want[2]
            ));
        }
        Ok(())
    }

    /// Checks `[sensor]` against the dataset: one azimuth offset per line (or none), and for
    /// SemanticPOSS the 40 x 1800 range image its `.tag` files hold.
    pub fn check_sensor(&self) -> Result<(), String> {
        let s = &self.sensor;
        if s.elevations_deg.is_empty() || s.azimuth_steps == 0 || s.azimuth_steps > u16::MAX as usize {
            return Err(format!(
                "sensor: {} elevations and {} azimuth steps: need at least one line and 1..=65535 firings",
                s.elevations_deg.len(),
                s.azimuth_steps
            ));
        }
        if !s.azimuth_offsets_deg.is_empty() && s.azimuth_offsets_deg.len() != s.elevations_deg.len() {
            return Err(format!(
                "sensor: {} azimuth offsets for {} lines (give one per line, or none)",
                s.azimuth_offsets_deg.len(),
                s.elevations_deg.len()
            ));
        }
        if self.dataset == DatasetKind::SemanticPoss
            && (s.elevations_deg.len() != crate::poss::POSS_ROWS
                || s.azimuth_steps != crate::poss::POSS_COLUMNS)
        {
            return Err(format!(
                "sensor: SemanticPOSS's tag files are a 40 x 1800 range image; this sensor has {} lines and {} firings",
                s.elevations_deg.len(),
                s.azimuth_steps
            ));
        }
        Ok(())
    }

    /// The configuration with style `i`'s overrides applied (and no styles).
    pub fn with_style(&self, i: usize) -> Result<SynthConfig, String> {
        let st = &self.styles[i];
        Ok(SynthConfig {
            world: overridden(&self.world, &st.world, "world", &st.name)?,
            ego: overridden(&self.ego, &st.ego, "ego", &st.name)?,
            sensor: overridden(&self.sensor, &st.sensor, "sensor", &st.name)?,
            styles: Vec::new(),
            ..self.clone()
        })
    }

    /// The style sequence `index` draws (seeded by `seed` and `index`, by weight), if the
    /// configuration has styles.
    pub fn style_of(&self, index: usize) -> Option<usize> {
        if self.styles.is_empty() {
            return None;
        }
        let total: f64 = self.styles.iter().map(|s| s.weight.max(0.0) as f64).sum();
        // A splitmix64 draw of (seed, index): independent of the world's own streams.
        let mut z = self.seed ^ (index as u64 + 0x57_7E5).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        let mut u = (z >> 11) as f64 / (1u64 << 53) as f64 * total;
        for (i, s) in self.styles.iter().enumerate() {
            u -= s.weight.max(0.0) as f64;
            if u < 0.0 {
                return Some(i);
            }
        }
        self.styles.iter().rposition(|s| s.weight > 0.0)
    }

    /// The configuration sequence `index` is made with: its style applied, if any, and the
    /// style's name.
    pub fn for_sequence(&self, index: usize) -> (SynthConfig, Option<String>) {
        match self.style_of(index) {
            None => (self.clone(), None),
            Some(i) => (
                // Checked when the configuration was read; a configuration built in code with
                // a bad style falls back to the base keys rather than failing mid-dataset.
                self.with_style(i).unwrap_or_else(|_| SynthConfig {
                    styles: Vec::new(),
                    ..self.clone()
                }),
                Some(self.styles[i].name.clone()),
            ),
        }
    }

    /// The configuration as TOML, every key written out.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("SynthConfig serialises to TOML")
    }
}

/// Road layout and what stands along it. Lengths in metres, probabilities in 0..1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorldConfig {
    /// Width of one lane.
    pub lane_width: f32,
    /// Lanes per direction (drawn per sequence, inclusive).
    pub lanes_per_direction: [u32; 2],
    /// Length of one road segment (straight or curve).
    pub segment_length: Range,
    /// Probability that a segment is a curve rather than a straight.
    pub curve_probability: f32,
    /// Curve radius.
    pub curve_radius: Range,
    /// Steepest longitudinal grade (rise over run) of the gentle slopes.
    pub max_grade: f32,
    /// Distance between intersections along the route.
    pub intersection_spacing: Range,
    /// Width of a crossing road.
    pub cross_road_width: Range,
    /// Probability that a stretch of a side has a parking strip.
    pub parking_probability: f32,
    /// Width of a parking strip.
    pub parking_width: f32,
    /// Cross-slope (camber) of the road from its centreline to the gutter.
    pub road_crown: f32,
    /// Height of the curb between road and sidewalk (SemanticKITTI streets: 10-20 cm).
    pub curb_height: Range,
    /// Sidewalk width.
    pub sidewalk_width: Range,
    /// Lateral extent of the modelled ground from the road centre (beyond: no returns).
    pub ground_extent: f32,
    /// Standard deviation of the terrain's height undulation beyond the sidewalk.
    pub terrain_roughness: f32,
    /// Probability that a stretch of a side is built up (else a park or an open field).
    pub building_probability: f32,
    /// Building length along the road.
    pub building_length: Range,
    /// Building depth.
    pub building_depth: Range,
    /// Building height.
    pub building_height: Range,
    /// Gap between neighbouring buildings.
    pub building_gap: Range,
    /// Setback of a building behind the sidewalk.
    pub building_setback: Range,
    /// Probability that a gap between buildings is closed by a fence or wall.
    pub fence_probability: f32,
    /// Probability that a built-up stretch has a hedge along the sidewalk.
    pub hedge_probability: f32,
    /// Probability that a building's front yard has shrubs (when its setback leaves room).
    pub yard_shrub_probability: f32,
    /// Spacing of street trees (where a stretch has them).
    pub tree_spacing: Range,
    /// Probability that a stretch has street trees.
    pub tree_probability: f32,
    /// Spacing of lamp poles.
    pub pole_spacing: Range,
    /// Probability that a pole carries a traffic sign.
    pub sign_probability: f32,
    /// Fraction of parking strip length taken by parked vehicles.
    pub parked_fill: f32,
    /// Moving vehicles per 100 m of route.
    pub moving_vehicles_per_100m: f32,
    /// Pedestrians per 100 m of sidewalk (both sides together).
    pub pedestrians_per_100m: f32,
    /// Fraction of pedestrians that walk (moving-person); the rest stand.
    pub walking_fraction: f32,
    /// Cyclists per 100 m of route.
    pub cyclists_per_100m: f32,
    /// Parked bicycles and motorcycles per 100 m of sidewalk.
    pub two_wheelers_per_100m: f32,
    /// Small street furniture (bins, boxes: other-object) per 100 m of sidewalk.
    pub objects_per_100m: f32,
    /// Trash cans per 100 m of sidewalk (SemanticPOSS's trashcan; other-object in
    /// SemanticKITTI). None by default.
    pub trash_cans_per_100m: f32,
    /// Traffic cones and stones per 100 m of road edge (SemanticPOSS's cone/stone;
    /// other-object in SemanticKITTI). None by default.
    pub cones_per_100m: f32,
    /// Fraction of the standing pedestrians that stand in groups of 2-4 (SemanticPOSS's
    /// "2+ person"; person in SemanticKITTI). None by default.
    pub group_fraction: f32,
}

impl Default for WorldConfig {
    fn default() -> Self {
        Self {
            lane_width: 3.0,
            lanes_per_direction: [1, 1],
            segment_length: [40.0, 120.0],
            curve_probability: 0.4,
            curve_radius: [120.0, 400.0],
            max_grade: 0.05,
            intersection_spacing: [70.0, 180.0],
            cross_road_width: [7.0, 11.0],
            parking_probability: 0.5,
            parking_width: 2.3,
            road_crown: 0.03,
            curb_height: [0.10, 0.20],
            sidewalk_width: [2.0, 4.5],
            ground_extent: 60.0,
            terrain_roughness: 0.25,
            building_probability: 0.8,
            building_length: [8.0, 30.0],
            building_depth: [8.0, 18.0],
            building_height: [8.0, 20.0],
            building_gap: [0.0, 3.0],
            building_setback: [0.0, 4.0],
            fence_probability: 0.2,
            hedge_probability: 0.15,
            yard_shrub_probability: 0.2,
            tree_spacing: [5.0, 9.0],
            tree_probability: 0.95,
            pole_spacing: [18.0, 40.0],
            sign_probability: 0.35,
            parked_fill: 0.3,
            moving_vehicles_per_100m: 2.0,
            pedestrians_per_100m: 3.0,
            walking_fraction: 0.4,
            cyclists_per_100m: 0.5,
            two_wheelers_per_100m: 1.5,
            objects_per_100m: 2.0,
            trash_cans_per_100m: 0.0,
            cones_per_100m: 0.0,
            group_fraction: 0.0,
        }
    }
}

/// The ego vehicle: drives the right-hand lane at a smoothly varying speed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EgoConfig {
    /// Mean speed of a sequence, m/s (drawn per sequence). The real frames of
    /// semantickitti-proxy drive 27-97 m (median 64 m) in the 70 scans after them.
    pub mean_speed: Range,
    /// Amplitude of the speed's slow oscillation, m/s.
    pub speed_variation: f32,
}

impl Default for EgoConfig {
    fn default() -> Self {
        Self {
            mean_speed: [6.0, 11.0],
            speed_variation: 2.0,
        }
    }
}

/// The Velodyne HDL-64E as mounted on the KITTI car.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorConfig {
    /// Beam elevations in degrees, top to bottom. Default: the HDL-64E's two blocks of 32
    /// lasers, +2.0 to -8.33 degrees in 1/3-degree steps and -8.83 to -24.9 degrees in about
    /// 1/2-degree steps (26.9 degrees vertical field of view).
    pub elevations_deg: Vec<f32>,
    /// Azimuth offset of each line, degrees, clockwise seen from above (the sense the head
    /// spins, as Hesai's calibration files give them): line k of firing j points
    /// `offset[k]` later in the sweep than the firing's nominal azimuth. Empty: none (the
    /// HDL-64E's lines are modelled as aligned).
    pub azimuth_offsets_deg: Vec<f32>,
    /// Firings per revolution (10 Hz; 0.167 degrees azimuth resolution).
    pub azimuth_steps: usize,
    /// Height of the sensor above the road under the car, metres. KITTI's nominal mount is
    /// 1.73 m; the default 1.87 is fitted, with `mount_pitch_deg`, to the bottom layers of
    /// the real `.invalid` masks (docs/RESULTS.md): the road 4 m ahead reads 1.83 m below the
    /// sensor (real: 1.79 m within 5 m), 1.70 m at 20 m, 1.52 m at 40 m.
    pub mount_height: f32,
    /// Pitch of the sensor against the car, degrees, positive nose down: on a level road the
    /// ground ahead reads higher the farther it is, as in the real SemanticKITTI inputs, whose
    /// lowest occupied voxel ahead of the car climbs about 2 layers (0.4 m) over 40 m
    /// (docs/RESULTS.md).
    pub mount_pitch_deg: f32,
    /// Largest further tilt (pitch and roll, drawn per sequence) of the sensor against the
    /// car, degrees: real mounts are not perfectly level.
    pub mount_tilt_deg: f32,
    /// Standard deviation of the car body's pitch and roll per scan, degrees (suspension).
    pub body_jitter_deg: f32,
    /// Whether the ego car's body blocks the beams that would hit it (see `EGO_BODY`).
    pub ego_body: bool,
    /// Shortest range returned, metres.
    pub min_range: f32,
    /// Longest range returned, metres.
    pub max_range: f32,
    /// Standard deviation of the range noise, metres.
    pub range_noise: f32,
    /// Probability that a return is lost regardless of range.
    pub dropout: f32,
    /// Extra dropout at `max_range` for a black (remission 0) surface; scales with
    /// `(range / max_range)^2 * (1 - remission)`.
    pub range_dropout: f32,
    /// Standard deviation of the remission noise.
    pub remission_noise: f32,
    /// Mean depth, metres, that a beam enters vegetation before it returns (exponentially
    /// distributed, at most three times the mean): foliage is not a closed surface, so real
    /// scans of trees and hedges fill a volume, and their accumulated ground truth with it.
    pub foliage_depth: f32,
    /// Standard deviation of the error of each written pose (`poses.txt`), metres per axis:
    /// real poses come from a SLAM registration and are a few centimetres off, which
    /// thickens the surfaces the voxelizer accumulates. The scans are simulated from the
    /// exact poses.
    pub pose_noise_m: f32,
    /// Standard deviation of the written poses' rotation error, degrees per axis.
    pub pose_noise_deg: f32,
}

/// The HDL-64E's nominal beam elevations, degrees, top to bottom.
pub fn hdl64e_elevations() -> Vec<f32> {
    let upper = (0..32).map(|i| 2.0 - i as f32 * (10.33 / 31.0));
    let lower = (0..32).map(|i| -8.83 - i as f32 * ((24.9 - 8.83) / 31.0));
    upper.chain(lower).collect()
}

/// The Hesai Pandar40's (SemanticPOSS's Pandora) line elevations, degrees, line 1 (top)
/// to 40, from Hesai's published calibration.
pub fn pandar40_elevations() -> Vec<f32> {
    vec![
        6.96, 5.976, 4.988, 3.996, 2.999, 2.001, 1.667, 1.333, 1.001, 0.667, 0.333, 0.0, -0.334, -0.667,
        -1.001, -1.334, -1.667, -2.001, -2.331, -2.667, -3.0, -3.327, -3.663, -3.996, -4.321, -4.657, -4.986,
        -5.311, -5.647, -5.974, -6.957, -7.934, -8.908, -9.871, -10.826, -11.772, -12.705, -13.63, -14.543,
        -15.444,
    ]
}

/// The Pandar40's azimuth offsets of lines 1 to 40, degrees (Hesai's calibration).
pub fn pandar40_azimuth_offsets() -> Vec<f32> {
    vec![
        0.005, 0.006, 0.006, 0.006, -2.479, -2.479, 2.491, -4.953, -2.479, 2.492, -4.953, -2.479, 2.492,
        -4.953, 0.007, 2.491, -4.953, 0.006, 4.961, -2.479, 0.006, 4.96, -2.478, 0.006, 4.958, -2.478, 2.488,
        4.956, -2.477, 2.487, 2.485, 2.483, 0.004, 0.004, 0.003, 0.003, -2.466, -2.463, -2.46, -2.457,
    ]
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            elevations_deg: hdl64e_elevations(),
            azimuth_offsets_deg: Vec::new(),
            azimuth_steps: 2160,
            mount_height: 1.87,
            mount_pitch_deg: 0.5,
            mount_tilt_deg: 0.5,
            body_jitter_deg: 0.1,
            ego_body: true,
            min_range: 0.9,
            max_range: 120.0,
            range_noise: 0.02,
            dropout: 0.01,
            range_dropout: 0.5,
            remission_noise: 0.03,
            foliage_depth: 0.4,
            pose_noise_m: 0.03,
            pose_noise_deg: 0.05,
        }
    }
}
