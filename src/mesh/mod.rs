//! Textured scans: a triangle mesh in `world` space with per-corner `uv` coordinates and
//! one base-colour texture. Read from OBJ (+ MTL + image) or glTF 2.0 (.gltf/.glb), written
//! as OBJ + MTL + PNG or as a binary glTF with the PNG embedded.
//!
//! A [`Scan`] is only built through [`Scan::new`], which validates it (indices in range,
//! finite values, at least one triangle), so the rest of the crate can trust its contents.
//!
//! Vertex order is the file's: vertex `i` of a scan read from OBJ is the `i`-th `v` line;
//! read from glTF it is vertex `i` of the (single) mesh's vertex buffers, primitives
//! concatenated in order. Quads and larger polygons are fan-triangulated from their first
//! corner (`(0,1,2), (0,2,3), …`).

mod gltf_io;
mod obj;

pub(crate) use gltf_io::split_seams;
pub use gltf_io::{parse_gltf, read_gltf, write_glb};
pub use obj::{parse_mtl, parse_obj, read_obj, write_obj, write_obj_with_texture_ref};

/// Meshes with more vertices (or texture coordinates, normals or triangles) than this are
/// refused unless the caller raises the limit (`--max-vertices`): 20 million, several
/// times the densest face scans, and about 2 GB of working memory in registration.
pub const DEFAULT_MAX_VERTICES: u64 = 20_000_000;

/// The error for a mesh above the vertex limit: names what, the count (when known), the
/// limit and the flag.
pub(crate) fn too_many(what: &str, count: Option<u64>, limit: u64) -> String {
    match count {
        Some(n) => format!("{n} {what}, above the limit of {limit} (raise it with --max-vertices)"),
        None => format!("more than {limit} {what}, the limit (raise it with --max-vertices)"),
    }
}

use crate::error::{Error, Result};
use crate::image::Image;
use std::path::{Path, PathBuf};

/// The parts of a scan, before validation. Indices are zero-based.
#[derive(Clone, Debug, Default)]
pub struct ScanParts {
    /// Vertex positions, `world` space.
    pub positions: Vec<[f32; 3]>,
    /// Triangles, indices into `positions`.
    pub tris: Vec<[u32; 3]>,
    /// Texture coordinates, `uv` space (0..1, V up as in OBJ; tiles beyond 0..1 allowed).
    pub uvs: Vec<[f32; 2]>,
    /// One triangle of indices into `uvs` per triangle of `tris` (same corner order).
    pub uv_tris: Vec<[u32; 3]>,
    /// Normals, `world` space; empty when the file has none.
    pub normals: Vec<[f32; 3]>,
    /// Empty, or one triangle of indices into `normals` per triangle of `tris`.
    pub normal_tris: Vec<[u32; 3]>,
    /// Empty, or per triangle an index into `material_names` (OBJ `usemtl` groups, glTF
    /// primitive materials).
    pub face_material: Vec<u32>,
    /// Material names (OBJ: in order of first use; "" for faces before any `usemtl`).
    pub material_names: Vec<String>,
    /// The base-colour texture, when loaded.
    pub texture: Option<Image>,
    /// Where the base-colour texture comes from (recorded even when not loaded).
    pub texture_path: Option<PathBuf>,
    /// The file the scan was read from.
    pub source: Option<PathBuf>,
    /// For scans whose vertices were split at UV seams (a glb written by [`write_glb`]):
    /// for every vertex, the index of the original vertex it copies. `None` otherwise.
    pub source_vertex: Option<Vec<u32>>,
}

/// A validated textured triangle mesh. See the [module docs](self).
#[derive(Clone, Debug)]
pub struct Scan {
    parts: ScanParts,
    degenerate: usize,
}

