//! Geometry for LODE-rs.
//!
//! This crate holds the geometry every other crate shares and nothing that knows about
//! tensors: rigid transforms (the SemanticKITTI pose chain), the reference voxel grid of the
//! semantic scene completion benchmark, analytic primitives (planes, height fields, boxes,
//! cylinders, ellipsoids, triangles) with exact ray intersection, a bounding volume hierarchy
//! over them, the exact voxel traversal of a segment (Amanatides-Woo), PCA normals over the k
//! nearest neighbours, and marching cubes into triangle meshes written as PLY.
//!
//! ```
//! use lode_geom::{Transform, VoxelGrid};
//!
//! let grid = VoxelGrid::SEMANTIC_KITTI;
//! // The voxel that contains a point 10 m ahead of the sensor, on the ground.
//! let v = grid.voxel_of([10.0, 0.0, -1.7]).unwrap();
//! assert_eq!(v, [50, 128, 1]);
//! let back = grid.voxel_centre(v);
//! assert!((back[0] - 10.1).abs() < 1e-5);
//!
//! let t = Transform::from_translation([1.0, 2.0, 3.0]);
//! assert_eq!(t.inverse().apply([1.0, 2.0, 3.0]), [0.0, 0.0, 0.0]);
//!
//! // A pole 8 m ahead, seen by a ray from the sensor; then the voxels that ray crosses.
//! use lode_geom::{Bvh, Primitive, Ray, Shape};
//! let pole = Shape::Cylinder { base: [8.0, 0.0, -1.73], radius: 0.1, height: 5.0 };
//! let bvh = Bvh::new(vec![Primitive { shape: pole, id: 80 }]);
//! let hit = bvh.intersect(&Ray::new([0.0; 3], [1.0, 0.0, 0.0]), 120.0).unwrap();
//! assert!((hit.t - 7.9).abs() < 1e-5 && hit.id == 80);
//! let crossed: Vec<[usize; 3]> = grid.traverse([0.0, 0.0, 0.0], [hit.t, 0.0, 0.0]).collect();
//! assert_eq!(crossed.len(), 40); // 7.9 m in 0.2 m voxels
//! ```

mod bvh;
mod dda;
mod grid;
mod marching_cubes;
mod mc_tables;
mod mesh;
mod normals;
mod shape;
mod transform;
mod visibility;

pub use bvh::Bvh;
pub use dda::VoxelTraversal;
pub use grid::VoxelGrid;
pub use marching_cubes::{Lattice, marching_cubes};
pub use mesh::{GeomError, PlyFormat, TriangleMesh, read_ply};
pub use normals::{NormalOrientation, pca_normals, symmetric_eigen3};
pub use shape::{Aabb, Hit, Primitive, Ray, Shape, T_MIN, height_field_triangles};
pub use transform::Transform;
pub use visibility::{Carving, seen_free};
