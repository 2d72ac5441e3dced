//! The points file of `tack triangulate`, read against a three-camera rig and triangulated.
#![no_main]

use std::sync::LazyLock;

use libfuzzer_sys::fuzz_target;
use nalgebra::Point2;
use tack::calibration::{Calibration, parse_tack_json};
use tack::detect::{read_points, triangulate_observations};
use tack::geometry::{Camera, TriangulationConfig};

static RIG: LazyLock<Calibration> = LazyLock::new(|| {
    parse_tack_json("rig.json", include_str!("../seeds/rig.json")).expect("the rig parses")
});

fuzz_target!(|text: &str| {
    let Ok(observed) = read_points(text, &RIG) else {
        return;
    };
    let pairs: Vec<(&Camera, Point2<f64>)> = observed
        .iter()
        .map(|(c, p)| (&RIG.cameras[*c].camera, *p))
        .collect();
    if let Ok(t) = triangulate_observations(&pairs, &TriangulationConfig::default()) {
        assert!(t.point.iter().all(|v| v.is_finite()), "{t:?}");
        assert_eq!(t.reprojected.len(), pairs.len());
    }
});
