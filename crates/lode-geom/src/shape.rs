//! Analytic primitives and their exact ray intersections.
//!
//! Every intersection routine returns the smallest ray parameter `t` in `(T_MIN, t_max)` at
//! which the ray meets the surface, and the unit surface normal there, oriented towards the ray
//! origin (so `dot(normal, dir) <= 0`; LiDAR remission models want the incidence angle, not
//! the side). Rays are in metres; `dir` is a unit vector, so `t` is a distance.

/// Hits closer than this (metres) to the ray origin are ignored, so a ray that starts on a
/// surface does not hit that surface again.
pub const T_MIN: f32 = 1e-4;

/// A half-line `origin + t * dir`, `t >= 0`, with a unit direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    /// Start point, metres.
    pub origin: [f32; 3],
    /// Unit direction.
    pub dir: [f32; 3],
}

impl Ray {
    /// A ray from `origin` along `dir` (normalised here; `dir` must be non-zero).
    pub fn new(origin: [f32; 3], dir: [f32; 3]) -> Self {
        Self {
            origin,
            dir: normalize(dir),
        }
    }

    /// The point at distance `t`.
    #[inline]
    pub fn at(&self, t: f32) -> [f32; 3] {
        std::array::from_fn(|a| self.origin[a] + t * self.dir[a])
    }
}

/// The closest intersection of a ray with a set of primitives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance along the ray, metres.
    pub t: f32,
    /// Unit surface normal at the hit, facing the ray origin.
    pub normal: [f32; 3],
    /// The [`Primitive::id`] of the primitive that was hit (a material / object id).
    pub id: u32,
}

/// An axis-aligned bounding box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Lower corner.
    pub min: [f32; 3],
    /// Upper corner.
    pub max: [f32; 3],
}

impl Aabb {
    /// The empty box (union identity).
    pub const EMPTY: Self = Self {
        min: [f32::INFINITY; 3],
        max: [f32::NEG_INFINITY; 3],
    };

    /// The smallest box containing both.
    #[inline]
    pub fn union(&self, o: &Aabb) -> Aabb {
        Aabb {
            min: std::array::from_fn(|a| self.min[a].min(o.min[a])),
            max: std::array::from_fn(|a| self.max[a].max(o.max[a])),
        }
    }

    /// The smallest box containing `self` and point `p`.
    #[inline]
    pub fn grow(&self, p: [f32; 3]) -> Aabb {
        Aabb {
            min: std::array::from_fn(|a| self.min[a].min(p[a])),
            max: std::array::from_fn(|a| self.max[a].max(p[a])),
        }
    }

    /// Centre point.
    #[inline]
    pub fn centre(&self) -> [f32; 3] {
        std::array::from_fn(|a| 0.5 * (self.min[a] + self.max[a]))
    }

    /// Surface area (0 for the empty box).
    pub fn surface_area(&self) -> f32 {
        let e: [f32; 3] = std::array::from_fn(|a| (self.max[a] - self.min[a]).max(0.0));
        2.0 * (e[0] * e[1] + e[1] * e[2] + e[2] * e[0])
    }

    /// Whether `p` lies inside or on the box.
    pub fn contains(&self, p: [f32; 3]) -> bool {
        (0..3).all(|a| p[a] >= self.min[a] && p[a] <= self.max[a])
    }

