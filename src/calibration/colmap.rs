//! COLMAP text models: `cameras.txt` (intrinsics) and `images.txt` (poses), as written by
//! `colmap model_converter --output_type TXT`.
//!
//! Supported models: SIMPLE_PINHOLE, PINHOLE, and the distorted SIMPLE_RADIAL, RADIAL, OPENCV and
//! FULL_OPENCV, whose distortion coefficients are **ignored** (a warning says so): tack's camera is
//! an ideal pinhole, so undistort such images (`colmap image_undistorter`) for exact results.
//! COLMAP puts the centre of the top-left pixel at (0.5, 0.5), so principal points move by −½
//! into tack's convention. `images.txt` poses are `camera_from_world` (quaternion QW QX QY QZ and
//! translation); tack stores the inverse.

use std::collections::HashMap;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use super::{CalibError, Calibration, NamedCamera, camera_error};
use crate::geometry::camera::{Camera, Intrinsics};

/// One `cameras.txt` entry.
struct Model {
    intrinsics: Intrinsics,
    width: u32,
    height: u32,
    distorted: Option<&'static str>,
}

/// Whether text looks like a COLMAP `cameras.txt` or `images.txt` (comment header or the first
/// data line's shape).
pub(crate) fn looks_like_colmap(text: &str) -> bool {
    let mut lines = text.lines().map(str::trim).filter(|l| !l.is_empty());
    match lines.next() {
        Some(l) if l.starts_with("# Camera list") || l.starts_with("# Image list") => true,
        Some(l) if !l.starts_with('#') => {
            let tokens: Vec<&str> = l.split_whitespace().collect();
            tokens.len() >= 5 && tokens[0].parse::<u64>().is_ok()
        }
        _ => false,
    }
}

/// A COLMAP text model's two files.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ColmapText {
    /// `cameras.txt`: one PINHOLE camera per image.
    pub cameras: String,
    /// `images.txt`: each image's pose and an empty line of 2D points.
    pub images: String,
}

/// `calibration` as a COLMAP text model that [`parse_colmap`] and COLMAP read back: camera `i + 1`
/// and image `i + 1` for the `i`-th camera, principal points moved by +½ into COLMAP's
/// convention, poses written as `camera_from_world`. A name COLMAP cannot hold (empty, or with
/// a line break) is an error.
pub fn to_colmap_text(calibration: &Calibration) -> Result<ColmapText, CalibError> {
    let mut cameras = String::from(
        "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n",
    );
    let mut images = String::from(
        "# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n",
    );
    for (i, NamedCamera { name, camera }) in calibration.cameras.iter().enumerate() {
        if name.trim().is_empty() || name.contains(['\n', '\r']) || name != name.trim() {
            return Err(CalibError::field(
                "images.txt",
                "NAME",
                format!(
                    "camera {i}'s name {name:?} cannot be a COLMAP image name (empty, a line break, or spaces at its ends)"
                ),
            ));
        }
        let id = i + 1;
        let k = &camera.intrinsics;
        cameras += &format!(
            "{id} PINHOLE {} {} {} {} {} {}\n",
            camera.width,
            camera.height,
            k.fx,
            k.fy,
            k.cx + 0.5,
            k.cy + 0.5
        );
        let pose = camera.world_from_camera.inverse();
        let q = pose.rotation.quaternion();
        let t = pose.translation.vector;
        images += &format!(
            "{id} {} {} {} {} {} {} {} {id} {name}\n\n",
            q.w, q.i, q.j, q.k, t.x, t.y, t.z
        );
    }
    Ok(ColmapText { cameras, images })
}

