//! The paper's gradient analysis (appendix "Gradient analysis", after Simonyan et al. 2014):
//! in the single-image autoencoding setup, the gradient of the first three embedding components
//! with respect to the annotated image (the encoder's saliency, as RGB), and of the detection's
//! expected x and y (the soft-argmax) with respect to the image (the decoder's, as red and
//! green). The paper finds both focus on the shoe's outline. The numbers here say where the
//! gradient's mass lies: on the outline (a two-pixel band along the mask's edge at the model's
//! input), inside the shoe, or on the background — a network that reads the background (the
//! shortcut of a black training background) puts mass there.

use burn::tensor::{Device, Tensor, TensorData};
use image::{Rgb, RgbImage};
use nalgebra::Point2;
use serde::Serialize;

use crate::data::task::{TaskSampler, View};
use crate::detect::{Letterbox, target_sigma};
use crate::eval::{EVAL_SEED, EvalError};
use crate::figure::{PREDICTION_MARK, TARGET_MARK, draw_cross, picture};
use crate::heatmap::{gaussian_target, soft_argmax};
use crate::model::{Tack, TackConfig};

use super::interpolation::row;

/// Where a saliency map's mass lies, fractions summing to 1.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Shares {
    /// The two-pixel band along the shoe's silhouette.
    pub outline: f64,
    /// The shoe inside the band.
    pub inside: f64,
    /// Everything else.
    pub background: f64,
}

/// The experiment's numbers: mean shares over the tasks, and the regions' share of the pixels
/// (what a map spread evenly would give).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SaliencyResult {
    /// Tasks (one annotated view each).
    pub tasks: usize,
    /// The encoder's gradient (first three embedding components).
    pub encoder: Shares,
    /// The decoder's gradient (expected x and y).
    pub decoder: Shares,
    /// The regions' share of the input's pixels.
    pub area: Shares,
}

/// A view at the model's input: planar RGB, the annotated point, and the shoe's mask.
struct Input {
    rgb: Vec<f32>,
    point: Point2<f64>,
    mask: Vec<bool>,
}

fn input(view: &View, config: &TackConfig) -> Input {
    let (sw, sh) = (view.camera.width as usize, view.camera.height as usize);
    let (w, h) = (config.width, config.height);
    let letterbox = Letterbox::fit((sw, sh), (w, h));
    let mask = (0..w * h)
        .map(|i| {
            let p = letterbox.to_source(Point2::new((i % w) as f64, (i / w) as f64));
            let (x, y) = (p.x.round(), p.y.round());
            x >= 0.0
                && y >= 0.0
                && (x as usize) < sw
                && (y as usize) < sh
                && view.mask[y as usize * sw + x as usize] > 0.5
        })
        .collect();
    Input {
        rgb: letterbox.rgb(&view.image),
        point: letterbox.to_model(view.point),
        mask,
    }
}

/// Each pixel's region: 0 outline, 1 inside, 2 background.
fn regions(mask: &[bool], w: usize, h: usize) -> Vec<usize> {
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            let edge = [(-1, 0), (1, 0), (0, -1), (0, 1)].iter().any(|(dx, dy)| {
                let (nx, ny) = (x + dx, y + dy);
                (0..w as i64).contains(&nx)
                    && (0..h as i64).contains(&ny)
                    && mask[ny as usize * w + nx as usize] != mask[i]
            });
            if edge {
                0
            } else if mask[i] {
                1
            } else {
                2
            }
        })
        .collect()
}

fn shares(magnitude: &[f32], region: &[usize]) -> Shares {
    let mut sums = [0.0f64; 3];
    for (m, r) in magnitude.iter().zip(region) {
        sums[*r] += f64::from(*m);
    }
    let total = sums.iter().sum::<f64>().max(1e-30);
    Shares {
        outline: sums[0] / total,
        inside: sums[1] / total,
        background: sums[2] / total,
    }
}

