//! Following keypoints through the frames of a video (issue 28's webcam mode).
//!
//! Each frame, every keypoint's embedding is found with one pass of the image network
//! ([`super::Detector::detect_points`]). Where every keypoint was found in the last frame, the
//! pass looks only at a window around them ([`window`]): a point moves little between frames,
//! and a window a quarter of the frame costs about a quarter of the work. Where one was lost —
//! the first frame, a point the detector says is not in sight ([`super::Detection::found`]), or
//! one that reached the window's edge — the next frame is searched whole.
//!
//! Beside the network, each point is followed by its pixels ([`super::flow`]): from where it
//! was clicked, when that was a picture of the video's size, and from frame to frame after. The
//! flow's point is the track's while it stays near the detector's, and while the flow holds it
//! through a frame where the detector says it is not there; where it slips or is lost, the
//! point is found again only where the detector's point looks like it did, else it is
//! "not found". While the flow holds every point found, the network rests in most frames
//! ([`TrackConfig::detect_every`], [`TrackConfig::search_every`] while others are lost).
//! Positions are smoothed by a One-Euro filter per coordinate ([`OneEuro`]).

use nalgebra::Point2;
use serde::{Deserialize, Serialize};

use super::crop::Region;
use super::flow::{Flow, FlowConfig, Looks, PatchFrame, luma};
use super::{Annotation, DetectError, Detection, Detector, PlanarRgb};

/// The One-Euro filter's parameters (Casiez, Roussel and Vogel, CHI 2012): a low-pass filter
/// whose cutoff rises with the signal's speed, so a still point stops jittering and a moving one
/// is not dragged behind.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OneEuroConfig {
    /// Cutoff at rest, Hz. 1.5: at 15–30 fps this removes a detector's frame-to-frame jitter
    /// of a few pixels (the paper's 1 Hz default is tuned for a mouse, whose jitter is slower).
    pub min_cutoff: f64,
    /// Cutoff added per pixel per second of speed. 0.01: a point crossing a 640-pixel frame in
    /// a second is filtered at about 8 Hz, little lag.
    pub beta: f64,
    /// Cutoff of the speed's own smoothing, Hz (the paper's 1).
    pub d_cutoff: f64,
}

impl Default for OneEuroConfig {
    fn default() -> Self {
        Self {
            min_cutoff: 1.5,
            beta: 0.01,
            d_cutoff: 1.0,
        }
    }
}

/// One coordinate's One-Euro filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OneEuro {
    config: OneEuroConfig,
    /// The last (time s, filtered value, filtered speed).
    last: Option<(f64, f64, f64)>,
}

/// The smoothing factor of a first-order low-pass at `cutoff` Hz for a step of `dt` seconds.
fn alpha(cutoff: f64, dt: f64) -> f64 {
    let tau = 1.0 / (2.0 * std::f64::consts::PI * cutoff);
    1.0 / (1.0 + tau / dt)
}

impl OneEuro {
    /// A filter that has seen nothing yet.
    pub fn new(config: OneEuroConfig) -> Self {
        Self { config, last: None }
    }

    /// The filtered value of `x` seen at time `t` (seconds). The first value passes through; a
    /// time that does not advance leaves the estimate as it was.
    pub fn filter(&mut self, t: f64, x: f64) -> f64 {
        let Some((t0, x0, dx0)) = self.last else {
            self.last = Some((t, x, 0.0));
            return x;
        };
        let dt = t - t0;
        // Also catches a NaN time.
        if dt.is_nan() || dt <= 0.0 {
            return x0;
        }
        let c = self.config;
        let a_d = alpha(c.d_cutoff, dt);
        let dx = a_d * (x - x0) / dt + (1.0 - a_d) * dx0;
        let a = alpha(c.min_cutoff + c.beta * dx.abs(), dt);
        let filtered = a * x + (1.0 - a) * x0;
        self.last = Some((t, filtered, dx));
        filtered
    }

    /// Forgets the past (a lost point starts afresh where it is found again).
    pub fn reset(&mut self) {
        self.last = None;
    }
}

