//! Planar f32 images: loading, saving, filtering, resampling, derivatives and warping.
//!
//! Coordinates are `texel` space: x to the right, y down, the centre of pixel (i, j) at
//! (i, j). Intensities are scaled to [0, 1].

use rayon::prelude::*;

mod fill;
mod filter;
mod io;
mod normalize;
mod sample;

pub use fill::fill_outside;
pub use filter::{
    deriv_x, deriv_y, gaussian_blur, gaussian_blur_into, gaussian_blur_plane, gaussian_blur_with,
    Pyramid,
};
pub(crate) use filter::{deriv_x_row, deriv_y_row};
pub use io::{decode, load, load_with_limit, save_png, save_rgb8_png, DEFAULT_MAX_PIXELS};
pub use normalize::{
    local_normalize, normalize, rof, structure_texture, Lighting, LOCAL_EPS_FRACTION,
    LOCAL_SIGMA_FRACTION, OUTPUT_MEAN, OUTPUT_STD, ROF_ITERS, ROF_THETA, STRUCTURE_WEIGHT,
};
pub(crate) use sample::RowWriter;
pub use sample::{
    bilinear_stencil, resize, resize_plane, sample_bicubic, sample_bilinear, warp,
    warp_channel_into, warp_into,
};

/// A planar f32 image: `channels` planes of `width × height`, row-major within a plane.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    /// Plane c, row y, column x is at `data[(c * height + y) * width + x]`.
    pub data: Vec<f32>,
}

impl Image {
    /// A black image.
    pub fn new(width: usize, height: usize, channels: usize) -> Self {
        Image {
            width,
            height,
            channels,
            data: vec![0.0; width * height * channels],
        }
    }

    /// An image from planar data; the length must be `width * height * channels`.
    pub fn from_planes(width: usize, height: usize, channels: usize, data: Vec<f32>) -> Self {
        assert_eq!(data.len(), width * height * channels, "plane size mismatch");
        Image {
            width,
            height,
            channels,
            data,
        }
    }

    /// Pixels per plane.
    pub fn len(&self) -> usize {
        self.width * self.height
    }

    /// True for a zero-sized image.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Plane `c`.
    pub fn plane(&self, c: usize) -> &[f32] {
        let n = self.len();
        &self.data[c * n..(c + 1) * n]
    }

    /// Plane `c`, mutable.
    pub fn plane_mut(&mut self, c: usize) -> &mut [f32] {
        let n = self.len();
        &mut self.data[c * n..(c + 1) * n]
    }

    /// Value of channel `c` at integer pixel (x, y).
    #[inline]
    pub fn get(&self, c: usize, x: usize, y: usize) -> f32 {
        self.data[(c * self.height + y) * self.width + x]
    }

    /// The mean of the channels, as a one-channel image.
    pub fn to_grey(&self) -> Image {
        if self.channels == 1 {
            return self.clone();
        }
        let n = self.len();
        let mut out = vec![0.0f32; n];
        let k = 1.0 / self.channels as f32;
        for c in 0..self.channels {
            for (o, &p) in out.iter_mut().zip(self.plane(c)) {
                *o += p * k;
            }
        }
        Image::from_planes(self.width, self.height, 1, out)
    }

    /// True when every value is finite.
    pub fn is_finite(&self) -> bool {
        self.data.iter().all(|v| v.is_finite())
    }
}

/// `v` brought to length `n` for a buffer that is overwritten before it is read: its
/// values up to `n` are kept (stale), the rest cut, or the missing ones set to `fill` by
/// the pool's workers in parallel; where the capacity is short, the old values are dropped
/// (not copied) and all `n` are `fill`. With `clear`, every value is `fill`.
pub(crate) fn par_resize<T: Copy + Send + Sync>(v: &mut Vec<T>, n: usize, fill: T, clear: bool) {
    if clear || v.capacity() < n {
        v.clear();
    }
    if v.len() >= n {
        v.truncate(n);
        return;
    }
    if v.capacity() < n {
        // the old allocation freed before the new one is made
        *v = Vec::new();
        v.reserve_exact(n);
    }
    let missing = n - v.len();
    if missing < PAR_FILL_MIN {
        v.resize(n, fill);
    } else {
        v.par_extend(rayon::iter::repeat_n(fill, missing));
    }
}

/// Fewest values [`par_resize`] sets in parallel: fewer are set by the calling thread.
const PAR_FILL_MIN: usize = 1 << 15;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn par_resize_keeps_the_prefix_and_fills_the_rest() {
        // short: the values kept, the new ones filled (in parallel past PAR_FILL_MIN)
        for n in [10, PAR_FILL_MIN + 5000] {
            let mut v: Vec<f32> = Vec::with_capacity(n);
            v.extend([1.0, 2.0, 3.0]);
            par_resize(&mut v, n, 7.0, false);
            assert_eq!(v.len(), n);
            assert_eq!(&v[..3], &[1.0, 2.0, 3.0]);
            assert!(v[3..].iter().all(|&x| x == 7.0));
            // longer: cut; with clear: every value the fill
            par_resize(&mut v, 2, 0.0, false);
            assert_eq!(v, vec![1.0, 2.0]);
            par_resize(&mut v, n, 5.0, true);
            assert!(v.len() == n && v.iter().all(|&x| x == 5.0));
        }
        // too little capacity: a new allocation, every value the fill
        let mut w = vec![9u8; 4];
        w.shrink_to_fit();
        par_resize(&mut w, 100, 0, false);
        assert!(w.len() == 100 && w.iter().all(|&x| x == 0));
    }
}
