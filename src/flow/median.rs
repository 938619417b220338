//! Median filtering of flow fields after each warp (Sun, Roth and Black, "Secrets of optical
//! flow estimation and their principles", CVPR 2010): a plain median removes outliers; near
//! motion boundaries a weighted median, with weights from spatial distance and colour
//! similarity in the reference image (their non-local term), keeps boundaries where the
//! image has edges.

use crate::image::Image;
use rayon::prelude::*;
use wide::{f32x8, CmpLt};

/// Parameters of the flow median filter.
#[derive(Clone, Debug, serde::Serialize)]
pub struct MedianParams {
    /// Radius of the plain median window (2 → 5×5, at most 3); 0 disables all median
    /// filtering.
    pub radius: usize,
    /// Radius of the weighted median window near motion boundaries (0 = plain median only).
    pub weighted_radius: usize,
    /// Spatial σ of the weighted median, pixels.
    pub sigma_space: f32,
    /// Colour σ of the weighted median (intensities in [0, 1]).
    pub sigma_colour: f32,
    /// A pixel is near a motion boundary where the flow differs by more than this (pixels)
    /// within its 3×3 neighbourhood; the region is dilated by the weighted radius.
    pub boundary_threshold: f32,
    /// Apply the weighted median on every this-many-th warp of a level (and always on the
    /// last); the other warps use the plain median only. 1 = every warp.
    pub weighted_every: usize,
    /// The solver's warps of a level before this one (0-based) get no median at all
    /// unless they are weighted-median warps (0 = every warp is filtered). The default, 2,
    /// leaves the first two of each level's five warps unfiltered: Middlebury mean EPE
    /// 0.2278 against 0.2279 with every warp filtered (0.2282 from 1, 0.2340 with the plain
    /// median on the weighted-median warps alone) at two fifths less plain-median work.
    /// It is ignored (every warp filtered) when [`super::Reference::flow_with`] is given
    /// sparse matches: unfiltered warps let the matches' outliers through
    /// (tests/sparse.rs).
    pub plain_from: usize,
    /// σₑ of the occlusion weight's brightness term (intensities in [0, 1]; 0 = no
    /// occlusion weight). The weighted median's weights are multiplied by each
    /// neighbour's likelihood of being visible, exp(−e²/2σₑ²)·exp(−d²/2σ_d²), where e² is
    /// the mean over the channels of the squared difference between the reference and the
    /// warped target, and d the flow's divergence where negative (Sun, Roth and Black's
    /// Classic+NL): an occluded pixel's flow is unreliable and should not outvote its
    /// visible neighbours. The default, 0.04 (10/255) with σ_d 0.3, gives Middlebury mean
    /// EPE 0.2171 against 0.2268 without, every pair the same or better, for 1.8 % more
    /// instructions (0.2170 before the weights were floored at 10⁻⁶; σₑ 0.03: 0.2163,
    /// 0.06: 0.2194; Sun et al.'s 20/255 with their σ_d: 0.2197; the divergence term
    /// alone 0.2214).
    pub sigma_occ_error: f32,
    /// σ_d of the occlusion weight's divergence term, pixels a pixel (0 = no divergence
    /// term; σ_d 0.2: 0.2192, 0.4: 0.2188 mean EPE).
    pub sigma_occ_div: f32,
}

impl Default for MedianParams {
    fn default() -> Self {
        MedianParams {
            radius: 2,
            weighted_radius: 4,
            sigma_space: 7.0,
            sigma_colour: 7.0 / 255.0,
            boundary_threshold: 0.5,
            weighted_every: 3,
            plain_from: 2,
            sigma_occ_error: 0.04,
            sigma_occ_div: 0.3,
        }
    }
}

/// Work buffers reused across warps.
#[derive(Default)]
pub struct MedianScratch {
    u: Vec<f32>,
    v: Vec<f32>,
    edge: Vec<u8>,
    near: Vec<u8>,
}

