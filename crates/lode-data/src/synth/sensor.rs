//! The simulated spinning LiDAR: the Velodyne HDL-64E of SemanticKITTI or the Hesai Pandar40
//! of SemanticPOSS, as [`SensorConfig`] sets it (the lines' elevations and azimuth offsets,
//! firings per revolution): one revolution per scan, exact ray casting against the world,
//! range noise, dropouts and remission.

use lode_geom::{Aabb, Bvh, Ray, Transform};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::classes::class;
use super::config::SensorConfig;
use super::world::{Material, World};

/// One simulated scan, in the sensor's own frame (x forward, y left, z up).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SimScan {
    /// Points, metres.
    pub points: Vec<[f32; 3]>,
    /// Remission, 0..1.
    pub remission: Vec<f32>,
    /// Class per point: a generator class id ([`super::class`]) from [`simulate_scan`], the
    /// dataset's raw id from [`super::SequenceSim::scan`].
    pub semantic: Vec<u16>,
    /// Instance id per point (0 for stuff).
    pub instance: Vec<u16>,
    /// (row, column) of each point in the sensor's range image: row = line (0 = the first
    /// of `elevations_deg`, the top one), column = firing (0 = the first of the revolution,
    /// behind the car). Points come in row-major order of their pixels, as SemanticPOSS's
    /// `.tag` files require.
    pub pixels: Vec<[u16; 2]>,
    /// Rays cast for this scan (beams times azimuth steps).
    pub rays: usize,
}

/// The ego car's body in the sensor frame (x forward, z up, sensor at the origin 1.73 m
/// above the road), bumper to bumper up to the bonnet: beams that hit it give no return.
/// That leaves the blind zone of KITTI's scans: measured on 00/000000 and 000005, the first
/// ground ring lies 4.65 m ahead, 5.0-5.1 m behind and 3.7-3.9 m to the sides and diagonals;
/// this box gives 4.65, 5.05 and 3.73 m.
pub const EGO_BODY: [Aabb; 1] = [Aabb {
    min: [-2.4, -0.9, -1.45],
    max: [2.2, 0.9, -0.82],
}];

/// A standard normal draw (Box-Muller; one value per call keeps the stream simple).
pub(crate) fn gauss(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f32 = rng.random::<f32>().max(1e-12);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// SplitMix64 finaliser: decorrelates seeds made from small integers.
pub(crate) fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Casts one revolution from `pose` (sensor-to-world) against the static world and the
/// moving objects' `dynamic` BVH. `seed` decides noise and dropouts; each beam has its own
/// RNG stream, so the result does not depend on the number of threads.
pub fn simulate_scan(
    world: &World,
    dynamic: &Bvh,
    pose: &Transform,
    cfg: &SensorConfig,
    seed: u64,
) -> SimScan {
    let n_az = cfg.azimuth_steps;
    let origin = pose.translation().map(|v| v as f32);
    let rot: [[f32; 3]; 3] = std::array::from_fn(|r| std::array::from_fn(|c| pose.m[r][c] as f32));
    // Azimuth table: the head spins clockwise seen from above, starting behind the car, as
    // the HDL-64E's packets do. A line's azimuth offset (clockwise) turns its rays further
    // along the sweep; with no offsets every line shares one table.
    let azimuths = |offset_deg: f32| -> Vec<(f32, f32)> {
        let off = offset_deg.to_radians();
        (0..n_az)
            .map(|j| {
                let a = std::f32::consts::PI - std::f32::consts::TAU * (j as f32 + 0.5) / n_az as f32;
                (a - off).sin_cos()
            })
            .collect()
    };
    let shared = azimuths(0.0);
    let beams: Vec<SimScan> = cfg
        .elevations_deg
        .par_iter()
        .enumerate()
        .map(|(k, &el)| {
            let mut rng = ChaCha8Rng::seed_from_u64(mix(seed ^ mix(k as u64 + 1)));
            let (se, ce) = el.to_radians().sin_cos();
            let own;
            let az = match cfg.azimuth_offsets_deg.get(k) {
                Some(&off) if off != 0.0 => {
                    own = azimuths(off);
                    &own
                }
                _ => &shared,
            };
            let mut out = SimScan::default();
            for (j, &(sa, ca)) in az.iter().enumerate() {
                let d = [ce * ca, ce * sa, se];
                let inv = d.map(|v| 1.0 / v);
                let blocked = cfg.ego_body
                    && EGO_BODY
                        .iter()
                        .any(|b| b.ray_interval([0.0; 3], inv, cfg.max_range).is_some());
                let dw = [
                    rot[0][0] * d[0] + rot[0][1] * d[1] + rot[0][2] * d[2],
                    rot[1][0] * d[0] + rot[1][1] * d[1] + rot[1][2] * d[2],
                    rot[2][0] * d[0] + rot[2][1] * d[1] + rot[2][2] * d[2],
                ];
                let ray = Ray { origin, dir: dw };
                let mut hit = world.bvh.intersect(&ray, cfg.max_range);
                if let Some(h) = dynamic.intersect(&ray, hit.map_or(cfg.max_range, |h| h.t)) {
                    hit = Some(h);
                }
                // Draw the noise for every ray (hit or not) so streams stay aligned.
                let noise = gauss(&mut rng);
                let u_drop: f32 = rng.random();
                let rem_noise = gauss(&mut rng);
                let u_depth: f32 = rng.random();
                let Some(h) = hit.filter(|_| !blocked) else {
                    continue;
                };
                let mat: &Material = &world.materials[h.id as usize];
                let foliage = if mat.class == class::VEGETATION {
                    (-cfg.foliage_depth * (1.0 - u_depth).ln()).min(3.0 * cfg.foliage_depth)
                } else {
                    0.0
                };
                let r = h.t + foliage + cfg.range_noise * noise;
                if r < cfg.min_range || r > cfg.max_range {
                    continue;
                }
                let p_drop =
                    cfg.dropout + cfg.range_dropout * (r / cfg.max_range).powi(2) * (1.0 - mat.remission);
                if u_drop < p_drop {
                    continue;
                }
                let cos_inc = -(h.normal[0] * dw[0] + h.normal[1] * dw[1] + h.normal[2] * dw[2]);
                let rem = (mat.remission * (0.4 + 0.6 * cos_inc.clamp(0.0, 1.0))
                    + cfg.remission_noise * rem_noise)
                    .clamp(0.0, 1.0);
                out.points.push([d[0] * r, d[1] * r, d[2] * r]);
                out.remission.push(rem);
                out.semantic.push(mat.class);
                out.instance.push(mat.instance);
                out.pixels.push([k as u16, j as u16]);
            }
            out
        })
        .collect();
    let total: usize = beams.iter().map(|b| b.points.len()).sum();
    let mut scan = SimScan {
        points: Vec::with_capacity(total),
        remission: Vec::with_capacity(total),
        semantic: Vec::with_capacity(total),
        instance: Vec::with_capacity(total),
        pixels: Vec::with_capacity(total),
        rays: n_az * cfg.elevations_deg.len(),
    };
    for b in beams {
        scan.points.extend(b.points);
        scan.remission.extend(b.remission);
        scan.semantic.extend(b.semantic);
        scan.instance.extend(b.instance);
        scan.pixels.extend(b.pixels);
    }
    scan
}
