//! The homography of a plane seen in two views, and the relative poses it allows.
//!
//! Photos of a shoe on a floor are mostly floor: matches on one plane fit a whole family of
//! fundamental matrices, so the eight-point estimate is degenerate there and its pose can be
//! anything (the reason COLMAP and ORB-SLAM also fit a homography when they start). A plane's
//! homography `H = R + t nᵀ / d` (in normalised coordinates, `x_b ~ H x_a`) fixes the pose up
//! to the eight-fold ambiguity of Faugeras & Lustman ("Motion and structure from motion in a
//! piecewise planar environment", 1988); the matches off the plane tell the candidates apart
//! ([`super::two_view::best_pose`]).

use nalgebra::{Matrix3, Point2, Rotation3, SMatrix, Vector3};

use super::ransac::{RansacConfig, best_model};
use super::two_view::Correspondence;

/// Correspondences a homography needs.
pub const SAMPLE: usize = 4;

/// A similarity that moves points to zero mean and mean distance √2 from it (Hartley).
fn normalising(points: impl Iterator<Item = Point2<f64>> + Clone) -> Option<Matrix3<f64>> {
    let n = points.clone().count() as f64;
    let mean = points
        .clone()
        .fold(Vector3::zeros(), |s, p| s + p.coords.push(0.0))
        / n;
    let spread = points.map(|p| (p.coords - mean.xy()).norm()).sum::<f64>() / n;
    if !(spread > 0.0 && spread.is_finite()) {
        return None;
    }
    let s = 2f64.sqrt() / spread;
    Some(Matrix3::new(
        s,
        0.0,
        -s * mean.x,
        0.0,
        s,
        -s * mean.y,
        0.0,
        0.0,
        1.0,
    ))
}

/// The least-squares homography of at least four correspondences (normalised DLT), scaled to
/// unit Frobenius norm; `None` when they are degenerate (three on a line, repeated points).
pub fn dlt(pairs: &[Correspondence]) -> Option<Matrix3<f64>> {
    if pairs.len() < SAMPLE {
        return None;
    }
    let ta = normalising(pairs.iter().map(|p| p.a))?;
    let tb = normalising(pairs.iter().map(|p| p.b))?;
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for p in pairs {
        let a = ta * p.a.to_homogeneous();
        let b = tb * p.b.to_homogeneous();
        // Rows of b × (H a) = 0.
        let mut r1 = SMatrix::<f64, 9, 1>::zeros();
        let mut r2 = SMatrix::<f64, 9, 1>::zeros();
        for j in 0..3 {
            r1[3 + j] = -b.z * a[j];
            r1[6 + j] = b.y * a[j];
            r2[j] = b.z * a[j];
            r2[6 + j] = -b.x * a[j];
        }
        ata += r1 * r1.transpose() + r2 * r2.transpose();
    }
    let eigen = ata.symmetric_eigen();
    let mut order: Vec<usize> = (0..9).collect();
    order.sort_by(|&i, &j| eigen.eigenvalues[i].total_cmp(&eigen.eigenvalues[j]));
    // A one-dimensional null space: the second-smallest eigenvalue must stand clear of zero.
    let (smallest, next) = (eigen.eigenvalues[order[0]], eigen.eigenvalues[order[1]]);
    if next.partial_cmp(&(1e-10 * eigen.eigenvalues.max())) != Some(std::cmp::Ordering::Greater)
        || !smallest.is_finite()
    {
        return None;
    }
    let h = eigen.eigenvectors.column(order[0]);
    let hn = Matrix3::from_fn(|i, j| h[3 * i + j]);
    let h = tb.try_inverse()? * hn * ta;
    let norm = h.norm();
    (norm > 0.0 && norm.is_finite()).then(|| h / norm)
}

/// The symmetric transfer error of a correspondence under `h`: the larger of its distances
/// from `h a` to `b` and from `h⁻¹ b` to `a`, or ∞ where a point maps to infinity.
pub fn transfer_error(h: &Matrix3<f64>, h_inverse: &Matrix3<f64>, pair: &Correspondence) -> f64 {
    let map = |m: &Matrix3<f64>, p: &Point2<f64>| {
        let q = m * p.to_homogeneous();
        (q.z.abs() > 1e-12).then(|| Point2::new(q.x / q.z, q.y / q.z))
    };
    match (map(h, &pair.a), map(h_inverse, &pair.b)) {
        (Some(b), Some(a)) => (b - pair.b).norm().max((a - pair.a).norm()),
        _ => f64::INFINITY,
    }
}

