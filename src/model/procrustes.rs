//! Rigid and similarity alignment of corresponded point sets: generalised Procrustes
//! analysis (GPA) for many sets. The two-set Kabsch / Umeyama solution lives in
//! [`crate::geom::similarity`] and is re-exported here.
//!
//! All positions are `world` space, stored as f32; sums are accumulated in f64.

use crate::error::{Error, Result};
use nalgebra::Vector3;
use rayon::prelude::*;

/// What alignment removes before the shape statistics.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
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

pub use crate::geom::similarity::{fit_similarity, umeyama, Similarity};

fn centroid(p: &[[f32; 3]]) -> Vector3<f64> {
    let mut c = Vector3::zeros();
    for q in p {
        c += Vector3::new(q[0] as f64, q[1] as f64, q[2] as f64);
    }
    c / p.len().max(1) as f64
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
