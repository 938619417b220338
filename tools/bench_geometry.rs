//! The geometry stages of registration, timed and measured against the ground truth:
//! `cargo run --release --example bench_geometry [-- DIR ...]` (default `meshes/sample`;
//! e.g. also `target/samples/hard` from `make_sample --preset hard`).
//!
//! Per sample folder and scan: building the scan's surface (BVH, normals, boundaries), the
//! rigid ICP, and the non-rigid fit with each regulariser; the vertex error against
//! `truth.json` (mean / p95 over the visible vertices and over all) of the rigid pose alone
//! and of each fit. Then the rigid-fit figures that tell a matching scan from a failed one
//! (the reference itself, a textured-box-like cube and a sphere of head size, the head
//! translated far away), and the non-rigid fit's time on the reference subdivided into 4×
//! the triangles. Set `RAYON_NUM_THREADS` to fix the thread count.

use std::path::{Path, PathBuf};
use std::time::Instant;
use uvtrack::geom::icp::{align_rigid, RigidFit, RigidParams};
use uvtrack::geom::nricp::{fit_nonrigid, NonRigidFit, NonRigidMethod, NonRigidParams};
use uvtrack::geom::{MeshRef, Similarity, Surface};
use uvtrack::mesh::{load_scan, LoadOptions};
use uvtrack::register::truth::Truth;

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn main() -> anyhow::Result<()> {
    let mut dirs: Vec<PathBuf> = std::env::args().skip(1).map(PathBuf::from).collect();
    if dirs.is_empty() {
        dirs.push("meshes/sample".into());
    }
    println!(
        "threads: {} (RAYON_NUM_THREADS)",
        rayon::current_num_threads()
    );
    for dir in &dirs {
        sample(dir)?;
    }
    let reference = load_scan(&dirs[0].join("neutral.obj"), &LoadOptions::geometry_only())?;
    rigid_cases(reference.positions(), reference.tris())?;
    subdivided(reference.positions(), reference.tris())?;
    Ok(())
}

fn sample(dir: &Path) -> anyhow::Result<()> {
    let truth = Truth::read(&dir.join("truth.json"))?;
    let reference = load_scan(&dir.join("neutral.obj"), &LoadOptions::geometry_only())?;
    let (rp, rt) = (reference.positions(), reference.tris());
    println!(
        "\n{}: reference {} vertices, {} triangles",
        dir.display(),
        rp.len(),
        rt.len()
    );
    println!(
        "{:8} {:>7} {:>7} {:>7} {:>7} | {:>6} {:>6} | {:>13} {:>13} {:>13} | {:>6} {:>6}",
        "scan",
        "surf ms",
        "icp ms",
        "lap ms",
        "aff ms",
        "rms",
        "inl",
        "rigid vis",
        "lap vis",
        "aff vis",
        "lapall",
        "affall"
    );
    let methods = [NonRigidMethod::Laplacian, NonRigidMethod::Affine];
    let mut sums = [[0.0f64; 4]; 3];
    let mut time_sums = [0.0f64; 4];
    let mut count = 0.0;
    for (name, path) in truth.scans.keys().zip(truth.scan_files(dir)) {
        let scan = load_scan(&path, &LoadOptions::geometry_only())?;
        let t = Instant::now();
        let surface = Surface::new(&scan).map_err(anyhow::Error::msg)?;
        let t_surf = ms(t);
        let t = Instant::now();
        let rigid = align_rigid(
            MeshRef::new(rp, rt)?,
            &surface,
            None,
            &RigidParams::default(),
        )?;
        let t_icp = ms(t);
        let mut posed = rp.to_vec();
        rigid.transform.apply_all(&mut posed);
        let (rv, ra) = truth.evaluate(name, &posed)?;
        let mut row = vec![(rv, ra)];
        let mut times = vec![];
        for m in methods {
            let t = Instant::now();
            let p = NonRigidParams {
                method: m,
                ..NonRigidParams::default()
            };
            let fit = fit_nonrigid(&posed, rt, &surface, &[], &p)?;
            times.push(ms(t));
            let (v, a) = truth.evaluate(name, &fit.positions)?;
            row.push((v, a));
            describe_fit(m.name(), &fit);
        }
        println!(
            "{:8} {:7.1} {:7.1} {:7.1} {:7.1} | {:6.3} {:6.3} | {:6.3}/{:6.3} {:6.3}/{:6.3} {:6.3}/{:6.3} | {:6.3} {:6.3}",
            name,
            t_surf,
            t_icp,
            times[0],
            times[1],
            rigid.rms,
            rigid.inlier_fraction,
            row[0].0.mean,
            row[0].0.p95,
            row[1].0.mean,
            row[1].0.p95,
            row[2].0.mean,
            row[2].0.p95,
            row[1].1.mean,
            row[2].1.mean,
        );
        for (k, (v, a)) in row.iter().enumerate() {
            sums[k][0] += v.mean;
            sums[k][1] += v.p95;
            sums[k][2] += a.mean;
            sums[k][3] += a.p95;
        }
        for (k, x) in [t_surf, t_icp, times[0], times[1]].iter().enumerate() {
            time_sums[k] += x;
        }
        count += 1.0;
    }
    println!("mean over scans (mm): visible mean / p95, all mean / p95; times (ms)");
    for (k, what) in ["rigid only", "laplacian", "affine"].iter().enumerate() {
        let s = sums[k].map(|x| x / count);
        println!(
            "  {what:11} {:6.3} / {:6.3}   {:6.3} / {:6.3}",
            s[0], s[1], s[2], s[3]
        );
    }
    let t = time_sums.map(|x| x / count);
    println!(
        "  surface {:.1}  icp {:.1}  laplacian {:.1}  affine {:.1}",
        t[0], t[1], t[2], t[3]
    );
    Ok(())
}

