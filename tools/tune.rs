//! Quick tuning driver: `cargo run --release --example tune -- [key=value ...]`.
use std::path::Path;
use std::time::Instant;
use uvtrack::flow::{flow_error, Flow, Reference, VariationalParams};
use uvtrack::geom::TriMesh2;

fn main() {
    let mut p = VariationalParams::laplacian();
    let mut seqs: Vec<String> = [
        "Dimetrodon",
        "Grove2",
        "Grove3",
        "Hydrangea",
        "RubberWhale",
        "Urban2",
        "Urban3",
        "Venus",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut spacing = 10.0f32;
    let mut grey = false;
    let mut lighting = uvtrack::image::Lighting::None;
    let mut out: Option<String> = None;
    // each pair solved this many times, the fastest kept (timings on a noisy machine)
    let mut reps = 1usize;
    if std::env::args().any(|a| a == "hs=true") {
        p = VariationalParams::horn_schunck();
    }
    for a in std::env::args().skip(1) {
        let (k, v) = a.split_once('=').unwrap();
        match k {
            "alpha" => p.alpha = v.parse().unwrap(),
            "gamma" => p.gamma = v.parse().unwrap(),
            "zeta" => p.zeta = v.parse().unwrap(),
            "warps" => p.warps = v.parse().unwrap(),
            "inner" => p.inner = v.parse().unwrap(),
            "sor" => p.sor_iters = v.parse().unwrap(),
            "pre" => p.presmooth = v.parse().unwrap(),
            "damp" => p.damping = v.parse().unwrap(),
            "omega" => p.omega = v.parse().unwrap(),
            "median" => p.median.radius = v.parse().unwrap(),
            "wmr" => p.median.weighted_radius = v.parse().unwrap(),
            "wss" => p.median.sigma_space = v.parse().unwrap(),
            "wsc" => p.median.sigma_colour = v.parse().unwrap(),
            "wevery" => p.median.weighted_every = v.parse().unwrap(),
            "wthr" => p.median.boundary_threshold = v.parse().unwrap(),
            "min" => p.min_size = v.parse().unwrap(),
            "ratio" => p.ratio = v.parse().unwrap(),
            "exponent" => p.data_exponent = v.parse().unwrap(),
            "norm" => p.normalise = v.parse().unwrap(),
            "occe" => p.median.sigma_occ_error = v.parse().unwrap(),
            "occd" => p.median.sigma_occ_div = v.parse().unwrap(),
            "pfrom" => p.median.plain_from = v.parse().unwrap(),
            "levels" => p.mesh_levels = v.parse().unwrap(),
            "finest" => p.finest_level = v.parse().unwrap(),
            "preset" => {
                use clap::ValueEnum;
                uvtrack::flow::Preset::from_str(v, true)
                    .unwrap()
                    .apply(&mut p)
            }
            "deformed" => p.deformed_weights = v.parse().unwrap(),
            "spacing" => spacing = v.parse().unwrap(),
            "grey" => grey = v.parse().unwrap(),
            "lighting" => {
                use clap::ValueEnum;
                lighting = uvtrack::image::Lighting::from_str(v, true).unwrap()
            }
            "out" => out = Some(v.to_string()),
            "reps" => reps = v.parse().unwrap(),
            "hs" => {}
            "seqs" => seqs = v.split(',').map(|s| s.to_string()).collect(),
            _ => panic!("unknown {k}"),
        }
    }
    let root = Path::new("../shared/data/middlebury");
    let (mut se, mut sa, mut st) = (0.0, 0.0, 0.0);
    for s in &seqs {
        let mut i1 = uvtrack::image::load(&root.join(s).join("frame10.png")).unwrap();
        let mut i2 = uvtrack::image::load(&root.join(s).join("frame11.png")).unwrap();
        if grey {
            i1 = i1.to_grey();
            i2 = i2.to_grey();
        }
        let gt = Flow::read_flo(&root.join(s).join("flow10.flo")).unwrap();
        let (mut dt, mut t_ref) = (f64::INFINITY, f64::INFINITY);
        let mut f = None;
        for _ in 0..reps.max(1) {
            let t = Instant::now();
            let (j1, j2) = (
                uvtrack::image::normalize(&i1, None, lighting).unwrap(),
                uvtrack::image::normalize(&i2, None, lighting).unwrap(),
            );
            let mesh = TriMesh2::regular_grid(j1.width, j1.height, spacing);
            let r = Reference::new(&j1, None, Some(&mesh), &p).unwrap();
            t_ref = t_ref.min(t.elapsed().as_secs_f64());
            f = Some(r.flow_to(&j2, None, &mut |_, _| {}).unwrap());
            dt = dt.min(t.elapsed().as_secs_f64());
        }
        let f = f.unwrap();
        let e = flow_error(&f, &gt).unwrap();
        if let Some(o) = &out {
            f.write_color_png(Path::new(&format!("{o}_{s}.png")), Some(gt.max_magnitude()))
                .unwrap();
            gt.write_color_png(Path::new(&format!("{o}_{s}_gt.png")), None)
                .unwrap();
        }
        println!(
            "{s:12} epe {:.3} aae {:.2} t {:.3} (reference {t_ref:.3})",
            e.epe, e.aae, dt
        );
        se += e.epe;
        sa += e.aae;
        st += dt;
    }
    let n = seqs.len() as f64;
    println!(
        "MEAN epe {:.4} aae {:.3} t {:.4}  {:?}",
        se / n,
        sa / n,
        st / n,
        p
    );
}
