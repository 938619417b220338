//! Lighting normalisation of images for the flow's data term: a structure-texture
//! decomposition (Wedel et al. 2009, "An improved algorithm for TV-L1 optical flow") and
//! local normalisation (subtract the local mean, divide by the local standard deviation).
//!
//! Both work per channel and return images standardised over the mask to mean
//! [`OUTPUT_MEAN`] and standard deviation [`OUTPUT_STD`], so that the flow's parameters
//! (tuned for intensities in [0, 1]) keep their meaning, and so that a global gain and bias
//! of the input change nothing.

use super::{gaussian_blur_into, Image};
use crate::error::{Error, Result};
use rayon::prelude::*;

/// How the UV maps are normalised before the flow (the output textures are not).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Lighting {
    /// The maps as they are.
    #[default]
    None,
    /// Texture part of a structure-texture decomposition ([`structure_texture`]).
    StructureTexture,
    /// Local normalisation ([`local_normalize`]).
    LocalNorm,
}

impl Lighting {
    /// Name as used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Lighting::None => "none",
            Lighting::StructureTexture => "structure-texture",
            Lighting::LocalNorm => "local-norm",
        }
    }
}

/// Mean of the normalised images over their mask.
pub const OUTPUT_MEAN: f32 = 0.5;
/// Standard deviation of the normalised images over their mask.
pub const OUTPUT_STD: f32 = 0.15;
/// Weight of the structure subtracted from the image (Wedel et al.: 0.95).
pub const STRUCTURE_WEIGHT: f32 = 0.95;
/// ROF fidelity parameter θ of the structure (on the input standardised to unit standard
/// deviation): detail of contrast c (in standard deviations) and radius r pixels is kept
/// in the structure where r > 2θ/c. Wedel et al. use 0.125 on [−1, 1] images (standard
/// deviation about 0.5), i.e. 0.25 here.
pub const ROF_THETA: f32 = 0.25;
/// Chambolle iterations of the structure.
pub const ROF_ITERS: usize = 50;
/// Gaussian σ of local normalisation, as a fraction of the image width (8 texels at 1024).
pub const LOCAL_SIGMA_FRACTION: f32 = 1.0 / 128.0;
/// Local normalisation's ε is (this × the global standard deviation)²: flat regions are
/// not amplified, and a global gain still cancels.
pub const LOCAL_EPS_FRACTION: f32 = 0.1;

/// Mean and standard deviation of `p` over the texels where `mask` > 0.5 (all if `None`).
fn masked_stats(p: &[f32], mask: Option<&[f32]>) -> (f64, f64) {
    let (mut n, mut s, mut ss) = (0.0f64, 0.0f64, 0.0f64);
    for (i, &v) in p.iter().enumerate() {
        if mask.is_none_or(|m| m[i] > 0.5) {
            n += 1.0;
            s += v as f64;
            ss += (v as f64) * (v as f64);
        }
    }
    if n == 0.0 {
        return (0.0, 0.0);
    }
    let m = s / n;
    (m, (ss / n - m * m).max(0.0).sqrt())
}

/// `p` mapped affinely to mean `mean` and standard deviation `std` over the mask (a flat
/// plane goes to `mean`).
fn standardise(p: &mut [f32], mask: Option<&[f32]>, mean: f32, std: f32) {
    let (m, s) = masked_stats(p, mask);
    let k = if s > 1e-12 { std as f64 / s } else { 0.0 };
    p.par_iter_mut()
        .for_each(|v| *v = (mean as f64 + (*v as f64 - m) * k) as f32);
}

fn check(img: &Image, mask: Option<&[f32]>) -> Result<()> {
    if img.is_empty() || img.channels == 0 {
        return Err(Error::invalid("cannot normalise an empty image"));
    }
    if !img.is_finite() {
        return Err(Error::invalid("image has non-finite values"));
    }
    if let Some(m) = mask {
        if m.len() != img.len() {
            return Err(Error::invalid(format!(
                "mask has {} values, the image {}",
                m.len(),
                img.len()
            )));
        }
        if !m.iter().any(|v| *v > 0.5) {
            return Err(Error::invalid("mask is empty: no texel to normalise over"));
        }
    }
    Ok(())
}

/// ROF (total-variation) denoising of one plane, `u = argmin TV(u) + ‖u − f‖²/(2θ)`, by
/// Chambolle's projection algorithm (2004) with step 1/4 and `iters` iterations, into `u`.
/// Forward differences with Neumann borders; three work planes, allocated once.
pub fn rof(f: &[f32], w: usize, h: usize, theta: f32, iters: usize, u: &mut [f32]) {
    let n = w * h;
    assert!(f.len() == n && u.len() == n);
    let tau = 0.25f32;
    let inv_theta = 1.0 / theta;
    let mut px = vec![0.0f32; n];
    let mut py = vec![0.0f32; n];
    let mut d = vec![0.0f32; n];
    for _ in 0..iters {
        // d = div p − f/θ
        d.par_chunks_mut(w).enumerate().for_each(|(y, dr)| {
            let o = y * w;
            for x in 0..w {
                let i = o + x;
                let ax = if x + 1 < w { px[i] } else { 0.0 } - if x > 0 { px[i - 1] } else { 0.0 };
                let ay = if y + 1 < h { py[i] } else { 0.0 } - if y > 0 { py[i - w] } else { 0.0 };
                dr[x] = ax + ay - f[i] * inv_theta;
            }
        });
        // p ← (p + τ∇d) / (1 + τ|∇d|)
        px.par_chunks_mut(w)
            .zip(py.par_chunks_mut(w))
            .enumerate()
            .for_each(|(y, (pxr, pyr))| {
                let o = y * w;
                for x in 0..w {
                    let i = o + x;
                    let gx = if x + 1 < w { d[i + 1] - d[i] } else { 0.0 };
                    let gy = if y + 1 < h { d[i + w] - d[i] } else { 0.0 };
                    let den = 1.0 + tau * (gx * gx + gy * gy).sqrt();
                    pxr[x] = (pxr[x] + tau * gx) / den;
                    pyr[x] = (pyr[x] + tau * gy) / den;
                }
            });
    }
    // u = f − θ div p
    u.par_chunks_mut(w).enumerate().for_each(|(y, ur)| {
        let o = y * w;
        for x in 0..w {
            let i = o + x;
            let ax = if x + 1 < w { px[i] } else { 0.0 } - if x > 0 { px[i - 1] } else { 0.0 };
            let ay = if y + 1 < h { py[i] } else { 0.0 } - if y > 0 { py[i - w] } else { 0.0 };
            ur[x] = f[i] - theta * (ax + ay);
        }
    });
}

