//! The layout of the road's two sides: each side's stretches of built-up, park or open land
//! and its cross-section ([`Side`]), the lines things are placed by ([`Lines`], [`Span`]) and
//! its terrain ([`terrain_dz`]). The functions that build on a side (`sides`, `furniture`,
//! `ground`) read these types; this module reads none of them.

use std::ops::Range;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::uniform;
use crate::synth::config::WorldConfig;

/// What lines one side of the road over a stretch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Zone {
    /// Buildings, gaps with fences.
    Built,
    /// Trees and bushes on grass.
    Park,
    /// Open grass.
    Open,
}

#[derive(Debug, Clone, Copy)]
pub(super) struct Stretch {
    pub(super) s0: f64,
    pub(super) s1: f64,
    pub(super) zone: Zone,
    pub(super) parking: bool,
    pub(super) trees: bool,
    pub(super) hedge: bool,
}

/// The fixed cross-section of one side (left +1 or right -1).
#[derive(Debug, Clone)]
pub(super) struct Side {
    pub(super) sign: f64,
    pub(super) curb_height: f64,
    pub(super) sidewalk_width: f64,
    pub(super) stretches: Vec<Stretch>,
    /// Random phases of this side's terrain undulation.
    pub(super) phases: [f64; 4],
}

/// Length of one stretch of a side, metres.
const STRETCH_LENGTH: Range<f64> = 30.0..110.0;
/// Share of the land that is not built up that is park (the rest is open grass).
const PARK_SHARE: f32 = 0.8;

impl Side {
    /// Draws the stretches of one side (`sign` +1 left, -1 right) along a route of `length`
    /// metres, then its cross-section.
    pub(super) fn generate(cfg: &WorldConfig, sign: f64, length: f64, rng: &mut ChaCha8Rng) -> Side {
        let mut stretches = Vec::new();
        let mut s0 = 0.0;
        while s0 < length {
            let s1 = s0 + rng.random_range(STRETCH_LENGTH);
            let u: f32 = rng.random();
            let zone = if u < cfg.building_probability {
                Zone::Built
            } else if u < cfg.building_probability + PARK_SHARE * (1.0 - cfg.building_probability) {
                Zone::Park
            } else {
                Zone::Open
            };
            stretches.push(Stretch {
                s0,
                s1,
                zone,
                parking: rng.random::<f32>() < cfg.parking_probability,
                trees: rng.random::<f32>() < cfg.tree_probability,
                hedge: zone != Zone::Open && rng.random::<f32>() < cfg.hedge_probability,
            });
            s0 = s1;
        }
        Side {
            sign,
            curb_height: uniform(rng, cfg.curb_height) as f64,
            sidewalk_width: uniform(rng, cfg.sidewalk_width) as f64,
            stretches,
            phases: std::array::from_fn(|_| rng.random_range(0.0..std::f64::consts::TAU)),
        }
    }
}

/// The lines of one side's cross-section that things are placed by, and its terrain.
#[derive(Debug, Clone, Copy)]
pub(super) struct Lines<'a> {
    pub(super) side: &'a Side,
    /// Lateral offset of the curb (unsigned; the side's sign gives the direction).
    pub(super) curb: f64,
    /// Lateral offset of the back of the sidewalk.
    pub(super) walk_back: f64,
    /// The configuration's terrain roughness.
    pub(super) roughness: f64,
}

impl Lines<'_> {
    /// `sign * l`: the signed lateral offset of unsigned offset `l` on this side.
    pub(super) fn lateral(&self, l: f64) -> f64 {
        self.side.sign * l
    }

    /// The sidewalk's height above the road (everything on it stands at this height).
    pub(super) fn walk_height(&self) -> f64 {
        self.side.curb_height
    }

    /// Ground height at arc length `s`, unsigned lateral offset `l` beyond the sidewalk.
    pub(super) fn terrain(&self, s: f64, l: f64) -> f64 {
        self.side.curb_height + terrain_dz(self.side, self.roughness, s, l - self.walk_back)
    }
}

/// One stretch of a side as the functions that furnish it see it: the side's lines, the
/// stretch, and where it ends (its own end, or the route's when that comes first).
#[derive(Debug, Clone, Copy)]
pub(super) struct Span<'a> {
    pub(super) lines: &'a Lines<'a>,
    pub(super) st: &'a Stretch,
    pub(super) s_end: f64,
}

/// Heights of a side's profile: the terrain undulation at (s, l), zero at the sidewalk edge.
pub(super) fn terrain_dz(side: &Side, roughness: f64, s: f64, l_out: f64) -> f64 {
    let ph = side.phases;
    let n = (s / 9.0 + ph[0]).sin() * (l_out / 6.0 + ph[1]).sin()
        + 0.6 * (s / 4.3 + l_out / 3.1 + ph[2]).sin()
        + 0.4 * (s / 23.0 + ph[3]).sin();
    roughness * n * (l_out / 4.0).min(1.0)
}
