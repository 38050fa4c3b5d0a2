//! Spatial queries over meshes: exact closest point and unsigned distance through a
//! triangle BVH, signed distance and its precomputed grid, lazily filled distance bounds, voxel occupancy, and
//! nearest neighbours among points.

pub mod bvh;
pub mod far;
pub mod knn;
pub mod occupancy;
pub mod signed;

pub use bvh::{closest_on_triangle, closest_on_triangle_f64, Closest, Closest64, TriangleBvh};
pub use far::LazyDistanceBound;
pub use knn::{Neighbour, PointIndex, PointIndexError};
pub use occupancy::{occupancy, OccupancyGrid, OccupancySettings};
pub use signed::{SdfGrid, SignedClosest, SignedDistance};
