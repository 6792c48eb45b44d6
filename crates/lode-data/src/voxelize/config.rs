//! The voxelizer's configuration: the keys of the original tool's `.cfg` files, as TOML.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{DataError, Result};
use crate::fsutil::read_text;

/// Settings of `lode voxelize`, one field per key of the original tool's configuration
/// (`max scans` is `max_scans`, and so on). [`Default`] is the configuration SemanticKITTI's
/// released ground truth was made with (`semantic_kitti.cfg`); a key missing from a TOML file
/// takes that value. (The original's own fallbacks for a key missing from its `.cfg`, voxel
/// 0.5 m, range 2.5-25 m, 10 following scans, are [`VoxelizeConfig::original_fallbacks`].)
///
/// The original's parser lets a `past distance` key overwrite the number of following scans
/// (a bug); there is no such key here: set `past_scans`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VoxelizeConfig {
    /// `max scans`: read by the original and never used; kept so its files translate 1:1.
    pub max_scans: u32,
    /// `min range`: points nearer than this to their own sensor are dropped (metres).
    pub min_range: f32,
    /// `max range`: points farther than this from their own sensor are dropped (metres).
    pub max_range: f32,
    /// `prior scans`: earlier scans added to both the input and the target grid.
    pub prior_scans: u32,
    /// `past scans`: the scans AFTER the frame's own (the original calls them past) that are
    /// accumulated into the target grid, each also a viewpoint for `.invalid`.
    pub past_scans: u32,
    /// `min extent`: the grid's lower corner in the frame's lidar frame (metres).
    pub min_extent: [f32; 3],
    /// `max extent`: the grid's upper corner (metres).
    pub max_extent: [f32; 3],
    /// `voxel size`: the voxel edge (metres).
    pub voxel_size: f32,
    /// `join`: target class -> classes merged into it, consulted only by `ignore` (the voxels
    /// keep the raw ids). Keys are class ids written as TOML keys: `join = { 0 = [1] }`.
    pub join: BTreeMap<String, Vec<u32>>,
    /// `ignore`: classes (after `join`) whose points are not inserted at all.
    pub ignore: Vec<u32>,
    /// `stride num`: scans between written frames (at least one).
    pub stride_num: u32,
    /// `stride distance`: trajectory metres between written frames.
    pub stride_distance: f32,
    /// Drops the points of the recording car: -2 < x < 3 and |y| < 2 m in the sensor frame.
    /// The original always does (its `.cfg` parser has no key for it).
    pub hide_car: bool,
    /// The raw id given to every point of a scan that has no `labels/` file. The original's
    /// is 0 (unlabelled), which leaves such scans out of the ground truth. Not a key of the
    /// original: `lode voxelize --geometry-only` sets 40 (as `semantickitti-proxy` marks
    /// geometry), so that an unlabelled sequence of your own still gets an occupancy ground
    /// truth with its `.invalid` (voxels no viewpoint saw), for training with
    /// `[samples] partial_ground_truth`. Without labels nothing tells moving objects apart:
    /// their trails stay in the ground truth.
    #[serde(skip_serializing_if = "is_zero")]
    pub unlabelled_id: u16,
}

fn is_zero(v: &u16) -> bool {
    *v == 0
}

impl Default for VoxelizeConfig {
    fn default() -> Self {
        VoxelizeConfig {
            max_scans: 100,
            min_range: 2.5,
            max_range: 70.0,
            prior_scans: 0,
            past_scans: 70,
            min_extent: [0.0, -25.6, -2.0],
            max_extent: [51.2, 25.6, 4.4],
            voxel_size: 0.2,
            join: BTreeMap::from([("0".to_string(), vec![1])]),
            ignore: Vec::new(),
            stride_num: 5,
            stride_distance: 0.0,
            hide_car: true,
            unlabelled_id: 0,
        }
    }
}

/// The grid a configuration defines, computed in float32 as the original does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GridSpec {
    /// Voxels along x, y, z.
    pub size: [usize; 3],
    /// Voxel edge.
    pub resolution: f32,
    /// World position of the grid's corner (the extent, centred if the voxels overshoot it).
    pub offset: [f32; 3],
}

impl GridSpec {
    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.size[0] * self.size[1] * self.size[2]
    }
}

