//! The registration UV space: one UV layout of the reference into which the reference and
//! every scan are baked ([`super::bake`]), so that the flow compares like with like whatever
//! layout each scan came with (a cylindrical unwrap, a packed chart atlas, UDIM tiles).
//!
//! The output keeps the reference's own faces and UVs; this layout only carries the flow.
//!
//! - [`SpaceKind::Cylindrical`] (the default): a cylindrical unwrap about the head's long
//!   axis, made here, into which the reference and every scan (brought into the reference's
//!   frame by its rigid pose) are unwrapped alike ([`CylinderFrame::unwrap`]), so the flow
//!   compares two projections of skin that differ by what the skin and the head did, as
//!   the paper assumes of its scans, whatever layout each scan came with (a cylindrical
//!   unwrap, a packed chart atlas, UDIM tiles). Why a cylinder rather than a sphere or a
//!   conformal unwrap: a head and neck are close to a cylinder about the vertical axis, so
//!   the projection is nearly isometric where the flow matters (face, sides, back), has one
//!   seam, which is put where the reference's texture says least (the back of the head),
//!   and needs no optimisation, so it is the same map for every scan and a scan's unwrap is
//!   one projection away; its poles (the crown) and the surfaces facing the axis (under the
//!   chin, behind the ears) are distorted or hidden, and there the geometric fit stands
//!   (their vertices are not in the space, see [`RegistrationSpace::vertex_of`]). A sphere
//!   shrinks the neck and face towards the bottom pole; a conformal unwrap of a closed head
//!   needs cuts chosen per mesh, and a scan could not be unwrapped alike without a
//!   correspondence. Measured (December 2026, `tools/diag_register.rs`): the flow
//!   between cylindrical unwraps gives 0.14 mm mean over the visible vertices of the atlas
//!   sample, against 0.30 mm for the flow between the reference's bake and the scan baked
//!   onto the geometric fit (whose errors at the lips the flow could not undo).
//! - [`SpaceKind::Own`]: the reference's own layout, for the paper's path between the
//!   scans' own maps (`--uv-space scan`, chain mode) and on request (`--space-layout own`;
//!   scans then reach it baked onto the geometric fit, [`super::proxy`]).
//!
//! The space is a mesh of its own: the reference's triangles that the layout shows
//! (visible from the axis, not folded), with their vertices renumbered; `vertex_of` maps
//! them back to the reference.

use crate::error::{Error, Result};
use crate::image::Image;
use crate::mesh::Scan;
use crate::uv::{rasterise_frontmost, texel_from_uv, uv_islands};
use rayon::prelude::*;
use std::collections::HashMap;

/// Share of the reference's surface area that its largest UV chart must hold for its own
/// layout to serve as the registration space.
pub const OWN_LAYOUT_MIN_SHARE: f64 = 0.75;

/// Tolerance of the visibility test of a made layout, as a fraction of the mean distance
/// from the axis: a triangle is shown when its centre is at most this much inside the
/// frontmost surface at its texel.
pub const VISIBILITY_TOLERANCE: f64 = 0.01;

/// Which layout the registration runs in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SpaceKind {
    /// The reference's own UV layout.
    Own,
    /// A cylindrical unwrap of the reference made for the registration.
    Cylindrical,
}

impl SpaceKind {
    /// The kind of a reference whose largest UV chart holds `share` of its area, when none
    /// is asked for: its own layout from [`OWN_LAYOUT_MIN_SHARE`] on, else a cylindrical
    /// unwrap.
    pub fn for_chart_share(share: f64) -> SpaceKind {
        if share >= OWN_LAYOUT_MIN_SHARE {
            SpaceKind::Own
        } else {
            SpaceKind::Cylindrical
        }
    }
}

/// The frame of a cylindrical unwrap: `u` is the angle about `axis` (the front, `front`,
/// at u = 0.5 and the seam behind), `v` the height along it.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct CylinderFrame {
    pub centre: [f64; 3],
    pub axis: [f64; 3],
    pub front: [f64; 3],
    /// `axis × front`.
    pub side: [f64; 3],
    pub h_min: f64,
    pub h_max: f64,
    /// Area-weighted mean distance from the axis.
    pub radius: f64,
}

