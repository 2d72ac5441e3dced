//! Cameras from a person's own photos, with no calibration file (issue 27): structure from
//! motion on the correspondences between the photos.
//!
//! A reconstruction starts from the two views that [`two_view`] relates best (their relative
//! pose from correspondences, robust to wrong matches), triangulates what they share, and
//! registers every further view by [`pnp`] (its pose from the points it sees that are already
//! known), and [`bundle`] refines every camera and point together; [`reconstruct`] runs the
//! whole of it on a photo set's keypoint matches. [`exif`] gives a photo's focal length where
//! its file says it, [`shoe_size`] a metric scale from a shoe size, and [`xfeat`] the local
//! features whose matches feed it all; [`photos`] runs the whole path from photos to cameras,
//! and [`accuracy`] measures it against known cameras.

pub mod accuracy;
pub mod bundle;
pub mod exif;
pub mod homography;
pub mod photos;
pub mod pnp;
pub mod ransac;
pub mod reconstruct;
pub mod shoe_size;
pub mod two_view;
pub mod xfeat;
