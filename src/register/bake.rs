//! Baking a scan's texture into a layout of another surface: for each texel of the layout,
//! its point on that surface (the reference, or the reference fitted to the scan), the
//! closest point of the scan, the scan's UV there and the scan's colour. The scan's own
//! layout then no longer matters: any number of charts, rotated or mirrored, any tiles.
//!
//! A texel is valid when the scan point exists within [`BakeParams::max_distance`], the
//! normals of the two surfaces there agree within [`BakeParams::max_normal_angle_deg`], and
//! the closest point is not on the scan's rim (a hole or the edge of what was captured):
//! the flow gets no data term elsewhere, and the gutters are filled by push-pull.

use crate::error::{Error, Result};
use crate::geom::Surface;
use crate::image::{fill_outside, gaussian_blur, sample_bilinear, Image};
use crate::mesh::Scan;
use crate::uv::{rasterise, texel_from_uv};
use rayon::prelude::*;

/// Settings of a bake.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct BakeParams {
    /// Farthest a scan point may be from the layout's surface point (mesh units).
    pub max_distance: f64,
    /// Largest angle between the two surfaces' normals.
    pub max_normal_angle_deg: f64,
}

/// A scan prepared as the source of bakes: its closest-point structure, face normals, rim
/// edges and a texture prefiltered for the density of the layouts it is baked into.
pub struct BakeSource<'a> {
    pub scan: &'a Scan,
    pub surface: Surface,
    normals: Vec<[f32; 3]>,
    /// Per triangle, per edge (k, k+1): the edge belongs to this triangle alone.
    rim: Vec<[bool; 3]>,
    /// UV chart (island) of each triangle of the scan.
    chart: Vec<u32>,
    /// The scan's UV units per mesh unit (median-free: from total areas), and two texels
    /// of its texture in UV units.
    uv_per_unit: f64,
    uv_slack: f64,
    /// The scan's own texture where it is not denser than the layouts (borrowed, not
    /// copied), else its prefiltered copy.
    texture: std::borrow::Cow<'a, Image>,
}

impl<'a> BakeSource<'a> {
    /// Prepares `scan` for bakes into layouts of `layout_density` texels per mesh unit
    /// (the scan's texture is blurred where it is denser, so that a bake does not alias).
    pub fn new(scan: &'a Scan, layout_density: f64) -> Result<Self> {
        let tex = scan
            .texture()
            .ok_or_else(|| Error::invalid("the scan has no texture to bake"))?;
        Self::from_texture(scan, std::borrow::Cow::Borrowed(tex), layout_density)
    }

    /// [`BakeSource::new`] with the scan's texture given apart (taken out of the scan by a
    /// caller that needs it no more): prefiltered in place of it where it is denser than
    /// the layouts, so that the two are not held at once.
    pub fn with_texture(scan: &'a Scan, texture: Image, layout_density: f64) -> Result<Self> {
        Self::from_texture(scan, std::borrow::Cow::Owned(texture), layout_density)
    }

