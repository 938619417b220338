//! The flow commands through the real binary: happy paths and bad input.

use std::path::{Path, PathBuf};
use std::process::Output;
use uvtrack::flow::Flow;
use uvtrack::image::{save_png, Image};
mod common;
use common::bin;

fn run(args: &[&str]) -> Output {
    bin().args(args).arg("--quiet").output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A failed run: exit code 2, the message names `needle`, no panic.
fn assert_clean_failure(o: &Output, needle: &str) {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(2), "stderr: {e}");
    assert!(e.contains(needle), "expected {needle:?} in: {e}");
    assert!(!e.contains("panicked"), "{e}");
}

fn textured(w: usize, h: usize, shift: f32) -> Image {
    let mut img = Image::new(w, h, 3);
    for c in 0..3 {
        for y in 0..h {
            for x in 0..w {
                let xf = x as f32 + shift;
                img.data[(c * h + y) * w + x] = 0.5
                    + 0.2 * ((xf * 0.37 + c as f32).sin() + (y as f32 * 0.29).cos())
                    + 0.05 * ((xf * 0.11) * (y as f32 * 0.13)).sin();
            }
        }
    }
    img
}

struct Fixture {
    _dir: tempfile::TempDir,
    root: PathBuf,
}

impl Fixture {
    fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        save_png(&textured(48, 40, 0.0), &root.join("a.png")).unwrap();
        save_png(&textured(48, 40, 1.0), &root.join("b.png")).unwrap();
        save_png(&textured(30, 40, 0.0), &root.join("small.png")).unwrap();
        Fixture { _dir: dir, root }
    }
    fn p(&self, name: &str) -> String {
        self.root.join(name).to_string_lossy().into_owned()
    }
}

#[test]
fn flow_eval_and_warp_work_end_to_end() {
    let f = Fixture::new();
    for m in ["laplacian", "brox", "hs", "lk"] {
        let out = f.p(&format!("{m}.flo"));
        let o = run(&[
            "flow",
            &f.p("a.png"),
            &f.p("b.png"),
            "-o",
            &out,
            "--method",
            m,
            "--viz",
            &f.p("viz.png"),
        ]);
        assert!(o.status.success(), "{m}: {}", stderr(&o));
        let flow = Flow::read_flo(Path::new(&out)).unwrap();
        assert_eq!((flow.width, flow.height), (48, 40));
        // b is a shifted by one pixel to the left: a(x) = b(x - 1)... flow u ≈ −1
        let mean_u: f32 = flow.u.iter().sum::<f32>() / flow.u.len() as f32;
        assert!((mean_u + 1.0).abs() < 0.15, "{m}: mean u {mean_u}");
        assert!(Path::new(&f.p("viz.png")).exists());
    }
    let o = run(&["flow-eval", &f.p("brox.flo"), &f.p("hs.flo"), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(j["epe"].as_f64().unwrap() < 0.2);
    assert!(j["aae"].is_number());
    assert_eq!(j["pixels"].as_u64(), Some(48 * 40));
    let o = run(&["warp", &f.p("b.png"), &f.p("brox.flo"), "-o", &f.p("w.png")]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(Path::new(&f.p("w.png")).exists());
}

#[test]
fn bad_inputs_are_clean_errors_naming_the_file() {
    let f = Fixture::new();
    let out = f.p("out.flo");
    // different sizes
    let o = run(&["flow", &f.p("a.png"), &f.p("small.png"), "-o", &out]);
    assert_clean_failure(&o, "small.png");
    // a path that does not exist
    let o = run(&["flow", &f.p("a.png"), &f.p("missing.png"), "-o", &out]);
    assert_clean_failure(&o, "missing.png");
    // a directory instead of a file
    let o = run(&["flow", &f.p("a.png"), &f.p(""), "-o", &out]);
    assert_eq!(o.status.code(), Some(2));
    assert!(!stderr(&o).contains("panicked"));
    // truncated and garbage images
    let bytes = std::fs::read(f.p("b.png")).unwrap();
    std::fs::write(f.p("trunc.png"), &bytes[..bytes.len() / 3]).unwrap();
    let o = run(&["flow", &f.p("a.png"), &f.p("trunc.png"), "-o", &out]);
    assert_clean_failure(&o, "trunc.png");
    std::fs::write(f.p("text.png"), b"hello").unwrap();
    let o = run(&["flow", &f.p("text.png"), &f.p("a.png"), "-o", &out]);
    assert_clean_failure(&o, "text.png");
    // a zero-sized image (IHDR width patched to 0)
    let mut z = bytes.clone();
    z[16..20].copy_from_slice(&0u32.to_be_bytes());
    std::fs::write(f.p("zero.png"), &z).unwrap();
    let o = run(&["flow", &f.p("zero.png"), &f.p("a.png"), "-o", &out]);
    assert_clean_failure(&o, "zero.png");
    // a .flo whose size does not match its header, and one that does not match the image
    assert!(run(&[
        "flow",
        &f.p("a.png"),
        &f.p("b.png"),
        "-o",
        &out,
        "--method",
        "lk"
    ])
    .status
    .success());
    let flo = std::fs::read(&out).unwrap();
    std::fs::write(f.p("short.flo"), &flo[..flo.len() - 8]).unwrap();
    let o = run(&["flow-eval", &f.p("short.flo"), &out]);
    assert_clean_failure(&o, "short.flo");
    let o = run(&["warp", &f.p("small.png"), &out, "-o", &f.p("w.png")]);
    assert_clean_failure(&o, "out.flo");
    // a mesh with no UVs
    std::fs::write(f.p("nouv.obj"), "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
    let o = run(&[
        "flow",
        &f.p("a.png"),
        &f.p("b.png"),
        "-o",
        &out,
        "--mesh",
        &f.p("nouv.obj"),
    ]);
    assert_clean_failure(&o, "nouv.obj");
    // an image above the pixel limit is refused, naming the flag that raises it
    let o = run(&[
        "flow",
        &f.p("a.png"),
        &f.p("b.png"),
        "-o",
        &out,
        "--max-pixels",
        "100",
    ]);
    assert_clean_failure(&o, "--max-pixels");
    // an output that is an input is refused
    let o = run(&["flow", &f.p("a.png"), &f.p("b.png"), "-o", &f.p("a.png")]);
    assert_clean_failure(&o, "a.png");
    assert!(uvtrack::image::load(Path::new(&f.p("a.png"))).is_ok());
    // no temporary files left behind
    let leftovers: Vec<_> = std::fs::read_dir(&f.root)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(leftovers.is_empty());
}

#[test]
fn flow_with_a_mesh_uv_layout() {
    let f = Fixture::new();
    std::fs::write(
        f.p("quad.obj"),
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0.05 0.05\nvt 0.95 0.05\nvt 0.95 0.95\nvt 0.05 0.95\nvt 0.5 0.5\nf 1/1 2/2 3/5\nf 2/2 3/3 4/5\nf 3/3 4/4 1/5\nf 4/4 1/1 2/5\n",
    )
    .unwrap();
    let out = f.p("m.flo");
    let o = run(&[
        "flow",
        &f.p("a.png"),
        &f.p("b.png"),
        "-o",
        &out,
        "--mesh",
        &f.p("quad.obj"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
}
