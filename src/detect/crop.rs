//! Automatic cropping around the shoe: a whole photo in, the shoe filling the model's view.
//!
//! A phone photo shows the shoe at any size; letterboxed whole into the model input, a shoe at a
//! fifth of the frame gets a fifth of the model's pixels. The detector therefore looks twice
//! ([`super::Detector::with_crop`]): a first pass over the whole image gives the network's own
//! segmentation of the shoe, [`shoe_region`] turns it into a window around the shoe at the
//! model's aspect, and the detection runs again on that window. Its heatmap is pasted back over
//! the whole image ([`paste`]), so a detection reads the same with or without the crop.

use nalgebra::Point2;

use crate::heatmap::Heatmap;

/// A window of an image, pixels: top-left corner and size (both sides at least 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Region {
    /// Column of the left edge.
    pub x: usize,
    /// Row of the top edge.
    pub y: usize,
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
}

impl Region {
    /// Whether a point of the image (pixel-centre convention) lies in the window.
    pub fn contains(&self, p: Point2<f64>) -> bool {
        let q = self.to_window(p);
        (-0.5..=self.width as f64 - 0.5).contains(&q.x)
            && (-0.5..=self.height as f64 - 0.5).contains(&q.y)
    }

    /// A point of the image in the window's pixels.
    pub fn to_window(&self, p: Point2<f64>) -> Point2<f64> {
        Point2::new(p.x - self.x as f64, p.y - self.y as f64)
    }

    /// A point of the window in the image's pixels.
    pub fn to_image(&self, p: Point2<f64>) -> Point2<f64> {
        Point2::new(p.x + self.x as f64, p.y + self.y as f64)
    }
}

/// A photo whose longer side passes this many pixels is a whole photo, the shoe perhaps small
/// in it: `tack detect` and the page then crop around the shoe by default (the model sees 320
/// pixels across).
pub const WHOLE_PHOTO_SIDE: usize = 1000;

/// Margin added around the shoe's box on each side, as a fraction of the box's longer side: the
/// training views show the shoe with background around it (20–90 % of the width).
pub const MARGIN: f64 = 0.2;

/// Pixels of the segmentation grid that must be shoe for a crop to be made: fewer is noise.
pub const MIN_SHOE_CELLS: usize = 6;

/// A window no smaller than this fraction of the image's sides: the network has seen shoes at
/// most 90 % of the frame wide, and a tiny window of a wrong segmentation loses the shoe.
pub const MIN_SIDE_FRACTION: f64 = 0.25;

/// Windows covering more than this fraction of the image's area are not worth a second pass.
pub const MAX_AREA_FRACTION: f64 = 0.7;

/// Tiles a side is cut into by [`tiles`]: each half the image's side, a quarter apart.
pub const TILES_PER_SIDE: usize = 3;

/// Overlapping tiles of an image, row by row: [`TILES_PER_SIDE`]² windows, each half the
/// image's width and height, a quarter of it apart, so that a shoe up to a quarter of the
/// image across lies whole in one of them. The network, which sees 320 pixels across, then
/// sees a small shoe twice as large as in the image letterboxed whole.
pub fn tiles((w, h): (usize, usize)) -> Vec<Region> {
    let (tw, th) = ((w / 2).max(1), (h / 2).max(1));
    let at = |k: usize, side: usize, tile: usize| (side - tile) * k / (TILES_PER_SIDE - 1);
    (0..TILES_PER_SIDE)
        .flat_map(|j| {
            (0..TILES_PER_SIDE).map(move |i| Region {
                x: at(i, w, tw),
                y: at(j, h, th),
                width: tw,
                height: th,
            })
        })
        .collect()
}

/// The cells of a `grid`-sized map connected to its peak (8-neighbours) whose value is within
/// `drop` of the peak's: the region that looks like the annotation around the place that looks
/// most like it (issue 42's "correlation peak as the region", with the cost volume's cosine map
/// as `map`). All false for an empty grid; non-finite values are never in the region.
pub fn peak_region(map: &[f32], (gw, gh): (usize, usize), drop: f32) -> Vec<bool> {
    let mut region = vec![false; gw * gh];
    let Some((peak, &best)) = map
        .iter()
        .take(gw * gh)
        .enumerate()
        .filter(|(_, v)| v.is_finite())
        .max_by(|a, b| a.1.total_cmp(b.1))
    else {
        return region;
    };
    let floor = best - drop;
    let mut stack = vec![peak];
    region[peak] = true;
    while let Some(k) = stack.pop() {
        let (x, y) = ((k % gw) as isize, (k / gw) as isize);
        for (dx, dy) in (-1..=1).flat_map(|dy| (-1..=1).map(move |dx| (dx, dy))) {
            let (u, v) = (x + dx, y + dy);
            if u < 0 || v < 0 || u >= gw as isize || v >= gh as isize {
                continue;
            }
            let n = v as usize * gw + u as usize;
            if !region[n] && map[n] >= floor {
                region[n] = true;
                stack.push(n);
            }
        }
    }
    region
}

