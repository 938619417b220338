//! Rigid and similarity alignment of a mesh onto a surface: robust point-to-plane ICP from
//! several starting poses.
//!
//! Each iteration pairs a fixed, deterministic sample of the moving mesh's vertices
//! (area-weighted) with their closest points on the fixed surface, drops the pairs that
//! are no counterparts (farther than a bound, normals more than `max_normal_angle_deg`
//! apart, or the closest point on a boundary of the fixed surface: a hole or its rim), trims
//! the worst `trim` of the rest by distance, and solves the linearised point-to-plane
//! problem (rotation as a small rotation vector, translation, and with `scale` a relative
//! scale change) in closed form: a 6×6 (7×7) normal-equation solve. A small point-to-point
//! term keeps the solve well posed where the surface can slide along itself (a plane, a
//! cylinder).
//!
//! Starts: the centroids aligned with no rotation, the four proper rotations that map the
//! principal axes of the moving mesh onto those of the fixed surface (sign flips), and the
//! caller's `init` (from landmarks, say). Every start is run briefly on a coarse sample and
//! scored; the best is refined on the full sample. The score is a truncated RMS over *all*
//! samples (a sample without a compatible pair within the inlier distance counts as the
//! inlier distance), so a pose that matches a small patch very well cannot beat one that
//! matches the whole surface reasonably.

#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::nonminimal_bool)] // snapshot of the geometry branch, replaced on merge

use super::mesh3::{self, MeshRef};
use super::similarity::Similarity;
use super::surface::Surface;
use crate::error::{Error, Result};
use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, SymmetricEigen, Vector3};
use rayon::prelude::*;

/// Weight of the point-to-point term relative to the point-to-plane one.
const POINT_TO_POINT_WEIGHT: f64 = 0.05;
/// The first pairing bound, relative to the moving mesh's bounding-box diagonal.
const INITIAL_BOUND: f64 = 0.25;
/// After each iteration the bound becomes this many times the trimmed RMS (never below
/// the inlier distance).
const BOUND_PER_RMS: f64 = 3.0;

/// Settings of [`align_rigid`].
#[derive(Clone, Debug)]
pub struct RigidParams {
    /// Estimate a uniform scale too (a similarity), for scans in other units.
    pub scale: bool,
    /// Fraction of the compatible pairs dropped as the worst by distance (0.15).
    pub trim: f64,
    /// Pairs whose normals differ by more than this many degrees are dropped (60).
    pub max_normal_angle_deg: f64,
    /// Moving vertices sampled for the refinement (3000).
    pub samples: usize,
    /// Moving vertices sampled to screen the starts (600).
    pub coarse_samples: usize,
    /// Iterations at most for the refinement (50).
    pub max_iterations: usize,
    /// Iterations per start while screening (12).
    pub coarse_iterations: usize,
    /// A sample is an inlier when it has a compatible pair closer than this, relative to
    /// the moving mesh's bounding-box diagonal (0.02: 6 mm on a 300 mm head and shoulders).
    pub inlier_distance: f64,
    /// Stop when an iteration moves the samples by less than this, relative to the
    /// diagonal (1e-6).
    pub tolerance: f64,
    /// Search several starts (true): the centroids and the principal axes, besides
    /// `init`. Without the search only `init` is refined (the identity when there is none).
    pub search: bool,
}

impl Default for RigidParams {
    fn default() -> Self {
        RigidParams {
            scale: false,
            trim: 0.15,
            max_normal_angle_deg: 60.0,
            samples: 3000,
            coarse_samples: 600,
            max_iterations: 50,
            coarse_iterations: 12,
            inlier_distance: 0.02,
            tolerance: 1e-6,
            search: true,
        }
    }
}

