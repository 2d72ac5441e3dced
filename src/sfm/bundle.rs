//! Bundle adjustment: every camera's pose and focal length and every point refined together on
//! the pixels where the cameras see the points, by Levenberg–Marquardt with Huber's loss, the
//! points eliminated by the Schur complement (Triggs et al., "Bundle Adjustment — A Modern
//! Synthesis", 2000, §6.1).
//!
//! Two views only fix a reconstruction up to a similarity; the first camera stays where it is
//! (its pose is not a parameter; its focal length is) and the damping keeps the scale from
//! drifting. The rest of the gauge, the scale, is set afterwards from a known length.
//! A photo set has a dozen cameras and some thousands of points, so the reduced camera system
//! (6 pose parameters a camera, one focal length a group of cameras) is small and dense, and each point's 3×3 block is inverted on its own.

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Point2, Point3, RowVector3, SMatrix, Translation3,
    UnitQuaternion, Vector2, Vector3,
};

/// One camera as the adjustment sees it: a pose, one focal length for both axes, and a fixed
/// principal point, all in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BundleCamera {
    /// The camera's frame from the world's.
    pub camera_from_world: Isometry3<f64>,
    /// Focal length, pixels.
    pub focal: f64,
    /// Principal point, pixels.
    pub principal: Point2<f64>,
}

impl BundleCamera {
    /// The intrinsics matrix `K`.
    pub fn intrinsics_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.focal,
            0.0,
            self.principal.x,
            0.0,
            self.focal,
            self.principal.y,
            0.0,
            0.0,
            1.0,
        )
    }

    /// Where the camera sees `world`, in pixels, and its depth.
    pub fn project(&self, world: &Point3<f64>) -> (Point2<f64>, f64) {
        let c = self.camera_from_world * world;
        (
            self.principal + Vector2::new(c.x / c.z, c.y / c.z) * self.focal,
            c.z,
        )
    }
}

/// Camera `camera` sees point `point` at `pixel`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BundleObservation {
    /// Index into the cameras.
    pub camera: usize,
    /// Index into the points.
    pub point: usize,
    /// Where, in pixels.
    pub pixel: Point2<f64>,
}

/// How the adjustment runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BundleConfig {
    /// Residuals beyond this many pixels count linearly (Huber's loss), so a wrong match pulls
    /// less than its square.
    pub huber_px: f64,
    /// At most this many Levenberg–Marquardt iterations.
    pub iterations: usize,
}

impl Default for BundleConfig {
    fn default() -> Self {
        Self {
            huber_px: 2.0,
            iterations: 50,
        }
    }
}

/// What an adjustment did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BundleReport {
    /// Root-mean-square reprojection error before, pixels.
    pub initial_rms_px: f64,
    /// And after.
    pub final_rms_px: f64,
    /// Iterations that lowered the cost.
    pub iterations: usize,
}

/// Why an adjustment cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BundleError {
    /// `focal_groups` does not give one entry per camera.
    #[error("{groups} focal-length groups for {cameras} cameras")]
    FocalGroups {
        /// Entries given.
        groups: usize,
        /// Cameras given.
        cameras: usize,
    },
    /// An observation names a camera or point that is not there.
    #[error("observation {index} names camera {camera} of {cameras} or point {point} of {points}")]
    BadIndex {
        /// Which observation.
        index: usize,
        /// Its camera.
        camera: usize,
        /// Cameras given.
        cameras: usize,
        /// Its point.
        point: usize,
        /// Points given.
        points: usize,
    },
}

/// Pose parameters of a camera other than the first: rotation and translation (its focal
/// length is its group's).
const POSE_PARAMS: usize = 6;

/// Huber's loss of a residual of length `r` at `k`.
pub(super) fn huber_cost(r: f64, k: f64) -> f64 {
    if r <= k {
        0.5 * r * r
    } else {
        k * (r - 0.5 * k)
    }
}

/// The iteratively reweighted least-squares weight of Huber's loss at `k`.
pub(super) fn huber_weight(r: f64, k: f64) -> f64 {
    if r <= k { 1.0 } else { k / r }
}

