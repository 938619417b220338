//! Filling the texels outside a mask with a smooth extension of those inside (push-pull).
//!
//! UV texture maps have gutters: texels outside every chart, usually a flat background
//! colour. Their edge against the charts is a strong feature that belongs to no surface, and
//! a flow's data term (colour and above all gradient constancy) would align the chart edges
//! of two layouts instead of their content. Push-pull (Gortler et al., "The Lumigraph", 1996)
//! fills the gutters with a smooth continuation of the nearby chart colours: it averages the
//! masked image down a pyramid of 2×2 blocks, weighted by coverage, then blends each level's
//! holes from the level above on the way back up.

use super::Image;

/// Rings of texels around the mask filled by neighbour means before the push-pull.
const DILATE_RINGS: usize = 4;

/// One pyramid level: premultiplied colour planes and the coverage weight in [0, 1].
struct Level {
    w: usize,
    h: usize,
    colour: Vec<f32>,
    weight: Vec<f32>,
}

/// Sum of the (up to) four texels of `plane` (`pw × ph`) under coarse texel (x, y).
#[inline]
fn block_sum(plane: &[f32], pw: usize, ph: usize, x: usize, y: usize) -> f32 {
    let mut s = 0.0;
    for (sx, sy) in [
        (2 * x, 2 * y),
        (2 * x + 1, 2 * y),
        (2 * x, 2 * y + 1),
        (2 * x + 1, 2 * y + 1),
    ] {
        if sx < pw && sy < ph {
            s += plane[sy * pw + sx];
        }
    }
    s
}

