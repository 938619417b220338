//! Registration: every scan resampled into the reference topology through the flow between
//! their UV texture maps.
//!
//! For each scan: both textures are brought to one UV map size; the flow from the reference
//! UV map to the scan UV map is computed with the reference's own UV layout as the
//! Laplacian mesh and a data term only on texels inside both layouts' charts (and the user
//! mask). Then each reference vertex's UV point p follows the flow to p + w(p), which is
//! located among the scan's UV triangles; the scan's 3D positions interpolated there with
//! the barycentric coordinates give the registered vertex.
//!
//! Folded (flipped) and degenerate UV triangles are left out of the Laplacian mesh and of
//! point location: a folded part of a layout is not visible in its texture (a cylindrical
//! unwrap folds over pockets such as the mouth or the nostrils).

pub mod bake;
pub mod carry;
pub mod confidence;
pub mod geometry;
pub mod landmarks;
mod pictures;
pub mod proxy;
pub mod reference;
pub mod report;
pub mod report3d;
pub mod sequence;
pub mod space;
pub mod temporal;
pub mod truth;
pub mod untangle;
pub mod walk;

use crate::error::{Error, Result};
use crate::flow::field::Flow;
use crate::flow::metrics::{mutual_information, ncc};
use crate::flow::parametric::{Motion, Parametric, ParametricParams};
use crate::flow::{
    detect_features, match_detected, FeatureParams, Features, FlowConfig, Match, Method, Preset,
    Reference,
};
use crate::geom::Surface;
use crate::image::{fill_outside, gaussian_blur, resize, sample_bilinear, warp, Image, Lighting};
use crate::mesh::{load_scan, LoadOptions, Scan, ScanParts};
use crate::uv::{analyse_flips, rasterise, texel_from_uv, uv_from_texel, FlipParams, UvLocator};
use std::path::{Path, PathBuf};
pub use untangle::untangle;

/// How a sequence is registered.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Each scan on its own, from the reference.
    Direct,
    /// Scan t from the reference, with the flow initialised from scan t−1's flow.
    Tracked,
    /// Flows between consecutive scans concatenated back to the reference (drift
    /// accumulates; kept for comparison with the seed paper).
    Chain,
}

/// Constraint normalisation of the registration flow's data term (see
/// [`RegisterConfig::new`]).
pub const REGISTER_NORMALISE: f32 = 0.0;

/// The registration flow filters every warp with the plain median (see
/// [`RegisterConfig::new`]).
pub const REGISTER_PLAIN_FROM: usize = 0;

/// Smoothness weight of the registration flow (see [`RegisterConfig::new`]).
pub const REGISTER_ALPHA: f32 = 0.05;
/// Gradient-constancy weight of the registration flow.
pub const REGISTER_GAMMA: f32 = 20.0;
/// Mesh-term weight of the registration flow (`laplacian`).
pub const REGISTER_ZETA: f32 = 0.5;
/// Warps per pyramid level of the registration flow.
pub const REGISTER_WARPS: usize = 4;
/// SOR sweeps per fixed-point iteration of the registration flow.
pub const REGISTER_SOR_ITERS: usize = 10;
/// SOR relaxation factor of the registration flow (the value its weights were measured
/// with; the Middlebury defaults use 1.9).
pub const REGISTER_OMEGA: f32 = 1.8;

/// Default pre-alignment of the registration flow. Measured (visible-vertex mean / p95,
/// mm; docs/results.md, "Registration"): the same on the shipped sample (0.279 / 0.801 without,
/// 0.279 / 0.801 affine) and on a held-out sample (seed 11: 0.284 / 0.824 → 0.284 / 0.823),
/// the same on the sample with every scan's UV layout moved by 45 texels and 4° (0.319 /
/// 0.886 → 0.320 / 0.890), and 15.2 / 70.3 → 0.48 / 1.45 mm (469 → 4 folds) with 100
/// texels and 8°, which the dense flow alone does not capture. Homography gave the same
/// figures with more folds on the large motion (8 vs 4); about 0.2 s per 1024² scan.
pub const REGISTER_PREALIGN: Option<Motion> = Some(Motion::Affine);

/// Smallest correlation (NCC of the grey UV maps after the fit, on the fit's finest level)
/// at which a pre-alignment is used. Measured: the fits on the shipped sample, the seed-11
/// sample and the two moved-layout cases scored 0.61–0.89; fits dragged by a 0.6 → 1.3
/// lighting gain scored 0.13–0.23 (they were up to 300 texels off; the identity scored
/// 0.15–0.20 there). Only for maps without lighting normalisation: normalised maps keep
/// texture only and correlate less (0.12 for a good fit of scan_04 at 256² with
/// `local-norm`), so there only the comparison with the identity applies.
pub const PREALIGN_MIN_NCC: f64 = 0.5;

/// Weight of a landmark correspondence relative to an automatic feature match
/// ([`RegisterConfig::landmark_weight`]). A few dozen landmarks among a few thousand
/// automatic matches need the weight to matter: measured with the sample landmark files
/// (0.5 mm of noise), 1 → 10 → 50 took the hard sample's face-region error from
/// 0.401 / 1.770 to 0.392 / 1.778 to 0.383 / 1.558 mm (mean / p95) and the shipped sample's
/// folds from 3 to 3 to 1 at equal error (0.182 / 0.532 mm).
pub const REGISTER_LANDMARK_WEIGHT: f32 = 50.0;