/// The residual of one observation, or `None` when the point is behind the camera.
fn residual(
    camera: &BundleCamera,
    point: &Point3<f64>,
    pixel: &Point2<f64>,
) -> Option<Vector2<f64>> {
    let (projected, depth) = camera.project(point);
    (depth > 1e-9).then(|| projected - pixel)
}

fn cost(
    cameras: &[BundleCamera],
    points: &[Point3<f64>],
    observations: &[BundleObservation],
    k: f64,
) -> f64 {
    observations
        .iter()
        .map(
            |o| match residual(&cameras[o.camera], &points[o.point], &o.pixel) {
                Some(r) => huber_cost(r.norm(), k),
                // Behind the camera: as a residual of a hundred thresholds.
                None => huber_cost(100.0 * k, k),
            },
        )
        .sum()
}

fn rms(
    cameras: &[BundleCamera],
    points: &[Point3<f64>],
    observations: &[BundleObservation],
) -> f64 {
    let (sum, n) = observations.iter().fold((0.0, 0usize), |(s, n), o| {
        match residual(&cameras[o.camera], &points[o.point], &o.pixel) {
            Some(r) => (s + r.norm_squared(), n + 1),
            None => (s, n),
        }
    });
    if n == 0 {
        f64::INFINITY
    } else {
        (sum / n as f64).sqrt()
    }
}

/// An observation's Jacobians: with respect to its camera's 7 parameters (left-multiplied
/// rotation and translation `T ← exp(δ) T`, then the focal length) and its point's position.
fn jacobians(
    camera: &BundleCamera,
    point: &Point3<f64>,
) -> (SMatrix<f64, 2, 7>, SMatrix<f64, 2, 3>) {
    let c = camera.camera_from_world * point;
    let f = camera.focal;
    let d_proj = SMatrix::<f64, 2, 3>::new(
        f / c.z,
        0.0,
        -f * c.x / (c.z * c.z),
        0.0,
        f / c.z,
        -f * c.y / (c.z * c.z),
    );
    let mut d_camera = SMatrix::<f64, 2, 7>::zeros();
    d_camera
        .fixed_view_mut::<2, 3>(0, 0)
        .copy_from(&(d_proj * -c.coords.cross_matrix()));
    d_camera.fixed_view_mut::<2, 3>(0, 3).copy_from(&d_proj);
    d_camera[(0, 6)] = c.x / c.z;
    d_camera[(1, 6)] = c.y / c.z;
    let rotation: Matrix3<f64> = camera
        .camera_from_world
        .rotation
        .to_rotation_matrix()
        .into_inner();
    (d_camera, d_proj * rotation)
}

