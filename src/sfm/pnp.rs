//! A calibrated camera's pose from points whose 3D position is known (perspective-n-point):
//! Grunert's three-point solution inside RANSAC on the reprojection error, then
//! Levenberg–Marquardt on the inliers' reprojection error (Hartley & Zisserman §7.1, §A6).
//!
//! This is how a reconstruction registers each view after its first two: the points already
//! triangulated and their matches in the new view give its pose. Image points are normalised
//! image coordinates, as in [`super::two_view`]; the pose is `camera_from_world`.

use super::bundle::{huber_cost, huber_weight};
use super::ransac::{RansacConfig, RansacError, best_model};
use crate::geometry::rigid_fit;
use nalgebra::{
    Isometry3, Matrix3, Matrix4, Matrix6, Point2, Point3, SMatrix, Translation3, UnitQuaternion,
    Vector6,
};

/// A scene point and where one view sees it, in normalised image coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// The point in world coordinates.
    pub world: Point3<f64>,
    /// Its image in the view.
    pub image: Point2<f64>,
}

/// A view's pose and the observations that agree with it.
#[derive(Debug, Clone, PartialEq)]
pub struct Pnp {
    /// The camera's frame from the world's.
    pub camera_from_world: Isometry3<f64>,
    /// Per observation: in front of the camera and within the threshold.
    pub inliers: Vec<bool>,
}

/// Points in one minimal sample.
const SAMPLE: usize = 3;

/// The reprojection error of `obs` under `pose`, or infinity behind the camera.
pub fn reprojection_error(pose: &Isometry3<f64>, obs: &Observation) -> f64 {
    let c = pose * obs.world;
    if c.z <= 0.0 {
        return f64::INFINITY;
    }
    (Point2::new(c.x / c.z, c.y / c.z) - obs.image).norm()
}

/// The poses (at most four) that put three observed points where the view sees them:
/// Grunert's solution of the perspective-three-point problem (Haralick et al., "Review and
/// analysis of solutions of the three point perspective pose estimation problem", IJCV 1994,
/// §2.1). The three depths follow from a quartic in the ratio of two of them; the pose is the
/// rigid motion from the world points to the points at those depths. Unlike the linear
/// transform on six points it needs no points off a plane, which matters because a
/// reconstruction of a shoe on a floor is mostly floor. Empty for collinear points.
pub fn p3p(observations: &[Observation; 3]) -> Vec<Isometry3<f64>> {
    let [p1, p2, p3] = observations.map(|o| o.world);
    let [j1, j2, j3] = observations.map(|o| o.image.to_homogeneous().normalize());
    let (a2, b2, c2) = (
        (p2 - p3).norm_squared(),
        (p1 - p3).norm_squared(),
        (p1 - p2).norm_squared(),
    );
    if !(a2 > 0.0 && b2 > 0.0 && c2 > 0.0) {
        return Vec::new();
    }
    let (ca, cb, cg) = (j2.dot(&j3), j1.dot(&j3), j1.dot(&j2));
    let (d, e) = ((a2 - c2) / b2, (a2 + c2) / b2);
    let coefficients = [
        (d - 1.0).powi(2) - 4.0 * c2 / b2 * ca * ca,
        4.0 * (d * (1.0 - d) * cb - (1.0 - e) * ca * cg + 2.0 * c2 / b2 * ca * ca * cb),
        2.0 * (d * d - 1.0 + 2.0 * d * d * cb * cb + 2.0 * (b2 - c2) / b2 * ca * ca
            - 4.0 * e * ca * cb * cg
            + 2.0 * (b2 - a2) / b2 * cg * cg),
        4.0 * (-d * (1.0 + d) * cb + 2.0 * a2 / b2 * cg * cg * cb - (1.0 - e) * ca * cg),
        (1.0 + d).powi(2) - 4.0 * a2 / b2 * cg * cg,
    ];
    let mut poses = Vec::new();
    for v in real_roots(&coefficients) {
        let denominator = 2.0 * (cg - v * ca);
        if denominator.abs() < 1e-12 {
            continue;
        }
        let u = ((d - 1.0) * v * v - 2.0 * d * cb * v + 1.0 + d) / denominator;
        let s1_squared = c2 / (1.0 + u * u - 2.0 * u * cg);
        if s1_squared.is_nan() || s1_squared <= 0.0 || u <= 0.0 || v <= 0.0 {
            continue; // a point behind the camera
        }
        let s1 = s1_squared.sqrt();
        let in_camera = [
            Point3::from(j1 * s1),
            Point3::from(j2 * (u * s1)),
            Point3::from(j3 * (v * s1)),
        ];
        if let Some((rotation, translation)) = rigid_fit(&[p1, p2, p3], &in_camera) {
            poses.push(Isometry3::from_parts(
                Translation3::from(translation),
                UnitQuaternion::from_rotation_matrix(&rotation),
            ));
        }
    }
    poses
}

