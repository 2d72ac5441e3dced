//! Whether a detection's presence (or score) says "the point is here": the precision and
//! recall of `p ≥ t` as a test of a yes-or-no label over the novel views of an evaluation,
//! where the sampler knows the truth: whether the point is in the view at all
//! ([`crate::data::task::View::present`]), or, among the views that show it, whether it is in
//! sight ([`crate::data::task::View::visible`]). A threshold with high precision lets a front
//! end say "not found" instead of drawing a point the user would take for the answer (issue 42).

use serde::Serialize;

/// The precision a "found" must have (issue 42's bar); [`FoundCurve::threshold`] is the
/// highest-recall threshold that reaches it.
pub const MIN_PRECISION: f64 = 0.95;

/// The ROC AUC that one minus the hidden probability must reach as a test of "in sight"
/// (issue 42's bar) for the weights to report it ([`crate::model::weights::WeightsMeta::reports_hidden`]).
pub const MIN_HIDDEN_AUC: f64 = 0.85;

/// One threshold's outcome.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Operating {
    /// Views whose score is at least this are "found".
    pub threshold: f64,
    /// Of the views called found, the fraction whose label is yes.
    pub precision: f64,
    /// Of the views whose label is yes, the fraction called found.
    pub recall: f64,
}

/// Score against a label over a set of views.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FoundCurve {
    /// Views whose label is yes.
    pub positive: usize,
    /// Views whose label is no.
    pub negative: usize,
    /// Area under the ROC curve: the chance that a random yes view scores above a random no
    /// one (ties count half); 0.5 is a score that knows nothing of the label.
    pub auc: f64,
    /// The highest-recall threshold whose precision is at least [`MIN_PRECISION`], if any.
    pub threshold: Option<Operating>,
    /// Every distinct score as a threshold, ascending.
    pub curve: Vec<Operating>,
}

impl FoundCurve {
    /// The most precise threshold that still calls at least `recall` of the yes views found,
    /// the higher one where precisions tie; `None` where no view is yes. A front end that
    /// would rather miss a tenth of the right detections than say nothing about the rest
    /// ("not found" at recall 0.9 when no threshold reaches [`MIN_PRECISION`] there).
    pub fn at_recall(&self, recall: f64) -> Option<Operating> {
        self.curve
            .iter()
            .filter(|o| self.positive > 0 && o.recall >= recall)
            .max_by(|a, b| {
                a.precision
                    .total_cmp(&b.precision)
                    .then(a.threshold.total_cmp(&b.threshold))
            })
            .copied()
    }
}

/// The curve of `views` (score, label), e.g. one per novel view of an evaluation.
pub fn found_curve(views: &[(f64, bool)]) -> FoundCurve {
    let visible = views.iter().filter(|v| v.1).count();
    let hidden = views.len() - visible;
    let groups = score_groups(views);
    // Walk down from the highest score: each distinct score admits every view at or above it.
    let (mut tp, mut fp) = (0usize, 0usize);
    let mut curve: Vec<Operating> = groups
        .iter()
        .map(|&(threshold, v, h)| {
            tp += v;
            fp += h;
            Operating {
                threshold,
                precision: tp as f64 / (tp + fp) as f64,
                recall: if visible == 0 {
                    0.0
                } else {
                    tp as f64 / visible as f64
                },
            }
        })
        .collect();
    curve.reverse();
    let threshold = curve
        .iter()
        .filter(|o| o.precision >= MIN_PRECISION)
        .max_by(|a, b| a.recall.total_cmp(&b.recall))
        .copied();
    FoundCurve {
        positive: visible,
        negative: hidden,
        auc: auc(&groups),
        threshold,
        curve,
    }
}

/// The distinct finite scores of `views`, highest first, each with how many visible and hidden
/// views have it.
fn score_groups(views: &[(f64, bool)]) -> Vec<(f64, usize, usize)> {
    let mut sorted: Vec<(f64, bool)> = views.iter().copied().filter(|v| v.0.is_finite()).collect();
    sorted.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut groups: Vec<(f64, usize, usize)> = Vec::new();
    for (score, visible) in sorted {
        if groups.last().is_none_or(|g| g.0 != score) {
            groups.push((score, 0, 0));
        }
        let g = groups.last_mut().expect("just pushed");
        if visible {
            g.1 += 1;
        } else {
            g.2 += 1;
        }
    }
    groups
}

