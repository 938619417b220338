//! Red-black block SOR on a checkerboard-packed layout, eight pixels per f32x8 operation.
//!
//! Each warp of the variational solver solves, per pixel, the 2×2 block system
//!
//! ```text
//! (A_i + Σ_n w_in + d_i) du_i − Σ_n w_in du_n = b_i
//! ```
//!
//! over the four neighbours n (edge weights w, zero across the image border). Red pixels
//! ((x + y) even) depend only on black ones and the other way round, so each half-sweep
//! updates one colour from the other. Storing each colour by itself, row by row (pixel
//! (x, y) of colour c at index k = x / 2 of row y of that colour), makes every neighbour of
//! eight consecutive pixels of one colour eight consecutive values of the other colour:
//! left and right at k + s − 1 and k + s of the same row (s = (x + y − c)... the parity of
//! the row's first pixel of that colour), up and down at k of the rows above and below.
//! So a half-sweep is plain vector loads, multiply-adds and stores with no gathers, no masks
//! and no two workers writing the same cache line's values: each worker owns whole rows of
//! the colour it updates and only reads the other colour.
//!
//! Rows carry one pad value on each side and the layout one pad row above and below; pads
//! have zero coefficients and stay zero, so the borders need no branches.

use rayon::prelude::*;
use wide::f32x8;

const LANES: usize = 8;

/// Fewest pixels of one colour that one rayon task of a half-sweep takes.
const TASK_PIXELS: usize = 4096;
/// The colour bit of a [`RedBlack::flat`] number (the packed index is below it: a colour
/// holds half an image's pixels, and images are limited far below 2³² pixels).
const FLAT_COLOUR: u32 = 1 << 31;

/// One colour's unknowns and coefficients, packed (see the module doc).
#[derive(Default)]
struct Colour {
    du: Vec<f32>,
    dv: Vec<f32>,
    /// Edge weights to the right and lower neighbour. The edges to the left and above are
    /// the other colour's right and lower edges of the left and upper neighbours, read from
    /// there at the same packed offsets as those neighbours' unknowns.
    wr: Vec<f32>,
    wd: Vec<f32>,
    /// The inverse of the pixel's 2×2 diagonal block (symmetric: m11, m12, m22).
    m11: Vec<f32>,
    m12: Vec<f32>,
    m22: Vec<f32>,
    /// Right-hand side.
    b1: Vec<f32>,
    b2: Vec<f32>,
    /// Explicit part subtracted from the right-hand side at every sweep (the mesh term's
    /// off-diagonal coupling); empty when there is none.
    gu: Vec<f32>,
    gv: Vec<f32>,
}

impl Colour {
    /// Every array `len` zeros (the explicit term's only with `explicit`), set in parallel.
    fn resize(&mut self, len: usize, explicit: bool) {
        for v in [
            &mut self.du,
            &mut self.dv,
            &mut self.wr,
            &mut self.wd,
            &mut self.m11,
            &mut self.m12,
            &mut self.m22,
            &mut self.b1,
            &mut self.b2,
        ] {
            crate::image::par_resize(v, len, 0.0, true);
        }
        for v in [&mut self.gu, &mut self.gv] {
            crate::image::par_resize(v, if explicit { len } else { 0 }, 0.0, true);
        }
    }
}

/// The natural-layout (row-major, `w × h`) system of one warp, as [`RedBlack::load`] takes it.
pub struct System<'a> {
    /// The data term's 2×2 block per pixel (symmetric) and right-hand side.
    pub a11: &'a [f32],
    pub a12: &'a [f32],
    pub a22: &'a [f32],
    pub b1: &'a [f32],
    pub b2: &'a [f32],
    /// Smoothness weights of the edge to the right (`wx`, 0 in the last column) and below
    /// (`wy`, 0 in the last row).
    pub wx: &'a [f32],
    pub wy: &'a [f32],
    /// Added to both diagonal entries of every pixel (the increment's damping).
    pub damp: f32,
    /// Added to both diagonal entries pixel by pixel (the mesh term's implicit part).
    pub diag: Option<&'a [f32]>,
    /// The starting increment.
    pub du: &'a [f32],
    pub dv: &'a [f32],
}

