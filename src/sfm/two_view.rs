//! The relative pose of two calibrated views from point correspondences: Hartley's normalised
//! eight-point algorithm for the essential matrix inside RANSAC on the Sampson distance, and
//! the decomposition of the essential matrix into a rotation and a translation direction chosen
//! by cheirality (Hartley & Zisserman, *Multiple View Geometry*, 2nd ed., §11.2, §9.6, §11.4.3).
//! The same RANSAC fits the fundamental matrix to pixels, which checks the matches of two
//! photos whose focal lengths are not known yet: an essential matrix from a guessed focal
//! length holds real matches only within the guess's error, often several pixels.
//!
//! Points are *normalised image coordinates*, `K⁻¹ (u, v, 1)` without its last 1 (pixels for
//! the fundamental matrix): the camera's intrinsics are applied before this module sees them.
//! Poses follow [`crate::geometry::camera`]: OpenCV axes, and `b_from_a` maps a point's
//! coordinates in camera a's frame to camera b's, `X_b = R X_a + t`; then `x_bᵀ E x_a = 0` with
//! `E = [t]× R`. Two views fix the translation's direction only, so `t` is a unit vector.

use super::ransac::{RansacConfig, RansacError, best_model};
use nalgebra::{
    Isometry3, Matrix3, Point2, Rotation3, SMatrix, Translation3, UnitQuaternion, Vector3,
};

/// The same scene point in two views, in normalised image coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correspondence {
    /// In view a.
    pub a: Point2<f64>,
    /// In view b.
    pub b: Point2<f64>,
}

/// Two views' relative pose and the correspondences that agree with it.
#[derive(Debug, Clone, PartialEq)]
pub struct TwoView {
    /// The essential matrix, of unit Frobenius norm.
    pub essential: Matrix3<f64>,
    /// View b's frame from view a's, with a unit translation.
    pub b_from_a: Isometry3<f64>,
    /// Per correspondence: within the threshold and in front of both cameras.
    pub inliers: Vec<bool>,
    /// Median angle in degrees between the two rays of an inlier: the baseline's leverage.
    /// Near zero, the views differ by a rotation only and the translation is noise.
    pub median_parallax_deg: f64,
}

impl TwoView {
    /// Number of inliers.
    pub fn inlier_count(&self) -> usize {
        self.inliers.iter().filter(|&&i| i).count()
    }
}

/// Correspondences in one minimal sample.
const SAMPLE: usize = 8;

/// The similarity that moves `points`' centroid to the origin and their mean distance from it
/// to √2 (Hartley's normalisation), which makes the eight-point system well conditioned.
fn normalising_transform<'a>(
    points: impl Iterator<Item = &'a Point2<f64>> + Clone,
) -> Matrix3<f64> {
    let n = points.clone().count() as f64;
    let centroid = points
        .clone()
        .fold(Vector3::zeros(), |s, p| s + p.coords.push(0.0))
        / n;
    let mean_distance = points
        .map(|p| (p.coords - centroid.xy()).norm())
        .sum::<f64>()
        / n;
    let s = if mean_distance > 0.0 {
        std::f64::consts::SQRT_2 / mean_distance
    } else {
        1.0
    };
    Matrix3::new(
        s,
        0.0,
        -s * centroid.x,
        0.0,
        s,
        -s * centroid.y,
        0.0,
        0.0,
        1.0,
    )
}

/// The nearest essential matrix to `m` in the Frobenius norm: its singular values set to
/// (1, 1, 0).
fn nearest_essential(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    Some(u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.0)) * v_t)
}

/// Which epipolar matrix the eight-point algorithm fits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Epipolar {
    /// Calibrated views, normalised image coordinates: the essential matrix (two equal
    /// singular values and a zero one; five degrees of freedom).
    Essential,
    /// Uncalibrated views, pixels: the fundamental matrix (rank 2; seven degrees of freedom),
    /// which checks matches without knowing either camera's focal length.
    Fundamental,
}

