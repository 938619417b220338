//! Flow fields: the Middlebury .flo format, error metrics and the colour coding.

use crate::error::{Error, Result};
use crate::fsutil;
use rayon::prelude::*;
use std::io::Write;
use std::path::Path;

/// The .flo magic number, the bytes `PIEH` read as a little-endian f32.
pub const FLO_MAGIC: f32 = 202021.25;
/// Components with a magnitude above this are unknown ground truth.
pub const UNKNOWN_FLOW_THRESHOLD: f32 = 1e9;
/// Value written for unknown flow.
pub const UNKNOWN_FLOW: f32 = 1.666_666_8e9;
/// Largest width or height accepted from a .flo header.
pub const MAX_FLO_SIDE: usize = 1 << 16;

/// A dense flow field in texel units: `I1(x) ≈ I2(x + w(x))`, `w = (u, v)`, planar.
#[derive(Clone, Debug, PartialEq)]
pub struct Flow {
    pub width: usize,
    pub height: usize,
    pub u: Vec<f32>,
    pub v: Vec<f32>,
}

impl Flow {
    /// The zero flow.
    pub fn zeros(width: usize, height: usize) -> Self {
        Flow {
            width,
            height,
            u: vec![0.0; width * height],
            v: vec![0.0; width * height],
        }
    }

    /// True where both components are known (|u|, |v| ≤ 1e9 and finite).
    #[inline]
    pub fn is_known(&self, i: usize) -> bool {
        let (u, v) = (self.u[i], self.v[i]);
        u.is_finite()
            && v.is_finite()
            && u.abs() <= UNKNOWN_FLOW_THRESHOLD
            && v.abs() <= UNKNOWN_FLOW_THRESHOLD
    }

    /// Reads a Middlebury .flo file, checking magic, header and size, with the default
    /// size limit ([`crate::image::DEFAULT_MAX_PIXELS`]).
    pub fn read_flo(path: &Path) -> Result<Flow> {
        Self::read_flo_with_limit(path, crate::image::DEFAULT_MAX_PIXELS)
    }

    /// [`Flow::read_flo`] with an explicit limit on width × height. The header is checked
    /// against the limit and against the file's length before the field is allocated.
    pub fn read_flo_with_limit(path: &Path, max_pixels: u64) -> Result<Flow> {
        fsutil::ensure_regular_file(path)?;
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
        let mut r = std::io::BufReader::new(file);
        let header = read_flo_header(&mut r, max_pixels).map_err(|m| Error::format(path, m))?;
        if !header.matches_length(len) {
            return Err(Error::format(path, header.length_message(len)));
        }
        Self::read_body(&mut r, header).map_err(|m| Error::format(path, m))
    }

    /// Reads a .flo stream (see [`Flow::read_flo_with_limit`]): the header is checked
    /// against `max_pixels` first; a stream that ends early or goes on after the field is
    /// an error, and memory grows only with the bytes actually read. The error is a
    /// message for the caller to attach to its file.
    pub fn read_from<R: std::io::Read>(
        mut r: R,
        max_pixels: u64,
    ) -> std::result::Result<Flow, String> {
        let header = read_flo_header(&mut r, max_pixels)?;
        Self::read_body(&mut r, header)
    }

    /// Parses .flo bytes (with the default size limit).
    pub fn parse_flo(bytes: &[u8]) -> std::result::Result<Flow, String> {
        let header = read_flo_header(&mut &bytes[..], crate::image::DEFAULT_MAX_PIXELS)?;
        if !header.matches_length(bytes.len() as u64) {
            return Err(header.length_message(bytes.len() as u64));
        }
        Self::read_from(bytes, crate::image::DEFAULT_MAX_PIXELS)
    }

