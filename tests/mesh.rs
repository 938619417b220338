//! Scans in and out (real scans and crafted meshes), UV rasterising, location, islands and
//! flip analysis with known answers, and clean errors on bad input.

use std::path::{Path, PathBuf};
use uvtrack::mesh::{load_scan, read_obj, write_glb, write_obj, LoadOptions, Scan, ScanParts};
use uvtrack::uv::{
    analyse_flips, behind_in_part, coverage_count, rasterise, uv_islands, FlipParams, UvLocator,
};

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}
fn head() -> PathBuf {
    repo("meshes/lee_perry_smith/head.obj")
}
fn ict() -> PathBuf {
    repo("meshes/ict_facekit/generic_neutral_mesh.obj")
}
fn head_opts() -> LoadOptions {
    LoadOptions {
        mtl_override: Some(repo("meshes/lee_perry_smith/head.mtl")),
        require_texture: true,
        ..Default::default()
    }
}

/// An n×n grid of squares over [x0, x0+s]², two triangles each, one uv per vertex.
fn grid(n: usize, x0: f32, s: f32) -> (Vec<[f32; 2]>, Vec<[u32; 3]>) {
    let mut uvs = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            uvs.push([x0 + s * i as f32 / n as f32, x0 + s * j as f32 / n as f32]);
        }
    }
    let id = |i: usize, j: usize| (j * (n + 1) + i) as u32;
    let mut tris = Vec::new();
    for j in 0..n {
        for i in 0..n {
            tris.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            tris.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    (uvs, tris)
}

fn scan_from_uv(uvs: Vec<[f32; 2]>, tris: Vec<[u32; 3]>) -> Scan {
    let positions = uvs.iter().map(|p| [p[0], p[1], 0.0]).collect();
    Scan::new(ScanParts {
        positions,
        tris: tris.clone(),
        uvs,
        uv_tris: tris,
        ..Default::default()
    })
    .unwrap()
}

#[test]
fn head_loads_with_texture_and_counts() {
    let s = load_scan(&head(), &head_opts()).unwrap();
    assert_eq!(s.positions().len(), 8844);
    assert_eq!(s.tris().len(), 17684);
    assert_eq!(s.uvs().len(), 8937);
    assert_eq!(s.normals().len(), 8844);
    let t = s.texture().unwrap();
    assert_eq!((t.width, t.height, t.channels), (2048, 2048, 3));
    // vertex 0 is the first `v` line
    assert_eq!(s.positions()[0], [1.5103, 2.6055, 0.3272]);
    // without the MTL override: geometry only, no texture (head.obj has no mtllib)
    let g = load_scan(&head(), &LoadOptions::default()).unwrap();
    assert!(g.texture().is_none());
    let e = load_scan(
        &head(),
        &LoadOptions {
            require_texture: true,
            ..Default::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("head.obj") && e.contains("texture"), "{e}");
}

fn assert_same_obj(a: &Scan, b: &Scan) {
    assert_eq!(a.positions(), b.positions());
    assert_eq!(a.tris(), b.tris());
    assert_eq!(a.uvs(), b.uvs());
    assert_eq!(a.uv_tris(), b.uv_tris());
    assert_eq!(a.normals(), b.normals());
    assert_eq!(a.normal_tris(), b.normal_tris());
}

#[test]
fn head_round_trips_through_obj_and_glb() {
    let dir = tempfile::tempdir().unwrap();
    let s = load_scan(&head(), &head_opts()).unwrap();
    let out = dir.path().join("copy.obj");
    write_obj(&s, &out).unwrap();
    assert!(dir.path().join("copy.mtl").is_file() && dir.path().join("copy.png").is_file());
    let back = load_scan(&out, &LoadOptions::default()).unwrap();
    assert_same_obj(&s, &back);
    let (t0, t1) = (s.texture().unwrap(), back.texture().unwrap());
    assert_eq!((t0.width, t0.height), (t1.width, t1.height));
    assert!(t0
        .data
        .iter()
        .zip(&t1.data)
        .all(|(a, b)| (a - b).abs() <= 0.5 / 255.0 + 1e-6));

    let glb = dir.path().join("copy.glb");
    write_glb(&s, &glb).unwrap();
    let g = load_scan(&glb, &LoadOptions::default()).unwrap();
    let n = s.positions().len();
    assert!(g.positions().len() >= n);
    assert_eq!(&g.positions()[..n], s.positions());
    let src = g.source_vertex().expect("seam mapping");
    assert!(src[..n].iter().enumerate().all(|(i, &v)| v as usize == i));
    for (i, &v) in src.iter().enumerate() {
        assert_eq!(g.positions()[i], s.positions()[v as usize]);
    }
    assert_eq!(g.tris().len(), s.tris().len());
    for f in 0..s.tris().len() {
        let mapped = g.tris()[f].map(|v| src[v as usize]);
        assert_eq!(mapped, s.tris()[f], "face {f}");
        for k in 0..3 {
            let a = s.uvs()[s.uv_tris()[f][k] as usize];
            let b = g.uvs()[g.uv_tris()[f][k] as usize];
            assert!(
                (a[0] - b[0]).abs() < 1e-6 && (a[1] - b[1]).abs() < 1e-6,
                "face {f}"
            );
        }
    }
    assert_eq!(g.texture().unwrap().width, 2048);
}

#[test]
fn ict_loads_quads_triangulated_and_round_trips() {
    let s = load_scan(&ict(), &LoadOptions::geometry_only()).unwrap();
    assert_eq!(s.positions().len(), 26719);
    assert_eq!(s.uvs().len(), 28911);
    // 26,384 faces: 25,836 quads and 548 triangles (the data is not all quads).
    assert_eq!(s.tris().len(), 25836 * 2 + 548);
    // first face `f 874/1 12/2 871/3 873/4`, fanned from its first corner
    assert_eq!(s.tris()[0], [873, 11, 870]);
    assert_eq!(s.tris()[1], [873, 870, 872]);
    assert_eq!(s.uv_tris()[1], [0, 2, 3]);
    // its MTL has no texture maps: with textures wanted, still no texture, no error
    assert!(load_scan(&ict(), &LoadOptions::default())
        .unwrap()
        .texture()
        .is_none());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ict.obj");
    write_obj(&s, &out).unwrap();
    let back = load_scan(&out, &LoadOptions::default()).unwrap();
    assert_same_obj(&s, &back);
    // per-face materials: 12 `usemtl` groups, kept by the OBJ writer
    assert_eq!(s.material_names().len(), 12);
    assert_eq!(s.face_materials().len(), s.tris().len());
    assert_eq!(back.material_names(), s.material_names());
    assert_eq!(back.face_materials(), s.face_materials());
    let face = s
        .material_names()
        .iter()
        .position(|n| n == "M_Face")
        .unwrap() as u32;
    assert_eq!(
        s.face_materials().iter().filter(|&&m| m == face).count(),
        18460
    );
    let glb = dir.path().join("ict.glb");
    write_glb(&s, &glb).unwrap();
    let g = load_scan(&glb, &LoadOptions::default()).unwrap();
    assert_eq!(&g.positions()[..26719], s.positions());
    let u = uv_islands(s.uvs(), s.uv_tris()).unwrap();
    let r = analyse_flips(s.uvs(), s.uv_tris(), &FlipParams::default()).unwrap();
    assert_eq!(r.islands, u.count);
    assert_eq!(r.tiles.len(), 7, "{:?}", r.tiles);
}

#[test]
fn writers_refuse_to_overwrite_inputs() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("a.obj");
    let (uvs, tris) = grid(2, 0.0, 1.0);
    write_obj(&scan_from_uv(uvs, tris), &p).unwrap();
    let s = read_obj(&p, &LoadOptions::default()).unwrap();
    let e = write_obj(&s, &p).unwrap_err().to_string();
    assert!(e.contains("overwrite"), "{e}");
}

#[test]
fn grid_with_k_flipped_triangles() {
    let (uvs, mut tris) = grid(20, 0.05, 0.9);
    let flip = [3usize, 77, 150, 151, 400, 799];
    for &f in &flip {
        tris[f].swap(1, 2);
    }
    let r = analyse_flips(&uvs, &tris, &FlipParams::default()).unwrap();
    assert_eq!(r.flipped, flip.len());
    assert_eq!(
        r.flipped_faces,
        flip.iter().map(|&f| f as u32).collect::<Vec<_>>()
    );
    assert_eq!(r.degenerate, 0);
    assert_eq!(r.islands, 1);
    // rotating the layout changes no flip or degenerate count
    for deg in [37.0f32, 90.0, 181.0] {
        let (s, c) = deg.to_radians().sin_cos();
        let rot: Vec<[f32; 2]> = uvs
            .iter()
            .map(|p| {
                let (x, y) = (p[0] - 0.5, p[1] - 0.5);
                [0.5 + c * x - s * y, 0.5 + s * x + c * y]
            })
            .collect();
        let rr = analyse_flips(&rot, &tris, &FlipParams::default()).unwrap();
        assert_eq!(rr.flipped_faces, r.flipped_faces, "rotated {deg}°");
        assert_eq!(rr.degenerate, 0);
    }
}

#[test]
fn one_degenerate_triangle() {
    let (mut uvs, mut tris) = grid(4, 0.1, 0.8);
    // a separate triangle with three collinear uvs
    let b = uvs.len() as u32;
    uvs.extend([[0.9, 0.9], [0.95, 0.95], [0.925, 0.925]]);
    tris.push([b, b + 1, b + 2]);
    let r = analyse_flips(&uvs, &tris, &FlipParams::default()).unwrap();
    assert_eq!(r.degenerate, 1);
    assert_eq!(r.degenerate_faces, vec![tris.len() as u32 - 1]);
    assert_eq!(r.flipped, 0);
    assert_eq!(r.islands, 2);
}

#[test]
fn two_overlapping_islands_overlap_area() {
    let (mut uvs, mut tris) = grid(3, 0.1, 0.4); // [0.1, 0.5]²
    let (u2, t2) = grid(5, 0.3, 0.4); // [0.3, 0.7]²
    let b = uvs.len() as u32;
    uvs.extend(u2);
    tris.extend(t2.iter().map(|t| t.map(|i| i + b)));
    let res = 1000;
    let r = analyse_flips(
        &uvs,
        &tris,
        &FlipParams {
            resolution: res,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(r.islands, 2);
    assert_eq!(r.flipped, 0);
    let expect = 0.2f64 * 0.2 * (res * res) as f64; // 40,000 texels
    let got = r.overlapping_texels as f64;
    // boundary texels: at most one row/column per side of the overlap square
    assert!((got - expect).abs() <= 4.0 * 200.0, "{got} vs {expect}");
    // the same islands as two groups (materials): no overlap within a group
    let groups: Vec<u32> = (0..tris.len()).map(|i| (i >= 18) as u32).collect();
    let g = uvtrack::uv::analyse_flips_by_group(&uvs, &tris, Some(&groups), &FlipParams::default())
        .unwrap();
    assert_eq!(g.overlapping_texels, 0);
    assert_eq!(g.tiles.len(), 2);
    assert_eq!(g.tiles[1].group, Some(1));
    // within one island, shared edges are never counted twice
    let (gu, gt) = grid(16, 0.0, 1.0);
    let c = coverage_count(&gu, &gt, None, [0, 0], 256, 256).unwrap();
    assert!(
        c.iter().all(|&k| k == 1),
        "watertight grid covers each texel once"
    );
}

#[test]
fn behind_in_part_finds_what_a_nearer_triangle_hides() {
    // a watertight 4×4 grid over [0.1, 0.5]² at depth 1 (cells 0.1 wide); a triangle in
    // front of it (depth 2) over u, v >= 0.3, u + v <= 1.2; one far from both; and a
    // sliver at depth 1.5 under the front triangle, a quarter texel wide at 256²
    let (mut uvs, mut tris) = grid(4, 0.1, 0.4);
    let grid_tris = tris.len();
    let mut depth = vec![[1.0f32; 3]; grid_tris];
    let b = uvs.len() as u32;
    uvs.extend([[0.3, 0.3], [0.9, 0.3], [0.3, 0.9]]);
    tris.push([b, b + 1, b + 2]);
    depth.push([2.0; 3]);
    uvs.extend([[0.8, 0.05], [0.95, 0.05], [0.8, 0.2]]);
    tris.push([b + 3, b + 4, b + 5]);
    depth.push([0.5; 3]);
    let w = 0.25 / 256.0;
    uvs.extend([[0.35, 0.31], [0.35 + w, 0.31], [0.35, 0.6]]);
    tris.push([b + 6, b + 7, b + 8]);
    depth.push([1.5; 3]);
    let (front, lone, sliver) = (grid_tris, grid_tris + 1, grid_tris + 2);
    let all: Vec<u32> = (0..tris.len() as u32).collect();
    for res in [256, 1000] {
        let hidden = behind_in_part(&uvs, &tris, &all, &depth, res, res).unwrap();
        // the cells with u, v >= 0.3 lie under the front triangle; the others at most
        // share an edge with it, which covers no texel centre twice
        let mut under = 0;
        for (f, t) in tris.iter().enumerate().take(grid_tris) {
            let hi = |k: usize| t.iter().map(|&v| uvs[v as usize][k]).fold(0.0f32, f32::max);
            let expect = hi(0) > 0.31 && hi(1) > 0.31;
            under += expect as usize;
            assert_eq!(hidden[f], expect, "grid triangle {f} at {res}²");
        }
        assert_eq!(under, 8, "four cells, two triangles each");
        assert!(!hidden[front], "the front triangle is behind nothing");
        assert!(!hidden[lone], "the lone triangle is behind nothing");
        // at 1000² the sliver (0.98 texel wide at its base) covers texel centres, all of
        // them under the front triangle
        if res == 1000 {
            assert!(hidden[sliver], "the sliver is behind the front triangle");
        }
        // of a subset without the front triangle and the sliver: nothing (a watertight
        // grid hides nothing of itself)
        let some: Vec<u32> = (0..grid_tris as u32).chain([lone as u32]).collect();
        let hidden = behind_in_part(&uvs, &tris, &some, &depth, res, res).unwrap();
        assert!(hidden.iter().all(|&h| !h), "{res}²");
    }
}

#[test]
fn raster_is_watertight_on_texel_centres() {
    // vertices exactly on texel centres of a 64² raster stress the fill rule
    let n = 8;
    let mut uvs = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            let px = |k: usize| (k as f32 * 63.0 / n as f32).round();
            uvs.push([(px(i) + 0.5) / 64.0, 1.0 - (px(j) + 0.5) / 64.0]);
        }
    }
    let id = |i: usize, j: usize| (j * (n + 1) + i) as u32;
    let mut tris = Vec::new();
    for j in 0..n {
        for i in 0..n {
            tris.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            tris.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    let c = coverage_count(&uvs, &tris, None, [0, 0], 64, 64).unwrap();
    let r = rasterise(&uvs, &tris, 64, 64).unwrap();
    // the grid spans texel centres 0..=63 in both directions: every texel once, except the
    // texels on the grid's bottom/right outer boundary, which the fill rule leaves out
    assert!(c.iter().all(|&k| k <= 1));
    let covered = c.iter().filter(|&&k| k == 1).count();
    assert!((63 * 63..=64 * 64).contains(&covered), "{covered}");
    assert_eq!(r.covered(), covered);
    // barycentrics reconstruct the texel centre
    for y in (0..64).step_by(7) {
        for x in (0..64).step_by(5) {
            let h = r.at(x, y);
            if h.tri == u32::MAX {
                continue;
            }
            let t = tris[h.tri as usize];
            let u: f32 = (0..3).map(|k| h.bary[k] * uvs[t[k] as usize][0]).sum();
            let v: f32 = (0..3).map(|k| h.bary[k] * uvs[t[k] as usize][1]).sum();
            assert!((u - (x as f32 + 0.5) / 64.0).abs() < 1e-5);
            assert!((v - (1.0 - (y as f32 + 0.5) / 64.0)).abs() < 1e-5);
        }
    }
}

#[test]
fn locate_inside_on_edges_and_outside() {
    let (uvs, tris) = grid(10, 0.0, 1.0);
    let loc = UvLocator::new(&uvs, &tris).unwrap();
    // every vertex and every edge midpoint finds a triangle holding it
    for (i, p) in uvs.iter().enumerate() {
        let l = loc
            .locate_inside(*p)
            .unwrap_or_else(|| panic!("vertex {i}"));
        assert!(l.is_inside());
    }
    for t in &tris {
        for k in 0..3 {
            let (a, b) = (uvs[t[k] as usize], uvs[t[(k + 1) % 3] as usize]);
            let m = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
            assert!(loc.locate_inside(m).is_some(), "edge midpoint {m:?}");
        }
    }
    // interior points: barycentrics reconstruct the point
    let mut s = 12345u64;
    for _ in 0..1000 {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let p = [
            (s >> 40) as f32 / (1u64 << 24) as f32,
            (s >> 16 & 0xffffff) as f32 / (1u64 << 24) as f32,
        ];
        let l = loc.locate(p).unwrap();
        assert!(l.is_inside());
        let t = tris[l.tri as usize];
        let q: [f32; 2] = [0, 1].map(|c| (0..3).map(|k| l.bary[k] * uvs[t[k] as usize][c]).sum());
        assert!((q[0] - p[0]).abs() < 1e-5 && (q[1] - p[1]).abs() < 1e-5);
    }
    // outside: nearest triangle and distance
    let l = loc.locate([1.25, 0.5]).unwrap();
    assert!(!l.is_inside());
    assert!((l.distance - 0.25).abs() < 1e-6, "{}", l.distance);
    assert!(loc.locate_inside([1.25, 0.5]).is_none());
    let l = loc.locate([-3.0, -4.0]).unwrap();
    assert!((l.distance - 5.0).abs() < 1e-5);
    assert_eq!(
        tris[l.tri as usize]
            .map(|v| uvs[v as usize])
            .iter()
            .filter(|p| **p == [0.0, 0.0])
            .count(),
        1
    );
}

#[test]
fn islands_from_shared_uv_indices() {
    let (mut uvs, mut tris) = grid(2, 0.0, 0.4);
    let (u2, t2) = grid(2, 0.5, 0.4);
    let b = uvs.len() as u32;
    uvs.extend(u2);
    tris.extend(t2.iter().map(|t| t.map(|i| i + b)));
    let i = uv_islands(&uvs, &tris).unwrap();
    assert_eq!(i.count, 2);
    assert!(i.tri_island[..8].iter().all(|&x| x == 0));
    assert!(i.tri_island[8..].iter().all(|&x| x == 1));
}

// ---- bad input ----

fn write(dir: &Path, name: &str, text: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn err(p: &Path, opts: &LoadOptions) -> String {
    match load_scan(p, opts) {
        Ok(_) => panic!("{} loaded without error", p.display()),
        Err(e) => format!("{e:#}"),
    }
}

const TRI: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n";

#[test]
fn bad_obj_inputs_are_clear_errors() {
    let d = tempfile::tempdir().unwrap();
    let d = d.path();
    let opts = LoadOptions::default();
    // truncated in the middle of a face line
    let bytes = std::fs::read(head()).unwrap();
    let last_face = bytes.windows(3).rposition(|w| w == b"\nf ").unwrap();
    let cut = last_face + 12;
    let p = write(d, "trunc.obj", &bytes[..cut]);
    let e = err(&p, &opts);
    assert!(e.contains("trunc.obj") && e.contains("truncated"), "{e}");
    // truncated before any face
    let p = write(d, "trunc2.obj", &bytes[..bytes.len() / 3]);
    let e = err(&p, &opts);
    assert!(
        e.contains("trunc2.obj") && (e.contains("no faces") || e.contains("truncated")),
        "{e}"
    );
    let p = write(d, "range.obj", format!("{TRI}f 1/1 2/2 9/3\n").as_bytes());
    let e = err(&p, &opts);
    assert!(
        e.contains("range.obj") && e.contains("line 7") && e.contains("out of range"),
        "{e}"
    );
    let p = write(
        d,
        "nan.obj",
        format!("{TRI}v nan 0 0\nf 1/1 2/2 4/3\n").as_bytes(),
    );
    let e = err(&p, &opts);
    assert!(
        e.contains("nan.obj") && e.contains("vertex 3") && e.contains("non-finite"),
        "{e}"
    );
    let p = write(d, "empty.obj", TRI.as_bytes());
    let e = err(&p, &opts);
    assert!(e.contains("empty.obj") && e.contains("empty mesh"), "{e}");
    let p = write(
        d,
        "missing_mtl.obj",
        format!("mtllib nothere.mtl\n{TRI}f 1/1 2/2 3/3\n").as_bytes(),
    );
    let e = err(&p, &opts);
    assert!(
        e.contains("nothere.mtl") && e.contains("does not exist"),
        "{e}"
    );
    // geometry only: the missing MTL is not needed
    assert!(load_scan(&p, &LoadOptions::geometry_only()).is_ok());
    write(d, "a.mtl", b"newmtl skin\nmap_Kd nothere.png\n");
    let p = write(
        d,
        "missing_tex.obj",
        format!("mtllib a.mtl\nusemtl skin\n{TRI}f 1/1 2/2 3/3\n").as_bytes(),
    );
    let e = err(&p, &opts);
    assert!(
        e.contains("nothere.png") && e.contains("does not exist"),
        "{e}"
    );
    write(d, "b.mtl", b"newmtl skin\nmap_Kd garbage.png\n");
    write(d, "garbage.png", b"this is not an image");
    let p = write(
        d,
        "bad_tex.obj",
        format!("mtllib b.mtl\nusemtl skin\n{TRI}f 1/1 2/2 3/3\n").as_bytes(),
    );
    let e = err(&p, &opts);
    assert!(
        e.contains("garbage.png") && e.contains("not a PNG or JPEG"),
        "{e}"
    );
    write(
        d,
        "c.mtl",
        b"newmtl one\nmap_Kd one.png\nnewmtl two\nmap_Kd two.png\n",
    );
    let p = write(
        d,
        "two_tex.obj",
        format!("mtllib c.mtl\n{TRI}usemtl one\nf 1/1 2/2 3/3\nusemtl two\nf 1/1 3/3 2/2\n")
            .as_bytes(),
    );
    let e = err(&p, &opts);
    assert!(
        e.contains("several textured materials") && e.contains("one") && e.contains("two"),
        "{e}"
    );
    let e = err(&d.join("no_such.obj"), &opts);
    assert!(
        e.contains("no_such.obj") && e.contains("does not exist"),
        "{e}"
    );
    std::fs::create_dir(d.join("dir.obj")).unwrap();
    let e = err(&d.join("dir.obj"), &opts);
    assert!(e.contains("dir.obj") && e.contains("directory"), "{e}");
    let p = write(d, "bin.obj", &[0xff, 0xfe, 0x00, 0x01]);
    let e = err(&p, &opts);
    assert!(e.contains("bin.obj") && e.contains("UTF-8"), "{e}");
}

#[test]
fn bad_gltf_inputs_are_clear_errors() {
    let d = tempfile::tempdir().unwrap();
    let d = d.path();
    let mut bin = Vec::new();
    for v in [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
        bin.extend(v.to_le_bytes());
    }
    for v in [0.0f32, 0.0, 1.0, 0.0, 0.0, 1.0] {
        bin.extend(v.to_le_bytes());
    }
    write(d, "tri.bin", &bin);
    let gltf = |mode: u32| {
        format!(
            r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],
            "nodes":[{{"mesh":0,"translation":[10,0,0]}}],
            "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0,"TEXCOORD_0":1}},"mode":{mode}}}]}}],
            "buffers":[{{"uri":"tri.bin","byteLength":60}}],
            "bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":24}}],
            "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}},
                         {{"bufferView":1,"componentType":5126,"count":3,"type":"VEC2"}}]}}"#
        )
    };
    let ok = write(d, "ok.gltf", gltf(4).as_bytes());
    let s = load_scan(&ok, &LoadOptions::default()).unwrap();
    assert_eq!(
        s.positions()[1],
        [11.0, 0.0, 0.0],
        "node translation applied"
    );
    assert_eq!(s.uvs()[2], [0.0, 0.0], "v flipped to the OBJ convention");
    assert_eq!(s.uv_tris(), s.tris());
    let p = write(d, "lines.gltf", gltf(1).as_bytes());
    let e = err(&p, &LoadOptions::default());
    assert!(
        e.contains("lines.gltf") && e.contains("only triangle"),
        "{e}"
    );
    let p = write(d, "junk.glb", b"glTF\x02\0\0\0garbage");
    let e = err(&p, &LoadOptions::default());
    assert!(e.contains("junk.glb"), "{e}");
    std::fs::remove_file(d.join("tri.bin")).unwrap();
    let e = err(&ok, &LoadOptions::default());
    assert!(e.contains("ok.gltf") && e.contains("buffer"), "{e}");
}

