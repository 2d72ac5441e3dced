//! Following a point from one video frame to the next by its pixels, beside the network (issue
//! 42's tracking bars).
//!
//! The detector finds a keypoint anew in every frame, from its embedding, and is off by a bias
//! that changes slowly with the view: on `tack clip`'s clips 8–17 px, though the toe moves only
//! a few pixels a frame. Pyramidal Lucas–Kanade optical flow ([`optical_flow_lk`]) carries the
//! clicked point itself from frame to frame instead, to within a pixel a frame, with a
//! forward–backward check that says when it has lost it. Its error grows as it drifts, so the
//! tracker (`super::track`) keeps it only while it stays near the detector's point.
//!
//! A point lost (the camera looked away, the shoe left) is taken back only where the detector's
//! point looks like the point did: the best zero-mean normalised cross-correlation of its
//! remembered patches ([`Template`]) near the detection. Without the shoe in view nothing
//! matches, so the track says "not found" rather than follow the detector into the room.

use image::GrayImage;
use nalgebra::Point2;
use optical_flow_lk::{TrackParams, TrackStatus, TrackerContext};
use serde::{Deserialize, Serialize};

use super::PlanarRgb;

/// How points are followed by their pixels. Sizes are fractions of the frame's longer side, so
/// a 640×480 camera is followed as its 320×240 half is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FlowConfig {
    /// Lucas–Kanade's window side at 320 px of frame side (odd). 11: on five clips, followed
    /// by flow alone from the click (a prototype with OpenCV's `calcOpticalFlowPyrLK`, the same
    /// method), the mean of their median distances from the truth was 5.9 px with 11, 7.1 with
    /// 15 and 7.4 with 9.
    pub window_at_320: usize,
    /// Pyramid levels, the full frame included: 4 follows motions of some 40 px a frame.
    pub levels: usize,
    /// Largest forward–backward round trip, pixels: a point that does not come back to within
    /// it was occluded or slid off its corner.
    pub fb_threshold: f32,
    /// Largest distance between the flow's point and the detector's, as a fraction of the
    /// frame's side, beyond which the flow has slipped. 0.08 (26 px at 320): the detector's
    /// median distance from the toe on the clips is 8–17 px, and the flow's drift over 60
    /// frames reaches 10–27 px.
    pub max_disagreement: f64,
    /// How far the detector's point may lie from the point of the frame before, as a fraction of
    /// the frame's side, to be taken where the flow lost the point and its looks do not match
    /// yet (it moved or turned too fast). 0.08; twice that followed the detector's bias on the
    /// clips (the mean median 5.5 → 8.0 px on clips 5–9) and let 7 of 115 frames without the
    /// shoe through.
    pub max_jump: f64,
    /// Half the side of a remembered patch, as a fraction of the frame's side (0.04: 27 px
    /// patches at 320).
    pub patch_half: f64,
    /// How far from the detector's point a lost point's patches are looked for, as a fraction of
    /// the frame's side (0.06: 19 px at 320; the detector is 10–30 px off a shoe just back in
    /// view). 0.1 and 0.14 gave the same counts on the clips (one held-out clip kept 3 frames
    /// more), but 0.1 cost 2.8 times the search: while a point is lost every frame is
    /// searched, and `tack track` fell from 23 to 8 frames/s on a leave-and-return clip.
    pub search: f64,
    /// The correlation at which a lost point counts as found again. With 0.8, on five clips
    /// whose camera looks away for 20 frames (`tack clip --away 20`, indices 0–4), every frame
    /// without the shoe stayed "not found" (115 of 115; 0.75 the same), and the toe was found
    /// again within 10 px in 4 of them (within 2 frames); patches of 21 px searched within 12
    /// let 2 frames through and found it again in 3.
    pub min_similarity: f64,
    /// A patch is remembered every this many frames the point is followed, so a point that
    /// comes back turned may still match one of them.
    pub patch_every: usize,
    /// The most patches remembered per point (the clicked one is always kept).
    pub max_patches: usize,
}

