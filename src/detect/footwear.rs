//! Where the shoes are in a whole photo: the boxes of the pretrained footwear detector
//! ([`crate::model::footwear`]), decoded from its anchors and thinned by non-maximum
//! suppression, as MediaPipe's Objectron graph does before its 3D box network.
//!
//! The photo is stretched to the network's 300×300 input (its training resized without
//! keeping the aspect, and so does MediaPipe). Each of the 1917 anchors, SSD's grid of default
//! boxes over six maps ([`anchors`]), gets a box encoding relative to it ([`decode`]) and
//! class logits; a box's footwear score is the most likely of Boot, High heels and Footwear
//! ([`footwear_score`]). Boxes scoring at least [`MIN_SCORE`] are kept, the best of every
//! overlapping group ([`suppress`]).

use burn::tensor::{Device, Tensor, TensorData};
use image::imageops::{FilterType, resize};
use image::{ImageBuffer, Rgb};

use super::DetectError;
use super::image::PlanarRgb;
use crate::model::footwear::{ANCHORS_PER_CELL, CLASSES, FootwearNet, SIDE};

/// The Open Images classes that are a shoe: Boot, High heels and Footwear (the labels'
/// indices; 0 is the background).
pub const FOOTWEAR_CLASSES: [usize; 3] = [2, 17, 19];

/// The least footwear score of a box that is kept (MediaPipe's Objectron uses 0.5).
pub const MIN_SCORE: f32 = 0.5;

/// Boxes overlapping a better one by more than this intersection over union are dropped
/// (MediaPipe's).
pub const SUPPRESSION_IOU: f64 = 0.5;

/// The pretrained detector's weights (`scripts/import-footwear`). Native builds only: the page
/// fetches them when a photo needs them.
#[cfg(not(target_arch = "wasm32"))]
pub const PRETRAINED: &[u8] = include_bytes!("../../weights/footwear-ssd.safetensors");

/// Smallest and largest anchor scale of SSD's six maps, as a fraction of the input's side.
const SCALES: (f64, f64) = (0.2, 0.95);
/// The aspect ratios (width / height) of the anchors of every cell past the first map.
const ASPECTS: [f64; 5] = [1.0, 2.0, 0.5, 3.0, 0.3333];
/// Input pixels per cell of each map.
const STRIDES: [usize; 6] = [16, 32, 64, 128, 256, 512];
/// Divisors of the encoded centre offsets and of the encoded log sizes (TensorFlow's box coder).
const CENTRE_SCALE: f64 = 10.0;
const SIZE_SCALE: f64 = 5.0;

/// A default box, in fractions of the input: centre and size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    /// Centre, across.
    pub x: f64,
    /// Centre, down.
    pub y: f64,
    /// Width.
    pub width: f64,
    /// Height.
    pub height: f64,
}

/// SSD's anchors for the 300×300 input, in the network's output order (map, row, column,
/// anchor). Map `l` of six has scale `s_l` from 0.2 to 0.95 in equal steps; its cells carry one
/// anchor per aspect ratio `a` (width `s_l·√a`, height `s_l/√a`) and one square anchor of
/// scale `√(s_l·s_{l+1})` (`s_6` = 1). The first map carries three only: a square of 0.1 and
/// `s_0` at 2 and ½, as TensorFlow's `reduce_boxes_in_lowest_layer` makes them.
pub fn anchors() -> Vec<Anchor> {
    let layers = STRIDES.len();
    let scale = |l: usize| SCALES.0 + (SCALES.1 - SCALES.0) * l as f64 / (layers - 1) as f64;
    let mut all = Vec::new();
    for (l, stride) in STRIDES.into_iter().enumerate() {
        let shapes: Vec<(f64, f64)> = if l == 0 {
            vec![(0.1, 1.0), (scale(0), 2.0), (scale(0), 0.5)]
        } else {
            let next = if l + 1 == layers { 1.0 } else { scale(l + 1) };
            ASPECTS
                .iter()
                .map(|&a| (scale(l), a))
                .chain([((scale(l) * next).sqrt(), 1.0)])
                .collect()
        };
        debug_assert_eq!(shapes.len(), ANCHORS_PER_CELL[l]);
        let cells = SIDE.div_ceil(stride);
        for row in 0..cells {
            for column in 0..cells {
                for &(s, a) in &shapes {
                    all.push(Anchor {
                        x: (column as f64 + 0.5) / cells as f64,
                        y: (row as f64 + 0.5) / cells as f64,
                        width: s * a.sqrt(),
                        height: s / a.sqrt(),
                    });
                }
            }
        }
    }
    all
}

