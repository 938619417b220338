//! The registration space (release mode: each test registers 1024² maps): the reference
//! registered to itself returns itself on a cylindrical, a packed-atlas and a UDIM layout.
//! (Scans that do not match the reference are in tests/bad_input.rs.)

use std::path::{Path, PathBuf};
use uvtrack::mesh::{load_scan, LoadOptions};
mod common;
use common::{meshes, positions, register_report as register};

/// Vertex distances between two position lists: (mean, 99.5th percentile, max).
fn distances(a: &[[f32; 3]], b: &[[f32; 3]]) -> (f64, f64, f64) {
    assert_eq!(a.len(), b.len());
    let mut d: Vec<f64> = a
        .iter()
        .zip(b)
        .map(|(p, q)| {
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt() as f64
        })
        .collect();
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    d.sort_by(f64::total_cmp);
    let p = d[((d.len() as f64 * 0.995) as usize).min(d.len() - 1)];
    (mean, p, *d.last().unwrap())
}

fn identity(set: &str) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let reference = meshes(set, "neutral.obj");
    let (code, report) = register(&reference, std::slice::from_ref(&reference), &out);
    assert_eq!(code, Some(0), "{report}");
    let s = &report["scans"][0];
    assert_eq!(s["status"], "ok", "{s}");
    assert_eq!(s["uv_space"], "registration", "{s}");
    let (mean, p995, max) = distances(&positions(&out.join("neutral.obj")), &positions(&reference));
    eprintln!("{set}: identity mean {mean:.6} mm, 99.5 % {p995:.6} mm, max {max:.4} mm");
    // measured: mean 0.000012 mm, max 0.006 mm (it was 2.5 mm, by an ear's silhouette,
    // before the flow's outliers stood and took the correction carried from around them)
    assert!(mean < 0.001, "identity mean {mean} mm");
    assert!(p995 < 0.01, "identity 99.5th percentile {p995} mm");
    assert!(max < 0.01, "identity max {max} mm");
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "registers 1024² maps: cargo test --release"
)]
fn the_reference_registered_to_itself_is_itself_on_a_cylindrical_layout() {
    identity("sample");
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "registers 1024² maps: cargo test --release"
)]
fn the_reference_registered_to_itself_is_itself_on_a_packed_atlas() {
    identity("atlas");
}

/// The atlas sample's reference as a two-tile UDIM set: its charts that lie wholly in the
/// right half of the map moved to tile 1002 (both tiles carry the same picture, so each
/// chart keeps its colours), written as OBJ + `neutral.<UDIM>.jpg`.
fn udim_reference(dir: &Path) -> PathBuf {
    let src = std::fs::read_to_string(meshes("atlas", "neutral.obj")).unwrap();
    let mut uvs: Vec<[f32; 2]> = Vec::new();
    let mut uv_tris: Vec<[u32; 3]> = Vec::new();
    for l in src.lines() {
        let mut w = l.split_whitespace();
        match w.next() {
            Some("vt") => {
                let u: f32 = w.next().unwrap().parse().unwrap();
                let v: f32 = w.next().unwrap().parse().unwrap();
                uvs.push([u, v]);
            }
            Some("f") => {
                let c: Vec<u32> = w
                    .map(|c| c.split('/').nth(1).unwrap().parse::<u32>().unwrap() - 1)
                    .collect();
                assert_eq!(c.len(), 3, "the sample is triangles");
                uv_tris.push([c[0], c[1], c[2]]);
            }
            _ => {}
        }
    }
    let islands = uvtrack::uv::uv_islands(&uvs, &uv_tris).unwrap();
    let mut right = vec![true; islands.count];
    for (t, &i) in uv_tris.iter().zip(&islands.tri_island) {
        if t.iter().any(|&k| uvs[k as usize][0] < 0.5) {
            right[i as usize] = false;
        }
    }
    let mut shift = vec![false; uvs.len()];
    for (t, &i) in uv_tris.iter().zip(&islands.tri_island) {
        if right[i as usize] {
            for &k in t {
                shift[k as usize] = true;
            }
        }
    }
    assert!(
        right.iter().filter(|r| **r).count() > 10,
        "charts in tile 1002"
    );
    let mut out = String::new();
    let mut k = 0;
    for l in src.lines() {
        if l.starts_with("mtllib") {
            out.push_str("mtllib udim.mtl\n");
        } else if l.starts_with("vt ") {
            let [u, v] = uvs[k];
            let u = if shift[k] { u + 1.0 } else { u };
            out.push_str(&format!("vt {u} {v}\n"));
            k += 1;
        } else {
            out.push_str(l);
            out.push('\n');
        }
    }
    let obj = dir.join("udim.obj");
    std::fs::write(&obj, out).unwrap();
    std::fs::write(
        dir.join("udim.mtl"),
        "newmtl skin\nmap_Kd udim.<UDIM>.jpg\n",
    )
    .unwrap();
    for tile in ["1001", "1002"] {
        std::fs::copy(
            meshes("atlas", "neutral.jpg"),
            dir.join(format!("udim.{tile}.jpg")),
        )
        .unwrap();
    }
    obj
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "registers 1024² maps: cargo test --release"
)]
fn the_reference_registered_to_itself_is_itself_on_udim_tiles() {
    let dir = tempfile::tempdir().unwrap();
    let reference = udim_reference(dir.path());
    let loaded = load_scan(&reference, &LoadOptions::default()).unwrap();
    assert_eq!(
        loaded.tile_grid().map(|g| g.tiles.len()),
        Some(2),
        "two tiles"
    );
    let out = dir.path().join("out");
    let (code, report) = register(&reference, std::slice::from_ref(&reference), &out);
    assert_eq!(code, Some(0), "{report}");
    let s = &report["scans"][0];
    assert_eq!(s["status"], "ok", "{s}");
    let (mean, p995, max) = distances(&positions(&out.join("udim.obj")), &positions(&reference));
    eprintln!("udim: identity mean {mean:.6} mm, 99.5 % {p995:.6} mm, max {max:.4} mm");
    // measured: mean 0.000007 mm, max 0.0057 mm: within 0.01 mm at every vertex
    assert!(mean < 0.001, "identity mean {mean} mm");
    assert!(p995 < 0.01, "identity 99.5th percentile {p995} mm");
    assert!(max < 0.01, "identity max {max} mm");
    // the output is a tile set again
    assert!(out.join("udim.1001.png").exists() && out.join("udim.1002.png").exists());
}
