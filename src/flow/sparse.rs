//! Sparse correspondences ("matches") and their term in the variational energy, as in Brox
//! and Malik's large displacement optical flow (LDOF):
//!
//! `E_match = β Σ_j ρ_j Σ_k b_jk ψ(|w(x_k) − (q_j − p_j)|²)`
//!
//! with ρ_j the match's weight, ψ the Charbonnier penalty with its own ε (in pixels of the
//! level), and b_jk the footprint weights that spread match j over the pixels x_k around its
//! position p_j (a tent of half-width `match_radius` pixels of each level, normalised to sum
//! 1; half-width 1 is the bilinear stencil). The term acts on every pyramid level, with the
//! positions and displacements scaled to the level.

use crate::error::{Error, Result};

/// One sparse correspondence in texel coordinates of the finest level (x right, y down, pixel centres at integers): the flow at `from` should be `to - from`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Match {
    /// Position in the reference (first) image.
    pub from: [f32; 2],
    /// The corresponding position in the target (second) image.
    pub to: [f32; 2],
    /// Confidence ρ (≥ 0; 0 = ignored), multiplying the match term's weight β.
    pub weight: f32,
}

/// Checks matches against a `w × h` finest level: every coordinate finite and within the
/// image (`[-0.5, w - 0.5] × [-0.5, h - 0.5]`, the texels' extent), every weight finite and
/// non-negative. The error names the first bad match.
pub fn validate_matches(matches: &[Match], w: usize, h: usize) -> Result<()> {
    let (xmax, ymax) = (w as f32 - 0.5, h as f32 - 0.5);
    let inside = |p: [f32; 2]| {
        p[0].is_finite()
            && p[1].is_finite()
            && p[0] >= -0.5
            && p[1] >= -0.5
            && p[0] <= xmax
            && p[1] <= ymax
    };
    for (j, m) in matches.iter().enumerate() {
        if !inside(m.from) || !inside(m.to) {
            return Err(Error::invalid(format!(
                "match {j}: from {:?} → to {:?} is not finite or outside the {w}×{h} image",
                m.from, m.to
            )));
        }
        if !m.weight.is_finite() || m.weight < 0.0 {
            return Err(Error::invalid(format!(
                "match {j}: weight {} is not finite and non-negative",
                m.weight
            )));
        }
    }
    Ok(())
}

/// The matches of one pyramid level, spread onto pixels: one entry per (match, footprint
/// pixel), with the footprint weight times the match weight and the wanted flow in this
/// level's pixels.
#[derive(Clone, Debug, Default)]
pub(crate) struct LevelMatches {
    pub idx: Vec<u32>,
    pub weight: Vec<f32>,
    pub du: Vec<f32>,
    pub dv: Vec<f32>,
}

impl LevelMatches {
    /// Spreads `matches` (finest level `w0 × h0`, already validated) onto a `w × h` level
    /// with a tent footprint of half-width `radius` pixels of the level (at least 1).
    pub fn new(matches: &[Match], w0: usize, h0: usize, w: usize, h: usize, radius: f32) -> Self {
        let mut out = LevelMatches::default();
        let (sx, sy) = (w as f32 / w0 as f32, h as f32 / h0 as f32);
        let r = radius.max(1.0);
        let reach = r.ceil() as i64;
        for m in matches.iter().filter(|m| m.weight > 0.0) {
            let x = ((m.from[0] + 0.5) * sx - 0.5).clamp(0.0, (w - 1) as f32);
            let y = ((m.from[1] + 0.5) * sy - 0.5).clamp(0.0, (h - 1) as f32);
            let (du, dv) = ((m.to[0] - m.from[0]) * sx, (m.to[1] - m.from[1]) * sy);
            let start = out.idx.len();
            let (cx, cy) = (x.floor() as i64, y.floor() as i64);
            let mut sum = 0.0f32;
            for py in (cy - reach + 1).max(0)..=(cy + reach).min(h as i64 - 1) {
                let ty = 1.0 - (py as f32 - y).abs() / r;
                if ty <= 0.0 {
                    continue;
                }
                for px in (cx - reach + 1).max(0)..=(cx + reach).min(w as i64 - 1) {
                    let tx = 1.0 - (px as f32 - x).abs() / r;
                    if tx <= 0.0 {
                        continue;
                    }
                    out.idx.push((py as usize * w + px as usize) as u32);
                    out.weight.push(tx * ty);
                    sum += tx * ty;
                }
            }
            if sum <= 0.0 {
                continue;
            }
            let k = m.weight / sum;
            for b in &mut out.weight[start..] {
                *b *= k;
            }
            out.du.resize(out.idx.len(), du);
            out.dv.resize(out.idx.len(), dv);
        }
        out
    }

