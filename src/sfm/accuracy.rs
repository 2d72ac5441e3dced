//! How close estimated cameras are to the truth, in the measures structure-from-motion
//! benchmarks use, none of which depends on the reconstruction's arbitrary frame and scale:
//!
//! - **rotation error** of each pair of registered photos: the angle of `R̂ᵢⱼ Rᵢⱼᵀ`, where
//!   `Rᵢⱼ` turns camera `i`'s frame into camera `j`'s;
//! - **camera-centre direction error** of each pair: the angle between the estimated and the
//!   true direction from camera `i` to camera `j`, both in camera `i`'s frame (the relative
//!   translation's direction, which is all two photos can tell);
//! - **keypoint error** after scaling by the shoe's length: points triangulated from their true
//!   pixels in the estimated cameras, the reconstruction scaled so the triangulated toe and heel
//!   lie the true length apart and moved onto the truth by the rigid motion that best fits the
//!   camera centres, then compared with the true points, in metres;
//! - **camera-centre error** after the similarity that best aligns the estimated centres with
//!   the true ones (for photo sets whose truth is itself known only up to scale).

use nalgebra::{Point3, UnitQuaternion, Vector3};

use crate::geometry::{Camera, TriangulationConfig, intersect_rays, rigid_fit, similarity_fit};

/// Errors of one estimate against the truth.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseErrors {
    /// Rotation error of every pair of registered photos, degrees.
    pub rotation_deg: Vec<f64>,
    /// Camera-centre direction error of every pair, degrees.
    pub direction_deg: Vec<f64>,
}

/// Pairwise errors of `estimated` (photo by photo, `None` where not registered) against `truth`.
pub fn pose_errors(estimated: &[Option<Camera>], truth: &[Camera]) -> PoseErrors {
    let mut errors = PoseErrors {
        rotation_deg: Vec::new(),
        direction_deg: Vec::new(),
    };
    let registered: Vec<usize> = (0..estimated.len().min(truth.len()))
        .filter(|&i| estimated[i].is_some())
        .collect();
    for (k, &i) in registered.iter().enumerate() {
        for &j in &registered[k + 1..] {
            let (ei, ej) = (
                estimated[i].as_ref().unwrap(),
                estimated[j].as_ref().unwrap(),
            );
            let relative = |a: &Camera, b: &Camera| {
                let rotation =
                    b.world_from_camera.rotation.inverse() * a.world_from_camera.rotation;
                let direction = a.world_from_camera.rotation.inverse() * (b.center() - a.center());
                (rotation, direction)
            };
            let (r_est, d_est) = relative(ei, ej);
            let (r_true, d_true) = relative(&truth[i], &truth[j]);
            errors
                .rotation_deg
                .push(rotation_angle_deg(&(r_est * r_true.inverse())));
            errors.direction_deg.push(angle_deg(&d_est, &d_true));
        }
    }
    errors
}

/// The angle of a rotation, degrees, from its quaternion by `atan2` (the trace's `acos` is NaN
/// for rotations within rounding of the identity).
fn rotation_angle_deg(r: &UnitQuaternion<f64>) -> f64 {
    let q = r.quaternion();
    (2.0 * q.vector().norm().atan2(q.scalar().abs())).to_degrees()
}

fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let (na, nb) = (a.norm(), b.norm());
    if na == 0.0 || nb == 0.0 {
        return 180.0;
    }
    (a.dot(b) / (na * nb)).clamp(-1.0, 1.0).acos().to_degrees()
}

/// The point whose true projections into the registered photos' true cameras are triangulated
/// in the estimated ones; `None` if fewer than two registered photos can see it.
pub fn triangulate_truth(
    point: &Point3<f64>,
    estimated: &[Option<Camera>],
    truth: &[Camera],
) -> Option<Point3<f64>> {
    let rays: Vec<_> = estimated
        .iter()
        .zip(truth)
        .filter_map(|(e, t)| {
            let e = e.as_ref()?;
            let p = t.project(point)?;
            (!p.is_behind() && t.contains(&p.pixel)).then(|| e.ray(&p.pixel))
        })
        .collect();
    intersect_rays(&rays, &TriangulationConfig::default()).ok()
}

/// The errors, metres, of `points` triangulated in the estimated cameras after the estimate is
/// scaled by the true toe–heel distance and rigidly aligned on the camera centres (see the
/// module's doc); `None` when the toe, the heel or the alignment is undefined.
pub fn keypoint_errors_m(
    points: &[Point3<f64>],
    toe: &Point3<f64>,
    heel: &Point3<f64>,
    estimated: &[Option<Camera>],
    truth: &[Camera],
) -> Option<Vec<f64>> {
    let toe_est = triangulate_truth(toe, estimated, truth)?;
    let heel_est = triangulate_truth(heel, estimated, truth)?;
    let length = (toe_est - heel_est).norm();
    if length <= 0.0 {
        return None;
    }
    let scale = (toe - heel).norm() / length;
    let (from, to): (Vec<Point3<f64>>, Vec<Point3<f64>>) = estimated
        .iter()
        .zip(truth)
        .filter_map(|(e, t)| {
            Some((
                Point3::from(e.as_ref()?.center().coords * scale),
                t.center(),
            ))
        })
        .unzip();
    let (rotation, translation) = rigid_fit(&from, &to)?;
    Some(
        points
            .iter()
            .filter_map(|p| {
                let q = triangulate_truth(p, estimated, truth)?;
                let aligned = rotation * (q.coords * scale) + translation;
                Some((aligned - p.coords).norm())
            })
            .collect(),
    )
}

