//! `mogras diff RUN_A RUN_B`: what changed between two runs (config, code versions, per
//! stage the items added, removed and changed, metric distributions side by side).
//!
//! Exit codes: 0 compared (whether or not anything changed); 3 a run directory could not be read.

use std::path::PathBuf;

use clap::Args;

use crate::report::{diff, run::RunDir};

use super::engine::EXIT_IO;

#[derive(Args)]
pub struct DiffArgs {
    pub run_a: PathBuf,
    pub run_b: PathBuf,
    /// JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: DiffArgs) -> i32 {
    let open = |p: &PathBuf| RunDir::open(p, None);
    let (ra, rb) = match (open(&a.run_a), open(&a.run_b)) {
        (Ok(x), Ok(y)) => (x, y),
        (Err(e), _) | (_, Err(e)) => {
            eprintln!("error: {e:#}");
            return EXIT_IO;
        }
    };
    let d = diff::diff(&ra, &rb);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&d).expect("json"));
    } else {
        print!("{}", diff::to_text(&d));
    }
    0
}