impl Default for FlowConfig {
    fn default() -> Self {
        Self {
            window_at_320: 11,
            levels: 4,
            fb_threshold: 1.0,
            max_disagreement: 0.08,
            max_jump: 0.08,
            patch_half: 0.04,
            search: 0.06,
            min_similarity: 0.8,
            patch_every: 5,
            max_patches: 8,
        }
    }
}

impl FlowConfig {
    /// The Lucas–Kanade parameters for frames whose longer side is `side` pixels.
    fn params(&self, side: usize) -> TrackParams {
        let scaled = (self.window_at_320 as f64 * side as f64 / 320.0).round() as usize;
        TrackParams {
            // The crate asks for an odd side.
            window_size: scaled.max(5) | 1,
            max_iterations: 30,
            min_eigen_threshold: optical_flow_lk::DEFAULT_MIN_EIGEN_THRESHOLD,
        }
    }

    /// `fraction` of a `side`-pixel frame side, in whole pixels (at least one).
    fn pixels(fraction: f64, side: usize) -> usize {
        ((fraction * side as f64).round() as usize).max(1)
    }
}

/// The image's luma (BT.601, as video is coded), 8-bit: what optical flow and the patches see.
pub fn luma(image: &PlanarRgb) -> GrayImage {
    let (w, h) = (image.width(), image.height());
    let plane = w * h;
    let p = image.planar();
    let pixels = (0..plane)
        .map(|i| {
            let y = 0.299 * p[i] + 0.587 * p[plane + i] + 0.114 * p[2 * plane + i];
            (y * 255.0).round().clamp(0.0, 255.0) as u8
        })
        .collect();
    GrayImage::from_raw(w as u32, h as u32, pixels).expect("w · h pixels")
}

/// The zero-mean normalised cross-correlation of two equally long samples, in `[−1, 1]`: 1
/// where one is the other brightened and contrasted, so a lamp or the camera's exposure does
/// not hide a match. 0 where either is flat (no texture says nothing).
pub fn correlation(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len(), "samples of one size");
    let n = a.len() as f64;
    if n == 0.0 {
        return 0.0;
    }
    let mean = |v: &[f32]| v.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
    let (ma, mb) = (mean(a), mean(b));
    let (mut ab, mut aa, mut bb) = (0.0, 0.0, 0.0);
    for (&x, &y) in a.iter().zip(b) {
        let (x, y) = (f64::from(x) - ma, f64::from(y) - mb);
        ab += x * y;
        aa += x * x;
        bb += y * y;
    }
    // Flat to within a grey level's rounding over the whole patch.
    if aa * bb < 1e-12 {
        return 0.0;
    }
    ab / (aa * bb).sqrt()
}

/// A square patch of luma around a point, remembered to recognise the point later.
#[derive(Debug, Clone, PartialEq)]
pub struct Template {
    half: usize,
    /// The patch's pixels less their mean, row by row.
    centred: Vec<f32>,
    /// The length of `centred`.
    norm: f64,
}

impl Template {
    /// The `(2·half + 1)²` pixels of `image` around the pixel nearest `at`; `None` where the
    /// patch would leave the image.
    pub fn cut(image: &GrayImage, at: Point2<f64>, half: usize) -> Option<Self> {
        let (cx, cy) = (at.x.round(), at.y.round());
        let h = half as f64;
        let (w, hh) = (f64::from(image.width()), f64::from(image.height()));
        if !(cx - h >= 0.0 && cy - h >= 0.0 && cx + h < w && cy + h < hh) {
            return None;
        }
        let values = patch(image, cx as usize, cy as usize, half);
        let mean = values.iter().map(|&v| f64::from(v)).sum::<f64>() / values.len() as f64;
        let centred: Vec<f32> = values
            .iter()
            .map(|&v| (f64::from(v) - mean) as f32)
            .collect();
        let norm = centred
            .iter()
            .map(|&c| f64::from(c) * f64::from(c))
            .sum::<f64>()
            .sqrt();
        Some(Self {
            half,
            centred,
            norm,
        })
    }

