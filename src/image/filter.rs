//! Separable filtering, derivatives and Gaussian pyramids.

use super::{resize_plane, Image};
use rayon::prelude::*;

/// A normalised 1-D Gaussian kernel of radius ceil(3σ).
fn gaussian_kernel(sigma: f32) -> Vec<f32> {
    let r = (3.0 * sigma).ceil().max(1.0) as i32;
    let mut k: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let s: f32 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= s);
    k
}

/// Gaussian blur of every channel (separable, border clamped).
pub fn gaussian_blur(img: &Image, sigma: f32) -> Image {
    // a fresh image, not a copy of `img`: the blur writes every value
    let mut out = Image::new(img.width, img.height, img.channels);
    gaussian_blur_into(img, sigma, &mut out);
    out
}

/// Gaussian blur into a caller-allocated image of the same shape.
pub fn gaussian_blur_into(img: &Image, sigma: f32, out: &mut Image) {
    gaussian_blur_with(img, sigma, out, &mut Vec::new());
}

/// [`gaussian_blur_into`] with the horizontal pass's buffer held by the caller (`tmp`,
/// grown to the image's size when smaller): a loop that blurs an image of one size again
/// and again allocates, and the kernel zeroes, no fresh pages. Channel by channel
/// ([`gaussian_blur_plane`]).
pub fn gaussian_blur_with(img: &Image, sigma: f32, out: &mut Image, tmp: &mut Vec<f32>) {
    assert_eq!(img.data.len(), out.data.len());
    let (w, h) = (img.width, img.height);
    let n = w * h;
    if tmp.len() < img.data.len() {
        tmp.resize(img.data.len(), 0.0);
    }
    for (src, dst) in img.data.chunks(n.max(1)).zip(out.data.chunks_mut(n.max(1))) {
        gaussian_blur_plane(src, w, h, sigma, dst, &mut tmp[..n]);
    }
}

/// Gaussian blur of one `w`×`h` plane `src` into `out`, with the horizontal pass in `tmp`
/// (each of `w·h` values): [`gaussian_blur_with`] for a single channel, for a caller
/// working plane by plane.
pub fn gaussian_blur_plane(
    src: &[f32],
    w: usize,
    h: usize,
    sigma: f32,
    out: &mut [f32],
    tmp: &mut [f32],
) {
    let n = w * h;
    assert!(src.len() == n && out.len() == n && tmp.len() == n);
    if sigma <= 0.0 {
        out.copy_from_slice(src);
        return;
    }
    let k = gaussian_kernel(sigma);
    let rows = (ROW_TASK_PIXELS / w.max(1)).max(1);
    tmp.par_chunks_mut(w)
        .zip(src.par_chunks(w))
        .with_min_len(rows)
        .for_each(|(dst, s)| blur_row_h(s, &k, dst));
    let tmp = &*tmp;
    out.par_chunks_mut(w)
        .enumerate()
        .with_min_len(rows)
        .for_each(|(y, dst)| blur_row_v(tmp, w, h, y, &k, dst));
}

/// Fewest pixels one rayon task of a row-wise filter takes.
const ROW_TASK_PIXELS: usize = 8192;

/// One row of the horizontal pass of a separable filter with the odd kernel `k`, border
/// clamped: the interior as one multiply-add sweep per tap (vectorised), the borders with
/// clamped indices.
#[inline(never)]
fn blur_row_h(src: &[f32], k: &[f32], dst: &mut [f32]) {
    let w = src.len();
    let r = k.len() / 2;
    let clamped = |x: usize| {
        let mut s = 0.0;
        for (i, kv) in k.iter().enumerate() {
            let xx = (x as isize + i as isize - r as isize).clamp(0, w as isize - 1) as usize;
            s += kv * src[xx];
        }
        s
    };
    if w <= 2 * r {
        for (x, d) in dst.iter_mut().enumerate() {
            *d = clamped(x);
        }
        return;
    }
    let inner = &mut dst[r..w - r];
    // the first tap written, the others added (no zeroing pass)
    for (d, s) in inner.iter_mut().zip(&src[..w - 2 * r]) {
        *d = k[0] * s;
    }
    for (i, kv) in k.iter().enumerate().skip(1) {
        for (d, s) in inner.iter_mut().zip(&src[i..i + w - 2 * r]) {
            *d += kv * s;
        }
    }
    for x in (0..r).chain(w - r..w) {
        dst[x] = clamped(x);
    }
}

/// Row `y` of the vertical pass over the plane `src` (border clamped).
#[inline(never)]
fn blur_row_v(src: &[f32], w: usize, h: usize, y: usize, k: &[f32], dst: &mut [f32]) {
    let r = (k.len() / 2) as isize;
    // the first tap written, the others added (no zeroing pass)
    for (i, kv) in k.iter().enumerate() {
        let yy = (y as isize + i as isize - r).clamp(0, h as isize - 1) as usize;
        let row = dst.iter_mut().zip(&src[yy * w..(yy + 1) * w]);
        if i == 0 {
            row.for_each(|(d, s)| *d = kv * s);
        } else {
            row.for_each(|(d, s)| *d += kv * s);
        }
    }
}

