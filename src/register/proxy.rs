//! Registration in the registration space ([`super::space`]): the reference fitted to a
//! scan by geometry carries the scan's texture baked into the space (the *proxy*); the flow
//! from the reference's bake to the proxy's corrects the fit along the surface, and each
//! corrected point is put back on the scan's surface.
//!
//! With a perfect fit the two bakes agree and the flow is zero; what the flow finds is what
//! the geometry could not see (skin sliding along the surface).

use super::bake::{bake, texture_density, BakeParams, BakeSource, Baked};
use super::space::{own_chart_share, RegistrationSpace, SpaceKind};
use super::walk::MeshWalker;
use super::{area2, area2_f64, PreparedReference, PreparedScan, RegisterConfig};
use super::{Registered, VertexStatus};
use crate::error::{Error, Result};
use crate::flow::Flow;
use crate::image::sample_bilinear;
use crate::mesh::Scan;
use crate::uv::{texel_from_uv, uv_from_texel};
use std::path::Path;

/// Farthest a scan point may be from the fitted reference, for the bakes and for putting a
/// registered vertex on the scan, as a fraction of the reference's bounding-box diagonal.
/// Measured on the samples: a geometric fit leaves about 1 mm (0.3 % of a 350 mm head and
/// neck) between the fitted reference and the scan where they match.
pub const PROXY_MAX_DISTANCE: f64 = 0.015;

/// Largest angle between the fitted reference's and the scan's normals for a bake texel
/// and for putting a vertex on the scan.
pub const PROXY_MAX_NORMAL_ANGLE_DEG: f64 = 60.0;

/// The reference prepared in its registration space, once per sequence.
pub struct PreparedSpace {
    pub space: RegistrationSpace,
    /// The reference in the space: its mesh is the space's, its map the reference's bake.
    pub reference: PreparedReference,
    /// Texels per mesh unit of the space.
    pub density: f64,
    /// Texels per mesh unit of the space at the width asked for (the reference texture's,
    /// or `--resolution`): above `density` where [`SPACE_MAX_WIDTH`] narrowed the space,
    /// for the output textures, which keep the asked-for detail.
    pub output_density: f64,
    /// The bake settings (also those of the scans).
    pub bake: BakeParams,
    /// The reference's bake validity.
    pub valid_fraction: f64,
    /// The space's mesh for following the flow over it.
    pub walker: MeshWalker,
    /// Per vertex of the space's mesh: on a silhouette of the projection
    /// ([`Self::silhouette_vertices`]), once per reference.
    pub silhouette: Vec<bool>,
}

/// Without `--resolution`, a made registration space is at most this many texels wide,
/// whatever the size of the reference's texture. The flow's pixel-sized parameters (the
/// pre-smoothing, the median windows, the corner grid and descriptor windows of the
/// matches) are set for maps of about this width; on wider maps the flow degrades rather
/// than gains (measured on the shipped sample's jaw-open scan with its textures resampled
/// to 4096²: 0.330 mm mean visible error with a 4096-wide space, 0.088 at 2048, 0.067 at
/// 1024, in 41, 12.5 and 5.3 s and 3.1, 1.3 and 0.91 GB), and its time and memory grow
/// with the texels. The output textures are still baked at the reference texture's size
/// from the scans' full textures ([`PreparedSpace::output_density`]).
pub const SPACE_MAX_WIDTH: usize = 1024;

/// In a made registration space, the flow's coarsest pyramid level is at least this share
/// of the map's width (and height) wide.
pub const SPACE_COARSEST_FRACTION: f64 = 0.08;

