//! `--verify`: checks an output folder by reading its files back.

use super::geo::*;
use anyhow::{bail, Context, Result};
use std::path::Path;

struct Mesh {
    pos: Vec<V3>,
    tris: Vec<[u32; 3]>,
    vt: Vec<[f64; 2]>,
    tri_vt: Vec<[u32; 3]>,
}

/// Reads a mesh back through uvtrack's own readers (OBJ, or the .glb beside it).
fn load(path: &Path) -> Result<Mesh> {
    let path = if path.exists() {
        path.to_path_buf()
    } else {
        path.with_extension("glb")
    };
    let m = uvtrack::mesh::load_scan(&path, &uvtrack::mesh::LoadOptions::geometry_only())
        .with_context(|| format!("reading {}", path.display()))?;
    Ok(Mesh {
        pos: m
            .positions()
            .iter()
            .map(|c| [c[0] as f64, c[1] as f64, c[2] as f64])
            .collect(),
        tris: m.tris().to_vec(),
        vt: m.uvs().iter().map(|c| [c[0] as f64, c[1] as f64]).collect(),
        tri_vt: m.uv_tris().to_vec(),
    })
}

fn uv_area(m: &Mesh, f: usize) -> f64 {
    let t = m.tri_vt[f];
    let (a, b, c) = (
        m.vt[t[0] as usize],
        m.vt[t[1] as usize],
        m.vt[t[2] as usize],
    );
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// A mesh's UV charts (islands: triangles sharing texture-coordinate indices) and how they
/// lie: per triangle its chart, per chart its orientation (+1 counter-clockwise, −1
/// clockwise: mirrored), and the counts a packed atlas must keep at zero.
struct Charts {
    of: Vec<u32>,
    orient: Vec<f64>,
    /// Triangles whose orientation is not their chart's.
    flipped: usize,
    degenerate: usize,
    /// Pairs of UV triangles whose interiors overlap: in different charts, in one chart.
    overlap_between: usize,
    overlap_within: usize,
    /// How deep the deepest pair of UV triangles overlaps (UV units), counted or not.
    depth: f64,
    /// Least UV distance between triangles of different charts (UV units; ∞ for one chart).
    min_gap: f64,
    /// Total UV area of the triangles.
    area: f64,
    /// Triangles whose corners lie in different UDIM tiles; tiles used.
    straddling: usize,
    tiles: Vec<u32>,
}

fn find(p: &mut [u32], mut x: u32) -> u32 {
    while p[x as usize] != x {
        p[x as usize] = p[p[x as usize] as usize];
        x = p[x as usize];
    }
    x
}

fn charts(m: &Mesh, texels: f64, gap_search: f64) -> Charts {
    let nt = m.tri_vt.len();
    let mut parent: Vec<u32> = (0..m.vt.len() as u32).collect();
    for t in &m.tri_vt {
        for k in 1..3 {
            let (a, b) = (find(&mut parent, t[0]), find(&mut parent, t[k]));
            if a != b {
                parent[a.max(b) as usize] = a.min(b);
            }
        }
    }
    let mut id = vec![u32::MAX; m.vt.len()];
    let mut of = Vec::with_capacity(nt);
    let mut k = 0u32;
    for t in &m.tri_vt {
        let r = find(&mut parent, t[0]) as usize;
        if id[r] == u32::MAX {
            id[r] = k;
            k += 1;
        }
        of.push(id[r]);
    }
    let mut sum = vec![0.0; k as usize];
    let mut area = 0.0;
    for f in 0..nt {
        let a = uv_area(m, f);
        sum[of[f] as usize] += a;
        area += 0.5 * a.abs();
    }
    let orient: Vec<f64> = sum
        .iter()
        .map(|&s| if s < 0.0 { -1.0 } else { 1.0 })
        .collect();
    let (mut flipped, mut degenerate) = (0, 0);
    for f in 0..nt {
        let a = uv_area(m, f);
        if a == 0.0 {
            degenerate += 1;
        } else if a * orient[of[f] as usize] < 0.0 {
            flipped += 1;
        }
    }
    let tri2: Vec<[[f64; 2]; 3]> = m
        .tri_vt
        .iter()
        .map(|t| t.map(|i| m.vt[i as usize]))
        .collect();
    let cell = (area / nt.max(1) as f64).sqrt() * 3.0;
    // Overlaps shallower than a hundredth of a texel are the rounding of written
    // coordinates (6 decimals in OBJ, f32 in glTF) of triangles that touch: reported as the
    // deepest, not counted.
    let found = super::atlas::overlapping_pairs(&tri2, cell.max(1e-6), 1e-12, None);
    let depths: Vec<f64> = found
        .iter()
        .map(|&(a, b)| super::atlas::tri2_depth(&tri2[a as usize], &tri2[b as usize]))
        .collect();
    let depth = depths.iter().cloned().fold(0.0, f64::max);
    let pairs: Vec<(u32, u32)> = found
        .iter()
        .zip(&depths)
        .filter(|(_, &d)| d > 0.01 / texels)
        .map(|(p, _)| *p)
        .collect();
    let overlap_between = pairs
        .iter()
        .filter(|(a, b)| of[*a as usize] != of[*b as usize])
        .count();
    let overlap_within = pairs.len() - overlap_between;
    let min_gap = min_chart_gap(&tri2, &of, gap_search);
    let mut tiles: Vec<u32> = Vec::new();
    let mut straddling = 0;
    for t in &tri2 {
        let tu = |x: f64| (x - 1e-9).floor().max(0.0) as u32;
        let lo = t.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min);
        let hi = t.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max);
        let (a, b) = ((lo + 1e-9).floor().max(0.0) as u32, tu(hi));
        if a != b {
            straddling += 1;
        }
        if !tiles.contains(&a) {
            tiles.push(a);
        }
    }
    tiles.sort_unstable();
    Charts {
        of,
        orient,
        flipped,
        degenerate,
        overlap_between,
        overlap_within,
        depth,
        min_gap,
        area,
        straddling,
        tiles,
    }
}