/// Registration settings.
#[derive(Clone, Debug)]
pub struct RegisterConfig {
    /// UV map width (height follows the reference texture's aspect); `None` = the
    /// reference texture's size.
    pub resolution: Option<usize>,
    /// Flow method and parameters.
    pub flow: FlowConfig,
    /// Optional data mask in the reference UV layout (grey image, any size; texels ≤ 0.5
    /// carry no data term), e.g. eyes and mouth interior.
    pub mask: Option<Image>,
    /// Largest texture accepted, in pixels; also the largest UV map (`resolution`).
    pub max_texture_pixels: u64,
    /// Largest mesh accepted (vertices, texture coordinates, normals or triangles).
    pub max_vertices: u64,
    /// Remove folds from the flow-mapped reference layout before resampling ([`untangle`]).
    pub untangle: bool,
    /// Follow a vertex whose flow left the scan's charts on across the chart edge, where the
    /// surface goes on ([`PreparedScan::continue_across_edge`]); else it takes the nearest
    /// chart point.
    pub seam_continuation: bool,
    /// Per-vertex confidence ([`confidence`]); `None` skips it and its backward flow.
    pub confidence: Option<confidence::ConfidenceParams>,
    /// Global parametric pre-alignment of the UV maps ([`crate::flow::parametric`]), the
    /// dense flow's initial flow wherever it has none (direct mode, the first scan of
    /// tracked mode, chain steps); `None` = start from zero. Not used by `lk`, nor in a
    /// made registration space, whose maps the geometric fit aligns. Default affine
    /// ([`REGISTER_PREALIGN`]).
    pub prealign: Option<Motion>,
    /// Lighting normalisation of both UV maps for the flow (and the pre-alignment) only;
    /// output textures are resampled from the original maps.
    pub lighting: Lighting,
    /// Steer the flow with automatic sparse feature matches between the UV maps
    /// ([`crate::flow::match_features`], the match term of [`Reference::flow_with`]); variational
    /// methods only.
    pub matches: bool,
    /// Parameters of the automatic matches.
    pub features: FeatureParams,
    /// Weight of a landmark correspondence relative to an automatic match (times the
    /// landmark's own `weight`).
    pub landmark_weight: f32,
    /// Which UV space the flow runs in ([`UvSpace`]).
    pub uv_space: UvSpace,
    /// The registration space's layout (`None`: the reference's own where it is one chart
    /// that covers the face, else a cylindrical unwrap; see [`space`]).
    pub space_layout: Option<space::SpaceKind>,
    /// No flow: the geometric fit alone (`--method geometry`, the geometry-only baseline).
    pub geometry_only: bool,
    /// The rigid alignment and the non-rigid fit.
    pub geometry: geometry::GeometryConfig,
    /// The speed/accuracy preset this configuration was made with
    /// ([`RegisterConfig::preset`]; recorded in report.json).
    pub preset: Preset,
}

/// Where the flow runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum UvSpace {
    /// Per scan: between the scan's own UV map and the reference's where the two layouts
    /// are alike ([`space::layout_similarity`]) and the reference's own layout is the
    /// registration space, else in the registration space.
    #[default]
    Auto,
    /// Between the scan's own UV map and the reference's (the seed paper's path, for
    /// captures whose layouts are consistent), with the geometric fit where the flow is
    /// not confident or leaves the surface.
    Scan,
    /// In the registration space: the scan baked into it through the geometric fit.
    Registration,
}

impl UvSpace {
    pub fn name(self) -> &'static str {
        match self {
            UvSpace::Auto => "auto",
            UvSpace::Scan => "scan",
            UvSpace::Registration => "registration",
        }
    }
}

/// What steered one scan's flow besides the images.
#[derive(Clone, Debug, Default)]
pub struct FlowRun {
    /// Sparse matches used (automatic and extra, weight > 0).
    pub matches: usize,
    /// Of which automatic feature matches.
    pub automatic_matches: usize,
    /// The global pre-alignment, if one ran.
    pub prealign: Option<Prealignment>,
}

/// A pre-alignment as run for one scan: the fit (or why there is none) and its time.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Prealignment {
    /// The fitted motion (reference texel → scan texel); `None` if the fit failed.
    pub fit: Option<Parametric>,
    /// Why the fit failed or was not used (it correlated worse than the identity); the
    /// dense flow then started from zero.
    pub error: Option<String>,
    /// Wall-clock time of the fit.
    pub seconds: f64,
}

/// Fits `cfg.prealign` from map `a` (mask `ma`) to map `b` (mask `mb`): the initial flow
/// and the record; `None` when pre-alignment is off. A failed fit is recorded and gives no
/// initial flow.
pub(crate) fn prealign_maps(
    motion: Option<Motion>,
    lighting: Lighting,
    a: &Image,
    ma: &[f32],
    b: &Image,
    mb: &[f32],
) -> Option<(Option<Flow>, Prealignment)> {
    let motion = motion?;
    let t = std::time::Instant::now();
    let r =
        crate::flow::parametric::align(a, Some(ma), b, Some(mb), &ParametricParams::new(motion));
    let (flow, fit, error) = match r {
        // a fit that correlates worse than the identity, or poorly, is not used (nor hidden)
        Ok(p)
            if p.ncc < p.ncc_identity
                || (lighting == Lighting::None && p.ncc < PREALIGN_MIN_NCC) =>
        {
            let e = format!(
                "fit not used: NCC {:.4} (identity {:.4}; on maps without lighting normalisation at least {PREALIGN_MIN_NCC})",
                p.ncc, p.ncc_identity
            );
            (None, Some(p), Some(e))
        }
        Ok(p) => (Some(p.to_flow(a.width, a.height)), Some(p), None),
        Err(e) => (None, None, Some(e.to_string())),
    };
    Some((
        flow,
        Prealignment {
            fit,
            error,
            seconds: t.elapsed().as_secs_f64(),
        },
    ))
}

impl RegisterConfig {
    /// Defaults for `method`. The registration flow differs from the Middlebury defaults,
    /// for reasons that hold for UV texture maps of skin in general, with values measured
    /// on the shipped sample (docs/results.md, "Registration"):
    /// - no weighted median: a face has no motion boundaries between objects, and it costs a
    ///   third of the time at 1024²;
    /// - a stronger gradient-constancy weight (γ = 20): captures differ in lighting, and the
    ///   gradient term is blind to additive changes (face-region mean error 0.80 → 0.19 mm
    ///   from γ = 1 to 10; visible-vertex mean 0.310 → 0.284 mm from 10 to 20, and
    ///   0.322 → 0.293 mm on a second sample made with another seed, held out);
    /// - a stronger smoothness weight (α = 0.05): skin has far less texture than Middlebury
    ///   scenes (folds about 1,000 → 31 at γ = 1);
    /// - a stronger mesh term (ζ = 0.5): fewer folds (80 → 60 at γ = 10) at equal error;
    /// - 4 warps a level and 10 SOR sweeps (instead of 5 and 15): the same error within
    ///   0.01 mm, a fifth less time at 1024²;
    /// - the unnormalised data term (ζₙ = 0, β = 100): the weights above were measured with
    ///   it, and the normalised term that the Middlebury defaults use has not been re-tuned
    ///   for UV maps, so registration keeps the term it was measured with; likewise the
    ///   plain median on every warp (the Middlebury defaults skip the first two of a
    ///   level), which the sparse matches need.
    pub fn new(method: Method) -> Self {
        let mut flow = FlowConfig::new(method);
        flow.variational.median.weighted_radius = 0;
        flow.variational.median.plain_from = REGISTER_PLAIN_FROM;
        flow.variational.warps = REGISTER_WARPS;
        flow.variational.sor_iters = REGISTER_SOR_ITERS;
        flow.variational.omega = REGISTER_OMEGA;
        if method == Method::Laplacian || method == Method::Brox {
            flow.variational.alpha = REGISTER_ALPHA;
            flow.variational.gamma = REGISTER_GAMMA;
            flow.variational.normalise = REGISTER_NORMALISE;
            flow.variational.match_weight = crate::flow::variational::UNNORMALISED_MATCH_WEIGHT;
        }
        if method == Method::Laplacian {
            flow.variational.zeta = REGISTER_ZETA;
        }
        RegisterConfig {
            resolution: None,
            flow,
            mask: None,
            max_texture_pixels: crate::image::DEFAULT_MAX_PIXELS,
            max_vertices: crate::mesh::DEFAULT_MAX_VERTICES,
            untangle: true,
            seam_continuation: true,
            confidence: Some(confidence::ConfidenceParams::default()),
            prealign: REGISTER_PREALIGN,
            lighting: Lighting::None,
            matches: true,
            features: FeatureParams::default(),
            landmark_weight: REGISTER_LANDMARK_WEIGHT,
            uv_space: UvSpace::Auto,
            space_layout: None,
            geometry_only: false,
            geometry: geometry::GeometryConfig::default(),
            preset: Preset::Balanced,
        }
    }