fn describe_fit(what: &str, f: &NonRigidFit) {
    if std::env::var_os("BENCH_VERBOSE").is_some() {
        println!(
            "    {what}: matched {:.3}, residual mean {:.3} median {:.3} rms {:.3}, displacement {:.3}, solves {}, levels {}, folds {}{}",
            f.matched_fraction,
            f.residual_mean,
            f.residual_median,
            f.residual_rms,
            f.mean_displacement,
            f.solves,
            f.levels,
            f.folds,
            if f.stopped_for_folds { " (stopped for folds)" } else { "" }
        );
    }
}

fn print_rigid(what: &str, f: &RigidFit, ms: f64) {
    println!(
        "  {what:28} rms {:8.3}  inliers {:5.3}  score {:7.3} (inlier distance {:.2})  start {:10} iterations {:3}  rotation {:6.2}°  translation {:8.2}  scale {:.4}  {:.0} ms",
        f.rms,
        f.inlier_fraction,
        f.score,
        f.inlier_distance,
        f.start.name(),
        f.iterations,
        f.transform.rotation_degrees(),
        f.transform.translation.norm(),
        f.transform.scale,
        ms
    );
}

/// A closed triangulated box (each face an m×m grid) of the given size, centred at `c`.
fn cuboid(size: [f32; 3], c: [f32; 3], m: usize) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let mut p = Vec::new();
    let mut t = Vec::new();
    for axis in 0..3 {
        for side in [-1.0f32, 1.0] {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            let base = p.len() as u32;
            for j in 0..=m {
                for i in 0..=m {
                    let mut q = [0.0f32; 3];
                    q[axis] = side * 0.5 * size[axis];
                    q[u] = (i as f32 / m as f32 - 0.5) * size[u];
                    q[v] = (j as f32 / m as f32 - 0.5) * size[v];
                    p.push([q[0] + c[0], q[1] + c[1], q[2] + c[2]]);
                }
            }
            let id = |i: usize, j: usize| base + (j * (m + 1) + i) as u32;
            for j in 0..m {
                for i in 0..m {
                    let (a, b, cc, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
                    // outward normals: flip the winding on the negative side
                    if side > 0.0 {
                        t.push([a, b, cc]);
                        t.push([a, cc, d]);
                    } else {
                        t.push([a, cc, b]);
                        t.push([a, d, cc]);
                    }
                }
            }
        }
    }
    (p, t)
}

/// A UV sphere of radius `r` centred at `c`.
fn sphere(r: f32, c: [f32; 3], rings: usize, segs: usize) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let mut p = vec![[c[0], c[1] + r, c[2]]];
    for i in 1..rings {
        let th = std::f32::consts::PI * i as f32 / rings as f32;
        for j in 0..segs {
            let ph = std::f32::consts::TAU * j as f32 / segs as f32;
            p.push([
                c[0] + r * th.sin() * ph.cos(),
                c[1] + r * th.cos(),
                c[2] - r * th.sin() * ph.sin(),
            ]);
        }
    }
    p.push([c[0], c[1] - r, c[2]]);
    let last = (p.len() - 1) as u32;
    let ring = |i: usize, j: usize| (1 + (i - 1) * segs + j % segs) as u32;
    let mut t = Vec::new();
    for j in 0..segs {
        t.push([0, ring(1, j), ring(1, j + 1)]);
        t.push([last, ring(rings - 1, j + 1), ring(rings - 1, j)]);
    }
    for i in 1..rings - 1 {
        for j in 0..segs {
            t.push([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)]);
            t.push([ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)]);
        }
    }
    (p, t)
}