impl PreparedSpace {
    /// The registration space of `reference` (already loaded from `path`) at the map width
    /// of `config` (`resolution`, or the reference texture's), with the reference baked into
    /// it. `force` picks the kind of space.
    pub fn new(
        reference: &Scan,
        path: &Path,
        config: &RegisterConfig,
        force: Option<SpaceKind>,
    ) -> Result<Self> {
        let tex = reference
            .texture()
            .ok_or_else(|| Error::format(path, "mesh has no texture"))?;
        let kind = match force {
            Some(k) => k,
            None => SpaceKind::for_chart_share(own_chart_share(reference)?),
        };
        let asked = config.map_width(tex.width)?;
        let width = if config.resolution.is_none() && kind != SpaceKind::Own {
            asked.min(SPACE_MAX_WIDTH)
        } else {
            asked
        };
        let own_h =
            ((width as f64 * tex.height as f64 / tex.width as f64).round() as usize).max(16);
        let space = RegistrationSpace::new(reference, width, own_h, Some(kind))
            .map_err(|e| Error::format(path, format!("registration space: {e}")))?;
        let diag = diagonal(reference.positions());
        let bake_params = BakeParams {
            max_distance: PROXY_MAX_DISTANCE * diag,
            max_normal_angle_deg: PROXY_MAX_NORMAL_ANGLE_DEG,
        };
        let mesh = space.mesh(space.gather(reference.positions()), None)?;
        let density = texture_density(&mesh, space.width, space.height);
        let output_density = density * asked as f64 / width as f64;
        let source = BakeSource::new(reference, density)?;
        // the reference's colours in the space: carried from its own layout triangle by
        // triangle (a made layout lays out the reference's own triangles; its own layout
        // is its own), as every scan's unwrap is
        let baked = super::bake::transfer(
            &source,
            &space.uvs,
            &space.uv_tris,
            &space.tri_of,
            space.width,
            space.height,
        )?;
        let mut cfg = config.clone();
        cfg.resolution = Some(space.width);
        if space.kind != SpaceKind::Own {
            // a made space's maps are aligned by the rigid and non-rigid fit before the flow:
            // no global pre-alignment (measured: the same figures on the shipped and hard
            // samples with and without it) and no pyramid levels coarser than
            // SPACE_COARSEST_FRACTION of the width (the residual motion is a few texels up
            // to a few tens; measured at 1024 wide, 80 texels against 20: shipped sample
            // 0.084 / 0.258 -> 0.083 / 0.256 mm visible, hard 0.181 / 0.444 -> 0.172 /
            // 0.420, atlas 0.110 / 0.305 -> 0.110 / 0.303)
            cfg.prealign = None;
            let coarsest = (space.width as f64 * SPACE_COARSEST_FRACTION).round() as usize;
            cfg.flow.variational.min_size = cfg.flow.variational.min_size.max(coarsest);
            // the user's mask is drawn in the reference's own layout: bake it into the space
            if let Some(m) = &config.mask {
                let mut masked = reference.clone();
                masked.set_texture(Some(m.to_grey()), None);
                let ms = BakeSource::new(&masked, density)?;
                let mb = super::bake::transfer(
                    &ms,
                    &space.uvs,
                    &space.uv_tris,
                    &space.tri_of,
                    space.width,
                    space.height,
                )?;
                cfg.mask = Some(mb.map);
            }
        }
        let valid_fraction = baked.valid_fraction;
        let scan = space.mesh(space.gather(reference.positions()), Some(baked.map))?;
        let mut prepared =
            PreparedReference::from_scan_masked(scan, path, &cfg, Some(&baked.valid))?;
        // the space's mesh carried the bake as its texture only to make the prepared map
        // from it: nothing reads it again, and it is as large as that map
        drop(prepared.scan.take_texture());
        let walker = MeshWalker::new(
            prepared.scan.uvs(),
            prepared.scan.tris(),
            prepared.scan.uv_tris(),
            &prepared.good,
        );
        let mut prepared_space = PreparedSpace {
            silhouette: Vec::new(),
            walker,
            space,
            reference: prepared,
            density,
            output_density,
            bake: bake_params,
            valid_fraction,
        };
        prepared_space.silhouette = prepared_space.silhouette_vertices(reference.tris());
        Ok(prepared_space)
    }

    /// The proxy of a scan: the space's mesh at the fitted reference positions `fit` (one
    /// per reference vertex) carrying the scan's texture baked into the space.
    pub fn proxy(&self, scan: &BakeSource, fit: &[[f32; 3]]) -> Result<(PreparedScan, Baked)> {
        let s = &self.space;
        let mesh = s.mesh(s.gather(fit), None)?;
        let baked = bake(&mesh, scan, s.width, s.height, &self.bake)?;
        let proxy = s.mesh(s.gather(fit), Some(baked.map.clone()))?;
        let p = PreparedScan::with_map(proxy, baked.map.clone(), baked.valid.clone())?;
        Ok((p, baked))
    }
}

