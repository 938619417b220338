//! Packed chart atlases, as photogrammetry and structured-light software writes them
//! (RealityCapture, Metashape, Artec): the surface cut into tens to hundreds of charts, each
//! flattened on its own, then rotated by any angle, some mirrored, and packed into the
//! texture square (or several UDIM tiles) with gutters between them.
//!
//! 1. **Segmentation** (variational shape approximation, Cohen-Steiner et al. 2004, with a
//!    normal cone): `charts` seed triangles drawn at random (area-weighted), then a few Lloyd
//!    rounds of flooding: every chart has a proxy (unit normal N, centre X); a priority queue
//!    grows all charts at once across manifold edges, a triangle going to the chart that
//!    reaches it with the least cost |n − N|² + λ |x − X|² / L² (L the seed spacing), and
//!    never to a chart whose N is more than `cone_deg` from its normal n. Triangles no chart
//!    may take start charts of their own. The proxies are then refitted (area-weighted mean
//!    normal and centroid) and every chart re-seeded at its cheapest triangle. The last
//!    flooding's proxies are kept: every triangle of a chart is within the cone of its N.
//! 2. **Merging**: triangles at creases (ears, nostrils, lips, the pockets) start many
//!    small charts; the smallest charts are merged into the neighbour nearest in normal
//!    while the union keeps every normal within the cone of one direction (found by
//!    Bădoiu–Clarkson's core-set iteration) and its projection does not overlap itself,
//!    down to `charts` where that allows.
//! 3. **Parameterisation**: each chart is projected onto the plane normal to its direction.
//!    Every triangle's normal is within `cone_deg` < 90° of it, so no projected triangle
//!    flips; a chart whose projection still overlaps itself (two triangles' interiors meet)
//!    is split in two by a two-seed flooding along its principal axis, until none does.
//! 4. **Packing**: every chart is mirrored (u → −u) with probability `mirror_share` and
//!    rotated by a uniform random angle; the packer may add a multiple of 90° to that. All
//!    charts share one scale (texels per mm). A chart's footprint is every texel whose
//!    centre lies within `gutter / 2 + √½` texels of it, so that two disjoint footprints
//!    keep the charts more than `gutter` texels apart. Charts are placed largest (in area)
//!    first (their order on the surface plays no part), each dropped onto a per-column
//!    skyline of the tiles at the column offset, quarter turn and tile where its top ends
//!    lowest (fewest wasted texels under it on ties; measured on the standard sample, 57 %
//!    packing efficiency against 56 % with the longest side first and 51 % with the least
//!    waste first); the scale is the largest for which every chart fits (bisection).

use super::geo::*;
use rayon::prelude::*;
use std::cmp::Reverse;
use std::collections::BinaryHeap;

const NONE: u32 = u32::MAX;

/// How to make an atlas.
#[derive(Clone, Copy, Debug)]
pub struct Params {
    /// Texels per tile side.
    pub size: usize,
    /// Number of tiles: 1 = the unit square, N > 1 = UDIM tiles 1001 … 1000 + N along u.
    pub tiles: usize,
    /// Seed charts of the segmentation.
    pub seeds: usize,
    /// Charts wanted: after the segmentation (which adds charts where a crease leaves
    /// triangles outside every cone), the smallest are merged into neighbours down to this
    /// count where the cone allows; overlap splits may add a few.
    pub charts: usize,
    /// Largest angle between a triangle's normal and its chart's projection direction.
    pub cone_deg: f64,
    /// Least distance between two charts, texels.
    pub gutter: f64,
    /// Probability that a chart is mirrored.
    pub mirror_share: f64,
    pub seed: u64,
}

/// A packed atlas of a mesh.
pub struct Atlas {
    /// Texture coordinates (v up; u in [0, tiles)), per chart its own copy of each of its
    /// vertices.
    pub vt: Vec<[f64; 2]>,
    pub tri_vt: Vec<[u32; 3]>,
    /// Per triangle, its chart.
    pub chart: Vec<u32>,
    pub charts: usize,
    /// Charts mirrored (their UV triangles are clockwise).
    pub mirrored: usize,
    /// Per chart its rotation in the texture (degrees, [0, 360), after any mirroring).
    pub rot_deg: Vec<f64>,
    /// Per chart its tile (0 = UDIM 1001).
    pub tile: Vec<u32>,
    /// Charts added by splitting self-overlapping projections.
    pub overlap_splits: usize,
    /// Charts started by triangles outside every chart's normal cone.
    pub cone_charts: usize,
    /// Charts after the segmentation, before merging.
    pub segmented: usize,
    /// UV area of the charts over the area of the tiles.
    pub efficiency: f64,
    pub texels_per_mm: f64,
    /// Largest area stretch of a triangle's projection (1 / cos of its angle to N).
    pub max_stretch: f64,
    /// UV triangles whose orientation is not their chart's (counter-clockwise, clockwise
    /// when mirrored), and UV triangles of zero area (from zero-area triangles).
    pub flipped: usize,
    pub degenerate: usize,
}

/// Per-triangle geometry and edge adjacency.
struct Faces {
    n: Vec<V3>,
    c: Vec<V3>,
    a: Vec<f64>,
    /// Neighbour across edge (k, k+1), or NONE (boundary or non-manifold edge).
    adj: Vec<[u32; 3]>,
}

