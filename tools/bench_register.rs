//! Time per stage of registering one 1024² scan of the shipped sample, by the paper's path
//! (`--uv-space scan`: the flow between the scans' own UV maps) and by the default pipeline
//! (rigid and non-rigid fit, the scan unwrapped into the registration space, the flow
//! there, the fit where the flow cannot stand), in one run:
//! `cargo run --release --example bench_register [-- SCAN]`.

use std::path::Path;
use std::time::Instant;
use uvtrack::flow::Method;
use uvtrack::register::{load_textured, PreparedReference, PreparedScan, RegisterConfig};

fn main() -> anyhow::Result<()> {
    let dir = Path::new("meshes/sample");
    let scan_path = std::env::args()
        .nth(1)
        .map(std::path::PathBuf::from)
        .unwrap_or(dir.join("scan_01.obj"));
    let mut cfg = RegisterConfig::new(Method::Laplacian);
    // UVT_PREALIGN=none|translation|affine|homography, UVT_LIGHTING=none|structure-texture|local-norm
    {
        use clap::ValueEnum;
        if let Ok(v) = std::env::var("UVT_PREALIGN") {
            cfg.prealign = match v.as_str() {
                "none" => None,
                m => Some(
                    uvtrack::flow::parametric::Motion::from_str(m, true)
                        .map_err(|e| anyhow::anyhow!("UVT_PREALIGN: {e}"))?,
                ),
            };
        }
        if let Ok(v) = std::env::var("UVT_LIGHTING") {
            cfg.lighting = uvtrack::image::Lighting::from_str(&v, true)
                .map_err(|e| anyhow::anyhow!("UVT_LIGHTING: {e}"))?;
        }
    }
    let t = Instant::now();
    let reference = PreparedReference::new(&dir.join("neutral.obj"), &cfg)?;
    let t_ref = t.elapsed().as_secs_f64();
    let out = std::env::temp_dir().join("uvtrack_bench_register");
    std::fs::create_dir_all(&out)?;
    let mut rows = Vec::new();
    let mut n_matches = 0;
    for _ in 0..3 {
        let t0 = Instant::now();
        let scan = load_textured(&scan_path, u64::MAX)?;
        let t1 = Instant::now();
        let target = PreparedScan::new(scan, reference.width, reference.height)?;
        let tm = Instant::now();
        // what flow_to does first: the scan's features, matched with the reference's
        let fp = &reference.config.features;
        let m = match reference.features() {
            Some(fr) => {
                let ft = uvtrack::flow::detect_features(&target.map, Some(&target.mask), fp)?;
                uvtrack::flow::match_detected(fr, &ft, fp)?
            }
            None => Vec::new(),
        };
        let t_match = tm.elapsed();
        n_matches = m.len();
        let t2 = Instant::now();
        let (flow, run) = reference.flow_to_with(&target, None, &[])?;
        let t3 = Instant::now();
        let pre_s = run.prealign.map_or(0.0, |p| p.seconds);
        let reg = reference.resample(&target, &flow)?;
        let after = reference.alignment(&target, &flow);
        let t4 = Instant::now();
        if let Some(cp) = &reference.config.confidence {
            let back = uvtrack::register::confidence::backward_flow(
                &reference,
                &target,
                cp.backward_scale,
            )?;
            let c = uvtrack::register::confidence::vertex_confidence(
                &reference,
                &reg,
                &after.warped,
                Some(&back),
                cp,
            );
            std::hint::black_box(c);
        }
        let t5 = Instant::now();
        let s = reference.registered_scan(reg.positions, after.warped, &scan_path)?;
        uvtrack::mesh::write_obj(&s, &out.join("bench.obj"))?;
        flow.write_flo(&out.join("bench.flo"))?;
        let t6 = Instant::now();
        let m = t_match.as_secs_f64();
        let d = [
            t1 - t0,
            t2 - t1,
            t3 - t2,
            t4 - t3,
            t5 - t4,
            t6 - t5,
            t6 - t0,
        ]
        .map(|d| d.as_secs_f64());
        // the separate matching above only measures what flow_to_with does again
        rows.push([d[0], d[1] - m, d[2], m, pre_s, d[3], d[4], d[5], d[6] - m]);
    }
    rows.sort_by(|a, b| a[8].total_cmp(&b[8]));
    let r = rows[1];
    println!(
        "{} threads, {}×{} UV maps; reference preparation (once per sequence) {:.2} s",
        rayon::current_num_threads(),
        reference.width,
        reference.height,
        t_ref
    );
    println!("| stage | seconds (median of 3) |\n|---|---|");
    for (name, v) in [
        "load scan + texture",
        "UV map, chart mask, locator",
        "flow (matches, pre-alignment, lighting normalisation included)",
        "  of which: sparse feature matches",
        "  of which: pre-alignment (UVT_PREALIGN)",
        "resampling + alignment metrics",
        "confidence (backward flow at 0.35 size, cues)",
        "writing OBJ/MTL/PNG/.flo",
        "total per scan",
    ]
    .iter()
    .zip(r)
    {
        println!("| {name} | {v:.3} |");
    }
    println!(
        "sparse matches: {} ({n_matches} matches)",
        if reference.config.matches {
            "on"
        } else {
            "off"
        }
    );
    default_pipeline(dir, &scan_path, &cfg, r[8])?;
    let _ = std::fs::remove_dir_all(&out);
    Ok(())
}

