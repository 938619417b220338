//! Untangling: removing folds from a flow-mapped UV layout before resampling.
//!
//! The flow maps each reference UV point p to p + w(p). Where the flow is ambiguous (skin
//! stretched thin with little texture, a chart edge that moved) a few mapped triangles can
//! flip. Three repairs run in turn, each only where the previous one left a fold:
//! 1. the displacement of each corner of a folded triangle is replaced by the mean of its
//!    neighbours' (Jacobi sweeps; corners of triangles that fold on the way join in);
//! 2. each corner still in a fold moves to the nearest point of its ring's kernel (where all
//!    its triangles keep the reference orientation), if that is within half its ring;
//! 3. what is still folded is untangled by local optimisation (Freitag and Plassmann): each
//!    corner goes to the point nearest where the flow put it at which its triangles keep
//!    the reference orientation, or where none exists, to the point that maximises its
//!    smallest relative area; the moved set grows by rings of neighbours while stuck.

use super::area2_f64;

/// Largest number of smoothing sweeps [`untangle`] spends.
pub const UNTANGLE_SWEEPS: usize = 60;
/// Passes of [`untangle`]'s kernel projection over the corners of folded triangles.
pub const KERNEL_PASSES: usize = 40;
/// Passes of the kernel projection in a row that leave no fewer folds before it gives up.
pub const KERNEL_PATIENCE: usize = 5;
/// Cyclic projections per corner and pass.
pub const KERNEL_CYCLES: usize = 200;
/// Farthest a corner may move in the kernel projection, in mean edge lengths of its ring.
pub const KERNEL_MAX_MOVE: f64 = 0.5;
/// Orientation margin of the kernel projection, as a fraction of the reference triangle's
/// (doubled) area.
pub const KERNEL_MARGIN: f64 = 0.01;
/// Passes of the max-min repair over its moved set.
pub const MAXMIN_PASSES: usize = 200;
/// Most rings of neighbours the max-min repair adds to its moved set.
pub const MAXMIN_RINGS: usize = 12;
/// The max-min repair runs when at most this many folds (or 1 % of the triangles, if more)
/// are left by the first two steps.
pub const MAXMIN_MAX_FOLDS: usize = 100;
/// Most constraints (triangles of a corner, plus 4 for its box) of one max-min programme.
pub const MAXMIN_MAX_CONSTRAINTS: usize = 40;
/// Passes without fewer folds before the max-min repair adds a ring.
pub const MAXMIN_PATIENCE: usize = 5;
/// Farthest a corner moves in one max-min step, in mean edge lengths of its ring (per axis).
pub const MAXMIN_BOX: f64 = 1.0;

/// Signed area (×2) of triangle `t` with corners at `q`.
fn tri_area2(q: &[[f64; 2]], t: &[u32; 3]) -> f64 {
    area2_f64(q[t[0] as usize], q[t[1] as usize], q[t[2] as usize])
}

/// Removes folds from a flow-mapped UV layout where a local repair can: first the
/// displacement (`mapped − uvs`) of each corner of a triangle whose orientation flipped is
/// replaced by the mean displacement of its neighbours in `tris` (Jacobi sweeps, at most
/// [`UNTANGLE_SWEEPS`]; corners of triangles that fold on the way join in); then each corner
/// of a triangle still folded moves to the nearest point where all its triangles have the
/// reference orientation with a margin ([`KERNEL_MARGIN`]), found by cyclic projection onto
/// the half-planes, if that point is within [`KERNEL_MAX_MOVE`] of its ring's mean edge
/// length. Only those corners move: the flow elsewhere is kept. Returns the folds left.
///
/// Widening the moved set by rings of neighbours, or averaging positions instead of
/// displacements, was measured to make more folds than it removes on layouts with slivers;
/// letting the kernel step move a corner farther (one or two ring sizes) left more folds and
/// more error on the sample.
pub fn untangle(uvs: &[[f32; 2]], tris: &[[u32; 3]], mapped: &mut [[f64; 2]]) -> usize {
    untangle_counted(uvs, tris, mapped).left
}

