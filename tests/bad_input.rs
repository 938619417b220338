//! The bad-input corpus through every subcommand: each malformed file (tests/data/bad/,
//! plus cases made at run time: a missing file, a directory, a FIFO, an unreadable file)
//! goes through every subcommand argument that reads its kind of file. Every run must exit
//! with a non-zero status, name the file in its message, never print `panicked`, and
//! finish within a minute (a FIFO must not block a reader).
//!
//! To add a subcommand, add rows to `rows()`; to add a bad file, drop it into
//! tests/data/bad/<kind>/ (restricting it to some rows in `only_for` if it is bad only
//! there).

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use uvtrack::image::{save_png, Image};
mod common;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Image,
    Flo,
    Mesh,
    /// A model's `model.npz` (the rows put it into a model folder).
    Npz,
    /// A landmark file (docs/landmarks.md).
    Landmarks,
}

impl Kind {
    fn dir(self) -> &'static str {
        match self {
            Kind::Image => "image",
            Kind::Flo => "flo",
            Kind::Mesh => "mesh",
            Kind::Npz => "npz",
            Kind::Landmarks => "landmarks",
        }
    }
    fn ext(self) -> &'static str {
        match self {
            Kind::Image => "png",
            Kind::Flo => "flo",
            Kind::Mesh => "obj",
            Kind::Npz => "npz",
            Kind::Landmarks => "json",
        }
    }
}

/// Good inputs that the bad file is combined with.
struct Good {
    image: PathBuf,
    flo: PathBuf,
    mesh: PathBuf,
    /// The same mesh, moved (a second corresponded frame).
    mesh2: PathBuf,
    /// A model folder built from the two.
    model: PathBuf,
    /// A landmark file of the good mesh.
    landmarks: PathBuf,
}

/// A model folder in `out` whose `model.npz` is (a link to) `npz`; the file an error about
/// it names.
fn model_dir(npz: &Path, out: &Path) -> PathBuf {
    let d = out.join("model");
    std::fs::create_dir_all(&d).unwrap();
    let link = d.join("model.npz");
    let _ = std::fs::remove_file(&link);
    #[cfg(unix)]
    std::os::unix::fs::symlink(npz, &link).unwrap();
    #[cfg(not(unix))]
    std::fs::copy(npz, &link).unwrap();
    d
}

/// A folder in `out` where `good.landmarks.json` (the good scan's landmark file) is (a link
/// to) `bad`; the file an error about it names.
fn scan_landmark_dir(bad: &Path, out: &Path) -> PathBuf {
    let d = out.join("scan_landmarks");
    std::fs::create_dir_all(&d).unwrap();
    let link = d.join("good.landmarks.json");
    let _ = std::fs::remove_file(&link);
    #[cfg(unix)]
    std::os::unix::fs::symlink(bad, &link).unwrap();
    #[cfg(not(unix))]
    std::fs::copy(bad, &link).unwrap();
    d
}

/// One argument of one subcommand that reads a file of `kind`: the command line with the
/// bad file in that place.
struct Row {
    name: &'static str,
    kind: Kind,
    args: fn(bad: &Path, good: &Good, out: &Path) -> Vec<OsString>,
    /// The path the error must name, when not the bad file's (the model folder holding it).
    named: Option<fn(bad: &Path, out: &Path) -> PathBuf>,
}

fn os(parts: &[&dyn AsRef<std::ffi::OsStr>]) -> Vec<OsString> {
    parts.iter().map(|p| p.as_ref().to_os_string()).collect()
}

/// `register --reference REFERENCE REST… --out O/reg --resolution 16`: the register rows'
/// common frame (a small map keeps the corpus fast).
fn register(
    reference: &dyn AsRef<std::ffi::OsStr>,
    rest: &[&dyn AsRef<std::ffi::OsStr>],
    o: &Path,
) -> Vec<OsString> {
    let mut args = os(&[&"register", &"--reference", reference]);
    args.extend(os(rest));
    args.extend(os(&[&"--out", &o.join("reg"), &"--resolution", &"16"]));
    args
}