impl CylinderFrame {
    /// Angle (radians, 0 at the front, ±π at the seam), height and distance from the axis.
    pub(crate) fn polar(&self, p: [f32; 3]) -> (f64, f64, f64) {
        let d = sub(p.map(f64::from), self.centre);
        let h = dot(d, self.axis);
        let x = dot(d, self.front);
        let y = dot(d, self.side);
        (y.atan2(x), h, (x * x + y * y).sqrt())
    }

    /// UV of a point (u may need a shift by 1 at the seam, see [`cylindrical_layout`]).
    pub fn uv(&self, p: [f32; 3]) -> [f64; 2] {
        let (a, h, _) = self.polar(p);
        [
            0.5 + a / (2.0 * std::f64::consts::PI),
            (h - self.h_min) / (self.h_max - self.h_min).max(1e-12),
        ]
    }
}

/// The registration space of a reference.
#[derive(Clone, Debug)]
pub struct RegistrationSpace {
    pub kind: SpaceKind,
    /// The unwrap's frame, for made layouts.
    pub frame: Option<CylinderFrame>,
    /// Map size of the space (texels).
    pub width: usize,
    pub height: usize,
    /// Per vertex of the space's mesh: the reference vertex it is.
    pub vertex_of: Vec<u32>,
    /// Per triangle of the space's mesh: the reference triangle it is.
    pub tri_of: Vec<u32>,
    /// The space's triangles (indices into `vertex_of`).
    pub tris: Vec<[u32; 3]>,
    /// The space's texture coordinates and one UV triangle per triangle.
    pub uvs: Vec<[f32; 2]>,
    pub uv_tris: Vec<[u32; 3]>,
    /// Share of the reference's surface area shown in the space.
    pub area_share: f64,
    /// Share of the reference's area in its own largest UV chart (the test for `Own`).
    pub own_chart_share: f64,
}

impl RegistrationSpace {
    /// The space for `reference` at `width` texels wide (own layouts keep the aspect
    /// `own_height / width` of the reference's map): the reference's own layout if its
    /// largest chart holds [`OWN_LAYOUT_MIN_SHARE`] of its area, else a cylindrical unwrap.
    /// `force` picks a kind regardless.
    pub fn new(
        reference: &Scan,
        width: usize,
        own_height: usize,
        force: Option<SpaceKind>,
    ) -> Result<Self> {
        let share = own_chart_share(reference)?;
        let kind = force.unwrap_or(SpaceKind::for_chart_share(share));
        match kind {
            SpaceKind::Own => Ok(RegistrationSpace {
                kind,
                frame: None,
                width,
                height: own_height,
                vertex_of: (0..reference.positions().len() as u32).collect(),
                tri_of: (0..reference.tris().len() as u32).collect(),
                tris: reference.tris().to_vec(),
                uvs: reference.uvs().to_vec(),
                uv_tris: reference.uv_tris().to_vec(),
                area_share: 1.0,
                own_chart_share: share,
            }),
            SpaceKind::Cylindrical => {
                let mut s = cylindrical_layout(reference, width)?;
                s.own_chart_share = share;
                Ok(s)
            }
        }
    }

    /// The space's mesh as a scan: the given positions (one per vertex of the space, e.g.
    /// the reference's, or a fit of it to a scan), the space's triangles and UVs, and a
    /// texture.
    pub fn mesh(&self, positions: Vec<[f32; 3]>, texture: Option<Image>) -> Result<Scan> {
        Scan::new(crate::mesh::ScanParts {
            positions,
            tris: self.tris.clone(),
            uvs: self.uvs.clone(),
            uv_tris: self.uv_tris.clone(),
            texture,
            ..Default::default()
        })
    }

    /// The positions of the space's vertices taken from positions of the reference's.
    pub fn gather(&self, reference_positions: &[[f32; 3]]) -> Vec<[f32; 3]> {
        self.vertex_of
            .iter()
            .map(|&v| reference_positions[v as usize])
            .collect()
    }
}

