//! A PLY mesh (ASCII or binary), a NUL byte, and the texture bytes it may refer to.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tack::data::load::{MeshFormat, parse_mesh};

fuzz_target!(|data: &[u8]| {
    let (ply, texture) = tack_fuzz::two_files(data);
    let resolve = |_: &str| Some(texture.to_vec());
    if let Ok(loaded) = parse_mesh("fuzz.ply", ply, MeshFormat::Ply, &resolve) {
        loaded.mesh.validate().expect("a loaded mesh is valid");
    }
});