    fn read_body<R: std::io::Read>(r: &mut R, h: FloHeader) -> std::result::Result<Flow, String> {
        use std::io::Read;
        let want = 8 * h.width as u64 * h.height as u64;
        // read_to_end grows with the data: a lying header costs no memory
        let mut body = Vec::new();
        r.by_ref()
            .take(want + 1)
            .read_to_end(&mut body)
            .map_err(|e| format!("cannot read .flo data: {e}"))?;
        if body.len() as u64 != want {
            return Err(h.length_message(12 + body.len() as u64));
        }
        let n = h.width * h.height;
        let mut flow = Flow::zeros(h.width, h.height);
        for (i, px) in body.chunks_exact(8).enumerate().take(n) {
            flow.u[i] = f32::from_le_bytes([px[0], px[1], px[2], px[3]]);
            flow.v[i] = f32::from_le_bytes([px[4], px[5], px[6], px[7]]);
        }
        Ok(flow)
    }

    /// The .flo bytes of this field.
    pub fn to_flo_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(12 + 8 * self.u.len());
        out.extend_from_slice(&FLO_MAGIC.to_le_bytes());
        out.extend_from_slice(&(self.width as i32).to_le_bytes());
        out.extend_from_slice(&(self.height as i32).to_le_bytes());
        for (u, v) in self.u.iter().zip(&self.v) {
            out.extend_from_slice(&u.to_le_bytes());
            out.extend_from_slice(&v.to_le_bytes());
        }
        out
    }

    /// Writes a .flo file atomically.
    pub fn write_flo(&self, path: &Path) -> Result<()> {
        let bytes = self.to_flo_bytes();
        fsutil::write_atomic(path, |w| {
            w.write_all(&bytes).map_err(|e| Error::io(path, e))
        })
    }

    /// The field resampled to `width × height` (bilinear, pixel centres aligned) with its
    /// vectors scaled to the new size: the flow of one pyramid level carried to another.
    pub fn resized(&self, width: usize, height: usize) -> Flow {
        let (sx, sy) = (
            width as f32 / self.width as f32,
            height as f32 / self.height as f32,
        );
        // each component resized and scaled in parallel, the two at once (no copy of the
        // input, no serial pass)
        let plane = |p: &[f32], s: f32| -> Vec<f32> {
            let mut out = vec![0.0f32; width * height];
            crate::image::resize_plane(p, self.width, self.height, width, height, &mut out);
            out.par_chunks_mut(8192)
                .for_each(|c| c.iter_mut().for_each(|x| *x *= s));
            out
        };
        let (u, v) = rayon::join(|| plane(&self.u, sx), || plane(&self.v, sy));
        Flow {
            width,
            height,
            u,
            v,
        }
    }

    /// Largest flow magnitude over known pixels.
    pub fn max_magnitude(&self) -> f32 {
        (0..self.u.len())
            .filter(|&i| self.is_known(i))
            .map(|i| self.u[i].hypot(self.v[i]))
            .fold(0.0, f32::max)
    }

    /// Middlebury colour coding (hue = direction, saturation = magnitude), normalised by
    /// `max_mag` (the field's own maximum when `None`). Interleaved RGB8; unknown pixels black.
    pub fn to_color(&self, max_mag: Option<f32>) -> Vec<u8> {
        let wheel = color_wheel();
        let maxr = max_mag.unwrap_or_else(|| self.max_magnitude()).max(1e-6);
        let mut out = vec![0u8; self.u.len() * 3];
        for i in 0..self.u.len() {
            if !self.is_known(i) {
                continue;
            }
            let (fu, fv) = (self.u[i] / maxr, self.v[i] / maxr);
            let rad = (fu * fu + fv * fv).sqrt();
            let a = (-fv).atan2(-fu) / std::f32::consts::PI;
            let ncols = wheel.len();
            let fk = (a + 1.0) / 2.0 * (ncols - 1) as f32;
            let k0 = (fk.floor() as usize).min(ncols - 1);
            let k1 = (k0 + 1) % ncols;
            let f = fk - k0 as f32;
            for c in 0..3 {
                let col0 = wheel[k0][c] / 255.0;
                let col1 = wheel[k1][c] / 255.0;
                let mut col = (1.0 - f) * col0 + f * col1;
                if rad <= 1.0 {
                    col = 1.0 - rad * (1.0 - col);
                } else {
                    col *= 0.75;
                }
                out[i * 3 + c] = (255.0 * col).clamp(0.0, 255.0) as u8;
            }
        }
        out
    }

    /// Writes the colour coding as PNG.
    pub fn write_color_png(&self, path: &Path, max_mag: Option<f32>) -> Result<()> {
        crate::image::save_rgb8_png(path, self.width, self.height, &self.to_color(max_mag))
    }
}