impl RigidParams {
    fn check(&self) -> Result<()> {
        let bad = |what: &str| Err(Error::invalid(format!("rigid alignment: {what}")));
        if !(0.0..0.9).contains(&self.trim) {
            return bad("trim must be in [0, 0.9)");
        }
        if !(self.max_normal_angle_deg > 0.0 && self.max_normal_angle_deg <= 180.0) {
            return bad("the normal angle must be in (0, 180] degrees");
        }
        if self.samples < 10 || self.coarse_samples < 10 {
            return bad("at least 10 samples are needed");
        }
        if !(self.inlier_distance > 0.0 && self.inlier_distance.is_finite()) {
            return bad("the inlier distance must be positive");
        }
        if !(self.tolerance >= 0.0) {
            return bad("the tolerance must be ≥ 0");
        }
        Ok(())
    }
}

/// Where an ICP run started.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Start {
    /// The caller's initial transform.
    Init,
    /// The meshes as they are (a capture rig writes every scan in one frame), scale 1.
    AsIs,
    /// Centroids aligned, no rotation.
    Centroids,
    /// Principal axes aligned; the signs of the first two axes (the third follows for a
    /// proper rotation).
    PrincipalAxes { flip1: bool, flip2: bool },
}

impl Start {
    /// A short name: `init`, `as-is`, `centroids`, `axes++`, `axes+-`, `axes-+`, `axes--`.
    pub fn name(&self) -> String {
        match self {
            Start::Init => "init".into(),
            Start::AsIs => "as-is".into(),
            Start::Centroids => "centroids".into(),
            Start::PrincipalAxes { flip1, flip2 } => format!(
                "axes{}{}",
                if *flip1 { '-' } else { '+' },
                if *flip2 { '-' } else { '+' }
            ),
        }
    }
}

/// How one start fared in the screening.
#[derive(Clone, Debug)]
pub struct StartScore {
    pub start: Start,
    /// The truncated RMS after the screening iterations (see [`RigidFit::score`]).
    pub score: f64,
    pub inlier_fraction: f64,
}

/// The result of [`align_rigid`].
#[derive(Clone, Debug)]
pub struct RigidFit {
    /// `fixed_from_moving`: apply to the moving mesh to put it on the fixed surface.
    pub transform: Similarity,
    /// RMS distance of the pairs kept in the last iteration (compatible, within the
    /// bound, after trimming), in the fixed surface's units; `f64::INFINITY` when no pair
    /// was kept (no overlap at all).
    pub rms: f64,
    /// The number of those pairs (0: no overlap; the transform is then the start's).
    pub pairs: usize,
    /// Fraction of the moving samples with a compatible pair (normals within the angle,
    /// not on a boundary of the fixed surface) closer than [`RigidFit::inlier_distance`]:
    /// near 1 when the moving mesh lies wholly on the fixed surface, near 0 for another
    /// object or no overlap.
    pub inlier_fraction: f64,
    /// RMS over every moving sample of its pair distance, truncated at the inlier distance
    /// (samples without a compatible pair count as the inlier distance). The starts are
    /// ranked by it. 0 for a perfect fit; the inlier distance for no overlap.
    pub score: f64,
    /// The absolute inlier distance (the parameter times the moving mesh's diagonal).
    pub inlier_distance: f64,
    /// Iterations of the winning start's refinement.
    pub iterations: usize,
    /// The start that won.
    pub start: Start,
    /// Every start's screening score, in the order tried.
    pub starts: Vec<StartScore>,
}

/// A moving sample: position and unit normal on the moving mesh.
#[derive(Clone, Copy)]
struct Sample {
    p: [f32; 3],
    n: [f32; 3],
}

/// A pair of one iteration.
#[derive(Clone, Copy, Default)]
struct Pair {
    /// The transformed sample.
    x: [f32; 3],
    /// Its closest point and the normal there.
    q: [f32; 3],
    n: [f32; 3],
    /// Distance; `f32::INFINITY` when the pair is not compatible.
    d: f32,
}