/// One row of a warp's system in natural layout, as [`RedBlack::load_rows`] asks for it.
pub struct SystemRow {
    /// The data term's blocks and right-hand side (the smoothness pull included).
    pub a11: Vec<f32>,
    pub a12: Vec<f32>,
    pub a22: Vec<f32>,
    pub b1: Vec<f32>,
    pub b2: Vec<f32>,
    /// Smoothness weights of the edges to the right (0 in the last column), above (to row
    /// y − 1; unused in row 0) and below (0 in the last row).
    pub wx: Vec<f32>,
    pub wy_up: Vec<f32>,
    pub wy: Vec<f32>,
    /// Added to both diagonal entries pixel by pixel (0 for none).
    pub diag: Vec<f32>,
}

impl SystemRow {
    fn new(w: usize) -> Self {
        let z = || vec![0.0f32; w];
        SystemRow {
            a11: z(),
            a12: z(),
            a22: z(),
            b1: z(),
            b2: z(),
            wx: z(),
            wy_up: z(),
            wy: z(),
            diag: z(),
        }
    }
}

/// Raw pointers to one colour's packed arrays, for [`RedBlack::load_rows`]'s workers that
/// each write the packed row of their own natural row.
#[derive(Clone, Copy)]
struct PackedRows([*mut f32; 9]);
unsafe impl Send for PackedRows {}
unsafe impl Sync for PackedRows {}

impl PackedRows {
    fn of(c: &mut Colour) -> Self {
        PackedRows([
            c.du.as_mut_ptr(),
            c.dv.as_mut_ptr(),
            c.wr.as_mut_ptr(),
            c.wd.as_mut_ptr(),
            c.m11.as_mut_ptr(),
            c.m12.as_mut_ptr(),
            c.m22.as_mut_ptr(),
            c.b1.as_mut_ptr(),
            c.b2.as_mut_ptr(),
        ])
    }

    /// Writes index `j` of the nine arrays (du, dv, wr, wd, m11, m12, m22, b1, b2).
    ///
    /// # Safety
    /// `j` is within every array, and no other thread reads or writes index `j` meanwhile.
    #[inline(always)]
    unsafe fn write(&self, j: usize, v: [f32; 9]) {
        for (p, x) in self.0.iter().zip(v) {
            *p.add(j) = x;
        }
    }
}

/// The packed red-black solver of one pyramid level; buffers are reused by every warp.
/// The default is a solver of no pixels, to be [`RedBlack::reset`].
#[derive(Default)]
pub struct RedBlack {
    w: usize,
    h: usize,
    /// Row stride of the packed layout.
    stride: usize,
    cols: [Colour; 2],
    explicit: bool,
}

impl RedBlack {
    /// A solver for `w × h` pixels; `explicit` reserves the per-sweep explicit term
    /// ([`RedBlack::explicit_mut`]).
    pub fn new(w: usize, h: usize, explicit: bool) -> Self {
        let mut rb = RedBlack::default();
        rb.reset(w, h, explicit);
        rb
    }

    /// The solver made a solver for `w × h` pixels, as [`RedBlack::new`] makes it, in the
    /// buffers it has (a pyramid's levels, coarse to fine, reuse one solver).
    pub fn reset(&mut self, w: usize, h: usize, explicit: bool) {
        let stride = Self::stride_for(w);
        let len = (h + 2) * stride;
        for c in &mut self.cols {
            c.resize(len, explicit);
        }
        (self.w, self.h, self.stride, self.explicit) = (w, h, stride, explicit);
    }

    /// Row stride of the packed layout of a `w`-wide level: each colour's ⌈w/2⌉ pixels,
    /// rounded up to whole lanes, and a pad value at each end.
    fn stride_for(w: usize) -> usize {
        w.div_ceil(2).div_ceil(LANES) * LANES + 2
    }

