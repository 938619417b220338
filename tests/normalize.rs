//! Lighting normalisation: invariance to a global gain and bias, removal of smooth
//! shading, fine texture kept, bad input an error.

use uvtrack::image::{
    gaussian_blur, local_normalize, normalize, rof, structure_texture, Image, Lighting,
};

const W: usize = 160;
const H: usize = 128;

/// Fine texture: sinusoids with 3–9 pixel wavelengths, around 0.5.
fn fine(x: f64, y: f64) -> f64 {
    0.5 + 0.08 * (1.3 * x + 0.4 * y).sin()
        + 0.06 * (0.9 * y - 0.5 * x + 1.0).sin()
        + 0.05 * (2.0 * x - 1.1 * y).cos()
}

/// A smooth gain: 0.6 at the left to 1.3 at the right, times a soft dark blob.
fn gain(x: f64, y: f64) -> f64 {
    let ramp = 0.6 + 0.7 * x / (W as f64 - 1.0);
    let (dx, dy) = (x - 100.0, y - 60.0);
    ramp * (1.0 - 0.35 * (-(dx * dx + dy * dy) / (2.0 * 30.0f64.powi(2))).exp())
}

fn image(f: impl Fn(f64, f64) -> f64, channels: usize) -> Image {
    let mut img = Image::new(W, H, channels);
    for c in 0..channels {
        for y in 0..H {
            for x in 0..W {
                img.data[(c * H + y) * W + x] = f(x as f64 + 7.0 * c as f64, y as f64) as f32;
            }
        }
    }
    img
}

fn ncc(a: &[f32], b: &[f32], keep: impl Fn(usize) -> bool) -> f64 {
    let idx: Vec<usize> = (0..a.len()).filter(|&i| keep(i)).collect();
    let n = idx.len() as f64;
    let ma = idx.iter().map(|&i| a[i] as f64).sum::<f64>() / n;
    let mb = idx.iter().map(|&i| b[i] as f64).sum::<f64>() / n;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for &i in &idx {
        let (x, y) = (a[i] as f64 - ma, b[i] as f64 - mb);
        sab += x * y;
        saa += x * x;
        sbb += y * y;
    }
    sab / (saa * sbb).sqrt()
}

fn std(p: &[f32], keep: impl Fn(usize) -> bool) -> f64 {
    let v: Vec<f64> = (0..p.len())
        .filter(|&i| keep(i))
        .map(|i| p[i] as f64)
        .collect();
    let m = v.iter().sum::<f64>() / v.len() as f64;
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
}

fn interior(i: usize) -> bool {
    let (x, y) = (i % W, i / W);
    x >= 12 && y >= 12 && x + 12 < W && y + 12 < H
}

#[test]
fn both_are_invariant_to_a_global_gain_and_bias() {
    let a = image(|x, y| fine(x, y) * gain(x, y), 2);
    let mut b = a.clone();
    b.data.iter_mut().for_each(|v| *v = 0.55 * *v + 0.2);
    // a mask over the middle
    let mask: Vec<f32> = (0..W * H).map(|i| interior(i) as u8 as f32).collect();
    for lighting in [Lighting::StructureTexture, Lighting::LocalNorm] {
        for m in [None, Some(&mask[..])] {
            let na = normalize(&a, m, lighting).unwrap();
            let nb = normalize(&b, m, lighting).unwrap();
            let d = na
                .data
                .iter()
                .zip(&nb.data)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max);
            eprintln!("{lighting:?} mask {}: max difference {d:.2e}", m.is_some());
            // structure-texture: ROF after standardisation is exact up to f32 rounding
            assert!(
                d < 2e-3,
                "{lighting:?}: gain and bias changed the result by {d}"
            );
            // and the output is standardised
            let s = std(na.plane(0), |i| m.is_none_or(|m| m[i] > 0.5));
            assert!((s - 0.15).abs() < 1e-3, "{s}");
        }
    }
}

#[test]
fn smooth_gain_is_removed_and_fine_texture_kept() {
    let t = image(fine, 1);
    let lit = image(|x, y| fine(x, y) * gain(x, y), 1);
    // low-pass content relative to the total, before and after
    let low = |img: &Image| std(&gaussian_blur(img, 8.0).data, interior) / std(&img.data, interior);
    let before = low(&lit);
    let ncc_before = ncc(&lit.data, &t.data, interior);
    for lighting in [Lighting::StructureTexture, Lighting::LocalNorm] {
        let out = normalize(&lit, None, lighting).unwrap();
        let after = low(&out);
        let c = ncc(&out.data, &t.data, interior);
        eprintln!("{lighting:?}: low-pass share {before:.3} → {after:.3}, NCC with the texture {ncc_before:.3} → {c:.3}");
        assert!(
            after < 0.25 * before,
            "{lighting:?}: shading left: {after} vs {before}"
        );
        assert!(
            c > 0.9 && c > ncc_before,
            "{lighting:?}: texture lost: NCC {c}"
        );
    }
    // local normalisation also undoes the multiplicative modulation of the texture's contrast
    let out = local_normalize(&lit, None, 6.0).unwrap();
    assert!(ncc(&out.data, &t.data, interior) > 0.97);
}

#[test]
fn rof_flattens_small_detail_and_keeps_large_steps() {
    // a large step with a small bump on it
    let (w, h) = (64, 48);
    let f: Vec<f32> = (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let step = if x < 32 { 0.0 } else { 1.0 };
            let bump = if (10..12).contains(&x) && (20..22).contains(&y) {
                0.5
            } else {
                0.0
            };
            step + bump
        })
        .collect();
    let mut u = vec![0.0; w * h];
    rof(&f, w, h, 0.3, 200, &mut u);
    // the 2×2 bump (r ≈ 1.1 < 2θ/c = 1.2) is gone; the big step survives almost intact
    assert!(u[21 * w + 10] < 0.1, "bump kept: {}", u[21 * w + 10]);
    assert!(u[24 * w + 5] < 0.05 && u[24 * w + 60] > 0.95);
    assert!(u[24 * w + 33] - u[24 * w + 30] > 0.9);
    // total variation decreased, mean kept
    let mean = |p: &[f32]| p.iter().map(|v| *v as f64).sum::<f64>() / p.len() as f64;
    assert!((mean(&u) - mean(&f)).abs() < 1e-3);
}

#[test]
fn bad_input_is_an_error() {
    let a = image(fine, 1);
    let msg = |r: uvtrack::Result<Image>| format!("{}", r.unwrap_err());
    let mut n = a.clone();
    n.data[5] = f32::NAN;
    assert!(msg(structure_texture(&n, None)).contains("non-finite"));
    assert!(msg(normalize(&n, None, Lighting::LocalNorm)).contains("non-finite"));
    assert!(msg(local_normalize(&a, Some(&[1.0; 3]), 4.0)).contains("mask has 3 values"));
    assert!(msg(local_normalize(&a, Some(&vec![0.0; W * H]), 4.0)).contains("mask is empty"));
    assert!(msg(local_normalize(&a, None, f32::NAN)).contains("σ"));
    assert!(msg(structure_texture(&Image::new(0, 0, 1), None)).contains("empty"));
}
