//! `uvtrack register` with textures larger than the registration space (release mode): the
//! shipped sample's reference and jaw-open scan with their textures resampled to 2048²
//! register in a space at most 1024 wide, as accurately as at 1024², and the output
//! texture keeps the 2048² size.

use uvtrack::register::truth::Truth;
mod common;
use common::{positions, register_report, sample};

/// Copies `name`.obj and its .mtl from the shipped sample into `dir`, with its texture
/// resampled to `size`².
fn upscaled(name: &str, dir: &std::path::Path, size: u32) {
    std::fs::copy(
        sample(&format!("{name}.obj")),
        dir.join(format!("{name}.obj")),
    )
    .unwrap();
    std::fs::copy(
        sample(&format!("{name}.mtl")),
        dir.join(format!("{name}.mtl")),
    )
    .unwrap();
    let img = image::open(sample(&format!("{name}.jpg")))
        .unwrap()
        .to_rgb8();
    let big = image::imageops::resize(&img, size, size, image::imageops::FilterType::CatmullRom);
    big.save(dir.join(format!("{name}.jpg"))).unwrap();
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "registers UV maps of 2048² textures: run with cargo test --release"
)]
fn a_large_texture_registers_in_a_space_of_at_most_1024_and_keeps_its_output_size() {
    let truth = Truth::read(&sample("truth.json")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    for name in ["neutral", "scan_01"] {
        upscaled(name, dir.path(), 2048);
    }
    let out = dir.path().join("out");
    let (code, report) = register_report(
        &dir.path().join("neutral.obj"),
        &[dir.path().join("scan_01.obj")],
        &out,
    );
    assert_eq!(code, Some(0), "{report}");
    assert_eq!(report["run"]["width"], 1024, "{}", report["run"]);
    let tex = image::image_dimensions(out.join("scan_01.png")).unwrap();
    assert_eq!(
        tex,
        (2048, 2048),
        "the output texture keeps the reference texture's size"
    );
    let (vis, _) = truth
        .evaluate("scan_01", &positions(&out.join("scan_01.obj")))
        .unwrap();
    eprintln!(
        "2048² textures: visible mean {:.3} mm, p95 {:.3} mm",
        vis.mean, vis.p95
    );
    // measured 0.068 / 0.198 mm (0.070 / 0.200 with the 1024² textures; 0.090 / 0.249 with
    // a 2048-wide space): the bounds are about 1.5 times the measured error
    assert!(vis.mean <= 0.10, "mean vertex error {}", vis.mean);
    assert!(vis.p95 <= 0.30, "p95 vertex error {}", vis.p95);
    assert_eq!(report["scans"][0]["folds"], 0, "{}", report["scans"][0]);
}
