//! Global parametric alignment: known translations, affine maps and homographies must be
//! recovered, also with outliers and masks; bad input is an error.

use uvtrack::flow::parametric::{align, Motion, Parametric, ParametricParams};
use uvtrack::image::Image;

/// A continuous texture: a sum of sinusoids with wavelengths from 6 to 120 pixels and
/// pseudo-random directions and phases (seeded), so that warped copies are exact.
fn texture_fn(seed: u32) -> impl Fn(f64, f64) -> f64 {
    let mut s = seed.wrapping_mul(2654435761).wrapping_add(977);
    let mut rnd = move || {
        s ^= s << 13;
        s ^= s >> 17;
        s ^= s << 5;
        (s % 100_000) as f64 / 100_000.0
    };
    let waves: Vec<(f64, f64, f64, f64)> = (0..40)
        .map(|k| {
            let lambda = 6.0 * (20.0f64).powf(k as f64 / 39.0);
            let th = rnd() * std::f64::consts::TAU;
            let f = std::f64::consts::TAU / lambda;
            // amplitude grows with wavelength (a natural-image-like spectrum)
            (
                f * th.cos(),
                f * th.sin(),
                rnd() * 6.3,
                0.02 * lambda.sqrt(),
            )
        })
        .collect();
    move |x, y| {
        0.5 + waves
            .iter()
            .map(|(fx, fy, ph, a)| a * (fx * x + fy * y + ph).sin())
            .sum::<f64>()
            * 0.4
    }
}

type M3 = [[f64; 3]; 3];

fn inv3(m: &M3) -> M3 {
    let a = nalgebra::Matrix3::from_fn(|i, j| m[i][j]);
    let b = a.try_inverse().unwrap();
    std::array::from_fn(|i| std::array::from_fn(|j| b[(i, j)]))
}

fn apply(m: &M3, x: f64, y: f64) -> (f64, f64) {
    let d = m[2][0] * x + m[2][1] * y + m[2][2];
    (
        (m[0][0] * x + m[0][1] * y + m[0][2]) / d,
        (m[1][0] * x + m[1][1] * y + m[1][2]) / d,
    )
}

/// The reference i1(x) = f(x) and the target i2(y) = f(H⁻¹ y), so that i1(x) = i2(H x).
fn pair(w: usize, h: usize, m: &M3, seed: u32) -> (Image, Image) {
    let f = texture_fn(seed);
    let hi = inv3(m);
    let mut a = Image::new(w, h, 1);
    let mut b = Image::new(w, h, 1);
    for y in 0..h {
        for x in 0..w {
            a.data[y * w + x] = f(x as f64, y as f64) as f32;
            let (sx, sy) = apply(&hi, x as f64, y as f64);
            b.data[y * w + x] = f(sx, sy) as f32;
        }
    }
    (a, b)
}

/// Mean distance between the true and the fitted images of the four image corners.
fn corner_error(r: &Parametric, m: &M3, w: usize, h: usize) -> f64 {
    let cs = [
        (0.0, 0.0),
        (w as f64 - 1.0, 0.0),
        (0.0, h as f64 - 1.0),
        (w as f64 - 1.0, h as f64 - 1.0),
    ];
    cs.iter()
        .map(|&(x, y)| {
            let (a, b) = apply(m, x, y);
            let (c, d) = r.apply(x, y).unwrap();
            ((a - c).powi(2) + (b - d).powi(2)).sqrt()
        })
        .sum::<f64>()
        / 4.0
}

/// A rotation by `deg` about the image centre, scaled by `s`, then shifted by (tx, ty).
fn similarity(w: usize, h: usize, deg: f64, s: f64, tx: f64, ty: f64) -> M3 {
    let (c, sn) = (deg.to_radians().cos() * s, deg.to_radians().sin() * s);
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    [
        [c, -sn, cx - c * cx + sn * cy + tx],
        [sn, c, cy - sn * cx - c * cy + ty],
        [0.0, 0.0, 1.0],
    ]
}

const W: usize = 256;
const H: usize = 224;

