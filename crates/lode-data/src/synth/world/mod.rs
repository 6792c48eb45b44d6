//! The procedural street scene: a road route with lanes, curbs, sidewalks, parking strips and
//! intersections, terrain beyond, and the things that stand along it, all as analytic
//! primitives in one static BVH, plus the moving objects, placed per scan time.
//!
//! Coordinates: the world frame has z up; the route starts at the origin heading along +x.
//! Lateral offsets `l` are measured from the route centreline, positive to the left.
//!
//! The parts, in the order [`World::generate`] builds them: the route (`route.rs`), the
//! intersections, the layout of each side in zones (`sides.rs`), the ground (`ground.rs`),
//! what stands on each side (`sides.rs`, with the street furniture of `furniture.rs`), and the
//! traffic (`traffic.rs`); `builder.rs` collects the primitives and places local shapes
//! (`shapes.rs`) along the route. One seeded random stream runs through all of them in that
//! order, so the order of the draws is part of the output.

mod builder;
mod furniture;
mod ground;
mod layout;
mod route;
mod shapes;
mod sides;
mod traffic;

use lode_geom::{Bvh, Primitive, Shape};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::config::{Range, WorldConfig};
use builder::{Builder, transform_shape};
use ground::build_ground;
use layout::Side;
pub use route::{Route, RoutePoint};
use sides::populate_side;
use traffic::add_traffic;

/// What a primitive is made of: the label the sensor reports for it and how bright it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    /// Generator class id ([`super::class`]; the dataset's raw id comes from
    /// [`super::dataset_label`]).
    pub class: u16,
    /// Instance id (0 for stuff classes).
    pub instance: u16,
    /// Remission at normal incidence, 0..1.
    pub remission: f32,
}

/// A moving object: parts in its own frame (x forward, y left, z up, origin on the ground),
/// driven along the route at constant speed.
#[derive(Debug, Clone)]
pub struct Mover {
    parts: Vec<Shape>,
    /// Material of each part.
    materials: Vec<u32>,
    s0: f64,
    lateral: f64,
    /// Metres per second along the route (negative: against the route direction).
    speed: f64,
    /// Height of its ground above the road (sidewalk for pedestrians).
    dz: f64,
}

/// A generated street scene.
#[derive(Debug)]
pub struct World {
    /// The route the ego vehicle follows.
    pub route: Route,
    /// Static geometry.
    pub bvh: Bvh,
    /// Material of each primitive id (static and moving).
    pub materials: Vec<Material>,
    /// Moving objects.
    pub movers: Vec<Mover>,
    /// Half width of the carriageway (lanes of one direction times lane width).
    pub road_half_width: f64,
    /// Lane width.
    pub lane_width: f64,
    /// Lanes per direction.
    pub lanes: u32,
    /// The road's cross-slope (camber).
    pub crown: Crown,
}

/// The road's camber: the surface drops `slope` metres per metre from the centreline out to
/// `limit` (the gutter); everything beyond sits at the gutter's offset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crown {
    /// Cross-slope (rise over run).
    pub slope: f64,
    /// Lateral distance where the camber ends.
    pub limit: f64,
}

impl Crown {
    /// Height offset of the ground at lateral offset `l`.
    pub fn dz(&self, l: f64) -> f64 {
        -self.slope * l.abs().min(self.limit)
    }
}

/// Uniform draw from a range (a degenerate range returns its bound).
pub(crate) fn uniform(rng: &mut ChaCha8Rng, r: Range) -> f32 {
    if r[1] > r[0] {
        rng.random_range(r[0]..r[1])
    } else {
        r[0]
    }
}

impl World {
    /// Generates a world whose route is `length` metres long.
    pub fn generate(cfg: &WorldConfig, length: f64, rng: &mut ChaCha8Rng) -> World {
        let route = Route::generate(cfg, length, rng);
        let lanes = rng.random_range(
            cfg.lanes_per_direction[0]..=cfg.lanes_per_direction[1].max(cfg.lanes_per_direction[0]),
        );
        let lane_width = cfg.lane_width as f64;
        let road_half = lanes as f64 * lane_width;
        let mut b = Builder {
            cfg,
            route: &route,
            prims: Vec::new(),
            materials: Vec::new(),
            movers: Vec::new(),
            next_instance: 0,
            crossings: Vec::new(),
            crown: Crown {
                slope: cfg.road_crown as f64,
                limit: road_half + cfg.parking_width as f64,
            },
        };
        // Intersections.
        let mut s = uniform(rng, cfg.intersection_spacing) as f64;
        while s < route.length() - 20.0 {
            let w = uniform(rng, cfg.cross_road_width) as f64;
            b.crossings.push((s - 0.5 * w, s + 0.5 * w));
            s += uniform(rng, cfg.intersection_spacing) as f64;
        }
        let sides: Vec<Side> = [1.0, -1.0]
            .iter()
            .map(|&sign| Side::generate(cfg, sign, route.length(), rng))
            .collect();
        let dashed_centre = rng.random::<bool>();
        build_ground(&mut b, &sides, lanes, dashed_centre);
        for side in &sides {
            populate_side(&mut b, side, road_half, rng);
        }
        add_traffic(&mut b, &sides, lanes, road_half, rng);
        let Builder {
            prims,
            materials,
            movers,
            crown,
            ..
        } = b;
        World {
            bvh: Bvh::new(prims),
            route,
            materials,
            movers,
            road_half_width: road_half,
            lane_width,
            lanes,
            crown,
        }
    }

    /// The moving objects' primitives at time `t` seconds (for a per-scan BVH).
    pub fn movers_at(&self, t: f64) -> Vec<Primitive> {
        let mut out = Vec::new();
        for m in &self.movers {
            let s = m.s0 + m.speed * t;
            if !(0.0..=self.route.length()).contains(&s) {
                continue;
            }
            let p = self.route.at(s);
            let yaw = (p.heading + if m.speed < 0.0 { std::f64::consts::PI } else { 0.0 }) as f32;
            let origin = self.route.point(s, m.lateral, m.dz + self.crown.dz(m.lateral));
            out.extend(m.parts.iter().zip(&m.materials).map(|(part, &id)| Primitive {
                shape: transform_shape(part, yaw, origin),
                id,
            }));
        }
        out
    }
}
