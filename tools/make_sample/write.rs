//! Output writers: OBJ + MTL, JPEG, truth.json, README.md. All through atomic writes.

use super::face::{Landmarks, Named};
use super::geo::V3;
use super::{Args, ScanInfo};
use anyhow::Result;
use std::fmt::Write as _;
use std::io::Write;
use std::path::Path;
use uvtrack::fsutil::{write_atomic, write_bytes_atomic};
use uvtrack::Error;

/// Writes `name`.obj and .mtl with the vertices and texture coordinates that the faces use
/// (in their order; unused ones are left out, as a scanner writes no loose points), the
/// texture coordinates with `decimals` decimals and `map` as the MTL's `map_Kd`. Returns
/// the numbers of vertices and triangles written.
#[allow(clippy::too_many_arguments)]
pub fn obj(
    dir: &Path,
    name: &str,
    pos: &[V3],
    tris: &[[u32; 3]],
    vt: &[[f64; 2]],
    tri_vt: &[[u32; 3]],
    map: &str,
    decimals: usize,
) -> Result<(usize, usize)> {
    let compact = |n: usize, idx: &[[u32; 3]]| {
        let mut new = vec![u32::MAX; n];
        let mut count = 0u32;
        for t in idx {
            for &k in t {
                new[k as usize] = 0;
            }
        }
        for x in new.iter_mut() {
            if *x == 0 {
                *x = count;
                count += 1;
            }
        }
        new
    };
    let vnew = compact(pos.len(), tris);
    let tnew = compact(vt.len(), tri_vt);
    let pos: Vec<V3> = (0..pos.len())
        .filter(|&i| vnew[i] != u32::MAX)
        .map(|i| pos[i])
        .collect();
    let vt: Vec<[f64; 2]> = (0..vt.len())
        .filter(|&i| tnew[i] != u32::MAX)
        .map(|i| vt[i])
        .collect();
    let tris: Vec<[u32; 3]> = tris.iter().map(|t| t.map(|k| vnew[k as usize])).collect();
    let tri_vt: Vec<[u32; 3]> = tri_vt.iter().map(|t| t.map(|k| tnew[k as usize])).collect();
    let (pos, vt, tris, tri_vt) = (&pos[..], &vt[..], &tris[..], &tri_vt[..]);
    let mut s = String::with_capacity(pos.len() * 64 + tris.len() * 40);
    let _ = writeln!(
        s,
        "# uvtrack synthetic sample: {name} (units: mm, y up, face towards +z)"
    );
    let _ = writeln!(
        s,
        "# derived from \"Infinite, 3D Head Scan\" by Lee Perry-Smith, CC BY 3.0"
    );
    let _ = writeln!(s, "mtllib {name}.mtl");
    let _ = writeln!(s, "o {name}");
    for p in pos {
        let _ = writeln!(s, "v {:.3} {:.3} {:.3}", p[0], p[1], p[2]);
    }
    for t in vt {
        let _ = writeln!(s, "vt {:.d$} {:.d$}", t[0], t[1], d = decimals);
    }
    let _ = writeln!(s, "usemtl skin");
    for (t, tv) in tris.iter().zip(tri_vt) {
        let _ = writeln!(
            s,
            "f {}/{} {}/{} {}/{}",
            t[0] + 1,
            tv[0] + 1,
            t[1] + 1,
            tv[1] + 1,
            t[2] + 1,
            tv[2] + 1
        );
    }
    write_bytes_atomic(&dir.join(format!("{name}.obj")), s.as_bytes())?;
    let mtl = format!("newmtl skin\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\nmap_Kd {map}\n");
    write_bytes_atomic(&dir.join(format!("{name}.mtl")), mtl.as_bytes())?;
    Ok((pos.len(), tris.len()))
}

pub fn jpeg(path: &Path, img: &uvtrack::image::Image) -> Result<()> {
    let raw = super::bake::to_rgb8(img);
    write_atomic(path, |w| {
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut *w, 90)
            .encode(
                &raw,
                img.width as u32,
                img.height as u32,
                image::ExtendedColorType::Rgb8,
            )
            .map_err(|e| Error::format(path, e.to_string()))?;
        w.flush().map_err(|e| Error::io(path, e))
    })?;
    Ok(())
}

