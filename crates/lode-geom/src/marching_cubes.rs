//! Marching cubes on a dense scalar field.
//!
//! The work is split into three passes over the field, each parallel over x and each producing
//! its output in a fixed order, so the mesh does not depend on the number of threads:
//! 1. one bit per sample: at or above the iso level, and whether the sample is NaN, packed
//!    64 samples of a z-row per word;
//! 2. per x-plane, the edges that cross the level (the x-edges to the next plane, the y- and
//!    z-edges in the plane) as bit masks, and one vertex per crossing edge in (x, y, axis, z)
//!    order; a vertex's index is then a prefix count plus a popcount rank in its row's mask,
//!    so the edge-indexed vertex cache costs a few bits per edge instead of an index per edge;
//! 3. per x-slab of cells, the cells that straddle the level, found a word of 64 cells at a
//!    time from the sign masks (most cells of a scene are far from any surface), and their
//!    triangles from the case table in `mc_tables`.

use rayon::prelude::*;

use crate::mc_tables::{CASES, edge_corners};
use crate::mesh::{GeomError, TriangleMesh};

/// Where the samples of a dense field sit in the world: sample `[i, j, k]` is at
/// `origin + spacing * [i, j, k]` (component-wise).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lattice {
    /// World position of sample `[0, 0, 0]`.
    pub origin: [f32; 3],
    /// Distance between neighbouring samples along x, y, z; positive.
    pub spacing: [f32; 3],
}

impl Lattice {
    /// Sample `[i, j, k]` at `[i, j, k]`: the mesh comes out in index units.
    pub const INDEX: Self = Self {
        origin: [0.0; 3],
        spacing: [1.0; 3],
    };

    /// The samples at the voxel centres of `grid`, `resolution` samples per voxel edge: the
    /// lattice `lode complete --resolution R` evaluates (R = 2 on the SemanticKITTI grid is
    /// 512 x 512 x 64 samples 0.1 m apart). Sample `[i, j, k]` is at
    /// `grid.origin + (idx + 0.5) * grid.voxel_size / R`.
    pub fn voxel_centres(grid: &crate::VoxelGrid, resolution: usize) -> Self {
        let step = grid.voxel_size / resolution as f32;
        Self {
            origin: grid.origin.map(|o| o + 0.5 * step),
            spacing: [step; 3],
        }
    }
}

