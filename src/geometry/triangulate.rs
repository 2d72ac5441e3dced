//! 3D points from 2D detections (paper appendix "Determining 3D Points").
//!
//! [`intersect_rays`] is the least-squares intersection of Eq. 3. [`triangulate_heatmaps`] is the
//! paper's robust selection: every subset of two or more cameras proposes a point, all cameras
//! vote with their heatmaps, the best-scoring subset wins. [`triangulate_points`] does the same
//! search when only 2D points are known, voting by reprojection error (as aniposelib's
//! `triangulate_ransac`).

use nalgebra::{Matrix3, Point2, Point3, Vector3};

use super::camera::{Camera, Ray};
use crate::heatmap::Heatmap;

/// The most cameras a subset search accepts: it visits `2ᴺ − N − 1` subsets.
pub const MAX_CAMERAS: usize = 16;

/// Scores closer than this count as equal, and the subset with more cameras wins: a score
/// difference of a thousandth of one camera's peak is numerical noise, while more rays average
/// out more detection error.
pub const SCORE_TIE: f64 = 1e-3;

/// Thresholds of the triangulation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriangulationConfig {
    /// Rays closer to parallel than this (degrees) do not define a point. Default 1°, below
    /// COLMAP's 1.5° minimum triangulation angle, since TACK rigs are few, wide-baseline cameras.
    pub min_ray_angle_deg: f64,
    /// Reprojection error (pixels) under which a camera counts as an inlier in
    /// [`triangulate_points`]. Default 10 px, a few times the detector's error at 640×480.
    pub inlier_threshold_px: f64,
}

impl Default for TriangulationConfig {
    fn default() -> Self {
        Self {
            min_ray_angle_deg: 1.0,
            inlier_threshold_px: 10.0,
        }
    }
}

/// Why no point could be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TriangulationError {
    /// At least two rays are needed.
    #[error("need at least 2 rays to triangulate, got {count}")]
    TooFewRays {
        /// Rays given.
        count: usize,
    },
    /// The subset search is exponential in the number of cameras.
    #[error("at most {max} cameras can be searched for the best subset, got {count}")]
    TooManyCameras {
        /// Cameras given.
        count: usize,
        /// [`MAX_CAMERAS`].
        max: usize,
    },
    /// A ray or detection contains NaN or infinity.
    #[error("input {index} is not finite")]
    NonFinite {
        /// Index of the offending ray or detection.
        index: usize,
    },
    /// The rays are (nearly) parallel: they meet at infinity or along a line.
    #[error(
        "rays are nearly parallel (parallax {angle_deg:.3}° < {min_deg}°): the point is not determined"
    )]
    NearParallel {
        /// The rays' parallax, as the angle between two rays with the same conditioning.
        angle_deg: f64,
        /// The configured minimum.
        min_deg: f64,
    },
    /// The least-squares point lies behind a camera, so the rays do not meet in front of it.
    #[error("the rays meet behind camera {index}")]
    BehindCamera {
        /// Index of the ray whose camera sees the point from behind.
        index: usize,
    },
    /// A heatmap's size differs from its camera's image.
    #[error(
        "heatmap {index} is {heatmap_width}×{heatmap_height} but its camera is {camera_width}×{camera_height}"
    )]
    HeatmapSize {
        /// View index.
        index: usize,
        /// Heatmap width.
        heatmap_width: usize,
        /// Heatmap height.
        heatmap_height: usize,
        /// Camera image width.
        camera_width: u32,
        /// Camera image height.
        camera_height: u32,
    },
    /// Every subset of cameras was degenerate.
    #[error("no subset of the {count} cameras gives a point in front of its cameras")]
    NoValidSubset {
        /// Cameras given.
        count: usize,
    },
}

