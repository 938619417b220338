//! Per-vertex confidence of a registration, from three cues measured around each reference
//! vertex's UV point p and its flow-mapped point q = p + w(p):
//!
//! - **forward-backward consistency**: a second flow, from the scan's UV map back to the
//!   reference's (computed independently, at a reduced resolution), should bring q back to
//!   p; `fb` is the distance |q + b(q) − p| in texels of the registration's UV map;
//! - **local NCC** between the reference UV map and the warped scan UV map in a window
//!   around p (grey), which falls where the texture was misaligned; it is only evidence
//!   where the reference has texture, so its weight grows with the window's contrast;
//! - the **data residual**: the mean absolute colour difference in the same window,
//!   relative to the median over the scan's vertices.
//!
//! The confidence is the product of one factor per cue, each in [0, 1]:
//! `exp(−(fb/τ)²) · (1 − t·(1 − max(ncc, 0))) · 1/(1 + (r/(k·median r))²)`, with t the
//! texture weight `σ²/(σ² + σ_t²)` of the reference window. Vertices whose mapped point fell
//! outside the scan's charts, or that have no UV point, get confidence 0.

use super::{PreparedReference, PreparedScan, Registered, VertexStatus};
use crate::error::Result;
use crate::flow::metrics::PairMoments;
use crate::flow::Flow;
use crate::image::{resize, sample_bilinear, Image};
use crate::uv::texel_from_uv;
use rayon::prelude::*;

/// Parameters of [`vertex_confidence`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct ConfidenceParams {
    /// Compute the backward flow for the forward-backward cue (true); without it the
    /// confidence has the texture and residual cues only (the `fast` preset).
    pub backward: bool,
    /// Scale of the backward flow's UV map relative to the registration's (0 < s ≤ 1).
    pub backward_scale: f32,
    /// Forward-backward distance (texels of the registration map) at which the first
    /// factor is e⁻¹.
    pub fb_tolerance: f32,
    /// Half-size of the NCC and residual window, in texels of a 1024-wide map (scaled with
    /// the map width, at least 1).
    pub window_radius: usize,
    /// Contrast (grey standard deviation) at which the NCC factor has half its weight.
    pub texture_sigma: f32,
    /// Residual (in multiples of the scan's median) at which the residual factor is ½.
    pub residual_scale: f32,
}

impl Default for ConfidenceParams {
    fn default() -> Self {
        ConfidenceParams {
            backward: true,
            backward_scale: 0.35,
            fb_tolerance: 3.0,
            window_radius: 4,
            texture_sigma: 0.02,
            residual_scale: 3.0,
        }
    }
}

/// Per-vertex confidence and its cues (reference vertex order).
#[derive(Clone, Debug, Default)]
pub struct VertexConfidence {
    /// Combined confidence in [0, 1].
    pub confidence: Vec<f32>,
    /// The same without the forward-backward factor (the texture and residual cues alone;
    /// equal to `confidence` without a backward flow).
    pub without_fb: Vec<f32>,
    /// Forward-backward distance in texels (the largest over a vertex's UV points; NaN
    /// without a backward flow or without UV point).
    pub fb_error: Vec<f32>,
    /// Local NCC (the smallest over a vertex's UV points).
    pub ncc: Vec<f32>,
    /// Local mean absolute colour difference (the largest over a vertex's UV points).
    pub residual: Vec<f32>,
}

/// Summary of a [`VertexConfidence`] for the report.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct ConfidenceSummary {
    pub mean: f64,
    /// Share of vertices (with a UV point) below 0.5.
    pub low_fraction: f64,
    pub fb_error_mean: f64,
    pub fb_error_p95: f64,
}

