//! Timings for scans and UV geometry: `cargo run --release --example bench_mesh`.
//!
//! Generates, in a temporary directory, a ~100k-vertex OBJ (a curved sheet with a UV grid,
//! two triangles per square) with a 4096² PNG texture, then times: loading (geometry only,
//! and with the texture), rasterising the UV layout at 1024², locating 1e5 points, the flip
//! analysis at 1024². It also compares the crate's uniform-grid locator with parry2d's
//! `TriMesh` (BVH) point projection on a 20k-triangle layout.

use parry2d::math::Vector;
use parry2d::query::PointQueryWithLocation;
use parry2d::shape::TriMesh;
use std::io::Write;
use std::time::Instant;
use uvtrack::image::Image;
use uvtrack::mesh::{load_scan, LoadOptions};
use uvtrack::uv::{analyse_flips, rasterise, FlipParams, UvLocator};

fn lcg(s: &mut u64) -> f32 {
    *s = s
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (*s >> 40) as f32 / (1u64 << 24) as f32
}

/// A jittered n×n grid layout over [0.02, 0.98]².
fn layout(n: usize, seed: u64) -> (Vec<[f32; 2]>, Vec<[u32; 3]>) {
    let mut s = seed;
    let h = 0.96 / n as f32;
    let mut uvs = Vec::with_capacity((n + 1) * (n + 1));
    for j in 0..=n {
        for i in 0..=n {
            let (ji, jj) = if i > 0 && j > 0 && i < n && j < n {
                ((lcg(&mut s) - 0.5) * 0.4 * h, (lcg(&mut s) - 0.5) * 0.4 * h)
            } else {
                (0.0, 0.0)
            };
            uvs.push([0.02 + i as f32 * h + ji, 0.02 + j as f32 * h + jj]);
        }
    }
    let id = |i: usize, j: usize| (j * (n + 1) + i) as u32;
    let mut tris = Vec::with_capacity(2 * n * n);
    for j in 0..n {
        for i in 0..n {
            tris.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            tris.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    (uvs, tris)
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn main() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let n = 316; // 317² = 100,489 vertices, 199,712 triangles
    let (uvs, tris) = layout(n, 7);
    let obj = dir.path().join("bench.obj");
    {
        let mut w = std::io::BufWriter::new(std::fs::File::create(&obj)?);
        writeln!(w, "mtllib bench.mtl\nusemtl skin")?;
        for p in &uvs {
            let (x, y) = (p[0] - 0.5, p[1] - 0.5);
            writeln!(w, "v {} {} {}", x, y, 0.3 * (x * x + y * y))?;
        }
        for p in &uvs {
            writeln!(w, "vt {} {}", p[0], p[1])?;
        }
        for t in &tris {
            let [a, b, c] = t.map(|i| i + 1);
            writeln!(w, "f {a}/{a} {b}/{b} {c}/{c}")?;
        }
    }
    std::fs::write(
        dir.path().join("bench.mtl"),
        "newmtl skin\nmap_Kd bench.png\n",
    )?;
    let side = 4096;
    let mut tex = Image::new(side, side, 3);
    for c in 0..3 {
        let plane = tex.plane_mut(c);
        for y in 0..side {
            for x in 0..side {
                plane[y * side + x] = ((x + y * (c + 1)) % 256) as f32 / 255.0;
            }
        }
    }
    uvtrack::image::save_png(&tex, &dir.path().join("bench.png"))?;
    drop(tex);
    let mb = std::fs::metadata(&obj)?.len() as f64 / 1e6;
    println!(
        "mesh: {} vertices, {} triangles, OBJ {mb:.1} MB, texture {side}² PNG; {} threads",
        uvs.len(),
        tris.len(),
        rayon::current_num_threads()
    );

    let t = Instant::now();
    let geo = load_scan(&obj, &LoadOptions::geometry_only())?;
    println!("load OBJ, geometry only           {:8.1} ms", ms(t));
    let t = Instant::now();
    let scan = load_scan(&obj, &LoadOptions::default())?;
    println!("load OBJ + MTL + 4096² PNG texture {:8.1} ms", ms(t));
    assert_eq!(geo.positions().len(), scan.positions().len());

    let t = Instant::now();
    let r = rasterise(scan.uvs(), scan.uv_tris(), 1024, 1024)?;
    println!(
        "rasterise UV layout at 1024²       {:8.1} ms  ({} texels covered)",
        ms(t),
        r.covered()
    );

    let mut s = 99u64;
    let pts: Vec<[f32; 2]> = (0..100_000).map(|_| [lcg(&mut s), lcg(&mut s)]).collect();
    let t = Instant::now();
    let loc = UvLocator::new(scan.uvs(), scan.uv_tris())?;
    let build = ms(t);
    let t = Instant::now();
    let mut inside = 0;
    for p in &pts {
        if loc.locate(*p).is_some_and(|l| l.is_inside()) {
            inside += 1;
        }
    }
    println!(
        "locate 1e5 points (grid)           {:8.1} ms  (+{build:.1} ms build; {inside} inside)",
        ms(t)
    );

    let t = Instant::now();
    let rep = analyse_flips(scan.uvs(), scan.uv_tris(), &FlipParams::default())?;
    println!(
        "flips at 1024²                     {:8.1} ms  ({} flipped, {} islands)",
        ms(t),
        rep.flipped,
        rep.islands
    );

    // Locator comparison on a 20k-triangle layout.
    let (u2, t2) = layout(100, 3);
    println!(
        "\nlocator comparison: {} triangles, 1e5 points (20% outside the layout)",
        t2.len()
    );
    let pts: Vec<[f32; 2]> = (0..100_000)
        .map(|_| [lcg(&mut s) * 1.1 - 0.05, lcg(&mut s) * 1.1 - 0.05])
        .collect();
    let t = Instant::now();
    let grid = UvLocator::new(&u2, &t2)?;
    let gb = ms(t);
    let t = Instant::now();
    let mut gsum = 0u64;
    for p in &pts {
        gsum += grid.locate(*p).map(|l| l.tri as u64).unwrap_or(0);
    }
    println!(
        "  uniform grid (kept)  build {gb:6.1} ms  query {:7.1} ms",
        ms(t)
    );
    let t = Instant::now();
    let mesh = TriMesh::new(
        u2.iter().map(|p| Vector::new(p[0], p[1])).collect(),
        t2.clone(),
    )
    .expect("the layout has triangles");
    let pb = ms(t);
    let t = Instant::now();
    let pres: Vec<(f32, u32)> = pts
        .iter()
        .map(|p| {
            let q = Vector::new(p[0], p[1]);
            let (proj, (tri, _)) = mesh.project_local_point_and_get_location(q, true);
            ((proj.point - q).length(), tri)
        })
        .collect();
    let pq = ms(t);
    let mut agree = 0;
    let mut max_dd = 0.0f32;
    for (p, &(d, tri)) in pts.iter().zip(&pres) {
        let g = grid.locate(*p).expect("finite point");
        agree += (g.tri == tri) as usize;
        max_dd = max_dd.max((g.distance - d).abs());
    }
    let psum: u64 = pres.iter().map(|&(_, t)| t as u64).sum();
    println!(
        "  parry2d TriMesh BVH  build {pb:6.1} ms  query {pq:7.1} ms  \n  same triangle for {agree} of 1e5 points, largest distance difference {max_dd:.2e} (the rest are ties at shared vertices/edges)"
    );
    let _ = (gsum, psum);
    Ok(())
}