/// Replaces the texels of `img` where `mask` ≤ 0.5 by a smooth extension of the texels
/// where it is above (all channels). Texels inside the mask are left exactly as they are.
/// An empty mask (nothing inside) leaves the image unchanged.
///
/// ```
/// use uvtrack::image::{fill_outside, Image};
/// let mut img = Image::from_planes(4, 1, 1, vec![0.2, 0.4, 9.0, 9.0]);
/// fill_outside(&mut img, &[1.0, 1.0, 0.0, 0.0]);
/// assert_eq!(&img.data[..2], &[0.2, 0.4]);
/// assert!(img.data[2..].iter().all(|&x| (0.2..=0.4).contains(&x)));
/// ```
pub fn fill_outside(img: &mut Image, mask: &[f32]) {
    let (w, h, ch) = (img.width, img.height, img.channels);
    let n = w * h;
    if n == 0 || mask.len() != n || mask.iter().all(|&m| m > 0.5) || mask.iter().all(|&m| m <= 0.5)
    {
        return;
    }
    // level 0: binary weights, then a few rings of dilation (each new texel the mean of its
    // covered 8-neighbours) so that the derivative stencils along a chart edge see a
    // continuation of the chart, not the blend of the coarser levels
    let mut weight: Vec<f32> = mask
        .iter()
        .map(|&m| if m > 0.5 { 1.0 } else { 0.0 })
        .collect();
    let mut ring: Vec<(usize, [f32; 4])> = Vec::new();
    let rings = if ch <= 4 { DILATE_RINGS } else { 0 };
    for _ in 0..rings {
        ring.clear();
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if weight[i] > 0.0 {
                    continue;
                }
                let mut cnt = 0.0f32;
                let mut acc = [0.0f32; 4];
                for dy in -1i32..=1 {
                    for dx in -1i32..=1 {
                        let (sx, sy) = (x as i32 + dx, y as i32 + dy);
                        if sx < 0 || sy < 0 || sx >= w as i32 || sy >= h as i32 {
                            continue;
                        }
                        let j = sy as usize * w + sx as usize;
                        if weight[j] > 0.0 {
                            cnt += 1.0;
                            for c in 0..ch.min(4) {
                                acc[c] += img.data[c * n + j];
                            }
                        }
                    }
                }
                if cnt > 0.0 {
                    ring.push((i, acc.map(|a| a / cnt)));
                }
            }
        }
        if ring.is_empty() {
            break;
        }
        for &(i, a) in &ring {
            weight[i] = 1.0;
            for c in 0..ch {
                img.data[c * n + i] = a[c];
            }
        }
    }
    // level 0's premultiplied colour is the image itself (its weights are 0 or 1: the
    // covered texels keep their values, the rest start at 0 and are filled by the pull),
    // taken out and put back at the end rather than copied
    let mut colour = std::mem::take(&mut img.data);
    for c in 0..ch {
        for (v, wt) in colour[c * n..(c + 1) * n].iter_mut().zip(&weight) {
            *v *= *wt;
        }
    }
    let mut levels = vec![Level {
        w,
        h,
        colour,
        weight,
    }];
    // push: 2×2 box averages of premultiplied colour and weight, until 1×1
    while {
        let l = levels.last().expect("level 0 exists");
        l.w > 1 || l.h > 1
    } {
        let l = levels.last().expect("level exists");
        let (pw, ph) = (l.w, l.h);
        let (nw, nh) = (pw.div_ceil(2), ph.div_ceil(2));
        let pn = pw * ph;
        let nn = nw * nh;
        let mut colour = vec![0.0f32; nn * ch];
        let mut weight = vec![0.0f32; nn];
        // A coarse texel with any covered child is trusted fully (Gortler's min(1, Σw)), with
        // the weighted mean colour of its children: the fill continues the nearest content.
        let mut wsum = vec![0.0f32; nn];
        for y in 0..nh {
            for x in 0..nw {
                let s = block_sum(&l.weight, pw, ph, x, y);
                wsum[y * nw + x] = s;
                weight[y * nw + x] = s.min(1.0);
            }
        }
        for c in 0..ch {
            let src = &l.colour[c * pn..(c + 1) * pn];
            let dst = &mut colour[c * nn..(c + 1) * nn];
            for y in 0..nh {
                for x in 0..nw {
                    let j = y * nw + x;
                    if wsum[j] <= 0.0 {
                        continue;
                    }
                    dst[j] = block_sum(src, pw, ph, x, y) / wsum[j] * weight[j];
                }
            }
        }
        levels.push(Level {
            w: nw,
            h: nh,
            colour,
            weight,
        });
    }
    // pull: from the top, each level's colour (premultiplied) is completed by the bilinearly
    // upsampled level above where its weight is below one.
    for k in (0..levels.len() - 1).rev() {
        let (upper, lower) = levels.split_at_mut(k + 1);
        let fine = &mut upper[k];
        let coarse = &lower[0];
        let (fw, fh, cw, ch_) = (fine.w, fine.h, coarse.w, coarse.h);
        let (fnn, cn) = (fw * fh, cw * ch_);
        for y in 0..fh {
            // fine texel centre in coarse texel coordinates
            let cy = ((y as f32 + 0.5) * 0.5 - 0.5).clamp(0.0, (ch_ - 1) as f32);
            let y0 = cy.floor() as usize;
            let y1 = (y0 + 1).min(ch_ - 1);
            let fy = cy - y0 as f32;
            for x in 0..fw {
                let i = y * fw + x;
                let wf = fine.weight[i];
                if wf >= 1.0 {
                    continue;
                }
                let cx = ((x as f32 + 0.5) * 0.5 - 0.5).clamp(0.0, (cw - 1) as f32);
                let x0 = cx.floor() as usize;
                let x1 = (x0 + 1).min(cw - 1);
                let fx = cx - x0 as f32;
                let lerp = |p: &[f32]| {
                    let a = p[y0 * cw + x0] * (1.0 - fx) + p[y0 * cw + x1] * fx;
                    let b = p[y1 * cw + x0] * (1.0 - fx) + p[y1 * cw + x1] * fx;
                    a * (1.0 - fy) + b * fy
                };
                let wc = lerp(&coarse.weight);
                let rest = 1.0 - wf;
                for c in 0..ch {
                    let cc = lerp(&coarse.colour[c * cn..(c + 1) * cn]);
                    // coarse colour normalised by its weight, then given the missing share
                    let v = if wc > 1e-12 { cc / wc } else { 0.0 };
                    fine.colour[c * fnn + i] += rest * v;
                }
                fine.weight[i] = 1.0;
            }
        }
    }
    img.data = levels.swap_remove(0).colour;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inside_is_kept_and_a_constant_extends_as_itself() {
        let (w, h) = (37, 23);
        let mut img = Image::new(w, h, 3);
        let mut mask = vec![0.0f32; w * h];
        for y in 5..15 {
            for x in 8..20 {
                mask[y * w + x] = 1.0;
            }
        }
        for c in 0..3 {
            for i in 0..w * h {
                img.data[c * w * h + i] = if mask[i] > 0.5 {
                    0.1 + 0.2 * c as f32
                } else {
                    7.0
                };
            }
        }
        fill_outside(&mut img, &mask);
        for c in 0..3 {
            for i in 0..w * h {
                let v = img.data[c * w * h + i];
                assert!(
                    (v - (0.1 + 0.2 * c as f32)).abs() < 1e-5,
                    "c {c} i {i}: {v}"
                );
            }
        }
    }

    #[test]
    fn fill_is_bounded_by_the_inside_values_and_continues_a_ramp() {
        // a horizontal ramp inside the left half; the fill on the right must stay within the
        // ramp's range and be close to its edge value next to it
        let (w, h) = (64, 16);
        let mut img = Image::new(w, h, 1);
        let mut mask = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..32 {
                mask[y * w + x] = 1.0;
                img.data[y * w + x] = x as f32 / 31.0;
            }
            for x in 32..w {
                img.data[y * w + x] = -5.0;
            }
        }
        fill_outside(&mut img, &mask);
        for y in 0..h {
            for x in 32..w {
                let v = img.data[y * w + x];
                assert!((0.0..=1.0).contains(&v), "({x}, {y}) = {v}");
            }
            // next to the edge the fill is close to the edge value, not the background
            assert!(img.data[y * w + 32] > 0.95, "{}", img.data[y * w + 32]);
        }
    }
}
