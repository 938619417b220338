//! `uvtrack model MESH... --out DIR` (build), `model sample`, `model project`, `model render`.

use anyhow::{bail, Context};
use clap::{Args, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;
use uvtrack::image::resize;
use uvtrack::model::pca::Selection;
use uvtrack::model::procrustes::Align;
use uvtrack::model::render::render_shapes;
use uvtrack::model::{
    build, fit_shape, leave_one_out, load_corresponded, write_model_dir, BuildOptions, Rng,
    ShapeModel,
};

/// Default fraction of the variance the kept modes explain.
const DEFAULT_VARIANCE: f64 = 0.98;

/// Morphable models: `uvtrack model MESH... --out DIR` builds one (as `model build`);
/// `model sample`, `model project` and `model render` use it.
#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct ModelArgs {
    #[command(subcommand)]
    pub command: Option<ModelCommand>,
    #[command(flatten)]
    pub build: BuildArgs,
}

#[derive(Subcommand, Debug)]
pub enum ModelCommand {
    /// Build a model from corresponded meshes (the same as `uvtrack model MESH... --out DIR`).
    Build(BuildArgs),
    /// Synthesise a shape from coefficients (in standard deviations) or at random.
    Sample(SampleArgs),
    /// Fit a mesh of the model's topology and report the reconstruction error.
    Project(ProjectArgs),
    /// Render mode K at −3σ, the mean and +3σ side by side to a PNG.
    Render(RenderArgs),
}

#[derive(Args, Debug)]
pub struct BuildArgs {
    /// Corresponded meshes (same vertex count and triangles, e.g. `uvtrack register`
    /// outputs): OBJ, glTF or GLB.
    #[arg(required = true, value_name = "MESH")]
    pub meshes: Vec<PathBuf>,
    /// Output folder (created if missing).
    #[arg(long, required = true, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Keep the first K modes.
    #[arg(long, value_name = "K", conflicts_with = "variance")]
    pub components: Option<usize>,
    /// Keep the fewest modes explaining this fraction of the variance [default: 0.98].
    #[arg(long, value_name = "FRACTION")]
    pub variance: Option<f64>,
    /// Alignment before PCA: procrustes (rotation, translation, scale), rigid (no scale),
    /// none.
    #[arg(long, value_enum, default_value_t = Align::Procrustes)]
    pub align: Align,
    /// Also a PCA model of the textures (each mesh's texture, in the first mesh's UV
    /// layout, over the texels that layout covers).
    #[arg(long)]
    pub texture: bool,
    /// Resize the textures to this width (height in proportion) before the texture PCA.
    #[arg(long, value_name = "PX", requires = "texture")]
    pub texture_size: Option<usize>,
    /// Write mode_<k>_{plus,minus}3sd.obj for this many modes.
    #[arg(long, value_name = "N", default_value_t = 3)]
    pub modes: usize,
    /// Skip the leave-one-out fits (one model per mesh) in summary.json.
    #[arg(long)]
    pub no_loo: bool,
}

#[derive(Args, Debug)]
pub struct SampleArgs {
    /// The model folder (`uvtrack model ... --out DIR`).
    pub dir: PathBuf,
    /// Shape coefficients in standard deviations, mode 1 first (missing modes are 0),
    /// e.g. `--coeffs 3,0,-1`.
    #[arg(
        long,
        value_name = "C1,C2,...",
        value_delimiter = ',',
        allow_hyphen_values = true,
        conflicts_with = "random",
        required_unless_present = "random"
    )]
    pub coeffs: Vec<f64>,
    /// Texture coefficients in standard deviations (models built with --texture).
    #[arg(
        long,
        value_name = "C1,C2,...",
        value_delimiter = ',',
        allow_hyphen_values = true,
        conflicts_with = "random"
    )]
    pub tex_coeffs: Vec<f64>,
    /// Draw every coefficient from a standard normal distribution.
    #[arg(long)]
    pub random: bool,
    /// Seed for --random.
    #[arg(long, default_value_t = 0, requires = "random")]
    pub seed: u64,
    /// Output mesh (.obj or .glb; with a texture model, its texture too).
    #[arg(short, long, value_name = "OUT.obj")]
    pub output: PathBuf,
}