    /// The defaults of `method` ([`RegisterConfig::new`], which is `balanced`) with a
    /// speed/accuracy preset applied. Only the schedule changes, never the energy's weights
    /// or the gates:
    /// - `fast` (a preview on a capture day): the flow's finest level skipped (the rest of
    ///   its schedule is balanced's), a three-step stiffness schedule of the non-rigid fit
    ///   with two steps each, half the rigid alignment's samples, and no backward flow in
    ///   the confidence (its other cues stay). The maps keep their size: maps of half the
    ///   width were measured worse (shipped sample 0.219 mm visible against 0.113) for
    ///   little time;
    /// - `accurate` (the final run): the flow's `accurate` schedule (pyramid factor 0.8, a
    ///   warp and a third of the sweeps more).
    pub fn preset(method: Method, preset: Preset) -> Self {
        let mut c = Self::new(method);
        c.preset = preset;
        if method != Method::Lk && preset != Preset::Fast {
            preset.apply(&mut c.flow.variational);
        }
        match preset {
            Preset::Balanced | Preset::Accurate => {}
            Preset::Fast => {
                if method != Method::Lk {
                    // its own schedule, not the flow's fast: balanced's with the finest
                    // level skipped (the flow's fast skips two). The factor and the warps
                    // stay balanced's (0.75, four): an extreme jaw drop and a wide smile
                    // need them (hard sample visible 0.360 / p95 2.165 mm with 0.7 and
                    // three warps, one scan at 1.05 mm; 0.186 / 0.499 with 0.75 and four,
                    // at 12 % more time; 0.8 or three warps at 0.75 left that scan at
                    // 0.4-0.8 mm)
                    let v = &mut c.flow.variational;
                    v.median.weighted_radius = 0;
                    v.finest_level = 1;
                    v.mesh_levels = v.mesh_levels.max(v.finest_level + 1);
                }
                let nr = &mut c.geometry.nonrigid;
                nr.stiffness = vec![0.2, 0.05, 0.0125];
                nr.iterations = 2;
                let rigid = &mut c.geometry.rigid;
                rigid.samples /= 2;
                rigid.coarse_samples /= 2;
                if let Some(cp) = c.confidence.as_mut() {
                    cp.backward = false;
                }
            }
        }
        c
    }

    /// The UV map width for a reference texture `texture_width` texels wide: `resolution`,
    /// else the texture's width (at least 16).
    pub fn map_width(&self, texture_width: usize) -> Result<usize> {
        match self.resolution {
            Some(r) if r < 16 => Err(Error::invalid(format!(
                "--resolution {r} is too small (at least 16)"
            ))),
            Some(r) => Ok(r),
            None => Ok(texture_width.max(16)),
        }
    }
}

/// Loads a scan with its texture (required), naming the file in errors, with the default
/// vertex limit.
pub fn load_textured(path: &Path, max_texture_pixels: u64) -> Result<Scan> {
    load_textured_with_limits(path, max_texture_pixels, crate::mesh::DEFAULT_MAX_VERTICES)
}

/// [`load_textured`] with an explicit vertex limit ([`LoadOptions::max_vertices`]).
pub fn load_textured_with_limits(
    path: &Path,
    max_texture_pixels: u64,
    max_vertices: u64,
) -> Result<Scan> {
    let opts = LoadOptions {
        require_texture: true,
        max_texture_pixels,
        max_vertices,
        ..LoadOptions::default()
    };
    let scan = load_scan(path, &opts)?;
    if scan.uvs().is_empty() || scan.uv_tris().len() != scan.tris().len() {
        return Err(Error::format(path, "mesh has no texture coordinates (UVs)"));
    }
    if scan.texture().is_none() {
        return Err(Error::format(path, "mesh has no texture"));
    }
    Ok(scan)
}

/// A texture brought to `w × h` (blurred before down-sampling). Down-sampling by more than
/// four first halves the image by 2×2 means, so the blur's cost stays linear in the
/// texture's size (found by fuzzing: a 28936×6 mask brought to 16² took a 5,400-tap
/// blur).
pub fn uv_map(texture: &Image, w: usize, h: usize) -> Image {
    if texture.width == w && texture.height == h {
        return texture.clone();
    }
    let scale = |t: &Image| (t.width as f32 / w as f32).max(t.height as f32 / h as f32);
    let mut halved: Option<Image> = None;
    while scale(halved.as_ref().unwrap_or(texture)) > 4.0 {
        halved = Some(halve(halved.as_ref().unwrap_or(texture)));
    }
    let texture = halved.as_ref().unwrap_or(texture);
    let s = scale(texture);
    let src = if s > 1.0 {
        gaussian_blur(texture, 0.5 * (s * s - 1.0).sqrt())
    } else {
        texture.clone()
    };
    resize(&src, w, h)
}

/// The image at half size (rounded up) by 2×2 means; a side of 1 stays 1.
fn halve(img: &Image) -> Image {
    let (w, h) = (img.width.div_ceil(2), img.height.div_ceil(2));
    let mut out = Image::new(w, h, img.channels);
    for c in 0..img.channels {
        for y in 0..h {
            let (y0, y1) = (2 * y, (2 * y + 1).min(img.height - 1));
            for x in 0..w {
                let (x0, x1) = (2 * x, (2 * x + 1).min(img.width - 1));
                let v = img.get(c, x0, y0)
                    + img.get(c, x1, y0)
                    + img.get(c, x0, y1)
                    + img.get(c, x1, y1);
                out.data[(c * h + y) * w + x] = 0.25 * v;
            }
        }
    }
    out
}

