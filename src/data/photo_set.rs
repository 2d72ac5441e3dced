//! Photo sets with known cameras: a shoe on a patterned floor in a room, photographed from
//! several places around it, as a person walking around it with a phone would. They are the
//! truth that camera estimation from photos ([`crate::sfm`]) is measured against.
//!
//! Unlike the training tasks, whose backgrounds are pasted behind the shoe and move with the
//! camera, everything here is fixed in the world — the floor, the walls, the light — so every
//! pixel of every photo obeys one geometry, as in real photos.

use nalgebra::{Point3, Rotation3, Unit, Vector3};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

use super::mesh::{Appearance, Mesh, Texture};
use super::raster::{Frame, Light};
use super::shoe::{ShoeDetail, ShoeParams, Split};
use crate::geometry::{Camera, CameraError, Intrinsics};

/// How a photo set is taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhotoSetConfig {
    /// Photos in the set.
    pub views: usize,
    /// Photo size, pixels.
    pub width: u32,
    /// Photo size, pixels.
    pub height: u32,
    /// Horizontal field of view, degrees, drawn per set from this range (phones' main cameras
    /// span about 60–75°).
    pub fov_deg: (f64, f64),
    /// Distance from the shoe's centre, metres (a phone held 40–70 cm away fills the frame
    /// with a shoe from 20 to 60 % of its width): drawn once per set, each photo's within
    /// ±10 % of it.
    pub distance_m: (f64, f64),
    /// Elevation above the floor seen from the shoe, degrees: drawn once per set from this
    /// range, then each photo's within ±5° of it (a person walking round holds the phone at
    /// about one height).
    pub elevation_deg: (f64, f64),
    /// Mean turn around the shoe from one photo to the next, degrees (each jittered by a
    /// quarter of it), as photogrammetry guides ask for overlapping photos; a set that would go
    /// round more than once is spread evenly around instead.
    pub spacing_deg: f64,
    /// Samples per pixel side: the photo is rendered this many times larger and averaged down,
    /// so the floor's pattern does not alias as a lens would not let it.
    pub supersample: u32,
    /// Photos after the `views`, each taken from the place of one of the first ones (in turn),
    /// turned a quarter from the shoe and a little down, so that none of it is in the frame:
    /// the room alone, where a detector should say "not found".
    pub away: usize,
}

impl Default for PhotoSetConfig {
    fn default() -> Self {
        Self {
            views: 8,
            width: 640,
            height: 480,
            fov_deg: (55.0, 70.0),
            distance_m: (0.45, 0.7),
            elevation_deg: (20.0, 50.0),
            spacing_deg: 30.0,
            supersample: 2,
            away: 0,
        }
    }
}

impl PhotoSetConfig {
    /// The camera-estimation benchmark's set `index` at `width × height`: 4 to 12 photos
    /// (`4 + index mod 9`), so every 9 sets cover every count once. `tack eval-cameras` and the
    /// AKAZE comparison (`scripts/compare-akaze`) both measure these.
    pub fn benchmark(index: u64, width: u32, height: u32) -> Self {
        Self {
            views: 4 + (index % 9) as usize,
            width,
            height,
            ..Self::default()
        }
    }

    /// The benchmark's wide set `index`: 6 to 10 photos (`6 + index mod 5`) 30–50° apart (a
    /// mean turn of 40°, each within a quarter of it), as a person walking round a shoe takes
    /// them; ten go round once, evenly.
    pub fn wide(index: u64, width: u32, height: u32) -> Self {
        Self {
            views: 6 + (index % 5) as usize,
            spacing_deg: 40.0,
            ..Self::benchmark(index, width, height)
        }
    }
}

/// A rendered photo set and its truth.
pub struct PhotoSet {
    /// The photos, in order around the shoe, then those that look away from it
    /// ([`PhotoSetConfig::away`]).
    pub photos: Vec<Frame>,
    /// Their cameras, in the shoe's frame (x heel to toe, z up, metres).
    pub cameras: Vec<Camera>,
    /// The shoe.
    pub shoe: ShoeParams,
    /// The shoe's toe and heel tips (the extreme points of its length).
    pub toe: Point3<f64>,
    /// See [`Self::toe`].
    pub heel: Point3<f64>,
    /// Points on the shoe's surface (mesh vertices), for measuring triangulation.
    pub surface_points: Vec<Point3<f64>>,
}

