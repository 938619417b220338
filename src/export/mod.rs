//! Corresponded sequences out: one binary glTF with a morph target per frame and an
//! animation of the morph weights, or a NumPy `(T, V, 3)` array.
//!
//! glTF layout ([`write_sequence_glb`]): one node, one mesh, one triangle primitive. Its
//! base attributes are the base mesh (the reference): `POSITION`, `NORMAL` (area-weighted
//! vertex normals), `TEXCOORD_0` (V flipped to glTF's top-left origin:
//! `v_gltf = 1 − v_uv`), `indices`. glTF has one texture coordinate per vertex, so a vertex
//! with several UVs (on a seam) is split exactly as [`crate::mesh::write_glb`] splits it:
//! the first `N` glTF vertices are the mesh's `N` vertices, the seam copies follow, and the
//! mesh `extras` record the copies' original indices. Morph target `i` holds frame `i`'s
//! displacements from the base (`POSITION`) and normal changes (`NORMAL`) for every glTF
//! vertex, copies included, so a copy moves with its original. The mesh's `weights` show
//! frame 0; one animation (`"sequence"`) keys the weights at `t = i / fps`, frame `i` having
//! weight 1 and the others 0 (STEP: frames shown as captured; LINEAR: blended between
//! keys). `extras.targetNames` names the frames (Blender's shape-key names). The base's
//! texture is embedded as its original PNG/JPEG bytes (or re-encoded as PNG).

use crate::error::{Error, Result};
use crate::fsutil;
use crate::mesh::Scan;
use crate::model::npz::{write_npy, NpyArray, NpyData};
use crate::model::render::vertex_normals;
use std::io::Write;
use std::path::Path;

/// Interpolation of the morph weights between keyframes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum Interpolation {
    /// Each frame held until the next (the frames exactly as captured).
    Step,
    /// Weights blended linearly between consecutive frames.
    Linear,
}

/// Settings of [`write_sequence_glb`].
#[derive(Clone, Copy, Debug)]
pub struct GlbOptions {
    /// Frames per second (default 30).
    pub fps: f64,
    pub interpolation: Interpolation,
}

impl Default for GlbOptions {
    fn default() -> Self {
        GlbOptions {
            fps: 30.0,
            interpolation: Interpolation::Step,
        }
    }
}

/// One frame: a name and positions in the base mesh's vertex order.
#[derive(Clone, Debug)]
pub struct Frame {
    pub name: String,
    pub positions: Vec<[f32; 3]>,
}

/// What [`write_sequence_glb`] wrote.
#[derive(Clone, Debug)]
pub struct GlbStats {
    /// glTF vertices (mesh vertices plus seam copies).
    pub vertices: usize,
    pub seam_copies: usize,
    pub frames: usize,
    pub bytes: usize,
    pub duration_s: f64,
    pub texture: Option<&'static str>,
}

fn f64s(p: &[[f32; 3]]) -> Vec<[f64; 3]> {
    p.iter()
        .map(|q| [q[0] as f64, q[1] as f64, q[2] as f64])
        .collect()
}

