//! Synthetic facial-capture data with exact ground-truth correspondence, made from the
//! Lee Perry-Smith head scan (CC BY 3.0).
//!
//! `cargo run --release --example make_sample -- --head H --texture T --out meshes/sample`
//! writes the reference `neutral.obj`, expression scans (own triangulation, own vertex
//! order, own UV layout (`--layout`, cylindrical by default), own baked texture),
//! `truth.json`, landmark files (`neutral.landmarks.json` with exact `face` + `bary`,
//! `<scan>.landmarks.json` with noisy 3-D positions, `landmarks_truth.json` with the true
//! positions) and a README.
//!
//! Presets (`--preset`):
//!
//! - `standard` (default): the shipped `meshes/sample` (five scans; scan triangulations are
//!   centroid splits of the reference's, so they contain every reference vertex).
//!   `cargo run --release --example make_sample`
//! - `hard`: six scans with extreme jaw open and pucker, smile + jaw, brow + jaw, a 10 %
//!   lighting change and 8–15° head rotation about the vertical axis, 5–10 mm translation.
//!   `cargo run --release --example make_sample -- --preset hard --out target/samples/hard`
//! - `sequence`: a 4-D sequence of `--frames N` (default 30) frames `frame_000`, … with
//!   expressions rising and falling smoothly, smooth head-motion and lighting drift.
//!   `cargo run --release --example make_sample -- --preset sequence --out target/samples/sequence`
//!
//! For `hard` and `sequence` the scans are remeshed so that they do not contain the
//! reference vertices: the reference triangulation is subdivided (1 → 4), a random share of
//! the sub-triangles gets its centroid inserted, and every vertex is moved to a random point
//! of a neighbouring triangle of the neutral surface (moves shrunk where a triangle would
//! flip or collapse). The truth stays exact (the deformed position of each reference
//! vertex's own material point); it lies off the scan's triangles by the chordal error,
//! reported per scan.
//!
//! Layouts (`--layout`, for every mesh of any preset, the reference included):
//!
//! - `cylindrical` (default; the presets above, byte for byte as before the option).
//! - `spherical`: longitude / latitude about the head's centre (`layout.rs`); a scan holds
//!   what that projection sees.
//! - `atlas`: per mesh its own packed chart atlas (`atlas.rs`: segmentation by normal cone,
//!   60–150 charts by seed, planar projections without flips or overlaps, random rotations,
//!   a fifth mirrored, packed with gutters of more than 4 texels). A scan holds what the
//!   cylindrical scanner sees, so geometry, truth and landmarks are the cylindrical
//!   sample's. `cargo run --release --example make_sample -- --layout atlas` makes the
//!   committed `meshes/atlas`.
//! - `udim`: the atlas spread over 2–4 UDIM tiles (`NAME.<UDIM>.jpg`, one JPEG per tile).
//!
//! `--landmark-noise MM` (default 0.5) is the standard deviation per tangent axis of the
//! Gaussian noise added to the scans' landmark positions (seeded by `--seed`).
//! `--verify --out DIR` checks an existing output folder of any preset (see `verify.rs`).

#[path = "make_sample/atlas.rs"]
mod atlas;
#[path = "make_sample/bake.rs"]
mod bake;
#[path = "make_sample/face.rs"]
mod face;
#[path = "make_sample/geo.rs"]
mod geo;
#[path = "make_sample/layout.rs"]
mod layout;
#[path = "make_sample/verify.rs"]
mod verify;
#[path = "make_sample/write.rs"]
mod write;

use anyhow::{bail, Context, Result};
use clap::Parser;
use face::Expr;
use geo::*;
use std::path::{Path, PathBuf};

#[derive(Parser, Debug)]
pub struct Args {
    /// Source head mesh (OBJ with the artist's UV atlas).
    #[arg(long, default_value = "meshes/lee_perry_smith/head.obj")]
    head: PathBuf,
    /// Source colour map in the head's UV atlas.
    #[arg(long, default_value = "meshes/lee_perry_smith/Map-COL.jpg")]
    texture: PathBuf,
    /// What to make: `standard` (the shipped sample), `hard` or `sequence`.
    #[arg(long, value_enum, default_value_t = Preset::Standard)]
    preset: Preset,
    /// Number of frames of the `sequence` preset.
    #[arg(long, default_value_t = 30)]
    frames: usize,
    /// UV layout of every mesh, the reference included: `cylindrical` (the shipped
    /// sample's), `spherical`, `atlas` (a packed chart atlas per mesh) or `udim` (a packed
    /// atlas over 2–4 UDIM tiles).
    #[arg(long, value_enum, default_value_t = Layout::Cylindrical)]
    layout: Layout,
    /// Output folder [default: meshes/sample for `standard`, meshes/atlas for `standard
    /// --layout atlas`, target/samples/PRESET (cylindrical) or target/samples/PRESET_LAYOUT
    /// else].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Base seed for triangulations, vertex orders, head motions, lighting and landmark noise.
    #[arg(long, default_value_t = 4)]
    seed: u64,
    /// Texture size (square).
    #[arg(long, default_value_t = 1024)]
    size: usize,
    /// Standard deviation (mm, per tangent axis) of the Gaussian noise on the scans'
    /// landmark positions.
    #[arg(long, default_value_t = 0.5)]
    landmark_noise: f64,
    /// Only check an existing output folder.
    #[arg(long)]
    verify: bool,
    /// Where `--verify` writes the side-by-side texture preview [default:
    /// docs/sample_textures.png for meshes/sample, else preview_textures.png in the folder].
    #[arg(long)]
    preview: Option<PathBuf>,
    /// The output folder (resolved `--out`).
    #[arg(skip)]
    dir: PathBuf,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preset {
    Standard,
    Hard,
    Sequence,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    Cylindrical,
    Spherical,
    Atlas,
    Udim,
}

impl Layout {
    pub fn name(self) -> &'static str {
        match self {
            Layout::Cylindrical => "cylindrical",
            Layout::Spherical => "spherical",
            Layout::Atlas => "atlas",
            Layout::Udim => "udim",
        }
    }
}

impl Preset {
    pub fn name(self) -> &'static str {
        match self {
            Preset::Standard => "standard",
            Preset::Hard => "hard",
            Preset::Sequence => "sequence",
        }
    }
}

/// The source head: positions (source units), triangles, atlas UVs per corner.
struct Source {
    pos: Vec<V3>,
    tris: Vec<[u32; 3]>,
    tex: Vec<[f64; 2]>,
    tri_tex: Vec<[u32; 3]>,
}

fn load_source(path: &Path) -> Result<Source> {
    let opts = tobj::LoadOptions {
        triangulate: true,
        single_index: false,
        ..Default::default()
    };
    let (models, _) =
        tobj::load_obj(path, &opts).with_context(|| format!("reading {}", path.display()))?;
    let mut s = Source {
        pos: vec![],
        tris: vec![],
        tex: vec![],
        tri_tex: vec![],
    };
    for m in models {
        let m = m.mesh;
        if m.texcoord_indices.len() != m.indices.len() {
            bail!(
                "{}: every corner needs a texture coordinate",
                path.display()
            );
        }
        let (po, to) = (s.pos.len() as u32, s.tex.len() as u32);
        s.pos.extend(
            m.positions
                .chunks(3)
                .map(|c| [c[0] as f64, c[1] as f64, c[2] as f64]),
        );
        s.tex
            .extend(m.texcoords.chunks(2).map(|c| [c[0] as f64, c[1] as f64]));
        for (f, t) in m.indices.chunks(3).zip(m.texcoord_indices.chunks(3)) {
            s.tris.push([f[0] + po, f[1] + po, f[2] + po]);
            s.tri_tex.push([t[0] + to, t[1] + to, t[2] + to]);
        }
    }
    Ok(s)
}

