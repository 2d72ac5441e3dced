//! What a real camera does to a picture after the light reaches it: white balance and exposure
//! errors, soft focus, sensor noise and JPEG compression. Rendered views are exact; a user's
//! photos are not, and a network trained only on exact pixels learns cues (perfectly flat
//! colours, hard edges) that no photo has. Each effect is a pure function of the image and its
//! parameters; [`CameraEffects::random`] draws one set per view from the task's seed.

use rand::RngExt;
use rand::rngs::Xoshiro256PlusPlus;

/// One view's camera effects, applied in the order of the fields.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraEffects {
    /// Per-channel gain (white balance × exposure).
    pub gain: [f32; 3],
    /// Contrast around mid-grey (1 = unchanged).
    pub contrast: f32,
    /// Saturation (0 grey, 1 unchanged).
    pub saturation: f32,
    /// σ of the Gaussian blur, pixels (0 = sharp).
    pub blur_sigma: f32,
    /// σ of the additive sensor noise, in `[0, 1]` units.
    pub noise_sigma: f32,
    /// JPEG quality (1–100) of a compression round trip, or `None`.
    pub jpeg_quality: Option<u8>,
}

impl CameraEffects {
    /// Effects drawn for one view: exposure ×0.6–1.4, white balance ±12 % per channel, contrast
    /// 0.7–1.3, saturation 0.5–1.4, blur σ up to 1.2 px in half the views, noise σ up to 0.04,
    /// and JPEG at quality 25–90 in half the views.
    pub fn random(rng: &mut Xoshiro256PlusPlus) -> Self {
        let exposure = rng.random_range(0.6..1.4f32);
        let gain = std::array::from_fn(|_| exposure * rng.random_range(0.88..1.12f32));
        let contrast = rng.random_range(0.7..1.3);
        let saturation = rng.random_range(0.5..1.4);
        let blur_sigma = if rng.random_bool(0.5) {
            rng.random_range(0.3..1.2)
        } else {
            0.0
        };
        let noise_sigma = rng.random_range(0.0..0.04);
        let jpeg_quality = rng.random_bool(0.5).then(|| rng.random_range(25..=90));
        Self {
            gain,
            contrast,
            saturation,
            blur_sigma,
            noise_sigma,
            jpeg_quality,
        }
    }

    /// Applies the effects to a planar `[3, H, W]` image in `[0, 1]`; `rng` draws the noise.
    pub fn apply(&self, image: &mut [f32], w: usize, h: usize, rng: &mut Xoshiro256PlusPlus) {
        colour_transform(image, w * h, self.gain, self.contrast, self.saturation);
        if self.blur_sigma > 0.0 {
            for plane in image.chunks_exact_mut(w * h) {
                gaussian_blur(plane, w, h, self.blur_sigma);
            }
        }
        if self.noise_sigma > 0.0 {
            for v in image.iter_mut() {
                *v = (*v + self.noise_sigma * normal(rng)).clamp(0.0, 1.0);
            }
        }
        if let Some(quality) = self.jpeg_quality {
            jpeg_round_trip(image, w, h, quality);
        }
    }
}

/// Gain per channel, then contrast around 0.5, then saturation against the pixel's luma;
/// clamped to `[0, 1]`.
pub fn colour_transform(
    image: &mut [f32],
    pixels: usize,
    gain: [f32; 3],
    contrast: f32,
    saturation: f32,
) {
    for i in 0..pixels {
        let rgb: [f32; 3] =
            std::array::from_fn(|c| (image[c * pixels + i] * gain[c] - 0.5) * contrast + 0.5);
        let luma = 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2];
        for c in 0..3 {
            image[c * pixels + i] = (luma + (rgb[c] - luma) * saturation).clamp(0.0, 1.0);
        }
    }
}

/// The normalised 1-D Gaussian kernel of `sigma`, radius `⌈3σ⌉`.
pub fn gaussian_kernel(sigma: f32) -> Vec<f32> {
    let radius = (3.0 * sigma).ceil().max(1.0) as i32;
    let weights: Vec<f32> = (-radius..=radius)
        .map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let total: f32 = weights.iter().sum();
    weights.into_iter().map(|w| w / total).collect()
}

/// Separable Gaussian blur of one `[H, W]` plane, edges clamped (a flat image stays flat).
pub fn gaussian_blur(plane: &mut [f32], w: usize, h: usize, sigma: f32) {
    let kernel = gaussian_kernel(sigma);
    let radius = (kernel.len() / 2) as i64;
    let at = |i: i64, n: usize| i.clamp(0, n as i64 - 1) as usize;
    let mut rows = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            rows[y * w + x] = kernel
                .iter()
                .enumerate()
                .map(|(k, wk)| wk * plane[y * w + at(x as i64 + k as i64 - radius, w)])
                .sum();
        }
    }
    for y in 0..h {
        for x in 0..w {
            plane[y * w + x] = kernel
                .iter()
                .enumerate()
                .map(|(k, wk)| wk * rows[at(y as i64 + k as i64 - radius, h) * w + x])
                .sum();
        }
    }
}