/// Why a photo set could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PhotoSetError {
    /// Fewer than one photo, a zero size or supersampling, or an empty or reversed range.
    #[error("bad photo set configuration: {0}")]
    Config(String),
    /// A camera could not be placed (cannot happen with a valid configuration).
    #[error(transparent)]
    Camera(#[from] CameraError),
}

/// Photo set `index`: evaluation shoe `index` (sided paint, so its sides differ) in a room
/// whose patterns, light and camera places are drawn from `index` too.
pub fn photo_set(index: u64, config: &PhotoSetConfig) -> Result<PhotoSet, PhotoSetError> {
    check(config)?;
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(index ^ 0x0b5e_55ed_f00d);
    let (shoe, shoe_mesh) = Split::Eval.shoe_with(index, ShoeDetail::Sided);
    let (lo, hi) = shoe_mesh.bounds();
    let centre = Point3::new(
        f64::from(lo.x + hi.x) / 2.0,
        f64::from(lo.y + hi.y) / 2.0,
        f64::from(lo.z + hi.z) / 2.0,
    );
    let extreme = |toe: bool| -> Point3<f64> {
        let p = shoe_mesh
            .positions
            .iter()
            .max_by(|a, b| {
                let (a, b) = if toe { (a.x, b.x) } else { (b.x, a.x) };
                a.total_cmp(&b)
            })
            .copied()
            .unwrap_or(lo);
        p.cast()
    };
    let room = room(&mut rng);
    let light = room_light(&mut rng);
    let fov = rng
        .random_range(config.fov_deg.0..=config.fov_deg.1)
        .to_radians();
    let fx = f64::from(config.width) / 2.0 / (fov / 2.0).tan();
    let intrinsics = Intrinsics {
        fx,
        fy: fx,
        cx: (f64::from(config.width) - 1.0) / 2.0,
        cy: (f64::from(config.height) - 1.0) / 2.0,
    };
    let start = rng.random_range(0.0..360.0f64);
    let spacing = config.spacing_deg.min(360.0 / config.views as f64);
    let set_elevation = rng.random_range(config.elevation_deg.0..=config.elevation_deg.1);
    let set_distance = rng.random_range(config.distance_m.0..=config.distance_m.1);
    // A camera at `eye` looking at `aim`, its horizon level.
    let level = |eye, aim| {
        Camera::look_at(
            intrinsics,
            config.width,
            config.height,
            eye,
            aim,
            Vector3::z(),
        )
    };
    let mut cameras = Vec::with_capacity(config.views + config.away);
    for v in 0..config.views {
        let azimuth = (start + spacing * (v as f64 + rng.random_range(-0.25..0.25))).to_radians();
        let elevation = (set_elevation + rng.random_range(-5.0..=5.0))
            .clamp(config.elevation_deg.0, config.elevation_deg.1)
            .to_radians();
        let distance = (set_distance * rng.random_range(0.9..=1.1))
            .clamp(config.distance_m.0, config.distance_m.1);
        let eye = centre
            + distance
                * Vector3::new(
                    elevation.cos() * azimuth.cos(),
                    elevation.cos() * azimuth.sin(),
                    elevation.sin(),
                );
        let aim = centre + Vector3::from_fn(|_, _| rng.random_range(-0.03..0.03));
        let upright = level(eye, aim)?;
        // A hand-held phone is not level: a roll of up to 8° about the optical axis.
        let axis = Unit::new_normalize(upright.world_from_camera.rotation * Vector3::z());
        let roll = Rotation3::from_axis_angle(&axis, rng.random_range(-8.0..8.0f64).to_radians());
        let mut pose = upright.world_from_camera;
        pose.rotation = nalgebra::UnitQuaternion::from_rotation_matrix(&roll) * pose.rotation;
        cameras.push(Camera::new(intrinsics, config.width, config.height, pose)?);
    }
    // After every draw of the set, so its other photos are those of a set without these.
    for a in 0..config.away {
        // A quarter turn from the shoe, 17° down (so the walls fill the top of the frame): the
        // shoe is then at least 77° off the optical axis, and no lens here sees more than 43°
        // off it (a 70° lens at 4:3, to the corner), nor does the shoe reach more than 20°
        // from its centre at 45 cm.
        let eye = cameras[a % config.views].center();
        let side = Vector3::z().cross(&(centre - eye)).normalize();
        let aim = eye + side - 0.3 * Vector3::z();
        cameras.push(level(eye, aim)?);
    }
    let photos = cameras
        .iter()
        .map(|camera| render(camera, config.supersample, &shoe_mesh, &room, &light))
        .collect::<Result<_, _>>()?;
    let step = (shoe_mesh.positions.len() / 200).max(1);
    Ok(PhotoSet {
        photos,
        cameras,
        toe: extreme(true),
        heel: extreme(false),
        surface_points: shoe_mesh
            .positions
            .iter()
            .step_by(step)
            .map(|p| p.cast())
            .collect(),
        shoe,
    })
}