/// Filters (u, v) in place. `guide` is the reference image of the level (same size);
/// `weighted` enables the weighted median near motion boundaries for this call.
pub fn filter_flow(
    u: &mut [f32],
    v: &mut [f32],
    guide: &Image,
    p: &MedianParams,
    weighted: bool,
    occ: Option<&[f32]>,
    s: &mut MedianScratch,
) {
    if p.radius == 0 {
        return;
    }
    let (w, h) = (guide.width, guide.height);
    let n = w * h;
    s.u.clear();
    s.u.extend_from_slice(u);
    s.v.clear();
    s.v.extend_from_slice(v);
    let wr = if weighted { p.weighted_radius } else { 0 };
    // motion-boundary mask, dilated
    s.edge.resize(n, 0);
    s.near.resize(n, 0);
    if wr > 0 {
        let (su, sv) = (&s.u, &s.v);
        let thr = p.boundary_threshold;
        s.edge.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            for (x, e) in row.iter_mut().enumerate() {
                let i = y * w + x;
                let mut m = false;
                for (dx, dy) in [(1isize, 0isize), (0, 1), (1, 1), (-1, 1)] {
                    let xx = x as isize + dx;
                    let yy = y as isize + dy;
                    if xx < 0 || xx >= w as isize || yy >= h as isize {
                        continue;
                    }
                    let j = yy as usize * w + xx as usize;
                    if (su[i] - su[j]).abs() > thr || (sv[i] - sv[j]).abs() > thr {
                        m = true;
                    }
                }
                *e = m as u8;
            }
        });
        // separable dilation by wr (rows then columns), via s.near as temporary
        let edge = &s.edge;
        s.near.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            let src = &edge[y * w..(y + 1) * w];
            let mut last: isize = -(wr as isize) - 1;
            for x in 0..w {
                if src[x] != 0 {
                    last = x as isize;
                }
                row[x] = (x as isize - last <= wr as isize) as u8;
            }
            let mut next: isize = (w + wr + 1) as isize;
            for x in (0..w).rev() {
                if src[x] != 0 {
                    next = x as isize;
                }
                if next - x as isize <= wr as isize {
                    row[x] = 1;
                }
            }
        });
        let near = &s.near;
        s.edge.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            let y0 = y.saturating_sub(wr);
            let y1 = (y + wr).min(h - 1);
            row.iter_mut().for_each(|e| *e = 0);
            for yy in y0..=y1 {
                for (e, n) in row.iter_mut().zip(&near[yy * w..(yy + 1) * w]) {
                    *e |= *n;
                }
            }
        });
    } else {
        s.edge.iter_mut().for_each(|e| *e = 0);
    }
    let spatial: Vec<f32> = {
        let r = wr as isize;
        let mut t = Vec::with_capacity((2 * wr + 1).pow(2));
        for dy in -r..=r {
            for dx in -r..=r {
                t.push(
                    (-((dx * dx + dy * dy) as f32) / (2.0 * p.sigma_space * p.sigma_space)).exp(),
                );
            }
        }
        t
    };
    let inv2c = 1.0 / (2.0 * p.sigma_colour * p.sigma_colour * guide.channels as f32);
    // exp(−t) tabulated for t in [0, COLOUR_LUT_MAX): weights beyond are below 1e-5
    const COLOUR_LUT_MAX: f32 = 12.0;
    const COLOUR_LUT_SIZE: usize = 1024;
    let lut: Vec<f32> = (0..COLOUR_LUT_SIZE)
        .map(|k| (-(k as f32 + 0.5) * COLOUR_LUT_MAX / COLOUR_LUT_SIZE as f32).exp())
        .collect();
    let lut_scale = COLOUR_LUT_SIZE as f32 / COLOUR_LUT_MAX;
    let (su, sv, edge) = (&s.u, &s.v, &s.edge);
    let pr = p.radius;
    let net = network(pr);
    u.par_chunks_mut(w)
        .zip(v.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (ur, vr))| {
            plain_median_row(su, w, h, y, pr, net, ur);
            plain_median_row(sv, w, h, y, pr, net, vr);
            if wr == 0 {
                return;
            }
            // the window's (value, weight) pairs: `cnt` of them kept, written in place
            let mut pu = vec![(0.0f32, 0.0f32); spatial.len()];
            let mut pv = vec![(0.0f32, 0.0f32); spatial.len()];
            let mut scratch: Vec<(f32, f32)> = Vec::with_capacity(spatial.len());
            for x in 0..w {
                let i = y * w + x;
                if edge[i] == 0 {
                    continue;
                }
                let mut cnt = 0usize;
                // the window clipped to the image; k indexes the full window's spatial table
                let side = 2 * wr + 1;
                let (x0, x1) = (x.saturating_sub(wr), (x + wr).min(w - 1));
                let (y0, y1) = (y.saturating_sub(wr), (y + wr).min(h - 1));
                let mut centre = [0.0f32; 4];
                let nch = guide.channels.min(4);
                for (c, g) in centre.iter_mut().enumerate().take(nch) {
                    *g = guide.data[c * n + i];
                }
                for yy in y0..=y1 {
                    let krow = (yy + wr - y) * side;
                    if guide.channels == 3 {
                        // three-channel guides (colour images) row slice by row slice: no
                        // per-neighbour bounds checks; the same sums in the same order
                        let (a, b) = (yy * w + x0, yy * w + x1 + 1);
                        let m = b - a;
                        let sp = &spatial[krow + x0 + wr - x..][..m];
                        let oc = occ.map(|o| &o[a..b]);
                        let (ru, rv) = (&su[a..b], &sv[a..b]);
                        let g = &guide.data;
                        let (g0, g1, g2) = (&g[a..b], &g[n + a..n + b], &g[2 * n + a..2 * n + b]);
                        // eight neighbours at a time: their table indices and the keep
                        // bits in f32x8 arithmetic (the scalar loop's operations in its
                        // order, so the same indices), the table and the writes per lane
                        let mut k = 0;
                        while k + LANES <= m {
                            let ld = |s: &[f32]| -> f32x8 {
                                let a: [f32; LANES] = s[k..k + LANES].try_into().unwrap();
                                f32x8::from(a)
                            };
                            let e0 = f32x8::splat(centre[0]) - ld(g0);
                            let e1 = f32x8::splat(centre[1]) - ld(g1);
                            let e2 = f32x8::splat(centre[2]) - ld(g2);
                            let f = (e0 * e0 + e1 * e1 + e2 * e2)
                                * f32x8::splat(inv2c)
                                * f32x8::splat(lut_scale);
                            let keep = f.cmp_lt(f32x8::splat(COLOUR_LUT_SIZE as f32)).move_mask();
                            // truncated as the scalar loop's `to_int_unchecked` does where
                            // kept; elsewhere (large, NaN: i32::MIN) clamped into the table
                            let t = f.trunc_int().to_array();
                            for l in 0..LANES {
                                let ti = (t[l] as u32).min(COLOUR_LUT_SIZE as u32 - 1) as usize;
                                let mut wt = sp[k + l] * lut[ti];
                                if let Some(o) = oc {
                                    wt *= o[k + l];
                                }
                                pu[cnt] = (ru[k + l], wt);
                                pv[cnt] = (rv[k + l], wt);
                                cnt += ((keep >> l) & 1) as usize;
                            }
                            k += LANES;
                        }
                        for k in k..m {
                            let (e0, e1, e2) =
                                (centre[0] - g0[k], centre[1] - g1[k], centre[2] - g2[k]);
                            let f = (e0 * e0 + e1 * e1 + e2 * e2) * inv2c * lut_scale;
                            // f ≥ 0; beyond the table (or NaN) the weight is below 1e-5 and
                            // the pair is dropped: written anyway, and kept by advancing
                            // the count or not (no branch on the colours)
                            let keep = f < COLOUR_LUT_SIZE as f32;
                            // SAFETY: f ≥ 0 or NaN, and min(NaN, x) = x, so the argument is
                            // in [0, COLOUR_LUT_SIZE − 1] and truncates to an index of the
                            // table (the saturating `as` costs several instructions); where
                            // f < COLOUR_LUT_SIZE it truncates as f itself does
                            let t = unsafe {
                                f.min((COLOUR_LUT_SIZE - 1) as f32)
                                    .to_int_unchecked::<u32>()
                            } as usize;
                            let mut wt = sp[k] * lut[t];
                            if let Some(o) = oc {
                                wt *= o[k];
                            }
                            pu[cnt] = (ru[k], wt);
                            pv[cnt] = (rv[k], wt);
                            cnt += keep as usize;
                        }
                        continue;
                    }
                    for xx in x0..=x1 {
                        let ks = krow + xx + wr - x;
                        let j = yy * w + xx;
                        let mut d2 = 0.0;
                        for (c, g0) in centre.iter().enumerate().take(nch) {
                            let g = g0 - guide.data[c * n + j];
                            d2 += g * g;
                        }
                        for c in nch..guide.channels {
                            let g = guide.data[c * n + i] - guide.data[c * n + j];
                            d2 += g * g;
                        }
                        let t = (d2 * inv2c * lut_scale) as usize;
                        if t >= COLOUR_LUT_SIZE {
                            continue;
                        }
                        let mut wt = spatial[ks] * lut[t];
                        if let Some(o) = occ {
                            wt *= o[j];
                        }
                        pu[cnt] = (su[j], wt);
                        pv[cnt] = (sv[j], wt);
                        cnt += 1;
                    }
                }
                ur[x] = weighted_median_with(&mut pu[..cnt], &mut scratch);
                vr[x] = weighted_median_with(&mut pv[..cnt], &mut scratch);
            }
        });
}