impl Scan {
    /// Validates `parts`: at least one triangle, every index in range, one `uv_tris` entry
    /// per triangle, `normal_tris` empty or one per triangle, all positions, uvs and
    /// normals finite. Degenerate triangles (repeated vertex or zero world area) are
    /// counted ([`Scan::degenerate_triangles`]), not rejected, unless every triangle is. The error names the first
    /// offending triangle or vertex.
    pub fn new(parts: ScanParts) -> Result<Scan> {
        validate(&parts).map_err(|m| match &parts.source {
            Some(p) => Error::format(p, m),
            None => Error::invalid(m),
        })?;
        let degenerate = parts
            .tris
            .iter()
            .filter(|t| world_area2(&parts.positions, t) <= 0.0)
            .count();
        if degenerate == parts.tris.len() {
            let m = format!(
                "every one of the {} triangles has zero area (repeated or collinear vertices): no surface",
                degenerate
            );
            return Err(match &parts.source {
                Some(p) => Error::format(p, m),
                None => Error::invalid(m),
            });
        }
        Ok(Scan { parts, degenerate })
    }

    /// Vertex positions, `world` space.
    pub fn positions(&self) -> &[[f32; 3]] {
        &self.parts.positions
    }
    /// Triangles, indices into [`Scan::positions`].
    pub fn tris(&self) -> &[[u32; 3]] {
        &self.parts.tris
    }
    /// Texture coordinates, `uv` space.
    pub fn uvs(&self) -> &[[f32; 2]] {
        &self.parts.uvs
    }
    /// Per-triangle indices into [`Scan::uvs`], one per triangle.
    pub fn uv_tris(&self) -> &[[u32; 3]] {
        &self.parts.uv_tris
    }
    /// Normals (possibly empty).
    pub fn normals(&self) -> &[[f32; 3]] {
        &self.parts.normals
    }
    /// Per-triangle indices into [`Scan::normals`]; empty when the scan has no normals.
    pub fn normal_tris(&self) -> &[[u32; 3]] {
        &self.parts.normal_tris
    }
    /// Per-triangle material index into [`Scan::material_names`]; empty when the file names
    /// no materials.
    pub fn face_materials(&self) -> &[u32] {
        &self.parts.face_material
    }
    /// Material names, see [`ScanParts::material_names`].
    pub fn material_names(&self) -> &[String] {
        &self.parts.material_names
    }
    /// The base-colour texture, when loaded.
    pub fn texture(&self) -> Option<&Image> {
        self.parts.texture.as_ref()
    }
    /// The texture's file, when known.
    pub fn texture_path(&self) -> Option<&Path> {
        self.parts.texture_path.as_deref()
    }
    /// The file the scan was read from.
    pub fn source(&self) -> Option<&Path> {
        self.parts.source.as_deref()
    }
    /// Seam-split mapping, see [`ScanParts::source_vertex`].
    pub fn source_vertex(&self) -> Option<&[u32]> {
        self.parts.source_vertex.as_deref()
    }
    /// Number of triangles with a repeated vertex or zero `world` area.
    pub fn degenerate_triangles(&self) -> usize {
        self.degenerate
    }
    /// Replaces the texture (e.g. after loading one given on the command line).
    pub fn set_texture(&mut self, texture: Option<Image>, path: Option<PathBuf>) {
        self.parts.texture = texture;
        self.parts.texture_path = path;
    }
    /// The parts, for building a modified scan (re-validated by [`Scan::new`]).
    pub fn into_parts(self) -> ScanParts {
        self.parts
    }
}