impl Faces {
    fn new(pos: &[V3], tris: &[[u32; 3]]) -> Faces {
        let mut n = Vec::with_capacity(tris.len());
        let mut c = Vec::with_capacity(tris.len());
        let mut a = Vec::with_capacity(tris.len());
        for t in tris {
            let (p, q, r) = (pos[t[0] as usize], pos[t[1] as usize], pos[t[2] as usize]);
            let x = cross(sub(q, p), sub(r, p));
            let l = norm(x);
            n.push(if l > 0.0 { scale(x, 1.0 / l) } else { [0.0; 3] });
            a.push(0.5 * l);
            c.push(scale(add(add(p, q), r), 1.0 / 3.0));
        }
        let mut edges: Vec<(u32, u32, u32, u8)> = Vec::with_capacity(3 * tris.len());
        for (f, t) in tris.iter().enumerate() {
            for k in 0..3 {
                let (u, v) = (t[k], t[(k + 1) % 3]);
                edges.push((u.min(v), u.max(v), f as u32, k as u8));
            }
        }
        edges.sort_unstable();
        let mut adj = vec![[NONE; 3]; tris.len()];
        let mut i = 0;
        while i < edges.len() {
            let mut j = i + 1;
            while j < edges.len() && edges[j].0 == edges[i].0 && edges[j].1 == edges[i].1 {
                j += 1;
            }
            if j - i == 2 {
                let (e, g) = (edges[i], edges[i + 1]);
                adj[e.2 as usize][e.3 as usize] = g.2;
                adj[g.2 as usize][g.3 as usize] = e.2;
            }
            i = j;
        }
        Faces { n, c, a, adj }
    }

    fn degenerate(&self, f: usize) -> bool {
        self.a[f] <= 1e-12
    }
}

/// A chart's proxy: projection direction and centre.
#[derive(Clone, Copy)]
struct Proxy {
    n: V3,
    x: V3,
}

/// Cost of triangle `f` in a chart with proxy `p`, or None outside its normal cone.
#[inline]
fn cost(fs: &Faces, f: usize, p: &Proxy, cos_max: f64, lam_l2: f64) -> Option<f64> {
    let d = dot(fs.n[f], p.n);
    if d < cos_max {
        return None;
    }
    let dn = sub(fs.n[f], p.n);
    let dx = sub(fs.c[f], p.x);
    Some(dot(dn, dn) + lam_l2 * dot(dx, dx))
}

/// Grows charts from `seeds` (with their proxies) over the triangles with `allowed[f]`;
/// triangles no chart reaches start charts of their own (appended to `proxies`). Returns
/// the chart of every allowed, non-degenerate triangle (NONE for the others) and how many
/// charts were added.
fn flood(
    fs: &Faces,
    allowed: &[bool],
    seeds: &mut Vec<u32>,
    proxies: &mut Vec<Proxy>,
    cos_max: f64,
    lam_l2: f64,
) -> (Vec<u32>, usize) {
    let nf = fs.n.len();
    let mut chart = vec![NONE; nf];
    let mut heap: BinaryHeap<Reverse<(u64, u32, u32)>> = BinaryHeap::new();
    let push_nb = |f: usize, c: u32, heap: &mut BinaryHeap<_>, chart: &[u32], px: &Proxy| {
        for &g in &fs.adj[f] {
            if g != NONE
                && allowed[g as usize]
                && chart[g as usize] == NONE
                && !fs.degenerate(g as usize)
            {
                if let Some(e) = cost(fs, g as usize, px, cos_max, lam_l2) {
                    heap.push(Reverse((e.to_bits(), g, c)));
                }
            }
        }
    };
    for (c, &s) in seeds.iter().enumerate() {
        chart[s as usize] = c as u32;
    }
    for (c, &s) in seeds.iter().enumerate() {
        push_nb(s as usize, c as u32, &mut heap, &chart, &proxies[c]);
    }
    let mut added = 0;
    let mut cursor = 0;
    loop {
        while let Some(Reverse((_, f, c))) = heap.pop() {
            if chart[f as usize] != NONE {
                continue;
            }
            chart[f as usize] = c;
            push_nb(f as usize, c, &mut heap, &chart, &proxies[c as usize]);
        }
        // A triangle no chart may take (outside every neighbour's cone) starts a chart.
        while cursor < nf && (chart[cursor] != NONE || !allowed[cursor] || fs.degenerate(cursor)) {
            cursor += 1;
        }
        if cursor == nf {
            break;
        }
        let c = proxies.len() as u32;
        proxies.push(Proxy {
            n: fs.n[cursor],
            x: fs.c[cursor],
        });
        seeds.push(cursor as u32);
        chart[cursor] = c;
        added += 1;
        push_nb(cursor, c, &mut heap, &chart, &proxies[c as usize]);
    }
    (chart, added)
}