pub fn truth(
    path: &Path,
    layout: super::Layout,
    infos: &[ScanInfo],
    pts: &[Vec<V3>],
    vis0: &[bool],
    masks: &[Vec<bool>],
) -> Result<()> {
    let mut s = String::new();
    s.push_str("{\n  \"units\": \"mm\",\n  \"reference\": \"neutral.obj\",\n");
    if layout != super::Layout::Cylindrical {
        // The cylindrical sample's file predates the field; it is the default.
        let _ = writeln!(s, "  \"layout\": \"{}\",", layout.name());
    }
    s.push_str("  \"scans\": {\n");
    for (k, (info, p)) in infos.iter().zip(pts).enumerate() {
        let _ = write!(s, "    \"{}\": [", info.name);
        for (i, q) in p.iter().enumerate() {
            let sep = if i == 0 { "" } else { "," };
            let _ = write!(s, "{sep}[{:.3},{:.3},{:.3}]", q[0], q[1], q[2]);
        }
        s.push_str(if k + 1 < infos.len() { "],\n" } else { "]\n" });
    }
    let bits = |v: &[bool]| {
        v.iter()
            .map(|&b| if b { "1" } else { "0" })
            .collect::<Vec<_>>()
            .join(",")
    };
    s.push_str("  },\n");
    let _ = writeln!(s, "  \"visible_reference\": [{}],", bits(vis0));
    s.push_str("  \"visible\": {\n");
    for (k, (info, m)) in infos.iter().zip(masks).enumerate() {
        let _ = write!(s, "    \"{}\": [{}]", info.name, bits(m));
        s.push_str(if k + 1 < infos.len() { ",\n" } else { "\n" });
    }
    s.push_str("  },\n  \"stats\": {\n");
    for (k, info) in infos.iter().enumerate() {
        let _ = write!(
            s,
            "    \"{}\": {{\"expression\": \"{}\", \"vertices\": {}, \"visible_reference_vertices\": {}, \"skin_max_mm\": {:.4}, \"skin_mean_mm\": {:.4}, \"total_max_mm\": {:.4}, \"total_mean_mm\": {:.4}, \"head_rotation_deg\": [{:.4},{:.4},{:.4}], \"head_translation_mm\": [{:.4},{:.4},{:.4}]}}",
            info.name, info.what, info.verts, info.visible, info.skin_max, info.skin_mean, info.total_max, info.total_mean,
            info.rot_deg[0], info.rot_deg[1], info.rot_deg[2], info.trans_mm[0], info.trans_mm[1], info.trans_mm[2]
        );
        if info.remesh {
            // Remeshed scans: the truth lies off the scan's triangles by the chordal error.
            s.pop();
            let _ = write!(
                s,
                ", \"chordal_max_mm\": {:.5}, \"chordal_mean_mm\": {:.5}, \"lighting_gain\": {:.4}}}",
                info.chordal_max, info.chordal_mean, info.gain
            );
        }
        s.push_str(if k + 1 < infos.len() { ",\n" } else { "\n" });
    }
    s.push_str("  }\n}\n");
    write_bytes_atomic(path, s.as_bytes())?;
    Ok(())
}

/// `neutral.landmarks.json`: every landmark as `face` + `bary` (exact), in the format of
/// docs/landmarks.md.
pub fn landmarks_neutral(path: &Path, named: &[Named]) -> Result<()> {
    let mut s = String::from(
        "{\n  \"format\": \"uvtrack-landmarks\",\n  \"version\": 1,\n  \"units\": \"mm\",\n  \"landmarks\": [\n",
    );
    for (k, l) in named.iter().enumerate() {
        let _ = write!(
            s,
            "    {{ \"name\": \"{}\", \"face\": {}, \"bary\": [{:.8}, {:.8}, {:.8}] }}",
            l.name, l.face, l.bary[0], l.bary[1], l.bary[2]
        );
        s.push_str(if k + 1 < named.len() { ",\n" } else { "\n" });
    }
    s.push_str("  ]\n}\n");
    write_bytes_atomic(path, s.as_bytes())?;
    Ok(())
}

/// `<scan>.landmarks.json`: noisy 3-D positions (as a landmark detector gives).
pub fn landmarks_scan(path: &Path, pts: &[(&str, V3)]) -> Result<()> {
    let mut s = String::from(
        "{\n  \"format\": \"uvtrack-landmarks\",\n  \"version\": 1,\n  \"units\": \"mm\",\n  \"landmarks\": [\n",
    );
    for (k, (name, p)) in pts.iter().enumerate() {
        let _ = write!(
            s,
            "    {{ \"name\": \"{name}\", \"position\": [{:.4}, {:.4}, {:.4}] }}",
            p[0], p[1], p[2]
        );
        s.push_str(if k + 1 < pts.len() { ",\n" } else { "\n" });
    }
    s.push_str("  ]\n}\n");
    write_bytes_atomic(path, s.as_bytes())?;
    Ok(())
}

