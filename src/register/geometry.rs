//! The geometric stages of a registration: the rigid (or similarity) alignment of the
//! reference to a scan in 3D, from landmarks when there are any and by robust ICP from
//! several starts ([`crate::geom::align_rigid`]), then the non-rigid fit of the reference's
//! surface to the scan ([`crate::geom::fit_nonrigid`]). They give the coarse
//! correspondence that the texture flow then corrects along the surface, and the figures by
//! which a scan that does not match the reference is refused.

use crate::error::{Error, Result};
use crate::geom::{
    align_rigid, fit_nonrigid, umeyama, Correspondence, MeshRef, NonRigidParams, RigidParams,
    Similarity, Surface,
};
use crate::mesh::Scan;
use std::time::Instant;

/// Settings of the geometric stages.
#[derive(Clone, Debug)]
pub struct GeometryConfig {
    pub rigid: RigidParams,
    pub nonrigid: NonRigidParams,
    /// Weight of a landmark in the non-rigid fit, relative to a closest-point pair.
    pub landmark_weight: f64,
}

impl Default for GeometryConfig {
    fn default() -> Self {
        GeometryConfig {
            rigid: RigidParams::default(),
            nonrigid: NonRigidParams::default(),
            landmark_weight: GEOMETRY_LANDMARK_WEIGHT,
        }
    }
}

/// Weight of one landmark in the non-rigid fit (a closest-point pair weighs 1): a few
/// dozen landmarks among thousands of pairs must count, without letting their noise
/// (about 0.5 mm) crease the surface.
pub const GEOMETRY_LANDMARK_WEIGHT: f64 = 20.0;

/// Least share of the reference's samples that must find a compatible scan point within
/// the inlier distance after the rigid alignment: below, the scan does not show enough of
/// what the reference shows (no overlap, or another object).
pub const MIN_RIGID_INLIERS: f64 = 0.35;

/// Least share of the reference's vertices that the non-rigid fit matches on the scan.
pub const MIN_FIT_MATCHED: f64 = 0.25;

/// Largest mean displacement of the non-rigid fit from the rigid pose, relative to the
/// reference's bounding-box diagonal: a fit that must bend the reference this much is
/// fitting another shape, not an expression.
pub const MAX_FIT_DISPLACEMENT: f64 = 0.05;

/// The rigid alignment as reported.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RigidFigures {
    /// Rotation angle (degrees), translation and scale of the reference → scan transform.
    pub rotation_deg: f64,
    pub translation: [f64; 3],
    pub scale: f64,
    /// The transform as a 4×4 row-major matrix (reference → scan).
    pub matrix: [[f64; 4]; 4],
    /// Trimmed RMS distance of the compatible pairs (mesh units).
    pub rms: f64,
    /// Share of the reference's samples with a compatible scan point within the inlier
    /// distance.
    pub inlier_fraction: f64,
    /// Which start won (`landmarks`, `centroids`, `axes++`, ...).
    pub start: String,
    pub iterations: usize,
    pub seconds: f64,
}

/// The non-rigid fit as reported.
#[derive(Clone, Debug, serde::Serialize)]
pub struct FitFigures {
    /// Share of the reference's vertices with a valid counterpart on the scan.
    pub matched_fraction: f64,
    /// Mean, median and RMS distance of the matched vertices to the scan.
    pub residual_mean: f64,
    pub residual_median: f64,
    pub residual_rms: f64,
    /// Mean distance the fit moved the vertices from the rigid pose.
    pub mean_displacement: f64,
    /// Triangles whose normal turned by more than 90°.
    pub folds: usize,
    pub solves: usize,
    pub seconds: f64,
}

/// The product of the geometric stages.
#[derive(Clone, Debug)]
pub struct Geometry {
    /// Reference → scan.
    pub pose: Similarity,
    pub rigid: RigidFigures,
    /// The reference fitted to the scan (one position per reference vertex, scan frame).
    pub fit: Vec<[f32; 3]>,
    /// Per reference vertex: a valid counterpart on the scan.
    pub matched: Vec<bool>,
    pub fit_figures: FitFigures,
}

impl Geometry {
    /// Why the scan does not match the reference, if the figures say so.
    pub fn failure(&self, diagonal: f64) -> Option<String> {
        let r = &self.rigid;
        if r.inlier_fraction < MIN_RIGID_INLIERS {
            return Some(format!(
                "the scan does not match the reference: after rigid alignment only {:.0} % of the reference lies on the scan (at least {:.0} % needed; no overlap, or a scan of something else)",
                100.0 * r.inlier_fraction,
                100.0 * MIN_RIGID_INLIERS
            ));
        }
        let f = &self.fit_figures;
        if f.matched_fraction < MIN_FIT_MATCHED {
            return Some(format!(
                "the scan does not match the reference: the non-rigid fit matches only {:.0} % of the reference's vertices on the scan (at least {:.0} % needed)",
                100.0 * f.matched_fraction,
                100.0 * MIN_FIT_MATCHED
            ));
        }
        if diagonal > 0.0 && f.mean_displacement > MAX_FIT_DISPLACEMENT * diagonal {
            return Some(format!(
                "the scan does not match the reference: the non-rigid fit had to move the reference by {:.1} on average ({:.1} % of its size; at most {:.0} % for an expression)",
                f.mean_displacement,
                100.0 * f.mean_displacement / diagonal,
                100.0 * MAX_FIT_DISPLACEMENT
            ));
        }
        None
    }
}

/// A landmark pair in 3D: the reference's point (on face `face` at `bary`) and the scan's.
#[derive(Clone, Copy, Debug)]
pub struct LandmarkPair {
    pub face: u32,
    pub bary: [f64; 3],
    pub reference: [f32; 3],
    pub scan: [f32; 3],
    pub weight: f32,
}