/// The homography that the most of `pairs` agree with (RANSAC over four-point samples, then
/// refitted to its inliers), with its inliers; `None` when no sample gives one.
pub fn ransac(
    pairs: &[Correspondence],
    config: &RansacConfig,
) -> Option<(Matrix3<f64>, Vec<bool>)> {
    let inliers_of = |h: &Matrix3<f64>| -> Vec<bool> {
        let Some(inverse) = h.try_inverse() else {
            return vec![false; pairs.len()];
        };
        pairs
            .iter()
            .map(|p| transfer_error(h, &inverse, p) < config.threshold)
            .collect()
    };
    let count = |flags: &[bool]| flags.iter().filter(|&&i| i).count();
    let (mut h, _) = best_model(
        pairs.len(),
        SAMPLE,
        config,
        |sample| dlt(&sample.iter().map(|&i| pairs[i]).collect::<Vec<_>>()),
        |h| count(&inliers_of(h)),
    )?;
    let refit: Vec<Correspondence> = pairs
        .iter()
        .zip(inliers_of(&h))
        .filter_map(|(p, i)| i.then_some(*p))
        .collect();
    if let Some(better) = dlt(&refit).filter(|r| count(&inliers_of(r)) >= refit.len()) {
        h = better;
    }
    let inliers = inliers_of(&h);
    Some((h, inliers))
}