/// The real roots of `c₀ x⁴ + c₁ x³ + c₂ x² + c₃ x + c₄`: the eigenvalues of its companion
/// matrix with (nearly) no imaginary part, each polished by Newton's method.
fn real_roots(c: &[f64; 5]) -> Vec<f64> {
    if c.iter().any(|v| !v.is_finite()) || c[0].abs() <= 1e-12 {
        return Vec::new();
    }
    let [b, cc, dd, ee] = [c[1] / c[0], c[2] / c[0], c[3] / c[0], c[4] / c[0]];
    let companion = Matrix4::new(
        -b, -cc, -dd, -ee, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0,
    );
    let f = |x: f64| (((x + b) * x + cc) * x + dd) * x + ee;
    let df = |x: f64| ((4.0 * x + 3.0 * b) * x + 2.0 * cc) * x + dd;
    companion
        .complex_eigenvalues()
        .iter()
        .filter(|z| z.im.abs() <= 1e-6 * (1.0 + z.re.abs()))
        .map(|z| {
            let mut x = z.re;
            for _ in 0..5 {
                let slope = df(x);
                if slope.abs() < 1e-300 {
                    break;
                }
                x -= f(x) / slope;
            }
            x
        })
        .collect()
}

/// Refines `pose` on `observations` by Levenberg–Marquardt on the reprojection errors, each
/// weighted by Huber's loss at `huber` (normalised units), updating on the left:
/// `T ← exp(δ) T`. Stops after 20 iterations or once a step changes the cost by under 1e-12.
pub fn refine(pose: &Isometry3<f64>, observations: &[Observation], huber: f64) -> Isometry3<f64> {
    let cost = |p: &Isometry3<f64>| -> f64 {
        observations
            .iter()
            .map(|o| match reprojection_error(p, o) {
                // Behind the camera: far costlier than any residual in front.
                r if !r.is_finite() => huber * huber * 1e6,
                r => huber_cost(r, huber),
            })
            .sum()
    };
    let mut pose = *pose;
    let mut current = cost(&pose);
    let mut lambda = 1e-3;
    for _ in 0..20 {
        let mut jtj = Matrix6::zeros();
        let mut jtr = Vector6::zeros();
        for o in observations {
            let c = pose * o.world;
            if c.z <= 1e-9 {
                continue;
            }
            let r = Point2::new(c.x / c.z, c.y / c.z) - o.image;
            let weight = huber_weight(r.norm(), huber);
            // d(x/z, y/z)/dc, times dc/dδ = [−[c]×, I].
            let d_proj = SMatrix::<f64, 2, 3>::new(
                1.0 / c.z,
                0.0,
                -c.x / (c.z * c.z),
                0.0,
                1.0 / c.z,
                -c.y / (c.z * c.z),
            );
            let mut d_c = SMatrix::<f64, 3, 6>::zeros();
            d_c.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&(-c.coords.cross_matrix()));
            d_c.fixed_view_mut::<3, 3>(0, 3)
                .copy_from(&Matrix3::identity());
            let j = d_proj * d_c;
            jtj += weight * j.transpose() * j;
            jtr += weight * j.transpose() * r;
        }
        let mut improved = false;
        while lambda < 1e8 {
            let damped = jtj + Matrix6::from_diagonal(&(jtj.diagonal() * lambda));
            let Some(delta) = damped.cholesky().map(|c| -c.solve(&jtr)) else {
                lambda *= 10.0;
                continue;
            };
            let step = Isometry3::from_parts(
                Translation3::from(delta.fixed_rows::<3>(3).into_owned()),
                UnitQuaternion::from_scaled_axis(delta.fixed_rows::<3>(0).into_owned()),
            );
            let candidate = step * pose;
            let next = cost(&candidate);
            if next < current {
                let change = current - next;
                pose = candidate;
                current = next;
                lambda = (lambda / 10.0).max(1e-9);
                improved = change > 1e-12;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    pose
}

/// The pose of a view from `observations` (some of which may be wrong matches): RANSAC over
/// three-point samples (the pose of each sample that the most observations agree with), then
/// Levenberg–Marquardt on the inliers.
pub fn estimate(observations: &[Observation], config: &RansacConfig) -> Result<Pnp, RansacError> {
    if let Some(i) = observations.iter().position(|o| {
        !o.world
            .coords
            .iter()
            .chain(o.image.coords.iter())
            .all(|v| v.is_finite())
    }) {
        return Err(RansacError::NotFinite(i));
    }
    let needed = config.min_inliers.max(SAMPLE);
    if observations.len() < needed {
        return Err(RansacError::TooFew {
            given: observations.len(),
            needed,
        });
    }
    let inliers_of = |pose: &Isometry3<f64>| -> Vec<bool> {
        observations
            .iter()
            .map(|o| reprojection_error(pose, o) < config.threshold)
            .collect()
    };
    let count = |flags: &[bool]| flags.iter().filter(|&&i| i).count();
    let best = best_model(
        observations.len(),
        SAMPLE,
        config,
        |sample| {
            let chosen = [0, 1, 2].map(|k| observations[sample[k]]);
            p3p(&chosen)
                .into_iter()
                .max_by_key(|pose| count(&inliers_of(pose)))
        },
        |pose| count(&inliers_of(pose)),
    );
    let no_consensus = |inliers| RansacError::NoConsensus {
        inliers,
        given: observations.len(),
        needed,
    };
    let (mut pose, _) = best.ok_or_else(|| no_consensus(0))?;
    // Refine on the inliers, then once more on the refined pose's inliers.
    for _ in 0..2 {
        let agreeing: Vec<Observation> = observations
            .iter()
            .zip(inliers_of(&pose))
            .filter_map(|(o, i)| i.then_some(*o))
            .collect();
        if agreeing.len() < SAMPLE {
            break;
        }
        pose = refine(&pose, &agreeing, config.threshold);
    }
    let inliers = inliers_of(&pose);
    let n = count(&inliers);
    if n < needed {
        return Err(no_consensus(n));
    }
    Ok(Pnp {
        camera_from_world: pose,
        inliers,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use rand::rngs::Xoshiro256PlusPlus;
    use rand::{RngExt, SeedableRng};

    fn camera(seed: u64) -> Isometry3<f64> {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        let axis = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        Isometry3::from_parts(
            Translation3::new(
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
                rng.random_range(3.0..6.0),
            ),
            UnitQuaternion::from_scaled_axis(axis.normalize() * rng.random_range(0.0..1.0)),
        )
    }

    /// Points in a unit box at the world origin, seen by `pose`.
    fn observations(pose: &Isometry3<f64>, n: usize, seed: u64) -> Vec<Observation> {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let world = Point3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                );
                let c = pose * world;
                Observation {
                    world,
                    image: Point2::new(c.x / c.z, c.y / c.z),
                }
            })
            .collect()
    }

    fn errors(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
        (
            a.rotation.angle_to(&b.rotation).to_degrees(),
            (a.inverse().translation.vector - b.inverse().translation.vector).norm(),
        )
    }

    #[test]
    fn one_of_the_three_point_poses_is_the_truth() {
        for seed in 0..50 {
            let truth = camera(seed);
            let obs = observations(&truth, 3, seed + 100);
            let poses = p3p(&[obs[0], obs[1], obs[2]]);
            assert!(
                !poses.is_empty() && poses.len() <= 4,
                "seed {seed}: {}",
                poses.len()
            );
            let (rot, centre) = poses
                .iter()
                .map(|p| errors(p, &truth))
                .min_by(|a, b| (a.0 + a.1).total_cmp(&(b.0 + b.1)))
                .unwrap();
            assert!(
                rot < 1e-5 && centre < 1e-6,
                "seed {seed}: {rot}° {centre} m"
            );
        }
    }

    #[test]
    fn points_on_one_plane_give_the_pose() {
        // The case the linear transform cannot solve: every point on the floor z = 0.
        let truth = camera(12);
        let mut obs = observations(&truth, 60, 13);
        for o in &mut obs {
            o.world.z = 0.0;
            let c = truth * o.world;
            o.image = Point2::new(c.x / c.z, c.y / c.z);
        }
        let found = estimate(
            &obs,
            &RansacConfig {
                min_inliers: 12,
                ..RansacConfig::pixels(1.0, 500.0)
            },
        )
        .unwrap();
        let (rot, centre) = errors(&found.camera_from_world, &truth);
        assert!(rot < 1e-4 && centre < 1e-4, "{rot}° {centre} m");
    }

    #[test]
    fn refinement_removes_noise_and_a_perturbed_start() {
        // From a start 3° and 10 cm off, the refined pose fits 0.2 px noise (f = 500) to within
        // a tenth of a degree and a centimetre.
        let truth = camera(3);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(4);
        let mut obs = observations(&truth, 80, 5);
        for o in &mut obs {
            o.image.x += rng.random_range(-0.2..0.2) / 500.0;
            o.image.y += rng.random_range(-0.2..0.2) / 500.0;
        }
        let start = Isometry3::from_parts(
            Translation3::new(0.1, 0.0, 0.0),
            UnitQuaternion::from_scaled_axis(Vector3::y() * 3f64.to_radians()),
        ) * truth;
        let refined = refine(&start, &obs, 2.0 / 500.0);
        let (rot, centre) = errors(&refined, &truth);
        assert!(rot < 0.1 && centre < 0.01, "{rot}° {centre} m");
    }

    #[test]
    fn ransac_ignores_a_third_of_wrong_matches() {
        let truth = camera(6);
        let mut obs = observations(&truth, 90, 7);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(8);
        for o in obs.iter_mut().step_by(3) {
            o.image = Point2::new(rng.random_range(-0.5..0.5), rng.random_range(-0.4..0.4));
        }
        let found = estimate(
            &obs,
            &RansacConfig {
                min_inliers: 12,
                ..RansacConfig::pixels(2.0, 500.0)
            },
        )
        .unwrap();
        let (rot, centre) = errors(&found.camera_from_world, &truth);
        assert!(rot < 1e-3 && centre < 1e-3, "{rot}° {centre} m");
        let wrong_kept = found.inliers.iter().step_by(3).filter(|&&i| i).count();
        assert!(wrong_kept <= 1, "{wrong_kept}");
        assert!(found.inliers.iter().filter(|&&i| i).count() >= 59);
    }

    #[test]
    fn degenerate_and_broken_inputs_are_refused() {
        let truth = camera(9);
        let obs = observations(&truth, 5, 10);
        // Three points on a line allow no pose.
        let line = [0.0, 1.0, 2.0].map(|x| Observation {
            world: Point3::new(x, 0.0, 0.0),
            image: Point2::new(0.1 * x, 0.0),
        });
        assert!(p3p(&line).is_empty());
        assert_eq!(
            estimate(
                &obs,
                &RansacConfig {
                    min_inliers: 12,
                    ..RansacConfig::pixels(1.0, 500.0)
                }
            ),
            Err(RansacError::TooFew {
                given: 5,
                needed: 12
            })
        );
        // One world point seen 20 times.
        let same = vec![obs[0]; 20];
        assert!(
            estimate(
                &same,
                &RansacConfig {
                    min_inliers: 12,
                    ..RansacConfig::pixels(1.0, 500.0)
                }
            )
            .is_err()
        );
        let mut broken = observations(&truth, 20, 11);
        broken[3].world.y = f64::INFINITY;
        assert_eq!(
            estimate(
                &broken,
                &RansacConfig {
                    min_inliers: 12,
                    ..RansacConfig::pixels(1.0, 500.0)
                }
            ),
            Err(RansacError::NotFinite(3))
        );
    }
}
