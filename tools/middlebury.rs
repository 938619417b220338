//! The Middlebury benchmark: every method on the eight training pairs with ground truth.
//!
//! `cargo run --release --example middlebury -- [DATA_DIR] [--methods laplacian,brox,hs,lk]
//! [--preset fast|balanced|accurate] [--json OUT.json]` prints, per sequence and method, EPE, AAE, mutual information and the
//! wall time of the flow computation, then the means (time: median over the pairs), as the
//! Markdown tables in docs/results.md. DATA_DIR defaults to ../shared/data/middlebury. Set
//! RAYON_NUM_THREADS to fix the thread count.

use std::path::PathBuf;
use std::time::Instant;
use uvtrack::flow::metrics::flow_mutual_information;
use uvtrack::flow::{estimate, flow_error, Flow, FlowConfig, Method, Preset};

const SEQS: [&str; 8] = [
    "Dimetrodon",
    "Grove2",
    "Grove3",
    "Hydrangea",
    "RubberWhale",
    "Urban2",
    "Urban3",
    "Venus",
];

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let mut root = PathBuf::from("../shared/data/middlebury");
    let mut methods = vec![Method::Laplacian, Method::Brox, Method::Hs, Method::Lk];
    let mut json_out: Option<PathBuf> = None;
    let mut preset = Preset::Balanced;
    while let Some(a) = args.next() {
        match a.as_str() {
            "--methods" => {
                let list = args.next().unwrap_or_default();
                methods = list
                    .split(',')
                    .map(|m| match m {
                        "laplacian" => Ok(Method::Laplacian),
                        "brox" => Ok(Method::Brox),
                        "hs" => Ok(Method::Hs),
                        "lk" => Ok(Method::Lk),
                        _ => Err(anyhow::anyhow!("unknown method {m}")),
                    })
                    .collect::<anyhow::Result<_>>()?;
            }
            "--json" => json_out = args.next().map(PathBuf::from),
            "--preset" => {
                use clap::ValueEnum;
                let v = args.next().unwrap_or_default();
                preset =
                    Preset::from_str(&v, true).map_err(|e| anyhow::anyhow!("--preset: {e}"))?;
            }
            _ => root = PathBuf::from(a),
        }
    }
    let threads = rayon::current_num_threads();
    let mut rows = Vec::new();
    for m in &methods {
        let cfg = FlowConfig::preset(*m, preset);
        for s in SEQS {
            let dir = root.join(s);
            let i1 = uvtrack::image::load(&dir.join("frame10.png"))?;
            let i2 = uvtrack::image::load(&dir.join("frame11.png"))?;
            let gt = Flow::read_flo(&dir.join("flow10.flo"))?;
            let t = Instant::now();
            let out = estimate(&i1, &i2, &cfg, &mut |_, _| {})?;
            let secs = t.elapsed().as_secs_f64();
            let e = flow_error(&out.flow, &gt)?;
            let mi = flow_mutual_information(&i1, &i2, &out.flow);
            eprintln!(
                "{:10} {:12} EPE {:.3}  AAE {:5.2}  MI {:.3}  {:.2} s",
                m.name(),
                s,
                e.epe,
                e.aae,
                mi,
                secs
            );
            rows.push((m.name(), s, e.epe, e.aae, mi, secs));
        }
    }
    println!("\n{threads} thread(s), preset {}\n", preset.name());
    println!("| method | mean EPE | mean AAE (°) | mean MI | median time (s) |");
    println!("|---|---|---|---|---|");
    let mut summary = Vec::new();
    for m in &methods {
        let r: Vec<_> = rows.iter().filter(|r| r.0 == m.name()).collect();
        let n = r.len() as f64;
        let epe = r.iter().map(|r| r.2).sum::<f64>() / n;
        let aae = r.iter().map(|r| r.3).sum::<f64>() / n;
        let mi = r.iter().map(|r| r.4).sum::<f64>() / n;
        let mut t: Vec<f64> = r.iter().map(|r| r.5).collect();
        t.sort_by(|a, b| a.total_cmp(b));
        let med = 0.5 * (t[t.len() / 2] + t[(t.len() - 1) / 2]);
        println!(
            "| {} | {epe:.3} | {aae:.2} | {mi:.3} | {med:.2} |",
            m.name()
        );
        summary.push(serde_json::json!({"method": m.name(), "epe": epe, "aae": aae, "mi": mi, "median_seconds": med}));
    }
    println!("\nPer sequence (EPE / time s):\n");
    println!("| method | {} |", SEQS.join(" | "));
    println!("|---|{}", "---|".repeat(SEQS.len()));
    for m in &methods {
        let cells: Vec<String> = rows
            .iter()
            .filter(|r| r.0 == m.name())
            .map(|r| format!("{:.3} / {:.2}", r.2, r.5))
            .collect();
        println!("| {} | {} |", m.name(), cells.join(" | "));
    }
    if let Some(p) = json_out {
        let per: Vec<_> = rows
            .iter()
            .map(|r| serde_json::json!({"method": r.0, "sequence": r.1, "epe": r.2, "aae": r.3, "mi": r.4, "seconds": r.5}))
            .collect();
        let j = serde_json::json!({"threads": threads, "summary": summary, "per_sequence": per});
        uvtrack::fsutil::write_bytes_atomic(&p, serde_json::to_string_pretty(&j)?.as_bytes())?;
    }
    Ok(())
}
