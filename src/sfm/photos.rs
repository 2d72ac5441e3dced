//! From photos to cameras: [`super::xfeat`] keypoints on each photo at a working size, mutual
//! matches between every pair of photos, then [`super::reconstruct`].
//!
//! XFeat's descriptors are not invariant to turning the image, and a person walking round a
//! shoe turns the floor in the frame: two photos 45° apart round it see the floor's texture
//! turned by about 40° (rendered wide set 2's photos 3 and 4: 22 of 209 matches fit a
//! fundamental matrix, no more than photos of opposite sides share by chance; with the second
//! photo turned 40° first, 354 of 424). So each photo's keypoints are also described in the
//! photo turned ([`FeatureConfig::turn_deg`]), and each pair is matched the way that matches
//! the most: one photo's turned descriptors against the other's own, either way round, which
//! covers a turn of the floor either way at one turned description per photo.
//!
//! A photo is reduced to its keypoints as soon as it is read ([`photo_features`]), so a set of
//! phone photos (144 MB each as planar floats at 4000×3000) never has to be held at once.

use nalgebra::Point2;
use rayon::prelude::*;

use super::reconstruct::{
    Matches, Photo, ReconstructConfig, ReconstructError, Reconstruction, Step,
};
use super::xfeat::{Descriptor, Keypoint, MatchConfig, XFeat, match_mutual};
use crate::detect::rotation::bilinear_or;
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
    /// Each photo's keypoints are also described in the photo turned this many degrees (0:
    /// only as it is), and each pair matched either photo turned, or neither, whichever matches
    /// the most.
    pub turn_deg: f32,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        Self {
            side: 1024,
            top_k: 2048,
            threshold: 0.05,
            matching: MatchConfig::default(),
            turn_deg: 40.0,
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
    /// Each keypoint's descriptor in the photo turned by the config's `turn_deg` (empty when
    /// it is 0).
    pub turned: Vec<Descriptor>,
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
    let fit = Letterbox::fit((w, h), working);
    let resized;
    let seen = if working == (w, h) {
        image
    } else {
        resized = PlanarRgb::from_planar(working.0, working.1, fit.rgb(image.planar()))
            .unwrap_or_else(|_| unreachable!("a resized valid image"));
        &resized
    };
    let mut keypoints = xfeat.detect(seen, config.top_k, config.threshold);
    let turned = if config.turn_deg == 0.0 {
        Vec::new()
    } else {
        let (canvas, turn) = turned(seen, f64::from(config.turn_deg));
        let points: Vec<(f32, f32)> = keypoints
            .iter()
            .map(|k| {
                let (x, y) = turn.forward(f64::from(k.x), f64::from(k.y));
                (x as f32, y as f32)
            })
            .collect();
        xfeat.describe(&canvas, &points)
    };
    if working != (w, h) {
        for k in &mut keypoints {
            let p = fit.to_source(Point2::new(f64::from(k.x), f64::from(k.y)));
            (k.x, k.y) = (p.x as f32, p.y as f32);
        }
    }
    PhotoFeatures {
        width: w as u32,
        height: h as u32,
        focal_px,
        keypoints,
        turned,
    }
}

/// Where the pixels of an image land when it is turned about its centre onto a canvas that
/// holds all of it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Turn {
    cos: f64,
    sin: f64,
    /// The image's centre and the canvas's, pixel-centre convention.
    from: (f64, f64),
    to: (f64, f64),
}

impl Turn {
    /// A turn of `degrees` (anticlockwise as the image is seen, y down) of a `width × height`
    /// image, and its canvas's size.
    fn new((width, height): (usize, usize), degrees: f64) -> (Self, (usize, usize)) {
        let (sin, cos) = degrees.to_radians().sin_cos();
        let (w, h) = (width as f64, height as f64);
        // Rounded first: 90° turns a 3×2 image onto 2×3, not 3×4 by 1e-16.
        let side = |a: f64, b: f64| ((a * cos.abs() + b * sin.abs()) * 1e9).round() / 1e9;
        let canvas = (side(w, h).ceil() as usize, side(h, w).ceil() as usize);
        let centre = |(a, b): (usize, usize)| ((a as f64 - 1.0) / 2.0, (b as f64 - 1.0) / 2.0);
        let turn = Self {
            cos,
            sin,
            from: centre((width, height)),
            to: centre(canvas),
        };
        (turn, canvas)
    }

    /// Where the image's pixel `(x, y)` lands on the canvas.
    fn forward(&self, x: f64, y: f64) -> (f64, f64) {
        let (dx, dy) = (x - self.from.0, y - self.from.1);
        (
            self.to.0 + self.cos * dx + self.sin * dy,
            self.to.1 - self.sin * dx + self.cos * dy,
        )
    }

