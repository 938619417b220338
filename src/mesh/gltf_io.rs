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
//! material groups do not survive a glb round trip.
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
/// primitives with different base-colour textures, missing buffers or images.
pub fn read_gltf(path: &Path, opts: &LoadOptions) -> Result<Scan> {
    let bytes = fsutil::read(path)?;
    let gltf = gltf::Gltf::from_slice(&bytes)
        .map_err(|e| Error::format(path, format!("not a valid glTF file: {e}")))?;
    let base = path.parent().unwrap_or(Path::new("."));
    let buffers = gltf::import_buffers(&gltf.document, Some(base), gltf.blob.clone())
        .map_err(|e| Error::format(path, format!("cannot load glTF buffers: {e}")))?;
    let doc = &gltf.document;

    let mut parts = ScanParts {
        source: Some(path.to_path_buf()),
        ..Default::default()
    };
    let mut image_of: Option<(usize, String)> = None;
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
    let mut depth_guard = 0usize;
    while let Some((node, parent)) = stack.pop() {
        depth_guard += 1;
        if depth_guard > 1_000_000 {
            return Err(Error::format(path, "node hierarchy too large or cyclic"));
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
                let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
                let base_v = parts.positions.len() as u32;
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
                parts.positions.extend(pos.iter().map(|p| {
                    let w = world * Vector4::new(p[0], p[1], p[2], 1.0);
                    [w.x, w.y, w.z]
                }));
                parts.uvs.extend(uv.iter().map(|t| [t[0], 1.0 - t[1]]));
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
                    match &image_of {
                        Some((i, other)) if *i != img => {
                            return Err(Error::format(
                                path,
                                format!(
                                    "primitives use several base-colour textures, only one is supported: {other} (image {i}), {mat} (image {img})"
                                ),
                            ))
                        }
                        _ => image_of = Some((img, mat)),
                    }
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
    parts.uv_tris = parts.tris.clone();
    if all_have_normals && parts.normals.len() == parts.positions.len() {
        parts.normal_tris = parts.tris.clone();
    } else {
        parts.normals.clear();
    }
    if let Some((n, copies)) = seam_info {
        if n + copies.len() == parts.positions.len() && copies.iter().all(|&c| (c as usize) < n) {
            parts.source_vertex = Some((0..n as u32).chain(copies).collect());
        }
    }
    if let Some((img, _)) = image_of {
        if opts.wants_texture() && opts.texture_override.is_none() {
            let image = doc
                .images()
                .nth(img)
                .ok_or_else(|| Error::format(path, format!("image {img} does not exist")))?;
            let (tex, tex_path) = load_gltf_image(path, base, &image, &buffers, opts)?;
            parts.texture = Some(tex);
            parts.texture_path = tex_path;
        } else if let gltf::image::Source::Uri { uri, .. } = doc
            .images()
            .nth(img)
            .map(|i| i.source())
            .unwrap_or(gltf::image::Source::Uri {
                uri: "",
                mime_type: None,
            })
        {
            if !uri.is_empty() && !uri.starts_with("data:") {
                parts.texture_path = Some(base.join(percent_decode(uri)));
            }
        }
    }
    Scan::new(parts)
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

fn load_gltf_image(
    path: &Path,
    base: &Path,
    image: &gltf::Image,
    buffers: &[gltf::buffer::Data],
    opts: &LoadOptions,
) -> Result<(Image, Option<PathBuf>)> {
    match image.source() {
        gltf::image::Source::View { view, .. } => {
            let data = buffers
                .get(view.buffer().index())
                .map(|d| &d.0[..])
                .unwrap_or(&[]);
            let (s, e) = (view.offset(), view.offset() + view.length());
            if e > data.len() {
                return Err(Error::format(
                    path,
                    format!("image {}: buffer view out of range", image.index()),
                ));
            }
            let img = decode_image_bytes(&data[s..e], opts.max_texture_pixels)
                .map_err(|m| Error::format(path, format!("image {}: {m}", image.index())))?;
            Ok((img, Some(path.to_path_buf())))
        }
        gltf::image::Source::Uri { uri, .. } if uri.starts_with("data:") => {
            let data = gltf::image::Data::from_source(image.source(), Some(base), buffers)
                .map_err(|e| Error::format(path, format!("image {}: {e}", image.index())))?;
            let (w, h) = (data.width as usize, data.height as usize);
            let ch = data.pixels.len() / (w * h).max(1);
            if w == 0 || h == 0 || ch == 0 || data.pixels.len() != w * h * ch || ch > 4 {
                return Err(Error::format(
                    path,
                    format!("image {}: unsupported pixel format", image.index()),
                ));
            }
            let n = w * h;
            let out_ch = if ch < 3 { 1 } else { 3 };
            let mut out = vec![0.0f32; n * out_ch];
            for i in 0..n {
                for c in 0..out_ch {
                    out[c * n + i] = data.pixels[i * ch + c] as f32 / 255.0;
                }
            }
            Ok((
                Image::from_planes(w, h, out_ch, out),
                Some(path.to_path_buf()),
            ))
        }
        gltf::image::Source::Uri { uri, .. } => {
            let p = base.join(percent_decode(uri));
            if !p.is_file() {
                return Err(Error::format(
                    path,
                    format!(
                        "texture {} (image {}) does not exist",
                        p.display(),
                        image.index()
                    ),
                ));
            }
            let img = crate::image::load_with_limit(&p, opts.max_texture_pixels)?;
            Ok((img, Some(p)))
        }
    }
}

/// Writes `scan` as a binary glTF (.glb) with its texture (if any) embedded as PNG,
/// atomically; refuses to overwrite the scan's inputs. Vertices are split at UV (and
/// normal) seams; see the [module docs](self) for the layout and the `extras` mapping.
pub fn write_glb(scan: &Scan, path: &Path) -> Result<()> {
    ensure_not_scan_input(scan, &[path])?;
    let n = scan.positions().len();
    let has_n = !scan.normal_tris().is_empty();
    // key: (vertex, uv, normal) → output vertex.
    let mut first: Vec<Option<(u32, u32)>> = vec![None; n];
    let mut map: HashMap<(u32, u32, u32), u32> = HashMap::new();
    let mut copies: Vec<(u32, u32, u32)> = Vec::new();
    let mut out_tris: Vec<[u32; 3]> = Vec::with_capacity(scan.tris().len());
    for (f, (t, u)) in scan.tris().iter().zip(scan.uv_tris()).enumerate() {
        let nt = if has_n { scan.normal_tris()[f] } else { [0; 3] };
        let mut o = [0u32; 3];
        for k in 0..3 {
            let key = (t[k], u[k], nt[k]);
            o[k] = match first[t[k] as usize] {
                None => {
                    first[t[k] as usize] = Some((u[k], nt[k]));
                    map.insert(key, t[k]);
                    t[k]
                }
                Some(_) => *map.entry(key).or_insert_with(|| {
                    copies.push(key);
                    (n + copies.len() - 1) as u32
                }),
            };
        }
        out_tris.push(o);
    }
    let total = n + copies.len();
    let mut pos: Vec<[f32; 3]> = Vec::with_capacity(total);
    let mut uv: Vec<[f32; 2]> = Vec::with_capacity(total);
    let mut nor: Vec<[f32; 3]> = Vec::with_capacity(if has_n { total } else { 0 });
    let push =
        |v: u32, t: Option<(u32, u32)>, pos: &mut Vec<_>, uv: &mut Vec<_>, nor: &mut Vec<_>| {
            pos.push(scan.positions()[v as usize]);
            let (ti, ni) = t.unwrap_or((u32::MAX, u32::MAX));
            let t = scan.uvs().get(ti as usize).copied().unwrap_or([0.0, 0.0]);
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
    for &(v, t, nn) in &copies {
        push(v, Some((t, nn)), &mut pos, &mut uv, &mut nor);
    }
    let png = match scan.texture() {
        Some(t) => Some(match source_texture_bytes(scan, t) {
            Some(x) => x,
            None => (
                encode_png(t).map_err(|m| Error::format(path, m))?,
                "image/png",
            ),
        }),
        None => None,
    };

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
    let idx_bytes: Vec<u8> = out_tris
        .iter()
        .flatten()
        .flat_map(|i| i.to_le_bytes())
        .collect();
    let iv = add_view(&mut bin, &idx_bytes, Some(34963));
    let imv = png.as_ref().map(|p| add_view(&mut bin, &p.0, None));
    let mime = png.as_ref().map_or("image/png", |p| p.1);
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
        serde_json::json!({"bufferView": iv, "componentType": 5125, "count": out_tris.len() * 3, "type": "SCALAR"}),
    ];
    let mut attributes = serde_json::json!({"POSITION": 0, "TEXCOORD_0": 1});
    if let Some(nv) = nv {
        accessors.push(serde_json::json!({"bufferView": nv, "componentType": 5126, "count": total, "type": "VEC3"}));
        attributes["NORMAL"] = 3.into();
    }
    let mut prim = serde_json::json!({"attributes": attributes, "indices": 2, "mode": 4});
    let mut root = serde_json::json!({
        "asset": {"version": "2.0", "generator": "uvtrack"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "buffers": [{"byteLength": bin.len()}],
        "accessors": accessors,
    });
    if let Some(imv) = imv {
        prim["material"] = 0.into();
        root["materials"] = serde_json::json!([{
            "name": "texture",
            "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "metallicFactor": 0.0, "roughnessFactor": 1.0}
        }]);
        root["samplers"] = serde_json::json!([{}]);
        root["textures"] = serde_json::json!([{"sampler": 0, "source": 0}]);
        root["images"] = serde_json::json!([{"bufferView": imv, "mimeType": mime}]);
    }
    let seam: Vec<u32> = copies.iter().map(|c| c.0).collect();
    root["meshes"] = serde_json::json!([{
        "primitives": [prim],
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

/// The bytes of the file the scan's texture was read from, with their MIME type, when it is
/// a PNG or JPEG file of the texture's size: embedded as they are, a JPEG stays a JPEG
/// (a tenth of the size of the same texture re-encoded as PNG) and nothing is re-compressed.
fn source_texture_bytes(scan: &Scan, tex: &crate::image::Image) -> Option<(Vec<u8>, &'static str)> {
    let p = scan.texture_path()?;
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
    (dims == (tex.width as u32, tex.height as u32)).then_some((bytes, mime))
}
