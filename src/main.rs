//! `mogras`: the command-line front of the pipeline. A thin layer: each subcommand lives in
//! `src/cmd/` and calls into the libraries.
mod cmd;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "mogras", version, about = "Generates human-motion-with-grasping datasets in 3D scenes", long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    // Engine commands (src/cmd/engine.rs)
    #[command(flatten)]
    Engine(cmd::engine::EngineCommand),
    // Further commands are added here, one line each, dispatching to src/cmd/<name>.rs.
}

fn main() {
    let cli = Cli::parse();
    let code = match cli.command {
        Command::Engine(c) => cmd::engine::run(c),
    };
    std::process::exit(code);
}
