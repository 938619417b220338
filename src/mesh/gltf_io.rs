//! glTF 2.0 reading (.gltf + .bin + images, .glb with embedded images) and binary glTF
//! writing.
//!
//! Reading: the default scene (or the first, or else every root node) is walked; every
//! triangle primitive of every mesh node contributes its vertices, in traversal order, with
//! the node's world transform applied. For a file with one mesh node (the usual scan) vertex
//! `i` of the scan is vertex `i` of the primitive. glTF has one texture coordinate per
//! vertex, so `uv_tris == tris`. glTF's texture origin is the image's top-left corner; the
//! reader converts to the OBJ convention used by the crate (`v_uv = 1 - v_gltf`) and the
//! writer converts back.
//!
//! Each primitive's material becomes the scan's per-triangle material
//! ([`super::Scan::face_materials`]); the writer makes one primitive with one material, so
//! material groups do not survive a glb round trip. Primitives of one node that share their
//! vertex accessors share their vertices.
//!
//! UDIM: primitives with different base-colour images, each image's triangles inside one
//! UDIM tile of its own (not all in 1001), are read as a tile set and packed into one
//! texture (see [`super::TileGrid`]); the writer writes a scan with a packed UDIM texture
//! as one primitive per tile, all sharing the vertex buffers, each with its tile's image
//! (a repeating sampler), the UVs in UDIM space.
//!
//! Writing ([`write_glb`]): glTF cannot give one vertex several UVs, so vertices on UV seams
//! are split. The first `N` vertices of the written file are the scan's `N` vertices in
//! order (each with the UV of the first corner that uses it); the seam copies follow, and
//! the mesh's `extras` record `{"uvtrack": {"source_vertex_count": N, "seam_copies":
//! [original index of vertex N, N+1, ...]}}`. Reading such a file back fills
//! [`super::Scan::source_vertex`].

use super::{decode_image_bytes, encode_png, ensure_not_scan_input, LoadOptions, Scan, ScanParts};
use crate::error::{Error, Result};
use crate::fsutil;
use crate::image::Image;
use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Reads a `.gltf` or `.glb` file. See the [module docs](self) for vertex order and UVs.
/// Errors: a primitive that is not triangles, one without `POSITION` or `TEXCOORD_0`,
/// primitives with different base-colour textures, missing buffers or images, accessors
/// that do not fit their buffers, more than `opts.max_vertices` vertices or triangles.
/// External buffers and images are read relative to the file's directory and must be
/// regular files.
pub fn read_gltf(path: &Path, opts: &LoadOptions) -> Result<Scan> {
    let bytes = fsutil::read(path)?;
    let base = path.parent().unwrap_or(Path::new("."));
    parse_gltf_with_base(&bytes, path, Some(base), opts)
}

/// Parses a `.gltf` or `.glb` held in memory (see [`read_gltf`]); `path` names the file in
/// errors. Only self-contained files can be read this way (a GLB binary chunk, `data:`
/// URIs): a reference to an external buffer or image is an error.
pub fn parse_gltf(bytes: &[u8], path: &Path, opts: &LoadOptions) -> Result<Scan> {
    parse_gltf_with_base(bytes, path, None, opts)
}

