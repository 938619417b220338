//! Rigid and similarity alignment of corresponded point sets: the Kabsch / Umeyama
//! solution for two sets and generalised Procrustes analysis (GPA) for many.
//!
//! All positions are `world` space, stored as f32; sums are accumulated in f64.

use crate::error::{Error, Result};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

/// What alignment removes before the shape statistics.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Align {
    /// Rotation, translation and uniform scale (similarity; generalised Procrustes).
    Procrustes,
    /// Rotation and translation only.
    Rigid,
    /// No alignment: the meshes are used as given.
    None,
}

impl Align {
    /// The name used on the command line and in `summary.json`.
    pub fn name(self) -> &'static str {
        match self {
            Align::Procrustes => "procrustes",
            Align::Rigid => "rigid",
            Align::None => "none",
        }
    }
    /// Parses [`Align::name`].
    pub fn from_name(s: &str) -> Option<Align> {
        match s {
            "procrustes" => Some(Align::Procrustes),
            "rigid" => Some(Align::Rigid),
            "none" => Some(Align::None),
            _ => None,
        }
    }
}

/// `world_from_source(p) = scale · rotation · p + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    pub scale: f64,
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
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

    /// Applies the transform to one point.
    #[inline]
    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        let q = self.apply64(p);
        [q.x as f32, q.y as f32, q.z as f32]
    }

    #[inline]
    fn apply64(&self, p: [f32; 3]) -> Vector3<f64> {
        let v = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        self.rotation * v * self.scale + self.translation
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
}

fn centroid(p: &[[f32; 3]]) -> Vector3<f64> {
    let mut c = Vector3::zeros();
    for q in p {
        c += Vector3::new(q[0] as f64, q[1] as f64, q[2] as f64);
    }
    c / p.len().max(1) as f64
}

