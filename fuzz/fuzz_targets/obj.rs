//! An OBJ mesh, a NUL byte, and the MTL (and texture) bytes it refers to.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tack::data::load::{MeshFormat, parse_mesh};

fuzz_target!(|data: &[u8]| {
    let (obj, mtl) = tack_fuzz::two_files(data);
    let resolve = |_: &str| Some(mtl.to_vec());
    if let Ok(loaded) = parse_mesh("fuzz.obj", obj, MeshFormat::Obj, &resolve) {
        loaded.mesh.validate().expect("a loaded mesh is valid");
    }
});
