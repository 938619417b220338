//! Derived copies of a sample folder with known truth, for the pre-alignment and lighting
//! measurements: `cargo run --release --example derive_sample -- SRC OUT move|light`.
//!
//! - `move`: every scan's UV layout is moved by an affine map in texel space (rotation by
//!   4° about the map centre, shift (+45, −35) texels at 1024², scale 0.96 so the charts
//!   stay in the map; `move:DX:DY:DEG:SCALE` sets them): its texture coordinates are transformed and its texture resampled
//!   by the same map, so texture and layout still agree. The 3D surfaces are the same, so
//!   `truth.json` is unchanged (a strong head motion, as a cylindrical unwrap sees it).
//! - `light`: every scan's texture is multiplied by a smooth gain, 0.6 → 1.3 from left
//!   to right across the face region of the map, times a soft shading blob (−40 % at its
//!   centre); layouts unchanged.
//!
//! The reference and `truth.json` are copied as they are; scans are written as OBJ.

use std::path::{Path, PathBuf};
use uvtrack::image::{sample_bicubic, Image};
use uvtrack::mesh::{load_scan, write_obj, LoadOptions};
use uvtrack::uv::{texel_from_uv, uv_from_texel};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(
        a.len() == 3,
        "usage: derive_sample SRC OUT move[:DX:DY:DEG:SCALE]|light"
    );
    let (src, out, what) = (PathBuf::from(&a[0]), PathBuf::from(&a[1]), a[2].as_str());
    anyhow::ensure!(
        what.starts_with("move") || what == "light",
        "move or light, not {what}"
    );
    std::fs::create_dir_all(&out)?;
    for f in ["neutral.obj", "neutral.mtl", "neutral.jpg", "truth.json"] {
        std::fs::copy(src.join(f), out.join(f))?;
    }
    let truth: serde_json::Value = serde_json::from_slice(&std::fs::read(src.join("truth.json"))?)?;
    let names: Vec<String> = truth["scans"]
        .as_object()
        .ok_or_else(|| anyhow::anyhow!("truth.json has no scans"))?
        .keys()
        .cloned()
        .collect();
    for name in names {
        let p = [format!("{name}.obj"), format!("{name}.glb")]
            .iter()
            .map(|f| src.join(f))
            .find(|p| p.exists())
            .ok_or_else(|| anyhow::anyhow!("{name}: no OBJ or GLB"))?;
        derive(&p, &out.join(format!("{name}.obj")), what)?;
        eprintln!("{name}: {what}");
    }
    Ok(())
}

fn derive(src: &Path, dst: &Path, what: &str) -> anyhow::Result<()> {
    let opts = LoadOptions {
        require_texture: true,
        ..LoadOptions::default()
    };
    let scan = load_scan(src, &opts)?;
    let tex = scan.texture().unwrap().clone();
    let (w, h) = (tex.width, tex.height);
    let mut parts = scan.into_parts();
    let mut out = Image::new(w, h, tex.channels);
    if let Some(spec) = what.strip_prefix("move") {
        // texel map A: t' = c + s·R(t − c) + d
        let v: Vec<f64> = match spec.strip_prefix(':') {
            Some(list) => list
                .split(':')
                .map(|x| x.parse::<f64>())
                .collect::<Result<_, _>>()?,
            None => vec![45.0, -35.0, 4.0, 0.96],
        };
        anyhow::ensure!(v.len() == 4, "move:DX:DY:DEG:SCALE, got {spec}");
        let k = w as f64 / 1024.0;
        let (th, s) = (v[2].to_radians(), v[3]);
        let (d, c) = (
            [v[0] * k, v[1] * k],
            [(w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0],
        );
        let fwd = |t: [f64; 2]| {
            let (x, y) = (t[0] - c[0], t[1] - c[1]);
            [
                c[0] + s * (th.cos() * x - th.sin() * y) + d[0],
                c[1] + s * (th.sin() * x + th.cos() * y) + d[1],
            ]
        };
        let back = |t: [f64; 2]| {
            let (x, y) = ((t[0] - c[0] - d[0]) / s, (t[1] - c[1] - d[1]) / s);
            [
                c[0] + th.cos() * x + th.sin() * y,
                c[1] - th.sin() * x + th.cos() * y,
            ]
        };
        for uv in parts.uvs.iter_mut() {
            let t = fwd(texel_from_uv(
                [uv[0] as f64, uv[1] as f64],
                [0.0, 0.0],
                w,
                h,
            ));
            let q = uv_from_texel(t, [0.0, 0.0], w, h);
            *uv = [q[0] as f32, q[1] as f32];
        }
        for c in 0..tex.channels {
            let p = tex.plane(c);
            for y in 0..h {
                for x in 0..w {
                    let t = back([x as f64, y as f64]);
                    out.data[(c * h + y) * w + x] =
                        sample_bicubic(p, w, h, t[0] as f32, t[1] as f32).clamp(0.0, 1.0);
                }
            }
        }
    } else {
        for c in 0..tex.channels {
            for y in 0..h {
                for x in 0..w {
                    let (u, v) = ((x as f64 + 0.5) / w as f64, (y as f64 + 0.5) / h as f64);
                    let ramp = 0.6 + 0.7 * ((u - 0.3) / 0.4).clamp(0.0, 1.0);
                    let (du, dv) = (u - 0.58, v - 0.45);
                    let blob = 1.0 - 0.4 * (-(du * du + dv * dv) / (2.0 * 0.08f64.powi(2))).exp();
                    let i = (c * h + y) * w + x;
                    out.data[i] = (tex.data[i] as f64 * ramp * blob).clamp(0.0, 1.0) as f32;
                }
            }
        }
    }
    parts.texture = Some(out);
    parts.texture_path = None;
    let s = uvtrack::mesh::Scan::new(parts)?;
    write_obj(&s, dst)?;
    Ok(())
}
