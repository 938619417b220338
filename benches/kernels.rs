//! Criterion benchmarks of the flow's and the registration's kernels, on generated inputs
//! (no files): `cargo bench --bench kernels [-- FILTER]`. Each kernel at the size where it
//! runs in the pipeline (1024² maps; the weighted median and the whole flow smaller, so that
//! a run stays within a few minutes on 2 cores). Before/after figures of a change go into
//! its commit message; the whole-pipeline timings are in tools/bench_register.rs.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::hint::black_box;
use uvtrack::flow::median::{filter_flow, MedianParams, MedianScratch};
use uvtrack::flow::{estimate, FlowConfig, Method};
use uvtrack::image::{deriv_x, deriv_y, gaussian_blur_into, resize, warp_into, Image};

/// A textured test image: smooth blobs and fine stripes, `channels` planes, values in
/// [0, 1], displaced by `(dx, dy)` pixels (sampled analytically, so a shifted copy is exact).
fn texture(w: usize, h: usize, channels: usize, dx: f32, dy: f32) -> Image {
    let mut img = Image::new(w, h, channels);
    let n = w * h;
    for c in 0..channels {
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = (x as f32 - dx, y as f32 - dy);
                let k = 1.0 + c as f32 * 0.3;
                let v = 0.5
                    + 0.2 * (fx * 0.05 * k).sin() * (fy * 0.043).cos()
                    + 0.15 * (fx * 0.31 + fy * 0.17 * k).sin()
                    + 0.1 * ((fx * fx + fy * fy).sqrt() * 0.11).sin();
                img.data[c * n + y * w + x] = v.clamp(0.0, 1.0);
            }
        }
    }
    img
}

fn filters(c: &mut Criterion) {
    let (w, h) = (1024, 1024);
    let img = texture(w, h, 3, 0.0, 0.0);
    let mut out = Image::new(w, h, 3);
    let mut g = c.benchmark_group("filter");
    g.throughput(Throughput::Elements((w * h) as u64));
    g.bench_function("gaussian_blur σ1 3ch 1024²", |b| {
        b.iter(|| gaussian_blur_into(black_box(&img), 1.0, &mut out))
    });
    let plane = &img.data[..w * h];
    let mut d = vec![0.0f32; w * h];
    g.bench_function("deriv_x 1024²", |b| {
        b.iter(|| deriv_x(black_box(plane), w, &mut d))
    });
    g.bench_function("deriv_y 1024²", |b| {
        b.iter(|| deriv_y(black_box(plane), w, h, &mut d))
    });
    g.bench_function("resize 3ch 1024² → 768²", |b| {
        b.iter(|| resize(black_box(&img), 768, 768))
    });
    g.finish();
}

fn warping(c: &mut Criterion) {
    let (w, h) = (1024, 1024);
    let img = texture(w, h, 3, 0.0, 0.0);
    let u: Vec<f32> = (0..w * h)
        .map(|i| 3.0 * ((i % w) as f32 * 0.01).sin())
        .collect();
    let v: Vec<f32> = (0..w * h)
        .map(|i| 2.0 * ((i / w) as f32 * 0.013).cos())
        .collect();
    let mut out = Image::new(w, h, 3);
    let mut g = c.benchmark_group("warp");
    g.throughput(Throughput::Elements((w * h) as u64));
    g.bench_function("warp_into bilinear 3ch 1024²", |b| {
        b.iter(|| warp_into(black_box(&img), &u, &v, &mut out, None))
    });
    g.finish();
}

fn median(c: &mut Criterion) {
    let (w, h) = (512, 512);
    let guide = texture(w, h, 3, 0.0, 0.0);
    let base_u: Vec<f32> = (0..w * h)
        .map(|i| ((i % w) as f32 * 0.02).sin() + if i % 97 == 0 { 5.0 } else { 0.0 })
        .collect();
    let base_v: Vec<f32> = (0..w * h).map(|i| ((i / w) as f32 * 0.02).cos()).collect();
    let p = MedianParams::default();
    let mut s = MedianScratch::default();
    let mut g = c.benchmark_group("median");
    g.throughput(Throughput::Elements((w * h) as u64));
    for weighted in [false, true] {
        g.bench_with_input(
            BenchmarkId::new(
                "filter_flow 512²",
                if weighted { "weighted" } else { "plain" },
            ),
            &weighted,
            |b, &weighted| {
                b.iter_batched(
                    || (base_u.clone(), base_v.clone()),
                    |(mut u, mut v)| {
                        filter_flow(&mut u, &mut v, &guide, &p, weighted, None, &mut s)
                    },
                    criterion::BatchSize::LargeInput,
                )
            },
        );
    }
    g.finish();
}

fn whole_flow(c: &mut Criterion) {
    let (w, h) = (256, 256);
    let a = texture(w, h, 3, 0.0, 0.0);
    let b2 = texture(w, h, 3, 2.5, -1.5);
    let mut g = c.benchmark_group("flow");
    g.sample_size(10);
    g.throughput(Throughput::Elements((w * h) as u64));
    for m in [Method::Laplacian, Method::Brox, Method::Hs, Method::Lk] {
        let cfg = FlowConfig::new(m);
        g.bench_function(BenchmarkId::new("estimate 256²", m.name()), |bch| {
            bch.iter(|| estimate(black_box(&a), &b2, &cfg, &mut |_, _| {}).unwrap())
        });
    }
    g.finish();
}

fn carry(c: &mut Criterion) {
    // a 120 × 120 grid (14,400 vertices, about a reference's size) with a disc of 3,000
    // standing vertices
    let (nx, ny) = (120usize, 120usize);
    let mut fit = Vec::new();
    for y in 0..ny {
        for x in 0..nx {
            fit.push([x as f32, y as f32, 0.0]);
        }
    }
    let mut tris = Vec::new();
    for y in 0..ny - 1 {
        for x in 0..nx - 1 {
            let i = (y * nx + x) as u32;
            let n = nx as u32;
            tris.push([i, i + 1, i + n + 1]);
            tris.push([i, i + n + 1, i + n]);
        }
    }
    let followed: Vec<bool> = fit
        .iter()
        .map(|p| ((p[0] - 60.0).powi(2) + (p[1] - 60.0).powi(2)).sqrt() > 31.0)
        .collect();
    let positions: Vec<[f32; 3]> = fit
        .iter()
        .map(|p| [p[0] + 0.1 * (p[1] * 0.05).sin(), p[1], 0.0])
        .collect();
    c.bench_function("carry_correction 14,400 vertices", |b| {
        b.iter_batched(
            || (positions.clone(), followed.clone()),
            |(mut p, mut f)| {
                uvtrack::register::carry::carry_correction(&tris, &fit, &mut p, &mut f, 10.0)
                    .unwrap()
            },
            criterion::BatchSize::LargeInput,
        )
    });
}

criterion_group!(kernels, filters, warping, median, whole_flow, carry);
criterion_main!(kernels);
