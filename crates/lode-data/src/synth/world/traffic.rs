//! The moving objects (vehicles, cyclists, walking pedestrians) and the standing pedestrians.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::Mover;
use super::builder::Builder;
use super::layout::Side;
use super::shapes::{lbox, person, vehicle};
use crate::synth::classes::{class, moving_class};

/// Moving vehicles, cyclists and pedestrians, and standing pedestrians.
pub(super) fn add_traffic(
    b: &mut Builder<'_>,
    sides: &[Side],
    lanes: u32,
    road_half: f64,
    rng: &mut ChaCha8Rng,
) {
    let cfg = b.cfg;
    let len = b.route.length();
    let lw = cfg.lane_width as f64;
    let n = (len / 100.0 * cfg.moving_vehicles_per_100m as f64).round() as usize;
    for _ in 0..n {
        let u: f32 = rng.random();
        let cls = if u < 0.85 {
            class::CAR
        } else if u < 0.96 {
            class::TRUCK
        } else {
            class::OTHER_VEHICLE
        };
        // Oncoming lanes (left), or the outer same-direction lane when there are two; the
        // ego vehicle drives the inner right lane.
        let (lateral, speed) = if lanes >= 2 && rng.random::<f32>() < 0.35 {
            (-(1.5 * lw), rng.random_range(6.0..13.0))
        } else {
            let k = rng.random_range(0..lanes) as f64;
            ((k + 0.5) * lw, -rng.random_range(6.0..14.0))
        };
        let parts = vehicle(rng, cls);
        let m = b.varied_material(rng, moving_class(cls), 0.6);
        b.movers.push(Mover {
            materials: vec![m; parts.len()],
            parts,
            s0: rng.random_range(0.0..len),
            lateral,
            speed,
            dz: 0.0,
        });
    }
    let nc = (len / 100.0 * cfg.cyclists_per_100m as f64).round() as usize;
    for _ in 0..nc {
        let dir = if rng.random::<bool>() { 1.0 } else { -1.0 };
        let mut parts = vec![lbox([-0.85, 0.85], [-0.05, 0.05], [0.0, 1.0])];
        parts.extend(person(rng, 0.7));
        let m = b.varied_material(rng, class::MOVING_BICYCLIST, 0.3);
        // The bicycle is its own part: SemanticKITTI labels it with its rider, SemanticPOSS
        // as a bike.
        let mut materials = vec![b.material_like(m, class::RIDDEN_BICYCLE)];
        materials.resize(parts.len(), m);
        b.movers.push(Mover {
            parts,
            materials,
            s0: rng.random_range(0.0..len),
            // Along the right-hand edge of their carriageway, clear of the ego car (which
            // spans 0.6-2.4 m right of the centreline).
            lateral: -dir * (road_half - 0.3),
            speed: dir * rng.random_range(3.0..6.5),
            dz: 0.0,
        });
    }
    let np = (len / 100.0 * cfg.pedestrians_per_100m as f64).round() as usize;
    for _ in 0..np {
        let side = &sides[rng.random_range(0..sides.len())];
        let lc = road_half + cfg.parking_width as f64;
        // A sidewalk narrower than 0.7 m still takes a pedestrian 0.4-0.5 m from the curb.
        let l = side.sign * (lc + rng.random_range(0.4..(side.sidewalk_width - 0.3).max(0.5)));
        let s = rng.random_range(0.0..len);
        if b.in_crossing(s, 0.5) {
            continue;
        }
        let parts = person(rng, 0.0);
        if rng.random::<f32>() < cfg.walking_fraction {
            let m = b.varied_material(rng, class::MOVING_PERSON, 0.3);
            let dir = if rng.random::<bool>() { 1.0 } else { -1.0 };
            b.movers.push(Mover {
                materials: vec![m; parts.len()],
                parts,
                s0: s,
                lateral: l,
                speed: dir * rng.random_range(0.9..1.6),
                dz: side.curb_height,
            });
        } else if cfg.group_fraction > 0.0 && rng.random::<f32>() < cfg.group_fraction {
            // A group of 2-4 people standing together, one instance (SemanticPOSS's
            // "2+ person"); the draw only happens when groups are asked for, so a
            // configuration without them gives the same world as before they existed.
            let m = b.varied_material(rng, class::PERSON_GROUP, 0.3);
            b.place(&parts, m, s, l, side.curb_height, 0.0);
            for _ in 0..rng.random_range(1..4) {
                let (ds, dl) = (rng.random_range(-1.2..1.2), rng.random_range(-0.6..0.6));
                let more = person(rng, 0.0);
                b.place(&more, m, s + ds, l + dl, side.curb_height, 0.0);
            }
        } else {
            let m = b.varied_material(rng, class::PERSON, 0.3);
            b.place(&parts, m, s, l, side.curb_height, 0.0);
        }
    }
}
