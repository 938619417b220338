//! Morphable models and sequence export with known answers: the Gram-route PCA against a
//! full SVD, Procrustes against known transforms, exact reconstruction of training meshes,
//! leave-one-out on a one-parameter family, the model folder and `model.npz` read back,
//! the glb read back (morph targets = frames) and checked by the Khronos validator where
//! Node has it, and clean errors on bad input, all through the binary on generated meshes.

use nalgebra::{DMatrix, Rotation3, Vector3};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use uvtrack::image::Image;
use uvtrack::mesh::{load_scan, write_obj, LoadOptions, Scan, ScanParts};
use uvtrack::model::npz::{read_npy, read_npz, NpyArray, NpyData};
use uvtrack::model::pca::{Pca, Selection};
use uvtrack::model::procrustes::{fit_similarity, generalised_procrustes, Align, GpaOptions};
use uvtrack::model::{fit_shape, Rng};
mod common;
use common::bin;

fn run(args: &[&str]) -> Output {
    bin().args(args).arg("--quiet").output().unwrap()
}

fn ok(o: &Output) -> String {
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(0), "{err}");
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn fails_naming(o: &Output, what: &str) -> String {
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.contains(what), "expected {what:?} in: {err}");
    err
}

fn assert_close(a: &[[f32; 3]], b: &[[f32; 3]], tol: f32) {
    assert_eq!(a.len(), b.len());
    let worst = a
        .iter()
        .zip(b)
        .flat_map(|(p, q)| (0..3).map(move |k| (p[k] - q[k]).abs()))
        .fold(0.0, f32::max);
    assert!(worst <= tol, "differ by {worst}");
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A bumpy n×n grid surface, one UV per vertex except along a seam: the last column's
/// vertices but the first are used with two UV indices (of equal value), so glb export must
/// split them.
struct Grid {
    n: usize,
    base: Vec<[f32; 3]>,
    tris: Vec<[u32; 3]>,
    uvs: Vec<[f32; 2]>,
    uv_tris: Vec<[u32; 3]>,
}

fn grid(n: usize) -> Grid {
    let mut base = Vec::new();
    let mut uvs = Vec::new();
    for j in 0..n {
        for i in 0..n {
            let (x, y) = (i as f32 / (n - 1) as f32, j as f32 / (n - 1) as f32);
            base.push([
                100.0 * x - 50.0,
                100.0 * y - 50.0,
                10.0 * ((3.0 * x).sin() + (2.0 * y).cos()),
            ]);
            uvs.push([0.05 + 0.9 * x, 0.05 + 0.9 * y]);
        }
    }
    // seam copies of the last column's UVs (same values, other indices)
    let seam0 = uvs.len() as u32;
    for j in 0..n {
        uvs.push(uvs[j * n + n - 1]);
    }
    let id = |i: usize, j: usize| (j * n + i) as u32;
    let uid = |i: usize, j: usize| {
        if i == n - 1 {
            seam0 + j as u32
        } else {
            id(i, j)
        }
    };
    let (mut tris, mut uv_tris) = (Vec::new(), Vec::new());
    for j in 0..n - 1 {
        for i in 0..n - 1 {
            tris.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            tris.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            let (a, b, c, d) = (uid(i, j), uid(i + 1, j), uid(i + 1, j + 1), uid(i, j + 1));
            if i + 1 == n - 1 {
                // the lower triangle takes the copies, the upper the originals: the last
                // column's vertices (but the first) have two UV indices
                uv_tris.push([a, b, c]);
                uv_tris.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
                let _ = d;
            } else {
                uv_tris.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                uv_tris.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
    }
    Grid {
        n,
        base,
        tris,
        uvs,
        uv_tris,
    }
}

impl Grid {
    /// Two smooth deformation fields (per vertex displacement, mm).
    fn modes(&self) -> [Vec<[f32; 3]>; 2] {
        let n = self.n as f32;
        let m1 = (0..self.base.len())
            .map(|k| {
                let (i, j) = ((k % self.n) as f32 / n, (k / self.n) as f32 / n);
                [0.0, 0.0, 4.0 * (std::f32::consts::PI * i).sin() * j]
            })
            .collect();
        let m2 = (0..self.base.len())
            .map(|k| {
                let (i, j) = ((k % self.n) as f32 / n, (k / self.n) as f32 / n);
                [1.5 * j * j, 0.0, -2.0 * i * (1.0 - i)]
            })
            .collect();
        [m1, m2]
    }

    fn shape(&self, a: f32, b: f32) -> Vec<[f32; 3]> {
        let [m1, m2] = self.modes();
        self.base
            .iter()
            .zip(m1.iter().zip(&m2))
            .map(|(p, (d1, d2))| [0, 1, 2].map(|k| p[k] + a * d1[k] + b * d2[k]))
            .collect()
    }

    fn scan(&self, positions: Vec<[f32; 3]>, texture: Option<Image>) -> Scan {
        Scan::new(ScanParts {
            positions,
            tris: self.tris.clone(),
            uvs: self.uvs.clone(),
            uv_tris: self.uv_tris.clone(),
            texture,
            ..Default::default()
        })
        .unwrap()
    }
}

fn rigid(seed: u64) -> uvtrack::model::procrustes::Similarity {
    let mut r = Rng::new(seed);
    uvtrack::model::procrustes::Similarity {
        scale: 0.8 + 0.4 * r.uniform(),
        rotation: *Rotation3::from_euler_angles(
            0.3 * r.normal(),
            0.3 * r.normal(),
            0.3 * r.normal(),
        )
        .matrix(),
        translation: Vector3::new(20.0 * r.normal(), 20.0 * r.normal(), 20.0 * r.normal()),
    }
}

/// Writes meshes `mesh_<i>.obj` (with a texture each when `textured`): shapes with mode
/// coefficients `coeffs`, each moved by a random similarity when `moved`.
fn write_set(
    dir: &Path,
    g: &Grid,
    coeffs: &[(f32, f32)],
    moved: bool,
    textured: bool,
) -> Vec<PathBuf> {
    coeffs
        .iter()
        .enumerate()
        .map(|(i, &(a, b))| {
            let mut p = g.shape(a, b);
            if moved {
                rigid(100 + i as u64).apply_all(&mut p);
            }
            let tex = textured.then(|| {
                let (w, h) = (32, 32);
                let mut img = Image::new(w, h, 3);
                for y in 0..h {
                    for x in 0..w {
                        let v =
                            0.4 + 0.2 * a * (x as f32 / w as f32) + 0.1 * b * (y as f32 / h as f32);
                        for c in 0..3 {
                            img.data[(c * h + y) * w + x] = v * [1.0, 0.8, 0.6][c];
                        }
                    }
                }
                img
            });
            let path = dir.join(format!("mesh_{i}.obj"));
            write_obj(&g.scan(p, tex), &path).unwrap();
            path
        })
        .collect()
}

fn random_rows(n: usize, d: usize, seed: u64) -> Vec<Vec<f32>> {
    let mut r = Rng::new(seed);
    // anisotropic: scale the dimensions so the variances are well separated
    (0..n)
        .map(|_| {
            (0..d)
                .map(|j| (r.normal() * (1.0 + 3.0 / (1.0 + j as f64))) as f32 + 5.0)
                .collect()
        })
        .collect()
}

#[test]
fn gram_pca_equals_full_svd_up_to_sign() {
    for (n, d) in [(8, 60), (12, 9), (2, 5)] {
        let rows = random_rows(n, d, n as u64 * 31 + d as u64);
        let p = Pca::fit(&rows, Selection::All).unwrap();
        // direct: thin SVD of the centred data matrix in f64
        let x = DMatrix::from_fn(n, d, |i, j| rows[i][j] as f64);
        let mean = x.row_mean();
        let xc = DMatrix::from_fn(n, d, |i, j| x[(i, j)] - mean[j]);
        let svd = xc.clone().svd(false, true);
        let vt = svd.v_t.unwrap();
        let mut order: Vec<usize> = (0..svd.singular_values.len()).collect();
        order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
        let rank = (n - 1).min(d);
        assert_eq!(p.kept(), rank, "n {n} d {d}");
        for j in 0..d {
            assert!((p.mean[j] - mean[j]).abs() < 1e-5);
        }
        for (k, &o) in order.iter().enumerate().take(rank) {
            let sv = svd.singular_values[o];
            let var = sv * sv / (n - 1) as f64;
            assert!(
                (p.all_variances[k] - var).abs() < 1e-6 * var.max(1.0),
                "variance {k}: {} vs {var}",
                p.all_variances[k]
            );
            let row = vt.row(o);
            let dot: f64 = (0..d).map(|j| p.components[k][j] as f64 * row[j]).sum();
            let sign = dot.signum();
            for j in 0..d {
                assert!(
                    (p.components[k][j] as f64 - sign * row[j]).abs() < 1e-5,
                    "component {k}[{j}]"
                );
            }
        }
        // orthonormal
        for a in 0..rank {
            for b in 0..rank {
                let dot: f64 = (0..d)
                    .map(|j| p.components[a][j] as f64 * p.components[b][j] as f64)
                    .sum();
                let want = if a == b { 1.0 } else { 0.0 };
                assert!((dot - want).abs() < 1e-5, "⟨c{a}, c{b}⟩ = {dot}");
            }
        }
        let total: f64 = p.explained_ratio().iter().sum();
        assert!((total - 1.0).abs() < 1e-9, "explained sums to {total}");
        // total variance = squared Frobenius norm / (n − 1)
        let fro = xc.norm_squared() / (n - 1) as f64;
        assert!((p.total_variance - fro).abs() < 1e-6 * fro);
    }
}

#[test]
fn procrustes_recovers_known_similarities() {
    let g = grid(12);
    let src = g.shape(0.3, -0.5);
    for seed in 0..5 {
        let t = rigid(seed);
        let mut dst = src.clone();
        t.apply_all(&mut dst);
        let est = fit_similarity(&src, &dst, true).unwrap();
        assert!(
            (est.scale - t.scale).abs() < 1e-5,
            "scale {} vs {}",
            est.scale,
            t.scale
        );
        assert!((est.rotation - t.rotation).norm() < 1e-5);
        assert!((est.translation - t.translation).norm() < 1e-3);
        // rigid: the rotation is still found when there is no scale
        let mut dst_r = src.clone();
        let rt = uvtrack::model::procrustes::Similarity { scale: 1.0, ..t };
        rt.apply_all(&mut dst_r);
        let est = fit_similarity(&src, &dst_r, false).unwrap();
        assert_eq!(est.scale, 1.0);
        assert!((est.rotation - t.rotation).norm() < 1e-5);
        assert!((est.translation - t.translation).norm() < 1e-3);
    }
    // GPA of one shape under five similarities: all align onto shape 0 exactly
    let shapes: Vec<Vec<[f32; 3]>> = (0..5)
        .map(|i| {
            let mut p = src.clone();
            rigid(40 + i).apply_all(&mut p);
            p
        })
        .collect();
    let gpa = generalised_procrustes(&shapes, &GpaOptions::new(Align::Procrustes)).unwrap();
    for (i, r) in gpa.rms_to_mean.iter().enumerate() {
        assert!(*r < 1e-3, "shape {i} rms {r}");
    }
    let t0 = rigid(40);
    for (i, t) in gpa.transforms.iter().enumerate() {
        // transform i = T0 ∘ Ti⁻¹
        let want = t0.compose(&rigid(40 + i as u64).inverse());
        assert!((t.scale - want.scale).abs() < 1e-5, "shape {i}");
        assert!((t.rotation - want.rotation).norm() < 1e-5, "shape {i}");
        assert!(
            (t.translation - want.translation).norm() < 1e-3,
            "shape {i}"
        );
    }
}

#[test]
fn build_sample_project_and_npz_through_the_binary() {
    let dir = tempfile::tempdir().unwrap();
    let g = grid(16);
    let coeffs = [
        (0.0, 0.0),
        (1.0, 0.2),
        (-0.8, 1.0),
        (0.4, -1.2),
        (1.5, 0.9),
        (-1.1, -0.4),
    ];
    let meshes = write_set(dir.path(), &g, &coeffs, true, true);
    let out = dir.path().join("model");
    let mut args = vec!["model"];
    args.extend(meshes.iter().map(|p| s(p)));
    args.extend(["--out", s(&out), "--variance", "1", "--texture"]);
    ok(&run(&args));
    for f in [
        "model.npz",
        "mean.obj",
        "mean.png",
        "summary.json",
        "mode_1_plus3sd.obj",
        "mode_1_minus3sd.obj",
        "mode_2_plus3sd.obj",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    // two deformation modes + similarity removed: rank 2, explained sums to 1
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    let modes = summary["modes"].as_array().unwrap();
    let explained: Vec<f64> = modes
        .iter()
        .map(|m| m["explained"].as_f64().unwrap())
        .collect();
    assert!(
        (explained.iter().sum::<f64>() - 1.0).abs() < 1e-9,
        "{explained:?}"
    );
    // (alignment is not linear in the deformation, so a trace beyond two modes remains)
    assert!(
        explained.iter().skip(2).sum::<f64>() < 1e-3,
        "beyond two modes: {explained:?}"
    );
    assert_eq!(summary["align"], "procrustes");
    for r in summary["alignment"].as_array().unwrap() {
        assert!(r["rms_to_mean"].as_f64().unwrap() < 10.0);
    }
    // a one-plane family: a model of the others reconstructs each left-out mesh
    let loo = summary["leave_one_out"].as_array().unwrap();
    assert_eq!(loo.len(), meshes.len());
    for r in loo {
        let e = r["mean_error"].as_f64().unwrap();
        let e0 = r["mean_shape_mean_error"].as_f64().unwrap();
        assert!(e < 0.02 && e < 0.1 * e0, "{r}");
    }

    // model.npz read back in Rust: documented names and shapes
    let arrays = read_npz(&out.join("model.npz")).unwrap();
    let get = |n: &str| -> &NpyArray {
        &arrays
            .iter()
            .find(|(k, _)| k == n)
            .unwrap_or_else(|| panic!("no {n}"))
            .1
    };
    let v = g.base.len();
    let k = get("stddev").shape[0];
    assert!(k >= 2);
    assert_eq!(get("mean").shape, vec![v, 3]);
    assert_eq!(get("components").shape, vec![k, v, 3]);
    assert_eq!(get("faces").shape, vec![g.tris.len(), 3]);
    assert_eq!(get("uv").shape, vec![g.uvs.len(), 2]);
    assert_eq!(get("uv_faces").shape, vec![g.tris.len(), 3]);
    assert_eq!(
        get("faces").to_u32().unwrap(),
        g.tris.iter().flatten().copied().collect::<Vec<_>>()
    );
    assert!(matches!(get("mean").data, NpyData::F32(_)));
    let kt = get("tex_stddev").shape[0];
    assert_eq!(get("tex_mean").shape, vec![32, 32, 3]);
    assert_eq!(get("tex_components").shape, vec![kt, 32, 32, 3]);
    assert_eq!(get("tex_mask").shape, vec![32, 32]);
    let NpyData::U8(mask) = &get("tex_mask").data else {
        panic!("mask dtype")
    };
    let covered = uvtrack::uv::rasterise(&g.uvs, &g.uv_tris, 32, 32)
        .unwrap()
        .covered();
    assert_eq!(mask.iter().filter(|&&m| m == 1).count(), covered);
    // the textures vary along two directions: two texture modes hold all but the 8-bit
    // quantisation noise of the PNGs
    let tex_ratio = get("tex_explained_variance_ratio").to_f32().unwrap();
    assert!(
        kt >= 2 && tex_ratio[0] + tex_ratio[1] > 0.999,
        "{tex_ratio:?}"
    );
    let tex_sd = get("tex_stddev").to_f32().unwrap();
    assert!(
        tex_sd[1] > 10.0 * tex_sd.get(2).copied().unwrap_or(0.0),
        "{tex_sd:?}"
    );
    // mean.obj is the npz mean
    let mean_obj = load_scan(&out.join("mean.obj"), &LoadOptions::geometry_only()).unwrap();
    let mean_npz = get("mean").to_f32().unwrap();
    for (a, b) in mean_obj.positions().as_flattened().iter().zip(&mean_npz) {
        assert!((a - b).abs() < 1e-3);
    }

    // numpy, where it is installed
    let py = "import numpy as np, sys\nm = np.load(sys.argv[1])\nprint(m['mean'].shape, m['components'].shape, m['stddev'].shape, m['faces'].shape, m['tex_components'].shape, m['faces'].dtype)";
    match Command::new("python3")
        .args(["-c", "import numpy"])
        .output()
    {
        Ok(o) if o.status.success() => {
            let o = Command::new("python3")
                .args(["-c", py, s(&out.join("model.npz"))])
                .output()
                .unwrap();
            let txt = String::from_utf8_lossy(&o.stdout);
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            assert_eq!(
                txt.trim(),
                format!(
                    "({v}, 3) ({k}, {v}, 3) ({k},) ({}, 3) ({kt}, 32, 32, 3) int32",
                    g.tris.len()
                )
            );
        }
        _ => eprintln!("skipping the numpy check: python3 with numpy not found"),
    }

    // project a training mesh with all components: reconstructed exactly, in its own frame
    let fitted = dir.path().join("fit.obj");
    let o = bin()
        .args([
            "model",
            "project",
            s(&out),
            s(&meshes[3]),
            "-o",
            s(&fitted),
            "--json",
            "--quiet",
        ])
        .output()
        .unwrap();
    let j: serde_json::Value = serde_json::from_str(&ok(&o)).unwrap();
    assert!(j["max_error"].as_f64().unwrap() < 2e-3, "{j}");
    assert!(j["mean_shape_mean_error"].as_f64().unwrap() > 0.1, "{j}");
    let a = load_scan(&meshes[3], &LoadOptions::geometry_only()).unwrap();
    let b = load_scan(&fitted, &LoadOptions::geometry_only()).unwrap();
    let worst = a
        .positions()
        .iter()
        .zip(b.positions())
        .map(|(p, q)| (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f32>().sqrt())
        .fold(0.0, f32::max);
    assert!(worst < 2e-3, "{worst}");
    // with no components the error is the mean shape's
    let o = bin()
        .args([
            "model",
            "project",
            s(&out),
            s(&meshes[3]),
            "-o",
            s(&fitted),
            "--json",
            "--components",
            "0",
            "--quiet",
        ])
        .output()
        .unwrap();
    let j0: serde_json::Value = serde_json::from_str(&ok(&o)).unwrap();
    assert!(
        (j0["mean_error"].as_f64().unwrap() - j0["mean_shape_mean_error"].as_f64().unwrap()).abs()
            < 1e-4
    );

    // sample: coefficient 3 of mode 1 is mode_1_plus3sd.obj; 0 is the mean; seeds repeat
    let smp = dir.path().join("s.obj");
    ok(&run(&[
        "model",
        "sample",
        s(&out),
        "--coeffs",
        "3",
        "-o",
        s(&smp),
    ]));
    let plus = load_scan(
        &out.join("mode_1_plus3sd.obj"),
        &LoadOptions::geometry_only(),
    )
    .unwrap();
    let got = load_scan(&smp, &LoadOptions::geometry_only()).unwrap();
    // (the folder's meshes come from the f64 mean, sample from model.npz's f32 mean)
    assert_close(plus.positions(), got.positions(), 1e-4);
    ok(&run(&[
        "model",
        "sample",
        s(&out),
        "--coeffs=-3,0",
        "-o",
        s(&smp),
    ]));
    let minus = load_scan(
        &out.join("mode_1_minus3sd.obj"),
        &LoadOptions::geometry_only(),
    )
    .unwrap();
    assert_close(
        minus.positions(),
        load_scan(&smp, &LoadOptions::geometry_only())
            .unwrap()
            .positions(),
        1e-4,
    );
    let (r1, r2) = (dir.path().join("r1.obj"), dir.path().join("r2.obj"));
    ok(&run(&[
        "model",
        "sample",
        s(&out),
        "--random",
        "--seed",
        "7",
        "-o",
        s(&r1),
    ]));
    ok(&run(&[
        "model",
        "sample",
        s(&out),
        "--random",
        "--seed",
        "7",
        "-o",
        s(&r2),
    ]));
    let geo = |p: &Path| load_scan(p, &LoadOptions::geometry_only()).unwrap();
    assert_close(geo(&r1).positions(), geo(&r2).positions(), 0.0);
    assert!(
        std::fs::read(dir.path().join("r1.png")).unwrap()
            == std::fs::read(dir.path().join("r2.png")).unwrap(),
        "sampled textures differ"
    );
    let r3 = dir.path().join("r3.obj");
    ok(&run(&[
        "model",
        "sample",
        s(&out),
        "--random",
        "--seed",
        "8",
        "-o",
        s(&r3),
    ]));
    assert!(
        geo(&r1).positions() != geo(&r3).positions(),
        "seeds 7 and 8 agree"
    );
    fails_naming(
        &run(&[
            "model",
            "sample",
            s(&out),
            "--coeffs",
            "1,2,3,4,5,6,7,8,9",
            "-o",
            s(&smp),
        ]),
        "modes",
    );

    // render: three columns, two rows
    let png = dir.path().join("m.png");
    ok(&run(&[
        "model",
        "render",
        s(&out),
        "-o",
        s(&png),
        "--size",
        "64",
    ]));
    let img = uvtrack::image::load(&png).unwrap();
    assert_eq!((img.width, img.height), (192, 128));

    // the explicit `build` subcommand does the same as the bare form
    let out2 = dir.path().join("model2");
    let mut args = vec!["model", "build"];
    args.extend(meshes.iter().map(|p| s(p)));
    args.extend(["--out", s(&out2), "--components", "1", "--no-loo"]);
    ok(&run(&args));
    let arrays = read_npz(&out2.join("model.npz")).unwrap();
    assert_eq!(
        arrays.iter().find(|(k, _)| k == "stddev").unwrap().1.shape,
        vec![1]
    );
}

#[test]
fn project_with_the_library_reconstructs_training_shapes_exactly() {
    let g = grid(10);
    let shapes: Vec<Vec<[f32; 3]>> = [(0.0, 0.0), (1.0, 0.5), (-0.5, 1.0), (0.7, -0.9)]
        .iter()
        .map(|&(a, b)| g.shape(a, b))
        .collect();
    let rows: Vec<&[f32]> = shapes.iter().map(|s| s.as_flattened()).collect();
    let pca = Pca::fit(&rows, Selection::All).unwrap();
    assert_eq!(pca.kept(), 2);
    for sh in &shapes {
        let fit = fit_shape(&pca, Align::None, sh, pca.kept()).unwrap();
        assert!(fit.max_error < 1e-4, "{}", fit.max_error);
    }
    // a new member of the family (in the span) is also exact; off the span is not
    let new = g.shape(2.0, -2.0);
    assert!(fit_shape(&pca, Align::None, &new, 2).unwrap().max_error < 1e-3);
    let mut off = g.shape(0.0, 0.0);
    off[5][2] += 5.0;
    assert!(fit_shape(&pca, Align::None, &off, 2).unwrap().max_error > 4.0);
}

#[test]
fn bad_input_is_a_clear_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let g = grid(8);
    let meshes = write_set(
        dir.path(),
        &g,
        &[(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)],
        false,
        false,
    );
    let out = dir.path().join("m");
    let m = |extra: &Path| {
        run(&[
            "model",
            s(&meshes[0]),
            s(&meshes[1]),
            s(extra),
            "--out",
            s(&out),
        ])
    };
    // fewer than two meshes
    let e = fails_naming(
        &run(&["model", s(&meshes[0]), "--out", s(&out)]),
        "at least 2 meshes",
    );
    assert!(e.contains("mesh_0.obj"), "{e}");
    // another vertex count
    let small = grid(7);
    let p = dir.path().join("small.obj");
    write_obj(&small.scan(small.base.clone(), None), &p).unwrap();
    let e = fails_naming(&m(&p), "small.obj");
    assert!(e.contains("vertices"), "{e}");
    // same vertices, other faces
    let mut flipped = g.scan(g.base.clone(), None).into_parts();
    flipped.tris[3].swap(1, 2);
    flipped.uv_tris[3].swap(1, 2);
    let p = dir.path().join("faces.obj");
    write_obj(&Scan::new(flipped).unwrap(), &p).unwrap();
    let e = fails_naming(&m(&p), "faces.obj");
    assert!(e.contains("triangle 3"), "{e}");
    // NaN and infinity
    let text = std::fs::read_to_string(&meshes[2]).unwrap();
    let with_vertex = |k: usize, line: &str| -> String {
        let mut lines: Vec<&str> = text.lines().collect();
        let at = lines
            .iter()
            .enumerate()
            .filter(|(_, l)| l.starts_with("v "))
            .nth(k)
            .unwrap()
            .0;
        lines[at] = line;
        lines.join("\n")
    };
    let p = dir.path().join("nan.obj");
    std::fs::write(&p, with_vertex(0, "v nan 0 0")).unwrap();
    let e = fails_naming(&m(&p), "nan.obj");
    assert!(e.contains("vertex 0"), "{e}");
    let p = dir.path().join("inf.obj");
    std::fs::write(&p, with_vertex(5, "v 1 inf 2")).unwrap();
    let e = fails_naming(&m(&p), "inf.obj");
    assert!(e.contains("vertex 5"), "{e}");
    // missing file, missing texture with --texture, bad options
    fails_naming(&m(&dir.path().join("nope.obj")), "nope.obj");
    fails_naming(
        &run(&[
            "model",
            s(&meshes[0]),
            s(&meshes[1]),
            "--out",
            s(&out),
            "--texture",
        ]),
        "mesh_0.obj",
    );
    fails_naming(
        &run(&[
            "model",
            s(&meshes[0]),
            s(&meshes[1]),
            "--out",
            s(&out),
            "--variance",
            "1.5",
        ]),
        "--variance",
    );
    // sample and project against a folder with no model, and a mesh of another topology
    fails_naming(
        &run(&[
            "model",
            "sample",
            s(dir.path()),
            "--coeffs",
            "1",
            "-o",
            s(&out.join("x.obj")),
        ]),
        "model.npz",
    );
    ok(&run(&[
        "model",
        s(&meshes[0]),
        s(&meshes[1]),
        s(&meshes[2]),
        "--out",
        s(&out),
    ]));
    fails_naming(
        &run(&[
            "model",
            "project",
            s(&out),
            s(&dir.path().join("small.obj")),
            "-o",
            s(&dir.path().join("y.obj")),
        ]),
        "small.obj",
    );
    // the inputs are never overwritten
    let e = fails_naming(
        &run(&[
            "model",
            "project",
            s(&out),
            s(&meshes[0]),
            "-o",
            s(&meshes[0]),
        ]),
        "refusing to overwrite",
    );
    assert!(e.contains("mesh_0.obj"), "{e}");
    // npz: a corrupt model is an error naming it
    std::fs::write(out.join("model.npz"), b"PK\x03\x04 broken").unwrap();
    fails_naming(
        &run(&[
            "model",
            "sample",
            s(&out),
            "--coeffs",
            "1",
            "-o",
            s(&dir.path().join("z.obj")),
        ]),
        "model.npz",
    );
    // export: frames of another topology
    fails_naming(
        &run(&[
            "export",
            s(&meshes[0]),
            s(&dir.path().join("small.obj")),
            "--glb",
            s(&dir.path().join("a.glb")),
        ]),
        "small.obj",
    );
}

/// Runs tools/validate_gltf.js on `glb` when Node and gltf-validator are there.
fn khronos_validate(glb: &Path) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/validate_gltf.js");
    let o = match Command::new("node").arg(&script).arg(glb).output() {
        Ok(o) => o,
        Err(_) => {
            eprintln!("skipping the Khronos glTF validator: node not found");
            return;
        }
    };
    if o.status.code() == Some(77) {
        eprintln!(
            "skipping the Khronos glTF validator: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        );
        return;
    }
    let report = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        o.status.code(),
        Some(0),
        "validator: {report} {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(&report).unwrap();
    assert_eq!(v["errors"], 0, "{report}");
    assert_eq!(v["warnings"], 0, "{report}");
    eprintln!(
        "Khronos glTF validator {}: no errors, no warnings",
        v["validator"]
    );
}

#[test]
fn glb_export_holds_every_frame_as_a_morph_target_and_validates() {
    let dir = tempfile::tempdir().unwrap();
    let g = grid(9);
    let coeffs = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 2.0)];
    let meshes = write_set(dir.path(), &g, &coeffs, false, true);
    let glb = dir.path().join("seq.glb");
    let npy = dir.path().join("seq.npy");
    let mut args = vec!["export"];
    args.extend(meshes.iter().map(|p| s(p)));
    args.extend([
        "--glb",
        s(&glb),
        "--npy",
        s(&npy),
        "--fps",
        "24",
        "--reference",
        s(&meshes[1]),
    ]);
    ok(&run(&args));

    let (doc, buffers, images) = gltf::import(&glb).unwrap();
    assert_eq!(images.len(), 1, "embedded texture");
    let mesh = doc.meshes().next().unwrap();
    let prim = mesh.primitives().next().unwrap();
    let reader = prim.reader(|b| Some(&buffers[b.index()]));
    let base: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
    let uv: Vec<[f32; 2]> = reader.read_tex_coords(0).unwrap().into_f32().collect();
    let n = g.base.len();
    assert_eq!(base.len(), n + g.n - 1, "one copy per seam vertex");
    // the split: extras map copies to their originals
    let extras: serde_json::Value =
        serde_json::from_str(mesh.extras().as_ref().unwrap().get()).unwrap();
    let copies: Vec<usize> = extras["uvtrack"]["seam_copies"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    let source: Vec<usize> = (0..n).chain(copies).collect();
    assert_eq!(extras["targetNames"][2], "mesh_2");
    // base = the reference (mesh 1); V flipped
    let reference = g.shape(1.0, 0.0);
    for (i, p) in base.iter().enumerate() {
        let q = reference[source[i]];
        assert!(
            (0..3).all(|k| (p[k] - q[k]).abs() < 1e-4),
            "base vertex {i}"
        );
    }
    assert!((uv[0][1] - (1.0 - g.uvs[0][1])).abs() < 1e-6);
    // target i + base = frame i, for copies too
    let targets: Vec<_> = reader.read_morph_targets().collect();
    assert_eq!(targets.len(), coeffs.len());
    for (t, (pos, _, _)) in targets.into_iter().enumerate() {
        let frame = g.shape(coeffs[t].0, coeffs[t].1);
        for (i, d) in pos.unwrap().enumerate() {
            let q = frame[source[i]];
            assert!(
                (0..3).all(|k| (base[i][k] + d[k] - q[k]).abs() < 1e-4),
                "frame {t} vertex {i}"
            );
        }
    }
    // the animation: t = i / fps, frame i has weight 1
    let anim = doc.animations().next().unwrap();
    let ch = anim.channels().next().unwrap();
    assert_eq!(
        ch.target().property(),
        gltf::animation::Property::MorphTargetWeights
    );
    assert_eq!(
        ch.sampler().interpolation(),
        gltf::animation::Interpolation::Step
    );
    let r = ch.reader(|b| Some(&buffers[b.index()]));
    let times: Vec<f32> = r.read_inputs().unwrap().collect();
    assert_eq!(times.len(), 4);
    assert!((times[3] - 3.0 / 24.0).abs() < 1e-6);
    let gltf::animation::util::ReadOutputs::MorphTargetWeights(w) = r.read_outputs().unwrap()
    else {
        panic!("weights")
    };
    let w: Vec<f32> = w.into_f32().collect();
    for i in 0..4 {
        for j in 0..4 {
            assert_eq!(w[i * 4 + j], if i == j { 1.0 } else { 0.0 });
        }
    }
    // the .npy: (T, V, 3) in the meshes' vertex order
    let a = read_npy(&npy).unwrap();
    assert_eq!(a.shape, vec![4, n, 3]);
    let data = a.to_f32().unwrap();
    let f2 = g.shape(1.0, 1.0);
    assert!((data[2 * n * 3 + 7 * 3 + 2] - f2[7][2]).abs() < 1e-4);

    khronos_validate(&glb);

    // a register-style folder: frames from report.json in its order, failed ones left out
    let reg = dir.path().join("reg");
    std::fs::create_dir(&reg).unwrap();
    for (i, name) in ["b", "a", "c"].iter().enumerate() {
        std::fs::copy(&meshes[i], reg.join(format!("{name}.obj"))).unwrap();
        for ext in ["mtl", "png"] {
            let f = format!("mesh_{i}.{ext}");
            std::fs::copy(dir.path().join(&f), reg.join(&f)).unwrap();
        }
    }
    std::fs::write(reg.join("report.json"), r#"{"scans": [{"name": "b", "status": "ok"}, {"name": "a", "status": "ok"}, {"name": "c", "status": "failed"}]}"#).unwrap();
    let glb2 = dir.path().join("dir.glb");
    ok(&run(&[
        "export",
        s(&reg),
        "--glb",
        s(&glb2),
        "--interpolation",
        "linear",
    ]));
    let (doc, ..) = gltf::import(&glb2).unwrap();
    let mesh = doc.meshes().next().unwrap();
    let extras: serde_json::Value =
        serde_json::from_str(mesh.extras().as_ref().unwrap().get()).unwrap();
    assert_eq!(extras["targetNames"], serde_json::json!(["b", "a"]));
    khronos_validate(&glb2);
}
