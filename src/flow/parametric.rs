//! Global parametric alignment (Baker and Matthews, "Lucas-Kanade 20 years on"): one
//! translation, affine map or homography H from reference texels to target texels, fitted
//! by inverse-compositional Lucas-Kanade, coarse to fine, with data masks on both images
//! and robust (IRLS, Tukey biweight) weights, so that the rigid-ish majority of a face
//! decides the fit and a moving jaw or other non-rigid parts do not drag it.
//!
//! The result is a pre-alignment for the dense flow: [`Parametric::to_flow`] gives
//! `w(x) = H(x) − x` in the [`Flow`] convention `I1(x) ≈ I2(x + w(x))`.
//!
//! Why inverse compositional: the steepest-descent images come from the reference's
//! gradient and the Jacobian at the identity, so the target is only sampled (never
//! differentiated) per iteration. With IRLS and a target mask the Hessian changes every
//! iteration anyway (the weights do), but it is a sum of outer products of precomputed
//! per-pixel vectors, a small cost next to sampling the target.
//!
//! ```
//! use uvtrack::flow::parametric::{align, Motion, ParametricParams};
//! use uvtrack::image::Image;
//! let f = |x: f32, y: f32| 0.5 + 0.2 * (0.21 * x).sin() * (0.17 * y).cos() + 0.1 * (0.05 * (x + y)).sin();
//! let (w, h) = (96, 80);
//! let a = Image::from_planes(w, h, 1, (0..w * h).map(|i| f((i % w) as f32, (i / w) as f32)).collect());
//! let b = Image::from_planes(w, h, 1, (0..w * h).map(|i| f((i % w) as f32 - 3.0, (i / w) as f32 + 2.0)).collect());
//! let r = align(&a, None, &b, None, &ParametricParams::new(Motion::Translation)).unwrap();
//! assert!((r.matrix[0][2] - 3.0).abs() < 0.05 && (r.matrix[1][2] + 2.0).abs() < 0.05);
//! ```

use super::field::Flow;
use super::metrics::PairMoments;
use crate::error::{Error, Result};
use crate::image::{deriv_x, deriv_y, resize, sample_bilinear, Image, Pyramid};
use rayon::prelude::*;

/// The parametric motion models, in order of generality.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Motion {
    /// Two parameters: a shift.
    Translation,
    /// Six parameters: shift, rotation, scale, shear.
    Affine,
    /// Eight parameters: a projective map of the plane.
    Homography,
}

impl Motion {
    /// Number of parameters.
    pub fn dof(self) -> usize {
        match self {
            Motion::Translation => 2,
            Motion::Affine => 6,
            Motion::Homography => 8,
        }
    }

    /// Lower-case name as used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Motion::Translation => "translation",
            Motion::Affine => "affine",
            Motion::Homography => "homography",
        }
    }
}

/// Tukey biweight constant (95 % efficiency under Gaussian noise), in robust standard
/// deviations (1.4826 × median absolute residual).
pub const TUKEY_C: f64 = 4.685;

/// Parameters of [`align`].
#[derive(Clone, Debug)]
pub struct ParametricParams {
    /// The most general model fitted (on the finest levels).
    pub motion: Motion,
    /// Grow the model coarse to fine: translation on the coarsest level, affine on the next,
    /// then `motion` (capped by `motion`). Off: `motion` on every level.
    pub grow: bool,
    /// Pyramid down-sampling factor.
    pub ratio: f32,
    /// Smallest side of the coarsest level (pixels).
    pub min_size: usize,
    /// Levels whose larger side exceeds this are skipped (the fit stops at the first level
    /// at most this large): a global model is well determined from a few hundred thousand
    /// texels. 0 = no limit.
    pub max_side: usize,
    /// Largest number of Gauss-Newton iterations per level.
    pub max_iters: usize,
    /// Convergence: the update moves every image corner by less than this (pixels of the
    /// level).
    pub tolerance: f64,
    /// Exhaustive integer-shift search on the coarsest level (zero-mean normalised
    /// cross-correlation) within this fraction of the images' larger side, before
    /// Lucas-Kanade; 0 = none. Widens the capture range beyond Lucas-Kanade's (about the
    /// blur scale of the coarsest level).
    pub search_fraction: f64,
    /// Robust IRLS weights (Tukey biweight); off = plain least squares.
    pub robust: bool,
}

