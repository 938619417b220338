//! A small software renderer for model pictures: orthographic projection, z-buffer,
//! Lambert shading with smooth (area-weighted) vertex normals, two-sided.
//!
//! The camera looks along −z of the view frame (x right, y up), the frame being the mesh's
//! `world` frame turned by `yaw` degrees about +y (positive yaw shows the mesh's left side,
//! +x, turned towards the camera); the sample head faces +z, so yaw 0 is a front view.

use crate::error::{Error, Result};
use crate::image::Image;

/// Base colour of the clay material (linear RGB, 0..1).
const CLAY: [f32; 3] = [0.82, 0.74, 0.66];
/// Light direction in the view frame (towards the light; normalised in use).
const LIGHT: [f64; 3] = [-0.4, 0.5, 1.0];
const AMBIENT: f64 = 0.18;
/// Fraction of a tile the framed shapes fill.
const FILL: f64 = 0.92;

fn rotate_yaw(p: [f32; 3], yaw: f64) -> [f64; 3] {
    let (s, c) = yaw.to_radians().sin_cos();
    let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
    [c * x + s * z, y, -s * x + c * z]
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn normalise(a: [f64; 3]) -> [f64; 3] {
    let l = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    if l > 0.0 {
        [a[0] / l, a[1] / l, a[2] / l]
    } else {
        [0.0, 0.0, 1.0]
    }
}

/// Area-weighted vertex normals of a triangle mesh (zero-area triangles add nothing).
pub fn vertex_normals(p: &[[f64; 3]], tris: &[[u32; 3]]) -> Vec<[f64; 3]> {
    let mut n = vec![[0.0f64; 3]; p.len()];
    for t in tris {
        let [a, b, c] = t.map(|i| p[i as usize]);
        let f = cross(sub(b, a), sub(c, a)); // length = twice the area
        for &i in t {
            for k in 0..3 {
                n[i as usize][k] += f[k];
            }
        }
    }
    n.into_iter().map(normalise).collect()
}

/// Renders `shapes` (one topology, `tris`) side by side, one row per entry of `yaws`, each
/// in a `tile × tile` cell; within a row all shapes share one framing, so their sizes
/// compare. White background.
pub fn render_shapes(
    shapes: &[&[[f32; 3]]],
    tris: &[[u32; 3]],
    tile: usize,
    yaws: &[f64],
) -> Result<Image> {
    if shapes.is_empty() || yaws.is_empty() || !(8..=8192).contains(&tile) {
        return Err(Error::invalid(
            "render: need at least one shape and one view, tiles of 8..8192 pixels",
        ));
    }
    let nv = shapes[0].len();
    if shapes.iter().any(|s| s.len() != nv) {
        return Err(Error::invalid("render: shapes of different vertex counts"));
    }
    if let Some(t) = tris.iter().find(|t| t.iter().any(|&i| i as usize >= nv)) {
        return Err(Error::invalid(format!(
            "render: triangle {t:?} out of range ({nv} vertices)"
        )));
    }
    let (w, h) = (tile * shapes.len(), tile * yaws.len());
    let mut img = Image::new(w, h, 3);
    img.data.iter_mut().for_each(|v| *v = 1.0);
    let light = normalise(LIGHT);
    for (row, &yaw) in yaws.iter().enumerate() {
        let views: Vec<Vec<[f64; 3]>> = shapes
            .iter()
            .map(|s| s.iter().map(|&p| rotate_yaw(p, yaw)).collect())
            .collect();
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for v in views.iter().flatten() {
            for k in 0..2 {
                lo[k] = lo[k].min(v[k]);
                hi[k] = hi[k].max(v[k]);
            }
        }
        let extent = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-12);
        let scale = FILL * tile as f64 / extent;
        let centre = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
        for (col, v) in views.iter().enumerate() {
            let normals = vertex_normals(v, tris);
            let screen: Vec<[f64; 3]> = v
                .iter()
                .map(|p| {
                    [
                        (p[0] - centre[0]) * scale + tile as f64 / 2.0,
                        tile as f64 / 2.0 - (p[1] - centre[1]) * scale,
                        p[2],
                    ]
                })
                .collect();
            let mut depth = vec![f64::NEG_INFINITY; tile * tile];
            let mut shade = vec![f64::NAN; tile * tile];
            for t in tris {
                raster_triangle(t, &screen, &normals, light, tile, &mut depth, &mut shade);
            }
            let n = w * h;
            for y in 0..tile {
                for x in 0..tile {
                    let s = shade[y * tile + x];
                    if s.is_nan() {
                        continue;
                    }
                    let o = (row * tile + y) * w + col * tile + x;
                    for c in 0..3 {
                        img.data[c * n + o] = (CLAY[c] as f64 * s) as f32;
                    }
                }
            }
        }
    }
    Ok(img)
}