/// Mann–Whitney's statistic over `groups` ([`score_groups`]): the fraction of (visible, hidden)
/// pairs where the visible view scores higher, ties counting half.
fn auc(groups: &[(f64, usize, usize)]) -> f64 {
    let visible: usize = groups.iter().map(|g| g.1).sum();
    let hidden: usize = groups.iter().map(|g| g.2).sum();
    if visible == 0 || hidden == 0 {
        return 0.5;
    }
    let (mut pairs, mut hidden_so_far) = (0.0, 0usize);
    for &(_, v, h) in groups {
        hidden_so_far += h;
        // This group's visible views beat every hidden view below it and tie with its own.
        pairs += v as f64 * (hidden - hidden_so_far) as f64 + 0.5 * (v * h) as f64;
    }
    pairs / (visible * hidden) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_score_that_separates_visibility_finds_every_visible_view() {
        // Visible views score 0.6–0.9, hidden ones 0.1–0.4.
        let views = [
            (0.9, true),
            (0.1, false),
            (0.6, true),
            (0.4, false),
            (0.7, true),
        ];
        let c = found_curve(&views);
        assert_eq!((c.positive, c.negative), (3, 2));
        assert_eq!(c.auc, 1.0);
        let t = c.threshold.unwrap();
        assert_eq!((t.threshold, t.precision, t.recall), (0.6, 1.0, 1.0));
        // Thresholds ascend; the lowest admits everything: precision 3/5, recall 1.
        assert_eq!(c.curve.len(), 5);
        assert_eq!(c.curve[0].threshold, 0.1);
        assert_eq!((c.curve[0].precision, c.curve[0].recall), (0.6, 1.0));
    }

    #[test]
    fn hand_counted_curve_with_ties() {
        // Scores: 0.8 v, 0.5 v, 0.5 h, 0.2 h, 0.2 v.
        let views = [
            (0.5, true),
            (0.2, false),
            (0.8, true),
            (0.5, false),
            (0.2, true),
        ];
        let c = found_curve(&views);
        // Pairs (visible, hidden): 3 × 2 = 6. 0.8 beats both (2); 0.5 v ties 0.5 h (½) and
        // beats 0.2 h (1); 0.2 v ties 0.2 h (½): 4 of 6.
        assert!((c.auc - 4.0 / 6.0).abs() < 1e-12, "{}", c.auc);
        let at = |t: f64| c.curve.iter().find(|o| o.threshold == t).copied().unwrap();
        assert_eq!((at(0.8).precision, at(0.8).recall), (1.0, 1.0 / 3.0));
        assert_eq!((at(0.5).precision, at(0.5).recall), (2.0 / 3.0, 2.0 / 3.0));
        assert_eq!((at(0.2).precision, at(0.2).recall), (0.6, 1.0));
        // Only 0.8 reaches a precision of 0.95.
        assert_eq!(c.threshold.unwrap().threshold, 0.8);
        // Recall ≥ 0.6 is met at 0.5 (precision 2/3) and 0.2 (0.6): 0.5 is the more precise.
        assert_eq!(c.at_recall(0.6).unwrap().threshold, 0.5);
        assert_eq!(c.at_recall(1.0).unwrap().threshold, 0.2);
        assert_eq!(c.at_recall(0.3).unwrap().threshold, 0.8);
        assert!(found_curve(&[(0.4, false)]).at_recall(0.5).is_none());
    }

    #[test]
    fn a_score_blind_to_visibility_has_half_an_auc_and_no_threshold() {
        let views: Vec<(f64, bool)> = (0..100).map(|i| (0.5, i % 2 == 0)).collect();
        let c = found_curve(&views);
        assert_eq!(c.auc, 0.5);
        assert!(c.threshold.is_none());
        assert!(found_curve(&[]).threshold.is_none());
    }
}
