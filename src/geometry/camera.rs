//! The pinhole camera shared by the renderer, the data generator, the triangulator and the page.
//!
//! Axes follow OpenCV: camera x right, y down, z forward (into the scene). Pixel centres lie at
//! integer coordinates (see [`crate::heatmap`]). Poses are rigid `world_from_camera` transforms.

use nalgebra::{Isometry3, Matrix3, Point2, Point3, Unit, Vector3};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in pixels: focal lengths and principal point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (pixel-centre convention).
    pub cx: f64,
    /// Principal point y, pixels (pixel-centre convention).
    pub cy: f64,
}

impl Intrinsics {
    /// The matrix `K`.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }
}

/// A calibrated pinhole camera: intrinsics, image size and pose.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// Focal lengths and principal point.
    pub intrinsics: Intrinsics,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Pose: maps camera coordinates to world coordinates.
    pub world_from_camera: Isometry3<f64>,
}

/// A world point seen by a camera: its pixel position and its depth along the optical axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Pixel position (pixel-centre convention).
    pub pixel: Point2<f64>,
    /// Camera-frame z of the point; negative when the point is behind the camera.
    pub depth: f64,
}

impl Projection {
    /// Whether the point lies behind the camera (on the far side of its image plane).
    pub fn is_behind(&self) -> bool {
        self.depth <= 0.0
    }
}

/// A half-line from a camera centre through a pixel, in world coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    /// Camera centre `a_i`.
    pub origin: Point3<f64>,
    /// Unit direction `d̂_i`.
    pub direction: Unit<Vector3<f64>>,
}

/// Why a camera is not usable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// Focal lengths must be positive and finite, the principal point finite.
    #[error(
        "invalid intrinsics fx={fx}, fy={fy}, cx={cx}, cy={cy}: focal lengths must be positive and finite"
    )]
    BadIntrinsics {
        /// Focal length x.
        fx: f64,
        /// Focal length y.
        fy: f64,
        /// Principal point x.
        cx: f64,
        /// Principal point y.
        cy: f64,
    },
    /// The image must have pixels.
    #[error("invalid image size {width}×{height}")]
    BadSize {
        /// Image width.
        width: u32,
        /// Image height.
        height: u32,
    },
    /// The pose contains NaN or infinity.
    #[error("camera pose is not finite")]
    BadPose,
    /// `look_at` got an eye on its target, or an `up` along the viewing direction.
    #[error("look-at is undefined: eye equals target or up is parallel to the view direction")]
    DegenerateLookAt,
}

impl Camera {
    /// A checked camera: positive finite focal lengths, a non-empty image, a finite pose.
    pub fn new(
        intrinsics: Intrinsics,
        width: u32,
        height: u32,
        world_from_camera: Isometry3<f64>,
    ) -> Result<Self, CameraError> {
        let Intrinsics { fx, fy, cx, cy } = intrinsics;
        let usable = fx > 0.0 && fy > 0.0 && [fx, fy, cx, cy].iter().all(|v| v.is_finite());
        if !usable {
            return Err(CameraError::BadIntrinsics { fx, fy, cx, cy });
        }
        if width == 0 || height == 0 {
            return Err(CameraError::BadSize { width, height });
        }
        let pose_finite = world_from_camera
            .translation
            .vector
            .iter()
            .all(|v| v.is_finite())
            && world_from_camera
                .rotation
                .coords
                .iter()
                .all(|v| v.is_finite());
        if !pose_finite {
            return Err(CameraError::BadPose);
        }
        Ok(Self {
            intrinsics,
            width,
            height,
            world_from_camera,
        })
    }

    /// A camera at `eye` looking at `target`, with `up` roughly the image's upward direction.
    pub fn look_at(
        intrinsics: Intrinsics,
        width: u32,
        height: u32,
        eye: Point3<f64>,
        target: Point3<f64>,
        up: Vector3<f64>,
    ) -> Result<Self, CameraError> {
        let z = (target - eye)
            .try_normalize(1e-12)
            .ok_or(CameraError::DegenerateLookAt)?;
        // Image y points down, so the camera's y axis is the opposite of `up`, made orthogonal to z.
        let x = (-up)
            .cross(&z)
            .try_normalize(1e-12)
            .ok_or(CameraError::DegenerateLookAt)?;
        let y = z.cross(&x);
        let rotation =
            nalgebra::Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        let pose = Isometry3::from_parts(
            eye.coords.into(),
            nalgebra::UnitQuaternion::from_rotation_matrix(&rotation),
        );
        Self::new(intrinsics, width, height, pose)
    }

    /// The camera centre in world coordinates.
    pub fn center(&self) -> Point3<f64> {
        self.world_from_camera.translation.vector.into()
    }

