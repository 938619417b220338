//! Following a flow over a mesh that shares the reference's layout (the proxy of the
//! registration space, [`super::proxy`]): each reference UV point p is carried to
//! p + w(p) by walking from its own triangle across neighbouring triangles, so that it lands
//! on the part of the surface it started on even where the layout overlaps itself (a
//! cylindrical unwrap folds the shoulders and ears over the head), and it crosses UV seams
//! (the back of a cylindrical unwrap, the cut between two charts) by the map that the
//! shared 3D edge gives between the two sides' UVs.
//!
//! Point location by a grid (as [`crate::uv::UvLocator`] does) answers "which triangle
//! holds this UV point", which has several answers where a layout overlaps; the walk
//! answers "where does this point of the surface go", which has one.

use super::area2_f64;
use std::collections::HashMap;

/// Barycentric slack of "inside a triangle": UV points round-tripped through texel
/// coordinates in f32 land within about 1e-7 of where they were.
pub const WALK_INSIDE_EPS: f64 = 1e-5;

/// Most triangles one walk visits before it stops where it is.
pub const WALK_MAX_STEPS: usize = 4096;

/// The usable triangles of a layout with their neighbours across mesh edges.
#[derive(Clone, Debug)]
pub struct MeshWalker {
    uvs: Vec<[f64; 2]>,
    tris: Vec<[u32; 3]>,
    uv_tris: Vec<[u32; 3]>,
    usable: Vec<bool>,
    /// Per triangle and edge (k, k+1): the usable triangle across it and the corner
    /// index there of this edge's first vertex, or `u32::MAX`.
    across: Vec<[(u32, u8); 3]>,
    /// Per UV index: a usable triangle with it as a corner (`u32::MAX` if none).
    start: Vec<u32>,
}

/// Where a walk ended.
#[derive(Clone, Copy, Debug)]
pub struct Landing {
    pub tri: u32,
    pub bary: [f64; 3],
    /// The point lies in the triangle (else the walk reached the edge of the mesh and
    /// `bary` is clamped onto it).
    pub inside: bool,
}