/// Least distance between UV triangles of different charts, searched up to `reach` (UV
/// units; ∞ when no two charts come that close). The distance of two disjoint triangles is
/// that of a corner of one to the other.
fn min_chart_gap(tri2: &[[[f64; 2]; 3]], of: &[u32], reach: f64) -> f64 {
    use rayon::prelude::*;
    let cell = reach.max(1e-6);
    let mut grid: std::collections::HashMap<(i64, i64), Vec<u32>> = Default::default();
    let key = |p: [f64; 2]| ((p[0] / cell).floor() as i64, (p[1] / cell).floor() as i64);
    for (i, t) in tri2.iter().enumerate() {
        let (x0, y0) = key([
            t.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min),
            t.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min),
        ]);
        let (x1, y1) = key([
            t.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max),
            t.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max),
        ]);
        for y in y0..=y1 {
            for x in x0..=x1 {
                grid.entry((x, y)).or_default().push(i as u32);
            }
        }
    }
    (0..tri2.len())
        .into_par_iter()
        .map(|i| {
            let t = &tri2[i];
            let mut best = f64::INFINITY;
            for p in t {
                let (cx, cy) = key(*p);
                for y in cy - 1..=cy + 1 {
                    for x in cx - 1..=cx + 1 {
                        for &j in grid.get(&(x, y)).map(|v| &v[..]).unwrap_or(&[]) {
                            if of[j as usize] != of[i] {
                                best =
                                    best.min(super::atlas::point_tri2_dist(*p, &tri2[j as usize]));
                            }
                        }
                    }
                }
            }
            best
        })
        .reduce(|| f64::INFINITY, f64::min)
}

/// 2-D grid over UV triangles for point location.
struct UvGrid {
    n: usize,
    cells: Vec<Vec<u32>>,
}

impl UvGrid {
    fn new(m: &Mesh, n: usize) -> UvGrid {
        let mut cells = vec![Vec::new(); n * n];
        for f in 0..m.tris.len() {
            let t = m.tri_vt[f];
            let ps: Vec<[f64; 2]> = t.iter().map(|&k| m.vt[k as usize]).collect();
            let cell = |x: f64| ((x * n as f64).floor().max(0.0) as usize).min(n - 1);
            let (x0, x1) = (
                cell(ps.iter().map(|p| p[0]).fold(1.0, f64::min)),
                cell(ps.iter().map(|p| p[0]).fold(0.0, f64::max)),
            );
            let (y0, y1) = (
                cell(ps.iter().map(|p| p[1]).fold(1.0, f64::min)),
                cell(ps.iter().map(|p| p[1]).fold(0.0, f64::max)),
            );
            for y in y0..=y1 {
                for x in x0..=x1 {
                    cells[y * n + x].push(f as u32);
                }
            }
        }
        UvGrid { n, cells }
    }

