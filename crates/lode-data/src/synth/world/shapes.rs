//! Local-frame shapes: boxes, vehicles, people, and mirroring for the right-hand side.

use lode_geom::Shape;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::synth::classes::class;

/// A box in local coordinates from its x, y, z extents.
pub(super) fn lbox(x: [f32; 2], y: [f32; 2], z: [f32; 2]) -> Shape {
    Shape::Box(lode_geom::Aabb {
        min: [x[0], y[0], z[0]],
        max: [x[1], y[1], z[1]],
    })
}

/// Vehicle parts, local frame, wheels included (so rays do not pass freely under the body).
pub(super) fn vehicle(rng: &mut ChaCha8Rng, class: u16) -> Vec<Shape> {
    let (l, w, h) = match class {
        class::TRUCK => (rng.random_range(6.0..9.0f32), 2.45, rng.random_range(2.8..3.6f32)),
        class::OTHER_VEHICLE => (rng.random_range(9.0..12.0f32), 2.5, 3.1),
        _ => (
            rng.random_range(3.9..4.8f32),
            rng.random_range(1.7..1.9f32),
            rng.random_range(1.4..1.65f32),
        ),
    };
    let (hl, hw) = (0.5 * l, 0.5 * w);
    let clearance = if class == class::CAR { 0.18 } else { 0.35 };
    let wheel = 0.33f32;
    let mut parts = Vec::new();
    for fx in [-0.35 * l, 0.32 * l] {
        for fy in [-hw + 0.12, hw - 0.12] {
            parts.push(lbox(
                [fx - wheel, fx + wheel],
                [fy - 0.11, fy + 0.11],
                [0.0, 2.0 * wheel],
            ));
        }
    }
    match class {
        class::CAR => {
            let belt = clearance + 0.5 * h;
            parts.push(lbox([-hl, hl], [-hw, hw], [clearance, belt]));
            parts.push(lbox([-0.35 * l, 0.2 * l], [-0.45 * w, 0.45 * w], [belt, h]));
        }
        class::TRUCK => {
            parts.push(lbox([hl - 2.0, hl], [-hw, hw], [clearance, h - 0.4]));
            parts.push(lbox([-hl, hl - 2.2], [-hw, hw], [0.9, h]));
        }
        _ => parts.push(lbox([-hl, hl], [-hw, hw], [clearance, h])),
    }
    parts
}

/// A standing person (or the rider of a two-wheeler, raised by `base`).
pub(super) fn person(rng: &mut ChaCha8Rng, base: f32) -> Vec<Shape> {
    let h = rng.random_range(1.55..1.9f32);
    vec![
        Shape::Cylinder {
            base: [0.0, 0.0, base],
            radius: 0.2,
            height: 0.8 * h,
        },
        Shape::Sphere {
            centre: [0.0, 0.0, base + 0.9 * h],
            radius: 0.11,
        },
    ]
}

pub(super) fn sorted2(a: f32, b: f32) -> [f32; 2] {
    if a <= b { [a, b] } else { [b, a] }
}

/// Mirrors a local shape across y = 0 (right-side objects are left-side ones mirrored).
pub(super) fn mirror_y(s: &Shape) -> Shape {
    match *s {
        Shape::Box(b) => lbox([b.min[0], b.max[0]], [-b.max[1], -b.min[1]], [b.min[2], b.max[2]]),
        Shape::Cylinder { base, radius, height } => Shape::Cylinder {
            base: [base[0], -base[1], base[2]],
            radius,
            height,
        },
        Shape::Sphere { centre, radius } => Shape::Sphere {
            centre: [centre[0], -centre[1], centre[2]],
            radius,
        },
        Shape::Ellipsoid { centre, radii } => Shape::Ellipsoid {
            centre: [centre[0], -centre[1], centre[2]],
            radii,
        },
        other => other,
    }
}
