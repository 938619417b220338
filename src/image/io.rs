//! Reading and writing images (PNG, JPEG; 8 or 16 bit; grey, grey+alpha, RGB, RGBA).

use super::Image;
use crate::error::{Error, Result};
use crate::fsutil;
use std::path::Path;

/// Images above this many pixels are refused unless the caller raises the limit
/// (256 megapixels, e.g. 16384²).
pub const DEFAULT_MAX_PIXELS: u64 = 256 * 1024 * 1024;

/// Loads an image as planar f32 in [0, 1]. Alpha is dropped; grey stays one channel,
/// colour becomes three.
pub fn load(path: &Path) -> Result<Image> {
    load_with_limit(path, DEFAULT_MAX_PIXELS)
}

/// [`load`] with an explicit pixel limit.
pub fn load_with_limit(path: &Path, max_pixels: u64) -> Result<Image> {
    let bytes = fsutil::read(path)?;
    decode(&bytes, max_pixels).map_err(|msg| Error::format(path, msg))
}

/// Decodes an encoded PNG or JPEG held in memory, with the same rules as [`load`]: the
/// header's size is checked against `max_pixels` before any pixel is allocated, and the
/// decoder's own allocations are capped. The error is a message for the caller to
/// attach to its file.
pub fn decode(bytes: &[u8], max_pixels: u64) -> std::result::Result<Image, String> {
    if bytes.is_empty() {
        return Err("empty file, not an image".into());
    }
    let reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| format!("cannot read image: {e}"))?;
    if reader.format().is_none() {
        return Err("not a PNG or JPEG image (unrecognised signature)".into());
    }
    let (w, h) = reader
        .into_dimensions()
        .map_err(|e| format!("cannot read image header: {e}"))?;
    if w == 0 || h == 0 {
        return Err(format!("zero-sized image ({w}×{h})"));
    }
    if (w as u64) * (h as u64) > max_pixels {
        return Err(format!(
            "image is {w}×{h} = {} pixels, above the limit of {max_pixels} pixels (raise it with --max-pixels)",
            w as u64 * h as u64
        ));
    }
    let mut reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| format!("cannot read image: {e}"))?;
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(max_pixels.saturating_mul(16));
    limits.max_image_width = Some(u32::MAX);
    limits.max_image_height = Some(u32::MAX);
    reader.limits(limits);
    let img = reader
        .decode()
        .map_err(|e| format!("cannot decode image: {e}"))?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    let n = w * h;
    let grey = !img.color().has_color();
    let sixteen = img.color().bytes_per_pixel() / img.color().channel_count() > 1;
    let channels = if grey { 1 } else { 3 };
    let mut data = vec![0.0f32; n * channels];
    if sixteen {
        let k = 1.0 / 65535.0;
        if grey {
            let buf = img.to_luma16();
            for (d, p) in data.iter_mut().zip(buf.as_raw()) {
                *d = *p as f32 * k;
            }
        } else {
            let buf = img.to_rgb16();
            for (i, px) in buf.as_raw().chunks_exact(3).enumerate() {
                for c in 0..3 {
                    data[c * n + i] = px[c] as f32 * k;
                }
            }
        }
    } else {
        let k = 1.0 / 255.0;
        if grey {
            let buf = img.to_luma8();
            for (d, p) in data.iter_mut().zip(buf.as_raw()) {
                *d = *p as f32 * k;
            }
        } else {
            let buf = img.to_rgb8();
            for (i, px) in buf.as_raw().chunks_exact(3).enumerate() {
                for c in 0..3 {
                    data[c * n + i] = px[c] as f32 * k;
                }
            }
        }
    }
    Ok(Image::from_planes(w, h, channels, data))
}

fn to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
}

/// Saves an image as an 8-bit PNG (grey for one channel, RGB for three), atomically.
pub fn save_png(img: &Image, path: &Path) -> Result<()> {
    let n = img.len();
    match img.channels {
        1 => {
            let raw: Vec<u8> = img.plane(0).iter().map(|&v| to_u8(v)).collect();
            write_png(
                path,
                img.width,
                img.height,
                image::ExtendedColorType::L8,
                &raw,
            )
        }
        3 => {
            let mut raw = vec![0u8; n * 3];
            for c in 0..3 {
                for (i, &v) in img.plane(c).iter().enumerate() {
                    raw[i * 3 + c] = to_u8(v);
                }
            }
            save_rgb8_png(path, img.width, img.height, &raw)
        }
        c => Err(Error::invalid(format!(
            "{}: cannot save a {c}-channel image as PNG",
            path.display()
        ))),
    }
}

/// Saves interleaved 8-bit RGB as PNG, atomically.
pub fn save_rgb8_png(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<()> {
    write_png(path, width, height, image::ExtendedColorType::Rgb8, rgb)
}

fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    color: image::ExtendedColorType,
    raw: &[u8],
) -> Result<()> {
    use image::ImageEncoder;
    fsutil::write_atomic(path, |w| {
        image::codecs::png::PngEncoder::new(w)
            .write_image(raw, width as u32, height as u32, color)
            .map_err(|e| Error::format(path, format!("cannot encode PNG: {e}")))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip_rgb_and_grey() {
        let dir = tempfile::tempdir().unwrap();
        let mut img = Image::new(5, 3, 3);
        for (i, v) in img.data.iter_mut().enumerate() {
            *v = (i % 256) as f32 / 255.0;
        }
        let p = dir.path().join("a.png");
        save_png(&img, &p).unwrap();
        let back = load(&p).unwrap();
        assert_eq!((back.width, back.height, back.channels), (5, 3, 3));
        for (a, b) in img.data.iter().zip(&back.data) {
            assert!((a - b).abs() < 1e-6);
        }
        let g = img.to_grey();
        save_png(&g, &p).unwrap();
        let back = load(&p).unwrap();
        assert_eq!(back.channels, 1);
    }

    #[test]
    fn garbage_and_truncated_files_are_clean_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.png");
        std::fs::write(&p, b"not an image at all").unwrap();
        let e = load(&p).unwrap_err().to_string();
        assert!(e.contains("x.png"), "{e}");
        let img = Image::new(64, 64, 3);
        save_png(&img, &p).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
        let e = load(&p).unwrap_err().to_string();
        assert!(e.contains("x.png"), "{e}");
        std::fs::write(&p, b"").unwrap();
        assert!(load(&p).is_err());
        assert!(load(Path::new("/no/such/file.png")).is_err());
    }

    #[test]
    fn pixel_limit_is_enforced() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("big.png");
        save_png(&Image::new(100, 100, 1), &p).unwrap();
        let e = load_with_limit(&p, 1000).unwrap_err().to_string();
        assert!(e.contains("limit"), "{e}");
    }
}
