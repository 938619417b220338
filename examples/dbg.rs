//! Where registration errors lie on the sample: error by UV region (debug aid).
use std::path::Path;
use uvtrack::flow::Method;
use uvtrack::register::truth::Truth;
use uvtrack::register::{PreparedReference, PreparedScan, RegisterConfig};
fn main() -> anyhow::Result<()> {
    let dir = Path::new("meshes/sample");
    let truth = Truth::read(&dir.join("truth.json"))?;
    let cfg = RegisterConfig::new(Method::Laplacian);
    let r = PreparedReference::new(&dir.join("neutral.obj"), &cfg)?;
    let name = std::env::args().nth(1).unwrap_or("scan_03".into());
    let scan = uvtrack::register::load_textured(&dir.join(format!("{name}.obj")), u64::MAX)?;
    let t = PreparedScan::new(scan, r.width, r.height)?;
    let flow = r.flow_to(&t, None)?;
    let reg = r.resample(&t, &flow)?;
    let tp = &truth.scans[&name];
    let vis = &truth.visible[&name];
    // error histogram over a 8x8 grid of UV
    let mut sum = vec![0.0f64; 64];
    let mut cnt = vec![0usize; 64];
    for v in 0..tp.len() {
        if vis[v] == 0 {
            continue;
        }
        let k = r.vertex_uvs[v][0] as usize;
        let uv = r.scan.uvs()[k];
        let cell = ((1.0 - uv[1]) * 8.0).min(7.0) as usize * 8 + (uv[0] * 8.0).min(7.0) as usize;
        let p = reg.positions[v];
        let d = ((p[0] - tp[v][0]).powi(2) + (p[1] - tp[v][1]).powi(2) + (p[2] - tp[v][2]).powi(2))
            .sqrt() as f64;
        sum[cell] += d;
        cnt[cell] += 1;
    }
    for row in 0..8 {
        let line: Vec<String> = (0..8)
            .map(|c| {
                let i = row * 8 + c;
                if cnt[i] == 0 {
                    "   -  ".into()
                } else {
                    format!("{:5.2}({:3})", sum[i] / cnt[i] as f64, cnt[i])
                }
            })
            .collect();
        println!("{}", line.join(" "));
    }
    Ok(())
}