impl PreparedSpace {
    /// The flow followed over the proxy: each UV point p of the space's mesh goes to
    /// p + w(p) (untangled), reached by walking over the mesh from p's own triangle
    /// ([`MeshWalker`]); the registered position is that point of the surface `proxy`
    /// (positions per vertex of the space's mesh, e.g. the fit). Positions are in the
    /// space's vertex order.
    pub fn follow(&self, proxy: &[[f32; 3]], flow: &Flow) -> Registered {
        let r = &self.reference;
        let (w, h) = (r.width, r.height);
        let uvs = r.scan.uvs();
        let tris = r.scan.tris();
        let nv = proxy.len();
        let mut mapped_uv: Vec<[f64; 2]> = uvs
            .iter()
            .map(|uv| {
                let t = texel_from_uv([uv[0] as f64, uv[1] as f64], [0.0, 0.0], w, h);
                let (tx, ty) = (t[0] as f32, t[1] as f32);
                let du = sample_bilinear(&flow.u, w, h, tx, ty);
                let dv = sample_bilinear(&flow.v, w, h, tx, ty);
                uv_from_texel([(tx + du) as f64, (ty + dv) as f64], [0.0, 0.0], w, h)
            })
            .collect();
        let mut folds_before_untangling = 0;
        if r.config.untangle {
            folds_before_untangling =
                super::untangle::untangle_counted(uvs, &r.good_uv_tris, &mut mapped_uv).before;
        }
        let mut positions = vec![[0.0f32; 3]; nv];
        let mut status = vec![VertexStatus::Inside; nv];
        let (mut outside, mut no_uv) = (0usize, 0usize);
        let (mut seam_sum, mut seam_max, mut seam_n) = (0.0f64, 0.0f64, 0usize);
        for v in 0..nv {
            let mut inside: Vec<[f32; 3]> = Vec::new();
            let mut edge: Option<[f32; 3]> = None;
            for &k in &r.vertex_uvs[v] {
                let Some(start) = self.walker.start_of(k) else {
                    continue;
                };
                let l = self.walker.walk(start, mapped_uv[k as usize]);
                let t = tris[l.tri as usize];
                let mut p = [0.0f64; 3];
                for c in 0..3 {
                    for (i, pi) in p.iter_mut().enumerate() {
                        *pi += l.bary[c] * proxy[t[c] as usize][i] as f64;
                    }
                }
                let p = p.map(|x| x as f32);
                if l.inside {
                    inside.push(p);
                } else if edge.is_none() {
                    edge = Some(p);
                }
            }
            if inside.is_empty() {
                match edge {
                    Some(p) => {
                        positions[v] = p;
                        status[v] = VertexStatus::Outside;
                        outside += 1;
                    }
                    None => {
                        positions[v] = proxy[v];
                        status[v] = VertexStatus::NoUv;
                        no_uv += 1;
                    }
                }
                continue;
            }
            let n = inside.len() as f32;
            let mean = [0, 1, 2].map(|c| inside.iter().map(|p| p[c]).sum::<f32>() / n);
            if inside.len() > 1 {
                let d = inside
                    .iter()
                    .map(|p| super::dist(p, &mean) as f64)
                    .fold(0.0, f64::max);
                seam_max = seam_max.max(d);
                seam_sum += d;
                seam_n += 1;
            }
            positions[v] = mean;
        }
        let mut folds = Vec::new();
        for (f, ut) in r.scan.uv_tris().iter().enumerate() {
            if !r.good[f] {
                continue;
            }
            let a0 = area2(
                uvs[ut[0] as usize],
                uvs[ut[1] as usize],
                uvs[ut[2] as usize],
            );
            let a1 = area2_f64(
                mapped_uv[ut[0] as usize],
                mapped_uv[ut[1] as usize],
                mapped_uv[ut[2] as usize],
            );
            if a0 * a1 <= 0.0 {
                folds.push(f as u32);
            }
        }
        let folds_in_charts = folds
            .iter()
            .filter(|&&f| {
                tris[f as usize]
                    .iter()
                    .all(|&v| status[v as usize] == VertexStatus::Inside)
            })
            .count();
        Registered {
            folds_untangled: folds_before_untangling.saturating_sub(folds.len()),
            positions,
            status,
            outside,
            continued: 0,
            no_uv,
            seam_disagreement_mean: if seam_n > 0 {
                seam_sum / seam_n as f64
            } else {
                0.0
            },
            seam_disagreement_max: seam_max,
            folds,
            folds_in_charts,
            mapped_uv,
        }
    }
}

