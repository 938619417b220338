//! `uvtrack register --landmarks` through the binary: landmark files of the three forms,
//! pairing by name, the report's landmark figures, and bad landmark files (a clear error
//! naming the file and the landmark; a bad scan file fails that scan only).

use std::path::{Path, PathBuf};
use uvtrack::register::truth::Truth;
mod common;
use common::{bin, sample};

/// Reference landmarks at some visible reference vertices (as `face` + `bary` on a triangle
/// that uses the vertex), and the scan's at their true positions on the scan (`position`).
fn write_landmarks(dir: &Path, scan: &str) -> (PathBuf, PathBuf, Vec<String>) {
    let truth = Truth::read(&sample("truth.json")).unwrap();
    let neutral = uvtrack::mesh::load_scan(
        &sample("neutral.obj"),
        &uvtrack::mesh::LoadOptions::geometry_only(),
    )
    .unwrap();
    let vis = &truth.visible[scan];
    let t = &truth.scans[scan];
    let mut refs = Vec::new();
    let mut scans = Vec::new();
    let mut names = Vec::new();
    let step = neutral.tris().len() / 40;
    for (f, tri) in neutral.tris().iter().enumerate().step_by(step) {
        let v = tri[0] as usize;
        if vis[v] == 0 {
            continue;
        }
        let name = format!("lm_{f}");
        refs.push(serde_json::json!({"name": name, "face": f, "bary": [1.0, 0.0, 0.0]}));
        scans.push(serde_json::json!({"name": name, "position": t[v]}));
        names.push(name);
    }
    // one name only in the scan's file: skipped, reported as unpaired
    scans.push(serde_json::json!({"name": "only_in_scan", "position": t[0]}));
    let r = dir.join("neutral.landmarks.json");
    std::fs::write(
        &r,
        serde_json::to_vec(
            &serde_json::json!({"format": "uvtrack-landmarks", "version": 1, "landmarks": refs}),
        )
        .unwrap(),
    )
    .unwrap();
    let lm_dir = dir.join("lm");
    std::fs::create_dir_all(&lm_dir).unwrap();
    let s = lm_dir.join(format!("{scan}.landmarks.json"));
    std::fs::write(
        &s,
        serde_json::to_vec(&serde_json::json!({"landmarks": scans, "max_snap": 1.0})).unwrap(),
    )
    .unwrap();
    (r, lm_dir, names)
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "registers UV maps: run with cargo test --release"
)]
fn landmarks_are_paired_used_and_reported() {
    let dir = tempfile::tempdir().unwrap();
    let (r, lm_dir, names) = write_landmarks(dir.path(), "scan_04");
    assert!(names.len() >= 10, "{}", names.len());
    let out = dir.path().join("out");
    let o = bin()
        .args(["register", "--quiet", "--resolution", "256", "--reference"])
        .arg(sample("neutral.obj"))
        .arg(sample("scan_04.glb"))
        .arg("--landmarks")
        .arg(&r)
        .arg("--scan-landmarks")
        .arg(&lm_dir)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let lm = &report["scans"][0]["landmarks"];
    assert_eq!(lm["pairs"].as_u64().unwrap() as usize, names.len());
    assert_eq!(lm["unpaired"], serde_json::json!(["only_in_scan"]));
    // the registered reference landmarks land near the true points (256² map)
    let e = lm["error_mean"].as_f64().unwrap();
    assert!(e < 1.5, "landmark error {e} mm");
}

/// `register` at 64² of the sample reference with `scans`, the reference landmark file
/// `landmarks`, optionally `--scan-landmarks DIR`, into `out`: (exit code, stderr).
fn register_small(
    scans: &[&str],
    landmarks: &Path,
    scan_dir: Option<&Path>,
    out: &Path,
) -> (Option<i32>, String) {
    let mut c = bin();
    c.args([
        "register",
        "--resolution",
        "64",
        "--no-confidence",
        "--reference",
    ])
    .arg(sample("neutral.obj"));
    for s in scans {
        c.arg(sample(s));
    }
    c.arg("--landmarks").arg(landmarks);
    if let Some(d) = scan_dir {
        c.arg("--scan-landmarks").arg(d);
    }
    let o = c.arg("--out").arg(out).output().unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn bad_landmark_files_name_the_file_and_the_landmark() {
    let dir = tempfile::tempdir().unwrap();
    let good_ref = dir.path().join("ref.json");
    std::fs::write(
        &good_ref,
        r#"{"landmarks":[{"name":"a","face":0,"bary":[1,0,0]}]}"#,
    )
    .unwrap();
    let cases = [
        (
            r#"{"landmarks":[{"name":"nose_tip","face":0,"bary":[0.2,0.2,0.2]}]}"#,
            "\"nose_tip\"",
        ),
        (
            r#"{"landmarks":[{"name":"chin","face":99999999,"bary":[1,0,0]}]}"#,
            "\"chin\"",
        ),
        (
            r#"{"landmarks":[{"name":"brow","position":[1e6,0,0]}]}"#,
            "\"brow\"",
        ),
        (
            r#"{"landmarks":[{"name":"lip","uv":[3.5,3.5]}]}"#,
            "\"lip\"",
        ),
        (
            r#"{"landmarks":[{"name":"x","uv":[0.5,0.5]},{"name":"x","uv":[0.5,0.5]}]}"#,
            "\"x\"",
        ),
        (r#"{"landmarks":[{"name":"eye"#, "JSON"),
    ];
    for (text, want) in cases {
        // as the reference's file: the run stops before any scan, exit status non-zero
        let bad = dir.path().join("bad.json");
        std::fs::write(&bad, text).unwrap();
        let out = dir.path().join("out_ref");
        let (code, err) = register_small(&["scan_04.glb"], &bad, None, &out);
        assert!(code.is_some_and(|c| c != 0), "{text}");
        assert!(
            err.contains("bad.json") && err.contains(want),
            "{text}: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
        assert!(!out.join("scan_04.obj").exists());
    }
    // a bad scan file fails that scan, the other scan is registered, exit status 1
    let lm_dir = dir.path().join("lm");
    std::fs::create_dir_all(&lm_dir).unwrap();
    std::fs::write(
        lm_dir.join("scan_04.landmarks.json"),
        r#"{"landmarks":[{"name":"a","face":0,"bary":[0.5,0.6,0.1]}]}"#,
    )
    .unwrap();
    // a frame without landmarks has an empty list (a missing file is an error)
    std::fs::write(lm_dir.join("scan_05.landmarks.json"), r#"{"landmarks":[]}"#).unwrap();
    let out = dir.path().join("out_scan");
    let (code, err) = register_small(
        &["scan_04.glb", "scan_05.glb"],
        &good_ref,
        Some(&lm_dir),
        &out,
    );
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("scan_04.landmarks.json") && err.contains("\"a\""),
        "{err}"
    );
    assert!(!out.join("scan_04.obj").exists());
    assert!(out.join("scan_05.obj").exists(), "{err}");
    // a scan without a landmark file fails with a message naming the file it looked for
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let (code, err) = register_small(
        &["scan_04.glb"],
        &good_ref,
        Some(&empty),
        &dir.path().join("out_missing"),
    );
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("empty/scan_04.landmarks.json") && err.contains("no such landmark file"),
        "{err}"
    );
}