/// How the points of a scan triangle map to the source surface (for baking).
enum Parent {
    /// Per triangle: the original triangle it lies in and its corners' barycentric
    /// coordinates in that triangle.
    Split(Vec<(u32, [[f64; 3]; 3])>),
    /// Remeshed scans, whose triangles are chords across source triangles: per scan vertex
    /// its neutral-space position (on the neutral surface) and, per triangle, the source
    /// triangles near it; a point maps to the closest point of those.
    Remesh { rest: Vec<V3>, cand: Vec<Vec<u32>> },
}

impl Parent {
    /// The source triangle and barycentric coordinates there of the point with barycentric
    /// coordinates `b` in scan triangle `ti`.
    fn source(
        &self,
        ti: usize,
        b: [f64; 3],
        tris: &[[u32; 3]],
        p0: &[V3],
        src_tris: &[[u32; 3]],
    ) -> (u32, [f64; 3]) {
        match self {
            Parent::Split(p) => {
                let (ot, cb) = p[ti];
                let mut ob = [0.0; 3];
                for (k, w) in b.iter().enumerate() {
                    for j in 0..3 {
                        ob[j] += w * cb[k][j];
                    }
                }
                (ot, ob)
            }
            Parent::Remesh { rest, cand } => {
                let t = tris[ti];
                let mut q = [0.0; 3];
                for k in 0..3 {
                    q = add(q, scale(rest[t[k] as usize], b[k]));
                }
                let mut best = (f64::INFINITY, 0u32, [1.0, 0.0, 0.0]);
                for &c in &cand[ti] {
                    let (w, x) = closest_in_face(p0, src_tris[c as usize], q);
                    let d = norm(sub(x, q));
                    if d < best.0 {
                        best = (d, c, w);
                    }
                }
                (best.1, best.2)
            }
        }
    }
}

/// One output mesh: positions (mm), triangles, and how its surface maps to the source's.
struct Scan {
    name: String,
    pos: Vec<V3>,
    tris: Vec<[u32; 3]>,
    parent: Parent,
}

/// Per-scan plan: expression, head motion, lighting, triangulation and file format.
struct Plan {
    name: String,
    what: String,
    expr: Expr,
    motion: MotionPlan,
    light: LightPlan,
    /// Remeshed (no reference vertex among the scan's) rather than centroid splits.
    remesh: bool,
    /// Written as binary glTF instead of OBJ + MTL + JPEG.
    glb: bool,
}

enum MotionPlan {
    /// Rotation 1.5–4° about x and y, 1–3° about z; 1–4 mm per axis (random signs).
    Standard,
    /// Rotation 8–15° about the vertical axis (y), 3–6° about x, 2–5° about z; a
    /// translation of 5–10 mm in a random direction.
    Hard,
    Given {
        rot_deg: V3,
        trans_mm: V3,
    },
}

enum LightPlan {
    /// Global gain ±4 %, tint ±1 %, shading ±5 %.
    Standard,
    /// Global gain 7–10 % (random sign), tint ±3 %, shading ±10 %: a 10 % change.
    Hard,
    Given(LightSpec),
}

/// A lighting change of a baked texture: colour · (1 + gain)(1 + tint_c)(1 + shading(q)),
/// shading(q) = amp · sin(dir1·q / l1 + ph1) · cos(dir2·q / l2 + ph2) over the moved surface.
#[derive(Clone, Copy, Debug)]
struct LightSpec {
    gain: f64,
    tint: [f64; 3],
    amp: f64,
    dir1: V3,
    dir2: V3,
    ph: [f64; 2],
    len: [f64; 2],
}

impl LightSpec {
    /// Draws the shading pattern after gain and tint (the standard sample's draw order).
    fn draw(rng: &mut Rng, gain: f64, tint_amp: f64, amp: f64) -> LightSpec {
        let tint = [
            rng.range(-tint_amp, tint_amp),
            rng.range(-tint_amp, tint_amp),
            rng.range(-tint_amp, tint_amp),
        ];
        let dir1 = unit([
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
        ]);
        let dir2 = unit([
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
        ]);
        let ph = [
            rng.range(0.0, std::f64::consts::TAU),
            rng.range(0.0, std::f64::consts::TAU),
        ];
        let len = [rng.range(60.0, 110.0), rng.range(60.0, 110.0)];
        LightSpec {
            gain,
            tint,
            amp,
            dir1,
            dir2,
            ph,
            len,
        }
    }

    fn light(self) -> Light {
        let s = self;
        Light {
            gain: s.gain,
            tint: s.tint,
            f: Box::new(move |q: V3| {
                s.amp
                    * (dot(s.dir1, q) / s.len[0] + s.ph[0]).sin()
                    * (dot(s.dir2, q) / s.len[1] + s.ph[1]).cos()
            }),
        }
    }
}

fn ex(jaw: f64, smile: f64, brow: f64, pucker: f64) -> Expr {
    Expr {
        jaw,
        smile,
        brow,
        pucker,
    }
}

/// The standard sample's five scans.
fn plans_standard() -> Vec<Plan> {
    let glb = ["scan_04", "scan_05"];
    [
        ("scan_01", "jaw open", ex(1.0, 0.0, 0.0, 0.0)),
        ("scan_02", "smile", ex(0.0, 1.0, 0.0, 0.0)),
        ("scan_03", "brow raise", ex(0.0, 0.0, 1.0, 0.0)),
        ("scan_04", "pucker", ex(0.0, 0.0, 0.0, 1.0)),
        (
            "scan_05",
            "combination: jaw open 0.7 + smile 0.8 + brow raise 0.8",
            ex(0.7, 0.8, 0.8, 0.0),
        ),
    ]
    .into_iter()
    .map(|(name, what, expr)| Plan {
        name: name.into(),
        what: what.into(),
        expr,
        motion: MotionPlan::Standard,
        light: LightPlan::Standard,
        remesh: false,
        glb: glb.contains(&name),
    })
    .collect()
}

/// The hard preset: extreme expressions, strong head motion and lighting change.
fn plans_hard() -> Vec<Plan> {
    let glb = ["scan_04", "scan_05"];
    [
        (
            "scan_01",
            "extreme jaw open (2.2: chin ~25 mm)",
            ex(2.2, 0.0, 0.0, 0.0),
        ),
        ("scan_02", "extreme pucker (1.8)", ex(0.0, 0.0, 0.0, 1.8)),
        (
            "scan_03",
            "smile 1.3 + jaw open 1.3",
            ex(1.3, 1.3, 0.0, 0.0),
        ),
        (
            "scan_04",
            "brow raise 1.5 + jaw open 1.6",
            ex(1.6, 0.0, 1.5, 0.0),
        ),
        (
            "scan_05",
            "pucker 1.3 + brow raise 1.2 + jaw open 0.5",
            ex(0.5, 0.0, 1.2, 1.3),
        ),
        ("scan_06", "wide smile (1.8)", ex(0.0, 1.8, 0.0, 0.0)),
    ]
    .into_iter()
    .map(|(name, what, expr)| Plan {
        name: name.into(),
        what: what.into(),
        expr,
        motion: MotionPlan::Hard,
        light: LightPlan::Hard,
        remesh: true,
        glb: glb.contains(&name),
    })
    .collect()
}