impl VoxelizeConfig {
    /// The SemanticPOSS preset (`configs/voxelize-semanticposs.toml`, `lode voxelize
    /// --dataset semantic-poss`): SemanticKITTI's settings (the same 256 x 256 x 32 grid of
    /// 0.2 m, 70 following scans, a frame every 5 scans, ranges 2.5-70 m), except:
    /// - `hide_car = false`: the Pandar40's lowest line (-15.4 degrees) from a roof mount
    ///   meets the ground 6 m or more away, so no beam returns from the recording car; the
    ///   box would only drop the pedestrians and riders who pass next to it, and a campus
    ///   has many.
    /// - `join = { 0 = [1, 18, 19, 20] }`: the ids some SemanticPOSS files carry as "unknown
    ///   / wrong label" are joined into unlabeled (SemanticKITTI joins its outlier, 1).
    /// - `ignore = []`, as SemanticKITTI's: every point is inserted under its raw id.
    ///   SemanticPOSS has no moving classes to drop (people and riders are labelled alike
    ///   whether they move or not, so moving ones leave tubes in the target, as
    ///   SemanticKITTI's moving classes do); trashcan (14), cone/stone (16) and the unknown
    ///   ids stay in so that the surfaces they hold are not scored as free space: the
    ///   learning map sends them to 0, so the metric ignores those voxels (255).
    pub fn semantic_poss() -> Self {
        VoxelizeConfig {
            join: BTreeMap::from([("0".to_string(), vec![1, 18, 19, 20])]),
            hide_car: false,
            ..VoxelizeConfig::default()
        }
    }

    /// The values the original uses for a key its `.cfg` file does not set (`Config` in its
    /// `voxelize_utils.h`). Not what SemanticKITTI used: see [`Default`].
    pub fn original_fallbacks() -> Self {
        VoxelizeConfig {
            max_scans: 100,
            min_range: 2.5,
            max_range: 25.0,
            prior_scans: 0,
            past_scans: 10,
            min_extent: [0.0, -20.0, -2.0],
            max_extent: [40.0, 20.0, 1.0],
            voxel_size: 0.5,
            join: BTreeMap::new(),
            ignore: Vec::new(),
            stride_num: 0,
            stride_distance: 0.0,
            hide_car: true,
            unlabelled_id: 0,
        }
    }

    /// Number of voxels of the grid (0 for an invalid configuration).
    pub fn grid_voxels(&self) -> usize {
        self.grid().map_or(0, |g| g.len())
    }