fn check(config: &PhotoSetConfig) -> Result<(), PhotoSetError> {
    let range = |(a, b): (f64, f64), name: &str, min: f64| {
        if a.is_finite() && b.is_finite() && min <= a && a <= b {
            Ok(())
        } else {
            Err(PhotoSetError::Config(format!("{name} range {a}–{b}")))
        }
    };
    if config.views == 0 || config.width == 0 || config.height == 0 || config.supersample == 0 {
        return Err(PhotoSetError::Config(
            "views, size and supersampling must be positive".into(),
        ));
    }
    range(config.fov_deg, "field of view", 1.0)?;
    range(config.distance_m, "distance", 0.2)?;
    range(config.elevation_deg, "elevation", 0.0)?;
    if config.fov_deg.1 >= 170.0
        || config.elevation_deg.1 >= 89.0
        || !(config.spacing_deg > 0.0 && config.spacing_deg.is_finite())
    {
        return Err(PhotoSetError::Config(
            "field of view under 170°, elevation under 89°, a positive finite spacing".into(),
        ));
    }
    Ok(())
}

/// Half the side of the room's square floor, metres; the walls stand on its edges.
const ROOM_HALF_SIDE: f32 = 1.5;
/// Height of the walls, metres.
const WALL_HEIGHT: f32 = 1.5;

/// The room's light: a key from above at a random side, and a weaker fill.
pub(super) fn room_light(rng: &mut Xoshiro256PlusPlus) -> Light {
    Light {
        direction: Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            1.5,
        ),
        ambient: rng.random_range(0.35..0.5),
        diffuse: rng.random_range(0.5..0.7),
        fill_direction: Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            1.0,
        ),
        fill: 0.2,
        colour: [1.0; 3],
    }
}

/// The floor and the four walls, as two textured meshes, their patterns drawn from `rng`.
pub(super) fn room(rng: &mut Xoshiro256PlusPlus) -> [Mesh; 2] {
    let s = ROOM_HALF_SIDE;
    // Just under the sole, so the two do not fight for the same depth.
    let z = -1e-3;
    let floor = Mesh {
        positions: vec![
            Point3::new(-s, -s, z),
            Point3::new(s, -s, z),
            Point3::new(s, s, z),
            Point3::new(-s, s, z),
        ],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        appearance: Appearance::Textured {
            uvs: vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
            texture: pattern(2048, 2048, rng),
        },
    };
    // The walls as one band around the room, u running once around it.
    let corners = [(-s, -s), (s, -s), (s, s), (-s, s), (-s, -s)];
    let mut positions = Vec::new();
    let mut uvs = Vec::new();
    let mut triangles = Vec::new();
    for (i, w) in corners.windows(2).enumerate() {
        let base = positions.len() as u32;
        let (u0, u1) = (i as f32 / 4.0, (i + 1) as f32 / 4.0);
        positions.extend([
            Point3::new(w[0].0, w[0].1, z),
            Point3::new(w[1].0, w[1].1, z),
            Point3::new(w[1].0, w[1].1, WALL_HEIGHT),
            Point3::new(w[0].0, w[0].1, WALL_HEIGHT),
        ]);
        uvs.extend([[u0, 0.0], [u1, 0.0], [u1, 1.0], [u0, 1.0]]);
        triangles.extend([[base, base + 1, base + 2], [base, base + 2, base + 3]]);
    }
    let walls = Mesh {
        positions,
        triangles,
        appearance: Appearance::Textured {
            uvs,
            texture: pattern(4096, 1024, rng),
        },
    };
    [floor, walls]
}