/// `map` normalised for the flow (over `mask`), or `None` for [`Lighting::None`].
pub(crate) fn lit(map: &Image, mask: &[f32], lighting: Lighting) -> Result<Option<Image>> {
    if lighting == Lighting::None {
        return Ok(None);
    }
    let m = if mask.iter().any(|v| *v > 0.5) {
        Some(mask)
    } else {
        None
    };
    crate::image::normalize(map, m, lighting).map(Some)
}

/// Triangles of a layout that are neither flipped nor degenerate in UV.
fn good_triangles(uvs: &[[f32; 2]], uv_tris: &[[u32; 3]], res: usize) -> Result<Vec<bool>> {
    let fr = analyse_flips(
        uvs,
        uv_tris,
        &FlipParams {
            resolution: res.clamp(16, 512),
            ..FlipParams::default()
        },
    )?;
    let mut good = vec![true; uv_tris.len()];
    for &f in fr.flipped_faces.iter().chain(&fr.degenerate_faces) {
        good[f as usize] = false;
    }
    Ok(good)
}

/// The UV triangles whose `good` flag is set, in order.
pub(crate) fn usable(uv_tris: &[[u32; 3]], good: &[bool]) -> Vec<[u32; 3]> {
    uv_tris
        .iter()
        .zip(good)
        .filter(|(_, g)| **g)
        .map(|(t, _)| *t)
        .collect()
}

/// Coverage of the UV triangles `tris` at `w × h` (1 inside, 0 outside).
fn coverage(uvs: &[[f32; 2]], tris: &[[u32; 3]], w: usize, h: usize) -> Result<Vec<f32>> {
    let r = rasterise(uvs, tris, w, h)?;
    Ok(r.hits
        .iter()
        .map(|h| if h.tri == u32::MAX { 0.0 } else { 1.0 })
        .collect())
}

/// A scan's UV map with its chart mask and point locator.
pub struct PreparedScan {
    pub scan: Scan,
    pub map: Image,
    pub mask: Vec<f32>,
    good: Vec<bool>,
    good_index: Vec<u32>,
    locator: UvLocator,
    /// Median over the usable triangles of √(3D area / UV area): length per `uv` unit.
    scale: f64,
}

/// Farthest the surface may lie from a chart triangle's plane continued past the chart
/// edge, as a fraction of the step, for [`PreparedScan::continue_across_edge`] to follow
/// it. On a cylinder of radius R a step s leaves the plane by about s²/2R: a quarter of the
/// step allows steps up to half the radius.
pub const SEAM_OFF_SURFACE: f64 = 0.25;
/// Most a chart triangle may be stretched, relative to the scan's median length per UV
/// unit, for [`PreparedScan::continue_across_edge`] to continue its plane.
pub const SEAM_MAX_STRETCH: f64 = 3.0;

/// Median over the `good` triangles of √(3D area / UV area), 0 if there is none.
fn median_scale(scan: &Scan, good: &[bool]) -> f64 {
    let (pos, uvs) = (scan.positions(), scan.uvs());
    let mut s: Vec<f64> = scan
        .tris()
        .iter()
        .zip(scan.uv_tris())
        .zip(good)
        .filter(|(_, g)| **g)
        .filter_map(|((t, ut), _)| {
            let [a, b, c] = t.map(|k| nalgebra::Vector3::from(pos[k as usize].map(f64::from)));
            let a3 = (b - a).cross(&(c - a)).norm();
            let [p, q, r] = ut.map(|k| uvs[k as usize].map(f64::from));
            let a2 = area2_f64(p, q, r).abs();
            (a2 > 0.0 && a3 > 0.0).then(|| (a3 / a2).sqrt())
        })
        .collect();
    if s.is_empty() {
        return 0.0;
    }
    let m = s.len() / 2;
    *s.select_nth_unstable_by(m, |a, b| a.total_cmp(b)).1
}

impl PreparedScan {
    /// Brings `scan`'s texture to `w × h` and prepares its chart mask and locator.
    pub fn new(scan: Scan, w: usize, h: usize) -> Result<Self> {
        let tex = scan
            .texture()
            .ok_or_else(|| Error::invalid("scan has no texture"))?;
        let mut map = uv_map(tex, w, h);
        let good = good_triangles(scan.uvs(), scan.uv_tris(), w)?;
        let tris = usable(scan.uv_tris(), &good);
        let mask = coverage(scan.uvs(), &tris, w, h)?;
        fill_outside(&mut map, &mask);
        let good_index: Vec<u32> = (0..good.len() as u32)
            .filter(|&t| good[t as usize])
            .collect();
        if tris.is_empty() {
            return Err(Error::invalid(
                "scan has no usable (unfolded, non-degenerate) UV triangle",
            ));
        }
        let locator = UvLocator::new(scan.uvs(), &tris)?;
        let scale = median_scale(&scan, &good);
        Ok(PreparedScan {
            scan,
            map,
            mask,
            good,
            good_index,
            locator,
            scale,
        })
    }

    /// A scan whose UV map at the registration size is given with its data mask (a bake
    /// into the registration space and its validity, [`bake`]): the map is used as it is,
    /// the mask is the data mask, and the locator covers the usable UV triangles.
    pub fn with_map(scan: Scan, map: Image, mask: Vec<f32>) -> Result<Self> {
        Self::with_map_prioritised(scan, map, mask, None)
    }

    /// [`Self::with_map`] where overlapping UV triangles are told apart by a priority per
    /// scan triangle ([`UvLocator::with_priority`]: a projected layout, in which a point must
    /// find the surface in front).
    pub fn with_map_prioritised(
        scan: Scan,
        map: Image,
        mask: Vec<f32>,
        priority: Option<&[f32]>,
    ) -> Result<Self> {
        if mask.len() != map.width * map.height {
            return Err(Error::invalid(format!(
                "a mask of {} texels for a {}×{} map",
                mask.len(),
                map.width,
                map.height
            )));
        }
        let good = good_triangles(scan.uvs(), scan.uv_tris(), map.width)?;
        let tris = usable(scan.uv_tris(), &good);
        if tris.is_empty() {
            return Err(Error::invalid(
                "scan has no usable (unfolded, non-degenerate) UV triangle",
            ));
        }
        let good_index: Vec<u32> = (0..good.len() as u32)
            .filter(|&t| good[t as usize])
            .collect();
        let mut locator = UvLocator::new(scan.uvs(), &tris)?;
        if let Some(p) = priority {
            let per_usable: Vec<f32> = good_index
                .iter()
                .map(|&t| p.get(t as usize).copied().unwrap_or(0.0))
                .collect();
            locator = locator.with_priority(per_usable)?;
        }
        let scale = median_scale(&scan, &good);
        Ok(PreparedScan {
            scan,
            map,
            mask,
            good,
            good_index,
            locator,
            scale,
        })
    }

