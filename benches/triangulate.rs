//! Robust triangulation with 4 and 8 cameras: heatmap voting over 160×120 maps (11 and 247
//! subsets) and 2D-point voting. `cargo bench --bench triangulate`.

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Point2, Point3, Vector3};
use tack::geometry::{
    Camera, HeatmapView, Intrinsics, TriangulationConfig, triangulate_heatmaps, triangulate_points,
};
use tack::heatmap::{Heatmap, gaussian_target};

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
            Camera::look_at(k, 160, 120, eye, Point3::origin(), Vector3::z())
                .expect("eye differs from target")
        })
        .collect()
}

fn triangulate(c: &mut Criterion) {
    let truth = Point3::new(0.03, -0.02, 0.05);
    let config = TriangulationConfig::default();
    for n in [4usize, 8] {
        let cameras = ring(n);
        let pixels: Vec<Point2<f64>> = cameras
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let p = c.project(&truth).expect("in front").pixel;
                // One camera is wrong, as in the paper's occlusion case.
                if i == 1 { Point2::new(20.0, 20.0) } else { p }
            })
            .collect();
        let maps: Vec<Heatmap> = pixels
            .iter()
            .map(|p| {
                let t = gaussian_target(160, 120, p.x as f32, p.y as f32, 5.0);
                Heatmap::new(160, 120, t.iter().map(|v| v.max(1e-30).ln()).collect())
                    .expect("valid map")
            })
            .collect();
        let views: Vec<HeatmapView> = cameras
            .iter()
            .zip(&maps)
            .map(|(camera, heatmap)| HeatmapView {
                camera,
                heatmap,
                weight: 1.0,
            })
            .collect();
        c.bench_function(&format!("triangulate_heatmaps/{n}_cameras"), |b| {
            b.iter(|| triangulate_heatmaps(&views, &config).expect("solvable"))
        });
        let obs: Vec<(&Camera, Point2<f64>)> = cameras.iter().zip(pixels).collect();
        c.bench_function(&format!("triangulate_points/{n}_cameras"), |b| {
            b.iter(|| triangulate_points(&obs, &config).expect("solvable"))
        });
    }
}

criterion_group!(benches, triangulate);
criterion_main!(benches);
