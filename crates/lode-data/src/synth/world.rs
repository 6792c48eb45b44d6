//! The procedural street scene: a road route with lanes, curbs, sidewalks, parking strips and
//! intersections, terrain beyond, and the things that stand along it, all as analytic
//! primitives in one static BVH, plus the moving objects, placed per scan time.
//!
//! Coordinates: the world frame has z up; the route starts at the origin heading along +x.
//! Lateral offsets `l` are measured from the route centreline, positive to the left.

use lode_geom::{Bvh, Primitive, Shape};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::classes::{base_remission, class, has_instances, moving_class};
use super::config::{Range, WorldConfig};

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

/// Route sampling step, metres.
const STEP: f64 = 0.5;

/// The road centreline: planar curve with gentle slopes.
#[derive(Debug, Clone)]
pub struct Route {
    /// (x, y, heading) every `STEP` metres of arc length.
    samples: Vec<[f64; 3]>,
    /// Elevation z(s) = sum a sin(2 pi s / L + phase): (a, L, phase).
    waves: Vec<[f64; 3]>,
}

/// A point of the centreline.
#[derive(Debug, Clone, Copy)]
pub struct RoutePoint {
    /// Position.
    pub x: f64,
    /// Position.
    pub y: f64,
    /// Road surface height at the centreline.
    pub z: f64,
    /// Heading (radians from +x).
    pub heading: f64,
    /// Longitudinal grade dz/ds.
    pub grade: f64,
    /// Signed curvature (1/m, positive turning left).
    pub curvature: f64,
}

impl Route {
    fn generate(cfg: &WorldConfig, length: f64, rng: &mut ChaCha8Rng) -> Route {
        let n = (length / STEP).ceil() as usize + 2;
        // Curvature profile: segments of constant curvature with 15 m linear transitions, so
        // the heading is smooth (no kinks a real road would not have).
        let mut kappa = Vec::with_capacity(n);
        let mut prev = 0.0f64;
        let mut heading_budget = 0.0f64;
        while kappa.len() < n {
            let len = uniform(rng, cfg.segment_length) as f64;
            let target = if rng.random::<f32>() < cfg.curve_probability {
                let r = uniform(rng, cfg.curve_radius) as f64;
                // Turn back towards the initial direction when the route has turned far.
                let sign = if heading_budget > 0.5 {
                    -1.0
                } else if heading_budget < -0.5 || rng.random::<bool>() {
                    1.0
                } else {
                    -1.0
                };
                sign / r
            } else {
                0.0
            };
            let m = (len / STEP) as usize;
            let ramp = ((15.0 / STEP) as usize).min(m / 2).max(1);
            for i in 0..m {
                let k = if i < ramp {
                    prev + (target - prev) * (i as f64 / ramp as f64)
                } else {
                    target
                };
                kappa.push(k);
                heading_budget += k * STEP;
            }
            prev = target;
        }
        kappa.truncate(n);
        let mut samples = Vec::with_capacity(n);
        let (mut x, mut y, mut h) = (0.0f64, 0.0f64, 0.0f64);
        for k in &kappa {
            samples.push([x, y, h]);
            // Midpoint integration of the heading.
            let hm = h + 0.5 * k * STEP;
            x += hm.cos() * STEP;
            y += hm.sin() * STEP;
            h += k * STEP;
        }
        let waves = (0..2)
            .map(|_| {
                let l = rng.random_range(150.0..450.0f64);
                // Amplitude so the two waves together never exceed the grade limit.
                let a =
                    cfg.max_grade as f64 * l / (2.0 * std::f64::consts::PI) * rng.random_range(0.2..0.5f64);
                [a, l, rng.random_range(0.0..std::f64::consts::TAU)]
            })
            .collect();
        Route { samples, waves }
    }

    /// Arc length covered.
    pub fn length(&self) -> f64 {
        (self.samples.len() - 1) as f64 * STEP
    }

