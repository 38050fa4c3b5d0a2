//! `mogras synth --out DIR`: writes the synthetic world (body model, AMASS motions, BABEL
//! labels, ScanNet scenes, objects, manifest) in the real datasets' layouts.
use anyhow::{Context, Result};
use std::path::PathBuf;
use synth::{Preset, SynthOptions};

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum PresetArg {
    /// Small: the whole pipeline runs on it in about a minute.
    Demo,
    /// The thesis's split proportions at reduced scale.
    Mogras,
}

#[derive(clap::Args, Debug)]
pub struct SynthArgs {
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Number of scenes (default: the preset's).
    #[arg(long)]
    pub scenes: Option<usize>,
    /// Number of AMASS clips (default: the preset's).
    #[arg(long)]
    pub clips: Option<usize>,
    /// Number of objects (default: the preset's).
    #[arg(long)]
    pub objects: Option<usize>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, value_enum, default_value_t = PresetArg::Demo)]
    pub preset: PresetArg,
}

fn synth(a: &SynthArgs) -> Result<()> {
    let preset = match a.preset {
        PresetArg::Demo => Preset::Demo,
        PresetArg::Mogras => Preset::Mogras,
    };
    let mut o = SynthOptions::preset(preset, a.seed);
    o.scenes = a.scenes.unwrap_or(o.scenes);
    o.clips = a.clips.unwrap_or(o.clips);
    o.objects = a.objects.unwrap_or(o.objects);
    let m = synth::generate(&o, &a.out)?;
    let bytes: u64 = m.files.iter().map(|f| f.bytes).sum();
    println!(
        "wrote {} files ({:.1} MB) to {}: {} scenes, {} clips, {} objects",
        m.files.len(),
        bytes as f64 / 1e6,
        a.out.display(),
        o.scenes,
        o.clips,
        o.objects
    );
    Ok(())
}

pub fn run(args: SynthArgs) -> i32 {
    match synth(&args).with_context(|| format!("cannot write the synthetic world to {}", args.out.display())) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("mogras synth: {e:#}");
            1
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_runs_with_one_seed_write_identical_bytes() {
        let base = std::env::temp_dir().join(format!("mogras-cmd-synth-{}", std::process::id()));
        let run = |name: &str| {
            let out = base.join(name);
            synth(&SynthArgs {
                out: out.clone(),
                scenes: Some(1),
                clips: Some(3),
                objects: Some(2),
                seed: 9,
                preset: PresetArg::Demo,
            })
            .unwrap();
            out
        };
        let (a, b) = (run("a"), run("b"));
        let manifest = std::fs::read(a.join("manifest.json")).unwrap();
        assert_eq!(manifest, std::fs::read(b.join("manifest.json")).unwrap());
        let m: serde_json::Value = serde_json::from_slice(&manifest).unwrap();
        for f in m["files"].as_array().unwrap() {
            let p = f["path"].as_str().unwrap();
            assert_eq!(std::fs::read(a.join(p)).unwrap(), std::fs::read(b.join(p)).unwrap(), "{p}");
        }
        std::fs::remove_dir_all(&base).ok();
    }
}
