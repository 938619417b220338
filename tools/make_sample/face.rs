//! Landmarks located on the neutral mesh and the procedural expression fields.

use super::geo::*;

#[derive(Clone, Copy, Debug)]
pub struct Landmarks {
    pub nose_tip: V3,
    pub nasion: V3,
    pub mouth: V3,
    pub mouth_l: V3,
    pub mouth_r: V3,
    pub chin: V3,
    pub brow_l: V3,
    pub brow_r: V3,
}

/// Finds the landmarks from the geometry (mm, y up, face towards +z).
pub fn landmarks(pos: &[V3], tris: &[[u32; 3]]) -> Landmarks {
    let nose_tip = *pos.iter().max_by(|a, b| a[2].total_cmp(&b[2])).unwrap();
    // Mid-sagittal profile: front-most point per 2 mm height bin near x = nose x.
    let profile = |ylo: f64, yhi: f64| -> Vec<V3> {
        let nb = ((yhi - ylo) / 2.0).ceil() as usize;
        let mut best: Vec<Option<V3>> = vec![None; nb];
        for &p in pos {
            if (p[0] - nose_tip[0]).abs() < 4.0
                && p[1] >= ylo
                && p[1] < yhi
                && p[2] > nose_tip[2] - 60.0
            {
                let b = (((p[1] - ylo) / 2.0) as usize).min(nb - 1);
                if best[b].is_none_or(|q| p[2] > q[2]) {
                    best[b] = Some(p);
                }
            }
        }
        best.into_iter().flatten().collect()
    };
    let arg = |v: Vec<V3>, max: bool| -> V3 {
        *v.iter()
            .max_by(|a, b| {
                if max {
                    a[2].total_cmp(&b[2])
                } else {
                    b[2].total_cmp(&a[2])
                }
            })
            .unwrap()
    };
    let y = nose_tip[1];
    let mouth = arg(profile(y - 35.0, y - 12.0), false);
    let chin = arg(profile(y - 80.0, y - 45.0), true);
    let nasion = arg(profile(y + 15.0, y + 50.0), false);
    // Mouth corners: lateral ends of the lip crease, where the lip surface turns inwards
    // (triangles facing the vertical axis) near the mouth line, close to the front.
    let cyl = Cylinder::fit(pos);
    let (mut ml, mut mr) = (mouth, mouth);
    for t in tris {
        let (a, b, c) = (pos[t[0] as usize], pos[t[1] as usize], pos[t[2] as usize]);
        let m = scale(add(add(a, b), c), 1.0 / 3.0);
        let n = cross(sub(b, a), sub(c, a));
        let radial = [m[0] - cyl.cx, 0.0, m[2] - cyl.cz];
        if dot(n, radial) < 0.0
            && (m[1] - mouth[1]).abs() < 8.0
            && m[2] > mouth[2] - 10.0
            && (m[0] - mouth[0]).abs() < 40.0
        {
            if m[0] < ml[0] {
                ml = m;
            }
            if m[0] > mr[0] {
                mr = m;
            }
        }
    }
    // Brows: 30 mm either side of the nasion and 10 mm above it, on the front surface.
    let snap = |x: f64, yy: f64| -> V3 {
        *pos.iter()
            .filter(|p| p[2] > nasion[2] - 30.0)
            .min_by(|a, b| {
                let da = (a[0] - x).powi(2) + (a[1] - yy).powi(2);
                let db = (b[0] - x).powi(2) + (b[1] - yy).powi(2);
                da.total_cmp(&db)
            })
            .unwrap()
    };
    let brow_l = snap(nasion[0] - 30.0, nasion[1] + 10.0);
    let brow_r = snap(nasion[0] + 30.0, nasion[1] + 10.0);
    Landmarks {
        nose_tip,
        nasion,
        mouth,
        mouth_l: ml,
        mouth_r: mr,
        chin,
        brow_l,
        brow_r,
    }
}

fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn gauss(p: V3, c: V3, s: f64) -> f64 {
    let d = sub(p, c);
    (-dot(d, d) / (2.0 * s * s)).exp()
}