    /// [`correlation`] of this patch with the one of `image` centred on `(x, y)` (inside it),
    /// in one pass and no copy: the patch sums to zero, so the window's mean drops out of the
    /// cross term.
    fn correlation_at(&self, image: &GrayImage, x: usize, y: usize) -> f64 {
        let w = image.width() as usize;
        let side = 2 * self.half + 1;
        let raw = image.as_raw();
        let (mut cross, mut sum, mut squares) = (0.0f64, 0.0f64, 0.0f64);
        for (row, template) in (y - self.half..=y + self.half).zip(self.centred.chunks(side)) {
            let start = row * w + x - self.half;
            for (&v, &c) in raw[start..start + side].iter().zip(template) {
                let v = f32::from(v);
                cross += f64::from(c * v);
                sum += f64::from(v);
                squares += f64::from(v * v);
            }
        }
        let spread = squares - sum * sum / (side * side) as f64;
        if self.norm * self.norm * spread < 1e-12 {
            return 0.0;
        }
        cross / (self.norm * spread.sqrt())
    }

    /// Where near `around` (within `radius` pixels on each axis) `image` looks most like this
    /// patch, and how much (the correlation); `None` where no patch there fits in the image.
    /// Every position is tried: searching every second one and then around the best moved one
    /// clip's track 5 px further off (6.65 → 11.69 px median).
    pub fn best_match(
        &self,
        image: &GrayImage,
        around: Point2<f64>,
        radius: usize,
    ) -> Option<(Point2<f64>, f64)> {
        let (w, h) = (image.width() as i64, image.height() as i64);
        let (half, r) = (self.half as i64, radius as i64);
        let (cx, cy) = (around.x.round() as i64, around.y.round() as i64);
        let mut best: Option<(Point2<f64>, f64)> = None;
        for y in (cy - r).max(half)..=(cy + r).min(h - 1 - half) {
            for x in (cx - r).max(half)..=(cx + r).min(w - 1 - half) {
                let c = self.correlation_at(image, x as usize, y as usize);
                if best.is_none_or(|(_, b)| c > b) {
                    best = Some((Point2::new(x as f64, y as f64), c));
                }
            }
        }
        best
    }
}

/// The `(2·half + 1)²` pixels centred on `(x, y)`, row by row (inside the image).
fn patch(image: &GrayImage, x: usize, y: usize, half: usize) -> Vec<f32> {
    let w = image.width() as usize;
    let raw = image.as_raw();
    (y - half..=y + half)
        .flat_map(|row| raw[row * w + x - half..=row * w + x + half].iter())
        .map(|&v| f32::from(v))
        .collect()
}

/// The side, pixels, of the frames patches are compared in: a 640×480 camera's are halved, so
/// the search costs what it does at 320×240 (some 5 ms natively per patch), and the
/// patches keep their size in the scene.
const PATCH_SCALE_SIDE: u32 = 320;

/// A frame at the scale its patches are cut and compared at ([`PATCH_SCALE_SIDE`]): the frame
/// itself where it is small enough, so the tracker copies nothing each frame.
pub struct PatchFrame<'a> {
    image: std::borrow::Cow<'a, GrayImage>,
    /// Frame pixels per patch-frame pixel (an integer, 1 for small frames).
    factor: u32,
}