    /// Slab test: the parameter interval `[t0, t1]` of the ray inside the box, clipped to
    /// `[0, t_max]`, or `None`. `inv_dir` is `1 / dir` per component (infinite for 0).
    #[inline]
    pub fn ray_interval(&self, origin: [f32; 3], inv_dir: [f32; 3], t_max: f32) -> Option<(f32, f32)> {
        let mut t0 = 0.0f32;
        let mut t1 = t_max;
        for a in 0..3 {
            let ta = (self.min[a] - origin[a]) * inv_dir[a];
            let tb = (self.max[a] - origin[a]) * inv_dir[a];
            // `f32::min`/`max` return the non-NaN operand, so a ray lying exactly in a slab
            // plane (0 * inf = NaN) does not poison the interval.
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
        (t0 <= t1).then_some((t0, t1))
    }
}

/// An analytic surface. Closed shapes (boxes, cylinders, spheres, ellipsoids) are hit from
/// outside and, for rays starting inside, from inside; planes and triangles are two-sided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// The infinite plane `dot(normal, x) = offset` (unit normal). Unbounded: a
    /// [`crate::Bvh`] tests planes against every ray.
    Plane {
        /// Unit normal.
        normal: [f32; 3],
        /// Signed distance of the plane from the origin along `normal`.
        offset: f32,
    },
    /// An axis-aligned box.
    Box(Aabb),
    /// A box with edges along the unit vectors `axes[0..3]` (rows; orthonormal), half edge
    /// lengths `half` along them, centred at `centre`.
    OrientedBox {
        /// Centre, metres.
        centre: [f32; 3],
        /// Half extents along `axes[0]`, `axes[1]`, `axes[2]`.
        half: [f32; 3],
        /// Orthonormal local axes in world coordinates, one per row.
        axes: [[f32; 3]; 3],
    },
    /// A capped cylinder with a vertical (z) axis: `base` is the centre of the bottom cap.
    Cylinder {
        /// Centre of the bottom cap.
        base: [f32; 3],
        /// Radius, metres.
        radius: f32,
        /// Height along +z, metres.
        height: f32,
    },
    /// A sphere.
    Sphere {
        /// Centre.
        centre: [f32; 3],
        /// Radius.
        radius: f32,
    },
    /// An axis-aligned ellipsoid `sum(((x - centre) / radii)^2) = 1`.
    Ellipsoid {
        /// Centre.
        centre: [f32; 3],
        /// Semi-axes along x, y, z.
        radii: [f32; 3],
    },
    /// A triangle (two-sided).
    Triangle([[f32; 3]; 3]),
}

impl Shape {
    /// An oriented box rotated by `yaw` radians about the vertical axis.
    pub fn oriented_box_yaw(centre: [f32; 3], half: [f32; 3], yaw: f32) -> Shape {
        let (s, c) = yaw.sin_cos();
        Shape::OrientedBox {
            centre,
            half,
            axes: [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]],
        }
    }

    /// Bounding box; `None` for unbounded shapes (planes).
    pub fn bounds(&self) -> Option<Aabb> {
        Some(match *self {
            Shape::Plane { .. } => return None,
            Shape::Box(b) => b,
            Shape::OrientedBox { centre, half, axes } => {
                let e: [f32; 3] =
                    std::array::from_fn(|w| (0..3).map(|l| (axes[l][w] * half[l]).abs()).sum::<f32>());
                Aabb {
                    min: std::array::from_fn(|a| centre[a] - e[a]),
                    max: std::array::from_fn(|a| centre[a] + e[a]),
                }
            }
            Shape::Cylinder { base, radius, height } => Aabb {
                min: [base[0] - radius, base[1] - radius, base[2]],
                max: [base[0] + radius, base[1] + radius, base[2] + height],
            },
            Shape::Sphere { centre, radius } => Aabb {
                min: centre.map(|c| c - radius),
                max: centre.map(|c| c + radius),
            },
            Shape::Ellipsoid { centre, radii } => Aabb {
                min: std::array::from_fn(|a| centre[a] - radii[a]),
                max: std::array::from_fn(|a| centre[a] + radii[a]),
            },
            Shape::Triangle(v) => Aabb::EMPTY.grow(v[0]).grow(v[1]).grow(v[2]),
        })
    }

    /// The closest intersection with `t` in `(T_MIN, t_max)`: distance and unit normal
    /// facing the ray origin.
    pub fn intersect(&self, ray: &Ray, t_max: f32) -> Option<(f32, [f32; 3])> {
        let (t, n) = match *self {
            Shape::Plane { normal, offset } => {
                let denom = dot(normal, ray.dir);
                if denom.abs() < 1e-12 {
                    return None;
                }
                ((offset - dot(normal, ray.origin)) / denom, normal)
            }
            Shape::Box(b) => box_hit(&b, ray.origin, ray.dir, t_max)?,
            Shape::OrientedBox { centre, half, axes } => {
                let rel = sub(ray.origin, centre);
                let o = [dot(axes[0], rel), dot(axes[1], rel), dot(axes[2], rel)];
                let d = [
                    dot(axes[0], ray.dir),
                    dot(axes[1], ray.dir),
                    dot(axes[2], ray.dir),
                ];
                let b = Aabb {
                    min: half.map(|h| -h),
                    max: half,
                };
                let (t, nl) = box_hit(&b, o, d, t_max)?;
                let n = std::array::from_fn(|w| (0..3).map(|l| axes[l][w] * nl[l]).sum());
                (t, n)
            }
            Shape::Cylinder { base, radius, height } => cylinder_hit(base, radius, height, ray, t_max)?,
            Shape::Sphere { centre, radius } => ellipsoid_hit(centre, [radius; 3], ray, t_max)?,
            Shape::Ellipsoid { centre, radii } => ellipsoid_hit(centre, radii, ray, t_max)?,
            Shape::Triangle(v) => triangle_hit(&v, ray)?,
        };
        if t.is_nan() || t <= T_MIN || t >= t_max {
            return None;
        }
        let n = normalize(n);
        let n = if dot(n, ray.dir) > 0.0 { n.map(|c| -c) } else { n };
        Some((t, n))
    }
}

