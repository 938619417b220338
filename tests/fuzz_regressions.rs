//! Every input that crashed, hung or over-allocated a fuzz target (tests/data/fuzz/<target>/)
//! replayed through the same library calls as the target: each must return (an error or
//! a value) within a few seconds. The targets themselves are in fuzz/ (cargo-fuzz).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use uvtrack::flow::Flow;
use uvtrack::mesh::LoadOptions;

fn inputs(target: &str) -> Vec<(PathBuf, Vec<u8>)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/fuzz")
        .join(target);
    let mut v: Vec<(PathBuf, Vec<u8>)> = match std::fs::read_dir(&dir) {
        Ok(rd) => rd
            .map(|e| e.unwrap().path())
            .map(|p| {
                let b = std::fs::read(&p).unwrap();
                (p, b)
            })
            .collect(),
        Err(_) => Vec::new(),
    };
    v.sort();
    v
}

fn timed(what: &Path, f: impl FnOnce()) {
    let t = Instant::now();
    f();
    assert!(
        t.elapsed() < Duration::from_secs(5),
        "{}: took {:?}",
        what.display(),
        t.elapsed()
    );
}

fn flips(uvs: &[[f32; 2]], tris: &[[u32; 3]]) {
    let params = uvtrack::uv::FlipParams {
        resolution: 16,
        ..Default::default()
    };
    let _ = uvtrack::uv::analyse_flips(uvs, tris, &params);
}

#[test]
fn obj_and_mtl() {
    for (p, b) in inputs("obj") {
        timed(&p, || {
            if let Ok(s) = uvtrack::mesh::parse_obj(&b, &p, 100_000) {
                flips(s.uvs(), s.uv_tris());
                let _ = uvtrack::uv::texel_mesh(s.uvs(), s.uv_tris(), 16, 16);
            }
        });
    }
    for (p, b) in inputs("mtl") {
        timed(&p, || {
            let _ = uvtrack::mesh::parse_mtl(&b, &p);
        });
    }
}

#[test]
fn gltf() {
    let opts = LoadOptions {
        max_texture_pixels: 1 << 20,
        max_vertices: 100_000,
        ..Default::default()
    };
    let found = inputs("gltf");
    assert!(!found.is_empty());
    for (p, b) in found {
        timed(&p, || {
            let r = uvtrack::mesh::parse_gltf(&b, &p, &opts);
            if let Ok(s) = r {
                flips(s.uvs(), s.uv_tris());
            } else if let Err(e) = r {
                assert!(e.to_string().contains(&p.display().to_string()), "{e}");
            }
        });
    }
}

#[test]
fn flo() {
    for (p, b) in inputs("flo") {
        timed(&p, || {
            let a = Flow::read_from(&b[..], 1 << 22);
            assert_eq!(a.is_ok(), Flow::parse_flo(&b).is_ok());
            if let Ok(f) = a {
                assert_eq!(f.to_flo_bytes(), b);
            }
        });
    }
}

#[test]
fn image_and_mask() {
    for (p, b) in inputs("image") {
        timed(&p, || {
            if let Ok(img) = uvtrack::image::decode(&b, 1 << 20) {
                let _ = uvtrack::register::uv_map(&img.to_grey(), 16, 16);
            }
        });
    }
}

#[test]
fn truth() {
    for (p, b) in inputs("truth") {
        timed(&p, || {
            if let Ok(t) = uvtrack::register::truth::Truth::parse(&b, &p) {
                for (name, pos) in &t.scans {
                    let _ = t.evaluate(name, pos);
                }
            }
        });
    }
}

#[test]
fn npz() {
    for (p, b) in inputs("npz") {
        timed(&p, || {
            let _ = uvtrack::model::ShapeModel::from_npz_bytes(&b, &p);
        });
    }
}