/// Refines `cameras` (all but the first one's pose) and `points` in place on `observations`.
/// `focal_groups[i]` is camera `i`'s focal-length group, or `None` where its focal length is
/// held (EXIF or a file gave it): the cameras of a group share one focal length, refined, as
/// photos from one phone do; each group starts from its cameras' median. The first camera's
/// focal length is free like any other (only its pose fixes the frame).
pub fn adjust(
    cameras: &mut [BundleCamera],
    focal_groups: &[Option<usize>],
    points: &mut [Point3<f64>],
    observations: &[BundleObservation],
    config: &BundleConfig,
) -> Result<BundleReport, BundleError> {
    for (index, o) in observations.iter().enumerate() {
        if o.camera >= cameras.len() || o.point >= points.len() {
            return Err(BundleError::BadIndex {
                index,
                camera: o.camera,
                cameras: cameras.len(),
                point: o.point,
                points: points.len(),
            });
        }
    }
    if focal_groups.len() != cameras.len() {
        return Err(BundleError::FocalGroups {
            groups: focal_groups.len(),
            cameras: cameras.len(),
        });
    }
    let groups = focal_groups
        .iter()
        .flatten()
        .map(|g| g + 1)
        .max()
        .unwrap_or(0);
    for g in 0..groups {
        let mut focals: Vec<f64> = (0..cameras.len())
            .filter(|&i| focal_groups[i] == Some(g))
            .map(|i| cameras[i].focal)
            .collect();
        focals.sort_by(f64::total_cmp);
        if let Some(&median) = focals.get(focals.len() / 2) {
            for (camera, group) in cameras.iter_mut().zip(focal_groups) {
                if *group == Some(g) {
                    camera.focal = median;
                }
            }
        }
    }
    let k = config.huber_px;
    let initial_rms_px = rms(cameras, points, observations);
    let free = cameras.len().saturating_sub(1);
    let first_focal = POSE_PARAMS * free;
    let n = first_focal + groups;
    // An observation's parameters: (index in the system, column of its camera Jacobian).
    let parameters = |camera: usize| -> Vec<(usize, usize)> {
        let pose = (camera > 0)
            .then(|| (0..POSE_PARAMS).map(move |c| ((camera - 1) * POSE_PARAMS + c, c)));
        let focal = focal_groups[camera].map(|g| (first_focal + g, POSE_PARAMS));
        pose.into_iter().flatten().chain(focal).collect()
    };
    let mut current = cost(cameras, points, observations, k);
    let mut lambda = 1e-3;
    let mut iterations = 0;
    for _ in 0..config.iterations {
        // Normal equations: A (cameras), B (camera × point, per observation: one row of three
        // per parameter), C (points).
        let mut a = DMatrix::<f64>::zeros(n, n);
        let mut g_camera = DVector::<f64>::zeros(n);
        let mut c = vec![Matrix3::<f64>::zeros(); points.len()];
        let mut g_point = vec![Vector3::<f64>::zeros(); points.len()];
        let mut b: Vec<Vec<(usize, RowVector3<f64>)>> = vec![Vec::new(); observations.len()];
        for (index, o) in observations.iter().enumerate() {
            let camera = &cameras[o.camera];
            let Some(r) = residual(camera, &points[o.point], &o.pixel) else {
                continue;
            };
            let weight = huber_weight(r.norm(), k);
            let (jc, jp) = jacobians(camera, &points[o.point]);
            c[o.point] += weight * jp.transpose() * jp;
            g_point[o.point] += weight * jp.transpose() * r;
            let params = parameters(o.camera);
            for &(i, ci) in &params {
                for &(j, cj) in &params {
                    a[(i, j)] += weight * jc.column(ci).dot(&jc.column(cj));
                }
                g_camera[i] += weight * jc.column(ci).dot(&r);
                b[index].push((i, weight * jc.column(ci).transpose() * jp));
            }
        }
        // Observations of each point, for its Schur complement terms.
        let mut by_point: Vec<Vec<usize>> = vec![Vec::new(); points.len()];
        for (index, o) in observations.iter().enumerate() {
            if !b[index].is_empty() {
                by_point[o.point].push(index);
            }
        }
        let mut improved = false;
        while lambda < 1e10 {
            let damp = |m: &Matrix3<f64>| {
                m + Matrix3::from_diagonal(&(m.diagonal() * lambda)) + Matrix3::identity() * 1e-12
            };
            let c_inv: Vec<Option<Matrix3<f64>>> =
                c.iter().map(|m| damp(m).try_inverse()).collect();
            let mut s = a.clone();
            for i in 0..n {
                s[(i, i)] += lambda * a[(i, i)] + 1e-12;
            }
            let mut rhs = -g_camera.clone();
            for (p, indices) in by_point.iter().enumerate() {
                let Some(ci) = c_inv[p] else { continue };
                let solved = ci * g_point[p];
                for &i in indices {
                    for &(row, bi) in &b[i] {
                        rhs[row] += bi.dot(&solved.transpose());
                        let bci = bi * ci;
                        for &j in indices {
                            for &(col, bj) in &b[j] {
                                s[(row, col)] -= bci.dot(&bj);
                            }
                        }
                    }
                }
            }
            let Some(delta_camera) = s.cholesky().map(|ch| ch.solve(&rhs)) else {
                lambda *= 10.0;
                continue;
            };
            // Back-substitution: C δp = −g_p − Bᵀ δc.
            let mut delta_point: Vec<Vector3<f64>> = g_point.iter().map(|g| -g).collect();
            for (i, o) in observations.iter().enumerate() {
                for &(row, bi) in &b[i] {
                    delta_point[o.point] -= bi.transpose() * delta_camera[row];
                }
            }
            let mut next_cameras = cameras.to_vec();
            for (index, camera) in next_cameras.iter_mut().enumerate() {
                if index > 0 {
                    let d = delta_camera.rows((index - 1) * POSE_PARAMS, POSE_PARAMS);
                    let step = Isometry3::from_parts(
                        Translation3::new(d[3], d[4], d[5]),
                        UnitQuaternion::from_scaled_axis(Vector3::new(d[0], d[1], d[2])),
                    );
                    camera.camera_from_world = step * camera.camera_from_world;
                }
                if let Some(g) = focal_groups[index] {
                    camera.focal = (camera.focal + delta_camera[first_focal + g]).max(1e-6);
                }
            }
            let next_points: Vec<Point3<f64>> = points
                .iter()
                .zip(&delta_point)
                .zip(&c_inv)
                .map(|((p, d), ci)| match ci {
                    Some(ci) => p + ci * d,
                    None => *p,
                })
                .collect();
            let next = cost(&next_cameras, &next_points, observations, k);
            if next.is_finite() && next < current {
                let change = (current - next) / current.max(1e-300);
                cameras.copy_from_slice(&next_cameras);
                points.copy_from_slice(&next_points);
                current = next;
                lambda = (lambda / 10.0).max(1e-12);
                iterations += 1;
                improved = change > 1e-10;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    Ok(BundleReport {
        initial_rms_px,
        final_rms_px: rms(cameras, points, observations),
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::Xoshiro256PlusPlus;
    use rand::{RngExt, SeedableRng};

    /// Six cameras on a circle of radius 4 around 200 points in a unit box, looking at its
    /// centre, 640×480 at focal length 600.
    fn rig() -> (Vec<BundleCamera>, Vec<Point3<f64>>, Vec<BundleObservation>) {
        let cameras: Vec<BundleCamera> = (0..6)
            .map(|i| {
                let angle = i as f64 * 0.5;
                let eye = Point3::new(4.0 * angle.sin(), -1.0, -4.0 * angle.cos());
                let world_from_camera =
                    Isometry3::face_towards(&eye, &Point3::origin(), &Vector3::new(0.0, -1.0, 0.0));
                BundleCamera {
                    camera_from_world: world_from_camera.inverse(),
                    focal: 600.0,
                    principal: Point2::new(320.0, 240.0),
                }
            })
            .collect();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let points: Vec<Point3<f64>> = (0..200)
            .map(|_| {
                Point3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                )
            })
            .collect();
        let observations = cameras
            .iter()
            .enumerate()
            .flat_map(|(ci, cam)| {
                points
                    .iter()
                    .enumerate()
                    .map(move |(pi, p)| BundleObservation {
                        camera: ci,
                        point: pi,
                        pixel: cam.project(p).0,
                    })
            })
            .collect();
        (cameras, points, observations)
    }

    fn centre(camera: &BundleCamera) -> Point3<f64> {
        camera.camera_from_world.inverse() * Point3::origin()
    }

    #[test]
    fn the_first_camera_faces_the_points() {
        // face_towards with the OpenCV axes: the box's centre projects to the principal point.
        let (cameras, _, _) = rig();
        let (pixel, depth) = cameras[0].project(&Point3::origin());
        assert!((pixel - cameras[0].principal).norm() < 1e-9 && depth > 0.0);
    }

    #[test]
    fn perturbed_cameras_points_and_focal_lengths_converge_back() {
        let (truth_cameras, truth_points, observations) = rig();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(2);
        let mut cameras = truth_cameras.clone();
        for camera in cameras.iter_mut().skip(1) {
            let wobble = Isometry3::from_parts(
                Translation3::new(
                    rng.random_range(-0.05..0.05),
                    rng.random_range(-0.05..0.05),
                    rng.random_range(-0.05..0.05),
                ),
                UnitQuaternion::from_scaled_axis(Vector3::new(
                    rng.random_range(-0.02..0.02),
                    rng.random_range(-0.02..0.02),
                    rng.random_range(-0.02..0.02),
                )),
            );
            camera.camera_from_world = wobble * camera.camera_from_world;
            camera.focal *= rng.random_range(0.9..1.1);
        }
        let mut points: Vec<Point3<f64>> = truth_points
            .iter()
            .map(|p| {
                p + Vector3::new(
                    rng.random_range(-0.03..0.03),
                    rng.random_range(-0.03..0.03),
                    rng.random_range(-0.03..0.03),
                )
            })
            .collect();
        let groups: Vec<Option<usize>> = (0..cameras.len()).map(Some).collect();
        let report = adjust(
            &mut cameras,
            &groups,
            &mut points,
            &observations,
            &BundleConfig::default(),
        )
        .unwrap();
        assert!(report.initial_rms_px > 5.0, "{report:?}");
        assert!(report.final_rms_px < 1e-6, "{report:?}");
        // The first camera fixes position and orientation, the damped scale stays near the
        // truth's: compare after removing the scale about the first camera.
        let scale = (centre(&cameras[1]) - centre(&cameras[0])).norm()
            / (centre(&truth_cameras[1]) - centre(&truth_cameras[0])).norm();
        for (found, truth) in cameras.iter().zip(&truth_cameras) {
            let rot = found
                .camera_from_world
                .rotation
                .angle_to(&truth.camera_from_world.rotation)
                .to_degrees();
            let offset = centre(found) - centre(&truth_cameras[0]);
            let expected = (centre(truth) - centre(&truth_cameras[0])) * scale;
            assert!(rot < 1e-5, "{rot}°");
            assert!((offset - expected).norm() < 1e-6);
            assert!(
                (found.focal - truth.focal).abs() < 1e-4,
                "{} vs {}",
                found.focal,
                truth.focal
            );
        }
    }

    #[test]
    fn one_shared_focal_length_is_found_from_a_wrong_guess_the_first_camera_included() {
        // Every camera starts from a 10 % short focal length, the first one too; one group.
        let (truth_cameras, truth_points, observations) = rig();
        let mut cameras = truth_cameras.clone();
        for camera in &mut cameras {
            camera.focal = 540.0;
        }
        let mut points = truth_points.clone();
        let report = adjust(
            &mut cameras,
            &[Some(0); 6],
            &mut points,
            &observations,
            &BundleConfig::default(),
        )
        .unwrap();
        assert!(report.final_rms_px < 1e-6, "{report:?}");
        for camera in &cameras {
            assert!((camera.focal - 600.0).abs() < 1e-4, "{}", camera.focal);
        }
        let e = adjust(
            &mut cameras,
            &[None; 5],
            &mut points,
            &observations,
            &BundleConfig::default(),
        )
        .unwrap_err();
        assert_eq!(e.to_string(), "5 focal-length groups for 6 cameras");
    }

    #[test]
    fn wrong_observations_pull_less_than_their_square() {
        // A tenth of the observations 40 px off: the Huber loss keeps the good ones near zero.
        let (truth_cameras, truth_points, mut observations) = rig();
        for o in observations.iter_mut().step_by(10) {
            o.pixel.x += 40.0;
        }
        let mut cameras = truth_cameras.clone();
        let mut points = truth_points.clone();
        adjust(
            &mut cameras,
            &[None; 6],
            &mut points,
            &observations,
            &BundleConfig::default(),
        )
        .unwrap();
        let good: Vec<f64> = observations
            .iter()
            .enumerate()
            .filter(|(i, _)| i % 10 != 0)
            .map(|(_, o)| (cameras[o.camera].project(&points[o.point]).0 - o.pixel).norm())
            .collect();
        let median = {
            let mut g = good.clone();
            g.sort_by(f64::total_cmp);
            g[g.len() / 2]
        };
        assert!(
            median < 1.0,
            "median residual of the good observations {median} px"
        );
    }

    #[test]
    fn an_observation_of_a_missing_point_is_refused() {
        let (mut cameras, mut points, mut observations) = rig();
        observations[3].point = 999;
        assert!(matches!(
            adjust(
                &mut cameras,
                &[None; 6],
                &mut points,
                &observations,
                &BundleConfig::default()
            ),
            Err(BundleError::BadIndex {
                index: 3,
                point: 999,
                ..
            })
        ));
    }
}