/// The transform `T` minimising `Σ |T(src_i) − dst_i|²` over rotations and translations, and
/// uniform scales when `with_scale` (Umeyama 1991; the rotation from the SVD of the 3×3
/// cross-covariance, with the reflection removed).
///
/// ```
/// use uvtrack::model::procrustes::fit_similarity;
/// let a = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
/// let b: Vec<[f32; 3]> = a.iter().map(|p| [2.0 * p[0] + 1.0, 2.0 * p[1], 2.0 * p[2]]).collect();
/// let t = fit_similarity(&a, &b, true).unwrap();
/// assert!((t.scale - 2.0).abs() < 1e-6 && (t.translation.x - 1.0).abs() < 1e-6);
/// ```
///
/// Errors: different point counts, fewer than 3 points, or all points of `src` equal.
pub fn fit_similarity(src: &[[f32; 3]], dst: &[[f32; 3]], with_scale: bool) -> Result<Similarity> {
    if src.len() != dst.len() {
        return Err(Error::invalid(format!(
            "cannot align {} points onto {}",
            src.len(),
            dst.len()
        )));
    }
    if src.len() < 3 {
        return Err(Error::invalid("alignment needs at least 3 points"));
    }
    let cs = centroid(src);
    let cd = centroid(dst);
    let (h, var_src) = src
        .par_chunks(4096)
        .zip(dst.par_chunks(4096))
        .map(|(a, b)| {
            let mut h = Matrix3::<f64>::zeros();
            let mut var = 0.0;
            for (p, q) in a.iter().zip(b) {
                let x = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) - cs;
                let y = Vector3::new(q[0] as f64, q[1] as f64, q[2] as f64) - cd;
                h += y * x.transpose();
                var += x.norm_squared();
            }
            (h, var)
        })
        .reduce(|| (Matrix3::zeros(), 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
    if var_src <= 0.0 || !var_src.is_finite() {
        return Err(Error::invalid(
            "cannot align: all points of the shape coincide",
        ));
    }
    // h = Σ y xᵀ = U S Vᵀ; R = U diag(1, 1, d) Vᵀ maximises tr(Rᵀ h)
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
    Ok(Similarity {
        scale,
        rotation,
        translation,
    })
}

/// Generalised Procrustes analysis settings.
#[derive(Clone, Copy, Debug)]
pub struct GpaOptions {
    pub align: Align,
    /// Iterations at most (default 100).
    pub max_iterations: usize,
    /// Stop when the mean moves by less than this RMS distance relative to its RMS radius
    /// (default 1e-7).
    pub tolerance: f64,
}

impl GpaOptions {
    /// Defaults for `align`.
    pub fn new(align: Align) -> Self {
        GpaOptions {
            align,
            max_iterations: 100,
            tolerance: 1e-7,
        }
    }
}

/// The result of [`generalised_procrustes`].
#[derive(Clone, Debug)]
pub struct Gpa {
    /// Per shape, the transform onto the common frame.
    pub transforms: Vec<Similarity>,
    /// The mean of the aligned shapes.
    pub mean: Vec<[f32; 3]>,
    /// Iterations run (0 for [`Align::None`]).
    pub iterations: usize,
    /// Per shape, RMS distance of the aligned shape to the mean (shape units).
    pub rms_to_mean: Vec<f64>,
}

/// Aligns corresponded shapes to their common mean. The frame is the first shape's: after
/// each iteration the mean is itself aligned onto shape 0 (with the same transform class),
/// so translation, rotation and (for [`Align::Procrustes`]) scale stay those of shape 0 and
/// the mean cannot shrink. Shapes are not modified; apply [`Gpa::transforms`] to align them.
///
/// Errors: no shapes, shapes of different lengths, a degenerate shape.
pub fn generalised_procrustes<S: AsRef<[[f32; 3]]> + Sync>(
    shapes: &[S],
    opts: &GpaOptions,
) -> Result<Gpa> {
    let Some(first) = shapes.first().map(|s| s.as_ref()) else {
        return Err(Error::invalid("alignment needs at least one shape"));
    };
    let nv = first.len();
    if let Some(i) = shapes.iter().position(|s| s.as_ref().len() != nv) {
        return Err(Error::invalid(format!(
            "shape {i} has {} points, shape 0 has {nv}",
            shapes[i].as_ref().len()
        )));
    }
    let with_scale = opts.align == Align::Procrustes;
    let mut transforms = vec![Similarity::identity(); shapes.len()];
    let mut mean = first.to_vec();
    let mut iterations = 0;
    if opts.align != Align::None {
        let radius = rms_radius(first);
        for it in 0..opts.max_iterations.max(1) {
            iterations = it + 1;
            transforms = shapes
                .par_iter()
                .map(|s| fit_similarity(s.as_ref(), &mean, with_scale))
                .collect::<Result<Vec<_>>>()?;
            let mut next = average(shapes, &transforms);
            let pin = fit_similarity(&next, first, with_scale)?;
            pin.apply_all(&mut next);
            let change = rms_distance(&next, &mean);
            mean = next;
            if change <= opts.tolerance * radius {
                break;
            }
        }
        // the transforms onto the final mean
        transforms = shapes
            .par_iter()
            .map(|s| fit_similarity(s.as_ref(), &mean, with_scale))
            .collect::<Result<Vec<_>>>()?;
    }
    let mean = average(shapes, &transforms);
    let rms_to_mean = shapes
        .par_iter()
        .zip(&transforms)
        .map(|(s, t)| {
            let sum: f64 = s
                .as_ref()
                .iter()
                .zip(&mean)
                .map(|(p, m)| dist2(t.apply(*p), *m))
                .sum();
            (sum / nv.max(1) as f64).sqrt()
        })
        .collect();
    Ok(Gpa {
        transforms,
        mean,
        iterations,
        rms_to_mean,
    })
}

fn average<S: AsRef<[[f32; 3]]> + Sync>(shapes: &[S], transforms: &[Similarity]) -> Vec<[f32; 3]> {
    let n = shapes.len() as f64;
    (0..shapes[0].as_ref().len())
        .into_par_iter()
        .map(|v| {
            let mut acc = Vector3::<f64>::zeros();
            for (s, t) in shapes.iter().zip(transforms) {
                acc += t.apply64(s.as_ref()[v]);
            }
            let m = acc / n;
            [m.x as f32, m.y as f32, m.z as f32]
        })
        .collect()
}

fn dist2(a: [f32; 3], b: [f32; 3]) -> f64 {
    (0..3).map(|k| ((a[k] - b[k]) as f64).powi(2)).sum()
}

/// RMS distance between corresponding points.
pub fn rms_distance(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    let s: f64 = a.iter().zip(b).map(|(p, q)| dist2(*p, *q)).sum();
    (s / a.len().max(1) as f64).sqrt()
}

fn rms_radius(p: &[[f32; 3]]) -> f64 {
    let c = centroid(p);
    let s: f64 = p
        .iter()
        .map(|q| (Vector3::new(q[0] as f64, q[1] as f64, q[2] as f64) - c).norm_squared())
        .sum();
    (s / p.len().max(1) as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn cloud(n: usize, seed: u64) -> Vec<[f32; 3]> {
        let mut r = crate::model::Rng::new(seed);
        (0..n)
            .map(|_| {
                [
                    r.normal() as f32 * 50.0,
                    r.normal() as f32 * 30.0,
                    r.normal() as f32 * 20.0,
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
        let a = cloud(50, 1);
        let b: Vec<[f32; 3]> = a.iter().map(|p| [-p[0], p[1], p[2]]).collect();
        let t = fit_similarity(&a, &b, false).unwrap();
        assert!((t.rotation.determinant() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn degenerate_and_mismatched_inputs_are_errors() {
        let a = vec![[1.0, 1.0, 1.0]; 5];
        assert!(fit_similarity(&a, &a, true).is_err());
        assert!(fit_similarity(&a, &a[..4], true).is_err());
    }
}
