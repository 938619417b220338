//! Sparse matches: the match term of the variational solver and the automatic feature
//! matches, against known answers.

use uvtrack::flow::{
    consistent, match_features, prepare_reference, FeatureParams, Flow, FlowConfig, Match, Method,
};
use uvtrack::image::{gaussian_blur, sample_bicubic, Image};

/// Blurred hash noise (one channel, σ given): texture with detail only at the scale σ.
fn noise(w: usize, h: usize, seed: u32, sigma: f32, contrast: f32) -> Image {
    let mut img = Image::new(w, h, 1);
    let mut s = seed.wrapping_mul(2654435761).wrapping_add(12345);
    for v in img.data.iter_mut() {
        s ^= s << 13;
        s ^= s >> 17;
        s ^= s << 5;
        *v = (s % 1000) as f32 / 1000.0;
    }
    let mut b = gaussian_blur(&img, sigma);
    for v in b.data.iter_mut() {
        *v = (0.5 + contrast * (*v - 0.5)).clamp(0.0, 1.0);
    }
    b
}

/// `out(y) = img(g(y))` (bicubic), `w × h`.
fn resample_to(img: &Image, w: usize, h: usize, g: impl Fn(f32, f32) -> (f32, f32)) -> Image {
    let mut out = Image::new(w, h, 1);
    for y in 0..h {
        for x in 0..w {
            let (sx, sy) = g(x as f32, y as f32);
            out.data[y * w + x] = sample_bicubic(&img.data, img.width, img.height, sx, sy);
        }
    }
    out
}

/// I1 and I2 cut from one canvas with I1(x) = I2(x + d): a translation by `d`.
fn translated(w: usize, h: usize, d: (f32, f32), sigma: f32) -> (Image, Image) {
    let m = 48usize;
    let canvas = noise(w + 2 * m, h + 2 * m, 3, sigma, 6.0);
    let cut = |ox: f32, oy: f32| {
        resample_to(&canvas, w, h, |x, y| (x + m as f32 + ox, y + m as f32 + oy))
    };
    (cut(d.0, d.1), cut(0.0, 0.0))
}

/// Mean endpoint error against a constant flow `d` over the pixels whose target x + d lies
/// at least `border` pixels inside the image.
fn epe_const(f: &Flow, d: (f32, f32), border: f32) -> f64 {
    let (w, h) = (f.width, f.height);
    let (mut s, mut n) = (0.0f64, 0usize);
    for y in 0..h {
        for x in 0..w {
            let (tx, ty) = (x as f32 + d.0, y as f32 + d.1);
            let inside = |t: f32, n: usize, p: usize| {
                t >= border
                    && t <= (n as f32 - 1.0 - border)
                    && p as f32 >= border
                    && p as f32 <= n as f32 - 1.0 - border
            };
            if !inside(tx, w, x) || !inside(ty, h, y) {
                continue;
            }
            let i = y * w + x;
            s += ((f.u[i] - d.0).powi(2) + (f.v[i] - d.1).powi(2)).sqrt() as f64;
            n += 1;
        }
    }
    s / n as f64
}

fn grid_matches(w: usize, h: usize, d: (f32, f32), n: usize) -> Vec<Match> {
    let mut out = Vec::new();
    for j in 0..n {
        for i in 0..n {
            let x =
                (w as f32 - d.0.abs() - 16.0) * (i as f32 + 0.5) / n as f32 + 8.0 + (-d.0).max(0.0);
            let y =
                (h as f32 - d.1.abs() - 16.0) * (j as f32 + 0.5) / n as f32 + 8.0 + (-d.1).max(0.0);
            out.push(Match {
                from: [x, y],
                to: [x + d.0, y + d.1],
                weight: 1.0,
            });
        }
    }
    out
}

const D: (f32, f32) = (27.0, -19.0);

/// Fine texture only (σ = 1): the coarse levels see almost nothing, so a 33-pixel move is
/// beyond what the pyramid finds. The matches act on every level with positions and
/// displacements scaled to it; wrongly scaled ones would start each finer level from a
/// wrong flow.
fn large_move_pair() -> (Image, Image) {
    translated(128, 112, D, 1.0)
}