/// The charts of a mesh (per triangle) and their projection directions. Degenerate
/// triangles join a neighbouring chart (or one of their own).
fn segment(fs: &Faces, target: usize, cone_deg: f64, rng: &mut Rng) -> (Vec<u32>, Vec<V3>, usize) {
    let nf = fs.n.len();
    let cos_max = cone_deg.to_radians().cos();
    let total: f64 = fs.a.iter().sum();
    let spacing2 = total / target.max(1) as f64;
    // λ / L²: a triangle one seed spacing away costs as much as a 45° normal difference.
    let lam_l2 = 0.6 / spacing2;
    // Area-weighted random seeds.
    let mut cum = Vec::with_capacity(nf);
    let mut s = 0.0;
    for f in 0..nf {
        if !fs.degenerate(f) {
            s += fs.a[f];
        }
        cum.push(s);
    }
    let mut seeds: Vec<u32> = Vec::new();
    let mut taken = vec![false; nf];
    let mut tries = 0;
    while seeds.len() < target && tries < 100 * target {
        tries += 1;
        let r = rng.f64() * s;
        let f = cum.partition_point(|&c| c <= r).min(nf - 1);
        if !taken[f] && !fs.degenerate(f) {
            taken[f] = true;
            seeds.push(f as u32);
        }
    }
    let mut proxies: Vec<Proxy> = seeds
        .iter()
        .map(|&f| Proxy {
            n: fs.n[f as usize],
            x: fs.c[f as usize],
        })
        .collect();
    let allowed = vec![true; nf];
    let rounds = 6;
    let mut chart = Vec::new();
    let mut cone_charts = 0;
    for round in 0..rounds {
        let (c, added) = flood(fs, &allowed, &mut seeds, &mut proxies, cos_max, lam_l2);
        chart = c;
        cone_charts = added;
        if round + 1 == rounds {
            break;
        }
        // Refit the proxies, re-seed at the cheapest triangle; charts left empty vanish.
        let k = proxies.len();
        let mut sn = vec![[0.0; 3]; k];
        let mut sx = vec![[0.0; 3]; k];
        let mut sa = vec![0.0; k];
        for (f, &c) in chart.iter().enumerate() {
            if c != NONE {
                let c = c as usize;
                sn[c] = add(sn[c], scale(fs.n[f], fs.a[f]));
                sx[c] = add(sx[c], scale(fs.c[f], fs.a[f]));
                sa[c] += fs.a[f];
            }
        }
        let mut np: Vec<Proxy> = Vec::with_capacity(k);
        let mut best: Vec<(f64, u32)> = vec![(f64::INFINITY, NONE); k];
        let fitted: Vec<Option<Proxy>> = (0..k)
            .map(|c| {
                let l = norm(sn[c]);
                (sa[c] > 0.0 && l > 1e-12).then(|| Proxy {
                    n: scale(sn[c], 1.0 / l),
                    x: scale(sx[c], 1.0 / sa[c]),
                })
            })
            .collect();
        for (f, &c) in chart.iter().enumerate() {
            if c == NONE {
                continue;
            }
            if let Some(p) = &fitted[c as usize] {
                if let Some(e) = cost(fs, f, p, cos_max, lam_l2) {
                    if e < best[c as usize].0 {
                        best[c as usize] = (e, f as u32);
                    }
                }
            }
        }
        let mut ns = Vec::with_capacity(k);
        for c in 0..k {
            if let (Some(p), (_, f)) = (fitted[c], best[c]) {
                if f != NONE {
                    np.push(p);
                    ns.push(f);
                }
            }
        }
        proxies = np;
        seeds = ns;
    }
    let mut normals: Vec<V3> = proxies.iter().map(|p| p.n).collect();
    // Degenerate triangles: the chart of a neighbour, repeatedly; else their own.
    loop {
        let mut changed = false;
        for f in 0..nf {
            if chart[f] == NONE {
                if let Some(&g) = fs.adj[f]
                    .iter()
                    .find(|&&g| g != NONE && chart[g as usize] != NONE)
                {
                    chart[f] = chart[g as usize];
                    changed = true;
                }
            }
        }
        if !changed {
            break;
        }
    }
    for c in chart.iter_mut().filter(|c| **c == NONE) {
        *c = normals.len() as u32;
        normals.push([0.0, 0.0, 1.0]);
    }
    (chart, normals, cone_charts)
}

