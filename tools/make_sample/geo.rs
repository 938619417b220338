//! Small 3-D helpers, the deterministic RNG and the cylindrical unwrap.

pub type V3 = [f64; 3];

#[inline]
pub fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline]
pub fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline]
pub fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
pub fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline]
pub fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}

/// Rotation matrix from small Euler angles in degrees (about x, then y, then z).
pub fn rot_xyz(ax: f64, ay: f64, az: f64) -> [[f64; 3]; 3] {
    let (sx, cx) = ax.to_radians().sin_cos();
    let (sy, cy) = ay.to_radians().sin_cos();
    let (sz, cz) = az.to_radians().sin_cos();
    let rx = [[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]];
    let ry = [[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]];
    let rz = [[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]];
    matmul(rz, matmul(ry, rx))
}

pub fn matmul(a: [[f64; 3]; 3], b: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

pub fn matvec(m: [[f64; 3]; 3], v: V3) -> V3 {
    [dot(m[0], v), dot(m[1], v), dot(m[2], v)]
}

/// SplitMix64: small, deterministic, good enough for sampling.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed ^ 0x9E37_79B9_7F4A_7C15)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f64()
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
}

/// The vertical cylinder axis of a head, plus the vertical range used to normalise v.
/// The axis passes through the centre (in x) of the cranium's bounding box (top 40 % of the
/// height) and, in depth (z), halfway between the cranium's centre and the centre of the neck (bounding box, in x and z, of the
/// slab between 25 % and 30 % of the height, where the neck meets the shoulders): an axis through the cranium alone would pass a
/// centimetre from the front of the neck, which sits well behind the head.
#[derive(Clone, Copy, Debug)]
pub struct Cylinder {
    pub cx: f64,
    pub cz: f64,
    pub ymin: f64,
    pub ymax: f64,
}

impl Cylinder {
    pub fn fit(pos: &[V3]) -> Cylinder {
        let ymin = pos.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min);
        let ymax = pos.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max);
        let h = ymax - ymin;
        let slab = |y0: f64, y1: f64| -> Option<([f64; 2], f64)> {
            // (centre in x and z, width in x)
            let (mut x0, mut x1, mut z0, mut z1) = (
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
            );
            for p in pos.iter().filter(|p| p[1] >= y0 && p[1] < y1) {
                x0 = x0.min(p[0]);
                x1 = x1.max(p[0]);
                z0 = z0.min(p[2]);
                z1 = z1.max(p[2]);
            }
            (x1 > x0).then_some(([0.5 * (x0 + x1), 0.5 * (z0 + z1)], x1 - x0))
        };
        let cran = slab(ymax - 0.4 * h, ymax + 1.0)
            .expect("cranium has vertices")
            .0;
        let neck = slab(ymin + 0.25 * h, ymin + 0.30 * h)
            .map(|s| s.0)
            .unwrap_or(cran);
        Cylinder {
            cx: cran[0],
            cz: 0.5 * (cran[1] + neck[1]),
            ymin,
            ymax,
        }
    }

    /// Unwrapped coordinates before normalisation: angle in [−π, π] (0 = face front,
    /// growing towards +x; seam at the back) and height in [0, 1].
    pub fn raw(&self, p: V3) -> [f64; 2] {
        let th = (p[0] - self.cx).atan2(p[2] - self.cz);
        [th, (p[1] - self.ymin) / (self.ymax - self.ymin)]
    }

    /// Horizontal distance from the axis.
    pub fn radius(&self, p: V3) -> f64 {
        (p[0] - self.cx).hypot(p[2] - self.cz)
    }
}

/// The centre of a spherical unwrap: on the cylinder axis ([`Cylinder::fit`]), at 30 % of
/// the mesh's height below its top (about the ears' and eyes' height: the centre of the head,
/// not of the bust).
#[derive(Clone, Copy, Debug)]
pub struct Sphere {
    pub c: V3,
}

