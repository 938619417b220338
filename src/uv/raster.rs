//! Rasterising a UV layout: per texel centre, the covering triangle and its barycentric
//! coordinates.
//!
//! Sample points are texel centres: texel `(x, y)` samples `uv = ((x + 0.5) / W,
//! 1 - (y + 0.5) / H)` (plus the tile offset). Coverage is decided exactly, on vertex
//! coordinates snapped to 1/256 texel with integer edge functions and a top-left fill rule,
//! so a texel centre on an edge shared by two triangles belongs to exactly one of them: a
//! watertight layout has no cracks and no double coverage. Both orientations are
//! rasterised (flipped triangles are covered too). Barycentric coordinates are computed in
//! f64 from the unsnapped coordinates (so they may be off the [0, 1] range by ~1e-3 at edges).
//!
//! Triangles whose texel coordinates exceed ±2^20 (a million texels off the raster) are
//! skipped and counted in [`UvRaster::skipped`].

use super::check_layout;
use crate::error::{Error, Result};
use rayon::prelude::*;

const SUB: f64 = 256.0;
const BAND: usize = 4;
const LIMIT: f64 = 1_048_576.0;

/// The triangle covering one texel and the barycentric coordinates of the texel centre in
/// it (in the triangle's corner order). `tri == u32::MAX` means no triangle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UvHit {
    pub tri: u32,
    pub bary: [f32; 3],
}

impl UvHit {
    /// The empty texel.
    pub const NONE: UvHit = UvHit {
        tri: u32::MAX,
        bary: [0.0; 3],
    };
}

/// A rasterised UV layout, `width × height` texels, row-major (`hits[y * width + x]`).
#[derive(Clone, Debug)]
pub struct UvRaster {
    pub width: usize,
    pub height: usize,
    /// Per texel: the lowest-numbered covering triangle, or [`UvHit::NONE`].
    pub hits: Vec<UvHit>,
    /// Triangles not rasterised because their coordinates are absurdly far off the raster.
    pub skipped: usize,
}

impl UvRaster {
    /// The hit at texel (x, y).
    pub fn at(&self, x: usize, y: usize) -> UvHit {
        self.hits[y * self.width + x]
    }
    /// Coverage mask: 1 where a triangle covers the texel centre, else 0.
    pub fn coverage_mask(&self) -> Vec<u8> {
        self.hits
            .iter()
            .map(|h| (h.tri != u32::MAX) as u8)
            .collect()
    }
    /// Number of covered texels.
    pub fn covered(&self) -> usize {
        self.hits.iter().filter(|h| h.tri != u32::MAX).count()
    }
}

/// `texel` coordinates of a `uv` point in a `width × height` raster of the unit tile whose
/// lower-left corner is `tile` (x right, y down, pixel centres at integers).
#[inline]
pub fn texel_from_uv(uv: [f64; 2], tile: [f64; 2], width: usize, height: usize) -> [f64; 2] {
    [
        (uv[0] - tile[0]) * width as f64 - 0.5,
        (1.0 - (uv[1] - tile[1])) * height as f64 - 0.5,
    ]
}

/// `uv` coordinates of a `texel` point (inverse of [`texel_from_uv`]).
#[inline]
pub fn uv_from_texel(t: [f64; 2], tile: [f64; 2], width: usize, height: usize) -> [f64; 2] {
    [
        (t[0] + 0.5) / width as f64 + tile[0],
        1.0 - (t[1] + 0.5) / height as f64 + tile[1],
    ]
}

pub(crate) struct Prep {
    pub id: u32,
    /// Snapped corners, reordered to positive orientation.
    v: [[i64; 2]; 3],
    /// Unsnapped texel corners in the original order.
    f: [[f64; 2]; 3],
    x0: usize,
    x1: usize,
    y0: usize,
    y1: usize,
}

fn floor_div(a: i64, b: i64) -> i64 {
    a.div_euclid(b)
}
fn ceil_div(a: i64, b: i64) -> i64 {
    -((-a).div_euclid(b))
}

