//! Similarity transforms of `world` space and their least-squares fit to corresponded
//! point sets (Kabsch / Umeyama).
//!
//! Positions are stored as f32; sums are accumulated in f64.

use crate::error::{Error, Result};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

/// `world_from_source(p) = scale · rotation · p + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    pub scale: f64,
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

impl Default for Similarity {
    fn default() -> Self {
        Similarity::identity()
    }
}

impl Similarity {
    /// The identity transform.
    pub fn identity() -> Similarity {
        Similarity {
            scale: 1.0,
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// A pure translation.
    pub fn translation(t: Vector3<f64>) -> Similarity {
        Similarity {
            translation: t,
            ..Similarity::identity()
        }
    }

    /// Applies the transform to one point.
    #[inline]
    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        let q = self.apply64(p);
        [q.x as f32, q.y as f32, q.z as f32]
    }

    /// Applies the transform to one point, in f64.
    #[inline]
    pub fn apply64(&self, p: [f32; 3]) -> Vector3<f64> {
        let v = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        self.rotation * v * self.scale + self.translation
    }

    /// Applies the rotation (no scale, no translation) to a direction.
    #[inline]
    pub fn rotate(&self, n: [f32; 3]) -> [f32; 3] {
        let v = self.rotation * Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
        [v.x as f32, v.y as f32, v.z as f32]
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Similarity {
        let rt = self.rotation.transpose();
        Similarity {
            scale: 1.0 / self.scale,
            rotation: rt,
            translation: -(rt * self.translation) / self.scale,
        }
    }

    /// `self ∘ other` (apply `other` first).
    pub fn compose(&self, other: &Similarity) -> Similarity {
        Similarity {
            scale: self.scale * other.scale,
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation * self.scale + self.translation,
        }
    }

    /// The rotation angle in degrees (0..180).
    pub fn rotation_degrees(&self) -> f64 {
        let c = ((self.rotation.trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
        c.acos().to_degrees()
    }

    /// Applies the transform to every point, in place.
    pub fn apply_all(&self, points: &mut [[f32; 3]]) {
        points.par_iter_mut().for_each(|p| *p = self.apply(*p));
    }

    /// Whether every entry is finite.
    pub fn is_finite(&self) -> bool {
        self.scale.is_finite()
            && self.rotation.iter().all(|x| x.is_finite())
            && self.translation.iter().all(|x| x.is_finite())
    }
}

/// The transform `T` minimising `Σ wᵢ |T(srcᵢ) − dstᵢ|²` over rotations and translations, and
/// uniform scales when `with_scale` (Umeyama 1991; the rotation from the SVD of the 3×3
/// weighted cross-covariance, with the reflection removed). `weights` (one per point, ≥ 0)
/// default to 1.
///
/// ```
/// use uvtrack::geom::umeyama;
/// let a = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
/// let b: Vec<[f32; 3]> = a.iter().map(|p| [2.0 * p[0] + 1.0, 2.0 * p[1], 2.0 * p[2]]).collect();
/// let t = umeyama(&a, &b, None, true).unwrap();
/// assert!((t.scale - 2.0).abs() < 1e-6 && (t.translation.x - 1.0).abs() < 1e-6);
/// ```
///
/// Errors: different point or weight counts, fewer than 3 points (of non-zero weight),
/// negative or non-finite weights, or all (weighted) points of `src` equal.
pub fn umeyama(
    src: &[[f32; 3]],
    dst: &[[f32; 3]],
    weights: Option<&[f64]>,
    with_scale: bool,
) -> Result<Similarity> {
    if src.len() != dst.len() {
        return Err(Error::invalid(format!(
            "cannot align {} points onto {}",
            src.len(),
            dst.len()
        )));
    }
    if let Some(w) = weights {
        if w.len() != src.len() {
            return Err(Error::invalid(format!(
                "alignment has {} weights for {} points",
                w.len(),
                src.len()
            )));
        }
        if let Some(i) = w.iter().position(|x| !(x.is_finite() && *x >= 0.0)) {
            return Err(Error::invalid(format!(
                "alignment weight {i} is {} (must be finite and ≥ 0)",
                w[i]
            )));
        }
    }
    let used = match weights {
        Some(w) => w.iter().filter(|x| **x > 0.0).count(),
        None => src.len(),
    };
    if used < 3 {
        return Err(Error::invalid("alignment needs at least 3 points"));
    }
    let wt = |i: usize| weights.map_or(1.0, |w| w[i]);
    let v64 = |p: [f32; 3]| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    const CHUNK: usize = 4096;
    let (wsum, cs, cd) = src
        .par_chunks(CHUNK)
        .zip(dst.par_chunks(CHUNK))
        .enumerate()
        .map(|(c, (a, b))| {
            let mut acc = (0.0, Vector3::zeros(), Vector3::zeros());
            for (k, (p, q)) in a.iter().zip(b).enumerate() {
                let w = wt(c * CHUNK + k);
                acc.0 += w;
                acc.1 += v64(*p) * w;
                acc.2 += v64(*q) * w;
            }
            acc
        })
        .reduce(
            || (0.0, Vector3::zeros(), Vector3::zeros()),
            |a, b| (a.0 + b.0, a.1 + b.1, a.2 + b.2),
        );
    if wsum <= 0.0 || !wsum.is_finite() {
        return Err(Error::invalid("alignment weights sum to zero"));
    }
    let cs = cs / wsum;
    let cd = cd / wsum;
    let (h, var_src) = src
        .par_chunks(CHUNK)
        .zip(dst.par_chunks(CHUNK))
        .enumerate()
        .map(|(c, (a, b))| {
            let mut h = Matrix3::<f64>::zeros();
            let mut var = 0.0;
            for (k, (p, q)) in a.iter().zip(b).enumerate() {
                let w = wt(c * CHUNK + k);
                let x = v64(*p) - cs;
                let y = v64(*q) - cd;
                h += y * x.transpose() * w;
                var += x.norm_squared() * w;
            }
            (h, var)
        })
        .reduce(|| (Matrix3::zeros(), 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
    if var_src <= 0.0 || !var_src.is_finite() {
        return Err(Error::invalid(
            "cannot align: all points of the shape coincide",
        ));
    }
    // h = Σ w y xᵀ = U S Vᵀ; R = U diag(1, 1, d) Vᵀ maximises tr(Rᵀ h)
    let svd = h.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Err(Error::invalid("alignment: SVD failed"));
    };
    let d = (u * vt).determinant().signum();
    let dm = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d));
    let rotation = u * dm * vt;
    let s = &svd.singular_values;
    let scale = if with_scale {
        (s[0] + s[1] + d * s[2]) / var_src
    } else {
        1.0
    };
    let translation = cd - rotation * cs * scale;
    let t = Similarity {
        scale,
        rotation,
        translation,
    };
    if !t.is_finite() || scale <= 0.0 {
        return Err(Error::invalid(
            "alignment failed: the points do not determine a transform",
        ));
    }
    Ok(t)
}

/// [`umeyama`] with unit weights.
pub fn fit_similarity(src: &[[f32; 3]], dst: &[[f32; 3]], with_scale: bool) -> Result<Similarity> {
    umeyama(src, dst, None, with_scale)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn dist2(a: [f32; 3], b: [f32; 3]) -> f64 {
        (0..3).map(|k| ((a[k] - b[k]) as f64).powi(2)).sum()
    }

    fn cloud(n: usize) -> Vec<[f32; 3]> {
        // a deterministic anisotropic cloud
        (0..n)
            .map(|i| {
                let t = i as f32 * 0.731;
                [
                    50.0 * (t * 1.3).sin(),
                    30.0 * (t * 0.7).cos(),
                    20.0 * (t * 2.1).sin() * (t * 0.3).cos(),
                ]
            })
            .collect()
    }

    #[test]
    fn inverse_and_compose() {
        let t = Similarity {
            scale: 1.7,
            rotation: *Rotation3::from_euler_angles(0.3, -0.2, 1.1).matrix(),
            translation: Vector3::new(1.0, -2.0, 3.0),
        };
        let id = t.compose(&t.inverse());
        assert!((id.rotation - Matrix3::identity()).norm() < 1e-12);
        assert!(id.translation.norm() < 1e-12 && (id.scale - 1.0).abs() < 1e-12);
        let p = [3.0, 4.0, 5.0];
        let q = t.inverse().apply(t.apply(p));
        assert!(dist2(p, q) < 1e-10);
    }

    #[test]
    fn reflection_is_not_returned() {
        // a mirrored cloud: the best proper rotation, det +1
        let a = cloud(50);
        let b: Vec<[f32; 3]> = a.iter().map(|p| [-p[0], p[1], p[2]]).collect();
        let t = fit_similarity(&a, &b, false).unwrap();
        assert!((t.rotation.determinant() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn weights_ignore_outliers_with_zero_weight() {
        let a = cloud(40);
        let t = Similarity {
            scale: 1.3,
            rotation: *Rotation3::from_euler_angles(0.1, 0.4, -0.2).matrix(),
            translation: Vector3::new(5.0, -3.0, 2.0),
        };
        let mut b: Vec<[f32; 3]> = a.iter().map(|p| t.apply(*p)).collect();
        let mut w = vec![1.0; a.len()];
        for k in [3, 17, 29] {
            b[k] = [1000.0, -800.0, 600.0];
            w[k] = 0.0;
        }
        let e = umeyama(&a, &b, Some(&w), true).unwrap();
        assert!((e.scale - 1.3).abs() < 1e-5);
        assert!((e.rotation - t.rotation).norm() < 1e-5);
        assert!((e.translation - t.translation).norm() < 1e-3);
        // without the weights the outliers pull it away
        let e = umeyama(&a, &b, None, true).unwrap();
        assert!((e.translation - t.translation).norm() > 1.0);
    }

    #[test]
    fn degenerate_and_mismatched_inputs_are_errors() {
        let a = vec![[1.0, 1.0, 1.0]; 5];
        assert!(fit_similarity(&a, &a, true).is_err());
        assert!(fit_similarity(&a, &a[..4], true).is_err());
        let c = cloud(5);
        assert!(umeyama(&c, &c, Some(&[1.0, 1.0]), false).is_err());
        assert!(umeyama(&c, &c, Some(&[1.0, 1.0, 0.0, 0.0, 0.0]), false).is_err());
        assert!(umeyama(&c, &c, Some(&[1.0, 1.0, f64::NAN, 1.0, 1.0]), false).is_err());
    }
}