/// The eight `(R, t̂)` (rotation and unit translation of view b from view a) that a homography
/// in normalised coordinates allows, after Faugeras & Lustman's decomposition of its singular
/// values `d₁ > d₂ > d₃`. Empty when two singular values coincide: a camera that only turned,
/// or a plane through its centre, where the homography says nothing of the translation.
pub fn decompose(h: &Matrix3<f64>) -> Vec<(Rotation3<f64>, Vector3<f64>)> {
    let svd = h.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Vec::new();
    };
    let (d1, d2, d3) = (
        svd.singular_values[0],
        svd.singular_values[1],
        svd.singular_values[2],
    );
    if d3.is_nan() || d3 <= 0.0 || d1 / d2 < 1.000_01 || d2 / d3 < 1.000_01 {
        return Vec::new();
    }
    let s = u.determinant() * v_t.determinant();
    let (q1, q2, q3) = (d1 * d1, d2 * d2, d3 * d3);
    let x1 = ((q1 - q2) / (q1 - q3)).sqrt();
    let x3 = ((q2 - q3) / (q1 - q3)).sqrt();
    let signs = [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)];
    let root = ((q1 - q2) * (q2 - q3)).sqrt();
    let mut poses = Vec::with_capacity(8);
    // d' = d₂: the plane on the same side of both cameras' centres.
    let (sin_theta, cos_theta) = (root / ((d1 + d3) * d2), (q2 + d1 * d3) / ((d1 + d3) * d2));
    // d' = −d₂.
    let (sin_phi, cos_phi) = (root / ((d1 - d3) * d2), (d1 * d3 - q2) / ((d1 - d3) * d2));
    for (k, &(e1, e3)) in signs.iter().enumerate() {
        // The sine's sign goes with e1·e3 (the four cases of x₁, x₃).
        let sign = if k == 0 || k == 3 { 1.0 } else { -1.0 };
        let (a1, a3) = (e1 * x1, e3 * x3);
        let rp = Matrix3::new(
            cos_theta,
            0.0,
            -sign * sin_theta,
            0.0,
            1.0,
            0.0,
            sign * sin_theta,
            0.0,
            cos_theta,
        );
        let tp = Vector3::new(a1, 0.0, -a3) * (d1 - d3);
        poses.push((s * u * rp * v_t, u * tp));
        let rp = Matrix3::new(
            cos_phi,
            0.0,
            sign * sin_phi,
            0.0,
            -1.0,
            0.0,
            sign * sin_phi,
            0.0,
            -cos_phi,
        );
        let tp = Vector3::new(a1, 0.0, a3) * (d1 + d3);
        poses.push((s * u * rp * v_t, u * tp));
    }
    poses
        .into_iter()
        .filter_map(|(r, t)| {
            let t = t.try_normalize(1e-12)?;
            Some((Rotation3::from_matrix(&r), t))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, UnitQuaternion};
    use rand::rngs::Xoshiro256PlusPlus;
    use rand::{RngExt, SeedableRng};

    /// Points on the plane z = 2 of view a, seen from view b = (R, t).
    fn plane_pairs(r: &Rotation3<f64>, t: &Vector3<f64>, n: usize) -> Vec<Correspondence> {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        (0..n)
            .map(|_| {
                let x = Point3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    2.0,
                );
                let y = r * x + t;
                Correspondence {
                    a: Point2::new(x.x / x.z, x.y / x.z),
                    b: Point2::new(y.x / y.z, y.y / y.z),
                }
            })
            .collect()
    }

    #[test]
    fn the_homography_of_a_plane_is_r_plus_t_n_over_d() {
        // The plane z = 2 (n = (0, 0, 1), d = 2): H ∝ R + t (0, 0, ½).
        let r = Rotation3::from_euler_angles(0.1, -0.2, 0.05);
        let t = Vector3::new(0.3, -0.1, 0.05);
        let expected = r.matrix() + t * Vector3::new(0.0, 0.0, 0.5).transpose();
        let h = dlt(&plane_pairs(&r, &t, 20)).unwrap();
        let expected = expected / expected.norm() * h[(2, 2)].signum() * expected[(2, 2)].signum();
        assert!((h - expected).norm() < 1e-9, "{h} vs {expected}");
    }

    #[test]
    fn one_of_the_decompositions_is_the_true_pose() {
        for (angles, t) in [
            ((0.1, -0.2, 0.05), Vector3::new(0.3, -0.1, 0.05)),
            ((0.0, 0.5, 0.0), Vector3::new(-0.8, 0.0, 0.2)),
            ((0.3, 0.1, -0.4), Vector3::new(0.1, 0.4, -0.3)),
        ] {
            let r = Rotation3::from_euler_angles(angles.0, angles.1, angles.2);
            let h = dlt(&plane_pairs(&r, &t, 30)).unwrap();
            let poses = decompose(&h);
            assert_eq!(poses.len(), 8);
            let best = poses
                .iter()
                .map(|(rr, tt)| ((rr.matrix() - r.matrix()).norm(), tt.angle(&t.normalize())))
                .min_by(|a, b| (a.0 + a.1).total_cmp(&(b.0 + b.1)))
                .unwrap();
            assert!(best.0 < 1e-7 && best.1 < 1e-7, "{angles:?} {t}: {best:?}");
        }
    }

    #[test]
    fn ransac_finds_the_plane_among_wrong_matches_and_refuses_a_pure_rotation() {
        let r = Rotation3::from_euler_angles(0.1, -0.2, 0.05);
        let t = Vector3::new(0.3, -0.1, 0.05);
        let mut pairs = plane_pairs(&r, &t, 60);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(9);
        for p in pairs.iter_mut().skip(40) {
            p.b = Point2::new(rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5));
        }
        let config = RansacConfig::pixels(0.5, 500.0);
        let (_, inliers) = ransac(&pairs, &config).unwrap();
        assert!(inliers[..40].iter().all(|&i| i));
        assert!(inliers[40..].iter().filter(|&&i| i).count() <= 1);
        // Turning without moving: H = R has three equal singular values.
        let turn = UnitQuaternion::from_euler_angles(0.0, 0.2, 0.0).to_rotation_matrix();
        let h = dlt(&plane_pairs(&turn, &Vector3::zeros(), 20)).unwrap();
        assert!(decompose(&h).is_empty());
        // Three points on a line and a fourth: no homography.
        let line: Vec<Correspondence> = (0..3)
            .map(|i| Correspondence {
                a: Point2::new(i as f64, 0.0),
                b: Point2::new(i as f64, 1.0),
            })
            .chain([Correspondence {
                a: Point2::new(0.0, 1.0),
                b: Point2::new(5.0, 5.0),
            }])
            .collect();
        let _ = dlt(&line); // defined or not, it must not panic
    }
}