impl MeshWalker {
    /// The walker over the triangles `tris` (mesh vertex indices) with UV triangles
    /// `uv_tris` into `uvs`, of which those flagged `usable` are walked on.
    pub fn new(uvs: &[[f32; 2]], tris: &[[u32; 3]], uv_tris: &[[u32; 3]], usable: &[bool]) -> Self {
        let mut edges: HashMap<(u32, u32), Vec<(u32, u8)>> = HashMap::new();
        for (f, t) in tris.iter().enumerate() {
            if !usable[f] {
                continue;
            }
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                edges
                    .entry((a.min(b), a.max(b)))
                    .or_default()
                    .push((f as u32, k as u8));
            }
        }
        let mut across = vec![[(u32::MAX, 0u8); 3]; tris.len()];
        for list in edges.values() {
            // manifold edges only: on a non-manifold edge the walk stops
            if list.len() != 2 {
                continue;
            }
            let (f0, k0) = list[0];
            let (f1, k1) = list[1];
            let first = |f: u32, k: u8, v: u32| -> u8 {
                // corner index in f of vertex v, which is corner k or k+1 of f's edge k
                let t = tris[f as usize];
                if t[k as usize] == v {
                    k
                } else {
                    (k + 1) % 3
                }
            };
            let v0 = tris[f0 as usize][k0 as usize];
            across[f0 as usize][k0 as usize] = (f1, first(f1, k1, v0));
            let v1 = tris[f1 as usize][k1 as usize];
            across[f1 as usize][k1 as usize] = (f0, first(f0, k0, v1));
        }
        let mut start = vec![u32::MAX; uvs.len()];
        for (f, ut) in uv_tris.iter().enumerate() {
            if usable[f] {
                for &k in ut {
                    if start[k as usize] == u32::MAX {
                        start[k as usize] = f as u32;
                    }
                }
            }
        }
        MeshWalker {
            uvs: uvs.iter().map(|p| [p[0] as f64, p[1] as f64]).collect(),
            tris: tris.to_vec(),
            uv_tris: uv_tris.to_vec(),
            usable: usable.to_vec(),
            across,
            start,
        }
    }

    /// A usable triangle that has UV index `k` as a corner.
    pub fn start_of(&self, k: u32) -> Option<u32> {
        self.start
            .get(k as usize)
            .copied()
            .filter(|&t| t != u32::MAX)
    }

    fn bary(&self, f: usize, p: [f64; 2]) -> [f64; 3] {
        let ut = self.uv_tris[f];
        let [a, b, c] = ut.map(|k| self.uvs[k as usize]);
        let d = area2_f64(a, b, c);
        if d == 0.0 {
            return [1.0 / 3.0; 3];
        }
        let l0 = area2_f64(p, b, c) / d;
        let l1 = area2_f64(a, p, c) / d;
        [l0, l1, 1.0 - l0 - l1]
    }

    /// Walks from triangle `from` to the UV point `target` (in `from`'s UV frame).
    pub fn walk(&self, from: u32, target: [f64; 2]) -> Landing {
        let mut f = from as usize;
        let mut p = target;
        for _ in 0..WALK_MAX_STEPS {
            let l = self.bary(f, p);
            let (mut k_min, mut m) = (0, l[0]);
            for (k, &v) in l.iter().enumerate().skip(1) {
                if v < m {
                    m = v;
                    k_min = k;
                }
            }
            if m >= -WALK_INSIDE_EPS {
                return Landing {
                    tri: f as u32,
                    bary: l,
                    inside: true,
                };
            }
            // leave across the edge opposite the most negative coordinate (edge
            // (k+1, k+2) of corner k), else across the other negative one's
            let mut edges = vec![(k_min + 1) % 3];
            if let Some(o) = (0..3).find(|&k| k != k_min && l[k] < 0.0) {
                edges.push((o + 1) % 3);
            }
            let mut moved = false;
            for e in edges {
                let (g, c) = self.across[f][e];
                if g == u32::MAX {
                    continue;
                }
                let g = g as usize;
                // this edge's UVs here and in g; when they differ (a seam) carry the point
                // over by the similarity (rotation, scale, translation, or a reflection
                // where the two sides are mirrored) that maps one onto the other
                let (a0, a1) = (
                    self.uvs[self.uv_tris[f][e] as usize],
                    self.uvs[self.uv_tris[f][(e + 1) % 3] as usize],
                );
                let c = c as usize;
                // corner c of g is this edge's first vertex; find its second
                let vb = self.tris[f][(e + 1) % 3];
                let cb = (0..3)
                    .find(|&j| self.tris[g][j] == vb)
                    .unwrap_or((c + 1) % 3);
                let (b0, b1) = (
                    self.uvs[self.uv_tris[g][c] as usize],
                    self.uvs[self.uv_tris[g][cb] as usize],
                );
                if a0 != b0 || a1 != b1 {
                    let third_here = self.uvs[self.uv_tris[f][(e + 2) % 3] as usize];
                    let third_there = self.uvs[self.uv_tris[g][3 - c - cb] as usize];
                    p = carry(p, a0, a1, b0, b1, third_here, third_there);
                }
                f = g;
                moved = true;
                break;
            }
            if !moved {
                // the mesh ends here: clamp onto this triangle
                let mut c = l.map(|x| x.max(0.0));
                let s = c[0] + c[1] + c[2];
                c = if s > 0.0 {
                    c.map(|x| x / s)
                } else {
                    [1.0 / 3.0; 3]
                };
                return Landing {
                    tri: f as u32,
                    bary: c,
                    inside: false,
                };
            }
        }
        let l = self.bary(f, p).map(|x| x.clamp(0.0, 1.0));
        let s = (l[0] + l[1] + l[2]).max(1e-12);
        Landing {
            tri: f as u32,
            bary: l.map(|x| x / s),
            inside: false,
        }
    }

    /// Whether triangle `f` is walked on.
    pub fn is_usable(&self, f: usize) -> bool {
        self.usable.get(f).copied().unwrap_or(false)
    }
}