impl VertexConfidence {
    /// Mean confidence, share below 0.5 and forward-backward statistics over the vertices
    /// that have a UV point and are inside the scan's charts.
    pub fn summary(&self, status: &[VertexStatus]) -> ConfidenceSummary {
        let idx: Vec<usize> = (0..self.confidence.len())
            .filter(|&i| status.get(i) == Some(&VertexStatus::Inside))
            .collect();
        if idx.is_empty() {
            return ConfidenceSummary::default();
        }
        let n = idx.len() as f64;
        let c = |i: usize| self.confidence.get(i).copied().unwrap_or(0.0);
        let mean = idx.iter().map(|&i| c(i) as f64).sum::<f64>() / n;
        let low = idx.iter().filter(|&&i| c(i) < 0.5).count() as f64 / n;
        let mut fb: Vec<f64> = idx
            .iter()
            .filter_map(|&i| self.fb_error.get(i).map(|&x| x as f64))
            .filter(|x| x.is_finite())
            .collect();
        fb.sort_by(f64::total_cmp);
        let (fm, fp) = if fb.is_empty() {
            (0.0, 0.0)
        } else {
            (
                fb.iter().sum::<f64>() / fb.len() as f64,
                fb[((fb.len() - 1) as f64 * 0.95).round() as usize],
            )
        };
        ConfidenceSummary {
            mean,
            low_fraction: low,
            fb_error_mean: fm,
            fb_error_p95: fp,
        }
    }
}

/// The flow from the scan's UV map back to the reference's, at `scale` of the registration
/// map size, with the scan's own layout as the Laplacian mesh. Independent of the forward
/// flow (no initialisation from it), so that agreement means something; half the forward
/// flow's warps per level, and its lighting normalisation (`RegisterConfig::lighting`).
pub fn backward_flow(
    reference: &PreparedReference,
    target: &PreparedScan,
    scale: f32,
) -> Result<Flow> {
    let s = scale.clamp(0.05, 1.0);
    let bw = ((reference.width as f32 * s).round() as usize).max(16);
    let bh = ((reference.height as f32 * s).round() as usize).max(16);
    let from = super::uv_map(&target.map, bw, bh);
    let to = super::uv_map(&reference.map, bw, bh);
    let small = |m: &[f32]| -> Vec<f32> {
        let img = Image::from_planes(reference.width, reference.height, 1, m.to_vec());
        resize(&img, bw, bh)
            .data
            .into_iter()
            .map(|x| if x > 0.5 { 1.0 } else { 0.0 })
            .collect()
    };
    let from_mask = small(&target.mask);
    let to_mask = small(&reference.mask);
    // the same lighting normalisation as the forward flow (`--lighting`)
    let lighting = reference.config.lighting;
    let from = super::lit(&from, &from_mask, lighting)?.unwrap_or(from);
    let to = super::lit(&to, &to_mask, lighting)?.unwrap_or(to);
    let mut cfg = reference.config.flow.clone();
    // half the warps of the forward flow: the check is for gross disagreement (texels),
    // not for sub-texel accuracy
    cfg.variational.warps = cfg.variational.warps.div_ceil(2);
    if cfg.method == crate::flow::Method::Lk {
        return Ok(crate::flow::lucas_kanade(&from, &to, &cfg.lk, &mut |_, _| {})?.flow);
    }
    let good = super::usable(target.scan.uv_tris(), &target.good);
    cfg.mesh =
        crate::flow::MeshSpec::Mesh(crate::uv::texel_mesh(target.scan.uvs(), &good, bw, bh)?);
    let r = crate::flow::prepare_reference(&from, Some(&from_mask), &cfg)?;
    r.flow_to_masked(&to, Some(&to_mask), None, &mut |_, _| {})
}

/// The confidence of a registration as the reference's configuration asks for it (`None`
/// when it is off): with `backward`, the backward flow from `target` at the configured
/// scale (the forward-backward cue), then [`vertex_confidence`] of `reg`, whose scan map
/// warped by the forward flow is `warped`.
pub fn registration_confidence(
    reference: &PreparedReference,
    target: &PreparedScan,
    reg: &Registered,
    warped: &Image,
    backward: bool,
) -> Result<Option<VertexConfidence>> {
    let Some(cp) = &reference.config.confidence else {
        return Ok(None);
    };
    let back = if backward && cp.backward {
        Some(backward_flow(reference, target, cp.backward_scale)?)
    } else {
        None
    };
    Ok(Some(vertex_confidence(
        reference,
        reg,
        warped,
        back.as_ref(),
        cp,
    )))
}

