//! The scanner-like cylindrical UV layout of a mesh, computed from its own shape.
//!
//! Target: u = angle around the vertical axis through the cranium's centre (0.5 = face
//! front, seam at the back of the head), v = height normalised to the mesh's own vertical
//! range. The source head is a closed mesh with inward pockets (mouth, eyes, nostrils,
//! backs of the ears, the bottom cap), whose triangles face the axis and fold over in a
//! pure cylindrical projection. So the layout is made fold-free by construction: the mesh
//! is cut along a seam path at the back (bottom pole → top pole), its boundary pinned to a
//! convex polygon (left copy of the seam at u = 0, right copy at u = 1, at the seam
//! vertices' own heights), and the interior solved as a convex-combination (Tutte–Floater)
//! embedding whose weights are mean-value weights measured in the cylindrical target. Where
//! the cylindrical map is locally valid those weights reproduce it; in folded regions they
//! stay positive, so the result is an embedding (Floater 2003).

use super::geo::{Cylinder, V3};
use std::collections::{BinaryHeap, VecDeque};

/// A per-corner UV layout: `vt` coordinates in [0, 1]² (v up, OBJ convention) and, per
/// triangle, the three `vt` indices.
pub struct UvLayout {
    pub vt: Vec<[f64; 2]>,
    pub tri_vt: Vec<[u32; 3]>,
    /// Triangles folded over in the pure cylindrical projection.
    pub flipped_before: usize,
    /// Triangles not counter-clockwise in the final layout.
    pub flipped_after: usize,
}

#[inline]
fn wrap_near(u: f64, near: f64) -> f64 {
    u + (near - u).round()
}