/// Least-squares intersection of rays, Eq. 3:
/// `x = (Σ I − d̂ᵢd̂ᵢᵀ)⁻¹ Σ (I − d̂ᵢd̂ᵢᵀ) aᵢ`, the point nearest all rays in the sum of squared
/// distances.
///
/// Degenerate input is an error, never NaN: fewer than two rays, non-finite values, parallax
/// below `config.min_ray_angle_deg`, or a solution behind one of the cameras.
pub fn intersect_rays(
    rays: &[Ray],
    config: &TriangulationConfig,
) -> Result<Point3<f64>, TriangulationError> {
    if rays.len() < 2 {
        return Err(TriangulationError::TooFewRays { count: rays.len() });
    }
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for (index, ray) in rays.iter().enumerate() {
        let d = ray.direction.into_inner();
        if !d
            .iter()
            .chain(ray.origin.coords.iter())
            .all(|v| v.is_finite())
        {
            return Err(TriangulationError::NonFinite { index });
        }
        let projector = Matrix3::identity() - d * d.transpose();
        a += projector;
        b += projector * ray.origin.coords;
    }
    let angle_deg = parallax_deg(&a, rays.len());
    if !angle_deg.is_finite() || angle_deg < config.min_ray_angle_deg {
        return Err(TriangulationError::NearParallel {
            angle_deg,
            min_deg: config.min_ray_angle_deg,
        });
    }
    let x = a
        .cholesky()
        .map(|c| c.solve(&b))
        .ok_or(TriangulationError::NearParallel {
            angle_deg,
            min_deg: config.min_ray_angle_deg,
        })?;
    let point = Point3::from(x);
    if let Some(index) = rays
        .iter()
        .position(|r| (point - r.origin).dot(&r.direction) <= 0.0)
    {
        return Err(TriangulationError::BehindCamera { index });
    }
    Ok(point)
}

/// The parallax of rays whose normal matrix is `a = Σ I − d̂d̂ᵀ`, as an angle.
///
/// For two rays at angle θ the smallest eigenvalue of `a` is `1 − |cos θ|`; for `n` rays we
/// scale it by `2/n` so the threshold means the same thing whatever the number of rays.
fn parallax_deg(a: &Matrix3<f64>, n: usize) -> f64 {
    let lambda_min = a.symmetric_eigenvalues().min();
    let per_pair = (lambda_min * 2.0 / n as f64).clamp(0.0, 1.0);
    (1.0 - per_pair).acos().to_degrees()
}

/// One camera's view for [`triangulate_heatmaps`]: the camera of the heatmap's own pixel frame
/// (use [`Camera::resized`] for a model input smaller than the image) and the decoder's logits.
#[derive(Debug, Clone, Copy)]
pub struct HeatmapView<'a> {
    /// Camera whose image size equals the heatmap size.
    pub camera: &'a Camera,
    /// Decoder logits `p_i` for this view.
    pub heatmap: &'a Heatmap,
    /// How much this view's vote counts in the score S (1 in the paper; less for a point the
    /// detector says is hidden, [`crate::detect::triangulation::vote`]).
    pub weight: f64,
}

/// The outcome of a robust triangulation.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustPoint {
    /// The 3D point, world coordinates.
    pub point: Point3<f64>,
    /// Indices of the cameras whose rays made the point, ascending.
    pub cameras_used: Vec<usize>,
    /// [`triangulate_heatmaps`]: the detection score S (0 to the number of cameras);
    /// [`triangulate_points`]: the number of inlier cameras.
    pub score: f64,
    /// Per camera: pixel distance between the point's reprojection and that camera's 2D
    /// detection, `None` where the point lies behind the camera.
    pub reprojection_px: Vec<Option<f64>>,
}