/// Confidence of every reference vertex of `reg` (the registration through `flow`, with the
/// scan map warped by it in `warped`), optionally with a backward flow (any size: it is
/// scaled to the registration map).
pub fn vertex_confidence(
    reference: &PreparedReference,
    reg: &Registered,
    warped: &Image,
    backward: Option<&Flow>,
    params: &ConfidenceParams,
) -> VertexConfidence {
    let (w, h) = (reference.width, reference.height);
    let uvs = reference.scan.uvs();
    let a = reference.map.to_grey();
    let b = warped.to_grey();
    let nc = reference.map.channels.min(warped.channels);
    let rad = ((params.window_radius * w) as f32 / 1024.0)
        .round()
        .max(1.0) as isize;
    // per UV point: (fb, ncc, texture weight, residual)
    let per_uv: Vec<[f32; 4]> = (0..uvs.len())
        .into_par_iter()
        .map(|k| {
            let t = texel_from_uv([uvs[k][0] as f64, uvs[k][1] as f64], [0.0, 0.0], w, h);
            let (px, py) = (t[0] as f32, t[1] as f32);
            let fb = match (backward, reg.mapped_uv.get(k)) {
                (Some(bf), Some(q)) => {
                    let qt = texel_from_uv(*q, [0.0, 0.0], w, h);
                    let (qx, qy) = (qt[0] as f32, qt[1] as f32);
                    let sx = bf.width as f32 / w as f32;
                    let sy = bf.height as f32 / h as f32;
                    let (bx, by) = ((qx + 0.5) * sx - 0.5, (qy + 0.5) * sy - 0.5);
                    let bu = sample_bilinear(&bf.u, bf.width, bf.height, bx, by) / sx;
                    let bv = sample_bilinear(&bf.v, bf.width, bf.height, bx, by) / sy;
                    ((qx + bu - px).powi(2) + (qy + bv - py).powi(2)).sqrt()
                }
                _ => f32::NAN,
            };
            let (cx, cy) = (px.round() as isize, py.round() as isize);
            let mut m = PairMoments::default();
            let mut res = 0.0f64;
            for y in (cy - rad).max(0)..=(cy + rad).min(h as isize - 1) {
                for x in (cx - rad).max(0)..=(cx + rad).min(w as isize - 1) {
                    let i = y as usize * w + x as usize;
                    if reference.mask[i] <= 0.5 {
                        continue;
                    }
                    m.add(a.data[i] as f64, b.data[i] as f64);
                    let mut r = 0.0f64;
                    for c in 0..nc {
                        let pa = reference.map.data[c * w * h + i] as f64;
                        let pb = warped.data[c * w * h + i] as f64;
                        r += (pa - pb).abs();
                    }
                    res += r / nc as f64;
                }
            }
            if m.n < 2.0 {
                return [fb, 0.0, 0.0, f32::NAN];
            }
            let (va, _) = m.variances();
            let ncc = m.ncc(1e-12).unwrap_or(0.0);
            let n = m.n;
            let ts2 = (params.texture_sigma as f64).powi(2);
            let tw = va / (va + ts2);
            [fb, ncc as f32, tw as f32, (res / n) as f32]
        })
        .collect();
    let nv = reference.scan.positions().len();
    let mut out = VertexConfidence {
        confidence: vec![0.0; nv],
        without_fb: vec![0.0; nv],
        fb_error: vec![f32::NAN; nv],
        ncc: vec![f32::NAN; nv],
        residual: vec![f32::NAN; nv],
    };
    let mut all_res: Vec<f32> = per_uv
        .iter()
        .map(|c| c[3])
        .filter(|r| r.is_finite())
        .collect();
    let median = if all_res.is_empty() {
        1.0
    } else {
        let m = all_res.len() / 2;
        *all_res.select_nth_unstable_by(m, f32::total_cmp).1
    }
    .max(1e-4);
    for v in 0..nv {
        let ks = &reference.vertex_uvs[v];
        if ks.is_empty() {
            continue;
        }
        let mut c_min = f32::INFINITY;
        let mut c_min_no_fb = f32::INFINITY;
        let (mut fb_max, mut ncc_min, mut res_max) = (f32::NAN, f32::NAN, f32::NAN);
        for &k in ks {
            let [fb, ncc, tw, res] = per_uv[k as usize];
            let c_fb = if fb.is_finite() {
                (-(fb / params.fb_tolerance).powi(2)).exp()
            } else {
                1.0
            };
            let c_ncc = 1.0 - tw * (1.0 - ncc.max(0.0));
            let c_res = if res.is_finite() {
                1.0 / (1.0 + (res / (params.residual_scale * median)).powi(2))
            } else {
                1.0
            };
            c_min = c_min.min(c_fb * c_ncc * c_res);
            c_min_no_fb = c_min_no_fb.min(c_ncc * c_res);
            fb_max = if fb_max.is_nan() { fb } else { fb_max.max(fb) };
            ncc_min = if ncc_min.is_nan() {
                ncc
            } else {
                ncc_min.min(ncc)
            };
            res_max = if res_max.is_nan() {
                res
            } else {
                res_max.max(res)
            };
        }
        let inside = reg.status[v] == VertexStatus::Inside;
        out.confidence[v] = if inside { c_min.clamp(0.0, 1.0) } else { 0.0 };
        out.without_fb[v] = if inside {
            c_min_no_fb.clamp(0.0, 1.0)
        } else {
            0.0
        };
        out.fb_error[v] = fb_max;
        out.ncc[v] = ncc_min;
        out.residual[v] = res_max;
    }
    out
}

