//! Automatic sparse matches between two images (UV maps of one face): Shi-Tomasi corners
//! on a small pyramid of the grey image, inside the masks, spread evenly by a grid (the
//! strongest local maxima of each cell); SIFT-like descriptors (4×4 cells × 8 gradient
//! orientations, Gaussian weighted, trilinear binning, no rotation normalisation: the maps
//! are similarly oriented); nearest neighbours within a search radius with Lowe's ratio
//! test and mutual consistency; sub-pixel refinement of each match by Lucas-Kanade
//! (translation) on the finest level with a normalised cross-correlation test; then
//! geometric consistency: a RANSAC affine model with a generous threshold (faces deform
//! non-rigidly) and a local test that each match agrees with the median displacement of
//! its nearest matches.
//!
//! Hand-written rather than taken from `imageproc`: that crate works on 8-bit images and
//! offers FAST/Harris corners and binary (BRIEF) descriptors but no gradient-histogram
//! descriptor or matching; this module works on the f32 planes directly, with rayon.

use super::sparse::Match;
use crate::error::{Error, Result};
use crate::image::{deriv_x, deriv_y, gaussian_blur, resize, sample_bilinear, Image};
use rayon::prelude::*;
use wide::f32x8;

/// Parameters of [`match_features`]. Lengths are in pixels of the finest level unless said
/// otherwise.
#[derive(Clone, Debug, serde::Serialize)]
pub struct FeatureParams {
    /// Pyramid octaves (factor 2) on which corners are detected and matched.
    pub octaves: usize,
    /// σ of the smoothing before the gradients (pixels of each octave).
    pub sigma: f32,
    /// σ of the structure-tensor integration (pixels of each octave).
    pub integration: f32,
    /// Side of the grid cells that spread the corners (finest level; doubled per octave).
    pub cell: usize,
    /// Corners kept per cell (the strongest local maxima).
    pub per_cell: usize,
    /// A corner's response must be at least this fraction of the 99th percentile of the
    /// responses inside the mask.
    pub min_response: f32,
    /// Side of a descriptor cell (pixels of each octave); the descriptor covers 4×4 cells.
    pub descriptor_cell: f32,
    /// Lowe's ratio: best distance < ratio · second best.
    pub ratio: f32,
    /// Search radius for a corner's match, as a fraction of the larger image side.
    pub max_displacement: f32,
    /// Half-width of the Lucas-Kanade refinement window (finest level); 0 disables the
    /// refinement and the correlation test.
    pub refine_radius: usize,
    /// Smallest normalised cross-correlation of the refined windows.
    pub min_ncc: f32,
    /// RANSAC affine inlier threshold, as a fraction of the larger image side.
    pub ransac_threshold: f32,
    /// RANSAC iterations.
    pub ransac_iters: usize,
    /// Neighbours of the local consistency test.
    pub neighbours: usize,
    /// Local test: a match is rejected when its displacement differs from its
    /// neighbours' median displacement by more than `local_threshold + local_relative · r`,
    /// r the mean distance to those neighbours.
    pub local_threshold: f32,
    /// See `local_threshold`.
    pub local_relative: f32,
}

impl Default for FeatureParams {
    fn default() -> Self {
        FeatureParams {
            octaves: 2,
            sigma: 1.0,
            integration: 2.0,
            cell: 16,
            per_cell: 2,
            min_response: 0.05,
            descriptor_cell: 4.0,
            ratio: 0.8,
            max_displacement: 0.1,
            refine_radius: 7,
            min_ncc: 0.7,
            ransac_threshold: 0.05,
            ransac_iters: 400,
            neighbours: 8,
            local_threshold: 2.0,
            local_relative: 0.1,
        }
    }
}

impl FeatureParams {
    fn validate(&self) -> Result<()> {
        let ok = (1..=6).contains(&self.octaves)
            && self.sigma >= 0.0
            && self.integration > 0.0
            && self.cell >= 4
            && self.per_cell >= 1
            && self.min_response >= 0.0
            && self.descriptor_cell >= 1.0
            && self.ratio > 0.0
            && self.ratio <= 1.0
            && self.max_displacement > 0.0
            && self.min_ncc <= 1.0
            && self.ransac_threshold > 0.0
            && self.neighbours >= 1
            && self.local_threshold >= 0.0
            && self.local_relative >= 0.0;
        if ok {
            Ok(())
        } else {
            Err(Error::invalid(format!(
                "invalid feature parameters: {self:?}"
            )))
        }
    }
}

const DESC: usize = 128;