/// `|∂ f(image) / ∂ image|` summed over the colour channels, `[H·W]`.
fn gradient(
    model: &Tack,
    image: &[f32],
    (w, h): (usize, usize),
    device: &Device,
    f: impl Fn(&Tack, Tensor<4>) -> Tensor<1>,
) -> Vec<f32> {
    let x = Tensor::<4>::from_data(TensorData::new(image.to_vec(), [1, 3, h, w]), device)
        .require_grad();
    let grads = f(model, x.clone()).sum().backward();
    let g = x
        .grad(&grads)
        .map(|g| g.into_data().try_to_vec::<f32>().unwrap_or_default())
        .unwrap_or_default();
    if g.len() != 3 * w * h {
        return vec![0.0; w * h];
    }
    (0..w * h)
        .map(|i| (0..3).map(|c| g[c * w * h + i].abs()).sum())
        .collect()
}

/// Scales a map to `[0, 1]` by its maximum.
fn normalised(map: &[f32]) -> Vec<f32> {
    let max = map.iter().copied().fold(0.0, f32::max).max(1e-30);
    map.iter().map(|v| v / max).collect()
}

/// Measures the first view of tasks `EVAL_SEED ..` of `sampler` with `model` (on an autodiff
/// `device`); the figure shows the first `shown` tasks, one row each: the image with target
/// (blue) and prediction (red), the encoder's map, the decoder's map.
pub fn run(
    model: &Tack,
    config: &TackConfig,
    device: &Device,
    sampler: &TaskSampler,
    tasks: usize,
    shown: usize,
) -> Result<(SaliencyResult, RgbImage), EvalError> {
    let (w, h) = (config.width, config.height);
    let sigma = target_sigma(config);
    let k = config.embedding_size.min(3);
    let (mut encoder, mut decoder, mut area) = (Vec::new(), Vec::new(), Vec::new());
    let mut rows = Vec::new();
    for seed in EVAL_SEED..EVAL_SEED + tasks as u64 {
        let task = sampler.sample(seed)?;
        let view = &task.views[0];
        let Input { rgb, point, mask } = input(view, config);
        let target_data = gaussian_target(w, h, point.x as f32, point.y as f32, sigma);
        let target =
            || Tensor::<4>::from_data(TensorData::new(target_data.clone(), [1, 1, h, w]), device);
        let embedding = model
            .encode(
                Tensor::from_data(TensorData::new(rgb.clone(), [1, 3, h, w]), device),
                target(),
            )
            .detach();
        let enc_maps: Vec<Vec<f32>> = (0..k)
            .map(|c| {
                gradient(model, &rgb, (w, h), device, |m, x| {
                    m.encode(x, target()).narrow(1, c, 1).reshape([1])
                })
            })
            .collect();
        let position = |axis: usize| {
            gradient(model, &rgb, (w, h), device, |m, x| {
                soft_argmax(m.decode(embedding.clone(), x).heatmap)
                    .narrow(1, axis, 1)
                    .reshape([1])
            })
        };
        let dec_maps = [position(0), position(1)];
        let region = regions(&mask, w, h);
        let sum = |maps: &[Vec<f32>]| -> Vec<f32> {
            (0..w * h)
                .map(|i| maps.iter().map(|m| m[i]).sum())
                .collect()
        };
        encoder.push(shares(&sum(&enc_maps), &region));
        decoder.push(shares(&sum(&dec_maps), &region));
        area.push(shares(&vec![1.0; w * h], &region));
        if rows.len() < shown {
            let predicted = soft_argmax(
                model
                    .decode(
                        embedding.clone(),
                        Tensor::from_data(TensorData::new(rgb.clone(), [1, 3, h, w]), device),
                    )
                    .heatmap,
            )
            .into_data()
            .try_to_vec::<f32>()
            .unwrap_or_default();
            let tile = picture(w as u32, h as u32, &rgb);
            let scale_up = |img: &RgbImage| {
                image::imageops::resize(
                    img,
                    4 * w as u32,
                    4 * h as u32,
                    image::imageops::FilterType::Nearest,
                )
            };
            let mut tile = scale_up(&tile);
            draw_cross(
                &mut tile,
                4.0 * point.x + 1.5,
                4.0 * point.y + 1.5,
                TARGET_MARK,
            );
            if let [px, py] = predicted[..] {
                let (px, py) = (f64::from(px), f64::from(py));
                draw_cross(&mut tile, 4.0 * px + 1.5, 4.0 * py + 1.5, PREDICTION_MARK);
            }
            let enc: Vec<Vec<f32>> = enc_maps.iter().map(|m| normalised(m)).collect();
            let dec: Vec<Vec<f32>> = dec_maps.iter().map(|m| normalised(m)).collect();
            let colour = |maps: &[Vec<f32>]| {
                RgbImage::from_fn(w as u32, h as u32, |x, y| {
                    let i = y as usize * w + x as usize;
                    Rgb(std::array::from_fn(|c| {
                        maps.get(c).map_or(0, |m| (m[i] * 255.0).round() as u8)
                    }))
                })
            };
            rows.push(row(
                &[tile, scale_up(&colour(&enc)), scale_up(&colour(&dec))],
                1,
            ));
        }
    }
    let mean = |all: &[Shares]| {
        let n = all.len().max(1) as f64;
        Shares {
            outline: all.iter().map(|s| s.outline).sum::<f64>() / n,
            inside: all.iter().map(|s| s.inside).sum::<f64>() / n,
            background: all.iter().map(|s| s.background).sum::<f64>() / n,
        }
    };
    let result = SaliencyResult {
        tasks,
        encoder: mean(&encoder),
        decoder: mean(&decoder),
        area: mean(&area),
    };
    Ok((result, stack(&rows)))
}

