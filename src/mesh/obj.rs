//! Wavefront OBJ + MTL reading and writing.
//!
//! Our own parser rather than `tobj` (measured with tobj 4.0.5, `single_index: false`,
//! `triangulate: true`): on the ICT-FaceKit mesh, whose faces use 12 materials, tobj returns
//! 12 models holding 27,081 positions, re-indexed per model (vertices shared by two
//! materials are duplicated), so "vertex i is the i-th `v` line" is lost; it accepts a file
//! truncated in the middle of a face (`f 1/1 2/1 3/`) without error, and its
//! out-of-range error names no line. This parser keeps every `v` line in order, gives
//! per-corner `vt`/`vn` indices, names the line of every problem, and is a little faster
//! (release: head 8.5 ms vs 14.3 ms, ICT 17 ms vs 22 ms).
//!
//! Supported: `v x y z [w]` (extra vertex-colour columns ignored), `vt u [v [w]]`,
//! `vn x y z`, `f` with `v`, `v/vt`, `v//vn`, `v/vt/vn` corners (negative = relative
//! indices), `mtllib`, `usemtl`. Ignored: `o`, `g`, `s`, `l`, `p`, comments and other
//! statements. Faces with more than three corners are fan-triangulated from their first
//! corner: `(0,1,2), (0,2,3), …`. Every face must have texture coordinates.
//!
//! A `map_Kd` whose file name holds `<UDIM>` (any case; `skin.<UDIM>.png`) names a UDIM
//! tile set: the reader loads the tile of every UV triangle (`skin.1001.png`, …; a missing
//! one is an error naming its file) and packs them into one texture (see
//! [`super::TileGrid`]). The writer writes such a scan as a tile set again.

