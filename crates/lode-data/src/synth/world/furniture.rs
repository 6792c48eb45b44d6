//! Street furniture: fences and walls, trees, lamp poles and traffic signs, and the things
//! parked or standing on the sidewalk.

use lode_geom::Shape;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::builder::Builder;
use super::layout::Span;
use super::shapes::{lbox, mirror_y, sorted2};
use super::uniform;
use crate::synth::classes::class;

pub(super) fn add_fence(b: &mut Builder<'_>, rng: &mut ChaCha8Rng, s0: f64, s1: f64, l: f64, dz: f64) {
    if s1 - s0 < 1.0 {
        return;
    }
    // Several short straight pieces follow the curve of the road.
    let wall = rng.random::<f32>() < 0.3;
    let (ht, hh) = if wall {
        (0.15, rng.random_range(1.0..2.2f32))
    } else {
        (0.03, rng.random_range(0.9..1.8f32))
    };
    let m = b.varied_material(rng, class::FENCE, 0.3);
    let mut s = s0;
    while s < s1 {
        let e = (s + 6.0).min(s1);
        if !b.in_crossing(s, 0.5) && !b.in_crossing(e, 0.5) {
            let hl = 0.5 * (e - s) as f32 + 0.02;
            b.place(
                &[lbox([-hl, hl], [-ht, ht], [-0.3, hh])],
                m,
                0.5 * (s + e),
                l,
                dz,
                0.0,
            );
        }
        s = e;
    }
}

pub(super) fn add_tree(b: &mut Builder<'_>, rng: &mut ChaCha8Rng, s: f64, l: f64, dz: f64) {
    let trunk_h = rng.random_range(1.8..3.5f32);
    let r = rng.random_range(0.1..0.28f32);
    let cr = rng.random_range(1.5..3.8f32);
    let cz = rng.random_range(0.7..1.0f32) * cr;
    let mt = b.varied_material(rng, class::TRUNK, 0.2);
    let mc = b.varied_material(rng, class::VEGETATION, 0.25);
    b.place(
        &[Shape::Cylinder {
            base: [0.0, 0.0, -0.2],
            radius: r,
            height: trunk_h + cz,
        }],
        mt,
        s,
        l,
        dz,
        0.0,
    );
    b.place(
        &[Shape::Ellipsoid {
            centre: [0.0, 0.0, trunk_h + cz],
            radii: [cr, cr * rng.random_range(0.8..1.2), cz],
        }],
        mc,
        s,
        l,
        dz,
        0.0,
    );
}

pub(super) fn add_sign(b: &mut Builder<'_>, rng: &mut ChaCha8Rng, s: f64, l: f64, dz: f64) {
    let z = rng.random_range(2.0..2.8f32);
    let hs = rng.random_range(0.3..0.45f32);
    let mp = b.varied_material(rng, class::POLE, 0.2);
    let ms = b.varied_material(rng, class::TRAFFIC_SIGN, 0.15);
    b.place(
        &[Shape::Cylinder {
            base: [0.0, 0.0, -0.2],
            radius: 0.04,
            height: z + 0.2,
        }],
        mp,
        s,
        l,
        dz,
        0.0,
    );
    // The plate faces the traffic (its normal along the road).
    b.place(
        &[lbox([0.05, 0.09], [-hs, hs], [z, z + 2.0 * hs])],
        ms,
        s,
        l,
        dz,
        0.0,
    );
}

/// Lamp poles and traffic signs by the curb.
pub(super) fn add_poles_and_signs(b: &mut Builder<'_>, span: &Span<'_>, rng: &mut ChaCha8Rng) {
    let Span { lines, st, s_end } = *span;
    let cfg = b.cfg;
    let (sg, lc, h) = (lines.side.sign, lines.curb, lines.walk_height());
    let mut s = st.s0 + uniform(rng, cfg.pole_spacing) as f64 * rng.random::<f64>();
    while s < s_end {
        if !b.in_crossing(s, 1.0) {
            let l = lc + 0.35;
            let ph = rng.random_range(5.0..9.0f32);
            let r = rng.random_range(0.07..0.14f32);
            let m = b.varied_material(rng, class::POLE, 0.2);
            let arm_dir = -1.0f32; // towards the road in local (mirrored) coordinates
            let mut parts = vec![
                Shape::Cylinder {
                    base: [0.0, 0.0, -0.2],
                    radius: r,
                    height: ph + 0.2,
                },
                lbox([-0.05, 0.05], sorted2(0.0, arm_dir * 1.5), [ph - 0.1, ph]),
            ];
            if sg < 0.0 {
                parts = parts.iter().map(mirror_y).collect();
            }
            b.place(&parts, m, s, sg * l, h, 0.0);
        }
        if rng.random::<f32>() < cfg.sign_probability {
            let ss = s + rng.random_range(-6.0..6.0);
            if !b.in_crossing(ss, 1.0) {
                add_sign(b, rng, ss, sg * (lc + 0.3), h);
            }
        }
        s += uniform(rng, cfg.pole_spacing) as f64;
    }
}

