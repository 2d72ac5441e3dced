//! A glTF (JSON) or GLB (binary) mesh.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tack::data::load::{MeshFormat, parse_mesh};

fuzz_target!(|data: &[u8]| {
    if let Ok(loaded) = parse_mesh("fuzz.glb", data, MeshFormat::Gltf, &|_| None) {
        loaded.mesh.validate().expect("a loaded mesh is valid");
    }
});
