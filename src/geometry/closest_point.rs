//! The closest point of a triangle mesh to a point: the paper's off-surface oracle, which tracks
//! the surface point nearest to an off-surface keypoint.

use nalgebra::Point3;

/// The point of triangle `(a, b, c)` closest to `p` (Ericson, "Real-Time Collision Detection",
/// §5.1.5: the Voronoi regions of the vertices, then the edges, then the face).
pub fn closest_on_triangle(
    p: &Point3<f64>,
    a: &Point3<f64>,
    b: &Point3<f64>,
    c: &Point3<f64>,
) -> Point3<f64> {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let scale = ab.norm_squared().max(ac.norm_squared());
    if ab.cross(&ac).norm_squared() <= 1e-24 * scale * scale {
        // A degenerate (zero-area) triangle is its longest edge, or a point.
        return [(a, b), (b, c), (c, a)]
            .into_iter()
            .map(|(x, y)| closest_on_segment(p, x, y))
            .min_by(|x, y| (p - x).norm_squared().total_cmp(&(p - y).norm_squared()))
            .expect("three edges");
    }
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denominator = va + vb + vc;
    a + ab * (vb / denominator) + ac * (vc / denominator)
}

/// The point of segment `a b` closest to `p` (`a` when the segment is a point).
fn closest_on_segment(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> Point3<f64> {
    let ab = b - a;
    let length = ab.norm_squared();
    if length == 0.0 {
        return *a;
    }
    a + ab * ((p - a).dot(&ab) / length).clamp(0.0, 1.0)
}

/// The point of the mesh (`positions` indexed by `triangles`) closest to `p`, by a scan of every
/// triangle (the shoes have a few thousand); `None` for a mesh without triangles.
pub fn closest_on_mesh(
    p: &Point3<f64>,
    positions: &[Point3<f32>],
    triangles: &[[u32; 3]],
) -> Option<Point3<f64>> {
    let vertex = |i: u32| positions[i as usize].cast::<f64>();
    triangles
        .iter()
        .map(|t| closest_on_triangle(p, &vertex(t[0]), &vertex(t[1]), &vertex(t[2])))
        .min_by(|x, y| (p - x).norm_squared().total_cmp(&(p - y).norm_squared()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use proptest::prelude::*;

    #[test]
    fn each_region_of_a_triangle_gives_its_hand_computed_point() {
        // The triangle (0,0,0), (1,0,0), (0,1,0) in the z = 0 plane.
        let (a, b, c) = (
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
        );
        let cases = [
            // Above the face: its foot.
            ((0.2, 0.3, 5.0), (0.2, 0.3, 0.0)),
            // Beyond each vertex.
            ((-1.0, -1.0, 1.0), (0.0, 0.0, 0.0)),
            ((2.0, -0.5, 0.0), (1.0, 0.0, 0.0)),
            ((-0.5, 3.0, -2.0), (0.0, 1.0, 0.0)),
            // Beside each edge.
            ((0.5, -2.0, 0.0), (0.5, 0.0, 0.0)),
            ((-3.0, 0.25, 1.0), (0.0, 0.25, 0.0)),
            ((1.0, 1.0, 0.0), (0.5, 0.5, 0.0)),
        ];
        for ((px, py, pz), (qx, qy, qz)) in cases {
            let q = closest_on_triangle(&Point3::new(px, py, pz), &a, &b, &c);
            assert!(
                (q - Point3::new(qx, qy, qz)).norm() < 1e-12,
                "{px} {py} {pz}: {q}"
            );
        }
        // Degenerate triangles: a segment (two vertices equal, or three in a line), a point.
        let q = closest_on_triangle(&Point3::new(3.0, 0.0, 0.0), &a, &a, &b);
        assert_eq!(q, b);
        let mid = Point3::new(0.5, 0.0, 0.0);
        let q = closest_on_triangle(&Point3::new(0.7, 2.0, 0.0), &a, &mid, &b);
        assert!((q - Point3::new(0.7, 0.0, 0.0)).norm() < 1e-12, "{q}");
        assert_eq!(
            closest_on_triangle(&Point3::new(1.0, 1.0, 1.0), &c, &c, &c),
            c
        );
    }

    #[test]
    fn the_closest_point_of_a_cube_is_on_its_nearest_face() {
        // A unit cube of 12 triangles; the point (0.5, 0.5, 3) is 2 above the top face.
        let positions: Vec<Point3<f32>> = (0..8)
            .map(|i| Point3::new((i & 1) as f32, ((i >> 1) & 1) as f32, ((i >> 2) & 1) as f32))
            .collect();
        let faces = [
            [0, 1, 3, 2],
            [4, 6, 7, 5],
            [0, 4, 5, 1],
            [2, 3, 7, 6],
            [0, 2, 6, 4],
            [1, 5, 7, 3],
        ];
        let triangles: Vec<[u32; 3]> = faces
            .iter()
            .flat_map(|f| [[f[0], f[1], f[2]], [f[0], f[2], f[3]]])
            .collect();
        let p = Point3::new(0.5, 0.5, 3.0);
        let q = closest_on_mesh(&p, &positions, &triangles).unwrap();
        assert!((q - Point3::new(0.5, 0.5, 1.0)).norm() < 1e-9, "{q}");
        // Inside, nearest the x = 0 face.
        let inside = Point3::new(0.1, 0.5, 0.4);
        let q = closest_on_mesh(&inside, &positions, &triangles).unwrap();
        assert!((q - Point3::new(0.0, 0.5, 0.4)).norm() < 1e-9, "{q}");
        assert!(closest_on_mesh(&p, &positions, &[]).is_none());
    }

    proptest! {
        /// No point of the triangle (sampled on a grid of barycentric coordinates) is closer
        /// than the one returned, and the returned point lies in the triangle.
        #[test]
        fn nothing_on_the_triangle_is_closer(
            v in proptest::array::uniform9(-2.0f64..2.0),
            p in proptest::array::uniform3(-3.0f64..3.0),
        ) {
            let (a, b, c) = (
                Point3::new(v[0], v[1], v[2]),
                Point3::new(v[3], v[4], v[5]),
                Point3::new(v[6], v[7], v[8]),
            );
            let p = Point3::from(Vector3::from(p));
            let q = closest_on_triangle(&p, &a, &b, &c);
            let best = (p - q).norm();
            let n = 40;
            for i in 0..=n {
                for j in 0..=n - i {
                    let (u, w) = (i as f64 / n as f64, j as f64 / n as f64);
                    let s = a + (b - a) * u + (c - a) * w;
                    prop_assert!((p - s).norm() >= best - 1e-9);
                }
            }
            // q is a convex combination of the vertices: its area coordinates sum to the area.
            let area = |x: &Point3<f64>, y: &Point3<f64>, z: &Point3<f64>| (y - x).cross(&(z - x)).norm();
            let whole = area(&a, &b, &c);
            let parts = area(&q, &b, &c) + area(&a, &q, &c) + area(&a, &b, &q);
            prop_assert!((parts - whole).abs() <= 1e-6 * (1.0 + whole));
        }
    }
}
