//! Alignment metrics between a reference and a target warped back onto it.

use super::field::Flow;
use crate::image::{sample_bilinear, Image};

/// Bins of the joint histogram used for mutual information.
pub const MI_BINS: usize = 64;

/// Mutual information in bits between two one-plane images of equal size over the pixels
/// where `mask` (if given) is true, from a `MI_BINS`² joint histogram of values in [0, 1].
pub fn mutual_information(a: &[f32], b: &[f32], mask: Option<&[bool]>) -> f64 {
    let mut joint = vec![0u64; MI_BINS * MI_BINS];
    let bin = |x: f32| ((x.clamp(0.0, 1.0) * MI_BINS as f32) as usize).min(MI_BINS - 1);
    let mut total = 0u64;
    for i in 0..a.len() {
        if mask.is_some_and(|m| !m[i]) {
            continue;
        }
        joint[bin(a[i]) * MI_BINS + bin(b[i])] += 1;
        total += 1;
    }
    if total == 0 {
        return 0.0;
    }
    let mut pa = vec![0f64; MI_BINS];
    let mut pb = vec![0f64; MI_BINS];
    let t = total as f64;
    for i in 0..MI_BINS {
        for j in 0..MI_BINS {
            let p = joint[i * MI_BINS + j] as f64 / t;
            pa[i] += p;
            pb[j] += p;
        }
    }
    let mut mi = 0.0;
    for i in 0..MI_BINS {
        for j in 0..MI_BINS {
            let p = joint[i * MI_BINS + j] as f64 / t;
            if p > 0.0 {
                mi += p * (p / (pa[i] * pb[j])).log2();
            }
        }
    }
    mi
}

/// Normalised cross-correlation of two planes over `mask` (all pixels if `None`).
pub fn ncc(a: &[f32], b: &[f32], mask: Option<&[bool]>) -> f64 {
    let (mut n, mut sa, mut sb) = (0f64, 0f64, 0f64);
    for i in 0..a.len() {
        if mask.is_some_and(|m| !m[i]) {
            continue;
        }
        n += 1.0;
        sa += a[i] as f64;
        sb += b[i] as f64;
    }
    if n < 2.0 {
        return 0.0;
    }
    let (ma, mb) = (sa / n, sb / n);
    let (mut sab, mut saa, mut sbb) = (0f64, 0f64, 0f64);
    for i in 0..a.len() {
        if mask.is_some_and(|m| !m[i]) {
            continue;
        }
        let (x, y) = (a[i] as f64 - ma, b[i] as f64 - mb);
        sab += x * y;
        saa += x * x;
        sbb += y * y;
    }
    if saa <= 0.0 || sbb <= 0.0 {
        return 0.0;
    }
    sab / (saa * sbb).sqrt()
}

/// `target` converted to grey and warped back onto the reference grid by `flow` with
/// bilinear interpolation (the protocol of the MI figures in ANCHORS.md).
pub fn warp_back_grey(target: &Image, flow: &Flow) -> Vec<f32> {
    let g = target.to_grey();
    let (w, h) = (g.width, g.height);
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            out[i] = sample_bilinear(&g.data, w, h, x as f32 + flow.u[i], y as f32 + flow.v[i]);
        }
    }
    out
}

/// Mutual information between grey `reference` and grey `target` warped back by `flow`.
pub fn flow_mutual_information(reference: &Image, target: &Image, flow: &Flow) -> f64 {
    let a = reference.to_grey();
    let b = warp_back_grey(target, flow);
    mutual_information(&a.data, &b, None)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mi_of_an_image_with_itself_is_its_entropy_and_of_noise_near_zero() {
        let a: Vec<f32> = (0..64 * 64).map(|i| (i % 64) as f32 / 64.0).collect();
        // 64 equally likely bins: entropy 6 bits
        assert!((mutual_information(&a, &a, None) - 6.0).abs() < 1e-9);
        let b: Vec<f32> = vec![0.5; a.len()];
        assert!(mutual_information(&a, &b, None).abs() < 1e-12);
    }

    #[test]
    fn ncc_known_values() {
        let a: Vec<f32> = (0..100).map(|i| i as f32).collect();
        let b: Vec<f32> = a.iter().map(|x| 2.0 * x + 1.0).collect();
        let c: Vec<f32> = a.iter().map(|x| -x).collect();
        assert!((ncc(&a, &b, None) - 1.0).abs() < 1e-9);
        assert!((ncc(&a, &c, None) + 1.0).abs() < 1e-9);
    }
}

/// Running sums of paired samples (a, b) for their correlation: count, sums, sums of
/// squares and of products, in f64.
#[derive(Clone, Copy, Debug, Default)]
pub struct PairMoments {
    pub n: f64,
    sa: f64,
    sb: f64,
    saa: f64,
    sbb: f64,
    sab: f64,
}

impl PairMoments {
    /// Adds one pair.
    #[inline]
    pub fn add(&mut self, a: f64, b: f64) {
        self.n += 1.0;
        self.sa += a;
        self.sb += b;
        self.saa += a * a;
        self.sbb += b * b;
        self.sab += a * b;
    }

    /// Population variances of a and of b (0 without samples).
    pub fn variances(&self) -> (f64, f64) {
        if self.n <= 0.0 {
            return (0.0, 0.0);
        }
        let n = self.n;
        (
            (self.saa / n - (self.sa / n).powi(2)).max(0.0),
            (self.sbb / n - (self.sb / n).powi(2)).max(0.0),
        )
    }

    /// Zero-mean normalised cross-correlation in [-1, 1]; `None` when either side's
    /// variance is at most `min_var` (flat) or there are no samples.
    pub fn ncc(&self, min_var: f64) -> Option<f64> {
        let (va, vb) = self.variances();
        if self.n <= 0.0 || va <= min_var || vb <= min_var {
            return None;
        }
        let n = self.n;
        let cov = self.sab / n - self.sa * self.sb / (n * n);
        Some((cov / (va * vb).sqrt()).clamp(-1.0, 1.0))
    }
}

#[cfg(test)]
mod moment_tests {
    use super::PairMoments;

    #[test]
    fn pair_moments_give_the_correlation_of_affinely_related_samples() {
        let mut m = PairMoments::default();
        let mut r = PairMoments::default();
        for i in 0..50 {
            let a = (i as f64 * 0.37).sin();
            m.add(a, 3.0 * a - 1.0);
            r.add(a, -0.5 * a + 2.0);
        }
        assert!((m.ncc(1e-12).unwrap() - 1.0).abs() < 1e-9);
        assert!((r.ncc(1e-12).unwrap() + 1.0).abs() < 1e-9);
        let (va, vb) = m.variances();
        assert!((vb - 9.0 * va).abs() < 1e-9);
        let mut flat = PairMoments::default();
        flat.add(1.0, 2.0);
        flat.add(1.0, 3.0);
        assert_eq!(flat.ncc(1e-12), None);
    }
}
