//! A scan sequence through registration: modes, outputs, skipping of finished scans,
//! sharding and per-scan failure handling.

use super::confidence::{confidence_picture, registration_confidence, ConfidenceSummary};
use super::pictures::{save_picture, write_pictures};
use super::reference::Registration;
use super::{compose, Mode, PreparedReference, PreparedScan};
use crate::error::{Error, Result};
use crate::flow::field::Flow;
use crate::mesh::Scan;
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// How a sequence run behaves.
#[derive(Clone, Debug)]
pub struct SequenceOptions {
    pub mode: Mode,
    pub out_dir: PathBuf,
    /// Recompute scans whose outputs are newer than their inputs.
    pub force: bool,
    /// Process every `n`-th scan starting at `i` (`(i, n)`), for batch systems.
    pub shard: Option<(usize, usize)>,
    /// Largest side of the pictures written for report.html.
    pub picture_size: usize,
    /// Temporal smoothing post-pass ([`super::temporal`]): smoothed meshes are written to
    /// `out_dir/smoothed/<scan>.obj`, sharing the registered scans' textures.
    pub temporal: Option<super::temporal::TemporalParams>,
    /// Landmarks: the reference's file, and where the scans' files are.
    pub landmarks: Option<LandmarkInputs>,
}

/// Where the landmark files of a run are (see `docs/landmarks.md`).
#[derive(Clone, Debug)]
pub struct LandmarkInputs {
    /// The reference's landmark file.
    pub reference: PathBuf,
    /// Folder of the scans' `<stem>.landmarks.json` files; `None` = beside each scan.
    pub scan_dir: Option<PathBuf>,
}

/// Landmark figures of one scan.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LandmarkFigures {
    pub file: Option<PathBuf>,
    /// Pairs used as flow constraints.
    pub pairs: usize,
    /// Names found in only one of the two files.
    pub unpaired: Vec<String>,
    /// After registration: distance between the registered reference landmarks and the
    /// scan's landmarks (mean, max), in the meshes' units.
    pub error_mean: Option<f64>,
    pub error_max: Option<f64>,
}

/// Alignment figures of one scan (before = identity flow, after = estimated flow).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct AlignmentFigures {
    pub data_residual: f64,
    pub mi: f64,
    pub ncc: f64,
}

/// What happened to one scan.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ScanResult {
    pub name: String,
    pub input: PathBuf,
    /// "ok", "skipped" (outputs up to date) or "failed".
    pub status: String,
    pub error: Option<String>,
    pub seconds: f64,
    pub flow_seconds: f64,
    pub before: AlignmentFigures,
    pub after: AlignmentFigures,
    pub folds: usize,
    /// The folded reference triangles (face indices of the reference).
    pub fold_faces: Vec<u32>,
    /// Folds whose three corners all landed inside the scan's charts.
    pub folds_in_charts: usize,
    pub outside: usize,
    /// Of the `outside` vertices, those followed across a chart edge (a seam).
    pub outside_continued: usize,
    pub no_uv: usize,
    pub seam_disagreement_mean: f64,
    pub seam_disagreement_max: f64,
    pub usable_scan_triangles: f64,
    pub output: Option<PathBuf>,
    /// Flow magnitude (max, pixels of the UV map).
    pub max_flow: f32,
    /// Per-vertex confidence summary (when confidence is on).
    pub confidence: Option<ConfidenceSummary>,
    /// Landmarks (with `--landmarks`).
    pub landmarks: Option<LandmarkFigures>,
    /// Seconds spent on the confidence (backward flow included).
    pub confidence_seconds: f64,
    /// The temporally smoothed mesh (with `--temporal-smooth`).
    pub smoothed_output: Option<PathBuf>,
    /// Mean and largest vertex displacement by the temporal smoothing.
    pub smoothing_change_mean: f64,
    pub smoothing_change_max: f64,
    /// The global pre-alignment that initialised the flow, if one ran.
    pub prealign: Option<super::Prealignment>,
    /// Sparse matches that steered the flow (0 when matches are off, in chain mode, or when
    /// the flow was read back from an up-to-date output).
    pub matches: usize,
    /// Where the flow ran: "scan" (between the scan's own UV map and the reference's),
    /// "registration" (in the registration space) or "geometry" (no flow: the fit alone).
    pub uv_space: String,
    /// The comparison of the scan's layout with the reference's (`--uv-space auto`).
    pub layout: Option<super::space::LayoutSimilarity>,
    /// The rigid alignment and the non-rigid fit.
    pub rigid: Option<super::geometry::RigidFigures>,
    pub fit: Option<super::geometry::FitFigures>,
    /// Seconds spent on the geometry (alignment and fit).
    pub geometry_seconds: f64,
    /// Vertices where the geometric fit stood rather than the flow.
    pub geometric_fallback: usize,
    /// Of those, the ones that took the flow's correction carried from the followed
    /// vertices around (the registration space's path).
    pub carried: usize,
    /// Vertices the flow sent off from their neighbours' slide (onto another surface), that
    /// stood with the fit instead (counted in `geometric_fallback`).
    pub flow_outliers: usize,
    /// Folds of the flow that untangling removed (`folds` is what was left).
    pub folds_untangled: usize,
    /// What the reader should know (a blank texture registered by geometry alone, ...).
    pub flags: Vec<String>,
    #[serde(skip)]
    pub positions: Option<Vec<[f32; 3]>>,
    /// Per-vertex confidence in [0, 1] (reference vertex order).
    #[serde(skip)]
    pub vertex_confidence: Option<Vec<f32>>,
}

impl ScanResult {
    /// The one line a run prints for this scan.
    pub fn summary_line(&self) -> String {
        match self.status.as_str() {
            "ok" => format!(
                "{}: {:.2} s, {} UV space, rigid {:.2} (inliers {:.0} %), fit {:.2} ({:.0} % matched), NCC {:.3} → {:.3}, folds {} ({} untangled), fit{} at {} vertices{}",
                self.name,
                self.seconds,
                self.uv_space,
                self.rigid.as_ref().map_or(0.0, |g| g.rms),
                self.rigid.as_ref().map_or(0.0, |g| 100.0 * g.inlier_fraction),
                self.fit.as_ref().map_or(0.0, |f| f.residual_mean),
                self.fit.as_ref().map_or(0.0, |f| 100.0 * f.matched_fraction),
                self.before.ncc,
                self.after.ncc,
                self.folds,
                self.folds_untangled,
                if self.carried > 0 {
                    " with the flow's correction carried"
                } else {
                    " kept"
                },
                self.geometric_fallback,
                self.flags.iter().map(|f| format!("; {f}")).collect::<String>()
            ),
            "skipped" => format!("{}: up to date, skipped (force to recompute)", self.name),
            _ => format!("{}: FAILED: {}", self.name, self.error.as_deref().unwrap_or("")),
        }
    }