    /// The 3D point of the scan at UV `uv` and whether it was inside a chart.
    pub fn point_at_uv(&self, uv: [f32; 2]) -> Option<([f32; 3], bool)> {
        let loc = self.locator.locate(uv)?;
        let t = self.good_index[loc.tri as usize] as usize;
        let tri = self.scan.tris()[t];
        let pos = self.scan.positions();
        let mut p = [0.0f32; 3];
        for k in 0..3 {
            let b = loc.bary[k].clamp(0.0, 1.0);
            for (c, pc) in p.iter_mut().enumerate() {
                *pc += b * pos[tri[k] as usize][c];
            }
        }
        let s = loc
            .bary
            .iter()
            .map(|b| b.clamp(0.0, 1.0))
            .sum::<f32>()
            .max(1e-12);
        Some((p.map(|x| x / s), loc.is_inside()))
    }

    /// The scan's point for a UV point `uv` that fell outside its charts, found by going
    /// on across the chart edge: the nearest usable triangle's affine map from UV to 3D is
    /// extended to `uv` (its plane, continued past the edge by the flow's overshoot) and
    /// the result is projected onto the scan's surface. This follows skin across a seam
    /// (the back of a cylindrical unwrap, the cut between two atlas charts), where the
    /// surface goes on in 3D though the layout stops. Refused (`None`) where the surface
    /// does not go on near that plane: the projection is farther than
    /// [`SEAM_OFF_SURFACE`] of the step (a mesh boundary, a sharp turn), or the triangle
    /// is stretched more than [`SEAM_MAX_STRETCH`] times the scan's median length per UV
    /// unit (a pole or a sliver, whose plane says little about what lies beyond). Returns
    /// the point and its distance from the nearest point of the chart.
    pub fn continue_across_edge(&self, uv: [f64; 2], surface: &Surface) -> Option<([f32; 3], f32)> {
        let loc = self.locator.locate([uv[0] as f32, uv[1] as f32])?;
        if loc.is_inside() {
            return None;
        }
        let tri = self.scan.tris()[self.good_index[loc.tri as usize] as usize];
        // a usable triangle is not degenerate: these are finite
        let l = self.locator.barycentric(loc.tri, uv);
        let pos = self.scan.positions();
        let mut ext = [0.0f64; 3];
        let mut near = [0.0f64; 3];
        for k in 0..3 {
            for ch in 0..3 {
                let x = pos[tri[k] as usize][ch] as f64;
                ext[ch] += l[k] * x;
                near[ch] += loc.bary[k] as f64 * x;
            }
        }
        let step = (0..3)
            .map(|ch| (ext[ch] - near[ch]).powi(2))
            .sum::<f64>()
            .sqrt();
        if step.is_nan()
            || step <= 0.0
            || step > SEAM_MAX_STRETCH * loc.distance as f64 * self.scale
        {
            return None;
        }
        // the box bounds the distance from below (and keeps far points from the f32 query)
        if surface.box_distance(ext) > SEAM_OFF_SURFACE * step {
            return None;
        }
        let (ft, fb, off) = surface.closest(ext);
        if off > SEAM_OFF_SURFACE * step {
            return None;
        }
        let ftri = self.scan.tris()[ft];
        let mut p = [0.0f32; 3];
        for k in 0..3 {
            for (ch, pc) in p.iter_mut().enumerate() {
                *pc += (fb[k] * pos[ftri[k] as usize][ch] as f64) as f32;
            }
        }
        let nf = near.map(|x| x as f32);
        Some((p, dist(&p, &nf)))
    }

    /// Fraction of the scan's triangles that are usable in UV.
    pub fn usable_fraction(&self) -> f64 {
        self.good.iter().filter(|g| **g).count() as f64 / self.good.len().max(1) as f64
    }
}

/// The reference prepared once for a whole sequence.
pub struct PreparedReference {
    pub scan: Scan,
    pub path: PathBuf,
    pub width: usize,
    pub height: usize,
    /// The reference's UV map (shared with the flow's finest level when no lighting
    /// normalisation makes a second map for the flow).
    pub map: std::sync::Arc<Image>,
    /// Data mask in the reference layout (charts × user mask).
    pub mask: Vec<f32>,
    pub flow: Reference,
    pub config: RegisterConfig,
    /// Per vertex: its distinct UV indices.
    pub vertex_uvs: Vec<Vec<u32>>,
    /// Per triangle: usable (not folded, not degenerate) in the reference layout.
    pub good: Vec<bool>,
    /// Vertices none of whose triangles is usable (in a fold of the layout: not visible).
    pub hidden: Vec<bool>,
    /// The usable UV triangles (those of `good`).
    pub good_uv_tris: Vec<[u32; 3]>,
    /// `map` normalised for the flow ([`RegisterConfig::lighting`]); `None` = `map`.
    pub flow_map: Option<Image>,
    /// The reference map's features for the automatic matches (detected once).
    features: Option<Features>,
}

impl PreparedReference {
    /// Loads and prepares the reference scan.
    pub fn new(path: &Path, config: &RegisterConfig) -> Result<Self> {
        let scan = load_textured_with_limits(path, config.max_texture_pixels, config.max_vertices)?;
        Self::from_scan(scan, path, config)
    }

    /// Prepares an already loaded reference scan.
    pub fn from_scan(scan: Scan, path: &Path, config: &RegisterConfig) -> Result<Self> {
        Self::from_scan_masked(scan, path, config, None)
    }

