//! `tack track`: the page's webcam mode on a video file. Keypoints clicked on pictures are
//! followed through every frame of a `.y4m` video ([`tack::detect::track`]: optical flow from
//! the click and from frame to frame while the network agrees, a window around the last points,
//! the whole frame when one is lost, One-Euro smoothing), and the track written
//! as CSV or JSON. With `tack clip`'s `truth.json` it also says how far the track is from the
//! truth.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use serde::{Deserialize, Serialize};

use tack::data::clip::ClipPoint;
use tack::detect::track::{TrackConfig, TrackPoint, Tracker};
use tack::detect::{Annotation, PlanarRgb};
use tack::io::atomic::write_atomically;
use tack::io::y4m;

use crate::backend::BackendArg;
use crate::detect::{AnnotationArg, load_detector, parse_annotation};

/// Options of `tack track`.
#[derive(Args)]
pub struct TrackArgs {
    /// Weights file (.tack); without it, the shipped `weights/tack.tack`, built into the tool.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// A keypoint to follow, IMAGE@X,Y in that picture's pixels (e.g. the video's first frame
    /// saved as PNG). Repeat it for more keypoints: they share one pass of the network a frame.
    #[arg(long = "keypoint", required = true, value_parser = parse_annotation)]
    keypoints: Vec<AnnotationArg>,
    /// The video, YUV4MPEG2 (`.y4m`, 8-bit 4:2:0, 4:4:4 or mono; `ffmpeg -i IN -pix_fmt
    /// yuv420p OUT.y4m` converts any video).
    video: PathBuf,
    /// Write the track here: `.json` (every point's fields), otherwise CSV with the page's
    /// columns (time_s, keypoint, x, y, score, found, presence, hidden).
    #[arg(long)]
    out: Option<PathBuf>,
    /// `tack clip`'s truth.json for this video: report the first keypoint's distance from the
    /// true track (median over the frames where it is found, and how many frames lost it).
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Search every frame whole, never in a window around the last points (slower).
    #[arg(long)]
    whole_frames: bool,
    /// The window's margin around the last points on each side, as a fraction of the frame's
    /// longer side (default: the page's, `TrackConfig::default`).
    #[arg(long, value_name = "FRACTION")]
    margin: Option<f64>,
    /// Find each point with the network alone in every frame, not followed by optical flow
    /// from the last frame (the tracker before issue 42).
    #[arg(long)]
    no_flow: bool,
    /// While optical flow follows every point, let the network look at one frame in N (1:
    /// every frame; default the page's, `TrackConfig::default`).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    detect_every: Option<u64>,
    /// While some points are lost and optical flow follows every other, let the network look
    /// at one frame in N, whole, for the lost ones (1: every frame; default the page's,
    /// `TrackConfig::default`).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    search_every: Option<u64>,
    /// Compute backend.
    #[arg(long, value_enum, default_value = "flex")]
    backend: BackendArg,
}

/// The part of `tack clip`'s truth.json that the comparison needs.
#[derive(Deserialize)]
struct Truth {
    width: usize,
    height: usize,
    track: Vec<ClipPoint>,
}

/// How far a track is from the truth.
#[derive(Debug, Serialize, PartialEq)]
struct Accuracy {
    frames: usize,
    found: usize,
    /// Median distance of the smoothed point from the truth, pixels, over the found frames.
    median_px: Option<f64>,
    /// The same before smoothing.
    median_raw_px: Option<f64>,
    /// Frames whose truth has no shoe in the frame (`tack clip --away`).
    absent_frames: usize,
    /// Of those, the frames in which the track says "not found".
    not_found_absent: usize,
    /// Frames from the shoe's return (the first frame after those without it that shows the
    /// point) to the first in which the point is found within [`REACQUIRED_PX`] of the truth;
    /// none without absent frames, or if it never is.
    reacquired_after: Option<usize>,
}

/// How near the truth a found point must be to count as re-acquired, pixels (issue 28's
/// tracking bar).
const REACQUIRED_PX: f64 = 10.0;

/// One row of the track: a keypoint in a frame.
#[derive(Serialize)]
struct Row<'a> {
    frame: usize,
    keypoint: usize,
    #[serde(flatten)]
    point: &'a TrackPoint,
}