    /// A failed scan's result with error `e` and every figure empty.
    pub fn failed(name: String, input: PathBuf, e: String) -> Self {
        ScanResult {
            name,
            input,
            status: "failed".into(),
            error: Some(e),
            seconds: 0.0,
            flow_seconds: 0.0,
            before: AlignmentFigures::default(),
            after: AlignmentFigures::default(),
            folds: 0,
            fold_faces: Vec::new(),
            folds_in_charts: 0,
            outside: 0,
            outside_continued: 0,
            no_uv: 0,
            seam_disagreement_mean: 0.0,
            seam_disagreement_max: 0.0,
            usable_scan_triangles: 0.0,
            output: None,
            max_flow: 0.0,
            confidence: None,
            landmarks: None,
            confidence_seconds: 0.0,
            smoothed_output: None,
            smoothing_change_mean: 0.0,
            smoothing_change_max: 0.0,
            prealign: None,
            matches: 0,
            uv_space: String::new(),
            layout: None,
            rigid: None,
            fit: None,
            geometry_seconds: 0.0,
            geometric_fallback: 0,
            carried: 0,
            flow_outliers: 0,
            folds_untangled: 0,
            flags: Vec::new(),
            positions: None,
            vertex_confidence: None,
        }
    }
}

/// The output stem of a scan path.
pub fn stem_of(p: &Path) -> String {
    p.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "scan".into())
}

fn mtime(p: &Path) -> Option<std::time::SystemTime> {
    std::fs::metadata(p).and_then(|m| m.modified()).ok()
}

/// The scans a shard processes, in order.
pub fn select_shard(scans: &[PathBuf], shard: Option<(usize, usize)>) -> Vec<PathBuf> {
    match shard {
        None => scans.to_vec(),
        Some((i, n)) => scans.iter().skip(i).step_by(n.max(1)).cloned().collect(),
    }
}

/// Registers `scans` (in the order given) to the prepared reference. Per-scan failures are
/// recorded in the results and the others go on; `on_done` is called after each scan.
pub fn register_sequence(
    reg: &Registration,
    scans: &[PathBuf],
    opts: &SequenceOptions,
    on_done: &mut dyn FnMut(&ScanResult),
) -> Result<Vec<ScanResult>> {
    register_sequence_until(reg, scans, opts, on_done, &mut || false)
}

/// [`register_sequence`] that asks `stop` before each scan and before the temporal
/// post-pass: once it answers true, no further scan is started and the results of the
/// scans finished so far are returned (their outputs are complete; the caller knows that
/// it asked to stop). The Python bindings stop on Ctrl-C this way.
pub fn register_sequence_until(
    reg: &Registration,
    scans: &[PathBuf],
    opts: &SequenceOptions,
    on_done: &mut dyn FnMut(&ScanResult),
    stop: &mut dyn FnMut() -> bool,
) -> Result<Vec<ScanResult>> {
    if let Some((i, n)) = opts.shard {
        if n == 0 || i >= n {
            return Err(Error::invalid(format!("--shard {i}/{n}: need 0 ≤ I < N")));
        }
        if opts.mode != Mode::Direct {
            return Err(Error::invalid(
                "--shard needs --mode direct: tracked and chain modes depend on the previous scan",
            ));
        }
    }
    if !opts.out_dir.is_dir() {
        std::fs::create_dir_all(&opts.out_dir).map_err(|e| Error::io(&opts.out_dir, e))?;
    }
    let pics = opts.out_dir.join("report");
    std::fs::create_dir_all(&pics).map_err(|e| Error::io(&pics, e))?;
    // a run killed part-way leaves temporary files (never half an output): clear them
    for dir in [&opts.out_dir, &pics] {
        crate::fsutil::remove_stale_temps(dir)?;
    }
    let mut seen = std::collections::HashSet::new();
    for s in scans {
        if !seen.insert(stem_of(s)) {
            return Err(Error::invalid(format!(
                "two scans share the output name {}: rename one ({})",
                stem_of(s),
                s.display()
            )));
        }
    }
    let scans = select_shard(scans, opts.shard);
    // the reference's landmarks: a bad file stops the run before any scan
    let ref_landmarks = match &opts.landmarks {
        Some(li) => {
            Some(super::landmarks::LandmarkSet::read(&li.reference)?.place(&reg.reference)?)
        }
        None => None,
    };
    save_picture(
        &reg.prepared().map,
        &pics.join("reference.png"),
        opts.picture_size,
    )?;
    let mut results = Vec::with_capacity(scans.len());
    let mut track = Track::default();
    let one = |path: &PathBuf, track: &mut Track| -> ScanResult {
        let name = stem_of(path);
        let t0 = Instant::now();
        let r = register_scan(reg, path, &name, opts, ref_landmarks.as_deref(), track);
        let mut res = match r {
            Ok(r) => r,
            Err(e) => {
                // a failed scan breaks the chain: the next one starts from the reference
                *track = Track::default();
                ScanResult::failed(name, path.clone(), format!("{e}"))
            }
        };
        res.seconds = t0.elapsed().as_secs_f64();
        res
    };
    let concurrent = concurrent_scans(reg, opts.mode);
    let mut next = 0;
    while next < scans.len() {
        if stop() {
            return Ok(results);
        }
        let left = scans.len() - next;
        // a lone last scan joins the batch before it (it would run alone, its serial
        // stages overlapping nothing)
        let k = if left == concurrent + 1 && concurrent > 1 && left <= scans_in_memory(reg) {
            left
        } else {
            concurrent.min(left)
        };
        let batch = &scans[next..next + k];
        let done: Vec<ScanResult> = if k == 1 {
            vec![one(&batch[0], &mut track)]
        } else {
            // direct mode: the scans are independent; each one's serial stages (the
            // non-rigid fit's factorisations, untangling, PNG encoding) overlap the other's
            // parallel loops on the same pool
            batch
                .par_iter()
                .map(|p| one(p, &mut Track::default()))
                .collect()
        };
        for res in done {
            on_done(&res);
            results.push(res);
        }
        next += k;
    }
    if let Some(tp) = opts.temporal.as_ref().filter(|_| !stop()) {
        smooth_outputs(reg, &mut results, &opts.out_dir, tp)?;
    }
    Ok(results)
}

