//! The Laplacian cotangent mesh operator of Li, Cosker and Brown.
//!
//! For vertex k with one-ring N(k) and α_kj, β_kj the angles opposite edge (k, j):
//!
//! ```text
//! δ_k = 1/A_k · Σ_j ½ (cot α_kj + cot β_kj) (w_k − w_j)
//! A_k = 1/8 · Σ_j (cot α_kj + cot β_kj) |v_k − v_j|²     (Voronoi area)
//! ```
//!
//! The flow at a vertex is the bilinear interpolation of the pixel field, so the operator
//! from pixel flow to δ is a sparse matrix `M = A⁻¹ L B` (vertices × pixels), stored by rows.
//! Where the Voronoi area is not positive (obtuse one-rings, boundary slivers) the
//! barycentric area (a third of the adjacent triangles' areas) is used instead.

use crate::error::{Error, Result};
use crate::geom::TriMesh2;
use rayon::prelude::*;

/// Cotangent weights `w_kj = ½ (cot α + cot β)` per undirected edge and the Voronoi areas.
#[derive(Clone, Debug)]
pub struct Cotan {
    /// Per vertex: (neighbour, weight), neighbours sorted.
    pub rings: Vec<Vec<(u32, f32)>>,
    /// Per vertex: the area used to normalise δ.
    pub areas: Vec<f32>,
}

/// cot of the angle at `o` in the triangle (o, a, b).
#[inline]
fn cot_at(o: [f32; 2], a: [f32; 2], b: [f32; 2]) -> f32 {
    let e1 = [a[0] - o[0], a[1] - o[1]];
    let e2 = [b[0] - o[0], b[1] - o[1]];
    let dot = e1[0] * e2[0] + e1[1] * e2[1];
    let cross = (e1[0] * e2[1] - e1[1] * e2[0]).abs();
    if cross < 1e-12 {
        0.0 // degenerate triangle: contributes nothing
    } else {
        dot / cross
    }
}

impl Cotan {
    /// Weights and areas of `mesh` at the vertex positions `pos` (the rest positions, or the
    /// positions deformed by the current flow).
    pub fn new(mesh: &TriMesh2, pos: &[[f32; 2]]) -> Self {
        let n = pos.len();
        let mut rings: Vec<Vec<(u32, f32)>> = vec![Vec::new(); n];
        let mut bary = vec![0.0f32; n];
        for t in &mesh.tris {
            let p = [pos[t[0] as usize], pos[t[1] as usize], pos[t[2] as usize]];
            let area = 0.5 * crate::geom::signed_area2(p[0], p[1], p[2]).abs();
            for k in 0..3 {
                let (i, j, o) = (t[(k + 1) % 3], t[(k + 2) % 3], t[k]);
                let c = 0.5 * cot_at(p[k], pos[i as usize], pos[j as usize]);
                rings[i as usize].push((j, c));
                rings[j as usize].push((i, c));
                bary[o as usize] += area / 3.0;
            }
        }
        let mut areas = vec![0.0f32; n];
        // each vertex by itself: in parallel
        rings
            .par_iter_mut()
            .zip(areas.par_iter_mut())
            .enumerate()
            .with_min_len(256)
            .for_each(|(k, (ring, area))| {
                ring.sort_by_key(|e| e.0);
                // merge duplicates (each interior edge appears once per adjacent triangle)
                let mut merged: Vec<(u32, f32)> = Vec::with_capacity(ring.len() / 2 + 1);
                for &(j, c) in ring.iter() {
                    match merged.last_mut() {
                        Some(last) if last.0 == j => last.1 += c,
                        _ => merged.push((j, c)),
                    }
                }
                let vk = pos[k];
                let vor: f32 = merged
                    .iter()
                    .map(|&(j, c)| {
                        let d = [vk[0] - pos[j as usize][0], vk[1] - pos[j as usize][1]];
                        // ⅛ (cot α + cot β) |d|² = ¼ w |d|²
                        0.25 * c * (d[0] * d[0] + d[1] * d[1])
                    })
                    .sum();
                *area = if vor > 1e-6 * bary[k].max(1e-12) && vor > 0.0 {
                    vor
                } else {
                    bary[k]
                };
                *ring = merged;
            });
        Cotan { rings, areas }
    }

    /// δ_k for a field given at the vertices (one component).
    pub fn delta(&self, f: &[f32]) -> Vec<f32> {
        self.rings
            .iter()
            .enumerate()
            .map(|(k, ring)| {
                let s: f32 = ring.iter().map(|&(j, c)| c * (f[k] - f[j as usize])).sum();
                if self.areas[k] > 0.0 {
                    s / self.areas[k]
                } else {
                    0.0
                }
            })
            .collect()
    }
}