/// The corners of one image with their descriptors ([`detect_features`]), to be matched
/// with [`match_detected`]; a reference's features can be detected once for many targets.
#[derive(Clone, Debug)]
pub struct Features {
    /// Per corner: octave, position in that octave's pixels.
    octave: Vec<u8>,
    pos: Vec<[f32; 2]>,
    desc: Vec<[f32; DESC]>,
    /// Octave sizes.
    sizes: Vec<(usize, usize)>,
    /// The finest octave's smoothed grey image (for the refinement) and the channels of
    /// the image.
    fine: Image,
    channels: usize,
}

impl Features {
    /// Number of corners.
    pub fn len(&self) -> usize {
        self.pos.len()
    }

    /// No corners.
    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }
}

/// One octave: smoothed grey image and its gradients.
struct Octave {
    w: usize,
    h: usize,
    smooth: Image,
    /// Per pixel: the gradient's magnitude, and its direction in the descriptor's eight
    /// orientation bins ([0, 8)). Once per pixel, not per descriptor window that holds it
    /// (the windows of a map's thousands of corners hold each pixel five times over).
    mag: Vec<f32>,
    bin: Vec<f32>,
    /// 1 where the descriptor window lies inside the mask and the image.
    valid: Vec<bool>,
    response: Vec<f32>,
}

fn octave(grey: &Image, mask: Option<&[f32]>, p: &FeatureParams) -> Octave {
    let (w, h) = (grey.width, grey.height);
    let s = gaussian_blur(grey, p.sigma);
    let mut gx = vec![0.0; w * h];
    let mut gy = vec![0.0; w * h];
    deriv_x(&s.data, w, &mut gx);
    deriv_y(&s.data, w, h, &mut gy);
    let mut j = Image::new(w, h, 3);
    {
        let (jxx, rest) = j.data.split_at_mut(w * h);
        let (jxy, jyy) = rest.split_at_mut(w * h);
        (jxx.par_iter_mut(), jxy.par_iter_mut(), jyy.par_iter_mut())
            .into_par_iter()
            .enumerate()
            .for_each(|(i, (a, b, c))| {
                *a = gx[i] * gx[i];
                *b = gx[i] * gy[i];
                *c = gy[i] * gy[i];
            });
    }
    let j = gaussian_blur(&j, p.integration);
    let (jxx, jxy, jyy) = (j.plane(0), j.plane(1), j.plane(2));
    let response: Vec<f32> = (0..w * h)
        .into_par_iter()
        .map(|i| {
            let (a, b, c) = (jxx[i], jxy[i], jyy[i]);
            0.5 * (a + c) - (0.25 * (a - c) * (a - c) + b * b).sqrt()
        })
        .collect();
    // descriptor window radius (plus one pixel for the sub-pixel shift)
    let r = (2.0 * p.descriptor_cell * std::f32::consts::SQRT_2).ceil() as usize + 1;
    let valid = window_inside(mask, w, h, r);
    let (mag, bin): (Vec<f32>, Vec<f32>) = gx
        .par_iter()
        .zip(gy.par_iter())
        .map(|(&gx, &gy)| {
            let ang = gy.atan2(gx);
            (
                (gx * gx + gy * gy).sqrt(),
                (ang * (8.0 / std::f32::consts::TAU)).rem_euclid(8.0),
            )
        })
        .unzip();
    Octave {
        w,
        h,
        smooth: s,
        mag,
        bin,
        valid,
        response,
    }
}

/// Per pixel: the `(2r+1)²` window around it lies inside the image and, with a mask, only
/// on texels of weight > 0.5 (an integral image of the bad texels).
fn window_inside(mask: Option<&[f32]>, w: usize, h: usize, r: usize) -> Vec<bool> {
    let mut valid = vec![false; w * h];
    if w <= 2 * r || h <= 2 * r {
        return valid;
    }
    let inside = |x: usize, y: usize| x >= r && y >= r && x + r < w && y + r < h;
    match mask {
        None => {
            for y in 0..h {
                for x in 0..w {
                    valid[y * w + x] = inside(x, y);
                }
            }
        }
        Some(m) => {
            let w1 = w + 1;
            let mut ii = vec![0u32; w1 * (h + 1)];
            for y in 0..h {
                let mut row = 0u32;
                for x in 0..w {
                    row += u32::from(m[y * w + x] <= 0.5);
                    ii[(y + 1) * w1 + x + 1] = ii[y * w1 + x + 1] + row;
                }
            }
            valid.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
                for (x, v) in row.iter_mut().enumerate() {
                    if inside(x, y) {
                        let (x0, y0, x1, y1) = (x - r, y - r, x + r + 1, y + r + 1);
                        let bad = ii[y1 * w1 + x1] + ii[y0 * w1 + x0]
                            - ii[y0 * w1 + x1]
                            - ii[y1 * w1 + x0];
                        *v = bad == 0;
                    }
                }
            });
        }
    }
    valid
}

