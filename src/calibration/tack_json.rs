//! tack's own calibration JSON:
//!
//! ```json
//! {"cameras": [{"name": "cam0", "width": 640, "height": 480,
//!               "fx": 500.0, "fy": 500.0, "cx": 319.5, "cy": 239.5,
//!               "world_from_camera": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]}
//! ```
//!
//! Pixels in OpenCV's convention (centre of the top-left pixel at (0, 0)); `world_from_camera` is
//! the rigid 4×4 transform, row-major, from OpenCV camera axes (x right, y down, z forward) to
//! the world. Unknown keys are errors, so a typo does not pass silently.

use nalgebra::Matrix4;
use serde::{Deserialize, Serialize};

use super::{
    CalibError, Calibration, NamedCamera, RoundedRotations, camera_error, rigid_from_matrix,
};
use crate::geometry::camera::{Camera, Intrinsics};

/// tack's calibration JSON as data: what the file holds, and what the browser API hands to and
/// takes back from JavaScript (there with the parser's `warnings`), so neither side goes through
/// JSON text.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationRecord {
    /// The cameras, in file order.
    pub cameras: Vec<CameraRecord>,
    /// What the parser read but does not use; never required on input.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
}

/// One camera of [`CalibrationRecord`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraRecord {
    /// The name images and observations refer to it by.
    pub name: String,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (pixel centres at integers).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// The rigid transform from OpenCV camera axes to the world, row-major.
    pub world_from_camera: [[f64; 4]; 4],
}

/// Parses tack's calibration JSON; `file` names the source in errors.
pub fn parse_tack_json(file: &str, text: &str) -> Result<Calibration, CalibError> {
    let parsed: CalibrationRecord =
        serde_json::from_str(text).map_err(|e| CalibError::json(file, &e))?;
    Calibration::from_record(file, parsed)
}

impl Calibration {
    /// The cameras of a record, checked as a file's are (`file` names it in errors); the
    /// record's warnings are kept.
    pub fn from_record(file: &str, record: CalibrationRecord) -> Result<Self, CalibError> {
        if record.cameras.is_empty() {
            return Err(CalibError::field(file, "cameras", "no cameras listed"));
        }
        let mut calibration = Calibration {
            cameras: Vec::with_capacity(record.cameras.len()),
            warnings: record.warnings,
        };
        let total = record.cameras.len();
        let mut rounded = RoundedRotations::default();
        for (i, e) in record.cameras.into_iter().enumerate() {
            let field = |name: &str| format!("cameras[{i}].{name}");
            let m = Matrix4::from_fn(|r, c| e.world_from_camera[r][c]);
            let (pose, orthogonality) = rigid_from_matrix(&m)
                .map_err(|msg| CalibError::field(file, field("world_from_camera"), msg))?;
            rounded.note(orthogonality);
            let intrinsics = Intrinsics {
                fx: e.fx,
                fy: e.fy,
                cx: e.cx,
                cy: e.cy,
            };
            let camera = Camera::new(intrinsics, e.width, e.height, pose)
                .map_err(|err| camera_error(file, format!("cameras[{i}]"), err))?;
            calibration.push(
                file,
                field("name"),
                NamedCamera {
                    name: e.name,
                    camera,
                },
            )?;
        }
        calibration.warnings.extend(rounded.warning(file, total));
        Ok(calibration)
    }

    /// The calibration as a record (it reads back to the same cameras), with its warnings.
    pub fn to_record(&self) -> CalibrationRecord {
        let cameras = self
            .cameras
            .iter()
            .map(|NamedCamera { name, camera }| {
                let m = camera.world_from_camera.to_homogeneous();
                CameraRecord {
                    name: name.clone(),
                    width: camera.width,
                    height: camera.height,
                    fx: camera.intrinsics.fx,
                    fy: camera.intrinsics.fy,
                    cx: camera.intrinsics.cx,
                    cy: camera.intrinsics.cy,
                    world_from_camera: std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)])),
                }
            })
            .collect();
        CalibrationRecord {
            cameras,
            warnings: self.warnings.clone(),
        }
    }
}

