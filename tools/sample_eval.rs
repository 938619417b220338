//! Registration accuracy on the shipped sample against its ground truth, for methods and
//! modes, with the no-flow baseline: `cargo run --release --example sample_eval`.
//! Prints the Markdown table of docs/results.md.

use std::path::{Path, PathBuf};
use std::time::Instant;
use uvtrack::flow::{Flow, Method};
use uvtrack::register::sequence::{register_sequence, SequenceOptions};
use uvtrack::register::truth::Truth;
use uvtrack::register::{Mode, PreparedReference, PreparedScan, RegisterConfig};

fn main() -> anyhow::Result<()> {
    let dir_s = std::env::var("UVT_SAMPLE_DIR").unwrap_or_else(|_| "meshes/sample".into());
    let dir = Path::new(&dir_s);
    let truth = Truth::read(&dir.join("truth.json"))?;
    let scans: Vec<PathBuf> = truth.scan_files(dir);
    // arguments: `x` = laplacian direct only; `landmarks` = use the sample's landmark files
    // (neutral.landmarks.json and <scan>.landmarks.json beside the scans)
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let landmarks = args.iter().any(|a| a == "landmarks");
    args.retain(|a| a != "landmarks");
    let runs: Vec<(Method, Mode)> = if args.is_empty() {
        vec![
            (Method::Laplacian, Mode::Direct),
            (Method::Brox, Mode::Direct),
            (Method::Hs, Mode::Direct),
            (Method::Laplacian, Mode::Tracked),
            (Method::Laplacian, Mode::Chain),
        ]
    } else {
        vec![(Method::Laplacian, Mode::Direct)]
    };
    // The face region: visible reference vertices within FACE_RADIUS_MM of the nose tip (the
    // front-most neutral vertex, +z is forward in the sample).
    const FACE_RADIUS_MM: f32 = 90.0;
    let neutral = uvtrack::mesh::load_scan(
        &dir.join("neutral.obj"),
        &uvtrack::mesh::LoadOptions::geometry_only(),
    )?;
    let nose = *neutral
        .positions()
        .iter()
        .max_by(|a, b| a[2].total_cmp(&b[2]))
        .ok_or_else(|| anyhow::anyhow!("empty reference"))?;
    let face: Vec<bool> = neutral
        .positions()
        .iter()
        .map(|p| {
            ((p[0] - nose[0]).powi(2) + (p[1] - nose[1]).powi(2) + (p[2] - nose[2]).powi(2)).sqrt()
                < FACE_RADIUS_MM
        })
        .collect();
    let face_err = |name: &str, pos: &[[f32; 3]]| -> anyhow::Result<(f64, f64)> {
        let t = &truth.scans[name];
        let vis = &truth.visible[name];
        let valid: Vec<bool> = (0..t.len()).map(|i| face[i] && vis[i] != 0).collect();
        let e = uvtrack::register::vertex_error(pos, t, Some(&valid));
        Ok((e.mean, e.p95))
    };
    println!("| method | mode | face: mean (mm) | face: p95 (mm) | visible: mean (mm) | visible: p95 (mm) | all: mean (mm) | folds (corners in the scan's charts, corners visible) | s / scan |");
    println!("|---|---|---|---|---|---|---|---|---|");
    // no-flow baseline
    {
        let cfg = RegisterConfig::new(Method::Laplacian);
        let r = PreparedReference::new(&dir.join("neutral.obj"), &cfg)?;
        let (mut m, mut p, mut a, mut fm, mut fp) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for s in &scans {
            let scan = uvtrack::register::load_textured(s, u64::MAX)?;
            let t = PreparedScan::new(scan, r.width, r.height)?;
            let reg = r.resample(&t, &Flow::zeros(r.width, r.height))?;
            let name = s.file_stem().unwrap().to_string_lossy().into_owned();
            let (vis, all) = truth.evaluate(&name, &reg.positions)?;
            let (f1, f2) = face_err(&name, &reg.positions)?;
            m += vis.mean;
            p += vis.p95;
            a += all.mean;
            fm += f1;
            fp += f2;
        }
        let n = scans.len() as f64;
        println!(
            "| no flow | – | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | – | – |",
            fm / n,
            fp / n,
            m / n,
            p / n,
            a / n
        );
    }
    for (method, mode) in runs {
        let out = std::env::temp_dir().join(format!(
            "uvtrack_eval_{}_{:?}_{}",
            method.name(),
            mode,
            std::process::id()
        ));
        let mut cfg = RegisterConfig::new(method);
        // tuning overrides (documented in README: UVT_ALPHA, UVT_ZETA, UVT_GAMMA)
        if let Ok(v) = std::env::var("UVT_ALPHA") {
            cfg.flow.variational.alpha = v.parse()?;
        }
        if let Ok(v) = std::env::var("UVT_ZETA") {
            cfg.flow.variational.zeta = v.parse()?;
        }
        if let Ok(v) = std::env::var("UVT_WARPS") {
            cfg.flow.variational.warps = v.parse()?;
        }
        if let Ok(v) = std::env::var("UVT_SOR") {
            cfg.flow.variational.sor_iters = v.parse()?;
        }
        if let Ok(v) = std::env::var("UVT_MESH_LEVELS") {
            cfg.flow.variational.mesh_levels = v.parse()?;
        }
        if let Ok(v) = std::env::var("UVT_PRE") {
            cfg.flow.variational.presmooth = v.parse()?;
        }
        if let Ok(v) = std::env::var("UVT_NORM") {
            cfg.flow.variational.normalise = v.parse()?;
        }
        if let Ok(v) = std::env::var("UVT_GAMMA") {
            cfg.flow.variational.gamma = v.parse()?;
        }
        // pre-alignment and lighting (none|translation|affine|homography;
        // none|structure-texture|local-norm)
        if let Ok(v) = std::env::var("UVT_PREALIGN") {
            use clap::ValueEnum;
            cfg.prealign = match v.as_str() {
                "none" => None,
                m => Some(
                    uvtrack::flow::parametric::Motion::from_str(m, true)
                        .map_err(|e| anyhow::anyhow!("UVT_PREALIGN: {e}"))?,
                ),
            };
        }
        if let Ok(v) = std::env::var("UVT_LIGHTING") {
            use clap::ValueEnum;
            cfg.lighting = uvtrack::image::Lighting::from_str(&v, true)
                .map_err(|e| anyhow::anyhow!("UVT_LIGHTING: {e}"))?;
        }
        if let (Ok(v), Some(c)) = (std::env::var("UVT_BSCALE"), cfg.confidence.as_mut()) {
            c.backward_scale = v.parse()?;
        }
        if let Ok(v) = std::env::var("UVT_LMW") {
            cfg.landmark_weight = v.parse()?;
        }
        if let Ok(v) = std::env::var("UVT_MATCHES") {
            cfg.matches = v != "0";
        }
        if let Ok(v) = std::env::var("UVT_SEAM") {
            cfg.seam_continuation = v != "0";
        }
        if let Ok(v) = std::env::var("UVT_BETA") {
            cfg.flow.variational.match_weight = v.parse()?;
        }
        if let Ok(v) = std::env::var("UVT_MRAD") {
            cfg.flow.variational.match_radius = v.parse()?;
        }
        if let Ok(v) = std::env::var("UVT_FCELL") {
            cfg.features.cell = v.parse()?;
        }
        if let Ok(v) = std::env::var("UVT_FRATIO") {
            cfg.features.ratio = v.parse()?;
        }
        if let Ok(v) = std::env::var("UVT_FOCTAVES") {
            cfg.features.octaves = v.parse()?;
        }
        if let Ok(v) = std::env::var("UVT_MEPS") {
            cfg.flow.variational.match_epsilon = v.parse()?;
        }
        // where the flow runs: UVT_UVSPACE=auto|scan|registration|geometry (geometry: the
        // fit alone), UVT_LAYOUT=own|cylindrical (the registration space's layout)
        if let Ok(v) = std::env::var("UVT_UVSPACE") {
            cfg.uv_space = match v.as_str() {
                "auto" => uvtrack::register::UvSpace::Auto,
                "scan" => uvtrack::register::UvSpace::Scan,
                "registration" => uvtrack::register::UvSpace::Registration,
                "geometry" => {
                    cfg.geometry_only = true;
                    uvtrack::register::UvSpace::Auto
                }
                o => anyhow::bail!("UVT_UVSPACE={o}: auto, scan, registration or geometry"),
            };
        }
        if let Ok(v) = std::env::var("UVT_LAYOUT") {
            cfg.space_layout = match v.as_str() {
                "own" => Some(uvtrack::register::space::SpaceKind::Own),
                "cylindrical" => Some(uvtrack::register::space::SpaceKind::Cylindrical),
                o => anyhow::bail!("UVT_LAYOUT={o}: own or cylindrical"),
            };
        }
        let r = uvtrack::register::reference::Registration::new(&dir.join("neutral.obj"), &cfg)?;
        let opts = SequenceOptions {
            mode,
            out_dir: out.clone(),
            force: true,
            shard: None,
            picture_size: 256,
            temporal: None,
            landmarks: landmarks.then(|| uvtrack::register::sequence::LandmarkInputs {
                reference: dir.join("neutral.landmarks.json"),
                scan_dir: None,
            }),
        };
        let t = Instant::now();
        let res = register_sequence(&r, &scans, &opts, &mut |_| {})?;
        let secs = t.elapsed().as_secs_f64() / scans.len() as f64;
        let (mut m, mut p, mut a, mut fm, mut fp, mut folds) = (0.0, 0.0, 0.0, 0.0, 0.0, 0);
        let mut vis_folds = 0usize;
        let mut chart_folds = 0usize;
        for x in &res {
            let pos = x
                .positions
                .as_ref()
                .ok_or_else(|| anyhow::anyhow!("{} failed: {:?}", x.name, x.error))?;
            let (vis, all) = truth.evaluate(&x.name, pos)?;
            let (f1, f2) = face_err(&x.name, pos)?;
            if let Some(p) = &x.prealign {
                eprintln!(
                    "  prealign {:.3} s: {:?} {}",
                    p.seconds,
                    p.fit.as_ref().map(|f| (f.matrix, f.iterations, f.inliers)),
                    p.error.as_deref().unwrap_or("")
                );
            }
            eprintln!(
                "{} {:?} {}: face {:.3}/{:.3}, visible mean {:.3} p95 {:.3} (all {:.3} p95 {:.3}) folds {} matches {} uv {} fallback {} ({:.2} s: geometry {:.2}, flow {:.2})",
                method.name(),
                mode,
                x.name,
                f1,
                f2,
                vis.mean,
                vis.p95,
                all.mean,
                all.p95,
                x.folds,
                x.matches,
                x.uv_space,
                x.geometric_fallback,
                x.seconds,
                x.geometry_seconds,
                x.flow_seconds
            );
            m += vis.mean;
            p += vis.p95;
            a += all.mean;
            fm += f1;
            fp += f2;
            folds += x.folds;
            chart_folds += x.folds_in_charts;
            // folds whose three corners are visible in the reference and the scan
            let vis = &truth.visible[&x.name];
            let tris = neutral.tris();
            vis_folds += x
                .fold_faces
                .iter()
                .filter(|&&f| tris[f as usize].iter().all(|&v| vis[v as usize] != 0))
                .count();
        }
        // confidence against true error over the visible vertices of every scan
        let (mut lo, mut hi) = ((0.0f64, 0usize), (0.0f64, 0usize));
        for x in &res {
            let (Some(pos), Some(conf)) = (&x.positions, &x.vertex_confidence) else {
                continue;
            };
            let t = &truth.scans[&x.name];
            let vis = &truth.visible[&x.name];
            for i in 0..t.len() {
                if vis[i] == 0 {
                    continue;
                }
                let e = ((pos[i][0] - t[i][0]).powi(2)
                    + (pos[i][1] - t[i][1]).powi(2)
                    + (pos[i][2] - t[i][2]).powi(2))
                .sqrt() as f64;
                let b = if conf[i] < 0.5 { &mut lo } else { &mut hi };
                b.0 += e;
                b.1 += 1;
            }
        }
        if lo.1 + hi.1 > 0 {
            eprintln!(
                "{} {:?} confidence: {} visible vertices < 0.5, true error mean {:.3} mm; {} ≥ 0.5, {:.3} mm",
                method.name(),
                mode,
                lo.1,
                lo.0 / lo.1.max(1) as f64,
                hi.1,
                hi.0 / hi.1.max(1) as f64
            );
        }
        let n = res.len() as f64;
        println!(
            "| {} | {:?} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {folds} ({chart_folds}, {vis_folds}) | {:.2} |",
            method.name(),
            mode,
            fm / n,
            fp / n,
            m / n,
            p / n,
            a / n,
            secs
        );
        let _ = std::fs::remove_dir_all(&out);
    }
    Ok(())
}