/// How the tracker looks for its points.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackConfig {
    /// Margin around the last points on each side, as a fraction of the frame's longer side.
    /// 0.25: the network needs context around a point to find it. On five `tack clip` clips
    /// the toe's median distance from the truth averaged 19.7 px with 0.15, 16.3 with 0.2,
    /// 14.0 with 0.25, 14.3 with 0.3 and 14.7 searching every frame whole, at 0.9, 1.5, 1.8,
    /// 2.3 and 4.6 s for the 60 frames (`tack track --margin F`, `weights/README.md`).
    pub margin: f64,
    /// Windows covering more than this fraction of the frame are not worth making: the whole
    /// frame is searched instead.
    pub max_area_fraction: f64,
    /// Smoothing of each coordinate.
    pub smoothing: OneEuroConfig,
    /// Following points by their pixels between frames; `None`: the detector alone, each frame
    /// anew.
    pub flow: Option<FlowConfig>,
    /// While the flow follows every point, the network looks at one frame in this many (1:
    /// every frame); in the others the points are the flow's alone. The network is most of a
    /// frame's cost (in the page's wasm 0.2–0.3 s at 320×240, the flow a tenth of that), and
    /// it is needed only to check that the flow has not slipped off the point.
    pub detect_every: usize,
    /// While some points are lost and the flow holds every other, the network looks at one
    /// frame in this many, whole, for the lost ones. Without it one lost point of three sent
    /// every frame to the network whole, and the page fell from 11 frames/s to 1.5–2.3 for
    /// all three; a look at one frame in four comes about as often in seconds as one at every
    /// frame did, since the three frames between cost the flow alone.
    pub search_every: usize,
}

impl Default for TrackConfig {
    fn default() -> Self {
        Self {
            margin: 0.25,
            max_area_fraction: 0.6,
            smoothing: OneEuroConfig::default(),
            flow: Some(FlowConfig::default()),
            detect_every: DETECT_EVERY,
            search_every: SEARCH_EVERY,
        }
    }
}

/// [`TrackConfig::detect_every`]'s default.
pub const DETECT_EVERY: usize = 8;

/// [`TrackConfig::search_every`]'s default.
pub const SEARCH_EVERY: usize = 4;

/// The window around `points` (pixels of a `frame`-sized image): their bounding box grown by
/// `margin` times the frame's longer side on each side, inside the frame. `None` (search the
/// whole frame) when there are no points or the window would cover more than
/// `max_area_fraction` of the frame.
pub fn window(
    points: &[Point2<f64>],
    frame: (usize, usize),
    margin: f64,
    max_area_fraction: f64,
) -> Option<Region> {
    if points.is_empty() || frame.0 == 0 || frame.1 == 0 {
        return None;
    }
    let (w, h) = (frame.0 as f64, frame.1 as f64);
    let grow = margin * w.max(h);
    let (mut x0, mut y0) = (f64::INFINITY, f64::INFINITY);
    let (mut x1, mut y1) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
    for p in points {
        x0 = x0.min(p.x);
        y0 = y0.min(p.y);
        x1 = x1.max(p.x);
        y1 = y1.max(p.y);
    }
    let left = (x0 - grow).floor().clamp(0.0, w - 1.0);
    let top = (y0 - grow).floor().clamp(0.0, h - 1.0);
    let right = (x1 + grow).ceil().clamp(left + 1.0, w);
    let bottom = (y1 + grow).ceil().clamp(top + 1.0, h);
    let (width, height) = (right - left, bottom - top);
    if width * height > max_area_fraction * w * h {
        return None;
    }
    Some(Region {
        x: left as usize,
        y: top as usize,
        width: width as usize,
        height: height as usize,
    })
}

/// One keypoint in one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct TrackPoint {
    /// The frame's time, seconds.
    pub t: f64,
    /// The smoothed position, pixels of the frame.
    pub x: f64,
    /// The smoothed position, pixels of the frame.
    pub y: f64,
    /// The position before smoothing.
    pub raw_x: f64,
    /// The position before smoothing.
    pub raw_y: f64,
    /// [`super::Detection::score`].
    pub score: f64,
    /// [`super::Detection::presence`].
    pub presence: Option<f64>,
    /// [`super::Detection::hidden`].
    pub hidden: Option<f64>,
    /// `false` where the point is not in sight: the detector says so
    /// ([`super::Detection::found`]), or the point was lost and the detector's point does not
    /// look like it. Then no point should be drawn, and the next frame is searched whole.
    pub found: bool,
    /// Whether the position is the point followed by optical flow (from the last frame, or from
    /// where it was clicked) rather than the detector's.
    pub followed: bool,
    /// Whether this frame was searched whole (the first frame, or after a point was lost).
    pub whole_frame: bool,
}