/// Aligns `moving` (the reference mesh) onto `fixed` (a scan's surface): see the module
/// documentation. `init`, when given, is tried as one of the starts.
///
/// A surface that the moving mesh does not overlap at all is no error: the fit says so by
/// its figures (no pairs, inlier fraction 0, score equal to the inlier distance).
///
/// Errors: invalid parameters, a mesh without any triangle of non-zero area, a
/// non-finite `init`.
pub fn align_rigid(
    moving: MeshRef,
    fixed: &Surface,
    init: Option<Similarity>,
    params: &RigidParams,
) -> Result<RigidFit> {
    params.check()?;
    let samples = sample_vertices(moving, params.samples)?;
    let diag = mesh3::used_diagonal(moving);
    if !(diag > 0.0) {
        return Err(Error::invalid(
            "rigid alignment: the moving mesh has no extent",
        ));
    }
    let coarse: Vec<Sample> = {
        let step = (samples.len() / params.coarse_samples.max(1)).max(1);
        samples.iter().step_by(step).copied().collect()
    };
    let cos_max = params.max_normal_angle_deg.to_radians().cos() as f32;
    let inlier = params.inlier_distance * diag;
    let ctx = Ctx {
        fixed,
        cos_max,
        trim: params.trim,
        scale: params.scale,
        inlier,
        diag,
        tolerance: params.tolerance * diag,
    };

    let mut starts: Vec<(Start, Similarity)> = Vec::new();
    if let Some(t) = init {
        if !t.is_finite() || t.scale <= 0.0 {
            return Err(Error::invalid(
                "rigid alignment: the initial transform is not finite",
            ));
        }
        starts.push((Start::Init, t));
    }
    let fixed_frame = Frame::of(fixed.mesh())?;
    let moving_frame = Frame::of(moving)?;
    let s0 = if params.scale {
        (fixed_frame.spread / moving_frame.spread).sqrt()
    } else {
        1.0
    };
    let place = |rotation: Matrix3<f64>| Similarity {
        scale: s0,
        rotation,
        translation: fixed_frame.centroid - rotation * moving_frame.centroid * s0,
    };
    if params.search {
        // as they are first: scans of one session share the rig's frame, and where a scan
        // shows only part of what the reference shows (no neck, no back of the head) the
        // centroids and principal axes of the two differ while this start does not
        starts.push((Start::AsIs, Similarity::identity()));
        starts.push((Start::Centroids, place(Matrix3::identity())));
        for (flip1, flip2) in [(false, false), (false, true), (true, false), (true, true)] {
            let d1 = if flip1 { -1.0 } else { 1.0 };
            let d2 = if flip2 { -1.0 } else { 1.0 };
            let mut r = fixed_frame.axes
                * Matrix3::from_diagonal(&Vector3::new(d1, d2, 1.0))
                * moving_frame.axes.transpose();
            if r.determinant() < 0.0 {
                r = fixed_frame.axes
                    * Matrix3::from_diagonal(&Vector3::new(d1, d2, -1.0))
                    * moving_frame.axes.transpose();
            }
            starts.push((Start::PrincipalAxes { flip1, flip2 }, place(r)));
        }
    }

    if starts.is_empty() {
        starts.push((Start::Init, Similarity::identity()));
    }
    let mut pairs = Vec::with_capacity(samples.len());
    let mut scored = Vec::with_capacity(starts.len());
    let mut best: Option<(f64, Start, Similarity)> = None;
    // the fixed surface's vertices, a few thousand, for the reverse half of the score
    let fixed_mesh = fixed.mesh();
    let back_step = (fixed_mesh.positions.len() / params.coarse_samples.max(1)).max(1);
    let back: Vec<[f64; 3]> = fixed_mesh
        .positions
        .iter()
        .step_by(back_step)
        .map(|p| p.map(f64::from))
        .collect();
    // the moving mesh's surface, indexed once for every start's reverse score
    let moving_surface = if back.is_empty() {
        None
    } else {
        Surface::from_mesh(moving).ok()
    };
    for (start, t0) in &starts {
        let run = ctx.run(&coarse, *t0, params.coarse_iterations, &mut pairs);
        let (fwd, frac) = ctx.score(&coarse, &run.transform, &mut pairs);
        // two-sided: a pose that covers only part of the scan (a reference shrunk into it,
        // slid along it) leaves the rest of the scan far from the reference, which the
        // one-sided score, over the reference's samples, cannot see when the scan shows
        // less than the reference
        let rev = reverse_score(moving_surface.as_ref(), &run.transform, &back, inlier);
        let score = (0.5 * (fwd * fwd + rev * rev)).sqrt();
        scored.push(StartScore {
            start: *start,
            score,
            inlier_fraction: frac,
        });
        if best.as_ref().is_none_or(|b| score < b.0) {
            best = Some((score, *start, run.transform));
        }
    }
    let Some((_, start, t)) = best else {
        return Err(Error::invalid("rigid alignment: no start"));
    };
    let run = ctx.run(&samples, t, params.max_iterations, &mut pairs);
    let (score, inlier_fraction) = ctx.score(&samples, &run.transform, &mut pairs);
    Ok(RigidFit {
        transform: run.transform,
        rms: run.rms,
        pairs: run.kept,
        inlier_fraction,
        score,
        inlier_distance: inlier,
        iterations: run.iterations,
        start,
        starts: scored,
    })
}

