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
}

impl Default for ClipConfig {
    fn default() -> Self {
        Self {
            frames: 60,
            width: 320,
            height: 240,
            turn_deg: 50.0,
            sway_m: 0.05,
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
        let aim = centre + config.sway_m * (2.0 * std::f64::consts::PI * s).sin() * side;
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
}
