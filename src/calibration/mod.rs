//! Calibration files: tack's own JSON, COLMAP text models and NeRF/Blender `transforms.json`, all
//! read into one [`Calibration`] of named cameras in tack's convention (OpenCV axes, pixel centres
//! at integers, `world_from_camera` poses).
//!
//! Parsing works on text so that the browser can use it; [`load_calibration`] (native only) adds
//! the file system: a path to a file or folder, its format recognised from the content.

mod colmap;
mod tack_json;
mod transforms;

pub use colmap::{ColmapText, parse_colmap, to_colmap_text};
pub use tack_json::{CalibrationRecord, CameraRecord, parse_tack_json, to_tack_json};
pub use transforms::parse_transforms;

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion};

use crate::geometry::camera::{Camera, CameraError};

/// A camera and the name observations refer to it by.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedCamera {
    /// Our JSON's `name`, COLMAP's image NAME, or a frame's `file_path`.
    pub name: String,
    /// The calibrated camera.
    pub camera: Camera,
}

/// The cameras of a calibration file, in file order, with names unique.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Calibration {
    /// The cameras.
    pub cameras: Vec<NamedCamera>,
    /// What was read but not used (e.g. lens distortion), one sentence each.
    pub warnings: Vec<String>,
}

impl Calibration {
    /// The camera with this name.
    pub fn get(&self, name: &str) -> Option<&Camera> {
        self.cameras
            .iter()
            .find(|c| c.name == name)
            .map(|c| &c.camera)
    }

    /// The camera of an image file, by name, in three passes, each over the whole file: the
    /// camera's name equals `file_name`; its last path component equals the file's
    /// (`shots/view0.png` finds `view0.png`); their stems (last component without extension)
    /// agree, so `images/view0.png` finds a camera named `view0` or `./images/view0` (a
    /// transforms.json `file_path`). Within a pass the first camera in file order wins.
    pub fn for_image(&self, file_name: &str) -> Option<usize> {
        let last = |s: &str| s.rsplit(['/', '\\']).next().unwrap_or(s).to_owned();
        let stem = |s: &str| {
            let last = last(s);
            last.rsplit_once('.')
                .map_or(last.clone(), |(stem, _)| stem.to_owned())
        };
        let find = |key: &dyn Fn(&str) -> String| {
            let wanted = key(file_name);
            self.cameras.iter().position(|c| key(&c.name) == wanted)
        };
        find(&|s| s.to_owned())
            .or_else(|| find(&last))
            .or_else(|| find(&stem))
    }

    /// The same cameras in a world scaled by `factor` about its origin: each camera centre's
    /// position times `factor`, rotations and intrinsics unchanged. This is how cameras known
    /// only up to scale (estimated from photos) become metric from one known length. `None`
    /// unless `factor` is finite and positive.
    pub fn scaled(&self, factor: f64) -> Option<Self> {
        if !(factor.is_finite() && factor > 0.0) {
            return None;
        }
        let mut scaled = self.clone();
        for named in &mut scaled.cameras {
            named.camera.world_from_camera.translation.vector *= factor;
        }
        Some(scaled)
    }

    /// Adds a camera, refusing a name already present.
    fn push(&mut self, file: &str, field: String, named: NamedCamera) -> Result<(), CalibError> {
        if self.get(&named.name).is_some() {
            return Err(CalibError::Field {
                file: file.into(),
                field,
                message: format!("camera name {:?} appears twice", named.name),
            });
        }
        self.cameras.push(named);
        Ok(())
    }
}

/// The calibration formats tack reads (lower-case names in JSON and on the browser API).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CalibrationFormat {
    /// tack's JSON (`{"cameras": [...]}`, see `tack_json`).
    Tack,
    /// NeRF/Blender `transforms.json`.
    Transforms,
    /// COLMAP text model (`cameras.txt` + `images.txt`).
    Colmap,
}