/// Share of the surface area in the mesh's largest UV chart (0 for a mesh without area or
/// whose UVs leave the unit square: such a layout is not used as the space).
pub fn own_chart_share(scan: &Scan) -> Result<f64> {
    let uvs = scan.uvs();
    if uvs
        .iter()
        .any(|p| !(0.0..=1.0).contains(&p[0]) || !(0.0..=1.0).contains(&p[1]))
    {
        return Ok(0.0);
    }
    let isl = uv_islands(uvs, scan.uv_tris())?;
    let mut area = vec![0.0f64; isl.count];
    let mut total = 0.0;
    for (t, &i) in scan.tris().iter().zip(&isl.tri_island) {
        let a = tri_area(scan.positions(), *t);
        area[i as usize] += a;
        total += a;
    }
    let best = area.iter().cloned().fold(0.0, f64::max);
    Ok(if total > 0.0 { best / total } else { 0.0 })
}

/// Area-weighted centroid and covariance of a surface.
fn moments(pos: &[[f32; 3]], tris: &[[u32; 3]]) -> ([f64; 3], [[f64; 3]; 3], f64) {
    let mut c = [0.0f64; 3];
    let mut total = 0.0;
    for t in tris {
        let a = tri_area(pos, *t);
        let m = centroid(pos, *t);
        for k in 0..3 {
            c[k] += a * m[k];
        }
        total += a;
    }
    if total > 0.0 {
        c = c.map(|x| x / total);
    }
    let mut cov = [[0.0f64; 3]; 3];
    for t in tris {
        let a = tri_area(pos, *t);
        let m = sub(centroid(pos, *t), c);
        for i in 0..3 {
            for j in 0..3 {
                cov[i][j] += a * m[i] * m[j];
            }
        }
    }
    (c, cov, total)
}

/// Angular bins used to place the seam.
const SEAM_BINS: usize = 72;