    fn from_texture(
        scan: &'a Scan,
        tex: std::borrow::Cow<'a, Image>,
        layout_density: f64,
    ) -> Result<Self> {
        let surface = Surface::new(scan).map_err(Error::invalid)?;
        let pos = scan.positions();
        let normals = scan
            .tris()
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|k| pos[k as usize]);
                let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
                let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
                let n = [
                    u[1] * v[2] - u[2] * v[1],
                    u[2] * v[0] - u[0] * v[2],
                    u[0] * v[1] - u[1] * v[0],
                ];
                let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                if l > 0.0 {
                    n.map(|x| x / l)
                } else {
                    [0.0; 3]
                }
            })
            .collect();
        let rim = rim_edges(scan.tris());
        let chart = crate::uv::uv_islands(scan.uvs(), scan.uv_tris())?.tri_island;
        let own = texture_density(scan, tex.width, tex.height);
        let ratio = if layout_density > 0.0 && own > 0.0 {
            own / layout_density
        } else {
            1.0
        };
        let tw = tex.width.max(1);
        let texture = if ratio > 1.0 {
            std::borrow::Cow::Owned(gaussian_blur(
                &tex,
                0.5 * (ratio * ratio - 1.0).sqrt() as f32,
            ))
        } else {
            tex
        };
        Ok(BakeSource {
            scan,
            surface,
            normals,
            rim,
            chart,
            uv_per_unit: own / tw as f64,
            uv_slack: 2.0 / tw as f64,
            texture,
        })
    }

    /// The scan's colour (all channels) at `uv` of its own layout (bilinear).
    fn colour(&self, uv: [f64; 2], out: &mut [f32]) {
        let t = &self.texture;
        let p = texel_from_uv(
            [uv[0].rem_euclid(1.0), uv[1].rem_euclid(1.0)],
            [0.0; 2],
            t.width,
            t.height,
        );
        let n = t.width * t.height;
        for (c, o) in out.iter_mut().enumerate().take(t.channels) {
            *o = sample_bilinear(
                &t.data[c * n..(c + 1) * n],
                t.width,
                t.height,
                p[0] as f32,
                p[1] as f32,
            );
        }
    }

    /// The closest scan point to `x` if it is valid for a surface of normal `n` at `x`:
    /// triangle, barycentric coordinates and distance.
    pub fn valid_point(
        &self,
        x: [f64; 3],
        n: [f64; 3],
        params: &BakeParams,
    ) -> Option<(usize, [f64; 3], f64)> {
        if self.surface.box_distance(x) > params.max_distance {
            return None;
        }
        let (t, b, d) = self.surface.closest(x);
        if d > params.max_distance {
            return None;
        }
        let sn = self.normals[t];
        let cos = sn[0] as f64 * n[0] + sn[1] as f64 * n[1] + sn[2] as f64 * n[2];
        if cos < params.max_normal_angle_deg.to_radians().cos() {
            return None;
        }
        // on the rim: the point lies beyond what the scan shows (a hole, its edge)
        if d > 1e-4 * params.max_distance {
            for k in 0..3 {
                // edge (k, k+1) is where the opposite corner's coordinate vanishes
                if self.rim[t][k] && b[(k + 2) % 3] < 1e-6 {
                    return None;
                }
            }
        }
        Some((t, b, d))
    }
}

impl BakeSource<'_> {
    /// The scan's own UV at its valid counterpart of point `x` of a surface with normal
    /// `n` ([`Self::valid_point`]).
    pub fn uv_at(&self, x: [f64; 3], n: [f64; 3], params: &BakeParams) -> Option<[f64; 2]> {
        let (t, b, _) = self.valid_point(x, n, params)?;
        let ut = self.scan.uv_tris()[t];
        let uvs = self.scan.uvs();
        Some([0, 1].map(|i| (0..3).map(|k| b[k] * uvs[ut[k] as usize][i] as f64).sum()))
    }
}

/// Texels per mesh unit of a layout at `w × h`: the square root of the covered texels per
/// unit of surface area.
pub fn texture_density(scan: &Scan, w: usize, h: usize) -> f64 {
    let uvs = scan.uvs();
    let pos = scan.positions();
    let (mut a2, mut a3) = (0.0f64, 0.0f64);
    for (t, ut) in scan.tris().iter().zip(scan.uv_tris()) {
        let [p, q, r] = ut.map(|k| uvs[k as usize].map(f64::from));
        a2 += 0.5 * ((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])).abs();
        a3 += super::space::tri_area(pos, *t);
    }
    if a3 > 0.0 {
        (a2 * w as f64 * h as f64 / a3).sqrt()
    } else {
        0.0
    }
}

