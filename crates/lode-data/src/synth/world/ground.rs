//! The ground surface: carriageway with lane markings, parking strips, curbs, sidewalks and
//! terrain, triangulated from cross-section profiles along the route.

use lode_geom::{Primitive, Shape};

use super::builder::Builder;
use super::layout::{Side, terrain_dz};
use crate::synth::classes::{base_remission, class};

/// The ground: road with lane markings, parking strips, curbs, sidewalks and terrain, as one
/// triangulated surface per side. Profiles are sampled every metre along the route, with
/// duplicated stations at intersection boundaries so curbs there are vertical too.
pub(super) fn build_ground(b: &mut Builder<'_>, sides: &[Side], lanes: u32, dashed_centre: bool) {
    let cfg = b.cfg;
    let mat_road = b.material(class::ROAD, base_remission(class::ROAD));
    let mat_mark = b.material(class::LANE_MARKING, base_remission(class::LANE_MARKING));
    let mat_park = b.material(class::PARKING, base_remission(class::PARKING));
    let mat_walk = b.material(class::SIDEWALK, base_remission(class::SIDEWALK));
    let mat_terrain = b.material(class::TERRAIN, base_remission(class::TERRAIN));
    let lw = cfg.lane_width as f64;
    let road_half = lanes as f64 * lw;
    // Stations: (s, inside-crossing flag).
    let len = b.route.length();
    let mut stations: Vec<(f64, bool)> = Vec::new();
    let mut s = 0.0;
    let mut ci = 0;
    while s <= len {
        while ci < b.crossings.len() && b.crossings[ci].0 <= s {
            let (a, e) = b.crossings[ci];
            stations.push((a, false));
            stations.push((a, true));
            let mut t = a.ceil();
            while t < e {
                if t > a {
                    stations.push((t, true));
                }
                t += 1.0;
            }
            stations.push((e, true));
            stations.push((e, false));
            s = e.floor() + 1.0;
            ci += 1;
        }
        if s <= len {
            stations.push((s, false));
        }
        s += 1.0;
    }
    for side in sides {
        let stretch_at = |s: f64| {
            side.stretches
                .iter()
                .find(|st| s >= st.s0 && s < st.s1)
                .or(side.stretches.last())
                .copied()
                .expect("at least one stretch")
        };
        // Profile: (lateral, dz, material of the segment towards the next vertex).
        let profile = |s: f64, crossing: bool| -> Vec<(f64, f64, u32)> {
            let st = stretch_at(s);
            let mut p = Vec::with_capacity(40);
            let dash = |period: f64| (s.rem_euclid(period)) < 0.5 * period;
            let centre = if !dashed_centre || dash(6.0) {
                mat_mark
            } else {
                mat_road
            };
            p.push((0.0, 0.0, if crossing { mat_road } else { centre }));
            p.push((0.07, 0.0, mat_road));
            for k in 1..lanes {
                let c = k as f64 * lw;
                p.push((
                    c - 0.06,
                    0.0,
                    if dash(9.0) && !crossing {
                        mat_mark
                    } else {
                        mat_road
                    },
                ));
                p.push((c + 0.06, 0.0, mat_road));
            }
            p.push((road_half - 0.25, 0.0, if crossing { mat_road } else { mat_mark }));
            p.push((road_half - 0.12, 0.0, mat_road));
            // Without a parking strip the curb moves to the carriageway's edge and the
            // sidewalk widens (the strip's two vertices coincide).
            let ls = road_half + cfg.parking_width as f64 + side.sidewalk_width;
            let parking = st.parking && !crossing;
            let lc = if st.parking || crossing {
                road_half + cfg.parking_width as f64
            } else {
                road_half
            };
            p.push((road_half, 0.0, if parking { mat_park } else { mat_road }));
            let h = if crossing { 0.0 } else { side.curb_height };
            let walk = if crossing { mat_road } else { mat_walk };
            p.push((lc, 0.0, walk)); // curb riser
            p.push((lc, h, walk));
            let mut l = ls;
            let outer = if crossing { mat_road } else { mat_terrain };
            while l < cfg.ground_extent as f64 {
                let dz = if crossing {
                    0.0
                } else {
                    h + terrain_dz(side, cfg.terrain_roughness as f64, s, l - ls)
                };
                p.push((l, dz, outer));
                l += if l - ls < 6.0 { 1.5 } else { 3.0 };
            }
            p.push((cfg.ground_extent as f64, p.last().map_or(h, |v| v.1), outer));
            p
        };
        let mut prev: Option<Vec<[f32; 3]>> = None;
        let mut prev_mats: Vec<u32> = Vec::new();
        for &(s, crossing) in &stations {
            let prof = profile(s, crossing);
            let pts: Vec<[f32; 3]> = prof
                .iter()
                .map(|&(l, dz, _)| b.route.point(s, side.sign * l, dz + b.crown.dz(l)))
                .collect();
            if let Some(q) = &prev {
                for j in 0..pts.len() - 1 {
                    let quad = [q[j], q[j + 1], pts[j + 1], pts[j]];
                    let m = prev_mats[j];
                    for tri in [[quad[0], quad[1], quad[2]], [quad[0], quad[2], quad[3]]] {
                        if tri_area2(&tri) > 1e-8 {
                            b.prims.push(Primitive {
                                shape: Shape::Triangle(tri),
                                id: m,
                            });
                        }
                    }
                }
            }
            prev_mats = prof.iter().map(|v| v.2).collect();
            prev = Some(pts);
        }
    }
}

fn tri_area2(t: &[[f32; 3]; 3]) -> f32 {
    let e1: [f32; 3] = std::array::from_fn(|a| t[1][a] - t[0][a]);
    let e2: [f32; 3] = std::array::from_fn(|a| t[2][a] - t[0][a]);
    let c = [
        e1[1] * e2[2] - e1[2] * e2[1],
        e1[2] * e2[0] - e1[0] * e2[2],
        e1[0] * e2[1] - e1[1] * e2[0],
    ];
    (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt()
}