/// The strongest local maxima (5×5) of each grid cell, with a sub-pixel position.
fn corners(o: &Octave, cell: usize, per_cell: usize, min_rel: f32) -> Vec<[f32; 2]> {
    let (w, h) = (o.w, o.h);
    let mut inside: Vec<f32> = o
        .response
        .iter()
        .zip(&o.valid)
        .filter(|(_, v)| **v)
        .map(|(r, _)| *r)
        .collect();
    if inside.is_empty() {
        return Vec::new();
    }
    let k = ((inside.len() as f32 * 0.99) as usize).min(inside.len() - 1);
    let (_, p99, _) = inside.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    let thresh = (*p99 * min_rel).max(1e-12);
    let (cw, ch) = (w.div_ceil(cell), h.div_ceil(cell));
    let resp = &o.response;
    (0..cw * ch)
        .into_par_iter()
        .flat_map_iter(|c| {
            let (cx, cy) = (c % cw, c / cw);
            let mut best: Vec<(f32, usize)> = Vec::with_capacity(per_cell + 1);
            for y in cy * cell..((cy + 1) * cell).min(h) {
                for x in cx * cell..((cx + 1) * cell).min(w) {
                    let i = y * w + x;
                    let r = resp[i];
                    if !o.valid[i] || r < thresh {
                        continue;
                    }
                    if best.len() == per_cell && r <= best[per_cell - 1].0 {
                        continue;
                    }
                    // valid pixels are at least the descriptor radius (> 2) from the border
                    let mut is_max = true;
                    'n: for dy in -2i64..=2 {
                        for dx in -2i64..=2 {
                            let j = (i as i64 + dy * w as i64 + dx) as usize;
                            if j != i && (resp[j] > r || (resp[j] == r && j < i)) {
                                is_max = false;
                                break 'n;
                            }
                        }
                    }
                    if is_max {
                        let at = best.partition_point(|b| b.0 >= r);
                        best.insert(at, (r, i));
                        best.truncate(per_cell);
                    }
                }
            }
            best.into_iter().map(move |(_, i)| {
                let (x, y) = (i % w, i / w);
                let fit = |a: f32, b: f32, c: f32| {
                    let d = a - 2.0 * b + c;
                    if d < 0.0 {
                        (0.5 * (a - c) / d).clamp(-0.5, 0.5)
                    } else {
                        0.0
                    }
                };
                let sx = fit(resp[i - 1], resp[i], resp[i + 1]);
                let sy = fit(resp[i - w], resp[i], resp[i + w]);
                [x as f32 + sx, y as f32 + sy]
            })
        })
        .collect()
}

/// SIFT-like descriptor at `p` (pixels of the octave), cells of `c` pixels.
fn describe(o: &Octave, p: [f32; 2], c: f32) -> [f32; DESC] {
    let mut d = [0.0f32; DESC];
    let w = o.w;
    let r = (2.0 * c * std::f32::consts::SQRT_2).ceil() as i64;
    let (px, py) = (p[0].round() as i64, p[1].round() as i64);
    let inv_2s2 = 1.0 / (2.0 * (2.0 * c) * (2.0 * c));
    for y in py - r..=py + r {
        for x in px - r..=px + r {
            let (dx, dy) = (x as f32 - p[0], y as f32 - p[1]);
            // cell coordinates: cell centres at integers 0..4
            let (bx, by) = (dx / c + 1.5, dy / c + 1.5);
            if bx <= -1.0 || bx >= 4.0 || by <= -1.0 || by >= 4.0 {
                continue;
            }
            let i = y as usize * w + x as usize;
            let mag = o.mag[i] * (-(dx * dx + dy * dy) * inv_2s2).exp();
            if mag == 0.0 {
                continue;
            }
            let bo = o.bin[i];
            let (x0, y0, o0) = (bx.floor(), by.floor(), bo.floor());
            let (fx, fy, fo) = (bx - x0, by - y0, bo - o0);
            let (x0, y0, o0) = (x0 as i64, y0 as i64, o0 as usize);
            for (yy, wy) in [(y0, 1.0 - fy), (y0 + 1, fy)] {
                if !(0..4).contains(&yy) {
                    continue;
                }
                for (xx, wx) in [(x0, 1.0 - fx), (x0 + 1, fx)] {
                    if !(0..4).contains(&xx) {
                        continue;
                    }
                    let base = ((yy * 4 + xx) * 8) as usize;
                    let m = mag * wy * wx;
                    d[base + o0 % 8] += m * (1.0 - fo);
                    d[base + (o0 + 1) % 8] += m * fo;
                }
            }
        }
    }
    normalise(&mut d);
    for v in d.iter_mut() {
        *v = v.min(0.2);
    }
    normalise(&mut d);
    d
}