fn parse_gltf_with_base(
    bytes: &[u8],
    path: &Path,
    base: Option<&Path>,
    opts: &LoadOptions,
) -> Result<Scan> {
    if bytes.is_empty() {
        return Err(Error::format(path, "empty file, not a glTF file"));
    }
    if bytes.starts_with(b"glTF") {
        check_glb_container(bytes).map_err(|m| Error::format(path, m))?;
    }
    let invalid = |e: gltf::Error| Error::format(path, format!("not a valid glTF file: {e}"));
    let gltf = gltf::Gltf::from_slice_without_validation(bytes).map_err(invalid)?;
    check_position_indices(gltf.document.as_json()).map_err(|m| Error::format(path, m))?;
    let blob = gltf.blob;
    let document = gltf::Document::from_json(gltf.document.into_json()).map_err(invalid)?;
    let doc = &document;
    let buffers = load_buffers(path, doc, base, blob)?;
    // indices are u32: never more vertices than that, whatever the limit says
    let limit = opts.max_vertices.min(u32::MAX as u64);

    let mut parts = ScanParts {
        source: Some(path.to_path_buf()),
        ..Default::default()
    };
    // Per textured primitive: its base-colour image, its material's name, its triangles.
    let mut images: Vec<(usize, String, std::ops::Range<usize>)> = Vec::new();
    // Vertex buffers already read, per node: (node, POSITION, TEXCOORD_0, NORMAL accessors)
    // -> first vertex. Primitives that share them share their vertices.
    let mut shared: HashMap<(usize, usize, usize, Option<usize>), u32> = HashMap::new();
    let mut seam_info: Option<(usize, Vec<u32>)> = None;
    let mut all_have_normals = true;
    let mut mat_index: HashMap<Option<usize>, u32> = HashMap::new();

    let roots: Vec<gltf::Node> = match doc.default_scene().or_else(|| doc.scenes().next()) {
        Some(s) => s.nodes().collect(),
        None => {
            let mut is_child = vec![false; doc.nodes().len()];
            for n in doc.nodes() {
                for c in n.children() {
                    is_child[c.index()] = true;
                }
            }
            doc.nodes().filter(|n| !is_child[n.index()]).collect()
        }
    };
    let mut stack: Vec<(gltf::Node, Matrix4<f32>)> = roots
        .into_iter()
        .rev()
        .map(|n| (n, Matrix4::identity()))
        .collect();
    // glTF's node hierarchy is a forest: a node reached twice is a cycle or has two parents.
    let mut visited = vec![false; doc.nodes().len()];
    while let Some((node, parent)) = stack.pop() {
        if std::mem::replace(&mut visited[node.index()], true) {
            return Err(Error::format(
                path,
                format!(
                    "node {} is reached twice: the node hierarchy has a cycle or a node with several parents",
                    node.index()
                ),
            ));
        }
        let local = Matrix4::from(node.transform().matrix());
        let world = parent * local;
        if let Some(mesh) = node.mesh() {
            if let Some(extras) = mesh.extras() {
                seam_info = parse_seam_extras(extras.get());
            }
            let normal_m: Matrix3<f32> = world
                .fixed_view::<3, 3>(0, 0)
                .into_owned()
                .try_inverse()
                .map(|m| m.transpose())
                .unwrap_or_else(Matrix3::identity);
            for (pi, prim) in mesh.primitives().enumerate() {
                let what = format!("mesh {} primitive {pi}", mesh.index());
                if prim.mode() != gltf::mesh::Mode::Triangles {
                    return Err(Error::format(
                        path,
                        format!(
                            "{what} has mode {:?}; only triangle lists are supported",
                            prim.mode()
                        ),
                    ));
                }
                // Check every accessor read below against its buffer, its type and the
                // limits, so that the reader can neither panic nor over-allocate.
                let fmt = |m: String| Error::format(path, format!("{what}: {m}"));
                let pos_acc = prim
                    .get(&gltf::Semantic::Positions)
                    .ok_or_else(|| fmt("has no POSITION data".into()))?;
                // the limit first: a huge declared count is refused as such
                let total = parts.positions.len() as u64 + pos_acc.count() as u64;
                if total > limit {
                    return Err(fmt(super::too_many("vertices", Some(total), limit)));
                }
                let nv = check_accessor(&pos_acc, "POSITION", VEC3_F32, &buffers).map_err(fmt)?;
                let uv_acc = prim
                    .get(&gltf::Semantic::TexCoords(0))
                    .ok_or_else(|| fmt("has no TEXCOORD_0 (needs UVs)".into()))?;
                check_accessor(&uv_acc, "TEXCOORD_0", VEC2_UV, &buffers).map_err(fmt)?;
                if let Some(a) = prim.get(&gltf::Semantic::Normals) {
                    check_accessor(&a, "NORMAL", VEC3_F32, &buffers).map_err(fmt)?;
                }
                if let Some(a) = prim.indices() {
                    let total = parts.tris.len() as u64 + a.count() as u64 / 3;
                    if total > limit {
                        return Err(fmt(super::too_many("triangles", Some(total), limit)));
                    }
                    check_accessor(&a, "indices", SCALAR_INDEX, &buffers).map_err(fmt)?;
                } else if (parts.tris.len() + nv / 3) as u64 > limit {
                    let total = (parts.tris.len() + nv / 3) as u64;
                    return Err(fmt(super::too_many("triangles", Some(total), limit)));
                }
                let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
                let key = (
                    node.index(),
                    pos_acc.index(),
                    uv_acc.index(),
                    prim.get(&gltf::Semantic::Normals).map(|a| a.index()),
                );
                let reused = shared.get(&key).copied();
                let base_v = reused.unwrap_or(parts.positions.len() as u32);
                let pos: Vec<[f32; 3]> = reader
                    .read_positions()
                    .ok_or_else(|| Error::format(path, format!("{what} has no POSITION data")))?
                    .collect();
                let uv: Vec<[f32; 2]> = reader
                    .read_tex_coords(0)
                    .ok_or_else(|| {
                        Error::format(path, format!("{what} has no TEXCOORD_0 (needs UVs)"))
                    })?
                    .into_f32()
                    .collect();
                if uv.len() != pos.len() {
                    return Err(Error::format(
                        path,
                        format!(
                            "{what}: {} positions but {} texture coordinates",
                            pos.len(),
                            uv.len()
                        ),
                    ));
                }
                let idx: Vec<u32> = match reader.read_indices() {
                    Some(i) => i.into_u32().collect(),
                    None => (0..pos.len() as u32).collect(),
                };
                if !idx.len().is_multiple_of(3) {
                    return Err(Error::format(
                        path,
                        format!("{what}: {} indices, not a multiple of 3", idx.len()),
                    ));
                }
                if let Some(bad) = idx.iter().position(|&i| i as usize >= pos.len()) {
                    return Err(Error::format(
                        path,
                        format!(
                            "{what}: triangle {} has vertex index {} out of range ({} vertices)",
                            bad / 3,
                            idx[bad],
                            pos.len()
                        ),
                    ));
                }
                match reader.read_normals() {
                    _ if reused.is_some() => {}
                    Some(n) if all_have_normals => {
                        parts.normals.extend(n.map(|n| {
                            let v = normal_m * Vector3::from(n);
                            let l = v.norm();
                            if l > 0.0 {
                                (v / l).into()
                            } else {
                                [0.0, 0.0, 0.0]
                            }
                        }));
                    }
                    _ => all_have_normals = false,
                }
                if reused.is_none() {
                    shared.insert(key, base_v);
                    parts.positions.extend(pos.iter().map(|p| {
                        let w = world * Vector4::new(p[0], p[1], p[2], 1.0);
                        [w.x, w.y, w.z]
                    }));
                    parts.uvs.extend(uv.iter().map(|t| [t[0], 1.0 - t[1]]));
                }
                let first_tri = parts.tris.len();
                for t in idx.chunks_exact(3) {
                    parts
                        .tris
                        .push([t[0] + base_v, t[1] + base_v, t[2] + base_v]);
                }
                let key = prim.material().index();
                let next = parts.material_names.len() as u32;
                let mi = *mat_index.entry(key).or_insert_with(|| {
                    parts
                        .material_names
                        .push(match (key, prim.material().name()) {
                            (_, Some(n)) => n.to_string(),
                            (Some(i), None) => format!("material {i}"),
                            (None, None) => String::new(),
                        });
                    next
                });
                parts.face_material.resize(parts.tris.len(), mi);
                if let Some(info) = prim
                    .material()
                    .pbr_metallic_roughness()
                    .base_color_texture()
                {
                    let img = info.texture().source().index();
                    let mat = prim
                        .material()
                        .name()
                        .map(str::to_string)
                        .unwrap_or_else(|| format!("material {:?}", prim.material().index()));
                    images.push((img, mat, first_tri..parts.tris.len()));
                }
            }
        }
        for c in node.children().collect::<Vec<_>>().into_iter().rev() {
            stack.push((c, world));
        }
    }
    if parts.tris.is_empty() {
        return Err(Error::format(path, "empty mesh: no triangle primitives"));
    }
    if mat_index.len() == 1 && mat_index.contains_key(&None) {
        parts.face_material.clear();
        parts.material_names.clear();
    }
    if all_have_normals && parts.normals.len() == parts.positions.len() {
        parts.normal_tris = parts.tris.clone();
    } else {
        parts.normals.clear();
    }
    if let Some((n, copies)) = seam_info {
        if n.checked_add(copies.len()) == Some(parts.positions.len())
            && copies.iter().all(|&c| (c as usize) < n)
        {
            parts.source_vertex = Some((0..n as u32).chain(copies).collect());
        }
    }
    parts.uv_tris = parts.tris.clone();
    match texture_plan(&images, &parts).map_err(|m| Error::format(path, m))? {
        TexturePlan::None => {}
        TexturePlan::One(img) => {
            let source = image_source(doc, img).map_err(|m| Error::format(path, m))?;
            if opts.wants_texture() && opts.texture_override.is_none() {
                let (tex, tex_path) = load_gltf_image(path, base, img, source, &buffers, opts)?;
                parts.texture = Some(tex);
                parts.texture_path = tex_path;
            } else if let (ImageSource::Uri(uri), Some(base)) = (source, base) {
                if !uri.is_empty() && !uri.starts_with("data:") {
                    parts.texture_path = Some(base.join(percent_decode(uri)));
                }
            }
        }
        TexturePlan::Tiles(tiles) => {
            if opts.wants_texture() && opts.texture_override.is_none() {
                let mut read = Vec::with_capacity(tiles.len());
                for (udim, img) in tiles {
                    let source = image_source(doc, img).map_err(|m| Error::format(path, m))?;
                    let external = matches!(source, ImageSource::Uri(u) if !u.starts_with("data:"));
                    let (tex, tex_path) = load_gltf_image(path, base, img, source, &buffers, opts)?;
                    read.push((udim, tex, tex_path.filter(|_| external)));
                }
                let (tex, grid) = super::pack_tiles(read, opts.max_texture_pixels)
                    .map_err(|m| Error::format(path, m))?;
                for q in &mut parts.uvs {
                    *q = grid.packed_uv(*q);
                }
                parts.texture = Some(tex);
                parts.texture_path = Some(path.to_path_buf());
                parts.tiles = Some(grid);
            }
        }
    }
    Scan::new(parts)
}