fn rows() -> Vec<Row> {
    vec![
        Row {
            name: "flow FROM",
            kind: Kind::Image,
            args: |b, g, o| os(&[&"flow", &b, &g.image, &"-o", &o.join("w.flo")]),
            named: None,
        },
        Row {
            name: "flow TO",
            kind: Kind::Image,
            args: |b, g, o| os(&[&"flow", &g.image, &b, &"-o", &o.join("w.flo")]),
            named: None,
        },
        Row {
            name: "flow --mesh",
            kind: Kind::Mesh,
            args: |b, g, o| {
                os(&[
                    &"flow",
                    &g.image,
                    &g.image,
                    &"--mesh",
                    &b,
                    &"-o",
                    &o.join("w.flo"),
                ])
            },
            named: None,
        },
        Row {
            name: "flow-eval EST",
            kind: Kind::Flo,
            args: |b, g, _| os(&[&"flow-eval", &b, &g.flo]),
            named: None,
        },
        Row {
            name: "flow-eval GT",
            kind: Kind::Flo,
            args: |b, g, _| os(&[&"flow-eval", &g.flo, &b]),
            named: None,
        },
        Row {
            name: "warp IMAGE",
            kind: Kind::Image,
            args: |b, g, o| os(&[&"warp", &b, &g.flo, &"-o", &o.join("w.png")]),
            named: None,
        },
        Row {
            name: "warp FLOW",
            kind: Kind::Flo,
            args: |b, g, o| os(&[&"warp", &g.image, &b, &"-o", &o.join("w.png")]),
            named: None,
        },
        Row {
            name: "register --reference",
            kind: Kind::Mesh,
            args: |b, g, o| register(&b, &[&g.mesh], o),
            named: None,
        },
        Row {
            name: "register SCAN",
            kind: Kind::Mesh,
            args: |b, g, o| register(&g.mesh, &[&b], o),
            named: None,
        },
        Row {
            name: "register --mask",
            kind: Kind::Image,
            args: |b, g, o| register(&g.mesh, &[&g.mesh, &"--mask", &b], o),
            named: None,
        },
        Row {
            name: "register --landmarks",
            kind: Kind::Landmarks,
            args: |b, g, o| register(&g.mesh, &[&g.mesh, &"--landmarks", &b], o),
            named: None,
        },
        Row {
            name: "register --scan-landmarks",
            kind: Kind::Landmarks,
            args: |b, g, o| {
                let good_ref = o.join("ref.landmarks.json");
                std::fs::write(&good_ref, r#"{"landmarks":[{"name":"a","uv":[0.5,0.5]}]}"#)
                    .unwrap();
                register(
                    &g.mesh,
                    &[
                        &g.mesh,
                        &"--landmarks",
                        &good_ref,
                        &"--scan-landmarks",
                        &scan_landmark_dir(b, o),
                    ],
                    o,
                )
            },
            named: Some(|_, o| o.join("scan_landmarks/good.landmarks.json")),
        },
        Row {
            name: "flips MESH",
            kind: Kind::Mesh,
            args: |b, _, _| os(&[&"flips", &b]),
            named: None,
        },
        Row {
            name: "flips --uv-image MESH",
            kind: Kind::Mesh,
            args: |b, _, o| os(&[&"flips", &b, &"--uv-image", &o.join("uv.png")]),
            named: None,
        },
        Row {
            name: "flips --texture",
            kind: Kind::Image,
            args: |b, g, o| {
                os(&[
                    &"flips",
                    &g.mesh,
                    &"--texture",
                    &b,
                    &"--uv-image",
                    &o.join("uv.png"),
                ])
            },
            named: None,
        },
        Row {
            name: "model MESH",
            kind: Kind::Mesh,
            args: |b, g, o| os(&[&"model", &g.mesh, &b, &"--out", &o.join("m"), &"--no-loo"]),
            named: None,
        },
        Row {
            name: "model project MESH",
            kind: Kind::Mesh,
            args: |b, g, o| os(&[&"model", &"project", &g.model, &b, &"-o", &o.join("p.obj")]),
            named: None,
        },
        Row {
            name: "model sample DIR",
            kind: Kind::Npz,
            args: |b, _, o| {
                let d = model_dir(b, o);
                os(&[
                    &"model",
                    &"sample",
                    &d,
                    &"--random",
                    &"-o",
                    &o.join("s.obj"),
                ])
            },
            named: Some(|_, o| o.join("model")),
        },
        Row {
            name: "model project DIR",
            kind: Kind::Npz,
            args: |b, g, o| {
                let d = model_dir(b, o);
                os(&[&"model", &"project", &d, &g.mesh, &"-o", &o.join("p.obj")])
            },
            named: Some(|_, o| o.join("model")),
        },
        Row {
            name: "model render DIR",
            kind: Kind::Npz,
            args: |b, _, o| {
                let d = model_dir(b, o);
                os(&[
                    &"model",
                    &"render",
                    &d,
                    &"-o",
                    &o.join("r.png"),
                    &"--size",
                    &"32",
                ])
            },
            named: Some(|_, o| o.join("model")),
        },
        Row {
            name: "export MESH",
            kind: Kind::Mesh,
            args: |b, g, o| os(&[&"export", &g.mesh, &b, &"--glb", &o.join("e.glb")]),
            named: None,
        },
        Row {
            name: "export --reference",
            kind: Kind::Mesh,
            args: |b, g, o| {
                os(&[
                    &"export",
                    &g.mesh,
                    &g.mesh2,
                    &"--reference",
                    &b,
                    &"--glb",
                    &o.join("e.glb"),
                ])
            },
            named: None,
        },
    ]
}

/// Files that are bad only for some rows (e.g. an image of the wrong size is fine as a
/// mask or a texture, which may have any size).
fn only_for(file: &str) -> Option<&'static [&'static str]> {
    match file {
        "wrong_size.png" => Some(&["flow FROM", "flow TO", "warp IMAGE"]),
        "wrong_size.flo" => Some(&["flow-eval EST", "flow-eval GT", "warp FLOW"]),
        _ => None,
    }
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/bad")
}