    /// Orders the entries by pixel (stably: entries of one pixel keep their order), so
    /// that each row's entries are one run ([`LevelMatches::range`]).
    pub fn sort_by_pixel(&mut self) {
        let mut order: Vec<usize> = (0..self.idx.len()).collect();
        order.sort_by_key(|&k| self.idx[k]);
        let pick = |v: &[f32]| order.iter().map(|&k| v[k]).collect::<Vec<f32>>();
        self.weight = pick(&self.weight);
        self.du = pick(&self.du);
        self.dv = pick(&self.dv);
        self.idx = order.iter().map(|&k| self.idx[k]).collect();
    }

    /// The entries of pixels `lo..hi` (after [`LevelMatches::sort_by_pixel`]).
    pub fn range(&self, lo: usize, hi: usize) -> std::ops::Range<usize> {
        let a = self.idx.partition_point(|&i| (i as usize) < lo);
        let b = self.idx.partition_point(|&i| (i as usize) < hi);
        a..b
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn footprint_weights_sum_to_the_match_weight_and_scale_with_the_level() {
        let m = Match {
            from: [10.3, 20.6],
            to: [14.3, 18.6],
            weight: 2.0,
        };
        for radius in [1.0, 2.0, 3.0] {
            let lm = LevelMatches::new(&[m], 100, 80, 50, 40, radius);
            let s: f32 = lm.weight.iter().sum();
            assert!((s - 2.0).abs() < 1e-5, "sum {s}");
            // displacement (4, −2) at half size
            assert!(lm.du.iter().all(|&d| (d - 2.0).abs() < 1e-6));
            assert!(lm.dv.iter().all(|&d| (d + 1.0).abs() < 1e-6));
            // the weighted centre of the footprint is the scaled position (exact for integer
            // half-widths: the tent is then a sum of unit tents, which reproduce linear
            // functions)
            let (mut cx, mut cy) = (0.0, 0.0);
            for (&i, &b) in lm.idx.iter().zip(&lm.weight) {
                cx += b * (i % 50) as f32 / s;
                cy += b * (i / 50) as f32 / s;
            }
            assert!(
                (cx - 4.9).abs() < 1e-4 && (cy - 10.05).abs() < 1e-4,
                "{cx} {cy}"
            );
        }
        // radius 1 is the bilinear stencil: 4 pixels
        assert_eq!(LevelMatches::new(&[m], 100, 80, 50, 40, 1.0).idx.len(), 4);
    }

    #[test]
    fn bad_matches_are_rejected_with_their_index() {
        let good = Match {
            from: [1.0, 1.0],
            to: [2.0, 2.0],
            weight: 1.0,
        };
        assert!(validate_matches(&[good], 4, 4).is_ok());
        for bad in [
            Match {
                from: [f32::NAN, 1.0],
                ..good
            },
            Match {
                to: [4.0, 1.0],
                ..good
            },
            Match {
                weight: -1.0,
                ..good
            },
            Match {
                weight: f32::INFINITY,
                ..good
            },
        ] {
            let e = validate_matches(&[good, bad], 4, 4)
                .unwrap_err()
                .to_string();
            assert!(e.contains("match 1"), "{e}");
        }
    }
}