/// A checked .flo header.
#[derive(Clone, Copy, Debug)]
struct FloHeader {
    width: usize,
    height: usize,
}

impl FloHeader {
    fn matches_length(&self, len: u64) -> bool {
        len == 12 + 8 * self.width as u64 * self.height as u64
    }
    fn length_message(&self, len: u64) -> String {
        let (w, h) = (self.width, self.height);
        format!(
            ".flo header says {w}×{h}, which needs {} bytes, but the file has {len}{}",
            12 + 8 * w as u64 * h as u64,
            if len < 12 + 8 * w as u64 * h as u64 {
                " (truncated?)"
            } else {
                ""
            }
        )
    }
}

/// Reads and checks the 12-byte .flo header: magic, positive sides up to
/// [`MAX_FLO_SIDE`], width × height within `max_pixels`.
fn read_flo_header<R: std::io::Read>(
    r: &mut R,
    max_pixels: u64,
) -> std::result::Result<FloHeader, String> {
    let mut b = [0u8; 12];
    let mut got = 0;
    while got < 12 {
        match r.read(&mut b[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(format!("cannot read .flo header: {e}")),
        }
    }
    if got < 12 {
        return Err(format!(
            "not a .flo file: {got} bytes, the header alone is 12"
        ));
    }
    let word = |o: usize| [b[o], b[o + 1], b[o + 2], b[o + 3]];
    if f32::from_le_bytes(word(0)) != FLO_MAGIC {
        return Err("not a .flo file: wrong magic number (expected PIEH)".into());
    }
    let (w, h) = (i32::from_le_bytes(word(4)), i32::from_le_bytes(word(8)));
    if w <= 0 || h <= 0 || w as usize > MAX_FLO_SIDE || h as usize > MAX_FLO_SIDE {
        return Err(format!("invalid .flo size {w}×{h}"));
    }
    let pixels = w as u64 * h as u64;
    if pixels > max_pixels {
        return Err(format!(
            ".flo header says {w}×{h} = {pixels} pixels, above the limit of {max_pixels} pixels (raise it with --max-pixels)"
        ));
    }
    Ok(FloHeader {
        width: w as usize,
        height: h as usize,
    })
}

/// The Middlebury colour wheel (Baker et al.): RY, YG, GC, CB, BM, MR segments.
fn color_wheel() -> Vec<[f32; 3]> {
    let (ry, yg, gc, cb, bm, mr) = (15, 6, 4, 11, 13, 6);
    let mut w = Vec::with_capacity(55);
    for i in 0..ry {
        w.push([255.0, (255 * i / ry) as f32, 0.0]);
    }
    for i in 0..yg {
        w.push([(255 - 255 * i / yg) as f32, 255.0, 0.0]);
    }
    for i in 0..gc {
        w.push([0.0, 255.0, (255 * i / gc) as f32]);
    }
    for i in 0..cb {
        w.push([0.0, (255 - 255 * i / cb) as f32, 255.0]);
    }
    for i in 0..bm {
        w.push([(255 * i / bm) as f32, 0.0, 255.0]);
    }
    for i in 0..mr {
        w.push([255.0, 0.0, (255 - 255 * i / mr) as f32]);
    }
    w
}

/// Endpoint and angular error of an estimate against ground truth.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct FlowError {
    /// Mean endpoint error in pixels.
    pub epe: f64,
    /// Mean angular error in degrees (angle between (u, v, 1) and (u_gt, v_gt, 1)).
    pub aae: f64,
    /// Pixels with known ground truth that were compared.
    pub pixels: usize,
}