/// Scans registered at once in direct mode: as many as the pool has threads, at most
/// [`MAX_CONCURRENT_SCANS`], and no more than fit [`CONCURRENT_SCANS_BUDGET`] bytes at
/// [`BYTES_PER_MAP_TEXEL`] per texel of the registration map and
/// [`BYTES_PER_TEXTURE_TEXEL`] per texel of the reference's texture (the scans' are
/// taken as large): two at a time up to about 2048² textures, one at 4096²; a lone last
/// scan joins the batch before it where memory allows. Tracked and chain modes take one
/// scan after another.
pub fn concurrent_scans(reg: &Registration, mode: Mode) -> usize {
    if mode != Mode::Direct {
        return 1;
    }
    rayon::current_num_threads()
        .min(MAX_CONCURRENT_SCANS)
        .min(scans_in_memory(reg))
        .max(1)
}

/// How many scans of `reg`'s map and texture sizes fit [`CONCURRENT_SCANS_BUDGET`]
/// together.
fn scans_in_memory(reg: &Registration) -> usize {
    let p = reg.prepared();
    let texture = reg
        .reference
        .texture()
        .map_or(0.0, |t| (t.width * t.height) as f64);
    let per_scan =
        (p.width * p.height) as f64 * BYTES_PER_MAP_TEXEL + texture * BYTES_PER_TEXTURE_TEXEL;
    (CONCURRENT_SCANS_BUDGET / per_scan.max(1.0)).floor() as usize
}

/// At most this many scans in flight at once ([`concurrent_scans`]).
pub const MAX_CONCURRENT_SCANS: usize = 4;
/// Memory that the scans in flight may take together, in bytes.
pub const CONCURRENT_SCANS_BUDGET: f64 = 2.0e9;
/// Peak memory of one scan's registration per texel of its registration map, and per
/// texel of its texture, in bytes (fitted to the peaks of one scan: 236 MB with 1024²
/// textures and 1.40 GB with 4096² ones, both with a 1024×640 map; 0.83 GB and 3.0 GB
/// measured with 2048- and 4096-wide maps, below the 0.94 and 3.8 GB this gives).
pub const BYTES_PER_MAP_TEXEL: f64 = 250.0;
/// See [`BYTES_PER_MAP_TEXEL`].
pub const BYTES_PER_TEXTURE_TEXEL: f64 = 75.0;

/// What tracked and chain modes carry from one scan to the next.
#[derive(Default)]
struct Track {
    /// The flow to the previous scan (paper path).
    flow: Option<Flow>,
    /// The previous scan's own map (chain mode).
    scan: Option<PreparedScan>,
    /// The previous scan's registration and pose (tracked mode in the registration space).
    positions: Option<Vec<[f32; 3]>>,
    pose: Option<crate::geom::Similarity>,
}

/// The output files of one scan.
struct Outputs {
    obj: PathBuf,
    flo: PathBuf,
    confidence: PathBuf,
    all: Vec<PathBuf>,
}

impl Outputs {
    fn new(opts: &SequenceOptions, name: &str, confidence: bool) -> Self {
        let mut all: Vec<PathBuf> = ["obj", "mtl", "png", "flo"]
            .iter()
            .map(|e| opts.out_dir.join(format!("{name}.{e}")))
            .collect();
        let confidence_path = opts.out_dir.join(format!("{name}.confidence.npy"));
        if confidence {
            all.push(confidence_path.clone());
        }
        Outputs {
            obj: opts.out_dir.join(format!("{name}.obj")),
            flo: opts.out_dir.join(format!("{name}.flo")),
            confidence: confidence_path,
            all,
        }
    }

    /// Outputs are written pictures first and the .flo last, each atomically, so a
    /// complete .flo newer than the inputs means the scan's outputs are complete.
    fn up_to_date(&self, inputs: &[&Path]) -> bool {
        let newest = inputs.iter().filter_map(|p| mtime(p)).max();
        newest.is_some_and(|i| self.all.iter().all(|o| mtime(o).is_some_and(|m| m >= i)))
    }
}

/// Which path registered a scan.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum UvPath {
    /// The flow between the scan's own UV map and the reference's, over the fit.
    Scan,
    /// The flow in the registration space.
    Registration,
    /// The geometric fit alone.
    Geometry,
}

impl UvPath {
    fn name(self) -> &'static str {
        match self {
            UvPath::Scan => "scan",
            UvPath::Registration => "registration",
            UvPath::Geometry => "geometry",
        }
    }
}

/// Grey standard deviation (texture values in [0, 1]) below which a scan's texture says
/// nothing for the flow: blank, or all one colour (8-bit quantisation alone is 0.001).
pub const BLANK_TEXTURE_STD: f64 = 0.004;

/// Standard deviation of a scan's grey texture over the texels its UV triangles cover.
fn texture_std(scan: &Scan) -> Result<f64> {
    let Some(tex) = scan.texture() else {
        return Ok(0.0);
    };
    let grey = tex.to_grey();
    let (w, h) = (grey.width.min(512), grey.height.min(512));
    let small = if (w, h) == (grey.width, grey.height) {
        grey
    } else {
        super::uv_map(&grey, w, h)
    };
    let cover = crate::uv::rasterise(scan.uvs(), scan.uv_tris(), w, h)?;
    let (mut s, mut s2, mut n) = (0.0f64, 0.0f64, 0usize);
    for (v, hit) in small.data.iter().zip(&cover.hits) {
        if hit.tri != u32::MAX {
            s += *v as f64;
            s2 += (*v as f64).powi(2);
            n += 1;
        }
    }
    if n < 2 {
        return Ok(0.0);
    }
    let m = s / n as f64;
    Ok((s2 / n as f64 - m * m).max(0.0).sqrt())
}

