//! `uvtrack flow-eval EST.flo GT.flo [--json]`

use anyhow::Context;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use uvtrack::flow::{flow_error, Flow};

#[derive(Args, Debug)]
pub struct FlowEvalArgs {
    /// The estimated flow (.flo).
    pub estimate: PathBuf,
    /// The ground truth (.flo); components above 1e9 are unknown and skipped.
    pub ground_truth: PathBuf,
    /// Print JSON (`epe`, `aae`, `pixels`).
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: FlowEvalArgs, max_pixels: u64) -> anyhow::Result<ExitCode> {
    let est = Flow::read_flo_with_limit(&a.estimate, max_pixels)?;
    let gt = Flow::read_flo_with_limit(&a.ground_truth, max_pixels)?;
    if (est.width, est.height) != (gt.width, gt.height) {
        anyhow::bail!(
            "flow sizes differ: {} is {}×{}, {} is {}×{}",
            a.estimate.display(),
            est.width,
            est.height,
            a.ground_truth.display(),
            gt.width,
            gt.height
        );
    }
    let e = flow_error(&est, &gt).with_context(|| {
        format!(
            "{} against {}",
            a.estimate.display(),
            a.ground_truth.display()
        )
    })?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&e)?);
    } else {
        println!(
            "EPE {:.4} px   AAE {:.3}°   over {} pixels",
            e.epe, e.aae, e.pixels
        );
    }
    Ok(ExitCode::SUCCESS)
}