/// Most a vertex's triangles may be stretched in the space (3D length per texel,
/// relative to the space's median) for the flow to move it: beyond, the projection
/// degenerates (the shoulders and the underside of the chin in a cylindrical unwrap, a
/// pole), a texel of flow is many millimetres on the surface, and the geometric fit stands.
pub const SPACE_MAX_STRETCH: f64 = 3.0;

/// A depth jump (relative to the cylinder's mean radius) that makes the edge of the shown
/// part of the space a silhouette over a surface behind: 5 % is 4-5 mm on a head, where an
/// ear's rim stands 15-20 mm off the head behind it.
pub const SILHOUETTE_DEPTH_JUMP: f64 = 0.05;

/// One scan registered in the space.
pub struct SpaceRegistration {
    /// Per vertex of the space's mesh: the registered point (on the scan where it has a
    /// counterpart there).
    pub positions: Vec<[f32; 3]>,
    /// Per vertex of the space's mesh: it lies on the scan.
    pub on_scan: Vec<bool>,
    /// The flow from the reference's bake to the proxy's, and what steered it.
    pub flow: Flow,
    pub run: super::FlowRun,
    /// The flow followed over the proxy (before the confidence weighting).
    pub followed: Registered,
    /// Per vertex of the space's mesh: the flow's confidence (1 without confidence).
    pub confidence: Vec<f32>,
    pub vertex_confidence: Option<super::confidence::VertexConfidence>,
    /// Alignment of the bakes before and after the flow.
    pub before: super::Alignment,
    pub after: super::Alignment,
    /// Share of the proxy's texels with a valid scan colour.
    pub bake_valid: f64,
    /// The proxy's map.
    pub proxy_map: crate::image::Image,
}

impl PreparedSpace {
    /// Per vertex of the space's mesh: its triangles' stretch (3D length per texel)
    /// relative to the median over the mesh, the largest over its triangles.
    pub fn stretch(&self) -> Vec<f64> {
        let r = &self.reference;
        let pos = r.scan.positions();
        let uvs = r.scan.uvs();
        let (w, h) = (r.width as f64, r.height as f64);
        let per_tri: Vec<f64> = r
            .scan
            .tris()
            .iter()
            .zip(r.scan.uv_tris())
            .map(|(t, ut)| {
                let a3 = super::space::tri_area(pos, *t);
                let [p, q, c] = ut.map(|k| {
                    let u = uvs[k as usize];
                    [u[0] as f64 * w, u[1] as f64 * h]
                });
                let a2 = 0.5 * area2_f64(p, q, c).abs();
                if a2 > 0.0 {
                    (a3 / a2).sqrt()
                } else {
                    f64::INFINITY
                }
            })
            .collect();
        let mut finite: Vec<f64> = per_tri
            .iter()
            .zip(&r.good)
            .filter(|(s, g)| **g && s.is_finite())
            .map(|(s, _)| *s)
            .collect();
        let med = if finite.is_empty() {
            1.0
        } else {
            let m = finite.len() / 2;
            *finite.select_nth_unstable_by(m, f64::total_cmp).1
        };
        let mut out = vec![0.0f64; pos.len()];
        for (f, t) in r.scan.tris().iter().enumerate() {
            if !r.good[f] {
                continue;
            }
            for &v in t {
                out[v as usize] = out[v as usize].max(per_tri[f] / med);
            }
        }
        out
    }

