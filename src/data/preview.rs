//! Pictures of the data for people: a grid of tasks with their targets.

use image::{Rgb, RgbImage};

use super::task::{Task, View};
use crate::figure::{TARGET, blend_heatmap, draw_cross};

/// One view as a picture: the image with the target heatmap overlaid in blue and a cross at the
/// keypoint (white if visible, red if occluded).
pub fn view_image(view: &View) -> RgbImage {
    let (w, h) = (view.camera.width, view.camera.height);
    let mut img = plain_image(view);
    blend_heatmap(&mut img, &view.heatmap, (w as usize, h as usize), TARGET);
    let colour = if view.visible {
        [255, 255, 255]
    } else {
        [255, 40, 40]
    };
    draw_cross(&mut img, view.point.x, view.point.y, colour);
    img
}

/// One view's image as it was rendered, for saving as a PNG.
pub fn plain_image(view: &View) -> RgbImage {
    crate::figure::picture(view.camera.width, view.camera.height, &view.image)
}

/// One view's segmentation mask as a grey picture.
pub fn mask_image(view: &View) -> RgbImage {
    let w = view.camera.width;
    RgbImage::from_fn(w, view.camera.height, |x, y| {
        let v = (view.mask[(y * w + x) as usize] * 255.0) as u8;
        Rgb([v, v, v])
    })
}

/// A grid: one row per task, each view's image followed by its mask, scaled up `scale` times.
pub fn task_grid(tasks: &[Task], scale: u32) -> RgbImage {
    let Some(first) = tasks.first().and_then(|t| t.views.first()) else {
        return RgbImage::new(1, 1);
    };
    let (w, h) = (first.camera.width, first.camera.height);
    let columns = tasks.iter().map(|t| t.views.len()).max().unwrap_or(0) as u32 * 2;
    let gap = 2;
    let mut grid = RgbImage::from_pixel(
        columns * (w + gap),
        tasks.len() as u32 * (h + gap),
        Rgb([40, 40, 48]),
    );
    for (row, task) in tasks.iter().enumerate() {
        for (col, view) in task.views.iter().enumerate() {
            for (k, tile) in [view_image(view), mask_image(view)].iter().enumerate() {
                let x0 = (2 * col as u32 + k as u32) * (w + gap);
                let y0 = row as u32 * (h + gap);
                image::imageops::overlay(&mut grid, tile, i64::from(x0), i64::from(y0));
            }
        }
    }
    image::imageops::resize(
        &grid,
        grid.width() * scale,
        grid.height() * scale,
        image::imageops::FilterType::Nearest,
    )
}
