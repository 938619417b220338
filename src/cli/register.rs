//! `uvtrack register --reference REF SCAN... --out DIR`

use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;
use uvtrack::flow::parametric::Motion;
use uvtrack::flow::Method;
use uvtrack::image::Lighting;
use uvtrack::register::report::{write_html, write_json, RunInfo};
use uvtrack::register::report3d::write_views;
use uvtrack::register::sequence::{
    register_sequence, select_shard, LandmarkInputs, SequenceOptions,
};
use uvtrack::register::{Mode, PreparedReference, RegisterConfig};

#[derive(Args, Debug)]
pub struct RegisterArgs {
    /// The reference (neutral) scan: OBJ, glTF or GLB with a texture.
    #[arg(long)]
    pub reference: PathBuf,
    /// The scans, in sequence order.
    #[arg(required = true)]
    pub scans: Vec<PathBuf>,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// direct: each scan on its own; tracked: initialised from the previous scan; chain:
    /// consecutive flows concatenated (drift accumulates).
    #[arg(long, value_enum, default_value_t = Mode::Direct)]
    pub mode: Mode,
    /// UV map width in texels (default: the reference texture's).
    #[arg(long)]
    pub resolution: Option<usize>,
    /// Flow method.
    #[arg(long, value_enum, default_value_t = Method::Laplacian)]
    pub method: Method,
    /// Data mask in the reference UV layout (grey image; dark texels carry no data term).
    #[arg(long)]
    pub mask: Option<PathBuf>,
    /// Recompute scans whose outputs are newer than their inputs.
    #[arg(long)]
    pub force: bool,
    /// Process every N-th scan starting at I (0-based), e.g. --shard 3/16.
    #[arg(long)]
    pub shard: Option<String>,
    /// Skip the per-vertex confidence (and its backward flow, about a quarter of the time).
    #[arg(long)]
    pub no_confidence: bool,
    /// Temporal smoothing post-pass over the sequence, weighted by confidence: writes
    /// OUT/smoothed/<scan>.obj. The value is the σ of the time weight in frames.
    #[arg(long, num_args = 0..=1, default_missing_value = "1.0", value_name = "SIGMA")]
    pub temporal_smooth: Option<f32>,
    /// The reference's landmark file (docs/landmarks.md); each scan's is
    /// <scan stem>.landmarks.json beside the scan (or in --scan-landmarks). Landmarks
    /// paired by name become sparse constraints of the flow.
    #[arg(long, value_name = "REF.json")]
    pub landmarks: Option<PathBuf>,
    /// Folder of the scans' <stem>.landmarks.json files (default: beside each scan).
    #[arg(long, value_name = "DIR", requires = "landmarks")]
    pub scan_landmarks: Option<PathBuf>,
    /// Global pre-alignment of the UV maps before the dense flow (when it has no initial
    /// flow: direct mode, first scan of tracked, chain steps).
    #[arg(long, value_enum, default_value_t = PrealignArg::Affine)]
    pub prealign: PrealignArg,
    /// Lighting normalisation of both UV maps for the flow only (outputs keep the colours).
    #[arg(long, value_enum, default_value_t = Lighting::None)]
    pub lighting: Lighting,
    /// Do not steer the flow with automatic sparse feature matches between the UV maps.
    #[arg(long)]
    pub no_matches: bool,
    /// Ground truth (a truth.json as the sample generator writes it: per scan stem the true
    /// position of every reference vertex): the report's 3D view colours the registered
    /// meshes by their distance to it, and report.json gives the distances.
    #[arg(long, value_name = "truth.json")]
    pub truth: Option<PathBuf>,
}

/// `--prealign`: a motion model or none.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PrealignArg {
    /// The dense flow starts from zero.
    None,
    /// A global shift.
    Translation,
    /// Shift, rotation, scale and shear.
    Affine,
    /// A projective map.
    Homography,
}

impl PrealignArg {
    fn motion(self) -> Option<Motion> {
        match self {
            PrealignArg::None => None,
            PrealignArg::Translation => Some(Motion::Translation),
            PrealignArg::Affine => Some(Motion::Affine),
            PrealignArg::Homography => Some(Motion::Homography),
        }
    }
}

fn parse_shard(s: &str) -> anyhow::Result<(usize, usize)> {
    let (i, n) = s
        .split_once('/')
        .ok_or_else(|| anyhow::anyhow!("--shard {s}: expected I/N, e.g. 0/4"))?;
    let (i, n): (usize, usize) = (i.trim().parse()?, n.trim().parse()?);
    if n == 0 || i >= n {
        anyhow::bail!("--shard {s}: need 0 ≤ I < N");
    }
    Ok((i, n))
}

