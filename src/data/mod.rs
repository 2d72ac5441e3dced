//! Synthetic data: meshes and the renderer that turns them into training images.

pub mod mesh;
pub mod raster;
pub mod shoe;
