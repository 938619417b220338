//! Temporal smoothing of a registered sequence: a post-pass that removes frame-to-frame
//! jitter of every vertex without flattening real motion.
//!
//! Each vertex's trajectory is smoothed by confidence-weighted local polynomial regression
//! (a Savitzky-Golay / LOESS filter whose weights are a Gaussian in time times the vertex's
//! confidence in each frame): at frame t, a polynomial of degree 2 in (s − t) is fitted to
//! the frames s within `radius` by weighted least squares, and its value at t is the
//! smoothed position. A quadratic fit reproduces any motion that is locally quadratic in
//! time (constant velocity and acceleration) exactly, so expressions that rise and fall
//! keep their extremes, while independent per-frame errors are averaged down. A frame with
//! low confidence at a vertex gets its value mostly from its neighbours. Near the ends of
//! the sequence, or where weights are too few for a stable quadratic, the degree drops to
//! 1, then 0.

use crate::error::{Error, Result};
use rayon::prelude::*;

/// Parameters of [`smooth_sequence`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct TemporalParams {
    /// σ of the Gaussian time weight, in frames. The default, 1, is the one that keeps the
    /// motion of the 30-frame synthetic sequence (expressions rising and falling over 5–10
    /// frames) while cutting its jitter by 62 % (docs/results.md, "A 30-frame sequence"); captures at
    /// a higher frame rate than their motion can take more.
    pub sigma: f32,
    /// Frames on each side used in a fit (0 = `ceil(2.5 σ)`).
    pub radius: usize,
    /// Polynomial degree of the local fit (0, 1 or 2).
    pub degree: usize,
    /// Smallest weight of a frame, as a share of full confidence (so that a frame whose
    /// confidence is 0 everywhere still counts a little where it is the only one).
    pub confidence_floor: f32,
}

impl Default for TemporalParams {
    fn default() -> Self {
        TemporalParams {
            sigma: 1.0,
            radius: 0,
            degree: 2,
            confidence_floor: 0.01,
        }
    }
}

/// Smooths `frames` (each one position per vertex, all the same length, in sequence
/// order), with optional per-frame per-vertex confidence in [0, 1].
pub fn smooth_sequence(
    frames: &[Vec<[f32; 3]>],
    confidence: Option<&[Vec<f32>]>,
    params: &TemporalParams,
) -> Result<Vec<Vec<[f32; 3]>>> {
    let nt = frames.len();
    if nt == 0 {
        return Ok(Vec::new());
    }
    let nv = frames[0].len();
    if frames.iter().any(|f| f.len() != nv) {
        return Err(Error::invalid(
            "temporal smoothing: frames have different vertex counts",
        ));
    }
    if let Some(c) = confidence {
        if c.len() != nt || c.iter().any(|f| f.len() != nv) {
            return Err(Error::invalid(
                "temporal smoothing: confidence does not match the frames",
            ));
        }
    }
    if !(params.sigma.is_finite() && params.sigma > 0.0) || params.degree > 2 {
        return Err(Error::invalid(format!(
            "temporal smoothing: need σ > 0 and degree ≤ 2, got {params:?}"
        )));
    }
    let radius = if params.radius > 0 {
        params.radius
    } else {
        (2.5 * params.sigma).ceil() as usize
    };
    let floor = params.confidence_floor.clamp(0.0, 1.0);
    // per vertex, all frames: [t][v] → column of the output
    let columns: Vec<Vec<[f32; 3]>> = (0..nv)
        .into_par_iter()
        .map(|v| {
            let mut out = Vec::with_capacity(nt);
            for t in 0..nt {
                let lo = t.saturating_sub(radius);
                let hi = (t + radius).min(nt - 1);
                // weighted moments Σ w s^k (k ≤ 4) and Σ w s^k x (k ≤ 2), s = frame − t
                let mut m = [0.0f64; 5];
                let mut r = [[0.0f64; 3]; 3];
                for (s_idx, frame) in frames.iter().enumerate().take(hi + 1).skip(lo) {
                    let s = s_idx as f64 - t as f64;
                    let c = confidence.map_or(1.0, |c| c[s_idx][v]);
                    let c = if c.is_finite() {
                        c.clamp(0.0, 1.0)
                    } else {
                        0.0
                    };
                    let g = (-(s * s) / (2.0 * (params.sigma as f64).powi(2))).exp();
                    let w = g * (c as f64).max(floor as f64);
                    let p = frame[v];
                    let mut sk = 1.0;
                    for mk in m.iter_mut() {
                        *mk += w * sk;
                        sk *= s;
                    }
                    let mut sk = 1.0;
                    for rk in r.iter_mut() {
                        for d in 0..3 {
                            rk[d] += w * sk * p[d] as f64;
                        }
                        sk *= s;
                    }
                }
                out.push(fit_at_zero(&m, &r, params.degree).unwrap_or(frames[t][v]));
            }
            out
        })
        .collect();
    let mut result = vec![vec![[0.0f32; 3]; nv]; nt];
    for (v, col) in columns.into_iter().enumerate() {
        for (t, p) in col.into_iter().enumerate() {
            result[t][v] = p;
        }
    }
    Ok(result)
}