/// Expression weights: jaw open, smile, brow raise, pucker.
#[derive(Clone, Copy, Debug)]
pub struct Expr {
    pub jaw: f64,
    pub smile: f64,
    pub brow: f64,
    pub pucker: f64,
}

/// Skin displacement (mm) of neutral point `p` for expression `e`.
pub fn displacement(l: &Landmarks, e: Expr, p: V3) -> V3 {
    let mut d = [0.0; 3];
    if e.jaw != 0.0 {
        // Rotation of the lower face about a left-right hinge axis behind the mouth.
        let hinge = [l.mouth[0], l.mouth[1] + 10.0, l.chin[2] - 95.0];
        let w = smoothstep(l.mouth[1] + 2.0, l.mouth[1] - 8.0, p[1])
            * smoothstep(hinge[2] - 10.0, hinge[2] + 30.0, p[2])
            * smoothstep(l.chin[1] - 45.0, l.chin[1] - 15.0, p[1])
            * smoothstep(75.0, 55.0, (p[0] - l.mouth[0]).abs());
        let r = norm(sub(l.chin, hinge));
        let phi = e.jaw * 11.5 / r; // chin moves ~11.5 mm at full weight
        let (s, c) = phi.sin_cos();
        let q = sub(p, hinge);
        let rq = [q[0], q[1] * c - q[2] * s, q[1] * s + q[2] * c];
        d = add(d, scale(sub(rq, q), w));
    }
    if e.smile != 0.0 {
        for (corner, side) in [(l.mouth_l, -1.0), (l.mouth_r, 1.0)] {
            let g = gauss(p, corner, 14.0);
            d = add(d, scale([4.5 * side, 7.5, -3.5], g * e.smile));
            let cheek = add(corner, [12.0 * side, 22.0, -8.0]);
            let g = gauss(p, cheek, 18.0);
            d = add(d, scale([1.5 * side, 4.0, 2.5], g * e.smile));
        }
    }
    if e.brow != 0.0 {
        for b in [l.brow_l, l.brow_r] {
            d = add(d, scale([0.0, 9.0, 1.5], gauss(p, b, 18.0) * e.brow));
        }
        let fore = add(l.nasion, [0.0, 15.0, 0.0]);
        d = add(d, scale([0.0, 4.0, 0.0], gauss(p, fore, 20.0) * e.brow));
    }
    if e.pucker != 0.0 {
        let q = sub(p, l.mouth);
        let g = (-(q[0] * q[0] / (2.0 * 16.0 * 16.0)
            + q[1] * q[1] / (2.0 * 11.0 * 11.0)
            + q[2] * q[2] / (2.0 * 15.0 * 15.0)))
            .exp();
        d = add(d, scale([0.0, 0.0, 9.0], g * e.pucker));
        for (corner, side) in [(l.mouth_l, -1.0), (l.mouth_r, 1.0)] {
            d = add(
                d,
                scale([-7.0 * side, 0.0, 3.0], gauss(p, corner, 10.0) * e.pucker),
            );
        }
    }
    d
}

/// A named landmark on the neutral mesh: a surface point given by a triangle and its
/// barycentric coordinates there (exact), its position and how it was found.
#[derive(Clone, Debug)]
pub struct Named {
    pub name: String,
    pub face: u32,
    pub bary: [f64; 3],
    pub p: V3,
    pub how: String,
}

/// A landmark to place: name, target x and y, search direction, how it was found.
type Target = (String, f64, f64, Option<[f64; 2]>, String);

