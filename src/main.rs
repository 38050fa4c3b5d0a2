//! `mogras`: the command-line front of the pipeline. A thin layer: each subcommand lives in
//! `src/cmd/` and calls into the libraries.
mod cmd;
mod registry;
mod report;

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
    /// Convert a mesh between PLY, OBJ and GLB (by extension)
    Convert(cmd::convert::ConvertArgs),
    // FA-QEM decimation and mesh comparison (src/cmd/decimate.rs)
    #[command(flatten)]
    Decimate(cmd::decimate::DecimateCommand),
    /// Write the synthetic world (body model, motions, labels, scenes, objects)
    Synth(cmd::synth::SynthArgs),
    /// Pose an SMPL-X model from parameters and write its vertices
    BodyPose(cmd::body::BodyPoseArgs),
    /// A static HTML report of a run directory (DAG, audits, timeline, 3-D sequence viewer)
    Report(cmd::report::ReportArgs),
    /// What changed between two run directories
    Diff(cmd::diff::DiffArgs),
    // Further commands are added here, one line each, dispatching to src/cmd/<name>.rs.
}

fn main() {
    // Exit quietly when stdout is closed early (`mogras plan ... | head`), as Unix tools do.
    #[cfg(unix)]
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    init_tracing();
    let cli = Cli::parse();
    let code = match cli.command {
        Command::Engine(c) => cmd::engine::run(c),
        Command::Decimate(c) => cmd::decimate::run(c),
        Command::Convert(a) => cmd::convert::run(a),
        Command::Synth(a) => cmd::synth::run(a),
        Command::BodyPose(a) => cmd::body::run(a),
        Command::Report(a) => cmd::report::run(a),
        Command::Diff(a) => cmd::diff::run(a),
    };
    std::process::exit(code);
}

/// `RUST_LOG` controls log output (default: warnings), always to stderr.
fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_ansi(ansi).try_init();
}
