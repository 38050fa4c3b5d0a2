//! NPZ readers (SMPL-X model, AMASS motion): never panic on any archive bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = geom::npz::read_smplx_model_bytes(data, "fuzz_model.npz");
    let _ = geom::npz::read_amass_bytes(data, "fuzz_stageii.npz");
});