/// Parses a COLMAP text model from the contents of its two files (names used in errors).
pub fn parse_colmap(
    cameras_file: &str,
    cameras_txt: &str,
    images_file: &str,
    images_txt: &str,
) -> Result<Calibration, CalibError> {
    let models = parse_cameras(cameras_file, cameras_txt)?;
    let mut calibration = Calibration::default();
    let mut warned = std::collections::HashSet::new();
    let mut lines = images_txt.lines().enumerate();
    while let Some((index, raw)) = lines.next() {
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let at = |message: String| CalibError::Line {
            file: images_file.into(),
            line: index + 1,
            message,
        };
        // IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME; the NAME may contain spaces.
        let tokens: Vec<&str> = line.splitn(10, char::is_whitespace).collect();
        if tokens.len() < 10 {
            return Err(at(format!(
                "expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, got {} fields",
                tokens.len()
            )));
        }
        let numbers = tokens[1..8]
            .iter()
            .map(|t| parse_finite(t))
            .collect::<Option<Vec<f64>>>()
            .ok_or_else(|| at("pose values must be finite numbers".into()))?;
        let camera_id: u64 = tokens[8]
            .parse()
            .map_err(|_| at(format!("CAMERA_ID {:?} is not an integer", tokens[8])))?;
        let model = models
            .get(&camera_id)
            .ok_or_else(|| at(format!("CAMERA_ID {camera_id} is not in {cameras_file}")))?;
        let q = Quaternion::new(numbers[0], numbers[1], numbers[2], numbers[3]);
        if q.norm() < 1e-9 {
            return Err(at("rotation quaternion is zero".into()));
        }
        let camera_from_world = Isometry3::from_parts(
            Translation3::new(numbers[4], numbers[5], numbers[6]),
            UnitQuaternion::from_quaternion(q),
        );
        let camera = Camera::new(
            model.intrinsics,
            model.width,
            model.height,
            camera_from_world.inverse(),
        )
        .map_err(|e| camera_error(images_file, format!("line {}", index + 1), e))?;
        if let Some(kind) = model.distorted
            && warned.insert(camera_id)
        {
            calibration.warnings.push(format!(
                    "{cameras_file}: camera {camera_id} is {kind}; its lens distortion is ignored (undistort the images for exact results)"
                ));
        }
        let name = tokens[9].trim().to_string();
        calibration.push(
            images_file,
            format!("line {}", index + 1),
            NamedCamera { name, camera },
        )?;
        // The next line lists the image's 2D points (possibly empty); tack does not use them.
        lines.next();
    }
    if calibration.cameras.is_empty() {
        return Err(CalibError::field(images_file, "images", "no images listed"));
    }
    Ok(calibration)
}

fn parse_finite(token: &str) -> Option<f64> {
    token.parse::<f64>().ok().filter(|v| v.is_finite())
}

