//! The marching-cubes case table, derived from the cube's faces rather than typed in.
//!
//! Corner `c` of a cell is at offset `(c & 1, (c >> 1) & 1, (c >> 2) & 1)`; the case index has
//! bit `c` set when corner `c` is at or above the iso level. The twelve edges are numbered by
//! axis: x-edges `0..4` are `cy + 2 cz` (from corner `(0, cy, cz)` to `(1, cy, cz)`), y-edges
//! `4..8` are `4 + cx + 2 cz`, z-edges `8..12` are `8 + cx + 2 cy`.
//!
//! The derivation, for each of the 256 cases:
//! 1. On each of the six faces, walk the four corners counter-clockwise as seen from outside the
//!    cell. An edge whose corners differ is an *exit* (above to below) or an *entry* (below to
//!    above); exits and entries alternate.
//! 2. Join every exit to the previous entry on the walk with a segment from the exit to the
//!    entry. On a face with two crossings that is the only choice; on an ambiguous face (four
//!    crossings, corners alternating) it cuts off the two corners above the level, so the region
//!    below the level is joined across the face.
//! 3. Every crossing edge lies on two faces, is an exit on one and an entry on the other (the
//!    faces' walks run along it in opposite directions), so it starts exactly one segment and
//!    ends exactly one: the segments form directed loops. Each loop is fanned into triangles.
//!
//! Why this is watertight and consistently oriented: the cell on the other side of a face walks
//! it the other way round, which swaps exits and entries and reverses "previous"; it therefore
//! pairs the same two edges and runs the shared segment in the opposite direction, which is the
//! condition for two oriented polygons to meet along an edge of a closed oriented surface. The
//! classic Lorensen-Cline table resolves ambiguous faces per case and leaves cracks between
//! some complementary cases; this one decides from the face's four signs only.
//!
//! The orientation is fixed once at the end (see [`derive`]) so that triangles wound
//! counter-clockwise have normals pointing towards increasing field values.

/// The triangles of every case: `triangles[offsets[c]..offsets[c + 1]]` are case `c`'s, as
/// triples of edge numbers.
#[derive(Debug)]
pub(crate) struct CaseTable {
    pub(crate) offsets: [u16; 257],
    pub(crate) triangles: Vec<[u8; 3]>,
    /// Bit `e` set when edge `e` carries a vertex in that case (the classic "edge table").
    pub(crate) edge_masks: [u16; 256],
}

impl CaseTable {
    /// Case `case`'s triangles, as triples of edge numbers.
    #[inline]
    pub(crate) fn triangles(&self, case: usize) -> &[[u8; 3]] {
        &self.triangles[self.offsets[case] as usize..self.offsets[case + 1] as usize]
    }
}

/// The table, derived on first use (a few microseconds).
pub(crate) static CASES: std::sync::LazyLock<CaseTable> = std::sync::LazyLock::new(derive);

/// The corners of edge `e`, lower corner first.
pub(crate) const fn edge_corners(e: usize) -> (usize, usize) {
    let (axis, a, b) = (e / 4, e & 1, (e >> 1) & 1);
    // The two coordinates other than `axis`, in increasing axis order.
    let lo = match axis {
        0 => (a << 1) | (b << 2),
        1 => a | (b << 2),
        _ => a | (b << 1),
    };
    (lo, lo | (1 << axis))
}

/// The edge joining corners `a` and `b`, which differ in exactly one coordinate.
const fn edge_between(a: usize, b: usize) -> usize {
    let axis = (a ^ b).trailing_zeros() as usize;
    let lo = a & b;
    let (cx, cy, cz) = (lo & 1, (lo >> 1) & 1, (lo >> 2) & 1);
    match axis {
        0 => cy + 2 * cz,
        1 => 4 + cx + 2 * cz,
        _ => 8 + cx + 2 * cy,
    }
}

/// The six faces, each as its four corners counter-clockwise seen from outside the cell.
fn faces() -> [[usize; 4]; 6] {
    let mut faces = [[0; 4]; 6];
    for axis in 0..3 {
        // (u, v, axis) is a right-handed frame, so (0,0) (1,0) (1,1) (0,1) in (u, v) runs
        // counter-clockwise seen from +axis.
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        for side in 0..2 {
            let mut quad = [0; 4];
            for (k, (qu, qv)) in [(0, 0), (1, 0), (1, 1), (0, 1)].into_iter().enumerate() {
                quad[k] = (side << axis) | (qu << u) | (qv << v);
            }
            if side == 0 {
                // The outward normal is -axis: the same walk seen from the other side.
                quad.reverse();
            }
            faces[2 * axis + side] = quad;
        }
    }
    faces
}