/// The box an anchor's raw encoding `[ty, tx, th, tw]` describes, `[x0, y0, x1, y1]` in
/// fractions of the input: the centre moves by a tenth of the encoding times the anchor's
/// size, the sides scale by `exp` of a fifth of theirs.
pub fn decode(raw: [f32; 4], anchor: &Anchor) -> [f64; 4] {
    let [ty, tx, th, tw] = raw.map(f64::from);
    let y = anchor.y + ty / CENTRE_SCALE * anchor.height;
    let x = anchor.x + tx / CENTRE_SCALE * anchor.width;
    let h = (th / SIZE_SCALE).exp() * anchor.height;
    let w = (tw / SIZE_SCALE).exp() * anchor.width;
    [x - 0.5 * w, y - 0.5 * h, x + 0.5 * w, y + 0.5 * h]
}

/// How surely a box is a shoe: the largest sigmoid of its [`FOOTWEAR_CLASSES`] logits (the
/// classes are independent sigmoids, not a softmax).
pub fn footwear_score(logits: &[f32]) -> f32 {
    FOOTWEAR_CLASSES
        .iter()
        .map(|&c| 1.0 / (1.0 + (-logits[c]).exp()))
        .fold(0.0, f32::max)
}

/// A shoe found in a photo: its box in the photo's pixels (edges) and its score.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShoeBox {
    /// Left, top, right and bottom edges.
    pub edges: [f64; 4],
    /// Footwear score in `[0, 1]`.
    pub score: f32,
}

impl ShoeBox {
    /// Width times height (zero for an empty box).
    pub fn area(&self) -> f64 {
        area(&self.edges)
    }

    /// Intersection over union with `other`.
    pub fn iou(&self, other: &ShoeBox) -> f64 {
        iou(&self.edges, &other.edges)
    }

    /// Whether a point lies in the box.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let [x0, y0, x1, y1] = self.edges;
        (x0..=x1).contains(&x) && (y0..=y1).contains(&y)
    }
}

fn area(b: &[f64; 4]) -> f64 {
    (b[2] - b[0]).max(0.0) * (b[3] - b[1]).max(0.0)
}

/// Intersection over union of two boxes `[x0, y0, x1, y1]` (0 where both are empty).
pub fn iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let inter = area(&[
        a[0].max(b[0]),
        a[1].max(b[1]),
        a[2].min(b[2]),
        a[3].min(b[3]),
    ]);
    let union = area(a) + area(b) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// Greedy non-maximum suppression: boxes by falling score, each kept unless it overlaps a kept
/// one by more than `max_iou`.
pub fn suppress(mut boxes: Vec<ShoeBox>, max_iou: f64) -> Vec<ShoeBox> {
    boxes.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut kept: Vec<ShoeBox> = Vec::new();
    for b in boxes {
        if kept.iter().all(|k| k.iou(&b) <= max_iou) {
            kept.push(b);
        }
    }
    kept
}

/// The shoes in the network's outputs for one image (`encodings` `[1917·4]`, `logits`
/// `[1917·24]`): every anchor scoring at least `min_score`, decoded, in the `image`'s pixels
/// (`(width, height)`), suppressed, best first.
pub fn shoe_boxes(
    encodings: &[f32],
    logits: &[f32],
    anchors: &[Anchor],
    image: (usize, usize),
    min_score: f32,
) -> Vec<ShoeBox> {
    let (w, h) = (image.0 as f64, image.1 as f64);
    let found = anchors
        .iter()
        .zip(encodings.chunks_exact(4).zip(logits.chunks_exact(CLASSES)))
        .filter_map(|(anchor, (raw, classes))| {
            let score = footwear_score(classes);
            (score >= min_score).then(|| {
                let [x0, y0, x1, y1] = decode([raw[0], raw[1], raw[2], raw[3]], anchor);
                ShoeBox {
                    edges: [
                        (x0 * w).clamp(0.0, w),
                        (y0 * h).clamp(0.0, h),
                        (x1 * w).clamp(0.0, w),
                        (y1 * h).clamp(0.0, h),
                    ],
                    score,
                }
            })
        })
        .collect();
    suppress(found, SUPPRESSION_IOU)
}