impl ParametricParams {
    /// Defaults for `motion`: growing model, factor-2 pyramid down to 48 pixels (coarser
    /// levels of a UV map hold too little of the face for the shift search), fit up to
    /// 256-pixel levels (an initial flow for the dense flow needs no more; 0.5 s → 0.2 s a
    /// 1024² scan), 30 iterations a level, 0.01-pixel tolerance, shift search over
    /// ±20 % of the image side on the coarsest level, robust weights.
    pub fn new(motion: Motion) -> Self {
        ParametricParams {
            motion,
            grow: true,
            ratio: 0.5,
            min_size: 48,
            max_side: 256,
            max_iters: 30,
            tolerance: 0.01,
            search_fraction: 0.2,
            robust: true,
        }
    }

    fn validate(&self) -> Result<()> {
        if !(self.ratio > 0.1 && self.ratio < 0.95) {
            return Err(Error::invalid(format!(
                "pyramid ratio must be in (0.1, 0.95), got {}",
                self.ratio
            )));
        }
        if self.min_size < 4 {
            return Err(Error::invalid(format!(
                "min_size must be at least 4, got {}",
                self.min_size
            )));
        }
        if self.tolerance.is_nan() || self.tolerance <= 0.0 {
            return Err(Error::invalid(format!(
                "tolerance must be positive, got {}",
                self.tolerance
            )));
        }
        if !(self.search_fraction >= 0.0 && self.search_fraction <= 0.5) {
            return Err(Error::invalid(format!(
                "search_fraction must be in [0, 0.5], got {}",
                self.search_fraction
            )));
        }
        if self.max_iters == 0 {
            return Err(Error::invalid("max_iters must be at least 1"));
        }
        Ok(())
    }
}

/// A fitted global motion.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Parametric {
    /// The model fitted on the finest level used.
    pub motion: Motion,
    /// Row-major 3×3 map from reference texels to target texels (homogeneous, `[2][2] = 1`).
    pub matrix: [[f64; 3]; 3],
    /// Zero-mean normalised cross-correlation of the reference and the target mapped by
    /// `matrix`, over the texels with data in both, on the finest level used (of the images
    /// as fitted, in grey).
    pub ncc: f64,
    /// The same for the identity map: a fit with `ncc < ncc_identity` made the alignment
    /// worse, and a caller should not use it.
    pub ncc_identity: f64,
    /// Gauss-Newton iterations, all levels.
    pub iterations: usize,
    /// Mean absolute grey residual over the texels with a non-zero robust weight, on the
    /// finest level used, at the final estimate.
    pub residual: f64,
    /// Fraction of the valid texels (inside both masks and the target) with a non-zero
    /// robust weight, at the final estimate.
    pub inliers: f64,
    /// Pyramid levels used.
    pub levels: usize,
    /// Whether the last level met the tolerance within `max_iters`.
    pub converged: bool,
    /// Width of the images fitted.
    pub width: usize,
    /// Height of the images fitted.
    pub height: usize,
}

impl Parametric {
    /// The image of reference texel (x, y) in the target, or `None` where the map sends it
    /// to infinity.
    pub fn apply(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        apply(&self.matrix, x, y)
    }

    /// The flow `w(x) = H(x) − x` on a `width × height` texel grid (texel coordinates of the
    /// images fitted; pass their size). Texels whose image is at infinity (a homography's
    /// horizon, never inside the fitted images) get the flow of the nearest finite texel
    /// in the row, or zero.
    pub fn to_flow(&self, width: usize, height: usize) -> Flow {
        let mut f = Flow::zeros(width, height);
        let m = self.matrix;
        f.u.par_chunks_mut(width.max(1))
            .zip(f.v.par_chunks_mut(width.max(1)))
            .enumerate()
            .for_each(|(y, (ur, vr))| {
                let mut last = (0.0f32, 0.0f32);
                for x in 0..width {
                    if let Some((px, py)) = apply(&m, x as f64, y as f64) {
                        last = ((px - x as f64) as f32, (py - y as f64) as f32);
                    }
                    ur[x] = last.0;
                    vr[x] = last.1;
                }
            });
        f
    }
}

/// The homogeneous map `m` applied to (x, y).
#[inline]
fn apply(m: &[[f64; 3]; 3], x: f64, y: f64) -> Option<(f64, f64)> {
    let d = m[2][0] * x + m[2][1] * y + m[2][2];
    if d.abs() < 1e-12 || !d.is_finite() {
        return None;
    }
    Some((
        (m[0][0] * x + m[0][1] * y + m[0][2]) / d,
        (m[1][0] * x + m[1][1] * y + m[1][2]) / d,
    ))
}