    /// Reads and validates a TOML configuration; missing keys take the SemanticKITTI values.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = read_text(path, "voxelizer configuration")?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and validates a TOML configuration; `path` names it in errors.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self> {
        let cfg: VoxelizeConfig = toml::from_str(text).map_err(|e| DataError::Config {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        cfg.validate().map_err(|message| DataError::Config {
            path: path.to_path_buf(),
            message,
        })?;
        Ok(cfg)
    }

    /// Checks the values: everything the original would reject, crash on or silently turn
    /// into garbage (a negative or zero voxel, an empty or inverted extent, a grid whose
    /// voxel count overflows its 32-bit indices or is not a whole number of bytes when
    /// packed, a non-numeric `join` key).
    pub fn validate(&self) -> std::result::Result<(), String> {
        if !(self.voxel_size.is_finite() && self.voxel_size > 0.0) {
            return Err(format!(
                "voxel_size must be a positive number of metres, got {}",
                self.voxel_size
            ));
        }
        if self.min_range.is_nan() || self.max_range.is_nan() || self.min_range < 0.0 {
            return Err(format!(
                "min_range and max_range must be numbers >= 0, got {} and {}",
                self.min_range, self.max_range
            ));
        }
        if !(self.stride_distance.is_finite() && self.stride_distance >= 0.0) {
            return Err(format!(
                "stride_distance must be >= 0 metres, got {}",
                self.stride_distance
            ));
        }
        for (name, v) in [("prior_scans", self.prior_scans), ("past_scans", self.past_scans)] {
            // The original keeps these in an int32; larger values wrap negative.
            if v > i32::MAX as u32 / 2 {
                return Err(format!("{name} = {v} is too large"));
            }
        }
        for key in self.join.keys() {
            if key.trim().parse::<u32>().is_err() {
                return Err(format!(
                    "join: key {key:?} is not a class id (a non-negative integer)"
                ));
            }
        }
        self.grid()?;
        Ok(())
    }

    /// The label each joined class maps to, as the original builds it: targets in ascending
    /// id, so a class listed under two targets goes to the larger one.
    pub(crate) fn join_map(&self) -> BTreeMap<u32, u32> {
        let mut targets: Vec<(u32, &Vec<u32>)> = self
            .join
            .iter()
            .filter_map(|(k, v)| Some((k.trim().parse().ok()?, v)))
            .collect();
        targets.sort_by_key(|(k, _)| *k);
        let mut map = BTreeMap::new();
        for (target, members) in targets {
            for &m in members {
                map.insert(m, target);
            }
        }
        map
    }

    /// The grid, sized and placed in float32 exactly as the original's `VoxelGrid::initialize`.
    pub(crate) fn grid(&self) -> std::result::Result<GridSpec, String> {
        let res = self.voxel_size;
        let mut size = [0usize; 3];
        let mut offset = [0.0f32; 3];
        for a in 0..3 {
            let (lo, hi) = (self.min_extent[a], self.max_extent[a]);
            if !(lo.is_finite() && hi.is_finite() && hi > lo) {
                return Err(format!(
                    "the extent along {} must be finite with max > min, got {lo} .. {hi}",
                    ["x", "y", "z"][a]
                ));
            }
            let n = ((hi - lo) / res).ceil();
            if !(1.0..=65536.0).contains(&n) {
                return Err(format!(
                    "the grid would have {n} voxels along {}: between 1 and 65536 are supported",
                    ["x", "y", "z"][a]
                ));
            }
            size[a] = n as usize;
            // float * float, float - float, then the original's double 0.5 and back to float.
            let overshoot = (n * res) - (hi - lo);
            offset[a] = (lo as f64 - 0.5 * overshoot as f64) as f32;
        }
        let len = size[0] * size[1] * size[2];
        if len > i32::MAX as usize {
            return Err(format!(
                "the grid {}x{}x{} has more voxels than the original's 32-bit indices hold",
                size[0], size[1], size[2]
            ));
        }
        if len % 8 != 0 {
            return Err(format!(
                "the grid {}x{}x{} has {len} voxels, not a multiple of 8: the original packs 8 \
                 voxels a byte and reads past its buffer otherwise",
                size[0], size[1], size[2]
            ));
        }
        Ok(GridSpec {
            size,
            resolution: res,
            offset,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_semantic_kittis_grid() {
        let g = VoxelizeConfig::default().grid().unwrap();
        assert_eq!(g.size, [256, 256, 32]);
        assert_eq!(g.offset, [0.0, -25.6, -2.0]);
        assert_eq!(VoxelizeConfig::default().join_map(), BTreeMap::from([(1, 0)]));
    }

    #[test]
    fn rejects_what_the_original_cannot_run() {
        let p = Path::new("test.toml");
        let bad = [
            "voxel_size = 0.0",
            "voxel_size = -0.2",
            "min_extent = [0.0, 0.0, 0.0]\nmax_extent = [0.0, 1.0, 1.0]",
            "max_extent = [51.2, 25.6]",
            "min_range = -1.0",
            "stride_distance = -1.0",
            "join = { car = [1] }",
            "voxel_size = 0.3", // 171 x 171 x 22 voxels: not a whole number of bytes
            "past_scans = 4000000000",
            "colour = 3",
        ];
        for text in bad {
            let e = VoxelizeConfig::from_toml_str(text, p);
            assert!(
                matches!(e, Err(DataError::Config { .. })),
                "{text:?} was accepted"
            );
        }
        let ok = VoxelizeConfig::from_toml_str("past_scans = 10\nignore = [0]", p).unwrap();
        assert_eq!((ok.past_scans, ok.ignore, ok.voxel_size), (10, vec![0], 0.2));
    }

    /// Asserts that the config file at `path` names every key (a key missing from it would
    /// silently take its default).
    fn assert_names_every_key(path: &Path) {
        let file: toml::Table = toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let all = toml::Table::try_from(VoxelizeConfig::default()).unwrap();
        let missing: Vec<&String> = all.keys().filter(|k| !file.contains_key(*k)).collect();
        assert!(
            missing.is_empty(),
            "keys missing from {}: {missing:?}",
            path.display()
        );
    }

    /// `configs/voxelize-semantickitti.toml` documents the defaults: it must parse to exactly
    /// them, and name every key.
    #[test]
    fn shipped_config_is_the_default() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/voxelize-semantickitti.toml");
        assert_eq!(VoxelizeConfig::load(&path).unwrap(), VoxelizeConfig::default());
        assert_names_every_key(&path);
    }

    /// `configs/voxelize-semanticposs.toml` is the SemanticPOSS preset, every key named.
    #[test]
    fn shipped_poss_config_is_the_preset() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/voxelize-semanticposs.toml");
        let cfg = VoxelizeConfig::load(&path).unwrap();
        assert_eq!(cfg, VoxelizeConfig::semantic_poss());
        assert!(!cfg.hide_car && cfg.ignore.is_empty());
        assert_eq!(cfg.grid().unwrap().size, [256, 256, 32]);
        assert_names_every_key(&path);
    }

    #[test]
    fn join_goes_to_the_largest_target() {
        let cfg = VoxelizeConfig {
            join: BTreeMap::from([("10".to_string(), vec![252, 1]), ("9".to_string(), vec![252])]),
            ..VoxelizeConfig::default()
        };
        assert_eq!(cfg.join_map(), BTreeMap::from([(1, 10), (252, 10)]));
    }
}
