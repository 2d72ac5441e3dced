//! A video clip with a known keypoint track: a held-out shoe in the photo sets' room, filmed by
//! a camera that circles it and sways from side to side, so in the frame the shoe turns and
//! moves. The page's webcam tests play it through Chromium's fake camera
//! (`tack clip` writes it as `.y4m`) and compare the tracked point with [`Clip::track`].

use nalgebra::{Point3, Vector3};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use super::photo_set::{PhotoSetError, render, room, room_light};
use super::raster::Frame;
use super::shoe::{ShoeDetail, Split};
use crate::geometry::{Camera, Intrinsics};

/// How a clip is filmed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClipConfig {
    /// Frames in the clip.
    pub frames: usize,
    /// Frame size, pixels.
    pub width: u32,
    /// Frame size, pixels.
    pub height: u32,
    /// How far the camera circles the shoe over the clip, degrees.
    pub turn_deg: f64,
    /// How far its aim sways to each side, metres (the shoe drifts across the frame).
    pub sway_m: f64,
    /// Frames in the middle of the clip during which the camera looks away and no part of
    /// the shoe is in the frame ([`AWAY_PAN_M`], reached and left over [`AWAY_RAMP`] frames on
    /// each side): the tracker should say "not found" there and find the point again after.
    /// 0: the shoe stays in the frame.
    pub away_frames: usize,
}

/// How far the aim pans sideways to look away from the shoe, metres: at 55 cm with a 62° lens
/// the shoe's nearest end is then some 20° outside the frame.
pub const AWAY_PAN_M: f64 = 0.9;

/// Frames over which the camera pans away from the shoe, and as many back.
pub const AWAY_RAMP: usize = 4;

impl Default for ClipConfig {
    fn default() -> Self {
        Self {
            frames: 60,
            width: 320,
            height: 240,
            turn_deg: 50.0,
            sway_m: 0.05,
            away_frames: 0,
        }
    }
}

/// Where the keypoint is in one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClipPoint {
    /// Its projection, pixels.
    pub pixel: [f64; 2],
    /// Whether it is unoccluded and inside the frame.
    pub visible: bool,
    /// Whether any of the shoe is in the frame (false while the camera looks away,
    /// [`ClipConfig::away_frames`]). Absent from older truth files, where it always was.
    #[serde(default = "in_frame")]
    pub shoe_in_frame: bool,
}

fn in_frame() -> bool {
    true
}

/// How far the camera's aim is panned away from the shoe in frame `f`, metres:
/// [`AWAY_PAN_M`] over the [`ClipConfig::away_frames`] in the clip's middle, ramping there
/// and back linearly over [`AWAY_RAMP`] frames on each side, else 0.
pub fn away_pan_m(f: usize, config: &ClipConfig) -> f64 {
    if config.away_frames == 0 {
        return 0.0;
    }
    let start = config.frames.saturating_sub(config.away_frames) / 2;
    let end = start + config.away_frames;
    let ramp = AWAY_RAMP as f64 + 1.0;
    let share = if (start..end).contains(&f) {
        1.0
    } else if f < start {
        1.0 - (start - f) as f64 / ramp
    } else {
        1.0 - (f + 1 - end) as f64 / ramp
    };
    AWAY_PAN_M * share.max(0.0)
}

/// A rendered clip and its truth.
pub struct Clip {
    /// The frames, in order.
    pub frames: Vec<Frame>,
    /// Their cameras, in the shoe's frame (x heel to toe, z up, metres).
    pub cameras: Vec<Camera>,
    /// The keypoint: the tip of the toe.
    pub keypoint: Point3<f64>,
    /// The keypoint in every frame.
    pub track: Vec<ClipPoint>,
}