/// The paper's robust selection. Each view's detection is the soft-argmax of its heatmap. For
/// every subset `C̄` of two or more cameras (11 for 4 cameras) the rays give `x̃_C̄` (Eq. 3); it is
/// reprojected into *all* cameras and scored `S = Σᵢ exp(pᵢ − max pᵢ)(K x̃_C̄)`, a camera
/// contributing 0 where the point falls outside its image or behind it. The best score wins;
/// within [`SCORE_TIE`], the larger subset.
pub fn triangulate_heatmaps(
    views: &[HeatmapView<'_>],
    config: &TriangulationConfig,
) -> Result<RobustPoint, TriangulationError> {
    for (index, v) in views.iter().enumerate() {
        if v.heatmap.width() != v.camera.width as usize
            || v.heatmap.height() != v.camera.height as usize
        {
            return Err(TriangulationError::HeatmapSize {
                index,
                heatmap_width: v.heatmap.width(),
                heatmap_height: v.heatmap.height(),
                camera_width: v.camera.width,
                camera_height: v.camera.height,
            });
        }
    }
    let cameras: Vec<&Camera> = views.iter().map(|v| v.camera).collect();
    let detections: Vec<Point2<f64>> = views
        .iter()
        .map(|v| {
            let (x, y) = v.heatmap.soft_argmax();
            Point2::new(x, y)
        })
        .collect();
    let score = |point: &Point3<f64>| -> f64 {
        views
            .iter()
            .map(|v| match v.camera.project(point) {
                Some(p) if !p.is_behind() => {
                    v.weight * v.heatmap.peak_relative_at(p.pixel.x, p.pixel.y)
                }
                _ => 0.0,
            })
            .sum()
    };
    let best = search_subsets(&cameras, &detections, config, |point, _| score(point))?;
    Ok(best)
}

/// Robust triangulation from 2D points alone. Every subset of two or more cameras proposes a
/// point; a camera is an inlier when the reprojection lies within
/// `config.inlier_threshold_px` of its detection. The proposal with the most inliers (then the
/// lowest inlier error) wins and is refined on all its inliers.
///
/// `observations` pairs each camera with a detection in that camera's pixel frame.
pub fn triangulate_points(
    observations: &[(&Camera, Point2<f64>)],
    config: &TriangulationConfig,
) -> Result<RobustPoint, TriangulationError> {
    let cameras: Vec<&Camera> = observations.iter().map(|(c, _)| *c).collect();
    let detections: Vec<Point2<f64>> = observations.iter().map(|(_, p)| *p).collect();
    let threshold = config.inlier_threshold_px;
    // Inlier count first; among equal counts, a smaller summed inlier error (scaled below one
    // inlier) is better.
    let consensus = |errors: &[Option<f64>]| -> f64 {
        let inliers: Vec<f64> = errors
            .iter()
            .flatten()
            .copied()
            .filter(|&e| e <= threshold)
            .collect();
        let mean = inliers.iter().sum::<f64>() / inliers.len().max(1) as f64;
        inliers.len() as f64 - 0.5 * (mean / threshold).min(1.0)
    };
    let hypothesis = search_subsets(&cameras, &detections, config, |_, errors| consensus(errors))?;
    let inliers = inlier_indices(&hypothesis.reprojection_px, threshold);
    let refined = if inliers.len() >= 2 && inliers != hypothesis.cameras_used {
        solve_subset(&cameras, &detections, &inliers, config).ok()
    } else {
        None
    };
    let mut best = match refined {
        Some(r) if inlier_indices(&r.reprojection_px, threshold).len() >= inliers.len() => r,
        _ => hypothesis,
    };
    best.score = inlier_indices(&best.reprojection_px, threshold).len() as f64;
    Ok(best)
}

fn inlier_indices(errors: &[Option<f64>], threshold: f64) -> Vec<usize> {
    errors
        .iter()
        .enumerate()
        .filter(|(_, e)| e.is_some_and(|e| e <= threshold))
        .map(|(i, _)| i)
        .collect()
}

/// Triangulates one subset and measures its reprojection error in every camera.
fn solve_subset(
    cameras: &[&Camera],
    detections: &[Point2<f64>],
    subset: &[usize],
    config: &TriangulationConfig,
) -> Result<RobustPoint, TriangulationError> {
    let rays: Vec<Ray> = subset
        .iter()
        .map(|&i| cameras[i].ray(&detections[i]))
        .collect();
    let point = intersect_rays(&rays, config).map_err(|e| match e {
        TriangulationError::BehindCamera { index } => TriangulationError::BehindCamera {
            index: subset[index],
        },
        other => other,
    })?;
    let reprojection_px = cameras
        .iter()
        .zip(detections)
        .map(|(cam, det)| match cam.project(&point) {
            Some(p) if !p.is_behind() => Some((p.pixel - det).norm()),
            _ => None,
        })
        .collect();
    Ok(RobustPoint {
        point,
        cameras_used: subset.to_vec(),
        score: 0.0,
        reprojection_px,
    })
}

/// Visits every subset of two or more cameras, scores each solvable one, and keeps the best;
/// on scores equal within [`SCORE_TIE`], the subset with more cameras.
fn search_subsets(
    cameras: &[&Camera],
    detections: &[Point2<f64>],
    config: &TriangulationConfig,
    score: impl Fn(&Point3<f64>, &[Option<f64>]) -> f64,
) -> Result<RobustPoint, TriangulationError> {
    let n = cameras.len();
    if n < 2 {
        return Err(TriangulationError::TooFewRays { count: n });
    }
    if n > MAX_CAMERAS {
        return Err(TriangulationError::TooManyCameras {
            count: n,
            max: MAX_CAMERAS,
        });
    }
    if let Some(index) = detections
        .iter()
        .position(|d| !(d.x.is_finite() && d.y.is_finite()))
    {
        return Err(TriangulationError::NonFinite { index });
    }
    let mut best: Option<RobustPoint> = None;
    for mask in 1u32..(1 << n) {
        if mask.count_ones() < 2 {
            continue;
        }
        let subset: Vec<usize> = (0..n).filter(|i| mask & (1 << i) != 0).collect();
        let Ok(mut candidate) = solve_subset(cameras, detections, &subset, config) else {
            continue;
        };
        candidate.score = score(&candidate.point, &candidate.reprojection_px);
        let better = match &best {
            None => true,
            Some(b) => {
                candidate.score > b.score + SCORE_TIE
                    || ((candidate.score - b.score).abs() <= SCORE_TIE
                        && candidate.cameras_used.len() > b.cameras_used.len())
            }
        };
        if better {
            best = Some(candidate);
        }
    }
    best.ok_or(TriangulationError::NoValidSubset { count: n })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::camera::Intrinsics;
    use crate::heatmap::gaussian_target;
    use nalgebra::Unit;
    use proptest::prelude::*;

    fn ray(origin: [f64; 3], dir: [f64; 3]) -> Ray {
        Ray {
            origin: Point3::from(origin),
            direction: Unit::new_normalize(Vector3::from(dir)),
        }
    }

    fn cfg() -> TriangulationConfig {
        TriangulationConfig::default()
    }

    #[test]
    fn two_crossing_rays_meet_at_their_crossing() {
        // Ray from (0,0,0) along +x and ray from (1,−1,0) along +y cross at (1,0,0).
        let p = intersect_rays(
            &[
                ray([0., 0., 0.], [1., 0., 0.]),
                ray([1., -1., 0.], [0., 1., 0.]),
            ],
            &cfg(),
        )
        .unwrap();
        assert!((p - Point3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn skew_rays_give_the_midpoint_of_their_common_perpendicular() {
        // Along +x at z = 0 and along +y through (2, −3, 1): closest points (2,0,0) and (2,0,1),
        // so the least-squares point is their midpoint (2, 0, 0.5).
        let p = intersect_rays(
            &[
                ray([0., 0., 0.], [1., 0., 0.]),
                ray([2., -3., 1.], [0., 1., 0.]),
            ],
            &cfg(),
        )
        .unwrap();
        assert!((p - Point3::new(2.0, 0.0, 0.5)).norm() < 1e-12);
    }

    #[test]
    fn degenerate_rays_are_named_errors() {
        let c = cfg();
        assert_eq!(
            intersect_rays(&[], &c),
            Err(TriangulationError::TooFewRays { count: 0 })
        );
        assert_eq!(
            intersect_rays(&[ray([0., 0., 0.], [1., 0., 0.])], &c),
            Err(TriangulationError::TooFewRays { count: 1 })
        );
        let parallel = intersect_rays(
            &[
                ray([0., 0., 0.], [0., 0., 1.]),
                ray([1., 0., 0.], [0., 0., 1.]),
            ],
            &c,
        );
        assert!(
            matches!(parallel, Err(TriangulationError::NearParallel { .. })),
            "{parallel:?}"
        );
        // 0.5° apart: still below the 1° default.
        let t = 0.5f64.to_radians();
        let narrow = intersect_rays(
            &[
                ray([0., 0., 0.], [0., 0., 1.]),
                ray([1., 0., 0.], [-t.sin(), 0., t.cos()]),
            ],
            &c,
        );
        match narrow {
            Err(TriangulationError::NearParallel { angle_deg, .. }) => {
                assert!((angle_deg - 0.5).abs() < 1e-6)
            }
            other => panic!("{other:?}"),
        }
        // Diverging rays: the nearest point is behind both origins.
        let behind = intersect_rays(
            &[
                ray([0., 0., 0.], [-1., 0., 1.]),
                ray([1., 0., 0.], [1., 0., 1.]),
            ],
            &c,
        );
        assert!(
            matches!(behind, Err(TriangulationError::BehindCamera { .. })),
            "{behind:?}"
        );
        let nan = intersect_rays(
            &[
                ray([f64::NAN, 0., 0.], [0., 0., 1.]),
                ray([1., 0., 0.], [0., 0., 1.]),
            ],
            &c,
        );
        assert_eq!(nan, Err(TriangulationError::NonFinite { index: 0 }));
    }

    #[test]
    fn parallax_of_two_rays_is_their_angle() {
        for deg in [1.0f64, 10.0, 45.0, 90.0] {
            let t = deg.to_radians();
            let d1 = Vector3::new(0.0, 0.0, 1.0);
            let d2 = Vector3::new(t.sin(), 0.0, t.cos());
            let a = 2.0 * Matrix3::identity() - d1 * d1.transpose() - d2 * d2.transpose();
            assert!((parallax_deg(&a, 2) - deg).abs() < 1e-6, "{deg}");
        }
    }

    /// Four cameras on a ring of radius 1 m at height 0.5 m, looking at the origin, 160×120.
    fn ring(n: usize) -> Vec<Camera> {
        let k = Intrinsics {
            fx: 150.0,
            fy: 150.0,
            cx: 79.5,
            cy: 59.5,
        };
        (0..n)
            .map(|i| {
                let a = i as f64 * std::f64::consts::TAU / n as f64;
                let eye = Point3::new(a.cos(), a.sin(), 0.5);
                Camera::look_at(k, 160, 120, eye, Point3::origin(), Vector3::z()).unwrap()
            })
            .collect()
    }

    fn gaussian_heatmap(cam: &Camera, at: Point2<f64>) -> Heatmap {
        let t = gaussian_target(
            cam.width as usize,
            cam.height as usize,
            at.x as f32,
            at.y as f32,
            2.0,
        );
        let logits = t.iter().map(|v| v.max(1e-30).ln().max(-60.0)).collect();
        Heatmap::new(cam.width as usize, cam.height as usize, logits).unwrap()
    }

    #[test]
    fn robust_selection_uses_all_cameras_when_they_agree() {
        let cams = ring(4);
        let truth = Point3::new(0.05, -0.03, 0.02);
        let maps: Vec<Heatmap> = cams
            .iter()
            .map(|c| gaussian_heatmap(c, c.project(&truth).unwrap().pixel))
            .collect();
        let views: Vec<HeatmapView> = cams
            .iter()
            .zip(&maps)
            .map(|(camera, heatmap)| HeatmapView {
                camera,
                heatmap,
                weight: 1.0,
            })
            .collect();
        let r = triangulate_heatmaps(&views, &cfg()).unwrap();
        assert!((r.point - truth).norm() < 1e-3, "{:?}", r.point);
        assert_eq!(r.cameras_used, vec![0, 1, 2, 3]);
        assert!(r.score > 3.9 && r.score <= 4.0);
        assert!(r.reprojection_px.iter().all(|e| e.unwrap() < 0.1));
    }

    #[test]
    fn robust_selection_rejects_a_wrong_camera_and_a_bad_heatmap_size() {
        let cams = ring(4);
        let truth = Point3::new(0.0, 0.02, 0.05);
        let mut maps: Vec<Heatmap> = cams
            .iter()
            .map(|c| gaussian_heatmap(c, c.project(&truth).unwrap().pixel))
            .collect();
        maps[2] = gaussian_heatmap(&cams[2], Point2::new(20.0, 100.0));
        let views: Vec<HeatmapView> = cams
            .iter()
            .zip(&maps)
            .map(|(camera, heatmap)| HeatmapView {
                camera,
                heatmap,
                weight: 1.0,
            })
            .collect();
        let r = triangulate_heatmaps(&views, &cfg()).unwrap();
        assert_eq!(r.cameras_used, vec![0, 1, 3]);
        assert!((r.point - truth).norm() < 1e-3);
        assert!(r.reprojection_px[2].unwrap() > 30.0);
        let small = Heatmap::new(80, 60, vec![0.0; 80 * 60]).unwrap();
        let bad = [
            HeatmapView {
                camera: &cams[0],
                heatmap: &small,
                weight: 1.0,
            },
            views[1],
        ];
        assert!(matches!(
            triangulate_heatmaps(&bad, &cfg()),
            Err(TriangulationError::HeatmapSize { index: 0, .. })
        ));
    }

    #[test]
    fn subset_count_matches_the_paper() {
        // 2ⁿ − n − 1 subsets of two or more: 11 for 4 cameras.
        let count = |n: u32| (1u32..(1 << n)).filter(|m| m.count_ones() >= 2).count();
        assert_eq!(count(4), 11);
        assert_eq!(count(8), 247);
    }

    #[test]
    fn point_search_rejects_too_many_or_too_few_cameras() {
        let cams = ring(17);
        let obs: Vec<(&Camera, Point2<f64>)> =
            cams.iter().map(|c| (c, Point2::new(80.0, 60.0))).collect();
        assert_eq!(
            triangulate_points(&obs, &cfg()),
            Err(TriangulationError::TooManyCameras {
                count: 17,
                max: MAX_CAMERAS
            })
        );
        assert_eq!(
            triangulate_points(&obs[..1], &cfg()),
            Err(TriangulationError::TooFewRays { count: 1 })
        );
        let nan = [(obs[0].0, Point2::new(f64::NAN, 1.0)), obs[1]];
        assert_eq!(
            triangulate_points(&nan, &cfg()),
            Err(TriangulationError::NonFinite { index: 0 })
        );
    }

    fn arb_rig() -> impl Strategy<Value = (Vec<Camera>, Point3<f64>)> {
        let cam = (
            0.0f64..std::f64::consts::TAU,
            -0.6f64..0.9,
            0.6f64..3.0,
            (-0.2f64..0.2, -0.2f64..0.2, -0.2f64..0.2),
        );
        (
            proptest::collection::vec(cam, 2..8),
            (-0.3f64..0.3, -0.3f64..0.3, -0.3f64..0.3),
        )
            .prop_filter_map("cameras need parallax", |(cams, p)| {
                let k = Intrinsics {
                    fx: 500.0,
                    fy: 500.0,
                    cx: 319.5,
                    cy: 239.5,
                };
                let truth = Point3::new(p.0, p.1, p.2);
                let cams: Vec<Camera> = cams
                    .into_iter()
                    .map(|(az, el, r, aim)| {
                        let eye = Point3::new(
                            r * el.cos() * az.cos(),
                            r * el.cos() * az.sin(),
                            r * el.sin(),
                        );
                        Camera::look_at(
                            k,
                            640,
                            480,
                            eye,
                            Point3::new(aim.0, aim.1, aim.2),
                            Vector3::z(),
                        )
                        .ok()
                    })
                    .collect::<Option<_>>()?;
                let rays: Vec<Ray> = cams
                    .iter()
                    .map(|c| c.ray(&c.project(&truth).unwrap().pixel))
                    .collect();
                let spread = rays
                    .iter()
                    .flat_map(|a| rays.iter().map(move |b| a.direction.angle(&b.direction)))
                    .fold(0.0, f64::max);
                let in_front = cams.iter().all(|c| !c.project(&truth).unwrap().is_behind());
                (spread.to_degrees() > 5.0 && in_front).then_some((cams, truth))
            })
    }

    proptest! {
        /// Exact detections from random cameras give back the point to 1e-6.
        #[test]
        fn rays_recover_a_random_point((cams, truth) in arb_rig()) {
            let rays: Vec<Ray> = cams.iter().map(|c| c.ray(&c.project(&truth).unwrap().pixel)).collect();
            let p = intersect_rays(&rays, &TriangulationConfig { min_ray_angle_deg: 0.1, ..cfg() }).unwrap();
            prop_assert!((p - truth).norm() < 1e-6, "{} vs {}", p, truth);
        }

        /// One wildly wrong camera out of four is voted out, by heatmaps and by 2D points alone.
        #[test]
        fn one_wrong_camera_out_of_four_is_ignored(
            truth in (-0.1f64..0.1, -0.1f64..0.1, -0.1f64..0.1),
            bad in 0usize..4,
            wrong in (5.0f64..155.0, 5.0f64..115.0),
        ) {
            let cams = ring(4);
            let truth = Point3::new(truth.0, truth.1, truth.2);
            let mut pixels: Vec<Point2<f64>> = cams.iter().map(|c| c.project(&truth).unwrap().pixel).collect();
            let wrong = Point2::new(wrong.0, wrong.1);
            prop_assume!((wrong - pixels[bad]).norm() > 25.0);
            pixels[bad] = wrong;
            let maps: Vec<Heatmap> = cams.iter().zip(&pixels).map(|(c, p)| gaussian_heatmap(c, *p)).collect();
            let views: Vec<HeatmapView> = cams.iter().zip(&maps).map(|(camera, heatmap)| HeatmapView {
                camera,
                heatmap,
                weight: 1.0,
            }).collect();
            let r = triangulate_heatmaps(&views, &cfg()).unwrap();
            let good: Vec<usize> = (0..4).filter(|&i| i != bad).collect();
            prop_assert_eq!(&r.cameras_used, &good);
            prop_assert!((r.point - truth).norm() < 2e-3, "{}", (r.point - truth).norm());

            let obs: Vec<(&Camera, Point2<f64>)> = cams.iter().zip(pixels).collect();
            let r = triangulate_points(&obs, &cfg()).unwrap();
            prop_assert_eq!(&r.cameras_used, &good);
            prop_assert!((r.point - truth).norm() < 1e-6);
            prop_assert_eq!(r.score, 3.0);
        }
    }
}