/// Per triangle and edge `(k, k+1)`: used by this triangle only.
fn rim_edges(tris: &[[u32; 3]]) -> Vec<[bool; 3]> {
    let mut count: std::collections::HashMap<(u32, u32), u32> = Default::default();
    for t in tris {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *count.entry((a.min(b), a.max(b))).or_insert(0) += 1;
        }
    }
    tris.iter()
        .map(|t| {
            [0, 1, 2].map(|k| {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                count[&(a.min(b), a.max(b))] == 1
            })
        })
        .collect()
}

/// A bake: the map, its validity (1 where the scan gave the colour) and the share of the
/// layout's texels that are valid.
#[derive(Clone, Debug)]
pub struct Baked {
    pub map: Image,
    pub valid: Vec<f32>,
    pub valid_fraction: f64,
}

/// Bakes `source` into the layout `mesh` (its positions the surface whose texels are
/// looked up on the scan, its UVs the layout) at `w × h`. Texels outside the layout's
/// triangles and invalid ones are filled by push-pull from the valid ones.
///
/// The scan point is found once per vertex of `mesh`; inside a triangle whose three
/// corners found valid points in one chart of the scan, the scan's UV is interpolated
/// with the texel's barycentric coordinates (the map from one surface's triangle to the
/// other's layout is close to affine at that size: a fraction of a texel); elsewhere
/// (chart edges of the scan, corners without a counterpart) each texel is looked up on
/// its own. One closest-point query per vertex instead of per texel: 0.2 s instead of
/// 3 s for a 1024×690 bake of the sample (2 threads, loaded machine).
pub fn bake(
    mesh: &Scan,
    source: &BakeSource,
    w: usize,
    h: usize,
    params: &BakeParams,
) -> Result<Baked> {
    let raster = rasterise(mesh.uvs(), mesh.uv_tris(), w, h)?;
    let pos = mesh.positions();
    let tris = mesh.tris();
    let suv = source.scan.uvs();
    let stris = source.scan.uv_tris();
    let scan_uv = |st: usize, sb: [f64; 3]| -> [f64; 2] {
        let ut = stris[st];
        [0, 1].map(|i| {
            (0..3)
                .map(|k| sb[k] * suv[ut[k] as usize][i] as f64)
                .sum::<f64>()
        })
    };
    // per vertex of the layout's mesh: its scan point's chart and UV, if valid
    let vn = super::proxy::vertex_normals(pos, tris);
    let corner: Vec<Option<(u32, [f64; 2])>> = pos
        .par_iter()
        .zip(vn.par_iter())
        .map(|(p, nv)| {
            if *nv == [0.0; 3] {
                return None;
            }
            let (st, sb, _) = source.valid_point(p.map(f64::from), nv.map(f64::from), params)?;
            Some((source.chart[st], scan_uv(st, sb)))
        })
        .collect();
    // per triangle: the three corners' scan UVs when they are valid in one chart
    let fast: Vec<Option<[[f64; 2]; 3]>> = tris
        .iter()
        .map(|t| {
            let c = t.map(|k| corner[k as usize]);
            match c {
                [Some(a), Some(b), Some(d)] if a.0 == b.0 && a.0 == d.0 => {
                    let uv = [a.1, b.1, d.1];
                    // one chart is not enough: a cylindrical layout's chart meets itself
                    // across its seam; the corners' UVs must lie as close as their points
                    let near = (0..3).all(|k| {
                        let (i, j) = (t[k] as usize, t[(k + 1) % 3] as usize);
                        let d3 = dist3(pos[i], pos[j]);
                        let d2 = ((uv[k][0] - uv[(k + 1) % 3][0]).powi(2)
                            + (uv[k][1] - uv[(k + 1) % 3][1]).powi(2))
                        .sqrt();
                        d2 <= 4.0 * d3 * source.uv_per_unit + source.uv_slack
                    });
                    near.then_some(uv)
                }
                _ => None,
            }
        })
        .collect();
    // per triangle of the slow path: whether all of it lies beyond `max_distance` of the
    // scan (a part of the head that the scan does not show), so that its texels need no
    // closest-point query each: every point of it is within `r` of its centroid `c`, so
    // its distance is at least d(c) - r (r a hundredth larger: the raster's barycentric
    // coordinates stray ~1e-3 past the edges; and a margin for the f32 queries)
    let beyond: Vec<bool> = tris
        .par_iter()
        .zip(fast.par_iter())
        .map(|(t, f)| {
            if f.is_some() {
                return false;
            }
            let [a, b, cc] = t.map(|k| pos[k as usize].map(f64::from));
            let c = [0, 1, 2].map(|i| (a[i] + b[i] + cc[i]) / 3.0);
            let r = [a, b, cc]
                .iter()
                .map(|p| {
                    ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt()
                })
                .fold(0.0, f64::max);
            let margin =
                1e-3 * params.max_distance + 1e-5 * (c[0].abs() + c[1].abs() + c[2].abs() + r);
            let reach = params.max_distance + 1.01 * r + margin;
            source.surface.box_distance(c) > reach || source.surface.closest(c).2 > reach
        })
        .collect();
    Ok(colour_texels(source, raster, |hit| {
        let bary = hit.bary.map(|v| v as f64);
        let q = match &fast[hit.tri as usize] {
            Some(uv) => {
                [0, 1].map(|i| bary[0] * uv[0][i] + bary[1] * uv[1][i] + bary[2] * uv[2][i])
            }
            None if beyond[hit.tri as usize] => return None,
            None => {
                let t = tris[hit.tri as usize];
                let [a, b, cc] = t.map(|k| pos[k as usize].map(f64::from));
                let p = [0, 1, 2].map(|i| bary[0] * a[i] + bary[1] * b[i] + bary[2] * cc[i]);
                let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
                let v = [cc[0] - a[0], cc[1] - a[1], cc[2] - a[2]];
                let nn = [
                    u[1] * v[2] - u[2] * v[1],
                    u[2] * v[0] - u[0] * v[2],
                    u[0] * v[1] - u[1] * v[0],
                ];
                let l = (nn[0] * nn[0] + nn[1] * nn[1] + nn[2] * nn[2]).sqrt();
                if l <= 0.0 {
                    return None;
                }
                let nrm = nn.map(|x| x / l);
                let (st, sb, _) = source.valid_point(p, nrm, params)?;
                scan_uv(st, sb)
            }
        };
        Some(q)
    }))
}