    /// Projects a world point to pixels: `K · (world_from_camera⁻¹ · x)`, dehomogenised.
    /// `None` only when the point lies on the camera's principal plane (depth exactly 0), where
    /// the projection is undefined; points behind the camera project with
    /// [`Projection::is_behind`] set.
    pub fn project(&self, world: &Point3<f64>) -> Option<Projection> {
        let p = self.world_from_camera.inverse_transform_point(world);
        if p.z.abs() < 1e-12 || !p.z.is_finite() {
            return None;
        }
        let Intrinsics { fx, fy, cx, cy } = self.intrinsics;
        Some(Projection {
            pixel: Point2::new(fx * p.x / p.z + cx, fy * p.y / p.z + cy),
            depth: p.z,
        })
    }

    /// The world ray through a pixel, Eq. 4: `d = ʷT_i K⁻¹ [x, y, 1]ᵀ`, normalised.
    pub fn ray(&self, pixel: &Point2<f64>) -> Ray {
        let Intrinsics { fx, fy, cx, cy } = self.intrinsics;
        let local = Vector3::new((pixel.x - cx) / fx, (pixel.y - cy) / fy, 1.0);
        Ray {
            origin: self.center(),
            direction: Unit::new_normalize(self.world_from_camera.rotation * local),
        }
    }

    /// Whether a pixel position lies on the image (within half a pixel of the outer pixel centres).
    pub fn contains(&self, pixel: &Point2<f64>) -> bool {
        pixel.x >= -0.5
            && pixel.y >= -0.5
            && pixel.x <= f64::from(self.width) - 0.5
            && pixel.y <= f64::from(self.height) - 0.5
    }

    /// The same camera after its image is resized to `width × height` (each axis scaled on its
    /// own). With pixel centres at integers, `x' = (x + ½)·s − ½`.
    pub fn resized(&self, width: u32, height: u32) -> Result<Self, CameraError> {
        if width == 0 || height == 0 {
            return Err(CameraError::BadSize { width, height });
        }
        let sx = f64::from(width) / f64::from(self.width);
        let sy = f64::from(height) / f64::from(self.height);
        let Intrinsics { fx, fy, cx, cy } = self.intrinsics;
        let intrinsics = Intrinsics {
            fx: fx * sx,
            fy: fy * sy,
            cx: (cx + 0.5) * sx - 0.5,
            cy: (cy + 0.5) * sy - 0.5,
        };
        Self::new(intrinsics, width, height, self.world_from_camera)
    }