/// Merges charts, smallest first, into the neighbour (across a manifold edge) whose normal
/// is nearest, while the union stays inside one normal cone (every triangle within
/// `cone_deg` of one direction, [`cone_axis`], its new projection direction),
/// and its projection onto the plane normal to that direction does not overlap itself,
/// until `target` charts are left or no merge is possible. Returns the new charts (dense
/// ids) and their directions.
fn merge(
    fs: &Faces,
    pos: &[V3],
    tris: &[[u32; 3]],
    chart: &[u32],
    normals: &[V3],
    target: usize,
    cone_deg: f64,
) -> (Vec<u32>, Vec<V3>) {
    let cos_max = cone_deg.to_radians().cos();
    let k = normals.len();
    let mut label = chart.to_vec();
    let mut faces: Vec<Vec<u32>> = vec![Vec::new(); k];
    for (f, &c) in chart.iter().enumerate() {
        faces[c as usize].push(f as u32);
    }
    let mut sum_n = vec![[0.0; 3]; k];
    let mut area = vec![0.0; k];
    let mut dir: Vec<V3> = normals.to_vec();
    for c in 0..k {
        for &f in &faces[c] {
            sum_n[c] = add(sum_n[c], scale(fs.n[f as usize], fs.a[f as usize]));
            area[c] += fs.a[f as usize];
        }
    }
    let mut alive: Vec<bool> = faces.iter().map(|f| !f.is_empty()).collect();
    let mut stuck = vec![false; k];
    let mut count = alive.iter().filter(|&&a| a).count();
    while count > target {
        // The smallest chart that may still merge.
        let Some(c) = (0..k)
            .filter(|&c| alive[c] && !stuck[c])
            .min_by(|&a, &b| area[a].total_cmp(&area[b]).then(a.cmp(&b)))
        else {
            break;
        };
        let mut nbs: Vec<usize> = faces[c]
            .iter()
            .flat_map(|&f| fs.adj[f as usize])
            .filter(|&g| g != NONE && label[g as usize] as usize != c)
            .map(|g| label[g as usize] as usize)
            .collect();
        nbs.sort_unstable();
        nbs.dedup();
        nbs.sort_by(|&a, &b| {
            dot(dir[b], dir[c])
                .total_cmp(&dot(dir[a], dir[c]))
                .then(a.cmp(&b))
        });
        let mut merged = false;
        for d in nbs {
            let s = add(sum_n[c], sum_n[d]);
            let l = norm(s);
            if l <= 1e-12 {
                continue;
            }
            let Some(n) = cone_axis(fs, &faces[c], &faces[d], scale(s, 1.0 / l), cos_max) else {
                continue;
            };
            // The union's projection must not overlap itself.
            let union: Vec<u32> = faces[c].iter().chain(&faces[d]).copied().collect();
            if flatten(pos, tris, union, n).overlaps() {
                continue;
            }
            let moved = std::mem::take(&mut faces[c]);
            for &f in &moved {
                label[f as usize] = d as u32;
            }
            faces[d].extend(moved);
            sum_n[d] = s;
            area[d] += area[c];
            dir[d] = n;
            alive[c] = false;
            stuck[d] = false;
            count -= 1;
            merged = true;
            break;
        }
        if !merged {
            stuck[c] = true;
        }
    }
    let mut id = vec![NONE; k];
    let mut out_dir = Vec::new();
    for c in 0..k {
        if alive[c] {
            id[c] = out_dir.len() as u32;
            out_dir.push(dir[c]);
        }
    }
    (label.iter().map(|&c| id[c as usize]).collect(), out_dir)
}

/// A direction within `acos(cos_max)` of the normals of all (non-degenerate) triangles of
/// `a` and `b`, if one is found: from their mean normal `start`, moved towards the farthest
/// normal in shrinking steps (Bădoiu–Clarkson's core-set iteration for the smallest
/// enclosing cone).
fn cone_axis(fs: &Faces, a: &[u32], b: &[u32], start: V3, cos_max: f64) -> Option<V3> {
    let mut axis = start;
    for i in 0..24 {
        let (mut worst, mut far) = (f64::INFINITY, axis);
        for &f in a.iter().chain(b) {
            if !fs.degenerate(f as usize) {
                let d = dot(fs.n[f as usize], axis);
                if d < worst {
                    (worst, far) = (d, fs.n[f as usize]);
                }
            }
        }
        if worst >= cos_max {
            return Some(axis);
        }
        let step = 1.0 / (i as f64 + 2.0);
        let m = add(scale(axis, 1.0 - step), scale(far, step));
        let l = norm(m);
        if l <= 1e-12 {
            return None;
        }
        axis = scale(m, 1.0 / l);
    }
    None
}

