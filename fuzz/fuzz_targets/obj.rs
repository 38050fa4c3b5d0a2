//! OBJ path (tobj + validation): never panics; whatever it accepts, the OBJ writer writes
//! and the reader reads back with the same triangle count.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(mesh) = geom::obj::read_obj_bytes(data, "fuzz.obj") {
        let bytes = geom::obj::write_obj_bytes(&mesh);
        let back = geom::obj::read_obj_bytes(&bytes, "rewritten.obj").expect("own output reads back");
        assert_eq!(back.triangle_count(), mesh.triangle_count());
    }
});