/// Pixels filtered together by the sorting network (one SIMD register of f32 on AVX).
const LANES: usize = 8;

/// A sorting network (Batcher's odd-even merge sort) for the next power of two at or above
/// (2r+1)², with the number of real inputs; padding inputs are +∞, so the median of the
/// window is at index (2r+1)²/2 of the sorted lanes.
struct Network {
    size: usize,
    inputs: usize,
    pairs: Vec<(u16, u16)>,
}

fn batcher(n: usize) -> Vec<(u16, u16)> {
    // Knuth's formulation of Batcher's merge exchange.
    let mut pairs = Vec::new();
    let t = n.trailing_zeros();
    let mut p = 1usize << (t - 1);
    while p > 0 {
        let (mut q, mut r, mut d) = (1usize << (t - 1), 0usize, p);
        loop {
            for i in 0..n - d {
                if i & p == r {
                    pairs.push((i as u16, (i + d) as u16));
                }
            }
            if q == p {
                break;
            }
            d = q - p;
            q >>= 1;
            r = p;
        }
        p >>= 1;
    }
    pairs
}

/// Drops the comparators of a sorting network that cannot change output `out` when inputs
/// `inputs..size` are +∞: comparators whose upper input is a known +∞ (no-ops), then,
/// backwards from `out`, those that feed no kept comparator.
fn prune(pairs: &[(u16, u16)], size: usize, inputs: usize, out: usize) -> Vec<(u16, u16)> {
    let mut inf: Vec<bool> = (0..size).map(|i| i >= inputs).collect();
    let mut forward = Vec::with_capacity(pairs.len());
    for &(a, b) in pairs {
        let (ai, bi) = (a as usize, b as usize);
        if inf[bi] {
            continue; // min(x, ∞) = x stays below, ∞ stays above
        }
        if inf[ai] {
            inf[ai] = false; // the finite value moves down, ∞ up
            inf[bi] = true;
        }
        forward.push((a, b));
    }
    let mut needed = vec![false; size];
    needed[out] = true;
    let mut kept = Vec::with_capacity(forward.len());
    for &(a, b) in forward.iter().rev() {
        if needed[a as usize] || needed[b as usize] {
            needed[a as usize] = true;
            needed[b as usize] = true;
            kept.push((a, b));
        }
    }
    kept.reverse();
    kept
}