    /// Barycentric coordinates of p in triangle f (in UV), clamped onto the triangle, and
    /// the 2-D distance from p to the triangle.
    fn locate_in(m: &Mesh, f: usize, p: [f64; 2]) -> ([f64; 3], f64) {
        let t = m.tri_vt[f];
        let lift = |q: [f64; 2]| [q[0], q[1], 0.0];
        let (a, b, c) = (
            lift(m.vt[t[0] as usize]),
            lift(m.vt[t[1] as usize]),
            lift(m.vt[t[2] as usize]),
        );
        let q = closest_on_tri(lift(p), a, b, c);
        let d = norm(sub(q, lift(p)));
        let d2 = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        if d2.abs() < 1e-18 {
            return ([1.0, 0.0, 0.0], d);
        }
        let l1 = ((q[0] - a[0]) * (c[1] - a[1]) - (q[1] - a[1]) * (c[0] - a[0])) / d2;
        let l2 = ((b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0])) / d2;
        ([1.0 - l1 - l2, l1, l2], d)
    }

    /// The triangle containing p (the outermost by `prio` where several do, as in the baked
    /// texture) or else the nearest one, and p's barycentric coordinates.
    fn locate(
        &self,
        m: &Mesh,
        p: [f64; 2],
        prio: &dyn Fn(usize, [f64; 3]) -> f64,
    ) -> (usize, [f64; 3], bool) {
        let n = self.n;
        let cx = ((p[0] * n as f64).floor().max(0.0) as usize).min(n - 1) as i64;
        let cy = ((p[1] * n as f64).floor().max(0.0) as usize).min(n - 1) as i64;
        let mut inside: Option<(f64, usize, [f64; 3])> = None;
        for &f in &self.cells[cy as usize * n + cx as usize] {
            let (b, d) = Self::locate_in(m, f as usize, p);
            if d <= 1e-12 {
                let q = prio(f as usize, b);
                if inside.is_none_or(|c| q > c.0) {
                    inside = Some((q, f as usize, b));
                }
            }
        }
        if let Some((_, f, b)) = inside {
            return (f, b, true);
        }
        let mut best = (usize::MAX, [0.0; 3], f64::INFINITY);
        for ring in 0..n as i64 {
            for y in (cy - ring)..=(cy + ring) {
                for x in (cx - ring)..=(cx + ring) {
                    if x < 0 || y < 0 || x >= n as i64 || y >= n as i64 {
                        continue;
                    }
                    if (x - cx).abs() != ring && (y - cy).abs() != ring {
                        continue;
                    }
                    for &f in &self.cells[y as usize * n + x as usize] {
                        let (b, d) = Self::locate_in(m, f as usize, p);
                        if d < best.2 - 1e-15 || (d <= best.2 + 1e-15 && (f as usize) < best.0) {
                            best = (f as usize, b, d);
                        }
                    }
                }
            }
            // Anything further than `ring` cells away is at least ring/n away.
            if best.2 <= ring as f64 / n as f64 {
                break;
            }
        }
        (best.0, best.1, best.2 <= 1e-12)
    }
}

/// Tiles along u (1 unless the layout is a UDIM set).
fn tile_count(m: &Mesh) -> f64 {
    m.vt.iter()
        .map(|p| p[0])
        .fold(1.0, f64::max)
        .ceil()
        .max(1.0)
}

/// The mesh with u divided by its tile count.
fn unit_square(m: &Mesh) -> Mesh {
    let t = tile_count(m);
    Mesh {
        pos: m.pos.clone(),
        tris: m.tris.clone(),
        vt: m.vt.iter().map(|p| [p[0] / t, p[1]]).collect(),
        tri_vt: m.tri_vt.clone(),
    }
}

/// The texture size (width) of the reference: neutral.jpg, or its first UDIM tile.
fn texture_size(dir: &Path) -> Result<usize> {
    for f in ["neutral.jpg", "neutral.1001.jpg"] {
        let p = dir.join(f);
        if p.exists() {
            let (w, _) =
                image::image_dimensions(&p).with_context(|| format!("reading {}", p.display()))?;
            return Ok(w as usize);
        }
    }
    bail!("{}: no neutral.jpg or neutral.1001.jpg", dir.display())
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * q).round() as usize]
}

