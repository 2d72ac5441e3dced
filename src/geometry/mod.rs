//! Cameras and triangulation, in f64 with nalgebra.

pub mod align;
pub mod camera;
pub mod closest_point;
pub mod triangulate;

pub use align::{rigid_fit, similarity_fit};
pub use camera::{Camera, CameraError, Intrinsics, Projection, Ray};
pub use triangulate::{
    HeatmapView, RobustPoint, TriangulationConfig, TriangulationError, intersect_rays,
    triangulate_heatmaps, triangulate_points,
};