/// An orthonormal basis (e1, e2) of the plane normal to n, with e1 × e2 = n.
fn basis(n: V3) -> (V3, V3) {
    let any = if n[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let e1 = scale(cross(any, n), 1.0 / norm(cross(any, n)));
    let e2 = cross(n, e1);
    (e1, e2)
}

/// Whether two 2-D triangles' interiors intersect (separating-axis test over the six edge
/// normals, touching within `eps` counts as apart). Degenerate triangles have no interior.
pub fn tri2_overlap(a: &[[f64; 2]; 3], b: &[[f64; 2]; 3], eps: f64) -> bool {
    let area = |t: &[[f64; 2]; 3]| {
        (t[1][0] - t[0][0]) * (t[2][1] - t[0][1]) - (t[1][1] - t[0][1]) * (t[2][0] - t[0][0])
    };
    if area(a).abs() <= 1e-30 || area(b).abs() <= 1e-30 {
        return false;
    }
    for t in [a, b] {
        for k in 0..3 {
            let (p, q) = (t[k], t[(k + 1) % 3]);
            let (nx, ny) = (q[1] - p[1], p[0] - q[0]);
            let l = nx.hypot(ny);
            if l <= 0.0 {
                continue;
            }
            let proj = |s: &[[f64; 2]; 3]| {
                let v = s.map(|r| (r[0] * nx + r[1] * ny) / l);
                (v[0].min(v[1]).min(v[2]), v[0].max(v[1]).max(v[2]))
            };
            let (a0, a1) = proj(a);
            let (b0, b1) = proj(b);
            if a1 <= b0 + eps || b1 <= a0 + eps {
                return false;
            }
        }
    }
    true
}

/// How deep two 2-D triangles overlap: the least overlap of their projections over the six
/// edge normals (≤ 0 when they are apart).
pub fn tri2_depth(a: &[[f64; 2]; 3], b: &[[f64; 2]; 3]) -> f64 {
    let mut depth = f64::INFINITY;
    for t in [a, b] {
        for k in 0..3 {
            let (p, q) = (t[k], t[(k + 1) % 3]);
            let (nx, ny) = (q[1] - p[1], p[0] - q[0]);
            let l = nx.hypot(ny);
            if l <= 0.0 {
                continue;
            }
            let proj = |s: &[[f64; 2]; 3]| {
                let v = s.map(|r| (r[0] * nx + r[1] * ny) / l);
                (v[0].min(v[1]).min(v[2]), v[0].max(v[1]).max(v[2]))
            };
            let (a0, a1) = proj(a);
            let (b0, b1) = proj(b);
            depth = depth.min(a1.min(b1) - a0.max(b0));
        }
    }
    depth
}

/// Distance from point p to the 2-D triangle t (0 inside).
pub fn point_tri2_dist(p: [f64; 2], t: &[[f64; 2]; 3]) -> f64 {
    let cr =
        |a: [f64; 2], b: [f64; 2]| (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]);
    let s = [cr(t[0], t[1]), cr(t[1], t[2]), cr(t[2], t[0])];
    if (s[0] >= 0.0 && s[1] >= 0.0 && s[2] >= 0.0) || (s[0] <= 0.0 && s[1] <= 0.0 && s[2] <= 0.0) {
        return 0.0;
    }
    let mut d = f64::INFINITY;
    for k in 0..3 {
        let (a, b) = (t[k], t[(k + 1) % 3]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let l2 = dx * dx + dy * dy;
        let u = if l2 > 0.0 {
            (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        d = d.min((p[0] - a[0] - u * dx).hypot(p[1] - a[1] - u * dy));
    }
    d
}

/// Pairs of triangles (indices into `tris2`) whose interiors overlap, found through a
/// uniform grid of `cell`-sized cells over their bounding boxes. With `clear = (corners,
/// d)`, two triangles that share no corner index also count when they come closer than
/// `d` (a margin for the rounding of written coordinates).
pub fn overlapping_pairs(
    tris2: &[[[f64; 2]; 3]],
    cell: f64,
    eps: f64,
    clear: Option<(&[[u32; 3]], f64)>,
) -> Vec<(u32, u32)> {
    let pad = clear.map_or(0.0, |c| c.1);
    if tris2.is_empty() {
        return Vec::new();
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for t in tris2 {
        for p in t {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
    }
    let dims = [0, 1].map(|k| (((hi[k] - lo[k]) / cell) as usize + 1).min(4096));
    let cell_of = |x: f64, k: usize| (((x - lo[k]) / cell) as usize).min(dims[k] - 1);
    let mut cells: Vec<Vec<u32>> = vec![Vec::new(); dims[0] * dims[1]];
    let bbox = |t: &[[f64; 2]; 3]| {
        let x0 = t.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min);
        let x1 = t.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max);
        let y0 = t.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min);
        let y1 = t.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max);
        (x0, x1, y0, y1)
    };
    for (i, t) in tris2.iter().enumerate() {
        let (x0, x1, y0, y1) = bbox(t);
        for y in cell_of(y0, 1)..=cell_of(y1, 1) {
            for x in cell_of(x0, 0)..=cell_of(x1, 0) {
                cells[y * dims[0] + x].push(i as u32);
            }
        }
    }
    let mut out: Vec<(u32, u32)> = (0..tris2.len())
        .into_par_iter()
        .flat_map_iter(|i| {
            let t = &tris2[i];
            let (x0, x1, y0, y1) = bbox(t);
            let (x0, x1, y0, y1) = (x0 - pad, x1 + pad, y0 - pad, y1 + pad);
            let mut found: Vec<(u32, u32)> = Vec::new();
            for y in cell_of(y0, 1)..=cell_of(y1, 1) {
                for x in cell_of(x0, 0)..=cell_of(x1, 0) {
                    for &j in &cells[y * dims[0] + x] {
                        let e = match clear {
                            Some((ids, d)) => {
                                let (a, b) = (ids[i], ids[j as usize]);
                                if a.iter().any(|v| b.contains(v)) {
                                    eps
                                } else {
                                    -d
                                }
                            }
                            None => eps,
                        };
                        if j as usize > i
                            && !found.iter().any(|p| p.1 == j)
                            && tri2_overlap(t, &tris2[j as usize], e)
                        {
                            found.push((i as u32, j));
                        }
                    }
                }
            }
            found
        })
        .collect();
    out.sort_unstable();
    out.dedup();
    out
}

/// A chart flattened in its plane (mm): its triangles (mesh indices) and the 2-D positions
/// of its vertices.
struct Flat {
    faces: Vec<u32>,
    q: Vec<[f64; 2]>,
    /// Per face, the local indices of its corners.
    local: Vec<[u32; 3]>,
}

fn flatten(pos: &[V3], tris: &[[u32; 3]], faces: Vec<u32>, n: V3) -> Flat {
    let (e1, e2) = basis(n);
    let mut verts: Vec<u32> = faces.iter().flat_map(|&f| tris[f as usize]).collect();
    verts.sort_unstable();
    verts.dedup();
    let q = verts
        .iter()
        .map(|&v| {
            let p = pos[v as usize];
            [dot(p, e1), dot(p, e2)]
        })
        .collect();
    let local = faces
        .iter()
        .map(|&f| tris[f as usize].map(|v| verts.binary_search(&v).unwrap_or(0) as u32))
        .collect();
    Flat { faces, q, local }
}

impl Flat {
    fn tri2(&self, i: usize) -> [[f64; 2]; 3] {
        self.local[i].map(|k| self.q[k as usize])
    }
    fn area(&self) -> f64 {
        (0..self.faces.len())
            .map(|i| {
                let t = self.tri2(i);
                0.5 * ((t[1][0] - t[0][0]) * (t[2][1] - t[0][1])
                    - (t[1][1] - t[0][1]) * (t[2][0] - t[0][0]))
                    .abs()
            })
            .sum()
    }
    fn overlaps(&self) -> bool {
        let t2: Vec<[[f64; 2]; 3]> = (0..self.faces.len()).map(|i| self.tri2(i)).collect();
        let a = self.area().max(1e-9);
        let cell = (a / t2.len().max(1) as f64).sqrt() * 2.0;
        // 0.005 mm (about 0.01 texel) clear between triangles without a common corner, so
        // that no rounding of the written coordinates makes them overlap.
        !overlapping_pairs(&t2, cell, 1e-9, Some((&self.local, 5e-3))).is_empty()
    }
}

/// Splits a chart in two: a two-seed flooding (by distance) from its extreme triangles
/// along its principal axis in the plane.
fn split(fs: &Faces, fl: &Flat) -> (Vec<u32>, Vec<u32>) {
    let m = fl.faces.len();
    let cen: Vec<[f64; 2]> = (0..m)
        .map(|i| {
            let t = fl.tri2(i);
            [
                (t[0][0] + t[1][0] + t[2][0]) / 3.0,
                (t[0][1] + t[1][1] + t[2][1]) / 3.0,
            ]
        })
        .collect();
    let mx = cen.iter().map(|c| c[0]).sum::<f64>() / m as f64;
    let my = cen.iter().map(|c| c[1]).sum::<f64>() / m as f64;
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for c in &cen {
        let (x, y) = (c[0] - mx, c[1] - my);
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
    }
    let th = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let (ax, ay) = (th.cos(), th.sin());
    let key = |i: usize| (cen[i][0] - mx) * ax + (cen[i][1] - my) * ay;
    let (mut lo, mut hi) = (0, 0);
    for i in 0..m {
        if key(i) < key(lo) {
            lo = i;
        }
        if key(i) > key(hi) {
            hi = i;
        }
    }
    // Flood within the chart from both ends; cost = distance in the plane to the seed.
    let mut idx = std::collections::HashMap::with_capacity(m);
    for (i, &f) in fl.faces.iter().enumerate() {
        idx.insert(f, i);
    }
    let mut side = vec![NONE; m];
    let mut heap: BinaryHeap<Reverse<(u64, u32, u32)>> = BinaryHeap::new();
    let d = |i: usize, s: usize| (cen[i][0] - cen[s][0]).hypot(cen[i][1] - cen[s][1]);
    heap.push(Reverse((0f64.to_bits(), lo as u32, 0)));
    heap.push(Reverse((0f64.to_bits(), hi as u32, 1)));
    while let Some(Reverse((_, i, s))) = heap.pop() {
        if side[i as usize] != NONE {
            continue;
        }
        side[i as usize] = s;
        let seed = if s == 0 { lo } else { hi };
        for &g in &fs.adj[fl.faces[i as usize] as usize] {
            if let Some(&j) = idx.get(&g) {
                if side[j] == NONE {
                    heap.push(Reverse((d(j, seed).to_bits(), j as u32, s)));
                }
            }
        }
    }
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for (i, &si) in side.iter().enumerate() {
        // Not reached (the chart is not connected through manifold edges): nearer seed.
        let s = if si == NONE {
            (d(i, hi) < d(i, lo)) as u32
        } else {
            si
        };
        if s == 0 {
            a.push(fl.faces[i]);
        } else {
            b.push(fl.faces[i]);
        }
    }
    (a, b)
}

/// A chart's footprint at one scale and quarter turn: the texel offset of its 2-D points
/// and, per footprint column, the lowest and one past the highest marked row.
struct Footprint {
    origin: [f64; 2],
    bottom: Vec<i32>,
    top: Vec<i32>,
    height: i32,
}

fn quarter(p: [f64; 2], k: usize) -> [f64; 2] {
    match k {
        0 => p,
        1 => [-p[1], p[0]],
        2 => [-p[0], -p[1]],
        _ => [p[1], -p[0]],
    }
}

fn footprint(q: &[[f64; 2]], local: &[[u32; 3]], s: f64, k: usize, radius: f64) -> Footprint {
    let pts: Vec<[f64; 2]> = q
        .iter()
        .map(|&p| {
            let r = quarter(p, k);
            [r[0] * s, r[1] * s]
        })
        .collect();
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in &pts {
        for j in 0..2 {
            lo[j] = lo[j].min(p[j]);
            hi[j] = hi[j].max(p[j]);
        }
    }
    let origin = [(lo[0] - radius).floor(), (lo[1] - radius).floor()];
    let w = (hi[0] - origin[0] + radius).ceil() as usize + 1;
    let mut bottom = vec![i32::MAX; w];
    let mut top = vec![i32::MIN; w];
    for t in local {
        let tri = t.map(|i| {
            let p = pts[i as usize];
            [p[0] - origin[0], p[1] - origin[1]]
        });
        let x0 = (tri.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min) - radius - 0.5)
            .floor()
            .max(0.0) as usize;
        let x1 = (tri.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max) + radius - 0.5).ceil()
            as usize;
        let y0 = (tri.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min) - radius - 0.5)
            .floor()
            .max(0.0) as i32;
        let y1 = (tri.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max) + radius - 0.5).ceil()
            as i32;
        for x in x0..=x1.min(w - 1) {
            // Only the lowest and highest marked texel of the column matter.
            let c = x as f64 + 0.5;
            let hit = |y: i32| point_tri2_dist([c, y as f64 + 0.5], &tri) <= radius;
            if let Some(y) = (y0..=y1).find(|&y| hit(y)) {
                bottom[x] = bottom[x].min(y);
                let yt = (y..=y1).rev().find(|&y| hit(y)).unwrap_or(y);
                top[x] = top[x].max(yt + 1);
            }
        }
    }
    let height = top.iter().copied().max().unwrap_or(0);
    Footprint {
        origin,
        bottom,
        top,
        height,
    }
}