pub fn run(dir: &Path, preview: &Path) -> Result<()> {
    let neutral = load(&dir.join("neutral.obj"))?;
    let truth: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("truth.json"))?)?;
    let scans = truth["scans"].as_object().context("truth.json: no scans")?;
    let n = neutral.pos.len();
    if !neutral
        .vt
        .iter()
        .all(|p| p[0].is_finite() && p[1].is_finite())
    {
        bail!("neutral.obj: non-finite texture coordinates");
    }
    println!("neutral: {n} vertices, {} triangles", neutral.tris.len());
    let mut ok = true;
    let mut counts = vec![n];
    let mut meshes = vec![("neutral".to_string(), neutral)];
    for name in scans.keys() {
        let m = load(&dir.join(format!("{name}.obj")))?;
        if !m.vt.iter().all(|p| p[0].is_finite() && p[1].is_finite()) {
            bail!("{name}.obj: non-finite texture coordinates");
        }
        counts.push(m.pos.len());
        meshes.push((name.clone(), m));
    }
    // (a) vertex counts all different.
    let mut sorted = counts.clone();
    sorted.sort_unstable();
    sorted.dedup();
    let a_ok = sorted.len() == counts.len();
    // Every scan must differ from the reference; among many frames an equal count of two
    // scans is possible by chance and only reported.
    let a_ref = counts[1..].iter().all(|&c| c != n);
    println!(
        "(a) vertex counts {:?}: all different: {a_ok}; all different from the reference: {a_ref}",
        counts
    );
    ok &= a_ref && (a_ok || counts.len() > 8);
    // (c) UV orientation and range; (h) charts.
    let layout = truth["layout"].as_str().unwrap_or("cylindrical");
    let packed = matches!(layout, "atlas" | "udim");
    let texels = texture_size(dir)? as f64;
    println!("layout: {layout}; textures {texels}² texels per tile");
    let mut chart_info: Vec<Charts> = Vec::new();
    for (name, m) in &meshes {
        let pos = (0..m.tris.len()).filter(|&f| uv_area(m, f) > 0.0).count();
        let neg = (0..m.tris.len()).filter(|&f| uv_area(m, f) < 0.0).count();
        let zero = m.tris.len() - pos - neg;
        let umax = if layout == "udim" { 10.0 } else { 1.0 };
        let in_range =
            m.vt.iter()
                .all(|p| (0.0..=umax).contains(&p[0]) && (0.0..=1.0).contains(&p[1]));
        let (u0, u1) = (
            m.vt.iter().map(|p| p[0]).fold(f64::INFINITY, f64::min),
            m.vt.iter().map(|p| p[0]).fold(f64::NEG_INFINITY, f64::max),
        );
        let (v0, v1) = (
            m.vt.iter().map(|p| p[1]).fold(1.0, f64::min),
            m.vt.iter().map(|p| p[1]).fold(0.0, f64::max),
        );
        let wide = (0..m.tris.len())
            .filter(|&f| {
                let t = m.tri_vt[f];
                let us: Vec<f64> = t.iter().map(|&k| m.vt[k as usize][0]).collect();
                us.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
                    - us.iter().cloned().fold(f64::INFINITY, f64::min)
                    > 0.5
            })
            .count();
        println!(
            "(c) {name}: UV triangles {pos} counter-clockwise, {neg} clockwise, {zero} degenerate; u {u0:.4}..{u1:.4}, v {v0:.4}..{v1:.4}, in [0,{umax}]×[0,1]: {in_range}; wider than half a tile (pole triangles around the axis): {wide}"
        );
        ok &= in_range && wide <= 8;
        // (h) Charts: a packed atlas has tens to hundreds, none overlapping another or
        // itself (by more than 0.01 texel), no triangle flipped against its chart, gutters of a few texels, and (UDIM)
        // every triangle inside one tile, 2–4 tiles from 1001 on.
        let ch = charts(m, texels, 16.0 / texels);
        let nch = ch.orient.len();
        let mirrored = ch.orient.iter().filter(|&&o| o < 0.0).count();
        let tiles_ok = if layout == "udim" {
            (2..=4).contains(&ch.tiles.len())
                && ch.tiles.iter().enumerate().all(|(i, &t)| t == i as u32)
                && ch.straddling == 0
        } else {
            ch.tiles == [0]
        };
        let h_ok = !packed
            || ((30..=400).contains(&nch)
                && ch.flipped == 0
                && ch.overlap_between == 0
                && ch.overlap_within == 0
                && ch.degenerate == 0
                && ch.min_gap * texels >= 2.0
                && tiles_ok);
        let gap = if ch.min_gap.is_finite() {
            format!("{:.2} texels", ch.min_gap * texels)
        } else {
            "none within 16 texels".into()
        };
        println!(
            "(h) {name}: {nch} UV charts ({mirrored} mirrored), {} triangles flipped against their chart, {} degenerate; UV triangle pairs overlapping by more than 0.01 texel: {} between charts, {} within a chart (deepest overlap {:.1e} texels); least gap between charts {gap}; tiles {:?} (UDIM {:?}), {} triangles across a tile edge; packing efficiency {:.1} %{}",
            ch.flipped,
            ch.degenerate,
            ch.overlap_between,
            ch.overlap_within,
            ch.depth * texels,
            ch.tiles,
            ch.tiles.iter().map(|t| 1001 + t).collect::<Vec<_>>(),
            ch.straddling,
            100.0 * ch.area / ch.tiles.len().max(1) as f64,
            if packed {
                if h_ok { ": ok" } else { ": FAIL" }
            } else {
                " (single-chart projection: its folds are the pockets)"
            }
        );
        ok &= h_ok;
        if name == "neutral" {
            // Orientation where it matters: triangles whose corners are all visible from the
            // axis (on the outermost surface).
            let vis = visible_reference(&truth)?;
            let vt: Vec<usize> = (0..m.tris.len())
                .filter(|&f| m.tris[f].iter().all(|&i| vis[i as usize]))
                .collect();
            let vneg = vt
                .iter()
                .filter(|&&f| uv_area(m, f) * ch.orient[ch.of[f] as usize] < 0.0)
                .count();
            println!(
                "(c) neutral, triangles with all corners visible from the axis: {} of which {vneg} flipped against their chart",
                vt.len()
            );
        }
        chart_info.push(ch);
    }
    // (f) landmarks of the reference.
    let lm_truth: serde_json::Value = {
        let p = dir.join("landmarks_truth.json");
        serde_json::from_slice(
            &std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?,
        )
        .with_context(|| format!("parsing {}", p.display()))?
    };
    ok &= landmarks_neutral(dir, &meshes[0].1, &chart_info[0], &truth, &lm_truth)?;
    // (b) truth on the scan surfaces; (e) no-flow baseline.
    let ngrid = &meshes[0].1;
    // Neutral per-vertex UV: the vt of its first corner.
    let ntiles = tile_count(ngrid);
    let mut nuv = vec![[f64::NAN; 2]; n];
    for (t, tv) in ngrid.tris.iter().zip(&ngrid.tri_vt) {
        for k in 0..3 {
            if nuv[t[k] as usize][0].is_nan() {
                let q = ngrid.vt[tv[k] as usize];
                nuv[t[k] as usize] = [q[0] / ntiles, q[1]];
            }
        }
    }
    for (name, m) in meshes.iter().skip(1) {
        let tp: Vec<V3> = scans[name]
            .as_array()
            .context("truth: scan not an array")?
            .iter()
            .map(|q| {
                let a = q.as_array().unwrap();
                [
                    a[0].as_f64().unwrap(),
                    a[1].as_f64().unwrap(),
                    a[2].as_f64().unwrap(),
                ]
            })
            .collect();
        if tp.len() != n {
            bail!("truth {name}: {} points, expected {n}", tp.len());
        }
        use rayon::prelude::*;
        let g3 = Grid3::new(&m.pos, &m.tris, None, 5.0);
        // the scans hold the outer surface only: the truth of a vertex visible in the scan
        // lies on it (a pocket's vertex has no surface to lie on)
        let seen: Vec<bool> = truth["visible"][name]
            .as_array()
            .context("truth: no visible mask")?
            .iter()
            .map(|v| v.as_u64() == Some(1))
            .collect();
        let dmax = tp
            .par_iter()
            .zip(&seen)
            .filter(|(_, &s)| s)
            .map(|(&p, _)| g3.dist(&m.pos, &m.tris, p))
            .reduce(|| 0.0, f64::max);
        // Remeshed scans: the truth lies off the scan's triangles by the chordal error the
        // generator recorded (plus the files' 3-decimal rounding); it must stay ≪ 0.1 mm.
        let chordal = truth["stats"][name]["chordal_max_mm"].as_f64();
        let tol = chordal.map_or(1e-3, |c| c + 2e-3);
        let b_ok = dmax < tol && chordal.is_none_or(|c| c < 0.1);
        ok &= b_ok;
        // UDIM: every tile set squeezed into [0, 1]² (the baseline only asks which scan
        // triangle holds a reference UV).
        let mq = unit_square(m);
        let grid = UvGrid::new(&mq, 256);
        let proj = if layout == "spherical" {
            Projection::Sphere(Sphere::fit(&m.pos))
        } else {
            Projection::Cylinder(Cylinder::fit(&m.pos))
        };
        let at = |f: usize, b: [f64; 3]| {
            let t = m.tris[f];
            let mut q = [0.0; 3];
            for k in 0..3 {
                q = add(q, scale(m.pos[t[k] as usize], b[k]));
            }
            q
        };
        let prio = |f: usize, b: [f64; 3]| proj.radius(at(f, b));
        let vis: Vec<bool> = truth["visible"][name]
            .as_array()
            .context("truth: no visibility mask")?
            .iter()
            .map(|v| v.as_u64() == Some(1))
            .collect();
        let res: Vec<(f64, bool)> = (0..n)
            .into_par_iter()
            .map(|i| {
                let (f, b, inside) = grid.locate(&mq, nuv[i], &prio);
                (norm(sub(at(f, b), tp[i])), inside)
            })
            .collect();
        let outside = res.iter().filter(|r| !r.1).count();
        let mut e: Vec<f64> = res.iter().map(|r| r.0).collect();
        let mut ev: Vec<f64> = res
            .iter()
            .zip(&vis)
            .filter(|(_, &v)| v)
            .map(|(r, _)| r.0)
            .collect();
        let mean = e.iter().sum::<f64>() / n as f64;
        let p95 = percentile(&mut e, 0.95);
        let max = e[n - 1];
        let nv = ev.len();
        let vmean = ev.iter().sum::<f64>() / nv as f64;
        let vp95 = percentile(&mut ev, 0.95);
        println!(
            "(b) {name}: max distance of the visible vertices' truth points to the scan surface {dmax:.2e} mm (tolerance {tol:.2e}{}): {}",
            chordal.map_or(String::new(), |c| format!(", recorded chordal error {c:.4} mm")),
            if b_ok { "ok" } else { "FAIL" }
        );
        ok &= landmarks_scan(dir, name, m, &g3, &lm_truth)?;
        println!("(e) {name}: no-flow baseline, all {n} vertices: mean {mean:.3} mm, p95 {p95:.3} mm, max {max:.3} mm; {nv} visible vertices: mean {vmean:.3} mm, p95 {vp95:.3} mm ({outside} reference UVs outside every scan triangle, nearest used)");
    }
    // (d) side-by-side preview: the neutral and scan_01 textures, or for packed layouts the
    // chart outlines over the textures of the reference and two scans.
    let out = if packed {
        let show: Vec<usize> = (0..meshes.len().min(3)).collect();
        layouts_picture(dir, &meshes, &chart_info, &show, 384)?
    } else {
        let a = uvtrack::image::load(&dir.join("neutral.jpg"))?;
        let first = scans.keys().next().context("truth.json: no scans")?;
        let b = uvtrack::image::load(&dir.join(format!("{first}.jpg")))?;
        let s = 320;
        let (a, b) = (
            uvtrack::image::resize(&a, s, s),
            uvtrack::image::resize(&b, s, s),
        );
        let mut out = uvtrack::image::Image::new(2 * s + 8, s, 3);
        for c in 0..3 {
            for y in 0..s {
                for x in 0..2 * s + 8 {
                    let v = if x < s {
                        a.get(c, x, y)
                    } else if x >= s + 8 {
                        b.get(c, x - s - 8, y)
                    } else {
                        1.0
                    };
                    out.data[(c * s + y) * (2 * s + 8) + x] = v;
                }
            }
        }
        out
    };
    if let Some(d) = preview.parent() {
        std::fs::create_dir_all(d)?;
    }
    uvtrack::image::save_png(&out, preview)?;
    println!(
        "(d) wrote {} ({} bytes)",
        preview.display(),
        std::fs::metadata(preview)?.len()
    );
    if !ok {
        bail!("verification failed");
    }
    println!("all checks passed");
    Ok(())
}