/// Images one under another with a 2-pixel gap.
pub fn stack(rows: &[RgbImage]) -> RgbImage {
    let w = rows.iter().map(|r| r.width()).max().unwrap_or(1);
    let h: u32 = rows.iter().map(|r| r.height() + 2).sum::<u32>().max(1);
    let mut out = RgbImage::from_pixel(w, h, Rgb([40, 40, 48]));
    let mut y = 0;
    for r in rows {
        image::imageops::overlay(&mut out, r, 0, i64::from(y));
        y += r.height() + 2;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::shoe::Split;
    use crate::data::task::TaskConfig;
    use crate::model::tests::tiny_config;

    #[test]
    fn regions_split_a_square_mask_into_band_inside_and_background() {
        // A 4×4 shoe in a 6×6 input: its 12 border pixels and the 16 background pixels beside
        // them form the band (an edge on either side), 4 pixels are inside, and the 4 corners
        // of the input are background.
        let mask: Vec<bool> = (0..36)
            .map(|i| (1..5).contains(&(i % 6)) && (1..5).contains(&(i / 6)))
            .collect();
        let r = regions(&mask, 6, 6);
        assert_eq!(r.iter().filter(|&&x| x == 1).count(), 4);
        assert_eq!(r.iter().filter(|&&x| x == 0).count(), 12 + 16);
        let s = shares(&[1.0; 36], &r);
        assert!((s.outline + s.inside + s.background - 1.0).abs() < 1e-12);
        assert!((s.inside - 4.0 / 36.0).abs() < 1e-12);
    }

    #[test]
    fn gradients_are_measured_and_drawn() {
        let dev = Device::flex().autodiff();
        let config = tiny_config();
        let model = config.init(&dev).unwrap();
        let sampler = TaskSampler::new(TaskConfig::default(), vec![Split::Eval.shoe(0).1]).unwrap();
        let (result, figure) = run(&model, &config, &dev, &sampler, 2, 1).unwrap();
        for s in [result.encoder, result.decoder, result.area] {
            assert!(
                (s.outline + s.inside + s.background - 1.0).abs() < 1e-9,
                "{s:?}"
            );
        }
        assert!(result.encoder.outline + result.encoder.inside > 0.0);
        assert_eq!(figure.width(), 3 * (4 * config.width as u32 + 2));
    }
}