    /// Registers a scan (prepared as a bake source) whose geometric fit is `fit` (one
    /// position per reference vertex, in the scan's frame): the proxy, the flow from the
    /// reference's bake to it (started from `init`, steered by `extra` matches in the
    /// space's texels), the flow followed over the proxy, confidence-weighted between the
    /// fit and the flow, and put on the scan.
    pub fn register(
        &self,
        source: &BakeSource,
        fit: &[[f32; 3]],
        init: Option<&Flow>,
        extra: &[crate::flow::Match],
        stretch: &[f64],
    ) -> Result<SpaceRegistration> {
        let proxy_pos = self.space.gather(fit);
        let (proxy, baked) = self.proxy(source, fit)?;
        // the bakes are aligned by the geometry: no global pre-alignment
        let (flow, run) = self
            .reference
            .flow_to_prealigned(&proxy, init, extra, None)?;
        let followed = self.follow(&proxy_pos, &flow);
        let before = self
            .reference
            .alignment(&proxy, &Flow::zeros(self.space.width, self.space.height));
        let after = self.reference.alignment(&proxy, &flow);
        let vc = super::confidence::registration_confidence(
            &self.reference,
            &proxy,
            &followed,
            &after.warped,
            true,
        )?;
        let n = proxy_pos.len();
        let mut confidence: Vec<f32> = match &vc {
            Some(c) => c.confidence.clone(),
            None => vec![1.0; n],
        };
        // the flow's point where it is trusted, the fit's where it is not, in between by
        // the confidence; where the space's projection degenerates, the fit
        let mut positions = vec![[0.0f32; 3]; n];
        for v in 0..n {
            let c = if stretch.get(v).copied().unwrap_or(0.0) > SPACE_MAX_STRETCH
                || followed.status[v] != VertexStatus::Inside
            {
                0.0
            } else {
                confidence[v].clamp(0.0, 1.0)
            };
            confidence[v] = c;
            let (a, b) = (proxy_pos[v], followed.positions[v]);
            positions[v] = [0, 1, 2].map(|i| a[i] + c * (b[i] - a[i]));
        }
        let normals = vertex_normals(&positions, &self.space.tris);
        let on_scan = onto_scan(source, &mut positions, &normals, &self.bake);
        Ok(SpaceRegistration {
            positions,
            on_scan,
            flow,
            run,
            followed,
            confidence,
            vertex_confidence: vc,
            before,
            after,
            bake_valid: baked.valid_fraction,
            proxy_map: baked.map,
        })
    }
}

