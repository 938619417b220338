//! Drawing a UV layout for people: edges over the texture, flipped triangles red,
//! overlapping texels yellow.

use super::{check_layout, coverage_count, texel_from_uv, tile_of_triangle, FlipReport};
use crate::error::{Error, Result};
use crate::image::Image;

/// Largest picture [`draw_uv_layout`] makes, in pixels.
const MAX_PIXELS: usize = 128 * 1024 * 1024;

/// Draws the layout as an RGB image of `resolution × resolution` pixels per tile, the
/// tiles of `report` side by side (u to the right, v up). The background is `texture`
/// (resized to one tile) on tile (0, 0) and mid grey elsewhere or when there is none;
/// every edge is drawn in dark blue, then texels of flipped triangles are tinted red and
/// other overlapping texels yellow (over the edges, so that small dense regions stay visible).
pub fn draw_uv_layout(
    uvs: &[[f32; 2]],
    tris: &[[u32; 3]],
    report: &FlipReport,
    texture: Option<&Image>,
    resolution: usize,
) -> Result<Image> {
    check_layout(uvs, tris)?;
    let r = resolution.max(1);
    let (u0, u1) = tile_span(report.tiles.iter().map(|t| t.u));
    let (v0, v1) = tile_span(report.tiles.iter().map(|t| t.v));
    let (ntu, ntv) = ((u1 - u0 + 1) as usize, (v1 - v0 + 1) as usize);
    let (w, h) = (ntu * r, ntv * r);
    if w * h > MAX_PIXELS {
        return Err(Error::invalid(format!(
            "UV picture would be {w}×{h} pixels ({ntu}×{ntv} tiles); lower the resolution"
        )));
    }
    let mut img = Image::new(w, h, 3);
    img.data.iter_mut().for_each(|v| *v = 0.5);
    let n = w * h;
    let bg = texture.map(|t| {
        let t = if t.channels == 3 {
            t.clone()
        } else {
            Image::from_planes(t.width, t.height, 3, t.data.repeat(3))
        };
        crate::image::resize(&t, r, r)
    });
    let mut flipped = vec![false; tris.len()];
    for &i in &report.flipped_faces {
        if let Some(f) = flipped.get_mut(i as usize) {
            *f = true;
        }
    }
    let mut by_tile: std::collections::BTreeMap<([i32; 2], u32), Vec<u32>> = Default::default();
    for (i, &t) in tris.iter().enumerate() {
        let g = report
            .groups
            .as_ref()
            .and_then(|g| g.get(i).copied())
            .unwrap_or(0);
        by_tile
            .entry((tile_of_triangle(uvs, t), g))
            .or_default()
            .push(i as u32);
    }
    let origin = |tu: i32, tv: i32| ((tu - u0) as usize * r, (v1 - tv) as usize * r);
    if let Some(bg) = &bg {
        if (u0..=u1).contains(&0) && (v0..=v1).contains(&0) {
            let (ox, oy) = origin(0, 0);
            for c in 0..3 {
                for y in 0..r {
                    for x in 0..r {
                        img.data[c * n + (oy + y) * w + ox + x] = bg.get(c, x, y);
                    }
                }
            }
        }
    }
    for (&([tu, tv], _), ids) in &by_tile {
        if tu < u0 || tu > u1 || tv < v0 || tv > v1 {
            continue;
        }
        let (ox, oy) = origin(tu, tv);
        for &i in ids {
            let t = tris[i as usize];
            let p = t.map(|k| {
                let q = uvs[k as usize];
                texel_from_uv([q[0] as f64, q[1] as f64], [tu as f64, tv as f64], r, r)
            });
            for e in 0..3 {
                line(&mut img, ox, oy, r, p[e], p[(e + 1) % 3], [0.05, 0.1, 0.45]);
            }
        }
    }
    for (&([tu, tv], _), ids) in &by_tile {
        if tu < u0 || tu > u1 || tv < v0 || tv > v1 {
            continue;
        }
        let (ox, oy) = origin(tu, tv);
        let count = coverage_count(uvs, tris, Some(ids), [tu, tv], r, r)?;
        let flipped_ids: Vec<u32> = ids
            .iter()
            .copied()
            .filter(|&i| flipped[i as usize])
            .collect();
        let flipped_cover = if flipped_ids.is_empty() {
            vec![0u8; r * r]
        } else {
            coverage_count(uvs, tris, Some(&flipped_ids), [tu, tv], r, r)?
        };
        for y in 0..r {
            for x in 0..r {
                let k = y * r + x;
                let col = if flipped_cover[k] > 0 {
                    [1.0, 0.0, 0.0]
                } else if count[k] > 1 {
                    [1.0, 0.9, 0.0]
                } else {
                    continue;
                };
                let i = (oy + y) * w + ox + x;
                for (c, cv) in col.iter().enumerate() {
                    let p = &mut img.data[c * n + i];
                    *p = 0.35 * *p + 0.65 * cv;
                }
            }
        }
    }
    Ok(img)
}

fn tile_span(it: impl Iterator<Item = i32>) -> (i32, i32) {
    let (mut lo, mut hi) = (i32::MAX, i32::MIN);
    for x in it {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if lo > hi {
        (0, 0)
    } else {
        (lo, hi)
    }
}

/// A 1-pixel line between texel points of one tile, clipped to the tile.
fn line(img: &mut Image, ox: usize, oy: usize, r: usize, a: [f64; 2], b: [f64; 2], col: [f32; 3]) {
    let steps = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as usize).clamp(1, 4 * r);
    let (w, n) = (img.width, img.len());
    for s in 0..=steps {
        let t = s as f64 / steps as f64;
        let x = (a[0] + t * (b[0] - a[0])).round();
        let y = (a[1] + t * (b[1] - a[1])).round();
        if x < 0.0 || y < 0.0 || x >= r as f64 || y >= r as f64 {
            continue;
        }
        let i = (oy + y as usize) * w + ox + x as usize;
        for (c, cv) in col.iter().enumerate() {
            img.data[c * n + i] = *cv;
        }
    }
}
