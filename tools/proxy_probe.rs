//! Probe of the registration-space path with a given fit: the reference's truth positions
//! on the scan (perfect geometry), perturbed by `NOISE` mm tangentially, or the reference
//! as it is. `cargo run --release --example proxy_probe -- SAMPLE_DIR SCAN_NAME [own|cylindrical] [truth|none]`.

use std::path::Path;
use uvtrack::flow::{Flow, Method};
use uvtrack::register::bake::BakeSource;
use uvtrack::register::proxy::{onto_scan, vertex_normals, PreparedSpace};
use uvtrack::register::space::SpaceKind;
use uvtrack::register::truth::Truth;
use uvtrack::register::{load_textured, RegisterConfig};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let dir = Path::new(&a[0]);
    let name = &a[1];
    let force = match a.get(2).map(String::as_str) {
        Some("cylindrical") => Some(SpaceKind::Cylindrical),
        Some("own") => Some(SpaceKind::Own),
        _ => None,
    };
    let use_truth = a.get(3).map(String::as_str) != Some("none");
    // a smooth tangential error of the fit, mm (as a geometric fit leaves)
    let perturb: f32 = std::env::var("UVT_PERTURB")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0);
    let truth = Truth::read(&dir.join("truth.json"))?;
    let scan_path = truth
        .scan_files(dir)
        .into_iter()
        .find(|p| p.file_stem().unwrap().to_string_lossy() == *name)
        .unwrap();
    let mut cfg = RegisterConfig::new(Method::Laplacian);
    cfg.prealign = None;
    let rp = dir.join("neutral.obj");
    let r = load_textured(&rp, u64::MAX)?;
    let t = std::time::Instant::now();
    let ps = PreparedSpace::new(&r, &rp, &cfg, force)?;
    println!(
        "space {:?} {}x{} ({} of {} tris), ref bake valid {:.3}, prepared in {:.2} s",
        ps.space.kind,
        ps.space.width,
        ps.space.height,
        ps.space.tris.len(),
        r.tris().len(),
        ps.valid_fraction,
        t.elapsed().as_secs_f64()
    );
    let s = load_textured(&scan_path, u64::MAX)?;
    let t_pos = &truth.scans[name.as_str()];
    let vis = &truth.visible[name.as_str()];
    let mut fit: Vec<[f32; 3]> = if use_truth {
        t_pos.clone()
    } else {
        r.positions().to_vec()
    };
    if perturb > 0.0 {
        let n = vertex_normals(&fit, r.tris());
        for (p, nv) in fit.iter_mut().zip(&n) {
            let d = [
                (p[1] / 23.0).sin() * perturb,
                (p[2] / 31.0 + 1.0).sin() * perturb,
                (p[0] / 27.0 + 2.0).sin() * perturb,
            ];
            let dn = d[0] * nv[0] + d[1] * nv[1] + d[2] * nv[2];
            for c in 0..3 {
                p[c] += d[c] - dn * nv[c];
            }
        }
        let valid: Vec<bool> = vis.iter().map(|v| *v != 0).collect();
        let e = uvtrack::register::vertex_error(&fit, t_pos, Some(&valid));
        println!("perturbed fit: visible mean {:.3} p95 {:.3}", e.mean, e.p95);
    }
    let t = std::time::Instant::now();
    let src = BakeSource::new(&s, ps.density)?;
    let (proxy, baked) = ps.proxy(&src, &fit)?;
    println!(
        "proxy bake valid {:.3}, {:.2} s",
        baked.valid_fraction,
        t.elapsed().as_secs_f64()
    );
    {
        let nrm = vertex_normals(&fit, r.tris());
        let mut first = vec![u32::MAX; fit.len()];
        for (t, ut) in r.tris().iter().zip(r.uv_tris()) {
            for k in 0..3 {
                if first[t[k] as usize] == u32::MAX {
                    first[t[k] as usize] = ut[k];
                }
            }
        }
        let pairs: Vec<([f64; 2], [f64; 2])> = (0..fit.len())
            .filter(|&v| first[v] != u32::MAX)
            .filter_map(|v| {
                let q = src.uv_at(fit[v].map(f64::from), nrm[v].map(f64::from), &ps.bake)?;
                let u = r.uvs()[first[v] as usize];
                Some(([u[0] as f64, u[1] as f64], q))
            })
            .collect();
        let sim = uvtrack::register::space::layout_similarity(&pairs);
        println!("layout similarity: {sim:?}");
    }
    let t = std::time::Instant::now();
    let (flow, run) = ps.reference.flow_to_with(&proxy, None, &[])?;
    println!(
        "flow {:.2} s, {} matches, max {:.2} px",
        t.elapsed().as_secs_f64(),
        run.matches,
        flow.max_magnitude()
    );
    flow.write_color_png(Path::new("/tmp/probe_flow.png"), None)?;
    uvtrack::image::save_png(
        &uvtrack::image::Image::from_planes(
            ps.space.width,
            ps.space.height,
            1,
            ps.reference.mask.clone(),
        ),
        Path::new("/tmp/probe_refmask.png"),
    )?;
    uvtrack::image::save_png(
        &uvtrack::image::Image::from_planes(ps.space.width, ps.space.height, 1, proxy.mask.clone()),
        Path::new("/tmp/probe_proxymask.png"),
    )?;
    for (label, fl) in [
        ("zero flow", Flow::zeros(ps.space.width, ps.space.height)),
        ("flow", flow),
    ] {
        let reg = ps.follow(&ps.space.gather(&fit), &fl);
        {
            let mut out = fit.clone();
            for (i, &v) in ps.space.vertex_of.iter().enumerate() {
                out[v as usize] = reg.positions[i];
            }
            let valid: Vec<bool> = vis.iter().map(|v| *v != 0).collect();
            let e = uvtrack::register::vertex_error(&out, t_pos, Some(&valid));
            println!(
                "  before onto_scan: visible mean {:.3} p95 {:.3} max {:.3}",
                e.mean, e.p95, e.max
            );
            let st: std::collections::BTreeMap<String, usize> =
                reg.status.iter().fold(Default::default(), |mut m, s| {
                    *m.entry(format!("{s:?}")).or_insert(0) += 1;
                    m
                });
            println!("  status {st:?}");
            let mut worst: Vec<(f32, usize)> = ps
                .space
                .vertex_of
                .iter()
                .enumerate()
                .filter(|(_, &v)| vis[v as usize] != 0)
                .map(|(i, &v)| {
                    let a = reg.positions[i];
                    let b = t_pos[v as usize];
                    (
                        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2))
                            .sqrt(),
                        i,
                    )
                })
                .collect();
            worst.sort_by(|a, b| b.0.total_cmp(&a.0));
            for &(e, i) in worst.iter().take(4) {
                for &k in &ps.reference.vertex_uvs[i] {
                    let uv = ps.reference.scan.uvs()[k as usize];
                    let q = reg.mapped_uv[k as usize];
                    let st = ps.walker.start_of(k);
                    let l = st.map(|s| ps.walker.walk(s, q));
                    println!("   err {e:.2} v {i} status {:?} uv {uv:?} -> {q:?} (d {:.1} px) start {st:?} land {l:?}", reg.status[i], ((q[0]-uv[0] as f64).hypot(q[1]-uv[1] as f64))*1024.0);
                }
            }
            let mut dd: Vec<(f32, usize)> = ps
                .space
                .vertex_of
                .iter()
                .enumerate()
                .map(|(i, &v)| {
                    let a = reg.positions[i];
                    let b = fit[v as usize];
                    (
                        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2))
                            .sqrt(),
                        v as usize,
                    )
                })
                .collect();
            dd.sort_by(|a, b| b.0.total_cmp(&a.0));
            {
                let v = dd[0].1;
                let k = ps.reference.vertex_uvs[v][0] as usize;
                let uv = r.uvs()[k];
                let loc = proxy.point_at_uv(uv).map(|x| x.0);
                println!(
                    "  v {v} uv {uv:?} -> {loc:?}, fit {:?}, ref {:?}",
                    fit[v],
                    r.positions()[v]
                );
                for (f, t) in r.tris().iter().enumerate() {
                    if t.contains(&(v as u32)) {
                        println!("   tri {f} {t:?} uvt {:?}", r.uv_tris()[f]);
                    }
                }
            }
            println!(
                "  off the fit: max {:?}, >1mm {}, uvs of worst {:?} vis {}",
                &dd[..3],
                dd.iter().filter(|d| d.0 > 1.0).count(),
                ps.reference.vertex_uvs[dd[0].1],
                vis[dd[0].1]
            );
        }
        let mut pos = reg.positions.clone();
        let nrm = vertex_normals(&pos, &ps.space.tris);
        onto_scan(&src, &mut pos, &nrm, &ps.bake);
        // back to the reference order; vertices outside the space keep the fit
        let mut out = fit.clone();
        for (i, &v) in ps.space.vertex_of.iter().enumerate() {
            out[v as usize] = pos[i];
        }
        let valid: Vec<bool> = vis.iter().map(|v| *v != 0).collect();
        let e = uvtrack::register::vertex_error(&out, t_pos, Some(&valid));
        let all = uvtrack::register::vertex_error(&out, t_pos, None);
        println!(
            "{label}: visible mean {:.3} p95 {:.3} mm, all mean {:.3}; folds {}, outside {}",
            e.mean,
            e.p95,
            all.mean,
            reg.folds.len(),
            reg.outside
        );
    }
    let t = std::time::Instant::now();
    let stretch = ps.stretch();
    let sr = ps.register(&src, &fit, None, &[], &stretch)?;
    let mut out = fit.clone();
    for (i, &v) in ps.space.vertex_of.iter().enumerate() {
        out[v as usize] = sr.positions[i];
    }
    let valid: Vec<bool> = vis.iter().map(|v| *v != 0).collect();
    let e = uvtrack::register::vertex_error(&out, t_pos, Some(&valid));
    let all = uvtrack::register::vertex_error(&out, t_pos, None);
    let lowc = sr.confidence.iter().filter(|c| **c < 0.5).count();
    println!(
        "registered (confidence, stretch): visible mean {:.3} p95 {:.3} max {:.3}, all mean {:.3}; {lowc} low confidence; {:.2} s",
        e.mean, e.p95, e.max, all.mean, t.elapsed().as_secs_f64()
    );
    uvtrack::image::save_png(&ps.reference.map, Path::new("/tmp/probe_ref.png"))?;
    uvtrack::image::save_png(&baked.map, Path::new("/tmp/probe_proxy.png"))?;
    Ok(())
}