/// Prepares triangles `ids` of the layout for a raster of the tile `tile`. Returns the
/// prepared triangles (in `ids` order) and how many were skipped as too far off.
pub(crate) fn prepare(
    uvs: &[[f32; 2]],
    tris: &[[u32; 3]],
    ids: impl Iterator<Item = u32>,
    tile: [f64; 2],
    width: usize,
    height: usize,
) -> (Vec<Prep>, usize) {
    let mut out = Vec::new();
    let mut skipped = 0;
    let s = SUB as i64;
    for id in ids {
        let t = tris[id as usize];
        let mut f = [[0.0f64; 2]; 3];
        for k in 0..3 {
            let uv = uvs[t[k] as usize];
            f[k] = texel_from_uv([uv[0] as f64, uv[1] as f64], tile, width, height);
        }
        if f.iter().flatten().any(|c| c.abs() > LIMIT) {
            skipped += 1;
            continue;
        }
        let mut v = [[0i64; 2]; 3];
        for k in 0..3 {
            v[k] = [
                (f[k][0] * SUB).round() as i64,
                (f[k][1] * SUB).round() as i64,
            ];
        }
        let area = edge(v[0], v[1], v[2]);
        if area == 0 {
            continue; // covers no sample point
        }
        if area < 0 {
            v.swap(1, 2);
        }
        let minx = v.iter().map(|p| p[0]).min().unwrap_or(0);
        let maxx = v.iter().map(|p| p[0]).max().unwrap_or(0);
        let miny = v.iter().map(|p| p[1]).min().unwrap_or(0);
        let maxy = v.iter().map(|p| p[1]).max().unwrap_or(0);
        let x0 = ceil_div(minx, s).max(0);
        let x1 = floor_div(maxx, s).min(width as i64 - 1);
        let y0 = ceil_div(miny, s).max(0);
        let y1 = floor_div(maxy, s).min(height as i64 - 1);
        if x0 > x1 || y0 > y1 {
            continue;
        }
        out.push(Prep {
            id,
            v,
            f,
            x0: x0 as usize,
            x1: x1 as usize,
            y0: y0 as usize,
            y1: y1 as usize,
        });
    }
    (out, skipped)
}

/// Edge function of edge a→b at p (twice the signed area of a, b, p).
#[inline]
fn edge(a: [i64; 2], b: [i64; 2], p: [i64; 2]) -> i64 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

/// 0 for a top-left edge (samples on it are inside), 1 otherwise.
#[inline]
fn bias(a: [i64; 2], b: [i64; 2]) -> i64 {
    let d = [b[0] - a[0], b[1] - a[1]];
    if d[1] > 0 || (d[1] == 0 && d[0] < 0) {
        0
    } else {
        1
    }
}

impl Prep {
    /// Calls `f(x, y)` for every covered texel centre with `y` in `ylo..yhi`.
    #[inline]
    fn for_each(&self, ylo: usize, yhi: usize, mut f: impl FnMut(usize, usize)) {
        let [a, b, c] = self.v;
        let s = SUB as i64;
        let (bab, bbc, bca) = (bias(a, b), bias(b, c), bias(c, a));
        let (dab, dbc, dca) = (-(b[1] - a[1]) * s, -(c[1] - b[1]) * s, -(a[1] - c[1]) * s);
        for y in self.y0.max(ylo)..=self.y1.min(yhi.saturating_sub(1)) {
            let p = [self.x0 as i64 * s, y as i64 * s];
            let (mut eab, mut ebc, mut eca) = (edge(a, b, p), edge(b, c, p), edge(c, a, p));
            for x in self.x0..=self.x1 {
                if eab >= bab && ebc >= bbc && eca >= bca {
                    f(x, y);
                }
                eab += dab;
                ebc += dbc;
                eca += dca;
            }
        }
    }