    /// [`from_scan`](Self::from_scan) with a data mask at the map size (texels ≤ 0.5
    /// carry no data term) besides the chart coverage and `config.mask`: a bake's validity.
    pub fn from_scan_masked(
        scan: Scan,
        path: &Path,
        config: &RegisterConfig,
        data_mask: Option<&[f32]>,
    ) -> Result<Self> {
        let tex = scan
            .texture()
            .ok_or_else(|| Error::format(path, "mesh has no texture"))?;
        let (width, height) = match config.resolution {
            None => (tex.width, tex.height),
            Some(_) => {
                let r = config.map_width(tex.width)?;
                (
                    r,
                    ((r as f64 * tex.height as f64 / tex.width as f64).round() as usize).max(16),
                )
            }
        };
        let pixels = (width as u64).saturating_mul(height as u64);
        if pixels > config.max_texture_pixels {
            return Err(Error::invalid(format!(
                "a {width}×{height} UV map is {pixels} pixels, above the limit of {} (lower --resolution or raise --max-pixels)",
                config.max_texture_pixels
            )));
        }
        let mut map = uv_map(tex, width, height);
        let good = good_triangles(scan.uvs(), scan.uv_tris(), width)?;
        let good_tris = usable(scan.uv_tris(), &good);
        let mut mask = coverage(scan.uvs(), &good_tris, width, height)?;
        fill_outside(&mut map, &mask);
        if let Some(m) = &config.mask {
            let m = uv_map(&m.to_grey(), width, height);
            for (a, b) in mask.iter_mut().zip(&m.data) {
                if *b <= 0.5 {
                    *a = 0.0;
                }
            }
        }
        if let Some(m) = data_mask {
            if m.len() != mask.len() {
                return Err(Error::invalid(format!(
                    "a data mask of {} texels for a {width}×{height} map",
                    m.len()
                )));
            }
            for (a, b) in mask.iter_mut().zip(m) {
                if *b <= 0.5 {
                    *a = 0.0;
                }
            }
        }
        if good_tris.is_empty() {
            return Err(Error::format(
                path,
                "no usable (unfolded, non-degenerate) UV triangle",
            ));
        }
        let mesh = crate::uv::texel_mesh(scan.uvs(), &good_tris, width, height)?;
        let mut cfg = config.flow.clone();
        cfg.mesh = crate::flow::MeshSpec::Mesh(mesh);
        let flow_map = lit(&map, &mask, config.lighting)?;
        let map = std::sync::Arc::new(map);
        let flow = match &flow_map {
            Some(f) => crate::flow::prepare_reference(f, Some(&mask), &cfg)?,
            None => crate::flow::prepare_reference_shared(map.clone(), Some(&mask), &cfg)?,
        };
        let features = if config.matches && config.flow.method != Method::Lk {
            Some(detect_features(&map, Some(&mask), &config.features)?)
        } else {
            None
        };
        let nv = scan.positions().len();
        let mut vertex_uvs: Vec<Vec<u32>> = vec![Vec::new(); nv];
        let mut hidden = vec![true; nv];
        for (f, (t, ut)) in scan.tris().iter().zip(scan.uv_tris()).enumerate() {
            for k in 0..3 {
                let v = t[k] as usize;
                if !vertex_uvs[v].contains(&ut[k]) {
                    vertex_uvs[v].push(ut[k]);
                }
                if good[f] {
                    hidden[v] = false;
                }
            }
        }
        Ok(PreparedReference {
            scan,
            path: path.to_path_buf(),
            width,
            height,
            map,
            mask,
            flow,
            config: config.clone(),
            vertex_uvs,
            good,
            hidden,
            good_uv_tris: good_tris,
            flow_map,
            features,
        })
    }

    /// The reference map's features for the automatic matches (`None` when matches are
    /// off or the method is `lk`).
    pub fn features(&self) -> Option<&Features> {
        self.features.as_ref()
    }

    /// Flow from the reference UV map to a prepared scan's UV map ([`Self::flow_to_with`]
    /// without extra matches).
    pub fn flow_to(&self, target: &PreparedScan, init: Option<&Flow>) -> Result<Flow> {
        Ok(self.flow_to_with(target, init, &[])?.0)
    }

    /// Flow from the reference UV map to a prepared scan's UV map, steered by sparse
    /// matches: the automatic feature matches between the two maps (when
    /// [`RegisterConfig::matches`] is set) followed by `extra` (e.g. landmark
    /// correspondences; texel coordinates of the UV maps, from the reference to the scan),
    /// and started, when there is no `init`, from the global pre-alignment
    /// ([`RegisterConfig::prealign`]). Returns the flow and what steered it. A bad extra
    /// match (non-finite, outside the map, negative weight) is an error naming it. The `lk`
    /// method takes neither matches nor pre-alignment.
    pub fn flow_to_with(
        &self,
        target: &PreparedScan,
        init: Option<&Flow>,
        extra: &[Match],
    ) -> Result<(Flow, FlowRun)> {
        self.flow_to_prealigned(target, init, extra, self.config.prealign)
    }

    /// [`flow_to_with`](Self::flow_to_with) with the pre-alignment given (`None`: the flow
    /// starts from `init` or zero), e.g. for maps that geometry has already aligned.
    pub fn flow_to_prealigned(
        &self,
        target: &PreparedScan,
        init: Option<&Flow>,
        extra: &[Match],
        prealign: Option<Motion>,
    ) -> Result<(Flow, FlowRun)> {
        if self.config.flow.method == Method::Lk {
            let r = crate::flow::lucas_kanade(
                &self.map,
                &target.map,
                &self.config.flow.lk,
                &mut |_, _| {},
            )?;
            return Ok((r.flow, FlowRun::default()));
        }
        crate::flow::sparse::validate_matches(extra, self.width, self.height)
            .map_err(|e| Error::invalid(format!("extra {e}")))?;
        let mut matches = if self.config.matches {
            let fp = &self.config.features;
            let ft = detect_features(&target.map, Some(&target.mask), fp)?;
            match &self.features {
                Some(fr) => match_detected(fr, &ft, fp)?,
                None => {
                    match_detected(&detect_features(&self.map, Some(&self.mask), fp)?, &ft, fp)?
                }
            }
        } else {
            Vec::new()
        };
        let automatic = matches.len();
        matches.extend_from_slice(extra);
        let tmap = lit(&target.map, &target.mask, self.config.lighting)?;
        let tmap = tmap.as_ref().unwrap_or(&target.map);
        let pre = match init {
            Some(_) => None,
            None => prealign_maps(
                prealign,
                self.config.lighting,
                self.flow_map.as_ref().unwrap_or(&self.map),
                &self.mask,
                tmap,
                &target.mask,
            ),
        };
        let init = init.or(pre.as_ref().and_then(|p| p.0.as_ref()));
        let flow = self
            .flow
            .flow_with(tmap, Some(&target.mask), init, &matches, &mut |_, _| {})?;
        Ok((
            flow,
            FlowRun {
                matches: matches.iter().filter(|m| m.weight > 0.0).count(),
                automatic_matches: automatic,
                prealign: pre.map(|p| p.1),
            },
        ))
    }

