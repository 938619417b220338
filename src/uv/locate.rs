//! Point location in a UV layout: which triangle holds a `uv` point, with barycentric
//! coordinates, and a nearest-triangle fallback for points outside every triangle.
//!
//! A uniform grid over the layout's bounding box (about one cell per triangle), each cell
//! listing the triangles whose bounding box touches it. Chosen over parry2d's BVH because
//! the layout is 2-D, nearly uniform in triangle size and queried for points: the grid needs
//! one cell lookup and a few exact tests, and is simple to keep exact at edges. Measured in
//! `tools/bench_mesh.rs` (release, 2 cores, 20k-triangle layout, 1e5 points of which 20%
//! outside): grid 12-21 ms, parry2d `TriMesh::project_local_point_and_get_location`
//! 64-110 ms, same distances to 1e-8.
//!
//! Inside tests are done in f64 on the f32 coordinates. A point counts as inside when all
//! its barycentric coordinates are ≥ -1e-9, so a point on an edge shared by two triangles
//! (or on a vertex) always finds one of them; where several triangles hold the point (an
//! overlap, or an edge) the one where the point is deepest inside (largest smallest
//! barycentric coordinate) wins, ties to the lower index. Degenerate triangles (zero area)
//! are ignored.

use super::check_layout;
use crate::error::{Error, Result};

const INSIDE_EPS: f64 = 1e-9;

/// Where a point lies in a layout: the triangle, barycentric coordinates (corner order of
/// the triangle, summing to 1), and the distance in `uv` units from the point to the
/// triangle (0 when inside). For points outside, `bary` is that of the nearest point of
/// the triangle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UvLocation {
    pub tri: u32,
    pub bary: [f32; 3],
    pub distance: f32,
}

impl UvLocation {
    /// True when the point is inside (or on the boundary of) the triangle.
    pub fn is_inside(&self) -> bool {
        self.distance == 0.0
    }
}

/// A uniform-grid point locator over a UV layout (owns a copy of the layout).
#[derive(Clone, Debug)]
pub struct UvLocator {
    uvs: Vec<[f64; 2]>,
    tris: Vec<[u32; 3]>,
    origin: [f64; 2],
    cell: [f64; 2],
    nx: usize,
    ny: usize,
    start: Vec<u32>,
    items: Vec<u32>,
    /// Per triangle: its priority where several hold a point (see
    /// [`UvLocator::with_priority`]).
    priority: Option<Vec<f32>>,
}