type M3 = [[f64; 3]; 3];

const IDENTITY: M3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

fn mul(a: &M3, b: &M3) -> M3 {
    let mut c = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

fn inv(m: &M3) -> Option<M3> {
    let a = nalgebra::Matrix3::from_fn(|i, j| m[i][j]);
    let b = a.try_inverse()?;
    Some(std::array::from_fn(|i| std::array::from_fn(|j| b[(i, j)])))
}

/// `m` scaled so that `[2][2] = 1`.
fn normalised(m: &M3) -> M3 {
    let s = m[2][2];
    if s.abs() < 1e-15 {
        return *m;
    }
    m.map(|r| r.map(|v| v / s))
}

/// Texel coordinates at a level from finest-level ones: x_l = (x + 0.5)·s − 0.5.
fn level_scale(sx: f64, sy: f64) -> M3 {
    [
        [sx, 0.0, 0.5 * sx - 0.5],
        [0.0, sy, 0.5 * sy - 0.5],
        [0.0, 0.0, 1.0],
    ]
}

/// Pixel → normalised coordinates of a level: centred, the larger half-side = 1 (keeps the
/// Gauss-Newton system well conditioned).
fn normaliser(w: usize, h: usize) -> (M3, f64) {
    let s = 0.5 * w.max(h) as f64;
    let (cx, cy) = (0.5 * (w as f64 - 1.0), 0.5 * (h as f64 - 1.0));
    (
        [
            [1.0 / s, 0.0, -cx / s],
            [0.0, 1.0 / s, -cy / s],
            [0.0, 0.0, 1.0],
        ],
        s,
    )
}

/// The warp of parameter vector `p` (normalised coordinates):
/// `[[1+p0, p2, p4], [p1, 1+p3, p5], [p6, p7, 1]]`; translation uses (p4, p5) only.
fn warp_of(motion: Motion, p: &[f64]) -> M3 {
    match motion {
        Motion::Translation => [[1.0, 0.0, p[0]], [0.0, 1.0, p[1]], [0.0, 0.0, 1.0]],
        Motion::Affine => [
            [1.0 + p[0], p[2], p[4]],
            [p[1], 1.0 + p[3], p[5]],
            [0.0, 0.0, 1.0],
        ],
        Motion::Homography => [
            [1.0 + p[0], p[2], p[4]],
            [p[1], 1.0 + p[3], p[5]],
            [p[6], p[7], 1.0],
        ],
    }
}

/// Steepest-descent vector ∇T·∂W/∂p at the identity, normalised coordinates (x, y) and
/// gradient (gx, gy) with respect to them.
#[inline]
fn steepest(motion: Motion, x: f64, y: f64, gx: f64, gy: f64, out: &mut [f64; 8]) {
    match motion {
        Motion::Translation => {
            out[0] = gx;
            out[1] = gy;
        }
        Motion::Affine | Motion::Homography => {
            out[0] = gx * x;
            out[1] = gy * x;
            out[2] = gx * y;
            out[3] = gy * y;
            out[4] = gx;
            out[5] = gy;
            if motion == Motion::Homography {
                let r = gx * x + gy * y;
                out[6] = -x * r;
                out[7] = -y * r;
            }
        }
    }
}

/// One pyramid level of both images.
struct Level {
    w: usize,
    h: usize,
    t: Vec<f32>,
    tx: Vec<f32>,
    ty: Vec<f32>,
    /// Reference data weight (mask eroded by the derivative stencil's reach).
    wref: Vec<f32>,
    i: Vec<f32>,
    /// Target data weight, or `None` for all ones.
    mi: Option<Vec<f32>>,
}

/// 0/1 weight: mask > 0.5 at every pixel within `r` (Chebyshev distance), border clamped.
fn eroded(m: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let ok: Vec<u8> = m.iter().map(|v| (*v > 0.5) as u8).collect();
    // horizontal then vertical minimum
    let mut tmp = vec![0u8; w * h];
    tmp.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let src = &ok[y * w..(y + 1) * w];
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r).min(w - 1));
            row[x] = src[a..=b].iter().copied().min().unwrap_or(0);
        }
    });
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
        for x in 0..w {
            row[x] = (a..=b).map(|yy| tmp[yy * w + x]).min().unwrap_or(0) as f32;
        }
    });
    out
}