/// Meshes the level set `f = iso` of a dense field.
///
/// `values` are `dims[0] * dims[1] * dims[2]` samples with z fastest: sample `[i, j, k]` is
/// `values[(i * dims[1] + j) * dims[2] + k]`, SemanticKITTI's voxel order. `lattice` places the
/// samples in the world; vertices come out in world units.
///
/// The output:
/// - **Shared vertices.** One vertex per lattice edge that crosses the level, shared by the (up
///   to four) cells around that edge; the vertex is at the linear interpolation of the edge's
///   two samples.
/// - **Orientation.** Triangles are wound counter-clockwise around normals that point towards
///   *increasing* field values. For a signed distance (negative inside) the normals point
///   outwards and [`TriangleMesh::signed_volume`] is positive; for LODE's `abs(f)` at level
///   0.015 they point away from the zero set, on both sheets of the shell.
/// - **Watertight.** A sample at or above `iso` counts as above. Ambiguous cell faces (corners
///   alternating above and below) are resolved from the face's four signs alone, joining the
///   region below `iso` across the face, so neighbouring cells always agree: a level set that
///   does not reach the boundary of the lattice gives a closed, oriented 2-manifold mesh (every
///   edge in exactly two triangles, in opposite directions).
/// - **NaN.** Cells with a NaN at any of their eight corners are skipped (they leave a hole in
///   the surface, bounded by the cells around it). Infinite samples are fine: a vertex on an
///   edge to an infinite sample sits at the finite end.
/// - **Determinism.** Vertices are ordered by (x, y, edge axis, z) of their edge and triangles
///   by cell in the field's order, whatever the number of threads.
///
/// A lattice with fewer than two samples along any axis has no cells and gives an empty mesh.
///
/// ```
/// use lode_geom::{Lattice, marching_cubes};
///
/// // A sphere of radius 6 as a signed distance on a 16^3 lattice.
/// let n = 16;
/// let mut f = Vec::with_capacity(n * n * n);
/// for i in 0..n {
///     for j in 0..n {
///         for k in 0..n {
///             let p = [i, j, k].map(|c| c as f32 - 7.5);
///             f.push((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 6.0);
///         }
///     }
/// }
/// let mesh = marching_cubes(&f, [n, n, n], 0.0, Lattice::INDEX).unwrap();
/// let volume = 4.0 / 3.0 * std::f64::consts::PI * 6.0f64.powi(3);
/// assert!((mesh.signed_volume() / volume - 1.0).abs() < 0.02);
/// ```
pub fn marching_cubes(
    values: &[f32],
    dims: [usize; 3],
    iso: f32,
    lattice: Lattice,
) -> Result<TriangleMesh, GeomError> {
    let [nx, ny, nz] = dims;
    let expected = nx
        .checked_mul(ny)
        .and_then(|n| n.checked_mul(nz))
        .ok_or_else(|| GeomError::InvalidParameter {
            name: "dims",
            reason: format!("{dims:?} overflows usize"),
        })?;
    if values.len() != expected {
        return Err(GeomError::LengthMismatch {
            what: "marching cubes field values",
            expected,
            actual: values.len(),
        });
    }
    if !iso.is_finite() {
        return Err(GeomError::InvalidParameter {
            name: "iso",
            reason: format!("{iso} is not finite"),
        });
    }
    if lattice.origin.iter().any(|o| !o.is_finite())
        || lattice.spacing.iter().any(|s| !(s.is_finite() && *s > 0.0))
    {
        return Err(GeomError::InvalidParameter {
            name: "lattice",
            reason: format!("{lattice:?}: the origin must be finite, the spacing finite and positive"),
        });
    }
    if nx < 2 || ny < 2 || nz < 2 {
        return Ok(TriangleMesh::new());
    }
    let words = nz.div_ceil(64);
    let rows = Rows { ny, nz, words };

    // Pass 1: sign and NaN bits, `words` words per z-row.
    let mut above = vec![0u64; nx * ny * words];
    let mut nan = vec![0u64; nx * ny * words];
    above
        .par_chunks_mut(ny * words)
        .zip(nan.par_chunks_mut(ny * words))
        .zip(values.par_chunks(ny * nz))
        .for_each(|((above, nan), plane)| {
            for (y, row) in plane.chunks_exact(nz).enumerate() {
                let (a, n) = (&mut above[y * words..][..words], &mut nan[y * words..][..words]);
                for (w, chunk) in row.chunks(64).enumerate() {
                    (a[w], n[w]) = sign_bits(chunk, iso);
                }
            }
        });
    let has_nan = nan.par_iter().any(|&w| w != 0);

    // Pass 2: crossing edges and vertices, per plane.
    let mut edges = vec![0u64; nx * ny * 3 * words];
    let mut row_start = vec![[0u32; 3]; nx * ny];
    let planes: Vec<Vec<[f32; 3]>> = edges
        .par_chunks_mut(ny * 3 * words)
        .zip(row_start.par_chunks_mut(ny))
        .enumerate()
        .map(|(x, (edges, row_start))| {
            plane_vertices(
                x, values, &above, &nan, dims, rows, iso, &lattice, edges, row_start,
            )
        })
        .collect();
    let mut plane_start = Vec::with_capacity(nx + 1);
    let mut total = 0usize;
    for p in &planes {
        plane_start.push(total);
        total += p.len();
    }
    let limit = u32::MAX as usize;
    if total > limit {
        return Err(GeomError::TooManyVertices { count: total, limit });
    }
    let plane_start: Vec<u32> = plane_start.into_iter().map(|s| s as u32).collect();
    let mut vertices = Vec::with_capacity(total);
    for p in planes {
        vertices.extend_from_slice(&p);
    }

    // Pass 3: triangles, per slab of cells between planes x and x + 1.
    let index = VertexIndex {
        edges: &edges,
        row_start: &row_start,
        plane_start: &plane_start,
    };
    let slabs: Vec<Vec<[u32; 3]>> = (0..nx - 1)
        .into_par_iter()
        .map(|x| slab_triangles(x, &above, &nan, rows, &index))
        .collect();
    let mut triangles = Vec::with_capacity(slabs.iter().map(Vec::len).sum());
    for s in slabs {
        triangles.extend_from_slice(&s);
    }

    let mut mesh = TriangleMesh {
        vertices,
        triangles,
        colors: None,
    };
    if has_nan {
        drop_unused_vertices(&mut mesh);
    }
    Ok(mesh)
}

/// The shape of the per-row bit masks.
#[derive(Debug, Clone, Copy)]
struct Rows {
    ny: usize,
    nz: usize,
    words: usize,
}