/// A cylindrical unwrap of `reference`: the axis is chosen among the principal axes and the
/// coordinate axes as the one that shows the most area; the seam goes where the
/// reference's texture has the least detail.
fn cylindrical_layout(reference: &Scan, width: usize) -> Result<RegistrationSpace> {
    let pos = reference.positions();
    let tris = reference.tris();
    let (centre, cov, total) = moments(pos, tris);
    if total <= 0.0 || !total.is_finite() {
        return Err(Error::invalid("the reference has no surface area"));
    }
    let eig = nalgebra::SymmetricEigen::new(nalgebra::Matrix3::from_fn(|i, j| cov[i][j]));
    let mut axes: Vec<[f64; 3]> = vec![[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for k in 0..3 {
        let e = eig.eigenvectors.column(k);
        axes.push([e[0], e[1], e[2]]);
    }
    let mut best: Option<(f64, CylinderFrame)> = None;
    for axis in axes {
        // the axis points to the positive side of its largest coordinate (a scanner's
        // "up" is +y or +z), so that made maps stand upright
        let big = (0..3)
            .max_by(|&i, &j| axis[i].abs().total_cmp(&axis[j].abs()))
            .unwrap_or(1);
        let axis = if axis[big] < 0.0 {
            scale(axis, -1.0)
        } else {
            axis
        };
        let frame = frame_for(pos, tris, centre, axis, any_perpendicular(axis));
        let (share, _) = visible_triangles(pos, tris, &frame, 256, 128)?;
        if std::env::var_os("UVT_DEBUG_SPACE").is_some() {
            eprintln!("axis {axis:?}: shown share {share:.4}");
        }
        // the coordinate axes come first and win ties (a scanner's "up")
        if best.as_ref().is_none_or(|b| share > b.0 + 1e-3) {
            best = Some((share, frame));
        }
    }
    let (_, frame) = best.ok_or_else(|| Error::invalid("no axis for the unwrap"))?;
    let front = symmetric_front(reference, &frame);
    let frame = frame_for(pos, tris, centre, frame.axis, front);
    let height = ((width as f64 * (frame.h_max - frame.h_min)
        / (2.0 * std::f64::consts::PI * frame.radius.max(1e-12)))
    .round() as usize)
        .clamp(16, 2 * width.max(16));
    let (share, visible) = visible_triangles(pos, tris, &frame, width, height)?;
    // the space's mesh: visible triangles, vertices renumbered, UVs per (vertex, shifted)
    let mut vmap: HashMap<u32, u32> = HashMap::new();
    let mut uvmap: HashMap<(u32, bool), u32> = HashMap::new();
    let mut s = RegistrationSpace {
        kind: SpaceKind::Cylindrical,
        frame: Some(frame),
        width,
        height,
        vertex_of: Vec::new(),
        tri_of: Vec::new(),
        tris: Vec::new(),
        uvs: Vec::new(),
        uv_tris: Vec::new(),
        area_share: share,
        own_chart_share: 0.0,
    };
    for (f, t) in tris.iter().enumerate() {
        if !visible[f] {
            continue;
        }
        let (uv, shifted) = seam_uvs(&frame, pos, *t);
        let mut nt = [0u32; 3];
        let mut ut = [0u32; 3];
        for k in 0..3 {
            let v = t[k];
            let n = s.vertex_of.len() as u32;
            nt[k] = *vmap.entry(v).or_insert_with(|| {
                s.vertex_of.push(v);
                n
            });
            let m = s.uvs.len() as u32;
            ut[k] = *uvmap.entry((v, shifted[k])).or_insert_with(|| {
                s.uvs.push([uv[k][0] as f32, uv[k][1] as f32]);
                m
            });
        }
        s.tris.push(nt);
        s.uv_tris.push(ut);
        s.tri_of.push(f as u32);
    }
    if s.tris.is_empty() {
        return Err(Error::invalid(
            "the reference shows no triangle in a cylindrical unwrap",
        ));
    }
    Ok(s)
}

/// The frame about `axis` through `centre` with `front` (made perpendicular to the axis),
/// its height range and mean radius.
fn frame_for(
    pos: &[[f32; 3]],
    tris: &[[u32; 3]],
    centre: [f64; 3],
    axis: [f64; 3],
    front: [f64; 3],
) -> CylinderFrame {
    let axis = normalise(axis);
    let front = normalise(sub(front, scale(axis, dot(front, axis))));
    let side = cross(axis, front);
    let mut f = CylinderFrame {
        centre,
        axis,
        front,
        side,
        h_min: f64::INFINITY,
        h_max: f64::NEG_INFINITY,
        radius: 0.0,
    };
    for p in pos {
        let (_, h, _) = f.polar(*p);
        f.h_min = f.h_min.min(h);
        f.h_max = f.h_max.max(h);
    }
    let (mut rs, mut aw) = (0.0, 0.0);
    for t in tris {
        let a = tri_area(pos, *t);
        let c = centroid(pos, *t);
        let (_, _, r) = f.polar(c.map(|x| x as f32));
        rs += a * r;
        aw += a;
    }
    f.radius = if aw > 0.0 { rs / aw } else { 1.0 };
    f
}

/// The UVs of a triangle's corners in a cylindrical frame, with the corners on the low side
/// of the seam shifted by +1 when the triangle straddles it (and which were shifted).
fn seam_uvs(frame: &CylinderFrame, pos: &[[f32; 3]], t: [u32; 3]) -> ([[f64; 2]; 3], [bool; 3]) {
    let mut uv = t.map(|v| frame.uv(pos[v as usize]));
    let lo = uv.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min);
    let hi = uv.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max);
    let mut shifted = [false; 3];
    if hi - lo > 0.5 {
        for k in 0..3 {
            if uv[k][0] < 0.5 {
                uv[k][0] += 1.0;
                shifted[k] = true;
            }
        }
    }
    (uv, shifted)
}

