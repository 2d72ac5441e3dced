//! NeRF/Blender `transforms.json` (the NeRF synthetic scenes, instant-ngp, nerfstudio).
//!
//! Each frame's `transform_matrix` is a camera-to-world pose in OpenGL camera axes (x right, y up,
//! z backward); tack flips y and z into OpenCV axes. Intrinsics come from `fl_x`/`fl_y`/`cx`/`cy`
//! (top level or per frame) or from `camera_angle_x` (and `camera_angle_y`) with the principal
//! point at the image centre. These files put the top-left pixel's centre at (0.5, 0.5), so the
//! principal point moves by −½ into tack's convention. The image size is `w`/`h`, or, when the
//! file omits them (as Blender's scenes do), the size of the frame's image, which the caller
//! supplies.

use nalgebra::{Matrix4, Vector4};
use serde::Deserialize;

use super::{
    CalibError, Calibration, NamedCamera, RoundedRotations, camera_error, rigid_from_matrix,
};
use crate::geometry::camera::{Camera, Intrinsics};

#[derive(Deserialize, Default, Clone, Copy)]
struct Lens {
    camera_angle_x: Option<f64>,
    camera_angle_y: Option<f64>,
    fl_x: Option<f64>,
    fl_y: Option<f64>,
    cx: Option<f64>,
    cy: Option<f64>,
    w: Option<f64>,
    h: Option<f64>,
}

impl Lens {
    /// Per-frame values override the file's.
    fn or(self, base: Lens) -> Lens {
        Lens {
            camera_angle_x: self.camera_angle_x.or(base.camera_angle_x),
            camera_angle_y: self.camera_angle_y.or(base.camera_angle_y),
            fl_x: self.fl_x.or(base.fl_x),
            fl_y: self.fl_y.or(base.fl_y),
            cx: self.cx.or(base.cx),
            cy: self.cy.or(base.cy),
            w: self.w.or(base.w),
            h: self.h.or(base.h),
        }
    }
}

#[derive(Deserialize)]
struct File {
    #[serde(flatten)]
    lens: Lens,
    frames: Vec<Frame>,
}

#[derive(Deserialize)]
struct Frame {
    file_path: String,
    transform_matrix: [[f64; 4]; 4],
    #[serde(flatten)]
    lens: Lens,
}

/// Parses a `transforms.json`. `image_size(file_path)` gives a frame's image size when the file
/// has no `w`/`h`; return `None` where it is unknown.
pub fn parse_transforms(
    file: &str,
    text: &str,
    image_size: &dyn Fn(&str) -> Option<(u32, u32)>,
) -> Result<Calibration, CalibError> {
    let parsed: File = serde_json::from_str(text).map_err(|e| CalibError::json(file, &e))?;
    if parsed.frames.is_empty() {
        return Err(CalibError::field(file, "frames", "no frames listed"));
    }
    let gl_to_cv = Matrix4::from_diagonal(&Vector4::new(1.0, -1.0, -1.0, 1.0));
    let mut calibration = Calibration::default();
    let mut rounded = RoundedRotations::default();
    for (i, frame) in parsed.frames.iter().enumerate() {
        let field = |name: &str| format!("frames[{i}].{name}");
        let lens = frame.lens.or(parsed.lens);
        let (width, height) = match (lens.w, lens.h) {
            (Some(w), Some(h)) => (pixels(file, &field("w"), w)?, pixels(file, &field("h"), h)?),
            _ => image_size(&frame.file_path).ok_or_else(|| {
                CalibError::field(
                    file,
                    field("w"),
                    format!(
                        "no image size: the file has no \"w\"/\"h\" and the image {:?} could not be read",
                        frame.file_path
                    ),
                )
            })?,
        };
        let intrinsics = intrinsics(&lens, width, height).ok_or_else(|| {
            CalibError::field(
                file,
                field("fl_x"),
                "no focal length: give \"fl_x\" or \"camera_angle_x\"",
            )
        })?;
        let gl = Matrix4::from_fn(|r, c| frame.transform_matrix[r][c]);
        let (pose, orthogonality) = rigid_from_matrix(&(gl * gl_to_cv))
            .map_err(|msg| CalibError::field(file, field("transform_matrix"), msg))?;
        rounded.note(orthogonality);
        let camera = Camera::new(intrinsics, width, height, pose)
            .map_err(|e| camera_error(file, format!("frames[{i}]"), e))?;
        calibration.push(
            file,
            field("file_path"),
            NamedCamera {
                name: frame.file_path.clone(),
                camera,
            },
        )?;
    }
    calibration
        .warnings
        .extend(rounded.warning(file, parsed.frames.len()));
    Ok(calibration)
}

