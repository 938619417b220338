//! `uvtrack register` through the binary: outputs, reports, failure of one scan, reruns,
//! and (release mode) accuracy on the shipped sample against its ground truth, with a scan
//! in binary glTF.

use uvtrack::register::truth::Truth;
mod common;
use common::{bin, sample};

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "registers 1024² UV maps: run with cargo test --release"
)]
fn register_sample_scan_writes_outputs_beats_baseline_and_survives_a_bad_scan() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    // a scan whose texture is missing: reported, the others go on, exit status 1
    let bad = dir.path().join("bad.obj");
    std::fs::copy(sample("scan_02.obj"), &bad).unwrap();
    // bad.obj refers to scan_02.mtl, which here names a texture that does not exist
    std::fs::write(
        dir.path().join("scan_02.mtl"),
        "newmtl skin\nmap_Kd missing.jpg\n",
    )
    .unwrap();
    let o = bin()
        .args(["register", "--reference"])
        .arg(sample("neutral.obj"))
        .arg(sample("scan_04.glb"))
        .arg(&bad)
        .arg("--out")
        .arg(&out)
        .arg("--quiet")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    for f in [
        "scan_04.obj",
        "scan_04.mtl",
        "scan_04.png",
        "scan_04.flo",
        "report.json",
        "report.html",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    assert!(!out.join("bad.obj").exists());
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let scans = report["scans"].as_array().unwrap();
    assert_eq!(scans[0]["status"], "ok");
    assert_eq!(scans[1]["status"], "failed");
    // automatic sparse matches are on by default (about a thousand at 1024²)
    assert!(scans[0]["matches"].as_u64().unwrap() > 100, "{}", scans[0]);
    assert!(scans[1]["error"].as_str().unwrap().contains("missing.jpg"));
    assert!(
        scans[0]["after"]["ncc"].as_f64().unwrap() > scans[0]["before"]["ncc"].as_f64().unwrap()
    );
    // vertex i of the output is reference vertex i: same count, same faces
    let reg = uvtrack::mesh::load_scan(
        &out.join("scan_04.obj"),
        &uvtrack::mesh::LoadOptions::geometry_only(),
    )
    .unwrap();
    let refm = uvtrack::mesh::load_scan(
        &sample("neutral.obj"),
        &uvtrack::mesh::LoadOptions::geometry_only(),
    )
    .unwrap();
    assert_eq!(reg.positions().len(), refm.positions().len());
    assert_eq!(reg.tris(), refm.tris());
    // accuracy against ground truth, far below the no-flow baseline (8.5 mm mean on scan_04;
    // measured 0.26 mm mean, 0.77 mm p95 over its visible vertices)
    let truth = Truth::read(&sample("truth.json")).unwrap();
    let (vis, _) = truth.evaluate("scan_04", reg.positions()).unwrap();
    eprintln!("scan_04: mean {:.3} mm, p95 {:.3} mm", vis.mean, vis.p95);
    assert!(vis.mean < 0.35, "mean vertex error {}", vis.mean);
    assert!(vis.p95 < 1.0, "p95 vertex error {}", vis.p95);
    // a rerun skips the finished scan
    let o = bin()
        .args(["register", "--reference"])
        .arg(sample("neutral.obj"))
        .arg(sample("scan_04.glb"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("skipped"));
}

#[test]
fn register_bad_arguments_are_clean_errors() {
    let dir = tempfile::tempdir().unwrap();
    let o = bin()
        .args([
            "register",
            "--reference",
            "/no/such/ref.obj",
            "x.obj",
            "--out",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2));
    assert!(err.contains("/no/such/ref.obj"), "{err}");
    let o = bin()
        .args(["register", "--reference"])
        .arg(sample("neutral.obj"))
        .arg(sample("scan_01.obj"))
        .args(["--shard", "3/2", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("shard"));
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "registers 1024² UV maps: run with cargo test --release"
)]
fn tracked_and_chain_modes_register_a_two_scan_sequence() {
    let truth = Truth::read(&sample("truth.json")).unwrap();
    for (mode, bound) in [("tracked", 0.45), ("chain", 0.8)] {
        let dir = tempfile::tempdir().unwrap();
        let o = bin()
            .args(["register", "--quiet", "--mode", mode, "--reference"])
            .arg(sample("neutral.obj"))
            .arg(sample("scan_04.glb"))
            .arg(sample("scan_05.glb"))
            .arg("--out")
            .arg(dir.path())
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{mode}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        for name in ["scan_04", "scan_05"] {
            let reg = uvtrack::mesh::load_scan(
                &dir.path().join(format!("{name}.obj")),
                &uvtrack::mesh::LoadOptions::geometry_only(),
            )
            .unwrap();
            let (vis, _) = truth.evaluate(name, reg.positions()).unwrap();
            eprintln!("{mode} {name}: mean {:.3} mm", vis.mean);
            assert!(vis.mean < bound, "{mode} {name}: mean {}", vis.mean);
        }
    }
}

/// The shipped sample's scans, in order.
const SAMPLE_SCANS: [&str; 5] = ["scan_01", "scan_02", "scan_03", "scan_04", "scan_05"];

/// `register --quiet ARGS --reference neutral.obj SCANS… --out OUT` on the whole shipped
/// sample, which must succeed: the scans' files and the parsed report.json.
fn register_whole_sample(
    truth: &Truth,
    args: &[&str],
    out: &std::path::Path,
) -> (Vec<std::path::PathBuf>, serde_json::Value) {
    let files = truth.scan_files(&sample(""));
    assert_eq!(files.len(), SAMPLE_SCANS.len());
    let o = bin()
        .args(["register", "--quiet"])
        .args(args)
        .arg("--reference")
        .arg(sample("neutral.obj"))
        .args(&files)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    (files, report)
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "registers 1024² UV maps: run with cargo test --release"
)]
fn the_whole_sample_meets_the_accuracy_bounds_far_below_the_no_flow_baseline() {
    use uvtrack::flow::{Flow, Method};
    use uvtrack::register::{PreparedReference, PreparedScan, RegisterConfig};
    let truth = Truth::read(&sample("truth.json")).unwrap();
    let names = SAMPLE_SCANS;
    let dir = tempfile::tempdir().unwrap();
    let (files, report) = register_whole_sample(&truth, &[], dir.path());
    // the no-flow baseline: each reference vertex's own UV point looked up in the scan
    let cfg = RegisterConfig::new(Method::Laplacian);
    let r = PreparedReference::new(&sample("neutral.obj"), &cfg).unwrap();
    let (mut mean, mut p95, mut base_mean, mut folds) = (0.0, 0.0, 0.0, 0usize);
    let (mut low, mut high) = ((0.0f64, 0usize), (0.0f64, 0usize));
    for (k, (name, file)) in names.iter().zip(&files).enumerate() {
        let reg = uvtrack::mesh::load_scan(
            &dir.path().join(format!("{name}.obj")),
            &uvtrack::mesh::LoadOptions::geometry_only(),
        )
        .unwrap();
        let (vis, _) = truth.evaluate(name, reg.positions()).unwrap();
        // the per-vertex confidence written beside the OBJ, against the true error
        let conf =
            uvtrack::model::npz::read_npy(&dir.path().join(format!("{name}.confidence.npy")))
                .unwrap()
                .to_f32()
                .unwrap();
        assert_eq!(conf.len(), reg.positions().len());
        let t = &truth.scans[*name];
        for (i, p) in reg.positions().iter().enumerate() {
            if truth.visible[*name][i] == 0 {
                continue;
            }
            let e = (0..3).map(|c| (p[c] - t[i][c]).powi(2)).sum::<f32>().sqrt() as f64;
            let g = if conf[i] < 0.5 { &mut low } else { &mut high };
            g.0 += e;
            g.1 += 1;
        }
        let scan = uvtrack::register::load_textured(file, u64::MAX).unwrap();
        let t = PreparedScan::new(scan, r.width, r.height).unwrap();
        let none = r.resample(&t, &Flow::zeros(r.width, r.height)).unwrap();
        let (base, _) = truth.evaluate(name, &none.positions).unwrap();
        let f = report["scans"][k]["folds"].as_u64().unwrap() as usize;
        eprintln!(
            "{name}: mean {:.3} mm, p95 {:.3} mm (no flow {:.3} / {:.3}), folds {f}",
            vis.mean, vis.p95, base.mean, base.p95
        );
        assert!(
            vis.mean < base.mean / 10.0,
            "{name}: {} vs no flow {}",
            vis.mean,
            base.mean
        );
        mean += vis.mean / names.len() as f64;
        p95 += vis.p95 / names.len() as f64;
        base_mean += base.mean / names.len() as f64;
        folds += f;
    }
    eprintln!(
        "sample: mean {mean:.3} mm, p95 {p95:.3} mm, no flow {base_mean:.3} mm, folds {folds}"
    );
    // measured 0.277 / 0.794 mm (no flow 8.1 mm) with no folds (3 under the jaw-open scan's
    // lower lip before the max-min untangling)
    assert!(mean <= 0.3, "mean vertex error {mean}");
    assert!(p95 <= 1.0, "p95 vertex error {p95}");
    assert_eq!(folds, 0, "folds");
    // confidence flags the worse vertices: measured 0.124 mm true error below 0.5 (4,654
    // visible vertices) against 0.075 mm at or above it (22,474), 1.65 times. (It was 1.17 against
    // 0.18 mm when the fit stood alone where the flow is not followed; now those vertices
    // take the flow's correction carried in from around them, and keep confidence 0.)
    let (lm, hm) = (low.0 / low.1.max(1) as f64, high.0 / high.1.max(1) as f64);
    eprintln!(
        "confidence < 0.5: {} vertices, {lm:.3} mm; ≥ 0.5: {} vertices, {hm:.3} mm",
        low.1, high.1
    );
    assert!(low.1 > 100 && high.1 > 4 * low.1, "{} / {}", low.1, high.1);
    assert!(lm > 1.4 * hm, "low-confidence error {lm} vs high {hm}");
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "registers 1024² UV maps: run with cargo test --release"
)]
fn the_fast_preset_stays_within_twice_the_default_error() {
    let truth = Truth::read(&sample("truth.json")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let truth_path = sample("truth.json");
    let (_, report) = register_whole_sample(
        &truth,
        &["--preset", "fast", "--truth", truth_path.to_str().unwrap()],
        dir.path(),
    );
    assert_eq!(report["run"]["preset"], "fast", "{}", report["run"]);
    let (mut mean, mut p95, mut folds) = (0.0, 0.0, 0u64);
    for (k, name) in SAMPLE_SCANS.iter().enumerate() {
        let reg = uvtrack::mesh::load_scan(
            &dir.path().join(format!("{name}.obj")),
            &uvtrack::mesh::LoadOptions::geometry_only(),
        )
        .unwrap();
        let (vis, _) = truth.evaluate(name, reg.positions()).unwrap();
        mean += vis.mean / SAMPLE_SCANS.len() as f64;
        p95 += vis.p95 / SAMPLE_SCANS.len() as f64;
        folds += report["scans"][k]["folds"].as_u64().unwrap();
    }
    eprintln!("fast preset: visible mean {mean:.3} mm, p95 {p95:.3} mm, folds {folds}");
    // the report's figures against the truth (--truth) are the ones computed here from
    // the written meshes
    let t = &report["run"]["truth"];
    assert_eq!(
        t["scans"].as_array().unwrap().len(),
        SAMPLE_SCANS.len(),
        "{t}"
    );
    assert_eq!(t["units"], "mm");
    let close = |k: &str, v: f64| (t[k].as_f64().unwrap() - v).abs() < 1e-4;
    assert!(
        close("visible_mean", mean) && close("visible_p95", p95),
        "{t}"
    );
    // measured 0.090 / 0.293 mm (mean per scan) against the default's 0.083 / 0.259: the
    // bounds are twice the default's measured error
    assert!(mean <= 0.17, "mean vertex error {mean}");
    assert!(p95 <= 0.52, "p95 vertex error {p95}");
    assert_eq!(folds, 0, "folds");
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "registers UV maps: run with cargo test --release"
)]
fn temporal_smoothing_writes_smoothed_meshes_that_share_the_textures() {
    let dir = tempfile::tempdir().unwrap();
    let truth = Truth::read(&sample("truth.json")).unwrap();
    // five scans: a quadratic through three frames would fit them exactly
    let names = SAMPLE_SCANS;
    let args = ["--resolution", "256", "--temporal-smooth", "1.0"];
    let (_, report) = register_whole_sample(&truth, &args, dir.path());
    for (k, name) in names.iter().enumerate() {
        let raw = uvtrack::mesh::load_scan(
            &dir.path().join(format!("{name}.obj")),
            &uvtrack::mesh::LoadOptions::geometry_only(),
        )
        .unwrap();
        // the smoothed mesh loads with its texture: the registered scan's PNG
        let sm = uvtrack::mesh::load_scan(
            &dir.path().join("smoothed").join(format!("{name}.obj")),
            &uvtrack::mesh::LoadOptions::default(),
        )
        .unwrap();
        assert_eq!(sm.positions().len(), raw.positions().len());
        assert_eq!(sm.tris(), raw.tris());
        assert!(sm.texture().is_some());
        let mtl = std::fs::read_to_string(dir.path().join(format!("smoothed/{name}.mtl"))).unwrap();
        assert!(mtl.contains(&format!("map_Kd ../{name}.png")), "{mtl}");
        assert!(!dir.path().join(format!("smoothed/{name}.png")).exists());
        // the scans are different expressions, not a smooth sequence: the smoothing moves
        // vertices, by less than the expression changes between them
        let s = &report["scans"][k];
        let mean = s["smoothing_change_mean"].as_f64().unwrap();
        assert!(mean > 0.0 && mean < 5.0, "{name}: {mean}");
        assert!(s["smoothed_output"].as_str().unwrap().ends_with(".obj"));
        assert!(s["confidence"]["mean"].as_f64().unwrap() > 0.3);
        let (vis, _) = truth.evaluate(name, sm.positions()).unwrap();
        assert!(vis.mean.is_finite());
    }
    // --temporal-smooth cannot be sharded, and σ must be positive
    for bad in [
        vec!["--temporal-smooth", "1", "--shard", "0/2"],
        vec!["--temporal-smooth=0"],
    ] {
        let o = bin()
            .args(["register", "--quiet", "--reference"])
            .arg(sample("neutral.obj"))
            .arg(sample("scan_01.obj"))
            .arg("--out")
            .arg(dir.path().join("bad"))
            .args(&bad)
            .output()
            .unwrap();
        assert!(!o.status.success());
        assert!(String::from_utf8_lossy(&o.stderr).contains("--temporal-smooth"));
    }
}

