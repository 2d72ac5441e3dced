//! A NeRF transforms.json; frames without `w`/`h` get a size from the first bytes of the input.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&size, rest)) = data.split_first() else {
        return;
    };
    let Ok(text) = std::str::from_utf8(rest) else {
        return;
    };
    // Known sizes for some frames, unknown for others, as images on disk would give.
    let image_size = |path: &str| (size & 1 == 1).then(|| (u32::from(size) * 7 + path.len() as u32, 480));
    if let Ok(calibration) = tack::calibration::parse_transforms("transforms.json", text, &image_size) {
        tack_fuzz::check_calibration(&calibration);
    }
});