/// One tile of a mesh's texture: `NAME.jpg` / `NAME.<1001+tile>.jpg`, or the texture of
/// `NAME.glb` (its UDIM tiles side by side, as uvtrack packs them).
fn tile_texture(dir: &Path, name: &str, tile: u32, tiles: usize) -> Result<uvtrack::image::Image> {
    let file = if tiles > 1 {
        dir.join(format!("{name}.{}.jpg", 1001 + tile))
    } else {
        dir.join(format!("{name}.jpg"))
    };
    if file.exists() {
        return Ok(uvtrack::image::load(&file)?);
    }
    let glb = dir.join(format!("{name}.glb"));
    let scan = uvtrack::mesh::load_scan(&glb, &uvtrack::mesh::LoadOptions::default())
        .with_context(|| format!("reading {}", glb.display()))?;
    let t = scan
        .texture()
        .with_context(|| format!("{}: no texture", glb.display()))?;
    let w = t.width / tiles.max(1);
    let mut out = uvtrack::image::Image::new(w, t.height, 3);
    for c in 0..3 {
        for y in 0..t.height {
            for x in 0..w {
                out.data[(c * t.height + y) * w + x] = t.get(c, tile as usize * w + x, y);
            }
        }
    }
    Ok(out)
}

/// The UV layouts of the meshes `show`: per mesh a row of its tiles (`px` pixels each), the
/// texture under the chart outlines (edges of one triangle only), yellow, or magenta for
/// mirrored charts. A single-tile atlas puts the meshes side by side instead.
fn layouts_picture(
    dir: &Path,
    meshes: &[(String, Mesh)],
    charts: &[Charts],
    show: &[usize],
    px: usize,
) -> Result<uvtrack::image::Image> {
    let gap = 8;
    let tiles: Vec<usize> = show.iter().map(|&i| charts[i].tiles.len().max(1)).collect();
    let single = tiles.iter().all(|&t| t == 1);
    let (cols, rows) = if single {
        (show.len(), 1)
    } else {
        (*tiles.iter().max().unwrap_or(&1), show.len())
    };
    let (w, h) = (cols * px + (cols - 1) * gap, rows * px + (rows - 1) * gap);
    let mut out = uvtrack::image::Image::new(w, h, 3);
    out.data.iter_mut().for_each(|v| *v = 1.0);
    let put = |out: &mut uvtrack::image::Image, x: usize, y: usize, c: [f32; 3]| {
        for (k, ck) in c.iter().enumerate() {
            out.data[(k * h + y) * w + x] = *ck;
        }
    };
    for (row, &i) in show.iter().enumerate() {
        let (name, m) = &meshes[i];
        let ch = &charts[i];
        for t in 0..tiles[row] {
            let (ox, oy) = if single {
                (row * (px + gap), 0)
            } else {
                (t * (px + gap), row * (px + gap))
            };
            let tex = tile_texture(dir, name, t as u32, tiles[row])?;
            let tex = uvtrack::image::resize(&tex, px, px);
            for y in 0..px {
                for x in 0..px {
                    let c = [0, 1, 2].map(|k| tex.get(k, x, y));
                    put(&mut out, ox + x, oy + y, c);
                }
            }
            // Boundary edges: texture-coordinate edges of one triangle.
            let mut edges: std::collections::HashMap<(u32, u32), (u32, u32)> = Default::default();
            for (f, tv) in m.tri_vt.iter().enumerate() {
                for k in 0..3 {
                    let (a, b) = (tv[k], tv[(k + 1) % 3]);
                    edges.entry((a.min(b), a.max(b))).or_insert((0, f as u32)).0 += 1;
                }
            }
            for (&(a, b), &(count, f)) in &edges {
                if count != 1 {
                    continue;
                }
                let (p, q) = (m.vt[a as usize], m.vt[b as usize]);
                if (p[0] + q[0]) * 0.5 < t as f64 || (p[0] + q[0]) * 0.5 >= t as f64 + 1.0 {
                    continue;
                }
                let colour = if ch.orient[ch.of[f as usize] as usize] < 0.0 {
                    [1.0, 0.1, 0.9]
                } else {
                    [1.0, 0.9, 0.0]
                };
                let to_px = |u: [f64; 2]| [(u[0] - t as f64) * px as f64, (1.0 - u[1]) * px as f64];
                let (p, q) = (to_px(p), to_px(q));
                let steps = ((q[0] - p[0]).abs().max((q[1] - p[1]).abs()).ceil() as usize).max(1);
                for j in 0..=steps {
                    let s = j as f64 / steps as f64;
                    let x = (p[0] + s * (q[0] - p[0])).floor();
                    let y = (p[1] + s * (q[1] - p[1])).floor();
                    if x >= 0.0 && y >= 0.0 && (x as usize) < px && (y as usize) < px {
                        put(&mut out, ox + x as usize, oy + y as usize, colour);
                    }
                }
            }
        }
    }
    Ok(out)
}