/// Barycentric points at which [`visible_triangles`] tests a triangle.
const SAMPLES: [[f64; 3]; 10] = [
    [1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0],
    [0.96, 0.02, 0.02],
    [0.02, 0.96, 0.02],
    [0.02, 0.02, 0.96],
    [0.49, 0.49, 0.02],
    [0.02, 0.49, 0.49],
    [0.49, 0.02, 0.49],
    [0.7, 0.15, 0.15],
    [0.15, 0.7, 0.15],
    [0.15, 0.15, 0.7],
];
/// Which triangles a cylindrical unwrap shows at `w × h`: not folded (the orientation of
/// the area majority) and frontmost from the axis at their centre (within
/// [`VISIBILITY_TOLERANCE`]). Returns the shown share of the area and the flags.
fn visible_triangles(
    pos: &[[f32; 3]],
    tris: &[[u32; 3]],
    frame: &CylinderFrame,
    w: usize,
    h: usize,
) -> Result<(f64, Vec<bool>)> {
    let mut uvs: Vec<[f32; 2]> = Vec::with_capacity(tris.len() * 3);
    let mut uv_tris = Vec::with_capacity(tris.len());
    let mut depth = Vec::with_capacity(tris.len());
    let mut signed = Vec::with_capacity(tris.len());
    for t in tris {
        let (uv, _) = seam_uvs(frame, pos, *t);
        let n = uvs.len() as u32;
        uvs.extend(uv.iter().map(|p| [p[0] as f32, p[1] as f32]));
        uv_tris.push([n, n + 1, n + 2]);
        depth.push(t.map(|v| frame.polar(pos[v as usize]).2 as f32));
        let a = (uv[1][0] - uv[0][0]) * (uv[2][1] - uv[0][1])
            - (uv[1][1] - uv[0][1]) * (uv[2][0] - uv[0][0]);
        signed.push(a);
    }
    let majority: f64 = tris
        .iter()
        .zip(&signed)
        .map(|(t, a)| tri_area(pos, *t) * a.signum())
        .sum::<f64>()
        .signum();
    let raster = rasterise_frontmost(&uvs, &uv_tris, &depth, w, h)?;
    let tol = VISIBILITY_TOLERANCE * frame.radius;
    let mut visible = vec![false; tris.len()];
    let (mut shown, mut total) = (0.0, 0.0);
    for (f, t) in tris.iter().enumerate() {
        let a = tri_area(pos, *t);
        total += a;
        if signed[f] * majority <= 0.0 || a <= 0.0 {
            continue;
        }
        // shown when frontmost at its centre and at nine points by its corners and edges:
        // a triangle partly hidden (behind an ear, the chin, a nostril's rim) would overlap
        // what hides it in the layout, and a point there would find either
        let uv = &uvs[3 * f..3 * f + 3];
        let ok = SAMPLES.iter().all(|b| {
            let p = [0, 1]
                .map(|i| b[0] * uv[0][i] as f64 + b[1] * uv[1][i] as f64 + b[2] * uv[2][i] as f64);
            let tc = texel_from_uv([p[0].rem_euclid(1.0), p[1]], [0.0, 0.0], w, h);
            let (x, y) = (tc[0].round(), tc[1].round());
            if x < 0.0 || y < 0.0 || x >= w as f64 || y >= h as f64 {
                return false;
            }
            let hit = raster.at(x as usize, y as usize);
            if hit.tri == u32::MAX || hit.tri as usize == f {
                return true;
            }
            let d = depth[hit.tri as usize];
            let front = hit.bary[0] * d[0] + hit.bary[1] * d[1] + hit.bary[2] * d[2];
            let mine =
                b[0] * depth[f][0] as f64 + b[1] * depth[f][1] as f64 + b[2] * depth[f][2] as f64;
            mine >= front as f64 - tol
        });
        visible[f] = ok;
    }
    // and not behind another shown triangle anywhere (between the test points: the rim
    // of an ear or a nostril over the surface behind it), so that the layout is one-to-one
    let subset: Vec<u32> = (0..tris.len() as u32)
        .filter(|&f| visible[f as usize])
        .collect();
    // at four times the layout's resolution: slivers of overlap thinner than a texel hold
    // the vertices at a silhouette
    let behind = crate::uv::behind_in_part(&uvs, &uv_tris, &subset, &depth, 4 * w, 4 * h)?;
    for (f, t) in tris.iter().enumerate() {
        if visible[f] && behind[f] {
            visible[f] = false;
        }
        if visible[f] {
            shown += tri_area(pos, *t);
        }
    }
    Ok((if total > 0.0 { shown / total } else { 0.0 }, visible))
}