/// The `kind` matrix of at least eight correspondences by the normalised eight-point
/// algorithm: the least-squares solution of `x_bᵀ M x_a = 0` in Hartley's normalised
/// coordinates, constrained there to `kind`'s form, and mapped back. `None` when the points
/// are degenerate (all on a line, say).
pub fn eight_point(pairs: &[Correspondence], kind: Epipolar) -> Option<Matrix3<f64>> {
    if pairs.len() < SAMPLE {
        return None;
    }
    let ta = normalising_transform(pairs.iter().map(|p| &p.a));
    let tb = normalising_transform(pairs.iter().map(|p| &p.b));
    // AᵀA accumulated row by row: its eigenvector of the smallest eigenvalue is the
    // least-squares M (a 9×9 problem however many points; an 8×9 A has no full SVD here).
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for p in pairs {
        let a = ta * p.a.to_homogeneous();
        let b = tb * p.b.to_homogeneous();
        let row = SMatrix::<f64, 9, 1>::from_iterator(
            [b.x, b.y, b.z]
                .into_iter()
                .flat_map(|bi| [bi * a.x, bi * a.y, bi * a.z]),
        );
        ata += row * row.transpose();
    }
    let eigen = ata.symmetric_eigen();
    let smallest = eigen.eigenvalues.imin();
    let m = Matrix3::from_row_slice(eigen.eigenvectors.column(smallest).as_slice());
    let m = match kind {
        // The normalisation is not a rotation, so the essential form is imposed after it is
        // undone; the rank of F is imposed where the entries are balanced (Hartley).
        Epipolar::Essential => nearest_essential(&(tb.transpose() * m * ta))?,
        Epipolar::Fundamental => tb.transpose() * nearest_rank_two(&m)? * ta,
    };
    let m = m / m.norm();
    m.iter().all(|v| v.is_finite()).then_some(m)
}

/// The fundamental matrix of two cameras with intrinsics `ka` and `kb` and `b_from_a`:
/// `F = K_b⁻ᵀ [t]× R K_a⁻¹`, so that `x_bᵀ F x_a = 0` for the pixels of one point (not
/// normalised: the translation's length does not change which pixels it relates).
pub fn fundamental_from_cameras(
    ka: &Matrix3<f64>,
    kb: &Matrix3<f64>,
    b_from_a: &Isometry3<f64>,
) -> Option<Matrix3<f64>> {
    let e = b_from_a.translation.vector.cross_matrix() * b_from_a.rotation.to_rotation_matrix();
    Some(kb.try_inverse()?.transpose() * e * ka.try_inverse()?)
}

/// The essential matrix of two cameras with intrinsics `ka` and `kb` whose fundamental
/// matrix is `f`: `E = K_bᵀ F K_a`, made the nearest essential matrix (of unit norm).
pub fn essential_from_fundamental(
    f: &Matrix3<f64>,
    ka: &Matrix3<f64>,
    kb: &Matrix3<f64>,
) -> Option<Matrix3<f64>> {
    let e = nearest_essential(&(kb.transpose() * f * ka))?;
    let e = e / e.norm();
    e.iter().all(|v| v.is_finite()).then_some(e)
}

/// The nearest rank-2 matrix to `m`: its smallest singular value set to zero.
fn nearest_rank_two(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let s = svd.singular_values;
    Some(u * Matrix3::from_diagonal(&Vector3::new(s[0], s[1], 0.0)) * v_t)
}

/// The Sampson distance of a correspondence to `e`: the first-order approximation of its
/// geometric distance to the epipolar constraint, in normalised image units.
pub fn sampson_distance(e: &Matrix3<f64>, pair: &Correspondence) -> f64 {
    let a = pair.a.to_homogeneous();
    let b = pair.b.to_homogeneous();
    let ea = e * a;
    let etb = e.transpose() * b;
    let residual = b.dot(&ea);
    let gradient = ea.x * ea.x + ea.y * ea.y + etb.x * etb.x + etb.y * etb.y;
    if gradient > 0.0 {
        residual.abs() / gradient.sqrt()
    } else {
        f64::INFINITY
    }
}

