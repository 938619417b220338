//! `uvtrack register --reference REF SCAN... --out DIR`

use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;
use uvtrack::flow::parametric::Motion;
use uvtrack::flow::{Method, Preset};
use uvtrack::image::Lighting;
use uvtrack::register::reference::Registration;
use uvtrack::register::report::{write_run_reports, RunSettings};
use uvtrack::register::sequence::{
    register_sequence, select_shard, LandmarkInputs, SequenceOptions,
};
use uvtrack::register::space::SpaceKind;
use uvtrack::register::{Mode, RegisterConfig, UvSpace};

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
    /// UV map width in texels, and the output textures' (default: the reference texture's,
    /// with the flow's map at most 1024 wide in a made registration space, where its
    /// pixel-sized settings were measured best; the output textures keep the texture's
    /// size).
    #[arg(long)]
    pub resolution: Option<usize>,
    /// Flow method; `geometry`: no flow, the rigid and non-rigid geometric fit alone (the
    /// geometry-only baseline).
    #[arg(long, value_enum, default_value_t = RegisterMethod::Laplacian)]
    pub method: RegisterMethod,
    /// Speed against accuracy: `fast` (a preview: the flow's finest level skipped, a
    /// shorter non-rigid fit, no backward flow), `balanced` (the defaults),
    /// `accurate` (a finer pyramid, more warps and sweeps).
    // the values' own descriptions are the flow's presets' (`uvtrack flow --preset`); the
    // text above says what each does here
    #[arg(long, value_enum, default_value_t = Preset::Balanced, hide_possible_values = true)]
    pub preset: Preset,
    /// Where the flow runs: `registration` in one registration space (a cylindrical unwrap
    /// about the reference's head axis) into which every scan is unwrapped through its
    /// rigid pose, whatever its own layout; `scan` between the scans' own UV maps and the
    /// reference's (the paper's path, for captures whose layouts are alike; needs the
    /// reference's own layout as the space); `auto` (the default): `registration`, or with
    /// `--space-layout own` per scan by a layout-similarity test.
    #[arg(long, value_enum, default_value_t = UvSpaceArg::Auto)]
    pub uv_space: UvSpaceArg,
    /// The registration space's layout: `cylindrical` (an unwrap about the head's axis),
    /// `own` (the reference's own UVs, where scans are baked into it through the fit);
    /// `auto`: `own` with `--uv-space scan` or `--mode chain`, else `cylindrical`.
    #[arg(long, value_enum, default_value_t = SpaceLayoutArg::Auto)]
    pub space_layout: SpaceLayoutArg,
    /// Align scans by a similarity (with scale), for scans in other units.
    #[arg(long)]
    pub scale: bool,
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
    /// flow: direct mode, first scan of tracked, chain steps) on the paper's path
    /// (`--uv-space scan`); the made registration space is aligned by the geometric fit.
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

/// `--method`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RegisterMethod {
    /// The Laplacian-mesh flow (Li, Cosker, Brown).
    Laplacian,
    /// Brox et al.'s flow.
    Brox,
    /// Horn-Schunck, coarse to fine.
    Hs,
    /// Lucas-Kanade.
    Lk,
    /// No flow: the geometric fit alone.
    Geometry,
}

impl RegisterMethod {
    fn flow(self) -> Method {
        match self {
            RegisterMethod::Brox => Method::Brox,
            RegisterMethod::Hs => Method::Hs,
            RegisterMethod::Lk => Method::Lk,
            RegisterMethod::Laplacian | RegisterMethod::Geometry => Method::Laplacian,
        }
    }
    fn name(self) -> &'static str {
        match self {
            RegisterMethod::Geometry => "geometry",
            m => m.flow().name(),
        }
    }
}

/// `--uv-space`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum UvSpaceArg {
    Auto,
    Scan,
    Registration,
}

/// `--space-layout`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SpaceLayoutArg {
    Auto,
    Own,
    Cylindrical,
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
    let mut cfg = RegisterConfig::preset(a.method.flow(), a.preset);
    cfg.geometry_only = a.method == RegisterMethod::Geometry;
    cfg.uv_space = match a.uv_space {
        UvSpaceArg::Auto => UvSpace::Auto,
        UvSpaceArg::Scan => UvSpace::Scan,
        UvSpaceArg::Registration => UvSpace::Registration,
    };
    cfg.space_layout = match a.space_layout {
        SpaceLayoutArg::Auto => None,
        SpaceLayoutArg::Own => Some(SpaceKind::Own),
        SpaceLayoutArg::Cylindrical => Some(SpaceKind::Cylindrical),
    };
    cfg.geometry.rigid.scale = a.scale;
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
    if a.mode == Mode::Chain && cfg.uv_space == UvSpace::Auto {
        // chaining composes flows between the scans' own layouts
        cfg.uv_space = UvSpace::Scan;
    }
    let reg = Registration::new(&a.reference, &cfg)?;
    if let (Some(t), Some(tp)) = (&truth, &a.truth) {
        t.check_vertices(reg.reference.positions().len(), tp, &a.reference)?;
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
    let results = register_sequence(&reg, &a.scans, &opts, &mut |r| {
        let line = r.summary_line();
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
    let info = write_run_reports(
        &a.out,
        &reg,
        &RunSettings {
            reference: &a.reference,
            mode: a.mode,
            method: a.method.name(),
            started: t0,
        },
        &results,
        truth.as_ref(),
    )?;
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
        if let Some(t) = &info.truth {
            eprintln!(
                "against the ground truth ({} scans, mean per scan, {}): visible vertices {:.3} (p95 {:.3}), all vertices {:.3} (p95 {:.3})",
                t.scans.len(),
                t.units,
                t.visible_mean,
                t.visible_p95,
                t.all_mean,
                t.all_p95
            );
        }
    }
    Ok(if failed > 0 {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}