impl Sphere {
    pub fn fit(pos: &[V3]) -> Sphere {
        let cyl = Cylinder::fit(pos);
        Sphere {
            c: [cyl.cx, cyl.ymax - 0.3 * (cyl.ymax - cyl.ymin), cyl.cz],
        }
    }

    /// Longitude in [−π, π] (0 = face front, growing towards +x; seam at the back) and
    /// latitude mapped to [0, 1] (0 = the south pole, under the bust; 1 = above the skull).
    pub fn raw(&self, p: V3) -> [f64; 2] {
        let d = sub(p, self.c);
        let lon = d[0].atan2(d[2]);
        let lat = d[1].atan2(d[0].hypot(d[2]));
        [lon, lat / std::f64::consts::PI + 0.5]
    }

    /// Distance from the centre.
    pub fn radius(&self, p: V3) -> f64 {
        norm(sub(p, self.c))
    }
}

/// A single-chart projection of the whole head: the scanner-like cylindrical unwrap or a
/// spherical one. Where the projection puts several surfaces on one point, the outermost
/// (largest [`Projection::radius`]) is the one seen.
#[derive(Clone, Copy, Debug)]
pub enum Projection {
    Cylinder(Cylinder),
    Sphere(Sphere),
}

impl Projection {
    /// Periodic angle in [−π, π] and the second coordinate in [0, 1].
    pub fn raw(&self, p: V3) -> [f64; 2] {
        match self {
            Projection::Cylinder(c) => c.raw(p),
            Projection::Sphere(s) => s.raw(p),
        }
    }
    /// Distance from the axis (cylinder) or the centre (sphere).
    pub fn radius(&self, p: V3) -> f64 {
        match self {
            Projection::Cylinder(c) => c.radius(p),
            Projection::Sphere(s) => s.radius(p),
        }
    }
    pub fn describe(&self) -> String {
        match self {
            Projection::Cylinder(c) => format!("axis at x {:.2}, z {:.2} mm", c.cx, c.cz),
            Projection::Sphere(s) => {
                format!("centre at ({:.2}, {:.2}, {:.2}) mm", s.c[0], s.c[1], s.c[2])
            }
        }
    }
}