impl<'a> PatchFrame<'a> {
    /// `frame` reduced by the whole factor that brings its longer side nearest
    /// [`PATCH_SCALE_SIDE`] (never enlarged).
    pub fn of(frame: &'a GrayImage) -> Self {
        let side = frame.width().max(frame.height());
        let factor = ((f64::from(side) / f64::from(PATCH_SCALE_SIDE)).round() as u32).max(1);
        let image = if factor == 1 {
            std::borrow::Cow::Borrowed(frame)
        } else {
            let (w, h) = (
                (frame.width() / factor).max(1),
                (frame.height() / factor).max(1),
            );
            std::borrow::Cow::Owned(image::imageops::resize(
                frame,
                w,
                h,
                image::imageops::FilterType::Triangle,
            ))
        };
        Self { image, factor }
    }

    fn side(&self) -> usize {
        self.image.width().max(self.image.height()) as usize
    }

    /// A frame point in this frame's pixels (pixel centres map to pixel centres).
    fn to_patch(&self, p: Point2<f64>) -> Point2<f64> {
        let f = f64::from(self.factor);
        Point2::new((p.x + 0.5) / f - 0.5, (p.y + 0.5) / f - 0.5)
    }

    /// A point of this frame in the frame's pixels.
    fn to_frame(&self, p: Point2<f64>) -> Point2<f64> {
        let f = f64::from(self.factor);
        Point2::new((p.x + 0.5) * f - 0.5, (p.y + 0.5) * f - 0.5)
    }
}

/// Optical flow over a video: the last frame's pyramid, kept so each frame is built once.
#[derive(Default)]
pub struct Flow {
    context: TrackerContext,
    /// The last frame's size; flow across a change of size is none.
    size: Option<(u32, u32)>,
}

impl std::fmt::Debug for Flow {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Flow").field("size", &self.size).finish()
    }
}

impl Clone for Flow {
    /// A fresh flow: the pyramids are a cache, rebuilt from the next frame.
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl Flow {
    /// Moves on to `frame`, and follows `points` (of the frame before; `None`: not followed)
    /// into it: where each is now, `None` where the flow lost it (out of the frame, too flat,
    /// or failing the round trip). On the first frame, or one of another size, nothing is
    /// followed.
    pub fn advance(
        &mut self,
        frame: &GrayImage,
        points: &[Option<Point2<f64>>],
        config: &FlowConfig,
    ) -> Vec<Option<Point2<f64>>> {
        let continues = self.size == Some(frame.dimensions());
        self.size = Some(frame.dimensions());
        self.context.advance(frame, config.levels);
        if !continues {
            return vec![None; points.len()];
        }
        follow(&mut self.context, frame, points, config)
    }

    /// Follows `points` of `image` (a picture the points were clicked on, e.g. a frame of this
    /// video) into `frame`, without moving the video on. `None` each where the sizes differ.
    pub fn from_picture(
        image: &GrayImage,
        frame: &GrayImage,
        points: &[Option<Point2<f64>>],
        config: &FlowConfig,
    ) -> Vec<Option<Point2<f64>>> {
        if image.dimensions() != frame.dimensions() {
            return vec![None; points.len()];
        }
        let mut context = TrackerContext::new();
        context.prepare(image, frame, config.levels);
        follow(&mut context, frame, points, config)
    }
}

/// `points` followed through `context`'s prepared pair of frames (`frame` the second).
fn follow(
    context: &mut TrackerContext,
    frame: &GrayImage,
    points: &[Option<Point2<f64>>],
    config: &FlowConfig,
) -> Vec<Option<Point2<f64>>> {
    let side = frame.width().max(frame.height()) as usize;
    let (w, h) = (f64::from(frame.width()), f64::from(frame.height()));
    let inside = |p: &Point2<f64>| p.x.is_finite() && p.y.is_finite() && p.x >= 0.0 && p.y >= 0.0;
    let followed: Vec<(usize, (f32, f32))> = points
        .iter()
        .enumerate()
        .filter_map(|(i, p)| {
            p.filter(|p| inside(p) && p.x < w && p.y < h)
                .map(|p| (i, p))
        })
        .map(|(i, p)| (i, (p.x as f32, p.y as f32)))
        .collect();
    let mut out = vec![None; points.len()];
    if followed.is_empty() {
        return out;
    }
    let starts: Vec<(f32, f32)> = followed.iter().map(|&(_, p)| p).collect();
    let results = context.track_fb(&starts, None, config.params(side), config.fb_threshold);
    for (&(i, _), r) in followed.iter().zip(results) {
        let p = Point2::new(f64::from(r.pos.0), f64::from(r.pos.1));
        if r.status == TrackStatus::Tracked && inside(&p) && p.x < w && p.y < h {
            out[i] = Some(p);
        }
    }
    out
}

/// What the tracker remembers of a point's looks: patches cut where it was followed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Looks {
    patches: Vec<Template>,
    /// Frames followed since the last patch was cut.
    since: usize,
}

