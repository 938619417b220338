//! `uvtrack warp IMAGE FLOW.flo -o OUT.png`

use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use uvtrack::flow::Flow;
use uvtrack::fsutil::ensure_not_input;
use uvtrack::image;

#[derive(Args, Debug)]
pub struct WarpArgs {
    /// The image to warp.
    pub image: PathBuf,
    /// The flow (.flo), same size as the image.
    pub flow: PathBuf,
    /// Output PNG: OUT(x) = IMAGE(x + w(x)).
    #[arg(short, long)]
    pub output: PathBuf,
}

pub fn run(a: WarpArgs, max_pixels: u64) -> anyhow::Result<ExitCode> {
    ensure_not_input(&a.output, &[a.image.as_path(), a.flow.as_path()])?;
    let img = image::load_with_limit(&a.image, max_pixels)?;
    let flow = Flow::read_flo_with_limit(&a.flow, max_pixels)?;
    if (flow.width, flow.height) != (img.width, img.height) {
        anyhow::bail!(
            "{} is {}×{} but {} is {}×{}",
            a.flow.display(),
            flow.width,
            flow.height,
            a.image.display(),
            img.width,
            img.height
        );
    }
    if (0..flow.u.len()).any(|i| !flow.is_known(i)) {
        anyhow::bail!(
            "{}: flow has unknown or non-finite values",
            a.flow.display()
        );
    }
    let out = image::warp(&img, &flow.u, &flow.v);
    image::save_png(&out, &a.output)?;
    Ok(ExitCode::SUCCESS)
}
