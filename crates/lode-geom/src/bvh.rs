//! A bounding volume hierarchy over [`Primitive`]s: binned surface-area-heuristic build,
//! closest-hit ray queries.

use crate::shape::{Aabb, Hit, Primitive, Ray};

/// Primitives per leaf at most (a leaf is also made when splitting does not pay).
const MAX_LEAF: usize = 4;
/// Centroid bins per axis for the surface-area heuristic.
const BINS: usize = 16;

#[derive(Debug, Clone, Copy)]
struct Node {
    bounds: Aabb,
    /// Leaf: index of the first primitive; inner node: index of the left child (the right
    /// child is `start + 1`).
    start: u32,
    /// Number of primitives of a leaf; 0 for an inner node.
    count: u32,
}

/// A bounding volume hierarchy. Bounded primitives live in the tree; unbounded ones
/// ([`crate::Shape::Plane`]) are kept aside and tested against every ray.
///
/// The build is deterministic (no randomness, no hash maps), so the same primitives give the
/// same tree and the same hits.
#[derive(Debug, Clone)]
pub struct Bvh {
    nodes: Vec<Node>,
    prims: Vec<Primitive>,
    unbounded: Vec<Primitive>,
}

impl Bvh {
    /// Builds the hierarchy.
    pub fn new(primitives: Vec<Primitive>) -> Self {
        let (bounded, unbounded): (Vec<_>, Vec<_>) =
            primitives.into_iter().partition(|p| p.shape.bounds().is_some());
        let mut items: Vec<(Aabb, [f32; 3], Primitive)> = bounded
            .into_iter()
            .map(|p| {
                let b = p.shape.bounds().expect("partitioned");
                (b, b.centre(), p)
            })
            .collect();
        let mut nodes = Vec::with_capacity(2 * items.len() / MAX_LEAF + 1);
        if !items.is_empty() {
            nodes.push(Node {
                bounds: Aabb::EMPTY,
                start: 0,
                count: 0,
            });
            // Explicit stack of (node index, item range) to stay off the call stack.
            let mut stack = vec![(0usize, 0usize, items.len())];
            while let Some((ni, lo, hi)) = stack.pop() {
                let slice = &mut items[lo..hi];
                let bounds = slice.iter().fold(Aabb::EMPTY, |b, it| b.union(&it.0));
                let split = if slice.len() <= MAX_LEAF {
                    None
                } else {
                    sah_split(slice, &bounds)
                };
                match split {
                    None => {
                        nodes[ni] = Node {
                            bounds,
                            start: lo as u32,
                            count: (hi - lo) as u32,
                        };
                    }
                    Some(mid) => {
                        let left = nodes.len();
                        nodes.push(Node {
                            bounds: Aabb::EMPTY,
                            start: 0,
                            count: 0,
                        });
                        nodes.push(Node {
                            bounds: Aabb::EMPTY,
                            start: 0,
                            count: 0,
                        });
                        nodes[ni] = Node {
                            bounds,
                            start: left as u32,
                            count: 0,
                        };
                        stack.push((left + 1, lo + mid, hi));
                        stack.push((left, lo, lo + mid));
                    }
                }
            }
        }
        Self {
            nodes,
            prims: items.into_iter().map(|it| it.2).collect(),
            unbounded,
        }
    }

    /// Number of primitives (bounded and unbounded).
    pub fn len(&self) -> usize {
        self.prims.len() + self.unbounded.len()
    }

    /// Whether there are no primitives.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Bounds of the bounded primitives (`Aabb::EMPTY` if none).
    pub fn bounds(&self) -> Aabb {
        self.nodes.first().map_or(Aabb::EMPTY, |n| n.bounds)
    }