/// Keypoints followed from frame to frame.
#[derive(Debug, Clone)]
pub struct Tracker {
    embeddings: Vec<Vec<f32>>,
    config: TrackConfig,
    /// Where each point was in the last frame, `None` when it was lost.
    last: Vec<Option<Point2<f64>>>,
    /// Whether the next frame is searched whole: a point was lost, or reached the window's edge.
    search_whole: bool,
    filters: Vec<[OneEuro; 2]>,
    /// Where each point was clicked, in that picture's luma, until the first frame.
    clicks: Vec<Option<(image::GrayImage, Point2<f64>)>>,
    flow: Flow,
    looks: Vec<Looks>,
    /// Frames since the network last looked, all followed by flow since.
    rested: usize,
    /// Whether in the last frame the flow followed every point found, or it was found where it
    /// looks as remembered, and at least one was: the flow may carry them on alone.
    held: bool,
    /// What the network's last look said of each point.
    seen: Vec<Seen>,
}

/// What the network's last look said of a point: what a frame it rests in reports.
#[derive(Debug, Clone, Copy)]
struct Seen {
    /// The detector's point, where a lost point is reported.
    point: Point2<f64>,
    score: f64,
    presence: Option<f64>,
    hidden: Option<f64>,
}

impl Tracker {
    /// A tracker of the points `embeddings` describe (one per keypoint, from
    /// [`Detector::embed`]).
    pub fn new(embeddings: Vec<Vec<f32>>, config: TrackConfig) -> Self {
        let n = embeddings.len();
        Self {
            embeddings,
            config,
            last: vec![None; n],
            search_whole: true,
            filters: vec![[OneEuro::new(config.smoothing); 2]; n],
            clicks: vec![None; n],
            flow: Flow::default(),
            looks: vec![Looks::default(); n],
            rested: 0,
            held: false,
            seen: vec![
                Seen {
                    point: Point2::origin(),
                    score: 0.0,
                    presence: None,
                    hidden: None,
                };
                n
            ],
        }
    }

    /// Says where keypoint `keypoint` was clicked. Where that picture has the video's size (a
    /// frame of it, paused or saved), the first frame follows the click itself by optical flow,
    /// not the detector's point, which may lie a few pixels off.
    pub fn clicked(&mut self, keypoint: usize, at: &Annotation<'_>) -> Result<(), DetectError> {
        let count = self.clicks.len();
        let slot = self
            .clicks
            .get_mut(keypoint)
            .ok_or(DetectError::NoKeypoint {
                index: keypoint,
                count,
            })?;
        let point = at.check(keypoint)?;
        *slot = Some((luma(at.image), point));
        Ok(())
    }

    /// The keypoints followed.
    pub fn len(&self) -> usize {
        self.embeddings.len()
    }

    /// Whether no keypoint is followed.
    pub fn is_empty(&self) -> bool {
        self.embeddings.is_empty()
    }

    /// The window the next frame will be searched in (`None`: the whole frame).
    pub fn next_window(&self, frame: (usize, usize)) -> Option<Region> {
        if self.search_whole {
            return None;
        }
        let last: Option<Vec<Point2<f64>>> = self.last.iter().copied().collect();
        window(
            &last?,
            frame,
            self.config.margin,
            self.config.max_area_fraction,
        )
    }

    /// Each point followed by optical flow into `gray`, the frame now, and whether from where
    /// it was clicked (before the first frame) rather than from the last frame. `None` each
    /// without flow.
    fn followed(&mut self, gray: &image::GrayImage) -> Vec<Option<(Point2<f64>, bool)>> {
        let Some(config) = self.config.flow else {
            return vec![None; self.len()];
        };
        let mut followed: Vec<Option<(Point2<f64>, bool)>> = self
            .flow
            .advance(gray, &self.last, &config)
            .into_iter()
            .map(|p| p.map(|p| (p, false)))
            .collect();
        for (i, click) in self.clicks.iter_mut().enumerate() {
            if let Some((picture, at)) = click.take() {
                followed[i] =
                    Flow::from_picture(&picture, gray, &[Some(at)], &config)[0].map(|p| (p, true));
            }
        }
        followed
    }