fn dist3(a: [f32; 3], b: [f32; 3]) -> f64 {
    let d = [0, 1, 2].map(|i| (a[i] - b[i]) as f64);
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
}

/// A scan unwrapped by the registration space's own projection: the scan brought into the
/// reference's frame by `to_reference` (the inverse of its rigid pose) and unwrapped about
/// the space's cylinder as the reference was ([`CylinderFrame::unwrap`]), with its colours
/// rasterised into that layout at `w × h` from its own texture. This is the map that a
/// scanner whose unwrap is the reference's would have written, whatever layout the scan
/// came with, so the flow compares two projections of skin alike. The returned mesh keeps
/// the scan's positions (its own frame) and holds the shown triangles, with the unwrap as
/// its UVs and no texture (the map is the returned bake's); `valid` is 1 where a
/// triangle covers the texel; last, each shown triangle's distance from the axis.
pub fn unwrap_scan(
    source: &BakeSource,
    frame: &crate::register::space::CylinderFrame,
    to_reference: &crate::geom::Similarity,
    w: usize,
    h: usize,
) -> Result<(Scan, Baked, Vec<f32>)> {
    let scan = source.scan;
    let mut in_ref = scan.positions().to_vec();
    to_reference.apply_all(&mut in_ref);
    let un = frame.unwrap(&in_ref, scan.tris(), w, h)?;
    if un.tri_of.is_empty() {
        return Err(Error::invalid(
            "the scan shows no triangle in the registration space's unwrap",
        ));
    }
    let tris: Vec<[u32; 3]> = un.tri_of.iter().map(|&f| scan.tris()[f as usize]).collect();
    let baked = transfer(source, &un.uvs, &un.uv_tris, &un.tri_of, w, h)?;
    let mesh = Scan::new(crate::mesh::ScanParts {
        positions: scan.positions().to_vec(),
        tris,
        uvs: un.uvs,
        uv_tris: un.uv_tris,
        // no texture: the map is `baked.map` (a copy here would double the largest buffer
        // of the scan's flow stage)
        ..Default::default()
    })?;
    Ok((mesh, baked, un.depth))
}

