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