/// Least confidence at which the flow's point stands on the scan's-own-UV path; below, the
/// geometric fit does. Measured with the fit of December 2026: 0.5 (and 2 % for
/// [`SCAN_PATH_MAX_FROM_FIT`]) gave 0.287 / 0.700 mm visible and 0.450 on the face of the
/// shipped sample, 0.996 / 9.07 mm visible on the hard sample (the fit, which misses the
/// extreme jaw, stood where the flow was right); 0.05 and 5 % give 0.219 / 0.642 and
/// 0.204 on the face, and 0.436 / 1.044 on the hard sample (all vertices: 1.79 -> 2.92 mm
/// on the shipped sample, where hidden vertices keep the flow's point).
pub const SCAN_PATH_MIN_CONFIDENCE: f32 = 0.05;

/// Farthest the scan's-own-UV path's point may be from the geometric fit, as a fraction of
/// the reference's diagonal, before the fit stands (a flow that left the surface, a wrong
/// chart); see [`SCAN_PATH_MIN_CONFIDENCE`] and [`SPACE_MAX_FROM_FIT`].
pub const SCAN_PATH_MAX_FROM_FIT: f64 = 0.05;

/// Least confidence at which the flow's point stands in a made (cylindrical) registration
/// space, where every scan is unwrapped as the reference is
/// ([`super::proxy::PreparedSpace::register_unwrapped`]). Low on purpose: measured on the
/// sample and its atlas variant (`tools/diag_register.rs`), the flow's point
/// beats the geometric fit on the face at every confidence (0.27 mm against 2.6 mm where
/// the confidence is below 0.1: the fit cannot see skin slide), and what the fit does
/// better (the neck, the scalp) it does by 0.03 mm; below this the flow has no support.
pub const SPACE_MIN_CONFIDENCE: f32 = 0.05;

/// Farthest the flow's point in a made space may be from the geometric fit, as a fraction
/// of the reference's diagonal, before the fit stands: 5 % is 26 mm on the sample's head
/// and shoulders (529 mm). The fit is what misses an expression's largest motions (an
/// extreme jaw open: the chin 25 mm down, which closest points see as sliding), so the
/// bound is a guard against a flow that left the surface, not a leash to the fit: on the
/// hard sample 2.5 % gave 0.589 / 1.056 mm (visible mean / p95), 5 % 0.316 / 0.645, and on
/// the shipped and atlas samples the two are equal.
pub const SPACE_MAX_FROM_FIT: f64 = 0.05;