/// Centroid, principal axes (columns, by decreasing variance) and total variance of a
/// mesh's surface (area-weighted over its triangles' centroids and corners).
struct Frame {
    centroid: Vector3<f64>,
    axes: Matrix3<f64>,
    spread: f64,
}

impl Frame {
    fn of(m: MeshRef) -> Result<Frame> {
        let mut w = 0.0;
        let mut c = Vector3::zeros();
        let mut s = Matrix3::zeros();
        let v = |p: [f32; 3]| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        for (f, t) in m.tris.iter().enumerate() {
            let p = m.corners(f);
            if !mesh3::is_proper(*t, p) {
                continue;
            }
            let a = 0.5 * mesh3::norm(mesh3::area_vector2(p[0], p[1], p[2]));
            let (p0, p1, p2) = (v(p[0]), v(p[1]), v(p[2]));
            // the exact second moment of a uniform triangle: (Σ pᵢpᵢᵀ + (Σpᵢ)(Σpᵢ)ᵀ) / 12
            let sum = p0 + p1 + p2;
            c += sum * (a / 3.0);
            s += (p0 * p0.transpose()
                + p1 * p1.transpose()
                + p2 * p2.transpose()
                + sum * sum.transpose())
                * (a / 12.0);
            w += a;
        }
        if !(w > 0.0) {
            return Err(Error::invalid(
                "rigid alignment: a mesh has no triangle of non-zero area",
            ));
        }
        let c = c / w;
        let cov = s / w - c * c.transpose();
        let eig = SymmetricEigen::new(cov);
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let axes = Matrix3::from_columns(&order.map(|k| eig.eigenvectors.column(k).into_owned()));
        Ok(Frame {
            centroid: c,
            axes,
            spread: cov.trace().max(f64::MIN_POSITIVE),
        })
    }
}

/// `n` vertices of the mesh picked by systematic sampling over their areas (each vertex
/// owns a third of its proper triangles), in vertex order: deterministic, denser where the
/// surface is larger, never an isolated vertex. Fewer when the mesh has fewer vertices.
fn sample_vertices(m: MeshRef, n: usize) -> Result<Vec<Sample>> {
    let (areas, total) = mesh3::vertex_areas(m);
    if !(total > 0.0) {
        return Err(Error::invalid(
            "rigid alignment: the moving mesh has no triangle of non-zero area",
        ));
    }
    let weld = mesh3::weld_by_position(m.positions);
    let normals = mesh3::vertex_normals(m, &weld);
    let step = total / n as f64;
    let mut out = Vec::with_capacity(n);
    let mut acc = 0.0;
    let mut next = 0.5 * step;
    for (i, a) in areas.iter().enumerate() {
        if *a <= 0.0 {
            continue;
        }
        acc += a;
        if acc >= next {
            out.push(Sample {
                p: m.positions[i],
                n: normals[i],
            });
            // one sample per vertex at most
            while next <= acc {
                next += step;
            }
        }
    }
    Ok(out)
}

