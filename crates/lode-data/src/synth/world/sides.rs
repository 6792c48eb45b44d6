//! The two sides of the road: everything that stands on them (buildings, fences, hedges,
//! trees, parked vehicles, poles, signs and street furniture), stretch by stretch of their
//! layout (`layout`).
//!
//! The tuning values of each zone are named here; the order of the random draws is part of
//! the output (a seed gives the same bytes), so each function draws in the order the
//! generator always has, and a draw that only some configurations make sits behind the test
//! that skips it.

use lode_geom::Shape;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::builder::Builder;
use super::furniture::{add_fence, add_poles_and_signs, add_sidewalk_objects, add_tree};
use super::layout::{Lines, Side, Span, Zone};
use super::shapes::{lbox, mirror_y, vehicle};
use super::uniform;
use crate::synth::classes::class;

/// The buildings of a built-up stretch and what stands between them and the sidewalk.
mod built {
    use std::ops::Range;

    /// Extra setback of the facades behind a hedge, metres.
    pub(super) const HEDGE_SETBACK: f64 = 2.0;
    /// A facade shorter than this (the rest of a stretch) is not built, metres.
    pub(super) const MIN_LENGTH: f64 = 5.0;
    /// Distance a building keeps from an intersection, metres.
    pub(super) const CROSSING_MARGIN: f64 = 3.0;
    /// How much further along the next try starts when an intersection is in the way, metres.
    pub(super) const CROSSING_RETRY: f64 = 4.0;
    /// Setback added to the drawn one so facades clear the sidewalk, metres.
    pub(super) const FRONT_CLEARANCE: f64 = 0.3;
    /// Depth of the footprint below the ground, metres (the building is placed this much
    /// below the terrain so it meets the ground on a slope).
    pub(super) const FOUNDATION: f64 = 0.3;
    /// Bottom of the building box in its local frame, metres.
    pub(super) const BOX_BOTTOM: f32 = -1.0;
    /// Share of L-shaped footprints.
    pub(super) const WING_PROBABILITY: f32 = 0.3;
    /// Length of the wing of an L-shaped footprint, as a share of the facade.
    pub(super) const WING_LENGTH: Range<f32> = 0.25..0.5;
    /// Least depth of the wing, metres; its most is the setback less `WING_CLEARANCE`,
    /// clamped to `WING_DEPTH_LIMITS`.
    pub(super) const WING_DEPTH_MIN: f32 = 2.0;
    pub(super) const WING_CLEARANCE: f32 = 0.3;
    pub(super) const WING_DEPTH_LIMITS: [f32; 2] = [2.1, 5.0];
    /// The wing is built only with this much room left in front of it, metres.
    pub(super) const WING_ROOM: f32 = 0.5;
    /// Greatest height of the wing, metres.
    pub(super) const WING_HEIGHT_MAX: f32 = 8.0;
    /// A gap between buildings longer than this may get a fence, metres.
    pub(super) const FENCE_MIN_GAP: f64 = 2.0;
    /// Inset of a gap's fence from the buildings and from the back of the sidewalk, metres.
    pub(super) const FENCE_INSET: f64 = 0.3;
    /// A front yard deeper than this may hold shrubs, metres.
    pub(super) const SHRUB_MIN_SETBACK: f64 = 2.5;
    /// Shrubs in one front yard.
    pub(super) const SHRUB_COUNT: Range<i32> = 2..7;
    /// Shrub radius, metres, and the stretch of its first axis.
    pub(super) const SHRUB_RADIUS: Range<f32> = 0.5..1.3;
    pub(super) const SHRUB_STRETCH: Range<f32> = 0.8..1.8;
    /// Least distance of a shrub from the sidewalk and from the facade, metres.
    pub(super) const SHRUB_INSET: f64 = 0.6;
    /// The shrubs' band when the yard is narrower than twice `SHRUB_INSET`, metres.
    pub(super) const SHRUB_BAND_MIN: f64 = 0.7;
    /// Height of a shrub's centre as a share of its radius.
    pub(super) const SHRUB_CENTRE: f32 = 0.6;
}

/// How many trees and bushes a park or open stretch holds, and whether a park gets a fence.
#[derive(Debug, Clone, Copy)]
struct GreenZone {
    /// Trees per metre of the stretch (times a uniform draw in `GREEN_COUNT_SPREAD`).
    tree_density: f64,
    /// Chance of a fence along the sidewalk; zero draws nothing.
    fence_probability: f32,
}

