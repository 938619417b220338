//! Times model building at scale on generated data: N shapes of V vertices (default 100 ×
//! 50,000), each the mean plus a random combination of 10 smooth modes plus noise, under a
//! random similarity. Reports generalised Procrustes, the Gram-route PCA, one projection
//! and the memory the data and the components take.
//!
//! `cargo run --release --example bench_model [-- N V]`

use std::time::Instant;
use uvtrack::model::pca::{Pca, Selection};
use uvtrack::model::procrustes::{generalised_procrustes, Align, GpaOptions, Similarity};
use uvtrack::model::{fit_shape, Rng};

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let n = args.first().copied().unwrap_or(100);
    let v = args.get(1).copied().unwrap_or(50_000);
    let mut rng = Rng::new(1);
    let base: Vec<[f32; 3]> = (0..v)
        .map(|i| {
            let t = i as f32 / v as f32;
            let a = t * 40.0;
            [100.0 * a.cos() * t, 100.0 * a.sin() * t, 80.0 * t]
        })
        .collect();
    let t0 = Instant::now();
    let shapes: Vec<Vec<[f32; 3]>> = (0..n)
        .map(|_| {
            let w: Vec<f32> = (0..10).map(|_| rng.normal() as f32).collect();
            let sim = Similarity {
                scale: 1.0 + 0.05 * rng.normal(),
                rotation: *nalgebra::Rotation3::from_euler_angles(
                    0.1 * rng.normal(),
                    0.1 * rng.normal(),
                    0.1 * rng.normal(),
                )
                .matrix(),
                translation: nalgebra::Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 5.0,
            };
            let mut s: Vec<[f32; 3]> = base
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let t = i as f32 / v as f32;
                    let mut d = 0.0;
                    for (k, wk) in w.iter().enumerate() {
                        d += wk * (t * (k + 1) as f32 * 3.0).sin() * 2.0 / (k + 1) as f32;
                    }
                    [
                        p[0] + d,
                        p[1] - 0.5 * d,
                        p[2] + 0.3 * d + 0.01 * rng.normal() as f32,
                    ]
                })
                .collect();
            sim.apply_all(&mut s);
            s
        })
        .collect();
    eprintln!("generated {n} × {v} in {:.2} s", t0.elapsed().as_secs_f64());
    let t = Instant::now();
    let gpa = generalised_procrustes(&shapes, &GpaOptions::new(Align::Procrustes)).unwrap();
    let t_gpa = t.elapsed().as_secs_f64();
    let mut aligned = shapes.clone();
    for (s, tr) in aligned.iter_mut().zip(&gpa.transforms) {
        tr.apply_all(s);
    }
    let rows: Vec<&[f32]> = aligned.iter().map(|s| s.as_flattened()).collect();
    let t = Instant::now();
    let pca = Pca::fit(&rows, Selection::Variance(0.98)).unwrap();
    let t_pca = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let fit = fit_shape(&pca, Align::Procrustes, &shapes[0], pca.kept()).unwrap();
    let t_fit = t.elapsed().as_secs_f64();
    let data_mb = (n * v * 12) as f64 / 1e6;
    let comp_mb = (pca.kept() * v * 12) as f64 / 1e6;
    println!(
        "{n} shapes × {v} vertices ({} threads): GPA {t_gpa:.2} s ({} iterations), PCA {t_pca:.2} s ({} modes for 98 %, mode 1 {:.1} %), project {t_fit:.3} s (mean error {:.4}); data {data_mb:.0} MB, components {comp_mb:.0} MB, Gram {} kB",
        rayon::current_num_threads(),
        gpa.iterations,
        pca.kept(),
        100.0 * pca.explained_ratio()[0],
        fit.mean_error,
        n * n * 8 / 1000
    );
}
