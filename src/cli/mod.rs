//! One file per subcommand: flags → typed configuration → library call → summary.

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::process::ExitCode;

mod export;
mod flips;
mod flow;
mod flow_eval;
mod mesh_arg;
mod model;
mod register;
mod warp;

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
    /// Largest image or texture accepted, in pixels (default 256 Mpx, 16384²); larger ones
    /// are refused instead of exhausting memory.
    #[arg(long, global = true, default_value_t = uvtrack::image::DEFAULT_MAX_PIXELS)]
    pub max_pixels: u64,
    /// Largest mesh accepted: vertices, texture coordinates, normals or triangles (default
    /// 20 M); larger ones are refused while reading instead of exhausting memory.
    #[arg(long, global = true, default_value_t = uvtrack::mesh::DEFAULT_MAX_VERTICES)]
    pub max_vertices: u64,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Dense optical flow between two images, written as Middlebury .flo.
    Flow(flow::FlowArgs),
    /// Endpoint and angular error of a .flo against ground truth.
    FlowEval(flow_eval::FlowEvalArgs),
    /// Backward-warp an image by a flow: OUT(x) = IMAGE(x + w(x)).
    Warp(warp::WarpArgs),
    /// Register a scan sequence into the reference topology through UV-map flow.
    Register(register::RegisterArgs),
    /// Check a mesh's UV layout for degenerate, flipped and overlapping triangles.
    Flips(flips::FlipsArgs),
    /// Morphable model of corresponded meshes: `model MESH... --out DIR`, `model sample`,
    /// `model project`, `model render`.
    Model(model::ModelArgs),
    /// A corresponded sequence as one animated binary glTF (morph targets) or a .npy array.
    Export(export::ExportArgs),
}

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    // `--threads` (else one per core), with workers' stacks as large as a main thread's
    rayon::ThreadPoolBuilder::new()
        .num_threads(cli.threads.map_or(0, |n| n.max(1)))
        .stack_size(WORKER_STACK_BYTES)
        .build_global()
        .ok();
    // the command runs on a worker of the pool, so that each parallel loop it starts is a
    // local fork-join rather than a job injected from outside and waited for
    rayon::scope(move |_| dispatch(cli))
}

/// Stack of each pool thread: the command itself runs on one ([`run`]).
const WORKER_STACK_BYTES: usize = 8 << 20;

fn dispatch(cli: Cli) -> anyhow::Result<ExitCode> {
    let quiet = cli.quiet;
    let limits = Limits {
        max_pixels: cli.max_pixels,
        max_vertices: cli.max_vertices,
    };
    match cli.command {
        Command::Flow(a) => flow::run(a, quiet, limits),
        Command::FlowEval(a) => flow_eval::run(a, limits.max_pixels),
        Command::Warp(a) => warp::run(a, limits.max_pixels),
        Command::Flips(a) => flips::run(a, quiet, limits),
        Command::Register(a) => register::run(a, quiet, limits),
        Command::Model(a) => model::run(a, quiet, limits),
        Command::Export(a) => export::run(a, quiet, limits),
    }
}

/// The global resource limits (`--max-pixels`, `--max-vertices`).
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    pub max_pixels: u64,
    pub max_vertices: u64,
}

/// A progress bar on stderr (hidden when quiet or when stderr is not a terminal).
pub fn progress_bar(len: u64, what: &str, quiet: bool) -> ProgressBar {
    let pb = ProgressBar::with_draw_target(
        Some(len),
        if quiet {
            ProgressDrawTarget::hidden()
        } else {
            ProgressDrawTarget::stderr()
        },
    );
    pb.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg} ({elapsed})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    pb.set_prefix(what.to_string());
    pb
}
