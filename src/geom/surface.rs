//! Closest-point queries on a 3-D triangle surface (parry3d's BVH over its proper
//! triangles), with the smooth normal at the closest point and whether that point lies on
//! the surface's boundary (a hole or the rim).

use super::mesh3::{self, MeshRef};
use crate::error::{Error, Result};
use crate::mesh::Scan;
use parry3d::math::Vector;
use parry3d::query::PointQueryWithLocation;

/// Barycentric coordinates below this count as zero when deciding whether a closest
/// point lies on an edge or a vertex (parry clamps them to exactly 0 there).
const ON_EDGE_BARY: f32 = 1e-5;

/// The closest point of a [`Surface`] to a query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// The triangle (index in the input mesh).
    pub tri: u32,
    /// Barycentric coordinates in that triangle.
    pub bary: [f32; 3],
    /// The closest point.
    pub point: [f32; 3],
    /// Distance from the query point.
    pub distance: f32,
    /// Unit normal there: the vertex normals interpolated (the face normal where they
    /// cancel).
    pub normal: [f32; 3],
    /// Whether the closest point lies on a boundary edge or vertex: the query point is
    /// beyond a hole or the rim of the surface, and the hit is no counterpart of it.
    pub on_boundary: bool,
}

/// Closest-point queries on a triangle surface (a scan's, or any mesh's).
pub struct Surface {
    /// Bounding box of the vertices.
    lo: [f64; 3],
    hi: [f64; 3],
    mesh: parry3d::shape::TriMesh,
    /// Index in the input of each triangle of `mesh`.
    tri_of: Vec<u32>,
    /// Index in `mesh` of each input triangle (`u32::MAX` for one left out).
    part_of: Vec<u32>,
    /// Per triangle of `mesh`, bit k set when the edge opposite corner k is a boundary.
    boundary_edges: Vec<u8>,
    /// Per input vertex, whether it lies on a boundary edge.
    boundary_vertex: Vec<bool>,
    /// Per input vertex, its unit normal (welded by position across texture seams).
    normals: Vec<[f32; 3]>,
    /// Per triangle of `mesh`, its unit normal.
    face_normals: Vec<[f32; 3]>,
    positions: Vec<[f32; 3]>,
    tris: Vec<[u32; 3]>,
    /// Per input vertex, the lowest index at the same position.
    weld: Vec<u32>,
    area: f64,
}

impl Surface {
    /// The surface of a scan.
    pub fn new(scan: &Scan) -> std::result::Result<Surface, String> {
        let m = MeshRef::new(scan.positions(), scan.tris()).map_err(|e| e.to_string())?;
        Surface::from_mesh(m).map_err(|e| e.to_string())
    }

    /// The surface of any triangle mesh. Triangles of zero area are skipped; vertices at
    /// the same position are one surface point (texture seams are not boundaries).
    ///
    /// Errors: no triangle of non-zero area.
    pub fn from_mesh(m: MeshRef) -> Result<Surface> {
        let mut tris = Vec::new();
        let mut tri_of = Vec::new();
        for (i, t) in m.tris.iter().enumerate() {
            if mesh3::is_proper(*t, m.corners(i)) {
                tris.push(*t);
                tri_of.push(i as u32);
            }
        }
        if tris.is_empty() {
            return Err(Error::invalid(
                "the mesh has no triangle of non-zero area to snap to",
            ));
        }
        let mut part_of = vec![u32::MAX; m.tris.len()];
        for (k, &f) in tri_of.iter().enumerate() {
            part_of[f as usize] = k as u32;
        }
        let weld = mesh3::weld_by_position(m.positions);
        let normals = mesh3::vertex_normals(m, &weld);
        let (all_edges, boundary_vertex) = mesh3::boundary_flags(m, &weld);
        let boundary_edges = tri_of.iter().map(|&f| all_edges[f as usize]).collect();
        let face_normals = unit_face_normals(&tris, m.positions);
        let (_, area) = mesh3::vertex_areas(m);
        let (lo, hi) = mesh3::bounds(m.positions);
        let verts: Vec<Vector> = m
            .positions
            .iter()
            .map(|p| Vector::new(p[0], p[1], p[2]))
            .collect();
        let mesh = parry3d::shape::TriMesh::new(verts, tris)
            .map_err(|e| Error::invalid(format!("cannot index the surface: {e}")))?;
        Ok(Surface {
            lo,
            hi,
            mesh,
            tri_of,
            part_of,
            boundary_edges,
            boundary_vertex,
            normals,
            face_normals,
            positions: m.positions.to_vec(),
            tris: m.tris.to_vec(),
            weld,
            area,
        })
    }