fn normalise(d: &mut [f32; DESC]) {
    let n = d.iter().map(|v| v * v).sum::<f32>().sqrt();
    if n > 0.0 {
        d.iter_mut().for_each(|v| *v /= n);
    }
}

/// Detects and describes the corners of `img` inside `mask` (weight per pixel, same size;
/// texels ≤ 0.5 are outside): see the module documentation.
pub fn detect_features(
    img: &Image,
    mask: Option<&[f32]>,
    params: &FeatureParams,
) -> Result<Features> {
    params.validate()?;
    if img.channels == 0 || img.width < 2 || img.height < 2 {
        return Err(Error::invalid(format!(
            "feature detection needs an image of at least 2×2 pixels, got {}×{}×{}",
            img.width, img.height, img.channels
        )));
    }
    if !img.is_finite() {
        return Err(Error::invalid(
            "feature detection: image has non-finite values",
        ));
    }
    if let Some(m) = mask {
        if m.len() != img.width * img.height {
            return Err(Error::invalid(
                "feature detection: the mask's size differs from the image size",
            ));
        }
    }
    Ok(detect(img, mask, params))
}

fn detect(img: &Image, mask: Option<&[f32]>, p: &FeatureParams) -> Features {
    let mut grey = img.to_grey();
    let m = mask.map(|m| m.to_vec());
    let mut out = Features {
        octave: Vec::new(),
        pos: Vec::new(),
        desc: Vec::new(),
        sizes: Vec::new(),
        fine: Image::new(0, 0, 1),
        channels: img.channels,
    };
    for k in 0..p.octaves {
        if k > 0 {
            let (w, h) = (grey.width.div_ceil(2), grey.height.div_ceil(2));
            if w < 32 || h < 32 {
                break;
            }
            grey = resize(&gaussian_blur(&grey, 0.87), w, h);
        }
        let (w, h) = (grey.width, grey.height);
        let mk: Option<Vec<f32>> = match (&m, k) {
            (Some(mm), 0) => Some(mm.clone()),
            (Some(mm), _) => Some(
                resize(
                    &Image::from_planes(img.width, img.height, 1, mm.clone()),
                    w,
                    h,
                )
                .data
                .into_iter()
                .map(|v| if v > 0.999 { 1.0 } else { 0.0 })
                .collect(),
            ),
            (None, _) => None,
        };
        let o = octave(&grey, mk.as_deref(), p);
        let cell = (p.cell >> k).max(8);
        let pts = corners(&o, cell, p.per_cell, p.min_response);
        let desc: Vec<[f32; DESC]> = pts
            .par_iter()
            .map(|&q| describe(&o, q, p.descriptor_cell))
            .collect();
        out.octave.extend(std::iter::repeat_n(k as u8, pts.len()));
        out.pos.extend(pts);
        out.desc.extend(desc);
        out.sizes.push((w, h));
        if k == 0 {
            out.fine = o.smooth;
        }
    }
    out
}

/// Squared distance of two descriptors, eight lanes at a time, or a value at least
/// `bound` as soon as the partial sum reaches it (the sum only grows, so a caller that
/// wants the distances below `bound` loses nothing). Hand-written: the plain iterator sum
/// is one sequential chain of 128 additions, and the matching of large maps compares tens
/// of millions of pairs.
#[inline]
fn dist2_below(a: &[f32; DESC], b: &[f32; DESC], bound: f32) -> f32 {
    let mut acc = f32x8::ZERO;
    for q in 0..DESC / 32 {
        for k in 4 * q..4 * q + 4 {
            let x = f32x8::from(<[f32; 8]>::try_from(&a[8 * k..8 * k + 8]).unwrap());
            let y = f32x8::from(<[f32; 8]>::try_from(&b[8 * k..8 * k + 8]).unwrap());
            let d = x - y;
            acc += d * d;
        }
        let partial = acc.reduce_add();
        if partial >= bound {
            return partial;
        }
    }
    acc.reduce_add()
}