/// A shape with an id (the caller's material or object index, returned in [`Hit::id`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Primitive {
    /// The geometry.
    pub shape: Shape,
    /// Returned in [`Hit::id`] when this primitive is hit.
    pub id: u32,
}

/// Triangles of a regular height field: `heights[i * ny + j]` is the surface height at
/// `(origin[0] + i * cell, origin[1] + j * cell)`, `nx * ny` samples, two triangles per cell.
/// Exact ray intersection with a piecewise-planar surface, through the BVH.
pub fn height_field_triangles(
    origin: [f32; 2],
    cell: f32,
    nx: usize,
    ny: usize,
    heights: &[f32],
    id: u32,
) -> Vec<Primitive> {
    assert_eq!(heights.len(), nx * ny, "height field: heights.len() != nx * ny");
    let p = |i: usize, j: usize| {
        [
            origin[0] + i as f32 * cell,
            origin[1] + j as f32 * cell,
            heights[i * ny + j],
        ]
    };
    let mut out = Vec::with_capacity(2 * nx.saturating_sub(1) * ny.saturating_sub(1));
    for i in 0..nx.saturating_sub(1) {
        for j in 0..ny.saturating_sub(1) {
            let (a, b, c, d) = (p(i, j), p(i + 1, j), p(i + 1, j + 1), p(i, j + 1));
            out.push(Primitive {
                shape: Shape::Triangle([a, b, c]),
                id,
            });
            out.push(Primitive {
                shape: Shape::Triangle([a, c, d]),
                id,
            });
        }
    }
    out
}

/// Slab intersection of a ray with a box: entry point, or the exit point for a ray that
/// starts inside. Normal is the face's axis with a sign (not yet oriented).
#[inline]
fn box_hit(b: &Aabb, o: [f32; 3], d: [f32; 3], t_max: f32) -> Option<(f32, [f32; 3])> {
    let mut t_near = f32::NEG_INFINITY;
    let mut t_far = f32::INFINITY;
    let mut near_axis = 0;
    let mut far_axis = 0;
    for a in 0..3 {
        if d[a].abs() < 1e-12 {
            if o[a] < b.min[a] || o[a] > b.max[a] {
                return None;
            }
            continue;
        }
        let inv = 1.0 / d[a];
        let (t0, t1) = {
            let ta = (b.min[a] - o[a]) * inv;
            let tb = (b.max[a] - o[a]) * inv;
            if ta < tb { (ta, tb) } else { (tb, ta) }
        };
        if t0 > t_near {
            t_near = t0;
            near_axis = a;
        }
        if t1 < t_far {
            t_far = t1;
            far_axis = a;
        }
    }
    if t_near > t_far || t_far <= T_MIN || t_near >= t_max {
        return None;
    }
    let (t, axis) = if t_near > T_MIN {
        (t_near, near_axis)
    } else {
        (t_far, far_axis)
    };
    let mut n = [0.0; 3];
    n[axis] = 1.0;
    Some((t, n))
}

