//! A calibrated camera's pose from points whose 3D position is known (perspective-n-point):
//! the direct linear transform on six points inside RANSAC on the reprojection error, then
//! Levenberg–Marquardt on the inliers' reprojection error (Hartley & Zisserman §7.1, §A6).
//!
//! This is how a reconstruction registers each view after its first two: the points already
//! triangulated and their matches in the new view give its pose. Image points are normalised
//! image coordinates, as in [`super::two_view`]; the pose is `camera_from_world`.

use super::bundle::{huber_cost, huber_weight};
use super::ransac::{RansacConfig, RansacError, best_model};
use nalgebra::{
    Isometry3, Matrix3, Matrix6, Point2, Point3, Rotation3, SMatrix, Translation3, UnitQuaternion,
    Vector3, Vector6,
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

/// Points in one minimal sample of the DLT.
const SAMPLE: usize = 6;

/// The reprojection error of `obs` under `pose`, or infinity behind the camera.
pub fn reprojection_error(pose: &Isometry3<f64>, obs: &Observation) -> f64 {
    let c = pose * obs.world;
    if c.z <= 0.0 {
        return f64::INFINITY;
    }
    (Point2::new(c.x / c.z, c.y / c.z) - obs.image).norm()
}

/// The pose of at least six observations by the direct linear transform: the least-squares
/// 3×4 matrix `P` with `x × P X = 0`, its left 3×3 block made the nearest rotation, with the
/// scale and sign that put the points in front. `None` for degenerate points (coplanar with
/// the camera centre, or too few).
pub fn dlt(observations: &[Observation]) -> Option<Isometry3<f64>> {
    if observations.len() < SAMPLE {
        return None;
    }
    // Centre and scale the world points so the system is well conditioned; the image points
    // are normalised coordinates already.
    let n = observations.len() as f64;
    let centroid = observations
        .iter()
        .fold(Vector3::zeros(), |s, o| s + o.world.coords)
        / n;
    let spread = observations
        .iter()
        .map(|o| (o.world.coords - centroid).norm())
        .sum::<f64>()
        / n;
    if spread <= 0.0 {
        return None;
    }
    let s = 3f64.sqrt() / spread;
    let mut ata = SMatrix::<f64, 12, 12>::zeros();
    for o in observations {
        let w = ((o.world.coords - centroid) * s).push(1.0);
        let (x, y) = (o.image.x, o.image.y);
        // Rows of x × (P X) = 0: (P₃·X) x − P₁·X = 0 and (P₃·X) y − P₂·X = 0.
        let mut r1 = SMatrix::<f64, 12, 1>::zeros();
        let mut r2 = SMatrix::<f64, 12, 1>::zeros();
        for j in 0..4 {
            r1[j] = -w[j];
            r1[8 + j] = x * w[j];
            r2[4 + j] = -w[j];
            r2[8 + j] = y * w[j];
        }
        ata += r1 * r1.transpose() + r2 * r2.transpose();
    }
    let eigen = ata.symmetric_eigen();
    let p = eigen.eigenvectors.column(eigen.eigenvalues.imin());
    let m = Matrix3::from_fn(|i, j| p[4 * i + j]);
    let t = Vector3::new(p[3], p[7], p[11]);
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let scale = svd.singular_values.mean();
    if scale <= 0.0 || !scale.is_finite() {
        return None;
    }
    let mut r = u * v_t;
    let mut t = t / scale;
    if r.determinant() < 0.0 {
        r = -r;
        t = -t;
    }
    // P acts on centred, scaled points: X' = s (X − c), so t_world = t' s... folded back:
    // R X' + t' = s R X − s R c + t' ∝ R X + (t'/s − R c).
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = t / s - (rotation * centroid);
    let pose = Isometry3::from_parts(Translation3::from(t), rotation);
    let ahead = observations
        .iter()
        .filter(|o| (pose * o.world).z > 0.0)
        .count();
    Some(pose).filter(|_| 2 * ahead >= observations.len())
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
/// six-point DLT samples, then Levenberg–Marquardt on the inliers.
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
            let chosen: Vec<Observation> = sample.iter().map(|&i| observations[i]).collect();
            dlt(&chosen)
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
    fn six_exact_points_give_the_pose() {
        let truth = camera(1);
        let pose = dlt(&observations(&truth, 6, 2)).unwrap();
        let (rot, centre) = errors(&pose, &truth);
        assert!(rot < 1e-6 && centre < 1e-6, "{rot}° {centre} m");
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
        assert!(dlt(&obs).is_none());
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