fn network(r: usize) -> &'static Network {
    use std::sync::OnceLock;
    static NETS: OnceLock<Vec<Network>> = OnceLock::new();
    let nets = NETS.get_or_init(|| {
        (0..=MAX_PLAIN_RADIUS)
            .map(|r| {
                let inputs = (2 * r + 1) * (2 * r + 1);
                let size = inputs.next_power_of_two().max(2);
                Network {
                    size,
                    inputs,
                    pairs: prune(&batcher(size), size, inputs, inputs / 2),
                }
            })
            .collect()
    });
    &nets[r.min(MAX_PLAIN_RADIUS)]
}

/// Largest supported plain median radius (7×7).
pub const MAX_PLAIN_RADIUS: usize = 3;
/// Inputs of the largest network (49 padded to the next power of two).
const MAX_NETWORK_SIZE: usize = 64;

/// Applies the network's comparators to LANES independent columns at once.
#[inline]
fn compare_exchange_all(v: &mut [f32x8], pairs: &[(u16, u16)]) {
    for &(a, b) in pairs {
        let (a, b) = (a as usize, b as usize);
        let (x, y) = (v[a], v[b]);
        v[a] = x.fast_min(y);
        v[b] = x.fast_max(y);
    }
}

/// The pruned network of a median of `$n` inputs as straight-line code: with constant
/// indices the values stay in registers (no index loads or bounds checks per comparator).
/// The pairs are those [`network`] builds (a test holds them equal), written out because
/// the compiler cannot unroll a loop over a table of this length.
macro_rules! median_network {
    ($name:ident, $pairs:ident, $n:literal: $(($a:literal, $b:literal)),* $(,)?) => {
        #[cfg(test)]
        const $pairs: &[(u16, u16)] = &[$(($a, $b)),*];
        #[inline(always)]
        fn $name(v: &mut [f32x8; $n]) {
            $(
                let (x, y) = (v[$a], v[$b]);
                v[$a] = x.fast_min(y);
                v[$b] = x.fast_max(y);
            )*
        }
    };
}

median_network!(median9, MEDIAN9_PAIRS, 9:
    (0, 8), (0, 4), (1, 5), (2, 6), (3, 7), (4, 8), (0, 2), (1, 3), (4, 6), (5, 7), (2, 8),
    (2, 4), (3, 5), (6, 8), (0, 1), (2, 3), (4, 5), (6, 7), (1, 8), (1, 4), (3, 6), (3, 4),
);