/// Reads a landmark file (docs/landmarks.md) as (name, landmark object) pairs, checking the
/// header and that names are unique and non-empty.
fn read_landmarks(path: &Path) -> Result<Vec<(String, serde_json::Value)>> {
    let v: serde_json::Value = serde_json::from_slice(
        &std::fs::read(path).with_context(|| format!("reading {}", path.display()))?,
    )
    .with_context(|| format!("parsing {}", path.display()))?;
    if v["format"] != "uvtrack-landmarks" || v["version"] != 1 {
        bail!("{}: not a uvtrack-landmarks version 1 file", path.display());
    }
    let mut out: Vec<(String, serde_json::Value)> = Vec::new();
    for (i, l) in v["landmarks"]
        .as_array()
        .with_context(|| format!("{}: no landmarks array", path.display()))?
        .iter()
        .enumerate()
    {
        let name = l["name"].as_str().unwrap_or("");
        if name.is_empty() || out.iter().any(|(n, _)| n == name) {
            bail!(
                "{}: landmark {i}: missing or duplicate name",
                path.display()
            );
        }
        let locs = ["face", "position", "uv"]
            .iter()
            .filter(|k| l.get(**k).is_some())
            .count();
        if locs != 1 {
            bail!("{}: landmark {name}: {locs} locations", path.display());
        }
        out.push((name.to_string(), l.clone()));
    }
    Ok(out)
}

