//! `uvtrack export DIR|MESH... --glb OUT.glb [--npy OUT.npy]`: a corresponded sequence as
//! one animated binary glTF and/or a (T, V, 3) NumPy array.

use anyhow::{bail, Context};
use clap::Args;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use uvtrack::export::{write_sequence_glb, write_sequence_npy, Frame, GlbOptions, Interpolation};
use uvtrack::mesh::{load_scan, LoadOptions};

#[derive(Args, Debug)]
pub struct ExportArgs {
    /// A `uvtrack register` output folder (its scans in report.json order, else its .obj
    /// files by name), or the frames as mesh files in order.
    #[arg(required = true, value_name = "DIR|MESH")]
    pub inputs: Vec<PathBuf>,
    /// Write the sequence as binary glTF: base mesh + one morph target per frame + an
    /// animation of the weights, texture embedded.
    #[arg(long, value_name = "OUT.glb", required_unless_present = "npy")]
    pub glb: Option<PathBuf>,
    /// Write the frames' positions as a (T, V, 3) float32 array.
    #[arg(long, value_name = "OUT.npy")]
    pub npy: Option<PathBuf>,
    /// Frames per second of the animation.
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// The base mesh (same topology; its texture is embedded) [default: the first frame].
    #[arg(long, value_name = "MESH")]
    pub reference: Option<PathBuf>,
    /// Morph-weight interpolation between frames.
    #[arg(long, value_enum, default_value_t = Interpolation::Step)]
    pub interpolation: Interpolation,
}

/// The frames of a register output folder: report.json's scans that have an output, in
/// order; without a report, the folder's `.obj` files sorted by name.
fn frames_of_dir(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let report = dir.join("report.json");
    if report.is_file() {
        let v: serde_json::Value = serde_json::from_slice(&uvtrack::fsutil::read(&report)?)
            .with_context(|| format!("{}: not valid JSON", report.display()))?;
        let mut out = Vec::new();
        for s in v["scans"].as_array().map(Vec::as_slice).unwrap_or(&[]) {
            if s["status"] == "failed" {
                continue;
            }
            if let Some(name) = s["name"].as_str() {
                let p = dir.join(format!("{name}.obj"));
                if p.is_file() {
                    out.push(p);
                }
            }
        }
        if !out.is_empty() {
            return Ok(out);
        }
    }
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("obj")))
        .collect();
    out.sort();
    if out.is_empty() {
        bail!(
            "{}: no frames (no report.json scans, no .obj files)",
            dir.display()
        );
    }
    Ok(out)
}

pub fn run(a: ExportArgs, quiet: bool, limits: super::Limits) -> anyhow::Result<ExitCode> {
    let paths: Vec<PathBuf> = if a.inputs.len() == 1 && a.inputs[0].is_dir() {
        frames_of_dir(&a.inputs[0])?
    } else {
        if let Some(d) = a.inputs.iter().find(|p| p.is_dir()) {
            bail!(
                "{}: a folder among mesh files (give one folder, or mesh files)",
                d.display()
            );
        }
        a.inputs.clone()
    };
    if !(a.fps > 0.0 && a.fps.is_finite()) {
        bail!("--fps {}: must be positive", a.fps);
    }
    let pb = super::progress_bar(paths.len() as u64, "load", quiet);
    let frames_data = uvtrack::model::load_sequence(&paths, limits.max_vertices, &|| pb.inc(1))?;
    pb.finish_and_clear();
    let base_path = a.reference.clone().unwrap_or_else(|| paths[0].clone());
    let opts = LoadOptions {
        max_texture_pixels: limits.max_pixels,
        max_vertices: limits.max_vertices,
        ..Default::default()
    };
    let base = load_scan(&base_path, &opts)?;
    if base.positions().len() != frames_data.shapes[0].len()
        || base.tris() != frames_data.faces.as_slice()
    {
        bail!(
            "{}: the base mesh's vertices or triangles differ from the frames' ({}): it must have the frames' topology",
            base_path.display(),
            paths[0].display()
        );
    }
    let mut inputs: Vec<&Path> = paths.iter().map(PathBuf::as_path).collect();
    inputs.push(&base_path);
    if let Some(t) = base.texture_path() {
        inputs.push(t);
    }
    let frames: Vec<Frame> = paths
        .iter()
        .zip(frames_data.shapes)
        .map(|(p, positions)| Frame {
            name: p
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
            positions,
        })
        .collect();
    if let Some(out) = &a.npy {
        uvtrack::fsutil::ensure_not_input(out, &inputs)?;
        write_sequence_npy(&frames, out)?;
        if !quiet {
            eprintln!(
                "{} frames × {} vertices -> {}",
                frames.len(),
                frames[0].positions.len(),
                out.display()
            );
        }
    }
    if let Some(out) = &a.glb {
        uvtrack::fsutil::ensure_not_input(out, &inputs)?;
        let glb_opts = GlbOptions {
            fps: a.fps,
            interpolation: a.interpolation,
        };
        let s = write_sequence_glb(&base, &frames, &glb_opts, out)?;
        if !quiet {
            eprintln!(
                "{} frames at {} fps ({:.2} s), base {} ({} glTF vertices, {} seam copies), texture {}: {:.1} MB -> {}",
                s.frames,
                a.fps,
                s.duration_s,
                base_path.display(),
                s.vertices,
                s.seam_copies,
                s.texture.unwrap_or("none"),
                s.bytes as f64 / 1e6,
                out.display()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