/// `landmarks_truth.json`: the landmarks' exact positions on the neutral mesh and, per scan,
/// the true (noise-free) position of each landmark's material point.
pub fn landmark_truth(
    path: &Path,
    sigma: f64,
    named: &[Named],
    infos: &[ScanInfo],
    pts: &[Vec<V3>],
) -> Result<()> {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{{\n  \"units\": \"mm\",\n  \"noise_sigma_mm\": {sigma},\n  \"noise\": \"scan landmark files: true position + Gaussian noise in the tangent plane, sigma per axis\","
    );
    s.push_str("  \"landmarks\": [\n");
    for (k, l) in named.iter().enumerate() {
        let _ = write!(
            s,
            "    {{\"name\": \"{}\", \"face\": {}, \"bary\": [{:.8},{:.8},{:.8}], \"neutral\": [{:.4},{:.4},{:.4}], \"how\": \"{}\"}}",
            l.name, l.face, l.bary[0], l.bary[1], l.bary[2], l.p[0], l.p[1], l.p[2], l.how
        );
        s.push_str(if k + 1 < named.len() { ",\n" } else { "\n" });
    }
    s.push_str("  ],\n  \"scans\": {\n");
    for (k, (info, p)) in infos.iter().zip(pts).enumerate() {
        let _ = write!(s, "    \"{}\": {{", info.name);
        for (j, (l, q)) in named.iter().zip(p).enumerate() {
            let sep = if j == 0 { "" } else { ", " };
            let _ = write!(
                s,
                "{sep}\"{}\": [{:.4},{:.4},{:.4}]",
                l.name, q[0], q[1], q[2]
            );
        }
        s.push_str(if k + 1 < infos.len() { "},\n" } else { "}\n" });
    }
    s.push_str("  }\n}\n");
    write_bytes_atomic(path, s.as_bytes())?;
    Ok(())
}

#[allow(clippy::too_many_arguments)]
pub fn readme(
    path: &Path,
    args: &Args,
    s: f64,
    width: f64,
    lm: &Landmarks,
    named: &[Named],
    n: usize,
    ntris: usize,
    nf: (usize, usize),
    neutral_charts: Option<super::ChartStats>,
    infos: &[ScanInfo],
) -> Result<()> {
    let mut r = String::new();
    let layout = args.layout;
    let cyl = layout == super::Layout::Cylindrical;
    let layout_what = match layout {
        super::Layout::Cylindrical => "cylindrical UV layout",
        super::Layout::Spherical => "spherical UV layout",
        super::Layout::Atlas => "packed chart atlas (UV layout)",
        super::Layout::Udim => "packed chart atlas over UDIM tiles",
    };
    let _ = writeln!(r, "# Synthetic capture sequence with exact ground truth\n");
    let preset = args.preset;
    let remesh = infos.iter().any(|i| i.remesh);
    let what = match preset {
        super::Preset::Standard => format!("{} expression scans", infos.len()),
        super::Preset::Hard => format!("{} hard expression scans (extreme expressions, strong head motion, 10 % lighting change)", infos.len()),
        super::Preset::Sequence => format!("a 4-D sequence of {} frames (expressions rising and falling, head-motion and lighting drift)", infos.len()),
    };
    let _ = writeln!(
        r,
        "Preset **{}**: a reference scan and {what} of one real head, each with its own triangulation,\nvertex order, {layout_what} and baked colour texture, plus the true position of every\nreference vertex on every scan and facial landmark files. Made for testing registration (UV\noptical flow + resampling).\n",
        preset.name()
    );
    if !cyl {
        let _ = writeln!(r, "{}\n", layout_intro(layout));
    }
    let out = args.dir.display();
    let extra = match preset {
        super::Preset::Standard => String::new(),
        super::Preset::Sequence => format!(" --preset sequence --frames {}", infos.len()),
        p => format!(" --preset {}", p.name()),
    };
    let noise = if args.landmark_noise == 0.5 {
        String::new()
    } else {
        format!(" --landmark-noise {}", args.landmark_noise)
    };
    let size = if args.size == 1024 {
        String::new()
    } else {
        format!(" --size {}", args.size)
    };
    let size = if cyl {
        size
    } else {
        format!(" --layout {}{size}", layout.name())
    };
    let _ = writeln!(r, "## Regenerate\n\n```\ncargo run --release --example make_sample -- --head {} --texture {} --out {out} --seed {}{extra}{size}{noise}\n```\n", args.head.display(), args.texture.display(), args.seed);
    let committed = if cyl {
        "Only `meshes/sample` is committed"
    } else {
        "Only `meshes/sample` and `meshes/atlas` are committed"
    };
    let _ = writeln!(r, "With the source scan in `meshes/lee_perry_smith/`, the presets are:\n\n- `cargo run --release --example make_sample` (`standard`, the shipped `meshes/sample`)\n- `cargo run --release --example make_sample -- --preset hard --out target/samples/hard`\n- `cargo run --release --example make_sample -- --preset sequence --out target/samples/sequence` (`--frames N`, default 30)\n\nCheck a folder with `cargo run --release --example make_sample -- --verify --out {out}`.\n{committed}; the other folders are made on demand (made in {:.0} s\nof wall-clock, all scans together).\n", infos.iter().map(|i| i.secs).sum::<f64>());
    if !cyl {
        let _ = writeln!(r, "Every preset takes `--layout cylindrical|spherical|atlas|udim` (default cylindrical). The\nshipped atlas sample `meshes/atlas` is `--preset standard --layout atlas --out meshes/atlas`;\nthe others are made on demand, e.g. `--preset hard --layout atlas --out\ntarget/samples/hard_atlas`. `--verify` also checks the charts of packed layouts: UV charts\n30–400, no UV triangle pair overlapping by more than 0.01 texel (separating-axis test, between\nor within charts), none flipped against its chart, none degenerate, at least 2 texels between\ncharts, UDIM tiles 1001… in a row (2–4, no triangle across a tile edge); it writes the layouts picture\n(`docs/atlas_layouts.png` for `meshes/atlas`).\n");
    }
    let _ = writeln!(r, "Deterministic: the same command gives the same bytes. `--verify` checks an existing folder\n(vertex counts, truth on the scan surfaces, UV orientation and range, no-flow baseline: each\nreference vertex's neutral UV looked up in the scan's UV layout and compared with the truth)\nlandmarks: the reference's faces and barycentric coordinates, the scans' landmarks snapped onto\ntheir surfaces within the noise of the truth; the chordal error) and writes\n`docs/sample_textures.png` (`--preview` elsewhere).\n");
    let _ = writeln!(r, "## Files\n");
    let _ = writeln!(r, "| file | what |\n| --- | --- |");
    let jpg = if layout == super::Layout::Udim {
        "`.<UDIM>.jpg` (tiles `.1001.jpg`, `.1002.jpg`, …)"
    } else {
        "`.jpg`"
    };
    let _ = writeln!(r, "| `neutral.obj` `.mtl` {jpg} | the reference: the source head's own {n} vertices (same order) and {ntris} triangles, in mm; its own {layout_what}; {sz}² texture{} baked from `Map-COL.jpg` |", if layout == super::Layout::Udim { " per tile" } else { "" }, sz = args.size);
    for i in infos {
        let files = if i.glb {
            format!("`{}.glb` (binary glTF, texture embedded; written from the OBJ by uvtrack's GLB writer)", i.name)
        } else {
            format!("`{}.obj` `.mtl` {jpg}", i.name)
        };
        let _ = writeln!(
            r,
            "| {0} | {1}: {2} vertices, {3} triangles; landmarks in `{4}.landmarks.json` ({5} of {6}) |",
            files, i.what, i.verts, i.tris, i.name, i.landmarks.0, i.landmarks.1
        );
    }
    let _ = writeln!(r, "| `truth.json` | per scan, for every reference vertex i (neutral.obj order) its true position on the scan, mm, 3 decimals (as the scans' vertices); `stats` per scan |");
    let _ = writeln!(r, "| `neutral.landmarks.json` | {} named landmarks on the reference as `face` + `bary` (exact; format: docs/landmarks.md) |", named.len());
    let _ = writeln!(r, "| `landmarks_truth.json` | per landmark its face, barycentric coordinates, neutral position and how it was found; per scan the true (noise-free) position of each landmark's material point |");
    let _ = writeln!(
        r,
        "| `Infinite-Scan_License.txt` | licence notice of the source scan (verbatim) |\n"
    );
    let _ = writeln!(r, "## Scale and axes\n");
    let _ = writeln!(r, "In the source `head.obj`, **y is up** (the top of the skull is the highest point) and the face\nlooks towards **+z** (the nose tip is the front-most point); +x is the subject's left. The\nsource bounding box (about 9.1 × 8.4 × 5.5 units) includes the shoulders, so its 9.1-unit width\nis not the head's: the head width is measured on the cranium (vertices in the top 40 % of the\nheight, above the ears): {width:.4} units, scaled to 150 mm, i.e. **{s:.4} mm per unit** (no\ntranslation, no rotation). All files are in millimetres.\n");
    let _ = writeln!(r, "Landmarks located on the neutral mesh (mm):\n");
    let _ = writeln!(
        r,
        "| landmark | x | y | z | how |\n| --- | --- | --- | --- | --- |"
    );
    for (name, p, how) in [
        ("nose tip", lm.nose_tip, "front-most vertex (max z)"),
        (
            "nasion",
            lm.nasion,
            "deepest point of the mid-line profile 15–50 mm above the nose tip",
        ),
        (
            "mouth centre",
            lm.mouth,
            "deepest point of the mid-line profile 12–35 mm below the nose tip",
        ),
        (
            "mouth corner −x",
            lm.mouth_l,
            "lateral end of the lip crease (surface turning inward) at mouth height",
        ),
        ("mouth corner +x", lm.mouth_r, "as above, other side"),
        (
            "chin",
            lm.chin,
            "front-most point of the mid-line profile 45–80 mm below the nose tip",
        ),
        (
            "brow −x",
            lm.brow_l,
            "front surface 30 mm lateral and 10 mm above the nasion",
        ),
        ("brow +x", lm.brow_r, "as above, other side"),
    ] {
        let _ = writeln!(
            r,
            "| {name} | {:.2} | {:.2} | {:.2} | {how} |",
            p[0], p[1], p[2]
        );
    }
    let _ = writeln!(r, "\n## Landmark files\n");
    let _ = writeln!(r, "In the format of `docs/landmarks.md` (`uvtrack-landmarks` version 1), paired by name. Names\nfollow the subject: `left` is the subject's left (+x). The reference's file gives each\nlandmark as `face` + `bary`: the triangle index counts triangles as uvtrack loads\n`neutral.obj` (its `f` lines in order, all triangles) — checked by reading the file back.\nEach scan's file gives 3-D `position`s in the scan's coordinates: the true position of the\nlandmark's material point (deformed and moved like the skin) plus Gaussian noise in the\ntangent plane of the deformed surface, σ = {} mm per axis (`--landmark-noise MM`, seeded\nby `--seed`), as a landmark detector gives. A landmark whose neutral triangle is not\nvisible in a scan is left out of that scan's file. The true positions are in\n`landmarks_truth.json`.\n", args.landmark_noise);
    let _ = writeln!(
        r,
        "| landmark | face | x | y | z | how |\n| --- | --- | --- | --- | --- | --- |"
    );
    for l in named {
        let _ = writeln!(
            r,
            "| {} | {} | {:.2} | {:.2} | {:.2} | {} |",
            l.name, l.face, l.p[0], l.p[1], l.p[2], l.how
        );
    }
    let _ = writeln!(r, "\n## How it was made\n");
    if cyl {
        let _ = writeln!(r, "- **UV layouts** (every mesh its own, computed from its own shape, as a scanner's cylindrical\n  unwrap): u = angle around a vertical axis (u = 0.5 at the face front, growing towards +x,\n  seam at the back of the head), v = height normalised to the mesh's own vertical range; both\n  mapped into [0.02, 0.98] × [0.01, 0.99]. The axis passes through the x-centre of the\n  cranium's bounding box (top 40 % of the height) and, in depth, halfway between the cranium's\n  centre and the neck's (slab at 25–30 % of the height): an axis through the cranium alone runs\n  about a centimetre from the front of the neck, which sits well behind the head. Triangles\n  across the seam get their own texture coordinates (duplicated `vt`, u shifted by one\n  period); the few triangles around the two poles (where the axis pierces the top of the skull\n  and the bottom cap) are clamped into [0, 1].\n- **Folds and visibility**: the source mesh is closed and has inward pockets (mouth, eye\n  sockets, nostrils, backs of the ears, the bottom cap under the shoulders). Their triangles\n  face the axis and fold over in the cylindrical projection ({} of {ntris} neutral triangles are\n  clockwise in UV) — surfaces a cylindrical scanner would not see. Where UV triangles overlap,\n  the baker keeps the outermost surface (largest distance from the axis). `truth.json` has\n  `visible_reference` (1 = reference vertex on the outermost surface of neutral.obj: {} of {n})\n  and, per scan, `visible` (1 = visible in neutral and in that scan). Registration can only\n  be expected to recover visible vertices; evaluate on those.\n- **What a scan holds**: like a cylindrical scanner, each scan keeps only the triangles of the\n  outermost surface (all corners visible from its axis, not folded in UV); the pockets are\n  dropped from the scans (faces, and the vertices only they used). The\n  reference keeps its whole topology, so registered outputs have every reference vertex.", nf.0, nf.1);
    } else {
        let _ = writeln!(r, "{}", layout_how(layout, nf, ntris, n));
    }
    let light = match args.preset {
        super::Preset::Standard => "a global gain of up to ±4 %, a ±1 % colour tint and a smooth multiplicative gain of up to ±5 % over the\n  (moved) surface",
        super::Preset::Hard => "a global gain of 7–10 % (either sign), a ±3 % colour tint and a smooth multiplicative\n  shading of up to ±10 % over the (moved) surface",
        super::Preset::Sequence => "a slowly drifting global gain (±4 %), colour tint (±2 %) and a smooth multiplicative\n  shading of up to ±4 % whose pattern drifts across the (moved) surface over the sequence",
    };
    let motion = match args.preset {
        super::Preset::Standard => "a small rigid head motion\n  (rotation 1.5–4° about x and y, 1–3° about z, about the head centre, then 1–4 mm translation per axis), different per scan",
        super::Preset::Hard => "a strong rigid head motion\n  (rotation 8–15° about the vertical axis y, 3–6° about x, 2–5° about z, about the head centre,\n  then a 5–10 mm translation in a random direction), different per scan. Extreme weights (jaw\n  2.2: chin ~25 mm; pucker 1.8) go well beyond the standard sample's (1.0)",
        super::Preset::Sequence => "a smooth rigid head-motion\n  drift (sines: up to 2.5°/4°/1.5° about x/y/z and 3/2/3 mm). Over t ∈ [0, 1] the weights are\n  raised-cosine bumps: jaw open 1.2 at t = 0.28 (±0.22) and 0.6 at 0.85 (±0.12), smile 1.0 at\n  0.52 (±0.22), brow raise 0.9 at 0.42 (±0.28), pucker 1.0 at 0.74 (±0.16), overlapping",
    };
    let _ = writeln!(r, "- **Textures**: {}², baked per texel: the texel centre's barycentric coordinates in its UV\n  triangle give the point on the source surface (every output triangle lies inside one source\n  triangle), whose atlas UV samples `Map-COL.jpg` bilinearly. Uncovered texels: colours\n  dilated 4 texels outward, the rest grey. JPEG quality 90. Scans also get a lighting change:\n  {light}.", args.size);
    let _ = writeln!(r, "- **Expressions**: smooth procedural displacement fields on the neutral surface placed by the\n  landmarks above: jaw open (rotation of the lower face about a left-right hinge 95 mm behind\n  the chin, chin moving ~11.5 mm, faded out on the neck and above the mouth line), smile\n  (Gaussian pulls of the mouth corners up/out/back plus cheek raise), brow raise (Gaussians at\n  the brows and forehead), pucker (lips forward, corners inward), weighted per scan; then {motion}.");
    if remesh {
        let _ = writeln!(r, "- **Triangulations** (remeshed: the scans do not contain the reference vertices): per scan\n  (own seed), every neutral triangle is subdivided 1 → 4 at its edge midpoints, the centroid\n  of a random 10–20 % of the sub-triangles is inserted (1 → 3), and every vertex is moved to\n  a random point of one of the neutral triangles it lies in (10–35 % of the way towards a\n  uniform random point of that triangle); a move is halved, up to 8 times and then undone,\n  while a triangle around it would flip (normal more than 60° off) or shrink below a fifth\n  of its area. Then the vertex order is shuffled. Every scan vertex is a point of the neutral\n  surface, deformed and moved; the truth is the deformed, moved position of each reference\n  vertex's own material point, which lies off the scan's (chordal) triangles by the\n  **chordal error** listed per scan (distance of the visible truth points to the scan's\n  triangles). Textures: a texel's point on a scan triangle maps (through the corners'\n  neutral-space positions) to the closest point of the neutral surface, whose atlas UV\n  samples the colour map.\n");
    } else {
        let _ = writeln!(r, "- **Triangulations**: per scan (own seed), the centroid of a random 20–40 % of the neutral\n  triangles is inserted (1 → 3 split), so vertex counts differ and every scan triangle lies\n  inside one source triangle; then the vertex order is shuffled. The reference vertices are\n  vertices of each scan, so the truth lies exactly on each scan's surface.\n");
    }
    let _ = writeln!(r, "## Scans\n");
    let mut remesh_lines: Vec<String> = Vec::new();
    let _ = writeln!(r, "| scan | expression | vertices | split | head rotation (deg, x/y/z) | head translation (mm) | skin motion max / mean (mm) | with head motion max / mean (mm) | folded UV triangles | reference vertices visible in both | lighting gain / tint (r, g, b) / shading | chordal error max / mean (mm) | landmarks |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for i in infos {
        let _ = writeln!(
            r,
            "| {} | {} | {} | {:.0} % | {:.2}, {:.2}, {:.2} | {:.2}, {:.2}, {:.2} | {:.2} / {:.2} | {:.2} / {:.2} | {} | {} | {:+.3} / {:+.3}, {:+.3}, {:+.3} / ±{:.2} | {} | {} of {} |",
            i.name, i.what, i.verts, 100.0 * i.split_frac, i.rot_deg[0], i.rot_deg[1], i.rot_deg[2],
            i.trans_mm[0], i.trans_mm[1], i.trans_mm[2], i.skin_max, i.skin_mean, i.total_max, i.total_mean,
            i.folded, i.visible, i.gain, i.tint[0], i.tint[1], i.tint[2], i.shading,
            if i.remesh { format!("{:.4} / {:.4}", i.chordal_max, i.chordal_mean) } else { "0 (reference vertices are scan vertices)".into() },
            i.landmarks.0, i.landmarks.1
        );
        if i.remesh {
            remesh_lines.push(format!(
                "- {}: {} vertices moved ({} with shrunk moves), {} left in place",
                i.name, i.moved.0, i.moved.1, i.moved.2
            ));
        }
    }
    if !remesh_lines.is_empty() {
        let _ = writeln!(r, "\nRemeshing:\n\n{}", remesh_lines.join("\n"));
    }
    if let Some(nc) = neutral_charts {
        let _ = writeln!(r, "\n## Atlases\n");
        let _ = writeln!(r, "Per mesh: its charts (seed charts of the segmentation, charts after it, the count the merging\naimed at; charts added by splitting a self-overlapping projection), how many are mirrored and\nhow many are rotated more than 5° away from every quarter turn, its tiles, the packing efficiency\n(UV area of the charts over the tiles' area), the texel density and the largest area stretch of\na projected triangle (1 / cos of its angle to its chart's direction).\n");
        let _ = writeln!(r, "| mesh | charts | seeds / segmented / aimed at / overlap splits | mirrored | rotated off a quarter turn | tiles | packing efficiency | texels per mm | largest stretch |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- |");
        let row = |name: &str, c: &super::ChartStats| {
            format!(
                "| {name} | {} | {} / {} / {} / {} | {} ({:.0} %) | {} ({:.0} %) | {} | {:.1} % | {:.3} | {:.2} |",
                c.charts, c.seed_charts, c.segmented, c.target, c.overlap_splits,
                c.mirrored, 100.0 * c.mirrored as f64 / c.charts as f64,
                c.off_axis, 100.0 * c.off_axis as f64 / c.charts as f64,
                c.tiles, 100.0 * c.efficiency, c.texels_per_mm, c.max_stretch
            )
        };
        let _ = writeln!(r, "{}", row("neutral", &nc));
        for i in infos {
            if let Some(c) = &i.charts {
                let _ = writeln!(r, "{}", row(&i.name, c));
            }
        }
    }
    let _ = writeln!(r, "\n## Licence and attribution\n");
    let _ = writeln!(r, "Derived from \"Infinite, 3D Head Scan by Lee Perry-Smith / Infinite-Realities, based on a work at\nwww.triplegangers.com, CC BY 3.0\" (Creative Commons Attribution 3.0 Unported). The meshes are\nthe scan's mesh, scaled, deformed and re-triangulated; the colour maps are derived from its\n`Map-COL.jpg` (re-baked into new UV layouts, with lighting changes on the scans). The licence\nnotice that came with the scan is in `Infinite-Scan_License.txt`. These derived files are\nunder the same CC BY 3.0 licence.");
    write_bytes_atomic(path, r.as_bytes())?;
    Ok(())
}

/// The paragraph after the README's first one for a non-cylindrical layout.
fn layout_intro(layout: super::Layout) -> &'static str {
    match layout {
        super::Layout::Cylindrical => "",
        super::Layout::Spherical => "Layout **spherical**: every mesh, the reference included, is unwrapped by longitude and\nlatitude about its own head centre (poles under the bust and above the skull) instead of the\nshipped sample's cylinder; a scan holds what that projection sees.",
        super::Layout::Atlas => "Layout **atlas**: every mesh, the reference included, carries its own packed chart atlas, as\nphotogrammetry and structured-light software writes them (RealityCapture, Metashape, Artec):\nabout 60–150 charts (the reference, whose pockets start many small ones, has more), each\nflattened on its own, rotated by any angle, about a fifth of them mirrored,\npacked in no surface order with gutters of at least 4 texels. Between two such layouts there\nis no smooth flow: this sample is for registration that works on any layout. The geometry,\nthe lighting, the truth and the landmarks are those of the cylindrical sample made with the\nsame preset and seed (`meshes/sample` for `standard`); only the UV layouts and textures differ.",
        super::Layout::Udim => "Layout **udim**: every mesh, the reference included, carries its own packed chart atlas (as\n`--layout atlas`) spread over 2–4 UDIM tiles: u in [0, N), tile 1001 = [0,1)², 1002 =\n[1,2)×[0,1), …; the MTL's `map_Kd` names the set as `NAME.<UDIM>.jpg` (Blender/Mari\nconvention), one JPEG per tile. The geometry, the truth and the landmarks are those of the\ncylindrical sample made with the same preset and seed.",
    }
}