/// A busy, non-repeating pattern, like a rug or a cluttered room: colour noise at three
/// scales under thousands of discs and rectangles of random colours and sizes, so there are
/// corners and blobs at every scale for local features to find.
pub fn pattern(width: usize, height: usize, rng: &mut Xoshiro256PlusPlus) -> Texture {
    let base: [f32; 3] = std::array::from_fn(|_| rng.random_range(0.3..0.7));
    let mut texels = vec![base; width * height];
    for (cells, amplitude) in [(8usize, 0.25f32), (32, 0.15), (128, 0.08)] {
        let (gw, gh) = (cells + 1, cells * height / width + 2);
        let grid: Vec<[f32; 3]> = (0..gw * gh)
            .map(|_| std::array::from_fn(|_| rng.random_range(-amplitude..amplitude)))
            .collect();
        let cell = width as f32 / cells as f32;
        for y in 0..height {
            for x in 0..width {
                let (gx, gy) = (x as f32 / cell, y as f32 / cell);
                let (x0, y0) = (gx as usize, gy as usize);
                let (fx, fy) = (gx - x0 as f32, gy - y0 as f32);
                let at = |i: usize, j: usize| grid[(j.min(gh - 1)) * gw + i.min(gw - 1)];
                for (c, t) in texels[y * width + x].iter_mut().enumerate() {
                    let top = at(x0, y0)[c] * (1.0 - fx) + at(x0 + 1, y0)[c] * fx;
                    let bottom = at(x0, y0 + 1)[c] * (1.0 - fx) + at(x0 + 1, y0 + 1)[c] * fx;
                    *t += top * (1.0 - fy) + bottom * fy;
                }
            }
        }
    }
    let shapes = width * height / 400;
    for _ in 0..shapes {
        let colour: [f32; 3] = std::array::from_fn(|_| rng.random_range(0.0..1.0));
        // Half-sizes from 1.5 mm to 4 cm on the floor (1.5 mm a texel), most of them small.
        let size = 1.0 + 25.0 * rng.random_range(0.0..1.0f32).powi(3);
        let (cx, cy) = (
            rng.random_range(0.0..width as f32),
            rng.random_range(0.0..height as f32),
        );
        let disc = rng.random_bool(0.5);
        let (half_w, half_h) = (size, size * rng.random_range(0.4..1.0));
        let (x0, x1) = (
            (cx - half_w).max(0.0) as usize,
            ((cx + half_w) as usize).min(width),
        );
        let (y0, y1) = (
            (cy - half_h).max(0.0) as usize,
            ((cy + half_h) as usize).min(height),
        );
        for y in y0..y1 {
            for x in x0..x1 {
                let (dx, dy) = ((x as f32 - cx) / half_w, (y as f32 - cy) / half_h);
                if !disc || dx * dx + dy * dy <= 1.0 {
                    texels[y * width + x] = colour;
                }
            }
        }
    }
    for t in &mut texels {
        for c in t.iter_mut() {
            *c = c.clamp(0.0, 1.0);
        }
    }
    Texture {
        width,
        height,
        texels,
    }
}

