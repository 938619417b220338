//! Time per stage of registering one 1024² scan of the shipped sample:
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
    let t = Instant::now();
    let reference = PreparedReference::new(
        &dir.join("neutral.obj"),
        &RegisterConfig::new(Method::Laplacian),
    )?;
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
        let flow = reference.flow_to(&target, None)?;
        let t3 = Instant::now();
        let reg = reference.resample(&target, &flow)?;
        let after = reference.alignment(&target, &flow);
        let t4 = Instant::now();
        let s = reference.registered_scan(reg.positions, after.warped, &scan_path)?;
        uvtrack::mesh::write_obj(&s, &out.join("bench.obj"))?;
        flow.write_flo(&out.join("bench.flo"))?;
        let t5 = Instant::now();
        rows.push(
            [
                t1 - t0,
                tm - t1,
                t3 - t2,
                t_match,
                t4 - t3,
                t5 - t4,
                t5 - t0 - t_match,
            ]
            .map(|d| d.as_secs_f64()),
        );
    }
    rows.sort_by(|a, b| a[6].total_cmp(&b[6]));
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
        "flow (with the sparse matches when on)",
        "  of which: sparse feature matches",
        "resampling + alignment metrics",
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
    let _ = std::fs::remove_dir_all(&out);
    Ok(())
}