/// A planar RGB image in `[0, 1]` as the network's input: stretched to 300×300 (triangle
/// filter), in `[−1, 1]`, planar.
pub fn network_input(image: &PlanarRgb) -> Vec<f32> {
    let (w, h) = (image.width(), image.height());
    let planar = image.planar();
    let plane = w * h;
    let img: ImageBuffer<Rgb<f32>, Vec<f32>> = ImageBuffer::from_fn(w as u32, h as u32, |x, y| {
        let i = y as usize * w + x as usize;
        Rgb([planar[i], planar[plane + i], planar[2 * plane + i]])
    });
    let small = resize(&img, SIDE as u32, SIDE as u32, FilterType::Triangle);
    let mut out = vec![0.0; 3 * SIDE * SIDE];
    for (i, px) in small.pixels().enumerate() {
        for c in 0..3 {
            out[c * SIDE * SIDE + i] = px.0[c].clamp(0.0, 1.0) * 2.0 - 1.0;
        }
    }
    out
}

/// The footwear detector: the network on a device, and its anchors.
#[derive(Debug)]
pub struct FootwearDetector {
    net: FootwearNet,
    anchors: Vec<Anchor>,
    device: Device,
    min_score: f32,
}

impl FootwearDetector {
    /// The detector from `scripts/import-footwear`'s safetensors bytes.
    pub fn new(weights: &[u8], device: Device) -> Result<Self, DetectError> {
        let net = FootwearNet::from_safetensors(weights, &device)
            .map_err(|e| DetectError::FootwearWeights(e.to_string()))?;
        Ok(Self {
            net,
            anchors: anchors(),
            device,
            min_score: MIN_SCORE,
        })
    }