/// Per-row accumulator of the Gauss-Newton system.
#[derive(Clone, Copy)]
struct Acc {
    a: [[f64; 8]; 8],
    b: [f64; 8],
    abs: f64,
    n_in: f64,
    n_valid: f64,
}

impl Acc {
    fn zero() -> Self {
        Acc {
            a: [[0.0; 8]; 8],
            b: [0.0; 8],
            abs: 0.0,
            n_in: 0.0,
            n_valid: 0.0,
        }
    }
    fn add(mut self, o: &Acc) -> Acc {
        for i in 0..8 {
            for j in 0..8 {
                self.a[i][j] += o.a[i][j];
            }
            self.b[i] += o.b[i];
        }
        self.abs += o.abs;
        self.n_in += o.n_in;
        self.n_valid += o.n_valid;
        self
    }
}

/// Checks the inputs of [`align`].
fn check_inputs(
    i1: &Image,
    m1: Option<&[f32]>,
    i2: &Image,
    m2: Option<&[f32]>,
    params: &ParametricParams,
) -> Result<()> {
    params.validate()?;
    if i1.width != i2.width || i1.height != i2.height {
        return Err(Error::invalid(format!(
            "image sizes differ: reference {}×{}, target {}×{}",
            i1.width, i1.height, i2.width, i2.height
        )));
    }
    if i1.channels != i2.channels {
        return Err(Error::invalid(format!(
            "channel counts differ: reference {}, target {}",
            i1.channels, i2.channels
        )));
    }
    if i1.width < 8 || i1.height < 8 || i1.channels == 0 {
        return Err(Error::invalid(format!(
            "images are {}×{}×{}; parametric alignment needs at least 8×8 and one channel",
            i1.width, i1.height, i1.channels
        )));
    }
    if !i1.is_finite() {
        return Err(Error::invalid("reference image has non-finite values"));
    }
    if !i2.is_finite() {
        return Err(Error::invalid("target image has non-finite values"));
    }
    for (name, m) in [("reference", m1), ("target", m2)] {
        if let Some(m) = m {
            if m.len() != i1.len() {
                return Err(Error::invalid(format!(
                    "{name} mask has {} values, the images {}",
                    m.len(),
                    i1.len()
                )));
            }
            if m.iter().any(|v| !v.is_finite()) {
                return Err(Error::invalid(format!("{name} mask has non-finite values")));
            }
            if !m.iter().any(|v| *v > 0.5) {
                return Err(Error::invalid(format!(
                    "{name} mask is empty: no texel carries data"
                )));
            }
        }
    }
    Ok(())
}