/// A textured 32² image with structure (so that flow and registration have work to do).
fn textured(w: usize, h: usize) -> Image {
    let mut img = Image::new(w, h, 3);
    for c in 0..3 {
        for y in 0..h {
            for x in 0..w {
                let v = 0.5 + 0.25 * ((x as f32 * 0.7 + c as f32).sin() + (y as f32 * 0.45).cos());
                img.data[(c * h + y) * w + x] = v.clamp(0.0, 1.0);
            }
        }
    }
    img
}

fn good_inputs(dir: &Path) -> Good {
    let image = dir.join("good.png");
    save_png(&textured(32, 32), &image).unwrap();
    let flo = dir.join("good.flo");
    uvtrack::flow::Flow::zeros(32, 32).write_flo(&flo).unwrap();
    // a textured 4×4-vertex grid over most of the UV square
    let mesh = dir.join("good.obj");
    let mut obj = String::from("mtllib good.mtl\n");
    let n = 4;
    for j in 0..n {
        for i in 0..n {
            let (u, v) = (i as f32 / (n - 1) as f32, j as f32 / (n - 1) as f32);
            obj += &format!(
                "v {u} {v} {}\nvt {} {}\n",
                0.1 * u * v,
                0.1 + 0.8 * u,
                0.1 + 0.8 * v
            );
        }
    }
    for j in 0..n - 1 {
        for i in 0..n - 1 {
            let id = |i: usize, j: usize| j * n + i + 1;
            let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
            obj += &format!("f {a}/{a} {b}/{b} {c}/{c}\nf {a}/{a} {c}/{c} {d}/{d}\n");
        }
    }
    std::fs::write(&mesh, &obj).unwrap();
    std::fs::write(dir.join("good.mtl"), "newmtl skin\nmap_Kd good.png\n").unwrap();
    // the second frame: every z lifted (same topology, other shape)
    let mesh2 = dir.join("good2.obj");
    let moved: String = obj
        .lines()
        .map(|l| match l.strip_prefix("v ") {
            Some(r) => {
                let c: Vec<f32> = r.split(' ').map(|x| x.parse().unwrap()).collect();
                format!("v {} {} {}\n", c[0], c[1] * 1.1, c[2] + 0.2 * c[0])
            }
            None => format!("{l}\n"),
        })
        .collect();
    std::fs::write(&mesh2, moved).unwrap();
    let model = dir.join("model");
    let o = Command::new(env!("CARGO_BIN_EXE_uvtrack"))
        .arg("model")
        .args([&mesh, &mesh2])
        .arg("--out")
        .arg(&model)
        .args(["--no-loo", "--quiet"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let landmarks = dir.join("good_landmarks.json");
    std::fs::write(
        &landmarks,
        r#"{"format":"uvtrack-landmarks","version":1,"landmarks":[{"name":"a","uv":[0.5,0.5]},{"name":"b","face":3,"bary":[0.2,0.3,0.5]}]}"#,
    )
    .unwrap();
    Good {
        image,
        flo,
        mesh,
        mesh2,
        model,
        landmarks,
    }
}

/// The bad files of `kind`: the corpus, and the run-time cases in `scratch`. Returns the
/// files and a note per skipped case.
fn bad_files(kind: Kind, scratch: &Path) -> (Vec<PathBuf>, Vec<String>) {
    let mut files: Vec<PathBuf> = std::fs::read_dir(root().join(kind.dir()))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let mut skipped = Vec::new();
    let ext = kind.ext();
    let d = scratch.join(kind.dir());
    std::fs::create_dir_all(&d).unwrap();
    files.push(d.join(format!("does_not_exist.{ext}")));
    let dir = d.join(format!("a_directory.{ext}"));
    std::fs::create_dir_all(&dir).unwrap();
    files.push(dir);
    #[cfg(unix)]
    {
        let fifo = d.join(format!("a_fifo.{ext}"));
        let made = Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .is_ok_and(|s| s.success());
        if made {
            files.push(fifo);
        } else {
            skipped.push(format!(
                "{}: mkfifo unavailable, FIFO case skipped",
                kind.dir()
            ));
        }
        use std::os::unix::fs::PermissionsExt;
        let locked = d.join(format!("unreadable.{ext}"));
        // a valid file of the kind, so that only the permission makes it bad
        match kind {
            Kind::Image => std::fs::copy(root().join("image/wrong_size.png"), &locked),
            Kind::Flo => std::fs::copy(root().join("flo/wrong_size.flo"), &locked),
            Kind::Mesh => std::fs::write(&locked, "v 0 0 0\n").map(|_| 0),
            Kind::Npz => std::fs::write(&locked, b"PK").map(|_| 0),
            Kind::Landmarks => std::fs::write(&locked, b"{\"landmarks\":[]}").map(|_| 0),
        }
        .unwrap();
        std::fs::set_permissions(&locked, std::fs::Permissions::from_mode(0o000)).unwrap();
        if std::fs::read(&locked).is_ok() {
            skipped.push(format!(
                "{}: running as root, chmod 000 does not stop reading: unreadable-file case skipped",
                kind.dir()
            ));
        } else {
            files.push(locked);
        }
    }
    (files, skipped)
}

fn run_with_timeout(args: &[OsString], limit: Duration) -> (Option<i32>, String, bool) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_uvtrack"))
        .args(args)
        .arg("--threads")
        .arg("1")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stderr = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut stderr, &mut s).ok();
        s
    });
    let t0 = Instant::now();
    let mut timed_out = false;
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > limit {
            timed_out = true;
            child.kill().ok();
            break child.wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    (status.code(), reader.join().unwrap(), timed_out)
}