    /// Colour and packed index of pixel (x, y).
    #[inline]
    pub fn index(&self, x: usize, y: usize) -> (usize, usize) {
        ((x + y) & 1, (y + 1) * self.stride + 1 + x / 2)
    }

    /// Packs the system and the starting increment.
    pub fn load(&mut self, sys: &System) {
        let w = self.w;
        self.load_rows(sys.damp, sys.du, sys.dv, |y, row| {
            let r = y * w..(y + 1) * w;
            row.a11.copy_from_slice(&sys.a11[r.clone()]);
            row.a12.copy_from_slice(&sys.a12[r.clone()]);
            row.a22.copy_from_slice(&sys.a22[r.clone()]);
            row.b1.copy_from_slice(&sys.b1[r.clone()]);
            row.b2.copy_from_slice(&sys.b2[r.clone()]);
            row.wx.copy_from_slice(&sys.wx[r.clone()]);
            row.wy.copy_from_slice(&sys.wy[r.clone()]);
            if y > 0 {
                row.wy_up.copy_from_slice(&sys.wy[r.start - w..r.start]);
            }
            match sys.diag {
                Some(g) => row.diag.copy_from_slice(&g[r]),
                None => row.diag.iter_mut().for_each(|d| *d = 0.0),
            }
        });
    }

    /// Packs the system row by row as `fill(y, row)` makes it (into a row buffer of each
    /// worker), with the starting increment `du`, `dv` (natural layout) and the damping
    /// `damp`: the caller needs no image-sized planes of the system at all. `fill` sets
    /// every value of the row ([`SystemRow`]); `wy_up` is not read in row 0.
    pub fn load_rows<F>(&mut self, damp: f32, du: &[f32], dv: &[f32], fill: F)
    where
        F: Fn(usize, &mut SystemRow) + Sync,
    {
        let (w, h, stride) = (self.w, self.h, self.stride);
        assert!(du.len() == w * h && dv.len() == w * h);
        let dst = [
            PackedRows::of(&mut self.cols[0]),
            PackedRows::of(&mut self.cols[1]),
        ];
        let len = self.cols[0].du.len();
        (0..h)
            .into_par_iter()
            .with_min_len((TASK_PIXELS / w.max(1)).max(1))
            .for_each_init(
                || SystemRow::new(w),
                |row, y| {
                    fill(y, row);
                    let base = (y + 1) * stride + 1;
                    // one colour at a time: nine write streams, not eighteen
                    for c in 0..2 {
                        let d = dst[c];
                        for (k, x) in (((c + y) & 1)..w).step_by(2).enumerate() {
                            let i = y * w + x;
                            let l = if x > 0 { row.wx[x - 1] } else { 0.0 };
                            let r = row.wx[x];
                            let u = if y > 0 { row.wy_up[x] } else { 0.0 };
                            let dn = row.wy[x];
                            let extra = damp + row.diag[x] + l + r + u + dn;
                            let d11 = row.a11[x] + extra;
                            let d22 = row.a22[x] + extra;
                            let o = row.a12[x];
                            let det = d11 * d22 - o * o;
                            let (i11, i12, i22) = if det > 1e-20 {
                                let inv = 1.0 / det;
                                (d22 * inv, -o * inv, d11 * inv)
                            } else {
                                (0.0, 0.0, 0.0)
                            };
                            let j = base + k;
                            debug_assert!(j < len);
                            // SAFETY: pixel (x, y) of colour c is packed at index j of row
                            // y + 1 of colour c's arrays (all of length `len` > j); row y is
                            // handled by one worker only.
                            unsafe {
                                d.write(
                                    j,
                                    [du[i], dv[i], r, dn, i11, i12, i22, row.b1[x], row.b2[x]],
                                );
                            }
                        }
                    }
                },
            );
    }

    /// One number for the colour (the top bit) and packed index of pixel (x, y) of a solver
    /// `w` wide ([`RedBlack::index`]; the layout depends on the width alone), for
    /// [`RedBlack::get_flat`] and [`RedBlack::set_explicit_flat`].
    #[inline]
    pub fn flat(w: usize, x: usize, y: usize) -> u32 {
        let stride = Self::stride_for(w);
        let j = (y + 1) * stride + 1 + x / 2;
        debug_assert!(j < FLAT_COLOUR as usize);
        j as u32 | if (x + y) & 1 == 1 { FLAT_COLOUR } else { 0 }
    }