fn pixels(file: &str, field: &str, value: f64) -> Result<u32, CalibError> {
    if value >= 1.0 && value.fract() == 0.0 && value <= f64::from(u32::MAX) {
        Ok(value as u32)
    } else {
        Err(CalibError::field(
            file,
            field,
            format!("image size must be a positive integer, got {value}"),
        ))
    }
}

fn intrinsics(lens: &Lens, width: u32, height: u32) -> Option<Intrinsics> {
    let (w, h) = (f64::from(width), f64::from(height));
    let from_angle = |angle: f64, size: f64| 0.5 * size / (0.5 * angle).tan();
    let fx = lens
        .fl_x
        .or(lens.camera_angle_x.map(|a| from_angle(a, w)))?;
    let fy = lens
        .fl_y
        .or(lens.camera_angle_y.map(|a| from_angle(a, h)))
        .unwrap_or(fx);
    Some(Intrinsics {
        fx,
        fy,
        cx: lens.cx.unwrap_or(w / 2.0) - 0.5,
        cy: lens.cy.unwrap_or(h / 2.0) - 0.5,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point2, Point3};

    // Blender-style: a camera at (0, 0, 4) looking down −z (OpenGL), i.e. at the origin; no w/h.
    const BLENDER: &str = r#"{"camera_angle_x": 0.6911112070083618, "frames": [
        {"file_path": "./train/r_0", "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]}]}"#;

    #[test]
    fn converts_opengl_axes_and_angle_to_focal() {
        let size = |p: &str| (p == "./train/r_0").then_some((800, 800));
        let c = parse_transforms("transforms.json", BLENDER, &size).unwrap();
        let cam = c.get("./train/r_0").unwrap();
        // fx = 400 / tan(0.3455556) = 1111.11 (the NeRF synthetic scenes' well-known focal).
        assert!((cam.intrinsics.fx - 1111.1110311937682).abs() < 1e-6);
        assert_eq!(cam.intrinsics.cx, 399.5);
        // The origin is 4 m ahead on the axis; world +y (OpenGL up) appears above the centre.
        let p = cam.project(&Point3::origin()).unwrap();
        assert!(
            (p.pixel - Point2::new(399.5, 399.5)).norm() < 1e-9 && (p.depth - 4.0).abs() < 1e-12
        );
        assert!(cam.project(&Point3::new(0.0, 0.1, 0.0)).unwrap().pixel.y < 399.5);
        assert!(cam.project(&Point3::new(0.1, 0.0, 0.0)).unwrap().pixel.x > 399.5);
    }

    #[test]
    fn explicit_intrinsics_and_per_frame_overrides() {
        let text = r#"{"fl_x": 600, "fl_y": 610, "cx": 320, "cy": 240, "w": 640, "h": 480, "frames": [
            {"file_path": "a.png", "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]},
            {"file_path": "b.png", "fl_x": 300, "w": 320, "h": 240, "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]}"#;
        let c = parse_transforms("t.json", text, &|_| None).unwrap();
        assert_eq!(
            c.get("a.png").unwrap().intrinsics,
            Intrinsics {
                fx: 600.0,
                fy: 610.0,
                cx: 319.5,
                cy: 239.5
            }
        );
        let b = c.get("b.png").unwrap();
        assert_eq!(
            (b.width, b.intrinsics.fx, b.intrinsics.fy),
            (320, 300.0, 610.0)
        );
    }

    #[test]
    fn malformed_frames_are_named() {
        let e = parse_transforms("t.json", BLENDER, &|_| None).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("t.json: frames[0].w: no image size"),
            "{e}"
        );
        let no_focal = BLENDER.replace(
            "\"camera_angle_x\": 0.6911112070083618,",
            "\"w\": 8, \"h\": 8,",
        );
        let e = parse_transforms("t.json", &no_focal, &|_| None).unwrap_err();
        assert!(
            e.to_string().contains("frames[0].fl_x: no focal length"),
            "{e}"
        );
        let sheared = BLENDER.replace("[0,1,0,0]", "[0.5,1,0,0]");
        let e = parse_transforms("t.json", &sheared, &|_| Some((8, 8))).unwrap_err();
        assert!(e.to_string().contains("frames[0].transform_matrix"), "{e}");
        let e =
            parse_transforms("t.json", r#"{"frames": [{"file_path": 3}]}"#, &|_| None).unwrap_err();
        assert!(matches!(e, CalibError::Json { line: 1, .. }), "{e}");
        let e = parse_transforms(
            "t.json",
            &BLENDER.replace("0.6911112070083618,", "0.69, \"w\": 0.5, \"h\": 8,"),
            &|_| None,
        )
        .unwrap_err();
        assert!(e.to_string().contains("positive integer"), "{e}");
    }
}