/// For each feature of `a` (octave k), the nearest and second nearest of `b` in the same
/// octave within `radius` (pixels of the octave scaled from the finest): (index, d1², d2²).
fn nearest(a: &Features, b: &Features, radius0: f32) -> Vec<(usize, f32, f32)> {
    // one bucket grid of b's corners per octave, cells of the search radius
    let grids: Vec<Grid> = (0..b.sizes.len())
        .map(|k| {
            let r = radius0 / (1u32 << k) as f32;
            let pts: Vec<(usize, [f32; 2])> = (0..b.pos.len())
                .filter(|&j| b.octave[j] as usize == k)
                .map(|j| (j, b.pos[j]))
                .collect();
            Grid::new(&pts, r.max(1.0))
        })
        .collect();
    (0..a.pos.len())
        .into_par_iter()
        .map(|i| {
            let k = a.octave[i] as usize;
            let (mut best, mut d1, mut d2) = (usize::MAX, f32::INFINITY, f32::INFINITY);
            let Some(g) = grids.get(k) else {
                return (best, d1, d2);
            };
            let r2 = g.cell * g.cell;
            let p = a.pos[i];
            g.visit(p, 1, |j| {
                let (dx, dy) = (b.pos[j][0] - p[0], b.pos[j][1] - p[1]);
                if dx * dx + dy * dy > r2 {
                    return;
                }
                let d = dist2_below(&a.desc[i], &b.desc[j], d2);
                if d < d1 {
                    d2 = d1;
                    d1 = d;
                    best = j;
                } else if d < d2 {
                    d2 = d;
                }
            });
            (best, d1, d2)
        })
        .collect()
}

/// Points bucketed in square cells (compressed rows: `start[c]..start[c + 1]` of `items`).
struct Grid {
    cell: f32,
    cols: i64,
    rows: i64,
    x0: f32,
    y0: f32,
    start: Vec<u32>,
    items: Vec<u32>,
}

impl Grid {
    fn new(pts: &[(usize, [f32; 2])], cell: f32) -> Grid {
        let (mut x0, mut y0, mut x1, mut y1) = (0.0f32, 0.0f32, 1.0f32, 1.0f32);
        for (_, p) in pts {
            x0 = x0.min(p[0]);
            y0 = y0.min(p[1]);
            x1 = x1.max(p[0]);
            y1 = y1.max(p[1]);
        }
        let cols = (((x1 - x0) / cell) as i64 + 1).max(1);
        let rows = (((y1 - y0) / cell) as i64 + 1).max(1);
        let at = |p: [f32; 2]| {
            let cx = (((p[0] - x0) / cell) as i64).clamp(0, cols - 1);
            let cy = (((p[1] - y0) / cell) as i64).clamp(0, rows - 1);
            (cy * cols + cx) as usize
        };
        let mut start = vec![0u32; (cols * rows) as usize + 1];
        for (_, p) in pts {
            start[at(*p) + 1] += 1;
        }
        for c in 1..start.len() {
            start[c] += start[c - 1];
        }
        let mut fill = start.clone();
        let mut items = vec![0u32; pts.len()];
        for (j, p) in pts {
            let c = at(*p);
            items[fill[c] as usize] = *j as u32;
            fill[c] += 1;
        }
        Grid {
            cell,
            cols,
            rows,
            x0,
            y0,
            start,
            items,
        }
    }

    /// Calls `f` with every item in the cells within `ring` cells of `p`'s cell.
    fn visit(&self, p: [f32; 2], ring: i64, mut f: impl FnMut(usize)) {
        let cx = ((p[0] - self.x0) / self.cell).floor() as i64;
        let cy = ((p[1] - self.y0) / self.cell).floor() as i64;
        for y in (cy - ring).max(0)..=(cy + ring).min(self.rows - 1) {
            for x in (cx - ring).max(0)..=(cx + ring).min(self.cols - 1) {
                let c = (y * self.cols + x) as usize;
                for &j in &self.items[self.start[c] as usize..self.start[c + 1] as usize] {
                    f(j as usize);
                }
            }
        }
    }
}

/// Sparse matches from `a` to `b` (texel coordinates of the finest level; `from` in `a`,
/// `to` in `b`, weight 1): see the module documentation. The masks (weight per pixel, same
/// size as the images; texels ≤ 0.5 are outside) restrict the corners and their descriptor
/// windows. The images must have the same size and channels and finite values.
pub fn match_features(
    a: &Image,
    a_mask: Option<&[f32]>,
    b: &Image,
    b_mask: Option<&[f32]>,
    params: &FeatureParams,
) -> Result<Vec<Match>> {
    params.validate()?;
    if a.width != b.width || a.height != b.height || a.channels != b.channels {
        return Err(Error::invalid(format!(
            "feature matching needs images of one shape: {}×{}×{} and {}×{}×{}",
            a.width, a.height, a.channels, b.width, b.height, b.channels
        )));
    }
    let (fa, fb) = rayon::join(
        || detect_features(a, a_mask, params),
        || detect_features(b, b_mask, params),
    );
    match_detected(&fa?, &fb?, params)
}

