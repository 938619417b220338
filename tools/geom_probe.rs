//! The geometric stages alone on a sample (rigid ICP, then the non-rigid fit), against its truth, with the NICP settings from the environment (NR_STIFF, NR_ITERS, NR_MAXD, NR_TRIM, NR_TANG, NR_TOL, NR_ANGLE, NR_NORECIP, NR_MATCH, NR_AFFINE, NR_UNIFORM; R_INL, R_SAMPLES): `cargo run --release --example geom_probe -- meshes/sample [SCAN]`.
use std::path::PathBuf;
use std::time::Instant;
use uvtrack::geom::icp::{align_rigid, RigidParams};
use uvtrack::geom::nricp::{fit_nonrigid, LaplacianWeights, NonRigidMethod, NonRigidParams};
use uvtrack::geom::{MeshRef, Surface};
use uvtrack::mesh::{load_scan, LoadOptions};
use uvtrack::register::truth::Truth;

fn env<T: std::str::FromStr>(k: &str, d: T) -> T {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(d)
}

fn main() -> anyhow::Result<()> {
    let dir: PathBuf = std::env::args()
        .nth(1)
        .unwrap_or("meshes/sample".into())
        .into();
    let only: Option<String> = std::env::args().nth(2);
    let truth = Truth::read(&dir.join("truth.json"))?;
    let reference = load_scan(&dir.join("neutral.obj"), &LoadOptions::geometry_only())?;
    let (rp, rt) = (reference.positions(), reference.tris());
    let mut p = NonRigidParams::default();
    if let Ok(s) = std::env::var("NR_STIFF") {
        p.stiffness = s.split(',').map(|x| x.parse().unwrap()).collect();
    }
    p.iterations = env("NR_ITERS", p.iterations);
    p.max_distance = env("NR_MAXD", p.max_distance);
    p.trim = env("NR_TRIM", p.trim);
    p.tangential = env("NR_TANG", p.tangential);
    p.tolerance = env("NR_TOL", p.tolerance);
    p.max_normal_angle_deg = env("NR_ANGLE", p.max_normal_angle_deg);
    if env("NR_NORECIP", 0) == 1 {
        p.reciprocal = false;
    }
    p.match_distance = env("NR_MATCH", p.match_distance);
    if env("NR_AFFINE", 0) == 1 {
        p.method = NonRigidMethod::Affine;
    }
    if env("NR_UNIFORM", 0) == 1 {
        p.laplacian = LaplacianWeights::Uniform;
    }
    let mut rpar = RigidParams::default();
    rpar.inlier_distance = env("R_INL", rpar.inlier_distance);
    rpar.samples = env("R_SAMPLES", rpar.samples);
    let mut acc = [0.0f64; 6];
    let mut cnt = 0.0;
    for (name, path) in truth.scans.keys().zip(truth.scan_files(&dir)) {
        if let Some(o) = &only {
            if o != name {
                continue;
            }
        }
        let scan = load_scan(&path, &LoadOptions::geometry_only())?;
        let t = Instant::now();
        let surface = Surface::new(&scan).map_err(anyhow::Error::msg)?;
        let ts = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let rigid = align_rigid(MeshRef::new(rp, rt)?, &surface, None, &rpar)?;
        let ti = t.elapsed().as_secs_f64() * 1e3;
        let mut posed = rp.to_vec();
        rigid.transform.apply_all(&mut posed);
        let (rv, ra) = truth.evaluate(name, &posed)?;
        let t = Instant::now();
        let fit = fit_nonrigid(&posed, rt, &surface, &[], &p)?;
        let tn = t.elapsed().as_secs_f64() * 1e3;
        let (v, a) = truth.evaluate(name, &fit.positions)?;
        if env("PROBE_SPLIT", 0) == 1 {
            let tr = &truth.scans[name];
            let vis = &truth.visible[name];
            let d = |q: [f32; 3], t: [f32; 3]| {
                ((q[0] - t[0]).powi(2) + (q[1] - t[1]).powi(2) + (q[2] - t[2]).powi(2)).sqrt()
                    as f64
            };
            for (lab, want) in [("matched", true), ("unmatched", false)] {
                let e: Vec<f64> = (0..tr.len())
                    .filter(|&i| vis[i] != 0 && fit.matched[i] == want)
                    .map(|i| d(fit.positions[i], tr[i]))
                    .collect();
                let e0: Vec<f64> = (0..tr.len())
                    .filter(|&i| vis[i] != 0 && fit.matched[i] == want)
                    .map(|i| d(posed[i], tr[i]))
                    .collect();
                println!(
                    "   visible {lab}: {} vertices, fit mean {:.3} (rigid {:.3})",
                    e.len(),
                    e.iter().sum::<f64>() / e.len().max(1) as f64,
                    e0.iter().sum::<f64>() / e0.len().max(1) as f64
                );
            }
        }
        println!("{name}: surf {ts:.0} icp {ti:.0} ({} it, {}) nr {tn:.0} ms | rigid vis {:.3}/{:.3} all {:.3} | fit vis {:.3}/{:.3} all {:.3}/{:.3} | matched {:.3} res {:.3} folds {} relaxed {} levels {} solves {}",
            rigid.iterations, rigid.start.name(), rv.mean, rv.p95, ra.mean, v.mean, v.p95, a.mean, a.p95, fit.matched_fraction, fit.residual_mean, fit.folds, fit.relaxed_vertices, fit.levels, fit.solves);
        acc[0] += rv.mean;
        acc[1] += v.mean;
        acc[2] += v.p95;
        acc[3] += a.mean;
        acc[4] += tn;
        acc[5] += ti;
        cnt += 1.0;
    }
    println!(
        "MEAN rigid vis {:.3} | fit vis {:.3} p95 {:.3} all {:.3} | nr {:.0} ms icp {:.0} ms",
        acc[0] / cnt,
        acc[1] / cnt,
        acc[2] / cnt,
        acc[3] / cnt,
        acc[4] / cnt,
        acc[5] / cnt
    );
    Ok(())
}