    /// Moves the vertices (same count, same triangles), as a deforming mesh does: the BVH
    /// is refitted, the normals and the bounding box recomputed; the boundary flags and the
    /// set of triangles stay those of the first positions.
    ///
    /// Errors: a different vertex count or a non-finite position.
    pub fn set_positions(&mut self, positions: &[[f32; 3]]) -> Result<()> {
        if positions.len() != self.positions.len() {
            return Err(Error::invalid(format!(
                "surface has {} vertices, {} positions given",
                self.positions.len(),
                positions.len()
            )));
        }
        if let Some(i) = positions
            .iter()
            .position(|p| p.iter().any(|c| !c.is_finite()))
        {
            return Err(Error::invalid(format!("surface vertex {i} is not finite")));
        }
        self.positions.copy_from_slice(positions);
        let verts: Vec<Vector> = positions
            .iter()
            .map(|p| Vector::new(p[0], p[1], p[2]))
            .collect();
        self.mesh.set_vertices(&verts);
        let m = MeshRef {
            positions: &self.positions,
            tris: &self.tris,
        };
        self.normals = mesh3::vertex_normals(m, &self.weld);
        self.face_normals = unit_face_normals(self.mesh.indices(), positions);
        (self.lo, self.hi) = mesh3::bounds(positions);
        Ok(())
    }

    /// The mesh the surface was built from (all of its triangles).
    pub fn mesh(&self) -> MeshRef<'_> {
        MeshRef {
            positions: &self.positions,
            tris: &self.tris,
        }
    }

    /// The unit normal of every input vertex (zero for isolated vertices).
    pub fn vertex_normals(&self) -> &[[f32; 3]] {
        &self.normals
    }

    /// Whether each input vertex lies on a boundary edge (a hole or the rim).
    pub fn boundary_vertices(&self) -> &[bool] {
        &self.boundary_vertex
    }

    /// The total area of the proper triangles.
    pub fn area(&self) -> f64 {
        self.area
    }

    /// The bounding box of the vertices.
    pub fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        (self.lo, self.hi)
    }

    /// The length of the bounding box diagonal.
    pub fn diagonal(&self) -> f64 {
        (0..3)
            .map(|c| (self.hi[c] - self.lo[c]).powi(2))
            .sum::<f64>()
            .sqrt()
    }

    /// Distance from `p` to the vertices' bounding box (a lower bound of the distance to
    /// the surface).
    pub fn box_distance(&self, p: [f64; 3]) -> f64 {
        (0..3)
            .map(|c| (self.lo[c] - p[c]).max(p[c] - self.hi[c]).max(0.0).powi(2))
            .sum::<f64>()
            .sqrt()
    }

    /// Closest triangle (input index), barycentric coordinates and distance.
    pub fn closest(&self, p: [f64; 3]) -> (usize, [f64; 3], f64) {
        let q = Vector::new(p[0] as f32, p[1] as f32, p[2] as f32);
        let (proj, (fid, loc)) = self.mesh.project_local_point_and_get_location(q, false);
        let fid = fid as usize;
        let b = loc.barycentric_coordinates().unwrap_or([1.0 / 3.0; 3]);
        let d = (proj.point - q).length() as f64;
        (
            self.tri_of[fid % self.tri_of.len()] as usize,
            [b[0] as f64, b[1] as f64, b[2] as f64],
            d,
        )
    }

    /// The closest point to `p` if it is within `max_distance` (`f32::INFINITY` for no
    /// bound), with its normal and boundary flag. `None` also for a non-finite `p`.
    pub fn project(&self, p: [f32; 3], max_distance: f32) -> Option<Hit> {
        self.project_near(p, max_distance, None)
    }

    /// [`Surface::project`] with a guess of the closest triangle (input index; for
    /// instance the answer for a nearby point): its distance bounds the search, which is
    /// then faster. The answer is the same as without the guess.
    pub fn project_near(&self, p: [f32; 3], max_distance: f32, guess: Option<u32>) -> Option<Hit> {
        if !p.iter().all(|c| c.is_finite()) {
            return None;
        }
        let q = Vector::new(p[0], p[1], p[2]);
        let mut max = if max_distance.is_finite() {
            max_distance
        } else {
            f32::MAX
        };
        if let Some(&k) = guess.and_then(|g| self.part_of.get(g as usize)) {
            if k != u32::MAX {
                use parry3d::query::PointQuery;
                let d = self.mesh.triangle(k).distance_to_local_point(q, false);
                // a hair more, so that the guessed triangle itself passes the bound
                max = max.min(d * (1.0 + 1e-5) + 1e-6);
            }
        }
        let (proj, (fid, loc)) = self
            .mesh
            .project_local_point_and_get_location_with_max_dist(q, false, max)?;
        let b = loc.barycentric_coordinates().unwrap_or([1.0 / 3.0; 3]);
        let point = [proj.point.x, proj.point.y, proj.point.z];
        self.hit_at(fid as usize, b, point, (proj.point - q).length())
    }

    /// The [`Hit`] at barycentric `b` of `mesh`'s triangle `fid`.
    fn hit_at(&self, fid: usize, b: [f32; 3], point: [f32; 3], distance: f32) -> Option<Hit> {
        if fid >= self.tri_of.len() {
            return None;
        }
        let f = self.tri_of[fid] as usize;
        let t = self.tris[f];
        let mut n = [0.0f32; 3];
        for k in 0..3 {
            let nk = self.normals[t[k] as usize];
            for c in 0..3 {
                n[c] += b[k] * nk[c];
            }
        }
        let l = mesh3::dot32(n, n).sqrt();
        let normal = if l > 1e-6 {
            n.map(|c| c / l)
        } else {
            self.face_normals[fid]
        };
        let edges = self.boundary_edges[fid];
        let zero = b.map(|x| x <= ON_EDGE_BARY);
        let mut on_boundary = false;
        for k in 0..3 {
            // on the edge opposite corner k
            if zero[k] && edges & (1 << k) != 0 {
                on_boundary = true;
            }
            // on corner k
            if zero[(k + 1) % 3] && zero[(k + 2) % 3] && self.boundary_vertex[t[k] as usize] {
                on_boundary = true;
            }
        }
        Some(Hit {
            tri: f as u32,
            bary: b,
            point,
            distance,
            normal,
            on_boundary,
        })
    }
}