/// Registers one scan (see the module docs of [`super`] for the stages).
fn register_scan(
    reg: &Registration,
    path: &Path,
    name: &str,
    opts: &SequenceOptions,
    ref_landmarks: Option<&[super::landmarks::Placed]>,
    track: &mut Track,
) -> Result<ScanResult> {
    let prepared = reg.prepared();
    let cfg = &reg.config;
    let out = Outputs::new(opts, name, cfg.confidence.is_some());
    crate::fsutil::ensure_not_input(&out.obj, &[path, reg.path.as_path()])?;
    let up_to_date = !opts.force && out.up_to_date(&[path, reg.path.as_path()]);
    if up_to_date && opts.mode == Mode::Direct {
        let mut res = ScanResult::failed(name.to_string(), path.to_path_buf(), String::new());
        res.status = "skipped".into();
        res.error = None;
        res.output = Some(out.obj);
        return Ok(res);
    }
    // load
    let mut scan =
        super::load_textured_with_limits(path, cfg.max_texture_pixels, cfg.max_vertices)?;
    // this scan's landmarks, paired with the reference's (a missing or bad file fails the
    // scan)
    let ScanLandmarks {
        figures: mut lm_fig,
        placed: scan_landmarks,
        pairs: lm_pairs,
        pairs3d,
    } = scan_landmarks(&scan, path, opts, ref_landmarks)?;
    // align and fit
    let tg = Instant::now();
    let source = super::bake::BakeSource::new(&scan, reg.space.density)
        .map_err(|e| Error::format(path, e.to_string()))?;
    let Fitted {
        geo,
        normals: fit_normals,
        on_scan: fit_on_scan,
    } = geometry_stage(reg, &source, path, &pairs3d, opts, track)?;
    let geometry_seconds = tg.elapsed().as_secs_f64();
    // which path
    let mut flags = Vec::new();
    let std = texture_std(&scan)?;
    let blank = std < BLANK_TEXTURE_STD;
    if blank {
        flags.push(format!(
            "blank texture (grey standard deviation {std:.4}): registered by geometry alone"
        ));
    }
    let layout = if reg.own_layout() && cfg.uv_space == super::UvSpace::Auto {
        Some(compare_layouts(reg, &geo.fit, &fit_normals, &source))
    } else {
        None
    };
    let uv_path = if cfg.geometry_only || blank {
        UvPath::Geometry
    } else if opts.mode == Mode::Chain && reg.own_layout() {
        UvPath::Scan
    } else {
        match cfg.uv_space {
            super::UvSpace::Scan if reg.own_layout() => UvPath::Scan,
            super::UvSpace::Scan => {
                return Err(Error::invalid(
                    "--uv-space scan needs a reference whose own layout is one chart covering the face (the registration space is a made unwrap): use --uv-space registration",
                ))
            }
            super::UvSpace::Registration => UvPath::Registration,
            super::UvSpace::Auto => match &layout {
                Some(l) if l.alike => UvPath::Scan,
                _ => UvPath::Registration,
            },
        }
    };
    // the flow and the registered vertices
    let tf = Instant::now();
    let extra = flow_landmarks(reg, uv_path, &lm_pairs, &pairs3d, &geo);
    let stage = match uv_path {
        UvPath::Scan => flow_scan_layout(
            reg,
            &scan,
            path,
            &fit_on_scan,
            &extra,
            opts,
            track,
            &out,
            up_to_date,
        )?,
        UvPath::Registration | UvPath::Geometry => {
            flow_space(reg, &source, &geo, &fit_on_scan, &extra, uv_path)?
        }
    };
    let FlowStage {
        positions,
        conf,
        flow,
        run,
        folds,
        target,
        before,
        after,
        registered,
        fallback,
        carried,
    } = stage;
    let flow_seconds = tf.elapsed().as_secs_f64();
    if let (Some(fig), Some(rl)) = (lm_fig.as_mut(), ref_landmarks) {
        if let Some((m, x)) =
            super::landmarks::landmark_error(&reg.reference, &positions, rl, &scan_landmarks)
        {
            fig.error_mean = Some(m);
            fig.error_max = Some(x);
        }
    }
    // the output texture: the scan's colours in the reference's own layout
    let texture = if reg.own_layout() && uv_path != UvPath::Geometry {
        after.warped.clone()
    } else {
        let tex = reg.texture_size;
        let (tw, th) = tex.unwrap_or((prepared.width, prepared.height));
        let (tw, th) = match cfg.resolution {
            Some(r) => (
                r,
                ((r as f64 * th as f64 / tw as f64).round() as usize).max(16),
            ),
            None => (tw, th),
        };
        let mesh = reg.registered_mesh(positions.clone(), None)?;
        // the flow's source is prefiltered for the space; where the space is narrower
        // than asked (SPACE_MAX_WIDTH), the output gets the scan's texture prefiltered
        // for the width asked for (in place of the flow's, which is done with)
        if reg.space.output_density > reg.space.density {
            drop(source);
            // the scan's texture is needed no more but for this bake: prefiltered in
            // its place
            let tex = scan
                .take_texture()
                .ok_or_else(|| Error::format(path, "the scan has no texture to bake"))?;
            let wider = super::bake::BakeSource::with_texture(&scan, tex, reg.space.output_density)
                .map_err(|e| Error::format(path, e.to_string()))?;
            super::bake::bake(&mesh, &wider, tw, th, &reg.space.bake)?.map
        } else {
            super::bake::bake(&mesh, &source, tw, th, &reg.space.bake)?.map
        }
    };
    let out_scan = reg.registered_mesh(positions.clone(), Some(texture))?;
    let conf_summary = conf
        .as_ref()
        .map(|c| c.summary(&registered_status(reg, &registered, uv_path)));
    let confidence_seconds = 0.0;
    let pics = opts.out_dir.join("report");
    if let Some(c) = &conf {
        let pic = confidence_picture(
            &reg.reference,
            &c.confidence,
            reg.prepared().width,
            reg.prepared().height,
            opts.picture_size,
        )?;
        crate::image::save_png(&pic, &pics.join(format!("{name}_confidence.png")))?;
    }
    write_pictures(
        prepared,
        &target,
        &flow,
        &before.warped,
        &after.warped,
        &registered.folds,
        &pics,
        name,
        opts.picture_size,
    )?;
    crate::mesh::write_obj(&out_scan, &out.obj)?;
    if let Some(c) = &conf {
        let arr = crate::model::npz::NpyArray::new(
            &[c.confidence.len()],
            crate::model::npz::NpyData::F32(c.confidence.clone()),
        )?;
        crate::model::npz::write_npy(&out.confidence, &arr)?;
    }
    flow.write_flo(&out.flo)?;
    let res = ScanResult {
        name: name.to_string(),
        input: path.to_path_buf(),
        status: "ok".into(),
        error: None,
        seconds: 0.0,
        flow_seconds,
        before: AlignmentFigures {
            data_residual: before.data_residual,
            mi: before.mi,
            ncc: before.ncc,
        },
        after: AlignmentFigures {
            data_residual: after.data_residual,
            mi: after.mi,
            ncc: after.ncc,
        },
        folds: folds.len(),
        fold_faces: folds,
        folds_in_charts: registered.folds_in_charts,
        outside: registered.outside,
        outside_continued: registered.continued,
        no_uv: registered.no_uv,
        seam_disagreement_mean: registered.seam_disagreement_mean,
        seam_disagreement_max: registered.seam_disagreement_max,
        usable_scan_triangles: target.usable_fraction(),
        output: Some(out.obj),
        max_flow: flow.max_magnitude(),
        confidence: conf_summary,
        landmarks: lm_fig,
        confidence_seconds,
        smoothed_output: None,
        smoothing_change_mean: 0.0,
        smoothing_change_max: 0.0,
        prealign: run.prealign,
        matches: run.matches,
        uv_space: uv_path.name().to_string(),
        layout,
        rigid: Some(geo.rigid.clone()),
        fit: Some(geo.fit_figures.clone()),
        geometry_seconds,
        geometric_fallback: fallback,
        carried: carried.moved,
        flow_outliers: carried.outliers.len(),
        folds_untangled: registered.folds_untangled,
        flags,
        positions: Some(positions.clone()),
        vertex_confidence: conf.map(|c| c.confidence),
    };
    track.flow = Some(flow);
    track.scan = Some(target);
    track.positions = Some(positions);
    track.pose = Some(geo.pose);
    Ok(res)
}

/// The status per reference vertex of a registration (for the confidence summary):
/// the space's statuses scattered to the reference's vertices, those outside the space
/// counted as without UV.
fn registered_status(
    reg: &Registration,
    r: &super::Registered,
    uv_path: UvPath,
) -> Vec<super::VertexStatus> {
    if uv_path == UvPath::Scan || reg.own_layout() {
        return r.status.clone();
    }
    let mut s = vec![super::VertexStatus::NoUv; reg.reference.positions().len()];
    for (i, &v) in reg.space.space.vertex_of.iter().enumerate() {
        s[v as usize] = r.status[i];
    }
    s
}

/// The layouts of the reference and a scan compared through the fit: for each reference
/// vertex with a counterpart on the scan, its own UV and the scan's UV there.
fn compare_layouts(
    reg: &Registration,
    fit: &[[f32; 3]],
    normals: &[[f32; 3]],
    source: &super::bake::BakeSource,
) -> super::space::LayoutSimilarity {
    let r = &reg.reference;
    let mut first = vec![u32::MAX; fit.len()];
    for (t, ut) in r.tris().iter().zip(r.uv_tris()) {
        for k in 0..3 {
            if first[t[k] as usize] == u32::MAX {
                first[t[k] as usize] = ut[k];
            }
        }
    }
    let step = (fit.len() / 4000).max(1);
    let pairs: Vec<([f64; 2], [f64; 2])> = (0..fit.len())
        .step_by(step)
        .filter(|&v| first[v] != u32::MAX)
        .filter_map(|v| {
            let q = source.uv_at(
                fit[v].map(f64::from),
                normals[v].map(f64::from),
                &reg.space.bake,
            )?;
            let u = r.uvs()[first[v] as usize];
            Some(([u[0] as f64, u[1] as f64], q))
        })
        .collect();
    super::space::layout_similarity(&pairs)
}