impl Looks {
    /// Remembers the patch at `at` in `frame` if it is time to (the first always; then every
    /// [`FlowConfig::patch_every`] frames), dropping the oldest but the first past
    /// [`FlowConfig::max_patches`].
    pub fn remember(&mut self, frame: &PatchFrame<'_>, at: Point2<f64>, config: &FlowConfig) {
        if !self.due(config) {
            return self.pass();
        }
        let half = FlowConfig::pixels(config.patch_half, frame.side());
        let Some(t) = Template::cut(&frame.image, frame.to_patch(at), half) else {
            return;
        };
        if self.patches.len() >= config.max_patches.max(2) {
            self.patches.remove(1);
        }
        self.patches.push(t);
        self.since = 0;
    }

    /// Whether [`Self::remember`] would cut a patch now: a frame whose patches are not due
    /// need not be reduced to [`PatchFrame`]'s scale, [`Self::pass`] it instead.
    pub fn due(&self, config: &FlowConfig) -> bool {
        self.patches.is_empty() || self.since + 1 >= config.patch_every
    }

    /// A followed frame in which no patch is cut ([`Self::due`] is false).
    pub fn pass(&mut self) {
        self.since += 1;
    }

    /// Whether any patch is remembered.
    pub fn is_empty(&self) -> bool {
        self.patches.is_empty()
    }

