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
