//! UV-space geometry of a layout (`uvs` + one `uv_tris` entry per triangle): rasterising,
//! point location, islands (charts) and flip/overlap analysis.
//!
//! Functions take plain slices so they work on any layout (a [`crate::mesh::Scan`]'s
//! `uvs()`/`uv_tris()`, or one made by registration); they validate indices and
//! coordinates and return an error naming the first bad triangle or coordinate.

mod draw;
mod flips;
mod locate;
mod raster;

pub use draw::draw_uv_layout;
pub use flips::{
    analyse_flips, analyse_flips_by_group, flips_json, tile_of_triangle, uv_signed_area2,
    FlipParams, FlipReport, TileReport, MAX_TILES,
};
pub use locate::{UvLocation, UvLocator};
pub use raster::{
    behind_in_part, coverage_count, rasterise, rasterise_frontmost, rasterise_tile, texel_from_uv,
    uv_from_texel, UvHit, UvRaster,
};

use crate::error::{Error, Result};

/// Checks a layout: every index in range, every coordinate finite, at least one triangle.
pub fn check_layout(uvs: &[[f32; 2]], tris: &[[u32; 3]]) -> Result<()> {
    if tris.is_empty() {
        return Err(Error::invalid("UV layout has no triangles"));
    }
    if let Some(i) = uvs
        .iter()
        .position(|p| !p[0].is_finite() || !p[1].is_finite())
    {
        return Err(Error::invalid(format!(
            "UV layout: texture coordinate {i} is not finite"
        )));
    }
    let n = uvs.len();
    if let Some(f) = tris.iter().position(|t| t.iter().any(|&i| i as usize >= n)) {
        return Err(Error::invalid(format!(
            "UV layout: triangle {f} has a texture-coordinate index out of range ({:?}, there are {n})",
            tris[f]
        )));
    }
    Ok(())
}

/// UV islands (charts): triangles connected through shared texture-coordinate indices.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UvIslands {
    /// Number of islands.
    pub count: usize,
    /// Island of each triangle, numbered `0..count` in order of first appearance.
    pub tri_island: Vec<u32>,
}

/// Finds the UV islands by union-find over the triangles' texture-coordinate indices (two
/// triangles are in one island when they share a `uv` index, directly or through others;
/// coincident but distinct indices, as on a seam, do not connect).
pub fn uv_islands(uvs: &[[f32; 2]], tris: &[[u32; 3]]) -> Result<UvIslands> {
    check_layout(uvs, tris)?;
    let mut parent: Vec<u32> = (0..uvs.len() as u32).collect();
    fn find(p: &mut [u32], mut x: u32) -> u32 {
        while p[x as usize] != x {
            let g = p[p[x as usize] as usize];
            p[x as usize] = g;
            x = g;
        }
        x
    }
    for t in tris {
        for &v in &t[1..] {
            let a = find(&mut parent, t[0]);
            let b = find(&mut parent, v);
            if a != b {
                parent[a.max(b) as usize] = a.min(b);
            }
        }
    }
    let mut id = vec![u32::MAX; uvs.len()];
    let mut count = 0u32;
    let tri_island = tris
        .iter()
        .map(|t| {
            let r = find(&mut parent, t[0]) as usize;
            if id[r] == u32::MAX {
                id[r] = count;
                count += 1;
            }
            id[r]
        })
        .collect();
    Ok(UvIslands {
        count: count as usize,
        tri_island,
    })
}

/// A UV layout as a 2-D mesh in `texel` coordinates of a `width × height` image (UV (0, 0)
/// is the bottom-left corner, (1, 1) the top-right): the Laplacian mesh that the flow lays
/// over a UV map. Vertices are the texture coordinates, triangles the per-corner UV indices.
pub fn texel_mesh(
    uvs: &[[f32; 2]],
    uv_tris: &[[u32; 3]],
    width: usize,
    height: usize,
) -> crate::Result<crate::geom::TriMesh2> {
    let verts = uvs
        .iter()
        .map(|uv| {
            let t = texel_from_uv([uv[0] as f64, uv[1] as f64], [0.0, 0.0], width, height);
            [t[0] as f32, t[1] as f32]
        })
        .collect();
    crate::geom::TriMesh2::new(verts, uv_tris.to_vec())
}
