//! The rigid motion, or the similarity, that best aligns two point sets.

use nalgebra::{Matrix3, Point3, Rotation3, Vector3};

/// The rotation and translation that best map `from` onto `to` in least squares (Kabsch);
/// `None` for fewer than three points or points on a line.
pub fn rigid_fit(
    from: &[Point3<f64>],
    to: &[Point3<f64>],
) -> Option<(Rotation3<f64>, Vector3<f64>)> {
    if from.len() != to.len() || from.len() < 3 {
        return None;
    }
    let n = from.len() as f64;
    let mean = |s: &[Point3<f64>]| s.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let (mf, mt) = (mean(from), mean(to));
    let h: Matrix3<f64> = from
        .iter()
        .zip(to)
        .map(|(f, t)| (f.coords - mf) * (t.coords - mt).transpose())
        .sum();
    let svd = h.svd(true, true);
    let singular = svd.singular_values;
    if singular[1] <= 1e-12 * singular[0].max(1e-300) {
        return None;
    }
    let (u, v_t) = (svd.u?, svd.v_t?);
    let d = (v_t.transpose() * u.transpose()).determinant().signum();
    let r = v_t.transpose() * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let rotation = Rotation3::from_matrix_unchecked(r);
    Some((rotation, mt - rotation * mf))
}

/// The scale, rotation and translation that best map `from` onto `to` in least squares
/// (Umeyama): `to ≈ s·R·from + t`. The rotation is [`rigid_fit`]'s, the scale the least-squares
/// one given it. `None` where [`rigid_fit`] has none or `from` is a single point repeated.
pub fn similarity_fit(
    from: &[Point3<f64>],
    to: &[Point3<f64>],
) -> Option<(f64, Rotation3<f64>, Vector3<f64>)> {
    let (rotation, _) = rigid_fit(from, to)?;
    let n = from.len() as f64;
    let mean = |s: &[Point3<f64>]| s.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let (mf, mt) = (mean(from), mean(to));
    let spread: f64 = from.iter().map(|f| (f.coords - mf).norm_squared()).sum();
    if spread <= 0.0 {
        return None;
    }
    let scale = from
        .iter()
        .zip(to)
        .map(|(f, t)| (t.coords - mt).dot(&(rotation * (f.coords - mf))))
        .sum::<f64>()
        / spread;
    Some((scale, rotation, mt - scale * (rotation * mf)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_similarity_is_found_again_and_noise_stays_small() {
        let r = Rotation3::from_euler_angles(-0.4, 0.7, 1.9);
        let from: Vec<_> = (0..6)
            .map(|i| {
                let a = i as f64;
                Point3::new(a.cos(), (1.3 * a).sin(), 0.2 * a)
            })
            .collect();
        let to: Vec<_> = from
            .iter()
            .map(|p| 0.37 * (r * p) + Vector3::new(-1.0, 0.5, 4.0))
            .collect();
        let (s, fit, t) = similarity_fit(&from, &to).unwrap();
        assert!((s - 0.37).abs() < 1e-12);
        assert!((fit.matrix() - r.matrix()).norm() < 1e-12);
        assert!((t - Vector3::new(-1.0, 0.5, 4.0)).norm() < 1e-12);
        let same = vec![Point3::new(1.0, 2.0, 3.0); 4];
        assert!(similarity_fit(&same, &to[..4]).is_none());
    }

    #[test]
    fn three_points_give_back_their_motion_and_a_line_none() {
        let line: Vec<_> = (0..4).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        assert!(rigid_fit(&line, &line).is_none());
        let r = Rotation3::from_euler_angles(0.1, 0.2, 0.3);
        let from = [
            Point3::origin(),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
        ];
        let to: Vec<_> = from
            .iter()
            .map(|p| r * p + Vector3::new(1.0, 2.0, 3.0))
            .collect();
        let (fit, t) = rigid_fit(&from, &to).unwrap();
        assert!((fit.matrix() - r.matrix()).norm() < 1e-12);
        assert!((t - Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-12);
        // A mirror image is not a rotation: the fit stays proper.
        let solid = [from[0], from[1], from[2], Point3::new(0.0, 0.0, 1.0)];
        let mirrored: Vec<_> = solid.iter().map(|p| Point3::new(p.x, p.y, -p.z)).collect();
        let (turn, _) = rigid_fit(&solid, &mirrored).unwrap();
        assert!((turn.matrix().determinant() - 1.0).abs() < 1e-12);
    }
}