/// Which texture a glTF's primitives give the scan.
enum TexturePlan {
    None,
    /// One image for every textured primitive.
    One(usize),
    /// A UDIM set: per tile (UDIM number, ascending) its image.
    Tiles(Vec<(u32, usize)>),
}

/// One base-colour image for all textured primitives, or a UDIM set: several images, each
/// of whose primitives' UV triangles lie in one tile of its own (not all in 1001), as
/// [`write_glb`] writes a tiled scan. Anything else (several images over one tile, an
/// image over several tiles) is an error naming the materials.
fn texture_plan(
    images: &[(usize, String, std::ops::Range<usize>)],
    parts: &ScanParts,
) -> std::result::Result<TexturePlan, String> {
    let Some(first) = images.first() else {
        return Ok(TexturePlan::None);
    };
    if images.iter().all(|i| i.0 == first.0) {
        return Ok(TexturePlan::One(first.0));
    }
    let several = || {
        let mut names: Vec<String> = Vec::new();
        for (img, mat, _) in images {
            let n = format!("{mat} (image {img})");
            if !names.contains(&n) {
                names.push(n);
            }
        }
        format!(
            "primitives use several base-colour textures, only one is supported (or one per UDIM tile, each primitive's UVs inside its tile): {}",
            names.join(", ")
        )
    };
    // image -> tile, tile -> image: both one to one.
    let mut tile_of: HashMap<usize, u32> = HashMap::new();
    let mut image_of: std::collections::BTreeMap<u32, usize> = Default::default();
    for (img, _, tris) in images {
        for f in tris.clone() {
            let (c, r) = super::udim_cell(&parts.uvs, parts.uv_tris[f]).map_err(|_| several())?;
            let udim = super::TileGrid::udim(c, r);
            if *tile_of.entry(*img).or_insert(udim) != udim
                || *image_of.entry(udim).or_insert(*img) != *img
            {
                return Err(several());
            }
        }
    }
    if image_of.keys().all(|&u| u == 1001) {
        return Err(several());
    }
    Ok(TexturePlan::Tiles(image_of.into_iter().collect()))
}

