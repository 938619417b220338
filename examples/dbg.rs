use std::path::Path;
use uvtrack::flow::{Flow, Method};
use uvtrack::register::{PreparedReference, PreparedScan, RegisterConfig, vertex_error};
fn main() -> anyhow::Result<()> {
    let dir = Path::new("meshes/sample");
    let cfg = RegisterConfig::new(Method::Laplacian);
    let r = PreparedReference::new(&dir.join("neutral.obj"), &cfg)?;
    let scan = uvtrack::register::load_textured(&dir.join("neutral.obj"), u64::MAX)?;
    let t = PreparedScan::new(scan, r.width, r.height)?;
    let reg = r.resample(&t, &Flow::zeros(r.width, r.height))?;
    let truth: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("truth.json"))?)?;
    let vis: Vec<bool> = truth["visible_reference"].as_array().unwrap().iter().map(|v| v.as_u64() == Some(1)).collect();
    let e = vertex_error(&reg.positions, r.scan.positions(), Some(&vis));
    println!("self: {e:?} outside {} hidden {}", reg.outside, r.hidden.iter().filter(|h| **h).count());
    let mut worst: Vec<(f32, usize)> = reg.positions.iter().zip(r.scan.positions()).enumerate().filter(|(i,_)| vis[*i]).map(|(i,(a,b))| (((a[0]-b[0]).powi(2)+(a[1]-b[1]).powi(2)+(a[2]-b[2]).powi(2)).sqrt(), i)).collect();
    worst.sort_by(|a,b| b.0.total_cmp(&a.0));
    for (d, i) in worst.iter().take(5) { println!("v{i} err {d:.2} uvs {:?} pos {:?}", r.vertex_uvs[*i].iter().map(|k| r.scan.uvs()[*k as usize]).collect::<Vec<_>>(), r.scan.positions()[*i]); }
    println!("usable {}", t.usable_fraction());
    Ok(())
}
