//! Criterion benches for meshing.
//!
//! `mesh/marching_cubes_512x512x64`: what `lode complete --resolution 2` meshes. The field is
//! sampled at the 512 x 512 x 64 points of the SemanticKITTI grid at two samples per voxel
//! edge (0.1 m apart, [`Lattice::voxel_centres`]) and is `abs(d) / 25.6`, where `d` is the
//! exact signed distance in metres to a synthetic street: the ground plane at z = -1.73 m, a
//! row of 8 buildings on each side of the road (boxes 6-14 m long, 6-10 m deep, 4-12 m high,
//! 11-13 m from the road's centre line), 12 cars (4.2 x 1.8 x 1.5 m boxes) and 16 poles
//! (vertical cylinders of radius 0.1-0.2 m, 3-7 m high). Dividing by 25.6 m gives LODE's
//! normalised units (one unit = 128 voxels), and the field is meshed at level 0.015 (about
//! 0.38 m), as LODE meshes its completed SDF: a thin shell on both sides of every surface.
//! 646,999 of the 16,450,623 cells (3.9 %) straddle the level; the mesh has 651,002 vertices
//! and 1,294,008 triangles. The layout is drawn from a fixed seed. Throughput is counted in
//! cells, (512 - 1) x (512 - 1) x (64 - 1).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use lode_geom::{Lattice, VoxelGrid, marching_cubes};
use rayon::prelude::*;

/// The street's primitives, each with an exact signed distance (metres).
enum Solid {
    /// Axis-aligned box: centre and half extents.
    Box { c: [f32; 3], h: [f32; 3] },
    /// Vertical cylinder standing on `base`.
    Cylinder { base: [f32; 3], r: f32, height: f32 },
}

impl Solid {
    fn distance(&self, p: [f32; 3]) -> f32 {
        match self {
            Solid::Box { c, h } => {
                let q = [0, 1, 2].map(|a| (p[a] - c[a]).abs() - h[a]);
                let outside = q.map(|v| v.max(0.0));
                let len =
                    (outside[0] * outside[0] + outside[1] * outside[1] + outside[2] * outside[2]).sqrt();
                len + q[0].max(q[1]).max(q[2]).min(0.0)
            }
            Solid::Cylinder { base, r, height } => {
                let (dx, dy) = (p[0] - base[0], p[1] - base[1]);
                let radial = (dx * dx + dy * dy).sqrt() - r;
                let axial = (p[2] - base[2] - 0.5 * height).abs() - 0.5 * height;
                let (a, b) = (radial.max(0.0), axial.max(0.0));
                (a * a + b * b).sqrt() + radial.max(axial).min(0.0)
            }
        }
    }
}

/// splitmix64, so the layout needs no RNG crate.
struct SplitMix(u64);

impl SplitMix {
    fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        lo + (hi - lo) * ((z >> 40) as f32 / (1u64 << 24) as f32)
    }
}

const GROUND: f32 = -1.73;

fn street() -> Vec<Solid> {
    let mut rng = SplitMix(2026);
    let mut solids = Vec::new();
    for side in [-1.0f32, 1.0] {
        let mut x = rng.uniform(0.0, 4.0);
        for _ in 0..8 {
            let (len, depth, high) = (
                rng.uniform(6.0, 14.0),
                rng.uniform(6.0, 10.0),
                rng.uniform(4.0, 12.0),
            );
            let front = rng.uniform(11.0, 13.0);
            solids.push(Solid::Box {
                c: [x + 0.5 * len, side * (front + 0.5 * depth), GROUND + 0.5 * high],
                h: [0.5 * len, 0.5 * depth, 0.5 * high],
            });
            x += len + rng.uniform(0.5, 3.0);
        }
    }
    for _ in 0..12 {
        let lane = if rng.uniform(0.0, 1.0) < 0.5 { -1.0 } else { 1.0 };
        solids.push(Solid::Box {
            c: [
                rng.uniform(3.0, 50.0),
                lane * rng.uniform(2.0, 8.0),
                GROUND + 0.75,
            ],
            h: [2.1, 0.9, 0.75],
        });
    }
    for _ in 0..16 {
        let side = if rng.uniform(0.0, 1.0) < 0.5 { -1.0 } else { 1.0 };
        solids.push(Solid::Cylinder {
            base: [rng.uniform(1.0, 51.0), side * rng.uniform(9.0, 10.5), GROUND],
            r: rng.uniform(0.1, 0.2),
            height: rng.uniform(3.0, 7.0),
        });
    }
    solids
}