/// A chart ready for packing: its 2-D points (mm, mirrored and rotated, centred) and
/// triangles of point indices.
type Shape = (Vec<[f64; 2]>, Vec<[u32; 3]>);

/// Where a chart went: tile, quarter turn, integer texel offset.
#[derive(Clone, Copy)]
struct Place {
    tile: usize,
    k: usize,
    x: i32,
    y: i32,
}

/// Drops every chart (in `order`) onto the tiles' skylines at scale `s`; None when one
/// does not fit.
fn pack(
    charts: &[Shape],
    order: &[usize],
    s: f64,
    p: &Params,
) -> Option<(Vec<Place>, Vec<[Footprint; 4]>)> {
    let radius = 0.5 * p.gutter + std::f64::consts::FRAC_1_SQRT_2;
    let fps: Vec<[Footprint; 4]> = charts
        .par_iter()
        .map(|(q, l)| [0, 1, 2, 3].map(|k| footprint(q, l, s, k, radius)))
        .collect();
    let (w, h) = (p.size as i32, p.size as i32);
    let mut sky = vec![vec![0i32; p.size]; p.tiles];
    let mut places = vec![
        Place {
            tile: 0,
            k: 0,
            x: 0,
            y: 0
        };
        charts.len()
    ];
    for &c in order {
        // (top, waste, tile, k, x, y)
        let mut best: Option<(i32, i64, usize, usize, i32, i32)> = None;
        for (tile, sk) in sky.iter().enumerate() {
            for (k, fp) in fps[c].iter().enumerate() {
                let fw = fp.bottom.len() as i32;
                if fw > w || fp.height > h {
                    continue;
                }
                for x in 0..=(w - fw) {
                    let mut y = 0;
                    for (j, &b) in fp.bottom.iter().enumerate() {
                        if b != i32::MAX {
                            y = y.max(sk[x as usize + j] - b);
                        }
                    }
                    let topv = y + fp.height;
                    if topv > h {
                        continue;
                    }
                    if best.is_some_and(|b| topv > b.0) {
                        continue;
                    }
                    let mut waste = 0i64;
                    for (j, &b) in fp.bottom.iter().enumerate() {
                        if b != i32::MAX {
                            waste += (y + b - sk[x as usize + j]) as i64;
                        }
                    }
                    let cand = (topv, waste, tile, k, x, y);
                    if best.is_none_or(|b| (cand.0, cand.1) < (b.0, b.1)) {
                        best = Some(cand);
                    }
                }
            }
        }
        let (_, _, tile, k, x, y) = best?;
        let fp = &fps[c][k];
        for (j, (&b, &t)) in fp.bottom.iter().zip(&fp.top).enumerate() {
            if b != i32::MAX {
                let col = &mut sky[tile][x as usize + j];
                *col = (*col).max(y + t);
            }
        }
        places[c] = Place { tile, k, x, y };
    }
    Some((places, fps))
}