/// Bit `k` of the first word: `chunk[k] >= iso`; of the second: `chunk[k]` is NaN.
#[inline]
fn sign_bits(chunk: &[f32], iso: f32) -> (u64, u64) {
    let (mut above, mut nan) = (0u64, 0u64);
    for (k, &v) in chunk.iter().enumerate() {
        above |= u64::from(v >= iso) << k;
        nan |= u64::from(v.is_nan()) << k;
    }
    (above, nan)
}

/// Word `w` of `row` shifted down by one bit across word boundaries: bit `k` of the result is
/// bit `k + 1` of the row (sample z + 1 lined up with sample z).
#[inline]
fn shifted(row: &[u64], w: usize) -> u64 {
    let next = row.get(w + 1).map_or(0, |n| n << 63);
    (row[w] >> 1) | next
}

/// The mask of the valid low bits of word `w` of a row of `len` bits.
#[inline]
fn tail_mask(len: usize, w: usize) -> u64 {
    let bits = len.saturating_sub(64 * w).min(64);
    if bits == 64 { !0 } else { (1u64 << bits) - 1 }
}

/// Where along an edge from a sample `a` to a sample `b` the field crosses `iso`, as a fraction
/// of the edge; `a` and `b` lie on opposite sides of `iso`.
#[inline]
fn crossing(a: f32, b: f32, iso: f32) -> f32 {
    let t = (iso - a) / (b - a);
    if t.is_finite() {
        t
    } else if a.is_infinite() && b.is_infinite() {
        0.5
    } else if a.is_infinite() {
        1.0
    } else {
        0.0
    }
}

/// Pass 2 for plane `x`: fills `edges` (three masks per row: x-, y-, z-edges starting at each
/// sample) and `row_start` (each row's first vertex per axis, counted from the plane's first),
/// and returns the plane's vertices.
fn plane_vertices(
    x: usize,
    values: &[f32],
    above: &[u64],
    nan: &[u64],
    dims: [usize; 3],
    rows: Rows,
    iso: f32,
    lattice: &Lattice,
    edges: &mut [u64],
    row_start: &mut [[u32; 3]],
) -> Vec<[f32; 3]> {
    let [nx, ny, nz] = dims;
    let words = rows.words;
    let row = |x: usize, y: usize| (x * ny + y) * words;
    let mut vertices = Vec::new();
    let [ox, oy, oz] = lattice.origin;
    let [sx, sy, sz] = lattice.spacing;
    for y in 0..ny {
        let here = row(x, y);
        let (a, n) = (&above[here..here + words], &nan[here..here + words]);
        let m = &mut edges[y * 3 * words..(y + 1) * 3 * words];
        for w in 0..words {
            let valid = !n[w] & tail_mask(nz, w);
            m[w] = if x + 1 < nx {
                let there = row(x + 1, y) + w;
                (a[w] ^ above[there]) & valid & !nan[there]
            } else {
                0
            };
            m[words + w] = if y + 1 < ny {
                let there = row(x, y + 1) + w;
                (a[w] ^ above[there]) & valid & !nan[there]
            } else {
                0
            };
            m[2 * words + w] = (a[w] ^ shifted(a, w)) & valid & !shifted(n, w) & tail_mask(nz - 1, w);
        }
        let base = (x * ny + y) * nz;
        for axis in 0..3 {
            row_start[y][axis] = vertices.len() as u32;
            let (stride, along_origin, along_step) = match axis {
                0 => (ny * nz, ox, sx),
                1 => (nz, oy, sy),
                _ => (1, oz, sz),
            };
            for w in 0..words {
                let mut bits = m[axis * words + w];
                while bits != 0 {
                    let z = 64 * w + bits.trailing_zeros() as usize;
                    bits &= bits - 1;
                    let (a, b) = (values[base + z], values[base + z + stride]);
                    let t = crossing(a, b, iso);
                    let mut p = [ox + sx * x as f32, oy + sy * y as f32, oz + sz * z as f32];
                    let lower = [x, y, z][axis] as f32;
                    p[axis] = along_origin + along_step * (lower + t);
                    vertices.push(p);
                }
            }
        }
    }
    vertices
}

/// Where the vertex of a crossing edge is: the edge masks and first vertices of pass 2.
struct VertexIndex<'a> {
    /// Three masks of `words` words per row (x-, y-, z-edges).
    edges: &'a [u64],
    /// Per row and axis, its first vertex counted from its plane's first.
    row_start: &'a [[u32; 3]],
    /// Per plane, its first vertex.
    plane_start: &'a [u32],
}