/// Standard normal deviate (Box–Muller on two uniforms).
pub fn gauss01(rng: &mut Rng) -> f64 {
    let u1 = rng.f64().max(1e-300);
    let u2 = rng.f64();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Closest point on triangle (a, b, c) to p (Ericson, Real-Time Collision Detection 5.1.5).
pub fn closest_on_tri(p: V3, a: V3, b: V3, c: V3) -> V3 {
    let ab = sub(b, a);
    let ac = sub(c, a);
    let ap = sub(p, a);
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = sub(p, b);
    let d3 = dot(ab, bp);
    let d4 = dot(ac, bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return add(a, scale(ab, d1 / (d1 - d3)));
    }
    let cp = sub(p, c);
    let d5 = dot(ab, cp);
    let d6 = dot(ac, cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return add(a, scale(ac, d2 / (d2 - d6)));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return add(b, scale(sub(c, b), (d4 - d3) / ((d4 - d3) + (d5 - d6))));
    }
    let denom = 1.0 / (va + vb + vc);
    add(a, add(scale(ab, vb * denom), scale(ac, vc * denom)))
}

/// Barycentric coordinates of a point q of triangle (a, b, c) (q in the triangle's plane),
/// clamped to ≥ 0 and renormalised.
pub fn bary_of(q: V3, a: V3, b: V3, c: V3) -> [f64; 3] {
    let n = cross(sub(b, a), sub(c, a));
    let nn = dot(n, n);
    if nn < 1e-30 {
        return [1.0, 0.0, 0.0];
    }
    let l1 = dot(cross(sub(q, a), sub(c, a)), n) / nn;
    let l2 = dot(cross(sub(b, a), sub(q, a)), n) / nn;
    let mut w = [(1.0 - l1 - l2).max(0.0), l1.max(0.0), l2.max(0.0)];
    let s = w[0] + w[1] + w[2];
    for x in &mut w {
        *x /= s;
    }
    w
}

/// Closest point of one triangle of a mesh: its barycentric coordinates and the point.
pub fn closest_in_face(pos: &[V3], t: [u32; 3], p: V3) -> ([f64; 3], V3) {
    let (a, b, c) = (pos[t[0] as usize], pos[t[1] as usize], pos[t[2] as usize]);
    let q = closest_on_tri(p, a, b, c);
    (bary_of(q, a, b, c), q)
}

/// Closest-point queries on a triangle mesh: a uniform grid of triangle bounding boxes
/// (`cell` mm), searched around p; brute force when nothing is near.
pub struct Grid3 {
    cell: f64,
    lo: V3,
    dims: [usize; 3],
    cells: Vec<Vec<u32>>,
}

impl Grid3 {
    /// Indexes the triangles `tris` (all of them, or those with `keep[f]`).
    pub fn new(pos: &[V3], tris: &[[u32; 3]], keep: Option<&[bool]>, cell: f64) -> Grid3 {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in pos {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let dims = [0, 1, 2].map(|k| ((hi[k] - lo[k]) / cell) as usize + 1);
        let mut cells = vec![Vec::new(); dims[0] * dims[1] * dims[2]];
        for (f, t) in tris.iter().enumerate() {
            if keep.is_some_and(|k| !k[f]) {
                continue;
            }
            let ps = t.map(|i| pos[i as usize]);
            let c = |k: usize, max: bool| {
                let v = if max {
                    ps.iter().map(|p| p[k]).fold(f64::NEG_INFINITY, f64::max)
                } else {
                    ps.iter().map(|p| p[k]).fold(f64::INFINITY, f64::min)
                };
                (((v - lo[k]) / cell) as usize).min(dims[k] - 1)
            };
            for z in c(2, false)..=c(2, true) {
                for y in c(1, false)..=c(1, true) {
                    for x in c(0, false)..=c(0, true) {
                        cells[(z * dims[1] + y) * dims[0] + x].push(f as u32);
                    }
                }
            }
        }
        Grid3 {
            cell,
            lo,
            dims,
            cells,
        }
    }

    /// The closest indexed triangle to p: (distance, triangle, closest point).
    pub fn nearest(&self, pos: &[V3], tris: &[[u32; 3]], p: V3) -> (f64, usize, V3) {
        let tri_d = |f: usize| {
            let t = tris[f];
            let q = closest_on_tri(
                p,
                pos[t[0] as usize],
                pos[t[1] as usize],
                pos[t[2] as usize],
            );
            (norm(sub(p, q)), f, q)
        };
        let better = |a: (f64, usize, V3), b: (f64, usize, V3)| {
            if b.0 < a.0 || (b.0 == a.0 && b.1 < a.1) {
                b
            } else {
                a
            }
        };
        let c = [0, 1, 2].map(|k| ((p[k] - self.lo[k]) / self.cell).floor() as i64);
        let mut best = (f64::INFINITY, usize::MAX, p);
        for z in c[2] - 1..=c[2] + 1 {
            for y in c[1] - 1..=c[1] + 1 {
                for x in c[0] - 1..=c[0] + 1 {
                    if x < 0
                        || y < 0
                        || z < 0
                        || x >= self.dims[0] as i64
                        || y >= self.dims[1] as i64
                        || z >= self.dims[2] as i64
                    {
                        continue;
                    }
                    for &f in &self.cells
                        [((z as usize) * self.dims[1] + y as usize) * self.dims[0] + x as usize]
                    {
                        best = better(best, tri_d(f as usize));
                    }
                }
            }
        }
        if best.0 <= self.cell {
            best
        } else {
            // Nothing within one cell: every indexed triangle.
            self.cells
                .iter()
                .flatten()
                .map(|&f| tri_d(f as usize))
                .fold(best, better)
        }
    }

    /// Distance from p to the closest indexed triangle.
    pub fn dist(&self, pos: &[V3], tris: &[[u32; 3]], p: V3) -> f64 {
        self.nearest(pos, tris, p).0
    }
}