/// The front of a cylindrical frame, from the reference's bilateral symmetry: the plane
/// through the axis that best maps the surface onto itself by reflection (a head's
/// mid-sagittal plane) holds the front and the back; the front is the half whose profile
/// in that plane is the rougher (nose, lips, chin against the smooth back of the skull).
/// The seam then falls at the back of the head, where a scan shows least of the face. If
/// the surface covers only part of the turn about the axis (a face scan, no back), the
/// seam goes into the widest empty sector instead.
fn symmetric_front(reference: &Scan, frame: &CylinderFrame) -> [f64; 3] {
    let pos = reference.positions();
    let tris = reference.tris();
    // an empty sector of the turn: the seam goes in its middle
    let mut occupied = [false; SEAM_BINS];
    for p in pos {
        let (a, _, _) = frame.polar(*p);
        let b = (((a / (2.0 * std::f64::consts::PI) + 0.5) * SEAM_BINS as f64).floor() as isize)
            .rem_euclid(SEAM_BINS as isize) as usize;
        occupied[b] = true;
    }
    let (mut gap, mut gap_at) = (0usize, 0usize);
    for s in 0..SEAM_BINS {
        let mut l = 0;
        while l < SEAM_BINS && !occupied[(s + l) % SEAM_BINS] {
            l += 1;
        }
        if l > gap {
            gap = l;
            gap_at = s;
        }
    }
    let dir = |a: f64| add(scale(frame.front, a.cos()), scale(frame.side, a.sin()));
    if gap >= SEAM_BINS / 12 {
        let mid = ((gap_at as f64 + gap as f64 / 2.0) / SEAM_BINS as f64 - 0.5)
            * 2.0
            * std::f64::consts::PI;
        return dir(mid + std::f64::consts::PI);
    }
    let Ok(surface) = crate::geom::Surface::new(reference) else {
        return frame.front;
    };
    // samples: triangle centroids, every k-th, about 1500
    let step = (tris.len() / 1500).max(1);
    let samples: Vec<[f64; 3]> = tris
        .iter()
        .step_by(step)
        .filter(|t| tri_area(pos, **t) > 0.0)
        .map(|t| centroid(pos, *t))
        .collect();
    let asym = |phi: f64| -> f64 {
        // plane through the centre and the axis, normal m
        let m = dir(phi + std::f64::consts::FRAC_PI_2);
        let mut d: Vec<f64> = samples
            .par_iter()
            .map(|p| {
                let off = dot(sub(*p, frame.centre), m);
                let q = sub(*p, scale(m, 2.0 * off));
                surface.closest(q).2
            })
            .collect();
        // trimmed mean: a few asymmetric parts (a raised brow, hair) do not decide
        let k = d.len() * 8 / 10;
        if k == 0 {
            return f64::INFINITY;
        }
        d.select_nth_unstable_by(k - 1, f64::total_cmp);
        d[..k].iter().sum::<f64>() / k as f64
    };
    // coarse search over half a turn (a plane and its opposite are one), then refine
    let mut best = (f64::INFINITY, 0.0);
    for i in 0..36 {
        let phi = i as f64 * std::f64::consts::PI / 36.0;
        let e = asym(phi);
        if e < best.0 {
            best = (e, phi);
        }
    }
    let mut stepa = std::f64::consts::PI / 72.0;
    for _ in 0..4 {
        for phi in [best.1 - stepa, best.1 + stepa] {
            let e = asym(phi);
            if e < best.0 {
                best = (e, phi);
            }
        }
        stepa /= 2.0;
    }
    let d = dir(best.1);
    let m = dir(best.1 + std::f64::consts::FRAC_PI_2);
    // profile roughness of each half of the symmetry plane: the radius of the points near
    // the plane by height, and the summed second differences of it
    const BINS: usize = 64;
    let band = 0.03 * frame.radius;
    let mut prof = [[f64::NAN; BINS]; 2];
    for p in pos {
        let q = sub(p.map(f64::from), frame.centre);
        if dot(q, m).abs() > band {
            continue;
        }
        let x = dot(q, d);
        let h = dot(q, frame.axis);
        let b = (((h - frame.h_min) / (frame.h_max - frame.h_min).max(1e-12)) * BINS as f64)
            .floor()
            .clamp(0.0, (BINS - 1) as f64) as usize;
        let side = usize::from(x < 0.0);
        let r = x.abs();
        if prof[side][b].is_nan() || r > prof[side][b] {
            prof[side][b] = r;
        }
    }
    let rough = |pr: &[f64; BINS]| -> f64 {
        (1..BINS - 1)
            .filter(|&i| pr[i - 1].is_finite() && pr[i].is_finite() && pr[i + 1].is_finite())
            .map(|i| (pr[i + 1] - 2.0 * pr[i] + pr[i - 1]).abs())
            .sum()
    };
    if rough(&prof[0]) >= rough(&prof[1]) {
        d
    } else {
        scale(d, -1.0)
    }
}