struct Ctx<'a> {
    fixed: &'a Surface,
    cos_max: f32,
    trim: f64,
    scale: bool,
    inlier: f64,
    diag: f64,
    tolerance: f64,
}

struct Run {
    transform: Similarity,
    rms: f64,
    kept: usize,
    iterations: usize,
}

impl Ctx<'_> {
    /// Pairs every sample under `t` with its closest compatible point within `bound`.
    fn pair(&self, samples: &[Sample], t: &Similarity, bound: f64, pairs: &mut Vec<Pair>) {
        let bound = bound as f32;
        samples
            .par_iter()
            .map(|s| {
                let x = t.apply(s.p);
                let nx = t.rotate(s.n);
                match self.fixed.project(x, bound) {
                    Some(h) if !h.on_boundary && mesh3::dot32(nx, h.normal) >= self.cos_max => {
                        Pair {
                            x,
                            q: h.point,
                            n: h.normal,
                            d: h.distance,
                        }
                    }
                    _ => Pair {
                        x,
                        d: f32::INFINITY,
                        ..Pair::default()
                    },
                }
            })
            .collect_into_vec(pairs);
    }

    /// ICP from `t` for at most `iterations` iterations.
    fn run(
        &self,
        samples: &[Sample],
        mut t: Similarity,
        iterations: usize,
        pairs: &mut Vec<Pair>,
    ) -> Run {
        let mut bound = INITIAL_BOUND * self.diag;
        let mut rms = f64::INFINITY;
        let mut kept = 0;
        let mut done = 0;
        let mut dists: Vec<f32> = Vec::with_capacity(samples.len());
        for it in 0..iterations.max(1) {
            done = it + 1;
            self.pair(samples, &t, bound, pairs);
            dists.clear();
            dists.extend(pairs.iter().map(|p| p.d).filter(|d| d.is_finite()));
            if dists.len() < 6 {
                kept = dists.len();
                if kept > 0 {
                    let s: f64 = dists.iter().map(|d| (*d as f64).powi(2)).sum();
                    rms = (s / kept as f64).sqrt();
                }
                break;
            }
            let keep =
                (((1.0 - self.trim) * dists.len() as f64).ceil() as usize).clamp(6, dists.len());
            let (_, cut, _) = dists.select_nth_unstable_by(keep - 1, |a, b| a.total_cmp(b));
            let cut = *cut;
            let Some((step, r, k)) = self.solve(pairs, cut) else {
                break;
            };
            rms = r;
            kept = k;
            t = step.compose(&t);
            bound = (BOUND_PER_RMS * rms).max(self.inlier).min(bound);
            // the largest displacement of a sample of the moving mesh's extent
            let moved = step_size(&step, pairs);
            if moved <= self.tolerance {
                break;
            }
        }
        Run {
            transform: t,
            rms,
            kept,
            iterations: done,
        }
    }

    /// The linearised point-to-plane step over the compatible pairs with `d ≤ cut`: the
    /// increment (about the kept pairs' centroid), the RMS distance of those pairs and
    /// their number. `None` when the normal equations are singular.
    fn solve(&self, pairs: &[Pair], cut: f32) -> Option<(Similarity, f64, usize)> {
        let v = |p: [f32; 3]| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        let mut c = Vector3::zeros();
        let mut k = 0usize;
        let mut sum_d2 = 0.0;
        for p in pairs.iter().filter(|p| p.d <= cut) {
            c += v(p.x);
            k += 1;
            sum_d2 += (p.d as f64).powi(2);
        }
        if k < 6 {
            return None;
        }
        c /= k as f64;
        // unknowns δ = (ω, t, σ); residual of a pair after the step ≈ r + J δ
        let mut h = SMatrix::<f64, 7, 7>::zeros();
        let mut g = SVector::<f64, 7>::zeros();
        let mut add = |j: SVector<f64, 7>, r: f64, w: f64| {
            h += j * j.transpose() * w;
            g += j * (r * w);
        };
        for pr in pairs.iter().filter(|p| p.d <= cut) {
            let x = v(pr.x);
            let q = v(pr.q);
            let n = v(pr.n);
            let p = x - c;
            let pn = p.cross(&n);
            let j =
                SVector::<f64, 7>::from_column_slice(&[pn.x, pn.y, pn.z, n.x, n.y, n.z, n.dot(&p)]);
            add(j, n.dot(&(x - q)), 1.0);
            // point to point, one row per axis: d/dω (ω × p) = −[p]×
            let r3 = x - q;
            for (a, e) in [Vector3::x(), Vector3::y(), Vector3::z()]
                .iter()
                .enumerate()
            {
                let pe = p.cross(e);
                let j =
                    SVector::<f64, 7>::from_column_slice(&[pe.x, pe.y, pe.z, e.x, e.y, e.z, p[a]]);
                add(j, r3[a], POINT_TO_POINT_WEIGHT);
            }
        }
        let delta = if self.scale {
            let ch = h.cholesky()?;
            ch.solve(&-g)
        } else {
            let h6 = h.fixed_view::<6, 6>(0, 0).into_owned();
            let g6 = g.fixed_rows::<6>(0).into_owned();
            let ch = h6.cholesky()?;
            let d6 = ch.solve(&-g6);
            let mut d = SVector::<f64, 7>::zeros();
            d.fixed_rows_mut::<6>(0).copy_from(&d6);
            d
        };
        if !delta.iter().all(|x| x.is_finite()) {
            return None;
        }
        let omega = Vector3::new(delta[0], delta[1], delta[2]);
        let trans = Vector3::new(delta[3], delta[4], delta[5]);
        let scale = (1.0 + delta[6]).max(0.5);
        let rot = *Rotation3::from_scaled_axis(omega).matrix();
        // y ↦ c + scale · rot · (y − c) + trans
        let step = Similarity {
            scale,
            rotation: rot,
            translation: c + trans - rot * c * scale,
        };
        Some((step, (sum_d2 / k as f64).sqrt(), k))
    }

    /// The truncated RMS and the inlier fraction of `t` over `samples`.
    fn score(&self, samples: &[Sample], t: &Similarity, pairs: &mut Vec<Pair>) -> (f64, f64) {
        self.pair(samples, t, self.inlier, pairs);
        let cap = self.inlier;
        let mut sum = 0.0;
        let mut inl = 0usize;
        for p in pairs.iter() {
            let d = p.d as f64;
            if d <= cap {
                sum += d * d;
                inl += 1;
            } else {
                sum += cap * cap;
            }
        }
        let n = samples.len().max(1) as f64;
        ((sum / n).sqrt(), inl as f64 / n)
    }
}