/// What [`untangle_counted`] found and left.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Untangled {
    /// Folds of the flow-mapped layout before untangling.
    pub before: usize,
    /// Folds left.
    pub left: usize,
}

/// [`untangle`], also saying how many folds there were before.
pub fn untangle_counted(uvs: &[[f32; 2]], tris: &[[u32; 3]], mapped: &mut [[f64; 2]]) -> Untangled {
    let mut before = 0;
    let left = untangle_from(uvs, tris, mapped, &mut before);
    Untangled { before, left }
}

fn untangle_from(
    uvs: &[[f32; 2]],
    tris: &[[u32; 3]],
    mapped: &mut [[f64; 2]],
    before: &mut usize,
) -> usize {
    let uvs: Vec<[f64; 2]> = uvs.iter().map(|p| [p[0] as f64, p[1] as f64]).collect();
    let uvs = &uvs[..];
    let n = uvs.len().min(mapped.len());
    let tris: Vec<[u32; 3]> = tris
        .iter()
        .copied()
        .filter(|t| t.iter().all(|&k| (k as usize) < n))
        .collect();
    let folded = |q: &[[f64; 2]], t: &[u32; 3]| tri_area2(uvs, t) * tri_area2(q, t) <= 0.0;
    let bad: Vec<usize> = (0..tris.len())
        .filter(|&f| folded(mapped, &tris[f]))
        .collect();
    *before = bad.len();
    if bad.is_empty() {
        return 0;
    }
    let rings = Rings::new(n, &tris);
    let mut active: Vec<usize> = Vec::new();
    let mut is_active = vec![false; n];
    let mut activate = |t: &[u32; 3], active: &mut Vec<usize>| {
        for &k in t {
            if !is_active[k as usize] {
                is_active[k as usize] = true;
                active.push(k as usize);
            }
        }
    };
    for &f in &bad {
        activate(&tris[f], &mut active);
    }
    let disp = |q: &[[f64; 2]], k: usize| [q[k][0] - uvs[k][0], q[k][1] - uvs[k][1]];
    let mut next: Vec<[f64; 2]> = Vec::new();
    for _ in 0..UNTANGLE_SWEEPS {
        next.clear();
        for &k in &active {
            let ns = rings.neighbours(k);
            let mut m = [0.0f64; 2];
            for &j in ns {
                let d = disp(mapped, j as usize);
                m[0] += d[0];
                m[1] += d[1];
            }
            let c = ns.len().max(1) as f64;
            next.push([m[0] / c, m[1] / c]);
        }
        for (&k, d) in active.iter().zip(&next) {
            mapped[k] = [uvs[k][0] + d[0], uvs[k][1] + d[1]];
        }
        // the triangles around the moved corners: any folded one joins in
        let mut any = false;
        let moved = active.len();
        for i in 0..moved {
            let k = active[i];
            for &f in rings.triangles(k) {
                let t = tris[f as usize];
                if folded(mapped, &t) {
                    any = true;
                    activate(&t, &mut active);
                }
            }
        }
        if !any {
            return 0;
        }
    }
    // What averaging left: each corner of a folded triangle is moved to the nearest point
    // (cyclic projections onto half-planes) where all its triangles have the reference's
    // orientation with a margin: the kernel of its ring, when the ring has one.
    let orient = Orientation::new(uvs, &tris);
    let (sign, refa) = (&orient.sign, &orient.refa);
    // mean edge length of each vertex's ring in the reference layout
    let ring_size: Vec<f64> = (0..n)
        .map(|k| {
            let ns = rings.neighbours(k);
            if ns.is_empty() {
                return 0.0;
            }
            ns.iter()
                .map(|&j| {
                    let (a, b) = (uvs[k], uvs[j as usize]);
                    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
                })
                .sum::<f64>()
                / ns.len() as f64
        })
        .collect();
    let mut cons: Vec<[f64; 4]> = Vec::new();
    let (mut fewest, mut stale) = (usize::MAX, 0usize);
    for _ in 0..KERNEL_PASSES {
        let bad: Vec<usize> = (0..tris.len())
            .filter(|&f| folded(mapped, &tris[f]))
            .collect();
        if bad.is_empty() {
            return 0;
        }
        // passes that fix nothing in a row: the rest is for the third step
        if bad.len() < fewest {
            (fewest, stale) = (bad.len(), 0);
        } else {
            stale += 1;
            if stale == KERNEL_PATIENCE {
                break;
            }
        }
        for f in bad {
            for &k in &tris[f] {
                let k = k as usize;
                ring_rows(k, &tris, &rings, mapped, sign, refa, &mut cons);
                let x = cyclic_point(&cons, mapped[k]);
                // a corner moves at most about its ring's size: farther, the ring is
                // tangled beyond a local repair and the fold is left (and reported)
                let x0 = mapped[k];
                let d = ((x[0] - x0[0]).powi(2) + (x[1] - x0[1]).powi(2)).sqrt();
                if d <= KERNEL_MAX_MOVE * ring_size[k] {
                    mapped[k] = x;
                }
            }
        }
    }
    maxmin_untangle(uvs, &tris, &rings, &orient, &ring_size, mapped)
}

