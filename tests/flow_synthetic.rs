//! Synthetic pairs with known flow: every method must recover them.

use uvtrack::flow::{estimate, FlowConfig, Method};
use uvtrack::image::{gaussian_blur, sample_bicubic, Image};

/// A smooth random texture (blurred hash noise at two scales), 3 channels.
pub fn texture(w: usize, h: usize, seed: u32) -> Image {
    let mut img = Image::new(w, h, 3);
    let mut s = seed.wrapping_mul(2654435761).wrapping_add(12345);
    for v in img.data.iter_mut() {
        s ^= s << 13;
        s ^= s >> 17;
        s ^= s << 5;
        *v = (s % 1000) as f32 / 1000.0;
    }
    let a = gaussian_blur(&img, 1.5);
    let b = gaussian_blur(&img, 4.0);
    let mut out = a.clone();
    for (o, (x, y)) in out.data.iter_mut().zip(a.data.iter().zip(&b.data)) {
        *o = (0.5 + 2.0 * (x - 0.5) + 3.0 * (y - 0.5)).clamp(0.0, 1.0);
    }
    out
}

/// Builds the target I2 such that I1(x) = I2(x + w(x)) for a given flow function, by
/// rendering I2 from a larger canvas: I2(y) = T(y) and I1(x) = T(x + w(x)).
pub fn pair(
    w: usize,
    h: usize,
    flow: impl Fn(f32, f32) -> (f32, f32),
) -> (Image, Image, Vec<f32>, Vec<f32>) {
    let canvas = texture(w + 40, h + 40, 7);
    let (cw, ch) = (canvas.width, canvas.height);
    let mut i1 = Image::new(w, h, 3);
    let mut i2 = Image::new(w, h, 3);
    let mut u = vec![0.0; w * h];
    let mut v = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let (fu, fv) = flow(x as f32, y as f32);
            u[y * w + x] = fu;
            v[y * w + x] = fv;
            for c in 0..3 {
                let p = canvas.plane(c);
                i2.data[(c * h + y) * w + x] = p[(y + 20) * cw + x + 20];
                i1.data[(c * h + y) * w + x] =
                    sample_bicubic(p, cw, ch, x as f32 + 20.0 + fu, y as f32 + 20.0 + fv);
            }
        }
    }
    (i1, i2, u, v)
}

fn epe(est: &uvtrack::flow::Flow, u: &[f32], v: &[f32], border: usize) -> f64 {
    let (w, h) = (est.width, est.height);
    let (mut s, mut n) = (0.0, 0);
    for y in border..h - border {
        for x in border..w - border {
            let i = y * w + x;
            s += ((est.u[i] - u[i]).powi(2) + (est.v[i] - v[i]).powi(2)).sqrt() as f64;
            n += 1;
        }
    }
    s / n as f64
}

fn check(method: Method, name: &str, flow: impl Fn(f32, f32) -> (f32, f32), tol: f64) {
    let (i1, i2, u, v) = pair(96, 80, flow);
    let cfg = FlowConfig::new(method);
    let out = estimate(&i1, &i2, &cfg, &mut |_, _| {}).unwrap();
    let e = epe(&out.flow, &u, &v, 8);
    eprintln!("{} {name}: EPE {e:.4}", method.name());
    assert!(e < tol, "{} on {name}: EPE {e:.4} ≥ {tol}", method.name());
}

const METHODS: [(Method, f64); 4] = [
    (Method::Laplacian, 0.05),
    (Method::Brox, 0.05),
    (Method::Hs, 0.08),
    (Method::Lk, 0.08),
];

#[test]
fn subpixel_translation_is_recovered() {
    for (m, tol) in METHODS {
        check(m, "translation (1.3, -0.7)", |_, _| (1.3, -0.7), tol);
    }
}

#[test]
fn affine_motion_is_recovered() {
    for (m, tol) in METHODS {
        check(
            m,
            "affine",
            |x, y| {
                let (cx, cy) = (x - 48.0, y - 40.0);
                (0.5 + 0.03 * cx - 0.02 * cy, -0.3 + 0.02 * cx + 0.025 * cy)
            },
            tol * 1.5,
        );
    }
}

#[test]
fn smooth_nonrigid_warp_is_recovered() {
    for (m, tol) in METHODS {
        check(
            m,
            "non-rigid",
            |x, y| {
                (
                    1.5 * (x / 96.0 * std::f32::consts::TAU).sin(),
                    1.0 * (y / 80.0 * std::f32::consts::PI).cos() + 0.5,
                )
            },
            tol * 2.0,
        );
    }
}

#[test]
fn identical_images_give_zero_flow() {
    let img = texture(64, 48, 3);
    for (m, _) in METHODS {
        let out = estimate(&img, &img, &FlowConfig::new(m), &mut |_, _| {}).unwrap();
        let mx = out.flow.max_magnitude();
        assert!(mx < 1e-3, "{}: max |w| {mx}", m.name());
    }
}