/// The sparse operator `M = A⁻¹ L B` from a pixel field to δ at the vertices, for one
/// pyramid level. Row k lists (pixel index, coefficient).
#[derive(Clone, Debug)]
pub struct MeshOperator {
    pub width: usize,
    pub height: usize,
    pub row_start: Vec<u32>,
    pub cols: Vec<u32>,
    pub vals: Vec<f32>,
    /// Area of each vertex row (used as the energy weight of that row).
    pub areas: Vec<f32>,
    /// Vertices that have a one-ring (isolated vertices get an empty row).
    pub active: Vec<bool>,
    /// The distinct pixels that any row touches, sorted.
    pub support: Vec<u32>,
}

pub use crate::image::bilinear_stencil;

impl MeshOperator {
    /// Builds the operator for `mesh` laid on a `width × height` image. Weights are taken at
    /// `weight_pos` (rest or deformed vertex positions); the bilinear interpolation uses the
    /// rest positions `mesh.verts` (where the vertices sit on the reference image).
    pub fn new(
        mesh: &TriMesh2,
        weight_pos: &[[f32; 2]],
        width: usize,
        height: usize,
    ) -> Result<Self> {
        if width < 2 || height < 2 {
            return Err(Error::invalid(
                "mesh operator needs an image of at least 2×2",
            ));
        }
        let cot = Cotan::new(mesh, weight_pos);
        let n = mesh.verts.len();
        let stencils: Vec<[(u32, f32); 4]> = mesh
            .verts
            .iter()
            .map(|p| bilinear_stencil(p[0], p[1], width, height))
            .collect();
        // each row's entries by itself (in parallel, in chunks of rows), then concatenated
        let chunks: Vec<(Vec<u32>, Vec<f32>, Vec<u32>)> = (0..n)
            .into_par_iter()
            .chunks(256)
            .map(|ks| {
                let (mut cols, mut vals, mut ends) = (Vec::new(), Vec::new(), Vec::new());
                let mut scratch: Vec<(u32, f32)> = Vec::new();
                for k in ks {
                    let ring = &cot.rings[k];
                    let a = cot.areas[k];
                    if !ring.is_empty() && a > 0.0 {
                        scratch.clear();
                        let wsum: f32 = ring.iter().map(|e| e.1).sum();
                        for &(p, b) in &stencils[k] {
                            scratch.push((p, wsum * b / a));
                        }
                        for &(j, c) in ring {
                            for &(p, b) in &stencils[j as usize] {
                                scratch.push((p, -c * b / a));
                            }
                        }
                        scratch.sort_by_key(|e| e.0);
                        let mut last: Option<u32> = None;
                        for &(p, v) in &scratch {
                            if last == Some(p) {
                                *vals.last_mut().unwrap() += v;
                            } else {
                                cols.push(p);
                                vals.push(v);
                                last = Some(p);
                            }
                        }
                    }
                    ends.push(cols.len() as u32);
                }
                (cols, vals, ends)
            })
            .collect();
        let total: usize = chunks.iter().map(|c| c.0.len()).sum();
        let mut row_start = Vec::with_capacity(n + 1);
        let mut cols = Vec::with_capacity(total);
        let mut vals = Vec::with_capacity(total);
        row_start.push(0u32);
        for (c, v, ends) in chunks {
            let base = cols.len() as u32;
            row_start.extend(ends.iter().map(|e| base + e));
            cols.extend_from_slice(&c);
            vals.extend_from_slice(&v);
        }
        let active: Vec<bool> = (0..n)
            .map(|k| !cot.rings[k].is_empty() && cot.areas[k] > 0.0)
            .collect();
        // the sorted distinct columns, from a bit per pixel (a sort of the columns was 11M of
        // the 27M instructions of a 3 185-vertex operator)
        let mut bits = vec![0u64; (width * height).div_ceil(64)];
        for &c in &cols {
            bits[c as usize / 64] |= 1 << (c % 64);
        }
        let mut support = Vec::with_capacity(cols.len() / 2);
        for (i, &word) in bits.iter().enumerate() {
            let mut b = word;
            while b != 0 {
                support.push((i * 64) as u32 + b.trailing_zeros());
                b &= b - 1;
            }
        }
        Ok(MeshOperator {
            support,
            width,
            height,
            row_start,
            cols,
            vals,
            areas: cot.areas,
            active,
        })
    }

    /// Number of vertex rows.
    pub fn rows(&self) -> usize {
        self.row_start.len() - 1
    }

    /// Row k as (pixel, coefficient) slices.
    #[inline]
    pub fn row(&self, k: usize) -> (&[u32], &[f32]) {
        let (a, b) = (self.row_start[k] as usize, self.row_start[k + 1] as usize);
        (&self.cols[a..b], &self.vals[a..b])
    }