median_network!(median25, MEDIAN25_PAIRS, 25:
    (0, 16), (1, 17), (2, 18), (3, 19), (4, 20), (5, 21), (6, 22), (7, 23), (8, 24),
    (0, 8), (1, 9), (2, 10), (3, 11), (4, 12), (5, 13), (6, 14), (7, 15), (16, 24),
    (8, 16), (9, 17), (10, 18), (11, 19), (12, 20), (13, 21), (14, 22), (15, 23), (0, 4),
    (1, 5), (2, 6), (3, 7), (8, 12), (9, 13), (10, 14), (11, 15), (16, 20), (17, 21),
    (18, 22), (19, 23), (4, 16), (5, 17), (6, 18), (7, 19), (12, 24), (4, 8), (5, 9),
    (6, 10), (7, 11), (12, 16), (13, 17), (14, 18), (15, 19), (20, 24), (0, 2), (1, 3),
    (4, 6), (5, 7), (8, 10), (9, 11), (12, 14), (13, 15), (16, 18), (17, 19), (20, 22),
    (21, 23), (2, 16), (3, 17), (6, 20), (7, 21), (10, 24), (2, 8), (3, 9), (6, 12),
    (7, 13), (10, 16), (11, 17), (14, 20), (15, 21), (18, 24), (2, 4), (3, 5), (6, 8),
    (7, 9), (10, 12), (11, 13), (14, 16), (15, 17), (18, 20), (19, 21), (22, 24), (0, 1),
    (2, 3), (4, 5), (6, 7), (8, 9), (10, 11), (12, 13), (14, 15), (16, 17), (18, 19),
    (20, 21), (22, 23), (1, 16), (3, 18), (5, 20), (7, 22), (9, 24), (5, 12), (7, 14),
    (9, 16), (11, 18), (9, 12), (11, 14), (11, 12),
);

/// [`plain_median_row`] for a window side known at compile time (3 or 5), through an
/// unrolled network (`N` = `SIDE`²).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn fixed_median_row<const SIDE: usize, const N: usize>(
    src: &[f32],
    w: usize,
    h: usize,
    y: usize,
    out: &mut [f32],
    sort: fn(&mut [f32x8; N]),
) {
    let r = SIDE / 2;
    let mut rows = [0usize; SIDE];
    for (k, ro) in rows.iter_mut().enumerate() {
        *ro = (y as isize + k as isize - r as isize).clamp(0, h as isize - 1) as usize * w;
    }
    let mut x0 = 0;
    while x0 < w {
        let lanes = LANES.min(w - x0);
        let mut v = [f32x8::ZERO; N];
        load_window(src, w, &rows, x0, lanes, |k, x| v[k] = x);
        sort(&mut v);
        out[x0..x0 + lanes].copy_from_slice(&v[N / 2].as_array_ref()[..lanes]);
        x0 += lanes;
    }
}

/// The window values of pixels `x0 .. x0 + LANES` (the last `LANES − lanes` lanes repeat
/// the last pixel), one vector per window position `k` in row-major order, handed to
/// `put(k, values)`; `rows` are the window's row offsets (clamped at the top and bottom), the
/// window as wide as it is high. Interior chunks load each window column with one vector
/// load; chunks at the left and right borders gather clamped lanes.
#[inline(always)]
fn load_window(
    src: &[f32],
    w: usize,
    rows: &[usize],
    x0: usize,
    lanes: usize,
    mut put: impl FnMut(usize, f32x8),
) {
    let side = rows.len();
    let r = side / 2;
    if x0 >= r && x0 + LANES + r <= w {
        for (j, &ro) in rows.iter().enumerate() {
            for dx in 0..side {
                put(j * side + dx, load8(src, ro + x0 + dx - r));
            }
        }
    } else {
        for (j, &ro) in rows.iter().enumerate() {
            for dx in 0..side {
                let mut a = [0.0f32; LANES];
                for (l, item) in a.iter_mut().enumerate() {
                    let xx = (x0 + l.min(lanes - 1) + dx) as isize - r as isize;
                    *item = src[ro + xx.clamp(0, w as isize - 1) as usize];
                }
                put(j * side + dx, f32x8::from(a));
            }
        }
    }
}

/// Eight consecutive values of `s` from `at`.
#[inline(always)]
fn load8(s: &[f32], at: usize) -> f32x8 {
    let mut a = [0.0f32; LANES];
    a.copy_from_slice(&s[at..at + LANES]);
    f32x8::from(a)
}