/// The front surface seen along −z at (x, y): the hit with the largest z of the line
/// {(x, y, z)} with the mesh (triangle, barycentric coordinates, point).
fn front(pos: &[V3], tris: &[[u32; 3]], x: f64, y: f64) -> Option<(u32, [f64; 3], V3)> {
    let mut best: Option<(u32, [f64; 3], V3)> = None;
    for (f, t) in tris.iter().enumerate() {
        let (a, b, c) = (pos[t[0] as usize], pos[t[1] as usize], pos[t[2] as usize]);
        let d = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        if d.abs() < 1e-12 {
            continue;
        }
        let l1 = ((x - a[0]) * (c[1] - a[1]) - (y - a[1]) * (c[0] - a[0])) / d;
        let l2 = ((b[0] - a[0]) * (y - a[1]) - (b[1] - a[1]) * (x - a[0])) / d;
        let l0 = 1.0 - l1 - l2;
        if l0 < 0.0 || l1 < 0.0 || l2 < 0.0 {
            continue;
        }
        let z = l0 * a[2] + l1 * b[2] + l2 * c[2];
        if best.is_none_or(|q| z > q.2[2]) {
            best = Some((f as u32, [l0, l1, l2], [x, y, z]));
        }
    }
    best
}

/// The ~iBUG-68 subset of facial landmarks a landmark detector reports, located
/// geometrically on the neutral mesh (mm, y up, face towards +z, +x the subject's left)
/// from the eight feature points of [`landmarks`]. Every landmark is a point of the front
/// surface (the hit of a ray along −z) on a triangle that `good` accepts (all corners
/// visible from the scanner's axis, counter-clockwise in UV: inside the UV charts); where
/// the ray at the target hits a rejected triangle, the nearest accepted hit is taken
/// (searched outwards in 0.25 mm steps, along `dir` when given).
pub fn named(pos: &[V3], tris: &[[u32; 3]], lm: &Landmarks, good: &[bool]) -> Vec<Named> {
    let xm = lm.nose_tip[0];
    let place = |x: f64, y: f64, dir: Option<[f64; 2]>| -> Option<(u32, [f64; 3], V3)> {
        for step in 0..=32 {
            let r = 0.25 * step as f64;
            let offs: Vec<[f64; 2]> = match dir {
                Some(d) => vec![[d[0] * r, d[1] * r]],
                None if step == 0 => vec![[0.0, 0.0]],
                None => (0..16)
                    .map(|k| {
                        let a = std::f64::consts::TAU * k as f64 / 16.0;
                        [r * a.cos(), r * a.sin()]
                    })
                    .collect(),
            };
            for o in offs {
                if let Some(h) = front(pos, tris, x + o[0], y + o[1]) {
                    if good[h.0 as usize] {
                        return Some(h);
                    }
                }
            }
        }
        None
    };
    // Front-surface height profile z(y) along the column x, sampled every 0.25 mm.
    let column = |x: f64, y0: f64, y1: f64| -> Vec<(f64, f64)> {
        let n = ((y1 - y0) / 0.25).round() as usize;
        (0..=n)
            .filter_map(|k| {
                let y = y0 + 0.25 * k as f64;
                front(pos, tris, x, y).map(|h| (y, h.2[2]))
            })
            .collect()
    };
    let ext = |v: &[(f64, f64)], max: bool| -> f64 {
        v.iter()
            .max_by(|a, b| {
                if max {
                    a.1.total_cmp(&b.1)
                } else {
                    b.1.total_cmp(&a.1)
                }
            })
            .map(|q| q.0)
            .unwrap_or(f64::NAN)
    };
    let (my, ny) = (lm.mouth[1], lm.nose_tip[1]);
    let hw = 0.5 * (lm.mouth_r[0] - lm.mouth_l[0]);
    // Upper and lower lip: the front-most point of the column above / below the lip crease.
    let lip_up = |x: f64| ext(&column(x, my + 1.0, my + 12.0), true);
    let lip_lo = |x: f64| ext(&column(x, my - 14.0, my - 1.0), true);
    let ul = lip_up(xm);
    // Subnasale: the deepest point of the mid-line between the upper lip and the nose tip.
    let sn = ext(&column(xm, ul, ny - 4.0), false);
    // Alae: along the row 4 mm above the subnasale, the steepest fall of the front
    // surface (dz/dx) moving outwards 6–28 mm from the mid-line.
    let ala = |side: f64| -> f64 {
        let ya = sn + 4.0;
        let mut best = (f64::INFINITY, xm + side * 15.0);
        let mut prev: Option<f64> = None;
        for k in 0..=88 {
            let x = xm + side * (6.0 + 0.25 * k as f64);
            let z = front(pos, tris, x, ya).map(|h| h.2[2]);
            if let (Some(p), Some(z)) = (prev, z) {
                let dz = z - p;
                if dz < best.0 {
                    best = (dz, x - side * 0.125);
                }
            }
            prev = z;
        }
        best.1
    };
    // Eye corners: the medial and lateral ends of the eye openings, where the surface
    // turns inwards (triangles facing the vertical axis) in a window beside and below the
    // nasion, close to the front.
    let cyl = Cylinder::fit(pos);
    let mut eye = [[f64::NAN; 4]; 2]; // per side: inner x, inner y, outer x, outer y
    for (si, side) in [-1.0, 1.0].into_iter().enumerate() {
        let (mut inner, mut outer) = (f64::INFINITY, f64::NEG_INFINITY);
        for t in tris {
            let (a, b, c) = (pos[t[0] as usize], pos[t[1] as usize], pos[t[2] as usize]);
            let m = scale(add(add(a, b), c), 1.0 / 3.0);
            let n = cross(sub(b, a), sub(c, a));
            let radial = [m[0] - cyl.cx, 0.0, m[2] - cyl.cz];
            let dx = side * (m[0] - lm.nasion[0]);
            if dot(n, radial) < 0.0
                && (8.0..55.0).contains(&dx)
                && m[1] > lm.nasion[1] - 22.0
                && m[1] < lm.nasion[1] + 2.0
                && m[2] > lm.nasion[2] - 35.0
            {
                if dx < inner {
                    inner = dx;
                    eye[si][0] = m[0];
                    eye[si][1] = m[1];
                }
                if dx > outer {
                    outer = dx;
                    eye[si][2] = m[0];
                    eye[si][3] = m[1];
                }
            }
        }
        if !inner.is_finite() {
            // no opening found: anthropometric defaults (intercanthal 32 mm, eye 30 mm)
            eye[si] = [
                lm.nasion[0] + side * 16.0,
                lm.nasion[1] - 8.0,
                lm.nasion[0] + side * 46.0,
                lm.nasion[1] - 6.0,
            ];
        }
    }
    let (l, r) = (1usize, 0usize); // +x is the subject's left
    let mut v: Vec<Target> = Vec::new();
    let mut add_lm = |name: &str, x: f64, y: f64, dir: Option<[f64; 2]>, how: &str| {
        v.push((name.to_string(), x, y, dir, how.to_string()));
    };
    for (s, side, tag) in [(r, -1.0, "right"), (l, 1.0, "left")] {
        let e = eye[s];
        let (cx, cy) = (0.5 * (e[0] + e[2]), 0.5 * (e[1] + e[3]));
        add_lm(
            &format!("brow_{tag}_inner"),
            e[0],
            cy + 14.0,
            None,
            "above the inner eye corner, 14 mm above the eye centre",
        );
        add_lm(
            &format!("brow_{tag}_mid"),
            cx,
            cy + 17.0,
            None,
            "17 mm above the eye centre",
        );
        add_lm(
            &format!("brow_{tag}_outer"),
            e[2] + side * 3.0,
            cy + 12.0,
            None,
            "3 mm lateral of the outer eye corner, 12 mm above the eye centre",
        );
        add_lm(
            &format!("eye_{tag}_inner"),
            e[0] + side * 0.5,
            e[1],
            None,
            "medial end of the eye opening (surface turning inwards)",
        );
        add_lm(
            &format!("eye_{tag}_outer"),
            e[2] - side * 0.5,
            e[3],
            None,
            "lateral end of the eye opening",
        );
    }
    add_lm(
        "nasion",
        lm.nasion[0],
        lm.nasion[1],
        None,
        "deepest point of the mid-line profile 15–50 mm above the nose tip",
    );
    let by = lm.nasion[1] - (lm.nasion[1] - ny) / 3.0;
    add_lm(
        "nose_bridge_upper",
        xm,
        by,
        None,
        "mid-line, a third of the way from the nasion to the nose tip",
    );
    let by = lm.nasion[1] - 2.0 * (lm.nasion[1] - ny) / 3.0;
    add_lm(
        "nose_bridge_lower",
        xm,
        by,
        None,
        "mid-line, two thirds of the way from the nasion to the nose tip",
    );
    add_lm(
        "nose_tip",
        lm.nose_tip[0],
        lm.nose_tip[1],
        None,
        "front-most point (max z)",
    );
    add_lm(
        "subnasale",
        xm,
        sn,
        None,
        "deepest mid-line point between the upper lip and the nose tip",
    );
    for (side, tag) in [(-1.0, "right"), (1.0, "left")] {
        add_lm(&format!("nose_ala_{tag}"), ala(side), sn + 4.0, None, "steepest fall of the front surface 6–28 mm beside the mid-line, 4 mm above the subnasale");
    }
    add_lm(
        "mouth_right",
        lm.mouth_l[0] + 0.5,
        lm.mouth_l[1],
        None,
        "lateral end of the lip crease (surface turning inwards) at mouth height",
    );
    add_lm(
        "mouth_left",
        lm.mouth_r[0] - 0.5,
        lm.mouth_r[1],
        None,
        "as mouth_right, other side",
    );
    add_lm(
        "upper_lip_top",
        xm,
        ul,
        None,
        "front-most mid-line point 1–12 mm above the lip crease (labrale superius)",
    );
    add_lm(
        "lower_lip_bottom",
        xm,
        lip_lo(xm),
        None,
        "front-most mid-line point 1–14 mm below the lip crease (labrale inferius)",
    );
    for (side, tag) in [(-1.0, "right"), (1.0, "left")] {
        let x = xm + side * 0.5 * hw;
        add_lm(
            &format!("upper_lip_{tag}"),
            x,
            lip_up(x),
            None,
            "front-most point above the crease, halfway to the corner",
        );
        add_lm(
            &format!("lower_lip_{tag}"),
            x,
            lip_lo(x),
            None,
            "front-most point below the crease, halfway to the corner",
        );
    }
    add_lm(
        "upper_lip_inner",
        xm,
        my + 0.75,
        Some([0.0, 1.0]),
        "mid-line, on the upper lip at the crease (searched upwards)",
    );
    add_lm(
        "lower_lip_inner",
        xm,
        my - 0.75,
        Some([0.0, -1.0]),
        "mid-line, on the lower lip at the crease (searched downwards)",
    );
    add_lm(
        "chin",
        lm.chin[0],
        lm.chin[1],
        None,
        "front-most point of the mid-line profile 45–80 mm below the nose tip (pogonion)",
    );
    for (side, tag) in [(-1.0, "right"), (1.0, "left")] {
        add_lm(
            &format!("jaw_{tag}_1"),
            xm + side * 1.8 * hw,
            lm.chin[1] + 3.0,
            None,
            "jaw line: 1.8 half mouth widths beside the mid-line, 3 mm above the chin",
        );
        add_lm(
            &format!("jaw_{tag}_2"),
            xm + side * 3.0 * hw,
            my,
            None,
            "jaw line: 3 half mouth widths beside the mid-line, at mouth height",
        );
        add_lm(&format!("jaw_{tag}_3"), xm + side * 3.6 * hw, 0.5 * (my + ny), None, "jaw line: 3.6 half mouth widths beside the mid-line, halfway between mouth and nose tip");
    }
    v.into_iter()
        .filter_map(|(name, x, y, dir, how)| {
            let h = place(x, y, dir);
            if h.is_none() {
                eprintln!("  landmark {name}: no accepted surface near ({x:.1}, {y:.1}); left out");
            }
            h.map(|(face, bary, p)| Named {
                name,
                face,
                bary,
                p,
                how,
            })
        })
        .collect()
}
