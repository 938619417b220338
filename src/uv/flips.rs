//! Flip analysis of a UV layout: degenerate, flipped and overlapping UV triangles.
//!
//! - **Degenerate**: `|2·area| ≤ degenerate_rel_eps · L²` with `L` the triangle's longest
//!   UV edge (i.e. the height over the longest edge is at most `eps · L`); a triangle with
//!   two coincident corners or all three collinear is always degenerate. Scale- and
//!   rotation-invariant.
//! - **Flipped**: a non-degenerate triangle whose UV orientation is opposite to its island's
//!   majority, the majority being decided **by area**: the sign of the sum of the signed
//!   areas of the island's non-degenerate triangles (a tie counts as counter-clockwise).
//! - **Overlapping texels**: texel centres covered by more than one triangle, counted with
//!   the rasteriser's fill rule (so texels on shared edges count once) at `resolution²`
//!   texels per tile.
//! - **Tiles** (UDIM-style layouts, e.g. ICT-FaceKit's u in 0..7): each triangle belongs
//!   to the unit tile holding its UV centroid (`floor(u), floor(v)`); each tile is
//!   rasterised on its own at `u - tile_u, v - tile_v`, so overlaps are only counted within
//!   a tile (a triangle straddling a tile border is clipped to its own tile). Islands and
//!   flips do not depend on tiles. At most [`MAX_TILES`] tiles are analysed.

use super::{check_layout, coverage_count, uv_islands};
use crate::error::{Error, Result};
use rayon::prelude::*;
use std::collections::BTreeMap;

/// Layouts spanning more tiles (or, by group, tile-group pairs) than this are refused by [`analyse_flips`].
pub const MAX_TILES: usize = 1024;

/// Parameters of [`analyse_flips`].
#[derive(Clone, Debug)]
pub struct FlipParams {
    /// Texels per tile side for overlap counting (default 1024).
    pub resolution: usize,
    /// Relative area threshold for degenerate triangles (default 1e-6), see the module docs.
    pub degenerate_rel_eps: f64,
}

impl Default for FlipParams {
    fn default() -> Self {
        FlipParams {
            resolution: 1024,
            degenerate_rel_eps: 1e-6,
        }
    }
}

/// Per-tile figures.
#[derive(Clone, Debug, serde::Serialize, PartialEq)]
pub struct TileReport {
    /// Tile column (`floor(u)`).
    pub u: i32,
    /// Tile row (`floor(v)`).
    pub v: i32,
    /// UDIM number `1001 + u + 10·v` when `0 ≤ u < 10` and `v ≥ 0`.
    pub udim: Option<u32>,
    /// The group (material) these figures are for, when analysed by group.
    pub group: Option<u32>,
    pub triangles: usize,
    pub flipped: usize,
    pub degenerate: usize,
    pub overlapping_texels: usize,
}

/// The result of [`analyse_flips`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct FlipReport {
    pub triangles: usize,
    pub islands: usize,
    pub degenerate: usize,
    pub flipped: usize,
    /// Sum over tiles.
    pub overlapping_texels: usize,
    /// Texels per tile side used for overlaps.
    pub resolution: usize,
    /// Tiles holding at least one triangle, ordered by (v, u).
    pub tiles: Vec<TileReport>,
    pub flipped_faces: Vec<u32>,
    pub degenerate_faces: Vec<u32>,
    /// Island of every triangle (see [`super::UvIslands`]).
    #[serde(skip)]
    pub tri_island: Vec<u32>,
    /// The per-triangle groups overlaps were counted in, if any.
    #[serde(skip)]
    pub groups: Option<Vec<u32>>,
}

/// The document `uvtrack flips --json` prints for the mesh file `mesh` (loaded as `scan`):
/// the report's fields, each tile's material name (when the report was made by material),
/// the mesh's path and its vertex count.
pub fn flips_json(
    report: &FlipReport,
    mesh: &std::path::Path,
    scan: &crate::mesh::Scan,
) -> Result<serde_json::Value> {
    let mut v = serde_json::to_value(report).map_err(|e| Error::invalid(e.to_string()))?;
    if let Some(tiles) = v["tiles"].as_array_mut() {
        for (t, r) in tiles.iter_mut().zip(&report.tiles) {
            if let Some(name) = r.group.and_then(|g| scan.material_names().get(g as usize)) {
                t["material"] = if name.is_empty() { "(none)" } else { name }.into();
            }
        }
    }
    v["mesh"] = mesh.display().to_string().into();
    v["vertices"] = scan.positions().len().into();
    Ok(v)
}

/// Twice the signed area of UV triangle `t` (positive counter-clockwise with v up), in f64.
pub fn uv_signed_area2(uvs: &[[f32; 2]], t: [u32; 3]) -> f64 {
    let p = t.map(|i| {
        let q = uvs[i as usize];
        [q[0] as f64, q[1] as f64]
    });
    (p[1][0] - p[0][0]) * (p[2][1] - p[0][1]) - (p[1][1] - p[0][1]) * (p[2][0] - p[0][0])
}

