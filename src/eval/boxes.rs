//! How well a shoe's box is found (issue 42's crop): each rendered view's true box is the box of
//! its segmentation mask, and a finder's answer (its best box, or none) is right where it
//! overlaps the true box by [`MIN_IOU`] or more. Views that show no shoe at all must get no
//! box.

use serde::Serialize;

use crate::detect::footwear::iou;

/// Intersection over union at which a found box counts (PASCAL VOC's and COCO's AP50 rule).
pub const MIN_IOU: f64 = 0.5;

/// Mask pixels a view needs to count as showing a shoe: fewer is a sliver at the frame's edge,
/// judged neither way.
pub const MIN_SHOE_PIXELS: usize = 16;

/// What a view shows: a shoe's box (edges, pixels), no shoe at all, or a sliver too small to
/// judge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Truth {
    /// The box of the mask's pixels.
    Shoe([f64; 4]),
    /// No mask pixel.
    NoShoe,
    /// Fewer than [`MIN_SHOE_PIXELS`].
    Sliver,
}

/// The truth of a `width`-wide mask (`[H·W]`, 1 on the shoe; a pixel counts above ½): the box
/// covering its pixels' squares.
pub fn truth_of(mask: &[f32], width: usize) -> Truth {
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    let mut count = 0;
    for (k, _) in mask.iter().enumerate().filter(|(_, m)| **m > 0.5) {
        let (x, y) = (k % width, k / width);
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
        count += 1;
    }
    match count {
        0 => Truth::NoShoe,
        n if n < MIN_SHOE_PIXELS => Truth::Sliver,
        _ => Truth::Shoe([x0 as f64, y0 as f64, x1 as f64, y1 as f64]),
    }
}

/// A finder's score over a set of views.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct BoxReport {
    /// Views showing a shoe.
    pub with_shoe: usize,
    /// Of those, views whose best box overlaps the shoe's by [`MIN_IOU`].
    pub found: usize,
    /// `found / with_shoe`.
    pub recall: f64,
    /// Median IoU of the best box with the shoe's over the views showing one (0 where none
    /// was found).
    pub median_iou: f64,
    /// Views showing no shoe.
    pub without_shoe: usize,
    /// Of those, views that got a box anyway.
    pub false_alarms: usize,
}

/// The report of `answers`: per view its truth and the finder's best box, if any.
pub fn box_report(answers: &[(Truth, Option<[f64; 4]>)]) -> BoxReport {
    let mut ious = Vec::new();
    let mut report = BoxReport::default();
    for (truth, best) in answers {
        match truth {
            Truth::Shoe(shoe) => {
                let overlap = best.map_or(0.0, |b| iou(shoe, &b));
                report.with_shoe += 1;
                report.found += usize::from(overlap >= MIN_IOU);
                ious.push(overlap);
            }
            Truth::NoShoe => {
                report.without_shoe += 1;
                report.false_alarms += usize::from(best.is_some());
            }
            Truth::Sliver => {}
        }
    }
    ious.sort_by(f64::total_cmp);
    if !ious.is_empty() {
        report.recall = report.found as f64 / report.with_shoe as f64;
        report.median_iou = ious[ious.len() / 2];
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_true_box_covers_the_masks_pixels() {
        // A 6-wide mask with pixels (1..5, 2..6): 4 × 4 = 16 pixels, box x 1–5, y 2–6.
        let mut mask = vec![0.0f32; 6 * 8];
        for y in 2..6 {
            for x in 1..5 {
                mask[y * 6 + x] = 1.0;
            }
        }
        assert_eq!(truth_of(&mask, 6), Truth::Shoe([1.0, 2.0, 5.0, 6.0]));
        mask[2 * 6 + 1] = 0.4; // below ½: not shoe, 15 pixels left
        assert_eq!(truth_of(&mask, 6), Truth::Sliver);
        assert_eq!(truth_of(&[0.0; 48], 6), Truth::NoShoe);
    }

    #[test]
    fn the_report_counts_overlaps_and_false_alarms() {
        let shoe = Truth::Shoe([0.0, 0.0, 10.0, 10.0]);
        let answers = [
            (shoe, Some([0.0, 0.0, 10.0, 10.0])), // IoU 1
            (shoe, Some([2.0, 0.0, 12.0, 10.0])), // 80 / 120 = 0.67
            (shoe, Some([5.0, 0.0, 15.0, 10.0])), // 50 / 150 = 0.33: missed
            (shoe, None),                         // missed
            (Truth::NoShoe, None),
            (Truth::NoShoe, Some([0.0, 0.0, 1.0, 1.0])),
            (Truth::Sliver, None),
        ];
        let r = box_report(&answers);
        assert_eq!(
            (r.with_shoe, r.found, r.without_shoe, r.false_alarms),
            (4, 2, 2, 1)
        );
        assert!((r.recall - 0.5).abs() < 1e-12);
        // IoUs sorted: 0, 0.33, 0.67, 1; the median is the upper middle.
        assert!((r.median_iou - 80.0 / 120.0).abs() < 1e-12);
    }
}
