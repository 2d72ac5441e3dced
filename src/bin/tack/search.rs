//! How `tack detect` and `tack eval` search each image: rotations, the mirror, the crop, the
//! embedding's adaptation and the appearance refinement.

use clap::Args;

use tack::detect::footwear::FootwearDetector;
use tack::detect::{DetectError, Detector};

/// The detector's search options, shared by the commands that detect.
#[derive(Args, Clone, Debug)]
pub struct SearchArgs {
    /// Embed and detect at this many in-plane rotations, keeping the most confident detection
    /// per image: for views rolled far from upright, at N times the work (1: none).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..=36))]
    rotations: u16,
    /// Also search each image mirrored, keeping the more confident detection (the default of
    /// the weights' model, `Detector::new`; --no-mirror turns it off).
    #[arg(long, overrides_with = "no_mirror")]
    mirror: bool,
    /// Search each image only as it is.
    #[arg(long)]
    no_mirror: bool,
    /// With the mirror search, keep the mirrored detection only where it looks more like the
    /// annotation than the unmirrored one by more than this cosine (needs weights with a cost
    /// volume, whose default it is at 0.05).
    #[arg(long, value_name = "MARGIN", allow_negative_numbers = true)]
    mirror_by_appearance: Option<f32>,
    /// With the mirror search, keep the more confident detection instead (the rule for weights
    /// without a cost volume).
    #[arg(long, conflicts_with = "mirror_by_appearance")]
    mirror_by_score: bool,
    /// With several annotations, keep each one's cost-volume query instead of their mean, so
    /// that each position of a view is compared with the annotation it looks most like (needs
    /// weights with a cost volume).
    #[arg(long)]
    best_of_annotations: bool,
    /// Look at each image whole first, then again in a window around the shoe (the pretrained
    /// footwear detector's best box, else the network's segmentation of it), for photos where
    /// the shoe is small in the frame.
    #[arg(long)]
    crop: bool,
    /// With --crop, find the shoe by the network's segmentation alone, without the pretrained
    /// footwear detector's boxes.
    #[arg(long, requires = "crop")]
    crop_by_segmentation: bool,
    /// Test-time adaptation: this many steps of gradient descent on each embedding alone, so
    /// that the decoder finds the annotated points in their own images (0: none).
    #[arg(long, default_value_t = 0, value_name = "STEPS")]
    adapt_steps: usize,
    /// The adaptation's step size (Adam's learning rate on the embedding).
    #[arg(long, default_value_t = 0.05, value_name = "RATE")]
    adapt_rate: f64,
    /// Refine each detection by appearance: add this many times the cost volume's similarity
    /// to the annotation (a cosine) to the heatmap's logits, near the decoder's estimate (0:
    /// none; needs weights with a cost volume; default: the weights' own, else none).
    #[arg(long, value_name = "WEIGHT")]
    pub appearance: Option<f32>,
    /// How far the appearance refinement may move a detection, in the target's σ (inf: the
    /// whole view).
    #[arg(
        long,
        default_value_t = 2.0,
        value_name = "SIGMAS",
        requires = "appearance"
    )]
    pub appearance_radius: f32,
    /// The least cosine within that radius for the refinement to move a detection at all.
    #[arg(long, default_value_t = -1.0, value_name = "COSINE", requires = "appearance", allow_negative_numbers = true)]
    pub appearance_gate: f32,
}

impl SearchArgs {
    /// `detector` searching as these options say.
    pub fn apply(&self, detector: Detector) -> Result<Detector, DetectError> {
        let detector = detector.with_rotations(usize::from(self.rotations));
        let detector = match (self.mirror, self.no_mirror) {
            (true, _) => detector.with_mirror(true),
            (_, true) => detector.with_mirror(false),
            _ => detector,
        };
        let detector = match (self.mirror_by_appearance, self.mirror_by_score) {
            (_, true) => detector.with_mirror_by_appearance(None)?,
            (Some(margin), _) => detector.with_mirror_by_appearance(Some(margin))?,
            (None, false) => detector,
        };
        let detector = detector
            .with_best_of_annotations(self.best_of_annotations)?
            .with_crop(self.crop)
            .with_adaptation(self.adapt_steps, self.adapt_rate);
        let detector = if self.crop && !self.crop_by_segmentation {
            let footwear = FootwearDetector::pretrained(detector.device().clone())?;
            detector.with_footwear(Some(footwear))
        } else {
            detector
        };
        match self.appearance {
            Some(weight) => {
                detector.with_appearance(weight, self.appearance_radius, self.appearance_gate)
            }
            None => Ok(detector),
        }
    }
}