/// Fits the global motion from `i1` (reference) to `i2` (target): H with
/// `i1(x) ≈ i2(H(x))`. `m1` and `m2` are optional data masks (one value per texel, > 0.5 =
/// data), on the reference at x and on the target at H(x). Images are compared in grey
/// (the mean of the channels).
pub fn align(
    i1: &Image,
    m1: Option<&[f32]>,
    i2: &Image,
    m2: Option<&[f32]>,
    params: &ParametricParams,
) -> Result<Parametric> {
    check_inputs(i1, m1, i2, m2, params)?;
    let (w0, h0) = (i1.width, i1.height);
    let g1 = i1.to_grey();
    let g2 = i2.to_grey();
    let min_size = params.min_size.min(w0.min(h0));
    let p1 = Pyramid::new(&g1, params.ratio, min_size, 64);
    let p2 = Pyramid::new(&g2, params.ratio, min_size, p1.levels.len());
    let mask_at = |m: Option<&[f32]>, w: usize, h: usize| -> Option<Vec<f32>> {
        m.map(|m| {
            if w == w0 && h == h0 {
                m.to_vec()
            } else {
                resize(&Image::from_planes(w0, h0, 1, m.to_vec()), w, h).data
            }
        })
    };
    // finest level used
    let first = if params.max_side == 0 {
        0
    } else {
        p1.levels
            .iter()
            .position(|l| l.width.max(l.height) <= params.max_side)
            .unwrap_or(p1.levels.len() - 1)
    };
    let nl = p1.levels.len();
    let mut levels: Vec<Option<Level>> = (0..nl).map(|_| None).collect();
    for l in first..nl {
        let (a, b) = (&p1.levels[l], &p2.levels[l]);
        let (w, h) = (a.width, a.height);
        let mut tx = vec![0.0; w * h];
        let mut ty = vec![0.0; w * h];
        deriv_x(&a.data, w, &mut tx);
        deriv_y(&a.data, w, h, &mut ty);
        let wref = match mask_at(m1, w, h) {
            Some(m) => eroded(&m, w, h, 2),
            None => vec![1.0; w * h],
        };
        // derivatives at the image border are one-sided: leave the 2-pixel frame out
        let mut wref = wref;
        for y in 0..h {
            for x in 0..w {
                if x < 2 || y < 2 || x + 2 >= w || y + 2 >= h {
                    wref[y * w + x] = 0.0;
                }
            }
        }
        let mi = mask_at(m2, w, h).map(|m| m.iter().map(|v| (*v > 0.5) as u8 as f32).collect());
        levels[l] = Some(Level {
            w,
            h,
            t: a.data.clone(),
            tx,
            ty,
            wref,
            i: b.data.clone(),
            mi,
        });
    }
    let scale_of = |lv: &Level| (lv.w as f64 / w0 as f64, lv.h as f64 / h0 as f64);
    // H0: finest-level texels → finest-level texels
    let mut h_full = IDENTITY;
    if params.search_fraction > 0.0 {
        let lv = levels[nl - 1].as_ref().expect("coarsest level");
        let r = (params.search_fraction * lv.w.max(lv.h) as f64).ceil() as usize;
        if let Some((dx, dy)) = shift_search(lv, r) {
            let (sx, sy) = scale_of(lv);
            h_full[0][2] = dx as f64 / sx;
            h_full[1][2] = dy as f64 / sy;
        }
    }
    let mut iterations = 0;
    let mut last = Acc::zero();
    let mut converged = false;
    let mut motion = params.motion;
    for l in (first..nl).rev() {
        let lv = levels[l].as_ref().expect("level");
        let k = nl - 1 - l; // 0 on the coarsest level
        motion = if params.grow {
            let grown = match k {
                0 => Motion::Translation,
                1 => Motion::Affine,
                _ => Motion::Homography,
            };
            grown.min(params.motion)
        } else {
            params.motion
        };
        let (sx, sy) = scale_of(lv);
        let s = level_scale(sx, sy);
        let s_inv = inv(&s).expect("scale matrix");
        let (n, nscale) = normaliser(lv.w, lv.h);
        let n_inv = inv(&n).expect("normaliser");
        let mut hn = normalised(&mul(&mul(&n, &mul(&s, &mul(&h_full, &s_inv))), &n_inv));
        let before = hn;
        let (fit, its, conv, acc) = fit_level(lv, motion, &mut hn, nscale, params)?;
        iterations += its;
        converged = conv;
        if !fit {
            hn = before;
        }
        last = acc;
        h_full = normalised(&mul(&s_inv, &mul(&n_inv, &mul(&hn, &mul(&n, &s)))));
    }
    // a homography must keep every texel of the images in front of the horizon
    let corners = [
        (0.0, 0.0),
        (w0 as f64 - 1.0, 0.0),
        (0.0, h0 as f64 - 1.0),
        (w0 as f64 - 1.0, h0 as f64 - 1.0),
    ];
    if corners
        .iter()
        .any(|&(x, y)| h_full[2][0] * x + h_full[2][1] * y + h_full[2][2] <= 0.05)
        || h_full.iter().flatten().any(|v| !v.is_finite())
    {
        return Err(Error::invalid(
            "parametric alignment diverged (the fitted homography folds the image)",
        ));
    }
    // the fit against the identity, in a lighting-blind measure, on the finest level used
    let lv = levels[first].as_ref().expect("finest level");
    let (sx, sy) = scale_of(lv);
    let (s, (n, nscale)) = (level_scale(sx, sy), normaliser(lv.w, lv.h));
    let to_level = |h: &M3| {
        normalised(&mul(
            &mul(&n, &mul(&s, &mul(h, &inv(&s).expect("scale")))),
            &inv(&n).expect("normaliser"),
        ))
    };
    let ncc = ncc_at(lv, &to_level(&h_full), nscale);
    let ncc_identity = ncc_at(lv, &IDENTITY, nscale);
    Ok(Parametric {
        motion,
        matrix: h_full,
        ncc,
        ncc_identity,
        iterations,
        residual: if last.n_in > 0.0 {
            last.abs / last.n_in
        } else {
            0.0
        },
        inliers: if last.n_valid > 0.0 {
            last.n_in / last.n_valid
        } else {
            0.0
        },
        levels: nl - first,
        converged,
        width: w0,
        height: h0,
    })
}

