//! The 3D view of report.html: `uvtrack register --truth` on three sample scans at a small
//! UV map, the GLB files checked against the run's outputs and the ground truth, then the
//! page opened from disk in headless Chromium by `tools/report_browser.py` (Playwright):
//! no console errors, every image loaded, every 3D canvas drawn, the slider moving the
//! player, the toggles, no request leaving file://. The browser part is skipped, with a
//! message, where Playwright, Pillow or Chromium is missing (`.ci/run` installs them).
//!
//! Set `UVTRACK_REPORT_SCREENSHOT=PATH` to keep the browser's screenshot of the player
//! (docs/report_3d.png comes from there); `UVTRACK_PYTHON` names the Python with
//! Playwright (default: `~/.cache/uvtrack-py/bin/python` as `.ci/run` makes it, then
//! `python3`).

use std::path::{Path, PathBuf};
use std::process::Command;
use uvtrack::register::confidence::confidence_colour;
use uvtrack::register::report3d::{error_colour, linear_rgba, nice_ceiling, THREE_JS};
use uvtrack::register::truth::Truth;
mod common;
use common::{bin, sample};

const SCANS: [&str; 3] = ["scan_01.obj", "scan_02.obj", "scan_04.glb"];

fn register(out: &Path) -> std::process::Output {
    let mut c = bin();
    c.args(["register", "--quiet", "--resolution", "256", "--reference"])
        .arg(sample("neutral.obj"));
    for s in SCANS {
        c.arg(sample(s));
    }
    c.arg("--truth")
        .arg(sample("truth.json"))
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

struct Mesh {
    pos: Vec<[f32; 3]>,
    idx: Vec<u32>,
    colours: Vec<Vec<[u8; 4]>>,
}

/// The meshes of a GLB by node name, with the root's extras.
fn read_glb(path: &Path) -> (Vec<(String, Mesh)>, serde_json::Value) {
    let bytes = std::fs::read(path).unwrap();
    let g = gltf::Gltf::from_slice(&bytes).unwrap();
    let blob = g.blob.as_deref().unwrap();
    let mut out = Vec::new();
    for n in g.nodes() {
        let m = n.mesh().unwrap();
        let prim = m.primitives().next().unwrap();
        let r = prim.reader(|_| Some(blob));
        let mut colours = Vec::new();
        while let Some(c) = r.read_colors(colours.len() as u32) {
            colours.push(c.into_rgba_u8().collect());
        }
        out.push((
            n.name().unwrap().to_string(),
            Mesh {
                pos: r.read_positions().unwrap().collect(),
                idx: r.read_indices().unwrap().into_u32().collect(),
                colours,
            },
        ));
    }
    let jl = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let root: serde_json::Value = serde_json::from_slice(&bytes[20..20 + jl]).unwrap();
    (out, root["extras"]["uvtrack"].clone())
}

fn load(p: &Path) -> uvtrack::mesh::Scan {
    uvtrack::mesh::load_scan(p, &uvtrack::mesh::LoadOptions::geometry_only()).unwrap()
}

fn dist(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Checks the 3D files of a run in `out` against its outputs and the truth; returns the
/// GLB sizes.
fn check_views(out: &Path, truth: &Truth) -> Vec<u64> {
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let v = &report["view3d"];
    let frames = v["frames"].as_array().unwrap();
    let names: Vec<&str> = frames.iter().map(|f| f["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["scan_01", "scan_02", "scan_04"]);
    let reference = load(&sample("neutral.obj"));
    let nv = reference.positions().len();
    let d3 = out.join("report/3d");
    assert_eq!(
        std::fs::read(d3.join("three.report.min.js")).unwrap(),
        THREE_JS
    );
    assert!(std::fs::read_to_string(d3.join("three.LICENSE"))
        .unwrap()
        .contains("MIT License"));
    // first pass: the registered positions in the GLBs are the run's OBJ outputs; the
    // distances to the truth give the error scale, the 95th percentile rounded up
    let mut glbs = Vec::new();
    let mut pooled = Vec::new();
    for (f, name) in frames.iter().zip(&names) {
        assert!(f["note"].is_null(), "{f}");
        let glb = d3.join(format!("{name}.glb"));
        assert_eq!(f["glb"], format!("report/3d/{name}.glb"));
        let size = std::fs::metadata(&glb).unwrap().len();
        assert_eq!(f["bytes"].as_u64(), Some(size));
        // the script holds the same bytes in base64
        let js = std::fs::read_to_string(d3.join(format!("{name}.glb.js"))).unwrap();
        let b64 = js
            .strip_prefix(&format!("uvtrackGlb(\"{name}\",\""))
            .and_then(|s| s.strip_suffix("\");\n"))
            .unwrap();
        use base64::Engine;
        assert_eq!(
            base64::engine::general_purpose::STANDARD
                .decode(b64)
                .unwrap(),
            std::fs::read(&glb).unwrap()
        );
        let (meshes, extras) = read_glb(&glb);
        assert_eq!(
            extras["colours"],
            serde_json::json!(["confidence", "error"])
        );
        let (rn, reg) = &meshes[0];
        assert_eq!(rn, "registered");
        assert_eq!(reg.pos, load(&out.join(format!("{name}.obj"))).positions());
        assert_eq!(reg.idx, reference.tris().as_flattened());
        let t = &truth.scans[*name];
        let vis = &truth.visible[*name];
        let d: Vec<f32> = reg
            .pos
            .iter()
            .zip(t)
            .zip(vis)
            .map(|((a, b), v)| if *v != 0 { dist(a, b) } else { f32::NAN })
            .collect();
        pooled.extend(d.iter().copied().filter(|x| x.is_finite()));
        // the scan's own mesh, as read from the input
        let (sn, scan) = &meshes[1];
        assert_eq!(sn, "scan");
        let input = load(&sample(SCANS[glbs.len()]));
        assert_eq!(scan.pos, input.positions());
        assert_eq!(scan.idx, input.tris().as_flattened());
        assert_eq!(
            f["scan_vertices"].as_u64(),
            Some(input.positions().len() as u64)
        );
        glbs.push((name.to_string(), reg.colours.clone(), d, size, f.clone()));
    }
    pooled.sort_by(f32::total_cmp);
    let p95 = pooled[(pooled.len() as f64 * 0.95).ceil() as usize - 1];
    let scale = nice_ceiling(p95 as f64);
    assert_eq!(v["error_scale"].as_f64(), Some(scale));
    assert!(
        (0.5..=10.0).contains(&scale),
        "error scale {scale} mm at 256² (p95 {p95})"
    );
    assert_eq!(v["units"], "mm");
    // second pass: COLOR_0 is the confidence of the run's .npy, COLOR_1 the distance
    for (name, colours, d, _, f) in &glbs {
        let conf = uvtrack::model::npz::read_npy(&out.join(format!("{name}.confidence.npy")))
            .unwrap()
            .to_f32()
            .unwrap();
        assert_eq!(conf.len(), nv);
        assert_eq!(colours.len(), 2);
        for i in 0..nv {
            assert_eq!(
                colours[0][i],
                linear_rgba(confidence_colour(conf[i])),
                "{i}"
            );
            assert_eq!(colours[1][i], linear_rgba(error_colour(d[i], scale as f32)));
        }
        // the figures in report.json are those distances
        let vd: Vec<f64> = d
            .iter()
            .filter(|x| x.is_finite())
            .map(|&x| x as f64)
            .collect();
        let mean = vd.iter().sum::<f64>() / vd.len() as f64;
        let t = &f["truth"]["visible"];
        assert!(
            (t["mean"].as_f64().unwrap() - mean).abs() < 1e-4,
            "{t} {mean}"
        );
        assert_eq!(t["vertices"].as_u64(), Some(vd.len() as u64));
        assert!(mean < 3.0, "{name}: mean error {mean} mm");
    }
    // the page: the player, a canvas per frame, three.js and the viewer
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert_eq!(html.matches("<canvas class=\"v3d\"").count(), 4);
    assert!(html.contains("<script src=\"report/3d/three.report.min.js\"></script>"));
    assert!(html.contains("id=\"v3d-frame\" min=\"0\" max=\"2\""));
    assert!(!html.contains("http://") && !html.contains("https://"));
    glbs.iter().map(|g| g.3).collect()
}

/// Runs tools/validate_gltf.js on `glb` when Node and gltf-validator are there.
fn khronos_validate(glb: &Path) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/validate_gltf.js");
    let Ok(o) = Command::new("node").arg(&script).arg(glb).output() else {
        eprintln!("skipping the Khronos glTF validator: node not found");
        return;
    };
    if o.status.code() == Some(77) {
        eprintln!("skipping the Khronos glTF validator: gltf-validator not installed");
        return;
    }
    let report = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(0), "validator: {report}");
    let v: serde_json::Value = serde_json::from_str(&report).unwrap();
    assert_eq!(v["errors"], 0, "{report}");
    assert_eq!(v["warnings"], 0, "{report}");
    eprintln!(
        "{}: Khronos glTF validator: no errors, no warnings",
        glb.display()
    );
}

fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("UVTRACK_PYTHON") {
        return p.into();
    }
    if let Some(h) = std::env::var_os("HOME") {
        let p = Path::new(&h).join(".cache/uvtrack-py/bin/python");
        if p.exists() {
            return p;
        }
    }
    "python3".into()
}

/// The page in headless Chromium (skipped where the browser or Playwright is missing).
fn browser_checks(out: &Path) {
    let shot = out.join("report_3d.png");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/report_browser.py");
    let t = std::time::Instant::now();
    let o = match Command::new(python())
        .arg(&script)
        .arg(out.join("report.html"))
        .arg("--frames")
        .arg("3")
        .arg("--screenshot")
        .arg(&shot)
        .output()
    {
        Ok(o) => o,
        Err(e) => {
            eprintln!("skipping the browser checks: no Python ({e})");
            return;
        }
    };
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    if o.status.code() == Some(77) {
        eprintln!("skipping the browser checks: {}", text.trim());
        return;
    }
    eprintln!("{text}browser checks in {:.1} s", t.elapsed().as_secs_f64());
    assert_eq!(o.status.code(), Some(0), "{text}");
    let summary: serde_json::Value =
        serde_json::from_str(text.lines().rfind(|l| l.starts_with('{')).unwrap()).unwrap();
    assert!(summary["checks"].as_u64().unwrap() >= 15, "{summary}");
    assert_eq!(summary["failed"], serde_json::json!([]));
    // per registered scan the strip, seven pictures and the confidence picture
    let images = summary["results"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["check"] == "every image loads")
        .unwrap();
    assert_eq!(images["images"], 27, "{images}");
    let png = std::fs::read(&shot).unwrap();
    assert!(png.starts_with(b"\x89PNG"));
    if let Some(keep) = std::env::var_os("UVTRACK_REPORT_SCREENSHOT") {
        std::fs::write(&keep, &png).unwrap();
    }
    // the checks can fail: a copy of the page with an image off file:// (on a port Chromium
    // refuses) and a console error fails the image, request and console checks, not the
    // start of the 3D view (the page-wide checks only)
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    let broken = html.replace(
        "</body>",
        "<img src=\"http://127.0.0.1:9/planted.png\"><script>console.error('planted')</script></body>",
    );
    std::fs::write(out.join("broken.html"), broken).unwrap();
    let o = Command::new(python())
        .arg(&script)
        .arg(out.join("broken.html"))
        .arg("--page-only")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(1), "{text}");
    let failed: Vec<&str> = text
        .lines()
        .filter_map(|l| l.strip_prefix("FAIL "))
        .collect();
    assert_eq!(failed.len(), 3, "{text}");
    for (f, what) in failed.iter().zip([
        "every image loads",
        "no request leaves file://",
        "no console errors",
    ]) {
        assert!(f.starts_with(what), "{text}");
    }
    assert!(text.contains("planted.png") && text.contains("console.error: planted"));
    assert!(text.contains("PASS 3D view starts"), "{text}");
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "registers three scans: run with cargo test --release"
)]
fn report_3d_view_files_and_page_in_a_browser() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let t = std::time::Instant::now();
    let o = register(&out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    eprintln!(
        "registered 3 scans at 256² in {:.1} s",
        t.elapsed().as_secs_f64()
    );
    let truth = Truth::read(&sample("truth.json")).unwrap();
    let sizes = check_views(&out, &truth);
    eprintln!("GLB bytes {sizes:?}");
    for s in &sizes {
        // ~9k vertices: positions, two colours, 16-bit indices, and the scan
        assert!((300_000..800_000).contains(s), "{s}");
    }
    khronos_validate(&out.join("report/3d/scan_01.glb"));
    browser_checks(&out);
    // a second run finds every scan up to date: the 3D view is made again from the outputs
    let o = register(&out);
    assert!(o.status.success());
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert!(report["scans"]
        .as_array()
        .unwrap()
        .iter()
        .all(|s| s["status"] == "skipped"));
    assert_eq!(check_views(&out, &truth), sizes);
}

#[test]
fn a_bad_truth_file_stops_the_run_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let run = |truth: &Path| {
        bin()
            .args(["register", "--quiet", "--resolution", "64", "--reference"])
            .arg(sample("neutral.obj"))
            .arg(sample("scan_01.obj"))
            .arg("--truth")
            .arg(truth)
            .arg("--out")
            .arg(dir.path().join("out"))
            .output()
            .unwrap()
    };
    let cases = [
        (
            "notjson.json",
            "{\"units\": \"mm\", \"scans\": [",
            "not a truth file",
        ),
        (
            "short.json",
            "{\"units\": \"mm\", \"scans\": {\"scan_01\": [[0, 0, 0]]}}",
            "scan scan_01 has 1 positions, the reference",
        ),
    ];
    for (file, text, msg) in cases {
        let p = dir.path().join(file);
        std::fs::write(&p, text).unwrap();
        let o = run(&p);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{file}: {err}");
        assert!(err.contains(file) && err.contains(msg), "{file}: {err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(!dir.path().join("out/report.html").exists());
    }
    let o = run(&dir.path().join("missing.json"));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("missing.json"), "{err}");
}