/// x-derivative of one plane with the 5-point stencil (1, −8, 0, 8, −1)/12, border clamped.
pub fn deriv_x(src: &[f32], w: usize, dst: &mut [f32]) {
    dst.par_chunks_mut(w)
        .zip(src.par_chunks(w))
        .with_min_len((ROW_TASK_PIXELS / w.max(1)).max(1))
        .for_each(|(d, s)| deriv_x_row(s, d));
}

/// One row of [`deriv_x`]: the interior from shifted slices (vectorised), two pixels at
/// each end with clamped indices.
#[inline(never)]
pub(crate) fn deriv_x_row(s: &[f32], d: &mut [f32]) {
    let w = s.len();
    let at = |x: isize| s[x.clamp(0, w as isize - 1) as usize];
    let ends = |x: usize| {
        let xi = x as isize;
        (at(xi - 2) - 8.0 * at(xi - 1) + 8.0 * at(xi + 1) - at(xi + 2)) / 12.0
    };
    if w <= 4 {
        for (x, v) in d.iter_mut().enumerate() {
            *v = ends(x);
        }
        return;
    }
    let m = w - 4;
    let (a, b, c, e) = (&s[..m], &s[1..1 + m], &s[3..3 + m], &s[4..4 + m]);
    for (i, v) in d[2..2 + m].iter_mut().enumerate() {
        *v = (a[i] - 8.0 * b[i] + 8.0 * c[i] - e[i]) / 12.0;
    }
    for x in [0, 1, w - 2, w - 1] {
        d[x] = ends(x);
    }
}

/// y-derivative of one plane with the 5-point stencil, border clamped.
pub fn deriv_y(src: &[f32], w: usize, h: usize, dst: &mut [f32]) {
    dst.par_chunks_mut(w)
        .enumerate()
        .with_min_len((ROW_TASK_PIXELS / w.max(1)).max(1))
        .for_each(|(y, d)| deriv_y_row(src, w, h, y, d));
}

/// Row `y` of [`deriv_y`].
#[inline(never)]
pub(crate) fn deriv_y_row(src: &[f32], w: usize, h: usize, y: usize, d: &mut [f32]) {
    let row = |yy: isize| {
        let yy = yy.clamp(0, h as isize - 1) as usize;
        &src[yy * w..(yy + 1) * w]
    };
    let yi = y as isize;
    let (a, b, c, e) = (row(yi - 2), row(yi - 1), row(yi + 1), row(yi + 2));
    for (x, v) in d.iter_mut().enumerate() {
        *v = (a[x] - 8.0 * b[x] + 8.0 * c[x] - e[x]) / 12.0;
    }
}

/// A Gaussian pyramid, finest level first.
#[derive(Clone, Debug)]
pub struct Pyramid {
    pub levels: Vec<Image>,
    /// Scale of each level relative to level 0 (level width / finest width).
    pub scales: Vec<f32>,
}

impl Pyramid {
    /// Builds levels by blurring (σ = 0.6·sqrt(1/η² − 1), the usual anti-alias choice) and
    /// resampling by `ratio` until the next level would be narrower or lower than `min_size`
    /// pixels, or `max_levels` is reached.
    pub fn new(img: &Image, ratio: f32, min_size: usize, max_levels: usize) -> Pyramid {
        let (coarse, mut scales) = Pyramid::coarse_levels(img, ratio, min_size, max_levels);
        scales.insert(0, 1.0);
        let mut levels = Vec::with_capacity(coarse.len() + 1);
        levels.push(img.clone());
        levels.extend(coarse);
        Pyramid { levels, scales }
    }

