//! The builder that collects a world's static primitives, materials and movers, and places
//! local shapes along the route.

use lode_geom::{Primitive, Shape};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::{Crown, Material, Mover, Route};
use crate::synth::classes::{base_remission, has_instances};
use crate::synth::config::WorldConfig;

/// The world under construction: its static primitives, their materials and the movers,
/// with the route and camber that place them.
pub(super) struct Builder<'a> {
    pub(super) cfg: &'a WorldConfig,
    pub(super) route: &'a Route,
    pub(super) prims: Vec<Primitive>,
    pub(super) materials: Vec<Material>,
    pub(super) movers: Vec<Mover>,
    pub(super) next_instance: u16,
    /// (start, end) of every intersection along the route.
    pub(super) crossings: Vec<(f64, f64)>,
    pub(super) crown: Crown,
}

impl Builder<'_> {
    pub(super) fn material(&mut self, class: u16, remission: f32) -> u32 {
        let instance = if has_instances(class) {
            self.next_instance = self.next_instance.wrapping_add(1).max(1);
            self.next_instance
        } else {
            0
        };
        self.materials.push(Material {
            class,
            instance,
            remission: remission.clamp(0.02, 1.0),
        });
        (self.materials.len() - 1) as u32
    }

    /// A material of another class with the remission and instance of `m` (no random draw):
    /// a second part of the same object.
    pub(super) fn material_like(&mut self, m: u32, class: u16) -> u32 {
        let like = self.materials[m as usize];
        self.materials.push(Material { class, ..like });
        (self.materials.len() - 1) as u32
    }

    pub(super) fn varied_material(&mut self, rng: &mut ChaCha8Rng, class: u16, spread: f32) -> u32 {
        let r = base_remission(class) * (1.0 + spread * (rng.random::<f32>() * 2.0 - 1.0));
        self.material(class, r)
    }

    pub(super) fn in_crossing(&self, s: f64, margin: f64) -> bool {
        self.crossings
            .iter()
            .any(|&(a, b)| s > a - margin && s < b + margin)
    }

    /// Places `parts` (local frame: x along the road, y to the left, z up from the ground)
    /// standing at (s, l) with its ground `dz` above the road, turned by `yaw` from the road
    /// direction.
    pub(super) fn place(&mut self, parts: &[Shape], material: u32, s: f64, l: f64, dz: f64, yaw: f64) {
        let p = self.route.at(s);
        let origin = self.route.point(s, l, dz + self.crown.dz(l));
        let yaw = (p.heading + yaw) as f32;
        for part in parts {
            self.prims.push(Primitive {
                shape: transform_shape(part, yaw, origin),
                id: material,
            });
        }
    }
}

/// Rotates a local shape by `yaw` about z and moves it to `origin`. Boxes become oriented
/// boxes; cylinders stay vertical; spheres move; ellipsoids keep their axes (only used for
/// near-round tree crowns and bushes).
pub(super) fn transform_shape(shape: &Shape, yaw: f32, origin: [f32; 3]) -> Shape {
    let (s, c) = yaw.sin_cos();
    let rot = |v: [f32; 3]| [c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]];
    let mv = |v: [f32; 3]| {
        let r = rot(v);
        [r[0] + origin[0], r[1] + origin[1], r[2] + origin[2]]
    };
    match *shape {
        Shape::Box(b) => {
            let centre = b.centre();
            let half = std::array::from_fn(|a| 0.5 * (b.max[a] - b.min[a]));
            Shape::oriented_box_yaw(mv(centre), half, yaw)
        }
        Shape::OrientedBox { centre, half, axes } => Shape::OrientedBox {
            centre: mv(centre),
            half,
            axes: axes.map(rot),
        },
        Shape::Cylinder { base, radius, height } => Shape::Cylinder {
            base: mv(base),
            radius,
            height,
        },
        Shape::Sphere { centre, radius } => Shape::Sphere {
            centre: mv(centre),
            radius,
        },
        Shape::Ellipsoid { centre, radii } => Shape::Ellipsoid {
            centre: mv(centre),
            radii,
        },
        Shape::Triangle(v) => Shape::Triangle(v.map(mv)),
        p @ Shape::Plane { .. } => p,
    }
}