/// The README's bullets on layouts, folds and visibility for a non-cylindrical layout.
fn layout_how(layout: super::Layout, nf: (usize, usize), ntris: usize, n: usize) -> String {
    if layout == super::Layout::Spherical {
        return format!("- **UV layouts** (every mesh its own, computed from its own shape): u = longitude about the\n  vertical line through the head's centre (u = 0.5 at the face front, growing towards +x, seam\n  at the back), v = latitude (0 under the bust, 1 above the skull), both mapped into\n  [0.02, 0.98] × [0.01, 0.99]. The centre lies on the cylindrical sample's axis (x-centre of the\n  cranium, depth halfway between cranium and neck) at 30 % of the mesh's height below its top.\n  Triangles across the seam get their own texture coordinates (u shifted by one period); the\n  few around the two poles are clamped into [0, 1].\n- **Folds and visibility**: the pockets (mouth, eye sockets, nostrils, backs of the ears) and\n  surfaces hidden behind others as seen from the centre (the underside of the chin behind the\n  chest) fold over or overlap in the projection ({} of {ntris} neutral triangles are clockwise\n  in UV). Where UV triangles overlap, the baker keeps the outermost surface (largest distance\n  from the centre). `truth.json` has `visible_reference` (1 = reference vertex on the\n  outermost surface of neutral.obj seen from its centre: {} of {n}) and, per scan, `visible`\n  (1 = visible in neutral and in that scan). Evaluate on those.\n- **What a scan holds**: each scan keeps only the triangles of the outermost surface (all\n  corners visible from its centre, not folded in UV). The reference keeps its whole\n  topology, so registered outputs have every reference vertex.", nf.0, nf.1);
    }
    let tiles = if layout == super::Layout::Udim {
        "\n- **UDIM tiles**: per mesh 2–4 tiles (drawn from its seed); every chart goes to the tile\n  where it ends lowest, so the tiles fill evenly; a texture per tile at the given size; u in\n  [0, N), tile 1001 + k = [k, k+1) × [0, 1)."
    } else {
        ""
    };
    format!("- **UV layouts** (every mesh its own, different for every scan; `atlas.rs`): the mesh's triangles\n  are cut into charts by variational shape approximation with a normal cone: seed triangles\n  drawn at random (area-weighted), six Lloyd rounds in which all charts grow at once across\n  edges, a triangle going to the chart that reaches it at the least cost |n − N|² + 0.6 |x −\n  X|² / L² (n, x its normal and centroid; N, X the chart's mean normal and centroid; L the\n  seed spacing) and never to one whose N is more than 60° from n; triangles no chart may take\n  start charts of their own. Then the smallest charts are merged into the neighbour nearest in\n  normal while the union keeps every normal within 60° of one direction (its new N) and its\n  projection does not overlap itself, down to a count drawn per mesh in 60–150 where that\n  allows. Each chart is projected onto the plane normal to its N (no triangle flips: every\n  normal is within 60° of N; area stretch at most 1 / cos 60° = 2); a chart whose projection\n  still overlaps itself is split in two until none does. Every chart is mirrored with\n  probability 0.2, rotated by a uniform random angle (the packer may add a quarter turn) and\n  packed, largest first, onto per-column skylines at one texel density for all, its footprint\n  the texels within 2 + √½ texels of it, so that charts lie more than 4 texels apart; the\n  density is the largest at which all charts fit (bisection). Texture coordinates are written\n  with 6 decimals.{tiles}\n- **Gutters**: the texels between charts are filled as in a real atlas: the charts' colours\n  dilated 4 texels outward, the rest flat grey (see **Textures**).\n- **Folds and visibility**: no UV triangle folds or overlaps another. What a scan holds is decided\n  as in the cylindrical sample (a cylindrical scanner's view: the outermost surface seen from\n  the vertical axis), so `visible_reference` ({} of {n}) and `visible` are the cylindrical\n  sample's. The reference keeps its pockets (mouth, eye sockets, nostrils, backs of the ears, the\n  bottom cap), which get charts of their own. Evaluate on the visible vertices.\n- **What a scan holds**: each scan keeps only the triangles of the outermost surface seen from its\n  axis (as the cylindrical sample's scans); the reference keeps its whole topology, so\n  registered outputs have every reference vertex.", nf.1)
}
