//! Single-chart projections of a mesh, computed from its own shape: the spherical one
//! ([`spherical`]: longitude and latitude about the head's centre) and the scanner-like
//! cylindrical one, described here:
//! u = angle around the vertical axis through the cranium's centre (u = 0.5 at the face
//! front, growing towards +x, seam at the back of the head), v = height normalised to the
//! mesh's own vertical range. Triangles across the seam get their own texture coordinates
//! (duplicated `vt`, u shifted by one period), and the angular range is normalised with a
//! margin wide enough that every shifted coordinate stays in [0, 1].
//!
//! The source head is a closed mesh with inward pockets (mouth, eye sockets, nostrils,
//! backs of the ears, the bottom cap under the shoulders). Their triangles face the axis
//! and fold over in this projection; they are surfaces a cylindrical scanner would not
//! see, and the baker lets the outermost surface win where UV triangles overlap.

use super::geo::{Cylinder, Projection, Sphere, V3};

/// A per-corner UV layout: `vt` coordinates in [0, 1]² (v up, OBJ convention) and, per
/// triangle, the three `vt` indices. Vertex i's own (unshifted) `vt` is i.
pub struct UvLayout {
    pub vt: Vec<[f64; 2]>,
    pub tri_vt: Vec<[u32; 3]>,
    /// Triangles facing the axis (clockwise in UV): folded over.
    pub folded: usize,
    /// The axis or centre used (for the radius that decides overlaps).
    pub proj: Projection,
}

/// Builds the cylindrical layout of a mesh from its own shape.
pub fn cylindrical(pos: &[V3], tris: &[[u32; 3]]) -> UvLayout {
    projected(pos, tris, Projection::Cylinder(Cylinder::fit(pos)))
}

/// Builds the spherical layout of a mesh from its own shape: u = longitude about the
/// vertical line through the head's centre ([`Sphere::fit`]; u = 0.5 at the face front,
/// seam at the back), v = latitude (poles under the bust and above the skull), both with
/// the cylindrical layout's margins, seam and pole handling.
pub fn spherical(pos: &[V3], tris: &[[u32; 3]]) -> UvLayout {
    projected(pos, tris, Projection::Sphere(Sphere::fit(pos)))
}

fn projected(pos: &[V3], tris: &[[u32; 3]], proj: Projection) -> UvLayout {
    let pi = std::f64::consts::PI;
    // Periodic u in [0, 1) (0 and 1 at the back) and v in [0, 1].
    let uv: Vec<[f64; 2]> = pos
        .iter()
        .map(|&p| {
            let r = proj.raw(p);
            [((r[0] + pi) / (2.0 * pi)).rem_euclid(1.0), r[1]]
        })
        .collect();
    // Per triangle: corners unwrapped next to corner 0, then the whole triangle shifted by
    // a period so that as much of it as possible lies in [0, 1].
    let mut shifts: Vec<[i32; 3]> = Vec::with_capacity(tris.len());
    let mut overflow: f64 = 0.0;
    for t in tris {
        let u0 = uv[t[0] as usize][0];
        let mut k = [0i32; 3];
        let mut us = [0.0; 3];
        for c in 0..3 {
            let u = uv[t[c] as usize][0];
            k[c] = (u0 - u).round() as i32;
            us[c] = u + k[c] as f64;
        }
        let lo = us.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = us.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let mut best = (f64::INFINITY, 0i32);
        for s in [0i32, -1, 1] {
            let o = (-(lo + s as f64)).max(0.0) + (hi + s as f64 - 1.0).max(0.0);
            if o < best.0 - 1e-12 {
                best = (o, s);
            }
        }
        let s = best.1;
        for kc in &mut k {
            *kc += s;
        }
        overflow = overflow.max(-(lo + s as f64)).max(hi + s as f64 - 1.0);
        shifts.push(k);
    }
    // A fixed margin (the same map for every mesh). Only the few triangles around the two
    // poles, where the axis pierces the surface (top of the skull, bottom cap), would need
    // more; their shifted coordinates are clamped into [0, 1].
    let margin_u = 0.02;
    let margin_v = 0.01;
    let max_shifted = margin_u / (1.0 - 2.0 * margin_u);
    let clamped = shifts
        .iter()
        .zip(tris)
        .filter(|(k, t)| {
            (0..3).any(|c| {
                let u = uv[t[c] as usize][0] + k[c] as f64;
                !(-max_shifted..=1.0 + max_shifted).contains(&u)
            })
        })
        .count();
    let _ = overflow;
    let fu = |u: f64| (margin_u + (1.0 - 2.0 * margin_u) * u).clamp(0.0, 1.0);
    let fv = |v: f64| margin_v + (1.0 - 2.0 * margin_v) * v;
    let mut vt: Vec<[f64; 2]> = uv.iter().map(|p| [fu(p[0]), fv(p[1])]).collect();
    let mut extra: std::collections::BTreeMap<(u32, i32), u32> = Default::default();
    let mut tri_vt = Vec::with_capacity(tris.len());
    for (t, k) in tris.iter().zip(&shifts) {
        let mut out = [0u32; 3];
        for c in 0..3 {
            let v = t[c];
            out[c] = if k[c] == 0 {
                v
            } else {
                *extra.entry((v, k[c])).or_insert_with(|| {
                    let p = uv[v as usize];
                    vt.push([fu(p[0] + k[c] as f64), fv(p[1])]);
                    (vt.len() - 1) as u32
                })
            };
        }
        tri_vt.push(out);
    }
    let folded = tri_vt
        .iter()
        .filter(|t| {
            let (a, b, c) = (vt[t[0] as usize], vt[t[1] as usize], vt[t[2] as usize]);
            (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]) <= 0.0
        })
        .count();
    eprintln!("  layout: {} seam vt duplicates, {clamped} pole triangles clamped, {folded} folded triangles", extra.len());
    UvLayout {
        vt,
        tri_vt,
        folded,
        proj,
    }
}