fn fit(m: &M3, motion: Motion) -> (Parametric, f64) {
    let (a, b) = pair(W, H, m, 3);
    let r = align(&a, None, &b, None, &ParametricParams::new(motion)).unwrap();
    let e = corner_error(&r, m, W, H);
    eprintln!(
        "{motion:?}: corner error {e:.4} px, {} iterations, residual {:.5}, inliers {:.3}",
        r.iterations, r.residual, r.inliers
    );
    (r, e)
}

#[test]
fn recovers_large_translations() {
    for (tx, ty) in [(40.0, -12.5), (-23.3, 37.8), (0.4, 0.0)] {
        let m = similarity(W, H, 0.0, 1.0, tx, ty);
        let (r, e) = fit(&m, Motion::Translation);
        assert!(e < 0.05, "shift ({tx}, {ty}): corner error {e}");
        assert!(r.converged);
        assert_eq!(r.motion, Motion::Translation);
        // the fit correlates (almost) perfectly, better than the identity
        assert!(
            r.ncc > 0.999 && r.ncc > r.ncc_identity,
            "{} {}",
            r.ncc,
            r.ncc_identity
        );
        // the flow is the shift everywhere
        let f = r.to_flow(W, H);
        assert!(f.u.iter().all(|u| (*u as f64 - tx).abs() < 0.05));
        assert!(f.v.iter().all(|v| (*v as f64 - ty).abs() < 0.05));
    }
}

#[test]
fn recovers_affine_maps_with_rotation() {
    for (deg, s, tx, ty) in [(4.0, 1.0, 35.0, -10.0), (-3.0, 1.04, -18.0, 41.0)] {
        let mut m = similarity(W, H, deg, s, tx, ty);
        m[0][1] += 0.02; // a little shear
        let (_, e) = fit(&m, Motion::Affine);
        assert!(
            e < 0.05,
            "affine {deg}° ×{s} ({tx}, {ty}): corner error {e}"
        );
    }
}

#[test]
fn recovers_a_homography() {
    let mut m = similarity(W, H, 3.0, 1.0, 30.0, 12.0);
    m[2][0] = 1.5e-4;
    m[2][1] = -1.0e-4;
    // keep the centre roughly where the similarity puts it
    let (_, e) = fit(&m, Motion::Homography);
    assert!(e < 0.05, "homography: corner error {e}");
    // an affine model cannot represent it: its error is clearly larger
    let (_, ea) = fit(&m, Motion::Affine);
    assert!(
        ea > 4.0 * e.max(0.01),
        "affine fit of a homography: {ea} vs {e}"
    );
}

/// Replaces the texels of `b` inside the rectangles by other content.
fn spoil(b: &mut Image, rects: &[(usize, usize, usize, usize)]) -> f64 {
    let g = texture_fn(99);
    let mut n = 0;
    for &(x0, y0, x1, y1) in rects {
        for y in y0..y1 {
            for x in x0..x1 {
                b.data[y * b.width + x] = (0.3 + 1.5 * (g(x as f64, y as f64) - 0.5)) as f32;
                n += 1;
            }
        }
    }
    n as f64 / b.len() as f64
}

#[test]
fn robust_fit_ignores_a_quarter_of_other_content() {
    let m = similarity(W, H, 3.0, 1.0, 28.0, -17.0);
    let (a, mut b) = pair(W, H, &m, 5);
    // a "jaw": the lower part of the target and a blob elsewhere, about 27 % of the texels
    let frac = spoil(&mut b, &[(40, 160, 220, 224), (150, 20, 210, 70)]);
    assert!(frac > 0.2 && frac < 0.3, "{frac}");
    for motion in [Motion::Affine, Motion::Homography] {
        let r = align(&a, None, &b, None, &ParametricParams::new(motion)).unwrap();
        let e = corner_error(&r, &m, W, H);
        eprintln!("robust {motion:?}: {e:.4} px, inliers {:.3}", r.inliers);
        assert!(e < 0.05, "robust {motion:?} with {frac:.2} outliers: {e}");
        assert!(r.inliers < 0.9, "outliers kept: inliers {}", r.inliers);
    }
    // least squares is dragged by the same outliers
    let mut p = ParametricParams::new(Motion::Affine);
    p.robust = false;
    let r = align(&a, None, &b, None, &p).unwrap();
    let e = corner_error(&r, &m, W, H);
    eprintln!("least squares: {e:.4} px");
    assert!(e > 0.2, "least squares unexpectedly exact: {e}");
}