/// Case `case`'s triangles in loop order, before the global orientation is fixed.
fn case_triangles(case: usize, faces: &[[usize; 4]; 6]) -> Vec<[u8; 3]> {
    let above = |c: usize| (case >> c) & 1 == 1;
    let mut next = [usize::MAX; 12];
    for face in faces {
        // Crossing edges in walk order, with whether each is an exit.
        let mut crossings = [(0usize, false); 4];
        let mut n = 0;
        for i in 0..4 {
            let (a, b) = (face[i], face[(i + 1) % 4]);
            if above(a) != above(b) {
                crossings[n] = (edge_between(a, b), above(a));
                n += 1;
            }
        }
        for k in 0..n {
            let (edge, exit) = crossings[k];
            if exit {
                // Exits and entries alternate, so the previous crossing is an entry.
                let (entry, entry_is_exit) = crossings[(k + n - 1) % n];
                debug_assert!(!entry_is_exit && next[edge] == usize::MAX);
                next[edge] = entry;
            }
        }
    }
    let mut triangles = Vec::new();
    let mut seen = [false; 12];
    for start in 0..12 {
        if next[start] == usize::MAX || seen[start] {
            continue;
        }
        let mut polygon = Vec::with_capacity(12);
        let mut e = start;
        while !seen[e] {
            seen[e] = true;
            polygon.push(e as u8);
            e = next[e];
        }
        debug_assert_eq!(e, start, "segments must close into loops");
        let n = polygon.len();
        let allowed = |u: u8, v: u8| {
            let (i, j) = (
                polygon.iter().position(|&p| p == u).expect("on the loop"),
                polygon.iter().position(|&p| p == v).expect("on the loop"),
            );
            let neighbours = (i + 1) % n == j || (j + 1) % n == i;
            neighbours || face_mask(u as usize) & face_mask(v as usize) == 0
        };
        let tris = triangulate(&polygon, &allowed)
            .unwrap_or_else(|| panic!("case {case}: loop {polygon:?} has no admissible triangulation"));
        triangles.extend(tris);
    }
    triangles
}

/// The faces (bit `2 axis + side`) that edge `e` lies on.
fn face_mask(e: usize) -> u8 {
    let (lo, hi) = edge_corners(e);
    let mut mask = 0;
    for axis in 0..3 {
        for side in 0..2 {
            if (lo >> axis) & 1 == side && (hi >> axis) & 1 == side {
                mask |= 1 << (2 * axis + side);
            }
        }
    }
    mask
}

/// Triangulates the polygon `poly` (in loop order, so the triangles keep its orientation)
/// using only chords for which `allowed` holds.
///
/// A chord between two vertices on one cell face would lie in that face, where the
/// neighbouring cell may draw the same chord: four triangles on one edge. So chords must join
/// vertices with no face in common; a plain fan does not always manage that (a loop can
/// visit the four crossings of an ambiguous face), hence the search, which over loops of at
/// most twelve vertices is instant.
fn triangulate(poly: &[u8], allowed: &impl Fn(u8, u8) -> bool) -> Option<Vec<[u8; 3]>> {
    let n = poly.len();
    if n < 3 {
        return Some(Vec::new());
    }
    for k in 1..n - 1 {
        let left_ok = k == 1 || allowed(poly[0], poly[k]);
        let right_ok = k == n - 2 || allowed(poly[k], poly[n - 1]);
        if !(left_ok && right_ok) {
            continue;
        }
        let (Some(left), Some(right)) = (
            triangulate(&poly[..=k], allowed),
            triangulate(&poly[k..], allowed),
        ) else {
            continue;
        };
        let mut tris = vec![[poly[0], poly[k], poly[n - 1]]];
        tris.extend(left);
        tris.extend(right);
        return Some(tris);
    }
    None
}

fn edge_midpoint(e: usize) -> [f64; 3] {
    let (a, b) = edge_corners(e);
    let p = |c: usize| [(c & 1) as f64, ((c >> 1) & 1) as f64, ((c >> 2) & 1) as f64];
    let (pa, pb) = (p(a), p(b));
    [
        0.5 * (pa[0] + pb[0]),
        0.5 * (pa[1] + pb[1]),
        0.5 * (pa[2] + pb[2]),
    ]
}

