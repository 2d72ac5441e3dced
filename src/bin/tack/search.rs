//! How `tack detect` and `tack eval` search each image: rotations, the mirror, the crop.

use clap::Args;

use tack::detect::Detector;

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
    /// Look at each image whole first, then again in a window around the shoe that the
    /// network's segmentation found (for photos where the shoe is small in the frame).
    #[arg(long)]
    crop: bool,
    /// Test-time adaptation: this many steps of gradient descent on each embedding alone, so
    /// that the decoder finds the annotated points in their own images (0: none).
    #[arg(long, default_value_t = 0, value_name = "STEPS")]
    adapt_steps: usize,
    /// The adaptation's step size (Adam's learning rate on the embedding).
    #[arg(long, default_value_t = 0.05, value_name = "RATE")]
    adapt_rate: f64,
}

impl SearchArgs {
    /// `detector` searching as these options say.
    pub fn apply(&self, detector: Detector) -> Detector {
        let detector = detector.with_rotations(usize::from(self.rotations));
        let detector = match (self.mirror, self.no_mirror) {
            (true, _) => detector.with_mirror(true),
            (_, true) => detector.with_mirror(false),
            _ => detector,
        };
        detector
            .with_crop(self.crop)
            .with_adaptation(self.adapt_steps, self.adapt_rate)
    }
}
