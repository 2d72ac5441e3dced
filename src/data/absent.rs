//! Views in which the task's point cannot be found, for the presence head (issue 42): a
//! detector asked for the toe in a photo without the shoe, or in a close-up of the heel, must
//! say "not found" rather than draw a point the user takes for the answer.
//!
//! Two kinds: a view with no shoe at all (the background and maybe a few
//! distractor boxes, rendered by the sampler), and a view of the shoe zoomed in so that the
//! point lies outside the frame ([`out_of_frame_window`]; the sampler draws the window again
//! through the zoomed camera, and [`zoom`]s only the background photo). The second is the hard
//! one: the shoe is there, its appearance near the point may be too, but the point is not.

use nalgebra::Point2;
use rand::RngExt;
use rand::rngs::Xoshiro256PlusPlus;

/// A window of an image in pixels (pixel-centre convention: the window covers
/// `[x − ½, x + width − ½]`), kept at the image's aspect ratio.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// Left edge's pixel column.
    pub x: f64,
    /// Top edge's pixel row.
    pub y: f64,
    /// Width in pixels; the height is `width · h / w`.
    pub width: f64,
}

impl Window {
    /// A point of the image in the pixels of the window zoomed to a `w`-wide image.
    pub fn to_zoomed(&self, p: Point2<f64>, w: usize) -> Point2<f64> {
        let s = w as f64 / self.width;
        Point2::new(
            (p.x - self.x + 0.5) * s - 0.5,
            (p.y - self.y + 0.5) * s - 0.5,
        )
    }
}

/// Shortest side of a zoom window, as a fraction of the image's: at 0.3 the zoomed view shows
/// the shoe 3.3 times larger, about as close as a phone photo of a shoe gets.
const MIN_ZOOM: f64 = 0.3;
/// Longest side of a zoom window: any larger and the point can hardly leave it.
const MAX_ZOOM: f64 = 0.75;
/// Share of a window that must be shoe, so that the view shows the shoe and only the point is
/// missing (a window of background alone is the easy kind of absence).
const MIN_SHOE_SHARE: f64 = 0.1;
/// Draws of a window before giving up on a view.
const TRIES: usize = 40;

/// A zoom window of a `w × h` view whose zoomed image leaves `point` outside the frame by at
/// least `margin` zoomed pixels (so no part of its target's peak is in view) and shows the shoe
/// (`mask`, `[h, w]`, 1 on the shoe) over at least [`MIN_SHOE_SHARE`] of it. `None` when no
/// such window turned up in [`TRIES`] draws (a shoe too small, or the point at its centre).
pub fn out_of_frame_window(
    mask: &[f32],
    w: usize,
    h: usize,
    point: Point2<f64>,
    margin: f64,
    rng: &mut Xoshiro256PlusPlus,
) -> Option<Window> {
    let (wf, hf) = (w as f64, h as f64);
    (0..TRIES).find_map(|_| {
        let width = wf * rng.random_range(MIN_ZOOM..MAX_ZOOM);
        let height = width * hf / wf;
        let window = Window {
            x: rng.random_range(0.0..=wf - width),
            y: rng.random_range(0.0..=hf - height),
            width,
        };
        let p = window.to_zoomed(point, w);
        let outside = p.x < -margin || p.y < -margin || p.x > wf + margin || p.y > hf + margin;
        (outside && shoe_share(mask, w, h, &window) >= MIN_SHOE_SHARE).then_some(window)
    })
}

/// A zoom window of a `w × h` view, as large as [`out_of_frame_window`]'s, whose zoomed image
/// keeps `point` inside the frame by at least `margin` zoomed pixels: the close-up that still
/// shows the point, so that a zoomed view's blur and size say nothing of whether it does. The
/// window's corner is drawn among those that keep the point in; `None` when no size drawn in
/// [`TRIES`] has one (a point outside the view, or too close to its edge).
pub fn in_frame_window(
    w: usize,
    h: usize,
    point: Point2<f64>,
    margin: f64,
    rng: &mut Xoshiro256PlusPlus,
) -> Option<Window> {
    let (wf, hf) = (w as f64, h as f64);
    (0..TRIES).find_map(|_| {
        let width = wf * rng.random_range(MIN_ZOOM..MAX_ZOOM);
        let s = wf / width;
        // Zoomed coordinate (p − corner + ½)·s − ½ within [margin, side − 1 − margin].
        let corner = |p: f64, side: f64, extent: f64| {
            let lo = (p + 0.5 - (side - 0.5 - margin) / s).max(0.0);
            let hi = (p + 0.5 - (margin + 0.5) / s).min(side - extent);
            (lo <= hi).then_some((lo, hi))
        };
        let (x0, x1) = corner(point.x, wf, width)?;
        let (y0, y1) = corner(point.y, hf, width * hf / wf)?;
        Some(Window {
            x: rng.random_range(x0..=x1),
            y: rng.random_range(y0..=y1),
            width,
        })
    })
}

/// The share of `window` that `mask` marks as shoe (nearest pixel per zoomed pixel, on a
/// coarse grid: the choice of a window needs no more).
fn shoe_share(mask: &[f32], w: usize, h: usize, window: &Window) -> f64 {
    const GRID: usize = 16;
    let height = window.width * h as f64 / w as f64;
    let mut shoe = 0usize;
    for j in 0..GRID {
        for i in 0..GRID {
            let x = window.x + (i as f64 + 0.5) / GRID as f64 * window.width - 0.5;
            let y = window.y + (j as f64 + 0.5) / GRID as f64 * height - 0.5;
            let (xi, yi) = (
                x.round().clamp(0.0, w as f64 - 1.0) as usize,
                y.round().clamp(0.0, h as f64 - 1.0) as usize,
            );
            shoe += usize::from(mask[yi * w + xi] > 0.5);
        }
    }
    shoe as f64 / (GRID * GRID) as f64
}