    /// The centreline at arc length `s` (clamped to the route).
    pub fn at(&self, s: f64) -> RoutePoint {
        let s = s.clamp(0.0, self.length());
        let i = ((s / STEP) as usize).min(self.samples.len() - 2);
        let f = s / STEP - i as f64;
        let (a, b) = (self.samples[i], self.samples[i + 1]);
        let mut z = 0.0;
        let mut grade = 0.0;
        for w in &self.waves {
            let ph = std::f64::consts::TAU * s / w[1] + w[2];
            z += w[0] * ph.sin();
            grade += w[0] * std::f64::consts::TAU / w[1] * ph.cos();
        }
        RoutePoint {
            x: a[0] + f * (b[0] - a[0]),
            y: a[1] + f * (b[1] - a[1]),
            z,
            heading: a[2] + f * (b[2] - a[2]),
            grade,
            curvature: (b[2] - a[2]) / STEP,
        }
    }

    /// World point at arc length `s`, lateral offset `l` (left positive), height `dz` above
    /// the centreline's road surface.
    pub fn point(&self, s: f64, l: f64, dz: f64) -> [f32; 3] {
        let p = self.at(s);
        [
            (p.x - l * p.heading.sin()) as f32,
            (p.y + l * p.heading.cos()) as f32,
            (p.z + dz) as f32,
        ]
    }
}

/// What lines one side of the road over a stretch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Zone {
    /// Buildings, gaps with fences.
    Built,
    /// Trees and bushes on grass.
    Park,
    /// Open grass.
    Open,
}

#[derive(Debug, Clone, Copy)]
struct Stretch {
    s0: f64,
    s1: f64,
    zone: Zone,
    parking: bool,
    trees: bool,
    hedge: bool,
}

/// The fixed cross-section of one side (left +1 or right -1).
#[derive(Debug, Clone)]
struct Side {
    sign: f64,
    curb_height: f64,
    sidewalk_width: f64,
    stretches: Vec<Stretch>,
    /// Random phases of this side's terrain undulation.
    phases: [f64; 4],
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

struct Builder<'a> {
    cfg: &'a WorldConfig,
    route: &'a Route,
    prims: Vec<Primitive>,
    materials: Vec<Material>,
    movers: Vec<Mover>,
    next_instance: u16,
    /// (start, end) of every intersection along the route.
    crossings: Vec<(f64, f64)>,
    crown: Crown,
}