/// Per triangle: the sign of its reference (doubled) area, and that area's magnitude.
struct Orientation {
    sign: Vec<f64>,
    refa: Vec<f64>,
}

impl Orientation {
    fn new(uvs: &[[f64; 2]], tris: &[[u32; 3]]) -> Self {
        Orientation {
            sign: tris.iter().map(|t| tri_area2(uvs, t).signum()).collect(),
            refa: tris.iter().map(|t| tri_area2(uvs, t).abs()).collect(),
        }
    }
}

/// The rows `[n₀, n₁, −a_g, −c]` of corner `k`'s triangles g into `cons`: with its neighbours where they are, triangle g's doubled area
/// times its reference sign is c + n·x at corner position x, so the row reads
/// n·x − a_g·t ≥ −c, "g keeps at least t of its reference area" ([`maxmin_point`],
/// [`kernel_point`], [`cyclic_point`]).
fn ring_rows(
    k: usize,
    tris: &[[u32; 3]],
    rings: &Rings,
    mapped: &[[f64; 2]],
    sign: &[f64],
    refa: &[f64],
    cons: &mut Vec<[f64; 4]>,
) {
    cons.clear();
    for &g in rings.triangles(k) {
        let g = g as usize;
        let t = tris[g];
        let i = t.iter().position(|&j| j as usize == k).unwrap_or(0);
        let a = mapped[t[(i + 1) % 3] as usize];
        let b = mapped[t[(i + 2) % 3] as usize];
        let s = sign[g];
        // area2(x, a, b) = a×b + (b − a)×x, linear in x
        let ba = [b[0] - a[0], b[1] - a[1]];
        let nrm = [-s * ba[1], s * ba[0]];
        let c = s * (a[0] * b[1] - a[1] * b[0]);
        cons.push([nrm[0], nrm[1], -refa[g], -c]);
    }
}

/// A point where every row holds with t = [`KERNEL_MARGIN`], by cyclic projection from
/// `x` onto the half-planes (at most [`KERNEL_CYCLES`] rounds; the last point if they do
/// not settle).
fn cyclic_point(cons: &[[f64; 4]], mut x: [f64; 2]) -> [f64; 2] {
    for _ in 0..KERNEL_CYCLES {
        let mut ok = true;
        for r in cons {
            let want = r[3] - r[2] * KERNEL_MARGIN;
            let have = r[0] * x[0] + r[1] * x[1];
            let nn = r[0] * r[0] + r[1] * r[1];
            if have < want && nn > 0.0 {
                let step = (want - have) / nn;
                x = [x[0] + step * r[0], x[1] + step * r[1]];
                ok = false;
            }
        }
        if ok {
            break;
        }
    }
    x
}

/// Vertex neighbours and vertex triangles, CSR.
struct Rings {
    start: Vec<usize>,
    nb: Vec<u32>,
    tstart: Vec<usize>,
    vt: Vec<u32>,
}