/// Zero-mean normalised cross-correlation of the reference and the target mapped by `hn`
/// (normalised coordinates of the level) over the texels with data in both; 0 when fewer
/// than 16 or flat.
fn ncc_at(lv: &Level, hn: &M3, nscale: f64) -> f64 {
    let mut e = vec![0.0f32; lv.w * lv.h];
    residuals(lv, hn, nscale, &mut e);
    let mut m = PairMoments::default();
    for (i, r) in e.iter().enumerate() {
        if r.is_nan() {
            continue;
        }
        let a = lv.t[i] as f64;
        m.add(a, a + *r as f64);
    }
    if m.n < 16.0 {
        return 0.0;
    }
    m.ncc(1e-12 / m.n).unwrap_or(0.0)
}

/// Integer shift (dx, dy) within ±r maximising the zero-mean normalised cross-correlation
/// of the reference and the shifted target over the texels valid in both; `None` when no
/// shift has enough overlap (a quarter of the reference's valid texels) or texture.
fn shift_search(lv: &Level, r: usize) -> Option<(i64, i64)> {
    let (w, h) = (lv.w as i64, lv.h as i64);
    let r = r as i64;
    let n_ref = lv.wref.iter().filter(|v| **v > 0.0).count() as f64;
    let shifts: Vec<(i64, i64)> = (-r..=r)
        .flat_map(|dy| (-r..=r).map(move |dx| (dx, dy)))
        .collect();
    let score = |&(dx, dy): &(i64, i64)| -> Option<f64> {
        let mut m = PairMoments::default();
        for y in 0..h {
            let yy = y + dy;
            if yy < 0 || yy >= h {
                continue;
            }
            for x in 0..w {
                let xx = x + dx;
                if xx < 0 || xx >= w {
                    continue;
                }
                let i = (y * w + x) as usize;
                let j = (yy * w + xx) as usize;
                if lv.wref[i] <= 0.0 || lv.mi.as_ref().is_some_and(|m| m[j] <= 0.0) {
                    continue;
                }
                m.add(lv.t[i] as f64, lv.i[j] as f64);
            }
        }
        if m.n < 0.25 * n_ref || m.n < 16.0 {
            return None;
        }
        m.ncc(1e-12 / m.n)
    };
    shifts
        .par_iter()
        .filter_map(|s| score(s).map(|c| (c, *s)))
        .max_by(|a, b| {
            a.0.total_cmp(&b.0)
                // ties: the smaller shift
                .then((b.1 .0.abs() + b.1 .1.abs()).cmp(&(a.1 .0.abs() + a.1 .1.abs())))
        })
        .map(|(_, s)| s)
}

/// Robust scale: 1.4826 × the median of |e| over the valid texels (NaN = invalid).
fn robust_sigma(e: &[f32], buf: &mut Vec<f32>) -> f64 {
    buf.clear();
    buf.extend(e.iter().filter(|v| !v.is_nan()).map(|v| v.abs()));
    if buf.is_empty() {
        return 0.0;
    }
    let k = buf.len() / 2;
    let (_, m, _) = buf.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    1.4826 * *m as f64
}

/// Residuals `i2(H x) − i1(x)` at every reference texel with data (NaN where the texel
/// has none, maps outside the target, or lands outside its mask).
fn residuals(lv: &Level, m: &M3, nscale: f64, e: &mut [f32]) {
    let (w, h) = (lv.w, lv.h);
    let (cx, cy) = (0.5 * (w as f64 - 1.0), 0.5 * (h as f64 - 1.0));
    e.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let yn = (y as f64 - cy) / nscale;
        for x in 0..w {
            let i = y * w + x;
            row[x] = f32::NAN;
            if lv.wref[i] <= 0.0 {
                continue;
            }
            let xn = (x as f64 - cx) / nscale;
            let Some((qx, qy)) = apply(m, xn, yn) else {
                continue;
            };
            let (px, py) = (qx * nscale + cx, qy * nscale + cy);
            if !(px >= 0.0 && py >= 0.0 && px <= (w - 1) as f64 && py <= (h - 1) as f64) {
                continue;
            }
            let (pxf, pyf) = (px as f32, py as f32);
            if let Some(mi) = &lv.mi {
                if sample_bilinear(mi, w, h, pxf, pyf) < 0.999 {
                    continue;
                }
            }
            row[x] = sample_bilinear(&lv.i, w, h, pxf, pyf) - lv.t[i];
        }
    });
}