    /// The image's pixel that lands on the canvas's `(u, v)`.
    fn back(&self, u: f64, v: f64) -> (f64, f64) {
        let (du, dv) = (u - self.to.0, v - self.to.1);
        (
            self.from.0 + self.cos * du - self.sin * dv,
            self.from.1 + self.sin * du + self.cos * dv,
        )
    }
}

/// `image` turned by `degrees` about its centre ([`Turn`]), bilinear, on a canvas that holds
/// all of it; the canvas outside the image is the image's mean colour, so that XFeat's
/// normalisation of the grey level sees about what it sees in the image itself.
fn turned(image: &PlanarRgb, degrees: f64) -> (PlanarRgb, Turn) {
    let (w, h) = (image.width(), image.height());
    let (turn, (cw, ch)) = Turn::new((w, h), degrees);
    let planes: Vec<&[f32]> = image.planar().chunks_exact(w * h).collect();
    let mean: Vec<f32> = planes
        .iter()
        .map(|p| p.iter().sum::<f32>() / p.len() as f32)
        .collect();
    // Within the pixel centres, to a millionth of a pixel.
    let within = |t: f64, n: usize| (-1e-6..=n as f64 - 1.0 + 1e-6).contains(&t);
    let mut out = Vec::with_capacity(3 * cw * ch);
    for (plane, &fill) in planes.iter().zip(&mean) {
        for v in 0..ch {
            for u in 0..cw {
                let (x, y) = turn.back(u as f64, v as f64);
                out.push(if within(x, w) && within(y, h) {
                    let p = Point2::new(x.clamp(0.0, w as f64 - 1.0), y.clamp(0.0, h as f64 - 1.0));
                    bilinear_or(plane, w, h, p, fill)
                } else {
                    fill
                });
            }
        }
    }
    let canvas = PlanarRgb::from_planar(cw, ch, out)
        .unwrap_or_else(|_| unreachable!("a canvas at least as large as a valid image"));
    (canvas, turn)
}

/// The matches between every pair of photos (pairs with none are left out): each photo's own
/// descriptors against the other's, or either photo's turned ones ([`PhotoFeatures::turned`])
/// against the other's own, whichever gives the most matches among the best
/// [`TURN_CHOICE_KEYPOINTS`] keypoints of each.
pub fn match_photos(photos: &[PhotoFeatures], config: &MatchConfig) -> Vec<Matches> {
    let own: Vec<Vec<Descriptor>> = photos
        .iter()
        .map(|p| p.keypoints.iter().map(|k| k.descriptor).collect())
        .collect();
    let pairs: Vec<(usize, usize)> = (0..photos.len())
        .flat_map(|a| (a + 1..photos.len()).map(move |b| (a, b)))
        .collect();
    pairs
        .into_par_iter()
        .map(|(a, b)| {
            let mut ways = vec![(own[a].as_slice(), own[b].as_slice())];
            if !photos[a].turned.is_empty() && !photos[b].turned.is_empty() {
                ways.push((&own[a], &photos[b].turned));
                ways.push((&photos[a].turned, &own[b]));
            }
            let (da, db) = if ways.len() == 1 {
                ways[0]
            } else {
                ways.iter()
                    .min_by_key(|(da, db)| {
                        // The first of the most: as they are, where a turn matches no more.
                        std::cmp::Reverse(match_mutual(strongest(da), strongest(db), config).len())
                    })
                    .copied()
                    .unwrap_or(ways[0])
            };
            Matches {
                a,
                b,
                pairs: match_mutual(da, db, config),
            }
        })
        .filter(|m| !m.pairs.is_empty())
        .collect()
}

/// The descriptors of a photo's [`TURN_CHOICE_KEYPOINTS`] best keypoints.
fn strongest(descriptors: &[Descriptor]) -> &[Descriptor] {
    &descriptors[..descriptors.len().min(TURN_CHOICE_KEYPOINTS)]
}