/// Raised-cosine bump: 1 at `c`, 0 beyond `c ± w`, smooth in between.
fn bump(t: f64, c: f64, w: f64) -> f64 {
    if (t - c).abs() >= w {
        0.0
    } else {
        0.5 * (1.0 + (std::f64::consts::PI * (t - c) / w).cos())
    }
}

/// The sequence preset: `frames` frames over t ∈ [0, 1]; expressions are sums of smooth
/// bumps (jaw open twice, smile, brow raise, pucker, overlapping), head motion and
/// lighting drift smoothly (sines with seeded phases and rates).
fn plans_sequence(frames: usize, seed: u64) -> Vec<Plan> {
    let mut rng = Rng::new(seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ 0x5345_5155);
    let mut phase = || rng.range(0.0, std::f64::consts::TAU);
    let rph: Vec<f64> = (0..6).map(|_| phase()).collect();
    let lph: Vec<f64> = (0..4).map(|_| phase()).collect();
    let mut rng = Rng::new(seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ 0x4C49_4748);
    let base = LightSpec::draw(&mut rng, 0.0, 0.01, 0.04);
    let tau = std::f64::consts::TAU;
    (0..frames)
        .map(|k| {
            let t = if frames > 1 {
                k as f64 / (frames - 1) as f64
            } else {
                0.0
            };
            let e = ex(
                1.2 * bump(t, 0.28, 0.22) + 0.6 * bump(t, 0.85, 0.12),
                1.0 * bump(t, 0.52, 0.22),
                0.9 * bump(t, 0.42, 0.28),
                1.0 * bump(t, 0.74, 0.16),
            );
            let rot_deg = [
                2.5 * (tau * 0.7 * t + rph[0]).sin(),
                4.0 * (tau * 0.5 * t + rph[1]).sin(),
                1.5 * (tau * 0.9 * t + rph[2]).sin(),
            ];
            let trans_mm = [
                3.0 * (tau * 0.6 * t + rph[3]).sin(),
                2.0 * (tau * 0.8 * t + rph[4]).sin(),
                3.0 * (tau * 0.4 * t + rph[5]).sin(),
            ];
            let mut l = base;
            l.gain = 0.04 * (tau * 0.5 * t + lph[0]).sin();
            l.tint = [0, 1, 2].map(|c| base.tint[c] + 0.01 * (tau * 0.3 * t + lph[1 + c]).sin());
            l.ph = [base.ph[0] + tau * 0.25 * t, base.ph[1] - tau * 0.2 * t];
            Plan {
                name: format!("frame_{k:03}"),
                what: format!(
                    "t {t:.3}: jaw {:.2}, smile {:.2}, brow {:.2}, pucker {:.2}",
                    e.jaw, e.smile, e.brow, e.pucker
                ),
                expr: e,
                motion: MotionPlan::Given { rot_deg, trans_mm },
                light: LightPlan::Given(l),
                remesh: true,
                glb: k % 5 == 4,
            }
        })
        .collect()
}

/// Per-scan facts for the README and truth.json.
pub struct ScanInfo {
    pub name: String,
    pub what: String,
    pub glb: bool,
    pub remesh: bool,
    pub verts: usize,
    pub tris: usize,
    pub split_frac: f64,
    pub rot_deg: [f64; 3],
    pub trans_mm: V3,
    pub skin_max: f64,
    pub skin_mean: f64,
    pub total_max: f64,
    pub total_mean: f64,
    pub gain: f64,
    pub tint: [f64; 3],
    pub shading: f64,
    pub folded: usize,
    pub visible: usize,
    /// Distance of the visible reference vertices' truth points to the scan's triangles.
    pub chordal_max: f64,
    pub chordal_mean: f64,
    /// Remeshing: vertices moved, of which moves shrunk, and left at their place.
    pub moved: (usize, usize, usize),
    /// Landmarks written for this scan (visible in it) of all.
    pub landmarks: (usize, usize),
    pub secs: f64,
    /// The atlas's figures (packed layouts).
    pub charts: Option<ChartStats>,
}

/// The chordal error the remeshing aims below (mm).
const CHORDAL_MM: f64 = 0.02;

/// A remeshed scan triangulation in neutral space (before deformation).
struct Remeshed {
    /// Per vertex: its point on the neutral surface.
    rest: Vec<V3>,
    tris: Vec<[u32; 3]>,
    /// Per triangle: source triangles sharing a vertex with those of its corners.
    cand: Vec<Vec<u32>>,
    /// Vertices moved; of which with a shrunk move; left in place.
    moved: (usize, usize, usize),
}