/// The scan's colours carried into another layout of its own triangles: `uv_tris[i]` (into
/// `uvs`) lays out the scan's triangle `tri_of[i]`, and each texel of that layout at
/// `w × h` takes the scan's colour at the same barycentric point of the triangle in the
/// scan's own layout (no closest-point search: the layouts share the surface). `valid` is 1
/// where a triangle covers the texel; the rest is filled by push-pull.
pub fn transfer(
    source: &BakeSource,
    uvs: &[[f32; 2]],
    uv_tris: &[[u32; 3]],
    tri_of: &[u32],
    w: usize,
    h: usize,
) -> Result<Baked> {
    let raster = rasterise(uvs, uv_tris, w, h)?;
    let suv = source.scan.uvs();
    let stris = source.scan.uv_tris();
    Ok(colour_texels(source, raster, |hit| {
        let ut = tri_of
            .get(hit.tri as usize)
            .and_then(|&f| stris.get(f as usize))?;
        Some([0, 1].map(|i| {
            (0..3)
                .map(|k| hit.bary[k] as f64 * suv[ut[k] as usize][i] as f64)
                .sum::<f64>()
        }))
    }))
}

/// The scan's colours at the texels of `raster` that `scan_uv` maps to a point of the scan's
/// own layout (the rest invalid, filled by push-pull), rows in parallel; the valid fraction
/// is over the covered texels. What [`bake`] and [`transfer`] share: they differ only in how
/// a texel finds its scan UV.
fn colour_texels<F>(source: &BakeSource, raster: crate::uv::UvRaster, scan_uv: F) -> Baked
where
    F: Fn(crate::uv::UvHit) -> Option<[f64; 2]> + Sync,
{
    let (w, h) = (raster.width, raster.height);
    let ch = source.texture.channels;
    let n = w * h;
    let mut map = Image::new(w, h, ch);
    let mut valid = vec![0.0f32; n];
    {
        // each worker writes its own row of every plane (no row copies gathered first)
        let planes = crate::image::RowWriter(map.data.as_mut_ptr());
        let (raster, scan_uv) = (&raster, &scan_uv);
        valid
            .par_chunks_mut(w)
            .enumerate()
            .for_each(move |(y, val)| {
                let mut c = [0.0f32; 4];
                for x in 0..w {
                    let hit = raster.at(x, y);
                    if hit.tri == u32::MAX {
                        continue;
                    }
                    let Some(q) = scan_uv(hit) else {
                        continue;
                    };
                    source.colour(q, &mut c[..ch]);
                    for (k, &v) in c[..ch].iter().enumerate() {
                        // SAFETY: texel (x, y) of plane k is written by row y's worker
                        // only; k·n + y·w + x < ch·n = map.data.len().
                        unsafe { *planes.at(k * n + y * w + x) = v };
                    }
                    val[x] = 1.0;
                }
            });
    }
    let covered = raster.covered().max(1);
    // the raster is done with before the push-pull fill, which needs memory of its own
    drop(raster);
    let valid_fraction = valid.iter().filter(|v| **v > 0.5).count() as f64 / covered as f64;
    fill_outside(&mut map, &valid);
    Baked {
        map,
        valid,
        valid_fraction,
    }
}