/// Plain (2r+1)² median of row `y` of `src` into `out`, border clamped, LANES pixels at a
/// time through the sorting network (f32x8 min/max). Interior chunks load each window
/// column with one vector load; chunks at the left and right borders gather clamped lanes.
fn plain_median_row(
    src: &[f32],
    w: usize,
    h: usize,
    y: usize,
    r: usize,
    net: &Network,
    out: &mut [f32],
) {
    let r = r.min(MAX_PLAIN_RADIUS);
    match r {
        1 => return fixed_median_row::<3, 9>(src, w, h, y, out, median9),
        2 => return fixed_median_row::<5, 25>(src, w, h, y, out, median25),
        _ => {}
    }
    let side = 2 * r + 1;
    let mut rows = [0usize; 2 * MAX_PLAIN_RADIUS + 1];
    for (k, ro) in rows.iter_mut().enumerate().take(side) {
        *ro = (y as isize + k as isize - r as isize).clamp(0, h as isize - 1) as usize * w;
    }
    let rows = &rows[..side];
    let mut store = [f32x8::splat(f32::INFINITY); MAX_NETWORK_SIZE];
    let v = &mut store[..net.size];
    let mid = net.inputs / 2;
    let mut x0 = 0;
    while x0 < w {
        let lanes = LANES.min(w - x0);
        for slot in v.iter_mut().skip(net.inputs) {
            *slot = f32x8::splat(f32::INFINITY);
        }
        load_window(src, w, rows, x0, lanes, |k, x| v[k] = x);
        compare_exchange_all(v, &net.pairs);
        out[x0..x0 + lanes].copy_from_slice(&v[mid].as_array_ref()[..lanes]);
        x0 += lanes;
    }
}

/// The weighted median of (value, weight) pairs (reorders them): the smallest value whose
/// cumulative weight, in value order, reaches half the total. See
/// [`weighted_median_with`], which this calls with a scratch buffer of its own.
pub fn weighted_median(pairs: &mut [(f32, f32)]) -> f32 {
    weighted_median_with(pairs, &mut Vec::new())
}

/// Ranges at or below this length are finished by [`small_weighted_median`].
const SMALL_MEDIAN: usize = 16;

/// [`weighted_median`] with a caller's scratch buffer (grown to `pairs.len()` when
/// shorter; its contents are overwritten): weighted quickselect, linear expected time,
/// without branches on the data in its inner loops. Each round partitions the live range
/// around a median-of-three pivot into the other buffer, the smaller values from its front
/// and the larger from its back (both slots written for every pair, the two counts
/// advanced by the comparisons); the equal values drop out (the weights of the two parts,
/// summed after the pass, decide whether the pivot is the answer), and the next round goes
/// on in the part that holds the half weight. Ranges of [`SMALL_MEDIAN`] pairs or fewer are
/// finished without sorting. A neighbourhood's flow values are often close or equal, and
/// the branches of a swapping partition mispredict on them: on 81-pair sets of two
/// populations with ties, 1.24 µs a median by the swapping three-way quickselect this
/// replaces, 0.43 µs by this one (the same answers on 20,000 sets); on Middlebury its share
/// of the cycles went from 23 % to 17 % (perf, RubberWhale and Urban2, one thread).
pub fn weighted_median_with(pairs: &mut [(f32, f32)], scratch: &mut Vec<(f32, f32)>) -> f32 {
    let n = pairs.len();
    if n == 0 {
        return 0.0;
    }
    let mut range_w = weight_sum(pairs); // the live range's weight
    let mut target = 0.5 * range_w; // weight still to be accumulated from the left
    if scratch.len() < n {
        scratch.resize(n, (0.0, 0.0));
    }
    let mut src: &mut [(f32, f32)] = pairs;
    let mut dst: &mut [(f32, f32)] = &mut scratch[..n];
    let (mut lo, mut hi) = (0usize, n);
    loop {
        let m = hi - lo;
        if m <= SMALL_MEDIAN {
            return small_weighted_median(&src[lo..hi], target);
        }
        // median-of-three pivot
        let (a, b, c) = (src[lo].0, src[lo + m / 2].0, src[hi - 1].0);
        let pivot = if (a <= b) == (b <= c) {
            b
        } else if (b <= a) == (a <= c) {
            a
        } else {
            c
        };
        let (mut nl, mut ng) = (0usize, 0usize);
        let d = &mut dst[lo..hi];
        for &(v, wv) in src[lo..hi].iter() {
            // nl + ng ≤ the pairs seen so far < m, so nl ≤ m − 1 − ng: the front slot never
            // reaches a committed back one (they meet only when both hold this pair)
            d[nl] = (v, wv);
            d[m - 1 - ng] = (v, wv);
            nl += (v < pivot) as usize;
            ng += (v > pivot) as usize;
        }
        // the parts' weights summed after the partition, not in it: a float accumulated
        // under a comparison compiles to a branch, whatever the formulation
        let wl = weight_sum(&d[..nl]);
        if wl >= target {
            if nl == 0 {
                // target ≤ 0: the smallest value, which the pivot is
                return pivot;
            }
            hi = lo + nl;
            range_w = wl;
        } else {
            let wg = weight_sum(&d[m - ng..]);
            // the weight up to and including the pivot's equal values
            let upto = range_w - wg;
            if upto >= target || ng == 0 {
                return pivot; // (ng = 0: rounding, the rest of the weight is the pivot's)
            }
            target -= upto;
            lo = hi - ng;
            range_w = wg;
        }
        std::mem::swap(&mut src, &mut dst);
    }
}