fn any_perpendicular(a: [f64; 3]) -> [f64; 3] {
    let t = if a[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    normalise(cross(a, t))
}

pub(crate) fn tri_area(pos: &[[f32; 3]], t: [u32; 3]) -> f64 {
    let [a, b, c] = t.map(|k| pos[k as usize].map(f64::from));
    0.5 * norm(cross(sub(b, a), sub(c, a)))
}

fn centroid(pos: &[[f32; 3]], t: [u32; 3]) -> [f64; 3] {
    let [a, b, c] = t.map(|k| pos[k as usize].map(f64::from));
    [0, 1, 2].map(|i| (a[i] + b[i] + c[i]) / 3.0)
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    a.map(|x| x * s)
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}
fn normalise(a: [f64; 3]) -> [f64; 3] {
    let n = norm(a);
    if n > 0.0 {
        a.map(|x| x / n)
    } else {
        [0.0, 1.0, 0.0]
    }
}

/// Smallest share of a scan's matched vertices whose UV agrees with the reference's (after
/// one affine map between the layouts, within [`LAYOUT_TOLERANCE`]) for the layouts to count
/// as alike, so that the flow may run between the scan's own UV map and the reference's.
pub const LAYOUT_ALIKE_MIN: f64 = 0.6;

/// How far (UV units) a vertex's UV in the scan may be from where the affine map between
/// the layouts puts it and still agree: 3 % of the map, the size of an expression's move
/// (25 mm on a 600 mm cylindrical turn is 4 %, half of it in most places).
pub const LAYOUT_TOLERANCE: f64 = 0.03;

/// The comparison of a scan's own UV layout with the reference's, through the geometric
/// correspondence: each reference vertex with a counterpart on the scan has a UV in both.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LayoutSimilarity {
    /// Vertices compared (those with a counterpart on the scan).
    pub compared: usize,
    /// Share of them whose scan UV lies within [`LAYOUT_TOLERANCE`] of the affine map of
    /// their reference UV.
    pub agreeing: f64,
    /// The affine map (scan UV ≈ A · reference UV + b), rows `[a11, a12, b1]`, `[a21, a22, b2]`.
    pub affine: [[f64; 3]; 2],
    /// The layouts count as alike ([`LAYOUT_ALIKE_MIN`]).
    pub alike: bool,
}

/// Compares layouts from UV pairs `(reference UV, scan UV)`: a robust affine fit (least
/// squares, then refits on the pairs within a shrinking band around the fit) and the share
/// of pairs within [`LAYOUT_TOLERANCE`] of it.
pub fn layout_similarity(pairs: &[([f64; 2], [f64; 2])]) -> LayoutSimilarity {
    if pairs.len() < 3 {
        return LayoutSimilarity {
            compared: pairs.len(),
            ..Default::default()
        };
    }
    let fit = |sel: &dyn Fn(usize) -> bool| -> Option<[[f64; 3]; 2]> {
        let mut ata = nalgebra::Matrix3::<f64>::zeros();
        let mut atb = [nalgebra::Vector3::<f64>::zeros(); 2];
        let mut n = 0;
        for (i, (r, s)) in pairs.iter().enumerate() {
            if !sel(i) {
                continue;
            }
            let a = nalgebra::Vector3::new(r[0], r[1], 1.0);
            ata += a * a.transpose();
            atb[0] += a * s[0];
            atb[1] += a * s[1];
            n += 1;
        }
        if n < 3 {
            return None;
        }
        let inv = ata.try_inverse()?;
        let x = inv * atb[0];
        let y = inv * atb[1];
        Some([[x[0], x[1], x[2]], [y[0], y[1], y[2]]])
    };
    let resid = |m: &[[f64; 3]; 2], i: usize| -> f64 {
        let (r, s) = pairs[i];
        let px = m[0][0] * r[0] + m[0][1] * r[1] + m[0][2];
        let py = m[1][0] * r[0] + m[1][1] * r[1] + m[1][2];
        ((px - s[0]).powi(2) + (py - s[1]).powi(2)).sqrt()
    };
    // start from the identity (layouts from one rig are alike without any map), then
    // refit on the pairs within a band that shrinks to the tolerance
    let mut m = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    let count = |m: &[[f64; 3]; 2]| {
        (0..pairs.len())
            .filter(|&i| resid(m, i) <= LAYOUT_TOLERANCE)
            .count()
    };
    let mut best = (count(&m), m);
    for band in [0.3, 0.15, 0.08, 0.05, LAYOUT_TOLERANCE, LAYOUT_TOLERANCE] {
        let cur = m;
        match fit(&|i| resid(&cur, i) <= band) {
            Some(f) => m = f,
            None => break,
        }
        let c = count(&m);
        if c > best.0 {
            best = (c, m);
        }
    }
    let agreeing = best.0 as f64 / pairs.len() as f64;
    LayoutSimilarity {
        compared: pairs.len(),
        agreeing,
        affine: best.1,
        alike: agreeing >= LAYOUT_ALIKE_MIN,
    }
}

