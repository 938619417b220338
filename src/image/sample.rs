//! Interpolation, resizing and warping.

use super::Image;
use rayon::prelude::*;

/// The four pixel indices and bilinear weights of the point (x, y) in a `w × h` plane,
/// border clamped (the pixels and weights that [`sample_bilinear`] combines).
#[inline]
pub fn bilinear_stencil(x: f32, y: f32, w: usize, h: usize) -> [(u32, f32); 4] {
    let x = x.clamp(0.0, (w - 1) as f32);
    let y = y.clamp(0.0, (h - 1) as f32);
    let x0 = (x as usize).min(w.saturating_sub(2));
    let y0 = (y as usize).min(h.saturating_sub(2));
    let fx = x - x0 as f32;
    let fy = y - y0 as f32;
    let x1 = (x0 + 1).min(w - 1);
    let y1 = (y0 + 1).min(h - 1);
    [
        ((y0 * w + x0) as u32, (1.0 - fx) * (1.0 - fy)),
        ((y0 * w + x1) as u32, fx * (1.0 - fy)),
        ((y1 * w + x0) as u32, (1.0 - fx) * fy),
        ((y1 * w + x1) as u32, fx * fy),
    ]
}

/// Bilinear sample of one plane at (x, y), border clamped.
#[inline]
pub fn sample_bilinear(p: &[f32], w: usize, h: usize, x: f32, y: f32) -> f32 {
    bilinear_stencil(x, y, w, h)
        .iter()
        .map(|&(i, b)| b * p[i as usize])
        .sum()
}

#[inline]
fn cubic_weights(t: f32) -> [f32; 4] {
    // Catmull-Rom (Keys, a = −0.5).
    let t2 = t * t;
    let t3 = t2 * t;
    [
        -0.5 * t3 + t2 - 0.5 * t,
        1.5 * t3 - 2.5 * t2 + 1.0,
        -1.5 * t3 + 2.0 * t2 + 0.5 * t,
        0.5 * t3 - 0.5 * t2,
    ]
}

/// Bicubic (Catmull-Rom) sample of one plane at (x, y), border clamped.
#[inline]
pub fn sample_bicubic(p: &[f32], w: usize, h: usize, x: f32, y: f32) -> f32 {
    let x = x.clamp(0.0, (w - 1) as f32);
    let y = y.clamp(0.0, (h - 1) as f32);
    let xf = x.floor();
    let yf = y.floor();
    let wx = cubic_weights(x - xf);
    let wy = cubic_weights(y - yf);
    let xi = xf as isize;
    let yi = yf as isize;
    let mut s = 0.0;
    for (j, wyj) in wy.iter().enumerate() {
        let yy = (yi + j as isize - 1).clamp(0, h as isize - 1) as usize;
        let row = &p[yy * w..(yy + 1) * w];
        let mut r = 0.0;
        for (i, wxi) in wx.iter().enumerate() {
            let xx = (xi + i as isize - 1).clamp(0, w as isize - 1) as usize;
            r += wxi * row[xx];
        }
        s += wyj * r;
    }
    s
}

/// Resizes every channel to `nw × nh` by bilinear interpolation (pixel centres aligned).
/// Downsampling should be preceded by a blur.
pub fn resize(img: &Image, nw: usize, nh: usize) -> Image {
    let mut out = Image::new(nw, nh, img.channels);
    let sx = img.width as f32 / nw as f32;
    let sy = img.height as f32 / nh as f32;
    let n = img.len();
    out.data
        .par_chunks_mut(nw)
        .enumerate()
        .for_each(|(row, dst)| {
            let c = row / nh;
            let y = row % nh;
            let plane = &img.data[c * n..(c + 1) * n];
            let fy = (y as f32 + 0.5) * sy - 0.5;
            for (x, d) in dst.iter_mut().enumerate() {
                let fx = (x as f32 + 0.5) * sx - 0.5;
                *d = sample_bilinear(plane, img.width, img.height, fx, fy);
            }
        });
    out
}

/// Backward warp: `out(x) = img(x + w(x))` with bicubic interpolation.
/// `u`, `v` are planes of the image's size.
pub fn warp(img: &Image, u: &[f32], v: &[f32]) -> Image {
    let mut out = img.clone();
    warp_into(img, u, v, &mut out, None);
    out
}

/// Backward warp into a caller-allocated image. Where `outside` is given, it is set to 1
/// for pixels whose target lies outside the image (their value is clamped) and 0 elsewhere.
pub fn warp_into(img: &Image, u: &[f32], v: &[f32], out: &mut Image, outside: Option<&mut [u8]>) {
    let (w, h) = (img.width, img.height);
    let n = w * h;
    assert_eq!(u.len(), n);
    assert_eq!(v.len(), n);
    assert_eq!(out.data.len(), img.data.len());
    out.data
        .par_chunks_mut(w)
        .enumerate()
        .for_each(|(row, dst)| {
            let c = row / h;
            let y = row % h;
            let plane = &img.data[c * n..(c + 1) * n];
            for (x, d) in dst.iter_mut().enumerate() {
                let i = y * w + x;
                *d = sample_bicubic(plane, w, h, x as f32 + u[i], y as f32 + v[i]);
            }
        });
    if let Some(mask) = outside {
        mask.par_chunks_mut(w).enumerate().for_each(|(y, m)| {
            for (x, mv) in m.iter_mut().enumerate() {
                let i = y * w + x;
                let tx = x as f32 + u[i];
                let ty = y as f32 + v[i];
                *mv = (tx < 0.0 || ty < 0.0 || tx > (w - 1) as f32 || ty > (h - 1) as f32) as u8;
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn textured(w: usize, h: usize) -> Image {
        let mut img = Image::new(w, h, 2);
        for c in 0..2 {
            for y in 0..h {
                for x in 0..w {
                    img.data[(c * h + y) * w + x] =
                        0.5 + 0.3 * ((x as f32 * 0.4 + c as f32).sin() * (y as f32 * 0.3).cos());
                }
            }
        }
        img
    }

    #[test]
    fn warp_by_zero_flow_is_identity() {
        let img = textured(17, 11);
        let z = vec![0.0; 17 * 11];
        let out = warp(&img, &z, &z);
        for (a, b) in img.data.iter().zip(&out.data) {
            assert!((a - b).abs() < 1e-6);
        }
    }

    #[test]
    fn warp_by_integer_shift_moves_pixels() {
        let img = textured(20, 10);
        let n = 200;
        let u = vec![2.0; n];
        let v = vec![1.0; n];
        let out = warp(&img, &u, &v);
        for y in 0..8 {
            for x in 0..18 {
                assert!((out.get(0, x, y) - img.get(0, x + 2, y + 1)).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn interpolators_reproduce_linear_ramps() {
        let (w, h) = (8, 6);
        let p: Vec<f32> = (0..w * h)
            .map(|i| (i % w) as f32 * 0.5 + (i / w) as f32)
            .collect();
        let (x, y) = (3.3, 2.6);
        let want = 0.5 * x + y;
        assert!((sample_bilinear(&p, w, h, x, y) - want).abs() < 1e-5);
        assert!((sample_bicubic(&p, w, h, x, y) - want).abs() < 1e-5);
    }

    #[test]
    fn resize_constant_is_constant() {
        let img = Image::from_planes(10, 8, 1, vec![0.7; 80]);
        let r = resize(&img, 7, 5);
        assert!(r.data.iter().all(|v| (v - 0.7).abs() < 1e-6));
    }
}
