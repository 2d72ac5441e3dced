//! Calibration files: tack's own JSON, COLMAP text models and NeRF/Blender `transforms.json`, all
//! read into one [`Calibration`] of named cameras in tack's convention (OpenCV axes, pixel centres
//! at integers, `world_from_camera` poses).
//!
//! Parsing works on text so that the browser can use it; [`load_calibration`] (native only) adds
//! the file system: a path to a file or folder, its format recognised from the content.

mod colmap;
mod tack_json;
mod transforms;

pub use colmap::parse_colmap;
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

/// A rigid pose from a 4×4 matrix, checking that it is one: last row `0 0 0 1`, rotation part
/// orthonormal with determinant +1 (to `tolerance`, for files written with few digits).
fn rigid_from_matrix(m: &Matrix4<f64>, tolerance: f64) -> Result<Isometry3<f64>, String> {
    if m.iter().any(|v| !v.is_finite()) {
        return Err("matrix holds NaN or infinity".into());
    }
    let last = m.row(3);
    if (last - nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0))
        .abs()
        .max()
        > tolerance
    {
        return Err(format!("last row must be [0, 0, 0, 1], got {last}"));
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let orthogonality = (r.transpose() * r - Matrix3::identity()).abs().max();
    if orthogonality > tolerance {
        return Err(format!(
            "rotation part is not orthonormal (|RᵀR − I| = {orthogonality:.2e}); scaled or sheared poses are not rigid"
        ));
    }
    if r.determinant() < 0.0 {
        return Err("rotation part has determinant −1 (a reflection, not a rotation)".into());
    }
    let rotation = Rotation3::from_matrix(&r);
    Ok(Isometry3::from_parts(
        Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        UnitQuaternion::from_rotation_matrix(&rotation),
    ))
}

fn camera_error(file: &str, field: String, e: CameraError) -> CalibError {
    CalibError::field(file, field, e.to_string())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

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