/// Encodes the planar image as a JPEG of `quality` and decodes it back (the `image` crate's
/// codec), so the blocks and ringing of a compressed photo are in the pixels.
pub fn jpeg_round_trip(image: &mut [f32], w: usize, h: usize, quality: u8) {
    use image::ImageDecoder;
    let n = w * h;
    let interleaved: Vec<u8> = (0..n)
        .flat_map(|i| (0..3).map(move |c| (c, i)))
        .map(|(c, i)| (image[c * n + i] * 255.0).round().clamp(0.0, 255.0) as u8)
        .collect();
    let mut bytes = Vec::new();
    let encoded = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, quality.max(1))
        .encode(
            &interleaved,
            w as u32,
            h as u32,
            image::ExtendedColorType::Rgb8,
        );
    // An 8-bit RGB buffer of the stated size always encodes; should the codec refuse, the view
    // keeps its uncompressed pixels rather than losing the task.
    if encoded.is_err() {
        return;
    }
    let Ok(decoder) = image::codecs::jpeg::JpegDecoder::new(std::io::Cursor::new(&bytes)) else {
        return;
    };
    let mut decoded = vec![0u8; decoder.total_bytes() as usize];
    if decoder.read_image(&mut decoded).is_err() || decoded.len() != 3 * n {
        return;
    }
    for i in 0..n {
        for c in 0..3 {
            image[c * n + i] = f32::from(decoded[3 * i + c]) / 255.0;
        }
    }
}

/// A standard normal sample (Box–Muller).
fn normal(rng: &mut Xoshiro256PlusPlus) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn the_colour_transform_matches_hand_computed_values() {
        // One pixel (0.2, 0.4, 0.6): gain (2, 1, 0.5) → (0.4, 0.4, 0.3); contrast 2 around 0.5 →
        // (0.3, 0.3, 0.1); luma 0.299·0.3 + 0.587·0.3 + 0.114·0.1 = 0.2772; saturation 0 → grey.
        let mut image = vec![0.2, 0.4, 0.6];
        colour_transform(&mut image, 1, [2.0, 1.0, 0.5], 2.0, 0.0);
        for v in &image {
            assert!((v - 0.2772).abs() < 1e-6, "{image:?}");
        }
        let mut same = vec![0.2, 0.4, 0.6];
        colour_transform(&mut same, 1, [1.0; 3], 1.0, 1.0);
        assert!(
            same.iter()
                .zip([0.2, 0.4, 0.6])
                .all(|(a, b)| (a - b).abs() < 1e-6)
        );
    }

    #[test]
    fn the_blur_keeps_flat_images_and_mass_and_spreads_a_dot() {
        let kernel = gaussian_kernel(1.0);
        assert_eq!(kernel.len(), 7);
        assert!((kernel.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        // exp(−1/2) relative weight at one pixel.
        assert!((kernel[4] / kernel[3] - (-0.5f32).exp()).abs() < 1e-6);
        let mut flat = vec![0.3; 20 * 10];
        gaussian_blur(&mut flat, 20, 10, 1.1);
        assert!(flat.iter().all(|v| (v - 0.3).abs() < 1e-6));
        let mut dot = vec![0.0; 21 * 21];
        dot[10 * 21 + 10] = 1.0;
        gaussian_blur(&mut dot, 21, 21, 1.0);
        assert!((dot.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        assert!((dot[10 * 21 + 10] - kernel[3] * kernel[3]).abs() < 1e-6);
        assert!((dot[10 * 21 + 11] - kernel[3] * kernel[4]).abs() < 1e-6);
    }

    #[test]
    fn jpeg_keeps_a_picture_close_and_changes_it_a_little() {
        let (w, h) = (32, 24);
        let mut image: Vec<f32> = (0..3 * w * h)
            .map(|i| ((i % w) as f32 / w as f32 + (i / (w * h)) as f32 * 0.2).min(1.0))
            .collect();
        let before = image.clone();
        jpeg_round_trip(&mut image, w, h, 30);
        let max = image
            .iter()
            .zip(&before)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(max > 0.0 && max < 0.25, "{max}");
    }

    #[test]
    fn effects_are_seeded_and_stay_in_range() {
        let draw = |seed| {
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
            let effects = CameraEffects::random(&mut rng);
            let mut image: Vec<f32> = (0..3 * 40 * 30).map(|i| (i % 97) as f32 / 96.0).collect();
            effects.apply(&mut image, 40, 30, &mut rng);
            (effects, image)
        };
        assert_eq!(draw(5), draw(5));
        for seed in 0..20 {
            let (_, image) = draw(seed);
            assert!(image.iter().all(|v| (0.0..=1.0).contains(v)));
        }
        assert_ne!(draw(1).1, draw(2).1);
    }
}