/// The landmark pairs as flow constraints in the map of the path: between the UV maps
/// (the scan's own layout), or in the registration space (the reference's landmark at its
/// UV there, the scan's at the space UV of its nearest point on the fit).
fn flow_landmarks(
    reg: &Registration,
    uv_path: UvPath,
    pairs: &super::landmarks::Pairs,
    pairs3d: &[super::geometry::LandmarkPair],
    geo: &super::geometry::Geometry,
) -> Vec<crate::flow::Match> {
    let prepared = reg.prepared();
    let (w, h) = (prepared.width, prepared.height);
    let weight = reg.config.landmark_weight;
    let texels = match uv_path {
        UvPath::Geometry => Vec::new(),
        UvPath::Scan => pairs.texel_pairs(w, h),
        UvPath::Registration if reg.space.space.frame.is_some() => {
            reg.space.landmark_matches_unwrapped(pairs3d, &geo.pose)
        }
        UvPath::Registration => reg.space.landmark_matches(pairs3d, &geo.fit),
    };
    texels
        .into_iter()
        .map(|(from, to, wt)| crate::flow::Match {
            from,
            to,
            weight: wt * weight,
        })
        .collect()
}

/// The temporal post-pass over the scans that were registered (or skipped as up to date:
/// their positions and confidence are read back from their outputs), in order; failed
/// scans are left out of the sequence.
fn smooth_outputs(
    reg: &Registration,
    results: &mut [ScanResult],
    out_dir: &Path,
    params: &super::temporal::TemporalParams,
) -> Result<()> {
    let mut idx = Vec::new();
    let mut frames = Vec::new();
    let mut conf = Vec::new();
    let nv = reg.reference.positions().len();
    for (k, r) in results.iter().enumerate() {
        if r.status == "failed" {
            continue;
        }
        let name = &r.name;
        let pos = match &r.positions {
            Some(p) => p.clone(),
            None => crate::mesh::load_scan(
                &out_dir.join(format!("{name}.obj")),
                &crate::mesh::LoadOptions::geometry_only(),
            )?
            .positions()
            .to_vec(),
        };
        let c = match &r.vertex_confidence {
            Some(c) => c.clone(),
            None => {
                let p = out_dir.join(format!("{name}.confidence.npy"));
                if p.is_file() {
                    crate::model::npz::read_npy(&p)?
                        .to_f32()
                        .filter(|c| c.len() == nv)
                        .ok_or_else(|| Error::format(&p, "not one f32 per reference vertex"))?
                } else {
                    vec![1.0; nv]
                }
            }
        };
        if pos.len() != nv {
            return Err(Error::invalid(format!(
                "{name}: {} vertices, the reference has {nv}",
                pos.len()
            )));
        }
        idx.push(k);
        frames.push(pos);
        conf.push(c);
    }
    let smoothed = super::temporal::smooth_sequence(&frames, Some(&conf), params)?;
    let dir = out_dir.join("smoothed");
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    crate::fsutil::remove_stale_temps(&dir)?;
    for ((k, raw), sm) in idx.into_iter().zip(&frames).zip(smoothed) {
        let r = &mut results[k];
        let d: Vec<f64> = raw
            .iter()
            .zip(&sm)
            .map(|(a, b)| super::dist(a, b) as f64)
            .collect();
        r.smoothing_change_mean = d.iter().sum::<f64>() / d.len().max(1) as f64;
        r.smoothing_change_max = d.iter().cloned().fold(0.0, f64::max);
        // the texture is not written: the smoothed mesh names the registered scan's
        let scan = reg.registered_mesh(sm, None)?;
        let path = dir.join(format!("{}.obj", r.name));
        crate::mesh::write_obj_with_texture_ref(&scan, &path, &format!("../{}.png", r.name))?;
        r.smoothed_output = Some(path);
    }
    Ok(())
}

/// The flow from the previous scan's UV map to this scan's (chain mode), with the previous
/// scan's own layout as the Laplacian mesh, pre-aligned as configured.
fn chain_step(
    reference: &PreparedReference,
    prev: &PreparedScan,
    target: &PreparedScan,
) -> Result<(Flow, Option<super::Prealignment>)> {
    let (w, h) = (reference.width, reference.height);
    let mut cfg = reference.config.flow.clone();
    let good = super::usable(prev.scan.uv_tris(), &prev.good);
    cfg.mesh = crate::flow::MeshSpec::Mesh(crate::uv::texel_mesh(prev.scan.uvs(), &good, w, h)?);
    let lighting = reference.config.lighting;
    let (pm, tm) = (
        super::lit(&prev.map, &prev.mask, lighting)?,
        super::lit(&target.map, &target.mask, lighting)?,
    );
    let (pm, tm) = (
        pm.as_ref().unwrap_or(&prev.map),
        tm.as_ref().unwrap_or(&target.map),
    );
    let r = crate::flow::prepare_reference(pm, Some(&prev.mask), &cfg)?;
    let pre = super::prealign_maps(
        reference.config.prealign,
        lighting,
        pm,
        &prev.mask,
        tm,
        &target.mask,
    );
    let init = pre.as_ref().and_then(|p| p.0.as_ref());
    let flow = r.flow_to_masked(tm, Some(&target.mask), init, &mut |_, _| {})?;
    Ok((flow, pre.map(|p| p.1)))
}

/// The registration space's answer per reference vertex: its positions written into
/// `positions` (which holds the fit on the scan), and per vertex the confidence and whether
/// the flow is followed there (a seam vertex: by any of its copies).
pub fn scatter_space(
    reg: &Registration,
    sr: &super::proxy::SpaceRegistration,
    positions: &mut [[f32; 3]],
) -> (Vec<f32>, Vec<bool>) {
    let nv = positions.len();
    let mut conf = vec![0.0f32; nv];
    let mut followed = vec![false; nv];
    for (i, &v) in reg.space.space.vertex_of.iter().enumerate() {
        positions[v as usize] = sr.positions[i];
        conf[v as usize] = sr.confidence[i];
        followed[v as usize] |= sr.on_scan[i];
    }
    (conf, followed)
}

