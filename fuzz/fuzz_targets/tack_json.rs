//! tack's calibration JSON (`--cameras cams.json`, the page's "tack" format).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|text: &str| {
    if let Ok(calibration) = tack::calibration::parse_tack_json("fuzz.json", text) {
        tack_fuzz::check_calibration(&calibration);
    }
});
