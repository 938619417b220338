//! Writing a registered scan's pictures for report.html: the scan's map, the warped map,
//! the difference before and after, the flow, a strip of them for people, and the folds
//! over the reference layout.

use super::{PreparedReference, PreparedScan};
use crate::error::Result;
use crate::flow::field::Flow;
use crate::image::Image;
use std::path::Path;

fn scaled(img: &Image, max_side: usize) -> Image {
    let s = max_side as f32 / img.width.max(img.height) as f32;
    if s >= 1.0 {
        return img.clone();
    }
    let (w, h) = (
        ((img.width as f32 * s).round() as usize).max(1),
        ((img.height as f32 * s).round() as usize).max(1),
    );
    super::uv_map(img, w, h)
}

/// Images side by side (top-aligned, 4-pixel white gaps), three channels.
fn strip(parts: &[Image]) -> Image {
    let gap = 4;
    let h = parts.iter().map(|p| p.height).max().unwrap_or(1);
    let w = parts.iter().map(|p| p.width).sum::<usize>() + gap * parts.len().saturating_sub(1);
    let mut out = Image::from_planes(w, h, 3, vec![1.0; w * h * 3]);
    let mut x0 = 0;
    for p in parts {
        for c in 0..3 {
            let pc = c.min(p.channels - 1);
            for y in 0..p.height {
                for x in 0..p.width {
                    out.data[(c * h + y) * w + x0 + x] = p.get(pc, x, y);
                }
            }
        }
        x0 += p.width + gap;
    }
    out
}

pub(crate) fn save_picture(img: &Image, path: &Path, max_side: usize) -> Result<()> {
    crate::image::save_png(&scaled(img, max_side), path)
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn write_pictures(
    reference: &PreparedReference,
    target: &PreparedScan,
    flow: &Flow,
    before: &Image,
    after: &Image,
    folds: &[u32],
    dir: &Path,
    name: &str,
    max_side: usize,
) -> Result<()> {
    save_picture(&target.map, &dir.join(format!("{name}_scan.png")), max_side)?;
    save_picture(after, &dir.join(format!("{name}_warped.png")), max_side)?;
    let diff = |img: &Image| {
        let a = reference.map.to_grey();
        let b = img.to_grey();
        let d: Vec<f32> = a
            .data
            .iter()
            .zip(&b.data)
            .zip(&reference.mask)
            .map(|((x, y), m)| {
                if *m > 0.5 {
                    (0.5 + 4.0 * (y - x)).clamp(0.0, 1.0)
                } else {
                    0.0
                }
            })
            .collect();
        Image::from_planes(a.width, a.height, 1, d)
    };
    save_picture(
        &diff(before),
        &dir.join(format!("{name}_diff_before.png")),
        max_side,
    )?;
    save_picture(
        &diff(after),
        &dir.join(format!("{name}_diff_after.png")),
        max_side,
    )?;
    let fs = max_side.min(flow.width.max(flow.height));
    let small = {
        let s = fs as f32 / flow.width.max(flow.height) as f32;
        flow.resized(
            ((flow.width as f32 * s) as usize).max(1),
            ((flow.height as f32 * s) as usize).max(1),
        )
    };
    small.write_color_png(&dir.join(format!("{name}_flow.png")), None)?;
    // one strip for people: reference, scan, warped scan, difference before, after, flow
    let side = 256;
    let colour = |img: &Image| {
        let g = scaled(img, side);
        if g.channels == 3 {
            g
        } else {
            Image::from_planes(
                g.width,
                g.height,
                3,
                [g.data.clone(), g.data.clone(), g.data].concat(),
            )
        }
    };
    let flow_img = {
        let rgb = small.to_color(None);
        let n = small.width * small.height;
        let mut data = vec![0.0f32; 3 * n];
        for i in 0..n {
            for c in 0..3 {
                data[c * n + i] = rgb[3 * i + c] as f32 / 255.0;
            }
        }
        Image::from_planes(small.width, small.height, 3, data)
    };
    let parts = [
        colour(&reference.map),
        colour(&target.map),
        colour(after),
        colour(&diff(before)),
        colour(&diff(after)),
        colour(&flow_img),
    ];
    crate::image::save_png(&strip(&parts), &dir.join(format!("{name}_strip.png")))?;
    // folds drawn in red over the reference layout
    let r = &reference.scan;
    let mut report = crate::uv::analyse_flips(
        r.uvs(),
        r.uv_tris(),
        &crate::uv::FlipParams {
            resolution: 256,
            ..Default::default()
        },
    )?;
    report.flipped_faces = folds.to_vec();
    report.flipped = folds.len();
    report.overlapping_texels = 0;
    let pic = crate::uv::draw_uv_layout(
        r.uvs(),
        r.uv_tris(),
        &report,
        Some(&scaled(&reference.map, max_side)),
        max_side,
    )?;
    crate::image::save_png(&pic, &dir.join(format!("{name}_folds.png")))
}
