//! The geometry stages against known answers: a known similarity recovered by the rigid
//! ICP (also with 30 % of the fixed mesh cut away), the rigid figures that tell a matching
//! scan from another object or no overlap, the non-rigid fit to a smoothly deformed copy of
//! the mesh (known per-vertex answer), holes that must not attract, awkward meshes
//! (components, isolated vertices, degenerate triangles), and (release mode) the accuracy
//! of rigid + non-rigid on the shipped sample against its ground truth.

use nalgebra::{Rotation3, Vector3};
use std::path::{Path, PathBuf};
use uvtrack::geom::icp::{align_rigid, RigidParams, Start};
use uvtrack::geom::nricp::{fit_nonrigid, Correspondence, NonRigidMethod, NonRigidParams};
use uvtrack::geom::{MeshRef, Similarity, Surface};
use uvtrack::mesh::{load_scan, LoadOptions};
use uvtrack::register::truth::Truth;

fn sample_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("meshes/sample")
}

fn reference() -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let s = load_scan(
        &sample_dir().join("neutral.obj"),
        &LoadOptions::geometry_only(),
    )
    .unwrap();
    (s.positions().to_vec(), s.tris().to_vec())
}

/// A small deterministic generator (tests must not depend on a crate's random stream).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.next()
    }
}

/// A random similarity: rotation up to `max_deg` about a random axis, translation up to
/// `max_t` per axis, scale in [1 − ds, 1 + ds].
fn random_similarity(rng: &mut Lcg, max_deg: f64, max_t: f64, ds: f64) -> Similarity {
    let axis = Vector3::new(
        rng.range(-1.0, 1.0),
        rng.range(-1.0, 1.0),
        rng.range(-1.0, 1.0),
    )
    .normalize();
    let angle = rng.range(0.5, 1.0) * max_deg.to_radians();
    Similarity {
        scale: rng.range(1.0 - ds, 1.0 + ds),
        rotation: *Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle).matrix(),
        translation: Vector3::new(
            rng.range(-max_t, max_t),
            rng.range(-max_t, max_t),
            rng.range(-max_t, max_t),
        ),
    }
}

fn transformed(p: &[[f32; 3]], t: &Similarity) -> Vec<[f32; 3]> {
    p.iter().map(|q| t.apply(*q)).collect()
}

/// The largest distance between where `a` and `b` put the mesh's vertices.
fn max_vertex_gap(p: &[[f32; 3]], a: &Similarity, b: &Similarity) -> f64 {
    p.iter()
        .map(|q| (a.apply64(*q) - b.apply64(*q)).norm())
        .fold(0.0, f64::max)
}