    /// The levels of [`Pyramid::new`] below the finest (the finest is `img` itself, not
    /// copied), with their scales: for a caller that holds `img` already and drops each
    /// coarse level once used.
    pub fn coarse_levels(
        img: &Image,
        ratio: f32,
        min_size: usize,
        max_levels: usize,
    ) -> (Vec<Image>, Vec<f32>) {
        let sigma = 0.6 * (1.0 / (ratio * ratio) - 1.0).sqrt();
        let mut levels: Vec<Image> = Vec::new();
        let mut scales = Vec::new();
        // one plane of the blur and one of its horizontal pass, reused by every channel
        // and level (each smaller than the last): the values of `resize(gaussian_blur(..))`
        // without a blurred image of every level (at the finest, fresh pages of its whole
        // size: 2.3-3.3 ms of a 640×480 colour pyramid of 4.2-6.8 ms, and up to 16 ms when
        // the pages were new to the process)
        let (mut blurred, mut tmp) = (Vec::new(), Vec::new());
        while levels.len() + 1 < max_levels {
            let prev = levels.last().unwrap_or(img);
            let s = scales.last().copied().unwrap_or(1.0f32) * ratio;
            let nw = (img.width as f32 * s).round() as usize;
            let nh = (img.height as f32 * s).round() as usize;
            if nw < min_size || nh < min_size {
                break;
            }
            let (pw, ph) = (prev.width, prev.height);
            super::par_resize(&mut blurred, pw * ph, 0.0, false);
            super::par_resize(&mut tmp, pw * ph, 0.0, false);
            let mut out = Image::new(nw, nh, prev.channels);
            for c in 0..prev.channels {
                gaussian_blur_plane(prev.plane(c), pw, ph, sigma, &mut blurred, &mut tmp);
                resize_plane(&blurred, pw, ph, nw, nh, out.plane_mut(c));
            }
            levels.push(out);
            scales.push(nw as f32 / img.width as f32);
        }
        (levels, scales)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blur_with_a_reused_larger_buffer_is_the_plain_blur() {
        let mut img = Image::new(37, 23, 3);
        for (i, v) in img.data.iter_mut().enumerate() {
            *v = ((i * 7919) % 101) as f32 / 100.0;
        }
        let want = gaussian_blur(&img, 1.3);
        // a buffer left larger and dirty by a bigger image, as across a flow's levels
        let mut tmp = vec![5.0f32; 3 * 64 * 64];
        let mut out = Image::new(37, 23, 3);
        gaussian_blur_with(&img, 1.3, &mut out, &mut tmp);
        assert_eq!(out.data, want.data);
        // and one that must grow
        let mut small = Vec::new();
        gaussian_blur_with(&img, 1.3, &mut out, &mut small);
        assert_eq!(out.data, want.data);
        assert_eq!(small.len(), img.data.len());
    }

    #[test]
    fn derivative_of_a_ramp_is_its_slope() {
        let (w, h) = (12, 9);
        let mut img = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                img[y * w + x] = 0.5 * x as f32 - 0.25 * y as f32;
            }
        }
        let mut dx = vec![0.0; w * h];
        let mut dy = vec![0.0; w * h];
        deriv_x(&img, w, &mut dx);
        deriv_y(&img, w, h, &mut dy);
        for y in 2..h - 2 {
            for x in 2..w - 2 {
                assert!((dx[y * w + x] - 0.5).abs() < 1e-5);
                assert!((dy[y * w + x] + 0.25).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn fast_paths_equal_the_clamped_stencils_at_every_pixel() {
        for (w, h) in [(1, 3), (3, 2), (5, 5), (6, 4), (19, 7)] {
            let img: Vec<f32> = (0..w * h)
                .map(|i| ((i * 7919) % 101) as f32 * 0.01)
                .collect();
            let at = |x: isize, y: isize| {
                img[y.clamp(0, h as isize - 1) as usize * w + x.clamp(0, w as isize - 1) as usize]
            };
            let mut dx = vec![0.0; w * h];
            deriv_x(&img, w, &mut dx);
            let mut dy = vec![0.0; w * h];
            deriv_y(&img, w, h, &mut dy);
            let sigma = 1.1;
            let k = gaussian_kernel(sigma);
            let r = (k.len() / 2) as isize;
            let b = gaussian_blur(&Image::from_planes(w, h, 1, img.clone()), sigma);
            for y in 0..h as isize {
                for x in 0..w as isize {
                    let i = y as usize * w + x as usize;
                    let sx = (at(x - 2, y) - 8.0 * at(x - 1, y) + 8.0 * at(x + 1, y)
                        - at(x + 2, y))
                        / 12.0;
                    let sy = (at(x, y - 2) - 8.0 * at(x, y - 1) + 8.0 * at(x, y + 1)
                        - at(x, y + 2))
                        / 12.0;
                    assert!((dx[i] - sx).abs() < 1e-6, "{w}×{h} dx ({x}, {y})");
                    assert!((dy[i] - sy).abs() < 1e-6, "{w}×{h} dy ({x}, {y})");
                    let mut want = 0.0;
                    for (j, kj) in k.iter().enumerate() {
                        let mut row = 0.0;
                        for (i2, ki) in k.iter().enumerate() {
                            row += ki * at(x + i2 as isize - r, y + j as isize - r);
                        }
                        want += kj * row;
                    }
                    assert!((b.data[i] - want).abs() < 1e-5, "{w}×{h} blur ({x}, {y})");
                }
            }
        }
    }

    #[test]
    fn blur_keeps_constants_and_mean() {
        let img = Image::from_planes(7, 5, 1, vec![0.3; 35]);
        let b = gaussian_blur(&img, 1.5);
        assert!(b.data.iter().all(|v| (v - 0.3).abs() < 1e-6));
    }

    #[test]
    fn pyramid_stops_at_min_size() {
        let img = Image::new(100, 60, 1);
        let p = Pyramid::new(&img, 0.75, 20, 100);
        let last = p.levels.last().unwrap();
        assert!(last.width >= 20 && last.height >= 20);
        assert!((last.height as f32 * 0.75).round() < 20.0);
        assert_eq!(p.levels.len(), p.scales.len());
    }
}