/// Parses `cameras.txt`: `CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]`.
fn parse_cameras(file: &str, text: &str) -> Result<HashMap<u64, Model>, CalibError> {
    let mut models = HashMap::new();
    for (index, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let at = |message: String| CalibError::Line {
            file: file.into(),
            line: index + 1,
            message,
        };
        let tokens: Vec<&str> = line.split_whitespace().collect();
        if tokens.len() < 4 {
            return Err(at("expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]".into()));
        }
        let id: u64 = tokens[0]
            .parse()
            .map_err(|_| at(format!("CAMERA_ID {:?} is not an integer", tokens[0])))?;
        let size = |t: &str| t.parse::<u32>().ok().filter(|&v| v > 0);
        let (Some(width), Some(height)) = (size(tokens[2]), size(tokens[3])) else {
            return Err(at(format!(
                "WIDTH and HEIGHT must be positive integers, got {:?} {:?}",
                tokens[2], tokens[3]
            )));
        };
        let params = tokens[4..]
            .iter()
            .map(|t| parse_finite(t))
            .collect::<Option<Vec<f64>>>()
            .ok_or_else(|| at("PARAMS must be finite numbers".into()))?;
        let (expected, distorted): (usize, Option<&'static str>) = match tokens[1] {
            "SIMPLE_PINHOLE" => (3, None),
            "PINHOLE" => (4, None),
            "SIMPLE_RADIAL" => (4, Some("SIMPLE_RADIAL")),
            "RADIAL" => (5, Some("RADIAL")),
            "OPENCV" => (8, Some("OPENCV")),
            "FULL_OPENCV" => (12, Some("FULL_OPENCV")),
            other => {
                return Err(at(format!(
                    "camera model {other} is not supported (SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV are)"
                )));
            }
        };
        if params.len() != expected {
            return Err(at(format!(
                "{} takes {expected} parameters, got {}",
                tokens[1],
                params.len()
            )));
        }
        let (fx, fy, cx, cy, distortion) = match tokens[1] {
            "SIMPLE_PINHOLE" | "SIMPLE_RADIAL" | "RADIAL" => {
                (params[0], params[0], params[1], params[2], &params[3..])
            }
            _ => (params[0], params[1], params[2], params[3], &params[4..]),
        };
        let model = Model {
            intrinsics: Intrinsics {
                fx,
                fy,
                cx: cx - 0.5,
                cy: cy - 0.5,
            },
            width,
            height,
            distorted: distorted.filter(|_| distortion.iter().any(|&k| k != 0.0)),
        };
        if models.insert(id, model).is_some() {
            return Err(at(format!("CAMERA_ID {id} appears twice")));
        }
    }
    Ok(models)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point2, Point3};

    const CAMERAS: &str = "# Camera list with one line of data per camera:\n\
        #   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n\
        1 PINHOLE 640 480 500 400 320 240\n\
        2 OPENCV 800 600 700 700 400 300 0.1 -0.01 0.001 0.0\n";

    // Image 1: identity rotation, camera at the world origin. Image 2: rotated 90° about y
    // (QW = QY = √½), t = (0, 0, 1).
    const IMAGES: &str = "# Image list with two lines of data per image:\n\
        1 1 0 0 0 0 0 0 1 front view.png\n\
        10 20 -1 30 40 -1\n\
        2 0.7071067811865476 0 0.7071067811865476 0 0 0 1 2 side.png\n\
        \n";

    #[test]
    fn reads_poses_and_shifts_the_principal_point() {
        let c = parse_colmap("cameras.txt", CAMERAS, "images.txt", IMAGES).unwrap();
        assert_eq!(c.cameras.len(), 2);
        let front = c.get("front view.png").unwrap();
        assert_eq!(
            front.intrinsics,
            Intrinsics {
                fx: 500.0,
                fy: 400.0,
                cx: 319.5,
                cy: 239.5
            }
        );
        // (0, 0, 3) in front of the identity camera: the principal point.
        let p = front.project(&Point3::new(0.0, 0.0, 3.0)).unwrap().pixel;
        assert!((p - Point2::new(319.5, 239.5)).norm() < 1e-12);
        // Side camera: x_cam = R x_world + t. R = Ry(90°) maps world −x to cam +z:
        // the world point (−2, 0, 0) → (0, 0, 2) + (0, 0, 1) = depth 3 on the axis.
        let side = c.get("side.png").unwrap();
        let proj = side.project(&Point3::new(-2.0, 0.0, 0.0)).unwrap();
        assert!((proj.pixel - Point2::new(399.5, 299.5)).norm() < 1e-9);
        assert!((proj.depth - 3.0).abs() < 1e-9);
        assert_eq!(c.warnings.len(), 1);
        assert!(c.warnings[0].contains("OPENCV") && c.warnings[0].contains("ignored"));
        assert!(looks_like_colmap(CAMERAS) && looks_like_colmap(IMAGES));
        assert!(!looks_like_colmap("hello world"));
    }

    #[test]
    fn a_written_model_reads_back_as_the_same_cameras() {
        let c = parse_colmap("cameras.txt", CAMERAS, "images.txt", IMAGES).unwrap();
        let text = to_colmap_text(&c).unwrap();
        let back = parse_colmap("cameras.txt", &text.cameras, "images.txt", &text.images).unwrap();
        assert_eq!(back.cameras.len(), 2);
        for (a, b) in c.cameras.iter().zip(&back.cameras) {
            assert_eq!(a.name, b.name);
            assert_eq!(a.camera.intrinsics, b.camera.intrinsics);
            let difference = a.camera.world_from_camera.inverse() * b.camera.world_from_camera;
            assert!(difference.translation.vector.norm() < 1e-12);
            assert!(difference.rotation.angle() < 1e-12);
        }
        // Its images.txt is what the parser's own fixture spells: ids, quaternion, name.
        assert!(text.images.contains(" 1 front view.png\n\n2 "));
        assert!(
            text.cameras
                .contains("\n1 PINHOLE 640 480 500 400 320 240\n")
        );
        assert!(looks_like_colmap(&text.cameras) && looks_like_colmap(&text.images));
        let mut bad = c.clone();
        bad.cameras[1].name = "two\nlines.png".into();
        assert!(
            to_colmap_text(&bad)
                .unwrap_err()
                .to_string()
                .contains("line break")
        );
    }

    #[test]
    fn malformed_lines_are_named() {
        let bad = CAMERAS.replace(
            "1 PINHOLE 640 480 500 400 320 240",
            "1 PINHOLE 640 480 500 400 320",
        );
        let e = parse_colmap("cameras.txt", &bad, "images.txt", IMAGES).unwrap_err();
        assert_eq!(
            e.to_string(),
            "cameras.txt: line 3: PINHOLE takes 4 parameters, got 3"
        );
        let fisheye = CAMERAS.replace("OPENCV", "OPENCV_FISHEYE");
        let e = parse_colmap("cameras.txt", &fisheye, "images.txt", IMAGES).unwrap_err();
        assert!(
            e.to_string()
                .contains("line 4: camera model OPENCV_FISHEYE is not supported"),
            "{e}"
        );
        let e = parse_colmap(
            "cameras.txt",
            CAMERAS,
            "images.txt",
            &IMAGES.replace(" 2 side", " 7 side"),
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "images.txt: line 4: CAMERA_ID 7 is not in cameras.txt"
        );
        let e = parse_colmap(
            "cameras.txt",
            CAMERAS,
            "images.txt",
            &IMAGES.replace("1 1 0 0 0", "1 1 0 x 0"),
        )
        .unwrap_err();
        assert!(e.to_string().starts_with("images.txt: line 2:"), "{e}");
        let e = parse_colmap("cameras.txt", CAMERAS, "images.txt", "1 2 3\n").unwrap_err();
        assert!(e.to_string().contains("got 3 fields"), "{e}");
        let e = parse_colmap("cameras.txt", CAMERAS, "images.txt", "# nothing\n").unwrap_err();
        assert!(e.to_string().contains("no images"), "{e}");
        let e = parse_colmap(
            "cameras.txt",
            "1 PINHOLE 0 480 1 1 1 1",
            "images.txt",
            IMAGES,
        )
        .unwrap_err();
        assert!(e.to_string().contains("positive integers"), "{e}");
    }
}