#[test]
fn a_large_translation_fails_without_matches_and_is_recovered_with_a_few() {
    let (i1, i2) = large_move_pair();
    let cfg = FlowConfig::new(Method::Laplacian);
    let r = prepare_reference(&i1, None, &cfg).unwrap();
    let plain = r.flow_to(&i2, None, &mut |_, _| {}).unwrap();
    let e0 = epe_const(&plain, D, 4.0);
    let matches = grid_matches(128, 112, D, 3);
    let with = r
        .flow_with(&i2, None, None, &matches, &mut |_, _| {})
        .unwrap();
    let e1 = epe_const(&with, D, 4.0);
    eprintln!("EPE without matches {e0:.3}, with 9 matches {e1:.3}");
    assert!(
        e0 > 5.0,
        "the pair should defeat the plain pyramid (EPE {e0:.3})"
    );
    assert!(
        e1 < 0.3,
        "9 correct matches should recover it (EPE {e1:.3})"
    );
}

#[test]
fn outlying_matches_are_outvoted_by_the_robust_penalty() {
    let (i1, i2) = large_move_pair();
    let cfg = FlowConfig::new(Method::Laplacian);
    let r = prepare_reference(&i1, None, &cfg).unwrap();
    let mut matches = grid_matches(128, 112, D, 4);
    // a quarter of wrong matches, 10 to 30 px off
    for (k, m) in matches.iter_mut().enumerate().filter(|(k, _)| k % 4 == 1) {
        let off = 10.0 + 5.0 * (k % 5) as f32;
        m.to = [
            (m.to[0] + if k % 2 == 0 { off } else { -off }).clamp(0.0, 127.0),
            (m.to[1] + off * 0.5).clamp(0.0, 111.0),
        ];
    }
    let f = r
        .flow_with(&i2, None, None, &matches, &mut |_, _| {})
        .unwrap();
    let e = epe_const(&f, D, 4.0);
    eprintln!("EPE with 12 good + 4 wrong matches {e:.3}");
    assert!(e < 0.5, "EPE {e:.3}");
}

#[test]
fn no_matches_is_bit_for_bit_the_plain_solver() {
    let (i1, i2) = translated(64, 48, (1.5, -0.7), 2.0);
    let cfg = FlowConfig::new(Method::Laplacian);
    let r = prepare_reference(&i1, None, &cfg).unwrap();
    let a = r.flow_to(&i2, None, &mut |_, _| {}).unwrap();
    let b = r.flow_with(&i2, None, None, &[], &mut |_, _| {}).unwrap();
    let zero = [Match {
        from: [10.0, 10.0],
        to: [30.0, 20.0],
        weight: 0.0,
    }];
    let c = r.flow_with(&i2, None, None, &zero, &mut |_, _| {}).unwrap();
    assert_eq!(a.u, b.u);
    assert_eq!(a.v, b.v);
    assert_eq!(a.u, c.u);
    assert_eq!(a.v, c.v);
    // and a real match does change it
    let one = [Match {
        weight: 1.0,
        ..zero[0]
    }];
    let d = r.flow_with(&i2, None, None, &one, &mut |_, _| {}).unwrap();
    assert_ne!(a.u, d.u);
}

#[test]
fn bad_matches_are_clear_errors() {
    let (i1, i2) = translated(40, 32, (0.0, 0.0), 2.0);
    let r = prepare_reference(&i1, None, &FlowConfig::new(Method::Brox)).unwrap();
    let good = Match {
        from: [5.0, 5.0],
        to: [6.0, 6.0],
        weight: 1.0,
    };
    for bad in [
        Match {
            from: [f32::NAN, 5.0],
            ..good
        },
        Match {
            to: [5.0, 40.0],
            ..good
        },
        Match {
            weight: f32::NAN,
            ..good
        },
    ] {
        let e = r
            .flow_with(&i2, None, None, &[good, good, bad], &mut |_, _| {})
            .unwrap_err()
            .to_string();
        assert!(e.contains("match 2"), "{e}");
    }
}

// ---- automatic matches ----

/// The known warp from the second image back to the first: `b(y) = a(g(y))`; affine (scale,
/// shear, rotation, translation) plus a smooth non-rigid part.
fn g(x: f32, y: f32) -> (f32, f32) {
    let (cx, cy) = (x - 128.0, y - 128.0);
    let (c, s) = (0.05f32.cos(), 0.05f32.sin());
    let ax = 1.04 * (c * cx - s * cy) + 0.04 * cy + 128.0 + 4.0;
    let ay = 0.97 * (s * cx + c * cy) + 128.0 - 3.0;
    let t = std::f32::consts::TAU / 256.0;
    (ax + 3.0 * (y * t).sin(), ay + 2.5 * (x * t * 1.5).cos())
}

fn warped_pair() -> (Image, Image) {
    let a = noise(256, 256, 11, 2.0, 8.0);
    let b = resample_to(&a, 256, 256, g);
    (a, b)
}