/// The window to detect in: the box of the cells that `shoe` marks ([`mask_box`]) made a window
/// by [`window_around`]. `None` where the mask has fewer than [`MIN_SHOE_CELLS`] cells or the
/// window would cover most of the image anyway.
pub fn shoe_region(
    shoe: &[bool],
    grid: (usize, usize),
    image: (usize, usize),
    include: Option<Point2<f64>>,
    aspect: f64,
) -> Option<Region> {
    window_around(mask_box(shoe, grid, image)?, image, include, aspect)
}

/// The box (`[x0, y0, x1, y1]`, edges in the `image`'s pixels) of the cells that `shoe` marks,
/// a `grid`-sized mask laid over the whole image; `None` where fewer than [`MIN_SHOE_CELLS`]
/// are marked.
pub fn mask_box(shoe: &[bool], grid: (usize, usize), image: (usize, usize)) -> Option<[f64; 4]> {
    let (gw, gh) = grid;
    let (w, h) = (image.0 as f64, image.1 as f64);
    if shoe.iter().filter(|&&s| s).count() < MIN_SHOE_CELLS || gw == 0 || gh == 0 {
        return None;
    }
    let (mut x0, mut y0, mut x1, mut y1) = (f64::INFINITY, f64::INFINITY, 0.0f64, 0.0f64);
    for (k, _) in shoe.iter().enumerate().filter(|(_, s)| **s) {
        let (u, v) = ((k % gw) as f64, (k / gw) as f64);
        x0 = x0.min(u * w / gw as f64);
        x1 = x1.max((u + 1.0) * w / gw as f64);
        y0 = y0.min(v * h / gh as f64);
        y1 = y1.max((v + 1.0) * h / gh as f64);
    }
    Some([x0, y0, x1, y1])
}

/// The window to detect in around a shoe's box (`[x0, y0, x1, y1]`, edges in the `image`'s
/// pixels): the box grown by [`MARGIN`] and to contain `include` (a clicked point), widened to
/// the model's `aspect` (width / height), at least [`MIN_SIDE_FRACTION`] of the image, shifted
/// inside it. `None` where the window would cover most of the image anyway.
pub fn window_around(
    shoe: [f64; 4],
    image: (usize, usize),
    include: Option<Point2<f64>>,
    aspect: f64,
) -> Option<Region> {
    let (w, h) = (image.0 as f64, image.1 as f64);
    let [mut x0, mut y0, mut x1, mut y1] = shoe;
    let margin = MARGIN * (x1 - x0).max(y1 - y0);
    (x0, y0, x1, y1) = (x0 - margin, y0 - margin, x1 + margin, y1 + margin);
    if let Some(p) = include {
        // At least a pixel, so the click stays inside the window's pixel centres.
        let pad = (0.5 * margin).max(1.0);
        (x0, y0) = (x0.min(p.x - pad), y0.min(p.y - pad));
        (x1, y1) = (x1.max(p.x + pad), y1.max(p.y + pad));
    }
    let (mut bw, mut bh) = (x1 - x0, y1 - y0);
    if bw / bh < aspect {
        bw = bh * aspect;
    } else {
        bh = bw / aspect;
    }
    bw = bw.max(MIN_SIDE_FRACTION * w).min(w);
    bh = bh.max(MIN_SIDE_FRACTION * h).min(h);
    if bw * bh > MAX_AREA_FRACTION * w * h {
        return None;
    }
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let left = (cx - 0.5 * bw).clamp(0.0, w - bw);
    let top = (cy - 0.5 * bh).clamp(0.0, h - bh);
    // Whole pixels covering the window.
    let (x, y) = (left.floor() as usize, top.floor() as usize);
    let (x, y) = (x.min(image.0 - 1), y.min(image.1 - 1));
    Some(Region {
        x,
        y,
        width: ((left + bw).ceil() as usize).clamp(x + 1, image.0) - x,
        height: ((top + bh).ceil() as usize).clamp(y + 1, image.1) - y,
    })
}