/// A malformed or unreadable calibration, naming the file and the line or field at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibError {
    /// The file could not be read.
    #[error("{file}: {message}")]
    Io {
        /// File or folder.
        file: String,
        /// What went wrong.
        message: String,
    },
    /// The text is not valid JSON, or lacks a required field.
    #[error("{file}: line {line}, column {column}: {message}")]
    Json {
        /// File name.
        file: String,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// serde_json's description.
        message: String,
    },
    /// A line of a text format is malformed.
    #[error("{file}: line {line}: {message}")]
    Line {
        /// File name.
        file: String,
        /// 1-based line.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// A field holds an unusable value.
    #[error("{file}: {field}: {message}")]
    Field {
        /// File name.
        file: String,
        /// Path of the field, e.g. `cameras[2].fx`.
        field: String,
        /// What is wrong with it.
        message: String,
    },
    /// A COLMAP text model was given without its second file.
    #[error("a COLMAP model is two files, cameras.txt and images.txt: images.txt is missing")]
    ColmapNeedsImages,
    /// The content matches no format tack reads.
    #[error(
        "{file}: not a calibration tack reads (expected tack JSON with \"cameras\", a transforms.json with \"frames\", or a COLMAP cameras.txt + images.txt)"
    )]
    UnknownFormat {
        /// File name.
        file: String,
    },
}

impl CalibError {
    fn json(file: &str, e: &serde_json::Error) -> Self {
        CalibError::Json {
            file: file.into(),
            line: e.line(),
            column: e.column(),
            message: e.to_string(),
        }
    }

    fn field(file: &str, field: impl Into<String>, message: impl Into<String>) -> Self {
        CalibError::Field {
            file: file.into(),
            field: field.into(),
            message: message.into(),
        }
    }
}

/// Parses a JSON calibration (tack's or `transforms.json`), telling them apart by their keys.
/// `image_size` supplies the size of a frame's image when a `transforms.json` omits `w`/`h`.
pub fn parse_json(
    file: &str,
    text: &str,
    image_size: &dyn Fn(&str) -> Option<(u32, u32)>,
) -> Result<Calibration, CalibError> {
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| CalibError::json(file, &e))?;
    match detect_json(&value) {
        Some(CalibrationFormat::Tack) => parse_tack_json(file, text),
        Some(CalibrationFormat::Transforms) => parse_transforms(file, text, image_size),
        _ => Err(CalibError::UnknownFormat { file: file.into() }),
    }
}

/// Parses calibration text that is not on a file system (the browser's uploads): in `format`,
/// or, for `None`, in the format [`detect_format`] recognises. A COLMAP model is two files:
/// `text` is its cameras.txt and `images_text` its images.txt. A `transforms.json` must give
/// each frame's `w`/`h`, as no image files can be looked up.
pub fn parse_text(
    text: &str,
    format: Option<CalibrationFormat>,
    images_text: Option<&str>,
) -> Result<Calibration, CalibError> {
    let format = match format.or_else(|| detect_format(text)) {
        Some(format) => format,
        None => {
            return Err(CalibError::UnknownFormat {
                file: "calibration".into(),
            });
        }
    };
    let no_sizes = |_: &str| None;
    match format {
        CalibrationFormat::Tack => parse_tack_json("calibration", text),
        CalibrationFormat::Transforms => parse_transforms("transforms.json", text, &no_sizes),
        CalibrationFormat::Colmap => {
            let images = images_text.ok_or(CalibError::ColmapNeedsImages)?;
            parse_colmap("cameras.txt", text, "images.txt", images)
        }
    }
}

/// Recognises a calibration's format from its text: JSON with `"frames"` is a transforms.json,
/// JSON with `"cameras"` is tack's, and COLMAP text is recognised by its header or first line
/// (either of its two files).
pub fn detect_format(text: &str) -> Option<CalibrationFormat> {
    if text.trim_start().starts_with('{') {
        detect_json(&serde_json::from_str(text).ok()?)
    } else if colmap::looks_like_colmap(text) {
        Some(CalibrationFormat::Colmap)
    } else {
        None
    }
}

fn detect_json(value: &serde_json::Value) -> Option<CalibrationFormat> {
    let object = value.as_object()?;
    if object.contains_key("frames") {
        Some(CalibrationFormat::Transforms)
    } else if object.contains_key("cameras") {
        Some(CalibrationFormat::Tack)
    } else {
        None
    }
}