#[derive(Args, Debug)]
pub struct ProjectArgs {
    /// The model folder.
    pub dir: PathBuf,
    /// A mesh of the model's topology.
    pub mesh: PathBuf,
    /// The reconstruction, in the mesh's own frame.
    #[arg(short, long, value_name = "OUT.obj")]
    pub output: PathBuf,
    /// Use only the first K modes (default: all the model has).
    #[arg(long, value_name = "K")]
    pub components: Option<usize>,
    /// Print the result as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct RenderArgs {
    /// The model folder.
    pub dir: PathBuf,
    /// Output PNG.
    #[arg(short, long, value_name = "OUT.png")]
    pub output: PathBuf,
    /// The mode to show (from 1).
    #[arg(long, default_value_t = 1)]
    pub mode: usize,
    /// Pixels per picture side.
    #[arg(long, default_value_t = 320)]
    pub size: usize,
    /// Views, in degrees about the vertical axis (one row each; 0 looks along −z).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        default_value = "0,70"
    )]
    pub yaw: Vec<f64>,
}

pub fn run(a: ModelArgs, quiet: bool, limits: super::Limits) -> anyhow::Result<ExitCode> {
    match a.command {
        Some(ModelCommand::Build(b)) => run_build(b, quiet, limits),
        None => run_build(a.build, quiet, limits),
        Some(ModelCommand::Sample(s)) => run_sample(s, quiet),
        Some(ModelCommand::Project(p)) => run_project(p, quiet, limits.max_vertices),
        Some(ModelCommand::Render(r)) => run_render(r, quiet),
    }
}

fn load_model(dir: &Path) -> anyhow::Result<ShapeModel> {
    let p = dir.join("model.npz");
    if !p.is_file() {
        bail!(
            "{}: no model.npz (build one with uvtrack model MESH... --out {})",
            dir.display(),
            dir.display()
        );
    }
    Ok(ShapeModel::load_npz(&p)?)
}

fn modes_json(ratio: &[f64], variances: &[f64], kept: usize) -> Vec<serde_json::Value> {
    let mut cum = 0.0;
    ratio
        .iter()
        .zip(variances)
        .enumerate()
        .map(|(k, (r, v))| {
            cum += r;
            serde_json::json!({
                "mode": k + 1,
                "stddev": v.sqrt(),
                "variance": v,
                "explained": r,
                "cumulative": cum,
                "kept": k < kept,
            })
        })
        .collect()
}

