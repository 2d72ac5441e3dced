//! How an image of any size reaches the model and how its answers map back.
//!
//! The model sees a fixed `W × H` input. An image of another size is scaled by one factor (the
//! aspect ratio is kept, so shapes are not distorted), centred, and the border is filled with
//! black — the same black the pad-and-crop augmentation shows in training. A 160×120 rendering
//! going into an 80×60 model is the common case: scale ½, no border.
//!
//! Coordinates use the crate's pixel-centre convention on both sides, so a point maps as
//! `x_model = (x + ½)·s − ½ + offset_x` and back.

use image::imageops::{FilterType, resize};
use image::{ImageBuffer, Luma, Rgb};
use nalgebra::Point2;

/// The mapping between a source image and the model input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Letterbox {
    /// Source image size.
    pub source: (usize, usize),
    /// Model input size.
    pub target: (usize, usize),
    /// Size of the scaled image inside the target.
    pub scaled: (usize, usize),
    /// Top-left corner of the scaled image in the target, pixels.
    pub offset: (usize, usize),
}

impl Letterbox {
    /// The largest centred fit of `source` into `target`. Both sizes must be non-zero.
    pub fn fit(source: (usize, usize), target: (usize, usize)) -> Self {
        let (sw, sh) = (source.0.max(1) as f64, source.1.max(1) as f64);
        let s = (target.0 as f64 / sw).min(target.1 as f64 / sh);
        let scaled = (
            ((sw * s).round() as usize).clamp(1, target.0),
            ((sh * s).round() as usize).clamp(1, target.1),
        );
        Self {
            source,
            target,
            scaled,
            offset: ((target.0 - scaled.0) / 2, (target.1 - scaled.1) / 2),
        }
    }

    /// Scale per axis (source pixels → model pixels); equal up to rounding of the scaled size.
    pub fn scale(&self) -> (f64, f64) {
        (
            self.scaled.0 as f64 / self.source.0 as f64,
            self.scaled.1 as f64 / self.source.1 as f64,
        )
    }

    /// A length in source pixels (a σ, a radius) in model pixels, by the horizontal scale.
    pub fn length_to_model(&self, length: f32) -> f32 {
        length * self.scale().0 as f32
    }

    /// A source pixel position in model pixels.
    pub fn to_model(&self, p: Point2<f64>) -> Point2<f64> {
        let (sx, sy) = self.scale();
        Point2::new(
            (p.x + 0.5) * sx - 0.5 + self.offset.0 as f64,
            (p.y + 0.5) * sy - 0.5 + self.offset.1 as f64,
        )
    }

    /// A model pixel position in source pixels.
    pub fn to_source(&self, p: Point2<f64>) -> Point2<f64> {
        let (sx, sy) = self.scale();
        Point2::new(
            (p.x - self.offset.0 as f64 + 0.5) / sx - 0.5,
            (p.y - self.offset.1 as f64 + 0.5) / sy - 0.5,
        )
    }

    /// Resizes a planar RGB image (`[3, h, w]` in `[0, 1]`) into the model input, planar too.
    /// Downscaling filters (triangle filter widened by the scale), so small inputs are not aliased.
    /// An image already at the model's size is copied as it is.
    pub fn rgb(&self, planar: &[f32]) -> Vec<f32> {
        if self.source == self.target {
            return planar.to_vec();
        }
        let (w, h) = self.source;
        let plane = w * h;
        let img: ImageBuffer<Rgb<f32>, Vec<f32>> =
            ImageBuffer::from_fn(w as u32, h as u32, |x, y| {
                let i = y as usize * w + x as usize;
                Rgb([planar[i], planar[plane + i], planar[2 * plane + i]])
            });
        let small = self.resized(&img);
        let (tw, th) = self.target;
        let mut out = vec![0.0; 3 * tw * th];
        for (x, y, px) in small.enumerate_pixels() {
            let i = (y as usize + self.offset.1) * tw + x as usize + self.offset.0;
            for c in 0..3 {
                out[c * tw * th + i] = px.0[c].clamp(0.0, 1.0);
            }
        }
        out
    }