/// Where the fit stands, the flow's correction carried in from the followed vertices
/// around ([`super::carry`]), and the moved vertices put back on the scan's surface where
/// they have a counterpart there. `followed` loses the flow's outliers (their confidence
/// goes to 0 in `confidence`).
pub fn carry_onto_scan(
    reg: &Registration,
    source: &super::bake::BakeSource,
    fit_on_scan: &[[f32; 3]],
    positions: &mut [[f32; 3]],
    followed: &mut [bool],
    confidence: &mut [f32],
) -> Result<super::carry::Carried> {
    let length = super::carry::CARRY_LENGTH * reg.diagonal;
    let carried = super::carry::carry_correction(
        reg.reference.tris(),
        fit_on_scan,
        positions,
        followed,
        length,
    )?;
    for &v in &carried.outliers {
        if let Some(c) = confidence.get_mut(v) {
            *c = 0.0;
        }
    }
    let normals = super::proxy::vertex_normals(positions, reg.reference.tris());
    let stand: Vec<usize> = (0..positions.len()).filter(|&v| !followed[v]).collect();
    let mut pts: Vec<[f32; 3]> = stand.iter().map(|&v| positions[v]).collect();
    let nrm: Vec<[f32; 3]> = stand.iter().map(|&v| normals[v]).collect();
    super::proxy::onto_scan(source, &mut pts, &nrm, &reg.space.bake);
    for (k, &v) in stand.iter().enumerate() {
        positions[v] = pts[k];
    }
    Ok(carried)
}

/// What the flow stage gives, by whichever path: the registered positions (reference vertex
/// order), their confidence, the flow and how it ran, the folds left, the scan's map the
/// flow ran to, the alignment before and after, the resampling, how many vertices the fit
/// held and what the carried correction did.
struct FlowStage {
    positions: Vec<[f32; 3]>,
    conf: Option<super::confidence::VertexConfidence>,
    flow: Flow,
    run: super::FlowRun,
    folds: Vec<u32>,
    target: PreparedScan,
    before: super::Alignment,
    after: super::Alignment,
    registered: super::Registered,
    fallback: usize,
    carried: super::carry::Carried,
}

/// The paper's path: the flow between the scan's own UV map and the reference's (tracked
/// or chained as the mode says), with the fit on the scan where the flow is not confident,
/// left the scan's charts, or strayed from the fit.
#[allow(clippy::too_many_arguments)]
fn flow_scan_layout(
    reg: &Registration,
    scan: &Scan,
    path: &Path,
    fit_on_scan: &[[f32; 3]],
    extra: &[crate::flow::Match],
    opts: &SequenceOptions,
    track: &Track,
    out: &Outputs,
    up_to_date: bool,
) -> Result<FlowStage> {
    let prepared = reg.prepared();
    let nv = reg.reference.positions().len();
    let target = PreparedScan::new(scan.clone(), prepared.width, prepared.height)
        .map_err(|e| Error::invalid(format!("{}: {e}", path.display())))?;
    let (flow, run) = if up_to_date {
        (Flow::read_flo(&out.flo)?, super::FlowRun::default())
    } else {
        match (opts.mode, &track.flow, &track.scan) {
            (Mode::Tracked, Some(pf), _) => prepared.flow_to_with(&target, Some(pf), extra)?,
            (Mode::Chain, Some(pf), Some(ps)) => {
                let (step, pre) = chain_step(prepared, ps, &target)?;
                (
                    compose(pf, &step),
                    super::FlowRun {
                        prealign: pre,
                        ..Default::default()
                    },
                )
            }
            _ => prepared.flow_to_with(&target, None, extra)?,
        }
    };
    let r = prepared.resample(&target, &flow)?;
    let before = prepared.alignment(&target, &Flow::zeros(prepared.width, prepared.height));
    let after = prepared.alignment(&target, &flow);
    let conf = registration_confidence(prepared, &target, &r, &after.warped, true)?;
    // the geometric fit where the flow is not confident, left the scan's
    // charts, or strayed from the fit
    let far = SCAN_PATH_MAX_FROM_FIT * reg.diagonal;
    let mut positions = r.positions.clone();
    let mut fallback = 0usize;
    for v in 0..nv {
        let c = conf.as_ref().map_or(1.0, |c| c.confidence[v]);
        let off = super::dist(&positions[v], &fit_on_scan[v]) as f64;
        if r.status[v] != super::VertexStatus::Inside || c < SCAN_PATH_MIN_CONFIDENCE || off > far {
            positions[v] = fit_on_scan[v];
            fallback += 1;
        }
    }
    let folds = r.folds.clone();
    Ok(FlowStage {
        positions,
        conf,
        flow,
        run,
        folds,
        target,
        before,
        after,
        registered: r,
        fallback,
        carried: super::carry::Carried::default(),
    })
}

