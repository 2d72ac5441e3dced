//! From photos to cameras: [`super::xfeat`] keypoints on each photo at a working size, mutual
//! matches between every pair of photos, then [`super::reconstruct`].
//!
//! A photo is reduced to its keypoints as soon as it is read ([`photo_features`]), so a set of
//! phone photos (144 MB each as planar floats at 4000×3000) never has to be held at once.

use nalgebra::Point2;
use rayon::prelude::*;

use super::reconstruct::{
    Matches, Photo, ReconstructConfig, ReconstructError, Reconstruction, Step,
};
use super::xfeat::{Keypoint, MatchConfig, XFeat, match_mutual};
use crate::detect::{Letterbox, PlanarRgb};

/// How keypoints are found and matched.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeatureConfig {
    /// The longest side a photo is brought to before XFeat sees it, pixels: reduced or
    /// enlarged. XFeat was trained on 640–1200-pixel images; a phone's 4000 pixels would only
    /// cost time and find sensor noise, and a small photo enlarged to 1 024 matches better
    /// (on the 20 rendered 640×480 sets of `tack eval-cameras`, 109 of 153 photos placed
    /// instead of 94: more of the matches between photos 30° apart are right).
    pub side: usize,
    /// Most keypoints per photo (best first).
    pub top_k: usize,
    /// Least keypoint probability (the package's 0.05).
    pub threshold: f32,
    /// Matching between photos.
    pub matching: MatchConfig,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        Self {
            side: 1024,
            top_k: 2048,
            threshold: 0.05,
            matching: MatchConfig::default(),
        }
    }
}

/// One photo reduced to what camera estimation needs.
#[derive(Debug, Clone, PartialEq)]
pub struct PhotoFeatures {
    /// The photo's width, pixels (as given, not the working size).
    pub width: u32,
    /// The photo's height, pixels.
    pub height: u32,
    /// Focal length in the photo's pixels where its file says it ([`super::exif`]).
    pub focal_px: Option<f64>,
    /// Keypoints in the photo's pixels.
    pub keypoints: Vec<Keypoint>,
}

/// The keypoints of `image`, found at the working size of `config` and given in the image's
/// own pixels (pixel-centre convention).
pub fn photo_features(
    xfeat: &XFeat,
    image: &PlanarRgb,
    focal_px: Option<f64>,
    config: &FeatureConfig,
) -> PhotoFeatures {
    let (w, h) = (image.width(), image.height());
    let scale = config.side as f64 / w.max(h) as f64;
    let working = (
        (w as f64 * scale).round() as usize,
        (h as f64 * scale).round() as usize,
    );
    let keypoints = if working == (w, h) {
        xfeat.detect(image, config.top_k, config.threshold)
    } else {
        let fit = Letterbox::fit((w, h), working);
        let resized = PlanarRgb::from_planar(working.0, working.1, fit.rgb(image.planar()))
            .unwrap_or_else(|_| unreachable!("a resized valid image"));
        let mut found = xfeat.detect(&resized, config.top_k, config.threshold);
        for k in &mut found {
            let p = fit.to_source(Point2::new(f64::from(k.x), f64::from(k.y)));
            (k.x, k.y) = (p.x as f32, p.y as f32);
        }
        found
    };
    PhotoFeatures {
        width: w as u32,
        height: h as u32,
        focal_px,
        keypoints,
    }
}

/// The matches between every pair of photos (pairs with none are left out).
pub fn match_photos(photos: &[PhotoFeatures], config: &MatchConfig) -> Vec<Matches> {
    let pairs: Vec<(usize, usize)> = (0..photos.len())
        .flat_map(|a| (a + 1..photos.len()).map(move |b| (a, b)))
        .collect();
    pairs
        .into_par_iter()
        .map(|(a, b)| Matches {
            a,
            b,
            pairs: match_mutual(&photos[a].keypoints, &photos[b].keypoints, config),
        })
        .filter(|m| !m.pairs.is_empty())
        .collect()
}

/// Cameras for the photos from their features; each decision taken is pushed onto `steps`
/// ([`super::reconstruct::reconstruct_explained`]).
pub fn estimate_cameras(
    photos: &[PhotoFeatures],
    matching: &MatchConfig,
    config: &ReconstructConfig,
    steps: &mut Vec<Step>,
) -> Result<Reconstruction, ReconstructError> {
    let matches = match_photos(photos, matching);
    let photos: Vec<Photo> = photos
        .iter()
        .map(|p| Photo {
            width: p.width,
            height: p.height,
            keypoints: p
                .keypoints
                .iter()
                .map(|k| Point2::new(f64::from(k.x), f64::from(k.y)))
                .collect(),
            focal_px: p.focal_px,
        })
        .collect();
    super::reconstruct::reconstruct_explained(&photos, &matches, config, steps)
}

/// A reconstruction's refusal with its photos named: the library names photos by index
/// ("photos 0 and 3"), a person by file name.
pub fn name_photos(error: &ReconstructError, names: &[String]) -> String {
    let listed: Vec<String> = names
        .iter()
        .enumerate()
        .map(|(i, n)| format!("{i} = {n}"))
        .collect();
    format!("{error} (photos: {})", listed.join(", "))
}