/// The landmarks of the reference and a scan paired by name, in 3D.
pub fn landmark_pairs(
    reference: &[super::landmarks::Placed],
    scan: &[super::landmarks::Placed],
) -> Vec<LandmarkPair> {
    let by_name: std::collections::BTreeMap<&str, &super::landmarks::Placed> =
        scan.iter().map(|p| (p.name.as_str(), p)).collect();
    reference
        .iter()
        .filter_map(|r| {
            let s = by_name.get(r.name.as_str())?;
            Some(LandmarkPair {
                face: r.face,
                bary: r.bary,
                reference: r.position,
                scan: s.position,
                weight: r.weight.min(s.weight),
            })
        })
        .collect()
}

/// The rigid alignment of `reference` to the scan's `surface`: Umeyama on the landmark pairs
/// (three or more) gives a start, ICP refines it and tries the other starts.
pub fn align(
    reference: &Scan,
    surface: &Surface,
    landmarks: &[LandmarkPair],
    cfg: &GeometryConfig,
) -> Result<(Similarity, RigidFigures)> {
    let t = Instant::now();
    let init = if landmarks.len() >= 3 {
        let src: Vec<[f32; 3]> = landmarks.iter().map(|l| l.reference).collect();
        let dst: Vec<[f32; 3]> = landmarks.iter().map(|l| l.scan).collect();
        let w: Vec<f64> = landmarks.iter().map(|l| l.weight as f64).collect();
        umeyama(&src, &dst, Some(&w), cfg.rigid.scale).ok()
    } else {
        None
    };
    let from_landmarks = init.is_some();
    let mesh = MeshRef::new(reference.positions(), reference.tris())?;
    let fit = align_rigid(mesh, surface, init, &cfg.rigid)?;
    let tr = &fit.transform;
    let m: [[f64; 4]; 4] = std::array::from_fn(|i| {
        std::array::from_fn(|j| match (i, j) {
            (3, 3) => 1.0,
            (3, _) => 0.0,
            (_, 3) => tr.translation[i],
            _ => tr.scale * tr.rotation[(i, j)],
        })
    });
    let start = match (fit.start, from_landmarks) {
        (crate::geom::icp::Start::Init, true) => "landmarks".to_string(),
        (s, _) => s.name(),
    };
    Ok((
        fit.transform,
        RigidFigures {
            rotation_deg: fit.transform.rotation_degrees(),
            translation: [
                fit.transform.translation[0],
                fit.transform.translation[1],
                fit.transform.translation[2],
            ],
            scale: fit.transform.scale,
            matrix: m,
            rms: fit.rms,
            inlier_fraction: fit.inlier_fraction,
            start,
            iterations: fit.iterations,
            seconds: t.elapsed().as_secs_f64(),
        },
    ))
}

/// The non-rigid fit of the reference, placed by `pose` (or the given `start` shape, in the
/// scan's frame, e.g. the previous frame's registration in tracked mode), to the scan's
/// `surface`, pulled to the landmark pairs and to `extra` correspondences (reference
/// vertex → scan point).
pub fn fit(
    reference: &Scan,
    pose: &Similarity,
    start: Option<&[[f32; 3]]>,
    surface: &Surface,
    landmarks: &[LandmarkPair],
    extra: &[Correspondence],
    cfg: &GeometryConfig,
) -> Result<(Vec<[f32; 3]>, Vec<bool>, FitFigures)> {
    let t = Instant::now();
    let placed: Vec<[f32; 3]> = match start {
        Some(s) if s.len() == reference.positions().len() => s.to_vec(),
        Some(s) => {
            return Err(Error::invalid(format!(
                "a start shape of {} vertices for a reference of {}",
                s.len(),
                reference.positions().len()
            )))
        }
        None => reference
            .positions()
            .iter()
            .map(|p| pose.apply(*p))
            .collect(),
    };
    // a landmark pulls the corner of its face nearest to it, offset as in the reference
    let tris = reference.tris();
    let mut corr: Vec<Correspondence> = landmarks
        .iter()
        .filter_map(|l| {
            let t = tris.get(l.face as usize)?;
            let k = (0..3).max_by(|&i, &j| l.bary[i].total_cmp(&l.bary[j]))?;
            let v = t[k] as usize;
            let off = [0, 1, 2].map(|c| (placed[v][c] - pose.apply(l.reference)[c]) as f64);
            Some(Correspondence {
                vertex: v as u32,
                target: [0, 1, 2].map(|c| l.scan[c] as f64 + off[c]),
                weight: cfg.landmark_weight * l.weight as f64,
            })
        })
        .collect();
    corr.extend_from_slice(extra);
    let f = fit_nonrigid(&placed, tris, surface, &corr, &cfg.nonrigid)?;
    let figures = FitFigures {
        matched_fraction: f.matched_fraction,
        residual_mean: f.residual_mean,
        residual_median: f.residual_median,
        residual_rms: f.residual_rms,
        mean_displacement: f.mean_displacement,
        folds: f.folds,
        solves: f.solves,
        seconds: t.elapsed().as_secs_f64(),
    };
    Ok((f.positions, f.matched, figures))
}

/// Both geometric stages.
pub fn register_geometry(
    reference: &Scan,
    surface: &Surface,
    landmarks: &[LandmarkPair],
    start: Option<&[[f32; 3]]>,
    cfg: &GeometryConfig,
) -> Result<Geometry> {
    let (pose, rigid) = align(reference, surface, landmarks, cfg)?;
    let (fit, matched, fit_figures) = fit(reference, &pose, start, surface, landmarks, &[], cfg)?;
    Ok(Geometry {
        pose,
        rigid,
        fit,
        matched,
        fit_figures,
    })
}
