//! Texture baking through a UV layout: rasterise UV triangles (texel centres, tiny
//! tolerance), evaluate a colour per covered texel, dilate, fill the rest with grey.

use rayon::prelude::*;
use uvtrack::image::Image;

const NONE: u32 = u32::MAX;

/// The rasterised UV layout: per texel (row-major, row 0 at the top) the winning triangle
/// (`u32::MAX` where uncovered), the texel centre's barycentric coordinates in it and its
/// priority (−∞ where uncovered).
pub struct Raster {
    pub w: usize,
    pub h: usize,
    pub owner: Vec<u32>,
    pub bary: Vec<[f64; 3]>,
    pub best: Vec<f64>,
}

/// Bakes a `size × size` RGB texture. `color(tri, bary)` gives the colour of the surface
/// point with barycentric coordinates `bary` in triangle `tri`. Where UV triangles
/// overlap, the highest `prio(tri, bary)` wins (the outermost surface), ties to the lower
/// triangle index. Also returns the winning priority per texel (−∞ where uncovered).
pub fn bake<P, F>(
    vt: &[[f64; 2]],
    tri_vt: &[[u32; 3]],
    size: usize,
    prio: P,
    color: F,
) -> (Image, Vec<f64>)
where
    P: Fn(usize, [f64; 3]) -> f64,
    F: Fn(usize, [f64; 3]) -> [f32; 3] + Sync,
{
    let r = raster(vt, tri_vt, size, prio);
    let img = shade(&r, color);
    (img, r.best)
}

/// Rasterises the UV triangles at texel centres (tiny tolerance); where several cover a
/// texel, the highest `prio` wins, ties to the lower triangle index.
pub fn raster<P>(vt: &[[f64; 2]], tri_vt: &[[u32; 3]], size: usize, prio: P) -> Raster
where
    P: Fn(usize, [f64; 3]) -> f64,
{
    let (w, h) = (size, size);
    let mut owner = vec![NONE; w * h];
    let mut bary = vec![[0.0f64; 3]; w * h];
    let mut best = vec![f64::NEG_INFINITY; w * h];
    let tol = 1e-6;
    for (ti, t) in tri_vt.iter().enumerate() {
        // Texel coordinates of the corners: x = u·W − 0.5, y = (1 − v)·H − 0.5.
        let p: Vec<[f64; 2]> = t
            .iter()
            .map(|&k| {
                let q = vt[k as usize];
                [q[0] * w as f64 - 0.5, (1.0 - q[1]) * h as f64 - 0.5]
            })
            .collect();
        let d =
            (p[1][0] - p[0][0]) * (p[2][1] - p[0][1]) - (p[1][1] - p[0][1]) * (p[2][0] - p[0][0]);
        if d.abs() < 1e-14 {
            continue;
        }
        let x0 = p
            .iter()
            .map(|q| q[0])
            .fold(f64::INFINITY, f64::min)
            .floor()
            .max(0.0) as usize;
        let x1 = p
            .iter()
            .map(|q| q[0])
            .fold(f64::NEG_INFINITY, f64::max)
            .ceil()
            .min((w - 1) as f64);
        let y0 = p
            .iter()
            .map(|q| q[1])
            .fold(f64::INFINITY, f64::min)
            .floor()
            .max(0.0) as usize;
        let y1 = p
            .iter()
            .map(|q| q[1])
            .fold(f64::NEG_INFINITY, f64::max)
            .ceil()
            .min((h - 1) as f64);
        if x1 < 0.0 || y1 < 0.0 {
            continue;
        }
        for y in y0..=y1 as usize {
            for x in x0..=x1 as usize {
                let (px, py) = (x as f64, y as f64);
                let l1 = ((px - p[0][0]) * (p[2][1] - p[0][1])
                    - (py - p[0][1]) * (p[2][0] - p[0][0]))
                    / d;
                let l2 = ((p[1][0] - p[0][0]) * (py - p[0][1])
                    - (p[1][1] - p[0][1]) * (px - p[0][0]))
                    / d;
                let l0 = 1.0 - l1 - l2;
                if l0 >= -tol && l1 >= -tol && l2 >= -tol {
                    let b = [l0, l1, l2];
                    let q = prio(ti, b);
                    let i = y * w + x;
                    if owner[i] == NONE || q > best[i] {
                        owner[i] = ti as u32;
                        bary[i] = b;
                        best[i] = q;
                    }
                }
            }
        }
    }
    Raster {
        w,
        h,
        owner,
        bary,
        best,
    }
}

/// Colours the covered texels of a raster (`color(tri, bary)`), dilates the colours 4 texels
/// outward (each uncovered texel next to covered ones takes their mean, 4 rounds) and fills
/// the rest with flat grey.
pub fn shade<F>(r: &Raster, color: F) -> Image
where
    F: Fn(usize, [f64; 3]) -> [f32; 3] + Sync,
{
    let (w, h, owner, bary) = (r.w, r.h, &r.owner, &r.bary);
    let rgb: Vec<[f32; 3]> = (0..w * h)
        .into_par_iter()
        .map(|i| {
            if owner[i] == NONE {
                [0.0; 3]
            } else {
                let b = bary[i];
                let s = b[0] + b[1] + b[2];
                let b = [b[0].max(0.0) / s, b[1].max(0.0) / s, b[2].max(0.0) / s];
                color(owner[i] as usize, b)
            }
        })
        .collect();
    let mut covered: Vec<bool> = owner.iter().map(|&o| o != NONE).collect();
    let mut rgb = rgb;
    // Dilate 4 texels outward: each uncovered texel next to covered ones takes their mean.
    for _ in 0..4 {
        let mut next_rgb = rgb.clone();
        let mut next_cov = covered.clone();
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if covered[i] {
                    continue;
                }
                let mut s = [0.0f32; 3];
                let mut n = 0;
                for (dx, dy) in [
                    (-1i64, 0i64),
                    (1, 0),
                    (0, -1),
                    (0, 1),
                    (-1, -1),
                    (1, 1),
                    (-1, 1),
                    (1, -1),
                ] {
                    let (xx, yy) = (x as i64 + dx, y as i64 + dy);
                    if xx < 0 || yy < 0 || xx >= w as i64 || yy >= h as i64 {
                        continue;
                    }
                    let j = yy as usize * w + xx as usize;
                    if covered[j] {
                        for c in 0..3 {
                            s[c] += rgb[j][c];
                        }
                        n += 1;
                    }
                }
                if n > 0 {
                    next_rgb[i] = [s[0] / n as f32, s[1] / n as f32, s[2] / n as f32];
                    next_cov[i] = true;
                }
            }
        }
        rgb = next_rgb;
        covered = next_cov;
    }
    let mut img = Image::new(w, h, 3);
    for (i, (c, &cov)) in rgb.iter().zip(&covered).enumerate() {
        for (k, &ck) in c.iter().enumerate() {
            img.data[k * w * h + i] = if cov { ck.clamp(0.0, 1.0) } else { 0.5 };
        }
    }
    img
}

/// Interleaved 8-bit RGB of a planar image.
pub fn to_rgb8(img: &Image) -> Vec<u8> {
    let n = img.len();
    let mut raw = vec![0u8; n * 3];
    for c in 0..3 {
        for (i, &v) in img.plane(c).iter().enumerate() {
            raw[i * 3 + c] = (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
        }
    }
    raw
}