/// Runs `tack track`.
pub fn run(args: &TrackArgs) -> Result<()> {
    let video = std::fs::read(&args.video)
        .with_context(|| format!("{}: cannot read", args.video.display()))?;
    let (header, frames) = y4m::parse(&video).with_context(|| args.video.display().to_string())?;
    let truth = args.truth.as_deref().map(read_truth).transpose()?;
    if let Some(t) = &truth
        && (t.width, t.height) != (header.width, header.height)
    {
        bail!(
            "the truth is for {}×{} frames, the video's are {}×{}",
            t.width,
            t.height,
            header.width,
            header.height
        );
    }
    // Every option is checked before the weights load and the network runs.
    let defaults = TrackConfig::default();
    let config = TrackConfig {
        max_area_fraction: if args.whole_frames {
            0.0
        } else {
            defaults.max_area_fraction
        },
        margin: args.margin.unwrap_or(defaults.margin),
        flow: defaults.flow.filter(|_| !args.no_flow),
        detect_every: args
            .detect_every
            .map_or(defaults.detect_every, |n| n as usize),
        search_every: args
            .search_every
            .map_or(defaults.search_every, |n| n as usize),
        ..defaults
    };
    if !(config.margin.is_finite() && config.margin > 0.0) {
        bail!(
            "--margin must be a positive fraction of the frame, not {}",
            config.margin
        );
    }
    let detector = load_detector(args.weights.as_deref(), args.backend)?;
    let mut embeddings = Vec::with_capacity(args.keypoints.len());
    let mut clicks = Vec::with_capacity(args.keypoints.len());
    for k in &args.keypoints {
        let bytes = std::fs::read(&k.image)
            .with_context(|| format!("{}: cannot read", k.image.display()))?;
        let image = PlanarRgb::decode(&bytes).with_context(|| k.image.display().to_string())?;
        let annotation = Annotation {
            image: &image,
            x: k.x,
            y: k.y,
        };
        let embedding = futures_lite::future::block_on(detector.embed(&[annotation]))
            .with_context(|| format!("--keypoint {}@{},{}", k.image.display(), k.x, k.y))?;
        embeddings.push(embedding);
        clicks.push((image, k.x, k.y));
    }
    let mut tracker = Tracker::new(embeddings, config);
    for (i, (image, x, y)) in clicks.iter().enumerate() {
        tracker.clicked(
            i,
            &Annotation {
                image,
                x: *x,
                y: *y,
            },
        )?;
    }
    let bar = indicatif::ProgressBar::new_spinner().with_style(
        indicatif::ProgressStyle::with_template("{spinner} {pos} frames, {per_sec} {msg}")
            .expect("valid template"),
    );
    let start = Instant::now();
    let mut track: Vec<Vec<TrackPoint>> = Vec::new();
    for (index, planar) in frames.enumerate() {
        let planar = planar.with_context(|| args.video.display().to_string())?;
        let frame = PlanarRgb::from_planar(header.width, header.height, planar)
            .with_context(|| format!("{}: frame {index}", args.video.display()))?;
        let points = futures_lite::future::block_on(tracker.frame(
            &detector,
            &frame,
            index as f64 / header.fps,
        ))
        .with_context(|| format!("{}: frame {index}", args.video.display()))?;
        track.push(points.into_iter().map(|(p, _)| p).collect());
        bar.inc(1);
    }
    bar.finish_and_clear();
    let seconds = start.elapsed().as_secs_f64();
    if track.is_empty() {
        bail!("{}: the video has no frames", args.video.display());
    }
    if let Some(out) = &args.out {
        let text = if out.extension().is_some_and(|e| e == "json") {
            let rows: Vec<Row<'_>> = rows(&track).collect();
            serde_json::to_string_pretty(&rows)?
        } else {
            csv(&track)
        };
        write_atomically(out, text.as_bytes())
            .with_context(|| format!("{}: cannot write", out.display()))?;
    }
    eprintln!(
        "tack: tracked {} keypoint(s) through {} frames of {}×{} in {seconds:.1} s ({:.1} frames/s)",
        tracker.len(),
        track.len(),
        header.width,
        header.height,
        track.len() as f64 / seconds
    );
    if let Some(truth) = &truth {
        let first: Vec<&TrackPoint> = track.iter().map(|points| &points[0]).collect();
        println!(
            "{}",
            serde_json::to_string(&accuracy(&first, &truth.track))?
        );
    }
    Ok(())
}

fn read_truth(path: &Path) -> Result<Truth> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("{}: not a tack clip truth.json", path.display()))
}

fn rows(track: &[Vec<TrackPoint>]) -> impl Iterator<Item = Row<'_>> {
    track.iter().enumerate().flat_map(|(frame, points)| {
        points.iter().enumerate().map(move |(keypoint, point)| Row {
            frame,
            keypoint,
            point,
        })
    })
}

/// The page's CSV export: keypoints numbered from 1, an empty presence and hidden where the
/// weights have no presence head.
fn csv(track: &[Vec<TrackPoint>]) -> String {
    let mut text = String::from("time_s,keypoint,x,y,score,found,presence,hidden\n");
    for r in rows(track) {
        let p = r.point;
        let [presence, hidden] =
            [p.presence, p.hidden].map(|v| v.map(|v| format!("{v:.4}")).unwrap_or_default());
        text.push_str(&format!(
            "{},{},{:.2},{:.2},{:.4},{},{presence},{hidden}\n",
            p.t,
            r.keypoint + 1,
            p.x,
            p.y,
            p.score,
            p.found
        ));
    }
    text
}

