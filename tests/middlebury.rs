//! Release-mode accuracy check on two Middlebury pairs copied into tests/data (heavy in a
//! debug build, so it runs only with `cargo test --release`).

use std::path::Path;
use uvtrack::flow::{estimate, flow_error, Flow, FlowConfig, Method, Preset};

fn run(method: Method, seq: &str) -> f64 {
    run_with(&FlowConfig::new(method), seq)
}

fn run_with(cfg: &FlowConfig, seq: &str) -> f64 {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/middlebury")
        .join(seq);
    let i1 = uvtrack::image::load(&dir.join("frame10.png")).unwrap();
    let i2 = uvtrack::image::load(&dir.join("frame11.png")).unwrap();
    let gt = Flow::read_flo(&dir.join("flow10.flo")).unwrap();
    let out = estimate(&i1, &i2, cfg, &mut |_, _| {}).unwrap();
    let e = flow_error(&out.flow, &gt).unwrap();
    eprintln!(
        "{} {seq}: EPE {:.4} AAE {:.3}",
        cfg.method.name(),
        e.epe,
        e.aae
    );
    e.epe
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "accuracy check: run with cargo test --release"
)]
fn laplacian_meets_its_epe_bound_on_two_middlebury_pairs() {
    // Measured on the full eight pairs the default `laplacian` scores 0.217 mean EPE; on
    // these two it scores 0.101 (RubberWhale) and 0.276 (Venus). Without the weighted
    // median's occlusion weights Venus gives 0.289, above the bound.
    let rw = run(Method::Laplacian, "RubberWhale");
    let venus = run(Method::Laplacian, "Venus");
    assert!(rw < 0.13, "RubberWhale EPE {rw}");
    assert!(venus < 0.284, "Venus EPE {venus}");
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

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "accuracy check: run with cargo test --release"
)]
fn the_fast_preset_stays_within_twice_the_default_error() {
    // Measured: fast 0.210 (RubberWhale) and 0.458 (Venus) against balanced's 0.101 and
    // 0.276; over the eight pairs 0.418 against 0.217 (1.93×).
    let fast = FlowConfig::preset(Method::Laplacian, Preset::Fast);
    let rw = run_with(&fast, "RubberWhale");
    let venus = run_with(&fast, "Venus");
    let balanced = run(Method::Laplacian, "RubberWhale") + run(Method::Laplacian, "Venus");
    assert!(rw < 0.26, "RubberWhale EPE {rw}");
    assert!(venus < 0.52, "Venus EPE {venus}");
    assert!(
        rw + venus < 2.0 * balanced,
        "fast {rw} + {venus} against balanced {balanced} (sum of the two)"
    );
}