use super::{ensure_not_scan_input, LoadOptions, Scan, ScanParts};
use crate::error::{Error, Result};
use crate::fsutil;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Reads an OBJ file (and, unless `opts` says geometry only, its material library and
/// texture). Rules for the texture: the faces' materials (`usemtl`) with a `map_Kd` must
/// all name the same image, else an error names the materials; when no face names a
/// material and the library holds exactly one textured material, that one is used.
pub fn read_obj(path: &Path, opts: &LoadOptions) -> Result<Scan> {
    let bytes = fsutil::read(path)?;
    let (mut parts, mtllibs) = parse_parts(&bytes, path, opts.max_vertices)?;
    if opts.wants_texture() && opts.texture_override.is_none() {
        let dir = path.parent().unwrap_or(Path::new(""));
        let libs: Vec<PathBuf> = match &opts.mtl_override {
            Some(m) => vec![m.clone()],
            None => mtllibs.iter().map(|m| dir.join(m)).collect(),
        };
        let mut materials = BTreeMap::new();
        for lib in &libs {
            if !lib.is_file() {
                return Err(Error::format(
                    path,
                    format!("material library {} does not exist", lib.display()),
                ));
            }
            let bytes = fsutil::read(lib)?;
            materials.extend(parse_mtl(&bytes, lib)?);
        }
        let used: Vec<String> = parts
            .material_names
            .iter()
            .filter(|m| !m.is_empty())
            .cloned()
            .collect();
        let tex = pick_texture(path, &used, &materials)?;
        if let Some(t) = tex.as_ref().filter(|t| udim_template(t).is_some()) {
            let (img, grid) = read_udim_set(path, t, &parts, opts.max_texture_pixels)?;
            for q in &mut parts.uvs {
                *q = grid.packed_uv(*q);
            }
            parts.texture = Some(img);
            parts.texture_path = Some(t.clone());
            parts.tiles = Some(grid);
        } else if let Some(t) = tex {
            if !t.is_file() {
                return Err(Error::format(
                    path,
                    format!("texture {} (map_Kd) does not exist", t.display()),
                ));
            }
            let img = crate::image::load_with_limit(&t, opts.max_texture_pixels)?;
            parts.texture = Some(img);
            parts.texture_path = Some(t);
        }
    }
    Scan::new(parts)
}

/// The `<UDIM>` marker of a texture file name (any case): its byte range in the path's
/// file name, when it names a UDIM tile set.
fn udim_template(t: &Path) -> Option<std::ops::Range<usize>> {
    let name = t.file_name()?.to_str()?;
    let i = name.to_ascii_lowercase().find("<udim>")?;
    Some(i..i + 6)
}

/// The file of one tile of a UDIM set: the `<UDIM>` marker replaced by its number.
fn udim_file(template: &Path, udim: u32) -> PathBuf {
    let name = template
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or_default();
    let r = udim_template(template).unwrap_or(0..0);
    let file = format!("{}{udim}{}", &name[..r.start], &name[r.end..]);
    template.with_file_name(file)
}

/// Reads the tiles of a UDIM set that the OBJ's UV triangles use and packs them.
fn read_udim_set(
    path: &Path,
    template: &Path,
    parts: &ScanParts,
    max_pixels: u64,
) -> Result<(crate::image::Image, super::TileGrid)> {
    // Per used tile, the first triangle in it.
    let mut used: BTreeMap<u32, usize> = BTreeMap::new();
    for (f, t) in parts.uv_tris.iter().enumerate() {
        let (c, r) = super::udim_cell(&parts.uvs, *t).map_err(|m| {
            Error::format(
                path,
                format!(
                    "triangle {f} {m}, but map_Kd names the UDIM set {}",
                    template.display()
                ),
            )
        })?;
        used.entry(super::TileGrid::udim(c, r)).or_insert(f);
    }
    let mut tiles = Vec::with_capacity(used.len());
    for (&udim, &f) in &used {
        let file = udim_file(template, udim);
        if !file.is_file() {
            return Err(Error::format(
                path,
                format!(
                    "UDIM tile {udim} of the texture set {} (map_Kd): {} does not exist (triangle {f} lies in that tile)",
                    template.display(),
                    file.display()
                ),
            ));
        }
        let img = crate::image::load_with_limit(&file, max_pixels)?;
        tiles.push((udim, img, Some(file)));
    }
    super::pack_tiles(tiles, max_pixels).map_err(|m| Error::format(path, m))
}

/// Parses OBJ text held in memory into a validated scan, geometry only (material
/// libraries are not opened). `path` is the file the bytes came from, named in errors and
/// recorded as the scan's source. More than `max_vertices` vertices, texture coordinates,
/// normals or triangles are refused as soon as the count passes the limit.
pub fn parse_obj(bytes: &[u8], path: &Path, max_vertices: u64) -> Result<Scan> {
    let (parts, _) = parse_parts(bytes, path, max_vertices)?;
    Scan::new(parts)
}

/// The unvalidated parts of an OBJ and its `mtllib` names.
fn parse_parts(bytes: &[u8], path: &Path, max_vertices: u64) -> Result<(ScanParts, Vec<String>)> {
    let text = std::str::from_utf8(bytes).map_err(|e| {
        Error::format(
            path,
            format!(
                "not a text OBJ file (invalid UTF-8 at byte {})",
                e.valid_up_to()
            ),
        )
    })?;
    let parsed = parse(text, max_vertices).map_err(|m| Error::format(path, m))?;
    let parts = ScanParts {
        positions: parsed.positions,
        tris: parsed.tris,
        uvs: parsed.uvs,
        uv_tris: parsed.uv_tris,
        normals: parsed.normals,
        normal_tris: parsed.normal_tris,
        face_material: parsed.face_material,
        material_names: parsed.used_materials,
        source: Some(path.to_path_buf()),
        ..Default::default()
    };
    Ok((parts, parsed.mtllibs))
}

fn pick_texture(
    path: &Path,
    used: &[String],
    materials: &BTreeMap<String, Option<PathBuf>>,
) -> Result<Option<PathBuf>> {
    if used.is_empty() {
        let textured: Vec<_> = materials.values().filter_map(|m| m.clone()).collect();
        return Ok(if textured.len() == 1 {
            textured.into_iter().next()
        } else {
            None
        });
    }
    let mut seen: Vec<(String, PathBuf)> = Vec::new();
    for name in used {
        match materials.get(name) {
            Some(Some(t)) => seen.push((name.clone(), t.clone())),
            Some(_) => {}
            None if materials.is_empty() => {}
            None => {
                return Err(Error::format(
                    path,
                    format!("usemtl {name:?}: no such material in the material library"),
                ))
            }
        }
    }
    let first = seen.first().map(|s| s.1.clone());
    if seen.iter().any(|s| Some(&s.1) != first.as_ref()) {
        let names: Vec<String> = seen
            .iter()
            .map(|(n, t)| format!("{n} ({})", t.display()))
            .collect();
        return Err(Error::format(
            path,
            format!(
                "faces use several textured materials, only one texture is supported: {}",
                names.join(", ")
            ),
        ));
    }
    Ok(first)
}

/// Parses an MTL material library held in memory: every `newmtl` name with its `map_Kd`
/// image (resolved against the directory of `path`, the file the bytes came from, which
/// errors name). Only `newmtl` and `map_Kd` are read; other statements are ignored.
pub fn parse_mtl(bytes: &[u8], path: &Path) -> Result<BTreeMap<String, Option<PathBuf>>> {
    let text = String::from_utf8_lossy(bytes);
    let dir = path.parent().unwrap_or(Path::new(""));
    let mut out = BTreeMap::new();
    let mut current: Option<String> = None;
    for (ln, line) in text.lines().enumerate() {
        let line = line.trim();
        let (key, rest) = split_key(line);
        match key {
            "newmtl" => {
                if rest.is_empty() {
                    return Err(Error::format(
                        path,
                        format!("line {}: newmtl without a name", ln + 1),
                    ));
                }
                out.insert(rest.to_string(), None);
                current = Some(rest.to_string());
            }
            "map_Kd" => {
                let Some(name) = &current else {
                    return Err(Error::format(
                        path,
                        format!("line {}: map_Kd before any newmtl", ln + 1),
                    ));
                };
                let file = map_file_name(rest);
                if file.is_empty() {
                    return Err(Error::format(
                        path,
                        format!("line {}: map_Kd without a file name", ln + 1),
                    ));
                }
                let file = file.replace('\\', "/");
                out.insert(name.clone(), Some(dir.join(file)));
            }
            _ => {}
        }
    }
    Ok(out)
}

/// The file name of a `map_*` statement: options (`-o 1 1 1`, `-clamp on`, …) skipped.
fn map_file_name(rest: &str) -> &str {
    if !rest.starts_with('-') {
        return rest;
    }
    // Options are present: the file name is the last token (names with spaces and options
    // together are not supported).
    rest.split_whitespace().last().unwrap_or("")
}

fn split_key(line: &str) -> (&str, &str) {
    match line.find(|c: char| c.is_ascii_whitespace()) {
        Some(i) => (&line[..i], line[i..].trim()),
        None => (line, ""),
    }
}

struct Parsed {
    positions: Vec<[f32; 3]>,
    uvs: Vec<[f32; 2]>,
    normals: Vec<[f32; 3]>,
    tris: Vec<[u32; 3]>,
    uv_tris: Vec<[u32; 3]>,
    normal_tris: Vec<[u32; 3]>,
    mtllibs: Vec<String>,
    /// Materials used by faces, in order of first use ("" for faces before any `usemtl`).
    used_materials: Vec<String>,
    /// Index into `used_materials` per triangle.
    face_material: Vec<u32>,
}

fn parse(text: &str, max_vertices: u64) -> std::result::Result<Parsed, String> {
    // indices are u32: never more elements than that, whatever the limit says
    let max_vertices = max_vertices.min(u32::MAX as u64);
    let full = |n: usize| n as u64 >= max_vertices;
    let mut p = Parsed {
        positions: Vec::new(),
        uvs: Vec::new(),
        normals: Vec::new(),
        tris: Vec::new(),
        uv_tris: Vec::new(),
        normal_tris: Vec::new(),
        mtllibs: Vec::new(),
        used_materials: Vec::new(),
        face_material: Vec::new(),
    };
    let mut material_index: std::collections::HashMap<String, u32> = Default::default();
    let mut current_idx: Option<u32> = None;
    let nlines = text.lines().count();
    let truncated_hint = |ln: usize| {
        if ln == nlines && !text.ends_with('\n') {
            " (the last line, without a newline: the file may be truncated)"
        } else {
            ""
        }
    };
    let mut faces_without_normals = 0usize;
    let mut faces = 0usize;
    let mut current_mtl: Option<String> = None;
    let mut corners: Vec<[i64; 3]> = Vec::with_capacity(8);
    for (i, raw) in text.lines().enumerate() {
        let ln = i + 1;
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let (key, rest) = split_key(line);
        let err = |m: String| format!("line {ln}: {m}{}", truncated_hint(ln));
        match key {
            "v" => {
                if full(p.positions.len()) {
                    return Err(err(super::too_many("vertices", None, max_vertices)));
                }
                let v = floats::<3>(rest, 3).map_err(|m| err(format!("vertex: {m}")))?;
                p.positions.push(v);
            }
            "vt" => {
                if full(p.uvs.len()) {
                    return Err(err(super::too_many(
                        "texture coordinates",
                        None,
                        max_vertices,
                    )));
                }
                let v =
                    floats::<2>(rest, 1).map_err(|m| err(format!("texture coordinate: {m}")))?;
                p.uvs.push(v);
            }
            "vn" => {
                if full(p.normals.len()) {
                    return Err(err(super::too_many("normals", None, max_vertices)));
                }
                let v = floats::<3>(rest, 3).map_err(|m| err(format!("normal: {m}")))?;
                p.normals.push(v);
            }
            "f" => {
                corners.clear();
                for tok in rest.split_whitespace() {
                    corners.push(parse_corner(tok).map_err(|m| err(format!("face {faces}: {m}")))?);
                }
                if corners.len() < 3 {
                    return Err(err(format!(
                        "face {faces} has {} corners, need at least 3",
                        corners.len()
                    )));
                }
                let nv = p.positions.len();
                let nt = p.uvs.len();
                let nn = p.normals.len();
                let mut idx = [0u32; 3];
                let mut resolved: Vec<[u32; 3]> = Vec::with_capacity(corners.len());
                let has_vt = corners[0][1] != 0;
                let has_vn = corners[0][2] != 0;
                for c in &corners {
                    if (c[1] != 0) != has_vt || (c[2] != 0) != has_vn {
                        return Err(err(format!("face {faces} mixes corner formats")));
                    }
                    idx[0] =
                        resolve(c[0], nv).map_err(|m| err(format!("face {faces}: vertex {m}")))?;
                    if !has_vt {
                        return Err(err(format!(
                            "face {faces} has no texture coordinates (`f v/vt ...` needed)"
                        )));
                    }
                    idx[1] = resolve(c[1], nt)
                        .map_err(|m| err(format!("face {faces}: texture coordinate {m}")))?;
                    idx[2] = if has_vn {
                        resolve(c[2], nn).map_err(|m| err(format!("face {faces}: normal {m}")))?
                    } else {
                        0
                    };
                    resolved.push(idx);
                }
                if full(p.tris.len() + resolved.len() - 3) {
                    return Err(err(super::too_many("triangles", None, max_vertices)));
                }
                for k in 1..resolved.len() - 1 {
                    let (a, b, c) = (resolved[0], resolved[k], resolved[k + 1]);
                    p.tris.push([a[0], b[0], c[0]]);
                    p.uv_tris.push([a[1], b[1], c[1]]);
                    if has_vn {
                        p.normal_tris.push([a[2], b[2], c[2]]);
                    }
                }
                if !has_vn {
                    faces_without_normals += 1;
                }
                let mi = match current_idx {
                    Some(i) => i,
                    None => {
                        let name = current_mtl.clone().unwrap_or_default();
                        let next = p.used_materials.len() as u32;
                        let i = *material_index.entry(name.clone()).or_insert_with(|| {
                            p.used_materials.push(name);
                            next
                        });
                        current_idx = Some(i);
                        i
                    }
                };
                p.face_material
                    .resize(p.face_material.len() + resolved.len() - 2, mi);
                faces += 1;
            }
            "mtllib" => {
                if rest.is_empty() {
                    return Err(err("mtllib without a file name".into()));
                }
                p.mtllibs.push(rest.replace('\\', "/"));
            }
            "usemtl" => {
                current_mtl = Some(rest.to_string());
                current_idx = None;
            }
            _ => {}
        }
    }
    if faces == 0 {
        return Err(format!(
            "empty mesh: no faces ({} vertices){}",
            p.positions.len(),
            if text.ends_with('\n') || text.is_empty() {
                ""
            } else {
                " (the file does not end with a newline: it may be truncated)"
            }
        ));
    }
    if p.used_materials.len() == 1 && p.used_materials[0].is_empty() {
        // no face names a material
        p.used_materials.clear();
        p.face_material.clear();
    }
    if faces_without_normals > 0 && faces_without_normals < faces {
        // Some faces have normals and some do not: drop normals rather than invent any.
        p.normal_tris.clear();
    }
    Ok(p)
}

fn floats<const N: usize>(s: &str, min: usize) -> std::result::Result<[f32; N], String> {
    let mut out = [0.0f32; N];
    let mut n = 0;
    for tok in s.split_whitespace() {
        if n == N {
            break;
        }
        out[n] = tok
            .parse::<f32>()
            .map_err(|_| format!("{tok:?} is not a number"))?;
        n += 1;
    }
    if n < min {
        return Err(format!("expected {min} numbers, found {n}"));
    }
    Ok(out)
}

/// `v`, `v/vt`, `v//vn`, `v/vt/vn` → raw (1-based or negative) indices, 0 = absent.
fn parse_corner(tok: &str) -> std::result::Result<[i64; 3], String> {
    let mut out = [0i64; 3];
    let mut parts = tok.split('/');
    for (k, slot) in out.iter_mut().enumerate() {
        match parts.next() {
            None => break,
            Some("") if k > 0 => {
                if k == 1 {
                    continue;
                }
                return Err(format!("corner {tok:?} is malformed (empty index)"));
            }
            Some(s) => {
                let v: i64 = s
                    .parse()
                    .map_err(|_| format!("corner {tok:?} is malformed ({s:?} is not an index)"))?;
                if v == 0 {
                    return Err(format!(
                        "corner {tok:?} has index 0 (OBJ indices start at 1)"
                    ));
                }
                *slot = v;
            }
        }
    }
    if parts.next().is_some() {
        return Err(format!("corner {tok:?} has more than three indices"));
    }
    // "v/" (trailing slash without a vt index) is malformed, as is "v//" without vn.
    if tok.ends_with('/') {
        return Err(format!("corner {tok:?} is malformed (ends with '/')"));
    }
    Ok(out)
}

/// A raw OBJ index against `n` elements defined so far → zero-based.
fn resolve(raw: i64, n: usize) -> std::result::Result<u32, String> {
    let i = if raw > 0 { raw - 1 } else { n as i64 + raw };
    if i < 0 || i >= n as i64 {
        return Err(format!(
            "index {raw} out of range ({n} defined before this face)"
        ));
    }
    Ok(i as u32)
}

/// Writes `scan` as OBJ: `v` lines in the scan's vertex order, `vt`, `vn` (if any), faces
/// `f v/vt[/vn]` (one triangle each) with `usemtl` lines for the scan's materials (all
/// given the one texture), `mtllib <stem>.mtl` when the scan has a texture, which is written
/// as `<stem>.png` next to the OBJ (a packed UDIM texture as its tiles `<stem>.1001.png`, …,
/// `map_Kd <stem>.<UDIM>.png`, and the `vt` in UDIM space). All files are written
/// atomically; none may be one of the scan's inputs.
pub fn write_obj(scan: &Scan, path: &Path) -> Result<()> {
    write_obj_impl(scan, path, None)
}

/// Writes `scan` as OBJ with `<stem>.mtl` naming `texture` (a path relative to the OBJ's
/// folder, e.g. `../scan_01.png`) as the map of every material, without writing an image:
/// for meshes that share a texture already on disk (the temporally smoothed sequence
/// shares the registered scans' textures). The scan's own texture, if any, is ignored.
pub fn write_obj_with_texture_ref(scan: &Scan, path: &Path, texture: &str) -> Result<()> {
    if texture.is_empty() || texture.contains(['\n', '\r']) {
        return Err(Error::invalid(format!(
            "{}: texture reference {texture:?} is not a one-line path",
            path.display()
        )));
    }
    write_obj_impl(scan, path, Some(texture))
}

fn write_obj_impl(scan: &Scan, path: &Path, texture_ref: Option<&str>) -> Result<()> {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .ok_or_else(|| Error::format(path, "output path has no file name"))?;
    let mtl_path = path.with_file_name(format!("{stem}.mtl"));
    let png_path = path.with_file_name(format!("{stem}.png"));
    let textured = scan.texture().is_some() || texture_ref.is_some();
    // A packed UDIM texture is written as a tile set again (and the UVs in UDIM space); a
    // texture reference keeps the UVs in UDIM space when it names a tile set.
    let grid = scan.tile_grid().filter(|_| match texture_ref {
        None => scan.texture().is_some(),
        Some(t) => t.to_ascii_lowercase().contains("<udim>"),
    });
    let tile_paths: Vec<(u32, PathBuf)> = match (grid, texture_ref) {
        (Some(g), None) => g
            .tiles
            .iter()
            .map(|t| (t.0, path.with_file_name(format!("{stem}.{}.png", t.0))))
            .collect(),
        _ => Vec::new(),
    };
    let map_name = match (texture_ref, grid) {
        (Some(t), _) => t.to_string(),
        (None, Some(_)) => format!("{stem}.<UDIM>.png"),
        (None, None) => format!("{stem}.png"),
    };
    // Material names to write: the scan's (an empty name becomes "default"), or one
    // "texture" material for a textured scan without materials.
    let names: Vec<String> = if scan.face_materials().is_empty() {
        if textured {
            vec!["texture".to_string()]
        } else {
            Vec::new()
        }
    } else {
        scan.material_names()
            .iter()
            .map(|n| {
                if n.is_empty() {
                    "default".into()
                } else {
                    n.clone()
                }
            })
            .collect()
    };
    let mut outs: Vec<&Path> = match (textured, texture_ref) {
        (true, None) if grid.is_some() => vec![path, &mtl_path],
        (true, None) => vec![path, &mtl_path, &png_path],
        (true, Some(_)) => vec![path, &mtl_path],
        (false, _) => vec![path],
    };
    outs.extend(tile_paths.iter().map(|t| t.1.as_path()));
    ensure_not_scan_input(scan, &outs)?;
    if textured {
        if texture_ref.is_none() {
            if let Some(tex) = scan.texture() {
                match grid {
                    Some(g) => {
                        for (udim, p) in &tile_paths {
                            crate::image::save_png(&g.tile_image(tex, *udim), p)?;
                        }
                    }
                    None => crate::image::save_png(tex, &png_path)?,
                }
            }
        }
        fsutil::write_atomic(&mtl_path, |w| {
            let io = |e| Error::io(&mtl_path, e);
            writeln!(w, "# written by uvtrack").map_err(io)?;
            for name in &names {
                writeln!(w, "newmtl {name}\nKd 1 1 1\nmap_Kd {map_name}").map_err(io)?;
            }
            Ok(())
        })?;
    }
    let has_n = !scan.normal_tris().is_empty();
    fsutil::write_atomic(path, |w| {
        let io = |e| Error::io(path, e);
        writeln!(w, "# written by uvtrack").map_err(io)?;
        if textured {
            writeln!(w, "mtllib {stem}.mtl").map_err(io)?;
        }
        for p in scan.positions() {
            writeln!(w, "v {} {} {}", p[0], p[1], p[2]).map_err(io)?;
        }
        for &t in scan.uvs() {
            let t = grid.map_or(t, |g| g.file_uv(t));
            writeln!(w, "vt {} {}", t[0], t[1]).map_err(io)?;
        }
        if has_n {
            for n in scan.normals() {
                writeln!(w, "vn {} {} {}", n[0], n[1], n[2]).map_err(io)?;
            }
        }
        let mut current = u32::MAX;
        for (f, (t, u)) in scan.tris().iter().zip(scan.uv_tris()).enumerate() {
            let m = scan.face_materials().get(f).copied().unwrap_or(0);
            if m != current && !names.is_empty() {
                writeln!(w, "usemtl {}", names[m as usize]).map_err(io)?;
                current = m;
            }
            if has_n {
                let n = scan.normal_tris()[f];
                writeln!(
                    w,
                    "f {}/{}/{} {}/{}/{} {}/{}/{}",
                    t[0] + 1,
                    u[0] + 1,
                    n[0] + 1,
                    t[1] + 1,
                    u[1] + 1,
                    n[1] + 1,
                    t[2] + 1,
                    u[2] + 1,
                    n[2] + 1
                )
                .map_err(io)?;
            } else {
                writeln!(
                    w,
                    "f {}/{} {}/{} {}/{}",
                    t[0] + 1,
                    u[0] + 1,
                    t[1] + 1,
                    u[1] + 1,
                    t[2] + 1,
                    u[2] + 1
                )
                .map_err(io)?;
            }
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse_t(text: &str) -> std::result::Result<Parsed, String> {
        parse(text, u64::MAX)
    }

    #[test]
    fn vertex_limit_stops_the_parser() {
        let e = parse("v 0 0 0\nv 1 0 0\nv 1 1 0\n", 2).err().unwrap();
        assert!(e.contains("line 3") && e.contains("--max-vertices"), "{e}");
        let e = parse(
            "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1 4/1\n",
            4,
        )
        .err();
        assert!(e.is_none(), "{e:?}");
        let e = parse(
            "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1 4/1\n",
            1,
        )
        .err()
        .unwrap();
        assert!(e.contains("--max-vertices"), "{e}");
    }

    #[test]
    fn quad_is_fan_triangulated_and_indices_resolve() {
        let p = parse_t("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3 -1/-1\n").unwrap();
        assert_eq!(p.tris, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(p.uv_tris, vec![[0, 1, 2], [0, 2, 3]]);
    }

    #[test]
    fn errors_name_the_line() {
        let e = parse_t("v 0 0 0\nv 1 0 0\nvt 0 0\nf 1/1 2/1 5/1\n")
            .err()
            .unwrap();
        assert!(e.contains("line 4") && e.contains("out of range"), "{e}");
        let e = parse_t("v 0 0 0\nv 1 0\n").err().unwrap();
        assert!(e.contains("line 2"), "{e}");
        let e = parse_t("v 0 0 0\nv 1 0 0\nv 1 1 1\nvt 0 0\nf 1/1 2/1 3/")
            .err()
            .unwrap();
        assert!(e.contains("truncated"), "{e}");
        let e = parse_t("v 0 0 0\nv 1 0 0\nv 1 1 1\nf 1 2 3\n")
            .err()
            .unwrap();
        assert!(e.contains("texture coordinates"), "{e}");
    }
}
