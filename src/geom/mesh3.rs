//! 3-D triangle meshes in `world` space: a borrowed, validated view, normals, areas,
//! edges, welding by position and boundary edges.

use crate::error::{Error, Result};
use std::collections::HashMap;

/// A borrowed 3-D triangle mesh: positions and triangles (indices into `positions`).
#[derive(Clone, Copy, Debug)]
pub struct MeshRef<'a> {
    pub positions: &'a [[f32; 3]],
    pub tris: &'a [[u32; 3]],
}

impl<'a> MeshRef<'a> {
    /// A validated view: every index in range, every position finite, at least one
    /// triangle. Degenerate triangles (repeated indices, zero area) are allowed; the
    /// functions that use a mesh skip them.
    pub fn new(positions: &'a [[f32; 3]], tris: &'a [[u32; 3]]) -> Result<Self> {
        if tris.is_empty() {
            return Err(Error::invalid("3-D mesh has no triangles"));
        }
        if let Some(i) = positions
            .iter()
            .position(|p| p.iter().any(|c| !c.is_finite()))
        {
            return Err(Error::invalid(format!(
                "3-D mesh vertex {i} is not finite {:?}",
                positions[i]
            )));
        }
        let n = positions.len() as u64;
        if let Some(f) = tris.iter().position(|t| t.iter().any(|&i| i as u64 >= n)) {
            return Err(Error::invalid(format!(
                "3-D mesh triangle {f} has a vertex index out of range (mesh has {n} vertices)"
            )));
        }
        Ok(MeshRef { positions, tris })
    }

    /// The positions of triangle `f`'s corners.
    #[inline]
    pub fn corners(&self, f: usize) -> [[f32; 3]; 3] {
        self.tris[f].map(|k| self.positions[k as usize])
    }
}

#[inline]
pub(crate) fn sub(a: [f32; 3], b: [f32; 3]) -> [f64; 3] {
    [
        a[0] as f64 - b[0] as f64,
        a[1] as f64 - b[1] as f64,
        a[2] as f64 - b[2] as f64,
    ]
}

#[inline]
pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[inline]
pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
pub(crate) fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

#[inline]
pub(crate) fn dot32(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Twice the area vector of triangle (a, b, c): `(b − a) × (c − a)`.
#[inline]
pub fn area_vector2(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> [f64; 3] {
    cross(sub(b, a), sub(c, a))
}

/// Whether a triangle can carry a normal: three distinct indices and a non-zero area
/// (relative to its squared longest edge, so that slivers of any size count alike).
#[inline]
pub fn is_proper(t: [u32; 3], p: [[f32; 3]; 3]) -> bool {
    if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
        return false;
    }
    let a2 = norm(area_vector2(p[0], p[1], p[2]));
    let l2 = dot(sub(p[1], p[0]), sub(p[1], p[0]))
        .max(dot(sub(p[2], p[1]), sub(p[2], p[1])))
        .max(dot(sub(p[0], p[2]), sub(p[0], p[2])));
    a2 > 1e-9 * l2 && a2.is_finite()
}

/// Per-vertex unit normals: the area-weighted sum of the normals of the proper triangles
/// around each vertex, summed over all vertices at the same position (`weld`), so that
/// vertices split along a texture seam get the same normal. Isolated vertices get zero.
pub fn vertex_normals(mesh: MeshRef, weld: &[u32]) -> Vec<[f32; 3]> {
    let mut acc = vec![[0.0f64; 3]; mesh.positions.len()];
    for (f, t) in mesh.tris.iter().enumerate() {
        let p = mesh.corners(f);
        if !is_proper(*t, p) {
            continue;
        }
        let n = area_vector2(p[0], p[1], p[2]);
        for &k in t {
            let a = &mut acc[weld[k as usize] as usize];
            for c in 0..3 {
                a[c] += n[c];
            }
        }
    }
    (0..mesh.positions.len())
        .map(|i| {
            let a = acc[weld[i] as usize];
            let l = norm(a);
            if l > 0.0 {
                [(a[0] / l) as f32, (a[1] / l) as f32, (a[2] / l) as f32]
            } else {
                [0.0; 3]
            }
        })
        .collect()
}

/// Per vertex, the lowest index of a vertex at exactly the same position (OBJ and glTF
/// files split vertices along texture seams; the surface is still one piece there).
pub fn weld_by_position(positions: &[[f32; 3]]) -> Vec<u32> {
    let mut first: HashMap<[u32; 3], u32> = HashMap::with_capacity(positions.len());
    positions
        .iter()
        .enumerate()
        .map(|(i, p)| {
            // +0.0 and -0.0 are the same position
            let key = p.map(|c| if c == 0.0 { 0 } else { c.to_bits() });
            *first.entry(key).or_insert(i as u32)
        })
        .collect()
}

/// The undirected edges of the proper triangles (each once, `[lo, hi]`, sorted), with the
/// number of proper triangles that use each.
pub fn edges_with_counts(mesh: MeshRef) -> Vec<([u32; 2], u32)> {
    let mut e: Vec<[u32; 2]> = Vec::with_capacity(mesh.tris.len() * 3);
    for (f, t) in mesh.tris.iter().enumerate() {
        if !is_proper(*t, mesh.corners(f)) {
            continue;
        }
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            e.push([a.min(b), a.max(b)]);
        }
    }
    e.sort_unstable();
    let mut out: Vec<([u32; 2], u32)> = Vec::with_capacity(e.len() / 2 + 1);
    for x in e {
        match out.last_mut() {
            Some((y, c)) if *y == x => *c += 1,
            _ => out.push((x, 1)),
        }
    }
    out
}