    /// The closest hit with `t` in `(T_MIN, t_max)`.
    pub fn intersect(&self, ray: &Ray, t_max: f32) -> Option<Hit> {
        let mut best_t = t_max;
        let mut best: Option<Hit> = None;
        for p in &self.unbounded {
            if let Some((t, normal)) = p.shape.intersect(ray, best_t) {
                best_t = t;
                best = Some(Hit { t, normal, id: p.id });
            }
        }
        if self.nodes.is_empty() {
            return best;
        }
        let inv: [f32; 3] = ray.dir.map(|d| 1.0 / d);
        if self.nodes[0]
            .bounds
            .ray_interval(ray.origin, inv, best_t)
            .is_none()
        {
            return best;
        }
        let mut stack = [0u32; 64];
        let mut sp = 1usize;
        while sp > 0 {
            sp -= 1;
            let node = &self.nodes[stack[sp] as usize];
            if node.count > 0 {
                let s = node.start as usize;
                for p in &self.prims[s..s + node.count as usize] {
                    if let Some((t, normal)) = p.shape.intersect(ray, best_t) {
                        best_t = t;
                        best = Some(Hit { t, normal, id: p.id });
                    }
                }
                continue;
            }
            let l = node.start as usize;
            let tl = self.nodes[l].bounds.ray_interval(ray.origin, inv, best_t);
            let tr = self.nodes[l + 1].bounds.ray_interval(ray.origin, inv, best_t);
            // Push the far child first so the near one is visited first and shrinks best_t.
            match (tl, tr) {
                (Some(a), Some(b)) => {
                    let (near, far) = if a.0 <= b.0 { (l, l + 1) } else { (l + 1, l) };
                    stack[sp] = far as u32;
                    stack[sp + 1] = near as u32;
                    sp += 2;
                }
                (Some(_), None) => {
                    stack[sp] = l as u32;
                    sp += 1;
                }
                (None, Some(_)) => {
                    stack[sp] = (l + 1) as u32;
                    sp += 1;
                }
                (None, None) => {}
            }
        }
        best
    }
}

