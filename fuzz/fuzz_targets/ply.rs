//! PLY reader: never panics; whatever it accepts, the binary writer writes and the reader
//! reads back identically.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(mesh) = geom::ply::read_ply_bytes(data, "fuzz.ply") {
        let bytes = geom::ply::write_ply_bytes(&mesh);
        let back = geom::ply::read_ply_bytes(&bytes, "rewritten.ply").expect("own output reads back");
        assert_eq!(back, mesh);
    }
});
