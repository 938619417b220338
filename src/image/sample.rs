//! Interpolation, resizing and warping.

use super::Image;
use rayon::prelude::*;
use wide::{f32x4, f32x8};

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
    bicubic_clamped(p, w, h, xf as usize, yf as usize, &wx, &wy)
}

/// The stencil's weighted sum: the four columns' sums weighted by `wy` first (one SIMD row
/// operation each in [`bicubic_inside`]), then their sum weighted by `wx`, pairwise; every
/// bicubic sample of this module adds in this order, so all give the same value.
#[inline(always)]
fn stencil_sum(columns: [f32; 4], wx: &[f32; 4]) -> f32 {
    (columns[0] * wx[0] + columns[1] * wx[1]) + (columns[2] * wx[2] + columns[3] * wx[3])
}

/// Resizes every channel to `nw × nh` by bilinear interpolation (pixel centres aligned).
/// Downsampling should be preceded by a blur.
///
/// The result is [`sample_bilinear`] at each output pixel's centre; its stencil is
/// separable, so the columns' (x0, x1, fx) are computed once for all rows and each row's
/// (y0, y1, fy) once for the row.
pub fn resize(img: &Image, nw: usize, nh: usize) -> Image {
    let mut out = Image::new(nw, nh, img.channels);
    let (w, h) = (img.width, img.height);
    for c in 0..img.channels {
        resize_plane(img.plane(c), w, h, nw, nh, out.plane_mut(c));
    }
    out
}