    /// `(M f)_k` for a pixel field `f`.
    #[inline]
    pub fn apply_row(&self, k: usize, f: &[f32]) -> f32 {
        let (c, v) = self.row(k);
        c.iter().zip(v).map(|(&p, &x)| x * f[p as usize]).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jittered_grid() -> TriMesh2 {
        let mut m = TriMesh2::regular_grid(61, 51, 10.0);
        // move interior vertices irregularly, keeping triangles valid
        for (i, p) in m.verts.iter_mut().enumerate() {
            if p[0] > 0.0 && p[0] < 60.0 && p[1] > 0.0 && p[1] < 50.0 {
                p[0] += 2.5 * ((i as f32) * 1.7).sin();
                p[1] += 2.0 * ((i as f32) * 2.3).cos();
            }
        }
        m
    }

    #[test]
    fn cotan_laplacian_of_affine_field_vanishes_at_interior_vertices() {
        let m = jittered_grid();
        let cot = Cotan::new(&m, &m.verts);
        let f: Vec<f32> = m
            .verts
            .iter()
            .map(|p| 0.3 * p[0] - 0.7 * p[1] + 2.0)
            .collect();
        let d = cot.delta(&f);
        for (k, p) in m.verts.iter().enumerate() {
            let interior = p[0] > 0.0 && p[0] < 60.0 && p[1] > 0.0 && p[1] < 50.0;
            if interior {
                assert!(d[k].abs() < 1e-4, "vertex {k}: {}", d[k]);
            }
        }
        // and of a quadratic it does not
        let q: Vec<f32> = m.verts.iter().map(|p| 0.01 * p[0] * p[0]).collect();
        let dq = cot.delta(&q);
        assert!(dq.iter().any(|v| v.abs() > 1e-3));
    }

    #[test]
    fn operator_on_pixels_annihilates_affine_pixel_fields() {
        let m = jittered_grid();
        let op = MeshOperator::new(&m, &m.verts, 61, 51).unwrap();
        let f: Vec<f32> = (0..61 * 51)
            .map(|i| 0.2 * (i % 61) as f32 + 0.1 * (i / 61) as f32)
            .collect();
        for (k, p) in m.verts.iter().enumerate() {
            if p[0] > 0.0 && p[0] < 60.0 && p[1] > 0.0 && p[1] < 50.0 {
                assert!(op.apply_row(k, &f).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn hand_computed_value_on_a_tiny_irregular_mesh() {
        // Centre vertex 0 at the origin, ring 1 (2,0), 2 (0,1), 3 (-1,0), 4 (0,-2).
        let m = TriMesh2::new(
            vec![[0.0, 0.0], [2.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -2.0]],
            vec![[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]],
        )
        .unwrap();
        let cot = Cotan::new(&m, &m.verts);
        // All angles at the centre are right angles, so cot at the centre = 0.
        // Edge (0,1): opposite angles at 2 (tri 0,1,2) and at 4 (tri 0,4,1).
        //   at 2: vectors (0,-1),(2,-1): cot = 1/2; at 4: (0,2),(2,2): cot = 4/4 = 1.
        //   w01 = ½(½ + 1) = 0.75
        // Edge (0,2): at 1: (-2,0),(-2,1): cot = 4/2 = 2; at 3: (1,0),(1,1): cot = 1. w02 = 1.5
        // Edge (0,3): at 2: (0,-1),(-1,-1): cot = 1; at 4: (0,2),(-1,2): cot = 4/2 = 2. w03 = 1.5
        // Edge (0,4): at 3: (1,0),(1,-2): cot = 1/2; at 1: (-2,0),(-2,-2): cot = 1. w04 = 0.75
        let w: Vec<(u32, f32)> = cot.rings[0].clone();
        let want = [(1, 0.75), (2, 1.5), (3, 1.5), (4, 0.75)];
        for ((j, c), (wj, wc)) in w.iter().zip(want) {
            assert_eq!(*j, wj);
            assert!((c - wc).abs() < 1e-5, "edge 0-{j}: {c} vs {wc}");
        }
        // Voronoi area: ¼ Σ w |d|² = ¼ (0.75·4 + 1.5·1 + 1.5·1 + 0.75·4) = 2.25
        assert!((cot.areas[0] - 2.25).abs() < 1e-5);
        // f = x²: δ_0 = (1/A) Σ w (f0 − fj) = (0.75·(0−4) + 1.5·0 + 1.5·(0−1) + 0)/2.25 = −2
        let f: Vec<f32> = m.verts.iter().map(|p| p[0] * p[0]).collect();
        assert!((cot.delta(&f)[0] + 2.0).abs() < 1e-5);
    }
}