#[test]
fn every_bad_file_through_every_subcommand_is_a_clean_error() {
    let tmp = tempfile::tempdir().unwrap();
    let good = good_inputs(tmp.path());
    // the good inputs pass every row (so a failure below is the bad file's doing)
    for row in rows() {
        let out = tmp.path().join("ok");
        std::fs::create_dir_all(&out).unwrap();
        let good_file = match row.kind {
            Kind::Image => good.image.clone(),
            Kind::Flo => good.flo.clone(),
            Kind::Mesh => good.mesh2.clone(),
            Kind::Npz => good.model.join("model.npz"),
            Kind::Landmarks => good.landmarks.clone(),
        };
        let args = (row.args)(&good_file, &good, &out);
        let (code, err, _) = run_with_timeout(&args, Duration::from_secs(60));
        assert_eq!(code, Some(0), "{}: good inputs fail: {err}", row.name);
    }
    let mut tried = 0;
    let mut failures = Vec::new();
    let mut files_seen = 0;
    let mut notes = Vec::new();
    for kind in [
        Kind::Image,
        Kind::Flo,
        Kind::Mesh,
        Kind::Npz,
        Kind::Landmarks,
    ] {
        let (files, skipped) = bad_files(kind, tmp.path());
        notes.extend(skipped);
        files_seen += files.len();
        for file in &files {
            let fname = file.file_name().unwrap().to_string_lossy().into_owned();
            for row in rows().iter().filter(|r| r.kind == kind) {
                if only_for(&fname).is_some_and(|only| !only.contains(&row.name)) {
                    continue;
                }
                let out = tmp.path().join(format!("out{tried}"));
                std::fs::create_dir_all(&out).unwrap();
                let args = (row.args)(file, &good, &out);
                let (code, err, timed_out) = run_with_timeout(&args, Duration::from_secs(60));
                tried += 1;
                let expected = match row.named {
                    Some(f) => f(file, &out),
                    None => file.clone(),
                };
                let named = err.contains(&expected.display().to_string());
                let ok = !timed_out
                    && code.is_some_and(|c| c != 0)
                    && named
                    && !err.contains("panicked");
                if !ok {
                    failures.push(format!(
                        "{} with {}: exit {code:?}{}{}\n    {}",
                        row.name,
                        file.display(),
                        if timed_out { ", TIMED OUT" } else { "" },
                        if named { "" } else { ", file not named" },
                        err.trim().replace('\n', "\n    ")
                    ));
                }
            }
        }
    }
    for n in &notes {
        println!("note: {n}");
    }
    let subcommands: std::collections::BTreeSet<&str> = rows()
        .iter()
        .map(|r| r.name.split(' ').next().unwrap())
        .collect();
    println!(
        "bad-input corpus: {files_seen} files × {} argument rows of {} subcommands ({}): {tried} runs, {} clean errors",
        rows().len(),
        subcommands.len(),
        subcommands.into_iter().collect::<Vec<_>>().join(", "),
        tried - failures.len()
    );
    assert!(
        failures.is_empty(),
        "{} of {tried} runs were not clean errors:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

/// Scans that are not of the reference's object, registered in release mode: another object
/// (a textured box) and a scan with almost no overlap (a skull cap) are refused with their
/// reason and exit 1; a blank texture is registered by geometry and flagged.
mod not_the_reference {
    use super::common::{meshes, positions, register_report as register};
    use uvtrack::image::Image;
    use uvtrack::mesh::{load_scan, write_obj, LoadOptions, Scan, ScanParts};

    /// A structured texture (so that a flow has something to follow).
    fn structured(w: usize, h: usize) -> Image {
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
            texture: Some(structured(512, 512)),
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
}