    /// Finds every keypoint in `frame`, seen at time `t` (seconds; frames in order): the
    /// track's points, and the detections they come from (with the heatmaps to draw), `None`
    /// in a frame where the flow alone followed them ([`TrackConfig::detect_every`]).
    pub async fn frame(
        &mut self,
        detector: &Detector,
        frame: &PlanarRgb,
        t: f64,
    ) -> Result<Vec<(TrackPoint, Option<Detection>)>, DetectError> {
        let size = (frame.width(), frame.height());
        let side = size.0.max(size.1) as f64;
        let gray = self.config.flow.map(|_| luma(frame));
        let followed = match &gray {
            Some(gray) => self.followed(gray),
            None => vec![None; self.len()],
        };
        let lost = self.last.iter().any(Option::is_none);
        let every = if lost {
            self.config.search_every
        } else {
            self.config.detect_every
        };
        // The flow still follows every point found (from the last frame, not a click).
        let holds = followed
            .iter()
            .zip(&self.last)
            .all(|(f, last)| last.is_none() || f.is_some_and(|(_, clicked)| !clicked));
        let rest = self.held && self.rested + 1 < every && holds;
        if let (true, Some(config), Some(gray)) = (rest, self.config.flow, &gray) {
            self.rested += 1;
            // The frame reduced to the patches' scale only when a patch is due.
            let due = self.looks.iter().any(|l| l.due(&config));
            let patches = due.then(|| PatchFrame::of(gray));
            return Ok(followed
                .into_iter()
                .enumerate()
                .map(|(i, f)| match f {
                    Some((p, _)) => {
                        match &patches {
                            Some(patches) => self.looks[i].remember(patches, p, &config),
                            None => self.looks[i].pass(),
                        }
                        (self.place(i, t, Some(p), p, true, false), None)
                    }
                    // Lost, and searched for at the network's next look.
                    None => (
                        self.place(i, t, None, self.seen[i].point, false, false),
                        None,
                    ),
                })
                .collect());
        }
        self.rested = 0;
        let patches = gray.as_ref().map(PatchFrame::of);
        let region = self.next_window(size);
        let detections = detector
            .detect_points(&self.embeddings, frame, region)
            .await?;
        // A point within a tenth of the margin of a window's inner edge may have run out of it.
        let edge = 0.1 * self.config.margin * side;
        let at_edge = |p: Point2<f64>| {
            region.is_some_and(|r| {
                let q = r.to_window(p);
                (q.x < edge && r.x > 0)
                    || (q.y < edge && r.y > 0)
                    || (q.x > r.width as f64 - edge && r.x + r.width < size.0)
                    || (q.y > r.height as f64 - edge && r.y + r.height < size.1)
            })
        };
        self.search_whole = false;
        let (mut held, mut one_held) = (true, false);
        let mut points = Vec::with_capacity(self.len());
        for (i, (d, flowed)) in detections.into_iter().zip(followed).enumerate() {
            let seen = d.found != Some(false);
            // Where the point is, whether the flow carried it there, and whether the flow may
            // carry it on alone from there (carried, or found where it looks as remembered).
            let (at, followed, sure) = match (self.config.flow, &patches) {
                // The presence head says the point is not here, its pixels say it is: the
                // flow's point stands (the head misses a tenth of the points in sight, and
                // it reads its cues where the network's point is, which may be elsewhere).
                // A shoe gone from the frame takes the point out of it, and the flow with it.
                (Some(_), Some(_)) if !seen && flowed.is_some() => {
                    (flowed.map(|(p, _)| p), true, true)
                }
                (Some(config), Some(patches)) if seen => {
                    // The click is the truth; the flow from the last frame may have drifted.
                    let near = flowed
                        .filter(|&(p, clicked)| {
                            clicked || (p - d.point).norm() <= config.max_disagreement * side
                        })
                        .map(|(p, _)| p);
                    let reach = config.max_jump * side;
                    let looks = &mut self.looks[i];
                    // Where the point is, and whether its looks there are worth remembering.
                    let (at, sure) = match near {
                        Some(p) => (Some(p), true),
                        // Never followed yet: the detector's point is all there is.
                        None if looks.is_empty() => (Some(d.point), true),
                        None => match looks.recognise(patches, d.point, &config) {
                            Some(p) => (Some(p), true),
                            // Moved or turned too fast for the flow, and not yet looking as
                            // remembered: the detector's point, where it lies near the point
                            // of the frame before (a shoe gone leaves the detector on some
                            // other thing, seldom there).
                            None => {
                                let close = self.last[i]
                                    .is_some_and(|last| (last - d.point).norm() <= reach);
                                (close.then_some(d.point), false)
                            }
                        },
                    };
                    if let Some(p) = at.filter(|_| sure) {
                        looks.remember(patches, p, &config);
                    }
                    (at, near.is_some(), sure)
                }
                (_, _) => (seen.then_some(d.point), false, false),
            };
            self.seen[i] = Seen {
                point: d.point,
                score: d.score,
                presence: d.presence,
                hidden: d.hidden,
            };
            self.search_whole |= at.is_none() || at_edge(d.point);
            held &= at.is_none() || sure;
            one_held |= at.is_some() && sure;
            let point = self.place(i, t, at, d.point, followed, region.is_none());
            points.push((point, Some(d)));
        }
        self.held = held && one_held;
        Ok(points)
    }