/// Binned SAH: partitions `items` in place and returns the split position, or `None` when a
/// leaf is cheaper (or all centroids coincide).
fn sah_split(items: &mut [(Aabb, [f32; 3], Primitive)], bounds: &Aabb) -> Option<usize> {
    let cb = items.iter().fold(Aabb::EMPTY, |b, it| b.grow(it.1));
    let mut best: Option<(f32, usize, f32)> = None; // (cost, axis, split coordinate)
    for axis in 0..3 {
        let (lo, hi) = (cb.min[axis], cb.max[axis]);
        if hi - lo <= 1e-9 {
            continue;
        }
        let scale = BINS as f32 / (hi - lo);
        let bin_of = |c: f32| (((c - lo) * scale) as usize).min(BINS - 1);
        let mut bb = [Aabb::EMPTY; BINS];
        let mut cnt = [0usize; BINS];
        for it in items.iter() {
            let b = bin_of(it.1[axis]);
            bb[b] = bb[b].union(&it.0);
            cnt[b] += 1;
        }
        // Sweep from the right to get the right-side areas, then from the left.
        let mut right_area = [0.0f32; BINS];
        let mut right_cnt = [0usize; BINS];
        let mut acc = Aabb::EMPTY;
        let mut n = 0;
        for b in (1..BINS).rev() {
            acc = acc.union(&bb[b]);
            n += cnt[b];
            right_area[b] = acc.surface_area();
            right_cnt[b] = n;
        }
        let mut acc = Aabb::EMPTY;
        let mut n = 0;
        for b in 0..BINS - 1 {
            acc = acc.union(&bb[b]);
            n += cnt[b];
            if n == 0 || right_cnt[b + 1] == 0 {
                continue;
            }
            let cost = acc.surface_area() * n as f32 + right_area[b + 1] * right_cnt[b + 1] as f32;
            if best.is_none_or(|(c, _, _)| cost < c) {
                best = Some((cost, axis, lo + (b + 1) as f32 / scale));
            }
        }
    }
    let (cost, axis, split) = best?;
    // Leaf cost: intersecting every primitive (relative to one box test per primitive).
    let leaf_cost = bounds.surface_area() * items.len() as f32;
    if cost >= leaf_cost && items.len() <= 2 * MAX_LEAF {
        return None;
    }
    // Partition by the same binning used for the cost, so the split matches it exactly.
    let (lo, hi) = (cb.min[axis], cb.max[axis]);
    let scale = BINS as f32 / (hi - lo);
    let split_bin = (((split - lo) * scale).round() as usize).clamp(1, BINS - 1);
    let mut mid = 0;
    for i in 0..items.len() {
        let b = (((items[i].1[axis] - lo) * scale) as usize).min(BINS - 1);
        if b < split_bin {
            items.swap(i, mid);
            mid += 1;
        }
    }
    (mid > 0 && mid < items.len()).then_some(mid)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shape::Shape;

    fn lcg(state: &mut u64) -> f32 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*state >> 33) as f32) / (1u64 << 31) as f32
    }

    /// The BVH must return exactly the closest hit of a brute-force loop over all primitives.
    #[test]
    fn bvh_matches_brute_force() {
        let mut s = 7u64;
        let mut prims = Vec::new();
        for i in 0..600u32 {
            let c = [
                lcg(&mut s) * 40.0 - 20.0,
                lcg(&mut s) * 40.0 - 20.0,
                lcg(&mut s) * 6.0 - 2.0,
            ];
            let r = 0.1 + lcg(&mut s);
            let shape = match i % 6 {
                0 => Shape::Sphere { centre: c, radius: r },
                1 => Shape::Box(Aabb {
                    min: c.map(|v| v - r),
                    max: c.map(|v| v + 0.5 * r),
                }),
                2 => Shape::oriented_box_yaw(c, [r, 0.3 * r, 0.7 * r], lcg(&mut s) * 6.0),
                3 => Shape::Cylinder {
                    base: c,
                    radius: 0.2 * r,
                    height: 3.0 * r,
                },
                4 => Shape::Ellipsoid {
                    centre: c,
                    radii: [r, 2.0 * r, 0.5 * r],
                },
                _ => Shape::Triangle([c, [c[0] + r, c[1], c[2]], [c[0], c[1] + r, c[2] + r]]),
            };
            prims.push(Primitive { shape, id: i });
        }
        prims.push(Primitive {
            shape: Shape::Plane {
                normal: [0.0, 0.0, 1.0],
                offset: -2.5,
            },
            id: 9999,
        });
        let bvh = Bvh::new(prims.clone());
        assert_eq!(bvh.len(), prims.len());
        let mut n_hits = 0;
        for _ in 0..3000 {
            let o = [
                lcg(&mut s) * 10.0 - 5.0,
                lcg(&mut s) * 10.0 - 5.0,
                lcg(&mut s) * 2.0,
            ];
            let d = [lcg(&mut s) - 0.5, lcg(&mut s) - 0.5, lcg(&mut s) - 0.6];
            let ray = Ray::new(o, d);
            let got = bvh.intersect(&ray, 100.0);
            let mut want: Option<(f32, u32)> = None;
            for p in &prims {
                if let Some((t, _)) = p.shape.intersect(&ray, 100.0)
                    && want.is_none_or(|(wt, _)| t < wt)
                {
                    want = Some((t, p.id));
                }
            }
            match (got, want) {
                (None, None) => {}
                (Some(g), Some((t, id))) => {
                    assert_eq!(g.t, t);
                    assert_eq!(g.id, id);
                    n_hits += 1;
                }
                other => panic!("bvh and brute force disagree: {other:?}"),
            }
        }
        assert!(n_hits > 1000);
    }

    #[test]
    fn empty_and_unbounded_only() {
        let bvh = Bvh::new(vec![]);
        assert!(bvh.is_empty());
        assert!(
            bvh.intersect(&Ray::new([0.0; 3], [1.0, 0.0, 0.0]), 10.0)
                .is_none()
        );
        let bvh = Bvh::new(vec![Primitive {
            shape: Shape::Plane {
                normal: [1.0, 0.0, 0.0],
                offset: 3.0,
            },
            id: 1,
        }]);
        let h = bvh.intersect(&Ray::new([0.0; 3], [1.0, 0.0, 0.0]), 10.0).unwrap();
        assert_eq!((h.t, h.id), (3.0, 1));
    }
}