    /// Barycentric coordinates of texel centre (x, y), original corner order.
    #[inline]
    fn bary(&self, x: usize, y: usize) -> [f32; 3] {
        let [a, b, c] = self.f;
        let p = [x as f64, y as f64];
        let ar = |a: [f64; 2], b: [f64; 2], c: [f64; 2]| {
            (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        };
        let d = ar(a, b, c);
        if d == 0.0 {
            return [1.0 / 3.0; 3];
        }
        let l0 = ar(p, b, c) / d;
        let l1 = ar(a, p, c) / d;
        [l0 as f32, l1 as f32, (1.0 - l0 - l1) as f32]
    }
}

/// Runs `f(prep, x, y, &mut cell)` for every covered texel, in parallel over bands of rows;
/// within a band triangles are visited in `preps` order.
pub(crate) fn for_each_covered<T, F>(
    preps: &[Prep],
    width: usize,
    height: usize,
    out: &mut [T],
    f: F,
) where
    T: Send,
    F: Fn(&Prep, usize, usize, &mut T) + Sync,
{
    let bins = band_bins(preps, height);
    out.par_chunks_mut(BAND * width)
        .zip(bins.par_iter())
        .enumerate()
        .for_each(|(b, (rows, bin))| {
            let ylo = b * BAND;
            let yhi = (ylo + BAND).min(height);
            for &i in bin {
                let p = &preps[i as usize];
                p.for_each(ylo, yhi, |x, y| {
                    f(p, x, y, &mut rows[(y - ylo) * width + x])
                });
            }
        });
}

/// Per band of [`BAND`] rows: the indices into `preps` of the triangles whose rows meet it,
/// ascending.
fn band_bins(preps: &[Prep], height: usize) -> Vec<Vec<u32>> {
    let mut bins: Vec<Vec<u32>> = vec![Vec::new(); height.div_ceil(BAND)];
    for (i, p) in preps.iter().enumerate() {
        for band in bins.iter_mut().take(p.y1 / BAND + 1).skip(p.y0 / BAND) {
            band.push(i as u32);
        }
    }
    bins
}

fn check_size(width: usize, height: usize) -> Result<()> {
    if width == 0 || height == 0 || width > 65536 || height > 65536 {
        return Err(Error::invalid(format!(
            "raster size {width}×{height} is invalid (each side 1..=65536)"
        )));
    }
    Ok(())
}

/// Rasterises the unit tile `[0,1]²` of a UV layout at `width × height` (see the module
/// docs for sampling and the fill rule). Where triangles overlap, the lowest-numbered one
/// is reported.
pub fn rasterise(
    uvs: &[[f32; 2]],
    tris: &[[u32; 3]],
    width: usize,
    height: usize,
) -> Result<UvRaster> {
    rasterise_tile(uvs, tris, None, [0, 0], width, height)
}

/// Validates a layout and raster size and prepares the triangles of one tile (all of them,
/// or the ascending indices in `subset`) for [`rasterise_tile`] and [`coverage_count`].
fn prepare_tile(
    uvs: &[[f32; 2]],
    tris: &[[u32; 3]],
    subset: Option<&[u32]>,
    tile: [i32; 2],
    width: usize,
    height: usize,
) -> Result<(Vec<Prep>, usize)> {
    check_layout(uvs, tris)?;
    check_size(width, height)?;
    let t = [tile[0] as f64, tile[1] as f64];
    Ok(match subset {
        Some(s) => prepare(
            uvs,
            tris,
            s.iter().copied().filter(|&i| (i as usize) < tris.len()),
            t,
            width,
            height,
        ),
        None => prepare(uvs, tris, 0..tris.len() as u32, t, width, height),
    })
}

/// Rasterises the tile whose lower-left corner is `tile` (UDIM-style tiles: u in
/// `tile[0]..tile[0]+1`), optionally only the triangles `subset` (ascending indices).
pub fn rasterise_tile(
    uvs: &[[f32; 2]],
    tris: &[[u32; 3]],
    subset: Option<&[u32]>,
    tile: [i32; 2],
    width: usize,
    height: usize,
) -> Result<UvRaster> {
    let (preps, skipped) = prepare_tile(uvs, tris, subset, tile, width, height)?;
    let mut hits = vec![UvHit::NONE; width * height];
    for_each_covered(&preps, width, height, &mut hits, |p, x, y, h| {
        if h.tri == u32::MAX {
            *h = UvHit {
                tri: p.id,
                bary: p.bary(x, y),
            };
        }
    });
    Ok(UvRaster {
        width,
        height,
        hits,
        skipped,
    })
}

/// Rasterises the unit tile `[0,1]²` keeping, where triangles overlap, the one that is
/// frontmost by `depth` (a value per triangle corner, interpolated with the barycentric
/// coordinates; the largest wins, ties to the lowest-numbered triangle). Used for made
/// layouts that project a surface (a cylindrical unwrap: depth = distance from the axis,
/// so the outer surface wins over what it hides).
pub fn rasterise_frontmost(
    uvs: &[[f32; 2]],
    tris: &[[u32; 3]],
    depth: &[[f32; 3]],
    width: usize,
    height: usize,
) -> Result<UvRaster> {
    if depth.len() != tris.len() {
        return Err(Error::invalid(format!(
            "{} depth triples for {} triangles",
            depth.len(),
            tris.len()
        )));
    }
    let (preps, skipped) = prepare_tile(uvs, tris, None, [0, 0], width, height)?;
    let mut best: Vec<(UvHit, f32)> = vec![(UvHit::NONE, f32::NEG_INFINITY); width * height];
    for_each_covered(&preps, width, height, &mut best, |p, x, y, h| {
        let bary = p.bary(x, y);
        let d = depth[p.id as usize];
        let z = bary[0] * d[0] + bary[1] * d[1] + bary[2] * d[2];
        if z > h.1 || (z == h.1 && p.id < h.0.tri) {
            *h = (UvHit { tri: p.id, bary }, z);
        }
    });
    Ok(UvRaster {
        width,
        height,
        hits: best.into_iter().map(|b| b.0).collect(),
        skipped,
    })
}

/// How many triangles cover each texel centre of a tile (saturating at 255), with the same
/// sampling and fill rule as [`rasterise_tile`]: a texel on an edge shared by two
/// triangles counts once, so counts above one are true overlaps.
pub fn coverage_count(
    uvs: &[[f32; 2]],
    tris: &[[u32; 3]],
    subset: Option<&[u32]>,
    tile: [i32; 2],
    width: usize,
    height: usize,
) -> Result<Vec<u8>> {
    let (preps, _) = prepare_tile(uvs, tris, subset, tile, width, height)?;
    let mut count = vec![0u8; width * height];
    for_each_covered(&preps, width, height, &mut count, |_, _, _, c| {
        *c = c.saturating_add(1)
    });
    Ok(count)
}

/// The triangles of `subset` (ascending indices) that are partly behind others of the
/// subset: where two or more cover a texel centre of the unit tile at `width × height`,
/// every one but the frontmost there by `depth` (a value per corner, interpolated; the
/// largest wins, ties to the lower index). Same sampling and fill rule as
/// [`rasterise_tile`], so triangles that only share an edge never count. Used to make a
/// projected layout one-to-one (a point of it must find the surface that is in front).
pub fn behind_in_part(
    uvs: &[[f32; 2]],
    tris: &[[u32; 3]],
    subset: &[u32],
    depth: &[[f32; 3]],
    width: usize,
    height: usize,
) -> Result<Vec<bool>> {
    use std::sync::atomic::{AtomicBool, Ordering};
    if depth.len() != tris.len() {
        return Err(Error::invalid(format!(
            "{} depth triples for {} triangles",
            depth.len(),
            tris.len()
        )));
    }
    let (preps, _) = prepare_tile(uvs, tris, Some(subset), [0, 0], width, height)?;
    let at = |p: &Prep, x: usize, y: usize| -> f32 {
        let b = p.bary(x, y);
        let d = depth[p.id as usize];
        b[0] * d[0] + b[1] * d[1] + b[2] * d[2]
    };
    // band by band, each with its own buffer (a few rows, in cache: the whole raster's
    // would be 67 MB at 4096 × 2048, faulted in and written once). Per texel: the
    // triangle frontmost so far and its depth, computed only once a second triangle
    // covers the texel (most texels have one). Every comparison marks its loser: a
    // triangle is behind another at some texel exactly when it loses there, on arrival or
    // when displaced (it covers each texel once, so it cannot win back a texel it lost).
    let behind: Vec<AtomicBool> = (0..tris.len()).map(|_| AtomicBool::new(false)).collect();
    const EMPTY: (f32, u32, bool) = (0.0, u32::MAX, false);
    band_bins(&preps, height)
        .par_iter()
        .enumerate()
        .for_each_init(
            || vec![EMPTY; BAND * width],
            |front, (b, bin)| {
                let ylo = b * BAND;
                let yhi = (ylo + BAND).min(height);
                front.fill(EMPTY);
                for &i in bin {
                    let p = &preps[i as usize];
                    p.for_each(ylo, yhi, |x, y| {
                        let c = &mut front[(y - ylo) * width + x];
                        if c.1 == u32::MAX {
                            *c = (0.0, i, false);
                            return;
                        }
                        let held = &preps[c.1 as usize];
                        if !c.2 {
                            *c = (at(held, x, y), c.1, true);
                        }
                        let d = at(p, x, y);
                        // the largest depth wins, ties to the lower index (NaN never wins)
                        if d > c.0 || (d == c.0 && p.id < held.id) {
                            behind[held.id as usize].store(true, Ordering::Relaxed);
                            *c = (d, i, true);
                        } else {
                            behind[p.id as usize].store(true, Ordering::Relaxed);
                        }
                    });
                }
            },
        );
    Ok(behind.into_iter().map(AtomicBool::into_inner).collect())
}