const PARK: GreenZone = GreenZone {
    tree_density: 0.07,
    fence_probability: 0.3,
};
const OPEN: GreenZone = GreenZone {
    tree_density: 0.012,
    fence_probability: 0.0,
};

/// Tuning shared by both green zones.
mod green {
    use std::ops::Range;

    /// Spread of the tree and bush counts around the zone's density.
    pub(super) const COUNT_SPREAD: Range<f64> = 0.5..1.5;
    /// Distance of a tree beyond the sidewalk, metres.
    pub(super) const TREE_DISTANCE: Range<f64> = 2.5..40.0;
    /// Distance a tree keeps from an intersection, metres.
    pub(super) const TREE_CROSSING_MARGIN: f64 = 4.0;
    /// Depth a tree stands below the terrain, metres.
    pub(super) const TREE_SINK: f64 = 0.2;
    /// Bushes per tree.
    pub(super) const BUSHES_PER_TREE: f64 = 1.5;
    /// Distance of a bush beyond the sidewalk, metres.
    pub(super) const BUSH_DISTANCE: Range<f64> = 1.5..30.0;
    /// Distance a bush keeps from an intersection, metres.
    pub(super) const BUSH_CROSSING_MARGIN: f64 = 3.0;
    /// Bush radius, metres, the stretch of its first axis, its height's share of the radius
    /// and its centre's height as a share of the radius.
    pub(super) const BUSH_RADIUS: Range<f32> = 0.5..1.6;
    pub(super) const BUSH_STRETCH: Range<f32> = 0.8..1.6;
    pub(super) const BUSH_FLATTEN: f32 = 0.8;
    pub(super) const BUSH_CENTRE: f32 = 0.5;
    /// A park fence's inset from the stretch's ends and from the back of the sidewalk, metres.
    pub(super) const FENCE_END_INSET: f64 = 1.0;
    pub(super) const FENCE_INSET: f64 = 0.4;
}

/// Buildings, fences, hedges, trees, poles, signs, parked vehicles and street furniture of
/// one side.
pub(super) fn populate_side(b: &mut Builder<'_>, side: &Side, road_half: f64, rng: &mut ChaCha8Rng) {
    let cfg = b.cfg;
    let curb = road_half + cfg.parking_width as f64;
    let lines = Lines {
        side,
        curb,
        walk_back: curb + side.sidewalk_width,
        roughness: cfg.terrain_roughness as f64,
    };
    let len = b.route.length();
    for st in &side.stretches {
        let span = Span {
            lines: &lines,
            st,
            s_end: st.s1.min(len),
        };
        match st.zone {
            Zone::Built => add_buildings(b, &span, rng),
            Zone::Park => add_greenery(b, &span, &PARK, rng),
            Zone::Open => add_greenery(b, &span, &OPEN, rng),
        }
        if st.hedge {
            add_hedges(b, &span, rng);
        }
        if st.trees {
            add_street_trees(b, &span, rng);
        }
        if st.parking {
            add_parked_vehicles(b, &span, road_half, rng);
        }
        add_poles_and_signs(b, &span, rng);
        add_sidewalk_objects(b, &span, rng);
    }
}

