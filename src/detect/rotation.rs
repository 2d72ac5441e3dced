//! In-plane rotations of the model input, for detection at any roll with a network that learnt
//! mostly upright views: the annotated views are embedded at several rotations and averaged,
//! and each image is decoded at the same rotations, keeping the most confident answer
//! ([`super::Detector::with_rotations`]).
//!
//! Rotations turn about the input's centre `((w − 1)/2, (h − 1)/2)` in pixel-centre
//! coordinates (x right, y down, so a positive angle turns clockwise on screen).

use nalgebra::Point2;

/// The angles of `n` rotations evenly around the circle, radians, the first 0.
pub fn angles(n: usize) -> Vec<f64> {
    (0..n.max(1))
        .map(|j| std::f64::consts::TAU * j as f64 / n.max(1) as f64)
        .collect()
}

/// Where the feature at `p` of a `w × h` image lands once the image is rotated by `angle`.
pub fn rotate_point(p: Point2<f64>, w: usize, h: usize, angle: f64) -> Point2<f64> {
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let (s, c) = angle.sin_cos();
    let (dx, dy) = (p.x - cx, p.y - cy);
    Point2::new(cx + c * dx - s * dy, cy + s * dx + c * dy)
}

/// The bilinear value of `plane` (`w × h`, row-major, pixel centres at integers) at `p`, a
/// neighbour outside the plane counting as `fill`.
pub fn bilinear_or(plane: &[f32], w: usize, h: usize, p: Point2<f64>, fill: f32) -> f32 {
    let at = |x: i64, y: i64| {
        if (0..w as i64).contains(&x) && (0..h as i64).contains(&y) {
            plane[y as usize * w + x as usize]
        } else {
            fill
        }
    };
    let (x0, y0) = (p.x.floor(), p.y.floor());
    let (fx, fy) = ((p.x - x0) as f32, (p.y - y0) as f32);
    let (x0, y0) = (x0 as i64, y0 as i64);
    let top = at(x0, y0) * (1.0 - fx) + at(x0 + 1, y0) * fx;
    let bottom = at(x0, y0 + 1) * (1.0 - fx) + at(x0 + 1, y0 + 1) * fx;
    top * (1.0 - fy) + bottom * fy
}

/// `plane` (`w × h`, row-major) rotated by `angle`: each output pixel takes the bilinear value
/// of the input where [`rotate_point`] by `−angle` sends it, and `fill` where that lies outside.
pub fn rotate_plane(plane: &[f32], w: usize, h: usize, angle: f64, fill: f32) -> Vec<f32> {
    if angle == 0.0 {
        return plane.to_vec();
    }
    (0..w * h)
        .map(|i| {
            let q = Point2::new((i % w) as f64, (i / w) as f64);
            let p = rotate_point(q, w, h, -angle);
            // Half a pixel of slack keeps the border pixels of a quarter turn inside.
            if p.x < -0.5 || p.y < -0.5 || p.x > w as f64 - 0.5 || p.y > h as f64 - 0.5 {
                return fill;
            }
            bilinear_or(plane, w, h, p, fill)
        })
        .collect()
}

/// Every plane of a planar image (`[planes, h, w]`) rotated by `angle`.
pub fn rotate_planes(planar: &[f32], w: usize, h: usize, angle: f64, fill: f32) -> Vec<f32> {
    planar
        .chunks_exact(w * h)
        .flat_map(|plane| rotate_plane(plane, w, h, angle, fill))
        .collect()
}

/// Every plane of a planar image (`[planes, h, w]`, or one `w × h` plane) mirrored left to right.
pub fn mirror_planes(planar: &[f32], w: usize) -> Vec<f32> {
    planar
        .chunks_exact(w)
        .flat_map(|row| row.iter().rev().copied())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_quarter_turn_moves_points_and_pixels_alike() {
        // 5×3 image, centre (2, 1). The point (4, 1) (right of centre) turns to (2, 3) below it.
        let p = rotate_point(Point2::new(4.0, 1.0), 5, 3, std::f64::consts::FRAC_PI_2);
        assert!((p - Point2::new(2.0, 3.0)).norm() < 1e-12, "{p}");
        // A dot at (3, 1) goes to (2, 2) under a quarter turn of the pixels.
        let mut plane = vec![0.0f32; 15];
        plane[5 + 3] = 1.0;
        let turned = rotate_plane(&plane, 5, 3, std::f64::consts::FRAC_PI_2, -1.0);
        assert!((turned[2 * 5 + 2] - 1.0).abs() < 1e-6, "{turned:?}");
        // Pixels that come from outside the image take the fill.
        assert_eq!(turned[0], -1.0);
        // Turning back restores the centre row's pixels exactly.
        let back = rotate_plane(&turned, 5, 3, -std::f64::consts::FRAC_PI_2, -1.0);
        assert!((back[5 + 3] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn rotating_by_angle_then_back_is_the_identity_on_points() {
        for angle in angles(8) {
            let p = Point2::new(7.25, 3.5);
            let q = rotate_point(rotate_point(p, 40, 30, angle), 40, 30, -angle);
            assert!((p - q).norm() < 1e-12);
        }
        assert_eq!(angles(1), vec![0.0]);
        assert_eq!(angles(4).len(), 4);
        assert!((angles(4)[1] - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
    }

    #[test]
    fn bilinear_values_by_hand() {
        // 2 × 2: 0 1 / 2 3.
        let plane = [0.0, 1.0, 2.0, 3.0];
        let at = |x, y, fill| bilinear_or(&plane, 2, 2, Point2::new(x, y), fill);
        assert_eq!(at(0.5, 0.5, 9.0), 1.5);
        assert_eq!(at(1.0, 0.0, 9.0), 1.0);
        assert_eq!(at(0.25, 1.0, 9.0), 2.25);
        // Half a pixel past the right edge: half the last column, half the fill.
        assert_eq!(at(1.5, 0.0, 9.0), 5.0);
        assert_eq!(at(-0.5, 1.0, 0.0), 1.0);
    }

    #[test]
    fn bilinear_sampling_of_a_linear_ramp_is_exact_inside() {
        let (w, h) = (21, 21);
        let ramp: Vec<f32> = (0..w * h).map(|i| (i % w) as f32).collect();
        let angle = 0.3;
        let turned = rotate_plane(&ramp, w, h, angle, f32::NAN);
        // Output pixel q holds the ramp's x at the point that lands on q.
        for (i, v) in turned.iter().enumerate() {
            let q = Point2::new((i % w) as f64, (i / w) as f64);
            let p = rotate_point(q, w, h, -angle);
            if p.x >= 0.0 && p.y >= 0.0 && p.x <= (w - 1) as f64 && p.y <= (h - 1) as f64 {
                assert!((f64::from(*v) - p.x).abs() < 1e-4, "{i}: {v} vs {}", p.x);
            }
        }
    }
}