fn world_area2(p: &[[f32; 3]], t: &[u32; 3]) -> f64 {
    let a = p[t[0] as usize];
    let b = p[t[1] as usize];
    let c = p[t[2] as usize];
    let u = [
        (b[0] - a[0]) as f64,
        (b[1] - a[1]) as f64,
        (b[2] - a[2]) as f64,
    ];
    let v = [
        (c[0] - a[0]) as f64,
        (c[1] - a[1]) as f64,
        (c[2] - a[2]) as f64,
    ];
    let x = [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ];
    (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt()
}

fn validate(p: &ScanParts) -> std::result::Result<(), String> {
    if p.tris.is_empty() {
        return Err("empty mesh: no triangles".into());
    }
    if let Some(i) = p
        .positions
        .iter()
        .position(|v| v.iter().any(|c| !c.is_finite()))
    {
        return Err(format!(
            "vertex {i} has a non-finite position {:?}",
            p.positions[i]
        ));
    }
    if let Some(i) = p.uvs.iter().position(|v| v.iter().any(|c| !c.is_finite())) {
        return Err(format!(
            "texture coordinate {i} is not finite {:?}",
            p.uvs[i]
        ));
    }
    if let Some(i) = p
        .normals
        .iter()
        .position(|v| v.iter().any(|c| !c.is_finite()))
    {
        return Err(format!("normal {i} is not finite {:?}", p.normals[i]));
    }
    check_index("triangle", "vertex", &p.tris, p.positions.len())?;
    if p.uv_tris.len() != p.tris.len() {
        return Err(format!(
            "{} triangles but {} texture-coordinate triangles (need one per triangle)",
            p.tris.len(),
            p.uv_tris.len()
        ));
    }
    check_index("triangle", "texture coordinate", &p.uv_tris, p.uvs.len())?;
    if !p.normal_tris.is_empty() {
        if p.normal_tris.len() != p.tris.len() {
            return Err(format!(
                "{} triangles but {} normal triangles",
                p.tris.len(),
                p.normal_tris.len()
            ));
        }
        check_index("triangle", "normal", &p.normal_tris, p.normals.len())?;
    }
    if !p.face_material.is_empty() {
        if p.face_material.len() != p.tris.len() {
            return Err(format!(
                "{} triangles but {} per-triangle materials",
                p.tris.len(),
                p.face_material.len()
            ));
        }
        let n = p.material_names.len();
        if let Some(f) = p.face_material.iter().position(|&m| m as usize >= n) {
            return Err(format!(
                "triangle {f} has material index {} out of range ({n} materials)",
                p.face_material[f]
            ));
        }
    }
    if let Some(sv) = &p.source_vertex {
        if sv.len() != p.positions.len() {
            return Err(format!(
                "source-vertex map has {} entries for {} vertices",
                sv.len(),
                p.positions.len()
            ));
        }
    }
    if let Some(t) = &p.texture {
        if t.is_empty() || (t.channels != 1 && t.channels != 3) {
            return Err(format!(
                "texture is {}×{} with {} channels (need a non-empty 1- or 3-channel image)",
                t.width, t.height, t.channels
            ));
        }
    }
    Ok(())
}

fn check_index(
    what: &str,
    of: &str,
    tris: &[[u32; 3]],
    n: usize,
) -> std::result::Result<(), String> {
    if let Some((f, t)) = tris
        .iter()
        .enumerate()
        .find(|(_, t)| t.iter().any(|&i| i as usize >= n))
    {
        return Err(format!(
            "{what} {f} has a {of} index out of range ({:?}, there are {n})",
            t
        ));
    }
    Ok(())
}

/// How to load a scan. Defaults: load the texture if the file names one, do not require
/// one, no overrides, the image module's default pixel limit.
#[derive(Clone, Debug)]
pub struct LoadOptions {
    /// Read the texture image (default `true`). When `false`, geometry only: OBJ material
    /// libraries are not opened at all and glTF images are not decoded.
    pub load_texture: bool,
    /// Fail when the scan has no base-colour texture (default `false`). Implies reading it.
    pub require_texture: bool,
    /// Use this MTL file instead of the OBJ's `mtllib` lines (default `None`). Lets an OBJ
    /// without `mtllib` (e.g. `meshes/lee_perry_smith/head.obj`) get its texture.
    pub mtl_override: Option<PathBuf>,
    /// Use this image as the base-colour texture, ignoring materials (default `None`;
    /// not read when `load_texture` and `require_texture` are both `false`).
    pub texture_override: Option<PathBuf>,
    /// Textures above this many pixels are refused (default
    /// [`crate::image::DEFAULT_MAX_PIXELS`]).
    pub max_texture_pixels: u64,
    /// Meshes with more vertices, texture coordinates, normals or triangles than this are
    /// refused while parsing, before the arrays are allocated (default
    /// [`DEFAULT_MAX_VERTICES`]).
    pub max_vertices: u64,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions {
            load_texture: true,
            require_texture: false,
            mtl_override: None,
            texture_override: None,
            max_texture_pixels: crate::image::DEFAULT_MAX_PIXELS,
            max_vertices: DEFAULT_MAX_VERTICES,
        }
    }
}

