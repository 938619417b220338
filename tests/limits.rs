//! Resource limits: images, textures, UV maps, .flo fields and meshes above a limit are
//! refused with a message that names the file and the flag that raises the limit, and the
//! flag does raise it.

use std::path::Path;
use std::process::{Command, Output};
use uvtrack::image::{save_png, Image};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_uvtrack"))
        .args(args)
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A textured grid OBJ with `n × n` vertices (+ MTL + 32² texture) in `dir`.
fn grid_obj(dir: &Path, n: usize) -> String {
    let mut img = Image::new(32, 32, 3);
    for (i, v) in img.data.iter_mut().enumerate() {
        *v = ((i * 7919) % 101) as f32 / 100.0;
    }
    save_png(&img, &dir.join("tex.png")).unwrap();
    std::fs::write(dir.join("grid.mtl"), "newmtl m\nmap_Kd tex.png\n").unwrap();
    let mut s = String::from("mtllib grid.mtl\n");
    for j in 0..n {
        for i in 0..n {
            let (u, v) = (i as f32 / (n - 1) as f32, j as f32 / (n - 1) as f32);
            s += &format!("v {u} {v} 0\nvt {u} {v}\n");
        }
    }
    for j in 0..n - 1 {
        for i in 0..n - 1 {
            let id = |i: usize, j: usize| j * n + i + 1;
            let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
            s += &format!("f {a}/{a} {b}/{b} {c}/{c} {d}/{d}\n");
        }
    }
    let p = dir.join("grid.obj");
    std::fs::write(&p, s).unwrap();
    p.display().to_string()
}

#[test]
fn meshes_above_the_vertex_limit_are_refused_naming_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let obj = grid_obj(dir.path(), 11); // 121 vertices, 200 triangles
    let o = run(&["--max-vertices", "100", "flips", &obj]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(
        e.contains(&obj) && e.contains("--max-vertices") && e.contains("100"),
        "{e}"
    );
    assert!(e.contains("line "), "{e}"); // the OBJ reader stops at the line that passes it
                                         // triangles count too
    let o = run(&["--max-vertices", "150", "flips", &obj]);
    assert!(stderr(&o).contains("triangles"), "{}", stderr(&o));
    // raised, it passes
    let o = run(&["--max-vertices", "1000", "flips", &obj]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    // every subcommand that reads meshes honours it
    let out = dir.path().join("out");
    let out = out.to_str().unwrap();
    let o = run(&[
        "--max-vertices",
        "100",
        "register",
        "--reference",
        &obj,
        &obj,
        "--out",
        out,
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--max-vertices"), "{}", stderr(&o));
}

#[test]
fn gltf_accessor_counts_are_checked_against_the_limit_before_reading() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("big.glb");
    // the GLB of bad_input's corpus with an accessor count of 2^31
    std::fs::copy(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/bad/mesh/huge_count.glb"),
        &p,
    )
    .unwrap();
    let o = run(&["flips", p.to_str().unwrap()]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(
        e.contains("2147483648 vertices") && e.contains("--max-vertices"),
        "{e}"
    );
}

#[test]
fn textures_images_uv_maps_and_flo_fields_above_the_pixel_limit_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let obj = grid_obj(dir.path(), 5);
    let tex = dir.path().join("tex.png").display().to_string();
    // texture loaded through the mesh's material: 32² = 1024 pixels
    let o = run(&[
        "--max-pixels",
        "1000",
        "flips",
        &obj,
        "--uv-image",
        "/dev/null/x.png",
    ]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains(&tex) && e.contains("--max-pixels"), "{e}");
    // images given directly
    let o = run(&[
        "--max-pixels",
        "1000",
        "flow",
        &tex,
        &tex,
        "-o",
        "/dev/null/x.flo",
    ]);
    assert!(stderr(&o).contains(&tex) && stderr(&o).contains("--max-pixels"));
    // the UV map asked for by --resolution
    let out = dir.path().join("out");
    let o = run(&[
        "--max-pixels",
        "10000",
        "register",
        "--reference",
        &obj,
        &obj,
        "--out",
        out.to_str().unwrap(),
        "--resolution",
        "1000",
    ]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(
        e.contains("--resolution") && e.contains("--max-pixels"),
        "{e}"
    );
    // a .flo header is checked before the field is allocated
    let flo = dir.path().join("big.flo");
    let mut b = uvtrack::flow::field::FLO_MAGIC.to_le_bytes().to_vec();
    b.extend(200i32.to_le_bytes());
    b.extend(200i32.to_le_bytes());
    b.resize(12 + 8 * 200 * 200, 0);
    std::fs::write(&flo, &b).unwrap();
    let flo = flo.display().to_string();
    let o = run(&["--max-pixels", "1000", "flow-eval", &flo, &flo]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains(&flo) && e.contains("--max-pixels"), "{e}");
    let o = run(&["flow-eval", &flo, &flo]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
}