fn bounds(v: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in v {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if v.is_empty() {
        return ([0.0; 3], [0.0; 3]);
    }
    (lo, hi)
}

/// The texture bytes to embed and their MIME type: the original file when it is a PNG or
/// JPEG, else the decoded texture re-encoded as PNG.
fn texture_bytes(base: &Scan, path: &Path) -> Result<Option<(Vec<u8>, &'static str)>> {
    let Some(tex) = base.texture() else {
        return Ok(None);
    };
    if let Some(tp) = base.texture_path() {
        let ext = tp
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        let mime = match ext.as_str() {
            "png" => Some("image/png"),
            "jpg" | "jpeg" => Some("image/jpeg"),
            _ => None,
        };
        if let Some(mime) = mime {
            if let Ok(b) = std::fs::read(tp) {
                let png_magic = b.starts_with(b"\x89PNG");
                let jpg_magic = b.starts_with(&[0xFF, 0xD8]);
                if (mime == "image/png" && png_magic) || (mime == "image/jpeg" && jpg_magic) {
                    return Ok(Some((b, mime)));
                }
            }
        }
    }
    let png = crate::mesh::encode_png(tex).map_err(|m| Error::format(path, m))?;
    Ok(Some((png, "image/png")))
}

/// Writes `frames` (each in `base`'s vertex order) as one binary glTF, atomically; see the
/// [module docs](self) for the layout.
///
/// Errors: no frames, a frame with another vertex count, non-finite positions, fps not
/// positive, a file over 4 GiB.
pub fn write_sequence_glb(
    base: &Scan,
    frames: &[Frame],
    opts: &GlbOptions,
    path: &Path,
) -> Result<GlbStats> {
    let n = base.positions().len();
    if frames.is_empty() {
        return Err(Error::invalid("export: no frames"));
    }
    if !(opts.fps > 0.0 && opts.fps.is_finite()) {
        return Err(Error::invalid(format!(
            "--fps {} must be positive",
            opts.fps
        )));
    }
    for f in frames {
        if f.positions.len() != n {
            return Err(Error::invalid(format!(
                "frame {} has {} vertices, the base mesh {n}",
                f.name,
                f.positions.len()
            )));
        }
        if let Some(v) = f
            .positions
            .iter()
            .position(|p| p.iter().any(|c| !c.is_finite()))
        {
            return Err(Error::invalid(format!(
                "frame {}: vertex {v} is not finite",
                f.name
            )));
        }
    }
    // seam split: (vertex, uv) → glTF vertex; first N are the mesh's vertices
    let split = crate::mesh::split_seams(n, base.tris(), |f, k| base.uv_tris()[f][k]);
    let (first_uv, copies) = (split.first, split.copies);
    let out_tris: Vec<u32> = split.tris.into_iter().flatten().collect();
    let source: Vec<u32> = (0..n as u32).chain(copies.iter().map(|c| c.0)).collect();
    let total = source.len();
    let uv_of = |i: usize| -> [f32; 2] {
        let ti = if i < n {
            first_uv[i]
        } else {
            Some(copies[i - n].1)
        };
        let t = ti
            .and_then(|t| base.uvs().get(t as usize).copied())
            .unwrap_or([0.0, 0.0]);
        [t[0], 1.0 - t[1]]
    };
    let expand =
        |v: &[[f32; 3]]| -> Vec<[f32; 3]> { source.iter().map(|&s| v[s as usize]).collect() };
    let normals_of = |p: &[[f32; 3]]| -> Vec<[f32; 3]> {
        vertex_normals(&f64s(p), base.tris())
            .iter()
            .map(|q| [q[0] as f32, q[1] as f32, q[2] as f32])
            .collect()
    };
    let base_pos = expand(base.positions());
    let base_nrm = expand(&normals_of(base.positions()));
    let uvs: Vec<[f32; 2]> = (0..total).map(uv_of).collect();
    let tex = texture_bytes(base, path)?;

    let mut bin: Vec<u8> = Vec::new();
    let mut views: Vec<serde_json::Value> = Vec::new();
    let mut accessors: Vec<serde_json::Value> = Vec::new();
    let mut add_view = |bin: &mut Vec<u8>, bytes: &[u8], target: Option<u32>| -> usize {
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        let mut v =
            serde_json::json!({"buffer": 0, "byteOffset": bin.len(), "byteLength": bytes.len()});
        if let Some(t) = target {
            v["target"] = t.into();
        }
        bin.extend_from_slice(bytes);
        views.push(v);
        views.len() - 1
    };
    let vec3_bytes =
        |v: &[[f32; 3]]| -> Vec<u8> { v.iter().flatten().flat_map(|x| x.to_le_bytes()).collect() };
    const ARRAY_BUFFER: u32 = 34962;
    const ELEMENT_ARRAY_BUFFER: u32 = 34963;
    const FLOAT: u32 = 5126;
    const UNSIGNED_INT: u32 = 5125;
    let mut add_vec3 = |bin: &mut Vec<u8>, v: &[[f32; 3]], with_bounds: bool| -> usize {
        let view = add_view(bin, &vec3_bytes(v), Some(ARRAY_BUFFER));
        let mut a = serde_json::json!({"bufferView": view, "componentType": FLOAT, "count": v.len(), "type": "VEC3"});
        if with_bounds {
            let (lo, hi) = bounds(v);
            a["min"] = serde_json::json!(lo);
            a["max"] = serde_json::json!(hi);
        }
        accessors.push(a);
        accessors.len() - 1
    };
    let pos_acc = add_vec3(&mut bin, &base_pos, true);
    let nrm_acc = add_vec3(&mut bin, &base_nrm, false);
    let mut targets = Vec::with_capacity(frames.len());
    for f in frames {
        let p = expand(&f.positions);
        let nr = expand(&normals_of(&f.positions));
        let dp: Vec<[f32; 3]> = p
            .iter()
            .zip(&base_pos)
            .map(|(a, b)| [a[0] - b[0], a[1] - b[1], a[2] - b[2]])
            .collect();
        let dn: Vec<[f32; 3]> = nr
            .iter()
            .zip(&base_nrm)
            .map(|(a, b)| [a[0] - b[0], a[1] - b[1], a[2] - b[2]])
            .collect();
        let pa = add_vec3(&mut bin, &dp, true);
        let na = add_vec3(&mut bin, &dn, false);
        targets.push(serde_json::json!({"POSITION": pa, "NORMAL": na}));
    }
    let uv_view = add_view(
        &mut bin,
        &uvs.iter()
            .flatten()
            .flat_map(|x| x.to_le_bytes())
            .collect::<Vec<u8>>(),
        Some(ARRAY_BUFFER),
    );
    accessors.push(serde_json::json!({"bufferView": uv_view, "componentType": FLOAT, "count": total, "type": "VEC2"}));
    let uv_acc = accessors.len() - 1;
    let idx_view = add_view(
        &mut bin,
        &out_tris
            .iter()
            .flat_map(|i| i.to_le_bytes())
            .collect::<Vec<u8>>(),
        Some(ELEMENT_ARRAY_BUFFER),
    );
    accessors.push(serde_json::json!({"bufferView": idx_view, "componentType": UNSIGNED_INT, "count": out_tris.len(), "type": "SCALAR"}));
    let idx_acc = accessors.len() - 1;
    // animation: times and weights
    let t_count = frames.len();
    let times: Vec<f32> = (0..t_count).map(|i| (i as f64 / opts.fps) as f32).collect();
    let time_view = add_view(
        &mut bin,
        &times
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect::<Vec<u8>>(),
        None,
    );
    accessors.push(serde_json::json!({"bufferView": time_view, "componentType": FLOAT, "count": t_count, "type": "SCALAR",
        "min": [times[0]], "max": [times[t_count - 1]]}));
    let time_acc = accessors.len() - 1;
    let mut weights = vec![0.0f32; t_count * t_count];
    for i in 0..t_count {
        weights[i * t_count + i] = 1.0;
    }
    let w_view = add_view(
        &mut bin,
        &weights
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect::<Vec<u8>>(),
        None,
    );
    accessors.push(serde_json::json!({"bufferView": w_view, "componentType": FLOAT, "count": t_count * t_count, "type": "SCALAR"}));
    let w_acc = accessors.len() - 1;
    let image_view = tex.as_ref().map(|(b, _)| add_view(&mut bin, b, None));
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }

    let mut initial = vec![0.0f32; t_count];
    initial[0] = 1.0;
    let mut prim = serde_json::json!({
        "attributes": {"POSITION": pos_acc, "NORMAL": nrm_acc, "TEXCOORD_0": uv_acc},
        "indices": idx_acc,
        "mode": 4,
        "targets": targets,
    });
    let names: Vec<&str> = frames.iter().map(|f| f.name.as_str()).collect();
    let seam: Vec<u32> = copies.iter().map(|c| c.0).collect();
    let mut root = serde_json::json!({
        "asset": {"version": "2.0", "generator": "uvtrack export"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "sequence"}],
        "meshes": [{
            "name": "sequence",
            "primitives": [],
            "weights": initial,
            "extras": {"targetNames": names, "uvtrack": {"source_vertex_count": n, "seam_copies": seam}},
        }],
        "animations": [{
            "name": "sequence",
            "samplers": [{"input": time_acc, "output": w_acc, "interpolation": match opts.interpolation {
                Interpolation::Step => "STEP",
                Interpolation::Linear => "LINEAR",
            }}],
            "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
        }],
        "buffers": [{"byteLength": bin.len()}],
    });
    if let (Some(view), Some((_, mime))) = (image_view, &tex) {
        prim["material"] = 0.into();
        root["materials"] = serde_json::json!([{
            "name": "texture",
            "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "metallicFactor": 0.0, "roughnessFactor": 1.0},
        }]);
        root["samplers"] = serde_json::json!([{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}]);
        root["textures"] = serde_json::json!([{"sampler": 0, "source": 0}]);
        root["images"] = serde_json::json!([{"bufferView": view, "mimeType": mime}]);
    }
    root["meshes"][0]["primitives"] = serde_json::json!([prim]);
    root["accessors"] = serde_json::Value::Array(accessors);
    root["bufferViews"] = serde_json::Value::Array(views);
    let mut json = serde_json::to_vec(&root)
        .map_err(|e| Error::format(path, format!("cannot encode glTF JSON: {e}")))?;
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    let total_len = 12 + 8 + json.len() + 8 + bin.len();
    if total_len > u32::MAX as usize {
        return Err(Error::format(
            path,
            "the glb would exceed 4 GiB: export fewer frames",
        ));
    }
    fsutil::write_atomic(path, |w| {
        let io = |e| Error::io(path, e);
        w.write_all(b"glTF").map_err(io)?;
        w.write_all(&2u32.to_le_bytes()).map_err(io)?;
        w.write_all(&(total_len as u32).to_le_bytes()).map_err(io)?;
        w.write_all(&(json.len() as u32).to_le_bytes())
            .map_err(io)?;
        w.write_all(b"JSON").map_err(io)?;
        w.write_all(&json).map_err(io)?;
        w.write_all(&(bin.len() as u32).to_le_bytes()).map_err(io)?;
        w.write_all(b"BIN\0").map_err(io)?;
        w.write_all(&bin).map_err(io)
    })?;
    Ok(GlbStats {
        vertices: total,
        seam_copies: copies.len(),
        frames: t_count,
        bytes: total_len,
        duration_s: (t_count.saturating_sub(1)) as f64 / opts.fps,
        texture: tex.map(|t| t.1),
    })
}

/// Writes the frames as a `(T, V, 3)` little-endian float32 `.npy` array, atomically.
pub fn write_sequence_npy(frames: &[Frame], path: &Path) -> Result<()> {
    let Some(f0) = frames.first() else {
        return Err(Error::invalid("export: no frames"));
    };
    let v = f0.positions.len();
    if let Some(f) = frames.iter().find(|f| f.positions.len() != v) {
        return Err(Error::invalid(format!(
            "frame {} has {} vertices, frame {} has {v}",
            f.name,
            f.positions.len(),
            f0.name
        )));
    }
    let mut data = Vec::with_capacity(frames.len() * v * 3);
    for f in frames {
        data.extend_from_slice(f.positions.as_flattened());
    }
    write_npy(
        path,
        &NpyArray::new(&[frames.len(), v, 3], NpyData::F32(data))?,
    )
}
