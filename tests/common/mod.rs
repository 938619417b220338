//! Helpers shared by the integration tests (each test binary uses some of them).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// A file of the shipped sample (`meshes/sample/NAME`; "" for the folder).
pub fn sample(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("meshes/sample")
        .join(name)
}

/// The `uvtrack` binary built for the tests.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_uvtrack"))
}

/// A file of a shipped mesh set (`meshes/SET/NAME`).
pub fn meshes(set: &str, name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("meshes")
        .join(set)
        .join(name)
}

/// The vertex positions of a mesh file.
pub fn positions(p: &Path) -> Vec<[f32; 3]> {
    uvtrack::mesh::load_scan(p, &uvtrack::mesh::LoadOptions::geometry_only())
        .unwrap()
        .positions()
        .to_vec()
}

/// Registers `scans` to `reference` into `out`; returns the exit code and report.json.
pub fn register_report(
    reference: &Path,
    scans: &[PathBuf],
    out: &Path,
) -> (Option<i32>, serde_json::Value) {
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
