//! `mogras report RUN --out DIR`: a static site (open `DIR/index.html` from `file://`) with
//! the run's DAG, per-stage audits, the task timeline, an item browser with a 3-D viewer of
//! any sequence, and the dataset card.
//!
//! Exit codes: 0 written; 3 the run directory could not be read or the folder written.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Args;

use crate::report::{diff, run::RunDir, site};

use super::engine::EXIT_IO;

#[derive(Args)]
pub struct ReportArgs {
    /// The run directory.
    pub run: PathBuf,
    /// The report folder (created; its `data/` is rewritten).
    #[arg(long)]
    pub out: PathBuf,
    /// Adds a comparison with this run directory (what `mogras diff RUN RUN_B` prints).
    #[arg(long, value_name = "RUN_B")]
    pub compare: Option<PathBuf>,
    /// The SMPL-X model file for the viewer (default: the one the run read, from its file memo).
    #[arg(long, value_name = "MODEL.npz")]
    pub body: Option<PathBuf>,
    /// The pipeline config, when the run has no dataset card recording it (for the DAG's edges).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Which scene mesh the viewer draws: the prepared scene as the checks saw it, or its
    /// decimated copy (`collision.glb`, about a quarter of the size) where the run made one.
    #[arg(long, value_enum, default_value_t = SceneMesh::Full)]
    pub scene_mesh: SceneMesh,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SceneMesh {
    Full,
    Decimated,
}

pub fn run(a: ReportArgs) -> i32 {
    let t = Instant::now();
    let result = (|| -> anyhow::Result<site::Built> {
        let r = RunDir::open(&a.run, a.config.as_deref())?;
        let compare = match &a.compare {
            Some(b) => {
                Some(diff::diff(&r, &RunDir::open(b, None).with_context(|| format!("--compare {}", b.display()))?))
            }
            None => None,
        };
        std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
        let opts =
            site::Options { body: a.body.as_deref(), compare, decimated_scenes: a.scene_mesh == SceneMesh::Decimated };
        site::build(&r, &a.out, opts)
    })();
    match result {
        Ok(b) => {
            for w in &b.warnings {
                eprintln!("warning: {w}");
            }
            println!(
                "report: {} ({} sequences, {} scenes, {} objects, {:.1} MB) in {:.1} s",
                a.out.join("index.html").display(),
                b.sequences,
                b.scenes,
                b.objects,
                b.bytes as f64 / 1e6,
                t.elapsed().as_secs_f64()
            );
            if let Some(p) = &b.body {
                println!("body model: {}", p.display());
            }
            0
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            EXIT_IO
        }
    }
}
