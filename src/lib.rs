//! tack — few-shot 3D keypoint detection after "Few-Shot Keypoint Detection as Task Adaptation
//! via Latent Embeddings" (TACK).
//!
//! One annotated point on one image becomes a K-dimensional task embedding ([`model::Tack::encode`]);
//! a FiLM-conditioned residual U-Net finds the same point in any other view
//! ([`model::Tack::decode`]); detections from calibrated cameras are triangulated robustly
//! ([`geometry::triangulate_heatmaps`]).
//!
//! The crate compiles natively and for `wasm32-unknown-unknown`; everything here is shared by the
//! command-line tool and the browser build.

#![deny(missing_docs)]

pub mod calibration;
#[cfg(not(target_arch = "wasm32"))]
pub mod chart;
pub mod data;
pub mod detect;
#[cfg(not(target_arch = "wasm32"))]
pub mod eval;
#[cfg(not(target_arch = "wasm32"))]
pub mod experiment;
pub mod figure;
pub mod geometry;
pub mod heatmap;
pub mod io;
pub mod model;
pub mod sfm;
#[cfg(not(target_arch = "wasm32"))]
pub mod train;
#[cfg(target_arch = "wasm32")]
pub mod web;