/// Robust cost: the mean of Tukey's ρ over the matched texels (plain least squares, c = ∞:
/// e²/2), and the number of matched texels. Texels that lose their match (outside the
/// target or its mask) drop out, as in Baker and Matthews: a penalty for them would favour
/// the identity over any true motion that moves texels across the border.
fn cost(e: &[f32], c: f64) -> (f64, f64) {
    let (sum, n): (f64, f64) = e
        .par_iter()
        .filter(|v| !v.is_nan())
        .map(|&r| {
            let r = r as f64;
            let v = if c.is_finite() {
                let q = (r / c).clamp(-1.0, 1.0);
                c * c / 6.0 * (1.0 - (1.0 - q * q).powi(3))
            } else {
                0.5 * r * r
            };
            (v, 1.0)
        })
        .reduce(|| (0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
    (sum / n.max(1.0), n)
}

/// Inverse-compositional iterations on one level. `hn` (normalised coordinates) is updated
/// in place. A step that raises the robust cost ([`cost`]) or leaves less than half the
/// reference's texels matched is halved (up to 5 times, then the level stops). The robust scale is re-estimated every 5 accepted steps. Returns
/// (fit usable, iterations, converged, last accumulator).
fn fit_level(
    lv: &Level,
    motion: Motion,
    hn: &mut M3,
    nscale: f64,
    params: &ParametricParams,
) -> Result<(bool, usize, bool, Acc)> {
    let (w, h) = (lv.w, lv.h);
    let np = motion.dof();
    let (cx, cy) = (0.5 * (w as f64 - 1.0), 0.5 * (h as f64 - 1.0));
    let n_ref = lv.wref.iter().filter(|v| **v > 0.0).count() as f64;
    let mut e = vec![f32::NAN; w * h];
    let mut buf: Vec<f32> = Vec::with_capacity(w * h);
    let mut acc = Acc::zero();
    // image corners in normalised coordinates
    let corners = [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)]
        .map(|(a, b): (f64, f64)| (a * cx / nscale, b * cy / nscale));
    let mut c = f64::INFINITY;
    // the last accepted state: warp, its cost, its step
    let mut accepted: Option<(M3, f64, Vec<f64>)> = None;
    let mut halvings = 0;
    let mut n_accepted = 0usize;
    for it in 0..params.max_iters {
        residuals(lv, hn, nscale, &mut e);
        if params.robust && (accepted.is_none() || n_accepted.is_multiple_of(5)) && halvings == 0 {
            c = TUKEY_C * robust_sigma(&e, &mut buf).max(1e-4);
            if let Some(a) = accepted.as_mut() {
                a.1 = f64::INFINITY; // the scale changed: costs are not comparable
            }
        }
        let (cur, n_matched) = cost(&e, c);
        if let Some((h_prev, c_prev, dp_prev)) = &accepted {
            // a step must lower the cost and keep half the reference's texels matched
            if cur > *c_prev || n_matched < 0.5 * n_ref {
                // reject: back to the accepted warp with half the step
                halvings += 1;
                if halvings > 5 {
                    *hn = *h_prev;
                    return Ok((true, it, false, acc));
                }
                let k = 0.5f64.powi(halvings);
                let dp: Vec<f64> = dp_prev.iter().map(|v| v * k).collect();
                let Some(dw_inv) = inv(&warp_of(motion, &dp)) else {
                    *hn = *h_prev;
                    return Ok((true, it, false, acc));
                };
                *hn = normalised(&mul(h_prev, &dw_inv));
                continue;
            }
        }
        halvings = 0;
        n_accepted += 1;
        acc = e
            .par_chunks(w)
            .enumerate()
            .fold(Acc::zero, |mut a, (y, row)| {
                let yn = (y as f64 - cy) / nscale;
                let mut sd = [0.0f64; 8];
                for x in 0..w {
                    let r = row[x];
                    if r.is_nan() {
                        continue;
                    }
                    a.n_valid += 1.0;
                    let r = r as f64;
                    let wt = if c.is_finite() {
                        let q = r / c;
                        if q.abs() >= 1.0 {
                            continue;
                        }
                        (1.0 - q * q).powi(2)
                    } else {
                        1.0
                    };
                    let i = y * w + x;
                    let wt = wt * lv.wref[i] as f64;
                    a.n_in += 1.0;
                    a.abs += r.abs();
                    let xn = (x as f64 - cx) / nscale;
                    let (gx, gy) = (lv.tx[i] as f64 * nscale, lv.ty[i] as f64 * nscale);
                    steepest(motion, xn, yn, gx, gy, &mut sd);
                    for p in 0..np {
                        let ws = wt * sd[p];
                        a.b[p] += ws * r;
                        for q in p..np {
                            a.a[p][q] += ws * sd[q];
                        }
                    }
                }
                a
            })
            .reduce(Acc::zero, |a, b| a.add(&b));
        if acc.n_in < (2 * np) as f64 {
            return Ok((accepted.is_some(), it, false, acc));
        }
        let hess = nalgebra::DMatrix::from_fn(np, np, |i, j| acc.a[i.min(j)][i.max(j)]);
        let rhs = nalgebra::DVector::from_fn(np, |i, _| acc.b[i]);
        let Some(chol) = nalgebra::linalg::Cholesky::new(hess) else {
            if accepted.is_none() {
                return Err(Error::invalid(
                    "parametric alignment: the images have too little texture inside the masks (singular system)",
                ));
            }
            return Ok((true, it, false, acc));
        };
        let dp: Vec<f64> = chol.solve(&rhs).iter().copied().collect();
        if dp.iter().any(|v| !v.is_finite()) {
            return Ok((accepted.is_some(), it, false, acc));
        }
        let dw = warp_of(motion, &dp);
        let Some(dw_inv) = inv(&dw) else {
            return Ok((accepted.is_some(), it, false, acc));
        };
        accepted = Some((*hn, cur, dp));
        *hn = normalised(&mul(hn, &dw_inv));
        // convergence: the largest corner displacement of the update, in level pixels
        let moved = corners
            .iter()
            .map(|&(x, y)| match apply(&dw, x, y) {
                Some((a, b)) => ((a - x).powi(2) + (b - y).powi(2)).sqrt() * nscale,
                None => f64::INFINITY,
            })
            .fold(0.0, f64::max);
        if moved < params.tolerance {
            return Ok((true, it + 1, true, acc));
        }
    }
    Ok((true, params.max_iters, false, acc))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_transfer_round_trips() {
        let h: M3 = [[1.01, 0.02, 3.0], [-0.01, 0.99, -2.0], [1e-5, -2e-5, 1.0]];
        let s = level_scale(0.25, 0.5);
        let si = inv(&s).unwrap();
        let back = normalised(&mul(&si, &mul(&mul(&s, &mul(&h, &si)), &s)));
        for i in 0..3 {
            for j in 0..3 {
                assert!((back[i][j] - h[i][j]).abs() < 1e-12);
            }
        }
        // a translation by t at the finest level is t·s at the level
        let t: M3 = [[1.0, 0.0, 8.0], [0.0, 1.0, -4.0], [0.0, 0.0, 1.0]];
        let tl = mul(&s, &mul(&t, &si));
        assert!((tl[0][2] - 2.0).abs() < 1e-12 && (tl[1][2] + 2.0).abs() < 1e-12);
    }

    #[test]
    fn to_flow_of_a_translation_is_constant() {
        let p = Parametric {
            motion: Motion::Translation,
            matrix: [[1.0, 0.0, 2.5], [0.0, 1.0, -1.0], [0.0, 0.0, 1.0]],
            ncc: 1.0,
            ncc_identity: 0.0,
            iterations: 0,
            residual: 0.0,
            inliers: 1.0,
            levels: 1,
            converged: true,
            width: 5,
            height: 4,
        };
        let f = p.to_flow(5, 4);
        assert!(f.u.iter().all(|u| (*u - 2.5).abs() < 1e-6));
        assert!(f.v.iter().all(|v| (*v + 1.0).abs() < 1e-6));
    }

    #[test]
    fn erosion_shrinks_by_the_radius() {
        let (w, h) = (10, 10);
        let mut m = vec![0.0; w * h];
        for y in 2..8 {
            for x in 2..8 {
                m[y * w + x] = 1.0;
            }
        }
        let e = eroded(&m, w, h, 2);
        let n = e.iter().filter(|v| **v > 0.0).count();
        assert_eq!(n, 4); // 6×6 → 2×2
        assert_eq!(e[4 * w + 4], 1.0);
        assert_eq!(e[3 * w + 3], 0.0);
    }
}