/// The bench field (see the module documentation) and its lattice.
fn street_field() -> ([usize; 3], Lattice, Vec<f32>) {
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let dims = grid.dims.map(|d| 2 * d);
    let lattice = Lattice::voxel_centres(&grid, 2);
    let solids = street();
    let mut values = vec![0.0f32; dims.iter().product()];
    values
        .par_chunks_mut(dims[1] * dims[2])
        .enumerate()
        .for_each(|(i, plane)| {
            for (jk, v) in plane.iter_mut().enumerate() {
                let (j, k) = (jk / dims[2], jk % dims[2]);
                let p = [i, j, k].map(|c| c as f32);
                let p = [0, 1, 2].map(|a| lattice.origin[a] + lattice.spacing[a] * p[a]);
                let d = solids.iter().fold(p[2] - GROUND, |d, s| d.min(s.distance(p)));
                *v = d.abs() / 25.6;
            }
        });
    (dims, lattice, values)
}

fn bench_marching_cubes(c: &mut Criterion) {
    let (dims, lattice, values) = street_field();
    let cells = (dims[0] - 1) * (dims[1] - 1) * (dims[2] - 1);
    let mesh = marching_cubes(&values, dims, 0.015, lattice).unwrap();
    let at = |i: usize, j: usize, k: usize| values[(i * dims[1] + j) * dims[2] + k] >= 0.015;
    let straddling = (0..dims[0] - 1)
        .into_par_iter()
        .map(|i| {
            let mut n = 0usize;
            for j in 0..dims[1] - 1 {
                for k in 0..dims[2] - 1 {
                    let first = at(i, j, k);
                    let corners = [
                        (1, 0, 0),
                        (0, 1, 0),
                        (1, 1, 0),
                        (0, 0, 1),
                        (1, 0, 1),
                        (0, 1, 1),
                        (1, 1, 1),
                    ];
                    n += usize::from(corners.iter().any(|&(a, b, c)| at(i + a, j + b, k + c) != first));
                }
            }
            n
        })
        .sum::<usize>();
    eprintln!(
        "street field: {} of {cells} cells straddle the level ({:.1} %); {} vertices, {} triangles, {:.0} m^2",
        straddling,
        100.0 * straddling as f64 / cells as f64,
        mesh.vertices.len(),
        mesh.triangles.len(),
        mesh.area()
    );
    cpu_time_per_core(&values, dims, lattice, cells);
    let mut group = c.benchmark_group("mesh");
    group.throughput(Throughput::Elements(cells as u64));
    group.sample_size(20);
    group.bench_function("marching_cubes_512x512x64", |b| {
        b.iter(|| marching_cubes(std::hint::black_box(&values), dims, 0.015, lattice).unwrap())
    });
    group.finish();
}

/// This thread's user + system CPU time in seconds, from `/proc/thread-self/stat` (Linux).
fn thread_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/thread-self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0) // USER_HZ is 100 on every Linux we run on
}

/// Cells per second of CPU time on one thread: on a shared machine, wall-clock throughput
/// depends on the other jobs, CPU time much less so. Printed beside criterion's figure.
fn cpu_time_per_core(values: &[f32], dims: [usize; 3], lattice: Lattice, cells: usize) {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let measured = pool.install(|| {
        let (start, wall) = (thread_cpu_seconds()?, std::time::Instant::now());
        let mut runs = 0;
        while wall.elapsed().as_secs_f64() < 10.0 || runs < 10 {
            std::hint::black_box(marching_cubes(values, dims, 0.015, lattice).unwrap());
            runs += 1;
        }
        Some((runs, thread_cpu_seconds()? - start, wall.elapsed().as_secs_f64()))
    });
    if let Some((runs, cpu, wall)) = measured {
        eprintln!(
            "one thread, {runs} runs: {:.1} ms CPU time per run ({:.0} M cells per CPU second), {:.1} ms wall",
            1e3 * cpu / runs as f64,
            (runs * cells) as f64 / cpu / 1e6,
            1e3 * wall / runs as f64
        );
    }
}

criterion_group!(benches, bench_marching_cubes);
criterion_main!(benches);
