//! Registration accuracy on the shipped sample against its ground truth, for methods and
//! modes, with the no-flow baseline: `cargo run --release --example sample_eval`.
//! Prints the Markdown table of README.md.

use std::path::{Path, PathBuf};
use std::time::Instant;
use uvtrack::flow::{Flow, Method};
use uvtrack::register::sequence::{register_sequence, SequenceOptions};
use uvtrack::register::truth::Truth;
use uvtrack::register::{Mode, PreparedReference, PreparedScan, RegisterConfig};

fn main() -> anyhow::Result<()> {
    let dir = Path::new("meshes/sample");
    let truth = Truth::read(&dir.join("truth.json"))?;
    let scans: Vec<PathBuf> = truth.scans.keys().map(|k| dir.join(format!("{k}.obj"))).collect();
    let args: Vec<String> = std::env::args().skip(1).collect();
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
    println!("| method | mode | mean error (mm) | p95 (mm) | max (mm) | mean, all vertices | folds | s / scan |");
    println!("|---|---|---|---|---|---|---|---|");
    // no-flow baseline
    {
        let cfg = RegisterConfig::new(Method::Laplacian);
        let r = PreparedReference::new(&dir.join("neutral.obj"), &cfg)?;
        let (mut m, mut p, mut mx, mut a) = (0.0, 0.0, 0.0f64, 0.0);
        for s in &scans {
            let scan = uvtrack::register::load_textured(s, u64::MAX)?;
            let t = PreparedScan::new(scan, r.width, r.height)?;
            let reg = r.resample(&t, &Flow::zeros(r.width, r.height))?;
            let name = s.file_stem().unwrap().to_string_lossy().into_owned();
            let (vis, all) = truth.evaluate(&name, &reg.positions)?;
            m += vis.mean;
            p += vis.p95;
            mx = mx.max(vis.max);
            a += all.mean;
        }
        let n = scans.len() as f64;
        println!("| no flow | – | {:.3} | {:.3} | {:.2} | {:.3} | – | – |", m / n, p / n, mx, a / n);
    }
    for (method, mode) in runs {
        let out = std::env::temp_dir().join(format!("uvtrack_eval_{}_{:?}", method.name(), mode));
        let cfg = RegisterConfig::new(method);
        let r = PreparedReference::new(&dir.join("neutral.obj"), &cfg)?;
        let opts = SequenceOptions {
            mode,
            out_dir: out.clone(),
            force: true,
            shard: None,
            picture_size: 256,
        };
        let t = Instant::now();
        let res = register_sequence(&r, &scans, &opts, &mut |_| {})?;
        let secs = t.elapsed().as_secs_f64() / scans.len() as f64;
        let (mut m, mut p, mut mx, mut a, mut folds) = (0.0, 0.0, 0.0f64, 0.0, 0);
        for x in &res {
            let pos = x.positions.as_ref().ok_or_else(|| anyhow::anyhow!("{} failed: {:?}", x.name, x.error))?;
            let (vis, all) = truth.evaluate(&x.name, pos)?;
            eprintln!("{} {:?} {}: mean {:.3} p95 {:.3} max {:.2} (all {:.3}) folds {}", method.name(), mode, x.name, vis.mean, vis.p95, vis.max, all.mean, x.folds);
            m += vis.mean;
            p += vis.p95;
            mx = mx.max(vis.max);
            a += all.mean;
            folds += x.folds;
        }
        let n = res.len() as f64;
        println!(
            "| {} | {:?} | {:.3} | {:.3} | {:.2} | {:.3} | {} | {:.2} |",
            method.name(),
            mode,
            m / n,
            p / n,
            mx,
            a / n,
            folds,
            secs
        );
        let _ = std::fs::remove_dir_all(&out);
    }
    Ok(())
}