#[test]
fn masks_remove_the_data_they_cover() {
    let m = similarity(W, H, -2.0, 1.0, -25.0, 20.0);
    let (mut a, mut b) = pair(W, H, &m, 8);
    // garbage in the reference's left third and in the target's top band
    let g = texture_fn(41);
    let mut m1 = vec![1.0f32; W * H];
    let mut m2 = vec![1.0f32; W * H];
    for y in 0..H {
        for x in 0..W {
            if x < W / 3 {
                a.data[y * W + x] = (0.8 - g(x as f64, y as f64)) as f32 * 1.7;
                m1[y * W + x] = 0.0;
            }
            if y < H / 4 {
                b.data[y * W + x] = (g(y as f64, x as f64) * 1.3) as f32;
                m2[y * W + x] = 0.0;
            }
        }
    }
    let mut p = ParametricParams::new(Motion::Affine);
    p.robust = false; // the masks alone must do it
    let with = align(&a, Some(&m1), &b, Some(&m2), &p).unwrap();
    let e = corner_error(&with, &m, W, H);
    eprintln!("masked: {e:.4} px");
    assert!(e < 0.05, "masked fit: {e}");
    let without = align(&a, None, &b, None, &p).unwrap();
    let e0 = corner_error(&without, &m, W, H);
    eprintln!("unmasked: {e0:.4} px");
    assert!(e0 > 0.5, "the garbage did not matter without masks: {e0}");
}

#[test]
fn identical_images_give_the_identity() {
    let m = similarity(W, H, 0.0, 1.0, 0.0, 0.0);
    let (a, _) = pair(W, H, &m, 2);
    let r = align(
        &a,
        None,
        &a,
        None,
        &ParametricParams::new(Motion::Homography),
    )
    .unwrap();
    assert!(corner_error(&r, &m, W, H) < 1e-3);
    let f = r.to_flow(W, H);
    assert!(f.u.iter().chain(&f.v).all(|d| d.abs() < 1e-3));
}

#[test]
fn bad_input_is_an_error() {
    let m = similarity(64, 48, 0.0, 1.0, 1.0, 0.0);
    let (a, b) = pair(64, 48, &m, 1);
    let p = ParametricParams::new(Motion::Affine);
    let msg = |r: uvtrack::Result<Parametric>| format!("{}", r.unwrap_err());
    // sizes
    let (c, _) = pair(64, 40, &m, 1);
    assert!(msg(align(&a, None, &c, None, &p)).contains("sizes differ"));
    // channels
    let c3 = Image::from_planes(
        64,
        48,
        3,
        [b.data.clone(), b.data.clone(), b.data.clone()].concat(),
    );
    assert!(msg(align(&a, None, &c3, None, &p)).contains("channel"));
    // NaN
    let mut n = b.clone();
    n.data[100] = f32::NAN;
    assert!(msg(align(&a, None, &n, None, &p)).contains("non-finite"));
    // masks: empty, wrong length, NaN
    let empty = vec![0.0f32; 64 * 48];
    assert!(msg(align(&a, Some(&empty), &b, None, &p)).contains("reference mask is empty"));
    assert!(msg(align(&a, None, &b, Some(&empty), &p)).contains("target mask is empty"));
    assert!(msg(align(&a, Some(&[1.0; 10]), &b, None, &p)).contains("mask has 10 values"));
    let mut nm = vec![1.0f32; 64 * 48];
    nm[3] = f32::NAN;
    assert!(msg(align(&a, None, &b, Some(&nm), &p)).contains("non-finite"));
    // tiny images
    let t = Image::new(4, 4, 1);
    assert!(msg(align(&t, None, &t, None, &p)).contains("at least 8×8"));
    // a flat image has no texture to align
    let flat = Image::from_planes(64, 48, 1, vec![0.5; 64 * 48]);
    assert!(msg(align(&flat, None, &flat, None, &p)).contains("texture"));
    // parameters
    let mut q = p.clone();
    q.tolerance = f64::NAN;
    assert!(msg(align(&a, None, &b, None, &q)).contains("tolerance"));
}
