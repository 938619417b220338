//! Tuning driver for Lucas-Kanade: `cargo run --release --example tune_lk -- sigma eig iters ratio`.
use std::path::Path;
use uvtrack::flow::{flow_error, lucas_kanade, Flow, LkParams};

fn main() {
    let a: Vec<f32> = std::env::args()
        .skip(1)
        .map(|s| s.parse().unwrap())
        .collect();
    let p = LkParams {
        window_sigma: a[0],
        min_eigenvalue: a[1],
        iterations: a[2] as usize,
        ratio: a[3],
        median_radius: a[4] as usize,
        ..LkParams::default()
    };
    let root = Path::new("../shared/data/middlebury");
    let mut s = 0.0;
    for q in [
        "Dimetrodon",
        "Grove2",
        "Grove3",
        "Hydrangea",
        "RubberWhale",
        "Urban2",
        "Urban3",
        "Venus",
    ] {
        let i1 = uvtrack::image::load(&root.join(q).join("frame10.png")).unwrap();
        let i2 = uvtrack::image::load(&root.join(q).join("frame11.png")).unwrap();
        let gt = Flow::read_flo(&root.join(q).join("flow10.flo")).unwrap();
        let r = lucas_kanade(&i1, &i2, &p, &mut |_, _| {}).unwrap();
        let e = flow_error(&r.flow, &gt).unwrap();
        print!("{q} {:.3} ({}) ", e.epe, r.filled);
        s += e.epe;
    }
    println!("\nMEAN {:.4} {p:?}", s / 8.0);
}