/// Clip `index`: evaluation shoe `index` (sided paint) in a room drawn from `index`, filmed
/// from the toe's side at 30° elevation, 55 cm away, with a 62° lens.
pub fn clip(index: u64, config: &ClipConfig) -> Result<Clip, PhotoSetError> {
    if config.frames == 0 || config.width < 16 || config.height < 16 {
        return Err(PhotoSetError::Config(format!(
            "a clip needs frames and at least 16×16 pixels, not {} frames of {}×{}",
            config.frames, config.width, config.height
        )));
    }
    if config.away_frames > 0 && config.away_frames + 2 * (AWAY_RAMP + 1) > config.frames {
        return Err(PhotoSetError::Config(format!(
            "{} frames away from the shoe need a clip of at least {} frames, not {}",
            config.away_frames,
            config.away_frames + 2 * (AWAY_RAMP + 1),
            config.frames
        )));
    }
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(index ^ 0xc11b_5eed);
    let (_, shoe) = Split::Eval.shoe_with(index, ShoeDetail::Sided);
    let (lo, hi) = shoe.bounds();
    let centre = Point3::new(
        f64::from(lo.x + hi.x) / 2.0,
        f64::from(lo.y + hi.y) / 2.0,
        f64::from(lo.z + hi.z) / 2.0,
    );
    let keypoint: Point3<f64> = shoe
        .positions
        .iter()
        .max_by(|a, b| a.x.total_cmp(&b.x))
        .copied()
        .unwrap_or(hi)
        .cast();
    let room = room(&mut rng);
    let light = room_light(&mut rng);
    let fx = f64::from(config.width) / 2.0 / 31f64.to_radians().tan();
    let intrinsics = Intrinsics {
        fx,
        fy: fx,
        cx: (f64::from(config.width) - 1.0) / 2.0,
        cy: (f64::from(config.height) - 1.0) / 2.0,
    };
    // Azimuth 0 looks at the toe head on; start off to its side so the tip stays in sight.
    let start = rng.random_range(20.0..40.0f64);
    let (elevation, distance) = (30f64.to_radians(), 0.55);
    let mut cameras = Vec::with_capacity(config.frames);
    for f in 0..config.frames {
        let s = f as f64 / config.frames.max(2).saturating_sub(1) as f64;
        let azimuth = (start + config.turn_deg * s).to_radians();
        let towards = Vector3::new(
            elevation.cos() * azimuth.cos(),
            elevation.cos() * azimuth.sin(),
            elevation.sin(),
        );
        let side = Vector3::z().cross(&towards).normalize();
        let sway = config.sway_m * (2.0 * std::f64::consts::PI * s).sin();
        let aim = centre + (sway + away_pan_m(f, config)) * side;
        cameras.push(Camera::look_at(
            intrinsics,
            config.width,
            config.height,
            centre + distance * towards,
            aim,
            Vector3::z(),
        )?);
    }
    let frames: Vec<Frame> = cameras
        .iter()
        .map(|camera| render(camera, 1, &shoe, &room, &light))
        .collect::<Result<_, _>>()?;
    let track = cameras
        .iter()
        .zip(&frames)
        .map(|(camera, frame)| {
            let pixel = camera
                .project(&keypoint)
                .map_or([f64::NAN; 2], |p| [p.pixel.x, p.pixel.y]);
            ClipPoint {
                pixel,
                visible: frame.is_visible(camera, &keypoint, 0.005),
                shoe_in_frame: frame.object.contains(&1),
            }
        })
        .collect();
    Ok(Clip {
        frames,
        cameras,
        keypoint,
        track,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_toe_moves_smoothly_and_stays_in_sight() {
        let config = ClipConfig {
            frames: 12,
            ..ClipConfig::default()
        };
        let c = clip(0, &config).unwrap();
        assert_eq!((c.frames.len(), c.track.len()), (12, 12));
        let visible = c.track.iter().filter(|p| p.visible).count();
        assert!(visible >= 10, "{visible} of 12 frames see the toe");
        // The shoe is where the mask says: the toe's pixel is on it in a frame that sees it.
        for (frame, p) in c.frames.iter().zip(&c.track).filter(|(_, p)| p.visible) {
            let (x, y) = (p.pixel[0].round() as usize, p.pixel[1].round() as usize);
            let near = (x.saturating_sub(2)..=x + 2)
                .flat_map(|u| (y.saturating_sub(2)..=y + 2).map(move |v| (u, v)))
                .any(|(u, v)| u < 320 && v < 240 && frame.object[v * 320 + u] == 1);
            assert!(near, "{p:?}");
        }
        // It moves, but by a few pixels a frame (at 12 frames for the whole clip).
        let steps: Vec<f64> = c
            .track
            .windows(2)
            .map(|w| (w[1].pixel[0] - w[0].pixel[0]).hypot(w[1].pixel[1] - w[0].pixel[1]))
            .collect();
        assert!(steps.iter().all(|&d| d < 40.0), "{steps:?}");
        assert!(steps.iter().sum::<f64>() > 20.0, "{steps:?}");
        assert!(
            clip(
                0,
                &ClipConfig {
                    frames: 0,
                    ..config
                }
            )
            .is_err()
        );
    }

    #[test]
    fn the_camera_looks_away_for_the_middle_frames_and_back() {
        let config = ClipConfig {
            frames: 40,
            width: 160,
            height: 120,
            away_frames: 20,
            ..ClipConfig::default()
        };
        // The pan by hand: frames 10..30 away, ramps over 4 frames at each side (a fifth of
        // the pan a frame), none at the ends.
        let pan: Vec<f64> = (0..40)
            .map(|f| away_pan_m(f, &config) / AWAY_PAN_M)
            .collect();
        for (f, expected) in [(0, 0.0), (5, 0.0), (6, 0.2), (9, 0.8), (10, 1.0), (29, 1.0)] {
            assert!((pan[f] - expected).abs() < 1e-12, "frame {f}: {}", pan[f]);
        }
        for (f, expected) in [(30, 0.8), (33, 0.2), (34, 0.0), (39, 0.0)] {
            assert!((pan[f] - expected).abs() < 1e-12, "frame {f}: {}", pan[f]);
        }
        let c = clip(0, &config).unwrap();
        // No shoe in the frame while it looks away, and none of its pixels; the shoe and its
        // toe in sight at the start and the end.
        for (f, (p, frame)) in c.track.iter().zip(&c.frames).enumerate() {
            if (10..30).contains(&f) {
                assert!(!p.shoe_in_frame && !p.visible, "frame {f}");
                assert!(!frame.object.contains(&1));
            }
        }
        for f in [0, 1, 38, 39] {
            assert!(c.track[f].shoe_in_frame && c.track[f].visible, "frame {f}");
        }
        // Without away frames the pan is none; too short a clip for them is refused.
        assert_eq!(away_pan_m(20, &ClipConfig::default()), 0.0);
        let short = ClipConfig {
            frames: 25,
            ..config
        };
        assert!(clip(0, &short).is_err());
    }
}