/// The matches between two images' features ([`detect_features`] with the same
/// parameters; images of one size): the matching and checking steps of
/// [`match_features`].
pub fn match_detected(fa: &Features, fb: &Features, params: &FeatureParams) -> Result<Vec<Match>> {
    params.validate()?;
    let (a, b) = (&fa.fine, &fb.fine);
    if a.width != b.width || a.height != b.height || fa.channels != fb.channels {
        return Err(Error::invalid(format!(
            "feature matching needs images of one shape: {}×{}×{} and {}×{}×{}",
            a.width, a.height, fa.channels, b.width, b.height, fb.channels
        )));
    }
    let t0 = std::time::Instant::now();
    let radius0 = params.max_displacement * a.width.max(a.height) as f32;
    let (ab, ba) = rayon::join(|| nearest(fa, fb, radius0), || nearest(fb, fa, radius0));
    let r2 = params.ratio * params.ratio;
    let mut matches: Vec<Match> = Vec::new();
    for (i, &(j, d1, d2)) in ab.iter().enumerate() {
        if j == usize::MAX || d1 >= r2 * d2 || ba[j].0 != i {
            continue;
        }
        let k = fa.octave[i] as usize;
        let (w, h) = fa.sizes[k];
        let (sx, sy) = (a.width as f32 / w as f32, a.height as f32 / h as f32);
        let to_fine = |p: [f32; 2]| [(p[0] + 0.5) * sx - 0.5, (p[1] + 0.5) * sy - 0.5];
        matches.push(Match {
            from: to_fine(fa.pos[i]),
            to: to_fine(fb.pos[j]),
            weight: 1.0,
        });
    }
    let n_mutual = matches.len();
    if params.refine_radius > 0 {
        matches = matches
            .par_iter()
            .filter_map(|m| refine(a, b, *m, params))
            .collect();
    }
    let keep = consistent(&matches, a.width, a.height, params);
    if std::env::var("UVT_DEBUG").is_ok() {
        eprintln!(
            "features: {} / {} corners, {n_mutual} mutual and distinct, {} refined, {} consistent; matching {:.3} s",
            fa.pos.len(),
            fb.pos.len(),
            matches.len(),
            keep.iter().filter(|k| **k).count(),
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(matches
        .into_iter()
        .zip(keep)
        .filter(|(_, k)| *k)
        .map(|(m, _)| m)
        .collect())
}

/// The geometric consistency check of [`match_features`] on any matches in a `w × h`
/// image: true for the matches that are inliers of a RANSAC affine model (threshold
/// `ransac_threshold` of the larger side) and that agree with the median displacement of
/// their `neighbours` nearest matches (two rounds). Fewer than four matches are kept as
/// they are.
pub fn consistent(matches: &[Match], w: usize, h: usize, params: &FeatureParams) -> Vec<bool> {
    let n = matches.len();
    let mut keep = ransac_affine(
        matches,
        params.ransac_threshold * w.max(h) as f32,
        params.ransac_iters,
    );
    for _ in 0..2 {
        let idx: Vec<usize> = (0..n).filter(|&i| keep[i]).collect();
        let sub: Vec<Match> = idx.iter().map(|&i| matches[i]).collect();
        let ok = local_consistency(&sub, params);
        if ok.iter().all(|k| *k) {
            break;
        }
        for (&i, k) in idx.iter().zip(ok) {
            keep[i] = k;
        }
    }
    keep
}

/// Lucas-Kanade (translation) refinement of `m.to` on the smoothed grey images, with both
/// windows normalised to zero mean and unit variance (captures differ in lighting), then
/// the normalised cross-correlation test; `None` when ill-conditioned, drifting far (more
/// than 3 px) or poorly correlated.
fn refine(ga: &Image, gb: &Image, m: Match, p: &FeatureParams) -> Option<Match> {
    let (w, h) = (ga.width, ga.height);
    let r = p.refine_radius as i64;
    let n = ((2 * r + 1) * (2 * r + 1)) as usize;
    let (pa, pb) = (ga.plane(0), gb.plane(0));
    let mut ta = Vec::with_capacity(n);
    for dy in -r..=r {
        for dx in -r..=r {
            let (x, y) = (m.from[0] + dx as f32, m.from[1] + dy as f32);
            ta.push(sample_bilinear(pa, w, h, x, y));
        }
    }
    standardise(&mut ta)?;
    let mut to = m.to;
    let mut tb = vec![0.0f32; n];
    let mut gxy = vec![[0.0f32; 2]; n];
    for _ in 0..10 {
        let mut k = 0;
        for dy in -r..=r {
            for dx in -r..=r {
                let (x, y) = (to[0] + dx as f32, to[1] + dy as f32);
                tb[k] = sample_bilinear(pb, w, h, x, y);
                gxy[k] = [
                    0.5 * (sample_bilinear(pb, w, h, x + 1.0, y)
                        - sample_bilinear(pb, w, h, x - 1.0, y)),
                    0.5 * (sample_bilinear(pb, w, h, x, y + 1.0)
                        - sample_bilinear(pb, w, h, x, y - 1.0)),
                ];
                k += 1;
            }
        }
        let sd = standardise(&mut tb)?;
        let (mut a11, mut a12, mut a22, mut b1, mut b2) = (0.0f32, 0.0, 0.0, 0.0, 0.0);
        for k in 0..n {
            let (gx, gy) = (gxy[k][0] / sd, gxy[k][1] / sd);
            let e = ta[k] - tb[k];
            a11 += gx * gx;
            a12 += gx * gy;
            a22 += gy * gy;
            b1 += gx * e;
            b2 += gy * e;
        }
        let det = a11 * a22 - a12 * a12;
        let tr = a11 + a22;
        if det.is_nan() || det <= 1e-4 * tr * tr || tr <= 0.0 {
            return None;
        }
        let (sx, sy) = ((a22 * b1 - a12 * b2) / det, (a11 * b2 - a12 * b1) / det);
        let (sx, sy) = (sx.clamp(-1.0, 1.0), sy.clamp(-1.0, 1.0));
        to = [to[0] + sx, to[1] + sy];
        if (to[0] - m.to[0]).hypot(to[1] - m.to[1]) > 3.0 {
            return None;
        }
        if sx.abs() < 0.01 && sy.abs() < 0.01 {
            break;
        }
    }
    let (xmax, ymax) = (w as f32 - 1.0, h as f32 - 1.0);
    if !(to[0] >= 0.0 && to[1] >= 0.0 && to[0] <= xmax && to[1] <= ymax) {
        return None;
    }
    let mut k = 0;
    for dy in -r..=r {
        for dx in -r..=r {
            tb[k] = sample_bilinear(pb, w, h, to[0] + dx as f32, to[1] + dy as f32);
            k += 1;
        }
    }
    (ncc(&ta, &tb) >= p.min_ncc).then_some(Match { to, ..m })
}

/// Zero mean, unit variance in place; returns the standard deviation (`None` for a flat
/// window).
fn standardise(v: &mut [f32]) -> Option<f32> {
    let n = v.len() as f32;
    let mean = v.iter().sum::<f32>() / n;
    let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / n;
    let sd = var.sqrt();
    if sd.is_nan() || sd <= 1e-6 {
        return None;
    }
    v.iter_mut().for_each(|x| *x = (*x - mean) / sd);
    Some(sd)
}

fn ncc(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len() as f32;
    let (ma, mb) = (a.iter().sum::<f32>() / n, b.iter().sum::<f32>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0f32, 0.0f32, 0.0f32);
    for (x, y) in a.iter().zip(b) {
        let (x, y) = (x - ma, y - mb);
        sab += x * y;
        saa += x * x;
        sbb += y * y;
    }
    if saa <= 0.0 || sbb <= 0.0 {
        return 0.0;
    }
    sab / (saa * sbb).sqrt()
}

/// Inliers of the best affine model `to ≈ A from + t` (RANSAC with a fixed seed, then one
/// least-squares refit on the inliers).
fn ransac_affine(m: &[Match], thresh: f32, iters: usize) -> Vec<bool> {
    let n = m.len();
    if n < 4 {
        return vec![true; n];
    }
    let t2 = thresh * thresh;
    let inliers = |a: &[f64; 6]| -> Vec<bool> {
        m.iter()
            .map(|mm| {
                let (x, y) = (mm.from[0] as f64, mm.from[1] as f64);
                let ex = a[0] * x + a[1] * y + a[2] - mm.to[0] as f64;
                let ey = a[3] * x + a[4] * y + a[5] - mm.to[1] as f64;
                ex * ex + ey * ey <= t2 as f64
            })
            .collect()
    };
    let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s % n as u64) as usize
    };
    let mut best: Option<(usize, [f64; 6])> = None;
    for _ in 0..iters {
        let (i, j, k) = (next(), next(), next());
        if i == j || j == k || i == k {
            continue;
        }
        let Some(a) = fit_affine(m, &[i, j, k]) else {
            continue;
        };
        let c = inliers(&a).iter().filter(|x| **x).count();
        if best.is_none_or(|b| c > b.0) {
            best = Some((c, a));
        }
    }
    let Some((_, a)) = best else {
        return vec![true; n];
    };
    let inl = inliers(&a);
    let idx: Vec<usize> = (0..n).filter(|&i| inl[i]).collect();
    match fit_affine(m, &idx) {
        Some(a2) => inliers(&a2),
        None => inl,
    }
}

