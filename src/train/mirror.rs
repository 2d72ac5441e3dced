//! Mirror-aware training (issue 26): half of each render's novel views are shown mirrored left
//! to right, the keypoint's target mirrored with them.
//!
//! A shoe seen from its other side looks much like the mirror image of the side the annotation
//! was made on, and a network that matches appearance points at the end that *looks* the same.
//! The mirror image of a view is a true view of the shoe's mirror twin (the other foot of the
//! pair, its outer side still outside), with the same part at the mirrored pixel. Trained on
//! such views the network can no longer find a part by which way the shoe faces, only by what
//! the part is. The annotated (conditioning) views are never mirrored.
//!
//! Which views are mirrored is a hash of the render and the view's index, so the tasks that
//! share a render (`--keypoints-per-render`) mirror the same views and their images stay shared,
//! and a resumed run mirrors exactly what an unbroken one would have.

use nalgebra::Point2;

use crate::data::task::{Task, View};
use crate::detect::rotation::mirror_planes;

/// The view mirrored left to right: image, target heatmap, mask, keypoint and correspondence
/// pixels. Its camera and pose stay the rendered ones (no pinhole camera images a reflection);
/// training reads neither.
pub fn mirrored(view: &View) -> View {
    let w = view.camera.width as usize;
    let flip = |p: Point2<f64>| Point2::new((w - 1) as f64 - p.x, p.y);
    View {
        image: mirror_planes(&view.image, w),
        heatmap: mirror_planes(&view.heatmap, w),
        mask: mirror_planes(&view.mask, w),
        point: flip(view.point),
        visible: view.visible,
        present: view.present,
        camera: view.camera.clone(),
        world_from_object: view.world_from_object,
        correspondences: view.correspondences.iter().map(|c| c.map(flip)).collect(),
    }
}

/// Whether view `view` of render `render` is shown mirrored: one bit of a SplitMix64 hash.
fn is_mirrored(render: u64, view: usize) -> bool {
    let mut z = render
        .wrapping_mul(0x9e37_79b9_7f4a_7c15)
        .wrapping_add(view as u64 + 1)
        .wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z ^= z >> 31;
    z = z.wrapping_mul(0x94d0_49bb_1331_11eb);
    (z ^ (z >> 29)) & 1 == 1
}

/// `tasks` (drawn with `seeds`, `keypoints_per_render` tasks to a render) with about half their
/// novel views — those after the first `conditioning` — mirrored.
pub fn mirror_novel_views(
    mut tasks: Vec<Task>,
    seeds: &[u64],
    keypoints_per_render: usize,
    conditioning: usize,
) -> Vec<Task> {
    let per_render = keypoints_per_render.max(1) as u64;
    for (task, &seed) in tasks.iter_mut().zip(seeds) {
        let render = seed / per_render;
        for (j, view) in task.views.iter_mut().enumerate().skip(conditioning) {
            if is_mirrored(render, j) {
                *view = mirrored(view);
            }
        }
    }
    tasks
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::task::{TaskConfig, TaskSampler};

    fn sampler(keypoints_per_render: usize) -> TaskSampler {
        let config = TaskConfig {
            width: 40,
            height: 30,
            keypoints_per_render,
            ..TaskConfig::default()
        };
        let meshes = (0..2)
            .map(|i| crate::data::shoe::Split::Eval.shoe(i).1)
            .collect();
        TaskSampler::new(config, meshes).unwrap()
    }

    #[test]
    fn a_mirrored_view_keeps_its_target_on_its_keypoint() {
        let task = sampler(1).sample(3).unwrap();
        let view = &task.views[0];
        let m = mirrored(view);
        // The pixel (x, y) goes to (39 − x, y); the heatmap's peak with it.
        let (w, x, y) = (40usize, 7usize, 11usize);
        assert_eq!(m.image[y * w + (w - 1 - x)], view.image[y * w + x]);
        assert_eq!(
            m.image[2 * 1200 + y * w + (w - 1 - x)],
            view.image[2 * 1200 + y * w + x]
        );
        let peak = |h: &[f32]| {
            let i = (0..h.len()).max_by(|&a, &b| h[a].total_cmp(&h[b])).unwrap();
            (i % w, i / w)
        };
        let (px, py) = peak(&m.heatmap);
        assert!((px as f64 - m.point.x).abs() <= 0.5, "{px} {}", m.point.x);
        assert!((py as f64 - m.point.y).abs() <= 0.5, "{py} {}", m.point.y);
        assert!((m.point.x - (39.0 - view.point.x)).abs() < 1e-12);
        assert_eq!(m.mask.iter().sum::<f32>(), view.mask.iter().sum::<f32>());
        // Mirroring twice is the view again.
        assert_eq!(mirrored(&m), *view);
    }

    #[test]
    fn tasks_of_one_render_mirror_the_same_novel_views_and_never_the_annotated_ones() {
        let s = sampler(4);
        let seeds: Vec<u64> = (40..48).collect();
        let tasks = s.sample_many(40..48).unwrap();
        let mirrored_tasks = mirror_novel_views(tasks.clone(), &seeds, 4, 3);
        for (t, (before, after)) in tasks.iter().zip(&mirrored_tasks).enumerate() {
            for j in 0..3 {
                assert_eq!(
                    before.views[j], after.views[j],
                    "annotated view {j} changed"
                );
            }
            for j in 3..before.views.len() {
                // Seeds 40-43 are render 10, 44-47 render 11.
                let want = is_mirrored(10 + t as u64 / 4, j);
                let got = after.views[j] == mirrored(&before.views[j]);
                assert_eq!(got, want, "task {t} view {j}");
                // The render's other tasks show the same image for this view.
                let first = t - t % 4;
                assert_eq!(after.views[j].image, mirrored_tasks[first].views[j].image);
            }
        }
        let renders: Vec<bool> = (0..64).map(|r| is_mirrored(r, 3)).collect();
        let share = renders.iter().filter(|&&m| m).count();
        assert!((20..=44).contains(&share), "{share} of 64 mirrored");
    }
}
