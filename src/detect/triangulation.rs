//! The last step of the pipeline: detections (or plain observations) in calibrated cameras to
//! one 3D point, with the paper's robust subset selection, reported per view in the order the
//! views were given — views without a detection included, as `None`.

use nalgebra::Point2;
use serde::{Deserialize, Serialize};

use crate::calibration::Calibration;
use crate::geometry::{
    Camera, HeatmapView, RobustPoint, TriangulationConfig, TriangulationError,
    triangulate_heatmaps, triangulate_points,
};
use crate::heatmap::Heatmap;

/// One camera's detection, for [`triangulate_detections`].
#[derive(Debug, Clone, Copy)]
pub struct CameraDetection<'a> {
    /// The calibrated camera of the image (its size must be the image's).
    pub camera: &'a Camera,
    /// The decoder's logits stretched over the whole image ([`super::Detection::heatmap`]).
    pub heatmap: &'a Heatmap,
    /// The detection in the image's pixels ([`super::Detection::point`]).
    pub point: Point2<f64>,
    /// How much its vote counts ([`vote`]).
    pub weight: f64,
}

/// How much less a point the detector says is hidden counts in the vote: at a hidden
/// probability of 1 its view counts half. A hidden point is still located (the paper detects
/// occluded points on purpose), but from less evidence than one in sight.
pub const HIDDEN_DISCOUNT: f64 = 0.5;

/// How much a view's detection counts in the triangulation's vote, given whether it was found
/// and how likely it is hidden ([`super::Detection::found`], [`super::Detection::hidden`]):
/// `None` for a point not found there, which has no vote; else fully, less
/// [`HIDDEN_DISCOUNT`] times the hidden probability (`None`, weights without a presence head,
/// counts fully).
pub fn vote(found: Option<bool>, hidden: Option<f64>) -> Option<f64> {
    (found != Some(false)).then(|| 1.0 - HIDDEN_DISCOUNT * hidden.unwrap_or(0.0).clamp(0.0, 1.0))
}

/// A triangulated keypoint, per view in the order given. `Id` is how views are named in
/// [`Triangulation::cameras_used`]: their index (the browser API), or a camera name (the
/// command line, [`Triangulation::named`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Triangulation<Id = usize> {
    /// World coordinates.
    pub point: [f64; 3],
    /// The views whose rays made the point.
    pub cameras_used: Vec<Id>,
    /// The paper's detection score S of the chosen subset (0 to the number of views) for
    /// detections; the number of inlier views for observations.
    pub score: f64,
    /// Per view: where the point reprojects, pixels of the view's image; `None` for a view
    /// without a detection or one that sees the point from behind.
    pub reprojected: Vec<Option<[f64; 2]>>,
    /// Per view: pixel distance between the reprojection and the view's detection.
    pub reprojection_px: Vec<Option<f64>>,
}

impl Triangulation {
    /// The same result with the views in `cameras_used` named by `name(index)`.
    pub fn named(self, name: impl Fn(usize) -> String) -> Triangulation<String> {
        Triangulation {
            point: self.point,
            cameras_used: self.cameras_used.into_iter().map(name).collect(),
            score: self.score,
            reprojected: self.reprojected,
            reprojection_px: self.reprojection_px,
        }
    }
}