/// Builds the atlas of the mesh `(pos, tris)`.
pub fn build(pos: &[V3], tris: &[[u32; 3]], p: &Params) -> Atlas {
    let mut rng = Rng::new(p.seed);
    let fs = Faces::new(pos, tris);
    let t0 = std::time::Instant::now();
    let (chart, normals, cone_charts) = segment(&fs, p.seeds, p.cone_deg, &mut rng);
    let segmented = normals.len();
    let (chart, normals) = merge(&fs, pos, tris, &chart, &normals, p.charts, p.cone_deg);
    let t1 = t0.elapsed().as_secs_f64();
    let normals_len = normals.len();
    let mut members: Vec<Vec<u32>> = vec![Vec::new(); normals.len()];
    for (f, &c) in chart.iter().enumerate() {
        members[c as usize].push(f as u32);
    }
    // Flatten; split self-overlapping charts until none is.
    let mut todo: Vec<(Vec<u32>, V3)> = members
        .into_iter()
        .zip(normals)
        .filter(|(m, _)| !m.is_empty())
        .collect();
    let mut flats: Vec<Flat> = Vec::new();
    let mut overlap_splits = 0;
    while let Some((faces, n)) = todo.pop() {
        let fl = flatten(pos, tris, faces, n);
        if fl.faces.len() > 1 && fl.overlaps() {
            let (a, b) = split(&fs, &fl);
            if !a.is_empty() && !b.is_empty() {
                overlap_splits += 1;
                todo.push((a, n));
                todo.push((b, n));
                continue;
            }
            // Not splittable (every centroid in one place): kept, and `--verify` reports
            // the overlap.
        }
        flats.push(fl);
    }
    let t2 = t0.elapsed().as_secs_f64();
    // Stretch of the projection: 1 / cos of the angle between a normal and its chart's N.
    let mut max_stretch: f64 = 1.0;
    for fl in &flats {
        for (i, &f) in fl.faces.iter().enumerate() {
            let t = fl.tri2(i);
            let a2 = ((t[1][0] - t[0][0]) * (t[2][1] - t[0][1])
                - (t[1][1] - t[0][1]) * (t[2][0] - t[0][0]))
                .abs();
            if a2 > 0.0 && fs.a[f as usize] > 0.0 {
                max_stretch = max_stretch.max(2.0 * fs.a[f as usize] / a2);
            }
        }
    }
    // Random order of the charts (the segmentation's order follows the seeds' draw), a
    // random mirroring and rotation each.
    let nc = flats.len();
    let mut perm: Vec<usize> = (0..nc).collect();
    for i in (1..nc).rev() {
        perm.swap(i, rng.below(i + 1));
    }
    let flats: Vec<Flat> = {
        let mut slots: Vec<Option<Flat>> = flats.into_iter().map(Some).collect();
        perm.iter().filter_map(|&i| slots[i].take()).collect()
    };
    let mut mirrored_flag = vec![false; nc];
    let mut theta = vec![0.0; nc];
    let shapes: Vec<Shape> = flats
        .iter()
        .enumerate()
        .map(|(c, fl)| {
            let m = rng.f64() < p.mirror_share;
            let th = rng.range(0.0, std::f64::consts::TAU);
            mirrored_flag[c] = m;
            theta[c] = th;
            let (sn, cs) = th.sin_cos();
            // centre the chart on its centroid
            let k = fl.q.len() as f64;
            let cx = fl.q.iter().map(|q| q[0]).sum::<f64>() / k;
            let cy = fl.q.iter().map(|q| q[1]).sum::<f64>() / k;
            let q =
                fl.q.iter()
                    .map(|q| {
                        let x = if m { cx - q[0] } else { q[0] - cx };
                        let y = q[1] - cy;
                        [cs * x - sn * y, sn * x + cs * y]
                    })
                    .collect();
            (q, fl.local.clone())
        })
        .collect();
    let areas: Vec<f64> = flats.iter().map(|f| f.area()).collect();
    let total: f64 = areas.iter().sum();
    // Largest (in area) first, the random order on ties.
    let mut order: Vec<usize> = (0..nc).collect();
    order.sort_by(|&a, &b| areas[b].total_cmp(&areas[a]).then(a.cmp(&b)));
    // Bisection on the scale: the largest at which everything fits.
    let texels = (p.size * p.size * p.tiles) as f64;
    let s_max = (texels / total).sqrt();
    // Packing efficiencies are about 50–60 %: the scale lies near √0.55 of the largest.
    let (mut lo, mut hi) = (0.5 * s_max, 0.85 * s_max);
    let mut packed = pack(&shapes, &order, lo, p);
    while packed.is_none() {
        (hi, lo) = (lo, 0.5 * lo);
        packed = pack(&shapes, &order, lo, p);
    }
    if let Some(r) = pack(&shapes, &order, hi, p) {
        (lo, hi, packed) = (hi, s_max, Some(r));
    }
    for _ in 0..8 {
        let mid = (lo * hi).sqrt();
        match pack(&shapes, &order, mid, p) {
            Some(r) => {
                lo = mid;
                packed = Some(r);
            }
            None => hi = mid,
        }
    }
    let s = lo;
    let (places, fps) = packed.expect("packed at the lower bound");
    eprintln!(
        "  atlas: {segmented} charts segmented, {} after merging; segmentation {t1:.2} s, flattening {:.2} s, packing {:.2} s",
        normals_len, t2 - t1, t0.elapsed().as_secs_f64() - t2
    );
    // Texture coordinates.
    let mut vt: Vec<[f64; 2]> = Vec::new();
    let mut tri_vt = vec![[0u32; 3]; tris.len()];
    let mut chart_of = vec![0u32; tris.len()];
    let mut rot_deg = vec![0.0; nc];
    let mut tile = vec![0u32; nc];
    let sz = p.size as f64;
    for c in 0..nc {
        let pl = places[c];
        let fp = &fps[c][pl.k];
        let base = vt.len() as u32;
        for q in &shapes[c].0 {
            let r = quarter(*q, pl.k);
            let x = r[0] * s - fp.origin[0] + pl.x as f64;
            let y = r[1] * s - fp.origin[1] + pl.y as f64;
            vt.push([pl.tile as f64 + x / sz, y / sz]);
        }
        for (i, &f) in flats[c].faces.iter().enumerate() {
            tri_vt[f as usize] = flats[c].local[i].map(|k| base + k);
            chart_of[f as usize] = c as u32;
        }
        rot_deg[c] = (theta[c].to_degrees() + 90.0 * pl.k as f64).rem_euclid(360.0);
        tile[c] = pl.tile as u32;
    }
    let (mut flipped, mut degenerate) = (0, 0);
    for (f, t) in tri_vt.iter().enumerate() {
        let (a, b, c) = (vt[t[0] as usize], vt[t[1] as usize], vt[t[2] as usize]);
        let d = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        if d == 0.0 {
            degenerate += 1;
        } else if (d < 0.0) != mirrored_flag[chart_of[f] as usize] {
            flipped += 1;
        }
    }
    Atlas {
        flipped,
        degenerate,
        vt,
        tri_vt,
        chart: chart_of,
        charts: nc,
        mirrored: mirrored_flag.iter().filter(|&&m| m).count(),
        rot_deg,
        tile,
        overlap_splits,
        cone_charts,
        segmented,
        efficiency: total * s * s / texels,
        texels_per_mm: s,
        max_stretch,
    }
}