/// Writes a calibration as tack's JSON (pretty-printed; it reads back to the same cameras). The
/// warnings are the reader's business and are not written.
pub fn to_tack_json(calibration: &Calibration) -> String {
    let record = CalibrationRecord {
        warnings: Vec::new(),
        ..calibration.to_record()
    };
    serde_json::to_string_pretty(&record).expect("plain numbers and strings serialise")
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Point3, Vector3};

    const ONE: &str = r#"{"cameras":[{"name":"cam0","width":640,"height":480,"fx":500,"fy":400,"cx":319.5,"cy":239.5,
        "world_from_camera":[[1,0,0,0.5],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]}"#;

    #[test]
    fn reads_a_camera() {
        let c = parse_tack_json("c.json", ONE).unwrap();
        let cam = c.get("cam0").unwrap();
        assert_eq!(cam.intrinsics.fy, 400.0);
        assert_eq!(cam.center(), Point3::new(0.5, 0.0, 0.0));
        // The world point (0.5, 0, 2) is on this camera's axis.
        let p = cam.project(&Point3::new(0.5, 0.0, 2.0)).unwrap().pixel;
        assert!((p.x - 319.5).abs() < 1e-12 && (p.y - 239.5).abs() < 1e-12);
    }

    #[test]
    fn round_trips() {
        let pose = Isometry3::new(Vector3::new(0.1, -2.0, 3.0), Vector3::new(0.3, -1.2, 2.0));
        let camera = Camera::new(
            Intrinsics {
                fx: 512.25,
                fy: 511.0,
                cx: 320.1,
                cy: 241.7,
            },
            640,
            480,
            pose,
        )
        .unwrap();
        let calibration = Calibration {
            cameras: vec![NamedCamera {
                name: "left".into(),
                camera,
            }],
            warnings: vec![],
        };
        let back = parse_tack_json("x", &to_tack_json(&calibration)).unwrap();
        let (a, b) = (&calibration.cameras[0].camera, &back.cameras[0].camera);
        assert_eq!(a.intrinsics, b.intrinsics);
        let p = Point3::new(0.3, 0.2, 5.0);
        assert!((a.world_from_camera * p - b.world_from_camera * p).norm() < 1e-12);
    }

    #[test]
    fn errors_name_the_file_line_and_field() {
        let missing =
            parse_tack_json("rig.json", r#"{"cameras":[{"name":"a","width":6}]}"#).unwrap_err();
        let text = missing.to_string();
        assert!(text.starts_with("rig.json: line 1"), "{text}");
        assert!(text.contains("missing field"), "{text}");

        let typo = ONE.replace("\"fx\"", "\"fxx\"");
        assert!(
            parse_tack_json("rig.json", &typo)
                .unwrap_err()
                .to_string()
                .contains("fxx")
        );

        let bad_focal = ONE.replace("\"fx\":500", "\"fx\":-5");
        let e = parse_tack_json("rig.json", &bad_focal).unwrap_err();
        assert!(
            matches!(&e, CalibError::Field { field, .. } if field == "cameras[0]"),
            "{e}"
        );

        let scaled = ONE.replace("[1,0,0,0.5]", "[2,0,0,0.5]");
        let e = parse_tack_json("rig.json", &scaled).unwrap_err();
        assert!(
            e.to_string().contains("cameras[0].world_from_camera"),
            "{e}"
        );
        assert!(e.to_string().contains("not orthonormal"), "{e}");

        let entry = &ONE["{\"cameras\":[".len()..ONE.len() - 2];
        let twice = format!("{{\"cameras\":[{entry},{entry}]}}");
        let e = parse_tack_json("rig.json", &twice).unwrap_err();
        assert!(e.to_string().contains("appears twice"), "{e}");

        let e = parse_tack_json("rig.json", r#"{"cameras":[]}"#).unwrap_err();
        assert!(e.to_string().contains("no cameras"), "{e}");
        let e = parse_tack_json("rig.json", "{\"cameras\": [tru").unwrap_err();
        assert!(matches!(e, CalibError::Json { line: 1, .. }), "{e}");
    }
}