/// A cell's twelve edges lie on eight (x offset, y offset, axis) edge rows of its slab; edge
/// `e` is on row `EDGE_ROW[e].0` at z offset `EDGE_ROW[e].1`.
const EDGE_ROWS: [(usize, usize, usize); 8] = [
    (0, 0, 0),
    (0, 1, 0),
    (0, 0, 1),
    (1, 0, 1),
    (0, 0, 2),
    (1, 0, 2),
    (0, 1, 2),
    (1, 1, 2),
];
const EDGE_ROW: [(usize, usize); 12] = {
    let mut rows = [(0, 0); 12];
    let mut e = 0;
    while e < 12 {
        let (lo, _) = edge_corners(e);
        let (dx, dy, dz, axis) = (lo & 1, (lo >> 1) & 1, (lo >> 2) & 1, e / 4);
        let mut s = 0;
        while !(EDGE_ROWS[s].0 == dx && EDGE_ROWS[s].1 == dy && EDGE_ROWS[s].2 == axis) {
            s += 1;
        }
        rows[e] = (s, dz);
        e += 1;
    }
    rows
};

/// Pass 3 for the cells between planes `x` and `x + 1`.
fn slab_triangles(
    x: usize,
    above: &[u64],
    nan: &[u64],
    rows: Rows,
    index: &VertexIndex<'_>,
) -> Vec<[u32; 3]> {
    let Rows { ny, nz, words } = rows;
    let cases = &*CASES;
    let row = |x: usize, y: usize| (x * ny + y) * words;
    let mut triangles = Vec::new();
    // Per edge row and word: the index of the first vertex in that word.
    let mut first = vec![0u32; 8 * words];
    for y in 0..ny - 1 {
        // The four z-rows at the cell corners, in corner order (cx + 2 cy).
        let r = [row(x, y), row(x + 1, y), row(x, y + 1), row(x + 1, y + 1)];
        let a = r.map(|r| &above[r..r + words]);
        let n = r.map(|r| &nan[r..r + words]);
        let edge_masks = EDGE_ROWS.map(|(dx, dy, axis)| {
            let r = (x + dx) * ny + y + dy;
            let masks = &index.edges[(r * 3 + axis) * words..][..words];
            (masks, index.plane_start[x + dx] + index.row_start[r][axis])
        });
        for (s, (masks, start)) in edge_masks.iter().enumerate() {
            let mut count = *start;
            for w in 0..words {
                first[s * words + w] = count;
                count += masks[w].count_ones();
            }
        }
        for w in 0..words {
            // Bit k of `lo[c]` / `up[c]`: corner c (or c + 4) of the cell at z = 64 w + k.
            let lo = a.map(|a| a[w]);
            let up = a.map(|a| shifted(a, w));
            let any = lo[0] | lo[1] | lo[2] | lo[3] | up[0] | up[1] | up[2] | up[3];
            let all = lo[0] & lo[1] & lo[2] & lo[3] & up[0] & up[1] & up[2] & up[3];
            let bad = n.map(|n| n[w] | shifted(n, w));
            let bad = bad[0] | bad[1] | bad[2] | bad[3];
            let mut cells = any & !all & !bad & tail_mask(nz - 1, w);
            while cells != 0 {
                let bit = cells.trailing_zeros() as usize;
                cells &= cells - 1;
                let z = 64 * w + bit;
                let mut case = 0usize;
                for c in 0..4 {
                    case |= ((lo[c] >> bit) as usize & 1) << c;
                    case |= ((up[c] >> bit) as usize & 1) << (c + 4);
                }
                // The edge-indexed vertex cache: a vertex's index is its edge row's first
                // vertex plus the rank of its edge among the row's crossing edges.
                let mut vertex = [0u32; 12];
                let mut mask = cases.edge_masks[case];
                while mask != 0 {
                    let e = mask.trailing_zeros() as usize;
                    mask &= mask - 1;
                    let (s, dz) = EDGE_ROW[e];
                    let (zw, zb) = ((z + dz) / 64, (z + dz) % 64);
                    let below = edge_masks[s].0[zw] & ((1u64 << zb) - 1);
                    vertex[e] = first[s * words + zw] + below.count_ones();
                }
                for t in cases.triangles(case) {
                    triangles.push(t.map(|e| vertex[e as usize]));
                }
            }
        }
    }
    triangles
}