impl Builder<'_> {
    fn material(&mut self, class: u16, remission: f32) -> u32 {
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
    fn material_like(&mut self, m: u32, class: u16) -> u32 {
        let like = self.materials[m as usize];
        self.materials.push(Material { class, ..like });
        (self.materials.len() - 1) as u32
    }

    fn varied_material(&mut self, rng: &mut ChaCha8Rng, class: u16, spread: f32) -> u32 {
        let r = base_remission(class) * (1.0 + spread * (rng.random::<f32>() * 2.0 - 1.0));
        self.material(class, r)
    }

    fn in_crossing(&self, s: f64, margin: f64) -> bool {
        self.crossings
            .iter()
            .any(|&(a, b)| s > a - margin && s < b + margin)
    }

    /// Places `parts` (local frame: x along the road, y to the left, z up from the ground)
    /// standing at (s, l) with its ground `dz` above the road, turned by `yaw` from the road
    /// direction.
    fn place(&mut self, parts: &[Shape], material: u32, s: f64, l: f64, dz: f64, yaw: f64) {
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
fn transform_shape(shape: &Shape, yaw: f32, origin: [f32; 3]) -> Shape {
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

/// A box in local coordinates from its x, y, z extents.
fn lbox(x: [f32; 2], y: [f32; 2], z: [f32; 2]) -> Shape {
    Shape::Box(lode_geom::Aabb {
        min: [x[0], y[0], z[0]],
        max: [x[1], y[1], z[1]],
    })
}

/// Vehicle parts, local frame, wheels included (so rays do not pass freely under the body).
fn vehicle(rng: &mut ChaCha8Rng, class: u16) -> Vec<Shape> {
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
fn person(rng: &mut ChaCha8Rng, base: f32) -> Vec<Shape> {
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
            .map(|&sign| {
                let mut stretches = Vec::new();
                let mut s0 = 0.0;
                while s0 < route.length() {
                    let s1 = s0 + rng.random_range(30.0..110.0);
                    let u: f32 = rng.random();
                    let zone = if u < cfg.building_probability {
                        Zone::Built
                    } else if u < cfg.building_probability + 0.8 * (1.0 - cfg.building_probability) {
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
            })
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

/// Heights of a side's profile: the terrain undulation at (s, l), zero at the sidewalk edge.
fn terrain_dz(side: &Side, roughness: f64, s: f64, l_out: f64) -> f64 {
    let ph = side.phases;
    let n = (s / 9.0 + ph[0]).sin() * (l_out / 6.0 + ph[1]).sin()
        + 0.6 * (s / 4.3 + l_out / 3.1 + ph[2]).sin()
        + 0.4 * (s / 23.0 + ph[3]).sin();
    roughness * n * (l_out / 4.0).min(1.0)
}

/// The ground: road with lane markings, parking strips, curbs, sidewalks and terrain, as one
/// triangulated surface per side. Profiles are sampled every metre along the route, with
/// duplicated stations at intersection boundaries so curbs there are vertical too.
fn build_ground(b: &mut Builder<'_>, sides: &[Side], lanes: u32, dashed_centre: bool) {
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

/// Buildings, fences, hedges, trees, poles, signs, parked vehicles and street furniture of
/// one side.
fn populate_side(b: &mut Builder<'_>, side: &Side, road_half: f64, rng: &mut ChaCha8Rng) {
    let cfg = b.cfg;
    let sg = side.sign;
    let lc = road_half + cfg.parking_width as f64; // curb line
    let ls = lc + side.sidewalk_width; // back of the sidewalk
    let h = side.curb_height;
    let len = b.route.length();
    let terrain = |s: f64, l: f64| h + terrain_dz(side, cfg.terrain_roughness as f64, s, l - ls);
    for st in &side.stretches {
        let s_end = st.s1.min(len);
        match st.zone {
            Zone::Built => {
                let setback_extra = if st.hedge { 2.0 } else { 0.0 };
                let mut s = st.s0 + uniform(rng, cfg.building_gap) as f64;
                let mut prev_end = st.s0;
                while s < s_end {
                    let bl = uniform(rng, cfg.building_length) as f64;
                    let (a, e) = (s, (s + bl).min(s_end));
                    if e - a < 5.0 {
                        break;
                    }
                    if b.in_crossing(a, 3.0) || b.in_crossing(e, 3.0) || b.in_crossing(0.5 * (a + e), 3.0) {
                        s += 4.0;
                        continue;
                    }
                    let mid = 0.5 * (a + e);
                    let kappa = b.route.at(mid).curvature.abs();
                    // On a curve a straight facade bulges towards the road by the sagitta.
                    let sag = (e - a).powi(2) * kappa / 8.0;
                    let setback = uniform(rng, cfg.building_setback) as f64 + setback_extra + sag + 0.3;
                    let depth = uniform(rng, cfg.building_depth);
                    let height = uniform(rng, cfg.building_height);
                    let l_front = ls + setback;
                    let m = b.varied_material(rng, class::BUILDING, 0.35);
                    let hl = 0.5 * (e - a) as f32;
                    let mut parts = vec![lbox([-hl, hl], [0.0, depth], [-1.0, height])];
                    if rng.random::<f32>() < 0.3 {
                        // An L-shaped footprint: a wing towards the road on one end.
                        let wl = rng.random_range(0.25..0.5f32) * hl * 2.0;
                        let wd = rng.random_range(2.0..(setback as f32 - 0.3).clamp(2.1, 5.0));
                        if (setback as f32) > wd + 0.5 {
                            parts.push(lbox([hl - wl, hl], [-wd, 0.0], [-1.0, height.min(8.0)]));
                        }
                    }
                    // Local y points away from the road: flip for the right side.
                    let parts: Vec<Shape> = if sg < 0.0 {
                        parts.iter().map(mirror_y).collect()
                    } else {
                        parts
                    };
                    // Fence or wall in the gap before this building.
                    if a - prev_end > 2.0 && rng.random::<f32>() < cfg.fence_probability {
                        add_fence(
                            b,
                            rng,
                            prev_end + 0.3,
                            a - 0.3,
                            sg * (ls + 0.3),
                            terrain(0.5 * (a + prev_end), ls + 0.3),
                        );
                    }
                    b.place(&parts, m, mid, sg * l_front, terrain(mid, l_front) - 0.3, 0.0);
                    // Front-yard shrubs between the sidewalk and the facade.
                    if setback > 2.5 && rng.random::<f32>() < cfg.yard_shrub_probability {
                        for _ in 0..rng.random_range(2..7) {
                            let bs = rng.random_range(a..e);
                            let r = rng.random_range(0.5..1.3f32);
                            let bl = ls + rng.random_range(0.6..(setback - 0.6).max(0.7));
                            let mv = b.varied_material(rng, class::VEGETATION, 0.2);
                            let bush = Shape::Ellipsoid {
                                centre: [0.0, 0.0, 0.6 * r],
                                radii: [r * rng.random_range(0.8..1.8), r, r],
                            };
                            b.place(&[bush], mv, bs, sg * bl, terrain(bs, bl), 0.0);
                        }
                    }
                    prev_end = e;
                    s = e + uniform(rng, cfg.building_gap) as f64;
                }
            }
            Zone::Park | Zone::Open => {
                let density = if st.zone == Zone::Park { 0.07 } else { 0.012 };
                let n = ((s_end - st.s0) * density * rng.random_range(0.5..1.5)) as usize;
                for _ in 0..n {
                    let s = rng.random_range(st.s0..s_end.max(st.s0 + 1.0));
                    let l = ls + rng.random_range(2.5..40.0);
                    if b.in_crossing(s, 4.0) {
                        continue;
                    }
                    add_tree(b, rng, s, sg * l, terrain(s, l) - 0.2);
                }
                let nb = ((s_end - st.s0) * density * 1.5 * rng.random_range(0.5..1.5)) as usize;
                for _ in 0..nb {
                    let s = rng.random_range(st.s0..s_end.max(st.s0 + 1.0));
                    let l = ls + rng.random_range(1.5..30.0);
                    if b.in_crossing(s, 3.0) {
                        continue;
                    }
                    let r = rng.random_range(0.5..1.6f32);
                    let m = b.varied_material(rng, class::VEGETATION, 0.2);
                    let bush = Shape::Ellipsoid {
                        centre: [0.0, 0.0, 0.5 * r],
                        radii: [r * rng.random_range(0.8..1.6), r, r * 0.8],
                    };
                    b.place(&[bush], m, s, sg * l, terrain(s, l), 0.0);
                }
                if st.zone == Zone::Park && rng.random::<f32>() < 0.3 {
                    // A park fence along the sidewalk.
                    add_fence(
                        b,
                        rng,
                        st.s0 + 1.0,
                        s_end - 1.0,
                        sg * (ls + 0.4),
                        terrain(st.s0, ls + 0.4),
                    );
                }
            }
        }
        // Hedges along the back of the sidewalk.
        if st.hedge {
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
                        terrain(0.5 * (s + e), l),
                        0.0,
                    );
                }
                s = e + rng.random_range(1.0..4.0);
            }
        }
        // Street trees on the sidewalk, near the curb.
        if st.trees {
            let mut s = st.s0 + uniform(rng, cfg.tree_spacing) as f64 * 0.5;
            while s < s_end {
                if !b.in_crossing(s, 3.0) {
                    add_tree(b, rng, s, sg * (lc + 0.8), h);
                }
                s += uniform(rng, cfg.tree_spacing) as f64;
            }
        }
        // Parked vehicles on the parking strip.
        if st.parking {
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
                    b.place(&parts, m, centre, sg * l, 0.0, yaw);
                }
                s += vlen as f64 + rng.random_range(0.6..3.0);
            }
        }
        // Lamp poles and traffic signs by the curb.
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
        // Parked two-wheelers and street furniture on the sidewalk.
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
}

fn sorted2(a: f32, b: f32) -> [f32; 2] {
    if a <= b { [a, b] } else { [b, a] }
}

/// Mirrors a local shape across y = 0 (right-side objects are left-side ones mirrored).
fn mirror_y(s: &Shape) -> Shape {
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

fn add_fence(b: &mut Builder<'_>, rng: &mut ChaCha8Rng, s0: f64, s1: f64, l: f64, dz: f64) {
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

fn add_tree(b: &mut Builder<'_>, rng: &mut ChaCha8Rng, s: f64, l: f64, dz: f64) {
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

fn add_sign(b: &mut Builder<'_>, rng: &mut ChaCha8Rng, s: f64, l: f64, dz: f64) {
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

/// Moving vehicles, cyclists and pedestrians, and standing pedestrians.
fn add_traffic(b: &mut Builder<'_>, sides: &[Side], lanes: u32, road_half: f64, rng: &mut ChaCha8Rng) {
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
