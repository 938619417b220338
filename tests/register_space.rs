//! The registration space (release mode: each test registers 1024² maps): the reference
//! registered to itself returns itself on a cylindrical and on a packed-atlas layout, and
//! scans that do not match the reference are refused with their reason (another object, a
//! scan with almost no overlap), while a blank texture is registered by geometry and
//! flagged.

use std::path::{Path, PathBuf};
use uvtrack::image::Image;
use uvtrack::mesh::{load_scan, write_obj, LoadOptions, Scan, ScanParts};
mod common;
use common::bin;

fn meshes(set: &str, name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("meshes")
        .join(set)
        .join(name)
}

fn positions(p: &Path) -> Vec<[f32; 3]> {
    load_scan(p, &LoadOptions::geometry_only())
        .unwrap()
        .positions()
        .to_vec()
}

/// Registers `scans` to `reference` into `out`; returns the exit code and report.json.
fn register(reference: &Path, scans: &[PathBuf], out: &Path) -> (Option<i32>, serde_json::Value) {
    let o = bin()
        .args(["register", "--quiet", "--reference"])
        .arg(reference)
        .args(scans)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("panicked"), "{err}");
    let report = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap())
        .unwrap_or_else(|e| panic!("report.json: {e}; stderr: {err}"));
    (o.status.code(), report)
}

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

/// A structured texture (so that a flow has something to follow).
fn textured(w: usize, h: usize) -> Image {
    let mut img = Image::new(w, h, 3);
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                let v = 0.5
                    + 0.25 * ((x as f32 * 0.11 + c as f32).sin() * (y as f32 * 0.07).cos())
                    + 0.2 * (((x / 16 + y / 16) % 2) as f32 - 0.5);
                img.data[c * w * h + y * w + x] = v;
            }
        }
    }
    img
}

/// A closed box of `n × n` quads a side, `size` mm across, centred at `centre`, with one
/// UV chart per side packed in a 3 × 2 grid, textured.
fn textured_box(size: f32, centre: [f32; 3], n: usize) -> Scan {
    let mut positions = Vec::new();
    let mut uvs = Vec::new();
    let mut tris = Vec::new();
    let mut uv_tris = Vec::new();
    let half = size / 2.0;
    for side in 0..6 {
        let (axis, sign) = (side / 2, if side % 2 == 0 { 1.0 } else { -1.0 });
        let (u_ax, v_ax) = ((axis + 1) % 3, (axis + 2) % 3);
        let base = positions.len() as u32;
        let (cu, cv) = ((side % 3) as f32 / 3.0, (side / 3) as f32 / 2.0);
        for j in 0..=n {
            for i in 0..=n {
                let (a, b) = (i as f32 / n as f32, j as f32 / n as f32);
                let mut p = [0.0f32; 3];
                p[axis] = sign * half;
                p[u_ax] = (a - 0.5) * size;
                p[v_ax] = (b - 0.5) * size;
                positions.push([p[0] + centre[0], p[1] + centre[1], p[2] + centre[2]]);
                uvs.push([cu + 0.02 + a * 0.29, cv + 0.02 + b * 0.46]);
            }
        }
        for j in 0..n as u32 {
            for i in 0..n as u32 {
                let k = base + j * (n as u32 + 1) + i;
                let (a, b, c, d) = (k, k + 1, k + n as u32 + 1, k + n as u32 + 2);
                let (t1, t2) = if sign > 0.0 {
                    ([a, b, d], [a, d, c])
                } else {
                    ([a, d, b], [a, c, d])
                };
                tris.push(t1);
                tris.push(t2);
                uv_tris.push(t1);
                uv_tris.push(t2);
            }
        }
    }
    Scan::new(ScanParts {
        positions,
        tris,
        uvs,
        uv_tris,
        texture: Some(textured(512, 512)),
        ..Default::default()
    })
    .unwrap()
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "registers 1024² maps: cargo test --release"
)]
fn a_scan_of_another_object_or_without_overlap_fails_and_a_blank_one_is_geometry() {
    let dir = tempfile::tempdir().unwrap();
    let reference = meshes("sample", "neutral.obj");
    let head = load_scan(&reference, &LoadOptions::default()).unwrap();
    let p = head.positions();
    let lo = [0, 1, 2].map(|i| p.iter().map(|q| q[i]).fold(f32::INFINITY, f32::min));
    let hi = [0, 1, 2].map(|i| p.iter().map(|q| q[i]).fold(f32::NEG_INFINITY, f32::max));
    let centre = [0, 1, 2].map(|i| 0.5 * (lo[i] + hi[i]));
    // another object: a textured box the size of the head
    let boxed = dir.path().join("box.obj");
    write_obj(&textured_box(hi[0] - lo[0], centre, 12), &boxed).unwrap();
    // almost no overlap: the top tenth of the scan (a skull cap)
    let scan = load_scan(&meshes("sample", "scan_01.obj"), &LoadOptions::default()).unwrap();
    let top = hi[1] - 0.1 * (hi[1] - lo[1]);
    let keep: Vec<usize> = (0..scan.tris().len())
        .filter(|&f| {
            scan.tris()[f]
                .iter()
                .all(|&v| scan.positions()[v as usize][1] > top)
        })
        .collect();
    assert!(keep.len() > 50, "{} triangles in the cap", keep.len());
    let cap = Scan::new(ScanParts {
        positions: scan.positions().to_vec(),
        tris: keep.iter().map(|&f| scan.tris()[f]).collect(),
        uvs: scan.uvs().to_vec(),
        uv_tris: keep.iter().map(|&f| scan.uv_tris()[f]).collect(),
        texture: scan.texture().cloned(),
        ..Default::default()
    })
    .unwrap();
    let capped = dir.path().join("cap.obj");
    write_obj(&cap, &capped).unwrap();
    // a blank texture: scan_01 all one grey
    let mut blank = scan.clone();
    let t = scan.texture().unwrap();
    let mut grey = Image::new(t.width, t.height, 3);
    grey.data.iter_mut().for_each(|v| *v = 0.6);
    blank.set_texture(Some(grey), None);
    let blanked = dir.path().join("blank.obj");
    write_obj(&blank, &blanked).unwrap();

    let out = dir.path().join("out");
    let (code, report) = register(
        &reference,
        &[boxed.clone(), capped.clone(), blanked.clone()],
        &out,
    );
    assert_eq!(code, Some(1), "{report}");
    let scans = report["scans"].as_array().unwrap();
    let by = |n: &str| {
        scans
            .iter()
            .find(|s| s["name"] == n)
            .unwrap_or_else(|| panic!("{n} not in {report}"))
            .clone()
    };
    for n in ["box", "cap"] {
        let s = by(n);
        assert_eq!(s["status"], "failed", "{s}");
        let why = s["error"].as_str().unwrap();
        assert!(why.contains("does not match the reference"), "{n}: {why}");
        assert!(!out.join(format!("{n}.obj")).exists(), "{n} written");
    }
    let s = by("blank");
    assert_eq!(s["status"], "ok", "{s}");
    assert_eq!(s["uv_space"], "geometry", "{s}");
    let flags = s["flags"].to_string();
    assert!(flags.contains("blank texture"), "{s}");
    // by geometry the blank scan is still close (scan_01: 0.6 mm mean over what it shows)
    let truth = uvtrack::register::truth::Truth::read(&meshes("sample", "truth.json")).unwrap();
    let (vis, _) = truth
        .evaluate("scan_01", &positions(&out.join("blank.obj")))
        .unwrap();
    assert!(vis.mean < 1.0, "blank scan by geometry: {} mm", vis.mean);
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