    /// The increment at a pixel given by [`RedBlack::flat`].
    #[inline]
    pub fn get_flat(&self, f: u32) -> (f32, f32) {
        let (c, j) = Self::unflat(f);
        (self.cols[c].du[j], self.cols[c].dv[j])
    }

    /// The colour and packed index of a [`RedBlack::flat`] number.
    #[inline(always)]
    fn unflat(f: u32) -> (usize, usize) {
        ((f >> 31) as usize, (f & !FLAT_COLOUR) as usize)
    }

    /// Sets the explicit term (subtracted from the right-hand side at every sweep) at a pixel
    /// given by [`RedBlack::flat`]; pixels never set keep zero. Needs `explicit` at
    /// construction.
    #[inline]
    pub fn set_explicit_flat(&mut self, f: u32, gu: f32, gv: f32) {
        let (c, j) = Self::unflat(f);
        self.cols[c].gu[j] = gu;
        self.cols[c].gv[j] = gv;
    }

    /// The unknowns of colour `c`, packed.
    pub fn unknowns(&self, c: usize) -> (&[f32], &[f32]) {
        (&self.cols[c].du, &self.cols[c].dv)
    }

    /// The increment at pixel (x, y).
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> (f32, f32) {
        let (c, j) = self.index(x, y);
        (self.cols[c].du[j], self.cols[c].dv[j])
    }

    /// One half-sweep: every pixel of colour `c` (0: (x + y) even) solves its block from the
    /// current values of the other colour, over-relaxed by `omega`.
    pub fn half_sweep(&mut self, c: usize, omega: f32) {
        let (w, h, stride) = (self.w, self.h, self.stride);
        let explicit = self.explicit;
        let (me, other) = {
            let (a, b) = self.cols.split_at_mut(1);
            if c == 0 {
                (&mut a[0], &b[0])
            } else {
                (&mut b[0], &a[0])
            }
        };
        // the unknowns of this colour are written, everything else is read: split them off
        let mut du = std::mem::take(&mut me.du);
        let mut dv = std::mem::take(&mut me.dv);
        let (ou, ov) = (&other.du[..], &other.dv[..]);
        let co = &*me;
        let (wr, wd) = (&co.wr, &co.wd);
        // the left and upper edges: the other colour's right and lower ones
        let (wl, wu) = (&other.wr[..], &other.wd[..]);
        let (m11, m12, m22, b1, b2) = (&co.m11, &co.m12, &co.m22, &co.b1, &co.b2);
        let (gu, gv) = (&co.gu, &co.gv);
        let om = f32x8::splat(omega);
        let body = stride * h;
        // Every array the sweep reads is (h + 2)·stride long (one pad row above and below,
        // rows of `stride` values), which is what lets the loop below read without bounds
        // checks: see the SAFETY note there.
        let len = (h + 2) * stride;
        let arrays: [&[f32]; 13] = [&du, &dv, ou, ov, wr, wd, wl, wu, m11, m12, m22, b1, b2];
        assert!(arrays.iter().all(|a| a.len() == len));
        assert!(!explicit || (gu.len() == len && gv.len() == len));
        du[stride..stride + body]
            .par_chunks_mut(stride)
            .zip(dv[stride..stride + body].par_chunks_mut(stride))
            .enumerate()
            .with_min_len((2 * TASK_PIXELS / w.max(1)).max(1))
            .for_each(|(y, (dur, dvr))| {
                let s = (c + y) & 1;
                let count = (w - s).div_ceil(2);
                let o = (y + 1) * stride;
                assert!(dur.len() == stride && dvr.len() == stride && y < h);
                let mut j = 1;
                while j < 1 + count {
                    let at = o + j;
                    let (l, r) = (at + s - 1, at + s);
                    let (up, dn) = (at - stride, at + stride);
                    // SAFETY: j ≤ 1 + 8·⌊(count − 1)/8⌋ with count ≤ ⌈w/2⌉ ≤ stride − 2
                    // rounded up to eight, so j + s + 7 < stride: every load of row o (l, at,
                    // r, each eight wide) stays in row y + 1, `up` in row y ≥ 0 and `dn` in
                    // row y + 2 ≤ h + 1, all within the (h + 2)·stride values asserted
                    // above; dur and dvr are that row's `stride` values (j + 7 < stride).
                    unsafe {
                        let (el, er) = (load(wl, l), load(wr, at));
                        let (eu, ed) = (load(wu, up), load(wd, at));
                        let mut r1 = load(b1, at)
                            + el * load(ou, l)
                            + er * load(ou, r)
                            + eu * load(ou, up)
                            + ed * load(ou, dn);
                        let mut r2 = load(b2, at)
                            + el * load(ov, l)
                            + er * load(ov, r)
                            + eu * load(ov, up)
                            + ed * load(ov, dn);
                        if explicit {
                            r1 -= load(gu, at);
                            r2 -= load(gv, at);
                        }
                        let (i11, i12, i22) = (load(m11, at), load(m12, at), load(m22, at));
                        let nu = i11 * r1 + i12 * r2;
                        let nv = i12 * r1 + i22 * r2;
                        let pu = load(dur, j);
                        let pv = load(dvr, j);
                        store(dur, j, pu + om * (nu - pu));
                        store(dvr, j, pv + om * (nv - pv));
                    }
                    j += LANES;
                }
            });
        me.du = du;
        me.dv = dv;
    }