/// Parked two-wheelers and street furniture on the sidewalk: other objects, and trash cans and
/// cones or stones when the configuration asks for them.
pub(super) fn add_sidewalk_objects(b: &mut Builder<'_>, span: &Span<'_>, rng: &mut ChaCha8Rng) {
    let Span { lines, st, s_end } = *span;
    let cfg = b.cfg;
    let side = lines.side;
    let (sg, lc, ls, h) = (side.sign, lines.curb, lines.walk_back, lines.walk_height());
    let walk_len = s_end - st.s0;
    let n2 = (walk_len / 100.0 * cfg.two_wheelers_per_100m as f64 * rng.random_range(0.5..1.5)) as usize;
    for _ in 0..n2 {
        let s = rng.random_range(st.s0..s_end.max(st.s0 + 1.0));
        if b.in_crossing(s, 1.0) {
            continue;
        }
        let motor = rng.random::<f32>() < 0.35;
        let (cls, part) = if motor {
            (class::MOTORCYCLE, lbox([-1.0, 1.0], [-0.35, 0.35], [0.0, 1.15]))
        } else {
            (class::BICYCLE, lbox([-0.85, 0.85], [-0.05, 0.05], [0.0, 1.0]))
        };
        let m = b.varied_material(rng, cls, 0.4);
        let l = lc + rng.random_range(0.8..(side.sidewalk_width - 0.5).max(0.9));
        b.place(&[part], m, s, sg * l, h, rng.random_range(-0.3..0.3));
    }
    let no = (walk_len / 100.0 * cfg.objects_per_100m as f64 * rng.random_range(0.5..1.5)) as usize;
    for _ in 0..no {
        let s = rng.random_range(st.s0..s_end.max(st.s0 + 1.0));
        if b.in_crossing(s, 1.0) {
            continue;
        }
        let m = b.varied_material(rng, class::OTHER_OBJECT, 0.4);
        let (hx, hy, hz) = (
            rng.random_range(0.3..0.8f32),
            rng.random_range(0.3..0.5f32),
            rng.random_range(0.8..1.3f32),
        );
        let l = ls - rng.random_range(0.4..0.8);
        b.place(&[lbox([-hx, hx], [-hy, hy], [0.0, hz])], m, s, sg * l, h, 0.0);
    }
    // Trash cans along the back of the sidewalk and cones or stones by the curb. Only
    // drawn when asked for (zero by default), so other worlds keep their random streams.
    if cfg.trash_cans_per_100m > 0.0 {
        let n = (walk_len / 100.0 * cfg.trash_cans_per_100m as f64 * rng.random_range(0.5..1.5)) as usize;
        for _ in 0..n {
            let s = rng.random_range(st.s0..s_end.max(st.s0 + 1.0));
            if b.in_crossing(s, 1.0) {
                continue;
            }
            let m = b.varied_material(rng, class::TRASH_CAN, 0.3);
            let r = rng.random_range(0.22..0.35f32);
            let height = rng.random_range(0.75..1.1f32);
            let l = ls - rng.random_range(0.3..0.7);
            let can = Shape::Cylinder {
                base: [0.0, 0.0, 0.0],
                radius: r,
                height,
            };
            b.place(&[can], m, s, sg * l, h, 0.0);
        }
    }
    if cfg.cones_per_100m > 0.0 {
        let n = (walk_len / 100.0 * cfg.cones_per_100m as f64 * rng.random_range(0.5..1.5)) as usize;
        for _ in 0..n {
            let s = rng.random_range(st.s0..s_end.max(st.s0 + 1.0));
            if b.in_crossing(s, 1.0) {
                continue;
            }
            let m = b.varied_material(rng, class::CONE, 0.3);
            // A cone's bulk (a cylinder as tall as a cone, half its base radius) or a
            // low stone post.
            let part = if rng.random::<bool>() {
                Shape::Cylinder {
                    base: [0.0, 0.0, 0.0],
                    radius: rng.random_range(0.1..0.16),
                    height: rng.random_range(0.5..0.75),
                }
            } else {
                lbox([-0.25, 0.25], [-0.25, 0.25], [0.0, rng.random_range(0.3..0.6)])
            };
            let l = lc + rng.random_range(0.2..0.5);
            b.place(&[part], m, s, sg * l, h, 0.0);
        }
    }
}