/// The track's distance from the truth, frame by frame (the truth's frames in order; a video
/// longer than the truth is compared over the truth's length).
fn accuracy(track: &[&TrackPoint], truth: &[ClipPoint]) -> Accuracy {
    let (mut smoothed, mut raw) = (Vec::new(), Vec::new());
    let frames = track.len().min(truth.len());
    for (p, t) in track.iter().zip(truth) {
        if p.found {
            let [tx, ty] = t.pixel;
            smoothed.push((p.x - tx).hypot(p.y - ty));
            raw.push((p.raw_x - tx).hypot(p.raw_y - ty));
        }
    }
    let truth = &truth[..frames];
    let absent: Vec<usize> = (0..frames).filter(|&f| !truth[f].shoe_in_frame).collect();
    let back = absent
        .last()
        .and_then(|&last| (last + 1..frames).find(|&f| truth[f].visible));
    let near = |f: usize| {
        let [tx, ty] = truth[f].pixel;
        track[f].found && (track[f].x - tx).hypot(track[f].y - ty) <= REACQUIRED_PX
    };
    Accuracy {
        frames,
        found: smoothed.len(),
        median_px: median(smoothed),
        median_raw_px: median(raw),
        absent_frames: absent.len(),
        not_found_absent: absent.iter().filter(|&&f| !track[f].found).count(),
        reacquired_after: back.and_then(|back| (back..frames).find(|&f| near(f)).map(|f| f - back)),
    }
}

/// The middle value (the upper of the two middle ones for an even count), as the page test
/// takes it.
fn median(mut values: Vec<f64>) -> Option<f64> {
    values.sort_by(f64::total_cmp);
    values.get(values.len() / 2).copied()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(x: f64, y: f64, found: bool) -> TrackPoint {
        TrackPoint {
            t: 0.0,
            x,
            y,
            raw_x: x + 3.0,
            raw_y: y + 4.0,
            score: 0.5,
            presence: None,
            hidden: None,
            found,
            followed: false,
            whole_frame: false,
        }
    }

    #[test]
    fn accuracy_is_the_median_over_found_frames() {
        // Truth at the origin in three frames; the found points are 1, 2 and 10 px off (the
        // raw ones 5 px further along (3, 4)); the lost one does not count.
        let truth = vec![
            ClipPoint {
                pixel: [0.0, 0.0],
                visible: true,
                shoe_in_frame: true,
            };
            4
        ];
        let track = [
            point(1.0, 0.0, true),
            point(0.0, 2.0, true),
            point(6.0, 8.0, true),
            point(50.0, 50.0, false),
        ];
        let refs: Vec<&TrackPoint> = track.iter().collect();
        let a = accuracy(&refs, &truth);
        assert_eq!((a.frames, a.found), (4, 3));
        assert_eq!(
            (a.absent_frames, a.not_found_absent, a.reacquired_after),
            (0, 0, None)
        );
        assert_eq!(a.median_px, Some(2.0));
        // Raw: |(4, 4)| = 5.66, |(3, 6)| = 6.71, |(9, 12)| = 15: the middle one.
        assert!((a.median_raw_px.unwrap() - 45f64.sqrt()).abs() < 1e-12);
        assert_eq!(accuracy(&[], &truth).median_px, None);
    }

    #[test]
    fn a_shoe_that_leaves_is_not_found_and_found_again_after_its_return() {
        // Frames 2–4 show no shoe; it returns in frame 5, where the point is in sight from
        // frame 6. The track says not found in frames 2 and 4 (found, wrongly, in 3), and is
        // back within 10 px in frame 8 (frame 7 is found but 12 px off): two frames late.
        let at = |x: f64, shoe: bool, visible: bool| ClipPoint {
            pixel: [x, 0.0],
            visible,
            shoe_in_frame: shoe,
        };
        let truth = vec![
            at(0.0, true, true),
            at(0.0, true, true),
            at(-500.0, false, false),
            at(-500.0, false, false),
            at(-500.0, false, false),
            at(-20.0, true, false),
            at(0.0, true, true),
            at(0.0, true, true),
            at(0.0, true, true),
        ];
        let track = [
            point(0.0, 0.0, true),
            point(0.0, 0.0, true),
            point(5.0, 0.0, false),
            point(5.0, 0.0, true),
            point(5.0, 0.0, false),
            point(5.0, 0.0, false),
            point(40.0, 0.0, false),
            point(12.0, 0.0, true),
            point(3.0, 0.0, true),
        ];
        let refs: Vec<&TrackPoint> = track.iter().collect();
        let a = accuracy(&refs, &truth);
        assert_eq!((a.absent_frames, a.not_found_absent), (3, 2));
        assert_eq!(a.reacquired_after, Some(2));
        // Never back within 10 px: none.
        let lost: Vec<&TrackPoint> = refs[..8].to_vec();
        assert_eq!(accuracy(&lost, &truth).reacquired_after, None);
    }

    #[test]
    fn the_csv_has_the_pages_columns() {
        let track = vec![vec![point(1.0, 2.0, true), point(3.0, 4.0, false)]];
        let text = csv(&track);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "time_s,keypoint,x,y,score,found,presence,hidden");
        assert_eq!(lines[1], "0,1,1.00,2.00,0.5000,true,,");
        assert_eq!(lines[2], "0,2,3.00,4.00,0.5000,false,,");
    }
}