/// Remeshes the neutral surface: 1 → 4 midpoint subdivision of every source triangle, the
/// centroid of a random share `split_frac` of the sub-triangles inserted (1 → 3), then every
/// vertex moved to a random point of one of the source triangles it lies in (a random step
/// of 10–35 % of the way towards a uniform random point of that triangle). A move is halved
/// (up to 8 times, then undone) while a triangle around the vertex would flip (normal more
/// than 60° off) or shrink below a fifth of its area. The scan's vertex set then holds none
/// of the reference vertices (except those whose move was undone, counted).
///
/// Then, so that the truth stays close to the scan's surface, the moves are shrunk
/// (halved, up to 6 times, then undone) at the corners of the scan triangle nearest each
/// reference vertex whose deformed position (`deform`) lies farther than `chordal_mm` from
/// the deformed scan (chordal error: from creases of the neutral mesh, where the reference
/// vertex is a corner that the scan's triangles cut, and from steep deformations).
fn remesh(
    p0: &[V3],
    src_tris: &[[u32; 3]],
    split_frac: f64,
    rng: &mut Rng,
    deform: &(dyn Fn(V3) -> V3 + Sync),
    chordal_mm: f64,
) -> Remeshed {
    let n = p0.len();
    let e = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    // Vertices: source vertices, then edge midpoints, then centroids.
    let mut loc: Vec<Vec<(u32, [f64; 3])>> = vec![Vec::new(); n];
    let mut edge: std::collections::HashMap<(u32, u32), u32> = Default::default();
    let mut sub_tris: Vec<([u32; 3], u32, [[f64; 3]; 3])> = Vec::new();
    for (ti, t) in src_tris.iter().enumerate() {
        let mut mid = [0u32; 3];
        for j in 0..3 {
            let (a, b) = (t[j], t[(j + 1) % 3]);
            let key = (a.min(b), a.max(b));
            let next = loc.len() as u32;
            let m = *edge.entry(key).or_insert(next);
            if m == next {
                loc.push(Vec::new());
            }
            mid[j] = m;
        }
        // corner barycentrics in the source triangle
        let h = |a: usize, b: usize| {
            let mut w = [0.0; 3];
            w[a] = 0.5;
            w[b] = 0.5;
            w
        };
        let (m01, m12, m20) = (h(0, 1), h(1, 2), h(2, 0));
        let ti = ti as u32;
        sub_tris.push(([t[0], mid[0], mid[2]], ti, [e[0], m01, m20]));
        sub_tris.push(([mid[0], t[1], mid[1]], ti, [m01, e[1], m12]));
        sub_tris.push(([mid[2], mid[1], t[2]], ti, [m20, m12, e[2]]));
        sub_tris.push(([mid[0], mid[1], mid[2]], ti, [m01, m12, m20]));
    }
    let mut tris: Vec<[u32; 3]> = Vec::with_capacity(sub_tris.len() * 3 / 2);
    let mut tri_src: Vec<u32> = Vec::with_capacity(tris.capacity());
    let third = |c: [[f64; 3]; 3]| [0, 1, 2].map(|j| (c[0][j] + c[1][j] + c[2][j]) / 3.0);
    for (t, ti, cb) in sub_tris {
        for k in 0..3 {
            let l = &mut loc[t[k] as usize];
            if !l.iter().any(|q| q.0 == ti) {
                l.push((ti, cb[k]));
            }
        }
        if rng.f64() < split_frac {
            let ci = loc.len() as u32;
            loc.push(vec![(ti, third(cb))]);
            for j in 0..3 {
                tris.push([t[j], t[(j + 1) % 3], ci]);
                tri_src.push(ti);
            }
        } else {
            tris.push(t);
            tri_src.push(ti);
        }
    }
    let at = |ti: u32, w: [f64; 3]| {
        let t = src_tris[ti as usize];
        let mut q = [0.0; 3];
        for k in 0..3 {
            q = add(q, scale(p0[t[k] as usize], w[k]));
        }
        q
    };
    let m = loc.len();
    let orig: Vec<V3> = loc.iter().map(|l| at(l[0].0, l[0].1)).collect();
    // Per vertex: (source triangle, start, target, step).
    let mut mv: Vec<(u32, [f64; 3], [f64; 3], f64)> = loc
        .iter()
        .map(|l| {
            let (ti, w) = l[rng.below(l.len())];
            let (mut a, mut b) = (rng.f64(), rng.f64());
            if a + b > 1.0 {
                a = 1.0 - a;
                b = 1.0 - b;
            }
            (ti, w, [1.0 - a - b, a, b], rng.range(0.10, 0.35))
        })
        .collect();
    let place = |q: &(u32, [f64; 3], [f64; 3], f64)| {
        at(q.0, [0, 1, 2].map(|j| (1.0 - q.3) * q.1[j] + q.3 * q.2[j]))
    };
    let mut rest: Vec<V3> = mv.iter().map(place).collect();
    let mut shrunk = vec![false; m];
    for round in 0..=8 {
        let bad: Vec<usize> = (0..tris.len())
            .filter(|&f| {
                let t = tris[f].map(|i| i as usize);
                let n0 = cross(sub(orig[t[1]], orig[t[0]]), sub(orig[t[2]], orig[t[0]]));
                let n1 = cross(sub(rest[t[1]], rest[t[0]]), sub(rest[t[2]], rest[t[0]]));
                let (a0, a1) = (norm(n0), norm(n1));
                a1 < 0.2 * a0 || dot(n0, n1) < 0.5 * a0 * a1
            })
            .collect();
        if bad.is_empty() {
            break;
        }
        for f in bad {
            for &v in &tris[f] {
                let q = &mut mv[v as usize];
                q.3 = if round == 8 { 0.0 } else { 0.5 * q.3 };
                shrunk[v as usize] = true;
            }
        }
        rest = mv.iter().map(place).collect();
    }
    {
        use rayon::prelude::*;
        let target: Vec<V3> = p0.par_iter().map(|&p| deform(p)).collect();
        for round in 0..=6 {
            let def: Vec<V3> = rest.par_iter().map(|&p| deform(p)).collect();
            let g = Grid3::new(&def, &tris, None, 5.0);
            let far: Vec<usize> = (0..n)
                .into_par_iter()
                .filter_map(|i| {
                    let (d, f, _) = g.nearest(&def, &tris, target[i]);
                    (d > chordal_mm).then_some(f)
                })
                .collect();
            if far.is_empty() {
                break;
            }
            for f in far {
                for &v in &tris[f] {
                    let q = &mut mv[v as usize];
                    q.3 = if round == 6 { 0.0 } else { 0.5 * q.3 };
                    shrunk[v as usize] = true;
                }
            }
            rest = mv.iter().map(place).collect();
        }
    }
    let kept = mv.iter().filter(|q| q.3 == 0.0).count();
    let nshrunk = shrunk.iter().filter(|&&s| s).count() - kept;
    // Candidate source triangles per scan triangle: those sharing a vertex with the source
    // triangles its corners were moved within.
    let mut vt: Vec<Vec<u32>> = vec![Vec::new(); n];
    for (ti, t) in src_tris.iter().enumerate() {
        for &v in t {
            vt[v as usize].push(ti as u32);
        }
    }
    let cand: Vec<Vec<u32>> = tris
        .iter()
        .zip(&tri_src)
        .map(|(t, &ts)| {
            let mut c: Vec<u32> = Vec::new();
            for ti in t.iter().map(|&v| mv[v as usize].0).chain([ts]) {
                for &v in &src_tris[ti as usize] {
                    c.extend_from_slice(&vt[v as usize]);
                }
            }
            c.sort_unstable();
            c.dedup();
            c
        })
        .collect();
    Remeshed {
        rest,
        tris,
        cand,
        moved: (m - kept, nshrunk, kept),
    }
}

