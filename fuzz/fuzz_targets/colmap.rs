//! A COLMAP text model: cameras.txt, a NUL byte, images.txt.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let (cameras, images) = tack_fuzz::two_files(data);
    let (Ok(cameras), Ok(images)) = (std::str::from_utf8(cameras), std::str::from_utf8(images))
    else {
        return;
    };
    if let Ok(calibration) =
        tack::calibration::parse_colmap("cameras.txt", cameras, "images.txt", images)
    {
        tack_fuzz::check_calibration(&calibration);
    }
});