/// The registration space's path (or, for `UvPath::Geometry`, the fit alone in it): the
/// flow between the two unwraps, the fit where the flow cannot stand, the flow's correction
/// carried there.
fn flow_space(
    reg: &Registration,
    source: &super::bake::BakeSource,
    geo: &super::geometry::Geometry,
    fit_on_scan: &[[f32; 3]],
    extra: &[crate::flow::Match],
    uv_path: UvPath,
) -> Result<FlowStage> {
    let prepared = reg.prepared();
    let cfg = &reg.config;
    let nv = reg.reference.positions().len();
    let sp = &reg.space;
    let mut positions = fit_on_scan.to_vec();
    if uv_path == UvPath::Geometry {
        let (proxy, _) = sp.proxy(source, &geo.fit)?;
        let zero = Flow::zeros(sp.space.width, sp.space.height);
        let before = prepared.alignment(&proxy, &zero);
        let after = before.clone();
        let r = sp.follow(&sp.space.gather(&geo.fit), &zero);
        let conf = super::confidence::VertexConfidence {
            confidence: geo
                .matched
                .iter()
                .map(|m| f32::from(u8::from(*m)))
                .collect(),
            ..Default::default()
        };
        Ok(FlowStage {
            positions,
            conf: cfg.confidence.as_ref().map(|_| conf),
            flow: zero,
            run: super::FlowRun::default(),
            folds: Vec::new(),
            target: proxy,
            before,
            after,
            registered: r,
            fallback: nv,
            carried: super::carry::Carried::default(),
        })
    } else {
        let sr = if sp.space.frame.is_some() {
            sp.register_unwrapped(
                source,
                &geo.pose,
                fit_on_scan,
                extra,
                &reg.stretch,
                SPACE_MAX_FROM_FIT * reg.diagonal,
                SPACE_MIN_CONFIDENCE,
            )?
        } else {
            sp.register(source, &geo.fit, None, extra, &reg.stretch)?
        };
        // the scan baked onto the fit (the report's scan picture, the usable triangles),
        // made after the flow so that it does not add to the flow's peak memory
        let (proxy, _) = sp.proxy(source, &geo.fit)?;
        let (mut conf, mut followed) = scatter_space(reg, &sr, &mut positions);
        let carried = carry_onto_scan(
            reg,
            source,
            fit_on_scan,
            &mut positions,
            &mut followed,
            &mut conf,
        )?;
        let fallback = conf
            .iter()
            .filter(|c| **c < SCAN_PATH_MIN_CONFIDENCE)
            .count();
        let folds = sr
            .followed
            .folds
            .iter()
            .map(|&f| sp.space.tri_of[f as usize])
            .collect();
        // the confidence is reported only when asked for (it steered the
        // choice between the flow and the fit either way)
        let vc = cfg
            .confidence
            .as_ref()
            .map(|_| super::confidence::VertexConfidence {
                confidence: conf,
                ..Default::default()
            });
        Ok(FlowStage {
            positions,
            conf: vc,
            flow: sr.flow,
            run: sr.run,
            folds,
            target: proxy,
            before: sr.before,
            after: sr.after,
            registered: sr.followed,
            fallback,
            carried,
        })
    }
}

/// A scan's landmarks, paired with the reference's: the figures for report.json, the
/// scan's placed landmarks, the pairs and their 3D form for the geometric stages.
struct ScanLandmarks {
    figures: Option<LandmarkFigures>,
    placed: Vec<super::landmarks::Placed>,
    pairs: super::landmarks::Pairs,
    pairs3d: Vec<super::geometry::LandmarkPair>,
}

/// Reads and pairs the landmarks of the scan at `path` when the run has them (with
/// `--landmarks`, a missing or bad file fails the scan).
fn scan_landmarks(
    scan: &Scan,
    path: &Path,
    opts: &SequenceOptions,
    ref_landmarks: Option<&[super::landmarks::Placed]>,
) -> Result<ScanLandmarks> {
    let (figures, placed, pairs) = match (&opts.landmarks, ref_landmarks) {
        (Some(li), Some(rl)) => {
            let lp = super::landmarks::scan_landmark_path(path, li.scan_dir.as_deref());
            if !lp.exists() {
                return Err(Error::format(
                    &lp,
                    "no such landmark file: with --landmarks every scan needs one (an empty list, {\"landmarks\": []}, where a frame has none)",
                ));
            }
            let placed = super::landmarks::LandmarkSet::read(&lp)?.place(scan)?;
            let pairs = super::landmarks::pair(rl, &placed);
            let fig = LandmarkFigures {
                file: Some(lp),
                pairs: pairs.pairs.len(),
                unpaired: pairs.unpaired.clone(),
                ..Default::default()
            };
            (Some(fig), placed, pairs)
        }
        _ => (None, Vec::new(), super::landmarks::Pairs::default()),
    };
    let pairs3d = match ref_landmarks {
        Some(rl) => super::geometry::landmark_pairs(rl, &placed),
        None => Vec::new(),
    };
    Ok(ScanLandmarks {
        figures,
        placed,
        pairs,
        pairs3d,
    })
}

/// The geometric stages' product: the pose and the fit, the fit's vertex normals, and the
/// fit put on the scan.
struct Fitted {
    geo: super::geometry::Geometry,
    normals: Vec<[f32; 3]>,
    on_scan: Vec<[f32; 3]>,
}

/// The rigid alignment and the non-rigid fit (tracked: from the previous frame's shape),
/// refused when the scan does not match the reference; the fit's normals and the fit put
/// on the scan (where a vertex has a counterpart it lies on the scan's surface).
fn geometry_stage(
    reg: &Registration,
    source: &super::bake::BakeSource,
    path: &Path,
    pairs3d: &[super::geometry::LandmarkPair],
    opts: &SequenceOptions,
    track: &Track,
) -> Result<Fitted> {
    let start = match (opts.mode, &track.positions, &track.pose) {
        (Mode::Tracked, Some(p), Some(_)) => Some(p.as_slice()),
        _ => None,
    };
    let mut geo = super::geometry::register_geometry(
        &reg.reference,
        &source.surface,
        pairs3d,
        None,
        &reg.config.geometry,
    )
    .map_err(|e| Error::format(path, e.to_string()))?;
    if let (Some(prev), Some(prev_pose)) = (start, &track.pose) {
        // tracked: the fit starts from the previous frame's shape, carried into this
        // frame's pose
        let carry = geo.pose.compose(&prev_pose.inverse());
        let moved: Vec<[f32; 3]> = prev.iter().map(|p| carry.apply(*p)).collect();
        let (fit, matched, figures) = super::geometry::fit(
            &reg.reference,
            &geo.pose,
            Some(&moved),
            &source.surface,
            pairs3d,
            &[],
            &reg.config.geometry,
        )?;
        geo.fit = fit;
        geo.matched = matched;
        geo.fit_figures = figures;
    }
    if let Some(why) = geo.failure(reg.diagonal) {
        return Err(Error::format(path, why));
    }
    // the fit on the scan: where a vertex has a counterpart it lies on the scan's surface
    let fit_normals = super::proxy::vertex_normals(&geo.fit, reg.reference.tris());
    let mut fit_on_scan = geo.fit.clone();
    super::proxy::onto_scan(source, &mut fit_on_scan, &fit_normals, &reg.space.bake);
    Ok(Fitted {
        geo,
        normals: fit_normals,
        on_scan: fit_on_scan,
    })
}
