//! A scan sequence through registration: modes, outputs, skipping of finished scans,
//! sharding and per-scan failure handling.

use super::confidence::{backward_flow, confidence_picture, vertex_confidence, ConfidenceSummary};
use super::{compose, Mode, PreparedReference, PreparedScan};
use crate::error::{Error, Result};
use crate::flow::field::Flow;
use crate::image::Image;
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
    #[serde(skip)]
    pub positions: Option<Vec<[f32; 3]>>,
    /// Per-vertex confidence in [0, 1] (reference vertex order).
    #[serde(skip)]
    pub vertex_confidence: Option<Vec<f32>>,
}

impl ScanResult {
    fn failed(name: String, input: PathBuf, e: String) -> Self {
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
    reference: &PreparedReference,
    scans: &[PathBuf],
    opts: &SequenceOptions,
    on_done: &mut dyn FnMut(&ScanResult),
) -> Result<Vec<ScanResult>> {
    register_sequence_until(reference, scans, opts, on_done, &mut || false)
}

/// [`register_sequence`] that asks `stop` before each scan and before the temporal
/// post-pass: once it answers true, no further scan is started and the results of the
/// scans finished so far are returned (their outputs are complete; the caller knows that
/// it asked to stop). The Python bindings stop on Ctrl-C this way.
pub fn register_sequence_until(
    reference: &PreparedReference,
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
            Some(super::landmarks::LandmarkSet::read(&li.reference)?.place(&reference.scan)?)
        }
        None => None,
    };
    save_picture(
        &reference.map,
        &pics.join("reference.png"),
        opts.picture_size,
    )?;
    let mut results = Vec::with_capacity(scans.len());
    // previous scan's state for tracked and chain modes
    let mut prev_flow: Option<Flow> = None;
    let mut prev_scan: Option<PreparedScan> = None;
    for path in &scans {
        if stop() {
            return Ok(results);
        }
        let name = stem_of(path);
        let t0 = Instant::now();
        let r = (|| -> Result<ScanResult> {
            let obj = opts.out_dir.join(format!("{name}.obj"));
            let flo = opts.out_dir.join(format!("{name}.flo"));
            let conf_path = opts.out_dir.join(format!("{name}.confidence.npy"));
            let mut outputs: Vec<PathBuf> = ["obj", "mtl", "png", "flo"]
                .iter()
                .map(|e| opts.out_dir.join(format!("{name}.{e}")))
                .collect();
            if reference.config.confidence.is_some() {
                outputs.push(conf_path.clone());
            }
            crate::fsutil::ensure_not_input(&obj, &[path.as_path(), reference.path.as_path()])?;
            let newest_input = [mtime(path), mtime(&reference.path)]
                .into_iter()
                .flatten()
                .max();
            // Outputs are written pictures first and the .flo last, each atomically, so a
            // complete .flo newer than the inputs means the scan's outputs are complete.
            let up_to_date = !opts.force
                && newest_input
                    .is_some_and(|i| outputs.iter().all(|o| mtime(o).is_some_and(|m| m >= i)));
            if up_to_date && opts.mode == Mode::Direct {
                let mut res = ScanResult::failed(name.clone(), path.clone(), String::new());
                res.status = "skipped".into();
                res.error = None;
                res.output = Some(obj);
                return Ok(res);
            }
            let scan = super::load_textured_with_limits(
                path,
                reference.config.max_texture_pixels,
                reference.config.max_vertices,
            )?;
            let target = PreparedScan::new(scan, reference.width, reference.height)
                .map_err(|e| Error::invalid(format!("{}: {e}", path.display())))?;
            // this scan's landmarks, paired with the reference's (a missing or bad file
            // fails the scan)
            let (mut lm_fig, scan_landmarks, lm_pairs) = match (&opts.landmarks, &ref_landmarks) {
                (Some(li), Some(rl)) => {
                    let lp = super::landmarks::scan_landmark_path(path, li.scan_dir.as_deref());
                    if !lp.exists() {
                        return Err(Error::format(
                            &lp,
                            "no such landmark file: with --landmarks every scan needs one (an empty list, {\"landmarks\": []}, where a frame has none)",
                        ));
                    }
                    let placed = super::landmarks::LandmarkSet::read(&lp)?.place(&target.scan)?;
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
            let tf = Instant::now();
            // landmark pairs as flow constraints (chain steps, between consecutive scans,
            // take none)
            let extra: Vec<crate::flow::Match> = lm_pairs
                .texel_pairs(reference.width, reference.height)
                .into_iter()
                .map(|(from, to, weight)| crate::flow::Match {
                    from,
                    to,
                    weight: weight * reference.config.landmark_weight,
                })
                .collect();
            let (flow, run) = if up_to_date {
                (Flow::read_flo(&flo)?, super::FlowRun::default())
            } else {
                match (opts.mode, &prev_flow, &prev_scan) {
                    (Mode::Tracked, Some(pf), _) => {
                        reference.flow_to_with(&target, Some(pf), &extra)?
                    }
                    (Mode::Chain, Some(pf), Some(ps)) => {
                        let (step, pre) = chain_step(reference, ps, &target)?;
                        (
                            compose(pf, &step),
                            super::FlowRun {
                                prealign: pre,
                                ..Default::default()
                            },
                        )
                    }
                    _ => reference.flow_to_with(&target, None, &extra)?,
                }
            };
            let flow_seconds = tf.elapsed().as_secs_f64();
            let reg = reference.resample(&target, &flow)?;
            if let (Some(fig), Some(rl)) = (lm_fig.as_mut(), &ref_landmarks) {
                if let Some((m, x)) = super::landmarks::landmark_error(
                    &reference.scan,
                    &reg.positions,
                    rl,
                    &scan_landmarks,
                ) {
                    fig.error_mean = Some(m);
                    fig.error_max = Some(x);
                }
            }
            let before =
                reference.alignment(&target, &Flow::zeros(reference.width, reference.height));
            let after = reference.alignment(&target, &flow);
            let out_scan =
                reference.registered_scan(reg.positions.clone(), after.warped.clone(), path)?;
            let tc = Instant::now();
            let conf = match &reference.config.confidence {
                Some(cp) => {
                    let back = backward_flow(reference, &target, cp.backward_scale)?;
                    Some(vertex_confidence(
                        reference,
                        &reg,
                        &after.warped,
                        Some(&back),
                        cp,
                    ))
                }
                None => None,
            };
            let confidence_seconds = tc.elapsed().as_secs_f64();
            if let Some(c) = &conf {
                let pic = confidence_picture(reference, &c.confidence, opts.picture_size)?;
                crate::image::save_png(&pic, &pics.join(format!("{name}_confidence.png")))?;
            }
            write_pictures(
                reference,
                &target,
                &flow,
                &before.warped,
                &after.warped,
                &reg.folds,
                &pics,
                &name,
                opts.picture_size,
            )?;
            crate::mesh::write_obj(&out_scan, &obj)?;
            if let Some(c) = &conf {
                let arr = crate::model::npz::NpyArray::new(
                    &[c.confidence.len()],
                    crate::model::npz::NpyData::F32(c.confidence.clone()),
                )?;
                crate::model::npz::write_npy(&conf_path, &arr)?;
            }
            flow.write_flo(&flo)?;
            let res = ScanResult {
                name: name.clone(),
                input: path.clone(),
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
                folds: reg.folds.len(),
                fold_faces: reg.folds.clone(),
                folds_in_charts: reg.folds_in_charts,
                outside: reg.outside,
                outside_continued: reg.continued,
                no_uv: reg.no_uv,
                seam_disagreement_mean: reg.seam_disagreement_mean,
                seam_disagreement_max: reg.seam_disagreement_max,
                usable_scan_triangles: target.usable_fraction(),
                output: Some(obj),
                max_flow: flow.max_magnitude(),
                confidence: conf.as_ref().map(|c| c.summary(&reg.status)),
                landmarks: lm_fig,
                confidence_seconds,
                smoothed_output: None,
                smoothing_change_mean: 0.0,
                smoothing_change_max: 0.0,
                prealign: run.prealign,
                matches: run.matches,
                positions: Some(reg.positions),
                vertex_confidence: conf.map(|c| c.confidence),
            };
            prev_flow = Some(flow);
            prev_scan = Some(target);
            Ok(res)
        })();
        let mut res = match r {
            Ok(r) => r,
            Err(e) => {
                // a failed scan breaks the chain: the next one starts from the reference
                prev_flow = None;
                prev_scan = None;
                ScanResult::failed(name, path.clone(), format!("{e}"))
            }
        };
        res.seconds = t0.elapsed().as_secs_f64();
        on_done(&res);
        results.push(res);
    }
    if let Some(tp) = opts.temporal.as_ref().filter(|_| !stop()) {
        smooth_outputs(reference, &mut results, &opts.out_dir, tp)?;
    }
    Ok(results)
}

/// The temporal post-pass over the scans that were registered (or skipped as up to date:
/// their positions and confidence are read back from their outputs), in order; failed
/// scans are left out of the sequence.
fn smooth_outputs(
    reference: &PreparedReference,
    results: &mut [ScanResult],
    out_dir: &Path,
    params: &super::temporal::TemporalParams,
) -> Result<()> {
    let mut idx = Vec::new();
    let mut frames = Vec::new();
    let mut conf = Vec::new();
    let nv = reference.scan.positions().len();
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
        let scan = reference.registered_shape(sm, None, &r.input)?;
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

fn scaled(img: &Image, max_side: usize) -> Image {
    let s = max_side as f32 / img.width.max(img.height) as f32;
    if s >= 1.0 {
        return img.clone();
    }
    let (w, h) = (
        ((img.width as f32 * s).round() as usize).max(1),
        ((img.height as f32 * s).round() as usize).max(1),
    );
    super::uv_map(img, w, h)
}

/// Images side by side (top-aligned, 4-pixel white gaps), three channels.
fn strip(parts: &[Image]) -> Image {
    let gap = 4;
    let h = parts.iter().map(|p| p.height).max().unwrap_or(1);
    let w = parts.iter().map(|p| p.width).sum::<usize>() + gap * parts.len().saturating_sub(1);
    let mut out = Image::from_planes(w, h, 3, vec![1.0; w * h * 3]);
    let mut x0 = 0;
    for p in parts {
        for c in 0..3 {
            let pc = c.min(p.channels - 1);
            for y in 0..p.height {
                for x in 0..p.width {
                    out.data[(c * h + y) * w + x0 + x] = p.get(pc, x, y);
                }
            }
        }
        x0 += p.width + gap;
    }
    out
}

fn save_picture(img: &Image, path: &Path, max_side: usize) -> Result<()> {
    crate::image::save_png(&scaled(img, max_side), path)
}

#[allow(clippy::too_many_arguments)]
fn write_pictures(
    reference: &PreparedReference,
    target: &PreparedScan,
    flow: &Flow,
    before: &Image,
    after: &Image,
    folds: &[u32],
    dir: &Path,
    name: &str,
    max_side: usize,
) -> Result<()> {
    save_picture(&target.map, &dir.join(format!("{name}_scan.png")), max_side)?;
    save_picture(after, &dir.join(format!("{name}_warped.png")), max_side)?;
    let diff = |img: &Image| {
        let a = reference.map.to_grey();
        let b = img.to_grey();
        let d: Vec<f32> = a
            .data
            .iter()
            .zip(&b.data)
            .zip(&reference.mask)
            .map(|((x, y), m)| {
                if *m > 0.5 {
                    (0.5 + 4.0 * (y - x)).clamp(0.0, 1.0)
                } else {
                    0.0
                }
            })
            .collect();
        Image::from_planes(a.width, a.height, 1, d)
    };
    save_picture(
        &diff(before),
        &dir.join(format!("{name}_diff_before.png")),
        max_side,
    )?;
    save_picture(
        &diff(after),
        &dir.join(format!("{name}_diff_after.png")),
        max_side,
    )?;
    let fs = max_side.min(flow.width.max(flow.height));
    let small = {
        let s = fs as f32 / flow.width.max(flow.height) as f32;
        flow.resized(
            ((flow.width as f32 * s) as usize).max(1),
            ((flow.height as f32 * s) as usize).max(1),
        )
    };
    small.write_color_png(&dir.join(format!("{name}_flow.png")), None)?;
    // one strip for people: reference, scan, warped scan, difference before, after, flow
    let side = 256;
    let colour = |img: &Image| {
        let g = scaled(img, side);
        if g.channels == 3 {
            g
        } else {
            Image::from_planes(
                g.width,
                g.height,
                3,
                [g.data.clone(), g.data.clone(), g.data].concat(),
            )
        }
    };
    let flow_img = {
        let rgb = small.to_color(None);
        let n = small.width * small.height;
        let mut data = vec![0.0f32; 3 * n];
        for i in 0..n {
            for c in 0..3 {
                data[c * n + i] = rgb[3 * i + c] as f32 / 255.0;
            }
        }
        Image::from_planes(small.width, small.height, 3, data)
    };
    let parts = [
        colour(&reference.map),
        colour(&target.map),
        colour(after),
        colour(&diff(before)),
        colour(&diff(after)),
        colour(&flow_img),
    ];
    crate::image::save_png(&strip(&parts), &dir.join(format!("{name}_strip.png")))?;
    // folds drawn in red over the reference layout
    let r = &reference.scan;
    let mut report = crate::uv::analyse_flips(
        r.uvs(),
        r.uv_tris(),
        &crate::uv::FlipParams {
            resolution: 256,
            ..Default::default()
        },
    )?;
    report.flipped_faces = folds.to_vec();
    report.flipped = folds.len();
    report.overlapping_texels = 0;
    let pic = crate::uv::draw_uv_layout(
        r.uvs(),
        r.uv_tris(),
        &report,
        Some(&scaled(&reference.map, max_side)),
        max_side,
    )?;
    crate::image::save_png(&pic, &dir.join(format!("{name}_folds.png")))
}