fn v3(v: &serde_json::Value) -> Option<V3> {
    let a = v.as_array()?;
    if a.len() != 3 {
        return None;
    }
    Some([a[0].as_f64()?, a[1].as_f64()?, a[2].as_f64()?])
}

/// (f) The reference's landmarks: `face` + `bary` valid, the point (on the triangles as
/// uvtrack loads neutral.obj) where the generator made it, on a triangle inside the UV
/// charts (counter-clockwise) with its corners visible.
fn landmarks_neutral(
    dir: &Path,
    m: &Mesh,
    ch: &Charts,
    truth: &serde_json::Value,
    lt: &serde_json::Value,
) -> Result<bool> {
    let path = dir.join("neutral.landmarks.json");
    let lms = read_landmarks(&path)?;
    let vis = visible_reference(truth)?;
    let (mut worst, mut bad) = (0.0f64, 0usize);
    for (name, l) in &lms {
        let f = l["face"]
            .as_u64()
            .with_context(|| format!("{}: {name}: face not an index", path.display()))?
            as usize;
        let b = v3(&l["bary"]).with_context(|| format!("{}: {name}: bad bary", path.display()))?;
        if f >= m.tris.len()
            || b.iter().any(|&x| x < -1e-6)
            || (b[0] + b[1] + b[2] - 1.0).abs() > 1e-4
        {
            bail!(
                "{}: {name}: face {f} or barycentric coordinates {b:?} invalid",
                path.display()
            );
        }
        let t = m.tris[f];
        let mut p = [0.0; 3];
        for k in 0..3 {
            p = add(p, scale(m.pos[t[k] as usize], b[k]));
        }
        let want = lt["landmarks"]
            .as_array()
            .and_then(|a| a.iter().find(|x| x["name"] == name.as_str()))
            .and_then(|x| v3(&x["neutral"]))
            .with_context(|| format!("landmarks_truth.json: no neutral position for {name}"))?;
        let d = norm(sub(p, want));
        worst = worst.max(d);
        let inside = uv_area(m, f) * ch.orient[ch.of[f] as usize] > 0.0
            && t.iter().all(|&v| vis[v as usize]);
        if d > 2e-3 || !inside {
            bad += 1;
            println!("(f) neutral landmark {name}: face {f} gives a point {d:.4} mm from its truth, in the charts and visible: {inside}: FAIL");
        }
    }
    println!(
        "(f) neutral: {} landmarks (face + bary), worst distance to the generator's point {worst:.1e} mm, all inside the UV charts and visible: {}",
        lms.len(),
        if bad == 0 { "ok" } else { "FAIL" }
    );
    Ok(bad == 0 && !lms.is_empty())
}