/// [`resize`] of one `w × h` plane into the `nw × nh` plane `dst`.
pub fn resize_plane(src: &[f32], w: usize, h: usize, nw: usize, nh: usize, dst: &mut [f32]) {
    assert_eq!(src.len(), w * h);
    assert_eq!(dst.len(), nw * nh);
    if nw == 0 || nh == 0 {
        return;
    }
    let sx = w as f32 / nw as f32;
    let sy = h as f32 / nh as f32;
    // the axis terms of bilinear_stencil: the lower and upper sample and the fraction
    let axis = |t: f32, len: usize| -> (usize, usize, f32) {
        let t = t.clamp(0.0, (len - 1) as f32);
        let t0 = (t as usize).min(len.saturating_sub(2));
        (t0, (t0 + 1).min(len - 1), t - t0 as f32)
    };
    let cols: Vec<(usize, usize, f32)> = (0..nw)
        .map(|x| axis((x as f32 + 0.5) * sx - 0.5, w))
        .collect();
    dst.par_chunks_mut(nw).enumerate().for_each(|(y, dst)| {
        let (y0, y1, fy) = axis((y as f32 + 0.5) * sy - 0.5, h);
        let (r0, r1) = (&src[y0 * w..(y0 + 1) * w], &src[y1 * w..(y1 + 1) * w]);
        for (d, &(x0, x1, fx)) in dst.iter_mut().zip(&cols) {
            // the four terms summed as sample_bilinear sums them
            *d = [
                (1.0 - fx) * (1.0 - fy) * r0[x0],
                fx * (1.0 - fy) * r0[x1],
                (1.0 - fx) * fy * r1[x0],
                fx * fy * r1[x1],
            ]
            .iter()
            .sum();
        }
    });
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
///
/// The interpolation weights are computed once per pixel for all channels, and pixels whose
/// 4×4 stencil lies inside the image skip the border clamps (same sums, same order, so the
/// result is that of [`sample_bicubic`] on each plane).
pub fn warp_into(img: &Image, u: &[f32], v: &[f32], out: &mut Image, outside: Option<&mut [u8]>) {
    assert_eq!(out.data.len(), img.data.len());
    warp_channels(img, 0..img.channels, u, v, &mut out.data, outside);
}

/// [`warp_into`] of channel `c` of `img` alone, into the plane `out` (`w·h` values): for a
/// caller that works one channel at a time and holds one plane, not one per channel.
pub fn warp_channel_into(
    img: &Image,
    c: usize,
    u: &[f32],
    v: &[f32],
    out: &mut [f32],
    outside: Option<&mut [u8]>,
) {
    assert!(c < img.channels);
    assert_eq!(out.len(), img.width * img.height);
    warp_channels(img, c..c + 1, u, v, out, outside);
}

/// The channels `channels` of `img` warped into `out` (one plane per channel, in order):
/// what [`warp_into`] and [`warp_channel_into`] share.
fn warp_channels(
    img: &Image,
    channels: std::ops::Range<usize>,
    u: &[f32],
    v: &[f32],
    out: &mut [f32],
    outside: Option<&mut [u8]>,
) {
    let (w, h, nc) = (img.width, img.height, img.channels);
    let n = w * h;
    assert_eq!(u.len(), n);
    assert_eq!(v.len(), n);
    if n == 0 {
        return;
    }
    let dst = RowWriter(out.as_mut_ptr());
    let flag = outside.map(|m| {
        assert_eq!(m.len(), n);
        RowWriter(m.as_mut_ptr())
    });
    let src = &img.data[..];
    let rows = (4096 / w).max(1);
    (0..h)
        .into_par_iter()
        .with_min_len(rows)
        .for_each(move |y| warp_row(src, (w, h, nc), channels.clone(), u, v, y, dst, flag));
}

/// Pixels whose stencils [`warp_row`] computes together (eight f32 lanes).
const WARP_LANES: usize = 8;

/// [`cubic_weights`] of eight fractions at once (the same operations in the same order,
/// so the same weights).
#[inline(always)]
fn cubic_weights8(t: f32x8) -> [f32x8; 4] {
    let t2 = t * t;
    let t3 = t2 * t;
    let (half, one, onehalf) = (f32x8::splat(0.5), f32x8::splat(1.0), f32x8::splat(1.5));
    [
        -half * t3 + t2 - half * t,
        onehalf * t3 - f32x8::splat(2.5) * t2 + one,
        -onehalf * t3 + f32x8::splat(2.0) * t2 + half * t,
        half * t3 - half * t2,
    ]
}

#[allow(clippy::too_many_arguments)]
fn warp_row(
    src: &[f32],
    (w, h, _nc): (usize, usize, usize),
    channels: std::ops::Range<usize>,
    u: &[f32],
    v: &[f32],
    y: usize,
    dst: RowWriter<f32>,
    flag: Option<RowWriter<u8>>,
) {
    let n = w * h;
    let (wm, hm) = ((w - 1) as f32, (h - 1) as f32);
    let mut lane_x = [0.0f32; WARP_LANES];
    for (l, x) in lane_x.iter_mut().enumerate() {
        *x = l as f32;
    }
    let lane_x = f32x8::from(lane_x);
    let mut x0 = 0;
    while x0 < w {
        // the stencils of pixels x0 .. x0 + lanes, their weights eight at a time
        let lanes = WARP_LANES.min(w - x0);
        let i0 = y * w + x0;
        let (mut su, mut sv) = ([0.0f32; WARP_LANES], [0.0f32; WARP_LANES]);
        su[..lanes].copy_from_slice(&u[i0..i0 + lanes]);
        sv[..lanes].copy_from_slice(&v[i0..i0 + lanes]);
        let tx = f32x8::splat(x0 as f32) + lane_x + f32x8::from(su);
        let ty = f32x8::splat(y as f32) + f32x8::from(sv);
        if let Some(f) = flag {
            let (txa, tya) = (tx.to_array(), ty.to_array());
            for l in 0..lanes {
                let out_of = txa[l] < 0.0 || tya[l] < 0.0 || txa[l] > wm || tya[l] > hm;
                // SAFETY: row y's flags are written by this worker only; i0 + l < n.
                unsafe { *f.0.add(i0 + l) = out_of as u8 };
            }
        }
        let px = tx.max(f32x8::ZERO).min(f32x8::splat(wm));
        let py = ty.max(f32x8::ZERO).min(f32x8::splat(hm));
        // px, py ≥ 0: truncation is the floor
        let (ix, iy) = (px.trunc_int(), py.trunc_int());
        let wx = cubic_weights8(px - ix.round_float());
        let wy = cubic_weights8(py - iy.round_float());
        let (ix, iy) = (ix.to_array(), iy.to_array());
        let wx = wx.map(|c| c.to_array());
        let wy = wy.map(|c| c.to_array());
        for l in 0..lanes {
            let (xi, yi) = (ix[l] as usize, iy[l] as usize);
            let (wxl, wyl) = (
                [wx[0][l], wx[1][l], wx[2][l], wx[3][l]],
                [wy[0][l], wy[1][l], wy[2][l], wy[3][l]],
            );
            let inside = xi >= 1 && xi + 2 < w && yi >= 1 && yi + 2 < h;
            let i = i0 + l;
            for c in channels.clone() {
                let plane = &src[c * n..(c + 1) * n];
                let s = if inside {
                    bicubic_inside(plane, w, xi, yi, &wxl, &wyl)
                } else {
                    bicubic_clamped(plane, w, h, xi, yi, &wxl, &wyl)
                };
                // SAFETY: each row y is written by one worker only, at its own pixels of
                // each plane; (c − first)·n + i < (number of channels)·n = the output's
                // length.
                unsafe { *dst.0.add((c - channels.start) * n + i) = s };
            }
        }
        x0 += lanes;
    }
}

/// The bicubic sum at (xi, yi) whose 4×4 stencil lies inside the plane.
#[inline(always)]
fn bicubic_inside(
    plane: &[f32],
    w: usize,
    xi: usize,
    yi: usize,
    wx: &[f32; 4],
    wy: &[f32; 4],
) -> f32 {
    let base = (yi - 1) * w + xi - 1;
    let row = |j: usize| -> f32x4 {
        let r: [f32; 4] = plane[base + j * w..base + j * w + 4].try_into().unwrap();
        f32x4::from(r)
    };
    let columns = row(0) * f32x4::splat(wy[0])
        + row(1) * f32x4::splat(wy[1])
        + row(2) * f32x4::splat(wy[2])
        + row(3) * f32x4::splat(wy[3]);
    stencil_sum(columns.to_array(), wx)
}

/// The bicubic sum at (xi, yi), the stencil clamped to the plane.
#[inline(always)]
fn bicubic_clamped(
    plane: &[f32],
    w: usize,
    h: usize,
    xi: usize,
    yi: usize,
    wx: &[f32; 4],
    wy: &[f32; 4],
) -> f32 {
    let mut columns = [0.0f32; 4];
    for (j, wyj) in wy.iter().enumerate() {
        let yy = (yi as isize + j as isize - 1).clamp(0, h as isize - 1) as usize;
        let row = &plane[yy * w..(yy + 1) * w];
        for (k, c) in columns.iter_mut().enumerate() {
            let xx = (xi as isize + k as isize - 1).clamp(0, w as isize - 1) as usize;
            *c = if j == 0 {
                row[xx] * wyj
            } else {
                *c + row[xx] * wyj
            };
        }
    }
    stencil_sum(columns, wx)
}

/// An output shared by workers that each write their own rows (the warped planes and
/// out-of-image flags of [`warp_into`], the bake's planes in `register::bake`).
pub(crate) struct RowWriter<T>(pub(crate) *mut T);

impl<T> RowWriter<T> {
    /// The element at index `i` (the caller keeps within the buffer and to its own rows).
    #[inline]
    pub(crate) fn at(&self, i: usize) -> *mut T {
        self.0.wrapping_add(i)
    }
}
impl<T> Clone for RowWriter<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for RowWriter<T> {}
unsafe impl<T> Send for RowWriter<T> {}
unsafe impl<T> Sync for RowWriter<T> {}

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
    fn warp_matches_bicubic_sampling_of_each_plane_inside_and_at_the_borders() {
        let (w, h) = (23, 17);
        let img = textured(w, h);
        let n = w * h;
        // flows that keep some stencils inside, push others over every border and far out
        let u: Vec<f32> = (0..n)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.13)
            .collect();
        let v: Vec<f32> = (0..n)
            .map(|i| ((i * 53 % 89) as f32 - 44.0) * 0.11)
            .collect();
        let mut out = Image::new(w, h, 2);
        let mut outside = vec![0u8; n];
        warp_into(&img, &u, &v, &mut out, Some(&mut outside));
        let mut interior = 0;
        for c in 0..2 {
            let plane = &img.data[c * n..(c + 1) * n];
            for y in 0..h {
                for x in 0..w {
                    let i = y * w + x;
                    let (px, py) = (x as f32 + u[i], y as f32 + v[i]);
                    let want = sample_bicubic(plane, w, h, px, py);
                    assert_eq!(out.data[c * n + i], want, "channel {c} pixel ({x}, {y})");
                    let out_of = px < 0.0 || py < 0.0 || px > (w - 1) as f32 || py > (h - 1) as f32;
                    assert_eq!(outside[i] != 0, out_of);
                    interior +=
                        (px >= 1.0 && px < (w - 3) as f32 && py >= 1.0 && py < (h - 3) as f32)
                            as usize;
                }
            }
        }
        assert!(interior > n / 4 && interior < 2 * n - n / 4, "{interior}");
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
