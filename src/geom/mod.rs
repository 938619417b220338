//! Shared geometry, the lowest floor with `error`: 2-D triangle meshes in texel
//! coordinates and barycentric coordinates (here); 3-D meshes (`mesh3`), closest points on
//! a surface (`surface`), similarity transforms and their Umeyama fit (`similarity`),
//! rigid / similarity ICP (`icp`) and the non-rigid fit of a mesh to a surface (`nricp`).

pub mod icp;
pub mod mesh3;
pub mod nricp;
pub mod similarity;
pub(crate) mod sparse;
pub mod surface;

pub use icp::{align_rigid, RigidFit, RigidParams};
pub use mesh3::MeshRef;
pub use nricp::{fit_nonrigid, Correspondence, NonRigidFit, NonRigidMethod, NonRigidParams};
pub use similarity::{fit_similarity, umeyama, Similarity};
pub use surface::{Hit, Surface};

use crate::error::{Error, Result};

/// A 2-D triangle mesh. Vertex positions are in `texel` coordinates of some image
/// (x right, y down, pixel centres at integers) unless a function says otherwise.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriMesh2 {
    pub verts: Vec<[f32; 2]>,
    pub tris: Vec<[u32; 3]>,
}

impl TriMesh2 {
    /// A mesh from parts, validated: indices in range, finite coordinates, at least one
    /// triangle.
    pub fn new(verts: Vec<[f32; 2]>, tris: Vec<[u32; 3]>) -> Result<Self> {
        if tris.is_empty() {
            return Err(Error::invalid("2-D mesh has no triangles"));
        }
        if let Some(i) = verts
            .iter()
            .position(|p| !p[0].is_finite() || !p[1].is_finite())
        {
            return Err(Error::invalid(format!("2-D mesh vertex {i} is not finite")));
        }
        let n = verts.len() as u32;
        if let Some(f) = tris.iter().position(|t| t.iter().any(|&i| i >= n)) {
            return Err(Error::invalid(format!(
                "2-D mesh triangle {f} has a vertex index out of range (mesh has {n} vertices)"
            )));
        }
        Ok(TriMesh2 { verts, tris })
    }

    /// A regular grid over a `width × height` image with vertex spacing `spacing` pixels,
    /// each square split along alternating diagonals so that every interior vertex has six
    /// neighbours. The last row and column of vertices sit on the image border.
    pub fn regular_grid(width: usize, height: usize, spacing: f32) -> Self {
        let nx = (((width.max(2) - 1) as f32 / spacing).round() as usize).max(1);
        let ny = (((height.max(2) - 1) as f32 / spacing).round() as usize).max(1);
        let sx = (width.max(2) - 1) as f32 / nx as f32;
        let sy = (height.max(2) - 1) as f32 / ny as f32;
        let mut verts = Vec::with_capacity((nx + 1) * (ny + 1));
        for j in 0..=ny {
            for i in 0..=nx {
                verts.push([i as f32 * sx, j as f32 * sy]);
            }
        }
        let id = |i: usize, j: usize| (j * (nx + 1) + i) as u32;
        let mut tris = Vec::with_capacity(nx * ny * 2);
        for j in 0..ny {
            for i in 0..nx {
                let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i, j + 1), id(i + 1, j + 1));
                // One diagonal direction everywhere gives valence 6 at interior vertices.
                tris.push([a, b, d]);
                tris.push([a, d, c]);
            }
        }
        TriMesh2 { verts, tris }
    }

    /// The same mesh with every coordinate multiplied by `s`.
    pub fn scaled(&self, sx: f32, sy: f32) -> Self {
        TriMesh2 {
            verts: self.verts.iter().map(|p| [p[0] * sx, p[1] * sy]).collect(),
            tris: self.tris.clone(),
        }
    }
}

/// Twice the signed area of triangle (a, b, c); positive when counter-clockwise in a
/// y-up frame (clockwise on screen with y down).
#[inline]
pub fn signed_area2(a: [f32; 2], b: [f32; 2], c: [f32; 2]) -> f32 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Barycentric coordinates of `p` in triangle (a, b, c), or `None` for a degenerate triangle.
#[inline]
pub fn barycentric(p: [f32; 2], a: [f32; 2], b: [f32; 2], c: [f32; 2]) -> Option<[f32; 3]> {
    let d = signed_area2(a, b, c);
    if d.abs() < 1e-12 {
        return None;
    }
    let l1 = signed_area2(p, b, c) / d;
    let l2 = signed_area2(a, p, c) / d;
    Some([l1, l2, 1.0 - l1 - l2])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_interior_vertices_have_six_neighbours() {
        let m = TriMesh2::regular_grid(51, 41, 10.0);
        assert_eq!(m.verts.len(), 6 * 5);
        let mut nb = vec![std::collections::BTreeSet::new(); m.verts.len()];
        for t in &m.tris {
            for k in 0..3 {
                nb[t[k] as usize].insert(t[(k + 1) % 3]);
                nb[t[k] as usize].insert(t[(k + 2) % 3]);
            }
        }
        let id = |i: usize, j: usize| j * 6 + i;
        for j in 1..4 {
            for i in 1..5 {
                assert_eq!(nb[id(i, j)].len(), 6);
            }
        }
        assert_eq!(m.verts.last().unwrap(), &[50.0, 40.0]);
    }

    #[test]
    fn barycentric_reconstructs_point() {
        let (a, b, c) = ([0.0, 0.0], [4.0, 0.0], [0.0, 2.0]);
        let p = [1.0, 0.5];
        let l = barycentric(p, a, b, c).unwrap();
        let q = [
            l[0] * a[0] + l[1] * b[0] + l[2] * c[0],
            l[0] * a[1] + l[1] * b[1] + l[2] * c[1],
        ];
        assert!((q[0] - p[0]).abs() < 1e-6 && (q[1] - p[1]).abs() < 1e-6);
        assert!(barycentric(p, a, a, c).is_none());
    }

    #[test]
    fn validation_rejects_bad_indices_and_nan() {
        assert!(TriMesh2::new(vec![[0.0, 0.0]; 3], vec![[0, 1, 3]]).is_err());
        assert!(TriMesh2::new(vec![[f32::NAN, 0.0]; 3], vec![[0, 1, 2]]).is_err());
        assert!(TriMesh2::new(vec![[0.0, 0.0]; 3], vec![]).is_err());
    }
}