fn truth_error(m: &Match) -> f32 {
    let (x, y) = g(m.to[0], m.to[1]);
    (x - m.from[0]).hypot(y - m.from[1])
}

#[test]
fn feature_matches_of_a_warped_image_are_accurate() {
    let (a, b) = warped_pair();
    let t = std::time::Instant::now();
    let m = match_features(&a, None, &b, None, &FeatureParams::default()).unwrap();
    let secs = t.elapsed().as_secs_f64();
    let good = m.iter().filter(|m| truth_error(m) < 1.5).count();
    let frac = good as f64 / m.len().max(1) as f64;
    eprintln!(
        "{} matches in {secs:.3} s, {:.1} % within 1.5 px, worst {:.2} px",
        m.len(),
        100.0 * frac,
        m.iter().map(truth_error).fold(0.0, f32::max)
    );
    assert!(m.len() >= 60, "only {} matches", m.len());
    assert!(frac >= 0.95, "{:.1} % within 1.5 px", 100.0 * frac);
}

#[test]
fn feature_matches_stay_inside_the_masks() {
    let (a, b) = warped_pair();
    // left half of a, top half of b
    let ma: Vec<f32> = (0..256 * 256)
        .map(|i| if i % 256 < 128 { 1.0 } else { 0.0 })
        .collect();
    let mb: Vec<f32> = (0..256 * 256)
        .map(|i| if i / 256 < 128 { 1.0 } else { 0.0 })
        .collect();
    let m = match_features(&a, Some(&ma), &b, Some(&mb), &FeatureParams::default()).unwrap();
    assert!(!m.is_empty());
    for x in &m {
        assert!(
            x.from[0] < 128.0 && x.to[1] < 128.0,
            "{x:?} outside the masks"
        );
    }
}

#[test]
fn the_consistency_check_rejects_injected_outliers() {
    // correct matches of the known warp (inverted numerically) plus 25 % outliers
    let mut m = Vec::new();
    let mut s = 99u32;
    let mut rnd = || {
        s ^= s << 13;
        s ^= s >> 17;
        s ^= s << 5;
        (s % 10_000) as f32 / 10_000.0
    };
    for j in 0..12 {
        for i in 0..12 {
            let q = [
                20.0 + 18.0 * i as f32 + 3.0 * rnd(),
                20.0 + 18.0 * j as f32 + 3.0 * rnd(),
            ];
            let p = g(q[0], q[1]);
            m.push(Match {
                from: [p.0, p.1],
                to: q,
                weight: 1.0,
            });
        }
    }
    let n_good = m.len();
    for k in 0..n_good / 3 {
        let base = m[(k * 7) % n_good];
        // 6 to 40 px off in a random direction
        let (r, a) = (6.0 + 34.0 * rnd(), std::f32::consts::TAU * rnd());
        m.push(Match {
            to: [base.to[0] + r * a.cos(), base.to[1] + r * a.sin()],
            from: base.from,
            weight: 1.0,
        });
    }
    let keep = consistent(&m, 256, 256, &FeatureParams::default());
    let kept_good = keep[..n_good].iter().filter(|k| **k).count();
    let kept_bad = keep[n_good..].iter().filter(|k| **k).count();
    eprintln!(
        "kept {kept_good}/{n_good} good, {kept_bad}/{} bad",
        m.len() - n_good
    );
    assert_eq!(kept_bad, 0);
    assert!(kept_good as f64 >= 0.95 * n_good as f64);
}

#[test]
fn feature_matching_rejects_bad_input() {
    let (a, _) = warped_pair();
    let small = noise(64, 64, 1, 2.0, 8.0);
    assert!(match_features(&a, None, &small, None, &FeatureParams::default()).is_err());
    let mut nan = a.clone();
    nan.data[5] = f32::NAN;
    assert!(match_features(&a, None, &nan, None, &FeatureParams::default()).is_err());
    assert!(match_features(&a, Some(&[1.0; 3]), &a, None, &FeatureParams::default()).is_err());
    let p = FeatureParams {
        ratio: 0.0,
        ..FeatureParams::default()
    };
    assert!(match_features(&a, None, &a, None, &p).is_err());
    // a constant image has no corners: no matches, no error
    let flat = Image::from_planes(256, 256, 1, vec![0.3; 256 * 256]);
    assert!(
        match_features(&flat, None, &flat, None, &FeatureParams::default())
            .unwrap()
            .is_empty()
    );
}