/// Reads a calibration from a path: a tack JSON file, a `transforms.json`, a COLMAP text model's
/// folder, or its `cameras.txt`/`images.txt` (the other file is looked up beside it). A
/// `transforms.json` without `w`/`h` takes each frame's size from its image file.
#[cfg(not(target_arch = "wasm32"))]
pub fn load_calibration(path: &std::path::Path) -> Result<Calibration, CalibError> {
    use std::path::Path;
    let shown = path.display().to_string();
    let read = |p: &Path| {
        std::fs::read_to_string(p).map_err(|e| CalibError::Io {
            file: p.display().to_string(),
            message: e.to_string(),
        })
    };
    let colmap_dir = |dir: &Path| -> Result<Calibration, CalibError> {
        let cameras = dir.join("cameras.txt");
        let images = dir.join("images.txt");
        parse_colmap(
            &cameras.display().to_string(),
            &read(&cameras)?,
            &images.display().to_string(),
            &read(&images)?,
        )
    };
    if path.is_dir() {
        if path.join("cameras.txt").is_file() && path.join("images.txt").is_file() {
            return colmap_dir(path);
        }
        let transforms = path.join("transforms.json");
        if transforms.is_file() {
            return load_calibration(&transforms);
        }
        return Err(CalibError::Io {
            file: shown,
            message: "folder holds neither cameras.txt + images.txt (COLMAP) nor transforms.json"
                .into(),
        });
    }
    let text = read(path)?;
    let dir = path.parent().unwrap_or(Path::new("."));
    if text.trim_start().starts_with('{') {
        let base = dir.to_path_buf();
        let image_size = move |file_path: &str| frame_image_size(&base, file_path);
        return parse_json(&shown, &text, &image_size);
    }
    match detect_format(&text) {
        Some(CalibrationFormat::Colmap) => colmap_dir(dir),
        _ => Err(CalibError::UnknownFormat { file: shown }),
    }
}

/// The size of a `transforms.json` frame's image; Blender's synthetic scenes name frames without
/// their `.png` extension.
#[cfg(not(target_arch = "wasm32"))]
fn frame_image_size(base: &std::path::Path, file_path: &str) -> Option<(u32, u32)> {
    let path = base.join(file_path);
    image::image_dimensions(&path)
        .or_else(|_| image::image_dimensions(path.with_extension("png")))
        .ok()
}

/// How far from orthonormal (`|RᵀR − I|`, largest entry) a pose's rotation may be in any format:
/// a rotation printed with 4 significant digits is off by up to ~1e-4, and hand-written files and
/// other datasets' text files print no more. A scaled or sheared matrix is far beyond it.
const RIGID_TOLERANCE: f64 = 1e-3;

/// Rotations off by more than this are reported: float32 poses (~1e-7, every Blender export)
/// are not worth a warning, rounded digits are.
const ROUNDING_REPORTED: f64 = 1e-6;

/// A rigid pose from a 4×4 matrix, checking that it is one: last row `0 0 0 1`, rotation part
/// orthonormal with determinant +1 to [`RIGID_TOLERANCE`]. The rotation is replaced by the
/// nearest rotation matrix; the second value is how far from orthonormal it was.
fn rigid_from_matrix(m: &Matrix4<f64>) -> Result<(Isometry3<f64>, f64), String> {
    if m.iter().any(|v| !v.is_finite()) {
        return Err("matrix holds NaN or infinity".into());
    }
    let last = m.row(3);
    if (last - nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0))
        .abs()
        .max()
        > RIGID_TOLERANCE
    {
        return Err(format!("last row must be [0, 0, 0, 1], got {last}"));
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let orthogonality = (r.transpose() * r - Matrix3::identity()).abs().max();
    if orthogonality > RIGID_TOLERANCE {
        return Err(format!(
            "rotation part is not orthonormal (|RᵀR − I| = {orthogonality:.2e}, more than the {RIGID_TOLERANCE:.0e} that rounded digits explain); scaled or sheared poses are not rigid"
        ));
    }
    if r.determinant() < 0.0 {
        return Err("rotation part has determinant −1 (a reflection, not a rotation)".into());
    }
    // The nearest rotation (Müller et al.'s iteration, to machine precision).
    let rotation = Rotation3::from_matrix_eps(&r, f64::EPSILON, 0, Rotation3::identity());
    Ok((
        Isometry3::from_parts(
            Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
            UnitQuaternion::from_rotation_matrix(&rotation),
        ),
        orthogonality,
    ))
}

/// The rotations of one file that were orthonormal only to rounding, for a single warning.
#[derive(Debug, Default)]
struct RoundedRotations {
    count: usize,
    worst: f64,
}