impl Rings {
    fn new(n: usize, tris: &[[u32; 3]]) -> Self {
        // triangles of each vertex (CSR), to recheck the ones around moved corners
        let mut tstart = vec![0usize; n + 1];
        for t in tris {
            for &k in t {
                tstart[k as usize + 1] += 1;
            }
        }
        for i in 0..n {
            tstart[i + 1] += tstart[i];
        }
        // neighbours through the triangles, two per triangle of the vertex (an interior
        // neighbour appears twice)
        let start: Vec<usize> = tstart.iter().map(|&s| 2 * s).collect();
        let mut fill = start.clone();
        let mut nb = vec![0u32; start[n]];
        let mut tfill = tstart.clone();
        let mut vt = vec![0u32; tstart[n]];
        for (f, t) in tris.iter().enumerate() {
            for k in 0..3 {
                let a = t[k] as usize;
                for j in [t[(k + 1) % 3], t[(k + 2) % 3]] {
                    nb[fill[a]] = j;
                    fill[a] += 1;
                }
                vt[tfill[a]] = f as u32;
                tfill[a] += 1;
            }
        }
        Rings {
            start,
            nb,
            tstart,
            vt,
        }
    }
    /// Neighbours of `k` through its triangles (an interior neighbour appears twice).
    fn neighbours(&self, k: usize) -> &[u32] {
        &self.nb[self.start[k]..self.start[k + 1]]
    }
    /// Triangles with corner `k`.
    fn triangles(&self, k: usize) -> &[u32] {
        &self.vt[self.tstart[k]..self.tstart[k + 1]]
    }
}

/// The third repair, for the folds the first two left (after Freitag and Plassmann's
/// local-optimisation untangling): each corner of a folded triangle moves to the point
/// that maximises the smallest orientation-corrected area of its triangles relative to
/// their reference areas (a 3-variable linear programme, solved exactly by visiting the
/// vertices of its feasible set), within [`MAXMIN_BOX`] ring sizes of where it is; where
/// that maximum leaves room, it moves only to the nearest point of the kernel instead (the
/// second repair's projection). Passes repeat; a pass that fixes nothing adds the next ring
/// of neighbours of the corners still folded to the moved set, at most [`MAXMIN_RINGS`]
/// times. Returns the folds left.
fn maxmin_untangle(
    uvs: &[[f64; 2]],
    tris: &[[u32; 3]],
    rings: &Rings,
    orient: &Orientation,
    ring_size: &[f64],
    mapped: &mut [[f64; 2]],
) -> usize {
    let folded = |q: &[[f64; 2]], t: &[u32; 3]| tri_area2(uvs, t) * tri_area2(q, t) <= 0.0;
    let n = mapped.len().min(uvs.len());
    let (sign, refa) = (&orient.sign, &orient.refa);
    let count = |q: &[[f64; 2]]| tris.iter().filter(|t| folded(q, t)).count();
    let mut left = count(mapped);
    // a local repair: more folds than this are a flow wrong wholesale (a mirrored layout, a
    // wrong scan), which moving corners cannot mend in reasonable time; they are reported
    if left == 0 || left > MAXMIN_MAX_FOLDS.max(tris.len() / 100) {
        return left;
    }
    let mut is_active = vec![false; n];
    let mut active: Vec<usize> = Vec::new();
    for t in tris.iter().filter(|t| folded(mapped, t)) {
        for &k in t {
            if !is_active[k as usize] {
                is_active[k as usize] = true;
                active.push(k as usize);
            }
        }
    }
    let mut cons: Vec<[f64; 4]> = Vec::new();
    let mut incr: Vec<[f64; 2]> = Vec::new();
    // where the flow put each point: the repair keeps the moved ones nearest to it
    let origin = mapped.to_vec();
    let mut grown = 0usize;
    let mut stale = 0usize;
    for _ in 0..MAXMIN_PASSES {
        for i in 0..active.len() {
            let k = active[i];
            let ts = rings.triangles(k);
            if !ts.iter().any(|&g| {
                let g = g as usize;
                sign[g] * tri_area2(mapped, &tris[g]) < KERNEL_MARGIN * refa[g]
            }) && mapped[k] == origin[k]
            {
                continue;
            }
            // maximise t: every triangle keeps at least t of its reference area
            ring_rows(k, tris, rings, mapped, sign, refa, &mut cons);
            // triangles degenerate in the reference have no area to keep a share of
            cons.retain(|r| r[2] < 0.0);
            let x0 = mapped[k];
            let r = MAXMIN_BOX * ring_size[k].max(1e-9);
            cons.push([1.0, 0.0, 0.0, x0[0] - r]);
            cons.push([-1.0, 0.0, 0.0, -(x0[0] + r)]);
            cons.push([0.0, 1.0, 0.0, x0[1] - r]);
            cons.push([0.0, -1.0, 0.0, -(x0[1] + r)]);
            // the programme is solved by visiting O(m³) vertices: a corner of very high
            // valence (a fan) only gets the nearest-point step
            if cons.len() > MAXMIN_MAX_CONSTRAINTS {
                if let Some(p) = kernel_point(&cons, origin[k], &mut incr) {
                    mapped[k] = p;
                }
                continue;
            }
            let Some((x, t)) = maxmin_point(&cons) else {
                continue;
            };
            if t >= KERNEL_MARGIN {
                // room to spare: the nearest point of the kernel, if projection finds it
                if let Some(p) = kernel_point(&cons, origin[k], &mut incr) {
                    mapped[k] = p;
                    continue;
                }
            }
            mapped[k] = x;
        }
        let now = count(mapped);
        if now == 0 {
            return 0;
        }
        if now < left {
            left = now;
            stale = 0;
            continue;
        }
        stale += 1;
        if stale < MAXMIN_PATIENCE {
            continue;
        }
        if grown == MAXMIN_RINGS {
            break;
        }
        // no progress: the next ring around the corners still folded joins in
        grown += 1;
        stale = 0;
        let corners: Vec<usize> = tris
            .iter()
            .filter(|t| folded(mapped, t))
            .flat_map(|t| t.iter().map(|&k| k as usize))
            .collect();
        for k in corners {
            for &j in rings.neighbours(k) {
                if !is_active[j as usize] {
                    is_active[j as usize] = true;
                    active.push(j as usize);
                }
            }
        }
    }
    count(mapped)
}