/// The intercept of the weighted least-squares polynomial of degree ≤ `degree` from the
/// moments `m[k] = Σ w s^k` and `r[k] = Σ w s^k x`, dropping the degree while the normal
/// matrix is ill-conditioned.
fn fit_at_zero(m: &[f64; 5], r: &[[f64; 3]; 3], degree: usize) -> Option<[f32; 3]> {
    for d in (0..=degree).rev() {
        let n = d + 1;
        let a = nalgebra::DMatrix::from_fn(n, n, |i, j| m[i + j]);
        // relative conditioning test on the symmetric positive semi-definite normal matrix
        let eig = a.clone().symmetric_eigen();
        let (mn, mx) = eig
            .eigenvalues
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(a, b), &e| (a.min(e), b.max(e)));
        if mx.is_nan() || mx <= 0.0 || mn < 1e-9 * mx {
            continue;
        }
        let chol = a.cholesky()?;
        let mut out = [0.0f32; 3];
        for (dim, o) in out.iter_mut().enumerate() {
            let b = nalgebra::DVector::from_fn(n, |i, _| r[i][dim]);
            *o = chol.solve(&b)[0] as f32;
        }
        return Some(out);
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn traj(nt: usize, f: impl Fn(f64) -> f64) -> Vec<Vec<[f32; 3]>> {
        (0..nt)
            .map(|t| vec![[f(t as f64) as f32, 0.0, 1.0]])
            .collect()
    }

    #[test]
    fn quadratic_motion_is_kept_exactly_even_at_the_ends() {
        let f = |t: f64| 0.3 * t * t - 2.0 * t + 5.0;
        let frames = traj(12, f);
        let s = smooth_sequence(&frames, None, &TemporalParams::default()).unwrap();
        for (t, fr) in s.iter().enumerate() {
            assert!(
                (fr[0][0] as f64 - f(t as f64)).abs() < 1e-3,
                "{t}: {}",
                fr[0][0]
            );
            assert!((fr[0][2] - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn jitter_is_reduced_and_an_expression_peak_kept() {
        // a smooth expression (10 mm peak over ~10 frames) plus ±0.5 mm alternating jitter
        let clean = |t: f64| 10.0 * (-(t - 15.0).powi(2) / (2.0 * 4.0f64.powi(2))).exp();
        let noisy = traj(30, |t| {
            clean(t)
                + if (t as usize).is_multiple_of(2) {
                    0.5
                } else {
                    -0.5
                } * (1.0 + 0.3 * (t * 1.7).sin())
        });
        let s = smooth_sequence(&noisy, None, &TemporalParams::default()).unwrap();
        let rms = |a: &[Vec<[f32; 3]>]| {
            (a.iter()
                .enumerate()
                .map(|(t, f)| (f[0][0] as f64 - clean(t as f64)).powi(2))
                .sum::<f64>()
                / a.len() as f64)
                .sqrt()
        };
        let (before, after) = (rms(&noisy), rms(&s));
        assert!(after < 0.35 * before, "rms {before} -> {after}");
        // the peak keeps at least 95 % of its height
        assert!(s[15][0][0] > 9.5, "peak {}", s[15][0][0]);
    }

    #[test]
    fn a_low_confidence_outlier_frame_is_replaced_by_its_neighbours() {
        let wide = TemporalParams {
            sigma: 2.0,
            ..Default::default()
        };
        let mut frames = traj(9, |t| t);
        frames[4][0][0] = 30.0; // a registration failure in frame 4
        let mut conf = vec![vec![1.0f32]; 9];
        conf[4][0] = 0.0;
        let s = smooth_sequence(&frames, Some(&conf), &wide).unwrap();
        let with = (s[4][0][0] - 4.0).abs();
        assert!(with < 0.2, "{}", s[4][0][0]);
        // without the confidence the outlier stays partly in place
        let u = smooth_sequence(&frames, None, &wide).unwrap();
        let without = (u[4][0][0] - 4.0).abs();
        assert!(without > 5.0 * with && without > 0.3, "{without} vs {with}");
    }

    #[test]
    fn mismatched_input_is_an_error() {
        let frames = vec![vec![[0.0; 3]; 2], vec![[0.0; 3]; 3]];
        assert!(smooth_sequence(&frames, None, &TemporalParams::default()).is_err());
        let frames = vec![vec![[0.0; 3]; 2]; 2];
        let conf = vec![vec![1.0; 2]];
        assert!(smooth_sequence(&frames, Some(&conf), &TemporalParams::default()).is_err());
        let bad = TemporalParams {
            sigma: f32::NAN,
            ..Default::default()
        };
        assert!(smooth_sequence(&frames, None, &bad).is_err());
        // a single frame comes back unchanged
        let one = vec![vec![[1.0, 2.0, 3.0]]];
        assert_eq!(
            smooth_sequence(&one, None, &TemporalParams::default()).unwrap(),
            one
        );
    }
}