/// The `window` of planar `channels × h × w` values bilinearly zoomed back to `w × h`: zoomed
/// pixel `(x, y)` samples the image at `window.x + (x + ½)·s − ½` (and alike down), `s` the
/// window's width over `w`, edge pixels repeated past the border.
pub fn zoom(planar: &[f32], channels: usize, w: usize, h: usize, window: &Window) -> Vec<f32> {
    let s = window.width / w as f64;
    let plane = w * h;
    let mut out = Vec::with_capacity(channels * plane);
    for c in 0..channels {
        let src = &planar[c * plane..(c + 1) * plane];
        for y in 0..h {
            let sy = (window.y + (y as f64 + 0.5) * s - 0.5).clamp(0.0, h as f64 - 1.0);
            let (y0, fy) = (sy.floor() as usize, (sy - sy.floor()) as f32);
            let y1 = (y0 + 1).min(h - 1);
            for x in 0..w {
                let sx = (window.x + (x as f64 + 0.5) * s - 0.5).clamp(0.0, w as f64 - 1.0);
                let (x0, fx) = (sx.floor() as usize, (sx - sx.floor()) as f32);
                let x1 = (x0 + 1).min(w - 1);
                let top = src[y0 * w + x0] * (1.0 - fx) + src[y0 * w + x1] * fx;
                let bottom = src[y1 * w + x0] * (1.0 - fx) + src[y1 * w + x1] * fx;
                out.push(top * (1.0 - fy) + bottom * fy);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn a_half_window_zooms_each_pixel_to_two() {
        // A 4×2 ramp (values = column); its left half [−½, 1.5] × [−½, ½] zoomed ×2 samples
        // columns −¼, ¼, ¾, 1¼ → clamped 0, then 0.25, 0.75, 1.25.
        let planar: Vec<f32> = (0..8).map(|i| (i % 4) as f32).collect();
        let window = Window {
            x: 0.0,
            y: 0.0,
            width: 2.0,
        };
        let z = zoom(&planar, 1, 4, 2, &window);
        assert_eq!(&z[..4], &[0.0, 0.25, 0.75, 1.25]);
        // The zoomed point of column 1.25 is zoomed pixel 3.
        let p = window.to_zoomed(Point2::new(1.25, 0.0), 4);
        assert!((p.x - 3.0).abs() < 1e-12, "{p}");
    }

    #[test]
    fn the_whole_image_as_a_window_zooms_to_itself() {
        let planar: Vec<f32> = (0..2 * 6 * 4).map(|i| (i * 7 % 11) as f32).collect();
        let window = Window {
            x: 0.0,
            y: 0.0,
            width: 6.0,
        };
        let z = zoom(&planar, 2, 6, 4, &window);
        for (a, b) in z.iter().zip(&planar) {
            assert!((a - b).abs() < 1e-5);
        }
        let p = Point2::new(2.5, 1.0);
        assert!((window.to_zoomed(p, 6) - p).norm() < 1e-12);
    }

    #[test]
    fn windows_leave_the_point_out_and_show_the_shoe() {
        // A shoe filling the middle of an 80×60 view, the point on its left end.
        let (w, h) = (80, 60);
        let mask: Vec<f32> = (0..w * h)
            .map(|i| {
                f32::from(u8::from(
                    (20..60).contains(&(i % w)) && (15..45).contains(&(i / w)),
                ))
            })
            .collect();
        let point = Point2::new(22.0, 30.0);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        for _ in 0..50 {
            let window = out_of_frame_window(&mask, w, h, point, 5.0, &mut rng).unwrap();
            let p = window.to_zoomed(point, w);
            assert!(p.x < -5.0 || p.y < -5.0 || p.x > 85.0 || p.y > 65.0, "{p}");
            assert!(shoe_share(&mask, w, h, &window) >= MIN_SHOE_SHARE);
            assert!(window.x >= 0.0 && window.x + window.width <= w as f64 + 1e-9);
        }
        // No shoe: no window.
        let none = vec![0.0; w * h];
        assert!(out_of_frame_window(&none, w, h, point, 5.0, &mut rng).is_none());
    }

    #[test]
    fn close_ups_keep_the_point_in_the_frame() {
        let (w, h) = (80, 60);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
        for point in [Point2::new(22.0, 30.0), Point2::new(3.0, 57.0)] {
            for _ in 0..50 {
                let window = in_frame_window(w, h, point, 5.0, &mut rng).unwrap();
                let p = window.to_zoomed(point, w);
                assert!(
                    (5.0..=74.0).contains(&p.x) && (5.0..=54.0).contains(&p.y),
                    "{p}"
                );
                assert!(window.width >= 0.3 * 80.0 - 1e-9 && window.width <= 0.75 * 80.0);
                assert!(window.x >= 0.0 && window.x + window.width <= w as f64 + 1e-9);
            }
        }
        // A point outside the view has no close-up that shows it.
        assert!(in_frame_window(w, h, Point2::new(-20.0, 30.0), 5.0, &mut rng).is_none());
    }
}