fn parse_seam_extras(raw: &str) -> Option<(usize, Vec<u32>)> {
    let v: serde_json::Value = serde_json::from_str(raw).ok()?;
    let u = v.get("uvtrack")?;
    let n = u.get("source_vertex_count")?.as_u64()? as usize;
    let copies = u
        .get("seam_copies")?
        .as_array()?
        .iter()
        .map(|x| x.as_u64().map(|x| x as u32))
        .collect::<Option<Vec<u32>>>()?;
    Some((n, copies))
}

fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' && i + 2 < b.len() && s.is_char_boundary(i + 3) {
            if let Ok(v) = u8::from_str_radix(&s[i + 1..i + 3], 16) {
                out.push(v);
                i += 3;
                continue;
            }
        }
        out.push(b[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// Where an image's bytes are.
#[derive(Clone)]
enum ImageSource<'a> {
    View(gltf::buffer::View<'a>),
    Uri(&'a str),
}

/// Image `img`'s source, read from the JSON: `gltf::Image::source` unwraps a missing
/// `mimeType` or `uri` (found by fuzzing: a panic), which we do not need anyway (the
/// format is guessed from the bytes).
fn image_source(doc: &gltf::Document, img: usize) -> std::result::Result<ImageSource<'_>, String> {
    let json = doc
        .as_json()
        .images
        .get(img)
        .ok_or_else(|| format!("image {img} does not exist"))?;
    if let Some(v) = &json.buffer_view {
        let view = doc
            .views()
            .nth(v.value())
            .ok_or_else(|| format!("image {img}: buffer view {} does not exist", v.value()))?;
        return Ok(ImageSource::View(view));
    }
    match &json.uri {
        Some(uri) => Ok(ImageSource::Uri(uri)),
        None => Err(format!("image {img} has neither a uri nor a bufferView")),
    }
}

fn load_gltf_image(
    path: &Path,
    base: Option<&Path>,
    index: usize,
    source: ImageSource,
    buffers: &[gltf::buffer::Data],
    opts: &LoadOptions,
) -> Result<(Image, Option<PathBuf>)> {
    match source {
        ImageSource::View(view) => {
            let data = buffers
                .get(view.buffer().index())
                .map(|d| &d.0[..])
                .unwrap_or(&[]);
            let s = view.offset();
            let e = s.saturating_add(view.length());
            if e > data.len() {
                return Err(Error::format(
                    path,
                    format!("image {index}: buffer view out of range"),
                ));
            }
            let img = decode_image_bytes(&data[s..e], opts.max_texture_pixels)
                .map_err(|m| Error::format(path, format!("image {index}: {m}")))?;
            Ok((img, Some(path.to_path_buf())))
        }
        ImageSource::Uri(uri) if uri.starts_with("data:") => {
            let what = format!("image {index}");
            let data = gltf::buffer::Data::from_source(gltf::buffer::Source::Uri(uri), None)
                .map_err(|e| Error::format(path, format!("{what}: bad data URI: {e}")))?;
            let img = decode_image_bytes(&data.0, opts.max_texture_pixels)
                .map_err(|m| Error::format(path, format!("{what}: {m}")))?;
            Ok((img, Some(path.to_path_buf())))
        }
        ImageSource::Uri(uri) => {
            let what = format!("texture (image {index})");
            let p = external_file(path, base, uri, &what)?;
            let img = crate::image::load_with_limit(&p, opts.max_texture_pixels)?;
            Ok((img, Some(p)))
        }
    }
}

/// Every primitive's `POSITION` accessor index is in range. gltf-json's validation indexes
/// the accessors with it unchecked (found by fuzzing: a panic), so this runs first.
fn check_position_indices(root: &gltf::json::Root) -> std::result::Result<(), String> {
    use gltf::json::validation::Checked;
    let n = root.accessors.len();
    for (mi, mesh) in root.meshes.iter().enumerate() {
        for (pi, prim) in mesh.primitives.iter().enumerate() {
            let key = Checked::Valid(gltf::json::mesh::Semantic::Positions);
            if let Some(i) = prim.attributes.get(&key) {
                if i.value() >= n {
                    return Err(format!(
                        "mesh {mi} primitive {pi}: POSITION accessor {} does not exist ({n} accessors)",
                        i.value()
                    ));
                }
            }
        }
    }
    Ok(())
}

/// Checks the GLB container (12-byte header, JSON chunk, optional BIN chunk) before the
/// gltf crate splits it: its splitter subtracts declared lengths without checking them
/// (found by fuzzing: a header length below 12 overflowed).
fn check_glb_container(b: &[u8]) -> std::result::Result<(), String> {
    let u32_at = |o: usize| -> Option<usize> {
        b.get(o..o + 4)
            .map(|w| u32::from_le_bytes([w[0], w[1], w[2], w[3]]) as usize)
    };
    let (Some(version), Some(length)) = (u32_at(4), u32_at(8)) else {
        return Err(format!("truncated GLB header ({} bytes, need 12)", b.len()));
    };
    if version != 2 {
        return Err(format!(
            "GLB version {version}, only version 2 is supported"
        ));
    }
    if length < 20 || length > b.len() {
        return Err(format!(
            "GLB header declares {length} bytes, the file has {} (truncated or corrupt)",
            b.len()
        ));
    }
    let mut at = 12;
    let mut chunk = 0;
    while at < length {
        let (Some(len), Some(ty)) = (u32_at(at), b.get(at + 4..at + 8)) else {
            return Err(format!(
                "GLB chunk {chunk}: truncated chunk header at byte {at}"
            ));
        };
        let end = (at + 8).checked_add(len).filter(|&e| e <= length);
        let Some(end) = end else {
            return Err(format!(
                "GLB chunk {chunk} declares {len} bytes at byte {at}, past the end ({length} bytes)"
            ));
        };
        if chunk == 0 && ty != b"JSON" {
            return Err("GLB: the first chunk is not JSON".into());
        }
        at = end;
        chunk += 1;
    }
    Ok(())
}

/// The buffers of a document: the GLB binary chunk, `data:` URIs, or (with a `base`
/// directory) external regular files; each must hold at least its declared length.
fn load_buffers(
    path: &Path,
    doc: &gltf::Document,
    base: Option<&Path>,
    mut blob: Option<Vec<u8>>,
) -> Result<Vec<gltf::buffer::Data>> {
    let mut out = Vec::with_capacity(doc.buffers().len());
    for b in doc.buffers() {
        let what = format!("buffer {}", b.index());
        let data = match b.source() {
            gltf::buffer::Source::Bin => blob.take().ok_or_else(|| {
                Error::format(
                    path,
                    format!("{what} refers to the binary chunk, which is missing or already used"),
                )
            })?,
            gltf::buffer::Source::Uri(uri) if uri.starts_with("data:") => {
                gltf::buffer::Data::from_source(b.source(), None)
                    .map_err(|e| Error::format(path, format!("{what}: bad data URI: {e}")))?
                    .0
            }
            gltf::buffer::Source::Uri(uri) => {
                fsutil::read(&external_file(path, base, uri, &what)?)?
            }
        };
        if data.len() < b.length() {
            return Err(Error::format(
                path,
                format!(
                    "{what} declares {} bytes but holds {} (truncated?)",
                    b.length(),
                    data.len()
                ),
            ));
        }
        out.push(gltf::buffer::Data(data));
    }
    Ok(out)
}

/// The file an external URI of a glTF names, relative to `base` (the glTF's directory):
/// it must exist and be a regular file (not a device or a directory). Without a base (a
/// file parsed from memory) external references are refused.
fn external_file(path: &Path, base: Option<&Path>, uri: &str, what: &str) -> Result<PathBuf> {
    let Some(base) = base else {
        return Err(Error::format(
            path,
            format!("{what}: external reference {uri:?} in a glTF parsed from memory"),
        ));
    };
    let rel = match uri
        .strip_prefix("file://")
        .or_else(|| uri.strip_prefix("file:"))
    {
        Some(r) => r,
        None if uri.contains(':') => {
            return Err(Error::format(
                path,
                format!("{what}: unsupported URI {uri:?} (need a relative path or data:)"),
            ))
        }
        None => uri,
    };
    let p = base.join(percent_decode(rel));
    match std::fs::metadata(&p) {
        Ok(m) if m.is_file() => Ok(p),
        Ok(_) => Err(Error::format(
            path,
            format!("{what}: {} is not a regular file", p.display()),
        )),
        Err(e) => Err(Error::format(
            path,
            format!(
                "{what}: {} does not exist or cannot be read ({e})",
                p.display()
            ),
        )),
    }
}

type Layouts = &'static [(gltf::accessor::Dimensions, gltf::accessor::DataType)];
const VEC3_F32: Layouts = &[(
    gltf::accessor::Dimensions::Vec3,
    gltf::accessor::DataType::F32,
)];
const VEC2_UV: Layouts = &[
    (
        gltf::accessor::Dimensions::Vec2,
        gltf::accessor::DataType::F32,
    ),
    (
        gltf::accessor::Dimensions::Vec2,
        gltf::accessor::DataType::U8,
    ),
    (
        gltf::accessor::Dimensions::Vec2,
        gltf::accessor::DataType::U16,
    ),
];
const SCALAR_INDEX: Layouts = &[
    (
        gltf::accessor::Dimensions::Scalar,
        gltf::accessor::DataType::U8,
    ),
    (
        gltf::accessor::Dimensions::Scalar,
        gltf::accessor::DataType::U16,
    ),
    (
        gltf::accessor::Dimensions::Scalar,
        gltf::accessor::DataType::U32,
    ),
];

/// Checks that an accessor can be read without surprises: one of the expected layouts,
/// not sparse, at least one element, a stride no smaller than an element, and every
/// element inside its buffer view and the view inside its buffer. Returns its count.
fn check_accessor(
    acc: &gltf::Accessor,
    name: &str,
    layouts: Layouts,
    buffers: &[gltf::buffer::Data],
) -> std::result::Result<usize, String> {
    let what = format!("{name} accessor {}", acc.index());
    if !layouts.contains(&(acc.dimensions(), acc.data_type())) {
        return Err(format!(
            "{what} is {:?} of {:?}, expected one of {:?}",
            acc.dimensions(),
            acc.data_type(),
            layouts
        ));
    }
    if acc.sparse().is_some() {
        return Err(format!("{what} is sparse, which is not supported"));
    }
    let count = acc.count();
    if count == 0 {
        return Err(format!("{what} is empty (count 0)"));
    }
    let view = acc
        .view()
        .ok_or_else(|| format!("{what} has no buffer view"))?;
    let size = acc.size();
    let stride = view.stride().unwrap_or(size);
    if stride < size {
        return Err(format!(
            "{what}: byte stride {stride} is smaller than an element ({size} bytes)"
        ));
    }
    let buffer_len = buffers
        .get(view.buffer().index())
        .map(|d| d.0.len())
        .unwrap_or(0);
    let view_end = view.offset().checked_add(view.length());
    if view_end.is_none_or(|e| e > buffer_len) {
        return Err(format!(
            "buffer view {} (offset {}, length {}) lies outside its buffer ({buffer_len} bytes)",
            view.index(),
            view.offset(),
            view.length()
        ));
    }
    let end = stride
        .checked_mul(count - 1)
        .and_then(|x| x.checked_add(size))
        .and_then(|x| x.checked_add(acc.offset()));
    if end.is_none_or(|e| e > view.length()) {
        return Err(format!(
            "{what}: {count} elements at offset {} with stride {stride} do not fit buffer view {} ({} bytes)",
            acc.offset(),
            view.index(),
            view.length()
        ));
    }
    Ok(count)
}

/// Vertices split at attribute seams, as glTF needs one index per vertex.
pub(crate) struct SeamSplit<A> {
    /// Per triangle, the output vertex of each corner.
    pub tris: Vec<[u32; 3]>,
    /// Per input vertex, the attribute of the first corner that uses it (output vertex v).
    pub first: Vec<Option<A>>,
    /// The copies appended after the `n` input vertices: (input vertex, attribute).
    pub copies: Vec<(u32, A)>,
}

/// Splits the `n` vertices of `tris` where corners of one vertex carry different
/// attributes (`attr(face, corner)`: UV index, normal index, ...). A vertex keeps its
/// index for the attribute of the first corner that uses it; every other attribute gets one
/// copy, numbered from `n` on in order of first use.
pub(crate) fn split_seams<A: Copy + Eq + std::hash::Hash>(
    n: usize,
    tris: &[[u32; 3]],
    attr: impl Fn(usize, usize) -> A,
) -> SeamSplit<A> {
    let mut first: Vec<Option<A>> = vec![None; n];
    let mut map: HashMap<(u32, A), u32> = HashMap::new();
    let mut copies: Vec<(u32, A)> = Vec::new();
    let mut out: Vec<[u32; 3]> = Vec::with_capacity(tris.len());
    for (f, t) in tris.iter().enumerate() {
        let mut o = [0u32; 3];
        for k in 0..3 {
            let a = attr(f, k);
            let key = (t[k], a);
            o[k] = match first[t[k] as usize] {
                None => {
                    first[t[k] as usize] = Some(a);
                    map.insert(key, t[k]);
                    t[k]
                }
                Some(_) => *map.entry(key).or_insert_with(|| {
                    copies.push(key);
                    (n + copies.len() - 1) as u32
                }),
            };
        }
        out.push(o);
    }
    SeamSplit {
        tris: out,
        first,
        copies,
    }
}

/// Writes `scan` as a binary glTF (.glb) with its texture (if any) embedded as PNG,
/// atomically; refuses to overwrite the scan's inputs. Vertices are split at UV (and
/// normal) seams; see the [module docs](self) for the layout and the `extras` mapping.
pub fn write_glb(scan: &Scan, path: &Path) -> Result<()> {
    ensure_not_scan_input(scan, &[path])?;
    let n = scan.positions().len();
    let has_n = !scan.normal_tris().is_empty();
    let split = split_seams(n, scan.tris(), |f, k| {
        let nt = if has_n { scan.normal_tris()[f][k] } else { 0 };
        (scan.uv_tris()[f][k], nt)
    });
    let (out_tris, first, copies) = (split.tris, split.first, split.copies);
    let total = n + copies.len();
    let mut pos: Vec<[f32; 3]> = Vec::with_capacity(total);
    let mut uv: Vec<[f32; 2]> = Vec::with_capacity(total);
    let mut nor: Vec<[f32; 3]> = Vec::with_capacity(if has_n { total } else { 0 });
    // A packed UDIM texture goes out as a tile set: one primitive per tile (all sharing
    // the vertex buffers), each with its tile's image, the UVs in UDIM space.
    let tiles = tile_groups(scan);
    let file_uv = |t: [f32; 2]| match (&tiles, scan.tile_grid()) {
        (Some(_), Some(g)) => g.file_uv(t),
        _ => t,
    };
    let push =
        |v: u32, t: Option<(u32, u32)>, pos: &mut Vec<_>, uv: &mut Vec<_>, nor: &mut Vec<_>| {
            pos.push(scan.positions()[v as usize]);
            let (ti, ni) = t.unwrap_or((u32::MAX, u32::MAX));
            let t = file_uv(scan.uvs().get(ti as usize).copied().unwrap_or([0.0, 0.0]));
            uv.push([t[0], 1.0 - t[1]]);
            if has_n {
                nor.push(
                    scan.normals()
                        .get(ni as usize)
                        .copied()
                        .unwrap_or([0.0, 0.0, 1.0]),
                );
            }
        };
    for (v, f) in first.iter().enumerate() {
        push(v as u32, *f, &mut pos, &mut uv, &mut nor);
    }
    for &(v, a) in &copies {
        push(v, Some(a), &mut pos, &mut uv, &mut nor);
    }
    // Per primitive: its triangles and its image's bytes and MIME type.
    let mut groups: Vec<(Vec<u32>, Option<ImageBytes>)> = Vec::new();
    match (scan.texture(), &tiles, scan.tile_grid()) {
        (Some(t), Some(tg), Some(g)) => {
            for (udim, tris) in tg {
                let tile = g.tile_image(t, *udim);
                let file = g
                    .tiles
                    .iter()
                    .find(|x| x.0 == *udim)
                    .and_then(|x| x.1.clone());
                let bytes = match file.and_then(|f| image_file_bytes(&f, &tile)) {
                    Some(x) => x,
                    None => (
                        encode_png(&tile).map_err(|m| Error::format(path, m))?,
                        "image/png",
                    ),
                };
                groups.push((tris.clone(), Some(bytes)));
            }
        }
        (Some(t), _, _) => {
            let bytes = match source_texture_bytes(scan, t) {
                Some(x) => x,
                None => (
                    encode_png(t).map_err(|m| Error::format(path, m))?,
                    "image/png",
                ),
            };
            groups.push(((0..out_tris.len() as u32).collect(), Some(bytes)));
        }
        (None, _, _) => groups.push(((0..out_tris.len() as u32).collect(), None)),
    }

    let mut bin: Vec<u8> = Vec::new();
    let mut views = Vec::new();
    let mut add_view = |bin: &mut Vec<u8>, bytes: &[u8], target: Option<u32>| {
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        let off = bin.len();
        bin.extend_from_slice(bytes);
        let mut v = serde_json::json!({"buffer": 0, "byteOffset": off, "byteLength": bytes.len()});
        if let Some(t) = target {
            v["target"] = t.into();
        }
        views.push(v);
        views.len() - 1
    };
    let f32s =
        |v: &mut dyn Iterator<Item = f32>| -> Vec<u8> { v.flat_map(|x| x.to_le_bytes()).collect() };
    let pv = add_view(
        &mut bin,
        &f32s(&mut pos.iter().flatten().copied()),
        Some(34962),
    );
    let tv = add_view(
        &mut bin,
        &f32s(&mut uv.iter().flatten().copied()),
        Some(34962),
    );
    let nv = if has_n {
        Some(add_view(
            &mut bin,
            &f32s(&mut nor.iter().flatten().copied()),
            Some(34962),
        ))
    } else {
        None
    };
    let mut index_views = Vec::with_capacity(groups.len());
    for (tris, _) in &groups {
        let idx_bytes: Vec<u8> = tris
            .iter()
            .flat_map(|&f| out_tris[f as usize])
            .flat_map(|i| i.to_le_bytes())
            .collect();
        index_views.push((add_view(&mut bin, &idx_bytes, Some(34963)), tris.len() * 3));
    }
    let image_views: Vec<Option<(usize, &'static str)>> = groups
        .iter()
        .map(|(_, img)| img.as_ref().map(|p| (add_view(&mut bin, &p.0, None), p.1)))
        .collect();
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in &pos {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let mut accessors = vec![
        serde_json::json!({"bufferView": pv, "componentType": 5126, "count": total, "type": "VEC3", "min": lo, "max": hi}),
        serde_json::json!({"bufferView": tv, "componentType": 5126, "count": total, "type": "VEC2"}),
    ];
    let mut attributes = serde_json::json!({"POSITION": 0, "TEXCOORD_0": 1});
    if let Some(nv) = nv {
        accessors.push(serde_json::json!({"bufferView": nv, "componentType": 5126, "count": total, "type": "VEC3"}));
        attributes["NORMAL"] = 2.into();
    }
    let mut prims = Vec::with_capacity(groups.len());
    let (mut materials, mut textures, mut images) = (Vec::new(), Vec::new(), Vec::new());
    let tiled = tiles.is_some();
    for (k, &(iv, count)) in index_views.iter().enumerate() {
        accessors.push(serde_json::json!({"bufferView": iv, "componentType": 5125, "count": count, "type": "SCALAR"}));
        let mut prim = serde_json::json!({"attributes": attributes, "indices": accessors.len() - 1, "mode": 4});
        if let Some((imv, mime)) = image_views[k] {
            prim["material"] = materials.len().into();
            let name = match &tiles {
                Some(tg) => format!("tile {}", tg[k].0),
                None => "texture".to_string(),
            };
            materials.push(serde_json::json!({
                "name": name,
                "pbrMetallicRoughness": {"baseColorTexture": {"index": textures.len()}, "metallicFactor": 0.0, "roughnessFactor": 1.0}
            }));
            textures.push(serde_json::json!({"sampler": 0, "source": images.len()}));
            images.push(serde_json::json!({"bufferView": imv, "mimeType": mime}));
        }
        prims.push(prim);
    }
    let mut root = serde_json::json!({
        "asset": {"version": "2.0", "generator": "uvtrack"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "buffers": [{"byteLength": bin.len()}],
        "accessors": accessors,
    });
    if !materials.is_empty() {
        root["materials"] = serde_json::Value::Array(materials);
        // UDIM tiles: texture coordinates beyond [0, 1] wrap into their tile's image.
        root["samplers"] = if tiled {
            serde_json::json!([{"wrapS": 10497, "wrapT": 10497}])
        } else {
            serde_json::json!([{}])
        };
        root["textures"] = serde_json::Value::Array(textures);
        root["images"] = serde_json::Value::Array(images);
    }
    let seam: Vec<u32> = copies.iter().map(|c| c.0).collect();
    root["meshes"] = serde_json::json!([{
        "primitives": prims,
        "extras": {"uvtrack": {"source_vertex_count": n, "seam_copies": seam}}
    }]);
    root["bufferViews"] = serde_json::Value::Array(views);
    let mut json = serde_json::to_vec(&root)
        .map_err(|e| Error::format(path, format!("cannot encode glTF JSON: {e}")))?;
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    let total_len = 12 + 8 + json.len() + 8 + bin.len();
    if total_len > u32::MAX as usize {
        return Err(Error::format(path, "glb would exceed 4 GiB"));
    }
    fsutil::write_atomic(path, |w| {
        let io = |e| Error::io(path, e);
        w.write_all(b"glTF").map_err(io)?;
        w.write_all(&2u32.to_le_bytes()).map_err(io)?;
        w.write_all(&(total_len as u32).to_le_bytes()).map_err(io)?;
        w.write_all(&(json.len() as u32).to_le_bytes())
            .map_err(io)?;
        w.write_all(&0x4E4F_534Au32.to_le_bytes()).map_err(io)?;
        w.write_all(&json).map_err(io)?;
        w.write_all(&(bin.len() as u32).to_le_bytes()).map_err(io)?;
        w.write_all(&0x004E_4942u32.to_le_bytes()).map_err(io)?;
        w.write_all(&bin).map_err(io)?;
        Ok(())
    })
}

/// For a scan with a packed UDIM texture whose every UV triangle lies in a tile of its
/// grid: per tile used (ascending UDIM number) its triangles. `None` otherwise.
fn tile_groups(scan: &Scan) -> Option<Vec<(u32, Vec<u32>)>> {
    let g = scan.tile_grid()?;
    scan.texture()?;
    let file = scan.file_uvs();
    let mut by: std::collections::BTreeMap<u32, Vec<u32>> = Default::default();
    for (f, t) in scan.uv_tris().iter().enumerate() {
        let (c, r) = super::udim_cell(&file, *t).ok()?;
        if c >= g.columns || r >= g.rows {
            return None;
        }
        by.entry(super::TileGrid::udim(c, r))
            .or_default()
            .push(f as u32);
    }
    Some(by.into_iter().collect())
}

/// An encoded image and its MIME type.
type ImageBytes = (Vec<u8>, &'static str);

/// The bytes of an image file, with their MIME type, when it is a PNG or JPEG of `img`'s
/// size.
fn image_file_bytes(p: &Path, img: &crate::image::Image) -> Option<ImageBytes> {
    let bytes = std::fs::read(p).ok()?;
    let mime = if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        "image/jpeg"
    } else if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        "image/png"
    } else {
        return None;
    };
    let dims = image::ImageReader::new(std::io::Cursor::new(&bytes))
        .with_guessed_format()
        .ok()?
        .into_dimensions()
        .ok()?;
    (dims == (img.width as u32, img.height as u32)).then_some((bytes, mime))
}

/// The bytes of the file the scan's texture was read from, with their MIME type, when it is
/// a PNG or JPEG file of the texture's size: embedded as they are, a JPEG stays a JPEG
/// (a tenth of the size of the same texture re-encoded as PNG) and nothing is re-compressed.
fn source_texture_bytes(scan: &Scan, tex: &crate::image::Image) -> Option<ImageBytes> {
    image_file_bytes(scan.texture_path()?, tex)
}