impl PreparedSpace {
    /// Registers a scan through its own unwrap in a cylindrical space
    /// ([`super::bake::unwrap_scan`]): the flow from the reference's map to the scan's
    /// (both projections of skin by the same cylinder, so they differ by what the skin and
    /// the head did, as two scans unwrapped alike do), each vertex's UV point followed into
    /// the scan's unwrap and taken on the scan's surface there. `pose` maps the reference
    /// into the scan (the rigid alignment); `fit_on_scan` (one position per reference
    /// vertex) stands where the flow does not: a vertex keeps the flow's point only when it
    /// landed inside the scan's unwrap, the flow is confident there (at least
    /// `min_confidence`), the space is not degenerate there (stretch at most
    /// [`SPACE_MAX_STRETCH`]), and the point lies within `far` of the fit. The flow starts
    /// from the configured pre-alignment and is steered by the automatic matches and
    /// `extra`.
    #[allow(clippy::too_many_arguments)]
    pub fn register_unwrapped(
        &self,
        source: &BakeSource,
        pose: &crate::geom::Similarity,
        fit_on_scan: &[[f32; 3]],
        extra: &[crate::flow::Match],
        stretch: &[f64],
        far: f64,
        min_confidence: f32,
    ) -> Result<SpaceRegistration> {
        let frame = self.space.frame.as_ref().ok_or_else(|| {
            Error::invalid("the registration space has no cylinder to unwrap the scan by")
        })?;
        let (w, h) = (self.space.width, self.space.height);
        let (mesh, baked, depth) = super::bake::unwrap_scan(source, frame, &pose.inverse(), w, h)?;
        // the bake moves into the prepared scan (and its map back out at the end): no copy
        // of the map lives beside the flow
        let bake_valid = baked.valid_fraction;
        let target =
            PreparedScan::with_map_prioritised(mesh, baked.map, baked.valid, Some(&depth))?;
        let (flow, run) = self.reference.flow_to_with(&target, None, extra)?;
        let followed = self.reference.resample(&target, &flow)?;
        let before = self.reference.alignment(&target, &Flow::zeros(w, h));
        let after = self.reference.alignment(&target, &flow);
        let vc = super::confidence::registration_confidence(
            &self.reference,
            &target,
            &followed,
            &after.warped,
            true,
        )?;
        let fit = self.space.gather(fit_on_scan);
        let silhouette = &self.silhouette;
        let n = fit.len();
        let mut confidence: Vec<f32> = match &vc {
            Some(c) => c.confidence.clone(),
            None => vec![1.0; n],
        };
        // the gate on the flow takes the confidence without its forward-backward cue: on
        // this path the flow's outliers (`carry`) and the other gates do that cue's work,
        // and it held the fit where the flow was right (measured: atlas sample the same,
        // hard sample 0.195 → 0.181 mm visible, 0.332 → 0.303 face); the reported
        // confidence keeps all three cues
        let gate: Vec<f32> = match &vc {
            Some(c) => c.without_fb.clone(),
            None => vec![1.0; n],
        };
        let mut positions = fit.clone();
        let mut on_scan = vec![false; n];
        for v in 0..n {
            let p = followed.positions[v];
            let ok = followed.status[v] == VertexStatus::Inside
                && !silhouette[v]
                && gate[v] >= min_confidence
                && stretch.get(v).copied().unwrap_or(0.0) <= SPACE_MAX_STRETCH
                && (super::dist(&p, &fit[v]) as f64) <= far;
            if ok {
                positions[v] = p;
                on_scan[v] = true;
            } else {
                confidence[v] = 0.0;
            }
        }
        Ok(SpaceRegistration {
            positions,
            on_scan,
            flow,
            run,
            followed,
            confidence,
            vertex_confidence: vc,
            before,
            after,
            bake_valid,
            proxy_map: target.map,
        })
    }

    /// Per vertex of the space's mesh: it lies on a silhouette of the space's projection,
    /// an edge of the shown part where the reference's surface goes on out of sight (behind
    /// an ear, into a nostril). There the projection is not continuous: a point moved by a
    /// fraction of a texel may land on the surface behind, so the geometric fit stands.
    /// `reference_tris`: the reference's own triangles.
    pub fn silhouette_vertices(&self, reference_tris: &[[u32; 3]]) -> Vec<bool> {
        use std::collections::HashMap;
        let s = &self.space;
        let key = |a: u32, b: u32| (a.min(b), a.max(b));
        // edges of the space's mesh (in reference vertex numbers) used by one shown triangle
        let mut shown: HashMap<(u32, u32), u32> = HashMap::new();
        for t in &s.tris {
            for k in 0..3 {
                let (a, b) = (
                    s.vertex_of[t[k] as usize],
                    s.vertex_of[t[(k + 1) % 3] as usize],
                );
                *shown.entry(key(a, b)).or_insert(0) += 1;
            }
        }
        let mut all: HashMap<(u32, u32), u32> = HashMap::new();
        for t in reference_tris {
            for k in 0..3 {
                *all.entry(key(t[k], t[(k + 1) % 3])).or_insert(0) += 1;
            }
        }
        let mut edge = vec![false; s.vertex_of.len()];
        for t in &s.tris {
            for k in 0..3 {
                let (i, j) = (t[k] as usize, t[(k + 1) % 3] as usize);
                let e = key(s.vertex_of[i], s.vertex_of[j]);
                if shown.get(&e) == Some(&1) && all.get(&e).copied().unwrap_or(0) >= 2 {
                    edge[i] = true;
                    edge[j] = true;
                }
            }
        }
        // of those, the ones at a jump of the projection's depth (the frontmost surface's
        // distance from the axis) within two texels: where the hidden surface is behind
        // another (an ear's rim over the head); the lips' line and the eyelids, where the
        // surface turns away without anything behind it, keep the flow
        let (Some(frame), Some(depth)) = (s.frame.as_ref(), self.depth_map()) else {
            return edge;
        };
        let (w, h) = (s.width, s.height);
        let jump = SILHOUETTE_DEPTH_JUMP * frame.radius;
        let mut first_uv = vec![u32::MAX; s.vertex_of.len()];
        for (t, ut) in s.tris.iter().zip(&s.uv_tris) {
            for k in 0..3 {
                if first_uv[t[k] as usize] == u32::MAX {
                    first_uv[t[k] as usize] = ut[k];
                }
            }
        }
        (0..edge.len())
            .map(|v| {
                if !edge[v] || first_uv[v] == u32::MAX {
                    return false;
                }
                let uv = s.uvs[first_uv[v] as usize];
                let c = texel_from_uv(
                    [(uv[0] as f64).rem_euclid(1.0), uv[1] as f64],
                    [0.0, 0.0],
                    w,
                    h,
                );
                let (cx, cy) = (c[0].round() as isize, c[1].round() as isize);
                let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
                for y in cy - 2..=cy + 2 {
                    for x in cx - 2..=cx + 2 {
                        if x < 0 || y < 0 || x >= w as isize || y >= h as isize {
                            continue;
                        }
                        let d = depth[y as usize * w + x as usize];
                        if d.is_finite() {
                            lo = lo.min(d);
                            hi = hi.max(d);
                        }
                    }
                }
                hi > lo && (hi - lo) as f64 > jump
            })
            .collect()
    }

