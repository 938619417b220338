//! The automatic sparse matches between the reference UV map and one scan's, drawn on the
//! reference map (green: match displacement, red: folded reference triangles of the
//! registration): `cargo run --release --example match_preview -- [SCAN] [OUT.png]`.

use std::path::Path;
use uvtrack::flow::{match_features, Method};
use uvtrack::register::{load_textured, PreparedReference, PreparedScan, RegisterConfig};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir_s = std::env::var("UVT_SAMPLE_DIR").unwrap_or_else(|_| "meshes/sample".into());
    let dir = Path::new(&dir_s);
    let scan_path = args
        .first()
        .map(std::path::PathBuf::from)
        .unwrap_or(dir.join("scan_01.obj"));
    let out = args
        .get(1)
        .map(std::path::PathBuf::from)
        .unwrap_or(std::env::temp_dir().join("uvtrack_matches.png"));
    let mut cfg = RegisterConfig::new(Method::Laplacian);
    if let Ok(v) = std::env::var("UVT_REFINE") {
        cfg.features.refine_radius = v.parse()?;
    }
    if let Ok(v) = std::env::var("UVT_NCC") {
        cfg.features.min_ncc = v.parse()?;
    }
    if let Ok(v) = std::env::var("UVT_LOCAL") {
        cfg.features.local_threshold = v.parse()?;
    }
    if let Ok(v) = std::env::var("UVT_LOCALREL") {
        cfg.features.local_relative = v.parse()?;
    }
    if let Ok(v) = std::env::var("UVT_RANSAC") {
        cfg.features.ransac_threshold = v.parse()?;
    }
    if let Ok(v) = std::env::var("UVT_FCELL") {
        cfg.features.cell = v.parse()?;
    }
    if let Ok(v) = std::env::var("UVT_RATIO") {
        cfg.features.ratio = v.parse()?;
    }
    let reference = PreparedReference::new(&dir.join("neutral.obj"), &cfg)?;
    let target = PreparedScan::new(
        load_textured(&scan_path, u64::MAX)?,
        reference.width,
        reference.height,
    )?;
    let t = std::time::Instant::now();
    let m = match_features(
        &reference.map,
        Some(&reference.mask),
        &target.map,
        Some(&target.mask),
        &cfg.features,
    )?;
    println!("{} matches in {:.3} s", m.len(), t.elapsed().as_secs_f64());
    // agreement with the flow without matches (accurate away from the folds)
    let plain =
        reference
            .flow
            .flow_to_masked(&target.map, Some(&target.mask), None, &mut |_, _| {})?;
    let (w, h) = (reference.width, reference.height);
    let dev: Vec<f32> = m
        .iter()
        .map(|mm| {
            let u = uvtrack::image::sample_bilinear(&plain.u, w, h, mm.from[0], mm.from[1]);
            let v = uvtrack::image::sample_bilinear(&plain.v, w, h, mm.from[0], mm.from[1]);
            (mm.to[0] - mm.from[0] - u).hypot(mm.to[1] - mm.from[1] - v)
        })
        .collect();
    let frac = |t: f32| dev.iter().filter(|d| **d < t).count() as f32 / dev.len().max(1) as f32;
    println!(
        "agreement with the plain flow: {:.1} % < 1 px, {:.1} % < 2 px, {:.1} % < 5 px",
        100.0 * frac(1.0),
        100.0 * frac(2.0),
        100.0 * frac(5.0)
    );
    let (flow, used) = reference.flow_to_with(&target, None, &[])?;
    let reg = reference.resample(&target, &flow)?;
    println!("{} matches used, {} folds", used.matches, reg.folds.len());
    let grey = reference.map.to_grey();
    let mut rgb: Vec<u8> = grey
        .data
        .iter()
        .flat_map(|&g| {
            let v = (g.clamp(0.0, 1.0) * 200.0) as u8;
            [v, v, v]
        })
        .collect();
    let mut put = |x: f32, y: f32, c: [u8; 3]| {
        if x >= 0.0 && y >= 0.0 && (x as usize) < w && (y as usize) < h {
            let i = 3 * (y as usize * w + x as usize);
            rgb[i..i + 3].copy_from_slice(&c);
        }
    };
    for mm in &m {
        let (dx, dy) = (mm.to[0] - mm.from[0], mm.to[1] - mm.from[1]);
        let n = (dx.hypot(dy).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f32 / n as f32;
            put(mm.from[0] + t * dx, mm.from[1] + t * dy, [0, 255, 0]);
        }
        put(mm.from[0], mm.from[1], [255, 255, 0]);
    }
    let uvs = reference.scan.uvs();
    for &f in &reg.folds {
        let t = reference.scan.uv_tris()[f as usize];
        let c = [0, 1].map(|k| t.iter().map(|&i| uvs[i as usize][k] as f64).sum::<f64>() / 3.0);
        let p = uvtrack::uv::texel_from_uv(c, [0.0, 0.0], w, h).map(|v| v as f32);
        let near = m
            .iter()
            .map(|mm| (mm.from[0] - p[0]).hypot(mm.from[1] - p[1]))
            .fold(f32::INFINITY, f32::min);
        let i = p[1].round() as usize * w + p[0].round() as usize;
        println!(
            "fold {f} at texel ({:.0}, {:.0}): flow ({:.1}, {:.1}), nearest match {near:.0} px",
            p[0], p[1], flow.u[i], flow.v[i]
        );
        for dy in -3..=3 {
            for dx in -3..=3 {
                put(p[0] + dx as f32, p[1] + dy as f32, [255, 0, 0]);
            }
        }
    }
    uvtrack::image::save_rgb8_png(&out, w, h, &rgb)?;
    println!("wrote {}", out.display());
    Ok(())
}