/// The buildings of a built-up stretch, with fences in the gaps between them and shrubs in
/// their front yards.
fn add_buildings(b: &mut Builder<'_>, span: &Span<'_>, rng: &mut ChaCha8Rng) {
    let Span { lines, st, s_end } = *span;
    use built::*;
    let cfg = b.cfg;
    let sg = lines.side.sign;
    let ls = lines.walk_back;
    let setback_extra = if st.hedge { HEDGE_SETBACK } else { 0.0 };
    let mut s = st.s0 + uniform(rng, cfg.building_gap) as f64;
    let mut prev_end = st.s0;
    while s < s_end {
        let bl = uniform(rng, cfg.building_length) as f64;
        let (a, e) = (s, (s + bl).min(s_end));
        if e - a < MIN_LENGTH {
            break;
        }
        if b.in_crossing(a, CROSSING_MARGIN)
            || b.in_crossing(e, CROSSING_MARGIN)
            || b.in_crossing(0.5 * (a + e), CROSSING_MARGIN)
        {
            s += CROSSING_RETRY;
            continue;
        }
        let mid = 0.5 * (a + e);
        let kappa = b.route.at(mid).curvature.abs();
        // On a curve a straight facade bulges towards the road by the sagitta.
        let sag = (e - a).powi(2) * kappa / 8.0;
        let setback = uniform(rng, cfg.building_setback) as f64 + setback_extra + sag + FRONT_CLEARANCE;
        let depth = uniform(rng, cfg.building_depth);
        let height = uniform(rng, cfg.building_height);
        let l_front = ls + setback;
        let m = b.varied_material(rng, class::BUILDING, 0.35);
        let hl = 0.5 * (e - a) as f32;
        let mut parts = vec![lbox([-hl, hl], [0.0, depth], [BOX_BOTTOM, height])];
        if rng.random::<f32>() < WING_PROBABILITY {
            // An L-shaped footprint: a wing towards the road on one end.
            let wl = rng.random_range(WING_LENGTH) * hl * 2.0;
            let wd = rng.random_range(
                WING_DEPTH_MIN
                    ..(setback as f32 - WING_CLEARANCE).clamp(WING_DEPTH_LIMITS[0], WING_DEPTH_LIMITS[1]),
            );
            if (setback as f32) > wd + WING_ROOM {
                parts.push(lbox(
                    [hl - wl, hl],
                    [-wd, 0.0],
                    [BOX_BOTTOM, height.min(WING_HEIGHT_MAX)],
                ));
            }
        }
        // Local y points away from the road: flip for the right side.
        let parts: Vec<Shape> = if sg < 0.0 {
            parts.iter().map(mirror_y).collect()
        } else {
            parts
        };
        // Fence or wall in the gap before this building.
        if a - prev_end > FENCE_MIN_GAP && rng.random::<f32>() < cfg.fence_probability {
            add_fence(
                b,
                rng,
                prev_end + FENCE_INSET,
                a - FENCE_INSET,
                sg * (ls + FENCE_INSET),
                lines.terrain(0.5 * (a + prev_end), ls + FENCE_INSET),
            );
        }
        b.place(
            &parts,
            m,
            mid,
            sg * l_front,
            lines.terrain(mid, l_front) - FOUNDATION,
            0.0,
        );
        // Front-yard shrubs between the sidewalk and the facade.
        if setback > SHRUB_MIN_SETBACK && rng.random::<f32>() < cfg.yard_shrub_probability {
            for _ in 0..rng.random_range(SHRUB_COUNT) {
                let bs = rng.random_range(a..e);
                let r = rng.random_range(SHRUB_RADIUS);
                let bl = ls + rng.random_range(SHRUB_INSET..(setback - SHRUB_INSET).max(SHRUB_BAND_MIN));
                let mv = b.varied_material(rng, class::VEGETATION, 0.2);
                let bush = Shape::Ellipsoid {
                    centre: [0.0, 0.0, SHRUB_CENTRE * r],
                    radii: [r * rng.random_range(SHRUB_STRETCH), r, r],
                };
                b.place(&[bush], mv, bs, sg * bl, lines.terrain(bs, bl), 0.0);
            }
        }
        prev_end = e;
        s = e + uniform(rng, cfg.building_gap) as f64;
    }
}

/// The trees and bushes of a park or open stretch, and a park's fence.
fn add_greenery(b: &mut Builder<'_>, span: &Span<'_>, zone: &GreenZone, rng: &mut ChaCha8Rng) {
    let Span { lines, st, s_end } = *span;
    use green::*;
    let sg = lines.side.sign;
    let ls = lines.walk_back;
    let density = zone.tree_density;
    let n = ((s_end - st.s0) * density * rng.random_range(COUNT_SPREAD)) as usize;
    for _ in 0..n {
        let s = rng.random_range(st.s0..s_end.max(st.s0 + 1.0));
        let l = ls + rng.random_range(TREE_DISTANCE);
        if b.in_crossing(s, TREE_CROSSING_MARGIN) {
            continue;
        }
        add_tree(b, rng, s, sg * l, lines.terrain(s, l) - TREE_SINK);
    }
    let nb = ((s_end - st.s0) * density * BUSHES_PER_TREE * rng.random_range(COUNT_SPREAD)) as usize;
    for _ in 0..nb {
        let s = rng.random_range(st.s0..s_end.max(st.s0 + 1.0));
        let l = ls + rng.random_range(BUSH_DISTANCE);
        if b.in_crossing(s, BUSH_CROSSING_MARGIN) {
            continue;
        }
        let r = rng.random_range(BUSH_RADIUS);
        let m = b.varied_material(rng, class::VEGETATION, 0.2);
        let bush = Shape::Ellipsoid {
            centre: [0.0, 0.0, BUSH_CENTRE * r],
            radii: [r * rng.random_range(BUSH_STRETCH), r, r * BUSH_FLATTEN],
        };
        b.place(&[bush], m, s, sg * l, lines.terrain(s, l), 0.0);
    }
    if zone.fence_probability > 0.0 && rng.random::<f32>() < zone.fence_probability {
        // A park fence along the sidewalk.
        add_fence(
            b,
            rng,
            st.s0 + FENCE_END_INSET,
            s_end - FENCE_END_INSET,
            sg * (ls + FENCE_INSET),
            lines.terrain(st.s0, ls + FENCE_INSET),
        );
    }
}