impl RoundedRotations {
    fn note(&mut self, orthogonality: f64) {
        if orthogonality > ROUNDING_REPORTED {
            self.count += 1;
            self.worst = self.worst.max(orthogonality);
        }
    }

    /// The warning for `file` with `total` poses, if any rotation was rounded.
    fn warning(&self, file: &str, total: usize) -> Option<String> {
        (self.count > 0).then(|| {
            format!(
                "{file}: {} of {total} rotations are orthonormal only to {:.1e} (rounded digits); each was replaced by the nearest rotation",
                self.count, self.worst
            )
        })
    }
}

fn camera_error(file: &str, field: String, e: CameraError) -> CalibError {
    CalibError::field(file, field, e.to_string())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nalgebra::{Point2, Point3, Vector3};

    /// Identical 160×120 cameras with these names.
    pub(crate) fn named_rig(names: &[&str]) -> Calibration {
        use crate::geometry::camera::Intrinsics;
        let camera = Camera::new(
            Intrinsics {
                fx: 100.0,
                fy: 100.0,
                cx: 79.5,
                cy: 59.5,
            },
            160,
            120,
            Isometry3::identity(),
        )
        .unwrap();
        Calibration {
            cameras: names
                .iter()
                .map(|name| NamedCamera {
                    name: (*name).into(),
                    camera: camera.clone(),
                })
                .collect(),
            warnings: vec![],
        }
    }

    /// Four cameras on a ring around the origin, 2 m away, looking at it.
    fn ring() -> Vec<Camera> {
        use crate::geometry::camera::Intrinsics;
        let k = Intrinsics {
            fx: 800.0,
            fy: 800.0,
            cx: 319.5,
            cy: 239.5,
        };
        (0..4)
            .map(|i| {
                let a = 0.4 + i as f64 * 1.3;
                let eye = Point3::new(2.0 * a.cos(), 0.3 + 0.1 * i as f64, 2.0 * a.sin());
                Camera::look_at(k, 640, 480, eye, Point3::origin(), Vector3::y()).unwrap()
            })
            .collect()
    }

    /// The ring as tack JSON with every pose entry printed to `digits` significant digits (a
    /// published dataset's text file), the rotations scaled by `scale`.
    fn printed_rig(digits: usize, scale: f64) -> String {
        let cameras: Vec<String> = ring()
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let m = c.world_from_camera.to_homogeneous();
                let rows: Vec<String> = (0..4)
                    .map(|r| {
                        let row: Vec<String> = (0..4)
                            .map(|col| {
                                let v = if r < 3 && col < 3 {
                                    m[(r, col)] * scale
                                } else {
                                    m[(r, col)]
                                };
                                format!("{:.*e}", digits - 1, v)
                            })
                            .collect();
                        format!("[{}]", row.join(","))
                    })
                    .collect();
                format!(
                    r#"{{"name":"cam{i}","width":640,"height":480,"fx":800,"fy":800,"cx":319.5,"cy":239.5,"world_from_camera":[{}]}}"#,
                    rows.join(",")
                )
            })
            .collect();
        format!(r#"{{"cameras":[{}]}}"#, cameras.join(","))
    }

    #[test]
    fn a_scaled_world_images_every_point_scaled_where_it_was() {
        let calibration = Calibration {
            cameras: ring()
                .into_iter()
                .enumerate()
                .map(|(i, camera)| NamedCamera {
                    name: format!("cam{i}"),
                    camera,
                })
                .collect(),
            warnings: vec![],
        };
        let scaled = calibration.scaled(0.27).unwrap();
        let point = Point3::new(0.1, -0.2, 0.3);
        for (a, b) in calibration.cameras.iter().zip(&scaled.cameras) {
            let p = a.camera.project(&point).unwrap();
            let q = b
                .camera
                .project(&Point3::from(point.coords * 0.27))
                .unwrap();
            assert!((p.pixel - q.pixel).norm() < 1e-9);
            assert!((q.depth - 0.27 * p.depth).abs() < 1e-12);
        }
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(calibration.scaled(bad).is_none());
        }
    }

    #[test]
    fn rotations_rounded_to_few_digits_are_made_rotations_with_one_warning() {
        use crate::geometry::triangulate::{TriangulationConfig, triangulate_points};
        let exact = ring();
        let point = Point3::new(0.05, -0.02, 0.1);
        for digits in [4, 5, 6, 7] {
            let text = printed_rig(digits, 1.0);
            let rig =
                parse_tack_json("rig.json", &text).unwrap_or_else(|e| panic!("{digits}: {e}"));
            for c in &rig.cameras {
                let r = c.camera.world_from_camera.rotation.to_rotation_matrix();
                let off = (r.matrix().transpose() * r.matrix() - Matrix3::identity())
                    .abs()
                    .max();
                assert!(off < 1e-12, "{digits} digits: still {off:.1e} off");
            }
            // One warning for the file, where the rounding is beyond float32's.
            let worst = ring()
                .iter()
                .map(|c| {
                    let m = c.world_from_camera.to_homogeneous();
                    let r = Matrix3::from_fn(|i, j| {
                        format!("{:.*e}", digits - 1, m[(i, j)])
                            .parse::<f64>()
                            .unwrap()
                    });
                    (r.transpose() * r - Matrix3::identity()).abs().max()
                })
                .fold(0.0, f64::max);
            let expected = usize::from(worst > ROUNDING_REPORTED);
            assert_eq!(rig.warnings.len(), expected, "{digits}: {:?}", rig.warnings);
            if let Some(w) = rig.warnings.first() {
                assert!(
                    w.contains("nearest rotation") && w.contains("rig.json"),
                    "{w}"
                );
            }
            // The point seen by the exact cameras triangulates through the rounded ones.
            let observations: Vec<(&Camera, Point2<f64>)> = rig
                .cameras
                .iter()
                .zip(&exact)
                .map(|(c, e)| (&c.camera, e.project(&point).unwrap().pixel))
                .collect();
            let found = triangulate_points(&observations, &TriangulationConfig::default())
                .unwrap_or_else(|e| panic!("{digits}: {e}"));
            let tolerance = 3.0 * 10f64.powi(1 - digits as i32);
            assert!(
                (found.point - point).norm() < tolerance,
                "{digits} digits: {} m off",
                (found.point - point).norm()
            );
        }
        // The published rig of the report: 7 digits, |RᵀR − I| ≈ 1e-6, used to be refused.
        assert!(parse_tack_json("rig.json", &printed_rig(7, 1.0)).is_ok());
        // Scaled by 1 %: not a rotation at any number of digits, refused as before.
        let e = parse_tack_json("rig.json", &printed_rig(7, 1.01)).unwrap_err();
        assert!(e.to_string().contains("not orthonormal"), "{e}");
        assert!(
            e.to_string().contains("cameras[0].world_from_camera"),
            "{e}"
        );
    }

    #[test]
    fn formats_are_recognised_from_content() {
        assert_eq!(
            detect_format(r#"{"cameras": []}"#),
            Some(CalibrationFormat::Tack)
        );
        assert_eq!(
            detect_format(r#" {"frames": [], "cameras": 1}"#),
            Some(CalibrationFormat::Transforms)
        );
        assert_eq!(
            detect_format("# Camera list with one line of data per camera:\n"),
            Some(CalibrationFormat::Colmap)
        );
        assert_eq!(
            detect_format("1 PINHOLE 640 480 1 1 1 1\n"),
            Some(CalibrationFormat::Colmap)
        );
        assert_eq!(detect_format(r#"{"hello": 1}"#), None);
        assert_eq!(detect_format("{ not json"), None);
        assert_eq!(detect_format("P6 640 480"), None);
    }

    #[test]
    fn images_find_their_cameras_by_name_or_stem() {
        let calibration = named_rig(&["view0", "view1.png", "./images/r_2", "view0.png"]);
        // An exact name wins over a stem match earlier in the file, and so does the same file
        // name in another folder.
        assert_eq!(calibration.for_image("view0.png"), Some(3));
        assert_eq!(calibration.for_image("shots/view0.png"), Some(3));
        assert_eq!(calibration.for_image("scene/view0.jpg"), Some(0));
        assert_eq!(calibration.for_image("view1.webp"), Some(1));
        assert_eq!(calibration.for_image("C:\\shots\\r_2.png"), Some(2));
        assert_eq!(calibration.for_image("view9.png"), None);
    }
}