impl LoadOptions {
    /// Geometry only: no texture read, materials ignored.
    pub fn geometry_only() -> Self {
        LoadOptions {
            load_texture: false,
            ..Default::default()
        }
    }
    pub(crate) fn wants_texture(&self) -> bool {
        self.load_texture || self.require_texture
    }
}

/// Loads a scan from `.obj`, `.gltf` or `.glb` (by extension, case-insensitive).
pub fn load_scan(path: &Path, opts: &LoadOptions) -> Result<Scan> {
    if path.is_dir() {
        return Err(Error::format(path, "is a directory, expected a mesh file"));
    }
    if !path.exists() {
        return Err(Error::io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "mesh file does not exist"),
        ));
    }
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    let mut scan = match ext.as_str() {
        "obj" => read_obj(path, opts)?,
        "gltf" | "glb" => read_gltf(path, opts)?,
        _ => {
            return Err(Error::format(
                path,
                format!("unsupported mesh format {ext:?} (expected .obj, .gltf or .glb)"),
            ))
        }
    };
    if let (Some(t), true) = (&opts.texture_override, opts.wants_texture()) {
        let img = crate::image::load_with_limit(t, opts.max_texture_pixels)?;
        scan.set_texture(Some(img), Some(t.clone()));
    }
    if opts.require_texture && scan.texture().is_none() {
        return Err(Error::format(
            path,
            "has no base-colour texture (no map_Kd / baseColorTexture) and one is required",
        ));
    }
    Ok(scan)
}

/// Writes a scan by extension: `.obj` ([`write_obj`]) or `.glb` ([`write_glb`]).
pub fn save_scan(scan: &Scan, path: &Path) -> Result<()> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "obj" => write_obj(scan, path),
        "glb" => write_glb(scan, path),
        _ => Err(Error::format(
            path,
            format!("cannot write mesh format {ext:?} (expected .obj or .glb)"),
        )),
    }
}

/// Refuses `out` if it is the scan's source or texture.
pub(crate) fn ensure_not_scan_input(scan: &Scan, outs: &[&Path]) -> Result<()> {
    let mut inputs: Vec<&Path> = Vec::new();
    if let Some(s) = scan.source() {
        inputs.push(s);
    }
    if let Some(t) = scan.texture_path() {
        inputs.push(t);
    }
    for o in outs {
        crate::fsutil::ensure_not_input(o, &inputs)?;
    }
    Ok(())
}

/// Decodes an encoded PNG/JPEG held in memory (an embedded glTF texture) through the image
/// loader's checks and pixel limit, as three planes (grey is expanded, alpha dropped).
pub(crate) fn decode_image_bytes(
    bytes: &[u8],
    max_pixels: u64,
) -> std::result::Result<Image, String> {
    let img =
        crate::image::decode(bytes, max_pixels).map_err(|m| format!("embedded image: {m}"))?;
    if img.channels == 3 {
        return Ok(img);
    }
    let grey = img.plane(0).to_vec();
    Ok(Image::from_planes(
        img.width,
        img.height,
        3,
        [grey.clone(), grey.clone(), grey].concat(),
    ))
}

/// Encodes a planar image as 8-bit PNG bytes (grey or RGB).
pub(crate) fn encode_png(img: &Image) -> std::result::Result<Vec<u8>, String> {
    use image::ImageEncoder;
    let n = img.len();
    let to_u8 = |v: f32| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
    let (raw, color) = match img.channels {
        1 => (
            img.plane(0).iter().map(|&v| to_u8(v)).collect::<Vec<u8>>(),
            image::ExtendedColorType::L8,
        ),
        3 => {
            let mut raw = vec![0u8; 3 * n];
            for c in 0..3 {
                for (i, &v) in img.plane(c).iter().enumerate() {
                    raw[i * 3 + c] = to_u8(v);
                }
            }
            (raw, image::ExtendedColorType::Rgb8)
        }
        c => return Err(format!("cannot encode a {c}-channel image as PNG")),
    };
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(&raw, img.width as u32, img.height as u32, color)
        .map_err(|e| format!("cannot encode PNG: {e}"))?;
    Ok(out)
}
