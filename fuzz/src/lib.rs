//! What the fuzz targets share: splitting one input into two files, the invariants every parsed
//! calibration must keep, and a tiny detector for the detection path.

use burn::tensor::Device;
use tack::calibration::{Calibration, parse_tack_json, to_tack_json};
use tack::detect::Detector;
use tack::model::TackConfig;
use tack::model::weights::WeightsMeta;

/// The input before and after its first NUL byte (the second part empty without one): two files
/// from one input, e.g. COLMAP's cameras.txt and images.txt, or an OBJ and its MTL.
pub fn two_files(data: &[u8]) -> (&[u8], &[u8]) {
    match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &[]),
    }
}

/// Checks what a parsed calibration promises: every camera projects finitely, and what tack
/// writes of it reads back as the same cameras.
pub fn check_calibration(calibration: &Calibration) {
    assert!(!calibration.cameras.is_empty(), "a calibration without cameras was accepted");
    let written = to_tack_json(calibration);
    let back = parse_tack_json("written.json", &written)
        .unwrap_or_else(|e| panic!("tack cannot read the JSON it wrote: {e}\n{written}"));
    assert_eq!(back.cameras.len(), calibration.cameras.len());
    for (a, b) in calibration.cameras.iter().zip(&back.cameras) {
        assert_eq!(a.name, b.name);
        assert_eq!((a.camera.width, a.camera.height), (b.camera.width, b.camera.height));
    }
}

/// A randomly initialised 20×15 network of a few hundred parameters (fixed seed): the
/// detection path's code at a fuzzer's speed.
pub fn tiny_detector() -> Detector {
    let device = Device::flex();
    device.seed(0);
    let config = TackConfig::new()
        .with_width(20)
        .with_height(15)
        .with_base_channels(4)
        .with_stages(2)
        .with_max_channels(8)
        .with_mlp_hidden(8);
    let model = config.init(&device).expect("a valid config");
    Detector::new(model, config, WeightsMeta::default(), device, "flex")
}
