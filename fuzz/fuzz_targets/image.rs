//! Image bytes through the detection path: decoded (EXIF orientation applied), annotated at
//! its centre, embedded and detected by a tiny network.
#![no_main]

use std::sync::LazyLock;

use libfuzzer_sys::fuzz_target;
use tack::detect::{Annotation, Detector, PlanarRgb};

static DETECTOR: LazyLock<Detector> = LazyLock::new(tack_fuzz::tiny_detector);

fuzz_target!(|data: &[u8]| {
    let probed = PlanarRgb::probe(data);
    let Ok(image) = PlanarRgb::decode(data) else {
        return;
    };
    assert_eq!(probed.ok(), Some((image.width(), image.height())), "probe and decode disagree");
    let annotation = Annotation {
        image: &image,
        x: (image.width() - 1) as f64 / 2.0,
        y: (image.height() - 1) as f64 / 2.0,
    };
    let embedding = futures_lite::future::block_on(DETECTOR.embed(&[annotation]))
        .expect("an annotation at the centre of a decoded image embeds");
    let found = futures_lite::future::block_on(DETECTOR.detect(&embedding, &image))
        .expect("a decoded image is detected in");
    assert!(found.point.x.is_finite() && found.point.y.is_finite());
});