    /// The space's depth map: per texel, the shown surface's distance from the cylinder's
    /// axis (NaN where nothing is shown); `None` for a space without a cylinder.
    fn depth_map(&self) -> Option<Vec<f32>> {
        let s = &self.space;
        let frame = s.frame.as_ref()?;
        let r = crate::uv::rasterise(&s.uvs, &s.uv_tris, s.width, s.height).ok()?;
        let pos = self.reference.scan.positions();
        let radius: Vec<f32> = pos.iter().map(|p| frame.polar(*p).2 as f32).collect();
        Some(
            r.hits
                .iter()
                .map(|h| {
                    if h.tri == u32::MAX {
                        return f32::NAN;
                    }
                    let t = s.tris[h.tri as usize];
                    (0..3).map(|k| h.bary[k] * radius[t[k] as usize]).sum()
                })
                .collect(),
        )
    }

    /// Per reference triangle: its index among the space's triangles (`u32::MAX` where the
    /// space does not show it).
    fn space_triangles(&self) -> Vec<u32> {
        let s = &self.space;
        let mut in_space =
            vec![u32::MAX; s.tri_of.iter().map(|&t| t as usize + 1).max().unwrap_or(0)];
        for (i, &t) in s.tri_of.iter().enumerate() {
            in_space[t as usize] = i as u32;
        }
        in_space
    }

    /// The texel of the point at `bary` in the space's triangle `tri`.
    fn texel_in_space(&self, tri: usize, bary: [f64; 3]) -> [f32; 2] {
        let s = &self.space;
        let ut = s.uv_tris[tri];
        let uv = [0, 1].map(|i| {
            (0..3)
                .map(|k| bary[k] * s.uvs[ut[k] as usize][i] as f64)
                .sum::<f64>()
        });
        let t = texel_from_uv(uv, [0.0, 0.0], self.reference.width, self.reference.height);
        [t[0] as f32, t[1] as f32]
    }

    /// [`Self::landmark_matches`] for [`Self::register_unwrapped`]: the scan's landmark at
    /// its texel in the scan's unwrap (`pose` maps the reference into the scan).
    pub fn landmark_matches_unwrapped(
        &self,
        pairs: &[super::geometry::LandmarkPair],
        pose: &crate::geom::Similarity,
    ) -> Vec<([f32; 2], [f32; 2], f32)> {
        let s = &self.space;
        let Some(frame) = s.frame.as_ref() else {
            return Vec::new();
        };
        let in_space = self.space_triangles();
        let (w, h) = (self.reference.width, self.reference.height);
        let to_ref = pose.inverse();
        pairs
            .iter()
            .filter_map(|p| {
                let st = *in_space.get(p.face as usize)?;
                if st == u32::MAX {
                    return None;
                }
                let from = self.texel_in_space(st as usize, p.bary);
                let q = frame.uv(to_ref.apply(p.scan));
                let to = texel_from_uv([q[0].rem_euclid(1.0), q[1]], [0.0, 0.0], w, h);
                Some((from, [to[0] as f32, to[1] as f32], p.weight))
            })
            .collect()
    }
}

