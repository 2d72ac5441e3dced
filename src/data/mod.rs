//! Synthetic data: shoes (procedural or loaded), the renderer, and the paper's task sampler.
//!
//! Colours are display RGB in `[0, 1]` throughout (as an sRGB photo would give), so rendered
//! images and user photos reach the model in the same encoding.

pub mod absent;
pub mod clip;
pub mod load;
pub mod mesh;
pub mod photo_set;
pub mod photometric;
pub mod preview;
pub mod raster;
pub mod scene;
pub mod shoe;
pub mod skin;
#[cfg(not(target_arch = "wasm32"))]
pub mod source;
pub mod task;