/// Hedges along the back of the sidewalk.
fn add_hedges(b: &mut Builder<'_>, span: &Span<'_>, rng: &mut ChaCha8Rng) {
    let Span { lines, st, s_end } = *span;
    let sg = lines.side.sign;
    let ls = lines.walk_back;
    let mut s = st.s0 + 1.0;
    while s < s_end - 2.0 {
        let e = (s + rng.random_range(8.0..25.0)).min(s_end - 1.0);
        if !b.in_crossing(s, 2.0) && !b.in_crossing(e, 2.0) {
            let hh = rng.random_range(1.0..2.2f32);
            let ht = rng.random_range(0.35..0.6f32);
            let m = b.varied_material(rng, class::VEGETATION, 0.2);
            let hl = 0.5 * (e - s) as f32;
            let l = ls + 0.7;
            b.place(
                &[lbox([-hl, hl], [-ht, ht], [-0.2, hh])],
                m,
                0.5 * (s + e),
                sg * l,
                lines.terrain(0.5 * (s + e), l),
                0.0,
            );
        }
        s = e + rng.random_range(1.0..4.0);
    }
}

/// Street trees on the sidewalk, near the curb.
fn add_street_trees(b: &mut Builder<'_>, span: &Span<'_>, rng: &mut ChaCha8Rng) {
    let Span { lines, st, s_end } = *span;
    let cfg = b.cfg;
    let mut s = st.s0 + uniform(rng, cfg.tree_spacing) as f64 * 0.5;
    while s < s_end {
        if !b.in_crossing(s, 3.0) {
            add_tree(b, rng, s, lines.lateral(lines.curb + 0.8), lines.walk_height());
        }
        s += uniform(rng, cfg.tree_spacing) as f64;
    }
}

/// Parked vehicles on the parking strip.
fn add_parked_vehicles(b: &mut Builder<'_>, span: &Span<'_>, road_half: f64, rng: &mut ChaCha8Rng) {
    let Span { lines, st, s_end } = *span;
    let cfg = b.cfg;
    let mut s = st.s0 + rng.random_range(0.0..4.0);
    while s < s_end - 5.0 {
        let u: f32 = rng.random();
        let cls = if u < 0.9 {
            class::CAR
        } else if u < 0.97 {
            class::TRUCK
        } else {
            class::OTHER_VEHICLE
        };
        let parts = vehicle(rng, cls);
        let vlen = parts
            .iter()
            .filter_map(|p| p.bounds())
            .fold(0.0f32, |m, bb| m.max(bb.max[0] - bb.min[0]));
        let centre = s + 0.5 * vlen as f64;
        if b.in_crossing(s, 2.0) || b.in_crossing(s + vlen as f64, 2.0) {
            s += 3.0;
            continue;
        }
        if rng.random::<f32>() < b.cfg.parked_fill {
            let m = b.varied_material(rng, cls, 0.6);
            let yaw = if rng.random::<f32>() < 0.3 {
                std::f64::consts::PI
            } else {
                0.0
            } + rng.random_range(-0.04..0.04);
            let l = road_half + 0.5 * cfg.parking_width as f64 + rng.random_range(-0.15..0.15);
            b.place(&parts, m, centre, lines.lateral(l), 0.0, yaw);
        }
        s += vlen as f64 + rng.random_range(0.6..3.0);
    }
}