fn area2(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

impl UvLocator {
    /// Builds the locator. Errors when indices are out of range, coordinates not finite, or
    /// every triangle is degenerate.
    pub fn new(uvs: &[[f32; 2]], tris: &[[u32; 3]]) -> Result<UvLocator> {
        check_layout(uvs, tris)?;
        let uvs: Vec<[f64; 2]> = uvs.iter().map(|p| [p[0] as f64, p[1] as f64]).collect();
        let live: Vec<u32> = (0..tris.len() as u32)
            .filter(|&i| {
                let t = tris[i as usize];
                area2(uvs[t[0] as usize], uvs[t[1] as usize], uvs[t[2] as usize]) != 0.0
            })
            .collect();
        if live.is_empty() {
            return Err(Error::invalid("UV layout has no non-degenerate triangle"));
        }
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for &i in &live {
            for &v in &tris[i as usize] {
                let p = uvs[v as usize];
                for k in 0..2 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
        }
        let ext = [(hi[0] - lo[0]).max(1e-12), (hi[1] - lo[1]).max(1e-12)];
        let n = live.len() as f64;
        let nx = ((n * ext[0] / ext[1]).sqrt().ceil() as usize).clamp(1, 2048);
        let ny = ((n * ext[1] / ext[0]).sqrt().ceil() as usize).clamp(1, 2048);
        let cell = [ext[0] / nx as f64, ext[1] / ny as f64];
        let mut loc = UvLocator {
            uvs,
            tris: tris.to_vec(),
            origin: lo,
            cell,
            nx,
            ny,
            start: vec![0; nx * ny + 1],
            items: Vec::new(),
            priority: None,
        };
        let ranges: Vec<(usize, usize, usize, usize)> =
            live.iter().map(|&i| loc.cell_range(i)).collect();
        for &(x0, x1, y0, y1) in &ranges {
            for y in y0..=y1 {
                for x in x0..=x1 {
                    loc.start[y * nx + x + 1] += 1;
                }
            }
        }
        for i in 0..nx * ny {
            loc.start[i + 1] += loc.start[i];
        }
        let mut fill = loc.start.clone();
        loc.items = vec![0; loc.start[nx * ny] as usize];
        for (&i, &(x0, x1, y0, y1)) in live.iter().zip(&ranges) {
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let c = y * nx + x;
                    loc.items[fill[c] as usize] = i;
                    fill[c] += 1;
                }
            }
        }
        Ok(loc)
    }

    /// Where several triangles hold a point, the one of highest `priority` wins (one value
    /// per triangle, e.g. the distance from the axis of a projected layout, so that a point
    /// finds the surface in front), then the one it is deepest inside.
    pub fn with_priority(mut self, priority: Vec<f32>) -> Result<UvLocator> {
        if priority.len() != self.tris.len() || priority.iter().any(|p| !p.is_finite()) {
            return Err(Error::invalid(format!(
                "{} finite priorities needed for {} triangles",
                self.tris.len(),
                priority.len()
            )));
        }
        self.priority = Some(priority);
        Ok(self)
    }

    #[inline]
    fn cell_of(&self, p: [f64; 2]) -> (usize, usize) {
        let fx = ((p[0] - self.origin[0]) / self.cell[0]).floor();
        let fy = ((p[1] - self.origin[1]) / self.cell[1]).floor();
        (
            fx.clamp(0.0, (self.nx - 1) as f64) as usize,
            fy.clamp(0.0, (self.ny - 1) as f64) as usize,
        )
    }

    fn cell_range(&self, i: u32) -> (usize, usize, usize, usize) {
        let t = self.tris[i as usize];
        let ps = t.map(|v| self.uvs[v as usize]);
        let lo = [
            ps.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min),
            ps.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min),
        ];
        let hi = [
            ps.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max),
            ps.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max),
        ];
        let (x0, y0) = self.cell_of(lo);
        let (x1, y1) = self.cell_of(hi);
        (x0, x1, y0, y1)
    }

    fn cell_items(&self, x: usize, y: usize) -> &[u32] {
        let c = y * self.nx + x;
        &self.items[self.start[c] as usize..self.start[c + 1] as usize]
    }

    /// Barycentric coordinates of `p` in triangle `i` of the layout (the locator's triangle
    /// order), unclamped: outside the triangle some are negative, and they extend the
    /// triangle's affine map to `p`.
    pub fn barycentric(&self, i: u32, p: [f64; 2]) -> [f64; 3] {
        let t = self.tris[i as usize];
        let (a, b, c) = (
            self.uvs[t[0] as usize],
            self.uvs[t[1] as usize],
            self.uvs[t[2] as usize],
        );
        let d = area2(a, b, c);
        let l0 = area2(p, b, c) / d;
        let l1 = area2(a, p, c) / d;
        [l0, l1, 1.0 - l0 - l1]
    }

    /// The triangle holding `uv`, or `None` when the point is outside every triangle.
    pub fn locate_inside(&self, uv: [f32; 2]) -> Option<UvLocation> {
        let p = [uv[0] as f64, uv[1] as f64];
        if !(p[0].is_finite() && p[1].is_finite()) {
            return None;
        }
        let (cx, cy) = self.cell_of(p);
        let mut best: Option<(f32, f64, u32, [f64; 3])> = None;
        for &i in self.cell_items(cx, cy) {
            let l = self.barycentric(i, p);
            let m = l[0].min(l[1]).min(l[2]);
            let q = self.priority.as_ref().map_or(0.0, |pr| pr[i as usize]);
            if m >= -INSIDE_EPS && best.is_none_or(|b| q > b.0 || (q == b.0 && m > b.1)) {
                best = Some((q, m, i, l));
            }
        }
        best.map(|(_, _, i, l)| UvLocation {
            tri: i,
            bary: [l[0] as f32, l[1] as f32, l[2] as f32],
            distance: 0.0,
        })
    }

    /// The triangle holding `uv`, else the nearest triangle with the distance to it (in
    /// `uv` units). `None` only for a non-finite point.
    pub fn locate(&self, uv: [f32; 2]) -> Option<UvLocation> {
        if let Some(l) = self.locate_inside(uv) {
            return Some(l);
        }
        let p = [uv[0] as f64, uv[1] as f64];
        if !(p[0].is_finite() && p[1].is_finite()) {
            return None;
        }
        let (cx, cy) = (self.cell_of(p).0 as isize, self.cell_of(p).1 as isize);
        let (nx, ny) = (self.nx as isize, self.ny as isize);
        let step = self.cell[0].min(self.cell[1]);
        // Distance from p to the grid's box: cells not yet visited are at least
        // sqrt(d_box² + (r·step)²) away (p's projection onto the box lies in the start cell).
        let hi = [
            self.origin[0] + self.cell[0] * self.nx as f64,
            self.origin[1] + self.cell[1] * self.ny as f64,
        ];
        let dx = (self.origin[0] - p[0]).max(p[0] - hi[0]).max(0.0);
        let dy = (self.origin[1] - p[1]).max(p[1] - hi[1]).max(0.0);
        let dbox2 = dx * dx + dy * dy;
        let mut best: Option<(f64, u32, [f64; 3])> = None;
        let visit = |x: isize, y: isize, best: &mut Option<(f64, u32, [f64; 3])>| {
            if x < 0 || y < 0 || x >= nx || y >= ny {
                return;
            }
            for &i in self.cell_items(x as usize, y as usize) {
                let (d, l) = self.closest(i, p);
                if best.is_none_or(|b| d < b.0 || (d == b.0 && i < b.1)) {
                    *best = Some((d, i, l));
                }
            }
        };
        for r in 0..=nx.max(ny) {
            if r == 0 {
                visit(cx, cy, &mut best);
            } else {
                for x in (cx - r).max(0)..=(cx + r).min(nx - 1) {
                    visit(x, cy - r, &mut best);
                    visit(x, cy + r, &mut best);
                }
                for y in (cy - r + 1).max(0)..=(cy + r - 1).min(ny - 1) {
                    visit(cx - r, y, &mut best);
                    visit(cx + r, y, &mut best);
                }
            }
            if let Some(b) = best {
                let lb = (dbox2 + (r as f64 * step).powi(2)).sqrt();
                if b.0 <= lb {
                    break;
                }
            }
            if cx - r <= 0 && cy - r <= 0 && cx + r >= nx - 1 && cy + r >= ny - 1 {
                break; // the whole grid has been visited
            }
        }
        best.map(|(d, i, l)| UvLocation {
            tri: i,
            bary: [l[0] as f32, l[1] as f32, l[2] as f32],
            distance: (d as f32).max(f32::MIN_POSITIVE),
        })
    }

    /// Distance from p to triangle i and the barycentric coordinates of the closest point.
    fn closest(&self, i: u32, p: [f64; 2]) -> (f64, [f64; 3]) {
        let l = self.barycentric(i, p);
        if l.iter().all(|&x| x >= -INSIDE_EPS) {
            return (0.0, l);
        }
        let t = self.tris[i as usize];
        let v = t.map(|k| self.uvs[k as usize]);
        let mut best = (f64::INFINITY, [0.0; 3]);
        for e in 0..3 {
            let (a, b) = (v[e], v[(e + 1) % 3]);
            let d = [b[0] - a[0], b[1] - a[1]];
            let len2 = d[0] * d[0] + d[1] * d[1];
            let s = if len2 > 0.0 {
                (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let q = [a[0] + s * d[0], a[1] + s * d[1]];
            let dist = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
            if dist < best.0 {
                let mut l = [0.0; 3];
                l[e] = 1.0 - s;
                l[(e + 1) % 3] = s;
                best = (dist, l);
            }
        }
        best
    }
}
