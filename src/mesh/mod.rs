//! Textured scans: a triangle mesh in `world` space with per-corner `uv` coordinates and
//! one base-colour texture. Read from OBJ (+ MTL + image) or glTF 2.0 (.gltf/.glb), written
//! as OBJ + MTL + PNG or as a binary glTF with the PNG embedded.
//!
//! A [`Scan`] is only built through [`Scan::new`], which validates it (indices in range,
//! finite values, at least one triangle), so the rest of the crate can trust its contents.
//!
//! **UDIM texture sets** (an OBJ whose `map_Kd` names `skin.<UDIM>.png`, files
//! `skin.1001.png`, `skin.1002.png`, … in the Blender/Mari convention; a glTF whose
//! primitives' base-colour textures each cover one UDIM tile, as [`write_glb`] writes them):
//! the tiles are packed side by side into the scan's one texture image, in the tile grid's
//! own arrangement (tile 1001 + c + 10 r at column c, row r counted from the bottom), and
//! the scan's [`Scan::uvs`] are mapped into that image ([`TileGrid::packed_uv`]: u / columns,
//! v / rows), so that everything that samples the texture at a UV works unchanged.
//! [`Scan::tile_grid`] records the grid; [`TileGrid::file_uv`] gives back the file's UDIM
//! coordinates, and the writers write tile sets again. Without a texture (geometry-only
//! loads, `texture_override`) the UVs are the file's.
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
    /// The UDIM tile grid of a texture packed from a tile set; `uvs` are then in the packed
    /// texture's space. See the [module docs](self).
    pub tiles: Option<TileGrid>,
}

/// The largest UDIM tile column plus one: UDIM numbers tiles 1001 + u + 10 v, so u spans
/// ten tiles.
pub const UDIM_COLUMNS: u32 = 10;

/// A UDIM tile set packed into one texture: `columns × rows` tiles of `tile_width ×
/// tile_height` pixels each, tile 1001 + c + 10 r at column c and row r (rows counted from
/// the bottom, as v). Tiles of the grid that no file gave are mid grey.
#[derive(Clone, Debug, PartialEq)]
pub struct TileGrid {
    pub columns: u32,
    pub rows: u32,
    pub tile_width: usize,
    pub tile_height: usize,
    /// The tiles read, ascending by UDIM number, with their files (glTF: the image's file,
    /// `None` when embedded).
    pub tiles: Vec<(u32, Option<PathBuf>)>,
}

impl TileGrid {
    /// The UDIM number of tile column `c`, row `r`.
    pub fn udim(c: u32, r: u32) -> u32 {
        1001 + c + UDIM_COLUMNS * r
    }
    /// The tile column and row of a UDIM number (1001 ..= 1000 + 10 rows).
    pub fn cell(udim: u32) -> (u32, u32) {
        let k = udim.saturating_sub(1001);
        (k % UDIM_COLUMNS, k / UDIM_COLUMNS)
    }
    /// The file's (UDIM) texture coordinates of a point of the packed texture.
    pub fn file_uv(&self, uv: [f32; 2]) -> [f32; 2] {
        [uv[0] * self.columns as f32, uv[1] * self.rows as f32]
    }
    /// The packed texture's coordinates of a file (UDIM) texture coordinate.
    pub fn packed_uv(&self, uv: [f32; 2]) -> [f32; 2] {
        [uv[0] / self.columns as f32, uv[1] / self.rows as f32]
    }
    /// The packed image's size.
    pub fn image_size(&self) -> (usize, usize) {
        (
            self.columns as usize * self.tile_width,
            self.rows as usize * self.tile_height,
        )
    }
    /// The pixel offset (left, top) of a tile in the packed image.
    pub fn tile_origin(&self, udim: u32) -> (usize, usize) {
        let (c, r) = Self::cell(udim);
        (
            c as usize * self.tile_width,
            (self.rows - 1 - r) as usize * self.tile_height,
        )
    }
    /// One tile cut out of the packed image `img`.
    pub fn tile_image(&self, img: &Image, udim: u32) -> Image {
        let (x0, y0) = self.tile_origin(udim);
        let (w, h) = (self.tile_width, self.tile_height);
        let mut out = Image::new(w, h, img.channels);
        for c in 0..img.channels {
            for y in 0..h {
                let src = &img.plane(c)[(y0 + y) * img.width + x0..][..w];
                out.plane_mut(c)[y * w..(y + 1) * w].copy_from_slice(src);
            }
        }
        out
    }
}

