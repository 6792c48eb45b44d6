//! Free space that a scan itself proves: the voxels its rays crossed on their way to a surface.

use rayon::prelude::*;

use crate::VoxelGrid;

/// How far before its end a ray stops carving: `max(min_margin, rel_margin * length)` metres
/// before the centre of the voxel it ends in.
///
/// A ray to a voxel centre is up to half a voxel off the real ray near its end, and a ray
/// that meets a surface at a grazing angle (the road ahead, a wall along the street) runs
/// through the surface's own voxels for a distance that grows with its length: the margin
/// keeps carving away from the surface the ray ends on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Carving {
    /// The shortest stop, metres.
    pub min_margin: f32,
    /// The stop as a fraction of the ray's length.
    pub rel_margin: f32,
}

impl Carving {
    /// The values chosen on the synthetic training split (docs/RESULTS.md, "Carving the
    /// space the scan saw empty"): at least 1 m, 10 % of the ray.
    pub const DEFAULT: Self = Self {
        min_margin: 1.0,
        rel_margin: 0.1,
    };

    /// Checks the values: finite, `min_margin >= 0`, `0 <= rel_margin < 1`.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.min_margin.is_finite() && self.min_margin >= 0.0) {
            return Err(format!(
                "carving margin {} m: must be a finite number >= 0",
                self.min_margin
            ));
        }
        if !(self.rel_margin.is_finite() && (0.0..1.0).contains(&self.rel_margin)) {
            return Err(format!(
                "carving margin {} of the ray: must be in [0, 1)",
                self.rel_margin
            ));
        }
        Ok(())
    }

    /// Where along a ray of `length` metres carving stops (metres from its start; <= 0:
    /// nothing to carve).
    pub fn reach(&self, length: f32) -> f32 {
        length - self.min_margin.max(self.rel_margin * length)
    }
}

/// `MIN,REL`, as [`Carving`]'s `FromStr` reads it.
impl std::fmt::Display for Carving {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{},{}", self.min_margin, self.rel_margin)
    }
}

/// Reads `MIN,REL` (metres, fraction of the ray), checked by [`Carving::validate`].
impl std::str::FromStr for Carving {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let (a, b) = s.split_once(',').ok_or_else(|| {
            format!("carving {s:?}: expected MIN,REL (metres, fraction of the ray), e.g. 1,0.1")
        })?;
        let num = |x: &str| {
            x.trim()
                .parse::<f32>()
                .map_err(|_| format!("carving {s:?}: {x:?} is not a number"))
        };
        let c = Self {
            min_margin: num(a)?,
            rel_margin: num(b)?,
        };
        c.validate()?;
        Ok(c)
    }
}

impl Default for Carving {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// The voxels of `grid` that rays from `sensor` (metres, grid frame) to the centre of every
/// occupied voxel cross, sampled every half voxel up to the [`Carving`] margin before the
/// centre, less the occupied voxels themselves: space the scan saw empty when it was taken.
///
/// `occupied` is the scan's voxel occupancy in the grid's linear order (z fastest). The
/// result is the same for any thread count (a union of per-ray sets).
///
/// # Panics
/// If `occupied.len()` is not the grid's voxel count.
pub fn seen_free(grid: &VoxelGrid, occupied: &[bool], sensor: [f32; 3], carving: &Carving) -> Vec<bool> {
    assert_eq!(occupied.len(), grid.len(), "occupancy of another grid");
    let step = 0.5 * grid.voxel_size;
    let ends: Vec<[f32; 3]> = occupied
        .iter()
        .enumerate()
        .filter(|(_, o)| **o)
        .map(|(k, _)| grid.voxel_centre(grid.unlinear(k)))
        .collect();
    let chunk = ends
        .len()
        .div_ceil(rayon::current_num_threads().max(1) * 4)
        .max(1);
    let mut free = ends
        .par_chunks(chunk)
        .map(|ends| {
            let mut free = vec![false; grid.len()];
            for c in ends {
                let d: [f32; 3] = std::array::from_fn(|a| c[a] - sensor[a]);
                let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                let reach = carving.reach(len);
                if reach.is_nan() || reach <= 0.0 {
                    continue;
                }
                let n = (reach / step).floor() as usize;
                for i in 0..=n {
                    let t = (i as f32 * step) / len;
                    let p = std::array::from_fn(|a| sensor[a] + d[a] * t);
                    if let Some(v) = grid.voxel_of(p) {
                        free[grid.linear(v)] = true;
                    }
                }
            }
            free
        })
        .reduce(
            || vec![false; grid.len()],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, y)| *x |= *y);
                a
            },
        );
    free.iter_mut().zip(occupied).for_each(|(f, o)| *f &= !*o);
    free
}

#[cfg(test)]
mod tests {
    use super::*;

    const G: VoxelGrid = VoxelGrid::SEMANTIC_KITTI;

    fn occupancy(voxels: &[[usize; 3]]) -> Vec<bool> {
        let mut o = vec![false; G.len()];
        for v in voxels {
            o[G.linear(*v)] = true;
        }
        o
    }

