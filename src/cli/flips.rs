//! `uvtrack flips`: check a scan's UV layout for degenerate, flipped and overlapping
//! triangles.

use anyhow::Context;
use std::path::PathBuf;
use std::process::ExitCode;
use uvtrack::mesh::{load_scan, LoadOptions};
use uvtrack::uv::{analyse_flips_by_group, draw_uv_layout, FlipParams};

/// Check a mesh's UV layout: islands, degenerate, flipped and overlapping UV triangles.
#[derive(clap::Args, Debug)]
pub struct FlipsArgs {
    /// The mesh (.obj, .gltf or .glb).
    pub mesh: PathBuf,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Draw the layout (edges over the texture, flipped red, overlaps yellow) to this PNG.
    #[arg(long, value_name = "OUT.png")]
    pub uv_image: Option<PathBuf>,
    /// Exit with status 1 when any UV triangle is flipped.
    #[arg(long)]
    pub fail_on_flips: bool,
    /// Texels per tile side for overlap counting and the picture.
    #[arg(long, value_name = "PX", default_value_t = 1024)]
    pub resolution: usize,
    /// Count overlaps separately within each material (OBJ `usemtl`, glTF primitive
    /// material): triangles of different materials may share texels.
    #[arg(long)]
    pub by_material: bool,
    /// Material library to use instead of the OBJ's `mtllib` (for the picture's texture).
    #[arg(long, value_name = "FILE.mtl")]
    pub mtl: Option<PathBuf>,
    /// Texture to draw under the layout instead of the material's.
    #[arg(long, value_name = "IMAGE")]
    pub texture: Option<PathBuf>,
}

pub fn run(args: FlipsArgs, quiet: bool, limits: super::Limits) -> anyhow::Result<ExitCode> {
    let max_pixels = limits.max_pixels;
    let opts = LoadOptions {
        load_texture: args.uv_image.is_some(),
        mtl_override: args.mtl.clone(),
        texture_override: args.texture.clone(),
        max_texture_pixels: max_pixels,
        max_vertices: limits.max_vertices,
        ..Default::default()
    };
    let scan = load_scan(&args.mesh, &opts)?;
    let params = FlipParams {
        resolution: args.resolution,
        ..Default::default()
    };
    let groups =
        (args.by_material && !scan.face_materials().is_empty()).then(|| scan.face_materials());
    let report = analyse_flips_by_group(scan.uvs(), scan.uv_tris(), groups, &params)
        .with_context(|| format!("{}: UV layout", args.mesh.display()))?;
    if report.degenerate == report.triangles {
        anyhow::bail!(
            "{}: every one of the {} UV triangles is degenerate: there is no UV layout to check",
            args.mesh.display(),
            report.triangles
        );
    }
    let group_name = |g: Option<u32>| {
        g.and_then(|g| scan.material_names().get(g as usize))
            .map(|n| {
                if n.is_empty() {
                    "(none)".to_string()
                } else {
                    n.clone()
                }
            })
    };
    if let Some(out) = &args.uv_image {
        uvtrack::fsutil::ensure_not_input(out, &[&args.mesh])?;
        if let Some(t) = scan.texture_path() {
            uvtrack::fsutil::ensure_not_input(out, &[t])?;
        }
        let img = draw_uv_layout(
            scan.uvs(),
            scan.uv_tris(),
            &report,
            scan.texture(),
            args.resolution,
        )?;
        uvtrack::image::save_png(&img, out)
            .with_context(|| format!("writing the UV picture {}", out.display()))?;
    }
    if args.json {
        let v = uvtrack::uv::flips_json(&report, &args.mesh, &scan)?;
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!("{}", args.mesh.display());
        println!("  triangles                {:>9}", report.triangles);
        println!("  UV islands               {:>9}", report.islands);
        println!("  degenerate UV triangles  {:>9}", report.degenerate);
        println!("  flipped UV triangles     {:>9}", report.flipped);
        println!(
            "  overlapping texels       {:>9}   (at {}² per tile)",
            report.overlapping_texels, report.resolution
        );
        if report.tiles.len() > 1 || report.tiles.iter().any(|t| (t.u, t.v) != (0, 0)) {
            let n_tiles = report
                .tiles
                .iter()
                .map(|t| (t.u, t.v))
                .collect::<std::collections::BTreeSet<_>>()
                .len();
            println!("  tiles                    {n_tiles:>9}");
            for t in &report.tiles {
                let name = t
                    .udim
                    .map(|u| u.to_string())
                    .unwrap_or_else(|| format!("({},{})", t.u, t.v));
                let name = match group_name(t.group) {
                    Some(m) => format!("{name} {m}"),
                    None => name,
                };
                println!(
                    "    tile {name:<22} triangles {:>7}  flipped {:>6}  degenerate {:>5}  overlapping texels {:>8}",
                    t.triangles, t.flipped, t.degenerate, t.overlapping_texels
                );
            }
        }
        if !quiet {
            if let Some(out) = &args.uv_image {
                eprintln!("wrote {}", out.display());
            }
        }
    }
    if args.fail_on_flips && report.flipped > 0 {
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}