fn area2(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

fn neighbours(n: usize, tris: &[[u32; 3]]) -> Vec<Vec<u32>> {
    let mut adj = vec![Vec::new(); n];
    for t in tris {
        for k in 0..3 {
            for d in [1, 2] {
                let (a, b) = (t[k] as usize, t[(k + d) % 3]);
                if !adj[a].contains(&b) {
                    adj[a].push(b);
                }
            }
        }
    }
    for a in &mut adj {
        a.sort_unstable();
    }
    adj
}

#[derive(PartialEq)]
struct Item(f64, u32);
impl Eq for Item {}
impl PartialOrd for Item {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Item {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        // Min-heap on cost, ties by index (deterministic).
        o.0.total_cmp(&self.0).then(o.1.cmp(&self.1))
    }
}

fn find(p: &mut [usize], mut a: usize) -> usize {
    while p[a] != a {
        p[a] = p[p[a]];
        a = p[a];
    }
    a
}

/// Builds the layout of a closed mesh from its own shape.
pub fn cylindrical(pos: &[V3], tris: &[[u32; 3]]) -> UvLayout {
    let n = pos.len();
    let cyl = Cylinder::fit(pos);
    let pi = std::f64::consts::PI;
    let raw: Vec<[f64; 2]> = pos.iter().map(|&p| cyl.raw(p)).collect();
    // Target in a roughly isotropic metric (mm-like): (angle · mean radius, height).
    let rbar = pos.iter().map(|&p| cyl.radius(p)).sum::<f64>() / n as f64;
    let hspan = cyl.ymax - cyl.ymin;
    let tgt_u: Vec<f64> = raw.iter().map(|r| (r[0] + pi) / (2.0 * pi)).collect();
    let flipped_before = tris
        .iter()
        .filter(|t| {
            let p = |k: usize| {
                let i = t[k] as usize;
                [wrap_near(tgt_u[i], tgt_u[t[0] as usize]), raw[i][1]]
            };
            area2(p(0), p(1), p(2)) <= 0.0
        })
        .count();

    // Seam path: cheapest edge path from the bottom pole to the top pole, kept at the back.
    let adj = neighbours(n, tris);
    let pole = |top: bool| -> usize {
        let lim = 0.02 * hspan;
        (0..n)
            .filter(|&i| if top { pos[i][1] > cyl.ymax - lim } else { pos[i][1] < cyl.ymin + lim })
            .min_by(|&a, &b| cyl.radius(pos[a]).total_cmp(&cyl.radius(pos[b])).then(a.cmp(&b)))
            .unwrap()
    };
    let (bot, top) = (pole(false), pole(true));
    let mut dist = vec![f64::INFINITY; n];
    let mut prev = vec![u32::MAX; n];
    let mut heap = BinaryHeap::new();
    dist[bot] = 0.0;
    heap.push(Item(0.0, bot as u32));
    while let Some(Item(d, v)) = heap.pop() {
        let v = v as usize;
        if d > dist[v] || v == top {
            continue;
        }
        for &w in &adj[v] {
            let w = w as usize;
            let e = super::geo::sub(pos[w], pos[v]);
            let len = super::geo::norm(e);
            let mid = super::geo::scale(super::geo::add(pos[w], pos[v]), 0.5);
            let off_back = 1.0 - cyl.raw(mid)[0].abs() / pi; // 0 at the back, 1 at the front
            let c = d + len * (1.0 + 200.0 * off_back * off_back);
            if c < dist[w] {
                dist[w] = c;
                prev[w] = v as u32;
                heap.push(Item(c, w as u32));
            }
        }
    }
    let mut path = vec![top];
    while *path.last().unwrap() != bot {
        path.push(prev[*path.last().unwrap()] as usize);
    }
    path.reverse(); // bottom → top

    // Cut: interior path vertices get a right-hand copy (u = 1 side). The triangle holding
    // the directed edge (v → next) has, seen from outside at the back, its interior on the
    // left of an upward edge, i.e. towards +x, where the angle approaches +π (u → 1).
    let mut cut_tris: Vec<[u32; 3]> = tris.to_vec();
    let mut orig: Vec<u32> = (0..n as u32).collect();
    let mut on_path = vec![usize::MAX; n];
    for (k, &v) in path.iter().enumerate() {
        on_path[v] = k;
    }
    let mut incident = vec![Vec::new(); n];
    for (f, t) in tris.iter().enumerate() {
        for &v in t {
            incident[v as usize].push(f);
        }
    }
    let mut right_copy = vec![u32::MAX; path.len()];
    for k in 1..path.len() - 1 {
        let (a, v, c) = (path[k - 1] as u32, path[k], path[k + 1] as u32);
        let fan = &incident[v];
        let mut par: Vec<usize> = (0..fan.len()).collect();
        for i in 0..fan.len() {
            for j in i + 1..fan.len() {
                let (ti, tj) = (tris[fan[i]], tris[fan[j]]);
                let shared = ti.iter().any(|&w| w != v as u32 && w != a && w != c && tj.contains(&w));
                if shared {
                    let (ri, rj) = (find(&mut par, i), find(&mut par, j));
                    par[ri.max(rj)] = ri.min(rj);
                }
            }
        }
        let start = fan
            .iter()
            .position(|&f| {
                let t = tris[f];
                (0..3).any(|q| t[q] == v as u32 && t[(q + 1) % 3] == c)
            })
            .expect("seam edge has a triangle");
        let right_root = find(&mut par, start);
        let copy = orig.len() as u32;
        orig.push(v as u32);
        right_copy[k] = copy;
        for i in 0..fan.len() {
            if find(&mut par, i) == right_root {
                for w in cut_tris[fan[i]].iter_mut() {
                    if *w == v as u32 {
                        *w = copy;
                    }
                }
            }
        }
    }
    let m = orig.len();

    // Boundary: bottom pole (0.5, 0), left seam (0, v), top pole (0.5, 1), right seam (1, v),
    // heights made strictly increasing along the path so the polygon is convex.
    let mut uv = vec![[0.0f64; 2]; m];
    let mut fixed = vec![false; m];
    let eps = 1e-5;
    let mut vlast = 0.0;
    for k in 1..path.len() - 1 {
        let h = raw[path[k]][1].max(vlast + eps).min(1.0 - eps * (path.len() - k) as f64);
        vlast = h;
        uv[path[k]] = [0.0, h];
        uv[right_copy[k] as usize] = [1.0, h];
        fixed[path[k]] = true;
        fixed[right_copy[k] as usize] = true;
    }
    uv[bot] = [0.5, 0.0];
    uv[top] = [0.5, 1.0];
    fixed[bot] = true;
    fixed[top] = true;

    // Initial guess: the target, unwrapped by a breadth-first walk over the cut mesh from
    // the front-most vertex.
    let cadj = neighbours(m, &cut_tris);
    let front = (0..n).min_by(|&a, &b| raw[a][0].abs().total_cmp(&raw[b][0].abs()).then(a.cmp(&b))).unwrap();
    let mut seen = vec![false; m];
    let mut q = VecDeque::new();
    seen[front] = true;
    if !fixed[front] {
        uv[front] = [tgt_u[front], raw[front][1]];
    }
    q.push_back(front);
    while let Some(i) = q.pop_front() {
        for &j in &cadj[i] {
            let j = j as usize;
            if !seen[j] {
                seen[j] = true;
                if !fixed[j] {
                    let o = orig[j] as usize;
                    uv[j] = [wrap_near(tgt_u[o], uv[i][0]), raw[o][1]];
                }
                q.push_back(j);
            }
        }
    }

    // Mean-value weights in the target metric (per incident triangle: tan(α/2)/r to each of
    // its two other corners), always positive.
    let metric = |o: usize, near: f64| -> [f64; 2] {
        [wrap_near(tgt_u[o], near) * 2.0 * pi * rbar, raw[o][1] * hspan]
    };
    let mut w: Vec<Vec<(u32, f64)>> = vec![Vec::new(); m];
    for t in &cut_tris {
        for k in 0..3 {
            let i = t[k] as usize;
            if fixed[i] {
                continue;
            }
            let oi = orig[i] as usize;
            let pi_ = metric(oi, tgt_u[oi]);
            let pj = metric(orig[t[(k + 1) % 3] as usize] as usize, tgt_u[oi]);
            let pk = metric(orig[t[(k + 2) % 3] as usize] as usize, tgt_u[oi]);
            let (a, b) = ([pj[0] - pi_[0], pj[1] - pi_[1]], [pk[0] - pi_[0], pk[1] - pi_[1]]);
            let (ra, rb) = (a[0].hypot(a[1]).max(1e-6), b[0].hypot(b[1]).max(1e-6));
            let cosang = ((a[0] * b[0] + a[1] * b[1]) / (ra * rb)).clamp(-1.0, 1.0);
            let alpha = cosang.acos().clamp(1e-4, pi - 1e-2);
            let tn = (alpha / 2.0).tan();
            for (j, r) in [(t[(k + 1) % 3], ra), (t[(k + 2) % 3], rb)] {
                let wij = tn / r;
                match w[i].iter_mut().find(|e| e.0 == j) {
                    Some(e) => e.1 += wij,
                    None => w[i].push((j, wij)),
                }
            }
        }
    }
    // Solve x_i − Σ_j (w_ij / Σw) x_j = 0 for the free vertices (fixed ones on the right),
    // by BiCGSTAB from the target as initial guess, then a few Gauss–Seidel sweeps.
    let free: Vec<usize> = (0..m).filter(|&i| !fixed[i]).collect();
    let mut slot = vec![usize::MAX; m];
    for (k, &i) in free.iter().enumerate() {
        slot[i] = k;
    }
    let nf = free.len();
    let mut rows: Vec<Vec<(usize, f64)>> = Vec::with_capacity(nf);
    let mut rhs = vec![[0.0f64; 2]; nf];
    for (k, &i) in free.iter().enumerate() {
        let sw: f64 = w[i].iter().map(|e| e.1).sum();
        let mut row = Vec::new();
        for &(j, wij) in &w[i] {
            let j = j as usize;
            if fixed[j] {
                rhs[k][0] += wij / sw * uv[j][0];
                rhs[k][1] += wij / sw * uv[j][1];
            } else {
                row.push((slot[j], wij / sw));
            }
        }
        rows.push(row);
    }
    let apply = |x: &[f64], y: &mut [f64]| {
        for (k, row) in rows.iter().enumerate() {
            y[k] = x[k] - row.iter().map(|&(j, a)| a * x[j]).sum::<f64>();
        }
    };
    let mut iters = [0usize; 2];
    for c in 0..2 {
        let b: Vec<f64> = rhs.iter().map(|r| r[c]).collect();
        let mut x: Vec<f64> = free.iter().map(|&i| uv[i][c]).collect();
        iters[c] = bicgstab(&apply, &b, &mut x, 1e-13, 5000);
        for (k, &i) in free.iter().enumerate() {
            uv[i][c] = x[k];
        }
    }
    for _ in 0..20 {
        for (k, &i) in free.iter().enumerate() {
            let mut s = rhs[k];
            for &(j, a) in &rows[k] {
                s[0] += a * uv[free[j]][0];
                s[1] += a * uv[free[j]][1];
            }
            uv[i] = s;
        }
    }
    assert!(uv.iter().all(|p| p[0].is_finite() && p[1].is_finite()), "UV solve diverged");
    eprintln!("  layout: {m} vertices ({} on the seam path), BiCGSTAB iterations {iters:?}", path.len());
    let flipped_after = cut_tris
        .iter()
        .filter(|t| area2(uv[t[0] as usize], uv[t[1] as usize], uv[t[2] as usize]) <= 0.0)
        .count();
    let margin = 0.01;
    let vt = uv
        .iter()
        .map(|p| [margin + (1.0 - 2.0 * margin) * p[0], margin + (1.0 - 2.0 * margin) * p[1]])
        .collect();
    UvLayout {
        vt,
        tri_vt: cut_tris,
        flipped_before,
        flipped_after,
    }
}

/// BiCGSTAB for a general square system; returns the iterations used.
fn bicgstab<F: Fn(&[f64], &mut [f64])>(a: &F, b: &[f64], x: &mut [f64], tol: f64, max_it: usize) -> usize {
    let n = b.len();
    let dotp = |p: &[f64], q: &[f64]| p.iter().zip(q).map(|(u, v)| u * v).sum::<f64>();
    let mut r = vec![0.0; n];
    a(x, &mut r);
    for i in 0..n {
        r[i] = b[i] - r[i];
    }
    let r0 = r.clone();
    let bn = dotp(b, b).sqrt().max(1e-30);
    let (mut rho, mut alpha, mut omega) = (1.0, 1.0, 1.0);
    let mut v = vec![0.0; n];
    let mut p = vec![0.0; n];
    let mut s = vec![0.0; n];
    let mut t = vec![0.0; n];
    for it in 0..max_it {
        if dotp(&r, &r).sqrt() / bn < tol {
            return it;
        }
        let rho1 = dotp(&r0, &r);
        if rho1.abs() < 1e-300 {
            return it;
        }
        let beta = (rho1 / rho) * (alpha / omega);
        rho = rho1;
        for i in 0..n {
            p[i] = r[i] + beta * (p[i] - omega * v[i]);
        }
        a(&p, &mut v);
        alpha = rho / dotp(&r0, &v);
        for i in 0..n {
            s[i] = r[i] - alpha * v[i];
        }
        a(&s, &mut t);
        let tt = dotp(&t, &t);
        omega = if tt > 0.0 { dotp(&t, &s) / tt } else { 0.0 };
        for i in 0..n {
            x[i] += alpha * p[i] + omega * s[i];
            r[i] = s[i] - omega * t[i];
        }
    }
    max_it
}
