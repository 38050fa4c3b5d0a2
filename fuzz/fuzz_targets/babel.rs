//! BABEL JSON: never panics; segment extraction and resampling-free rules run on whatever
//! parses.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(babel) = geom::babel::read_babel_bytes(data, "fuzz.json") {
        let segments = geom::babel::walking_segments(&babel, &geom::babel::WalkRules::default());
        for s in segments {
            assert!(s.end_t - s.start_t >= 1.0 && s.end_t - s.start_t <= 4.0);
        }
    }
});