pub fn run(a: RegisterArgs, quiet: bool, limits: super::Limits) -> anyhow::Result<ExitCode> {
    let max_pixels = limits.max_pixels;
    let t0 = Instant::now();
    let shard = a.shard.as_deref().map(parse_shard).transpose()?;
    let mut cfg = RegisterConfig::new(a.method);
    cfg.resolution = a.resolution;
    cfg.max_texture_pixels = max_pixels;
    cfg.max_vertices = limits.max_vertices;
    if a.no_confidence {
        cfg.confidence = None;
    }
    let temporal = match a.temporal_smooth {
        Some(s) if s.is_finite() && s > 0.0 && s <= 100.0 => {
            if shard.is_some() {
                anyhow::bail!(
                    "--temporal-smooth needs the whole sequence: it cannot be used with --shard"
                );
            }
            Some(uvtrack::register::temporal::TemporalParams {
                sigma: s,
                ..Default::default()
            })
        }
        Some(s) => anyhow::bail!("--temporal-smooth {s}: need a σ in frames, 0 < σ ≤ 100"),
        None => None,
    };
    cfg.prealign = a.prealign.motion();
    cfg.lighting = a.lighting;
    cfg.matches = !a.no_matches;
    if let Some(m) = &a.mask {
        cfg.mask = Some(uvtrack::image::load_with_limit(m, max_pixels)?);
    }
    // a bad truth file stops the run before any scan
    let truth = a
        .truth
        .as_deref()
        .map(uvtrack::register::truth::Truth::read)
        .transpose()?;
    let reference = PreparedReference::new(&a.reference, &cfg)?;
    let hidden = reference.hidden.iter().filter(|h| **h).count();
    if let (Some(t), Some(tp)) = (&truth, &a.truth) {
        let nv = reference.scan.positions().len();
        if let Some((name, p)) = t.scans.iter().find(|(_, p)| p.len() != nv) {
            anyhow::bail!(
                "{}: scan {name} has {} positions, the reference {} has {nv} vertices",
                tp.display(),
                p.len(),
                a.reference.display()
            );
        }
        let stems = a
            .scans
            .iter()
            .map(|s| uvtrack::register::sequence::stem_of(s));
        if !quiet && !stems.into_iter().any(|s| t.scans.contains_key(&s)) {
            eprintln!(
                "warning: {} has none of the scans (by file stem): no error colours",
                tp.display()
            );
        }
    }
    let todo = select_shard(&a.scans, shard).len();
    let pb = super::progress_bar(todo as u64, "register", quiet);
    let opts = SequenceOptions {
        mode: a.mode,
        out_dir: a.out.clone(),
        force: a.force,
        shard,
        picture_size: 512,
        temporal,
        landmarks: a.landmarks.as_ref().map(|r| LandmarkInputs {
            reference: r.clone(),
            scan_dir: a.scan_landmarks.clone(),
        }),
    };
    let results = register_sequence(&reference, &a.scans, &opts, &mut |r| {
        let line = match r.status.as_str() {
            "ok" => format!(
                "{}: {:.2} s, residual {:.4} → {:.4}, MI {:.3} → {:.3}, folds {}, outside {} ({} across a seam)",
                r.name,
                r.seconds,
                r.before.data_residual,
                r.after.data_residual,
                r.before.mi,
                r.after.mi,
                r.folds,
                r.outside,
                r.outside_continued
            ),
            "skipped" => format!("{}: up to date, skipped (--force to recompute)", r.name),
            _ => format!("{}: FAILED: {}", r.name, r.error.as_deref().unwrap_or("")),
        };
        if !quiet {
            if pb.is_hidden() {
                eprintln!("{line}");
            } else {
                pb.println(line);
            }
        }
        pb.inc(1);
    })?;
    pb.finish_and_clear();
    let info = RunInfo {
        reference: a.reference.display().to_string(),
        mode: format!("{:?}", a.mode).to_lowercase(),
        method: a.method.name().into(),
        prealign: a.prealign.motion().map_or("none", |m| m.name()).into(),
        lighting: a.lighting.name().into(),
        width: reference.width,
        height: reference.height,
        reference_vertices: reference.scan.positions().len(),
        hidden_reference_vertices: hidden,
        seconds: t0.elapsed().as_secs_f64(),
    };
    let views = write_views(
        &a.out,
        reference.scan.tris(),
        reference.scan.positions().len(),
        &results,
        truth.as_ref(),
        &uvtrack::mesh::LoadOptions {
            max_vertices: limits.max_vertices,
            ..uvtrack::mesh::LoadOptions::geometry_only()
        },
    )?;
    write_json(&a.out, &info, &results, Some(&views))?;
    write_html(&a.out, &info, &results, Some(&views))?;
    let failed = results.iter().filter(|r| r.status == "failed").count();
    if !quiet {
        eprintln!(
            "registered {} of {} scans ({} skipped, {} failed) in {:.1} s -> {}",
            results.iter().filter(|r| r.status == "ok").count(),
            results.len(),
            results.iter().filter(|r| r.status == "skipped").count(),
            failed,
            info.seconds,
            a.out.join("report.html").display()
        );
    }
    Ok(if failed > 0 {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}