    /// A wall 20 m ahead at sensor height: the space in front of it is carved up to the
    /// margin, the wall and what lies behind it are not.
    #[test]
    fn carves_in_front_of_a_wall_only() {
        // x = 100 (20.0-20.2 m), y around the sensor, z layer 10 (0.0-0.2 m: the sensor's).
        let wall: Vec<[usize; 3]> = (118..138).map(|y| [100, y, 10]).collect();
        let occ = occupancy(&wall);
        let c = Carving::DEFAULT;
        let free = seen_free(&G, &occ, [0.0, 0.0, 0.1], &c);
        // The ray to the wall's centre voxel: free up to 20.1 - max(1, 2.01) = 18.09 m.
        for x in 0..90 {
            assert!(free[G.linear([x, 128, 10])], "x voxel {x} in front of the wall");
        }
        for x in 91..256 {
            assert!(
                !free[G.linear([x, 128, 10])],
                "x voxel {x}: at or behind the margin"
            );
        }
        for v in &wall {
            assert!(!free[G.linear(*v)]);
        }
        // Nothing above or below the rays' plane is carved.
        assert!(free.iter().enumerate().filter(|(_, f)| **f).all(|(k, _)| {
            let z = G.unlinear(k)[2];
            z == 10
        }));
        // No margin at all: carved right up to the wall, never into it.
        let free0 = seen_free(
            &G,
            &occ,
            [0.0, 0.0, 0.1],
            &Carving {
                min_margin: 0.0,
                rel_margin: 0.0,
            },
        );
        assert!(free0[G.linear([99, 128, 10])]);
        assert!(!free0[G.linear([100, 128, 10])]);
    }

    /// Every carved voxel lies on the exact traversal (Amanatides-Woo) of some ray, and every
    /// voxel of a ray's traversal well before the margin is carved.
    #[test]
    fn agrees_with_the_exact_traversal() {
        let mut voxels = Vec::new();
        let mut s = 12345u64;
        for _ in 0..300 {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let x = 5 + (s >> 33) as usize % 250;
            let y = (s >> 17) as usize % 256;
            let z = (s >> 7) as usize % 32;
            voxels.push([x, y, z]);
        }
        let occ = occupancy(&voxels);
        let c = Carving::DEFAULT;
        let sensor = [0.0, 0.0, 0.0];
        let free = seen_free(&G, &occ, sensor, &c);
        let mut on_some_ray = vec![false; G.len()];
        let mut surely = vec![false; G.len()];
        for v in &voxels {
            let e = G.voxel_centre(*v);
            let len = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
            for u in G.traverse(sensor, e) {
                on_some_ray[G.linear(u)] = true;
            }
            // Well inside the carved part: up to two voxels before the stop.
            let r = c.reach(len) - 0.4;
            if r > 0.0 {
                let stop = e.map(|x| x * r / len);
                for u in G.traverse(sensor, stop) {
                    surely[G.linear(u)] = true;
                }
            }
        }
        let mut checked = 0;
        for k in 0..G.len() {
            if free[k] {
                assert!(on_some_ray[k], "carved voxel {:?} on no ray", G.unlinear(k));
            }
            if surely[k] && !occ[k] {
                checked += 1;
            }
        }
        assert!(checked > 1000);
        let missed = (0..G.len()).filter(|&k| surely[k] && !occ[k] && !free[k]).count();
        eprintln!("{missed} of {checked} traversed voxels not carved");
        // Half-voxel sampling skips only corner clips: a small share of the traversal.
        assert!(
            (missed as f64) < 0.15 * checked as f64,
            "{missed} of {checked} traversed voxels not carved"
        );
        for (k, o) in occ.iter().enumerate() {
            if *o {
                assert!(!free[k]);
            }
        }
    }

    #[test]
    fn margins_validate() {
        assert!(Carving::DEFAULT.validate().is_ok());
        for (m, r) in [
            (-1.0, 0.1),
            (f32::NAN, 0.1),
            (1.0, 1.0),
            (1.0, -0.1),
            (f32::INFINITY, 0.0),
        ] {
            assert!(
                Carving {
                    min_margin: m,
                    rel_margin: r
                }
                .validate()
                .is_err()
            );
        }
        assert_eq!("1,0.1".parse::<Carving>(), Ok(Carving::DEFAULT));
        assert_eq!(
            Carving::DEFAULT.to_string().parse::<Carving>(),
            Ok(Carving::DEFAULT)
        );
        for bad in ["1", "a,0.1", "1,2", "-1,0.1", ""] {
            assert!(bad.parse::<Carving>().is_err(), "{bad:?}");
        }
        assert_eq!(Carving::DEFAULT.reach(5.0), 4.0);
        assert_eq!(Carving::DEFAULT.reach(30.0), 27.0);
    }

    #[test]
    fn empty_scan_carves_nothing() {
        let free = seen_free(&G, &vec![false; G.len()], [0.0; 3], &Carving::DEFAULT);
        assert!(free.iter().all(|f| !f));
    }
}