/// Keypoints of each photo (the best first) whose matches choose a pair's turn: enough to tell
/// 424 matches from 209, at a sixteenth of the full matching's cost each way.
const TURN_CHOICE_KEYPOINTS: usize = 512;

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

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    fn image(width: usize, height: usize, value: impl Fn(usize, usize, usize) -> f32) -> PlanarRgb {
        let planar = (0..3)
            .flat_map(|c| (0..height).flat_map(move |y| (0..width).map(move |x| (c, x, y))))
            .map(|(c, x, y)| value(c, x, y))
            .collect();
        PlanarRgb::from_planar(width, height, planar).unwrap()
    }

    #[test]
    fn a_quarter_turn_moves_every_pixel_to_its_place() {
        // 90° anticlockwise: a 3×2 image onto a 2×3 canvas; pixel (x, y) lands at (y, 2 − x).
        let source = image(3, 2, |c, x, y| (c * 100 + y * 10 + x) as f32);
        let (canvas, turn) = turned(&source, 90.0);
        assert_eq!((canvas.width(), canvas.height()), (2, 3));
        for (x, y) in [(0, 0), (2, 0), (1, 1), (2, 1)] {
            let (u, v) = turn.forward(x as f64, y as f64);
            assert!((u - y as f64).abs() < 1e-9 && (v - (2 - x) as f64).abs() < 1e-9);
            for c in 0..3 {
                let at = canvas.planar()[c * 6 + (2 - x) * 2 + y];
                assert!((at - (c * 100 + y * 10 + x) as f32).abs() < 1e-4, "{at}");
            }
        }
    }

    #[test]
    fn back_undoes_forward_and_the_canvas_holds_the_whole_image() {
        for degrees in [-77.0, -40.0, -3.0, 0.0, 12.5, 40.0, 135.0] {
            let (turn, (cw, ch)) = Turn::new((640, 480), degrees);
            for (x, y) in [
                (0.0, 0.0),
                (639.0, 0.0),
                (0.0, 479.0),
                (639.0, 479.0),
                (321.5, 17.25),
            ] {
                let (u, v) = turn.forward(x, y);
                let (bx, by) = turn.back(u, v);
                assert!((bx - x).abs() < 1e-9 && (by - y).abs() < 1e-9);
                assert!(
                    u > -0.5 - 1e-6 && u < cw as f64 - 0.5 + 1e-6,
                    "{degrees}°: u {u} of {cw}"
                );
                assert!(
                    v > -0.5 - 1e-6 && v < ch as f64 - 0.5 + 1e-6,
                    "{degrees}°: v {v} of {ch}"
                );
            }
        }
        let (_, canvas) = Turn::new((640, 480), 0.0);
        assert_eq!(canvas, (640, 480));
    }

    #[test]
    fn the_canvas_outside_the_image_is_its_mean_colour() {
        let source = image(4, 4, |c, x, _| if c == 0 { x as f32 / 3.0 } else { 0.25 });
        let (canvas, _) = turned(&source, 45.0);
        let plane = canvas.width() * canvas.height();
        // The canvas's corner is outside the turned image.
        assert!((canvas.planar()[0] - 0.5).abs() < 1e-6);
        assert!((canvas.planar()[plane] - 0.25).abs() < 1e-6);
    }

    #[test]
    fn a_photo_turned_40_degrees_matches_through_its_turned_descriptors() {
        // The XFeat fixture enlarged to 384×384 and the same turned 40°: the pair is matched at a
        // turn, and more of its matches land where the turn puts them than without turns.
        let dev = Device::flex();
        let xfeat = XFeat::from_safetensors(super::super::xfeat::WEIGHTS, &dev).unwrap();
        let fixture =
            PlanarRgb::decode(include_bytes!("../../tests/fixtures/xfeat/input.png")).unwrap();
        let side = 384;
        let fit = Letterbox::fit((fixture.width(), fixture.height()), (side, side));
        let photo = PlanarRgb::from_planar(side, side, fit.rgb(fixture.planar())).unwrap();
        let (other, turn) = turned(&photo, 40.0);
        let config = FeatureConfig {
            side: side.max(other.width()),
            ..FeatureConfig::default()
        };
        let features = [
            photo_features(&xfeat, &photo, None, &config),
            photo_features(&xfeat, &other, None, &config),
        ];
        let right = |features: &[PhotoFeatures]| {
            let matches = match_photos(features, &config.matching);
            matches.first().map_or(0, |m| {
                m.pairs
                    .iter()
                    .filter(|&&(i, j)| {
                        let (a, b) = (&features[0].keypoints[i], &features[1].keypoints[j]);
                        let (u, v) = turn.forward(f64::from(a.x), f64::from(a.y));
                        (u - f64::from(b.x)).hypot(v - f64::from(b.y)) < 3.0
                    })
                    .count()
            })
        };
        let without: Vec<PhotoFeatures> = features
            .iter()
            .map(|f| PhotoFeatures {
                turned: Vec::new(),
                ..f.clone()
            })
            .collect();
        let (with_turns, plain) = (right(&features), right(&without));
        assert!(
            with_turns >= 20 && with_turns >= 2 * plain,
            "{with_turns} right matches with turns, {plain} without"
        );
    }
}