/// (g) A scan's landmarks: each position snapped onto the scan's surface (as uvtrack does)
/// lies within the noise of the true position: at most 5 σ (+ the chordal tolerance) away.
fn landmarks_scan(
    dir: &Path,
    name: &str,
    m: &Mesh,
    g3: &Grid3,
    lt: &serde_json::Value,
) -> Result<bool> {
    let path = dir.join(format!("{name}.landmarks.json"));
    let lms = read_landmarks(&path)?;
    let sigma = lt["noise_sigma_mm"]
        .as_f64()
        .context("landmarks_truth.json: no noise_sigma_mm")?;
    let (mut sum, mut max, mut snap_max) = (0.0, 0.0f64, 0.0f64);
    let tol = 5.0 * sigma + 0.02;
    let mut bad = 0;
    for (lname, l) in &lms {
        let p = v3(&l["position"])
            .with_context(|| format!("{}: {lname}: no 3-D position", path.display()))?;
        let want = v3(&lt["scans"][name][lname.as_str()])
            .with_context(|| format!("landmarks_truth.json: no {name} position for {lname}"))?;
        let (snap_d, _, q) = g3.nearest(&m.pos, &m.tris, p);
        let e = norm(sub(q, want));
        sum += e;
        max = max.max(e);
        snap_max = snap_max.max(snap_d);
        if e > tol || snap_d > 5.0 {
            bad += 1;
            println!("(g) {name} landmark {lname}: snapped {snap_d:.3} mm, {e:.3} mm from the truth: FAIL");
        }
    }
    let k = lms.len().max(1) as f64;
    println!(
        "(g) {name}: {} landmarks, snapped at most {snap_max:.3} mm; after snapping mean {:.3} mm (expected ≈ {:.3} = 1.25 σ), max {max:.3} mm from the truth (limit {tol:.3}): {}",
        lms.len(),
        sum / k,
        1.2533 * sigma,
        if bad == 0 { "ok" } else { "FAIL" }
    );
    Ok(bad == 0)
}

/// truth.json's `visible_reference`: per reference vertex, whether it is on both surfaces.
fn visible_reference(truth: &serde_json::Value) -> Result<Vec<bool>> {
    Ok(truth["visible_reference"]
        .as_array()
        .context("truth: no visible_reference")?
        .iter()
        .map(|v| v.as_u64() == Some(1))
        .collect())
}