fn tri_bin(d: &Path) {
    let mut bin = Vec::new();
    for v in [
        0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0,
    ] {
        bin.extend(v.to_le_bytes());
    }
    write(d, "tri.bin", &bin);
}

fn gltf_doc(accessor_count: u32, materials: &str, prims: &str) -> String {
    format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
        "meshes":[{{"primitives":[{prims}]}}],
        {materials}
        "buffers":[{{"uri":"tri.bin","byteLength":60}}],
        "bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":24}}],
        "accessors":[{{"bufferView":0,"componentType":5126,"count":{accessor_count},"type":"VEC3","min":[0,0,0],"max":[1,1,0]}},
                     {{"bufferView":1,"componentType":5126,"count":{accessor_count},"type":"VEC2"}}]}}"#
    )
}

#[test]
fn gltf_with_external_texture_and_material_errors() {
    let d = tempfile::tempdir().unwrap();
    let d = d.path();
    tri_bin(d);
    let img = uvtrack::image::Image::new(8, 4, 3);
    uvtrack::image::save_png(&img, &d.join("skin.png")).unwrap();
    uvtrack::image::save_png(&img, &d.join("other.png")).unwrap();
    let prim =
        |m: u32| format!(r#"{{"attributes":{{"POSITION":0,"TEXCOORD_0":1}},"material":{m}}}"#);
    let mats = r#""materials":[{"name":"skin","pbrMetallicRoughness":{"baseColorTexture":{"index":0}}},
                                {"name":"other","pbrMetallicRoughness":{"baseColorTexture":{"index":1}}}],
        "textures":[{"source":0},{"source":1}],
        "images":[{"uri":"skin.png"},{"uri":"other.png"}],"#;
    let p = write(d, "tex.gltf", gltf_doc(3, mats, &prim(0)).as_bytes());
    let s = load_scan(&p, &LoadOptions::default()).unwrap();
    assert_eq!(s.texture().map(|t| (t.width, t.height)), Some((8, 4)));
    assert_eq!(s.texture_path(), Some(d.join("skin.png").as_path()));
    // geometry only: no image decoded, the path still recorded
    let g = load_scan(&p, &LoadOptions::geometry_only()).unwrap();
    assert!(g.texture().is_none() && g.texture_path().is_some());
    let both = format!("{},{}", prim(0), prim(1));
    let p = write(d, "two.gltf", gltf_doc(3, mats, &both).as_bytes());
    let e = err(&p, &LoadOptions::default());
    assert!(
        e.contains("two.gltf") && e.contains("skin") && e.contains("other"),
        "{e}"
    );
    std::fs::remove_file(d.join("skin.png")).unwrap();
    let p = write(d, "gone.gltf", gltf_doc(3, mats, &prim(0)).as_bytes());
    let e = err(&p, &LoadOptions::default());
    assert!(
        e.contains("skin.png") && e.contains("does not exist"),
        "{e}"
    );
    // an accessor that claims more data than its buffer view holds: an error, not a panic
    let p = write(
        d,
        "long.gltf",
        gltf_doc(300, "", r#"{"attributes":{"POSITION":0,"TEXCOORD_0":1}}"#).as_bytes(),
    );
    let e = err(&p, &LoadOptions::default());
    assert!(e.contains("long.gltf"), "{e}");
}

#[test]
fn scan_validation_names_the_offender() {
    let base = || ScanParts {
        positions: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
        tris: vec![[0, 1, 2], [0, 2, 2]],
        uvs: vec![[0.0; 2], [1.0, 0.0], [0.0, 1.0]],
        uv_tris: vec![[0, 1, 2], [0, 2, 2]],
        ..Default::default()
    };
    let s = Scan::new(base()).unwrap();
    assert_eq!(s.degenerate_triangles(), 1, "counted, not rejected");
    let mut p = base();
    p.uv_tris[1] = [0, 5, 2];
    let e = Scan::new(p).unwrap_err().to_string();
    assert!(
        e.contains("triangle 1") && e.contains("texture coordinate"),
        "{e}"
    );
    let mut p = base();
    p.uv_tris.pop();
    assert!(Scan::new(p).is_err());
    let mut p = base();
    p.uvs[2] = [f32::INFINITY, 0.0];
    let e = Scan::new(p).unwrap_err().to_string();
    assert!(e.contains("texture coordinate 2"), "{e}");
    let mut p = base();
    p.tris.clear();
    p.uv_tris.clear();
    assert!(Scan::new(p).unwrap_err().to_string().contains("empty"));
}

#[test]
fn absurd_tile_spread_is_refused() {
    let (mut uvs, tris) = grid(40, 0.0, 1.0);
    for (i, p) in uvs.iter_mut().enumerate() {
        p[0] += (i * 3) as f32; // every triangle in a different tile
    }
    let e = analyse_flips(&uvs, &tris, &FlipParams::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("tiles"), "{e}");
}

// ---- UDIM texture sets ----

/// A `w × h` RGB image of one colour.
fn solid(w: usize, h: usize, c: [f32; 3]) -> uvtrack::image::Image {
    let mut img = uvtrack::image::Image::new(w, h, 3);
    for (k, &ck) in c.iter().enumerate() {
        img.plane_mut(k).iter_mut().for_each(|v| *v = ck);
    }
    img
}

/// The colour of `scan`'s texture at the centroid of UV triangle `f` (bilinear, texel
/// centres at (i + ½) / W, v up).
fn colour_at(scan: &Scan, f: usize) -> [f32; 3] {
    let t = scan.texture().unwrap();
    let tv = scan.uv_tris()[f];
    let (mut u, mut v) = (0.0, 0.0);
    for &k in &tv {
        u += scan.uvs()[k as usize][0] / 3.0;
        v += scan.uvs()[k as usize][1] / 3.0;
    }
    let x = u * t.width as f32 - 0.5;
    let y = (1.0 - v) * t.height as f32 - 0.5;
    [0, 1, 2].map(|c| uvtrack::image::sample_bilinear(t.plane(c), t.width, t.height, x, y))
}

/// Two triangles, the first in UDIM tile 1001, the second in 1002; tiles red and blue.
fn two_tile_obj(d: &Path) -> PathBuf {
    uvtrack::image::save_png(&solid(8, 8, [1.0, 0.0, 0.0]), &d.join("skin.1001.png")).unwrap();
    uvtrack::image::save_png(&solid(8, 8, [0.0, 0.0, 1.0]), &d.join("skin.1002.png")).unwrap();
    write(d, "skin.mtl", b"newmtl skin\nmap_Kd skin.<UDIM>.png\n");
    write(
        d,
        "two.obj",
        b"mtllib skin.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\n\
          vt 0.1 0.1\nvt 0.9 0.1\nvt 0.1 0.9\nvt 1.1 0.1\nvt 1.9 0.1\nvt 1.9 0.9\n\
          usemtl skin\nf 1/1 2/2 3/3\nf 2/4 4/5 3/6\n",
    )
}

fn assert_two_tiles(s: &Scan, what: &str) {
    let g = s
        .tile_grid()
        .unwrap_or_else(|| panic!("{what}: no tile grid"));
    assert_eq!((g.columns, g.rows), (2, 1), "{what}");
    let tiles: Vec<u32> = g.tiles.iter().map(|t| t.0).collect();
    assert_eq!(tiles, [1001, 1002], "{what}");
    let t = s.texture().unwrap();
    assert_eq!((t.width, t.height), (16, 8), "{what}: tiles side by side");
    // the UVs address the packed image: u / 2
    let f1 = s.uv_tris()[1];
    let q = s.uvs()[f1[0] as usize];
    assert!(
        (q[0] - 0.55).abs() < 1e-6 && (q[1] - 0.1).abs() < 1e-6,
        "{what}: {q:?}"
    );
    let back = s.file_uvs()[f1[0] as usize];
    assert!((back[0] - 1.1).abs() < 1e-6, "{what}: {back:?}");
    // sampling the texture at a UV finds each triangle's own tile
    let (a, b) = (colour_at(s, 0), colour_at(s, 1));
    assert!(
        a[0] > 0.99 && a[2] < 0.01,
        "{what}: tile 1001 should be red: {a:?}"
    );
    assert!(
        b[2] > 0.99 && b[0] < 0.01,
        "{what}: tile 1002 should be blue: {b:?}"
    );
}

#[test]
fn udim_obj_with_two_tiles_reads_and_round_trips() {
    let d = tempfile::tempdir().unwrap();
    let d = d.path();
    let p = two_tile_obj(d);
    let s = load_scan(&p, &LoadOptions::default()).unwrap();
    assert_two_tiles(&s, "obj");
    // geometry only: no texture, the file's UVs
    let g = load_scan(&p, &LoadOptions::geometry_only()).unwrap();
    assert!(g.tile_grid().is_none() && g.texture().is_none());
    assert_eq!(g.uvs()[3], [1.1, 0.1]);
    // OBJ written as a tile set again, read back
    let out = d.join("out");
    std::fs::create_dir(&out).unwrap();
    write_obj(&s, &out.join("o.obj")).unwrap();
    let mtl = std::fs::read_to_string(out.join("o.mtl")).unwrap();
    assert!(mtl.contains("map_Kd o.<UDIM>.png"), "{mtl}");
    assert!(out.join("o.1001.png").is_file() && out.join("o.1002.png").is_file());
    assert!(!out.join("o.png").exists());
    let r = load_scan(&out.join("o.obj"), &LoadOptions::default()).unwrap();
    assert_two_tiles(&r, "obj written and read back");
    // binary glTF: one primitive per tile sharing the vertices, read back as a tile set
    write_glb(&s, &out.join("o.glb")).unwrap();
    let r = load_scan(&out.join("o.glb"), &LoadOptions::default()).unwrap();
    assert_two_tiles(&r, "glb written and read back");
    assert_eq!(
        &r.positions()[..4],
        s.positions(),
        "the scan's vertices first, in order"
    );
    assert_eq!(r.tris().len(), 2);
}

#[test]
fn udim_missing_tile_is_named() {
    let d = tempfile::tempdir().unwrap();
    let d = d.path();
    let p = two_tile_obj(d);
    std::fs::remove_file(d.join("skin.1002.png")).unwrap();
    let e = err(&p, &LoadOptions::default());
    assert!(
        e.contains("two.obj") && e.contains("skin.1002.png") && e.contains("UDIM tile 1002"),
        "{e}"
    );
    // a triangle left of tile 1001 belongs to no tile
    two_tile_obj(d);
    let q = write(
        d,
        "neg.obj",
        b"mtllib skin.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt -0.9 0.1\nvt -0.1 0.1\nvt -0.5 0.9\nusemtl skin\nf 1/1 2/2 3/3\n",
    );
    let e = err(&q, &LoadOptions::default());
    assert!(
        e.contains("neg.obj") && e.contains("outside the UDIM tiles"),
        "{e}"
    );
}