/// EPE and AAE over the pixels where the ground truth is known.
pub fn flow_error(est: &Flow, gt: &Flow) -> Result<FlowError> {
    if est.width != gt.width || est.height != gt.height {
        return Err(Error::invalid(format!(
            "flow sizes differ: estimate {}×{}, ground truth {}×{}",
            est.width, est.height, gt.width, gt.height
        )));
    }
    let (mut se, mut sa, mut n) = (0.0f64, 0.0f64, 0usize);
    for i in 0..gt.u.len() {
        if !gt.is_known(i) {
            continue;
        }
        let (u, v) = (est.u[i] as f64, est.v[i] as f64);
        let (g, h) = (gt.u[i] as f64, gt.v[i] as f64);
        if !u.is_finite() || !v.is_finite() {
            return Err(Error::invalid(format!(
                "estimate is not finite at pixel {i}"
            )));
        }
        se += ((u - g).powi(2) + (v - h).powi(2)).sqrt();
        let c = (u * g + v * h + 1.0) / ((u * u + v * v + 1.0) * (g * g + h * h + 1.0)).sqrt();
        sa += c.clamp(-1.0, 1.0).acos().to_degrees();
        n += 1;
    }
    if n == 0 {
        return Err(Error::invalid("ground truth has no known pixel"));
    }
    Ok(FlowError {
        epe: se / n as f64,
        aae: sa / n as f64,
        pixels: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flo_round_trip() {
        let mut f = Flow::zeros(7, 3);
        for i in 0..21 {
            f.u[i] = i as f32 * 0.25 - 2.0;
            f.v[i] = -(i as f32) * 0.5;
        }
        f.u[4] = UNKNOWN_FLOW;
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f.flo");
        f.write_flo(&p).unwrap();
        let g = Flow::read_flo(&p).unwrap();
        assert_eq!(f, g);
        assert!(!g.is_known(4));
    }

    #[test]
    fn flo_size_mismatch_and_bad_magic_are_errors() {
        let mut b = Flow::zeros(4, 4).to_flo_bytes();
        b.pop();
        assert!(Flow::parse_flo(&b).unwrap_err().contains("needs"));
        let mut b = Flow::zeros(4, 4).to_flo_bytes();
        b[0] = 0;
        assert!(Flow::parse_flo(&b).unwrap_err().contains("magic"));
        assert!(Flow::parse_flo(&[1, 2, 3]).is_err());
        let mut b = Flow::zeros(1, 1).to_flo_bytes();
        b[4..8].copy_from_slice(&(-5i32).to_le_bytes());
        assert!(Flow::parse_flo(&b).is_err());
    }

    #[test]
    fn resizing_scales_vectors_with_the_grid() {
        let mut f = Flow::zeros(8, 4);
        f.u.iter_mut().for_each(|u| *u = 2.0);
        f.v.iter_mut().for_each(|v| *v = -1.0);
        let g = f.resized(4, 8);
        assert_eq!((g.width, g.height), (4, 8));
        assert!(g.u.iter().all(|u| (*u - 1.0).abs() < 1e-6));
        assert!(g.v.iter().all(|v| (*v + 2.0).abs() < 1e-6));
    }

    #[test]
    fn errors_have_known_values() {
        let gt = Flow {
            width: 2,
            height: 1,
            u: vec![1.0, UNKNOWN_FLOW],
            v: vec![0.0, 0.0],
        };
        let est = Flow {
            width: 2,
            height: 1,
            u: vec![1.0, 5.0],
            v: vec![1.0, 5.0],
        };
        let e = flow_error(&est, &gt).unwrap();
        assert_eq!(e.pixels, 1);
        assert!((e.epe - 1.0).abs() < 1e-9);
        // angle between (1,1,1) and (1,0,1): acos(2/sqrt(6)) = 35.26°
        assert!((e.aae - 35.264).abs() < 1e-2);
    }

    #[test]
    fn color_coding_of_rightward_flow_is_red_ish() {
        let f = Flow {
            width: 1,
            height: 1,
            u: vec![1.0],
            v: vec![0.0],
        };
        let c = f.to_color(Some(1.0));
        assert!(c[0] > 200 && c[2] < 60, "{c:?}");
    }
}