/// The UDIM tile (column, row) of a UV triangle of the file: the tile of its centroid.
/// Errors for a triangle outside the tile grid (u or v below 0, u beyond 10 tiles).
pub(crate) fn udim_cell(uvs: &[[f32; 2]], t: [u32; 3]) -> std::result::Result<(u32, u32), String> {
    let (mut cu, mut cv) = (0.0f64, 0.0f64);
    for &k in &t {
        let q = uvs[k as usize];
        cu += q[0] as f64 / 3.0;
        cv += q[1] as f64 / 3.0;
    }
    if cu < 0.0 || cv < 0.0 {
        return Err(format!(
            "lies outside the UDIM tiles (texture-coordinate centroid ({cu:.4}, {cv:.4}); tile 1001 is [0,1)², no tile has u or v below 0)"
        ));
    }
    let (c, r) = (cu.floor(), cv.floor());
    if c >= UDIM_COLUMNS as f64 || r >= 100.0 {
        return Err(format!(
            "lies outside the UDIM tiles (texture-coordinate centroid ({cu:.4}, {cv:.4}); UDIM has {UDIM_COLUMNS} tiles along u)"
        ));
    }
    Ok((c as u32, r as u32))
}

/// Packs UDIM tiles into one image (see [`TileGrid`]): the grid spans tile 1001 to the
/// highest column and row given; tiles of other sizes are resized to the largest; grey
/// tiles are expanded to RGB when another tile has colour. Refuses a packed image above
/// `max_pixels`.
pub(crate) fn pack_tiles(
    tiles: Vec<(u32, Image, Option<PathBuf>)>,
    max_pixels: u64,
) -> std::result::Result<(Image, TileGrid), String> {
    let columns = tiles
        .iter()
        .map(|t| TileGrid::cell(t.0).0 + 1)
        .max()
        .unwrap_or(1);
    let rows = tiles
        .iter()
        .map(|t| TileGrid::cell(t.0).1 + 1)
        .max()
        .unwrap_or(1);
    let tw = tiles.iter().map(|t| t.1.width).max().unwrap_or(1);
    let th = tiles.iter().map(|t| t.1.height).max().unwrap_or(1);
    let channels = if tiles.iter().any(|t| t.1.channels == 3) {
        3
    } else {
        1
    };
    let (w, h) = (columns as usize * tw, rows as usize * th);
    if (w as u64) * (h as u64) > max_pixels {
        return Err(format!(
            "the UDIM tiles packed into one texture ({columns}×{rows} tiles of {tw}×{th}) would be {w}×{h} pixels, above the limit of {max_pixels}"
        ));
    }
    let mut grid = TileGrid {
        columns,
        rows,
        tile_width: tw,
        tile_height: th,
        tiles: Vec::with_capacity(tiles.len()),
    };
    let mut img = Image::new(w, h, channels);
    img.data.iter_mut().for_each(|v| *v = 0.5);
    for (udim, tile, path) in tiles {
        let tile = if tile.width != tw || tile.height != th {
            crate::image::resize(&tile, tw, th)
        } else {
            tile
        };
        let (x0, y0) = grid.tile_origin(udim);
        for c in 0..channels {
            let sc = c.min(tile.channels - 1);
            for y in 0..th {
                let src = &tile.plane(sc)[y * tw..(y + 1) * tw];
                img.plane_mut(c)[(y0 + y) * w + x0..][..tw].copy_from_slice(src);
            }
        }
        grid.tiles.push((udim, path));
    }
    grid.tiles.sort_by_key(|t| t.0);
    Ok((img, grid))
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
    /// The UDIM tile grid when the texture was packed from a tile set (the UVs are then in
    /// the packed texture's space; see the [module docs](self)).
    pub fn tile_grid(&self) -> Option<&TileGrid> {
        self.parts.tiles.as_ref()
    }
    /// The texture coordinates as the file has them: [`Scan::uvs`], mapped back to UDIM
    /// space when the texture is a packed tile set.
    pub fn file_uvs(&self) -> Vec<[f32; 2]> {
        match &self.parts.tiles {
            Some(g) => self.parts.uvs.iter().map(|&q| g.file_uv(q)).collect(),
            None => self.parts.uvs.clone(),
        }
    }
    /// Number of triangles with a repeated vertex or zero `world` area.
    pub fn degenerate_triangles(&self) -> usize {
        self.degenerate
    }
    /// Takes the texture out of the scan (its UVs and texture path unchanged): for a caller
    /// that has made what it needs of it and would otherwise hold it for the scan's life.
    pub fn take_texture(&mut self) -> Option<Image> {
        self.parts.texture.take()
    }

    /// Replaces the texture (e.g. after loading one given on the command line). A scan
    /// whose texture was a packed UDIM tile set gets its file's UVs back (the new texture
    /// is one image).
    pub fn set_texture(&mut self, texture: Option<Image>, path: Option<PathBuf>) {
        if let Some(g) = self.parts.tiles.take() {
            for q in &mut self.parts.uvs {
                *q = g.file_uv(*q);
            }
        }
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
    if let Some(g) = &p.tiles {
        let size = p.texture.as_ref().map(|t| (t.width, t.height));
        if size != Some(g.image_size()) {
            return Err(format!(
                "UDIM tile grid {}×{} of {}×{} pixels needs a packed texture of {:?}, the texture is {size:?}",
                g.columns,
                g.rows,
                g.tile_width,
                g.tile_height,
                g.image_size()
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
    if let Some(g) = scan.tile_grid() {
        inputs.extend(g.tiles.iter().filter_map(|t| t.1.as_deref()));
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
