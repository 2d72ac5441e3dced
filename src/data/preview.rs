//! Pictures of the data for people: a grid of tasks with their targets.

use image::{Rgb, RgbImage};

use super::task::{Task, View};

/// Blue of the target overlay and marker (the paper's figures use blue for targets).
const TARGET: [f32; 3] = [0.2, 0.45, 1.0];

/// Red of a predicted heatmap's overlay in figures.
pub const PREDICTION: [f32; 3] = [1.0, 0.15, 0.1];

/// Cross colour of a target or annotation in figures.
pub const TARGET_MARK: [u8; 3] = [60, 120, 255];

/// Cross colour of a detection in figures.
pub const PREDICTION_MARK: [u8; 3] = [255, 40, 30];

/// One view as a picture: the image with the target heatmap overlaid in blue and a cross at the
/// keypoint (white if visible, red if occluded).
pub fn view_image(view: &View) -> RgbImage {
    let (w, h) = (view.camera.width, view.camera.height);
    let plane = (w * h) as usize;
    let mut img = RgbImage::from_fn(w, h, |x, y| {
        let i = (y * w + x) as usize;
        let t = view.heatmap[i] * 0.7;
        Rgb(std::array::from_fn(|c| {
            let v = view.image[c * plane + i] * (1.0 - t) + TARGET[c] * t;
            (v.clamp(0.0, 1.0) * 255.0).round() as u8
        }))
    });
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
    let (w, h) = (view.camera.width, view.camera.height);
    let plane = (w * h) as usize;
    RgbImage::from_fn(w, h, |x, y| {
        let i = (y * w + x) as usize;
        Rgb(std::array::from_fn(|c| {
            (view.image[c * plane + i].clamp(0.0, 1.0) * 255.0).round() as u8
        }))
    })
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

/// Draws a 7-pixel cross with a dark outline at `(x, y)`, so it shows on any background.
pub fn draw_cross(img: &mut RgbImage, x: f64, y: f64, colour: [u8; 3]) {
    let (cx, cy) = (x.round() as i64, y.round() as i64);
    let mut put = |px: i64, py: i64, c: [u8; 3]| {
        if px >= 0 && py >= 0 && (px as u32) < img.width() && (py as u32) < img.height() {
            img.put_pixel(px as u32, py as u32, Rgb(c));
        }
    };
    for d in -4i64..=4 {
        for o in [-1i64, 1] {
            put(cx + d, cy + o, [0, 0, 0]);
            put(cx + o, cy + d, [0, 0, 0]);
        }
    }
    for d in -3i64..=3 {
        put(cx + d, cy, colour);
        put(cx, cy + d, colour);
    }
}