/// Derives the table (see the module documentation).
pub(crate) fn derive() -> CaseTable {
    let faces = faces();
    let mut all: Vec<Vec<[u8; 3]>> = (0..256).map(|c| case_triangles(c, &faces)).collect();

    // Fix the orientation from case 1 (only corner 0, the origin, above the level): the field
    // increases towards the origin, so the normal must point along (-1, -1, -1).
    let [a, b, c] = all[1][0].map(|e| edge_midpoint(e as usize));
    let (u, v) = (
        [b[0] - a[0], b[1] - a[1], b[2] - a[2]],
        [c[0] - a[0], c[1] - a[1], c[2] - a[2]],
    );
    let normal = [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ];
    if normal[0] + normal[1] + normal[2] > 0.0 {
        for tris in &mut all {
            for t in tris.iter_mut() {
                t.swap(1, 2);
            }
        }
    }

    let mut offsets = [0u16; 257];
    let mut edge_masks = [0u16; 256];
    let mut triangles = Vec::new();
    for (case, tris) in all.iter().enumerate() {
        for t in tris {
            for &e in t {
                edge_masks[case] |= 1 << e;
            }
        }
        triangles.extend_from_slice(tris);
        offsets[case + 1] = triangles.len() as u16;
    }
    CaseTable {
        offsets,
        triangles,
        edge_masks,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edges_and_corners_agree() {
        for e in 0..12 {
            let (a, b) = edge_corners(e);
            assert_eq!(edge_between(a, b), e);
            assert_eq!((a ^ b).count_ones(), 1);
            assert!(a < b);
        }
    }

    #[test]
    fn faces_are_counter_clockwise_from_outside() {
        for face in faces() {
            let p = |c: usize| [(c & 1) as f64, ((c >> 1) & 1) as f64, ((c >> 2) & 1) as f64];
            let [a, b, c, _] = face.map(p);
            let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
            let n = [
                u[1] * v[2] - u[2] * v[1],
                u[2] * v[0] - u[0] * v[2],
                u[0] * v[1] - u[1] * v[0],
            ];
            // The outward normal points from the cell centre to the face centre.
            let centre: Vec<f64> = (0..3)
                .map(|k| face.iter().map(|&q| p(q)[k]).sum::<f64>() / 4.0 - 0.5)
                .collect();
            assert!(n[0] * centre[0] + n[1] * centre[1] + n[2] * centre[2] > 0.0);
        }
    }

    #[test]
    fn edge_mask_is_the_set_of_crossing_edges() {
        let table = derive();
        assert_eq!(table.offsets[1] - table.offsets[0], 0);
        assert_eq!(table.triangles(255).len(), 0);
        let mut most = 0;
        for case in 0..256 {
            let mut crossing = 0u16;
            for e in 0..12 {
                let (a, b) = edge_corners(e);
                if (case >> a) & 1 != (case >> b) & 1 {
                    crossing |= 1 << e;
                }
            }
            assert_eq!(table.edge_masks[case], crossing, "case {case}");
            // Each crossing edge is in exactly one loop, and a loop of k edges gives k - 2
            // triangles.
            most = most.max(table.triangles(case).len());
        }
        assert!(most <= 12);
    }

    #[test]
    fn ambiguous_faces_join_the_region_below() {
        let table = derive();
        // Corners 0 and 3 (diagonal on the z = 0 face) above: two separate corner triangles.
        assert_eq!(table.triangles(0b0000_1001).len(), 2);
        // The same two corners below: the region below is one tube across the face, a band
        // of four triangles around it.
        assert_eq!(table.triangles(0b1111_0110).len(), 4);
        // Unambiguous cases triangulate as in the classic table: one corner, one edge, one
        // face.
        assert_eq!(table.triangles(0b0000_0001).len(), 1);
        assert_eq!(table.triangles(0b0000_0011).len(), 2);
        assert_eq!(table.triangles(0b0000_1111).len(), 2);
    }

    #[test]
    fn complement_has_the_same_edges() {
        let table = derive();
        for case in 0..256 {
            assert_eq!(table.edge_masks[case], table.edge_masks[255 - case]);
        }
    }
}
