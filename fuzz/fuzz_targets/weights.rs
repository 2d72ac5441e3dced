//! The `.tack` weights container. Odd first bytes give the rest as a whole file; even ones wrap
//! the rest's two parts (header JSON, NUL, parameters) in a valid container, so the fuzzer gets
//! past the checksum to the header and Burn's parameter bytes.
#![no_main]

use burn::tensor::Device;
use libfuzzer_sys::fuzz_target;
use tack::model::weights::{FORMAT, from_bytes, read_header};

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    let file = if mode & 1 == 1 {
        rest.to_vec()
    } else {
        let (header, params) = tack_fuzz::two_files(rest);
        FORMAT.write(&[header, params])
    };
    let header = read_header(&file);
    let loaded = from_bytes(&file, &Device::flex());
    if let Ok((_, config, _)) = &loaded {
        assert_eq!(header.as_ref().map(|(c, _)| c), Ok(config));
    }
});
