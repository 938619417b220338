//! Synthetic facial-capture sequence with exact ground-truth correspondence, made from the
//! Lee Perry-Smith head scan (CC BY 3.0).
//!
//! `cargo run --release --example make_sample -- --head H --texture T --out meshes/sample`
//! writes the reference `neutral.obj`, five expression scans (own triangulation, own
//! vertex order, own cylindrical UV layout, own baked texture), `truth.json` and a README.
//! `--verify` checks an existing output folder (see `verify.rs`).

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
struct Args {
    /// Source head mesh (OBJ with the artist's UV atlas).
    #[arg(long, default_value = "meshes/lee_perry_smith/head.obj")]
    head: PathBuf,
    /// Source colour map in the head's UV atlas.
    #[arg(long, default_value = "meshes/lee_perry_smith/Map-COL.jpg")]
    texture: PathBuf,
    /// Output folder.
    #[arg(long, default_value = "meshes/sample")]
    out: PathBuf,
    /// Base seed for triangulations, vertex orders, head motions and lighting.
    #[arg(long, default_value_t = 4)]
    seed: u64,
    /// Texture size (square).
    #[arg(long, default_value_t = 1024)]
    size: usize,
    /// Only check an existing output folder.
    #[arg(long)]
    verify: bool,
    /// Where `--verify` writes the side-by-side texture preview.
    #[arg(long, default_value = "docs/sample_textures.png")]
    preview: PathBuf,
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

/// One output mesh: positions (mm), triangles, and per scan vertex its parent description
/// (original triangle and barycentric coordinates there) for baking.
struct Scan {
    name: String,
    pos: Vec<V3>,
    tris: Vec<[u32; 3]>,
    /// Per triangle: the original triangle it lies in and its corners' barycentric
    /// coordinates in that triangle.
    parent: Vec<(u32, [[f64; 3]; 3])>,
    /// Per reference vertex i: the index of the same surface point in this mesh.
    of_ref: Vec<u32>,
}

struct ScanSpec {
    name: &'static str,
    what: &'static str,
    expr: Expr,
}

const SPECS: [ScanSpec; 5] = [
    ScanSpec {
        name: "scan_01",
        what: "jaw open",
        expr: Expr {
            jaw: 1.0,
            smile: 0.0,
            brow: 0.0,
            pucker: 0.0,
        },
    },
    ScanSpec {
        name: "scan_02",
        what: "smile",
        expr: Expr {
            jaw: 0.0,
            smile: 1.0,
            brow: 0.0,
            pucker: 0.0,
        },
    },
    ScanSpec {
        name: "scan_03",
        what: "brow raise",
        expr: Expr {
            jaw: 0.0,
            smile: 0.0,
            brow: 1.0,
            pucker: 0.0,
        },
    },
    ScanSpec {
        name: "scan_04",
        what: "pucker",
        expr: Expr {
            jaw: 0.0,
            smile: 0.0,
            brow: 0.0,
            pucker: 1.0,
        },
    },
    ScanSpec {
        name: "scan_05",
        what: "combination: jaw open 0.7 + smile 0.8 + brow raise 0.8",
        expr: Expr {
            jaw: 0.7,
            smile: 0.8,
            brow: 0.8,
            pucker: 0.0,
        },
    },
];

/// Per-scan facts for the README and truth.json.
pub struct ScanInfo {
    pub name: String,
    pub what: String,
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
    pub folded: usize,
    pub visible: usize,
}

fn main() -> Result<()> {
    let args = Args::parse();
    if args.verify {
        return verify::run(&args.out, &args.preview);
    }
    let t0 = std::time::Instant::now();
    let src = load_source(&args.head)?;
    let tex = uvtrack::image::load(&args.texture)?;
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

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let n = p0.len();
    let neutral = Scan {
        name: "neutral".into(),
        pos: p0.clone(),
        tris: src.tris.clone(),
        parent: (0..src.tris.len() as u32)
            .map(|t| (t, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))
            .collect(),
        of_ref: (0..n as u32).collect(),
    };
    let nf = emit(&args, &src, &tex, &neutral, None)?;
    let vis0 = nf.1.clone();
    println!(
        "neutral: {} vertices, {} triangles, {} folded UV triangles, {} vertices visible from the axis",
        n,
        neutral.tris.len(),
        nf.0,
        vis0.iter().filter(|&&v| v).count()
    );

    let head_centre = {
        let c = Cylinder::fit(&p0);
        [c.cx, lm.nose_tip[1], c.cz]
    };
    let mut infos = Vec::new();
    let mut truth = Vec::new();
    let mut masks = Vec::new();
    for (k, spec) in SPECS.iter().enumerate() {
        let mut rng = Rng::new(args.seed.wrapping_mul(1_000_003).wrapping_add(k as u64 + 1));
        let split_frac = rng.range(0.2, 0.4);
        let sign = |r: &mut Rng| if r.f64() < 0.5 { -1.0 } else { 1.0 };
        let rot_deg = [
            sign(&mut rng) * rng.range(1.5, 4.0),
            sign(&mut rng) * rng.range(1.5, 4.0),
            sign(&mut rng) * rng.range(1.0, 3.0),
        ];
        let trans_mm = [
            sign(&mut rng) * rng.range(1.0, 4.0),
            sign(&mut rng) * rng.range(1.0, 4.0),
            sign(&mut rng) * rng.range(1.0, 4.0),
        ];
        let rot = rot_xyz(rot_deg[0], rot_deg[1], rot_deg[2]);
        let moved =
            |p: V3| -> V3 { add(add(matvec(rot, sub(p, head_centre)), head_centre), trans_mm) };

        // Own triangulation: centroid inserted into a random share of triangles.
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
        // Deform on the neutral surface, then move rigidly.
        let skin: Vec<V3> = npos
            .iter()
            .map(|&p| face::displacement(&lm, spec.expr, p))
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
            .map(|t: &[u32; 3]| {
                [
                    new_of_old[t[0] as usize],
                    new_of_old[t[1] as usize],
                    new_of_old[t[2] as usize],
                ]
            })
            .collect();
        let scan = Scan {
            name: spec.name.into(),
            pos,
            tris,
            parent,
            of_ref: new_of_old[..n].to_vec(),
        };
        // Lighting: global gain and a smooth ±5 % gain over the (moved) surface.
        let gain = rng.range(-0.04, 0.04);
        let tint = [
            rng.range(-0.01, 0.01),
            rng.range(-0.01, 0.01),
            rng.range(-0.01, 0.01),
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
        let (ph1, ph2) = (
            rng.range(0.0, std::f64::consts::TAU),
            rng.range(0.0, std::f64::consts::TAU),
        );
        let (l1, l2) = (rng.range(60.0, 110.0), rng.range(60.0, 110.0));
        let light = Light {
            gain,
            tint,
            f: Box::new(move |q: V3| {
                0.05 * (dot(dir1, q) / l1 + ph1).sin() * (dot(dir2, q) / l2 + ph2).cos()
            }),
        };
        let fl = emit(&args, &src, &tex, &scan, Some(&light))?;

        let mut st = [0.0f64; 4];
        let mut t = Vec::with_capacity(n);
        for i in 0..n {
            let ds = norm(skin[i]);
            let q = scan.pos[scan.of_ref[i] as usize];
            let dt = norm(sub(q, p0[i]));
            st[0] = st[0].max(ds);
            st[1] += ds / n as f64;
            st[2] = st[2].max(dt);
            st[3] += dt / n as f64;
            t.push(q);
        }
        truth.push(t);
        let mask: Vec<bool> = (0..n)
            .map(|i| vis0[i] && fl.1[scan.of_ref[i] as usize])
            .collect();
        let visible = mask.iter().filter(|&&v| v).count();
        masks.push(mask);
        let info = ScanInfo {
            name: spec.name.into(),
            what: spec.what.into(),
            verts: fl.2 .0,
            tris: fl.2 .1,
            split_frac,
            rot_deg,
            trans_mm,
            skin_max: st[0],
            skin_mean: st[1],
            total_max: st[2],
            total_mean: st[3],
            gain,
            folded: fl.0,
            visible,
        };
        println!(
            "{} ({}): {} vertices, {} triangles (split {:.0} %), rot ({:.2}, {:.2}, {:.2}) deg, trans ({:.2}, {:.2}, {:.2}) mm, skin max {:.2} mean {:.2} mm, with head motion max {:.2} mean {:.2} mm, {} folded UV triangles, {} reference vertices visible in both",
            info.name, info.what, info.verts, info.tris, 100.0 * split_frac,
            rot_deg[0], rot_deg[1], rot_deg[2], trans_mm[0], trans_mm[1], trans_mm[2],
            info.skin_max, info.skin_mean, info.total_max, info.total_mean, info.folded, info.visible
        );
        infos.push(info);
    }
    write::truth(&args.out.join("truth.json"), &infos, &truth, &vis0, &masks)?;
    // Some scans ship as binary glTF (texture embedded), written by uvtrack's own GLB writer
    // from the OBJ just made, so that registration is exercised on both formats.
    for name in GLB_SCANS {
        let obj = args.out.join(format!("{name}.obj"));
        let scan = uvtrack::mesh::load_scan(&obj, &uvtrack::mesh::LoadOptions::default())?;
        uvtrack::mesh::write_glb(&scan, &args.out.join(format!("{name}.glb")))?;
        for ext in ["obj", "mtl", "jpg"] {
            std::fs::remove_file(args.out.join(format!("{name}.{ext}")))?;
        }
    }
    let lic = args.head.with_file_name("Infinite-Scan_License.txt");
    let bytes = std::fs::read(&lic).with_context(|| format!("reading {}", lic.display()))?;
    uvtrack::fsutil::write_bytes_atomic(&args.out.join("Infinite-Scan_License.txt"), &bytes)?;
    let nvis = vis0.iter().filter(|&&v| v).count();
    write::readme(
        &args.out.join("README.md"),
        &args,
        s,
        head_width,
        &lm,
        n,
        neutral.tris.len(),
        (nf.0, nvis),
        &infos,
    )?;
    println!("done in {:.1} s", t0.elapsed().as_secs_f64());
    Ok(())
}

/// Scans written as .glb instead of .obj + .mtl + .jpg.
pub const GLB_SCANS: [&str; 2] = ["scan_04", "scan_05"];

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
fn emit(
    args: &Args,
    src: &Source,
    tex: &uvtrack::image::Image,
    m: &Scan,
    light: Option<&Light>,
) -> Result<(usize, Vec<bool>, (usize, usize))> {
    let lay = layout::cylindrical(&m.pos, &m.tris);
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
    let prio = |ti: usize, b: [f64; 3]| lay.cyl.radius(at(ti, b));
    eprintln!("  axis at x {:.2}, z {:.2} mm", lay.cyl.cx, lay.cyl.cz);
    let (img, best) = bake::bake(&lay.vt, &lay.tri_vt, args.size, prio, |ti, b| {
        let (ot, cb) = m.parent[ti];
        // Barycentric coordinates in the original triangle.
        let mut ob = [0.0; 3];
        for (k, w) in b.iter().enumerate() {
            for j in 0..3 {
                ob[j] += w * cb[k][j];
            }
        }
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
    });
    write::jpeg(&args.out.join(format!("{}.jpg", m.name)), &img)?;
    let sz = args.size;
    let mut vis: Vec<bool> = (0..m.pos.len())
        .map(|j| {
            let p = lay.vt[j];
            let x = ((p[0] * sz as f64 - 0.5).round().max(0.0) as usize).min(sz - 1);
            let y = (((1.0 - p[1]) * sz as f64 - 0.5).round().max(0.0) as usize).min(sz - 1);
            lay.cyl.radius(m.pos[j]) >= best[y * sz + x] - 1.0
        })
        .collect();
    if light.is_some() {
        // A scan holds what a cylindrical scanner sees: only triangles on the outermost
        // surface (all corners visible from the axis, not folded in UV). The reference keeps
        // its whole topology, pockets included.
        let keep: Vec<usize> = (0..m.tris.len())
            .filter(|&f| {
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
        let tris: Vec<[u32; 3]> = keep.iter().map(|&f| m.tris[f]).collect();
        let tri_vt: Vec<[u32; 3]> = keep.iter().map(|&f| lay.tri_vt[f]).collect();
        written = write::obj(&args.out, &m.name, &m.pos, &tris, &lay.vt, &tri_vt)?;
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
    } else {
        written = write::obj(&args.out, &m.name, &m.pos, &m.tris, &lay.vt, &lay.tri_vt)?;
    }
    Ok((lay.folded, vis, written))
}