fn main() -> Result<()> {
    let mut args = Args::parse();
    args.dir = args
        .out
        .clone()
        .unwrap_or_else(|| match (args.preset, args.layout) {
            (Preset::Standard, Layout::Cylindrical) => PathBuf::from("meshes/sample"),
            (Preset::Standard, Layout::Atlas) => PathBuf::from("meshes/atlas"),
            (p, Layout::Cylindrical) => PathBuf::from(format!("target/samples/{}", p.name())),
            (p, l) => PathBuf::from(format!("target/samples/{}_{}", p.name(), l.name())),
        });
    if args.verify {
        let preview = args.preview.clone().unwrap_or_else(|| {
            if args.dir == Path::new("meshes/sample") {
                PathBuf::from("docs/sample_textures.png")
            } else if args.dir == Path::new("meshes/atlas") {
                PathBuf::from("docs/atlas_layouts.png")
            } else {
                args.dir.join("preview_textures.png")
            }
        });
        return verify::run(&args.dir, &preview);
    }
    if !(args.landmark_noise.is_finite() && args.landmark_noise >= 0.0) {
        bail!("--landmark-noise must be a finite number ≥ 0 (mm)");
    }
    if args.size < 64 {
        bail!("--size must be at least 64");
    }
    let plans = match args.preset {
        Preset::Standard => plans_standard(),
        Preset::Hard => plans_hard(),
        Preset::Sequence => {
            if args.frames == 0 || args.frames > 1000 {
                bail!("--frames must be in 1..=1000");
            }
            plans_sequence(args.frames, args.seed)
        }
    };
    let t0 = std::time::Instant::now();
    let src = load_source(&args.head)?;
    let tex = uvtrack::image::load(&args.texture)
        .with_context(|| format!("reading {}", args.texture.display()))?;
    if tex.channels != 3 {
        bail!("{}: expected an RGB colour map", args.texture.display());
    }
    println!(
        "source: {} vertices, {} UVs, {} triangles; colour map {}x{}",
        src.pos.len(),
        src.tex.len(),
        src.tris.len(),
        tex.width,
        tex.height
    );

    // Axes and scale. y is up (the top of the skull is the highest point), the face looks
    // towards +z (the nose tip is the front-most point). The bounding box's 9.1-unit width
    // is the shoulders; the head's width is measured on the cranium (top 40 % of the
    // height, above the ears), and scaled to 150 mm.
    let (lo, hi) = bbox(&src.pos);
    println!(
        "source bbox: x {:.3}..{:.3}  y {:.3}..{:.3}  z {:.3}..{:.3}",
        lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]
    );
    let band = hi[1] - 0.4 * (hi[1] - lo[1]);
    let cran: Vec<V3> = src.pos.iter().cloned().filter(|p| p[1] >= band).collect();
    let (clo, chi) = bbox(&cran);
    let head_width = chi[0] - clo[0];
    let s = 150.0 / head_width;
    println!("cranium width {head_width:.4} units -> scale {s:.4} mm/unit");
    let p0: Vec<V3> = src.pos.iter().map(|&p| scale(p, s)).collect();
    let (lo, hi) = bbox(&p0);
    println!(
        "scaled bbox (mm): {:.1} x {:.1} x {:.1}",
        hi[0] - lo[0],
        hi[1] - lo[1],
        hi[2] - lo[2]
    );
    let lm = face::landmarks(&p0, &src.tris);
    for (n, p) in [
        ("nose tip", lm.nose_tip),
        ("nasion", lm.nasion),
        ("mouth centre", lm.mouth),
        ("mouth corner (-x)", lm.mouth_l),
        ("mouth corner (+x)", lm.mouth_r),
        ("chin", lm.chin),
        ("brow (-x)", lm.brow_l),
        ("brow (+x)", lm.brow_r),
    ] {
        println!(
            "landmark {n:>18}: ({:8.2}, {:8.2}, {:8.2}) mm",
            p[0], p[1], p[2]
        );
    }

    let dir = args.dir.clone();
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let n = p0.len();
    let neutral = Scan {
        name: "neutral".into(),
        pos: p0.clone(),
        tris: src.tris.clone(),
        parent: Parent::Split(
            (0..src.tris.len() as u32)
                .map(|t| (t, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))
                .collect(),
        ),
    };
    let nf = emit(&args, &src, &p0, &tex, &neutral, None)?;
    let vis0 = nf.vis.clone();
    println!(
        "neutral: {} vertices, {} triangles, {} folded UV triangles, {} vertices visible from the axis",
        n,
        neutral.tris.len(),
        nf.folded,
        vis0.iter().filter(|&&v| v).count()
    );
    // Named landmarks on the neutral surface, in the triangle numbering uvtrack loads.
    let named = face::named(&p0, &src.tris, &lm, &nf.keep);
    let named: Vec<face::Named> = named
        .into_iter()
        .map(|mut l| {
            let t = src.tris[l.face as usize];
            l.p = [0.0; 3];
            for k in 0..3 {
                l.p = add(l.p, scale(p0[t[k] as usize], l.bary[k]));
            }
            l
        })
        .collect();
    check_face_numbering(&dir.join("neutral.obj"), &p0, &src.tris, &named)?;
    for l in &named {
        println!(
            "landmark {:>18}: face {:5} ({:8.2}, {:8.2}, {:8.2}) mm",
            l.name, l.face, l.p[0], l.p[1], l.p[2]
        );
    }
    write::landmarks_neutral(&dir.join("neutral.landmarks.json"), &named)?;

    let head_centre = {
        let c = Cylinder::fit(&p0);
        [c.cx, lm.nose_tip[1], c.cz]
    };
    let mut infos = Vec::new();
    let mut truth = Vec::new();
    let mut masks = Vec::new();
    let mut lm_truth: Vec<Vec<V3>> = Vec::new();
    for (k, plan) in plans.iter().enumerate() {
        let ts = std::time::Instant::now();
        let mut rng = Rng::new(args.seed.wrapping_mul(1_000_003).wrapping_add(k as u64 + 1));
        let split_frac = rng.range(0.2, 0.4);
        let sign = |r: &mut Rng| if r.f64() < 0.5 { -1.0 } else { 1.0 };
        let (rot_deg, trans_mm) = match plan.motion {
            MotionPlan::Standard => (
                [
                    sign(&mut rng) * rng.range(1.5, 4.0),
                    sign(&mut rng) * rng.range(1.5, 4.0),
                    sign(&mut rng) * rng.range(1.0, 3.0),
                ],
                [
                    sign(&mut rng) * rng.range(1.0, 4.0),
                    sign(&mut rng) * rng.range(1.0, 4.0),
                    sign(&mut rng) * rng.range(1.0, 4.0),
                ],
            ),
            MotionPlan::Hard => {
                let r = [
                    sign(&mut rng) * rng.range(3.0, 6.0),
                    sign(&mut rng) * rng.range(8.0, 15.0),
                    sign(&mut rng) * rng.range(2.0, 5.0),
                ];
                let d = unit([
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                ]);
                (r, scale(d, rng.range(5.0, 10.0)))
            }
            MotionPlan::Given { rot_deg, trans_mm } => (rot_deg, trans_mm),
        };
        let rot = rot_xyz(rot_deg[0], rot_deg[1], rot_deg[2]);
        let moved =
            |p: V3| -> V3 { add(add(matvec(rot, sub(p, head_centre)), head_centre), trans_mm) };

        // Own triangulation in neutral space: centroid splits (standard) or a remeshing.
        let (npos, tris, parent, remeshed) = if plan.remesh {
            let expr = plan.expr;
            let lmc = lm;
            let deform = move |p: V3| add(p, face::displacement(&lmc, expr, p));
            let r = remesh(
                &p0,
                &src.tris,
                0.5 * split_frac,
                &mut rng,
                &deform,
                CHORDAL_MM,
            );
            (
                r.rest.clone(),
                r.tris,
                Parent::Split(vec![]),
                Some((r.rest, r.cand, r.moved)),
            )
        } else {
            let mut npos: Vec<V3> = p0.clone();
            let mut tris = Vec::new();
            let mut parent = Vec::new();
            let e = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
            let third = [1.0 / 3.0; 3];
            for (ti, t) in src.tris.iter().enumerate() {
                if rng.f64() < split_frac {
                    let c = scale(
                        add(add(p0[t[0] as usize], p0[t[1] as usize]), p0[t[2] as usize]),
                        1.0 / 3.0,
                    );
                    let ci = npos.len() as u32;
                    npos.push(c);
                    for j in 0..3 {
                        let (a, b) = (j, (j + 1) % 3);
                        tris.push([t[a], t[b], ci]);
                        parent.push((ti as u32, [e[a], e[b], third]));
                    }
                } else {
                    tris.push(*t);
                    parent.push((ti as u32, e));
                }
            }
            (npos, tris, Parent::Split(parent), None)
        };
        // Deform on the neutral surface, then move rigidly.
        let skin: Vec<V3> = npos
            .iter()
            .map(|&p| face::displacement(&lm, plan.expr, p))
            .collect();
        let def: Vec<V3> = npos
            .iter()
            .zip(&skin)
            .map(|(&p, &d)| moved(add(p, d)))
            .collect();
        // Own vertex order.
        let m = npos.len();
        let mut order: Vec<u32> = (0..m as u32).collect();
        for i in (1..m).rev() {
            let j = rng.below(i + 1);
            order.swap(i, j);
        }
        let mut new_of_old = vec![0u32; m];
        for (new, &old) in order.iter().enumerate() {
            new_of_old[old as usize] = new as u32;
        }
        let pos: Vec<V3> = order.iter().map(|&o| def[o as usize]).collect();
        let tris: Vec<[u32; 3]> = tris
            .iter()
            .map(|t: &[u32; 3]| t.map(|v| new_of_old[v as usize]))
            .collect();
        let (parent, moved_stats) = match remeshed {
            Some((rest, cand, mv)) => (
                Parent::Remesh {
                    rest: order.iter().map(|&o| rest[o as usize]).collect(),
                    cand,
                },
                mv,
            ),
            None => (parent, (0, 0, 0)),
        };
        let scan = Scan {
            name: plan.name.clone(),
            pos,
            tris,
            parent,
        };
        let ls = match &plan.light {
            LightPlan::Standard => {
                let gain = rng.range(-0.04, 0.04);
                LightSpec::draw(&mut rng, gain, 0.01, 0.05)
            }
            LightPlan::Hard => {
                let gain = sign(&mut rng) * rng.range(0.07, 0.10);
                LightSpec::draw(&mut rng, gain, 0.03, 0.10)
            }
            LightPlan::Given(l) => *l,
        };
        let light = ls.light();
        let fl = emit(&args, &src, &p0, &tex, &scan, Some(&light))?;

        // Truth: the deformed, moved position of each reference vertex's material point.
        let mut st = [0.0f64; 4];
        let mut t = Vec::with_capacity(n);
        for i in 0..n {
            let ds = norm(skin[i]);
            let q = match &scan.parent {
                Parent::Split(_) => scan.pos[new_of_old[i] as usize],
                Parent::Remesh { .. } => {
                    moved(add(p0[i], face::displacement(&lm, plan.expr, p0[i])))
                }
            };
            let ds = if plan.remesh {
                norm(face::displacement(&lm, plan.expr, p0[i]))
            } else {
                ds
            };
            let dt = norm(sub(q, p0[i]));
            st[0] = st[0].max(ds);
            st[1] += ds / n as f64;
            st[2] = st[2].max(dt);
            st[3] += dt / n as f64;
            t.push(q);
        }
        // Visible: visible in the reference, and its material point on a triangle the scan
        // keeps (centroid splits: the vertex itself is on the scan's surface).
        let mask: Vec<bool> = match &scan.parent {
            Parent::Split(_) => (0..n)
                .map(|i| vis0[i] && fl.vis[new_of_old[i] as usize])
                .collect(),
            Parent::Remesh { rest, .. } => {
                let g = Grid3::new(rest, &scan.tris, None, 5.0);
                use rayon::prelude::*;
                (0..n)
                    .into_par_iter()
                    .map(|i| vis0[i] && fl.keep[g.nearest(rest, &scan.tris, p0[i]).1])
                    .collect()
            }
        };
        let visible = mask.iter().filter(|&&v| v).count();
        // Chordal error: the visible truth points' distance to the scan's kept triangles.
        let (chordal_max, chordal_mean) = {
            use rayon::prelude::*;
            let g = Grid3::new(&scan.pos, &scan.tris, Some(&fl.keep), 5.0);
            let d: Vec<f64> = (0..n)
                .into_par_iter()
                .filter(|&i| mask[i])
                .map(|i| g.dist(&scan.pos, &scan.tris, t[i]))
                .collect();
            (
                d.iter().cloned().fold(0.0, f64::max),
                d.iter().sum::<f64>() / d.len().max(1) as f64,
            )
        };
        // Landmarks: true positions (material points deformed and moved) and the noisy
        // detector output in the tangent plane of the deformed surface.
        let mut lrng = Rng::new(
            args.seed
                .wrapping_mul(0x9E37_79B9)
                .wrapping_add(0x4C4D_0000 + k as u64),
        );
        let truth_of = |q: V3| moved(add(q, face::displacement(&lm, plan.expr, q)));
        let mut ltrue = Vec::new();
        let mut lout = Vec::new();
        for l in &named {
            let tv = src.tris[l.face as usize].map(|v| v as usize);
            let q = truth_of(l.p);
            let c = tv.map(|v| truth_of(p0[v]));
            let nrm = unit(cross(sub(c[1], c[0]), sub(c[2], c[0])));
            let any = if nrm[0].abs() < 0.9 {
                [1.0, 0.0, 0.0]
            } else {
                [0.0, 1.0, 0.0]
            };
            let e1 = unit(cross(nrm, any));
            let e2 = cross(nrm, e1);
            let (g1, g2) = (gauss01(&mut lrng), gauss01(&mut lrng));
            let noisy = add(
                q,
                add(
                    scale(e1, args.landmark_noise * g1),
                    scale(e2, args.landmark_noise * g2),
                ),
            );
            ltrue.push(q);
            if tv.iter().all(|&v| mask[v]) {
                lout.push((l.name.as_str(), noisy));
            }
        }
        write::landmarks_scan(&dir.join(format!("{}.landmarks.json", plan.name)), &lout)?;
        lm_truth.push(ltrue);
        truth.push(t);
        masks.push(mask);
        let info = ScanInfo {
            name: plan.name.clone(),
            what: plan.what.clone(),
            glb: plan.glb,
            remesh: plan.remesh,
            verts: fl.written.0,
            tris: fl.written.1,
            split_frac: if plan.remesh {
                0.5 * split_frac
            } else {
                split_frac
            },
            rot_deg,
            trans_mm,
            skin_max: st[0],
            skin_mean: st[1],
            total_max: st[2],
            total_mean: st[3],
            gain: ls.gain,
            tint: ls.tint,
            shading: ls.amp,
            folded: fl.folded,
            visible,
            chordal_max,
            chordal_mean,
            moved: moved_stats,
            landmarks: (lout.len(), named.len()),
            secs: ts.elapsed().as_secs_f64(),
            charts: fl.charts,
        };
        println!(
            "{} ({}): {} vertices, {} triangles (split {:.0} %), rot ({:.2}, {:.2}, {:.2}) deg, trans ({:.2}, {:.2}, {:.2}) mm, skin max {:.2} mean {:.2} mm, with head motion max {:.2} mean {:.2} mm, {} folded UV triangles, {} reference vertices visible in both",
            info.name, info.what, info.verts, info.tris, 100.0 * info.split_frac,
            rot_deg[0], rot_deg[1], rot_deg[2], trans_mm[0], trans_mm[1], trans_mm[2],
            info.skin_max, info.skin_mean, info.total_max, info.total_mean, info.folded, info.visible
        );
        println!(
            "  lighting gain {:+.3}, tint ({:+.3}, {:+.3}, {:+.3}), shading ±{:.2}; chordal error of the visible truth points max {:.4} mean {:.4} mm; {} of {} landmarks visible; {:.1} s",
            info.gain, info.tint[0], info.tint[1], info.tint[2], info.shading,
            info.chordal_max, info.chordal_mean, info.landmarks.0, info.landmarks.1, info.secs
        );
        if plan.remesh {
            println!(
                "  remeshed: {} vertices moved ({} with shrunk moves), {} left in place",
                info.moved.0, info.moved.1, info.moved.2
            );
        }
        infos.push(info);
    }
    write::truth(
        &dir.join("truth.json"),
        args.layout,
        &infos,
        &truth,
        &vis0,
        &masks,
    )?;
    write::landmark_truth(
        &dir.join("landmarks_truth.json"),
        args.landmark_noise,
        &named,
        &infos,
        &lm_truth,
    )?;
    // Some scans ship as binary glTF (texture embedded), written by uvtrack's own GLB writer
    // from the OBJ just made, so that registration is exercised on both formats.
    for info in infos.iter().filter(|i| i.glb) {
        let name = &info.name;
        let obj = dir.join(format!("{name}.obj"));
        let scan = uvtrack::mesh::load_scan(&obj, &uvtrack::mesh::LoadOptions::default())
            .with_context(|| format!("reading {}", obj.display()))?;
        uvtrack::mesh::write_glb(&scan, &dir.join(format!("{name}.glb")))?;
        let mut made: Vec<String> = ["obj", "mtl"].map(|e| format!("{name}.{e}")).to_vec();
        match info.charts.filter(|c| c.tiles > 1) {
            Some(c) => made.extend((0..c.tiles).map(|t| format!("{name}.{}.jpg", 1001 + t))),
            None => made.push(format!("{name}.jpg")),
        }
        for f in made {
            let p = dir.join(f);
            std::fs::remove_file(&p).with_context(|| format!("removing {}", p.display()))?;
        }
    }
    let lic = args.head.with_file_name("Infinite-Scan_License.txt");
    let bytes = std::fs::read(&lic).with_context(|| format!("reading {}", lic.display()))?;
    uvtrack::fsutil::write_bytes_atomic(&dir.join("Infinite-Scan_License.txt"), &bytes)?;
    let nvis = vis0.iter().filter(|&&v| v).count();
    let secs = t0.elapsed().as_secs_f64();
    write::readme(
        &dir.join("README.md"),
        &args,
        s,
        head_width,
        &lm,
        &named,
        n,
        neutral.tris.len(),
        (nf.folded, nvis),
        nf.charts,
        &infos,
    )?;
    println!("done in {secs:.1} s");
    Ok(())
}

