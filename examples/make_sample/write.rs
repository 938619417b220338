//! Output writers: OBJ + MTL, JPEG, truth.json, README.md. All through atomic writes.

use super::face::Landmarks;
use super::geo::V3;
use super::{Args, ScanInfo};
use anyhow::Result;
use std::fmt::Write as _;
use std::io::Write;
use std::path::Path;
use uvtrack::fsutil::{write_atomic, write_bytes_atomic};
use uvtrack::Error;

/// Writes `name`.obj and .mtl with the vertices and texture coordinates that the faces use
/// (in their order; unused ones are left out, as a scanner writes no loose points). Returns
/// the numbers of vertices and triangles written.
pub fn obj(
    dir: &Path,
    name: &str,
    pos: &[V3],
    tris: &[[u32; 3]],
    vt: &[[f64; 2]],
    tri_vt: &[[u32; 3]],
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
        let _ = writeln!(s, "vt {:.5} {:.5}", t[0], t[1]);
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
    let mtl =
        format!("newmtl skin\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\nmap_Kd {name}.jpg\n");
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
    infos: &[ScanInfo],
    pts: &[Vec<V3>],
    vis0: &[bool],
    masks: &[Vec<bool>],
) -> Result<()> {
    let mut s = String::new();
    s.push_str("{\n  \"units\": \"mm\",\n  \"reference\": \"neutral.obj\",\n  \"scans\": {\n");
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
        s.push_str(if k + 1 < infos.len() { ",\n" } else { "\n" });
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
    n: usize,
    ntris: usize,
    nf: (usize, usize),
    infos: &[ScanInfo],
) -> Result<()> {
    let mut r = String::new();
    let _ = writeln!(r, "# Synthetic capture sequence with exact ground truth\n");
    let _ = writeln!(
        r,
        "A reference scan and five expression scans of one real head, each with its own triangulation,\nvertex order, cylindrical UV layout and baked colour texture, plus the true position of every\nreference vertex on every scan. Made for testing registration (UV optical flow + resampling).\n"
    );
    let _ = writeln!(r, "## Regenerate\n\n```\ncargo run --release --example make_sample -- --head {} --texture {} --out {} --seed {}\n```\n\nWith the source scan in `meshes/lee_perry_smith/`, the defaults give the same meshes,\ntextures and truth:\n`cargo run --release --example make_sample`. Check with\n`cargo run --release --example make_sample -- --verify`.\n", args.head.display(), args.texture.display(), args.out.display(), args.seed);
    let _ = writeln!(r, "Deterministic: the same command gives the same bytes. `--verify` checks an existing folder\n(vertex counts, truth on the scan surfaces, UV orientation and range, no-flow baseline: each\nreference vertex's neutral UV looked up in the scan's UV layout and compared with the truth)\nand writes `docs/sample_textures.png`.\n");
    let _ = writeln!(r, "## Files\n");
    let _ = writeln!(r, "| file | what |\n| --- | --- |");
    let _ = writeln!(r, "| `neutral.obj` `.mtl` `.jpg` | the reference: the source head's own {n} vertices (same order) and {ntris} triangles, in mm; its own cylindrical UV layout; 1024² texture baked from `Map-COL.jpg` |");
    for i in infos {
        let files = if super::GLB_SCANS.contains(&i.name.as_str()) {
            format!("`{}.glb` (binary glTF, texture embedded; written from the OBJ by uvtrack's GLB writer)", i.name)
        } else {
            format!("`{}.obj` `.mtl` `.jpg`", i.name)
        };
        let _ = writeln!(
            r,
            "| {0} | {1}: {2} vertices, {3} triangles |",
            files, i.what, i.verts, i.tris
        );
    }
    let _ = writeln!(r, "| `truth.json` | per scan, for every reference vertex i (neutral.obj order) its true position on the scan, mm, 3 decimals (as the scans' vertices); `stats` per scan |");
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
    let _ = writeln!(r, "\n## How it was made\n");
    let _ = writeln!(r, "- **UV layouts** (every mesh its own, computed from its own shape, as a scanner's cylindrical\n  unwrap): u = angle around a vertical axis (u = 0.5 at the face front, growing towards +x,\n  seam at the back of the head), v = height normalised to the mesh's own vertical range; both\n  mapped into [0.02, 0.98] × [0.01, 0.99]. The axis passes through the x-centre of the\n  cranium's bounding box (top 40 % of the height) and, in depth, halfway between the cranium's\n  centre and the neck's (slab at 25–30 % of the height): an axis through the cranium alone runs\n  about a centimetre from the front of the neck, which sits well behind the head. Triangles\n  across the seam get their own texture coordinates (duplicated `vt`, u shifted by one\n  period); the few triangles around the two poles (where the axis pierces the top of the skull\n  and the bottom cap) are clamped into [0, 1].\n- **Folds and visibility**: the source mesh is closed and has inward pockets (mouth, eye\n  sockets, nostrils, backs of the ears, the bottom cap under the shoulders). Their triangles\n  face the axis and fold over in the cylindrical projection ({} of {ntris} neutral triangles are\n  clockwise in UV) — surfaces a cylindrical scanner would not see. Where UV triangles overlap,\n  the baker keeps the outermost surface (largest distance from the axis). `truth.json` has\n  `visible_reference` (1 = reference vertex on the outermost surface of neutral.obj: {} of {n})\n  and, per scan, `visible` (1 = visible in neutral and in that scan). Registration can only\n  be expected to recover visible vertices; evaluate on those.\n- **What a scan holds**: like a cylindrical scanner, each scan keeps only the triangles of the\n  outermost surface (all corners visible from its axis, not folded in UV); the pockets are\n  dropped from the scans (faces, and the vertices only they used). The\n  reference keeps its whole topology, so registered outputs have every reference vertex.", nf.0, nf.1);
    let _ = writeln!(r, "- **Textures**: 1024², baked per texel: the texel centre's barycentric coordinates in its UV\n  triangle give the point on the source surface (every output triangle lies inside one source\n  triangle), whose atlas UV samples `Map-COL.jpg` bilinearly. Uncovered texels: colours\n  dilated 4 texels outward, the rest grey. JPEG quality 90. Scans also get a lighting change:\n  a global gain, a ±1 % colour tint and a smooth multiplicative gain of up to ±5 % over the\n  (moved) surface.");
    let _ = writeln!(r, "- **Expressions**: smooth procedural displacement fields on the neutral surface placed by the\n  landmarks above: jaw open (rotation of the lower face about a left-right hinge 95 mm behind\n  the chin, chin moving ~11.5 mm, faded out on the neck and above the mouth line), smile\n  (Gaussian pulls of the mouth corners up/out/back plus cheek raise), brow raise (Gaussians at\n  the brows and forehead), pucker (lips forward, corners inward); then a small rigid head motion\n  (rotation about the head centre, then translation), different per scan.");
    let _ = writeln!(r, "- **Triangulations**: per scan (own seed), the centroid of a random 20–40 % of the neutral\n  triangles is inserted (1 → 3 split), so vertex counts differ and every scan triangle lies\n  inside one source triangle; then the vertex order is shuffled. The reference vertices are\n  vertices of each scan, so the truth lies exactly on each scan's surface.\n");
    let _ = writeln!(r, "## Scans\n");
    let _ = writeln!(r, "| scan | expression | vertices | split | head rotation (deg, x/y/z) | head translation (mm) | skin motion max / mean (mm) | with head motion max / mean (mm) | folded UV triangles | reference vertices visible in both |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for i in infos {
        let _ = writeln!(
            r,
            "| {} | {} | {} | {:.0} % | {:.2}, {:.2}, {:.2} | {:.2}, {:.2}, {:.2} | {:.2} / {:.2} | {:.2} / {:.2} | {} | {} |",
            i.name, i.what, i.verts, 100.0 * i.split_frac, i.rot_deg[0], i.rot_deg[1], i.rot_deg[2],
            i.trans_mm[0], i.trans_mm[1], i.trans_mm[2], i.skin_max, i.skin_mean, i.total_max, i.total_mean,
            i.folded, i.visible
        );
    }
    let _ = writeln!(r, "\n## Licence and attribution\n");
    let _ = writeln!(r, "Derived from \"Infinite, 3D Head Scan by Lee Perry-Smith / Infinite-Realities, based on a work at\nwww.triplegangers.com, CC BY 3.0\" (Creative Commons Attribution 3.0 Unported). The meshes are\nthe scan's mesh, scaled, deformed and re-triangulated; the colour maps are derived from its\n`Map-COL.jpg` (re-baked into new UV layouts, with lighting changes on the scans). The licence\nnotice that came with the scan is in `Infinite-Scan_License.txt`. These derived files are\nunder the same CC BY 3.0 licence.");
    write_bytes_atomic(path, r.as_bytes())?;
    Ok(())
}
