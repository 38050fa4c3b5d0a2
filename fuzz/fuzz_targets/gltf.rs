//! glTF/GLB reader: never panics on any bytes; whatever it accepts and the GLB writer
//! writes (labels above 2^24 are refused by the writer) reads back with the same counts.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(mesh) = geom::gltf_io::read_gltf_bytes(data, "fuzz.glb") {
        let Ok(bytes) = geom::gltf_io::write_glb_bytes(&mesh) else { return };
        let back = geom::gltf_io::read_gltf_bytes(&bytes, "rewritten.glb").expect("own output reads back");
        assert_eq!((back.vertex_count(), back.triangle_count()), (mesh.vertex_count(), mesh.triangle_count()));
    }
});