impl PreparedSpace {
    /// Landmark pairs as flow constraints in the space's texels: the reference's landmark
    /// at its UV in the space (where its face is in the space), the scan's at the space UV
    /// of its nearest point on the fit (the reference fitted to the scan, positions per
    /// reference vertex). Returns (reference texel, scan texel, weight).
    pub fn landmark_matches(
        &self,
        pairs: &[super::geometry::LandmarkPair],
        fit: &[[f32; 3]],
    ) -> Vec<([f32; 2], [f32; 2], f32)> {
        if pairs.is_empty() {
            return Vec::new();
        }
        let s = &self.space;
        let in_space = self.space_triangles();
        let Ok(mesh) = s.mesh(s.gather(fit), None) else {
            return Vec::new();
        };
        let Ok(surface) = crate::geom::Surface::new(&mesh) else {
            return Vec::new();
        };
        pairs
            .iter()
            .filter_map(|p| {
                let st = *in_space.get(p.face as usize)?;
                if st == u32::MAX {
                    return None;
                }
                let from = self.texel_in_space(st as usize, p.bary);
                let (t, b, d) = surface.closest(p.scan.map(f64::from));
                (d <= self.bake.max_distance).then(|| (from, self.texel_in_space(t, b), p.weight))
            })
            .collect()
    }
}

/// Length of the bounding-box diagonal of `pos`.
pub fn diagonal(pos: &[[f32; 3]]) -> f64 {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in pos {
        for c in 0..3 {
            lo[c] = lo[c].min(p[c] as f64);
            hi[c] = hi[c].max(p[c] as f64);
        }
    }
    if !lo[0].is_finite() {
        return 0.0;
    }
    ((hi[0] - lo[0]).powi(2) + (hi[1] - lo[1]).powi(2) + (hi[2] - lo[2]).powi(2)).sqrt()
}

/// Puts points on the scan: each point of `points` (with the normal of the surface it lies
/// on in `normals`) goes to its closest scan point where that is valid (near, normals
/// agreeing, not on the rim); the others stay. Returns how many moved.
pub fn onto_scan(
    source: &BakeSource,
    points: &mut [[f32; 3]],
    normals: &[[f32; 3]],
    params: &BakeParams,
) -> Vec<bool> {
    use rayon::prelude::*;
    let pos = source.scan.positions();
    let tris = source.scan.tris();
    points
        .par_iter_mut()
        .zip(normals.par_iter())
        .map(|(p, n)| {
            let x = p.map(f64::from);
            let nn = n.map(f64::from);
            if nn == [0.0; 3] {
                return false;
            }
            match source.valid_point(x, nn, params) {
                Some((t, b, _)) => {
                    let tri = tris[t];
                    let mut q = [0.0f64; 3];
                    for k in 0..3 {
                        for c in 0..3 {
                            q[c] += b[k] * pos[tri[k] as usize][c] as f64;
                        }
                    }
                    *p = q.map(|v| v as f32);
                    true
                }
                None => false,
            }
        })
        .collect()
}

/// Area-weighted vertex normals of a mesh (zero for vertices of no triangle with area).
pub fn vertex_normals(pos: &[[f32; 3]], tris: &[[u32; 3]]) -> Vec<[f32; 3]> {
    let mut n = vec![[0.0f64; 3]; pos.len()];
    for t in tris {
        let [a, b, c] = t.map(|k| pos[k as usize].map(f64::from));
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let f = [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ];
        for &k in t {
            for i in 0..3 {
                n[k as usize][i] += f[i];
            }
        }
    }
    n.into_iter()
        .map(|v| {
            let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            if l > 0.0 {
                v.map(|x| (x / l) as f32)
            } else {
                [0.0; 3]
            }
        })
        .collect()
}