    /// The same camera after its image is cropped to the `width × height` window whose top-left
    /// pixel is `(x0, y0)` of the original. Offsets may be negative or the window larger than the
    /// image: that is padding (letterboxing).
    pub fn cropped(&self, x0: i64, y0: i64, width: u32, height: u32) -> Result<Self, CameraError> {
        let mut intrinsics = self.intrinsics;
        intrinsics.cx -= x0 as f64;
        intrinsics.cy -= y0 as f64;
        Self::new(intrinsics, width, height, self.world_from_camera)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use proptest::prelude::*;

    fn intrinsics() -> Intrinsics {
        Intrinsics {
            fx: 500.0,
            fy: 400.0,
            cx: 320.0,
            cy: 240.0,
        }
    }

    fn at_origin() -> Camera {
        Camera::new(intrinsics(), 640, 480, Isometry3::identity()).unwrap()
    }

    #[test]
    fn projects_hand_computed_points() {
        let cam = at_origin();
        // On the optical axis: the principal point.
        let p = cam.project(&Point3::new(0.0, 0.0, 5.0)).unwrap();
        assert_eq!(p.pixel, Point2::new(320.0, 240.0));
        assert_eq!(p.depth, 5.0);
        // (1, −0.5, 2): x = 500·0.5 + 320 = 570, y = 400·(−0.25) + 240 = 140.
        let p = cam.project(&Point3::new(1.0, -0.5, 2.0)).unwrap();
        assert!((p.pixel - Point2::new(570.0, 140.0)).norm() < 1e-12);
        assert!(!p.is_behind());
        assert!(
            cam.project(&Point3::new(0.0, 0.0, -1.0))
                .unwrap()
                .is_behind()
        );
        assert!(cam.project(&Point3::new(1.0, 1.0, 0.0)).is_none());
    }

    #[test]
    fn pose_moves_the_camera() {
        // Camera 1 m to the right of the origin (world x = 1), looking down +z: the world origin
        // 5 m ahead appears left of centre, at x = 320 − 500/5 = 220.
        let pose =
            Isometry3::from_parts(Translation3::new(1.0, 0.0, 0.0), UnitQuaternion::identity());
        let cam = Camera::new(intrinsics(), 640, 480, pose).unwrap();
        let p = cam.project(&Point3::new(0.0, 0.0, 5.0)).unwrap();
        assert!((p.pixel - Point2::new(220.0, 240.0)).norm() < 1e-12);
        assert_eq!(cam.center(), Point3::new(1.0, 0.0, 0.0));
    }

    #[test]
    fn look_at_points_the_optical_axis_at_the_target() {
        let cam = Camera::look_at(
            intrinsics(),
            640,
            480,
            Point3::new(2.0, -1.0, 3.0),
            Point3::new(0.1, 0.2, 0.3),
            Vector3::new(0.0, -1.0, 0.0),
        )
        .unwrap();
        let p = cam.project(&Point3::new(0.1, 0.2, 0.3)).unwrap();
        assert!((p.pixel - Point2::new(320.0, 240.0)).norm() < 1e-9);
        // A point "up" (world −y here) appears above the centre (smaller row).
        let above = cam.project(&Point3::new(0.1, 0.1, 0.3)).unwrap();
        assert!(above.pixel.y < 240.0);
        assert_eq!(
            Camera::look_at(
                intrinsics(),
                1,
                1,
                Point3::origin(),
                Point3::origin(),
                Vector3::y()
            ),
            Err(CameraError::DegenerateLookAt)
        );
    }

    #[test]
    fn resize_and_crop_follow_the_pixel_centre_convention() {
        let cam = at_origin();
        // Halving 640×480 → 320×240: fx 250, cx = (320.5)/2 − 0.5 = 159.75.
        let half = cam.resized(320, 240).unwrap();
        assert_eq!(half.intrinsics.fx, 250.0);
        assert_eq!(half.intrinsics.fy, 200.0);
        assert_eq!(half.intrinsics.cx, 159.75);
        assert_eq!(half.intrinsics.cy, 119.75);
        let crop = cam.cropped(100, -20, 200, 200).unwrap();
        assert_eq!(crop.intrinsics.cx, 220.0);
        assert_eq!(crop.intrinsics.cy, 260.0);
        // The image's corner (−0.5, −0.5) maps to the resized image's corner.
        let x = Point3::new(-320.5 / 500.0, -240.5 / 400.0, 1.0);
        let p = half.project(&x).unwrap().pixel;
        assert!((p - Point2::new(-0.5, -0.5)).norm() < 1e-12);
    }

    #[test]
    fn rejects_bad_cameras() {
        let mut k = intrinsics();
        k.fx = 0.0;
        assert!(matches!(
            Camera::new(k, 640, 480, Isometry3::identity()),
            Err(CameraError::BadIntrinsics { .. })
        ));
        k.fx = f64::NAN;
        assert!(Camera::new(k, 640, 480, Isometry3::identity()).is_err());
        assert_eq!(
            Camera::new(intrinsics(), 0, 480, Isometry3::identity()),
            Err(CameraError::BadSize {
                width: 0,
                height: 480
            })
        );
        assert_eq!(
            at_origin().resized(0, 3),
            Err(CameraError::BadSize {
                width: 0,
                height: 3
            })
        );
    }

    fn arb_camera() -> impl Strategy<Value = Camera> {
        (
            (-3.0f64..3.0, -3.0f64..3.0, -3.0f64..3.0),
            (-3.2f64..3.2, -3.2f64..3.2, -3.2f64..3.2),
            (
                200.0f64..900.0,
                200.0f64..900.0,
                100.0f64..500.0,
                100.0f64..400.0,
            ),
        )
            .prop_map(|(t, r, (fx, fy, cx, cy))| {
                let pose = Isometry3::new(Vector3::new(t.0, t.1, t.2), Vector3::new(r.0, r.1, r.2));
                Camera::new(Intrinsics { fx, fy, cx, cy }, 640, 480, pose).unwrap()
            })
    }

    proptest! {
        /// A pixel's ray passes through every point that projects to that pixel.
        #[test]
        fn ray_and_projection_are_inverse(cam in arb_camera(), px in 0.0f64..640.0, py in 0.0f64..480.0, depth in 0.1f64..20.0) {
            let ray = cam.ray(&Point2::new(px, py));
            let local_z = (cam.world_from_camera.rotation.inverse() * ray.direction.into_inner()).z;
            let world = ray.origin + ray.direction.into_inner() * (depth / local_z);
            let p = cam.project(&world).unwrap();
            prop_assert!((p.pixel - Point2::new(px, py)).norm() < 1e-6);
            prop_assert!((p.depth - depth).abs() < 1e-9 * (1.0 + depth));
        }

        /// Resizing the image resizes the projection of every point by the same map.
        #[test]
        fn resize_maps_projections(cam in arb_camera(), w in 16u32..1000, h in 16u32..1000, x in -1.0f64..1.0, y in -1.0f64..1.0) {
            let world = cam.world_from_camera * Point3::new(x, y, 3.0);
            let small = cam.resized(w, h).unwrap();
            let p = cam.project(&world).unwrap().pixel;
            let q = small.project(&world).unwrap().pixel;
            let sx = f64::from(w) / 640.0;
            let sy = f64::from(h) / 480.0;
            prop_assert!((q.x - ((p.x + 0.5) * sx - 0.5)).abs() < 1e-9);
            prop_assert!((q.y - ((p.y + 0.5) * sy - 0.5)).abs() < 1e-9);
        }
    }
}