fn dist(a: [f32; 3], b: [f32; 3]) -> f64 {
    (0..3)
        .map(|k| (a[k] as f64 - b[k] as f64).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "ICP on the 8.8k-vertex sample head: run with cargo test --release"
)]
fn rigid_recovers_known_similarities_whole_and_cut() {
    let (p, t) = reference();
    let moving = MeshRef::new(&p, &t).unwrap();
    let mut rng = Lcg(7);
    for case in 0..3 {
        let truth = random_similarity(&mut rng, 20.0, 15.0, 0.1);
        let fixed_p = transformed(&p, &truth);
        // whole
        let fixed = Surface::from_mesh(MeshRef::new(&fixed_p, &t).unwrap()).unwrap();
        let params = RigidParams {
            scale: true,
            ..RigidParams::default()
        };
        let fit = align_rigid(moving, &fixed, None, &params).unwrap();
        let gap = max_vertex_gap(&p, &fit.transform, &truth);
        assert!(
            gap < 0.05,
            "case {case}: vertices up to {gap} mm from the known pose ({:?})",
            fit
        );
        assert!((fit.transform.scale - truth.scale).abs() < 1e-4);
        assert!(fit.inlier_fraction > 0.99 && fit.rms < 0.01, "{fit:?}");
        // 30 % of the fixed mesh's triangles (the lowest, by the height of their centroid
        // in the reference frame: neck and shoulders) cut away
        let mut order: Vec<usize> = (0..t.len()).collect();
        let height = |f: usize| t[f].iter().map(|&k| p[k as usize][1]).sum::<f32>();
        order.sort_by(|&a, &b| height(a).total_cmp(&height(b)));
        let cut: Vec<[u32; 3]> = order[(0.3 * t.len() as f64) as usize..]
            .iter()
            .map(|&f| t[f])
            .collect();
        let fixed = Surface::from_mesh(MeshRef::new(&fixed_p, &cut).unwrap()).unwrap();
        let fit = align_rigid(moving, &fixed, None, &params).unwrap();
        let gap = max_vertex_gap(&p, &fit.transform, &truth);
        assert!(
            gap < 0.05,
            "case {case} (cut): vertices up to {gap} mm off: {} scale {} (truth {}), starts {:?}",
            fit.start.name(),
            fit.transform.scale,
            truth.scale,
            fit.starts
        );
        // the samples over the cut are not inliers: the inlier share is about the share
        // of the area left (the neck and shoulders' triangles are the large ones)
        let area = |tris: &[[u32; 3]]| -> f64 {
            tris.iter()
                .map(|f| {
                    let [a, b, c] = f.map(|k| fixed_p[k as usize].map(f64::from));
                    let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
                    let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
                    let n = [
                        u[1] * v[2] - u[2] * v[1],
                        u[2] * v[0] - u[0] * v[2],
                        u[0] * v[1] - u[1] * v[0],
                    ];
                    0.5 * (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt()
                })
                .sum()
        };
        let left = area(&cut) / area(&t);
        assert!(
            left < 0.9 && (fit.inlier_fraction - left).abs() < 0.1,
            "inliers {} for {left} of the area left",
            fit.inlier_fraction
        );
        // rigid (no scale) on a rigid motion: the same, without the scale
        let rigid_truth = Similarity {
            scale: 1.0,
            ..truth
        };
        let fixed_p = transformed(&p, &rigid_truth);
        let fixed = Surface::from_mesh(MeshRef::new(&fixed_p, &t).unwrap()).unwrap();
        let fit = align_rigid(moving, &fixed, None, &RigidParams::default()).unwrap();
        assert!(max_vertex_gap(&p, &fit.transform, &rigid_truth) < 0.05);
        assert_eq!(fit.transform.scale, 1.0);
    }
}

/// A closed box of size `s` centred at `c`, each face an m×m grid, normals outward.
fn cuboid(s: [f32; 3], c: [f32; 3], m: usize) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let mut p = Vec::new();
    let mut t = Vec::new();
    for axis in 0..3 {
        for side in [-1.0f32, 1.0] {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            let base = p.len() as u32;
            for j in 0..=m {
                for i in 0..=m {
                    let mut q = [0.0f32; 3];
                    q[axis] = side * 0.5 * s[axis];
                    q[u] = (i as f32 / m as f32 - 0.5) * s[u];
                    q[v] = (j as f32 / m as f32 - 0.5) * s[v];
                    p.push([q[0] + c[0], q[1] + c[1], q[2] + c[2]]);
                }
            }
            let id = |i: usize, j: usize| base + (j * (m + 1) + i) as u32;
            for j in 0..m {
                for i in 0..m {
                    let (a, b, cc, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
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

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "ICP on the 8.8k-vertex sample head: run with cargo test --release"
)]
fn rigid_figures_tell_self_from_another_object_and_no_overlap() {
    let (p, t) = reference();
    let moving = MeshRef::new(&p, &t).unwrap();
    let params = RigidParams::default();
    // the reference itself: exact
    let own = Surface::from_mesh(moving).unwrap();
    let f = align_rigid(moving, &own, None, &params).unwrap();
    assert!(f.inlier_fraction > 0.99 && f.rms < 1e-3, "{f:?}");
    assert!(max_vertex_gap(&p, &f.transform, &Similarity::identity()) < 0.01);
    // a box of the head's size: far fewer inliers and a larger score
    let (lo, hi) = uvtrack::geom::mesh3::bounds(&p);
    let c = [0, 1, 2].map(|k| (0.5 * (lo[k] + hi[k])) as f32);
    let s = [0, 1, 2].map(|k| (hi[k] - lo[k]) as f32);
    let (bp, bt) = cuboid(s, c, 40);
    let boxs = Surface::from_mesh(MeshRef::new(&bp, &bt).unwrap()).unwrap();
    let b = align_rigid(moving, &boxs, None, &params).unwrap();
    assert!(b.inlier_fraction < 0.5, "box: {b:?}");
    assert!(b.score > 5.0 * f.score.max(0.01), "box: {b:?}");
    // the head three widths away: the centroid start finds it (a far head is the same
    // head) ...
    let far = Similarity::translation(Vector3::new(3.0 * s[0] as f64, 0.0, 0.0));
    let fp = transformed(&p, &far);
    let far_surface = Surface::from_mesh(MeshRef::new(&fp, &t).unwrap()).unwrap();
    let g = align_rigid(moving, &far_surface, None, &params).unwrap();
    assert!(g.inlier_fraction > 0.99, "{g:?}");
    assert!(max_vertex_gap(&p, &g.transform, &far) < 0.05);
    // ... and without the search, from the identity, nothing overlaps: the figures say so
    let no_search = RigidParams {
        search: false,
        ..RigidParams::default()
    };
    let g = align_rigid(moving, &far_surface, None, &no_search).unwrap();
    assert_eq!(g.pairs, 0);
    assert_eq!(g.inlier_fraction, 0.0);
    assert!((g.score - g.inlier_distance).abs() < 1e-9);
    assert_eq!(g.start, Start::Init);
    assert!(f.starts.iter().any(|s| s.start == Start::Centroids));
}

/// A smooth deformation of the head: two Gaussian bulges (8 mm out of the cheek, 5 mm
/// down at the chin) and a gentle 2 mm wave; the known answer for every vertex.
fn deform(p: [f32; 3]) -> [f32; 3] {
    let g = |c: [f64; 3], r: f64| {
        let d2: f64 = (0..3).map(|k| (p[k] as f64 - c[k]).powi(2)).sum();
        (-d2 / (r * r)).exp()
    };
    let b1 = 8.0 * g([50.0, 40.0, 60.0], 30.0);
    let b2 = 5.0 * g([0.0, -10.0, 80.0], 25.0);
    let w = 2.0 * (p[1] as f64 / 40.0).sin();
    [
        p[0] + (b1 * 0.6 + 0.3 * w) as f32,
        p[1] - b2 as f32,
        p[2] + (b1 * 0.8 + 0.5 * w) as f32,
    ]
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "non-rigid fits of the 8.8k-vertex sample head: run with cargo test --release"
)]
fn nonrigid_fits_a_smoothly_deformed_copy_and_holes_do_not_attract() {
    let (p, t) = reference();
    let answer: Vec<[f32; 3]> = p.iter().map(|q| deform(*q)).collect();
    let start_err = p
        .iter()
        .zip(&answer)
        .map(|(a, b)| dist(*a, *b))
        .sum::<f64>()
        / p.len() as f64;
    let surface = Surface::from_mesh(MeshRef::new(&answer, &t).unwrap()).unwrap();
    for method in [NonRigidMethod::Laplacian, NonRigidMethod::Affine] {
        let params = NonRigidParams {
            method,
            ..NonRigidParams::default()
        };
        let fit = fit_nonrigid(&p, &t, &surface, &[], &params).unwrap();
        let errs: Vec<f64> = fit
            .positions
            .iter()
            .zip(&answer)
            .map(|(a, b)| dist(*a, *b))
            .collect();
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        assert!(
            // the deformation slides the surface along itself too, which closest points
            // cannot see: measured 0.286 (laplacian) and 0.389 mm (affine) from 1.327
            mean < 0.4 && mean < 0.3 * start_err,
            "{}: mean error {mean} mm (from {start_err})",
            method.name()
        );
        // on the surface where it has a counterpart (measured: affine 0.067 mm)
        assert!(
            fit.residual_mean < 0.1,
            "{}: residual {} mm",
            method.name(),
            fit.residual_mean
        );
        assert!(fit.matched_fraction > 0.95);
        assert_eq!(fit.folds, 0);
    }

    // a hole of 25 mm radius in the target, on the bulge (about the vertex nearest the
    // bulge's centre)
    let nearest = (0..p.len())
        .min_by(|&a, &b| dist(p[a], [50.0, 40.0, 60.0]).total_cmp(&dist(p[b], [50.0, 40.0, 60.0])))
        .unwrap();
    let centre = answer[nearest];
    let near = |q: [f32; 3], r: f64| dist(q, centre) < r;
    let holed: Vec<[u32; 3]> = t
        .iter()
        .filter(|f| !f.iter().any(|&k| near(answer[k as usize], 25.0)))
        .copied()
        .collect();
    assert!(holed.len() < t.len() - 50, "the hole must cut the surface");
    let surface = Surface::from_mesh(MeshRef::new(&answer, &holed).unwrap()).unwrap();
    let fit = fit_nonrigid(&p, &t, &surface, &[], &NonRigidParams::default()).unwrap();
    let inner: Vec<usize> = (0..p.len()).filter(|&i| near(answer[i], 12.0)).collect();
    assert!(inner.len() > 10);
    for &i in &inner {
        // no counterpart there, and the vertex keeps its regularised place over the hole
        // instead of being pulled 13-25 mm onto the hole's rim
        assert!(!fit.matched[i], "vertex {i} over the hole is matched");
        let e = dist(fit.positions[i], answer[i]);
        // (the bulge moves it 10 mm; with no data the regulariser carries the rim's
        // motion inwards: measured up to 3.6 mm off)
        assert!(
            e < 5.0,
            "vertex {i} over the hole is {e} mm from its answer"
        );
        let to_surface = surface
            .project(fit.positions[i], f32::INFINITY)
            .unwrap()
            .distance;
        assert!(
            to_surface > 8.0,
            "vertex {i} was pulled to the rim ({to_surface} mm)"
        );
    }
}

#[test]
fn nonrigid_handles_components_isolated_vertices_degenerate_triangles_and_constraints() {
    // two separate 6×6 grids (z = 0 and a far patch), an isolated vertex and degenerate
    // triangles; the target is the first grid lifted by 1 and the second by 2
    let grid = |ox: f32, n: usize| {
        let mut p = Vec::new();
        for j in 0..=n {
            for i in 0..=n {
                p.push([ox + i as f32, j as f32, 0.0]);
            }
        }
        let mut t = Vec::new();
        let id = |i: usize, j: usize| (j * (n + 1) + i) as u32;
        for j in 0..n {
            for i in 0..n {
                t.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                t.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        (p, t)
    };
    let (mut p, mut t) = grid(0.0, 6);
    let (p2, t2) = grid(20.0, 6);
    let off = p.len() as u32;
    p.extend(p2);
    t.extend(t2.iter().map(|f| f.map(|k| k + off)));
    let isolated = p.len();
    p.push([10.0, 3.0, 0.0]);
    t.push([0, 0, 1]); // repeated index
    t.push([0, 1, 2]); // zero area (collinear)
    let lifted: Vec<[f32; 3]> = p
        .iter()
        .map(|q| [q[0], q[1], if q[0] >= 20.0 { 0.5 } else { 0.3 }])
        .collect();
    let target_tris: Vec<[u32; 3]> = t[..t.len() - 2].to_vec();
    let surface = Surface::from_mesh(MeshRef::new(&lifted, &target_tris).unwrap()).unwrap();
    for method in [NonRigidMethod::Laplacian, NonRigidMethod::Affine] {
        let params = NonRigidParams {
            method,
            max_distance: 0.1,
            ..NonRigidParams::default()
        };
        let fit = fit_nonrigid(&p, &t, &surface, &[], &params).unwrap();
        for (i, q) in fit.positions.iter().enumerate() {
            if i == isolated {
                assert_eq!(*q, p[i], "{}: the isolated vertex moved", method.name());
            } else {
                assert!(
                    (q[2] - lifted[i][2]).abs() < 0.02 && dist(*q, lifted[i]) < 0.03,
                    "{}: vertex {i} at {q:?}, expected {:?}",
                    method.name(),
                    lifted[i]
                );
            }
        }
        assert!(!fit.matched[isolated]);
        // a correspondence pulls its vertex off the surface against the data
        let c = [Correspondence {
            vertex: 24,
            target: [3.0, 3.0, 1.5],
            weight: 1e4,
        }];
        let fit = fit_nonrigid(&p, &t, &surface, &c, &params).unwrap();
        assert!(
            dist(fit.positions[24], [3.0, 3.0, 1.5]) < 0.05,
            "{:?}",
            fit.positions[24]
        );
        // bad input is an error, not a panic
        let bad = [Correspondence {
            vertex: 10_000,
            target: [0.0; 3],
            weight: 1.0,
        }];
        assert!(fit_nonrigid(&p, &t, &surface, &bad, &params).is_err());
        assert!(fit_nonrigid(&p, &[[0, 1, 99_999]], &surface, &[], &params).is_err());
    }
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "rigid + non-rigid on the five sample scans: run with cargo test --release"
)]
fn sample_scans_rigid_plus_nonrigid_accuracy_against_truth() {
    let dir = sample_dir();
    let truth = Truth::read(&dir.join("truth.json")).unwrap();
    let (p, t) = reference();
    let moving = MeshRef::new(&p, &t).unwrap();
    let mut rigid_means = Vec::new();
    let mut fit_means = Vec::new();
    for (name, path) in truth.scans.keys().zip(truth.scan_files(&dir)) {
        let scan = load_scan(&path, &LoadOptions::geometry_only()).unwrap();
        let surface = Surface::new(&scan).unwrap();
        let rigid = align_rigid(moving, &surface, None, &RigidParams::default()).unwrap();
        assert!(rigid.inlier_fraction > 0.8, "{name}: {rigid:?}");
        let mut posed = p.clone();
        rigid.transform.apply_all(&mut posed);
        let (rv, _) = truth.evaluate(name, &posed).unwrap();
        let fit = fit_nonrigid(&posed, &t, &surface, &[], &NonRigidParams::default()).unwrap();
        let (v, a) = truth.evaluate(name, &fit.positions).unwrap();
        assert!(
            v.mean < rv.mean,
            "{name}: the fit is worse than the rigid pose"
        );
        assert!(
            v.mean < 1.2 && a.mean < 1.5,
            "{name}: visible {v:?}, all {a:?}"
        );
        assert_eq!(fit.folds, 0, "{name}");
        rigid_means.push(rv.mean);
        fit_means.push(v.mean);
    }
    let m = fit_means.iter().sum::<f64>() / fit_means.len() as f64;
    assert!(
        m < 1.0,
        "mean visible error {m} mm ({fit_means:?}, rigid {rigid_means:?})"
    );
}