/// One photo: rendered `supersample` times larger and box-averaged down. (With pixel centres
/// at integers, the block of `s × s` fine pixels of photo pixel `(x, y)` is centred on it.)
pub(super) fn render(
    camera: &Camera,
    supersample: u32,
    shoe: &Mesh,
    room: &[Mesh; 2],
    light: &Light,
) -> Result<Frame, PhotoSetError> {
    let s = supersample;
    let fine = camera.resized(camera.width * s, camera.height * s)?;
    let (fw, fh) = (fine.width as usize, fine.height as usize);
    let mut frame = Frame::new(fw, fh, [0.0; 3]);
    let place = nalgebra::Isometry3::identity();
    for (mesh, id) in [(shoe, 1), (&room[0], 2), (&room[1], 3)] {
        frame
            .draw(mesh, &place, &fine, light, id)
            .unwrap_or_else(|_| unreachable!("generated meshes, matching camera"));
    }
    let s = s as usize;
    if s == 1 {
        return Ok(frame);
    }
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut photo = Frame::new(w, h, [0.0; 3]);
    let n = (s * s) as f32;
    for y in 0..h {
        for x in 0..w {
            let mut sum = [0.0f32; 3];
            let mut depth = f32::INFINITY;
            for yy in y * s..(y + 1) * s {
                for xx in x * s..(x + 1) * s {
                    let i = yy * fw + xx;
                    for (total, v) in sum.iter_mut().zip(frame.rgb[i]) {
                        *total += v;
                    }
                    depth = depth.min(frame.depth[i]);
                }
            }
            let i = y * w + x;
            photo.rgb[i] = sum.map(|v| v / n);
            photo.depth[i] = depth;
            photo.object[i] = frame.object[(y * s + s / 2) * fw + x * s + s / 2];
        }
    }
    Ok(photo)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> PhotoSetConfig {
        PhotoSetConfig {
            views: 4,
            width: 160,
            height: 120,
            ..PhotoSetConfig::default()
        }
    }

    #[test]
    fn every_photo_sees_the_shoe_where_its_camera_puts_it() {
        let set = photo_set(3, &small()).unwrap();
        assert_eq!(set.photos.len(), 4);
        for (photo, camera) in set.photos.iter().zip(&set.cameras) {
            // The shoe's centre projects inside the photo, onto a shoe pixel.
            let mid = nalgebra::center(&set.toe, &set.heel);
            let p = camera.project(&mid).unwrap();
            assert!(!p.is_behind() && camera.contains(&p.pixel), "{:?}", p.pixel);
            let shoe_pixels = photo.object.iter().filter(|&&o| o == 1).count();
            let share = shoe_pixels as f64 / photo.object.len() as f64;
            assert!((0.02..0.6).contains(&share), "shoe covers {share}");
            // Floor or walls everywhere else: nothing left black.
            assert!(photo.object.iter().all(|&o| o != 0));
        }
        let length = (set.toe - set.heel).norm();
        assert!(
            (length - f64::from(set.shoe.length)).abs() < 0.02,
            "{length}"
        );
    }

    #[test]
    fn photos_that_look_away_show_the_room_and_none_of_the_shoe() {
        let plain = photo_set(2, &small()).unwrap();
        let away = photo_set(2, &PhotoSetConfig { away: 5, ..small() }).unwrap();
        // The set's own photos are as without them; five more follow, one per place in turn.
        assert_eq!(away.photos.len(), 9);
        assert_eq!(away.photos[..4], plain.photos[..]);
        assert_eq!(away.cameras[..4], plain.cameras[..]);
        for (k, (photo, camera)) in away.photos[4..].iter().zip(&away.cameras[4..]).enumerate() {
            assert_eq!(camera.center(), plain.cameras[k % 4].center(), "photo {k}");
            assert!(!photo.object.contains(&1), "photo {k} shows the shoe");
            // Floor and walls fill it, as the shoe's photos.
            assert!(photo.object.iter().all(|&o| o == 2 || o == 3), "photo {k}");
            for end in [away.toe, away.heel] {
                let p = camera.project(&end).unwrap();
                assert!(p.is_behind() || !camera.contains(&p.pixel), "photo {k}");
            }
        }
    }

    #[test]
    fn the_room_is_fixed_in_the_world() {
        // A floor point projects, in every photo that sees it, onto a floor pixel whose depth
        // is the point's own: the floor stands where the world puts it, it does not move with
        // the camera as a pasted background would.
        let set = photo_set(5, &small()).unwrap();
        let mut seen = 0;
        for (x, y) in [(0.25, 0.2), (-0.3, 0.1), (0.1, -0.35), (-0.2, -0.25)] {
            let point = Point3::new(x, y, -1e-3);
            for (photo, camera) in set.photos.iter().zip(&set.cameras) {
                let p = camera.project(&point).unwrap();
                if p.is_behind() || !camera.contains(&p.pixel) {
                    continue;
                }
                let i = p.pixel.y.round() as usize * 160 + p.pixel.x.round() as usize;
                if photo.object[i] != 2 {
                    continue; // the shoe hides it
                }
                let depth = f64::from(photo.depth[i]);
                assert!(
                    (depth - p.depth).abs() < 0.03 * p.depth,
                    "{depth} vs {}",
                    p.depth
                );
                seen += 1;
            }
        }
        assert!(seen >= 6, "floor points seen {seen} times");
    }

    #[test]
    fn the_same_index_gives_the_same_photos_and_bad_configs_are_refused() {
        let a = photo_set(1, &small()).unwrap();
        let b = photo_set(1, &small()).unwrap();
        assert_eq!(a.photos, b.photos);
        assert_eq!(a.cameras, b.cameras);
        for bad in [
            PhotoSetConfig {
                views: 0,
                ..small()
            },
            PhotoSetConfig {
                distance_m: (0.7, 0.4),
                ..small()
            },
            PhotoSetConfig {
                fov_deg: (f64::NAN, 60.0),
                ..small()
            },
            PhotoSetConfig {
                supersample: 0,
                ..small()
            },
        ] {
            assert!(matches!(photo_set(0, &bad), Err(PhotoSetError::Config(_))));
        }
    }
}