/// Maximises t subject to `c[0]·x + c[1]·y + c[2]·t ≥ c[3]` for every row: the best vertex
/// of the feasible set (3 active constraints), or `None` if no vertex is feasible.
fn maxmin_point(cons: &[[f64; 4]]) -> Option<([f64; 2], f64)> {
    let m = cons.len();
    let mut best: Option<([f64; 2], f64)> = None;
    for i in 0..m {
        for j in i + 1..m {
            for l in j + 1..m {
                let (a, b, c) = (cons[i], cons[j], cons[l]);
                let det = a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                    + a[2] * (b[0] * c[1] - b[1] * c[0]);
                if det.abs() < 1e-30 {
                    continue;
                }
                // Cramer's rule
                let dx = a[3] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[3] * c[2] - b[2] * c[3])
                    + a[2] * (b[3] * c[1] - b[1] * c[3]);
                let dy = a[0] * (b[3] * c[2] - b[2] * c[3]) - a[3] * (b[0] * c[2] - b[2] * c[0])
                    + a[2] * (b[0] * c[3] - b[3] * c[0]);
                let dt = a[0] * (b[1] * c[3] - b[3] * c[1]) - a[1] * (b[0] * c[3] - b[3] * c[0])
                    + a[3] * (b[0] * c[1] - b[1] * c[0]);
                let (x, y, t) = (dx / det, dy / det, dt / det);
                if !(x.is_finite() && y.is_finite() && t.is_finite()) {
                    continue;
                }
                if best.is_some_and(|(_, bt)| t <= bt) {
                    continue;
                }
                let feasible = cons.iter().all(|r| {
                    let scale = r[0].abs() + r[1].abs() + r[2].abs() + r[3].abs();
                    r[0] * x + r[1] * y + r[2] * t >= r[3] - 1e-12 * scale.max(1e-300)
                });
                if feasible {
                    best = Some(([x, y], t));
                }
            }
        }
    }
    best
}