/// The truncated RMS distance (at `cap`) from the points `back` (of the fixed surface) to
/// the moving mesh (its `surface`, unmoved) under `t`: the reverse half of a start's score.
/// Distances scale with a similarity, d(p, t(M)) = s · d(t⁻¹(p), M), so one index of the
/// unmoved mesh serves every start (it was built per start, of the moved mesh: a tenth of
/// a second a scan).
fn reverse_score(surface: Option<&Surface>, t: &Similarity, back: &[[f64; 3]], cap: f64) -> f64 {
    if back.is_empty() {
        return 0.0;
    }
    let Some(surface) = surface else {
        return cap;
    };
    if !t.is_finite() || !(t.scale > 0.0) {
        return cap;
    }
    let inv = t.inverse();
    let sum: f64 = back
        .par_iter()
        .map(|p| {
            let q = inv.scale * (inv.rotation * Vector3::new(p[0], p[1], p[2])) + inv.translation;
            let (_, _, d) = surface.closest([q.x, q.y, q.z]);
            (t.scale * d).min(cap).powi(2)
        })
        .sum();
    (sum / back.len() as f64).sqrt()
}

/// The largest distance a kept pair's point moves under `step`.
fn step_size(step: &Similarity, pairs: &[Pair]) -> f64 {
    pairs
        .iter()
        .filter(|p| p.d.is_finite())
        .map(|p| {
            let x = Vector3::new(p.x[0] as f64, p.x[1] as f64, p.x[2] as f64);
            (step.apply64(p.x) - x).norm()
        })
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bumpy open sheet of n×n squares (z a smooth function of x and y).
    fn sheet(n: usize) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let mut p = Vec::new();
        for j in 0..=n {
            for i in 0..=n {
                let (x, y) = (i as f32, j as f32);
                p.push([x, y, (0.5 * x).sin() * (0.3 * y).cos()]);
            }
        }
        (p, mesh3::grid_tris(n + 1, n + 1, &[]))
    }

    #[test]
    fn reverse_score_from_the_unmoved_index_is_the_moved_mesh_s() {
        let (p, t) = sheet(12);
        let mesh = MeshRef::new(&p, &t).unwrap();
        let unmoved = Surface::from_mesh(mesh).unwrap();
        // points around the sheet, some beyond the cap
        let back: Vec<[f64; 3]> = (0..200)
            .map(|k| {
                let k = k as f64;
                [
                    (k * 0.37) % 16.0 - 2.0,
                    (k * 0.61) % 15.0 - 1.0,
                    (k * 0.23).sin() * 3.0,
                ]
            })
            .collect();
        let cap = 2.0;
        for (deg, axis, scale, shift) in [
            (0.0, [0.0, 0.0, 1.0], 1.0, [0.0, 0.0, 0.0]),
            (25.0, [0.3, 1.0, 0.2], 1.0, [1.5, -0.5, 0.7]),
            (-40.0, [1.0, 0.0, 0.4], 0.8, [-2.0, 3.0, 0.0]),
            (10.0, [0.0, 1.0, 0.0], 1.25, [0.0, 0.0, -1.0]),
        ] {
            let r = Rotation3::from_axis_angle(
                &nalgebra::Unit::new_normalize(Vector3::from(axis)),
                f64::to_radians(deg),
            );
            let s = Similarity {
                scale,
                rotation: *r.matrix(),
                translation: Vector3::from(shift),
            };
            let moved: Vec<[f32; 3]> = p.iter().map(|q| s.apply(*q)).collect();
            let direct = Surface::from_mesh(MeshRef::new(&moved, &t).unwrap()).unwrap();
            let expect = {
                let sum: f64 = back
                    .iter()
                    .map(|q| direct.closest(*q).2.min(cap).powi(2))
                    .sum();
                (sum / back.len() as f64).sqrt()
            };
            let got = reverse_score(Some(&unmoved), &s, &back, cap);
            assert!(
                (got - expect).abs() < 1e-4 * expect.max(1.0),
                "{deg}° ×{scale}: {got} against {expect}"
            );
            assert!(got > 0.05, "the points are off the sheet: {got}");
        }
        // no index: the cap; no points: zero; a degenerate similarity: the cap
        assert_eq!(
            reverse_score(None, &Similarity::identity(), &back, cap),
            cap
        );
        assert_eq!(
            reverse_score(Some(&unmoved), &Similarity::identity(), &[], cap),
            0.0
        );
        let flat = Similarity {
            scale: 0.0,
            ..Similarity::identity()
        };
        assert_eq!(reverse_score(Some(&unmoved), &flat, &back, cap), cap);
    }
}