#[test]
fn no_matches_flag_turns_the_sparse_matches_off() {
    let dir = tempfile::tempdir().unwrap();
    let mut counts = Vec::new();
    for flag in [None, Some("--no-matches")] {
        let out = dir.path().join(flag.unwrap_or("default"));
        let mut c = bin();
        c.args(["register", "--quiet", "--resolution", "256", "--reference"])
            .arg(sample("neutral.obj"))
            .arg(sample("scan_03.obj"))
            .arg("--out")
            .arg(&out);
        if let Some(f) = flag {
            c.arg(f);
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let report: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
        counts.push(report["scans"][0]["matches"].as_u64().unwrap());
    }
    assert!(counts[0] > 10, "default run used {} matches", counts[0]);
    assert_eq!(counts[1], 0);
}

#[test]
fn flow_to_with_counts_extra_matches_and_names_a_bad_one() {
    use uvtrack::flow::{Match, Method};
    use uvtrack::register::{load_textured, PreparedReference, PreparedScan, RegisterConfig};
    let mut cfg = RegisterConfig::new(Method::Laplacian);
    cfg.resolution = Some(128);
    cfg.matches = false;
    let r = PreparedReference::new(&sample("neutral.obj"), &cfg).unwrap();
    let t = PreparedScan::new(
        load_textured(&sample("scan_03.obj"), u64::MAX).unwrap(),
        r.width,
        r.height,
    )
    .unwrap();
    let good = Match {
        from: [60.0, 70.0],
        to: [61.0, 70.5],
        weight: 1.0,
    };
    let zero = Match {
        weight: 0.0,
        ..good
    };
    let (_, n) = r.flow_to_with(&t, None, &[good, zero, good]).unwrap();
    assert_eq!(n.matches, 2, "weight-0 matches are not counted");
    let bad = Match {
        to: [f32::NAN, 3.0],
        ..good
    };
    let e = r
        .flow_to_with(&t, None, &[good, bad])
        .unwrap_err()
        .to_string();
    assert!(e.contains("extra match 1"), "{e}");
}