/// A mesh unwrapped by a cylindrical frame ([`CylinderFrame::unwrap`]).
#[derive(Clone, Debug)]
pub struct Unwrapped {
    /// Index into the mesh's triangles of each triangle the unwrap shows.
    pub tri_of: Vec<u32>,
    /// Its UV triangles (into `uvs`).
    pub uv_tris: Vec<[u32; 3]>,
    /// One UV per vertex of a shown triangle.
    pub uvs: Vec<[f32; 2]>,
    /// Per shown triangle: its mean distance from the axis (the frontmost surface has the
    /// largest), to tell apart triangles that still overlap by a sliver at a silhouette.
    pub depth: Vec<f32>,
    /// Share of the mesh's surface area shown.
    pub area_share: f64,
}

impl CylinderFrame {
    /// Unwraps a mesh (positions in this frame's coordinates) as the space unwraps the
    /// reference: the triangles frontmost from the axis and not folded at `w × h`, with
    /// their UVs. A triangle across the seam is there twice, once past each side of the
    /// map, as the space's own seam triangles reach past its right side.
    pub fn unwrap(
        &self,
        pos: &[[f32; 3]],
        tris: &[[u32; 3]],
        w: usize,
        h: usize,
    ) -> Result<Unwrapped> {
        let (area_share, visible) = visible_triangles(pos, tris, self, w, h)?;
        let mut uv_of: HashMap<(u32, i8), u32> = HashMap::new();
        let mut out = Unwrapped {
            tri_of: Vec::new(),
            uv_tris: Vec::new(),
            uvs: Vec::new(),
            depth: Vec::new(),
            area_share,
        };
        for (f, t) in tris.iter().enumerate() {
            if !visible[f] {
                continue;
            }
            let (uv, shifted) = seam_uvs(self, pos, *t);
            // a triangle across the seam is laid out twice, past each side of the map, so
            // that a point of either side's edge finds it
            let copies: &[i8] = if shifted.iter().any(|s| *s) {
                &[1, -1]
            } else {
                &[0]
            };
            for &c in copies {
                let mut ut = [0u32; 3];
                for k in 0..3 {
                    // copy 1: the low corners shifted by +1 (as seam_uvs gives them);
                    // copy -1: the high corners shifted by -1 instead
                    let (key, u) = match (c, shifted[k]) {
                        (0, _) => (0, uv[k][0]),
                        (1, true) => (1, uv[k][0]),
                        (1, false) => (0, uv[k][0]),
                        (_, true) => (0, uv[k][0] - 1.0),
                        (_, false) => (-1, uv[k][0] - 1.0),
                    };
                    let n = out.uvs.len() as u32;
                    ut[k] = *uv_of.entry((t[k], key)).or_insert_with(|| {
                        out.uvs.push([u as f32, uv[k][1] as f32]);
                        n
                    });
                }
                out.tri_of.push(f as u32);
                out.uv_tris.push(ut);
                out.depth.push(
                    (t.iter()
                        .map(|&v| self.polar(pos[v as usize]).2)
                        .sum::<f64>()
                        / 3.0) as f32,
                );
            }
        }
        Ok(out)
    }
}