/// The default pipeline's stages on the same scan (median of 3), against the paper's path's
/// total `paper_total`.
fn default_pipeline(
    dir: &Path,
    scan_path: &Path,
    cfg: &RegisterConfig,
    paper_total: f64,
) -> anyhow::Result<()> {
    use uvtrack::register::bake::{unwrap_scan, BakeSource};
    use uvtrack::register::reference::Registration;
    use uvtrack::register::sequence::{SPACE_MAX_FROM_FIT, SPACE_MIN_CONFIDENCE};
    let t = Instant::now();
    let reg = Registration::new(&dir.join("neutral.obj"), cfg)?;
    let t_ref = t.elapsed().as_secs_f64();
    let sp = &reg.space;
    let frame = sp
        .space
        .frame
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("the default space has a cylinder"))?;
    let mut rows = Vec::new();
    for _ in 0..3 {
        let t0 = Instant::now();
        let scan = load_textured(scan_path, u64::MAX)?;
        let t1 = Instant::now();
        let source = BakeSource::new(&scan, sp.density)?;
        let t2 = Instant::now();
        let geo = uvtrack::register::geometry::register_geometry(
            &reg.reference,
            &source.surface,
            &[],
            None,
            &cfg.geometry,
        )?;
        let normals = uvtrack::register::proxy::vertex_normals(&geo.fit, reg.reference.tris());
        let mut fit_on = geo.fit.clone();
        uvtrack::register::proxy::onto_scan(&source, &mut fit_on, &normals, &sp.bake);
        let t3 = Instant::now();
        // the unwrap alone (register_unwrapped does it again, first)
        let un = unwrap_scan(
            &source,
            frame,
            &geo.pose.inverse(),
            sp.space.width,
            sp.space.height,
        )?;
        std::hint::black_box(&un);
        let t4 = Instant::now();
        let r = sp.register_unwrapped(
            &source,
            &geo.pose,
            &fit_on,
            &[],
            &reg.stretch,
            SPACE_MAX_FROM_FIT * reg.diagonal,
            SPACE_MIN_CONFIDENCE,
        )?;
        std::hint::black_box(&r.positions);
        let t5 = Instant::now();
        let mut positions = fit_on.clone();
        let (mut conf, mut followed) =
            uvtrack::register::sequence::scatter_space(&reg, &r, &mut positions);
        uvtrack::register::sequence::carry_onto_scan(
            &reg,
            &source,
            &fit_on,
            &mut positions,
            &mut followed,
            &mut conf,
        )?;
        std::hint::black_box(&positions);
        let t6 = Instant::now();
        let d = [t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5].map(|d| d.as_secs_f64());
        rows.push([
            d[0],
            d[1],
            d[2],
            d[3],
            d[4] - d[3],
            d[5],
            d[0] + d[1] + d[2] + d[4] + d[5],
        ]);
    }
    rows.sort_by(|a, b| a[6].total_cmp(&b[6]));
    let r = rows[1];
    println!(
        "\nDefault pipeline, {}×{} registration space; reference preparation (once per sequence) {:.2} s",
        sp.space.width, sp.space.height, t_ref
    );
    println!("| stage | seconds (median of 3) |\n|---|---|");
    for (name, v) in [
        "load scan + texture",
        "closest-point surface, prefiltered texture",
        "rigid alignment + non-rigid fit (+ fit put on the scan)",
        "the scan's unwrap into the space",
        "flow in the space, resampling, confidence, fit where the flow cannot stand",
        "the flow's correction carried to where the fit stands",
        "total per scan (writing not included)",
    ]
    .iter()
    .zip(r)
    {
        println!("| {name} | {v:.3} |");
    }
    println!(
        "against the paper's path's {paper_total:.3} s: {:.2}×",
        r[6] / paper_total
    );
    Ok(())
}