/// The four `(R, t)` that an essential matrix allows: two rotations, and `t` up to sign.
pub fn decompose(e: &Matrix3<f64>) -> Option<[(Rotation3<f64>, Vector3<f64>); 4]> {
    let svd = e.svd(true, true);
    let (mut u, mut v_t) = (svd.u?, svd.v_t?);
    // The third singular value is zero, so flipping U's or V's last column changes nothing but
    // makes both proper rotations.
    if u.determinant() < 0.0 {
        u.column_mut(2).neg_mut();
    }
    if v_t.determinant() < 0.0 {
        v_t.row_mut(2).neg_mut();
    }
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let r1 = Rotation3::from_matrix_unchecked(u * w * v_t);
    let r2 = Rotation3::from_matrix_unchecked(u * w.transpose() * v_t);
    let t: Vector3<f64> = u.column(2).into();
    Some([(r1, t), (r1, -t), (r2, t), (r2, -t)])
}

/// Depths along both rays of a correspondence seen from `(r, t)`: the least-squares `(λa, λb)`
/// of `λb x_b = λa R x_a + t`, or `None` for parallel rays.
fn depths(r: &Rotation3<f64>, t: &Vector3<f64>, pair: &Correspondence) -> Option<(f64, f64)> {
    let ra = r * pair.a.to_homogeneous();
    let b = pair.b.to_homogeneous();
    // Normal equations of [Ra, −b] (λa, λb)ᵀ = −t.
    let (aa, ab, bb) = (ra.dot(&ra), -ra.dot(&b), b.dot(&b));
    let det = aa * bb - ab * ab;
    if det.abs() <= 1e-12 * aa * bb {
        return None;
    }
    let (ra_t, b_t) = (-ra.dot(t), b.dot(t));
    Some(((bb * ra_t - ab * b_t) / det, (aa * b_t - ab * ra_t) / det))
}

/// The angle in degrees between a correspondence's two rays, both in view b's frame.
fn parallax_deg(r: &Rotation3<f64>, pair: &Correspondence) -> f64 {
    let ra = r * pair.a.to_homogeneous();
    ra.angle(&pair.b.to_homogeneous()).to_degrees()
}

fn in_front(r: &Rotation3<f64>, t: &Vector3<f64>, pair: &Correspondence) -> bool {
    depths(r, t, pair).is_some_and(|(da, db)| da > 0.0 && db > 0.0)
}

/// The decomposition of `e` that puts the most of `pairs` in front of both cameras.
fn choose_pose(
    e: &Matrix3<f64>,
    pairs: &[&Correspondence],
) -> Option<(Rotation3<f64>, Vector3<f64>)> {
    decompose(e)?
        .into_iter()
        .max_by_key(|(r, t)| pairs.iter().filter(|p| in_front(r, t, p)).count())
}

/// The correspondences within `threshold` of `e`.
fn consensus(e: &Matrix3<f64>, pairs: &[Correspondence], threshold: f64) -> Vec<bool> {
    pairs
        .iter()
        .map(|p| sampson_distance(e, p) < threshold)
        .collect()
}

/// An epipolar matrix and the correspondences within the threshold of it.
#[derive(Debug, Clone, PartialEq)]
pub struct Consensus {
    /// The matrix, of unit Frobenius norm.
    pub matrix: Matrix3<f64>,
    /// Per correspondence: its Sampson distance is under the threshold.
    pub inliers: Vec<bool>,
}

impl Consensus {
    /// Number of inliers.
    pub fn inlier_count(&self) -> usize {
        self.inliers.iter().filter(|&&i| i).count()
    }
}

/// The `kind` matrix that the most of `pairs` agree with (some may be wrong): RANSAC over
/// eight-point samples, adaptive in the number of samples, then the matrix refitted to every
/// inlier (twice, as the refit's consensus can grow). For [`Epipolar::Fundamental`] the pairs
/// are pixels and the threshold pixels; this is the geometric check of a photo pair's matches.
pub fn ransac(
    pairs: &[Correspondence],
    config: &RansacConfig,
    kind: Epipolar,
) -> Result<Consensus, RansacError> {
    if let Some(i) = pairs
        .iter()
        .position(|p| !(p.a.coords.iter().chain(&p.b.coords)).all(|v| v.is_finite()))
    {
        return Err(RansacError::NotFinite(i));
    }
    let needed = config.min_inliers.max(SAMPLE);
    if pairs.len() < needed {
        return Err(RansacError::TooFew {
            given: pairs.len(),
            needed,
        });
    }
    let best = best_model(
        pairs.len(),
        SAMPLE,
        config,
        |sample| {
            let chosen: Vec<Correspondence> = sample.iter().map(|&i| pairs[i]).collect();
            eight_point(&chosen, kind)
        },
        |m| {
            consensus(m, pairs, config.threshold)
                .iter()
                .filter(|&&i| i)
                .count()
        },
    );
    let no_consensus = |inliers| RansacError::NoConsensus {
        inliers,
        given: pairs.len(),
        needed,
    };
    let (mut matrix, _) = best.ok_or_else(|| no_consensus(0))?;
    for _ in 0..2 {
        let inliers: Vec<Correspondence> = pairs
            .iter()
            .zip(consensus(&matrix, pairs, config.threshold))
            .filter_map(|(p, i)| i.then_some(*p))
            .collect();
        match eight_point(&inliers, kind) {
            Some(refit) => matrix = refit,
            None => break,
        }
    }
    let found = Consensus {
        inliers: consensus(&matrix, pairs, config.threshold),
        matrix,
    };
    match found.inlier_count() {
        n if n < needed => Err(no_consensus(n)),
        _ => Ok(found),
    }
}