/// A colour for a confidence in [0, 1]: red (0) through yellow (0.5) to green (1).
pub fn confidence_colour(c: f32) -> [f32; 3] {
    let c = if c.is_finite() {
        c.clamp(0.0, 1.0)
    } else {
        0.0
    };
    if c < 0.5 {
        [0.85, 0.15 + 1.4 * c, 0.1]
    } else {
        [0.85 - 1.5 * (c - 0.5), 0.85, 0.1]
    }
}

/// A mesh's UV layout painted with per-vertex confidence (interpolated over each
/// triangle), `size` pixels wide with the aspect `aspect_w × aspect_h`, over a dark
/// background.
pub fn confidence_picture(
    mesh: &crate::mesh::Scan,
    confidence: &[f32],
    aspect_w: usize,
    aspect_h: usize,
    size: usize,
) -> Result<Image> {
    let r = mesh;
    let w = size.max(16);
    let h = ((w as f64 * aspect_h as f64 / aspect_w.max(1) as f64).round() as usize).max(16);
    let raster = crate::uv::rasterise(r.uvs(), r.uv_tris(), w, h)?;
    let mut img = Image::from_planes(w, h, 3, vec![0.12; 3 * w * h]);
    let n = w * h;
    for y in 0..h {
        for x in 0..w {
            let hit = raster.at(x, y);
            if hit.tri == u32::MAX {
                continue;
            }
            let t = r.tris()[hit.tri as usize];
            let c: f32 = (0..3)
                .map(|k| hit.bary[k] * confidence.get(t[k] as usize).copied().unwrap_or(0.0))
                .sum();
            let rgb = confidence_colour(c);
            for (ch, v) in rgb.iter().enumerate() {
                img.data[ch * n + y * w + x] = *v;
            }
        }
    }
    Ok(img)
}