fn run_build(a: BuildArgs, quiet: bool, limits: super::Limits) -> anyhow::Result<ExitCode> {
    let t0 = Instant::now();
    let Some(out) = a.out.clone() else {
        bail!("--out DIR is required");
    };
    let selection = match (a.components, a.variance) {
        (Some(0), _) => bail!("--components must be at least 1"),
        (Some(k), _) => Selection::Count(k),
        (None, Some(f)) if !(f > 0.0 && f <= 1.0) => bail!("--variance {f}: need 0 < f ≤ 1"),
        (None, Some(f)) => Selection::Variance(f),
        (None, None) => Selection::Variance(DEFAULT_VARIANCE),
    };
    if a.texture_size == Some(0) {
        bail!("--texture-size must be positive");
    }
    if out.exists() && !out.is_dir() {
        bail!("--out {}: exists and is not a folder", out.display());
    }
    let pb = super::progress_bar(a.meshes.len() as u64, "load", quiet);
    let mut data = load_corresponded(
        &a.meshes,
        a.texture,
        limits.max_pixels,
        limits.max_vertices,
        &|| pb.inc(1),
    )?;
    pb.finish_and_clear();
    if let Some(w) = a.texture_size {
        for t in data.textures.iter_mut() {
            let h = ((t.height as f64 * w as f64 / t.width as f64).round() as usize).max(1);
            *t = resize(t, w, h);
        }
    } else if let Some(i) = data
        .textures
        .iter()
        .position(|t| (t.width, t.height) != (data.textures[0].width, data.textures[0].height))
    {
        bail!(
            "{}: texture is {}×{}, {}'s is {}×{} (give --texture-size PX to resize them all)",
            data.paths[i].display(),
            data.textures[i].width,
            data.textures[i].height,
            data.paths[0].display(),
            data.textures[0].width,
            data.textures[0].height
        );
    }
    let t_load = t0.elapsed().as_secs_f64();
    let (nv, nf, n) = (data.shapes[0].len(), data.faces.len(), data.shapes.len());
    let opts = BuildOptions {
        align: a.align,
        selection,
        leave_one_out: false,
    };
    let t1 = Instant::now();
    let names: Vec<String> = data.paths.iter().map(|p| p.display().to_string()).collect();
    let loo = if a.no_loo || n < 3 {
        Vec::new()
    } else {
        let pb = super::progress_bar(n as u64, "leave-one-out", quiet);
        let r = leave_one_out(&data.shapes, &names, &opts, &|| pb.inc(1))?;
        pb.finish_and_clear();
        r
    };
    let t_loo = t1.elapsed().as_secs_f64();
    let t2 = Instant::now();
    let inputs = data.inputs.clone();
    let built = build(data, &opts, &|| {})?;
    let t_build = t2.elapsed().as_secs_f64();
    let t3 = Instant::now();
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let model = &built.model;
    let written = write_model_dir(&out, model, a.modes, &inputs)?;
    let pca = &model.pca;
    let ratio = pca.explained_ratio();
    let kept = pca.kept();
    let kept_ratio: f64 = ratio[..kept].iter().sum();
    let loo_mean =
        (!loo.is_empty()).then(|| loo.iter().map(|r| r.mean_error).sum::<f64>() / loo.len() as f64);
    let loo_mean_only = (!loo.is_empty())
        .then(|| loo.iter().map(|r| r.mean_shape_mean_error).sum::<f64>() / loo.len() as f64);
    let texture = model.texture.as_ref().map(|t| {
        let r = t.pca.explained_ratio();
        serde_json::json!({
            "width": t.width,
            "height": t.height,
            "texels": t.texels.len(),
            "components": t.pca.kept(),
            "total_variance": t.pca.total_variance,
            "explained_kept": r[..t.pca.kept()].iter().sum::<f64>(),
            "modes": modes_json(&r, &t.pca.all_variances, t.pca.kept()),
        })
    });
    let summary_path = out.join("summary.json");
    uvtrack::fsutil::ensure_not_input(
        &summary_path,
        &inputs.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
    )?;
    let t_write = t3.elapsed().as_secs_f64();
    let summary = serde_json::json!({
        "meshes": names,
        "vertices": nv,
        "triangles": nf,
        "align": a.align.name(),
        "gpa_iterations": built.iterations,
        "alignment": built.alignment,
        "alignment_rms_mean": built.alignment.iter().map(|r| r.rms_to_mean).sum::<f64>() / n as f64,
        "selection": selection.describe(),
        "components": kept,
        "total_variance": pca.total_variance,
        "explained_kept": kept_ratio,
        "modes": modes_json(&ratio, &pca.all_variances, kept),
        "leave_one_out": loo,
        "leave_one_out_mean_error": loo_mean,
        "leave_one_out_mean_shape_error": loo_mean_only,
        "texture": texture,
        "files": written.files.iter().map(|p| p.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default()).collect::<Vec<_>>(),
        "seconds": {"load": t_load, "leave_one_out": t_loo, "build": t_build, "write": t_write, "total": t0.elapsed().as_secs_f64()},
    });
    uvtrack::fsutil::write_bytes_atomic(
        &summary_path,
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    if !quiet {
        let first: Vec<String> = ratio
            .iter()
            .take(3)
            .enumerate()
            .map(|(k, r)| format!("mode {} {:.1} %", k + 1, 100.0 * r))
            .collect();
        eprintln!(
            "model: {n} meshes, {nv} vertices, {} alignment ({} iterations, RMS to mean {:.3}); {kept} of {} modes keep {:.1} % of the variance ({})",
            a.align.name(),
            built.iterations,
            built.alignment.iter().map(|r| r.rms_to_mean).sum::<f64>() / n as f64,
            ratio.len(),
            100.0 * kept_ratio,
            first.join(", ")
        );
        if let (Some(m), Some(m0)) = (loo_mean, loo_mean_only) {
            eprintln!(
                "leave-one-out: mean vertex error {m:.3} (mean shape alone {m0:.3}), worst mesh {:.3}, mean p95 {:.3}",
                loo.iter().map(|r| r.mean_error).fold(0.0, f64::max),
                loo.iter().map(|r| r.p95_error).sum::<f64>() / loo.len() as f64
            );
        }
        if let Some(t) = &model.texture {
            eprintln!(
                "texture model: {}×{}, {} texels, {} modes",
                t.width,
                t.height,
                t.texels.len(),
                t.pca.kept()
            );
        }
        eprintln!(
            "{:.1} s -> {}",
            t0.elapsed().as_secs_f64(),
            summary_path.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn run_sample(a: SampleArgs, quiet: bool) -> anyhow::Result<ExitCode> {
    let model = load_model(&a.dir)?;
    let (coeffs, tex_coeffs) = if a.random {
        let mut rng = Rng::new(a.seed);
        let c: Vec<f64> = (0..model.modes()).map(|_| rng.normal()).collect();
        let kt = model.texture.as_ref().map_or(0, |t| t.pca.kept());
        let t: Vec<f64> = (0..kt).map(|_| rng.normal()).collect();
        (c, t)
    } else {
        (a.coeffs.clone(), a.tex_coeffs.clone())
    };
    if coeffs.len() > model.modes() {
        bail!(
            "--coeffs: {} values, the model in {} has {} modes",
            coeffs.len(),
            a.dir.display(),
            model.modes()
        );
    }
    if !tex_coeffs.is_empty() && model.texture.is_none() {
        bail!(
            "--tex-coeffs: the model in {} has no texture model (build with --texture)",
            a.dir.display()
        );
    }
    let positions = model.sample(&coeffs)?;
    let texture = match &model.texture {
        Some(t) => Some(t.sample(&tex_coeffs)?),
        None => None,
    };
    let inputs = [a.dir.join("model.npz")];
    uvtrack::fsutil::ensure_not_input(&a.output, &[inputs[0].as_path()])?;
    uvtrack::mesh::save_scan(&model.scan(positions, texture)?, &a.output)?;
    if !quiet {
        let shown: Vec<String> = coeffs.iter().take(6).map(|c| format!("{c:+.2}")).collect();
        eprintln!(
            "sampled ({} σ{}) -> {}",
            shown.join(", "),
            if coeffs.len() > 6 { ", ..." } else { "" },
            a.output.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn run_project(a: ProjectArgs, quiet: bool, max_vertices: u64) -> anyhow::Result<ExitCode> {
    let model = load_model(&a.dir)?;
    let opts = uvtrack::mesh::LoadOptions {
        max_vertices,
        ..uvtrack::mesh::LoadOptions::geometry_only()
    };
    let scan = uvtrack::mesh::load_scan(&a.mesh, &opts)?;
    if scan.positions().len() != model.vertices() {
        bail!(
            "{}: has {} vertices, the model in {} has {} (project needs a mesh of the model's topology)",
            a.mesh.display(),
            scan.positions().len(),
            a.dir.display(),
            model.vertices()
        );
    }
    if scan.tris() != model.faces.as_slice() {
        bail!(
            "{}: its triangles differ from the model's in {} (project needs a mesh of the model's topology)",
            a.mesh.display(),
            a.dir.display()
        );
    }
    let k = a.components.unwrap_or(model.modes()).min(model.modes());
    let fit = fit_shape(&model.pca, model.align, scan.positions(), k)?;
    uvtrack::fsutil::ensure_not_input(&a.output, &[&a.mesh, &a.dir.join("model.npz")])?;
    uvtrack::mesh::save_scan(&model.scan(fit.reconstruction.clone(), None)?, &a.output)?;
    if a.json {
        let mut v = serde_json::to_value(&fit)?;
        v["mesh"] = a.mesh.display().to_string().into();
        v["components"] = k.into();
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!("{}", a.mesh.display());
        println!("  components            {k:>10}");
        println!("  mean vertex error     {:>10.4}", fit.mean_error);
        println!("  RMS vertex error      {:>10.4}", fit.rms_error);
        println!("  95th percentile       {:>10.4}", fit.p95_error);
        println!(
            "  max vertex error      {:>10.4}   (vertex {})",
            fit.max_error, fit.max_error_vertex
        );
        println!(
            "  mean shape alone      {:>10.4}   (mean error)",
            fit.mean_shape_mean_error
        );
        let shown: Vec<String> = fit
            .coeffs_sd
            .iter()
            .take(8)
            .map(|c| format!("{c:+.2}"))
            .collect();
        println!(
            "  coefficients (σ)      {}{}",
            shown.join(" "),
            if fit.coeffs_sd.len() > 8 { " ..." } else { "" }
        );
    }
    if !quiet {
        eprintln!("wrote {}", a.output.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn run_render(a: RenderArgs, quiet: bool) -> anyhow::Result<ExitCode> {
    let model = load_model(&a.dir)?;
    if a.mode == 0 || a.mode > model.modes() {
        bail!(
            "--mode {}: the model in {} has modes 1..{}",
            a.mode,
            a.dir.display(),
            model.modes()
        );
    }
    let mut c = vec![0.0; a.mode];
    c[a.mode - 1] = -3.0;
    let minus = model.sample(&c)?;
    c[a.mode - 1] = 3.0;
    let plus = model.sample(&c)?;
    let mean = model.mean();
    let img = render_shapes(&[&minus, &mean, &plus], &model.faces, a.size, &a.yaw)?;
    uvtrack::fsutil::ensure_not_input(&a.output, &[&a.dir.join("model.npz")])?;
    uvtrack::image::save_png(&img, &a.output)?;
    if !quiet {
        eprintln!(
            "mode {}: −3σ, mean, +3σ ({} views) -> {}",
            a.mode,
            a.yaw.len(),
            a.output.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