/// The pose an essential matrix `e` gives `pairs` (normalised coordinates): of its four
/// decompositions, the one that puts the most of the `agreeing` pairs in front of both
/// cameras; the inliers are those of them it puts in front.
pub fn relative_pose(
    e: &Matrix3<f64>,
    pairs: &[Correspondence],
    agreeing: &[bool],
) -> Option<TwoView> {
    let candidates: Vec<&Correspondence> = pairs
        .iter()
        .zip(agreeing)
        .filter_map(|(p, &i)| i.then_some(p))
        .collect();
    let (r, t) = choose_pose(e, &candidates)?;
    let inliers: Vec<bool> = pairs
        .iter()
        .zip(agreeing)
        .map(|(p, &i)| i && in_front(&r, &t, p))
        .collect();
    with_inliers(*e, r, t, pairs, inliers)
}

/// Of candidate poses `(R, t̂)` of view b from view a, the one that the most of `pairs`
/// (normalised coordinates) agree with: within `threshold` (Sampson distance) of its essential
/// matrix `[t̂]× R` and in front of both cameras. The candidates may come from several models
/// (an essential matrix's four, a plane's eight): the correspondences off the plane, which a
/// plane's wrong candidates cannot explain, decide between them. So where `on_plane` marks the
/// pairs a plane explains, the pairs off it are counted first and all of them only break ties:
/// a plane's two decompositions in front of the cameras both explain its own pairs, and
/// counted on all, noise picked the wrong one (rendered photos 26° apart, mostly floor: 209
/// pairs for a pose 7° off against 186 for the right one).
pub fn best_pose(
    candidates: &[(Rotation3<f64>, Vector3<f64>)],
    pairs: &[Correspondence],
    threshold: f64,
    on_plane: Option<&[bool]>,
) -> Option<TwoView> {
    let (e, r, t, inliers) = candidates
        .iter()
        .map(|(r, t)| {
            let e = t.cross_matrix() * r.matrix();
            let inliers: Vec<bool> = pairs
                .iter()
                .map(|p| sampson_distance(&e, p) < threshold && in_front(r, t, p))
                .collect();
            (e, *r, *t, inliers)
        })
        .max_by_key(|(.., inliers)| {
            let off_plane = on_plane.map_or(0, |plane| {
                inliers
                    .iter()
                    .zip(plane)
                    .filter(|&(&i, &p)| i && !p)
                    .count()
            });
            (off_plane, inliers.iter().filter(|&&i| i).count())
        })?;
    with_inliers(e, r, t, pairs, inliers)
}

/// The [`TwoView`] of a chosen pose and its inliers (`None` without inliers).
fn with_inliers(
    essential: Matrix3<f64>,
    r: Rotation3<f64>,
    t: Vector3<f64>,
    pairs: &[Correspondence],
    inliers: Vec<bool>,
) -> Option<TwoView> {
    let mut parallax: Vec<f64> = pairs
        .iter()
        .zip(&inliers)
        .filter(|(_, i)| **i)
        .map(|(p, _)| parallax_deg(&r, p))
        .collect();
    parallax.sort_by(f64::total_cmp);
    let median_parallax_deg = *parallax.get(parallax.len() / 2)?;
    Some(TwoView {
        essential,
        b_from_a: Isometry3::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_rotation_matrix(&r),
        ),
        inliers,
        median_parallax_deg,
    })
}

