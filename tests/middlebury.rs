//! Release-mode accuracy check on two Middlebury pairs copied into tests/data (heavy in a
//! debug build, so it runs only with `cargo test --release`).

use std::path::Path;
use uvtrack::flow::{estimate, flow_error, Flow, FlowConfig, Method};

fn run(method: Method, seq: &str) -> f64 {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/middlebury")
        .join(seq);
    let i1 = uvtrack::image::load(&dir.join("frame10.png")).unwrap();
    let i2 = uvtrack::image::load(&dir.join("frame11.png")).unwrap();
    let gt = Flow::read_flo(&dir.join("flow10.flo")).unwrap();
    let out = estimate(&i1, &i2, &FlowConfig::new(method), &mut |_, _| {}).unwrap();
    let e = flow_error(&out.flow, &gt).unwrap();
    eprintln!("{} {seq}: EPE {:.4} AAE {:.3}", method.name(), e.epe, e.aae);
    e.epe
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "accuracy check: run with cargo test --release"
)]
fn laplacian_meets_its_epe_bound_on_two_middlebury_pairs() {
    // Measured on the full eight pairs the default `laplacian` scores ≤ 0.25 mean EPE;
    // on these two it scores about 0.10 (RubberWhale) and 0.32 (Venus).
    let rw = run(Method::Laplacian, "RubberWhale");
    let venus = run(Method::Laplacian, "Venus");
    assert!(rw < 0.13, "RubberWhale EPE {rw}");
    assert!(venus < 0.36, "Venus EPE {venus}");
    assert!(0.5 * (rw + venus) < 0.25);
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "accuracy check: run with cargo test --release"
)]
fn classic_methods_are_proper_on_rubberwhale() {
    let hs = run(Method::Hs, "RubberWhale");
    let lk = run(Method::Lk, "RubberWhale");
    assert!(hs < 0.4, "HS EPE {hs}");
    assert!(lk < 0.6, "LK EPE {lk}");
}
