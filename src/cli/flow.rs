//! `uvtrack flow FROM TO -o OUT.flo`

use anyhow::Context;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;
use uvtrack::flow::{estimate_shared, FlowConfig, MeshSpec, Method, Preset};
use uvtrack::fsutil::ensure_not_input;
use uvtrack::image;

#[derive(Args, Debug)]
pub struct FlowArgs {
    /// The reference image (PNG or JPEG; 8 or 16 bit; grey, RGB or RGBA).
    pub from: PathBuf,
    /// The target image, same size: FROM(x) ≈ TO(x + w(x)).
    pub to: PathBuf,
    /// Output flow (Middlebury .flo).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Flow method.
    #[arg(long, value_enum, default_value_t = Method::Laplacian)]
    pub method: Method,
    /// Speed against accuracy: `fast` (6-14× faster, a preview), `balanced` (the
    /// defaults) or `accurate` (slower). `lk` ignores it.
    #[arg(long, value_enum, default_value_t = Preset::Balanced)]
    pub preset: Preset,
    /// Lay this mesh's UV layout over the image as the Laplacian mesh (OBJ; UV (0,0) is the
    /// bottom-left corner of the image, (1,1) the top-right, as in OBJ).
    #[arg(long, conflicts_with = "spacing")]
    pub mesh: Option<PathBuf>,
    /// Vertex spacing of the regular grid mesh, in pixels.
    #[arg(long)]
    pub spacing: Option<f32>,
    /// Write the Middlebury colour coding of the flow to this PNG.
    #[arg(long)]
    pub viz: Option<PathBuf>,
    /// Print a JSON summary on stdout.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: FlowArgs, quiet: bool, limits: super::Limits) -> anyhow::Result<ExitCode> {
    let max_pixels = limits.max_pixels;
    let inputs = [a.from.as_path(), a.to.as_path()];
    ensure_not_input(&a.output, &inputs)?;
    if let Some(v) = &a.viz {
        ensure_not_input(v, &inputs)?;
    }
    let i1 = image::load_with_limit(&a.from, max_pixels)?;
    let i2 = image::load_with_limit(&a.to, max_pixels)?;
    if (i1.width, i1.height) != (i2.width, i2.height) {
        anyhow::bail!(
            "image sizes differ: {} is {}×{}, {} is {}×{}",
            a.from.display(),
            i1.width,
            i1.height,
            a.to.display(),
            i2.width,
            i2.height
        );
    }
    // A grey and a colour image: compare in grey.
    let (i1, i2) = if i1.channels != i2.channels {
        (i1.to_grey(), i2.to_grey())
    } else {
        (i1, i2)
    };
    let mut cfg = FlowConfig::preset(a.method, a.preset);
    if let Some(s) = a.spacing {
        cfg.mesh = MeshSpec::Grid(s);
    }
    if let Some(m) = &a.mesh {
        cfg.mesh = MeshSpec::Mesh(super::mesh_arg::texel_mesh_from_file(
            m,
            i1.width,
            i1.height,
            limits.max_vertices,
        )?);
    }
    let pb = super::progress_bar(1, &format!("flow ({})", a.method.name()), quiet);
    let t = Instant::now();
    let (width, height) = (i1.width, i1.height);
    let out = estimate_shared(std::sync::Arc::new(i1), &i2, &cfg, &mut |done, total| {
        pb.set_length(total as u64);
        pb.set_position(done as u64);
    })
    .with_context(|| format!("flow from {} to {}", a.from.display(), a.to.display()))?;
    pb.finish_and_clear();
    let secs = t.elapsed().as_secs_f64();
    out.flow.write_flo(&a.output)?;
    if let Some(v) = &a.viz {
        out.flow.write_color_png(v, None)?;
    }
    let maxm = out.flow.max_magnitude();
    if a.json {
        let j = serde_json::json!({
            "method": a.method.name(),
            "preset": a.preset.name(),
            "width": width,
            "height": height,
            "levels": out.levels,
            "seconds": secs,
            "max_magnitude": maxm,
            "lk_filled_pixels": out.filled,
            "output": a.output,
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
    } else if !quiet {
        let filled = out
            .filled
            .map(|f| format!(", {f} ill-conditioned pixels filled"))
            .unwrap_or_default();
        eprintln!(
            "{}: {}×{}, {} levels, max |w| {:.2} px, {:.2} s{} -> {}",
            a.method.name(),
            width,
            height,
            out.levels,
            maxm,
            secs,
            filled,
            a.output.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