    /// The best match of any remembered patch near `around` in `frame`, if it reaches
    /// [`FlowConfig::min_similarity`]: where the point is found again.
    pub fn recognise(
        &self,
        frame: &PatchFrame<'_>,
        around: Point2<f64>,
        config: &FlowConfig,
    ) -> Option<Point2<f64>> {
        let radius = FlowConfig::pixels(config.search, frame.side());
        let half = FlowConfig::pixels(config.patch_half, frame.side());
        self.patches
            .iter()
            // A patch cut in frames of another size is of no use here.
            .filter(|t| t.half == half)
            .filter_map(|t| t.best_match(&frame.image, frame.to_patch(around), radius))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .filter(|&(_, c)| c >= config.min_similarity)
            .map(|(p, _)| frame.to_frame(p))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth, textured image: sums of sines, no two places alike nearby.
    fn texture(w: u32, h: u32, dx: f64, dy: f64) -> GrayImage {
        GrayImage::from_fn(w, h, |x, y| {
            let (x, y) = (f64::from(x) - dx, f64::from(y) - dy);
            let v = 128.0
                + 50.0 * (0.21 * x + 0.05 * y).sin()
                + 40.0 * (0.13 * y - 0.07 * x).cos()
                + 25.0 * (0.31 * x * 0.6 + 0.27 * y).sin();
            image::Luma([v.round().clamp(0.0, 255.0) as u8])
        })
    }

    #[test]
    fn correlation_ignores_brightness_and_contrast() {
        let a = [1.0, 2.0, 4.0, 3.0];
        // 2a + 10: the same pattern.
        let b: Vec<f32> = a.iter().map(|v| 2.0 * v + 10.0).collect();
        assert!((correlation(&a, &b) - 1.0).abs() < 1e-12);
        // Inverted: −1.
        let c: Vec<f32> = a.iter().map(|v| -v).collect();
        assert!((correlation(&a, &c) + 1.0).abs() < 1e-12);
        // By hand: a − 2.5 = (−1.5, −0.5, 1.5, 0.5) and d − 1 = (1, −1, 1, −1) give
        // −1.5 + 0.5 + 1.5 − 0.5 = 0: uncorrelated.
        let d = [2.0, 0.0, 2.0, 0.0];
        assert!(correlation(&a, &d).abs() < 1e-12);
        // (1, 0, 0, 0) − 0.25 = (0.75, −0.25, −0.25, −0.25) against a − 2.5: −1.125 + 0.125 −
        // 0.375 − 0.125 = −1.5, over √(5 · 0.75) = 1.9365: −0.7746.
        assert!((correlation(&a, &[1.0, 0.0, 0.0, 0.0]) + 0.774_597).abs() < 1e-6);
        // A flat patch says nothing.
        assert_eq!(correlation(&a, &[7.0; 4]), 0.0);
    }

    #[test]
    fn a_patch_is_found_where_it_moved() {
        let first = texture(80, 60, 0.0, 0.0);
        // The picture moved 3 px right, 2 down: the patch at (30, 25) is now at (33, 27).
        let moved = texture(80, 60, 3.0, 2.0);
        let t = Template::cut(&first, Point2::new(30.2, 24.8), 5).unwrap();
        let (at, c) = t.best_match(&moved, Point2::new(30.0, 25.0), 6).unwrap();
        assert_eq!(at, Point2::new(33.0, 27.0));
        assert!(c > 0.999, "{c}");
        // Searched too near to reach it, the best is worse and elsewhere.
        let (near, worse) = t.best_match(&moved, Point2::new(30.0, 25.0), 1).unwrap();
        assert!(near != at && worse < c);
        // A patch past the edge cannot be cut; a search past it stays inside.
        assert!(Template::cut(&first, Point2::new(2.0, 30.0), 5).is_none());
        let (edge, _) = t.best_match(&moved, Point2::new(2.0, 2.0), 4).unwrap();
        assert!((5.0..=6.0).contains(&edge.x) && (5.0..=6.0).contains(&edge.y));
        // Nowhere near enough for a whole patch: no match.
        assert!(t.best_match(&moved, Point2::new(0.0, 0.0), 3).is_none());
    }

    #[test]
    fn flow_follows_a_shifted_picture_and_loses_what_leaves_it() {
        let config = FlowConfig::default();
        let mut flow = Flow::default();
        let points = [
            Some(Point2::new(160.0, 120.0)),
            None,
            Some(Point2::new(318.0, 120.0)),
        ];
        let (first, moved) = (texture(320, 240, 0.0, 0.0), texture(320, 240, 2.5, -1.5));
        // The first frame has nothing before it.
        assert_eq!(flow.advance(&first, &points, &config), vec![None; 3]);
        let next = flow.advance(&moved, &points, &config);
        let p = next[0].expect("followed");
        assert!(
            (p - Point2::new(162.5, 118.5)).norm() < 0.1,
            "{p} instead of (162.5, 118.5)"
        );
        assert_eq!(next[1], None);
        // (318, 120) moved to (320.5, 118.5): out of the frame.
        assert_eq!(next[2], None);
        // A frame of another size starts afresh.
        assert_eq!(
            flow.advance(&texture(160, 120, 0.0, 0.0), &points[..1], &config),
            vec![None]
        );
        // From a picture of the same size, the same flow; of another size, none.
        let from = Flow::from_picture(&first, &moved, &points[..1], &config);
        assert!((from[0].unwrap() - p).norm() < 1e-3);
        let other = Flow::from_picture(&texture(160, 120, 0.0, 0.0), &moved, &points[..1], &config);
        assert_eq!(other, vec![None]);
    }

    #[test]
    fn a_point_is_recognised_only_where_it_looks_as_remembered() {
        let config = FlowConfig::default();
        let (still, shifted) = (texture(320, 240, 0.0, 0.0), texture(320, 240, 10.0, 0.0));
        let frame = PatchFrame::of(&still);
        let mut looks = Looks::default();
        assert!(looks.is_empty());
        looks.remember(&frame, Point2::new(100.0, 120.0), &config);
        assert!(!looks.is_empty());
        // 10 px right and the detector 6 px off: found at the point itself.
        let moved = PatchFrame::of(&shifted);
        let found = looks
            .recognise(&moved, Point2::new(116.0, 120.0), &config)
            .expect("recognised");
        assert_eq!(found, Point2::new(110.0, 120.0));
        // A flat grey frame holds nothing like it.
        let flat = GrayImage::from_pixel(320, 240, image::Luma([128]));
        let grey = PatchFrame::of(&flat);
        assert_eq!(
            looks.recognise(&grey, Point2::new(110.0, 120.0), &config),
            None
        );
        // Patches are kept every `patch_every` frames, at most `max_patches`, the first kept.
        let first = looks.patches[0].clone();
        for k in 0..100 {
            looks.remember(&frame, Point2::new(100.0 + k as f64 % 7.0, 120.0), &config);
        }
        assert_eq!(looks.patches.len(), config.max_patches);
        assert_eq!(looks.patches[0], first);
    }

    #[test]
    fn a_frame_twice_as_large_is_compared_at_half_its_size() {
        // The texture drawn at 640×480 is the 320×240 one at twice the scale; a patch
        // remembered there is recognised in the frame moved 10 px (20 px at 640), in 640 px
        // coordinates, to within the half-scale pixel.
        let big = |dx: f64| {
            GrayImage::from_fn(640, 480, |x, y| {
                let small = texture(1, 1, dx - f64::from(x) / 2.0, -f64::from(y) / 2.0);
                *small.get_pixel(0, 0)
            })
        };
        let config = FlowConfig::default();
        let (first, moved) = (big(0.0), big(10.0));
        let frame = PatchFrame::of(&first);
        assert_eq!((frame.image.width(), frame.factor), (320, 2));
        let mut looks = Looks::default();
        looks.remember(&frame, Point2::new(200.5, 240.5), &config);
        let found = looks
            .recognise(&PatchFrame::of(&moved), Point2::new(230.0, 240.0), &config)
            .expect("recognised");
        assert!((found - Point2::new(220.5, 240.5)).norm() <= 2.0, "{found}");
    }

    #[test]
    fn the_one_pass_correlation_is_the_reference_one() {
        let image = texture(80, 60, 0.0, 0.0);
        let t = Template::cut(&image, Point2::new(30.0, 25.0), 5).unwrap();
        let values = patch(&image, 30, 25, 5);
        for (x, y) in [(30, 25), (33, 27), (50, 40), (10, 8)] {
            let reference = correlation(&values, &patch(&image, x, y, 5));
            let fast = t.correlation_at(&image, x, y);
            assert!(
                (fast - reference).abs() < 1e-6,
                "({x}, {y}): {fast} vs {reference}"
            );
        }
        assert!((t.correlation_at(&image, 30, 25) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn luma_weighs_the_channels_as_video_does() {
        // One pixel each of red, green, blue and white.
        let planar = vec![
            1.0, 0.0, 0.0, 1.0, // R
            0.0, 1.0, 0.0, 1.0, // G
            0.0, 0.0, 1.0, 1.0, // B
        ];
        let image = PlanarRgb::from_planar(4, 1, planar).unwrap();
        // 0.299, 0.587, 0.114 of 255, rounded.
        assert_eq!(luma(&image).as_raw(), &vec![76, 150, 29, 255]);
    }
}