/// Checks that the landmark faces index the triangles as uvtrack loads the written
/// reference (OBJ `f` lines in order): each face's corners read back where they were made.
fn check_face_numbering(
    path: &Path,
    p0: &[V3],
    tris: &[[u32; 3]],
    named: &[face::Named],
) -> Result<()> {
    let m = uvtrack::mesh::load_scan(path, &uvtrack::mesh::LoadOptions::geometry_only())
        .with_context(|| format!("reading {}", path.display()))?;
    if m.tris().len() != tris.len() {
        bail!(
            "{}: {} triangles read back, {} written",
            path.display(),
            m.tris().len(),
            tris.len()
        );
    }
    for l in named {
        let f = l.face as usize;
        for k in 0..3 {
            let a = m.positions()[m.tris()[f][k] as usize];
            let b = p0[tris[f][k] as usize];
            if (0..3).any(|j| (a[j] as f64 - b[j]).abs() > 1e-3) {
                bail!(
                    "{}: landmark {} face {f} corner {k} reads back at {a:?}, made at {b:?}",
                    path.display(),
                    l.name
                );
            }
        }
    }
    Ok(())
}

struct Light {
    gain: f64,
    tint: [f64; 3],
    f: Box<dyn Fn(V3) -> f64 + Sync>,
}