/// Boundary flags of a mesh whose vertices are welded by `weld`: per triangle, bit `k` set
/// when the edge opposite corner `k` is used by exactly one proper triangle (a hole or the
/// rim; non-manifold edges, used by three or more, are boundaries too); and per vertex
/// whether it lies on such an edge.
pub fn boundary_flags(mesh: MeshRef, weld: &[u32]) -> (Vec<u8>, Vec<bool>) {
    let w = |k: u32| weld[k as usize];
    let welded: Vec<[u32; 3]> = mesh.tris.iter().map(|t| t.map(w)).collect();
    // every proper triangle's edges by their welded ends, sorted: an edge is a run of
    // equal keys, a boundary where the run is not two long
    let mut e: Vec<(u64, u32)> = Vec::with_capacity(mesh.tris.len() * 3);
    for (f, t) in welded.iter().enumerate() {
        if !is_proper(*t, mesh.corners(f)) {
            continue;
        }
        for k in 0..3 {
            let (a, b) = (t[(k + 1) % 3], t[(k + 2) % 3]);
            let key = ((a.min(b) as u64) << 32) | a.max(b) as u64;
            e.push((key, (3 * f + k) as u32));
        }
    }
    e.sort_unstable_by_key(|x| x.0);
    let mut tri_flags = vec![0u8; mesh.tris.len()];
    let mut vert = vec![false; mesh.positions.len()];
    for run in e.chunk_by(|x, y| x.0 == y.0) {
        if run.len() == 2 {
            continue;
        }
        let key = run[0].0;
        vert[(key >> 32) as usize] = true;
        vert[(key & 0xffff_ffff) as usize] = true;
        for &(_, c) in run {
            tri_flags[(c / 3) as usize] |= 1 << (c % 3);
        }
    }
    // the flags were set on the welded representatives; copy them to every vertex
    for i in 0..vert.len() {
        vert[i] = vert[weld[i] as usize];
    }
    (tri_flags, vert)
}

/// The area of each vertex's share of its proper triangles (a third of each), and the
/// total area.
pub fn vertex_areas(mesh: MeshRef) -> (Vec<f64>, f64) {
    let mut a = vec![0.0; mesh.positions.len()];
    let mut total = 0.0;
    for (f, t) in mesh.tris.iter().enumerate() {
        let p = mesh.corners(f);
        if !is_proper(*t, p) {
            continue;
        }
        let area = 0.5 * norm(area_vector2(p[0], p[1], p[2]));
        total += area;
        for &k in t {
            a[k as usize] += area / 3.0;
        }
    }
    (a, total)
}

/// The axis-aligned bounding box `(lo, hi)` of some points.
pub fn bounds(points: &[[f32; 3]]) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for c in 0..3 {
            lo[c] = lo[c].min(p[c] as f64);
            hi[c] = hi[c].max(p[c] as f64);
        }
    }
    (lo, hi)
}