fn cylinder_hit(base: [f32; 3], radius: f32, height: f32, ray: &Ray, t_max: f32) -> Option<(f32, [f32; 3])> {
    let (o, d) = (ray.origin, ray.dir);
    let mut best: Option<(f32, [f32; 3])> = None;
    let mut consider = |t: f32, n: [f32; 3]| {
        if t > T_MIN && t < t_max && best.is_none_or(|(bt, _)| t < bt) {
            best = Some((t, n));
        }
    };
    // Side: |(o + t d - base)_xy|^2 = r^2.
    let (ox, oy) = (o[0] - base[0], o[1] - base[1]);
    let a = d[0] * d[0] + d[1] * d[1];
    if a > 1e-12 {
        let b = ox * d[0] + oy * d[1];
        let c = ox * ox + oy * oy - radius * radius;
        let disc = b * b - a * c;
        if disc >= 0.0 {
            let sq = disc.sqrt();
            for t in [(-b - sq) / a, (-b + sq) / a] {
                let z = o[2] + t * d[2] - base[2];
                if (0.0..=height).contains(&z) {
                    consider(t, [ox + t * d[0], oy + t * d[1], 0.0]);
                }
            }
        }
    }
    // Caps.
    if d[2].abs() > 1e-12 {
        for (zc, nz) in [(base[2], -1.0), (base[2] + height, 1.0)] {
            let t = (zc - o[2]) / d[2];
            let (x, y) = (ox + t * d[0], oy + t * d[1]);
            if x * x + y * y <= radius * radius {
                consider(t, [0.0, 0.0, nz]);
            }
        }
    }
    best
}

fn ellipsoid_hit(centre: [f32; 3], radii: [f32; 3], ray: &Ray, t_max: f32) -> Option<(f32, [f32; 3])> {
    // Scale space so the ellipsoid is the unit sphere; t is unchanged by the scaling.
    let o: [f32; 3] = std::array::from_fn(|a| (ray.origin[a] - centre[a]) / radii[a]);
    let d: [f32; 3] = std::array::from_fn(|a| ray.dir[a] / radii[a]);
    let a = dot(d, d);
    let b = dot(o, d);
    let c = dot(o, o) - 1.0;
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    let sq = disc.sqrt();
    let t = [(-b - sq) / a, (-b + sq) / a]
        .into_iter()
        .find(|&t| t > T_MIN && t < t_max)?;
    let p = ray.at(t);
    let n = std::array::from_fn(|k| (p[k] - centre[k]) / (radii[k] * radii[k]));
    Some((t, n))
}