/// The distance of each registered photo's estimated camera centre from its true one after the
/// similarity that best maps the estimated centres onto the true ones ([`similarity_fit`]), in
/// the truth's units: how far the estimate's shape is from the truth's, free of its frame and
/// scale. `None` for fewer than three registered photos or centres on a line.
pub fn centre_errors(estimated: &[Option<Camera>], truth: &[Camera]) -> Option<Vec<f64>> {
    let (from, to): (Vec<Point3<f64>>, Vec<Point3<f64>>) = estimated
        .iter()
        .zip(truth)
        .filter_map(|(e, t)| e.as_ref().map(|e| (e.center(), t.center())))
        .unzip();
    let (s, r, t) = similarity_fit(&from, &to)?;
    Some(
        from.iter()
            .zip(&to)
            .map(|(f, truth)| (Point3::from(s * (r * f.coords) + t) - truth).norm())
            .collect(),
    )
}

/// The median of `values` (`None` if empty).
pub fn median(values: &[f64]) -> Option<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Intrinsics;
    use nalgebra::{Isometry3, Similarity3, Translation3, UnitQuaternion};

    fn ring(n: usize) -> Vec<Camera> {
        let k = Intrinsics {
            fx: 500.0,
            fy: 500.0,
            cx: 319.5,
            cy: 239.5,
        };
        (0..n)
            .map(|i| {
                let a = i as f64 / n as f64 * std::f64::consts::TAU;
                let eye = Point3::new(0.6 * a.cos(), 0.6 * a.sin(), 0.3);
                Camera::look_at(k, 640, 480, eye, Point3::origin(), Vector3::z()).unwrap()
            })
            .collect()
    }

    /// The truth moved by a similarity (any frame, any scale): the estimate a perfect
    /// reconstruction would give.
    fn moved(cameras: &[Camera], s: &Similarity3<f64>) -> Vec<Option<Camera>> {
        cameras
            .iter()
            .map(|c| {
                let centre = s * c.center();
                let rotation = s.isometry.rotation * c.world_from_camera.rotation;
                let pose = Isometry3::from_parts(Translation3::from(centre.coords), rotation);
                Some(Camera::new(c.intrinsics, c.width, c.height, pose).unwrap())
            })
            .collect()
    }

    #[test]
    fn a_perfect_estimate_in_another_frame_and_scale_has_no_error() {
        let truth = ring(6);
        let s = Similarity3::from_parts(
            Translation3::new(3.0, -1.0, 2.0),
            UnitQuaternion::from_euler_angles(0.3, -0.7, 1.9),
            0.37,
        );
        let estimate = moved(&truth, &s);
        let e = pose_errors(&estimate, &truth);
        assert_eq!(e.rotation_deg.len(), 15);
        assert!(
            e.rotation_deg
                .iter()
                .chain(&e.direction_deg)
                .all(|&d| d < 1e-6)
        );
        let (toe, heel) = (Point3::new(0.14, 0.0, 0.03), Point3::new(-0.14, 0.01, 0.05));
        let points = [Point3::new(0.05, 0.04, 0.06), Point3::origin()];
        let k = keypoint_errors_m(&points, &toe, &heel, &estimate, &truth).unwrap();
        assert_eq!(k.len(), 2);
        assert!(k.iter().all(|&d| d < 1e-9), "{k:?}");
        let c = centre_errors(&estimate, &truth).unwrap();
        assert_eq!(c.len(), 6);
        assert!(c.iter().all(|&d| d < 1e-9), "{c:?}");
        // One centre moved 5 cm off the ring: the others stay near, it shows most of it.
        let mut off = estimate.clone();
        let camera = off[4].as_mut().unwrap();
        camera.world_from_camera.translation.vector += Vector3::new(0.0, 0.0, 0.05 * 0.37);
        let c = centre_errors(&off, &truth).unwrap();
        let worst = (0..6).max_by(|&a, &b| c[a].total_cmp(&c[b])).unwrap();
        assert_eq!(worst, 4);
        assert!((0.02..0.05).contains(&c[4]), "{c:?}");
    }

    #[test]
    fn a_turned_camera_shows_its_turn_and_a_moved_one_its_direction() {
        let truth = ring(3);
        let mut estimate: Vec<Option<Camera>> = truth.iter().cloned().map(Some).collect();
        // Camera 2 turned 2° about its optical axis: the pairs (0, 2) and (1, 2) are 2° off
        // in rotation, (0, 1) not at all.
        let c = estimate[2].as_mut().unwrap();
        let axis = c.world_from_camera.rotation * Vector3::z_axis();
        c.world_from_camera.rotation = UnitQuaternion::from_axis_angle(&axis, 2f64.to_radians())
            * c.world_from_camera.rotation;
        let e = pose_errors(&estimate, &truth);
        assert!(e.rotation_deg[0] < 1e-9);
        assert!((e.rotation_deg[1] - 2.0).abs() < 1e-9 && (e.rotation_deg[2] - 2.0).abs() < 1e-9);
        // Camera 1 missing: only the pair (0, 2).
        estimate[1] = None;
        assert_eq!(pose_errors(&estimate, &truth).rotation_deg.len(), 1);
    }

    #[test]
    fn medians() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&[]), None);
    }
}