    /// The detector of the shipped weights ([`PRETRAINED`]) on `device`.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn pretrained(device: Device) -> Result<Self, DetectError> {
        Self::new(PRETRAINED, device)
    }

    /// The detector keeping boxes that score at least `min_score` (default [`MIN_SCORE`]).
    pub fn with_min_score(self, min_score: f32) -> Self {
        Self { min_score, ..self }
    }

    /// The shoes in each image, best first (none: no shoe there).
    pub async fn find(&self, images: &[&PlanarRgb]) -> Result<Vec<Vec<ShoeBox>>, DetectError> {
        if images.is_empty() {
            return Ok(Vec::new());
        }
        let n = images.len();
        let planar: Vec<f32> = images.iter().flat_map(|i| network_input(i)).collect();
        let input =
            Tensor::<4>::from_data(TensorData::new(planar, [n, 3, SIDE, SIDE]), &self.device);
        let (encodings, logits) = self.net.forward(input);
        let read = |t: Tensor<3>| async move {
            t.into_data_async()
                .await
                .map_err(|e| format!("{e:?}"))
                .and_then(|d| d.try_to_vec::<f32>().map_err(|e| format!("{e:?}")))
                .map_err(|message| DetectError::Backend {
                    backend: "footwear detector".into(),
                    message,
                })
        };
        let (encodings, logits) = (read(encodings).await?, read(logits).await?);
        let per = self.anchors.len();
        Ok(images
            .iter()
            .enumerate()
            .map(|(i, image)| {
                shoe_boxes(
                    &encodings[i * per * 4..(i + 1) * per * 4],
                    &logits[i * per * CLASSES..(i + 1) * per * CLASSES],
                    &self.anchors,
                    (image.width(), image.height()),
                    self.min_score,
                )
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn the_anchors_are_ssds_grid() {
        let all = anchors();
        assert_eq!(all.len(), 1917); // 19²·3 + (10² + 5² + 3² + 2² + 1)·6
        // The first cell of the 19×19 map: a square of 0.1, then scale 0.2 at 2 and ½.
        let r2 = 2f64.sqrt();
        let first = [(0.1, 0.1), (0.2 * r2, 0.2 / r2), (0.2 / r2, 0.2 * r2)];
        for (a, (w, h)) in all.iter().zip(first) {
            assert!(close(a.x, 0.5 / 19.0) && close(a.y, 0.5 / 19.0));
            assert!(close(a.width, w) && close(a.height, h), "{a:?}");
        }
        // Row 0, column 1 of the first map comes next: the column moves fastest.
        assert!(close(all[3].x, 1.5 / 19.0) && close(all[3].y, 0.5 / 19.0));
        // The 10×10 map starts at 1083 with scale 0.2 + 0.75/5 = 0.35, its sixth anchor the
        // square between 0.35 and 0.5: √0.175.
        let second = &all[1083..1089];
        assert!(close(second[0].width, 0.35) && close(second[0].x, 0.05));
        assert!(close(second[3].width, 0.35 * 3f64.sqrt()));
        assert!(close(second[5].width, 0.175f64.sqrt()));
        // The last: the 1×1 map's square between 0.95 and 1, centred.
        let last = all.last().unwrap();
        assert!(close(last.x, 0.5) && close(last.width, 0.95f64.sqrt()));
    }

    #[test]
    fn decoding_moves_and_scales_the_anchor() {
        let anchor = Anchor {
            x: 0.5,
            y: 0.4,
            width: 0.2,
            height: 0.1,
        };
        // Zero encodes the anchor itself.
        let b = decode([0.0; 4], &anchor);
        assert!(close(b[0], 0.4) && close(b[1], 0.35) && close(b[2], 0.6) && close(b[3], 0.45));
        // ty = 10 moves the centre down one anchor height; tw = 5 widens it e times.
        let b = decode([10.0, 0.0, 0.0, 5.0], &anchor);
        let w = 0.2 * 1f64.exp();
        assert!(close(0.5 * (b[1] + b[3]), 0.5) && close(b[2] - b[0], w));
    }

    #[test]
    fn the_footwear_score_is_the_surest_shoe_class() {
        let mut logits = vec![-10.0f32; CLASSES];
        logits[4] = 5.0; // a person: not a shoe
        assert!(footwear_score(&logits) < 1e-4);
        logits[17] = 0.0; // high heels at even odds
        logits[19] = 2.0; // footwear: 1/(1 + e⁻²) = 0.8808
        assert!((footwear_score(&logits) - 0.880_797).abs() < 1e-5);
    }

    #[test]
    fn overlap_and_suppression_by_hand() {
        let b = |x0, score| ShoeBox {
            edges: [x0, 0.0, x0 + 10.0, 10.0],
            score,
        };
        // Shifted by 2 of 10: intersection 80, union 120.
        assert!(close(b(0.0, 1.0).iou(&b(2.0, 1.0)), 80.0 / 120.0));
        assert_eq!(b(0.0, 1.0).iou(&b(20.0, 1.0)), 0.0);
        assert_eq!(iou(&[0.0; 4], &[0.0; 4]), 0.0);
        // Shifted by 4: 60 / 140 = 0.43, kept beside the best; by 2 it goes.
        let kept = suppress(
            vec![b(2.0, 0.7), b(0.0, 0.9), b(4.0, 0.8), b(30.0, 0.6)],
            0.5,
        );
        let starts: Vec<f64> = kept.iter().map(|k| k.edges[0]).collect();
        assert_eq!(starts, vec![0.0, 4.0, 30.0]);
    }

    #[test]
    fn boxes_come_out_in_the_images_pixels() {
        // One confident anchor (the 10×10 map's first, scale 0.35, centred at 0.05), encoded
        // as itself, in a 400×200 image: x 0.05 ± 0.175 → clamped to 0 … 90 px, y −0.125 …
        // 0.225 → 0 … 45 px.
        let all = anchors();
        let mut logits = vec![-20.0f32; all.len() * CLASSES];
        logits[1083 * CLASSES + 19] = 3.0;
        let encodings = vec![0.0f32; all.len() * 4];
        let found = shoe_boxes(&encodings, &logits, &all, (400, 200), MIN_SCORE);
        assert_eq!(found.len(), 1);
        let [x0, y0, x1, y1] = found[0].edges;
        assert!(close(x0, 0.0) && close(x1, 90.0) && close(y0, 0.0) && close(y1, 45.0));
        assert!(found[0].contains(10.0, 10.0) && !found[0].contains(100.0, 10.0));
    }

    #[test]
    fn a_flat_grey_image_has_no_shoe() {
        let dev = Device::flex();
        let detector = FootwearDetector::pretrained(dev).unwrap();
        let grey = PlanarRgb::from_planar(64, 48, vec![0.5; 3 * 64 * 48]).unwrap();
        let found = futures_lite::future::block_on(detector.find(&[&grey])).unwrap();
        assert!(found[0].is_empty(), "{found:?}");
    }
}