/// Unit normals of triangles (zero for one that has lost its area).
fn unit_face_normals(tris: &[[u32; 3]], positions: &[[f32; 3]]) -> Vec<[f32; 3]> {
    tris.iter()
        .map(|t| {
            let p = t.map(|k| positions[k as usize]);
            let n = mesh3::area_vector2(p[0], p[1], p[2]);
            let l = mesh3::norm(n);
            if l > 0.0 {
                [(n[0] / l) as f32, (n[1] / l) as f32, (n[2] / l) as f32]
            } else {
                [0.0; 3]
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An n×n grid of unit squares in z = 0, with the squares listed in `holes` left out.
    fn grid(n: usize, holes: &[(usize, usize)]) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let mut p = Vec::new();
        for j in 0..=n {
            for i in 0..=n {
                p.push([i as f32, j as f32, 0.0]);
            }
        }
        (p, mesh3::grid_tris(n + 1, n + 1, holes))
    }

    #[test]
    fn hits_inside_rim_and_hole() {
        let (p, t) = grid(6, &[(2, 2), (3, 2), (2, 3), (3, 3)]);
        let s = Surface::from_mesh(MeshRef::new(&p, &t).unwrap()).unwrap();
        // above the surface, away from the hole: a proper hit with the up normal
        let h = s.project([1.3, 4.6, 0.5], f32::INFINITY).unwrap();
        assert!(!h.on_boundary);
        assert!((h.distance - 0.5).abs() < 1e-6 && (h.normal[2] - 1.0).abs() < 1e-6);
        assert!((h.point[0] - 1.3).abs() < 1e-6 && (h.point[1] - 4.6).abs() < 1e-6);
        // above the hole's centre: the closest point is on the hole's rim
        let h = s.project([3.0, 3.0, 0.1], f32::INFINITY).unwrap();
        assert!(h.on_boundary);
        // beyond the outer rim
        let h = s.project([-1.0, 3.5, 0.0], f32::INFINITY).unwrap();
        assert!(h.on_boundary && (h.distance - 1.0).abs() < 1e-6);
        // on an interior edge shared by two triangles: not a boundary
        let h = s.project([1.5, 1.5, 0.2], f32::INFINITY).unwrap();
        assert!(!h.on_boundary);
        // the distance bound
        assert!(s.project([1.5, 1.5, 2.0], 1.0).is_none());
        assert!(s.project([f32::NAN, 0.0, 0.0], 1.0).is_none());
        assert!((s.area() - 32.0).abs() < 1e-9);
    }
}
