//! One file per subcommand: flags → typed configuration → library call → summary.

pub mod flips;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// uvtrack: dense correspondence for 3D facial capture via Laplacian-mesh optical flow
/// between UV texture maps.
#[derive(Parser, Debug)]
#[command(name = "uvtrack", version, about)]
pub struct Cli {
    /// Silence progress output.
    #[arg(long, global = true)]
    pub quiet: bool,
    /// Worker threads (default: all cores).
    #[arg(long, global = true)]
    pub threads: Option<usize>,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Check a mesh's UV layout for degenerate, flipped and overlapping triangles.
    Flips(flips::FlipsArgs),
}

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    if let Some(n) = cli.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n.max(1))
            .build_global()
            .ok();
    }
    match cli.command {
        Command::Flips(args) => flips::run(args, cli.quiet),
    }
}