    /// Resizes a single-channel map (`[h, w]`) into the model input, zero outside the image.
    /// A map already at the model's size is copied as it is.
    pub fn gray(&self, values: &[f32]) -> Vec<f32> {
        if self.source == self.target {
            return values.to_vec();
        }
        let (w, h) = self.source;
        let img: ImageBuffer<Luma<f32>, Vec<f32>> =
            ImageBuffer::from_fn(w as u32, h as u32, |x, y| {
                Luma([values[y as usize * w + x as usize]])
            });
        let small = self.resized(&img);
        let (tw, th) = self.target;
        let mut out = vec![0.0; tw * th];
        for (x, y, px) in small.enumerate_pixels() {
            out[(y as usize + self.offset.1) * tw + x as usize + self.offset.0] = px.0[0];
        }
        out
    }

    /// The part of a map of the model input (`[target h, target w]`, row-major) that the image
    /// fills, `scaled` in size: what a heatmap, mask or cosine map says of the image alone.
    pub fn image_part<T: Copy>(&self, map: &[T]) -> Vec<T> {
        let (w, _) = self.target;
        let (cw, ch) = self.scaled;
        let (ox, oy) = self.offset;
        (0..ch)
            .flat_map(|y| {
                map[(oy + y) * w + ox..(oy + y) * w + ox + cw]
                    .iter()
                    .copied()
            })
            .collect()
    }

    fn resized<P: image::Pixel<Subpixel = f32> + 'static>(
        &self,
        img: &ImageBuffer<P, Vec<f32>>,
    ) -> ImageBuffer<P, Vec<f32>> {
        if self.scaled == self.source {
            img.clone()
        } else {
            resize(
                img,
                self.scaled.0 as u32,
                self.scaled.1 as u32,
                FilterType::Triangle,
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn halving_maps_pixel_centres() {
        let lb = Letterbox::fit((160, 120), (80, 60));
        assert_eq!(lb.scaled, (80, 60));
        assert_eq!(lb.offset, (0, 0));
        // Source pixels 0 and 1 average into model pixel 0, whose centre is source x = 0.5.
        let p = lb.to_source(Point2::new(0.0, 0.0));
        assert!((p.x - 0.5).abs() < 1e-12 && (p.y - 0.5).abs() < 1e-12);
        let q = lb.to_model(Point2::new(159.0, 119.0));
        assert!((q.x - 79.25).abs() < 1e-12 && (q.y - 59.25).abs() < 1e-12);
    }

    #[test]
    fn tall_images_get_side_bars() {
        let lb = Letterbox::fit((100, 200), (80, 60));
        assert_eq!(lb.scaled, (30, 60));
        assert_eq!(lb.offset, (25, 0));
        let planar = vec![1.0; 3 * 100 * 200];
        let out = lb.rgb(&planar);
        // Black bars left and right, the image in between.
        assert_eq!(out[0], 0.0);
        assert!((out[30 * 80 + 40] - 1.0).abs() < 1e-6);
        assert_eq!(out[30 * 80 + 79], 0.0);
    }

    #[test]
    fn a_bright_pixel_stays_where_the_mapping_says() {
        // A 2×2 white block at source (10..12, 20..22) lands on model pixel (5, 10) at scale ½.
        let (w, h) = (160, 120);
        let mut planar = vec![0.0; 3 * w * h];
        for c in 0..3 {
            for y in 20..22 {
                for x in 10..12 {
                    planar[c * w * h + y * w + x] = 1.0;
                }
            }
        }
        let lb = Letterbox::fit((w, h), (80, 60));
        let out = lb.rgb(&planar);
        let best = (0..80 * 60)
            .max_by(|&a, &b| out[a].total_cmp(&out[b]))
            .unwrap();
        assert_eq!((best % 80, best / 80), (5, 10));
        let p = lb.to_model(Point2::new(10.5, 20.5));
        assert!((p.x - 5.0).abs() < 1e-12 && (p.y - 10.0).abs() < 1e-12);
    }

    proptest! {
        #[test]
        fn mapping_round_trips(sw in 1usize..2000, sh in 1usize..2000, x in -10.0f64..2000.0, y in -10.0f64..2000.0) {
            let lb = Letterbox::fit((sw, sh), (80, 60));
            prop_assert!(lb.scaled.0 <= 80 && lb.scaled.1 <= 60);
            prop_assert!(lb.scaled.0 == 80 || lb.scaled.1 == 60);
            let back = lb.to_source(lb.to_model(Point2::new(x, y)));
            prop_assert!((back.x - x).abs() < 1e-9 * (1.0 + x.abs()));
            prop_assert!((back.y - y).abs() < 1e-9 * (1.0 + y.abs()));
        }
    }
}