/// Möller-Trumbore, two-sided.
fn triangle_hit(v: &[[f32; 3]; 3], ray: &Ray) -> Option<(f32, [f32; 3])> {
    let e1 = sub(v[1], v[0]);
    let e2 = sub(v[2], v[0]);
    let p = cross(ray.dir, e2);
    let det = dot(e1, p);
    if det.abs() < 1e-12 {
        return None;
    }
    let inv = 1.0 / det;
    let s = sub(ray.origin, v[0]);
    let u = dot(s, p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = cross(s, e1);
    let w = dot(ray.dir, q) * inv;
    if w < 0.0 || u + w > 1.0 {
        return None;
    }
    Some((dot(e2, q) * inv, cross(e1, e2)))
}

#[inline]
pub(crate) fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline]
fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[inline]
fn normalize(v: [f32; 3]) -> [f32; 3] {
    let n = dot(v, v).sqrt();
    if n > 0.0 { v.map(|c| c / n) } else { v }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn hit(s: Shape, o: [f32; 3], d: [f32; 3]) -> Option<(f32, [f32; 3])> {
        s.intersect(&Ray::new(o, d), 1e9)
    }

    /// Residual of the implicit surface equation at the hit point, for each closed shape.
    #[test]
    fn hits_lie_on_the_surface_and_match_analytic_distances() {
        // Plane z = -1.73 seen from 1.73 m up at 45 degrees down: distance 1.73 * sqrt(2).
        let plane = Shape::Plane {
            normal: [0.0, 0.0, 1.0],
            offset: -1.73,
        };
        let (t, n) = hit(plane, [0.0; 3], [1.0, 0.0, -1.0]).unwrap();
        assert_relative_eq!(t, 1.73 * 2f32.sqrt(), epsilon = 1e-5);
        assert_eq!(n, [0.0, 0.0, 1.0]);
        assert!(hit(plane, [0.0; 3], [1.0, 0.0, 0.0]).is_none());
        assert!(hit(plane, [0.0; 3], [1.0, 0.0, 1.0]).is_none());

        // Sphere radius 2 at x = 10: front face at 8, back face at 12 from inside.
        let sphere = Shape::Sphere {
            centre: [10.0, 0.0, 0.0],
            radius: 2.0,
        };
        let (t, n) = hit(sphere, [0.0; 3], [1.0, 0.0, 0.0]).unwrap();
        assert_relative_eq!(t, 8.0, epsilon = 1e-5);
        assert_relative_eq!(n[0], -1.0, epsilon = 1e-6);
        let (t, _) = hit(sphere, [10.0, 0.0, 0.0], [1.0, 0.0, 0.0]).unwrap();
        assert_relative_eq!(t, 2.0, epsilon = 1e-5);

        // Ellipsoid: along y the semi-axis is 3.
        let ell = Shape::Ellipsoid {
            centre: [0.0, 10.0, 1.0],
            radii: [1.0, 3.0, 0.5],
        };
        let (t, _) = hit(ell, [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]).unwrap();
        assert_relative_eq!(t, 7.0, epsilon = 1e-5);

        // Vertical cylinder (a pole) radius 0.1 at (5, 0): side at 4.9; from above: cap.
        let cyl = Shape::Cylinder {
            base: [5.0, 0.0, -1.0],
            radius: 0.1,
            height: 4.0,
        };
        let (t, n) = hit(cyl, [0.0; 3], [1.0, 0.0, 0.0]).unwrap();
        assert_relative_eq!(t, 4.9, epsilon = 1e-5);
        assert_relative_eq!(n[0], -1.0, epsilon = 1e-5);
        let (t, n) = hit(cyl, [5.0, 0.0, 10.0], [0.0, 0.0, -1.0]).unwrap();
        assert_relative_eq!(t, 7.0, epsilon = 1e-5);
        assert_eq!(n, [0.0, 0.0, 1.0]);
        assert!(hit(cyl, [0.0, 0.0, 3.5], [1.0, 0.0, 0.0]).is_none());

        // Boxes: axis-aligned and the same box rotated 90 degrees (same answer).
        let b = Aabb {
            min: [4.0, -1.0, -1.0],
            max: [6.0, 1.0, 2.0],
        };
        let (t, _) = hit(Shape::Box(b), [0.0; 3], [1.0, 0.0, 0.0]).unwrap();
        assert_relative_eq!(t, 4.0, epsilon = 1e-6);
        let obb = Shape::oriented_box_yaw([5.0, 0.0, 0.5], [1.0, 1.0, 1.5], std::f32::consts::FRAC_PI_2);
        let (t, _) = hit(obb, [0.0; 3], [1.0, 0.0, 0.0]).unwrap();
        assert_relative_eq!(t, 4.0, epsilon = 1e-5);
        // 45 degrees: the corner is at distance 5 - sqrt(2).
        let obb = Shape::oriented_box_yaw([5.0, 0.0, 0.0], [1.0, 1.0, 1.0], std::f32::consts::FRAC_PI_4);
        let (t, _) = hit(obb, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]).unwrap();
        assert_relative_eq!(t, 5.0 - 2f32.sqrt(), epsilon = 1e-5);

        // Triangle: hit inside, miss outside, two-sided.
        let tri = Shape::Triangle([[3.0, -1.0, -1.0], [3.0, 1.0, -1.0], [3.0, 0.0, 1.0]]);
        let (t, n) = hit(tri, [0.0; 3], [1.0, 0.0, 0.0]).unwrap();
        assert_relative_eq!(t, 3.0, epsilon = 1e-6);
        assert!(n[0] < 0.0);
        let (_, n) = hit(tri, [6.0, 0.0, 0.0], [-1.0, 0.0, 0.0]).unwrap();
        assert!(n[0] > 0.0);
        assert!(hit(tri, [0.0, 0.0, 0.9], [1.0, 0.5, 0.0]).is_none());
    }

    #[test]
    fn random_rays_hit_points_satisfy_surface_equations() {
        // A small LCG keeps this crate free of a rand dependency.
        let mut state = 12345u64;
        let mut rnd = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 33) as f32) / (1u64 << 31) as f32
        };
        let ell = Shape::Ellipsoid {
            centre: [0.5, -0.2, 0.3],
            radii: [1.5, 0.7, 1.1],
        };
        let cyl = Shape::Cylinder {
            base: [0.0, 0.0, -1.0],
            radius: 0.8,
            height: 2.0,
        };
        let mut hits = 0;
        for _ in 0..2000 {
            let o = [rnd() * 8.0 - 4.0, rnd() * 8.0 - 4.0, rnd() * 8.0 - 4.0];
            let target = [rnd() - 0.5, rnd() - 0.5, rnd() - 0.5];
            let d = [target[0] - o[0], target[1] - o[1], target[2] - o[2]];
            let ray = Ray::new(o, d);
            if let Some((t, n)) = ell.intersect(&ray, 1e9) {
                let p = ray.at(t);
                let f: f32 = (0..3)
                    .map(|a| ((p[a] - [0.5, -0.2, 0.3][a]) / [1.5, 0.7, 1.1][a]).powi(2))
                    .sum();
                assert_relative_eq!(f, 1.0, epsilon = 1e-3);
                assert!(dot(n, ray.dir) <= 0.0);
                hits += 1;
            }
            if let Some((t, _)) = cyl.intersect(&ray, 1e9) {
                let p = ray.at(t);
                let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
                let on_side = (r - 0.8).abs() < 1e-3 && p[2] >= -1.0 - 1e-3 && p[2] <= 1.0 + 1e-3;
                let on_cap = r <= 0.8 + 1e-3 && ((p[2] + 1.0).abs() < 1e-3 || (p[2] - 1.0).abs() < 1e-3);
                assert!(on_side || on_cap, "cylinder hit off surface: {p:?}");
            }
        }
        assert!(hits > 500, "too few hits ({hits}) for a meaningful test");
    }

    #[test]
    fn height_field_is_hit_at_its_height() {
        // A plane tilted along x: h = 0.1 x, sampled on a 1 m grid.
        let (nx, ny) = (11, 5);
        let heights: Vec<f32> = (0..nx * ny).map(|k| 0.1 * (k / ny) as f32).collect();
        let tris = height_field_triangles([0.0, -2.0], 1.0, nx, ny, &heights, 7);
        assert_eq!(tris.len(), 2 * 10 * 4);
        let ray = Ray::new([5.3, 0.2, 10.0], [0.0, 0.0, -1.0]);
        let t = tris
            .iter()
            .filter_map(|p| p.shape.intersect(&ray, 1e9).map(|h| h.0))
            .fold(f32::INFINITY, f32::min);
        assert_relative_eq!(10.0 - t, 0.53, epsilon = 1e-5);
    }
}
