//! Geometry for LODE-rs.
//!
//! This crate holds the geometry every other crate shares and nothing that knows about
//! tensors: rigid transforms (the SemanticKITTI pose chain), the reference voxel grid of the
//! semantic scene completion benchmark, and, as later work lands, k-NN normals, ray traversal,
//! marching cubes and meshes.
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
//! ```

mod grid;
mod transform;

pub use grid::VoxelGrid;
pub use transform::Transform;