/// The length of the bounding box diagonal of the vertices used by some triangle.
pub fn used_diagonal(mesh: MeshRef) -> f64 {
    let mut used = vec![false; mesh.positions.len()];
    for t in mesh.tris {
        for &k in t {
            used[k as usize] = true;
        }
    }
    let pts: Vec<[f32; 3]> = mesh
        .positions
        .iter()
        .zip(&used)
        .filter(|(_, u)| **u)
        .map(|(p, _)| *p)
        .collect();
    let (lo, hi) = bounds(&pts);
    norm([hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]])
}

/// For tests: the triangles of a grid of `nx × ny` vertices (row-major), two per cell,
/// split along the diagonal from the cell's first corner (`[a, a+1, a+nx+1]` and
/// `[a, a+nx+1, a+nx]`), without the cells `(x, y)` listed in `holes`.
#[cfg(test)]
pub(crate) fn grid_tris(nx: usize, ny: usize, holes: &[(usize, usize)]) -> Vec<[u32; 3]> {
    let mut t = Vec::new();
    for y in 0..ny.saturating_sub(1) {
        for x in 0..nx.saturating_sub(1) {
            if holes.contains(&(x, y)) {
                continue;
            }
            let a = (y * nx + x) as u32;
            let n = nx as u32;
            t.push([a, a + 1, a + n + 1]);
            t.push([a, a + n + 1, a + n]);
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit square of two triangles, its vertices split along the diagonal (as a
    /// texture seam would) into 6.
    fn split_square() -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let p = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
        ];
        (p, vec![[0, 1, 2], [3, 4, 5]])
    }

    #[test]
    fn welded_seam_is_not_a_boundary() {
        let (p, t) = split_square();
        let m = MeshRef::new(&p, &t).unwrap();
        let weld = weld_by_position(&p);
        assert_eq!(weld, vec![0, 1, 2, 0, 2, 5]);
        let (tf, vf) = boundary_flags(m, &weld);
        // triangle 0: edges (1,2) opposite corner 0 and (0,1) opposite corner 2 are rim;
        // the diagonal (2,0), opposite corner 1, is shared
        assert_eq!(tf[0], 0b101);
        assert_eq!(tf[1], 0b011);
        assert!(vf.iter().all(|b| *b));
        let n = vertex_normals(m, &weld);
        assert!(n.iter().all(|v| (v[2] - 1.0).abs() < 1e-6));
        // without welding the diagonal is a boundary of both halves
        let id: Vec<u32> = (0..6).collect();
        let (tf, _) = boundary_flags(m, &id);
        assert_eq!(tf, vec![0b111, 0b111]);
    }

    #[test]
    fn a_closed_surface_has_no_boundary_and_a_third_user_makes_one() {
        let p = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.5, -1.0, -1.0],
        ];
        let tet = vec![[0, 1, 2], [0, 3, 1], [1, 3, 2], [2, 3, 0]];
        let weld = weld_by_position(&p);
        let (tf, vf) = boundary_flags(MeshRef::new(&p, &tet).unwrap(), &weld);
        assert_eq!(tf, vec![0; 4]);
        assert!(vf.iter().all(|b| !b));
        // a fin on edge (0, 1): that edge has three users, a boundary of each; the fin's
        // other edges have one
        let mut fin = tet.clone();
        fin.push([0, 1, 4]);
        let (tf, vf) = boundary_flags(MeshRef::new(&p, &fin).unwrap(), &weld);
        assert_eq!(tf, vec![0b100, 0b010, 0, 0, 0b111]);
        assert_eq!(vf, vec![true, true, false, false, true]);
    }

    #[test]
    fn degenerate_triangles_are_skipped() {
        let p = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [2.0, 0.0, 0.0],
        ];
        let t = vec![[0, 1, 2], [0, 1, 3], [1, 1, 2]];
        let m = MeshRef::new(&p, &t).unwrap();
        let (a, total) = vertex_areas(m);
        assert!((total - 0.5).abs() < 1e-12 && a[3] == 0.0);
        assert_eq!(edges_with_counts(m).len(), 3);
        assert!(MeshRef::new(&p, &[[0, 1, 4]]).is_err());
        assert!(MeshRef::new(&[[f32::NAN; 3]; 3], &[[0, 1, 2]]).is_err());
    }
}