/// The heatmap of a detection in `region` laid over the whole `image` on a `grid`-sized map:
/// each cell takes the bilinear logit of the window's heatmap where the cell's centre falls,
/// and the window's lowest logit outside it (where the model never looked).
pub fn paste(
    window: &Heatmap,
    region: Region,
    grid: (usize, usize),
    image: (usize, usize),
) -> Result<Heatmap, crate::heatmap::HeatmapError> {
    let (gw, gh) = grid;
    let (ww, wh) = (window.width(), window.height());
    let logits = window.logits();
    let low = logits.iter().copied().fold(f32::INFINITY, f32::min);
    let at = |u: usize, v: usize| logits[v.min(wh - 1) * ww + u.min(ww - 1)];
    let cells = (0..gw * gh)
        .map(|k| {
            let (u, v) = ((k % gw) as f64, (k / gw) as f64);
            // Cell centre in image pixels, then in the window, then in its heatmap.
            let x = (u + 0.5) * image.0 as f64 / gw as f64 - 0.5 - region.x as f64;
            let y = (v + 0.5) * image.1 as f64 / gh as f64 - 0.5 - region.y as f64;
            let inside = (-0.5..=region.width as f64 - 0.5).contains(&x)
                && (-0.5..=region.height as f64 - 0.5).contains(&y);
            if !inside {
                return low;
            }
            let hx = ((x + 0.5) * ww as f64 / region.width as f64 - 0.5).max(0.0);
            let hy = ((y + 0.5) * wh as f64 / region.height as f64 - 0.5).max(0.0);
            let (u0, v0) = (hx.floor() as usize, hy.floor() as usize);
            let (fx, fy) = ((hx - u0 as f64) as f32, (hy - v0 as f64) as f32);
            let top = at(u0, v0) * (1.0 - fx) + at(u0 + 1, v0) * fx;
            let bottom = at(u0, v0 + 1) * (1.0 - fx) + at(u0 + 1, v0 + 1) * fx;
            top * (1.0 - fy) + bottom * fy
        })
        .collect();
    Heatmap::new(gw, gh, cells)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mask(grid: (usize, usize), cells: &[(usize, usize)]) -> Vec<bool> {
        let mut m = vec![false; grid.0 * grid.1];
        for &(u, v) in cells {
            m[v * grid.0 + u] = true;
        }
        m
    }

    #[test]
    fn the_window_surrounds_the_shoe_at_the_models_aspect() {
        // A 40×30 grid over a 4000×3000 photo: cells are 100 px. The shoe covers columns 10–19
        // and rows 12–15, the box x 1000–2000, y 1200–1600; a margin of 0.2·1000 = 200 px gives
        // 800–2200 × 1000–1800 (1400×800), widened to 4:3: 1400×1050 about the centre
        // (1500, 1400): x 800–2200, y 875–1925.
        let cells: Vec<_> = (10..20)
            .flat_map(|u| (12..16).map(move |v| (u, v)))
            .collect();
        let r = shoe_region(
            &mask((40, 30), &cells),
            (40, 30),
            (4000, 3000),
            None,
            4.0 / 3.0,
        )
        .unwrap();
        assert_eq!(
            r,
            Region {
                x: 800,
                y: 875,
                width: 1400,
                height: 1050
            }
        );
        // A click outside the box pulls the window over it.
        let clicked = shoe_region(
            &mask((40, 30), &cells),
            (40, 30),
            (4000, 3000),
            Some(Point2::new(3000.0, 1400.0)),
            4.0 / 3.0,
        )
        .unwrap();
        assert!(clicked.x + clicked.width > 3000 && clicked.x <= 800);
        assert!(clicked.contains(Point2::new(3000.0, 1400.0)));
    }

    #[test]
    fn a_click_is_always_inside_its_window() {
        // Small images, where whole-pixel rounding matters: every click at the edge of a blob,
        // or anywhere in the image (pixel centres −0.5 to side − 0.5), ends up inside the
        // window made for it.
        let blob: Vec<_> = (10..14)
            .flat_map(|u| (20..24).map(move |v| (u, v)))
            .collect();
        let shoe = mask((40, 30), &blob);
        for (x, y) in [
            (25.85, 47.4),
            (-0.5, -0.5),
            (64.0, 47.0),
            (30.2, 40.9),
            (12.5, 47.5),
        ] {
            let p = Point2::new(x, y);
            if let Some(r) = shoe_region(&shoe, (40, 30), (65, 48), Some(p), 4.0 / 3.0) {
                assert!(r.contains(p), "{p} outside {r:?}");
                assert!(r.x + r.width <= 65 && r.y + r.height <= 48, "{r:?}");
            }
        }
    }

    #[test]
    fn windows_stay_inside_the_image_and_are_refused_when_useless() {
        // A shoe in the corner: the window is shifted inside the image.
        let corner: Vec<_> = (0..4).flat_map(|u| (0..3).map(move |v| (u, v))).collect();
        let r = shoe_region(
            &mask((40, 30), &corner),
            (40, 30),
            (400, 300),
            None,
            4.0 / 3.0,
        )
        .unwrap();
        assert_eq!((r.x, r.y), (0, 0));
        assert!(r.width <= 400 && r.height <= 300);
        // Too few cells, or a shoe filling the frame: no crop.
        assert_eq!(
            shoe_region(
                &mask((40, 30), &[(3, 3)]),
                (40, 30),
                (400, 300),
                None,
                4.0 / 3.0
            ),
            None
        );
        let all: Vec<_> = (2..38).flat_map(|u| (2..28).map(move |v| (u, v))).collect();
        assert_eq!(
            shoe_region(&mask((40, 30), &all), (40, 30), (400, 300), None, 4.0 / 3.0),
            None
        );
        // A tiny blob still gives a window of at least a quarter of each side.
        let blob: Vec<_> = (20..23)
            .flat_map(|u| (15..17).map(move |v| (u, v)))
            .collect();
        let r = shoe_region(
            &mask((40, 30), &blob),
            (40, 30),
            (400, 300),
            None,
            4.0 / 3.0,
        )
        .unwrap();
        assert!(r.width >= 100 && r.height >= 75, "{r:?}");
    }

    #[test]
    fn tiles_cover_the_image_and_hold_any_quarter_of_it_whole() {
        let (w, h) = (640, 480);
        let t = tiles((w, h));
        assert_eq!(t.len(), 9);
        // By hand: x at 0, 160, 320; y at 0, 120, 240; each 320 × 240.
        assert_eq!(
            t.iter().map(|r| (r.x, r.y)).collect::<Vec<_>>(),
            [0, 120, 240]
                .iter()
                .flat_map(|&y| [0, 160, 320].map(|x| (x, y)))
                .collect::<Vec<_>>()
        );
        assert!(t.iter().all(|r| (r.width, r.height) == (320, 240)));
        // Every box a quarter of the image across, anywhere, lies whole in some tile.
        for x in (0..=w - w / 4).step_by(7) {
            for y in (0..=h - h / 4).step_by(7) {
                let (x1, y1) = (x + w / 4, y + h / 4);
                assert!(
                    t.iter().any(|r| r.x <= x
                        && r.y <= y
                        && x1 <= r.x + r.width
                        && y1 <= r.y + r.height),
                    "({x}, {y})"
                );
            }
        }
        // An odd size stays inside.
        for r in tiles((101, 77)) {
            assert!(r.x + r.width <= 101 && r.y + r.height <= 77);
        }
    }

    #[test]
    fn a_pasted_heatmap_peaks_where_the_window_did() {
        // A 4×3 window heatmap over the region x 100–199, y 50–124 of a 400×300 image, peaked
        // at its cell (3, 1) — window pixels x 75–99, y 25–49, image x 175–199, y 75–99 — laid
        // on a 40×30 grid (10-px cells): the peak lands in cells 17–19, 7–9.
        let mut logits = vec![0.0f32; 12];
        logits[4 + 3] = 10.0;
        let window = Heatmap::new(4, 3, logits).unwrap();
        let region = Region {
            x: 100,
            y: 50,
            width: 100,
            height: 75,
        };
        let full = paste(&window, region, (40, 30), (400, 300)).unwrap();
        let (x, y) = full.soft_argmax();
        assert!(
            (17.0..=19.5).contains(&x) && (7.0..=9.5).contains(&y),
            "({x}, {y})"
        );
        // Outside the window, the window's lowest logit.
        assert_eq!(full.logits()[0], 0.0);
        assert_eq!(full.logits()[29 * 40 + 39], 0.0);
    }
    #[test]
    fn the_peak_region_is_what_reaches_the_peak_above_the_floor() {
        // 5 × 3, peak 1.0 at (1, 1); the floor at drop 0.3 is 0.7. (3, 1) is high but cut off
        // by the column x = 2 below the floor; (0, 0) touches the peak diagonally.
        #[rustfmt::skip]
        let map = [
            0.8, 0.1, 0.2, 0.9, 0.0,
            0.5, 1.0, 0.6, 0.95, 0.0,
            0.1, 0.75, 0.3, 0.0, f32::NAN,
        ];
        let region = peak_region(&map, (5, 3), 0.3);
        let marked: Vec<usize> = (0..15).filter(|&k| region[k]).collect();
        assert_eq!(marked, [0, 6, 11]);
        // A drop that lets the column through reaches the far side too.
        let wide = peak_region(&map, (5, 3), 0.45);
        assert!(wide[2 * 5 - 2] && wide[3] && wide[7] && !wide[14]);
        // Nothing finite, or nothing at all: no region.
        assert!(!peak_region(&[f32::NAN; 4], (2, 2), 0.3).contains(&true));
        assert!(peak_region(&[], (0, 0), 0.3).is_empty());
    }
}
