//! How tack draws for people: heatmap overlays, crosses and their colours, the same in data
//! previews, evaluation figures and `tack detect --overlays` (and in the page, whose canvas code
//! uses [`OVERLAY_ALPHA`] and these colours).

use image::{Rgb, RgbImage};

/// Blue of a target heatmap's overlay (the paper's figures use blue for targets).
pub const TARGET: [f32; 3] = [0.2, 0.45, 1.0];

/// Red of a predicted heatmap's overlay.
pub const PREDICTION: [f32; 3] = [1.0, 0.15, 0.1];

/// Cross colour of a target or annotation.
pub const TARGET_MARK: [u8; 3] = [60, 120, 255];

/// Cross colour of a detection.
pub const PREDICTION_MARK: [u8; 3] = [255, 40, 30];

/// Cross colour of a triangulated point reprojected into a view.
pub const REPROJECTION_MARK: [u8; 3] = [40, 220, 80];

/// Opacity of an overlay where its heatmap peaks (value 1); it falls linearly to 0 with the value.
pub const OVERLAY_ALPHA: f32 = 0.6;

/// An image from planar RGB in `[0, 1]` (`[3, height, width]`).
pub fn picture(width: u32, height: u32, planar: &[f32]) -> RgbImage {
    let plane = (width * height) as usize;
    RgbImage::from_fn(width, height, |x, y| {
        let i = (y * width + x) as usize;
        Rgb(std::array::from_fn(|c| to_byte(planar[c * plane + i])))
    })
}

/// Blends `heat` (row-major `heat_width × heat_height`, values in `[0, 1]`, e.g. an overlay with
/// peak 1) over the whole of `img` in `colour`: the heatmap is stretched over the image, each
/// image pixel taking the heatmap pixel it falls in, with opacity `OVERLAY_ALPHA · value`.
pub fn blend_heatmap(
    img: &mut RgbImage,
    heat: &[f32],
    (heat_width, heat_height): (usize, usize),
    colour: [f32; 3],
) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    for (x, y, px) in img.enumerate_pixels_mut() {
        let hx = (x as usize * heat_width / w).min(heat_width - 1);
        let hy = (y as usize * heat_height / h).min(heat_height - 1);
        let t = OVERLAY_ALPHA * heat[hy * heat_width + hx].clamp(0.0, 1.0);
        for (channel, c) in px.0.iter_mut().zip(colour) {
            *channel = to_byte(f32::from(*channel) / 255.0 * (1.0 - t) + c * t);
        }
    }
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

fn to_byte(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stretched_heatmap_blends_by_its_value() {
        // A 2×1 heatmap over a 4×2 image: the left half at value 1, the right half at 0.
        let mut img = RgbImage::from_pixel(4, 2, Rgb([0, 0, 0]));
        blend_heatmap(&mut img, &[1.0, 0.0], (2, 1), [1.0, 0.5, 0.0]);
        // 0·(1 − 0.6) + 1·0.6 = 0.6 → 153; 0.5·0.6 = 0.3 → 77 (76.5 rounds up).
        for y in 0..2 {
            assert_eq!(img.get_pixel(0, y).0, [153, 77, 0]);
            assert_eq!(img.get_pixel(1, y).0, [153, 77, 0]);
            assert_eq!(img.get_pixel(2, y).0, [0, 0, 0]);
            assert_eq!(img.get_pixel(3, y).0, [0, 0, 0]);
        }
    }

    #[test]
    fn crosses_are_clipped_at_the_border() {
        let mut img = RgbImage::new(5, 5);
        draw_cross(&mut img, 0.0, 0.0, [255, 255, 255]);
        assert_eq!(img.get_pixel(0, 0).0, [255, 255, 255]);
        assert_eq!(img.get_pixel(3, 0).0, [255, 255, 255]);
        assert_eq!(img.get_pixel(4, 0).0, [0, 0, 0]);
        let p = picture(1, 1, &[0.0, 0.5, 1.0]);
        assert_eq!(p.get_pixel(0, 0).0, [0, 128, 255]);
    }
}
