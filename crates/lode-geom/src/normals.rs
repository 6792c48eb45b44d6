//! Surface normals by principal component analysis over the k nearest neighbours.

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

/// How an unoriented PCA normal is flipped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum NormalOrientation {
    /// `n_z >= 0` (the reference's choice for LODE's training normals).
    PositiveZ,
    /// Towards a viewpoint (the sensor: LiDAR knows where it was).
    Towards([f32; 3]),
}

/// Eigen-decomposition of a symmetric 3x3 matrix by cyclic Jacobi rotations: eigenvalues
/// ascending and the matching unit eigenvectors (as columns `vecs[i]`).
pub fn symmetric_eigen3(m: [[f64; 3]; 3]) -> ([f64; 3], [[f64; 3]; 3]) {
    let mut a = m;
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _sweep in 0..32 {
        let off = a[0][1].abs() + a[0][2].abs() + a[1][2].abs();
        if off < 1e-15 * (a[0][0].abs() + a[1][1].abs() + a[2][2].abs()).max(1e-300) {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-300 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            // A <- J^T A J with the rotation J in the (p, q) plane.
            for k in 0..3 {
                let akp = a[k][p];
                let akq = a[k][q];
                a[k][p] = c * akp - s * akq;
                a[k][q] = s * akp + c * akq;
            }
            for k in 0..3 {
                let apk = a[p][k];
                let aqk = a[q][k];
                a[p][k] = c * apk - s * aqk;
                a[q][k] = s * apk + c * aqk;
            }
            for row in v.iter_mut() {
                let vp = row[p];
                let vq = row[q];
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&i, &j| a[i][i].total_cmp(&a[j][j]));
    let vals = idx.map(|i| a[i][i]);
    let vecs = idx.map(|i| [v[0][i], v[1][i], v[2][i]]);
    (vals, vecs)
}

/// Unit normals of `points` by PCA over each point's `k` nearest neighbours (the point
/// itself included): the eigenvector of the smallest eigenvalue of the neighbourhood
/// covariance, oriented by `orientation`. Parallel over points; deterministic (ties in the
/// k-NN query are resolved by the tree, which is built the same way every time).
pub fn pca_normals(points: &[[f32; 3]], k: usize, orientation: NormalOrientation) -> Vec<[f32; 3]> {
    if points.is_empty() {
        return Vec::new();
    }
    let k = k.clamp(1, points.len());
    let tree: ImmutableKdTree<f32, 3> = ImmutableKdTree::new_from_slice(points).expect("non-empty point set");
    let kk = NonZero::new(k).expect("k >= 1");
    points
        .par_iter()
        .map(|p| {
            let nn = tree.query(p).nearest_n::<SquaredEuclidean<f32>>(kk).execute();
            let mut mean = [0.0f64; 3];
            for r in &nn {
                let q = points[r.item as usize];
                for a in 0..3 {
                    mean[a] += q[a] as f64;
                }
            }
            let inv = 1.0 / nn.len() as f64;
            mean.iter_mut().for_each(|m| *m *= inv);
            let mut cov = [[0.0f64; 3]; 3];
            for r in &nn {
                let q = points[r.item as usize];
                let d = [
                    q[0] as f64 - mean[0],
                    q[1] as f64 - mean[1],
                    q[2] as f64 - mean[2],
                ];
                for i in 0..3 {
                    for j in 0..3 {
                        cov[i][j] += d[i] * d[j] * inv;
                    }
                }
            }
            let (_, vecs) = symmetric_eigen3(cov);
            let mut n = vecs[0];
            let flip = match orientation {
                NormalOrientation::PositiveZ => n[2] < 0.0,
                NormalOrientation::Towards(s) => {
                    let to = [s[0] - p[0], s[1] - p[1], s[2] - p[2]];
                    (n[0] * to[0] as f64 + n[1] * to[1] as f64 + n[2] * to[2] as f64) < 0.0
                }
            };
            if flip {
                n = n.map(|x| -x);
            }
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-30);
            n.map(|x| (x / len) as f32)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eigen_of_a_known_matrix() {
        // Eigenvalues 1, 2, 4 in a rotated basis.
        let (c, s) = (0.6f64, 0.8f64);
        let r = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
        let d = [2.0, 4.0, 1.0];
        let mut m = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] = (0..3).map(|k| r[i][k] * d[k] * r[j][k]).sum();
            }
        }
        let (vals, vecs) = symmetric_eigen3(m);
        assert!(
            (vals[0] - 1.0).abs() < 1e-12 && (vals[1] - 2.0).abs() < 1e-12 && (vals[2] - 4.0).abs() < 1e-12
        );
        assert!((vecs[0][2].abs() - 1.0).abs() < 1e-12);
        assert!((vecs[1][0].abs() - c).abs() < 1e-12 && (vecs[1][1].abs() - s).abs() < 1e-12);
    }

    #[test]
    fn normals_of_a_plane_and_a_wall() {
        // Integer voxel centres of a floor z = 0 and a wall x = 30.
        let mut pts = Vec::new();
        for x in 0..15 {
            for y in 0..15 {
                pts.push([x as f32, y as f32, 0.0]);
            }
        }
        let floor = pts.len();
        for y in 0..15 {
            for z in 3..15 {
                pts.push([30.0, y as f32, z as f32]);
            }
        }
        let n = pca_normals(&pts, 30, NormalOrientation::PositiveZ);
        assert!(
            (n[7 * 15 + 7][2] - 1.0).abs() < 1e-5,
            "floor normal {:?}",
            n[7 * 15 + 7]
        );
        let w = floor + 7 * 12 + 5;
        assert!((n[w][0].abs() - 1.0).abs() < 1e-5, "wall normal {:?}", n[w]);
        let n = pca_normals(&pts, 30, NormalOrientation::Towards([0.0, 7.0, 5.0]));
        assert!(
            (n[w][0] + 1.0).abs() < 1e-5,
            "wall normal faces the viewpoint: {:?}",
            n[w]
        );
    }
}