/// The weights of `s` summed in four interleaved partial sums (no serial dependency of
/// one addition on the last).
#[inline(always)]
fn weight_sum(s: &[(f32, f32)]) -> f32 {
    let mut acc = [0.0f32; 4];
    let mut chunks = s.chunks_exact(4);
    for c in &mut chunks {
        for k in 0..4 {
            acc[k] += c[k].1;
        }
    }
    for (k, p) in chunks.remainder().iter().enumerate() {
        acc[k] += p.1;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

/// The weighted median of a short range with `target` weight still to accumulate: the
/// smallest value whose weight of values at or below it reaches `target` (the largest
/// value if rounding leaves none), by comparing every pair with every other (no sorting).
#[inline]
fn small_weighted_median(s: &[(f32, f32)], target: f32) -> f32 {
    let mut best = f32::INFINITY;
    let mut largest = f32::NEG_INFINITY;
    for &(vi, _) in s {
        let mut le = 0.0f32;
        for &(vj, wj) in s {
            le += if vj <= vi { wj } else { 0.0 };
        }
        if le >= target && vi < best {
            best = vi;
        }
        largest = largest.max(vi);
    }
    if best < f32::INFINITY {
        best
    } else if largest > f32::NEG_INFINITY {
        // rounding left no value at the target (or the answer is +∞): the largest value,
        // which a sort gives last
        largest
    } else {
        s[0].0 // every value NaN
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weighted_median_matches_sorting_on_random_sets() {
        let mut s = 12345u32;
        let mut rnd = || {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            (s % 10000) as f32 / 10000.0
        };
        for n in [1usize, 2, 5, 9, 30, 121] {
            for _ in 0..50 {
                let mut p: Vec<(f32, f32)> = (0..n)
                    .map(|_| ((rnd() * 20.0).round(), rnd() + 0.01))
                    .collect();
                let mut q = p.clone();
                q.sort_by(|a, b| a.0.total_cmp(&b.0));
                let half = 0.5 * q.iter().map(|x| x.1).sum::<f32>();
                let mut acc = 0.0;
                let want = q.iter().find(|x| {
                    acc += x.1;
                    acc >= half
                });
                assert_eq!(weighted_median(&mut p), want.unwrap().0);
            }
        }
    }

    #[test]
    fn pruning_keeps_fewer_comparators() {
        let full = batcher(32).len();
        let pruned = network(2).pairs.len();
        eprintln!("5×5 median network: {pruned} of {full} comparators");
        assert!(pruned < full, "{pruned} of {full}");
    }

    #[test]
    fn sorting_network_median_equals_the_sorted_median() {
        let (w, h) = (29, 11);
        let mut s = 7u32;
        let src: Vec<f32> = (0..w * h)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 17;
                s ^= s << 5;
                (s % 50) as f32 * 0.1
            })
            .collect();
        for r in 1..=MAX_PLAIN_RADIUS {
            for y in 0..h {
                let mut out = vec![0.0; w];
                plain_median_row(&src, w, h, y, r, network(r), &mut out);
                for x in 0..w {
                    let mut win = Vec::new();
                    for dy in -(r as isize)..=r as isize {
                        for dx in -(r as isize)..=r as isize {
                            let yy = (y as isize + dy).clamp(0, h as isize - 1) as usize;
                            let xx = (x as isize + dx).clamp(0, w as isize - 1) as usize;
                            win.push(src[yy * w + xx]);
                        }
                    }
                    win.sort_by(|a, b| a.total_cmp(b));
                    assert_eq!(out[x], win[win.len() / 2], "r {r} ({x}, {y})");
                }
            }
        }
    }

    #[test]
    fn unrolled_networks_are_the_built_ones() {
        assert_eq!(network(1).pairs, MEDIAN9_PAIRS);
        assert_eq!(network(2).pairs, MEDIAN25_PAIRS);
    }

    #[test]
    fn weighted_median_edge_cases_with_a_reused_scratch() {
        let mut scratch = vec![(9.0, 9.0); 300];
        // all equal, above and below the short-range cut-off
        for n in [3usize, 16, 17, 81] {
            let mut p = vec![(2.5, 1.0); n];
            assert_eq!(weighted_median_with(&mut p, &mut scratch), 2.5);
        }
        // zero weights: the smallest value reaches the (zero) half weight
        let mut p: Vec<(f32, f32)> = (0..40).map(|i| ((40 - i) as f32, 0.0)).collect();
        assert_eq!(weighted_median_with(&mut p, &mut scratch), 1.0);
        // one heavy value among many light ones
        let mut p: Vec<(f32, f32)> = (0..81).map(|i| (i as f32, 0.01)).collect();
        p[70].1 = 10.0;
        assert_eq!(weighted_median_with(&mut p, &mut scratch), 70.0);
        // two populations: the heavier one's middle wins
        let mut p: Vec<(f32, f32)> = (0..81)
            .map(|i| if i % 3 == 0 { (5.0, 1.0) } else { (-1.0, 0.4) })
            .collect();
        // weights: 27 × 1.0 at 5.0 against 54 × 0.4 = 21.6 at −1.0
        assert_eq!(weighted_median_with(&mut p, &mut scratch), 5.0);
    }

    #[test]
    fn weighted_median_known_values() {
        let mut p = vec![(1.0, 1.0), (5.0, 1.0), (3.0, 1.0)];
        assert_eq!(weighted_median(&mut p), 3.0);
        let mut p = vec![(1.0, 0.1), (5.0, 3.0), (3.0, 1.0)];
        assert_eq!(weighted_median(&mut p), 5.0);
    }

    /// [`filter_flow`] on a weighted-median warp with fresh scratch.
    fn filter_weighted(
        u: &mut [f32],
        v: &mut [f32],
        guide: &Image,
        p: &MedianParams,
        occ: Option<&[f32]>,
    ) {
        filter_flow(u, v, guide, p, true, occ, &mut MedianScratch::default());
    }

    #[test]
    fn plain_median_removes_an_outlier_and_keeps_constants() {
        let (w, h) = (9, 7);
        let guide = Image::new(w, h, 1);
        let mut u = vec![1.0; w * h];
        let mut v = vec![-2.0; w * h];
        u[3 * w + 4] = 50.0;
        let p = MedianParams {
            weighted_radius: 0,
            ..Default::default()
        };
        filter_weighted(&mut u, &mut v, &guide, &p, None);
        assert!(u.iter().all(|x| *x == 1.0));
        assert!(v.iter().all(|x| *x == -2.0));
    }

    #[test]
    fn weighted_median_keeps_a_boundary_that_follows_an_image_edge() {
        // Flow step and image step at the same column: the weighted median must keep the
        // step exactly where a plain large median would round the corner of a thin bar.
        let (w, h) = (30, 20);
        let mut guide = Image::new(w, h, 1);
        let mut u = vec![0.0; w * h];
        let mut v = vec![0.0; w * h];
        for y in 0..h {
            for x in 0..w {
                if (12..15).contains(&x) {
                    guide.data[y * w + x] = 1.0;
                    u[y * w + x] = 3.0;
                }
            }
        }
        let p = MedianParams::default();
        filter_weighted(&mut u, &mut v, &guide, &p, None);
        for y in 0..h {
            for x in 0..w {
                let want = if (12..15).contains(&x) { 3.0 } else { 0.0 };
                assert_eq!(u[y * w + x], want, "({x}, {y})");
            }
        }
    }

    #[test]
    fn occluded_neighbours_do_not_outvote_visible_ones() {
        // A uniform guide (equal colour weights) and a flow step at column 15: the pixel
        // at column 16 sees six columns of the right side and three of the left in its
        // 9×9 window, so it keeps the right side's flow, unless the right side is marked
        // occluded; then the visible left side decides.
        let (w, h) = (30, 20);
        let guide = Image::new(w, h, 3);
        let step = |x: usize| if x >= 15 { 2.0 } else { 0.0 };
        let u0: Vec<f32> = (0..w * h).map(|i| step(i % w)).collect();
        let occ: Vec<f32> = (0..w * h)
            .map(|i| if i % w >= 15 { 1e-4 } else { 1.0 })
            .collect();
        let p = MedianParams::default();
        for (o, want) in [(None, 2.0), (Some(&occ[..]), 0.0)] {
            let (mut u, mut v) = (u0.clone(), vec![0.0; w * h]);
            filter_weighted(&mut u, &mut v, &guide, &p, o);
            for y in 0..h {
                assert_eq!(u[y * w + 16], want, "row {y}, occlusion {}", o.is_some());
                // far from the step, nothing changes
                assert_eq!(u[y * w + 25], 2.0);
                assert_eq!(u[y * w + 3], 0.0);
            }
        }
    }
}
