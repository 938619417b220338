//! Pre-alignment of a sample folder's scans against its reference, with the parameters
//! printed per scan: `cargo run --release --example prealign_probe -- DIR [MOTION]`.
//! For checking a fit by eye (the moved case of `derive_sample` must show its map).

use std::path::Path;
use uvtrack::flow::parametric::{align, Motion, ParametricParams};
use uvtrack::flow::Method;
use uvtrack::register::{load_textured, PreparedReference, PreparedScan, RegisterConfig};

fn main() -> anyhow::Result<()> {
    use clap::ValueEnum;
    let a: Vec<String> = std::env::args().skip(1).collect();
    let dir = Path::new(a.first().map(|s| s.as_str()).unwrap_or("meshes/sample"));
    let motion = match a.get(1) {
        Some(m) => Motion::from_str(m, true).map_err(|e| anyhow::anyhow!(e))?,
        None => Motion::Affine,
    };
    let r = PreparedReference::new(
        &dir.join("neutral.obj"),
        &RegisterConfig::new(Method::Laplacian),
    )?;
    for k in 1..=5 {
        let p = [format!("scan_0{k}.obj"), format!("scan_0{k}.glb")]
            .iter()
            .map(|f| dir.join(f))
            .find(|p| p.exists())
            .ok_or_else(|| anyhow::anyhow!("no scan_0{k}"))?;
        let t = PreparedScan::new(load_textured(&p, u64::MAX)?, r.width, r.height)?;
        let t0 = std::time::Instant::now();
        let f = align(
            &r.map,
            Some(&r.mask),
            &t.map,
            Some(&t.mask),
            &ParametricParams::new(motion),
        )?;
        let m = f.matrix;
        println!(
            "scan_0{k}: [{:.4} {:.4} {:.2}; {:.4} {:.4} {:.2}; {:.2e} {:.2e}] ncc {:.4} (identity {:.4}) its {} conv {} residual {:.4} inliers {:.3} ({:.2} s)",
            m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], f.ncc, f.ncc_identity,
            f.iterations, f.converged, f.residual, f.inliers, t0.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