/// The texture part of a structure-texture decomposition: per channel, the input is
/// standardised (over `mask`), its structure S is the ROF solution ([`rof`], θ =
/// [`ROF_THETA`], [`ROF_ITERS`] iterations), and the result `I − 0.95·S` is standardised to
/// [`OUTPUT_MEAN`] ± [`OUTPUT_STD`]. Smooth shading goes into S and mostly leaves; fine
/// texture stays.
pub fn structure_texture(img: &Image, mask: Option<&[f32]>) -> Result<Image> {
    check(img, mask)?;
    let (w, h) = (img.width, img.height);
    let mut out = img.clone();
    let mut s = vec![0.0f32; w * h];
    for c in 0..img.channels {
        let p = out.plane_mut(c);
        standardise(p, mask, 0.0, 1.0);
        rof(p, w, h, ROF_THETA, ROF_ITERS, &mut s);
        p.par_iter_mut()
            .zip(&s)
            .for_each(|(v, st)| *v -= STRUCTURE_WEIGHT * st);
        standardise(p, mask, OUTPUT_MEAN, OUTPUT_STD);
    }
    Ok(out)
}

/// Local normalisation, per channel: `(I − μ) / sqrt(σ² + ε)` with μ and σ² the Gaussian
/// (σ = `sigma` texels) weighted mean and variance over the mask (normalised convolution:
/// texels outside the mask do not count), ε = ([`LOCAL_EPS_FRACTION`] × the channel's
/// global standard deviation)², then standardised to [`OUTPUT_MEAN`] ± [`OUTPUT_STD`].
/// Texels with no mask in reach get the mean.
pub fn local_normalize(img: &Image, mask: Option<&[f32]>, sigma: f32) -> Result<Image> {
    check(img, mask)?;
    if !(sigma > 0.0 && sigma.is_finite()) {
        return Err(Error::invalid(format!(
            "local normalisation σ must be positive, got {sigma}"
        )));
    }
    let (w, h) = (img.width, img.height);
    let n = w * h;
    let m: Vec<f32> = match mask {
        Some(m) => m.iter().map(|v| (*v > 0.5) as u8 as f32).collect(),
        None => vec![1.0; n],
    };
    let mut gm = Image::new(w, h, 1);
    gaussian_blur_into(&Image::from_planes(w, h, 1, m.clone()), sigma, &mut gm);
    // planes: m·I and m·I², blurred together
    let mut src = Image::new(w, h, 2);
    let mut blur = Image::new(w, h, 2);
    let mut out = img.clone();
    for c in 0..img.channels {
        let p = img.plane(c);
        let (_, gstd) = masked_stats(p, mask);
        let eps = (LOCAL_EPS_FRACTION as f64 * gstd).powi(2) as f32 + 1e-12;
        {
            let (a, b) = src.data.split_at_mut(n);
            a.par_iter_mut()
                .zip(b.par_iter_mut())
                .zip(p.par_iter().zip(&m))
                .for_each(|((a, b), (v, mv))| {
                    *a = mv * v;
                    *b = mv * v * v;
                });
        }
        gaussian_blur_into(&src, sigma, &mut blur);
        let (bi, bi2) = blur.data.split_at(n);
        out.plane_mut(c)
            .par_iter_mut()
            .enumerate()
            .for_each(|(i, o)| {
                let g = gm.data[i];
                if g < 1e-3 {
                    *o = 0.0;
                    return;
                }
                let mu = bi[i] / g;
                let var = (bi2[i] / g - mu * mu).max(0.0);
                *o = (p[i] - mu) / (var + eps).sqrt();
            });
        standardise(out.plane_mut(c), mask, OUTPUT_MEAN, OUTPUT_STD);
        // texels with no data in reach: the mean
        out.plane_mut(c)
            .par_iter_mut()
            .zip(&gm.data)
            .for_each(|(o, g)| {
                if *g < 1e-3 {
                    *o = OUTPUT_MEAN;
                }
            });
    }
    Ok(out)
}

/// `img` normalised as `lighting` says (a copy for [`Lighting::None`]); local
/// normalisation with σ = [`LOCAL_SIGMA_FRACTION`] × width (at least 1 texel).
pub fn normalize(img: &Image, mask: Option<&[f32]>, lighting: Lighting) -> Result<Image> {
    match lighting {
        Lighting::None => {
            check(img, mask)?;
            Ok(img.clone())
        }
        Lighting::StructureTexture => structure_texture(img, mask),
        Lighting::LocalNorm => local_normalize(
            img,
            mask,
            (LOCAL_SIGMA_FRACTION * img.width as f32).max(1.0),
        ),
    }
}
