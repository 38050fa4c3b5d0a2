//! Writes the demo world without the CLI and times it:
//! `cargo run --profile fast -p mogras-synth --example synth_world OUT_DIR [SEED]`.
use synth::{generate, Preset, SynthOptions};

fn main() {
    let out = std::path::PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "synth_world".into()));
    let seed = std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(0);
    let o = SynthOptions::preset(Preset::Demo, seed);
    let t = std::time::Instant::now();
    let m = generate(&o, &out).expect("generate");
    let bytes: u64 = m.files.iter().map(|f| f.bytes).sum();
    println!(
        "demo preset (scenes {}, clips {}, objects {}, seed {seed}): {} files, {:.1} MB in {:.2} s",
        o.scenes,
        o.clips,
        o.objects,
        m.files.len(),
        bytes as f64 / 1e6,
        t.elapsed().as_secs_f64()
    );
}