/// The point nearest `x0` where every row holds with t = [`KERNEL_MARGIN`] (Dykstra's
/// alternating projections onto the half-planes); `None` if it does not settle.
fn kernel_point(cons: &[[f64; 4]], x0: [f64; 2], incr: &mut Vec<[f64; 2]>) -> Option<[f64; 2]> {
    incr.clear();
    incr.resize(cons.len(), [0.0; 2]);
    let mut x = x0;
    for _ in 0..KERNEL_CYCLES {
        let mut moved = 0.0f64;
        for (r, p) in cons.iter().zip(incr.iter_mut()) {
            let y = [x[0] + p[0], x[1] + p[1]];
            let want = r[3] - r[2] * KERNEL_MARGIN;
            let have = r[0] * y[0] + r[1] * y[1];
            let nn = r[0] * r[0] + r[1] * r[1];
            let z = if have < want && nn > 0.0 {
                let step = (want - have) / nn;
                [y[0] + step * r[0], y[1] + step * r[1]]
            } else {
                y
            };
            *p = [y[0] - z[0], y[1] - z[1]];
            moved = moved.max((z[0] - x[0]).abs().max((z[1] - x[1]).abs()));
            x = z;
        }
        if moved < 1e-14 {
            break;
        }
    }
    let ok = cons.iter().all(|r| {
        let want = r[3] - r[2] * KERNEL_MARGIN;
        let scale = r[0].abs() + r[1].abs() + want.abs();
        r[0] * x[0] + r[1] * x[1] >= want - 1e-9 * scale
    });
    ok.then_some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The two triangles per cell of an n×n vertex grid (row-major vertices).
    fn grid_tris(n: usize) -> Vec<[u32; 3]> {
        crate::geom::mesh3::grid_tris(n, n, &[])
    }

    /// A 6×6 vertex grid over the unit square with its two triangles per cell.
    fn grid() -> (Vec<[f32; 2]>, Vec<[u32; 3]>) {
        let n = 6;
        let uvs: Vec<[f32; 2]> = (0..n * n)
            .map(|i| [(i % n) as f32 / 5.0, (i / n) as f32 / 5.0])
            .collect();
        (uvs, grid_tris(n))
    }

    #[test]
    fn untangle_removes_a_fold_and_moves_only_its_corners() {
        let (uvs, tris) = grid();
        // a smooth shift everywhere, and one interior vertex thrown past its neighbour
        let uv64: Vec<[f64; 2]> = uvs.iter().map(|p| [p[0] as f64, p[1] as f64]).collect();
        let mut mapped: Vec<[f64; 2]> = uv64.iter().map(|p| [p[0] + 0.01, p[1] - 0.02]).collect();
        let k = 2 * 6 + 2;
        mapped[k][0] += 0.35;
        let folds = |q: &[[f64; 2]]| {
            tris.iter()
                .filter(|t| tri_area2(&uv64, t) * tri_area2(q, t) <= 0.0)
                .count()
        };
        assert!(folds(&mapped) > 0);
        let before = mapped.clone();
        assert_eq!(untangle(&uvs, &tris, &mut mapped), 0);
        assert_eq!(folds(&mapped), 0);
        // the thrown vertex is back on the smooth shift; far vertices did not move
        assert!(
            (mapped[k][0] - (uv64[k][0] + 0.01)).abs() < 0.02,
            "{:?}",
            mapped[k]
        );
        for (i, (a, b)) in mapped.iter().zip(&before).enumerate() {
            let (x, y) = (i % 6, i / 6);
            if x.abs_diff(2) > 2 || y.abs_diff(2) > 2 {
                assert_eq!(a, b, "vertex {i} moved");
            }
        }
        // nothing to do on a fold-free layout
        let mut same = before.clone();
        same[k] = [uv64[k][0] + 0.01, uv64[k][1] - 0.02];
        let copy = same.clone();
        assert_eq!(untangle(&uvs, &tris, &mut same), 0);
        assert_eq!(same, copy);
    }

    #[test]
    fn maxmin_point_solves_a_small_programme() {
        // maximise t: x ≥ t, 2 − x ≥ t, y ≥ t, 4 − y ≥ t  →  t = 1 at x = 1, y in [1, 3]
        let cons = [
            [1.0, 0.0, -1.0, 0.0],
            [-1.0, 0.0, -1.0, -2.0],
            [0.0, 1.0, -1.0, 0.0],
            [0.0, -1.0, -1.0, -4.0],
        ];
        let (x, t) = maxmin_point(&cons).unwrap();
        assert!((t - 1.0).abs() < 1e-12, "{t}");
        assert!(
            (x[0] - 1.0).abs() < 1e-12 && (1.0..=3.0).contains(&x[1]),
            "{x:?}"
        );
        // x ≥ 1 + t and x ≤ −t: the best is t = −1/2 at x = 1/2
        let (x, t) = maxmin_point(&[
            [1.0, 0.0, -1.0, 1.0],
            [-1.0, 0.0, -1.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, -1.0, 0.0, -1.0],
        ])
        .unwrap();
        assert!((t + 0.5).abs() < 1e-12 && (x[0] - 0.5).abs() < 1e-12);
    }

    #[test]
    fn kernel_point_is_the_nearest_point_of_the_kernel() {
        // the triangle x ≥ 0, y ≥ 0, x + y ≤ 1 (t has no weight, so the margin is moot)
        let tri = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [-1.0, -1.0, 0.0, -1.0],
        ];
        let mut incr = Vec::new();
        let near = |p: [f64; 2], q: [f64; 2]| (p[0] - q[0]).abs() + (p[1] - q[1]).abs() < 1e-9;
        let p = kernel_point(&tri, [2.0, 2.0], &mut incr).unwrap();
        assert!(near(p, [0.5, 0.5]), "{p:?}");
        // nearest to (2, −1) is the corner (1, 0), not the first projection (2, 0) → (1.5, -0.5)…
        let p = kernel_point(&tri, [2.0, -1.0], &mut incr).unwrap();
        assert!(near(p, [1.0, 0.0]), "{p:?}");
        // a point inside stays
        let p = kernel_point(&tri, [0.2, 0.3], &mut incr).unwrap();
        assert!(near(p, [0.2, 0.3]), "{p:?}");
        // x ≥ 1 and x ≤ 0: no kernel
        assert!(kernel_point(
            &[[1.0, 0.0, 0.0, 1.0], [-1.0, 0.0, 0.0, 0.0]],
            [0.5, 0.0],
            &mut incr
        )
        .is_none());
    }

    #[test]
    fn maxmin_untangles_a_row_thrown_past_its_neighbours() {
        // 9×9 grid, spacing 1; row 4 (x = 2..6) pushed 1.6 up, past row 5: its own and row
        // 5's triangles fold, and no corner's kernel is within half a ring of it
        let n = 9usize;
        let uvs: Vec<[f64; 2]> = (0..n * n)
            .map(|i| [(i % n) as f64, (i / n) as f64])
            .collect();
        let tris = grid_tris(n);
        let mut mapped = uvs.clone();
        for x in 2..=6 {
            mapped[4 * n + x][1] += 1.6;
        }
        let folds = |q: &[[f64; 2]]| {
            tris.iter()
                .filter(|t| tri_area2(&uvs, t) * tri_area2(q, t) <= 0.0)
                .count()
        };
        assert!(folds(&mapped) > 0);
        let before = mapped.clone();
        let rings = Rings::new(n * n, &tris);
        let size: Vec<f64> = (0..n * n).map(|_| 1.2).collect();
        let orient = Orientation::new(&uvs, &tris);
        assert_eq!(
            maxmin_untangle(&uvs, &tris, &rings, &orient, &size, &mut mapped),
            0
        );
        assert_eq!(folds(&mapped), 0);
        // only vertices near the thrown row moved, and the thrown ones are now below row 5
        for (i, (a, b)) in mapped.iter().zip(&before).enumerate() {
            let (x, y) = (i % n, i / n);
            if y.abs_diff(4) > 2 || x.abs_diff(4) > 4 {
                assert_eq!(a, b, "vertex {i} moved");
            }
        }
        for x in 2..=6 {
            let y = mapped[4 * n + x][1];
            assert!(
                y < mapped[5 * n + x][1] && y > mapped[3 * n + x][1],
                "{x}: {y}"
            );
        }
    }
}