/// The relative pose of two calibrated views from `pairs` (normalised coordinates, some of
/// which may be wrong): [`ransac`] for the essential matrix, then [`relative_pose`].
pub fn estimate(pairs: &[Correspondence], config: &RansacConfig) -> Result<TwoView, RansacError> {
    let found = ransac(pairs, config, Epipolar::Essential)?;
    let needed = config.min_inliers.max(SAMPLE);
    let no_consensus = |inliers| RansacError::NoConsensus {
        inliers,
        given: pairs.len(),
        needed,
    };
    let pose =
        relative_pose(&found.matrix, pairs, &found.inliers).ok_or_else(|| no_consensus(0))?;
    match pose.inlier_count() {
        n if n < needed => Err(no_consensus(n)),
        _ => Ok(pose),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Vector2};
    use proptest::prelude::*;
    use rand::rngs::Xoshiro256PlusPlus;
    use rand::{RngExt, SeedableRng};

    /// Points in a 2 m box 4 m in front of camera a, seen by a and by `b_from_a`.
    fn scene(b_from_a: &Isometry3<f64>, n: usize, seed: u64) -> Vec<Correspondence> {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        let mut pairs = Vec::new();
        while pairs.len() < n {
            let p = Point3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(3.0..5.0),
            );
            let q = b_from_a * p;
            if q.z > 0.1 {
                pairs.push(Correspondence {
                    a: Point2::new(p.x / p.z, p.y / p.z),
                    b: Point2::new(q.x / q.z, q.y / q.z),
                });
            }
        }
        pairs
    }

    fn pose(axis: Vector3<f64>, angle_deg: f64, t: Vector3<f64>) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_scaled_axis(axis.normalize() * angle_deg.to_radians()),
        )
    }

    fn rotation_error_deg(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
        a.rotation.angle_to(&b.rotation).to_degrees()
    }

    fn direction_error_deg(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
        a.translation
            .vector
            .angle(&b.translation.vector)
            .to_degrees()
    }

    #[test]
    fn the_essential_matrix_of_a_sideways_step_is_its_cross_product_matrix() {
        // R = I, t = (1, 0, 0): E = [t]× = [[0,0,0],[0,0,−1],[0,1,0]] up to scale and sign, and
        // x_bᵀ E x_a = y_a − y_b: corresponding points share their row.
        let truth = pose(Vector3::y(), 0.0, Vector3::x());
        let e = eight_point(&scene(&truth, 20, 1), Epipolar::Essential).unwrap();
        let expected = Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0);
        let e: Matrix3<f64> = e / e.norm() * expected.norm();
        let err = (e - expected).norm().min((e + expected).norm());
        assert!(err < 1e-9, "{e}");
    }

    #[test]
    fn the_fundamental_matrix_of_two_cameras_is_what_their_pixels_fit() {
        // Pixels of exact correspondences through two intrinsics matrices: the eight-point
        // fundamental matrix of those pixels is the cameras' own, up to scale and sign, and
        // every pair lies on its epipolar line.
        let b_from_a = pose(
            Vector3::new(0.3, 1.0, -0.2),
            25.0,
            Vector3::new(1.0, 0.1, 0.2),
        );
        let ka = Matrix3::new(700.0, 0.0, 400.0, 0.0, 700.0, 300.0, 0.0, 0.0, 1.0);
        let kb = Matrix3::new(520.0, 0.0, 310.0, 0.0, 520.0, 250.0, 0.0, 0.0, 1.0);
        let pixel = |k: &Matrix3<f64>, p: Point2<f64>| {
            let h = k * p.to_homogeneous();
            Point2::new(h.x / h.z, h.y / h.z)
        };
        let pairs: Vec<Correspondence> = scene(&b_from_a, 30, 4)
            .iter()
            .map(|c| Correspondence {
                a: pixel(&ka, c.a),
                b: pixel(&kb, c.b),
            })
            .collect();
        let f = fundamental_from_cameras(&ka, &kb, &b_from_a).unwrap();
        let fitted = eight_point(&pairs, Epipolar::Fundamental).unwrap();
        let (f, fitted) = (f / f.norm(), fitted / fitted.norm());
        assert!(
            (f - fitted).norm().min((f + fitted).norm()) < 1e-6,
            "{f} vs {fitted}"
        );
        for p in &pairs {
            assert!(sampson_distance(&f, p) < 1e-9);
        }
        // A pixel of b moved 10 px along its epipolar line's normal is off it.
        let line = f * pairs[0].a.to_homogeneous();
        let normal = Vector2::new(line.x, line.y).normalize();
        let moved = Correspondence {
            b: pairs[0].b + 10.0 * normal,
            ..pairs[0]
        };
        assert!(sampson_distance(&f, &moved) > 5.0);
        // A singular intrinsics matrix has no fundamental matrix.
        assert!(fundamental_from_cameras(&Matrix3::zeros(), &kb, &b_from_a).is_none());
    }

    #[test]
    fn the_pairs_off_a_plane_decide_between_candidates() {
        // Two candidates: the truth, and one 7° off that more of the plane's pairs happen to
        // fit (as noise lets a plane's wrong decomposition do). Counted on all pairs the wrong
        // one wins; counted first on the pairs off the plane, which only the truth explains,
        // the truth does, and without a plane the count on all stands.
        let truth = pose(Vector3::y(), 26.0, Vector3::new(-0.5, 0.0, 0.1));
        let wrong = pose(
            Vector3::new(0.1, 1.0, 0.0),
            19.0,
            Vector3::new(-0.5, 0.1, 0.0),
        );
        let mut pairs = scene(&wrong, 60, 1);
        pairs.extend(scene(&truth, 45, 2));
        let on_plane: Vec<bool> = (0..pairs.len()).map(|i| i < 90).collect();
        let candidates: Vec<(Rotation3<f64>, Vector3<f64>)> = [truth, wrong]
            .iter()
            .map(|p| {
                (
                    p.rotation.to_rotation_matrix(),
                    p.translation.vector.normalize(),
                )
            })
            .collect();
        let by_all = best_pose(&candidates, &pairs, 1e-3, None).unwrap();
        assert!(rotation_error_deg(&by_all.b_from_a, &wrong) < 1e-6);
        let by_off_plane = best_pose(&candidates, &pairs, 1e-3, Some(&on_plane)).unwrap();
        assert!(rotation_error_deg(&by_off_plane.b_from_a, &truth) < 1e-6);
        assert!(direction_error_deg(&by_off_plane.b_from_a, &truth) < 1e-6);
    }

    #[test]
    fn exact_correspondences_give_back_the_pose() {
        let truth = pose(
            Vector3::new(0.2, 1.0, 0.1),
            30.0,
            Vector3::new(-1.0, 0.1, 0.3).normalize(),
        );
        let pairs = scene(&truth, 40, 2);
        let e = eight_point(&pairs, Epipolar::Essential).unwrap();
        for p in &pairs {
            assert!(sampson_distance(&e, p) < 1e-10);
        }
        let found = estimate(&pairs, &RansacConfig::pixels(1.0, 500.0)).unwrap();
        assert_eq!(found.inlier_count(), pairs.len());
        assert!(rotation_error_deg(&found.b_from_a, &truth) < 1e-7);
        assert!(direction_error_deg(&found.b_from_a, &truth) < 1e-7);
        assert!(
            found.median_parallax_deg > 5.0,
            "{}",
            found.median_parallax_deg
        );
    }

    #[test]
    fn noise_and_a_third_of_wrong_matches_still_give_the_pose_within_half_a_degree() {
        // A 500 px focal length: 0.5 px of noise, and a third of the matches anywhere in the
        // image; RANSAC at 2 px.
        let truth = pose(
            Vector3::new(0.0, 1.0, 0.2),
            -25.0,
            Vector3::new(1.0, 0.0, 0.4).normalize(),
        );
        let mut pairs = scene(&truth, 150, 3);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(4);
        let noise = 0.5 / 500.0;
        let mut wrong = vec![false; pairs.len()];
        for (i, p) in pairs.iter_mut().enumerate() {
            if i % 3 == 0 {
                p.b = Point2::new(rng.random_range(-0.6..0.6), rng.random_range(-0.45..0.45));
                wrong[i] = true;
            }
            p.a.x += rng.random_range(-noise..noise);
            p.b.y += rng.random_range(-noise..noise);
        }
        let found = estimate(&pairs, &RansacConfig::pixels(2.0, 500.0)).unwrap();
        assert!(rotation_error_deg(&found.b_from_a, &truth) < 0.5);
        assert!(direction_error_deg(&found.b_from_a, &truth) < 2.0);
        let kept_right = found
            .inliers
            .iter()
            .zip(&wrong)
            .filter(|(i, w)| **i && !**w)
            .count();
        let kept_wrong = found
            .inliers
            .iter()
            .zip(&wrong)
            .filter(|(i, w)| **i && **w)
            .count();
        assert!(kept_right >= 95, "{kept_right} of 100 right matches kept");
        assert!(kept_wrong <= 3, "{kept_wrong} of 50 wrong matches kept");
    }

    #[test]
    fn a_rotation_alone_shows_as_no_parallax() {
        // The camera turns on the spot: every translation fits, and the parallax says so.
        let truth = pose(Vector3::y(), 20.0, Vector3::zeros());
        let pairs = scene(&truth, 60, 5);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(6);
        let noisy: Vec<Correspondence> = pairs
            .iter()
            .map(|p| Correspondence {
                a: p.a,
                b: p.b + Vector2::new(rng.random_range(-1e-3..1e-3), rng.random_range(-1e-3..1e-3)),
            })
            .collect();
        if let Ok(found) = estimate(&noisy, &RansacConfig::pixels(1.0, 500.0)) {
            assert!(
                found.median_parallax_deg < 0.5,
                "{}",
                found.median_parallax_deg
            );
        }
    }

    #[test]
    fn too_few_unrelated_or_broken_correspondences_are_refused() {
        let truth = pose(Vector3::y(), 10.0, Vector3::x());
        let pairs = scene(&truth, 7, 7);
        assert_eq!(
            estimate(&pairs, &RansacConfig::pixels(1.0, 500.0)),
            Err(RansacError::TooFew {
                given: 7,
                needed: 15
            })
        );
        assert!(eight_point(&pairs, Epipolar::Essential).is_none());
        // Two unrelated images: matches are random pairs of points.
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(8);
        let random: Vec<Correspondence> = (0..100)
            .map(|_| Correspondence {
                a: Point2::new(rng.random_range(-0.6..0.6), rng.random_range(-0.45..0.45)),
                b: Point2::new(rng.random_range(-0.6..0.6), rng.random_range(-0.45..0.45)),
            })
            .collect();
        let config = RansacConfig {
            min_inliers: 40,
            ..RansacConfig::pixels(1.0, 500.0)
        };
        assert!(matches!(
            estimate(&random, &config),
            Err(RansacError::NoConsensus { .. })
        ));
        // Every point the same: no direction is determined, and nothing panics.
        let same = vec![
            Correspondence {
                a: Point2::new(0.1, 0.2),
                b: Point2::new(0.1, 0.2),
            };
            30
        ];
        assert!(estimate(&same, &RansacConfig::pixels(1.0, 500.0)).is_err());
        let mut broken = scene(&truth, 20, 9);
        broken[4].b.x = f64::NAN;
        assert_eq!(
            estimate(&broken, &RansacConfig::pixels(1.0, 500.0)),
            Err(RansacError::NotFinite(4))
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// Any rotation up to 60° and any baseline direction: exact matches give the pose back.
        #[test]
        fn random_poses_are_recovered(
            axis in (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0),
            angle in -60.0f64..60.0,
            t in (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0),
            seed in 0u64..1000,
        ) {
            let axis = Vector3::new(axis.0, axis.1, axis.2);
            let t = Vector3::new(t.0, t.1, t.2);
            prop_assume!(axis.norm() > 0.1 && t.norm() > 0.2);
            let truth = pose(axis, angle, t.normalize());
            let pairs = scene(&truth, 30, seed);
            let found = estimate(&pairs, &RansacConfig::pixels(0.5, 500.0)).unwrap();
            prop_assert!(rotation_error_deg(&found.b_from_a, &truth) < 1e-5);
            prop_assert!(direction_error_deg(&found.b_from_a, &truth) < 1e-5);
        }
    }
}