    /// Resamples the scan through `flow` into the reference topology.
    pub fn resample(&self, target: &PreparedScan, flow: &Flow) -> Result<Registered> {
        let (w, h) = (self.width, self.height);
        let uvs = self.scan.uvs();
        let nv = self.scan.positions().len();
        let mut positions = vec![[0.0f32; 3]; nv];
        let mut outside = 0usize;
        let mut no_uv = 0usize;
        let mut seam_max = 0.0f64;
        let mut seam_sum = 0.0f64;
        let mut seam_n = 0usize;
        // f64: the fold test on small triangles must not be decided by f32 rounding
        let mut mapped_uv = vec![[0.0f64; 2]; uvs.len()];
        let mut status = vec![VertexStatus::Inside; nv];
        let mut pts: Vec<[f32; 3]> = Vec::with_capacity(4);
        // closest-point queries on the scan, built when a vertex first needs them
        let mut surface: Option<Option<Surface>> = None;
        let mut continued = 0usize;
        for (k, uv) in uvs.iter().enumerate() {
            let t = texel_from_uv([uv[0] as f64, uv[1] as f64], [0.0, 0.0], w, h);
            let (tx, ty) = (t[0] as f32, t[1] as f32);
            let du = sample_bilinear(&flow.u, w, h, tx, ty);
            let dv = sample_bilinear(&flow.v, w, h, tx, ty);
            let q = uv_from_texel([(tx + du) as f64, (ty + dv) as f64], [0.0, 0.0], w, h);
            mapped_uv[k] = q;
        }
        let mut folds_before_untangling = 0;
        if self.config.untangle {
            folds_before_untangling =
                untangle::untangle_counted(uvs, &self.good_uv_tris, &mut mapped_uv).before;
        }
        for v in 0..nv {
            let ks = &self.vertex_uvs[v];
            if ks.is_empty() {
                positions[v] = self.scan.positions()[v];
                status[v] = VertexStatus::NoUv;
                no_uv += 1;
                continue;
            }
            // A seam vertex's UV points that land inside a scan chart are trusted over those
            // that fell outside (a chart edge moved): combine the inside ones if any.
            pts.clear();
            let mut fallback: Option<[f32; 3]> = None;
            for &k in ks {
                let q = mapped_uv[k as usize];
                if let Some((p, inside)) = target.point_at_uv([q[0] as f32, q[1] as f32]) {
                    if inside {
                        pts.push(p);
                    } else if fallback.is_none() {
                        fallback = Some(p);
                    }
                }
            }
            if pts.is_empty() && self.config.seam_continuation {
                // every UV point fell outside the scan's charts: follow the flow on across
                // the chart edge, where the surface goes on (a seam)
                let surface = surface.get_or_insert_with(|| Surface::new(&target.scan).ok());
                if let Some(sf) = surface.as_ref() {
                    let mut best: Option<(f32, [f32; 3])> = None;
                    for &k in ks {
                        let q = mapped_uv[k as usize];
                        if let Some((p, d)) = target.continue_across_edge([q[0], q[1]], sf) {
                            if best.is_none_or(|b| d < b.0) {
                                best = Some((d, p));
                            }
                        }
                    }
                    if let Some((_, p)) = best {
                        fallback = Some(p);
                        continued += 1;
                    }
                }
            }
            if pts.is_empty() {
                status[v] = VertexStatus::Outside;
                outside += 1;
                match fallback {
                    Some(p) => pts.push(p),
                    None => {
                        positions[v] = self.scan.positions()[v];
                        continue;
                    }
                }
            }
            let n = pts.len() as f32;
            let mean = [0, 1, 2].map(|c| pts.iter().map(|p| p[c]).sum::<f32>() / n);
            if pts.len() > 1 {
                let d = pts
                    .iter()
                    .map(|p| dist(p, &mean) as f64)
                    .fold(0.0, f64::max);
                seam_max = seam_max.max(d);
                seam_sum += d;
                seam_n += 1;
            }
            positions[v] = mean;
        }
        // folds: usable reference triangles whose flow-mapped UV triangle changed orientation
        let mut folds = Vec::new();
        for (f, ut) in self.scan.uv_tris().iter().enumerate() {
            if !self.good[f] {
                continue;
            }
            let a0 = area2(
                uvs[ut[0] as usize],
                uvs[ut[1] as usize],
                uvs[ut[2] as usize],
            );
            let a1 = area2_f64(
                mapped_uv[ut[0] as usize],
                mapped_uv[ut[1] as usize],
                mapped_uv[ut[2] as usize],
            );
            if a0 * a1 <= 0.0 {
                folds.push(f as u32);
            }
        }
        let tris = self.scan.tris();
        let folds_in_charts = folds
            .iter()
            .filter(|&&f| {
                tris[f as usize]
                    .iter()
                    .all(|&v| status[v as usize] == VertexStatus::Inside)
            })
            .count();
        Ok(Registered {
            folds_untangled: folds_before_untangling.saturating_sub(folds.len()),
            folds_in_charts,
            positions,
            status,
            outside,
            continued,
            no_uv,
            seam_disagreement_mean: if seam_n > 0 {
                seam_sum / seam_n as f64
            } else {
                0.0
            },
            seam_disagreement_max: seam_max,
            folds,
            mapped_uv,
        })
    }

    /// Alignment metrics between the reference map and a target map warped by `flow`
    /// (identity flow for "before"), over the reference mask.
    pub fn alignment(&self, target: &PreparedScan, flow: &Flow) -> Alignment {
        let warped = warp(&target.map, &flow.u, &flow.v);
        let mask: Vec<bool> = self.mask.iter().map(|m| *m > 0.5).collect();
        let a = self.map.to_grey();
        let b = warped.to_grey();
        let mut res = 0.0f64;
        let mut n = 0usize;
        for i in 0..mask.len() {
            if mask[i] {
                res += (a.data[i] - b.data[i]).abs() as f64;
                n += 1;
            }
        }
        Alignment {
            data_residual: if n > 0 { res / n as f64 } else { 0.0 },
            mi: mutual_information(&a.data, &b.data, Some(&mask)),
            ncc: ncc(&a.data, &b.data, Some(&mask)),
            warped,
        }
    }

    /// A scan in the reference topology: the reference's faces and UVs with `positions`
    /// and `texture` (the scan's UV map resampled into the reference layout).
    pub fn registered_scan(
        &self,
        positions: Vec<[f32; 3]>,
        texture: Image,
        source: &Path,
    ) -> Result<Scan> {
        self.registered_shape(positions, Some(texture), source)
    }

    /// [`registered_scan`](Self::registered_scan) with the texture optional (a shape whose
    /// texture is written elsewhere, as the temporally smoothed meshes' is).
    pub fn registered_shape(
        &self,
        positions: Vec<[f32; 3]>,
        texture: Option<Image>,
        source: &Path,
    ) -> Result<Scan> {
        let r = &self.scan;
        Scan::new(ScanParts {
            positions,
            tris: r.tris().to_vec(),
            uvs: r.uvs().to_vec(),
            uv_tris: r.uv_tris().to_vec(),
            normals: Vec::new(),
            normal_tris: Vec::new(),
            face_material: Vec::new(),
            material_names: Vec::new(),
            texture,
            texture_path: None,
            source: Some(source.to_path_buf()),
            source_vertex: None,
            // one texture image, the UVs of the reference's texture (packed for a UDIM set)
            tiles: None,
        })
    }
}