/// The tile `(floor(u), floor(v))` of the triangle's UV centroid.
pub fn tile_of_triangle(uvs: &[[f32; 2]], t: [u32; 3]) -> [i32; 2] {
    let mut c = [0.0f64; 2];
    for i in t {
        let q = uvs[i as usize];
        c[0] += q[0] as f64 / 3.0;
        c[1] += q[1] as f64 / 3.0;
    }
    [
        c[0].floor().clamp(-1e6, 1e6) as i32,
        c[1].floor().clamp(-1e6, 1e6) as i32,
    ]
}

fn is_degenerate(uvs: &[[f32; 2]], t: [u32; 3], eps: f64) -> (bool, f64) {
    let a2 = uv_signed_area2(uvs, t);
    let p = t.map(|i| uvs[i as usize]);
    let mut l2 = 0.0f64;
    for k in 0..3 {
        let (a, b) = (p[k], p[(k + 1) % 3]);
        let d = [(b[0] - a[0]) as f64, (b[1] - a[1]) as f64];
        l2 = l2.max(d[0] * d[0] + d[1] * d[1]);
    }
    (a2 == 0.0 || a2.abs() <= eps * l2, a2)
}

/// Analyses a UV layout for degenerate, flipped and overlapping triangles (see the module
/// docs for the definitions and for tiles).
pub fn analyse_flips(
    uvs: &[[f32; 2]],
    tris: &[[u32; 3]],
    params: &FlipParams,
) -> Result<FlipReport> {
    analyse_flips_by_group(uvs, tris, None, params)
}

/// [`analyse_flips`] with overlaps counted separately within each group of triangles
/// (`groups[i]` for triangle `i`, e.g. its material): texels covered by triangles of two
/// different groups are not overlaps. Tiles are then reported per (tile, group).
pub fn analyse_flips_by_group(
    uvs: &[[f32; 2]],
    tris: &[[u32; 3]],
    groups: Option<&[u32]>,
    params: &FlipParams,
) -> Result<FlipReport> {
    check_layout(uvs, tris)?;
    if let Some(g) = groups {
        if g.len() != tris.len() {
            return Err(Error::invalid(format!(
                "{} groups given for {} triangles",
                g.len(),
                tris.len()
            )));
        }
    }
    if params.resolution == 0 || params.resolution > 16384 {
        return Err(Error::invalid(format!(
            "flip-analysis resolution {} is out of range (1..=16384)",
            params.resolution
        )));
    }
    if params.degenerate_rel_eps.is_nan() || params.degenerate_rel_eps < 0.0 {
        return Err(Error::invalid("degenerate_rel_eps must be ≥ 0"));
    }
    let islands = uv_islands(uvs, tris)?;
    let info: Vec<(bool, f64)> = tris
        .par_iter()
        .map(|&t| is_degenerate(uvs, t, params.degenerate_rel_eps))
        .collect();
    let mut island_sum = vec![0.0f64; islands.count];
    for (i, &(deg, a)) in info.iter().enumerate() {
        if !deg {
            island_sum[islands.tri_island[i] as usize] += a;
        }
    }
    let mut flipped_faces = Vec::new();
    let mut degenerate_faces = Vec::new();
    for (i, &(deg, a)) in info.iter().enumerate() {
        if deg {
            degenerate_faces.push(i as u32);
        } else {
            let major_positive = island_sum[islands.tri_island[i] as usize] >= 0.0;
            if (a > 0.0) != major_positive {
                flipped_faces.push(i as u32);
            }
        }
    }
    let mut by_tile: BTreeMap<(i32, i32, u32), Vec<u32>> = BTreeMap::new();
    for (i, &t) in tris.iter().enumerate() {
        let [u, v] = tile_of_triangle(uvs, t);
        let g = groups.map_or(0, |g| g[i]);
        by_tile.entry((v, u, g)).or_default().push(i as u32);
    }
    if by_tile.len() > MAX_TILES {
        return Err(Error::invalid(format!(
            "UV layout spans {} tiles (more than {MAX_TILES}); its texture coordinates look broken",
            by_tile.len()
        )));
    }
    let is_flipped = {
        let mut f = vec![false; tris.len()];
        for &i in &flipped_faces {
            f[i as usize] = true;
        }
        f
    };
    let r = params.resolution;
    let mut tiles = Vec::with_capacity(by_tile.len());
    for ((v, u, g), ids) in &by_tile {
        let count = coverage_count(uvs, tris, Some(ids), [*u, *v], r, r)?;
        let overlapping = count.par_iter().filter(|&&c| c > 1).count();
        tiles.push(TileReport {
            u: *u,
            v: *v,
            udim: if (0..10).contains(u) && *v >= 0 {
                Some(1001 + *u as u32 + 10 * *v as u32)
            } else {
                None
            },
            group: groups.map(|_| *g),
            triangles: ids.len(),
            flipped: ids.iter().filter(|&&i| is_flipped[i as usize]).count(),
            degenerate: ids.iter().filter(|&&i| info[i as usize].0).count(),
            overlapping_texels: overlapping,
        });
    }
    Ok(FlipReport {
        triangles: tris.len(),
        islands: islands.count,
        degenerate: degenerate_faces.len(),
        flipped: flipped_faces.len(),
        overlapping_texels: tiles.iter().map(|t| t.overlapping_texels).sum(),
        resolution: r,
        tiles,
        flipped_faces,
        degenerate_faces,
        tri_island: islands.tri_island,
        groups: groups.map(<[u32]>::to_vec),
    })
}