    /// Writes the increment back in natural layout.
    pub fn unpack(&self, du: &mut [f32], dv: &mut [f32]) {
        let (w, stride) = (self.w, self.stride);
        let cols = &self.cols;
        du.par_chunks_mut(w)
            .zip(dv.par_chunks_mut(w))
            .enumerate()
            .with_min_len((TASK_PIXELS / w.max(1)).max(1))
            .for_each(|(y, (dur, dvr))| {
                let o = (y + 1) * stride + 1;
                for x in 0..w {
                    let col = &cols[(x + y) & 1];
                    dur[x] = col.du[o + x / 2];
                    dvr[x] = col.dv[o + x / 2];
                }
            });
    }
}

/// Eight values of `s` from `at`, unchecked (the half-sweep checks its bounds once per
/// sweep and row instead of at each of its 21 loads: callgrind counted the per-load checks
/// at about a third of the sweep's instructions).
///
/// # Safety
/// `at + LANES <= s.len()`.
#[inline(always)]
unsafe fn load(s: &[f32], at: usize) -> f32x8 {
    debug_assert!(at + LANES <= s.len());
    f32x8::from(std::ptr::read_unaligned(
        s.as_ptr().add(at) as *const [f32; LANES]
    ))
}

/// Writes eight values of `s` from `at`, unchecked.
///
/// # Safety
/// `at + LANES <= s.len()`.
#[inline(always)]
unsafe fn store(s: &mut [f32], at: usize, v: f32x8) {
    debug_assert!(at + LANES <= s.len());
    std::ptr::write_unaligned(s.as_mut_ptr().add(at) as *mut [f32; LANES], v.to_array());
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reference: the natural-layout red-black block SOR the packed solver replaces.
    #[allow(clippy::too_many_arguments)]
    fn reference_sweeps(
        sys: &System,
        w: usize,
        h: usize,
        omega: f32,
        sweeps: usize,
        du: &mut [f32],
        dv: &mut [f32],
    ) {
        for _ in 0..sweeps {
            for colour in 0..2 {
                for y in 0..h {
                    for x in ((y + colour) % 2..w).step_by(2) {
                        let i = y * w + x;
                        let (mut s, mut r1, mut r2) = (0.0f32, sys.b1[i], sys.b2[i]);
                        let mut nb = |e: f32, j: usize| {
                            s += e;
                            r1 += e * du[j];
                            r2 += e * dv[j];
                        };
                        if x + 1 < w {
                            nb(sys.wx[i], i + 1);
                        }
                        if x > 0 {
                            nb(sys.wx[i - 1], i - 1);
                        }
                        if y + 1 < h {
                            nb(sys.wy[i], i + w);
                        }
                        if y > 0 {
                            nb(sys.wy[i - w], i - w);
                        }
                        let extra = s + sys.damp + sys.diag.map_or(0.0, |g| g[i]);
                        let (d11, d22, c) = (sys.a11[i] + extra, sys.a22[i] + extra, sys.a12[i]);
                        let det = d11 * d22 - c * c;
                        let nu = (d22 * r1 - c * r2) / det;
                        let nv = (d11 * r2 - c * r1) / det;
                        du[i] += omega * (nu - du[i]);
                        dv[i] += omega * (nv - dv[i]);
                    }
                }
            }
        }
    }

    fn random(n: usize, seed: u32, lo: f32, hi: f32) -> Vec<f32> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 17;
                s ^= s << 5;
                lo + (hi - lo) * (s % 10007) as f32 / 10007.0
            })
            .collect()
    }

    #[test]
    fn packed_sweeps_match_the_natural_layout_sweeps_on_odd_and_even_sizes() {
        for (w, h) in [(1, 1), (2, 3), (7, 5), (16, 9), (37, 23), (64, 2)] {
            let n = w * h;
            let (d1, d2) = (random(n, 1, 0.0, 2.0), random(n, 2, 0.0, 2.0));
            // a PSD data block: a12² ≤ a11 a22
            let a12: Vec<f32> = random(n, 3, -1.0, 1.0)
                .iter()
                .zip(d1.iter().zip(&d2))
                .map(|(t, (a, b))| t * (a * b).sqrt())
                .collect();
            let mut wx = random(n, 4, 0.01, 1.0);
            let mut wy = random(n, 5, 0.01, 1.0);
            for y in 0..h {
                wx[y * w + w - 1] = 0.0;
            }
            for x in 0..w {
                wy[(h - 1) * w + x] = 0.0;
            }
            let (b1, b2) = (random(n, 6, -1.0, 1.0), random(n, 7, -1.0, 1.0));
            let diag = random(n, 8, 0.0, 0.5);
            let (u0, v0) = (random(n, 9, -0.5, 0.5), random(n, 10, -0.5, 0.5));
            let sys = System {
                a11: &d1,
                a12: &a12,
                a22: &d2,
                b1: &b1,
                b2: &b2,
                wx: &wx,
                wy: &wy,
                damp: 0.01,
                diag: Some(&diag),
                du: &u0,
                dv: &v0,
            };
            let (mut ru, mut rv) = (u0.clone(), v0.clone());
            reference_sweeps(&sys, w, h, 1.7, 6, &mut ru, &mut rv);
            let mut rb = RedBlack::new(w, h, false);
            rb.load(&sys);
            for _ in 0..6 {
                rb.half_sweep(0, 1.7);
                rb.half_sweep(1, 1.7);
            }
            let (mut pu, mut pv) = (vec![0.0; n], vec![0.0; n]);
            rb.unpack(&mut pu, &mut pv);
            let scale = ru.iter().fold(1e-3f32, |a, b| a.max(b.abs()));
            for i in 0..n {
                assert!(
                    (pu[i] - ru[i]).abs() <= 1e-4 * scale && (pv[i] - rv[i]).abs() <= 1e-4 * scale,
                    "{w}×{h} pixel {i}: ({}, {}) vs ({}, {})",
                    pu[i],
                    pv[i],
                    ru[i],
                    rv[i]
                );
                let (x, y) = (i % w, i / w);
                assert_eq!(rb.get(x, y), (pu[i], pv[i]));
            }
            // the pads stay zero
            for col in &rb.cols {
                for y in 0..h + 2 {
                    assert_eq!(col.du[y * rb.stride], 0.0);
                }
                assert!(col.du[..rb.stride].iter().all(|v| *v == 0.0));
                assert!(col.du[(h + 1) * rb.stride..].iter().all(|v| *v == 0.0));
            }
        }
    }

    #[test]
    fn a_reset_solver_sweeps_as_a_new_one() {
        // a solver reused for another size (larger, then smaller, with stale values from
        // the last system) gives the new solver's values to the bit
        let sys_of = |w: usize, h: usize, seed: u32| {
            let n = w * h;
            let a11 = random(n, seed, 0.5, 2.0);
            let a22 = random(n, seed + 1, 0.5, 2.0);
            let a12 = random(n, seed + 2, -0.2, 0.2);
            let mut wx = random(n, seed + 3, 0.01, 1.0);
            let mut wy = random(n, seed + 4, 0.01, 1.0);
            for y in 0..h {
                wx[y * w + w - 1] = 0.0;
            }
            for x in 0..w {
                wy[(h - 1) * w + x] = 0.0;
            }
            let b1 = random(n, seed + 5, -1.0, 1.0);
            let b2 = random(n, seed + 6, -1.0, 1.0);
            (a11, a12, a22, b1, b2, wx, wy, vec![0.0f32; n])
        };
        let solve = |rb: &mut RedBlack, w: usize, h: usize, seed: u32| {
            let (a11, a12, a22, b1, b2, wx, wy, z) = sys_of(w, h, seed);
            rb.load(&System {
                a11: &a11,
                a12: &a12,
                a22: &a22,
                b1: &b1,
                b2: &b2,
                wx: &wx,
                wy: &wy,
                damp: 0.01,
                diag: None,
                du: &z,
                dv: &z,
            });
            for _ in 0..4 {
                rb.half_sweep(0, 1.8);
                rb.half_sweep(1, 1.8);
            }
            let (mut u, mut v) = (vec![0.0; w * h], vec![0.0; w * h]);
            rb.unpack(&mut u, &mut v);
            (u, v)
        };
        let mut reused = RedBlack::new(40, 31, true);
        solve(&mut reused, 40, 31, 11);
        for (w, h) in [(23, 17), (57, 44), (9, 5)] {
            reused.reset(w, h, false);
            let mut fresh = RedBlack::new(w, h, false);
            assert_eq!(
                solve(&mut reused, w, h, 3),
                solve(&mut fresh, w, h, 3),
                "{w}×{h}"
            );
            assert_eq!(reused.cols[0].du.len(), fresh.cols[0].du.len());
        }
    }

    #[test]
    fn the_sweeps_solve_a_known_system() {
        // data term only at the centre pixel, smoothness elsewhere: the solution is the
        // constant field the centre pixel's data term asks for.
        let (w, h) = (21, 15);
        let n = w * h;
        let c = (h / 2) * w + w / 2;
        let mut a11 = vec![0.0; n];
        let mut a22 = vec![0.0; n];
        let (mut b1, mut b2) = (vec![0.0; n], vec![0.0; n]);
        a11[c] = 4.0;
        a22[c] = 2.0;
        b1[c] = 4.0 * 0.75;
        b2[c] = 2.0 * -1.5;
        let mut wx = vec![1.0; n];
        let mut wy = vec![1.0; n];
        for y in 0..h {
            wx[y * w + w - 1] = 0.0;
        }
        for x in 0..w {
            wy[(h - 1) * w + x] = 0.0;
        }
        let zero = vec![0.0; n];
        let sys = System {
            a11: &a11,
            a12: &zero,
            a22: &a22,
            b1: &b1,
            b2: &b2,
            wx: &wx,
            wy: &wy,
            damp: 0.0,
            diag: None,
            du: &zero,
            dv: &zero,
        };
        let mut rb = RedBlack::new(w, h, false);
        rb.load(&sys);
        for _ in 0..2000 {
            rb.half_sweep(0, 1.9);
            rb.half_sweep(1, 1.9);
        }
        for y in 0..h {
            for x in 0..w {
                let (u, v) = rb.get(x, y);
                assert!(
                    (u - 0.75).abs() < 1e-3 && (v + 1.5).abs() < 1e-3,
                    "({x}, {y}): {u} {v}"
                );
            }
        }
    }
}
