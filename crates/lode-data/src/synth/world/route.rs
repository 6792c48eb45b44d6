//! The road centreline: a planar curve of constant-curvature segments joined by linear
//! transitions, with gentle elevation waves.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::uniform;
use crate::synth::config::WorldConfig;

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
    pub(super) fn generate(cfg: &WorldConfig, length: f64, rng: &mut ChaCha8Rng) -> Route {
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