fn rigid_cases(rp: &[[f32; 3]], rt: &[[u32; 3]]) -> anyhow::Result<()> {
    println!("\nrigid fit of the reference onto (default parameters; similarity where marked):");
    let moving = MeshRef::new(rp, rt)?;
    let (lo, hi) = uvtrack::geom::mesh3::bounds(rp);
    let c = [0, 1, 2].map(|k| (0.5 * (lo[k] + hi[k])) as f32);
    let size = [0, 1, 2].map(|k| (hi[k] - lo[k]) as f32);
    type Case = (String, Vec<[f32; 3]>, Vec<[u32; 3]>);
    let cases: Vec<Case> = {
        let (bp, bt) = cuboid(size, c, 40);
        let (sp, st) = sphere(0.5 * size[0].max(size[2]), c, 60, 120);
        let far = Similarity::translation(nalgebra::Vector3::new(3.0 * size[0] as f64, 0.0, 0.0));
        let mut fp = rp.to_vec();
        far.apply_all(&mut fp);
        vec![
            ("the reference itself".into(), rp.to_vec(), rt.to_vec()),
            ("a box of head size".into(), bp, bt),
            ("a sphere of head size".into(), sp, st),
            ("the head 3 widths away".into(), fp, rt.to_vec()),
        ]
    };
    for (name, p, t) in &cases {
        let surface = Surface::from_mesh(MeshRef::new(p, t)?)?;
        for scale in [false, true] {
            let params = RigidParams {
                scale,
                ..RigidParams::default()
            };
            let t0 = Instant::now();
            let f = align_rigid(moving, &surface, None, &params)?;
            let label = format!("{name}{}", if scale { " (sim.)" } else { "" });
            print_rigid(&label, &f, ms(t0));
        }
    }
    Ok(())
}

/// Splits every triangle into four at its edge midpoints (shared midpoints).
fn subdivide(p: &[[f32; 3]], t: &[[u32; 3]]) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let mut p = p.to_vec();
    let mut mid = std::collections::HashMap::new();
    let mut out = Vec::with_capacity(t.len() * 4);
    for tri in t {
        let mut m = [0u32; 3];
        for k in 0..3 {
            let (a, b) = (tri[k], tri[(k + 1) % 3]);
            let key = (a.min(b), a.max(b));
            m[k] = *mid.entry(key).or_insert_with(|| {
                let (x, y) = (p[a as usize], p[b as usize]);
                p.push([0, 1, 2].map(|c| 0.5 * (x[c] + y[c])));
                (p.len() - 1) as u32
            });
        }
        out.push([tri[0], m[0], m[2]]);
        out.push([tri[1], m[1], m[0]]);
        out.push([tri[2], m[2], m[1]]);
        out.push([m[0], m[1], m[2]]);
    }
    (p, out)
}

fn subdivided(rp: &[[f32; 3]], rt: &[[u32; 3]]) -> anyhow::Result<()> {
    // fit the reference and its subdivisions to the reference smoothly bulged (a known
    // smooth deformation), to see how the time grows with the vertex count
    println!(
        "\nnon-rigid fit time against mesh size (target: the reference with a smooth 8 mm bulge):"
    );
    let (lo, hi) = uvtrack::geom::mesh3::bounds(rp);
    let c = [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]));
    let r = 0.25 * (hi[0] - lo[0]);
    let bulge = |q: [f32; 3]| {
        let d2: f64 = (0..3).map(|k| (q[k] as f64 - c[k]).powi(2)).sum::<f64>() / (r * r);
        let s = 8.0 * (-d2).exp();
        [q[0], q[1], q[2] + s as f32]
    };
    let mut meshes = vec![(rp.to_vec(), rt.to_vec())];
    let s1 = subdivide(rp, rt);
    let s2 = subdivide(&s1.0, &s1.1);
    meshes.push(s1);
    meshes.push(s2);
    for (p, t) in &meshes {
        let target: Vec<[f32; 3]> = p.iter().map(|q| bulge(*q)).collect();
        let surface = Surface::from_mesh(MeshRef::new(&target, t)?)?;
        for m in [NonRigidMethod::Laplacian, NonRigidMethod::Affine] {
            let params = NonRigidParams {
                method: m,
                ..NonRigidParams::default()
            };
            let t0 = Instant::now();
            let f = fit_nonrigid(p, t, &surface, &[], &params)?;
            let el = ms(t0);
            let err: f64 = f
                .positions
                .iter()
                .zip(&target)
                .map(|(a, b)| {
                    (0..3)
                        .map(|k| (a[k] as f64 - b[k] as f64).powi(2))
                        .sum::<f64>()
                        .sqrt()
                })
                .sum::<f64>()
                / p.len() as f64;
            println!(
                "  {:7} vertices {:7} triangles {:9}: {:8.0} ms, {} solves, mean error to the known answer {:.3} mm",
                p.len(),
                t.len(),
                m.name(),
                el,
                f.solves,
                err
            );
        }
    }
    Ok(())
}