fn dist(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn area2(a: [f32; 2], b: [f32; 2], c: [f32; 2]) -> f64 {
    area2_f64(a.map(f64::from), b.map(f64::from), c.map(f64::from))
}

fn area2_f64(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// How a registered vertex was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum VertexStatus {
    /// Its flow-mapped UV point (one of them, for a seam vertex) lies in a scan triangle.
    Inside,
    /// Every flow-mapped UV point fell outside the scan's usable triangles.
    Outside,
    /// The reference vertex has no texture coordinates (kept at the reference position).
    NoUv,
}

/// The resampled scan and what went wrong where.
#[derive(Clone, Debug)]
pub struct Registered {
    /// One position per reference vertex (the reference's vertex order).
    pub positions: Vec<[f32; 3]>,
    /// Per reference vertex: how its position was found.
    pub status: Vec<VertexStatus>,
    /// Vertices whose flow-mapped UV point fell outside every usable scan triangle (the
    /// nearest one was used).
    pub outside: usize,
    /// Of those, the vertices found by going on across the chart edge (a seam) rather than
    /// at the nearest chart point.
    pub continued: usize,
    /// Reference vertices without texture coordinates (kept at the reference position).
    pub no_uv: usize,
    /// Seam vertices: mean and largest distance between the positions their UV points give.
    pub seam_disagreement_mean: f64,
    pub seam_disagreement_max: f64,
    /// Usable reference triangles whose flow-mapped UV triangle flipped orientation.
    pub folds: Vec<u32>,
    /// Folds whose three corners all landed inside the scan's charts (the others touch
    /// surface that the scan does not show: a pocket, a cut, a part out of view).
    pub folds_in_charts: usize,
    /// Folds of the flow that untangling removed (0 with untangling off).
    pub folds_untangled: usize,
    /// Per reference UV point: where the flow (after untangling) maps it, in `uv` units.
    pub mapped_uv: Vec<[f64; 2]>,
}

/// Alignment of the reference UV map and a warped scan UV map.
#[derive(Clone, Debug)]
pub struct Alignment {
    /// Mean absolute grey difference over the reference mask.
    pub data_residual: f64,
    /// Mutual information (bits, 64 bins) over the mask.
    pub mi: f64,
    /// Normalised cross-correlation over the mask.
    pub ncc: f64,
    /// The scan map warped into the reference layout.
    pub warped: Image,
}

/// Composes flows: `a` from the reference to frame t−1, `b` from frame t−1 to frame t;
/// the result maps the reference to frame t: w(x) = a(x) + b(x + a(x)).
pub fn compose(a: &Flow, b: &Flow) -> Flow {
    let (w, h) = (a.width, a.height);
    let mut out = Flow::zeros(w, h);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let (px, py) = (x as f32 + a.u[i], y as f32 + a.v[i]);
            out.u[i] = a.u[i] + sample_bilinear(&b.u, w, h, px, py);
            out.v[i] = a.v[i] + sample_bilinear(&b.v, w, h, px, py);
        }
    }
    out
}

/// Vertex errors against ground truth over the vertices where `valid` holds.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct VertexError {
    pub mean: f64,
    pub p95: f64,
    pub max: f64,
    pub vertices: usize,
}

/// Mean, 95th percentile and maximum distance between `est` and `truth`.
pub fn vertex_error(est: &[[f32; 3]], truth: &[[f32; 3]], valid: Option<&[bool]>) -> VertexError {
    let mut d: Vec<f64> = est
        .iter()
        .zip(truth)
        .enumerate()
        .filter(|(i, _)| valid.is_none_or(|v| v.get(*i).copied().unwrap_or(false)))
        .map(|(_, (a, b))| dist(a, b) as f64)
        .collect();
    d.sort_by(|a, b| a.total_cmp(b));
    let n = d.len();
    if n == 0 {
        return VertexError {
            mean: 0.0,
            p95: 0.0,
            max: 0.0,
            vertices: 0,
        };
    }
    VertexError {
        mean: d.iter().sum::<f64>() / n as f64,
        p95: d[((n as f64 * 0.95).ceil() as usize).clamp(1, n) - 1],
        max: d[n - 1],
        vertices: n,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_change_the_schedule_only() {
        let b = RegisterConfig::preset(Method::Laplacian, Preset::Balanced);
        let n = RegisterConfig::new(Method::Laplacian);
        assert_eq!(b.flow.variational.warps, n.flow.variational.warps);
        assert_eq!(b.geometry.nonrigid.stiffness, n.geometry.nonrigid.stiffness);
        let f = RegisterConfig::preset(Method::Laplacian, Preset::Fast);
        assert_eq!(f.preset, Preset::Fast);
        assert_eq!(f.flow.variational.warps, n.flow.variational.warps);
        assert_eq!(f.flow.variational.ratio, n.flow.variational.ratio);
        assert_eq!(f.flow.variational.finest_level, 1);
        assert_eq!(n.flow.variational.finest_level, 0);
        assert!(f.geometry.nonrigid.stiffness.len() < n.geometry.nonrigid.stiffness.len());
        assert!(!f.confidence.as_ref().unwrap().backward);
        let a = RegisterConfig::preset(Method::Laplacian, Preset::Accurate);
        assert!(a.flow.variational.warps > n.flow.variational.warps);
        assert!(a.flow.variational.sor_iters > n.flow.variational.sor_iters);
        for c in [&f, &a] {
            // the energy is the same
            assert_eq!(c.flow.variational.alpha, n.flow.variational.alpha);
            assert_eq!(c.flow.variational.gamma, n.flow.variational.gamma);
            assert_eq!(c.flow.variational.zeta, n.flow.variational.zeta);
        }
    }

    #[test]
    fn composing_with_zero_is_identity_and_translations_add() {
        let mut a = Flow::zeros(8, 6);
        a.u.iter_mut().for_each(|u| *u = 1.5);
        let mut b = Flow::zeros(8, 6);
        b.v.iter_mut().for_each(|v| *v = -0.5);
        let c = compose(&a, &Flow::zeros(8, 6));
        assert_eq!(c, a);
        let c = compose(&a, &b);
        assert!(c.u.iter().all(|u| (*u - 1.5).abs() < 1e-6));
        assert!(c.v.iter().all(|v| (*v + 0.5).abs() < 1e-6));
    }

    #[test]
    fn vertex_error_statistics() {
        let est: Vec<[f32; 3]> = (0..100).map(|i| [i as f32, 0.0, 0.0]).collect();
        let truth = vec![[0.0f32; 3]; 100];
        let e = vertex_error(&est, &truth, None);
        assert!((e.mean - 49.5).abs() < 1e-9);
        assert_eq!(e.p95, 94.0);
        assert_eq!(e.max, 99.0);
    }
}