/// Removes vertices no triangle uses (crossing edges whose cells all touch a NaN) and
/// renumbers the triangles, keeping the vertex order.
fn drop_unused_vertices(mesh: &mut TriangleMesh) {
    let mut used = vec![false; mesh.vertices.len()];
    for t in &mesh.triangles {
        for &i in t {
            used[i as usize] = true;
        }
    }
    let mut new_index = vec![u32::MAX; mesh.vertices.len()];
    let mut kept = 0usize;
    for read in 0..mesh.vertices.len() {
        if used[read] {
            new_index[read] = kept as u32;
            mesh.vertices[kept] = mesh.vertices[read];
            kept += 1;
        }
    }
    mesh.vertices.truncate(kept);
    for t in &mut mesh.triangles {
        *t = t.map(|i| new_index[i as usize]);
    }
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

    use super::*;

    /// Samples `f` at the lattice points.
    fn sample(dims: [usize; 3], lattice: Lattice, f: impl Fn([f32; 3]) -> f32) -> Vec<f32> {
        let mut values = Vec::with_capacity(dims.iter().product());
        for i in 0..dims[0] {
            for j in 0..dims[1] {
                for k in 0..dims[2] {
                    let p = [i, j, k];
                    values.push(f(
                        [0, 1, 2].map(|a| lattice.origin[a] + lattice.spacing[a] * p[a] as f32)
                    ));
                }
            }
        }
        values
    }

    /// A small deterministic generator (splitmix64), so the tests need no RNG crate.
    struct SplitMix(u64);

    impl SplitMix {
        fn next_f32(&mut self) -> f32 {
            self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^= z >> 31;
            (z >> 40) as f32 / (1u64 << 24) as f32
        }
    }

    /// The number of triangles on each directed edge.
    fn directed_edges(mesh: &TriangleMesh) -> HashMap<(u32, u32), usize> {
        let mut edges = HashMap::new();
        for t in &mesh.triangles {
            for k in 0..3 {
                *edges.entry((t[k], t[(k + 1) % 3])).or_insert(0) += 1;
            }
        }
        edges
    }

    /// Asserts a closed, consistently oriented 2-manifold: every directed edge once and its
    /// reverse once, and the triangles around every vertex form a single fan.
    fn assert_closed_oriented_manifold(mesh: &TriangleMesh) {
        let edges = directed_edges(mesh);
        for (&(a, b), &count) in &edges {
            assert_eq!(count, 1, "edge {a}->{b} is in {count} triangles");
            assert_eq!(edges.get(&(b, a)), Some(&1), "edge {a}->{b} has no twin");
        }
        // Around vertex v, triangle (v, a, b) links a to b; a manifold vertex's links form one
        // cycle through all its triangles.
        let mut links: HashMap<u32, HashMap<u32, u32>> = HashMap::new();
        for t in &mesh.triangles {
            for k in 0..3 {
                let (v, a, b) = (t[k], t[(k + 1) % 3], t[(k + 2) % 3]);
                assert!(links.entry(v).or_default().insert(a, b).is_none());
            }
        }
        for (v, link) in &links {
            let start = *link.keys().next().unwrap();
            let (mut at, mut steps) = (start, 0);
            loop {
                at = link[&at];
                steps += 1;
                if at == start {
                    break;
                }
            }
            assert_eq!(steps, link.len(), "vertex {v} is not a manifold vertex");
        }
        assert_eq!(links.len(), mesh.vertices.len(), "unused vertices");
    }

    fn euler_characteristic(mesh: &TriangleMesh) -> i64 {
        let edges = directed_edges(mesh).len() / 2;
        mesh.vertices.len() as i64 - edges as i64 + mesh.triangles.len() as i64
    }

    fn sphere_field(dims: [usize; 3], lattice: Lattice, centre: [f32; 3], r: f32) -> Vec<f32> {
        sample(dims, lattice, |p| {
            let d = [0, 1, 2].map(|a| p[a] - centre[a]);
            (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() - r
        })
    }

    const SPHERE_LATTICE: Lattice = Lattice {
        origin: [-2.0, -1.9, -2.1],
        spacing: [0.1, 0.1, 0.1],
    };
    const SPHERE_CENTRE: [f32; 3] = [0.013, -0.021, 0.007];

    #[test]
    fn sphere_is_accurate_closed_and_outward() {
        let (dims, r) = ([41, 40, 42], 1.3f32);
        let field = sphere_field(dims, SPHERE_LATTICE, SPHERE_CENTRE, r);
        let mesh = marching_cubes(&field, dims, 0.0, SPHERE_LATTICE).unwrap();
        assert!(mesh.triangles.len() > 1000);
        for v in &mesh.vertices {
            let d = [0, 1, 2].map(|a| f64::from(v[a] - SPHERE_CENTRE[a]));
            let radius = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            assert!(
                (radius - f64::from(r)).abs() <= 0.05,
                "vertex {v:?} at radius {radius}"
            );
        }
        assert_closed_oriented_manifold(&mesh);
        assert_eq!(euler_characteristic(&mesh), 2);
        let r = f64::from(r);
        let area = 4.0 * std::f64::consts::PI * r * r;
        let volume = area * r / 3.0;
        // Outward normals: a positive volume.
        assert!(
            (mesh.signed_volume() / volume - 1.0).abs() < 0.02,
            "{}",
            mesh.signed_volume()
        );
        assert!((mesh.area() / area - 1.0).abs() < 0.03, "{}", mesh.area());
        // Shared vertices: no two vertices at the same place.
        let mut keys: Vec<[u32; 3]> = mesh.vertices.iter().map(|v| v.map(f32::to_bits)).collect();
        keys.sort_unstable();
        keys.dedup();
        assert_eq!(keys.len(), mesh.vertices.len());
    }

    #[test]
    fn lattice_places_vertices_in_the_world() {
        let dims = [20, 21, 22];
        let in_index = Lattice::INDEX;
        let world = Lattice {
            origin: [1.0, -2.0, 0.5],
            spacing: [0.2, 0.25, 0.125],
        };
        // The same samples, meshed in index units and in world units.
        let field = sphere_field(dims, in_index, [9.7, 10.1, 10.4], 7.2);
        let a = marching_cubes(&field, dims, 0.0, in_index).unwrap();
        let b = marching_cubes(&field, dims, 0.0, world).unwrap();
        assert_eq!(a.triangles, b.triangles);
        for (p, q) in a.vertices.iter().zip(&b.vertices) {
            for k in 0..3 {
                let expected = world.origin[k] + world.spacing[k] * p[k];
                assert!((q[k] - expected).abs() < 1e-5, "{p:?} -> {q:?}");
            }
        }
    }

    #[test]
    fn voxel_centre_lattice() {
        let l = Lattice::voxel_centres(&crate::VoxelGrid::SEMANTIC_KITTI, 2);
        assert_eq!(l.spacing, [0.1; 3]);
        assert!((l.origin[0] - 0.05).abs() < 1e-6 && (l.origin[1] + 25.55).abs() < 1e-5);
    }

    #[test]
    fn plane() {
        let dims = [6, 7, 8];
        let lattice = Lattice {
            origin: [0.0, 0.0, 0.0],
            spacing: [0.5, 0.25, 1.0],
        };
        let field = sample(dims, lattice, |p| p[2] - 2.3);
        let mesh = marching_cubes(&field, dims, 0.0, lattice).unwrap();
        assert_eq!(mesh.vertices.len(), 6 * 7);
        assert_eq!(mesh.triangles.len(), 2 * 5 * 6);
        for v in &mesh.vertices {
            assert!((v[2] - 2.3).abs() < 1e-5);
        }
        assert!((mesh.area() - 5.0 * 0.5 * 6.0 * 0.25).abs() < 1e-5);
        // Normals towards increasing values: +z.
        for t in &mesh.triangles {
            let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
            let nz = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
            assert!(nz > 0.0);
        }
        // The negated field flips every triangle: normals along -z.
        let negated: Vec<f32> = field.iter().map(|v| -v).collect();
        let flipped = marching_cubes(&negated, dims, 0.0, lattice).unwrap();
        assert_eq!(flipped.vertices, mesh.vertices);
        for t in &flipped.triangles {
            let [a, b, c] = t.map(|i| flipped.vertices[i as usize]);
            let nz = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
            assert!(nz < 0.0);
        }
    }

    #[test]
    fn empty_fields() {
        let dims = [5, 6, 7];
        let n = 5 * 6 * 7;
        for (values, iso) in [
            (vec![1.0f32; n], 0.0),
            (vec![-1.0; n], 0.0),
            (vec![0.0; n], 0.0),
            ((0..n).map(|i| i as f32).collect(), 1e9),
            (vec![f32::NAN; n], 0.0),
        ] {
            let mesh = marching_cubes(&values, dims, iso, Lattice::INDEX).unwrap();
            assert!(mesh.is_empty() && mesh.vertices.is_empty());
        }
        // No cells along an axis.
        let flat: Vec<f32> = (0..6 * 7).map(|i| i as f32 - 20.0).collect();
        assert!(
            marching_cubes(&flat, [1, 6, 7], 0.0, Lattice::INDEX)
                .unwrap()
                .is_empty()
        );
        assert!(
            marching_cubes(&[], [0, 0, 0], 0.0, Lattice::INDEX)
                .unwrap()
                .is_empty()
        );
    }

    #[test]
    fn cells_touching_nan_are_skipped() {
        let dims = [41, 40, 42];
        let mut field = sphere_field(dims, SPHERE_LATTICE, SPHERE_CENTRE, 1.3);
        let reference = marching_cubes(&field, dims, 0.0, SPHERE_LATTICE).unwrap();

        // A NaN far from the surface changes nothing.
        let idx = |s: [usize; 3]| (s[0] * dims[1] + s[1]) * dims[2] + s[2];
        field[idx([2, 3, 4])] = f32::NAN;
        assert_eq!(
            marching_cubes(&field, dims, 0.0, SPHERE_LATTICE).unwrap(),
            reference
        );

        // A NaN at the sample nearest the surface on the +x axis punches a hole exactly the
        // size of the eight cells around it.
        let s = [33usize, 19, 21];
        assert!(field[idx(s)].abs() < 0.05);
        field[idx(s)] = f32::NAN;
        let holed = marching_cubes(&field, dims, 0.0, SPHERE_LATTICE).unwrap();
        assert!(holed.triangles.len() < reference.triangles.len());
        let to_index =
            |p: [f32; 3]| [0, 1, 2].map(|a| (p[a] - SPHERE_LATTICE.origin[a]) / SPHERE_LATTICE.spacing[a]);
        let inside_box = |p: [f32; 3], margin: f32| {
            let q = to_index(p);
            (0..3).all(|a| (q[a] - s[a] as f32).abs() < 1.0 - margin)
        };
        for t in &holed.triangles {
            let [a, b, c] = t.map(|i| holed.vertices[i as usize]);
            let centroid = [0, 1, 2].map(|k| (a[k] + b[k] + c[k]) / 3.0);
            assert!(!inside_box(centroid, 1e-3), "triangle in a NaN cell");
        }
        // The triangles outside the NaN box are the reference's.
        let kept = reference
            .triangles
            .iter()
            .filter(|t| {
                let [a, b, c] = t.map(|i| reference.vertices[i as usize]);
                !inside_box([0, 1, 2].map(|k| (a[k] + b[k] + c[k]) / 3.0), 1e-3)
            })
            .count();
        assert_eq!(holed.triangles.len(), kept);
        // Every vertex is used, and the hole's rim runs on the faces of the NaN box.
        let used: std::collections::HashSet<u32> = holed.triangles.iter().flatten().copied().collect();
        assert_eq!(used.len(), holed.vertices.len());
        let edges = directed_edges(&holed);
        let rim: Vec<_> = edges
            .keys()
            .filter(|(a, b)| !edges.contains_key(&(*b, *a)))
            .collect();
        assert!(!rim.is_empty());
        for &&(a, b) in &rim {
            for v in [a, b] {
                let q = to_index(holed.vertices[v as usize]);
                let on_box = (0..3).all(|k| (q[k] - s[k] as f32).abs() <= 1.0 + 1e-4);
                assert!(on_box, "rim vertex {q:?} is not on the NaN box");
            }
        }
    }

    /// Random fields exercise every case, the ambiguous faces included; a boundary layer
    /// below the level keeps the surface off the lattice's boundary so it must close.
    #[test]
    fn random_fields_give_closed_oriented_manifolds() {
        let mut rng = SplitMix(7);
        for trial in 0..40 {
            let dims = [7 + trial % 3, 6 + trial % 4, 8 + trial % 5];
            // Every third trial uses values in {-1, 0, 1} at iso 0: samples exactly on the
            // level (counted as above) put vertices at lattice points.
            let quantised = trial % 3 == 0;
            let mut field = Vec::new();
            for i in 0..dims[0] {
                for j in 0..dims[1] {
                    for k in 0..dims[2] {
                        let boundary = i == 0
                            || j == 0
                            || k == 0
                            || i + 1 == dims[0]
                            || j + 1 == dims[1]
                            || k + 1 == dims[2];
                        let u = rng.next_f32() * 2.0 - 1.0;
                        field.push(if boundary {
                            -1.0
                        } else if quantised {
                            u.round()
                        } else {
                            u
                        });
                    }
                }
            }
            let mesh = marching_cubes(&field, dims, 0.0, Lattice::INDEX).unwrap();
            assert!(!mesh.is_empty());
            assert_closed_oriented_manifold(&mesh);
            // Normals point into the regions above the level, which are enclosed: a negative
            // volume (it is exactly minus their volume on a closed oriented mesh).
            assert!(mesh.signed_volume() < 0.0, "trial {trial}");
            // The complement flips the orientation and keeps the surface closed.
            let complement: Vec<f32> = field.iter().map(|v| -v - 1e-3).collect();
            let m2 = marching_cubes(&complement, dims, 0.0, Lattice::INDEX).unwrap();
            assert_closed_oriented_manifold(&m2);
        }
    }

    /// Every pair of cells that share a face, all 4096 sign patterns along each axis: the two
    /// cells draw the same segments on the shared face, in opposite directions, and never the
    /// same directed edge.
    #[test]
    fn neighbouring_cells_agree_on_every_shared_face() {
        for axis in 0..3 {
            let mut dims = [2, 2, 2];
            dims[axis] = 3;
            for pattern in 0u32..4096 {
                let field: Vec<f32> = (0..12)
                    .map(|k| if (pattern >> k) & 1 == 1 { 1.0 } else { -1.0 })
                    .collect();
                let mesh = marching_cubes(&field, dims, 0.0, Lattice::INDEX).unwrap();
                let edges = directed_edges(&mesh);
                for (&(a, b), &count) in &edges {
                    assert_eq!(count, 1, "axis {axis}, pattern {pattern:#x}");
                    let on_face = [a, b].iter().all(|&v| mesh.vertices[v as usize][axis] == 1.0);
                    if on_face {
                        assert!(edges.contains_key(&(b, a)), "axis {axis}, pattern {pattern:#x}");
                    }
                }
            }
        }
    }

    #[test]
    fn output_is_deterministic_whatever_the_thread_count() {
        let dims = [41, 40, 42];
        let field = sphere_field(dims, SPHERE_LATTICE, SPHERE_CENTRE, 1.3);
        let dir = tempfile::tempdir().unwrap();
        let mut files = Vec::new();
        for threads in [1, 2, 3, 0] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let mesh = pool
                .install(|| marching_cubes(&field, dims, 0.0, SPHERE_LATTICE))
                .unwrap();
            let path = dir.path().join(format!("{threads}.ply"));
            mesh.write_ply(&path).unwrap();
            files.push(std::fs::read(&path).unwrap());
        }
        assert!(files.windows(2).all(|w| w[0] == w[1]));
        // Two runs on the global pool, too.
        let a = marching_cubes(&field, dims, 0.0, SPHERE_LATTICE).unwrap();
        let b = marching_cubes(&field, dims, 0.0, SPHERE_LATTICE).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn long_rows_span_several_words() {
        // nz = 150: rows of three words, surfaces crossing the word boundaries at z = 64, 128.
        let dims = [12, 11, 150];
        let lattice = Lattice::INDEX;
        let field = sample(dims, lattice, |p| {
            let d = [p[0] - 5.5, p[1] - 5.2, (p[2] - 74.6) / 12.0];
            (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() - 4.3
        });
        let mesh = marching_cubes(&field, dims, 0.0, lattice).unwrap();
        assert_closed_oriented_manifold(&mesh);
        assert_eq!(euler_characteristic(&mesh), 2);
        // An ellipsoid with semi-axes 4.3, 4.3, 51.6.
        let volume = 4.0 / 3.0 * std::f64::consts::PI * 4.3 * 4.3 * 51.6;
        assert!(
            (mesh.signed_volume() / volume - 1.0).abs() < 0.03,
            "{}",
            mesh.signed_volume()
        );
    }

    #[test]
    fn infinite_samples_are_handled() {
        let dims = [4, 4, 4];
        let mut field = sample(dims, Lattice::INDEX, |p| p[2] - 1.5);
        for v in field.iter_mut().skip(2).step_by(4) {
            *v = f32::INFINITY; // every z = 2 sample
        }
        let mesh = marching_cubes(&field, dims, 0.0, Lattice::INDEX).unwrap();
        assert!(mesh.vertices.iter().all(|v| v.iter().all(|c| c.is_finite())));
        assert_eq!(mesh.triangles.len(), 2 * 9);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let e = marching_cubes(&[0.0; 7], [2, 2, 2], 0.0, Lattice::INDEX).unwrap_err();
        assert!(matches!(
            e,
            GeomError::LengthMismatch {
                expected: 8,
                actual: 7,
                ..
            }
        ));
        let e = marching_cubes(&[0.0; 8], [2, 2, 2], f32::NAN, Lattice::INDEX).unwrap_err();
        assert!(matches!(e, GeomError::InvalidParameter { name: "iso", .. }));
        let bad = Lattice {
            origin: [0.0; 3],
            spacing: [1.0, 0.0, 1.0],
        };
        let e = marching_cubes(&[0.0; 8], [2, 2, 2], 0.0, bad).unwrap_err();
        assert!(matches!(e, GeomError::InvalidParameter { name: "lattice", .. }));
        let e = marching_cubes(&[], [usize::MAX, 2, 2], 0.0, Lattice::INDEX).unwrap_err();
        assert!(matches!(e, GeomError::InvalidParameter { name: "dims", .. }));
    }
}