fn unit(v: V3) -> V3 {
    scale(v, 1.0 / norm(v).max(1e-12))
}

fn bbox(p: &[V3]) -> (V3, V3) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for q in p {
        for k in 0..3 {
            lo[k] = lo[k].min(q[k]);
            hi[k] = hi[k].max(q[k]);
        }
    }
    (lo, hi)
}

/// Lays out, bakes and writes one mesh; returns its folded UV triangle count and, per
/// vertex, whether it is on the outermost surface seen from the axis (visible in its own
/// texture: its radius within 1 mm of the winning surface's at its texel).
///
/// What a scan holds is decided by a single-chart projection: the cylindrical one, or the
/// spherical one for `--layout spherical` (a scanner seeing the head from all around that
/// axis or centre keeps the outermost surface). The cylindrical and spherical layouts are
/// that projection itself; `atlas` and `udim` lay the kept triangles out afresh as a packed
/// chart atlas (`atlas.rs`), so that those scans hold the same surface as the cylindrical
/// ones.
fn emit(
    args: &Args,
    src: &Source,
    p0: &[V3],
    tex: &uvtrack::image::Image,
    m: &Scan,
    light: Option<&Light>,
) -> Result<Emitted> {
    let lay = match args.layout {
        Layout::Spherical => layout::spherical(&m.pos, &m.tris),
        _ => layout::cylindrical(&m.pos, &m.tris),
    };
    let written;
    let (tw, th) = (tex.width, tex.height);
    let at = |ti: usize, b: [f64; 3]| -> V3 {
        let t = m.tris[ti];
        let mut q = [0.0; 3];
        for j in 0..3 {
            q = add(q, scale(m.pos[t[j] as usize], b[j]));
        }
        q
    };
    let prio = |ti: usize, b: [f64; 3]| lay.proj.radius(at(ti, b));
    eprintln!("  {}", lay.proj.describe());
    let color = |ti: usize, b: [f64; 3]| {
        // The original triangle and barycentric coordinates there.
        let (ot, ob) = m.parent.source(ti, b, &m.tris, p0, &src.tris);
        let tt = src.tri_tex[ot as usize];
        let mut uv = [0.0; 2];
        for j in 0..3 {
            let q = src.tex[tt[j] as usize];
            uv[0] += ob[j] * q[0];
            uv[1] += ob[j] * q[1];
        }
        let x = (uv[0] * tw as f64 - 0.5) as f32;
        let y = ((1.0 - uv[1]) * th as f64 - 0.5) as f32;
        let mut c = [0.0f32; 3];
        for (k, ck) in c.iter_mut().enumerate() {
            *ck = uvtrack::image::sample_bilinear(tex.plane(k), tw, th, x, y);
        }
        if let Some(l) = light {
            let q = at(ti, b);
            let g = (1.0 + l.gain) * (1.0 + (l.f)(q));
            for (k, ck) in c.iter_mut().enumerate() {
                *ck *= (g * (1.0 + l.tint[k])) as f32;
            }
        }
        c
    };
    let packed = matches!(args.layout, Layout::Atlas | Layout::Udim);
    let best = if packed {
        // Only what the projection sees; the texture is baked into the atlas below.
        bake::raster(&lay.vt, &lay.tri_vt, args.size, prio).best
    } else {
        let (img, best) = bake::bake(&lay.vt, &lay.tri_vt, args.size, prio, color);
        write::jpeg(&args.dir.join(format!("{}.jpg", m.name)), &img)?;
        best
    };
    let sz = args.size;
    let mut vis: Vec<bool> = (0..m.pos.len())
        .map(|j| {
            let p = lay.vt[j];
            let x = ((p[0] * sz as f64 - 0.5).round().max(0.0) as usize).min(sz - 1);
            let y = (((1.0 - p[1]) * sz as f64 - 0.5).round().max(0.0) as usize).min(sz - 1);
            lay.proj.radius(m.pos[j]) >= best[y * sz + x] - 1.0
        })
        .collect();
    // Triangles on the outermost surface: all corners visible from the axis, not folded
    // in UV.
    let good: Vec<bool> = (0..m.tris.len())
        .map(|f| {
            let t = m.tris[f];
            let tv = lay.tri_vt[f];
            let (a, b, c) = (
                lay.vt[tv[0] as usize],
                lay.vt[tv[1] as usize],
                lay.vt[tv[2] as usize],
            );
            let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
            area > 0.0 && t.iter().all(|&v| vis[v as usize])
        })
        .collect();
    // A scan holds what the scanner sees: only triangles on the outermost surface. The
    // reference keeps its whole topology, pockets included.
    let keep: Vec<usize> = if light.is_some() {
        (0..m.tris.len()).filter(|&f| good[f]).collect()
    } else {
        (0..m.tris.len()).collect()
    };
    let tris: Vec<[u32; 3]> = keep.iter().map(|&f| m.tris[f]).collect();
    let mut folded = lay.folded;
    let mut chart_stats = None;
    if packed {
        let mut r = Rng::new(
            args.seed.wrapping_mul(0x0A71_A5ED)
                ^ m.name.bytes().fold(0xCBF2_9CE4_8422_2325u64, |h, c| {
                    (h ^ c as u64).wrapping_mul(0x0100_0000_01B3)
                }),
        );
        let mut params = atlas::Params {
            size: args.size,
            tiles: if args.layout == Layout::Udim {
                2 + r.below(3)
            } else {
                1
            },
            seeds: 0,
            charts: 60 + r.below(91),
            cone_deg: 60.0,
            gutter: 4.0,
            mirror_share: 0.2,
            seed: r.next_u64(),
        };
        params.seeds = (params.charts as f64 * 0.6) as usize;
        let ta = std::time::Instant::now();
        let at_ = atlas::build(&m.pos, &tris, &params);
        folded = at_.flipped;
        let udim = params.tiles > 1;
        for t in 0..params.tiles {
            let sel: Vec<usize> = (0..tris.len())
                .filter(|&i| at_.tile[at_.chart[i] as usize] as usize == t)
                .collect();
            let vt: Vec<[f64; 2]> = at_.vt.iter().map(|q| [q[0] - t as f64, q[1]]).collect();
            let tv: Vec<[u32; 3]> = sel.iter().map(|&i| at_.tri_vt[i]).collect();
            let img = bake::shade(&bake::raster(&vt, &tv, args.size, |_, _| 0.0), |li, b| {
                color(keep[sel[li]], b)
            });
            let file = if udim {
                format!("{}.{}.jpg", m.name, 1001 + t)
            } else {
                format!("{}.jpg", m.name)
            };
            write::jpeg(&args.dir.join(file), &img)?;
        }
        let map = if udim {
            format!("{}.<UDIM>.jpg", m.name)
        } else {
            format!("{}.jpg", m.name)
        };
        written = write::obj(
            &args.dir,
            &m.name,
            &m.pos,
            &tris,
            &at_.vt,
            &at_.tri_vt,
            &map,
            6,
        )?;
        let off_axis = at_
            .rot_deg
            .iter()
            .filter(|&&d| {
                let r = d.rem_euclid(90.0);
                r.min(90.0 - r) > 5.0
            })
            .count();
        let st = ChartStats {
            charts: at_.charts,
            mirrored: at_.mirrored,
            off_axis,
            tiles: params.tiles,
            efficiency: at_.efficiency,
            texels_per_mm: at_.texels_per_mm,
            cone_charts: at_.cone_charts,
            overlap_splits: at_.overlap_splits,
            max_stretch: at_.max_stretch,
            seed_charts: params.seeds,
            segmented: at_.segmented,
            target: params.charts,
        };
        println!(
            "  atlas: {} charts ({} seeds, {} after segmenting, merged towards {}; {} from overlap splits), {} mirrored, {} rotated more than 5° off a quarter turn, {} tile(s), packing efficiency {:.1} %, {:.3} texels/mm, projection stretch at most {:.2}, {} flipped, {} degenerate; {:.1} s",
            st.charts, st.seed_charts, st.segmented, st.target, st.overlap_splits, st.mirrored, st.off_axis, st.tiles,
            100.0 * st.efficiency, st.texels_per_mm, st.max_stretch, folded, at_.degenerate, ta.elapsed().as_secs_f64()
        );
        chart_stats = Some(st);
    } else {
        let tri_vt: Vec<[u32; 3]> = keep.iter().map(|&f| lay.tri_vt[f]).collect();
        let map = format!("{}.jpg", m.name);
        written = write::obj(&args.dir, &m.name, &m.pos, &tris, &lay.vt, &tri_vt, &map, 5)?;
    }
    if light.is_some() {
        // A vertex is in the scan only if a kept triangle has it (the others are not
        // written): visible means on the scan's surface.
        let mut on_surface = vec![false; m.pos.len()];
        for t in &tris {
            for &v in t {
                on_surface[v as usize] = true;
            }
        }
        for (v, s) in vis.iter_mut().zip(on_surface) {
            *v &= s;
        }
    }
    Ok(Emitted {
        folded,
        vis,
        written,
        keep: good,
        charts: chart_stats,
    })
}

/// A packed atlas's figures, for the log and the README.
#[derive(Clone, Copy, Debug)]
pub struct ChartStats {
    pub charts: usize,
    pub seed_charts: usize,
    pub mirrored: usize,
    /// Charts rotated more than 5° away from every multiple of 90°.
    pub off_axis: usize,
    pub tiles: usize,
    pub efficiency: f64,
    pub texels_per_mm: f64,
    pub cone_charts: usize,
    pub overlap_splits: usize,
    pub max_stretch: f64,
    /// Charts after the segmentation and the count the merging aimed at.
    pub segmented: usize,
    pub target: usize,
}

/// What [`emit`] made of a mesh.
struct Emitted {
    /// UV triangles folded over (clockwise).
    folded: usize,
    /// Per vertex: on the outermost surface seen from the axis (and, for scans, written).
    vis: Vec<bool>,
    /// Vertices and triangles written.
    written: (usize, usize),
    /// Per triangle: on the outermost surface (kept in a scan; for the reference, the
    /// triangles inside the UV charts that landmarks may use).
    keep: Vec<bool>,
    /// The atlas's figures (packed layouts).
    charts: Option<ChartStats>,
}