    /// Keypoint `i` at `at` in the frame of time `t` (`None`: not found, reported at
    /// `otherwise`), smoothed, remembered as the last point, with the score, presence and
    /// hidden of the network's last look.
    fn place(
        &mut self,
        i: usize,
        t: f64,
        at: Option<Point2<f64>>,
        otherwise: Point2<f64>,
        followed: bool,
        whole_frame: bool,
    ) -> TrackPoint {
        let Seen {
            score,
            presence,
            hidden,
            ..
        } = self.seen[i];
        let [fx, fy] = &mut self.filters[i];
        let found = at.is_some();
        let raw = at.unwrap_or(otherwise);
        let (x, y) = if found {
            (fx.filter(t, raw.x), fy.filter(t, raw.y))
        } else {
            fx.reset();
            fy.reset();
            (raw.x, raw.y)
        };
        self.last[i] = found.then_some(raw);
        TrackPoint {
            t,
            x,
            y,
            raw_x: raw.x,
            raw_y: raw.y,
            score,
            presence,
            hidden,
            found,
            followed,
            whole_frame,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_euro_passes_the_first_value_and_holds_a_constant() {
        let mut f = OneEuro::new(OneEuroConfig::default());
        assert_eq!(f.filter(0.0, 5.0), 5.0);
        for k in 1..10 {
            assert!((f.filter(k as f64 / 30.0, 5.0) - 5.0).abs() < 1e-12);
        }
        // Time that does not advance changes nothing.
        assert_eq!(f.filter(9.0 / 30.0, 100.0), 5.0);
    }

    #[test]
    fn one_euro_at_rest_is_a_first_order_low_pass() {
        // β = 0: a fixed cutoff fc, so each step is x̂ ← x̂ + α (x − x̂) with
        // α = 1 / (1 + 1 / (2π fc dt)); at fc = 1 Hz and dt = 0.1 s, α = 0.385869….
        let config = OneEuroConfig {
            min_cutoff: 1.0,
            beta: 0.0,
            d_cutoff: 1.0,
        };
        let mut f = OneEuro::new(config);
        f.filter(0.0, 0.0);
        let a = 1.0 / (1.0 + 1.0 / (2.0 * std::f64::consts::PI * 0.1));
        assert!((a - 0.385_869).abs() < 1e-6);
        let mut expected = 0.0;
        for k in 1..=5 {
            expected += a * (1.0 - expected);
            assert!((f.filter(k as f64 * 0.1, 1.0) - expected).abs() < 1e-12);
        }
    }

    #[test]
    fn one_euro_lags_less_the_faster_the_point_moves() {
        // A point moving at 300 px/s: with β the filtered value trails it by less than without.
        let lag = |beta: f64| {
            let mut f = OneEuro::new(OneEuroConfig {
                beta,
                ..OneEuroConfig::default()
            });
            let mut out = 0.0;
            for k in 0..30 {
                let t = k as f64 / 30.0;
                out = f.filter(t, 300.0 * t);
            }
            300.0 * 29.0 / 30.0 - out
        };
        let (slow, fast) = (lag(0.0), lag(0.01));
        assert!(fast > 0.0 && fast < 0.5 * slow, "lag {fast} vs {slow}");
    }

    #[test]
    fn the_window_grows_the_points_box_inside_the_frame() {
        // 640×480, margin 0.15 of 640 = 96 px: points (200, 150) and (260, 210) give
        // x 104–356, y 54–306.
        let pts = [Point2::new(200.0, 150.0), Point2::new(260.0, 210.0)];
        assert_eq!(
            window(&pts, (640, 480), 0.15, 0.6),
            Some(Region {
                x: 104,
                y: 54,
                width: 252,
                height: 252
            })
        );
        // Near a corner the window is cut at the frame's edge.
        let w = window(&[Point2::new(10.0, 470.0)], (640, 480), 0.15, 0.6).unwrap();
        assert_eq!(
            (w.x, w.y, w.x + w.width, w.y + w.height),
            (0, 374, 106, 480)
        );
        // Points far apart make a window not worth making; no points, none at all.
        let apart = [Point2::new(50.0, 50.0), Point2::new(600.0, 430.0)];
        assert_eq!(window(&apart, (640, 480), 0.15, 0.6), None);
        assert_eq!(window(&[], (640, 480), 0.15, 0.6), None);
    }

    fn block<T>(f: impl std::future::Future<Output = T>) -> T {
        futures_lite::future::block_on(f)
    }

    /// A small untrained network: its detections are somewhere, which the flow tests make
    /// irrelevant by trusting the flow at any distance, the detector's point never, and
    /// searching patches everywhere.
    fn untrained() -> Detector {
        untrained_with(None)
    }

    /// [`untrained`], with a presence head and this "found" threshold where one is given.
    fn untrained_with(found_threshold: Option<f64>) -> Detector {
        use crate::model::weights::{self, WeightsMeta};
        let dev = burn::tensor::Device::flex();
        let config = crate::model::TackConfig::new()
            .with_trunk(crate::model::Trunk::Objectron)
            .with_width(64)
            .with_height(48)
            .with_base_channels(8)
            .with_mlp_hidden(16)
            .with_visibility(found_threshold.is_some());
        let model = config.init(&dev).unwrap();
        let meta = WeightsMeta {
            found_threshold,
            ..WeightsMeta::default()
        };
        let bytes = weights::to_bytes(&model, &config, &meta).unwrap();
        Detector::from_weights(&bytes, dev, "flex").unwrap()
    }

    /// Flow that the network's point never confirms or replaces (no disagreement or jump
    /// allowed): where the head calls every point "not found", a point is where the flow
    /// carries it, or lost.
    fn flow_alone() -> FlowConfig {
        FlowConfig {
            max_disagreement: 0.0,
            max_jump: 0.0,
            ..FlowConfig::default()
        }
    }

    #[test]
    fn the_flow_holds_a_point_the_presence_head_calls_not_found() {
        // A threshold no presence reaches: the network says "not found" in every frame.
        let det = untrained_with(Some(2.0));
        let click = textured(0.0, false);
        let at = Annotation {
            image: &click,
            x: 60.0,
            y: 50.0,
        };
        let embedding = block(det.embed(&[at])).unwrap();
        let config = TrackConfig {
            flow: Some(flow_alone()),
            detect_every: 1,
            ..TrackConfig::default()
        };
        let mut tracker = Tracker::new(vec![embedding], config);
        tracker.clicked(0, &at).unwrap();
        for k in 1..=4 {
            let frame = textured(1.5 * k as f64, false);
            let (p, d) = block(tracker.frame(&det, &frame, 0.1 * k as f64))
                .unwrap()
                .remove(0);
            assert_eq!(d.map(|d| d.found), Some(Some(false)), "frame {k}");
            assert!(p.found && p.followed, "frame {k}: {p:?}");
            let truth = Point2::new(60.0 + 1.5 * k as f64, 50.0);
            assert!(
                (Point2::new(p.raw_x, p.raw_y) - truth).norm() < 0.3,
                "frame {k}"
            );
        }
        // Where the flow loses it too, it is not found.
        let (gone, _) = block(tracker.frame(&det, &textured(9.0, true), 0.5))
            .unwrap()
            .remove(0);
        assert!(!gone.found, "{gone:?}");
    }

    #[test]
    fn while_a_point_is_lost_the_network_searches_one_frame_in_search_every() {
        // The head calls every point "not found"; the flow holds the one on the texture, and
        // the one on the grey right half is lost from the start.
        let det = untrained_with(Some(2.0));
        let click = half_textured(0.0);
        let ats = [(40.0, 50.0), (130.0, 60.0)].map(|(x, y)| Annotation {
            image: &click,
            x,
            y,
        });
        let embeddings = ats.iter().map(|at| block(det.embed(&[*at])).unwrap());
        let config = TrackConfig {
            flow: Some(flow_alone()),
            search_every: 3,
            ..TrackConfig::default()
        };
        let mut tracker = Tracker::new(embeddings.collect(), config);
        for (i, at) in ats.iter().enumerate() {
            tracker.clicked(i, at).unwrap();
        }
        let mut looked = Vec::new();
        for k in 1..=7 {
            let frame = half_textured(1.5 * k as f64);
            let points = block(tracker.frame(&det, &frame, 0.1 * k as f64)).unwrap();
            let [(held, d), (lost, _)] = <[_; 2]>::try_from(points).unwrap();
            looked.push(d.is_some());
            assert!(held.found && held.followed, "frame {k}: {held:?}");
            let truth = Point2::new(40.0 + 1.5 * k as f64, 50.0);
            let at = Point2::new(held.raw_x, held.raw_y);
            assert!((at - truth).norm() < 0.3, "frame {k}: {at}");
            assert!(!lost.found && !lost.followed, "frame {k}: {lost:?}");
            // Searched for whole at every look.
            assert_eq!(lost.whole_frame, d.is_some(), "frame {k}");
        }
        // The network looks at the clicks' frame, then at one in three (not one in eight, as
        // while every point is held).
        assert_eq!(looked, [true, false, false, true, false, false, true]);
    }

    /// [`textured`] on the left half of the frame, grey on the right (from column 80 on).
    fn half_textured(dx: f64) -> PlanarRgb {
        let (w, h) = (160, 120);
        let mut planar = textured(dx, false).planar().to_vec();
        for plane in planar.chunks_mut(w * h) {
            for row in plane.chunks_mut(w) {
                row[80..].fill(0.5);
            }
        }
        PlanarRgb::from_planar(w, h, planar).unwrap()
    }

    /// A 160×120 frame of smooth texture moved `dx` px to the right (grey where `flat`).
    fn textured(dx: f64, flat: bool) -> PlanarRgb {
        let (w, h) = (160, 120);
        let mut planar = vec![0.5f32; 3 * w * h];
        if !flat {
            for y in 0..h {
                for x in 0..w {
                    let (u, v) = (x as f64 - dx, y as f64);
                    let t = 0.5
                        + 0.2 * (0.21 * u + 0.05 * v).sin()
                        + 0.15 * (0.13 * v - 0.07 * u).cos()
                        + 0.1 * (0.19 * u + 0.27 * v).sin();
                    for c in 0..3 {
                        planar[c * w * h + y * w + x] = t as f32;
                    }
                }
            }
        }
        PlanarRgb::from_planar(w, h, planar).unwrap()
    }

    #[test]
    fn the_flow_carries_the_click_and_a_lost_point_waits_until_it_looks_the_same() {
        let det = untrained();
        let click = textured(0.0, false);
        let embedding = block(det.embed(&[Annotation {
            image: &click,
            x: 60.0,
            y: 50.0,
        }]))
        .unwrap();
        let config = TrackConfig {
            smoothing: OneEuroConfig {
                min_cutoff: 1e6,
                ..OneEuroConfig::default()
            },
            flow: Some(FlowConfig {
                max_disagreement: 10.0,
                max_jump: 0.0,
                search: 1.0,
                ..FlowConfig::default()
            }),
            detect_every: 3,
            ..TrackConfig::default()
        };
        let mut tracker = Tracker::new(vec![embedding], config);
        // A click must lie in its picture and name a tracked keypoint.
        let outside = Annotation {
            image: &click,
            x: 200.0,
            y: 50.0,
        };
        assert!(matches!(
            tracker.clicked(0, &outside),
            Err(DetectError::PointOutside { .. })
        ));
        let at = Annotation {
            image: &click,
            x: 60.0,
            y: 50.0,
        };
        assert_eq!(
            tracker.clicked(1, &at),
            Err(DetectError::NoKeypoint { index: 1, count: 1 })
        );
        tracker.clicked(0, &at).unwrap();
        // The texture moves 1.5 px a frame: the click is followed, not the detector.
        let mut t = 0.0;
        let mut looked = Vec::new();
        let mut step = |tracker: &mut Tracker, frame: &PlanarRgb| {
            t += 0.1;
            let (p, d) = block(tracker.frame(&det, frame, t)).unwrap().remove(0);
            looked.push(d.is_some());
            p
        };
        for k in 1..=6 {
            let p = step(&mut tracker, &textured(1.5 * k as f64, false));
            assert!(p.found && p.followed, "frame {k}: {p:?}");
            let truth = Point2::new(60.0 + 1.5 * k as f64, 50.0);
            assert!(
                (Point2::new(p.raw_x, p.raw_y) - truth).norm() < 0.3,
                "frame {k}: ({}, {}) for {truth}",
                p.raw_x,
                p.raw_y
            );
        }
        // The texture goes (a grey frame): not found, and the next frame is searched whole.
        for _ in 0..3 {
            let p = step(&mut tracker, &textured(9.0, true));
            assert!(!p.found && !p.followed, "{p:?}");
            assert_eq!(tracker.next_window((160, 120)), None);
        }
        // It comes back 4 px on: found again where it looks as remembered, then followed.
        let back = step(&mut tracker, &textured(13.0, false));
        assert!(back.found && !back.followed, "{back:?}");
        assert!((Point2::new(back.raw_x, back.raw_y) - Point2::new(73.0, 50.0)).norm() < 1.5);
        let next = step(&mut tracker, &textured(14.5, false));
        assert!(next.found && next.followed, "{next:?}");
        assert!((Point2::new(next.raw_x, next.raw_y) - Point2::new(74.5, 50.0)).norm() < 1.5);
        // The network looked at the click's frame, then at one frame in three while the flow
        // followed; at every frame while the point was lost and at the one found again, where
        // it looks as remembered, so the flow carries it on alone from there.
        let every = [true, false, false, true, false, false];
        assert_eq!(looked[..6], every);
        assert_eq!(looked[6..], [true, true, true, true, false], "{looked:?}");
    }

    #[test]
    fn the_tracker_searches_the_whole_frame_first_then_a_window_in_one_pass() {
        use crate::detect::image::tests::gradient;
        let det = untrained();
        let frame = gradient(320, 240);
        let embed = |x, y| {
            block(det.embed(&[Annotation {
                image: &frame,
                x,
                y,
            }]))
            .unwrap()
        };
        let embeddings = vec![embed(100.0, 80.0), embed(200.0, 150.0)];
        // Without a window, the points are those of detecting each embedding alone.
        let together = block(det.detect_points(&embeddings, &frame, None)).unwrap();
        for (e, d) in embeddings.iter().zip(&together) {
            let alone = block(det.detect(e, &frame)).unwrap();
            assert!(
                (alone.point - d.point).norm() < 1e-3,
                "{:?} {:?}",
                alone.point,
                d.point
            );
        }
        let config = TrackConfig {
            detect_every: 1,
            ..TrackConfig::default()
        };
        let mut tracker = Tracker::new(embeddings.clone(), config);
        let first: Vec<TrackPoint> = block(tracker.frame(&det, &frame, 0.0))
            .unwrap()
            .into_iter()
            .map(|(p, _)| p)
            .collect();
        assert_eq!(first.len(), 2);
        assert!(first.iter().all(|p| p.whole_frame && p.found));
        // Unsmoothed on the first frame.
        assert!(first.iter().all(|p| (p.x, p.y) == (p.raw_x, p.raw_y)));
        let region = tracker.next_window((320, 240));
        let second = block(tracker.frame(&det, &frame, 1.0 / 30.0)).unwrap();
        assert_eq!(second.iter().all(|(p, _)| !p.whole_frame), region.is_some());
        for (p, d) in &second {
            let d = d.as_ref().expect("the network looks at every frame");
            // The heatmap covers the whole frame, at the whole frame's model scale.
            assert_eq!((d.heatmap.width(), d.heatmap.height()), (64, 48));
            assert!((0.0..320.0).contains(&p.raw_x) && (0.0..240.0).contains(&p.raw_y));
            if let Some(r) = region {
                assert!(
                    r.contains(Point2::new(p.raw_x, p.raw_y)),
                    "{p:?} outside {r:?}"
                );
            }
        }
    }
}