/// Least-squares affine fit of the matches `idx` (exact for three).
fn fit_affine(m: &[Match], idx: &[usize]) -> Option<[f64; 6]> {
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut atx = nalgebra::Vector3::<f64>::zeros();
    let mut aty = nalgebra::Vector3::<f64>::zeros();
    for &i in idx {
        let r = nalgebra::Vector3::new(m[i].from[0] as f64, m[i].from[1] as f64, 1.0);
        ata += r * r.transpose();
        atx += r * m[i].to[0] as f64;
        aty += r * m[i].to[1] as f64;
    }
    let inv = ata.try_inverse()?;
    let (px, py) = (inv * atx, inv * aty);
    let a = [px[0], px[1], px[2], py[0], py[1], py[2]];
    a.iter().all(|v| v.is_finite()).then_some(a)
}

/// Matches whose displacement agrees with the median displacement of their nearest matches.
fn local_consistency(m: &[Match], p: &FeatureParams) -> Vec<bool> {
    let n = m.len();
    let k = p.neighbours.min(n.saturating_sub(1));
    if k == 0 {
        return vec![true; n];
    }
    let pts: Vec<(usize, [f32; 2])> = m.iter().map(|x| x.from).enumerate().collect();
    let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
    for p in &pts {
        x0 = x0.min(p.1[0]);
        y0 = y0.min(p.1[1]);
        x1 = x1.max(p.1[0]);
        y1 = y1.max(p.1[1]);
    }
    // cells holding about k points each
    let cell = (((x1 - x0 + 1.0) * (y1 - y0 + 1.0) * k as f32 / n as f32).sqrt()).max(1.0);
    let grid = Grid::new(&pts, cell);
    (0..n)
        .into_par_iter()
        .map_init(
            || {
                (
                    Vec::with_capacity(n),
                    Vec::with_capacity(k),
                    Vec::with_capacity(k),
                )
            },
            |(near, du, dv): &mut (Vec<(f32, usize)>, Vec<f32>, Vec<f32>), i| {
                // rings of grid cells until the k-th nearest is known to lie inside
                let mut ring = 1;
                loop {
                    near.clear();
                    grid.visit(m[i].from, ring, |j| {
                        if j != i {
                            let (dx, dy) =
                                (m[j].from[0] - m[i].from[0], m[j].from[1] - m[i].from[1]);
                            near.push((dx * dx + dy * dy, j));
                        }
                    });
                    if near.len() >= k {
                        near.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
                        let reach = ring as f32 * grid.cell;
                        if near[k - 1].0 <= reach * reach || near.len() == n - 1 {
                            break;
                        }
                    }
                    ring += 1;
                }
                near.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
                du.clear();
                dv.clear();
                let mut rsum = 0.0;
                for &(d2, j) in &near[..k] {
                    du.push(m[j].to[0] - m[j].from[0]);
                    dv.push(m[j].to[1] - m[j].from[1]);
                    rsum += d2.sqrt();
                }
                let med = |v: &mut Vec<f32>| {
                    v.sort_by(|a, b| a.total_cmp(b));
                    if k % 2 == 1 {
                        v[k / 2]
                    } else {
                        0.5 * (v[k / 2 - 1] + v[k / 2])
                    }
                };
                let (mu, mv) = (med(du), med(dv));
                let (eu, ev) = (
                    m[i].to[0] - m[i].from[0] - mu,
                    m[i].to[1] - m[i].from[1] - mv,
                );
                eu.hypot(ev) <= p.local_threshold + p.local_relative * rsum / k as f32
            },
        )
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn descriptor_distance_is_the_sum_of_squares_or_stops_at_its_bound() {
        let a: [f32; DESC] = std::array::from_fn(|k| ((k * 37) % 11) as f32 / 11.0);
        let b: [f32; DESC] = std::array::from_fn(|k| ((k * 53) % 7) as f32 / 7.0);
        let want: f64 = a
            .iter()
            .zip(&b)
            .map(|(x, y)| ((x - y) as f64).powi(2))
            .sum();
        let d = dist2_below(&a, &b, f32::INFINITY) as f64;
        assert!((d - want).abs() < 1e-4 * want, "{d} against {want}");
        // stopped early: at least the bound, at most the whole sum
        let bound = (want / 4.0) as f32;
        let e = dist2_below(&a, &b, bound);
        assert!(e >= bound && (e as f64) <= want + 1e-4 * want, "{e}");
        assert!(
            (e as f64) < want - 1e-3,
            "the bound stops the sum early: {e} of {want}"
        );
        assert_eq!(dist2_below(&a, &a, f32::INFINITY), 0.0);
    }
}
