//! `uvtrack flips` through the binary: report, JSON, picture, exit codes, clean errors.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

fn uvtrack(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_uvtrack"))
        .current_dir(dir)
        .args(args)
        .output()
        .expect("run uvtrack")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// A clean 4×4 grid OBJ, optionally with triangle `flip` reversed in UV.
fn grid_obj(dir: &Path, name: &str, flip: Option<usize>) -> PathBuf {
    let n = 4;
    let mut s = String::new();
    for j in 0..=n {
        for i in 0..=n {
            s += &format!(
                "v {i} {j} 0\nvt {} {}\n",
                i as f32 / n as f32,
                j as f32 / n as f32
            );
        }
    }
    let id = |i: usize, j: usize| j * (n + 1) + i + 1;
    let mut f = 0;
    for j in 0..n {
        for i in 0..n {
            for mut t in [
                [id(i, j), id(i + 1, j), id(i + 1, j + 1)],
                [id(i, j), id(i + 1, j + 1), id(i, j + 1)],
            ] {
                if Some(f) == flip {
                    t.swap(1, 2);
                }
                s += &format!("f {0}/{0} {1}/{1} {2}/{2}\n", t[0], t[1], t[2]);
                f += 1;
            }
        }
    }
    let p = dir.join(name);
    std::fs::write(&p, s).unwrap();
    p
}

#[test]
fn head_table_json_and_picture() {
    let dir = tempfile::tempdir().unwrap();
    let head = repo("meshes/lee_perry_smith/head.obj");
    let o = uvtrack(dir.path(), &["flips", head.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let out = text(&o.stdout);
    assert!(
        out.contains("triangles") && out.contains("17684") && out.contains("flipped"),
        "{out}"
    );

    let o = uvtrack(dir.path(), &["flips", head.to_str().unwrap(), "--json"]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON on stdout");
    for k in [
        "triangles",
        "islands",
        "degenerate",
        "flipped",
        "overlapping_texels",
        "flipped_faces",
        "degenerate_faces",
    ] {
        assert!(v.get(k).is_some(), "missing key {k}");
    }
    assert_eq!(v["triangles"], 17684);
    assert_eq!(
        v["flipped_faces"].as_array().unwrap().len() as u64,
        v["flipped"].as_u64().unwrap()
    );
    assert_eq!(
        v["degenerate_faces"].as_array().unwrap().len() as u64,
        v["degenerate"].as_u64().unwrap()
    );

    let png = dir.path().join("uv.png");
    let mtl = repo("meshes/lee_perry_smith/head.mtl");
    let o = uvtrack(
        dir.path(),
        &[
            "flips",
            head.to_str().unwrap(),
            "--mtl",
            mtl.to_str().unwrap(),
            "--uv-image",
            png.to_str().unwrap(),
            "--resolution",
            "256",
            "--quiet",
        ],
    );
    assert!(o.status.success(), "{}", text(&o.stderr));
    let img = uvtrack::image::load(&png).unwrap();
    assert_eq!((img.width, img.height), (256, 256));

    // the head has flipped UV triangles: --fail-on-flips exits 1
    let o = uvtrack(
        dir.path(),
        &["flips", head.to_str().unwrap(), "--fail-on-flips"],
    );
    assert_eq!(o.status.code(), Some(1));
}

#[test]
fn ict_by_material() {
    let dir = tempfile::tempdir().unwrap();
    let ict = repo("meshes/ict_facekit/generic_neutral_mesh.obj");
    let o = uvtrack(
        dir.path(),
        &[
            "flips",
            ict.to_str().unwrap(),
            "--by-material",
            "--json",
            "--resolution",
            "256",
        ],
    );
    assert!(o.status.success(), "{}", text(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["triangles"], 52220);
    let face = v["tiles"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["material"] == "M_Face")
        .expect("M_Face tile");
    assert_eq!(
        (
            face["udim"].as_u64(),
            face["flipped"].as_u64(),
            face["overlapping_texels"].as_u64()
        ),
        (Some(1001), Some(0), Some(0))
    );
}

#[test]
fn clean_grid_passes_and_flipped_grid_fails() {
    let dir = tempfile::tempdir().unwrap();
    let clean = grid_obj(dir.path(), "clean.obj", None);
    let o = uvtrack(
        dir.path(),
        &["flips", "clean.obj", "--fail-on-flips", "--json"],
    );
    assert_eq!(o.status.code(), Some(0), "{}", text(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (
            v["flipped"].as_u64(),
            v["overlapping_texels"].as_u64(),
            v["islands"].as_u64()
        ),
        (Some(0), Some(0), Some(1))
    );
    let _ = clean;
    grid_obj(dir.path(), "bad.obj", Some(5));
    let o = uvtrack(dir.path(), &["flips", "bad.obj", "--json"]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "without --fail-on-flips the check succeeds"
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["flipped_faces"], serde_json::json!([5]));
    let o = uvtrack(dir.path(), &["flips", "bad.obj", "--fail-on-flips"]);
    assert_eq!(o.status.code(), Some(1));
    // a picture with no texture: grey background
    let o = uvtrack(
        dir.path(),
        &[
            "flips",
            "bad.obj",
            "--uv-image",
            "bad.png",
            "--resolution",
            "64",
        ],
    );
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(dir.path().join("bad.png").is_file());
    // the picture may not overwrite the mesh
    let o = uvtrack(dir.path(), &["flips", "bad.obj", "--uv-image", "bad.obj"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("overwrite"));
}

#[test]
fn bad_inputs_exit_2_without_panicking() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(
        d.join("trunc.obj"),
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/",
    )
    .unwrap();
    std::fs::write(
        d.join("range.obj"),
        "v 0 0 0\nv 1 0 0\nvt 0 0\nf 1/1 2/1 7/1\n",
    )
    .unwrap();
    std::fs::write(
        d.join("nan.obj"),
        "v NaN 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1\n",
    )
    .unwrap();
    std::fs::write(d.join("empty.obj"), "").unwrap();
    std::fs::write(
        d.join("mtl.obj"),
        "mtllib gone.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1\n",
    )
    .unwrap();
    std::fs::write(d.join("notimage.png"), "hello").unwrap();
    std::fs::create_dir(d.join("adir.obj")).unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&["flips", "trunc.obj"], "trunc.obj"),
        (&["flips", "range.obj"], "out of range"),
        (&["flips", "nan.obj"], "non-finite"),
        (&["flips", "empty.obj"], "empty mesh"),
        (&["flips", "mtl.obj", "--uv-image", "x.png"], "gone.mtl"),
        (
            &[
                "flips",
                "range.obj",
                "--texture",
                "notimage.png",
                "--uv-image",
                "x.png",
            ],
            "out of range",
        ),
        (&["flips", "missing.obj"], "missing.obj"),
        (&["flips", "adir.obj"], "directory"),
        (&["flips", "mtl.obj", "--resolution", "0"], "resolution"),
    ];
    for (args, needle) in cases {
        let o = uvtrack(d, args);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    // a texture that is not an image, on an otherwise good mesh
    std::fs::write(
        d.join("ok.obj"),
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n",
    )
    .unwrap();
    let o = uvtrack(
        d,
        &[
            "flips",
            "ok.obj",
            "--texture",
            "notimage.png",
            "--uv-image",
            "x.png",
        ],
    );
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("notimage.png") && !err.contains("panicked"),
        "{err}"
    );
}