/// Carries `p` from the frame where an edge is `(a0, a1)` to the frame where it is
/// `(b0, b1)`: the similarity mapping one onto the other, reflected if the triangles'
/// third corners (`ta` beyond `a`, `tb` beyond `b`) then fall on the same side, which they
/// must not (the two triangles lie on either side of their shared edge).
fn carry(
    p: [f64; 2],
    a0: [f64; 2],
    a1: [f64; 2],
    b0: [f64; 2],
    b1: [f64; 2],
    ta: [f64; 2],
    tb: [f64; 2],
) -> [f64; 2] {
    let da = [a1[0] - a0[0], a1[1] - a0[1]];
    let db = [b1[0] - b0[0], b1[1] - b0[1]];
    let la = da[0] * da[0] + da[1] * da[1];
    if la == 0.0 {
        return [p[0] - a0[0] + b0[0], p[1] - a0[1] + b0[1]];
    }
    // complex ratio db / da: rotation and scale
    let (cr, ci) = (
        (db[0] * da[0] + db[1] * da[1]) / la,
        (db[1] * da[0] - db[0] * da[1]) / la,
    );
    let map = |q: [f64; 2], reflect: bool| -> [f64; 2] {
        let mut d = [q[0] - a0[0], q[1] - a0[1]];
        if reflect {
            // reflect about the edge line first
            let t = (d[0] * da[0] + d[1] * da[1]) / la;
            let f = [t * da[0], t * da[1]];
            d = [2.0 * f[0] - d[0], 2.0 * f[1] - d[1]];
        }
        [b0[0] + cr * d[0] - ci * d[1], b0[1] + ci * d[0] + cr * d[1]]
    };
    // ta must land on the other side of edge b from tb
    let side = |q: [f64; 2]| area2_f64(b0, b1, q);
    let reflect = side(map(ta, false)) * side(tb) > 0.0;
    map(p, reflect)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A strip of two squares [0,1]×[0,1] and [1,2]×[0,1], each split into two triangles;
    /// the second square's UVs are either continuous or cut and moved/rotated (a seam).
    fn strip(second: impl Fn([f64; 2]) -> [f64; 2]) -> MeshWalker {
        // vertices: 0 (0,0) 1 (1,0) 2 (2,0) 3 (0,1) 4 (1,1) 5 (2,1)
        let p = [
            [0.0, 0.0],
            [1.0, 0.0],
            [2.0, 0.0],
            [0.0, 1.0],
            [1.0, 1.0],
            [2.0, 1.0],
        ];
        let tris = vec![[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]];
        let mut uvs: Vec<[f32; 2]> = p
            .iter()
            .map(|q| [q[0] as f32 / 4.0, q[1] as f32 / 4.0])
            .collect();
        // the second square gets its own UV indices 6.. (1, 2, 5, 4)
        for v in [1usize, 2, 5, 4] {
            let q = second([p[v][0] / 4.0, p[v][1] / 4.0]);
            uvs.push([q[0] as f32, q[1] as f32]);
        }
        let uv_tris = vec![[0, 1, 4], [0, 4, 3], [6, 7, 8], [6, 8, 9]];
        MeshWalker::new(&uvs, &tris, &uv_tris, &[true; 4])
    }

    fn walk_to(w: &MeshWalker, target: [f64; 2]) -> Landing {
        w.walk(w.start_of(0).unwrap(), target)
    }

    #[test]
    fn walks_within_a_chart_and_stops_at_the_mesh_edge() {
        let w = strip(|q| q);
        // UV (0.45, 0.05) is in the second square, triangle 2, on a continuous layout
        let l = walk_to(&w, [0.45, 0.05]);
        assert!(l.inside);
        assert_eq!(l.tri, 2);
        // beyond the strip's end: stops in triangle 2 or 3, outside
        let l = walk_to(&w, [0.7, 0.1]);
        assert!(!l.inside);
        assert!(l.tri == 2 || l.tri == 3);
    }

    #[test]
    fn crosses_a_seam_whatever_the_other_side_is_moved_to() {
        // the second square's UVs moved by (0.5, 0.3), rotated by 90°, or mirrored: the
        // 3-D point reached by walking to (0.45, 0.05) in the first square's frame is
        // always the same: x = 1.8, y = 0.2 (in the first frame's units ×4)
        type Move = Box<dyn Fn([f64; 2]) -> [f64; 2]>;
        let cases: Vec<Move> = vec![
            Box::new(|q| [q[0] + 0.5, q[1] + 0.3]),
            Box::new(|q| [0.6 - q[1], 0.2 + q[0]]),
            Box::new(|q| [0.9 - q[0], q[1] + 0.5]),
        ];
        let p3 = [
            [0.0, 0.0],
            [1.0, 0.0],
            [2.0, 0.0],
            [0.0, 1.0],
            [1.0, 1.0],
            [2.0, 1.0],
        ];
        let tris = [[0usize, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]];
        for (i, c) in cases.iter().enumerate() {
            let w = strip(c);
            let l = walk_to(&w, [0.45, 0.05]);
            assert!(l.inside, "case {i}");
            let t = tris[l.tri as usize];
            let x: f64 = (0..3).map(|k| l.bary[k] * p3[t[k]][0]).sum();
            let y: f64 = (0..3).map(|k| l.bary[k] * p3[t[k]][1]).sum();
            assert!(
                (x - 1.8).abs() < 1e-5 && (y - 0.2).abs() < 1e-5,
                "case {i}: {x} {y}"
            );
        }
    }
}
