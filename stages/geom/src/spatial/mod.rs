//! Spatial queries over meshes: exact closest point and unsigned distance through a
//! triangle BVH, signed distance and its precomputed grid, voxel occupancy, and
//! nearest neighbours among points.

pub mod bvh;
pub mod knn;
pub mod occupancy;
pub mod signed;

pub use bvh::{closest_on_triangle, Closest, TriangleBvh};
pub use knn::{Neighbour, PointIndex, PointIndexError};
pub use occupancy::{occupancy, OccupancyGrid, OccupancySettings};
pub use signed::{SdfGrid, SignedClosest, SignedDistance};
