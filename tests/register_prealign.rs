//! `uvtrack register --prealign/--lighting` through the binary: the fit is recorded in
//! report.json, the options run end to end, bad values are clean errors.

use std::path::Path;
use std::process::Command;
use uvtrack::register::truth::Truth;
mod common;
use common::sample;

fn register(out: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_uvtrack"))
        .args(["register", "--reference"])
        .arg(sample("neutral.obj"))
        .arg(sample("scan_04.glb"))
        .arg("--out")
        .arg(out)
        .args(["--quiet", "--resolution", "256"])
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn prealign_is_recorded_and_lighting_runs() {
    let dir = tempfile::tempdir().unwrap();
    let truth = Truth::read(&sample("truth.json")).unwrap();
    for (pre, lit) in [
        ("affine", "local-norm"),
        ("homography", "structure-texture"),
        ("none", "none"),
    ] {
        let out = dir.path().join(format!("{pre}_{lit}"));
        // the paper's path: the flow between the scans' own UV maps, which the
        // pre-alignment serves
        let o = register(
            &out,
            &["--prealign", pre, "--lighting", lit, "--uv-space", "scan"],
        );
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{pre} {lit}: {err}");
        let report: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
        assert_eq!(report["run"]["prealign"], pre);
        assert_eq!(report["run"]["lighting"], lit);
        let s = &report["scans"][0];
        if pre == "none" {
            assert!(s["prealign"].is_null());
        } else {
            let p = &s["prealign"];
            assert!(p["error"].is_null(), "{p}");
            let m = p["fit"]["matrix"].as_array().unwrap();
            assert_eq!(m.len(), 3);
            // a face UV map moves little between these scans: near the identity
            let a = |i: usize, j: usize| m[i][j].as_f64().unwrap();
            assert!(
                (a(0, 0) - 1.0).abs() < 0.1 && (a(1, 1) - 1.0).abs() < 0.1,
                "{p}"
            );
            assert!(a(0, 2).abs() < 20.0 && a(1, 2).abs() < 20.0, "{p}");
            assert_eq!(a(2, 2), 1.0);
            // the motion grows with the pyramid (translation, affine, then the model
            // asked for); a small map may hold too few levels to reach a homography
            let grown: Vec<&str> = if pre == "homography" {
                vec!["affine", "homography"]
            } else {
                vec![pre]
            };
            assert!(
                grown.contains(&p["fit"]["motion"].as_str().unwrap()),
                "{pre}: {p}"
            );
            assert!(p["seconds"].as_f64().unwrap() > 0.0);
        }
        // the registration still works at this low resolution (no-flow baseline: 8.5 mm)
        let reg = uvtrack::mesh::load_scan(
            &out.join("scan_04.obj"),
            &uvtrack::mesh::LoadOptions::geometry_only(),
        )
        .unwrap();
        let (vis, _) = truth.evaluate("scan_04", reg.positions()).unwrap();
        eprintln!("{pre} {lit}: visible mean {:.3} mm", vis.mean);
        assert!(vis.mean < 1.5, "{pre} {lit}: {}", vis.mean);
    }
    // the made registration space (the default) is aligned by the geometric fit: no
    // pre-alignment is fitted there, whatever --prealign says
    let out = dir.path().join("space");
    let o = register(&out, &["--prealign", "affine"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let s = &report["scans"][0];
    assert_eq!(s["uv_space"], "registration", "{s}");
    assert!(s["prealign"].is_null(), "{}", s["prealign"]);
}

#[test]
fn bad_option_values_are_clean_errors() {
    let dir = tempfile::tempdir().unwrap();
    for args in [["--prealign", "rigid"], ["--lighting", "retinex"]] {
        let o = register(dir.path(), &args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains(args[1]) && !err.contains("panicked"), "{err}");
    }
}