/// The paper's robust triangulation of detections made on full-size images, over the views that
/// have one (`None` for a view without a detection or a camera). Each heatmap is matched with its
/// camera resized to the heatmap's size, every subset of two or more cameras proposes a point and
/// all vote ([`triangulate_heatmaps`]); reprojections are reported in each image's own pixels.
/// Error indices refer to `views`.
pub fn triangulate_detections(
    views: &[Option<CameraDetection<'_>>],
    config: &TriangulationConfig,
) -> Result<Triangulation, TriangulationError> {
    let present: Vec<(usize, &CameraDetection<'_>)> = views
        .iter()
        .enumerate()
        .filter_map(|(i, v)| v.as_ref().map(|v| (i, v)))
        .collect();
    // A heatmap is never empty, so resizing fails only for a camera that is not finite.
    let resized: Vec<Camera> = present
        .iter()
        .map(|(index, v)| {
            v.camera
                .resized(v.heatmap.width() as u32, v.heatmap.height() as u32)
                .map_err(|_| TriangulationError::NonFinite { index: *index })
        })
        .collect::<Result<_, _>>()?;
    let heatmap_views: Vec<HeatmapView<'_>> = present
        .iter()
        .zip(&resized)
        .map(|((_, v), camera)| HeatmapView {
            camera,
            heatmap: v.heatmap,
            weight: v.weight,
        })
        .collect();
    let robust =
        triangulate_heatmaps(&heatmap_views, config).map_err(|e| reindexed(e, |k| present[k].0))?;
    let observed: Vec<(usize, &Camera, Point2<f64>)> = present
        .iter()
        .map(|(i, v)| (*i, v.camera, v.point))
        .collect();
    Ok(per_view(views.len(), &observed, &robust))
}

/// The robust triangulation of plain 2D observations (pixels of each camera's full image): every
/// subset proposes a point, the one with the most views agreeing within
/// `config.inlier_threshold_px` wins ([`triangulate_points`]).
pub fn triangulate_observations(
    observations: &[(&Camera, Point2<f64>)],
    config: &TriangulationConfig,
) -> Result<Triangulation, TriangulationError> {
    let robust = triangulate_points(observations, config)?;
    let observed: Vec<(usize, &Camera, Point2<f64>)> = observations
        .iter()
        .enumerate()
        .map(|(i, (camera, point))| (i, *camera, *point))
        .collect();
    Ok(per_view(observations.len(), &observed, &robust))
}

/// The observations of a `tack triangulate` points file,
/// `{"observations":[{"camera":"cam0","x":…,"y":…}]}`, in pixels of each camera's full image.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PointsFile {
    observations: Vec<Observation>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Observation {
    camera: String,
    x: f64,
    y: f64,
}

/// Why a points file cannot be used with a calibration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PointsError {
    /// Not JSON of the points file's shape.
    #[error("not a points file: {0}")]
    Malformed(String),
    /// An observation names a camera the calibration lacks.
    #[error("observations[{index}]: no camera named {name:?} in the calibration (it has {known})")]
    UnknownCamera {
        /// Which observation.
        index: usize,
        /// The name it gives.
        name: String,
        /// The calibration's camera names, comma-separated.
        known: String,
    },
    /// Two observations in one camera.
    #[error("observations[{index}]: camera {name:?} is observed twice")]
    Twice {
        /// The second observation.
        index: usize,
        /// Its camera.
        name: String,
    },
    /// An observation outside its camera's image.
    #[error("observations[{index}]: ({x}, {y}) lies outside {name:?}'s {width}×{height} image")]
    Outside {
        /// Which observation.
        index: usize,
        /// Its camera.
        name: String,
        /// The pixel given.
        x: f64,
        /// The pixel given.
        y: f64,
        /// The camera's image width.
        width: u32,
        /// The camera's image height.
        height: u32,
    },
}

/// Reads a points file against `calibration`: each observation's camera (its index among the
/// calibration's cameras) and pixel, in the file's order; a camera at most once, every pixel
/// inside its image.
pub fn read_points(
    text: &str,
    calibration: &Calibration,
) -> Result<Vec<(usize, Point2<f64>)>, PointsError> {
    let file: PointsFile =
        serde_json::from_str(text).map_err(|e| PointsError::Malformed(e.to_string()))?;
    let mut observed: Vec<(usize, Point2<f64>)> = Vec::new();
    for (index, o) in file.observations.into_iter().enumerate() {
        let Some(camera) = calibration.cameras.iter().position(|c| c.name == o.camera) else {
            let names: Vec<&str> = calibration
                .cameras
                .iter()
                .map(|c| c.name.as_str())
                .collect();
            return Err(PointsError::UnknownCamera {
                index,
                name: o.camera,
                known: names.join(", "),
            });
        };
        if observed.iter().any(|(c, _)| *c == camera) {
            return Err(PointsError::Twice {
                index,
                name: o.camera,
            });
        }
        let pixel = Point2::new(o.x, o.y);
        let c = &calibration.cameras[camera].camera;
        if !c.contains(&pixel) {
            return Err(PointsError::Outside {
                index,
                name: o.camera,
                x: o.x,
                y: o.y,
                width: c.width,
                height: c.height,
            });
        }
        observed.push((camera, pixel));
    }
    Ok(observed)
}

/// A result over the `observed` views (index among all `views`, camera, detection) spread back
/// over all views: reprojections in each image's pixels, `None` where a view had no detection.
fn per_view(
    views: usize,
    observed: &[(usize, &Camera, Point2<f64>)],
    robust: &RobustPoint,
) -> Triangulation {
    let mut reprojected = vec![None; views];
    let mut reprojection_px = vec![None; views];
    for (index, camera, point) in observed {
        let pixel = camera
            .project(&robust.point)
            .filter(|p| !p.is_behind())
            .map(|p| p.pixel);
        reprojected[*index] = pixel.map(|p| [p.x, p.y]);
        reprojection_px[*index] = pixel.map(|p| (p - point).norm());
    }
    Triangulation {
        point: [robust.point.x, robust.point.y, robust.point.z],
        cameras_used: robust.cameras_used.iter().map(|&k| observed[k].0).collect(),
        score: robust.score,
        reprojected,
        reprojection_px,
    }
}

/// An error about the `k`-th present view, renumbered to its index among all views.
fn reindexed(e: TriangulationError, index: impl Fn(usize) -> usize) -> TriangulationError {
    match e {
        TriangulationError::NonFinite { index: k } => {
            TriangulationError::NonFinite { index: index(k) }
        }
        TriangulationError::BehindCamera { index: k } => {
            TriangulationError::BehindCamera { index: index(k) }
        }
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Intrinsics;
    use nalgebra::{Point3, Vector3};

    /// Gaussian logits (σ in heatmap pixels) at the point where `camera` sees `world`, on a
    /// `w × h` heatmap covering the camera's whole image.
    fn heatmap_at(camera: &Camera, world: &Point3<f64>, w: usize, h: usize) -> Heatmap {
        let small = camera.resized(w as u32, h as u32).unwrap();
        let p = small.project(world).unwrap().pixel;
        let logits = (0..w * h)
            .map(|k| {
                let (dx, dy) = ((k % w) as f64 - p.x, (k / w) as f64 - p.y);
                (-(dx * dx + dy * dy) / (2.0 * 1.5f64.powi(2))) as f32
            })
            .collect();
        Heatmap::new(w, h, logits).unwrap()
    }

    fn rig() -> Vec<Camera> {
        let k = Intrinsics {
            fx: 500.0,
            fy: 500.0,
            cx: 319.5,
            cy: 239.5,
        };
        [
            (1.0, 0.0, 0.2),
            (0.0, 1.0, 0.3),
            (-1.0, 0.1, 0.2),
            (0.1, -1.0, 0.5),
        ]
        .iter()
        .map(|&(x, y, z)| {
            Camera::look_at(
                k,
                640,
                480,
                Point3::new(x, y, z),
                Point3::origin(),
                Vector3::z(),
            )
            .unwrap()
        })
        .collect()
    }

    /// The soft-argmax of an 80×60 heatmap over a 640×480 image, in image pixels:
    /// x = (x' + ½)/s − ½.
    fn image_point(heatmap: &Heatmap) -> Point2<f64> {
        let (x, y) = heatmap.soft_argmax();
        Point2::new((x + 0.5) * 8.0 - 0.5, (y + 0.5) * 8.0 - 0.5)
    }

    /// Camera `i`'s detection from its heatmap, its vote counting `weight`.
    fn detection_of<'a>(
        cameras: &'a [Camera],
        heatmaps: &'a [Heatmap],
        i: usize,
        weight: f64,
    ) -> Option<CameraDetection<'a>> {
        Some(CameraDetection {
            camera: &cameras[i],
            heatmap: &heatmaps[i],
            point: image_point(&heatmaps[i]),
            weight,
        })
    }

    #[test]
    fn votes_out_a_wrong_camera_and_reports_in_image_pixels() {
        let truth = Point3::new(0.05, -0.02, 0.1);
        let cameras = rig();
        let mut heatmaps = heatmaps_of(&cameras, &truth);
        // Camera 2 detects something else, 0.3 m away.
        heatmaps[2] = heatmap_at(&cameras[2], &Point3::new(0.3, 0.2, 0.0), 80, 60);
        let views: Vec<Option<CameraDetection<'_>>> = (0..4)
            .map(|i| detection_of(&cameras, &heatmaps, i, 1.0))
            .collect();
        let t = triangulate_detections(&views, &TriangulationConfig::default()).unwrap();
        assert_eq!(t.cameras_used, vec![0, 1, 3]);
        let point = Point3::from(t.point);
        assert!((point - truth).norm() < 2e-3, "{point:?}");
        for i in [0, 1, 3] {
            let e = t.reprojection_px[i].unwrap();
            assert!(e < 2.0, "camera {i}: {e} px");
            let want = cameras[i].project(&truth).unwrap().pixel;
            let got = t.reprojected[i].unwrap();
            assert!((Point2::new(got[0], got[1]) - want).norm() < 2.0);
        }
        assert!(t.reprojection_px[2].unwrap() > 50.0);
    }

    /// Each camera's 80×60 heatmap of `truth`.
    fn heatmaps_of(cameras: &[Camera], truth: &Point3<f64>) -> Vec<Heatmap> {
        cameras
            .iter()
            .map(|c| heatmap_at(c, truth, 80, 60))
            .collect()
    }

    #[test]
    fn a_hidden_point_counts_less_in_the_vote() {
        assert_eq!(
            [None, Some(0.0), Some(0.5), Some(1.0), Some(2.0)].map(|h| vote(Some(true), h)),
            [1.0, 1.0, 0.75, 0.5, 0.5].map(Some)
        );
        assert_eq!(vote(None, Some(0.5)), Some(0.75));
        assert_eq!(vote(Some(false), None), None);
        // Four cameras that agree: S is the sum of the four weights, each view's peak-relative
        // heatmap being 1 at the point (within the heatmaps' sampling).
        let truth = Point3::new(0.02, 0.01, 0.08);
        let cameras = rig();
        let heatmaps = heatmaps_of(&cameras, &truth);
        let score = |weights: [f64; 4]| {
            let views: Vec<Option<CameraDetection<'_>>> = (0..4)
                .map(|i| detection_of(&cameras, &heatmaps, i, weights[i]))
                .collect();
            triangulate_detections(&views, &TriangulationConfig::default())
                .unwrap()
                .score
        };
        // Each view's vote is its heatmap's peak-relative value at the point's reprojection,
        // a little under 1 where the heatmap's grid misses the point's exact pixel.
        let (full, discounted) = (score([1.0; 4]), score([1.0, 1.0, 1.0, 0.5]));
        assert!(full > 3.6 && full <= 4.0, "{full}");
        let lost = full - discounted;
        assert!(lost > 0.45 && lost <= 0.5, "{full} vs {discounted}");
    }

    #[test]
    fn views_without_a_detection_keep_their_place() {
        let truth = Point3::new(0.0, 0.03, 0.05);
        let cameras = rig();
        let heatmaps = heatmaps_of(&cameras, &truth);
        let view = |i: usize| detection_of(&cameras, &heatmaps, i, 1.0);
        let t = triangulate_detections(
            &[None, view(1), None, view(3)],
            &TriangulationConfig::default(),
        )
        .unwrap();
        assert_eq!(t.cameras_used, vec![1, 3]);
        assert_eq!(t.reprojected.len(), 4);
        assert!(t.reprojected[0].is_none() && t.reprojection_px[2].is_none());
        assert!(t.reprojection_px[1].unwrap() < 2.0 && t.reprojection_px[3].unwrap() < 2.0);
        let named = t.named(|i| format!("cam{i}"));
        assert_eq!(named.cameras_used, ["cam1", "cam3"]);
        let json = serde_json::to_value(&named).unwrap();
        assert_eq!(json["camerasUsed"][1], "cam3");
        assert!(json["reprojectionPx"][0].is_null());

        let err =
            triangulate_detections(&[None, view(1)], &TriangulationConfig::default()).unwrap_err();
        assert!(
            matches!(err, TriangulationError::TooFewRays { .. }),
            "{err}"
        );
    }

    #[test]
    fn observations_triangulate_like_detections() {
        let truth = Point3::new(0.02, 0.01, 0.04);
        let cameras = rig();
        let observations: Vec<(&Camera, Point2<f64>)> = cameras
            .iter()
            .map(|c| (c, c.project(&truth).unwrap().pixel))
            .collect();
        let t = triangulate_observations(&observations, &TriangulationConfig::default()).unwrap();
        assert!((Point3::from(t.point) - truth).norm() < 1e-9);
        assert_eq!(t.cameras_used, vec![0, 1, 2, 3]);
        assert_eq!(t.score, 4.0);
        assert!(t.reprojection_px.iter().all(|e| e.unwrap() < 1e-6));
    }
}