fn raster_triangle(
    t: &[u32; 3],
    screen: &[[f64; 3]],
    normals: &[[f64; 3]],
    light: [f64; 3],
    tile: usize,
    depth: &mut [f64],
    shade: &mut [f64],
) {
    let [a, b, c] = t.map(|i| screen[i as usize]);
    let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
    if area.abs() < 1e-12 {
        return;
    }
    let x0 = a[0].min(b[0]).min(c[0]).floor().max(0.0) as usize;
    let y0 = a[1].min(b[1]).min(c[1]).floor().max(0.0) as usize;
    let x1 = (a[0].max(b[0]).max(c[0]).ceil() as i64).clamp(0, tile as i64 - 1) as usize;
    let y1 = (a[1].max(b[1]).max(c[1]).ceil() as i64).clamp(0, tile as i64 - 1) as usize;
    let [na, nb, nc] = t.map(|i| normals[i as usize]);
    for y in y0..=y1 {
        let py = y as f64 + 0.5;
        for x in x0..=x1 {
            let px = x as f64 + 0.5;
            let wa = ((b[0] - px) * (c[1] - py) - (b[1] - py) * (c[0] - px)) / area;
            let wb = ((c[0] - px) * (a[1] - py) - (c[1] - py) * (a[0] - px)) / area;
            let wc = 1.0 - wa - wb;
            if wa < 0.0 || wb < 0.0 || wc < 0.0 {
                continue;
            }
            let z = wa * a[2] + wb * b[2] + wc * c[2];
            let i = y * tile + x;
            if z <= depth[i] {
                continue;
            }
            depth[i] = z;
            let mut nrm = normalise([
                wa * na[0] + wb * nb[0] + wc * nc[0],
                wa * na[1] + wb * nb[1] + wc * nc[1],
                wa * na[2] + wb * nb[2] + wc * nc[2],
            ]);
            if nrm[2] < 0.0 {
                nrm = [-nrm[0], -nrm[1], -nrm[2]]; // two-sided: the side facing the camera
            }
            let lambert = (nrm[0] * light[0] + nrm[1] * light[1] + nrm[2] * light[2]).max(0.0);
            shade[i] = AMBIENT + (1.0 - AMBIENT) * lambert;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_square_facing_the_camera_is_lit_and_framed() {
        let p = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
        ];
        let tris = [[0, 1, 2], [0, 2, 3]];
        let img = render_shapes(&[&p], &tris, 50, &[0.0]).unwrap();
        let light = normalise(LIGHT);
        let expect = (AMBIENT + (1.0 - AMBIENT) * light[2]) as f32 * CLAY[0];
        assert!((img.get(0, 25, 25) - expect).abs() < 1e-5);
        // framed to 92 %: the corner pixel is background
        assert_eq!(img.get(0, 0, 0), 1.0);
        // seen edge-on (yaw 90) a flat square covers (almost) nothing
        let side = render_shapes(&[&p], &tris, 50, &[90.0]).unwrap();
        let covered = side.plane(0).iter().filter(|&&v| v < 1.0).count();
        assert!(covered < 50 * 3, "{covered}");
    }

    #[test]
    fn nearer_triangle_wins() {
        // two overlapping squares at different depths, the near one tilted away from the
        // light (darker); drawn in either order, the near one shows
        let p = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.2, 0.2, 1.6],
            [0.8, 0.2, 1.0],
            [0.8, 0.8, 1.0],
            [0.2, 0.8, 1.6],
        ];
        let tris = [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]];
        let img = render_shapes(&[&p], &tris, 100, &[0.0]).unwrap();
        let back_only = render_shapes(&[&p[..4]], &[[0, 1, 2], [0, 2, 3]], 100, &[0.0]).unwrap();
        assert!((img.get(0, 50, 50) - back_only.get(0, 50, 50)).abs() > 0.1);
        let reversed = [[4, 5, 6], [4, 6, 7], [0, 1, 2], [0, 2, 3]];
        let img2 = render_shapes(&[&p], &reversed, 100, &[0.0]).unwrap();
        assert_eq!(img.data, img2.data);
    }
}
