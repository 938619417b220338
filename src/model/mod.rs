//! Morphable models of corresponded meshes: alignment (generalised Procrustes), PCA of the
//! shapes and optionally of the textures, sampling, projection, leave-one-out
//! generalisation, and the model folder on disk (`model.npz`, `mean.obj`, mode meshes).
//!
//! Corresponded means what `uvtrack register` writes: every mesh has the same vertex count
//! and the same triangles, vertex `i` being the same point of the face in all of them.
//!
//! Units are the meshes' (`world` space, mm for the sample). Coefficients are given in
//! standard deviations of their mode unless said otherwise.

pub mod npz;
pub mod pca;
pub mod procrustes;
pub mod render;

use crate::error::{Error, Result};
use crate::geom::{fit_similarity, Similarity};
use crate::image::Image;
use crate::mesh::{load_scan, LoadOptions, Scan, ScanParts};
use npz::{NpyArray, NpyData};
use pca::{Pca, Selection};
use procrustes::{generalised_procrustes, Align, GpaOptions};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// A small deterministic random generator (SplitMix64) with normal deviates, for
/// `model sample --random --seed S` and tests. Not for cryptography.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// A generator from a seed; the same seed gives the same sequence on every platform.
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in (0, 1).
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// A set of corresponded meshes, read and checked by [`load_corresponded`].
#[derive(Clone, Debug)]
pub struct Corresponded {
    pub paths: Vec<PathBuf>,
    /// Per mesh, the vertex positions.
    pub shapes: Vec<Vec<[f32; 3]>>,
    /// The triangles, shared by all meshes.
    pub faces: Vec<[u32; 3]>,
    /// The first mesh's texture coordinates and their triangles.
    pub uvs: Vec<[f32; 2]>,
    pub uv_faces: Vec<[u32; 3]>,
    /// Per mesh, its texture (empty unless textures were asked for).
    pub textures: Vec<Image>,
    /// Every file read (meshes and textures), for refusing to overwrite them.
    pub inputs: Vec<PathBuf>,
}

/// Reads corresponded meshes (OBJ, glTF, GLB). `textures`: also read each mesh's texture,
/// which must exist. `each` is called after each file (from several threads).
///
/// Errors (each naming the file): fewer than two meshes, an unreadable mesh, a non-finite
/// position (naming the vertex), a vertex count or triangle list different from the first
/// mesh's, a missing texture.
pub fn load_corresponded(
    paths: &[PathBuf],
    textures: bool,
    max_texture_pixels: u64,
    max_vertices: u64,
    each: &(dyn Fn() + Sync),
) -> Result<Corresponded> {
    load_checked(paths, 2, textures, max_texture_pixels, max_vertices, each)
}

/// Reads a corresponded sequence (geometry only) with the checks of
/// [`load_corresponded`]; one mesh is enough.
pub fn load_sequence(
    paths: &[PathBuf],
    max_vertices: u64,
    each: &(dyn Fn() + Sync),
) -> Result<Corresponded> {
    load_checked(
        paths,
        1,
        false,
        crate::image::DEFAULT_MAX_PIXELS,
        max_vertices,
        each,
    )
}

fn load_checked(
    paths: &[PathBuf],
    min_meshes: usize,
    textures: bool,
    max_texture_pixels: u64,
    max_vertices: u64,
    each: &(dyn Fn() + Sync),
) -> Result<Corresponded> {
    if paths.len() < min_meshes.max(1) {
        return Err(Error::invalid(format!(
            "need at least {min_meshes} meshes, got {}{}",
            paths.len(),
            paths
                .first()
                .map(|p| format!(" ({})", p.display()))
                .unwrap_or_default()
        )));
    }
    let opts = LoadOptions {
        load_texture: textures,
        require_texture: textures,
        max_texture_pixels,
        max_vertices,
        ..LoadOptions::geometry_only()
    };
    let scans: Vec<Result<Scan>> = paths
        .par_iter()
        .map(|p| {
            let s = load_scan(p, &opts);
            each();
            s
        })
        .collect();
    let mut scans = scans.into_iter().collect::<Result<Vec<Scan>>>()?;
    let first = &scans[0];
    let (nv, faces) = (first.positions().len(), first.tris().to_vec());
    for (s, p) in scans.iter().zip(paths).skip(1) {
        check_same_topology(s, p, nv, &faces, &paths[0])?;
    }
    for (s, p) in scans.iter().zip(paths) {
        if let Some(v) = s
            .positions()
            .iter()
            .position(|q| q.iter().any(|c| !c.is_finite()))
        {
            return Err(Error::format(p, format!("vertex {v} is not finite")));
        }
    }
    let mut inputs: Vec<PathBuf> = paths.to_vec();
    inputs.extend(
        scans
            .iter()
            .filter_map(|s| s.texture_path().map(Path::to_path_buf)),
    );
    let uvs = first.uvs().to_vec();
    let uv_faces = first.uv_tris().to_vec();
    let mut tex = Vec::new();
    let mut shapes = Vec::with_capacity(scans.len());
    for s in scans.drain(..) {
        let mut parts = s.into_parts();
        if let Some(t) = parts.texture.take() {
            tex.push(t);
        }
        shapes.push(parts.positions);
    }
    Ok(Corresponded {
        paths: paths.to_vec(),
        shapes,
        faces,
        uvs,
        uv_faces,
        textures: tex,
        inputs,
    })
}

fn check_same_topology(
    s: &Scan,
    path: &Path,
    nv: usize,
    faces: &[[u32; 3]],
    first: &Path,
) -> Result<()> {
    if s.positions().len() != nv {
        return Err(Error::format(
            path,
            format!(
                "has {} vertices, the first mesh {} has {nv}: the meshes must be corresponded (same topology, e.g. outputs of uvtrack register)",
                s.positions().len(),
                first.display()
            ),
        ));
    }
    if s.tris().len() != faces.len() {
        return Err(Error::format(
            path,
            format!(
                "has {} triangles, the first mesh {} has {}: the meshes must share their faces",
                s.tris().len(),
                first.display(),
                faces.len()
            ),
        ));
    }
    if let Some(f) = s.tris().iter().zip(faces).position(|(a, b)| a != b) {
        return Err(Error::format(
            path,
            format!(
                "triangle {f} is {:?}, in the first mesh {} it is {:?}: the meshes must share their faces",
                s.tris()[f],
                first.display(),
                faces[f]
            ),
        ));
    }
    Ok(())
}

/// A PCA model of the texture colours in the reference UV layout, over the covered texels.
#[derive(Clone, Debug)]
pub struct TextureModel {
    pub width: usize,
    pub height: usize,
    /// The modelled texels (`y * width + x`, increasing); the PCA dimension is 3 per texel
    /// (R, G, B of texel 0, then texel 1, ...).
    pub texels: Vec<u32>,
    pub pca: Pca,
}

impl TextureModel {
    /// Fits a texture model: the texels covered by the UV layout `uvs`/`uv_faces` at the
    /// textures' size. Textures must all have one size; grey ones count as RGB. Each
    /// texture is dropped once its texels are copied out, so the images and the PCA rows
    /// are not all held at once.
    pub fn fit(
        textures: Vec<Image>,
        uvs: &[[f32; 2]],
        uv_faces: &[[u32; 3]],
        selection: Selection,
    ) -> Result<TextureModel> {
        let Some(t0) = textures.first() else {
            return Err(Error::invalid("texture model: no textures"));
        };
        let (w, h) = (t0.width, t0.height);
        if let Some(i) = textures.iter().position(|t| (t.width, t.height) != (w, h)) {
            return Err(Error::invalid(format!(
                "texture {i} is {}×{}, texture 0 is {w}×{h}",
                textures[i].width, textures[i].height
            )));
        }
        let raster = crate::uv::rasterise(uvs, uv_faces, w, h)?;
        let texels: Vec<u32> = raster
            .hits
            .iter()
            .enumerate()
            .filter(|(_, hit)| hit.tri != u32::MAX)
            .map(|(i, _)| i as u32)
            .collect();
        if texels.is_empty() {
            return Err(Error::invalid(
                "texture model: the UV layout covers no texel of the unit tile",
            ));
        }
        let rows: Vec<Vec<f32>> = textures
            .into_iter()
            .map(|t| texture_row(&t, &texels))
            .collect();
        let pca = Pca::fit(&rows, selection)?;
        Ok(TextureModel {
            width: w,
            height: h,
            texels,
            pca,
        })
    }

    /// The texture for a PCA vector (texels outside the layout black).
    pub fn image(&self, v: &[f32]) -> Image {
        let n = self.width * self.height;
        let mut img = Image::new(self.width, self.height, 3);
        for (j, &t) in self.texels.iter().enumerate() {
            for c in 0..3 {
                img.data[c * n + t as usize] = v[3 * j + c];
            }
        }
        img
    }

    /// The texture for coefficients in standard deviations.
    pub fn sample(&self, coeffs_sd: &[f64]) -> Result<Image> {
        let c = scale_coeffs(coeffs_sd, &self.pca.stddev())?;
        Ok(self.image(&self.pca.reconstruct(&c)?))
    }
}

fn texture_row(t: &Image, texels: &[u32]) -> Vec<f32> {
    let mut row = Vec::with_capacity(texels.len() * 3);
    for &i in texels {
        for c in 0..3 {
            let plane = if t.channels >= 3 { c } else { 0 };
            row.push(t.plane(plane)[i as usize]);
        }
    }
    row
}

fn scale_coeffs(coeffs_sd: &[f64], sd: &[f64]) -> Result<Vec<f64>> {
    if coeffs_sd.len() > sd.len() {
        return Err(Error::invalid(format!(
            "{} coefficients given, the model has {} modes",
            coeffs_sd.len(),
            sd.len()
        )));
    }
    if let Some(i) = coeffs_sd.iter().position(|c| !c.is_finite()) {
        return Err(Error::invalid(format!(
            "coefficient {} is not finite",
            i + 1
        )));
    }
    Ok(coeffs_sd.iter().zip(sd).map(|(c, s)| c * s).collect())
}

/// A morphable shape model (and optionally a texture model) over one topology.
#[derive(Clone, Debug)]
pub struct ShapeModel {
    /// How meshes are aligned to the model before projection.
    pub align: Align,
    /// PCA of the aligned shapes, dimension `3V` (x, y, z of vertex 0, then vertex 1, ...).
    pub pca: Pca,
    pub faces: Vec<[u32; 3]>,
    pub uvs: Vec<[f32; 2]>,
    pub uv_faces: Vec<[u32; 3]>,
    pub texture: Option<TextureModel>,
}

/// A mesh fitted with the model by [`fit_shape`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct ShapeFit {
    /// Coefficients in standard deviations of each mode.
    pub coeffs_sd: Vec<f64>,
    /// The mesh's alignment onto the model frame.
    #[serde(skip)]
    pub model_from_mesh: Similarity,
    /// The model's reconstruction, in the mesh's own frame.
    #[serde(skip)]
    pub reconstruction: Vec<[f32; 3]>,
    /// Distance per vertex between mesh and reconstruction (mesh units): mean, RMS, max.
    pub mean_error: f64,
    pub rms_error: f64,
    pub max_error: f64,
    pub max_error_vertex: usize,
    /// 95th percentile of the vertex errors.
    pub p95_error: f64,
    /// The same for the mean shape alone (no components): what the modes add.
    pub mean_shape_mean_error: f64,
}

/// Pose and coefficient rounds of [`fit_shape`] at most.
const FIT_ITERATIONS: usize = 100;
/// [`fit_shape`] stops when a round lowers the RMS residual by less than this fraction...
const FIT_TOLERANCE: f64 = 1e-4;
/// ... or the residual is below this fraction of the mean shape's RMS radius.
const FIT_EXACT: f64 = 1e-7;

/// Fits `positions` with the first `k` components of `pca`: the pose (`align`) and the
/// coefficients minimising the squared distance between the posed mesh and the model,
/// found by alternating (pose onto the mean, coefficients, pose onto that reconstruction,
/// ...). Returns the coefficients, the reconstruction mapped back to the mesh's frame and
/// its errors; the mean-shape error uses the pose onto the mean alone.
pub fn fit_shape(pca: &Pca, align: Align, positions: &[[f32; 3]], k: usize) -> Result<ShapeFit> {
    if positions.len() * 3 != pca.dim {
        return Err(Error::invalid(format!(
            "mesh has {} vertices, the model {}",
            positions.len(),
            pca.dim / 3
        )));
    }
    let mean: Vec<[f32; 3]> = pca
        .mean
        .chunks_exact(3)
        .map(|c| [c[0] as f32, c[1] as f32, c[2] as f32])
        .collect();
    let pose = |target: &[[f32; 3]]| -> Result<Similarity> {
        match align {
            Align::None => Ok(Similarity::identity()),
            a => fit_similarity(positions, target, a == Align::Procrustes),
        }
    };
    // alternate: pose onto the current reconstruction, coefficients of the posed mesh;
    // each step lowers the residual, and a training mesh ends at its own row exactly
    let pose_on_mean = pose(&mean)?;
    let radius = procrustes::rms_distance(&mean, &vec![[0.0; 3]; mean.len()]);
    let mut t = pose_on_mean;
    let mut target = mean.clone();
    let mut coeffs: Vec<f64> = Vec::new();
    let mut last = f64::INFINITY;
    for it in 0..FIT_ITERATIONS {
        if it > 0 {
            t = pose(&target)?;
        }
        let mut aligned = positions.to_vec();
        t.apply_all(&mut aligned);
        coeffs = pca.project(aligned.as_flattened(), k)?;
        target = pca
            .reconstruct(&coeffs)?
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect();
        let r = procrustes::rms_distance(&aligned, &target);
        if align == Align::None
            || r <= FIT_EXACT * radius
            || (last.is_finite() && last - r <= FIT_TOLERANCE * last)
        {
            break;
        }
        last = r;
    }
    let back = t.inverse();
    let reconstruction: Vec<[f32; 3]> = target.iter().map(|&p| back.apply(p)).collect();
    let errs: Vec<f64> = positions
        .iter()
        .zip(&reconstruction)
        .map(|(a, b)| dist(*a, *b))
        .collect();
    let mean_back = pose_on_mean.inverse();
    let mean_only: f64 = positions
        .iter()
        .zip(&mean)
        .map(|(a, m)| dist(*a, mean_back.apply(*m)))
        .sum::<f64>()
        / positions.len() as f64;
    let (max_i, max) = errs
        .iter()
        .copied()
        .enumerate()
        .fold((0, 0.0), |a, (i, e)| if e > a.1 { (i, e) } else { a });
    let sd = pca.stddev();
    Ok(ShapeFit {
        coeffs_sd: coeffs
            .iter()
            .zip(&sd)
            .map(|(c, s)| if *s > 0.0 { c / s } else { 0.0 })
            .collect(),
        model_from_mesh: t,
        reconstruction,
        mean_error: errs.iter().sum::<f64>() / errs.len() as f64,
        rms_error: (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt(),
        max_error: max,
        max_error_vertex: max_i,
        p95_error: percentile(&errs, 0.95),
        mean_shape_mean_error: mean_only,
    })
}

/// The `q` quantile (0..1) of `v` (nearest rank); 0 for an empty slice.
fn percentile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let i = ((q * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1;
    s[i]
}

fn dist(a: [f32; 3], b: [f32; 3]) -> f64 {
    (0..3)
        .map(|k| ((a[k] - b[k]) as f64).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// Settings of [`build`].
#[derive(Clone, Copy, Debug)]
pub struct BuildOptions {
    pub align: Align,
    /// Components kept, for the shape and the texture model.
    pub selection: Selection,
    /// Also measure leave-one-out generalisation.
    pub leave_one_out: bool,
}

/// Per mesh: its alignment onto the model's frame.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AlignmentRecord {
    pub mesh: String,
    pub scale: f64,
    pub rotation_degrees: f64,
    pub translation: [f64; 3],
    /// RMS distance to the mean after alignment (mesh units).
    pub rms_to_mean: f64,
}

/// Leave-one-out: the mesh fitted by a model built without it.
#[derive(Clone, Debug, serde::Serialize)]
pub struct LooRecord {
    pub mesh: String,
    pub components: usize,
    pub mean_error: f64,
    pub rms_error: f64,
    pub p95_error: f64,
    pub max_error: f64,
    pub mean_shape_mean_error: f64,
}

/// The result of [`build`].
#[derive(Clone, Debug)]
pub struct Built {
    pub model: ShapeModel,
    pub alignment: Vec<AlignmentRecord>,
    pub iterations: usize,
    pub leave_one_out: Vec<LooRecord>,
}

/// Builds a model: generalised Procrustes alignment, PCA of the aligned shapes, the texture
/// model when `data.textures` is not empty, and (if asked) leave-one-out fits, calling
/// `loo_each` after each. Consumes the shapes (aligned in place).
pub fn build(
    mut data: Corresponded,
    opts: &BuildOptions,
    loo_each: &(dyn Fn() + Sync),
) -> Result<Built> {
    let gpa = generalised_procrustes(&data.shapes, &GpaOptions::new(opts.align))?;
    let names: Vec<String> = data.paths.iter().map(|p| p.display().to_string()).collect();
    let leave_one_out = if opts.leave_one_out {
        leave_one_out(&data.shapes, &names, opts, loo_each)?
    } else {
        Vec::new()
    };
    for (s, t) in data.shapes.iter_mut().zip(&gpa.transforms) {
        t.apply_all(s);
    }
    let rows: Vec<&[f32]> = data.shapes.iter().map(|s| s.as_flattened()).collect();
    let pca = Pca::fit(&rows, opts.selection)?;
    drop(rows);
    data.shapes = Vec::new();
    let texture = if data.textures.is_empty() {
        None
    } else {
        Some(TextureModel::fit(
            std::mem::take(&mut data.textures),
            &data.uvs,
            &data.uv_faces,
            opts.selection,
        )?)
    };
    let alignment = names
        .iter()
        .zip(&gpa.transforms)
        .zip(&gpa.rms_to_mean)
        .map(|((m, t), r)| AlignmentRecord {
            mesh: m.clone(),
            scale: t.scale,
            rotation_degrees: t.rotation_degrees(),
            translation: [t.translation.x, t.translation.y, t.translation.z],
            rms_to_mean: *r,
        })
        .collect();
    Ok(Built {
        model: ShapeModel {
            align: opts.align,
            pca,
            faces: data.faces,
            uvs: data.uvs,
            uv_faces: data.uv_faces,
            texture,
        },
        alignment,
        iterations: gpa.iterations,
        leave_one_out,
    })
}

/// For each mesh, a model of the others (same alignment and selection rule) and the fit of
/// the left-out mesh with it. Needs at least 3 meshes (2 to build from).
pub fn leave_one_out(
    shapes: &[Vec<[f32; 3]>],
    names: &[String],
    opts: &BuildOptions,
    each: &(dyn Fn() + Sync),
) -> Result<Vec<LooRecord>> {
    if shapes.len() < 3 {
        return Ok(Vec::new());
    }
    let mut out = Vec::with_capacity(shapes.len());
    for i in 0..shapes.len() {
        let others: Vec<&[[f32; 3]]> = shapes
            .iter()
            .enumerate()
            .filter(|(j, _)| *j != i)
            .map(|(_, s)| s.as_slice())
            .collect();
        let gpa = generalised_procrustes(&others, &GpaOptions::new(opts.align))?;
        let aligned: Vec<Vec<[f32; 3]>> = others
            .par_iter()
            .zip(&gpa.transforms)
            .map(|(s, t)| {
                let mut a = s.to_vec();
                t.apply_all(&mut a);
                a
            })
            .collect();
        let rows: Vec<&[f32]> = aligned.iter().map(|s| s.as_flattened()).collect();
        let pca = Pca::fit(&rows, opts.selection)?;
        let fit = fit_shape(&pca, opts.align, &shapes[i], pca.kept())?;
        out.push(LooRecord {
            mesh: names[i].clone(),
            components: pca.kept(),
            mean_error: fit.mean_error,
            rms_error: fit.rms_error,
            p95_error: fit.p95_error,
            max_error: fit.max_error,
            mean_shape_mean_error: fit.mean_shape_mean_error,
        });
        each();
    }
    Ok(out)
}

fn to_i32(v: &[[u32; 3]]) -> Vec<i32> {
    v.iter().flatten().map(|&i| i as i32).collect()
}

fn f32s(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

/// The integer stored in `model.npz` `align`.
fn align_code(a: Align) -> i32 {
    match a {
        Align::None => 0,
        Align::Rigid => 1,
        Align::Procrustes => 2,
    }
}

impl ShapeModel {
    /// Number of vertices.
    pub fn vertices(&self) -> usize {
        self.pca.dim / 3
    }

    /// Kept shape components.
    pub fn modes(&self) -> usize {
        self.pca.kept()
    }

    /// The mean shape.
    pub fn mean(&self) -> Vec<[f32; 3]> {
        self.pca
            .mean
            .chunks_exact(3)
            .map(|c| [c[0] as f32, c[1] as f32, c[2] as f32])
            .collect()
    }

    /// The shape for coefficients in standard deviations (fewer than the modes: the rest 0).
    pub fn sample(&self, coeffs_sd: &[f64]) -> Result<Vec<[f32; 3]>> {
        let c = scale_coeffs(coeffs_sd, &self.pca.stddev())?;
        Ok(self
            .pca
            .reconstruct(&c)?
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect())
    }

    /// A scan of this topology with the given positions (and texture).
    pub fn scan(&self, positions: Vec<[f32; 3]>, texture: Option<Image>) -> Result<Scan> {
        Scan::new(ScanParts {
            positions,
            tris: self.faces.clone(),
            uvs: self.uvs.clone(),
            uv_tris: self.uv_faces.clone(),
            texture,
            ..Default::default()
        })
    }

    /// The arrays of `model.npz` (layout in docs/method.md).
    pub fn npz_arrays(&self) -> Result<Vec<(String, NpyArray)>> {
        let v = self.vertices();
        let k = self.modes();
        let mut comps = Vec::with_capacity(k * v * 3);
        for c in &self.pca.components {
            comps.extend_from_slice(c);
        }
        let ratio = self.pca.explained_ratio()[..k].to_vec();
        let mut out = vec![
            (
                "mean".into(),
                NpyArray::new(&[v, 3], NpyData::F32(f32s(&self.pca.mean)))?,
            ),
            (
                "components".into(),
                NpyArray::new(&[k, v, 3], NpyData::F32(comps))?,
            ),
            (
                "stddev".into(),
                NpyArray::new(&[k], NpyData::F32(f32s(&self.pca.stddev())))?,
            ),
            (
                "explained_variance_ratio".into(),
                NpyArray::new(&[k], NpyData::F64(ratio))?,
            ),
            (
                "total_variance".into(),
                NpyArray::new(&[], NpyData::F64(vec![self.pca.total_variance]))?,
            ),
            (
                "n_samples".into(),
                NpyArray::new(&[], NpyData::I32(vec![self.pca.samples as i32]))?,
            ),
            (
                "align".into(),
                NpyArray::new(&[], NpyData::I32(vec![align_code(self.align)]))?,
            ),
            (
                "faces".into(),
                NpyArray::new(&[self.faces.len(), 3], NpyData::I32(to_i32(&self.faces)))?,
            ),
            (
                "uv".into(),
                NpyArray::new(
                    &[self.uvs.len(), 2],
                    NpyData::F32(self.uvs.as_flattened().to_vec()),
                )?,
            ),
            (
                "uv_faces".into(),
                NpyArray::new(
                    &[self.uv_faces.len(), 3],
                    NpyData::I32(to_i32(&self.uv_faces)),
                )?,
            ),
        ];
        if let Some(t) = &self.texture {
            let (w, h, kt) = (t.width, t.height, t.pca.kept());
            let plane = |v: &[f32]| -> Vec<f32> {
                let mut img = vec![0.0f32; w * h * 3];
                for (j, &tx) in t.texels.iter().enumerate() {
                    for c in 0..3 {
                        img[tx as usize * 3 + c] = v[3 * j + c];
                    }
                }
                img
            };
            let mut tc = Vec::with_capacity(kt * w * h * 3);
            for c in &t.pca.components {
                tc.extend(plane(c));
            }
            let mut mask = vec![0u8; w * h];
            for &tx in &t.texels {
                mask[tx as usize] = 1;
            }
            out.extend([
                (
                    "tex_mean".into(),
                    NpyArray::new(&[h, w, 3], NpyData::F32(plane(&f32s(&t.pca.mean))))?,
                ),
                (
                    "tex_components".into(),
                    NpyArray::new(&[kt, h, w, 3], NpyData::F32(tc))?,
                ),
                (
                    "tex_stddev".into(),
                    NpyArray::new(&[kt], NpyData::F32(f32s(&t.pca.stddev())))?,
                ),
                (
                    "tex_explained_variance_ratio".into(),
                    NpyArray::new(&[kt], NpyData::F64(t.pca.explained_ratio()[..kt].to_vec()))?,
                ),
                (
                    "tex_mask".into(),
                    NpyArray::new(&[h, w], NpyData::U8(mask))?,
                ),
                (
                    "tex_total_variance".into(),
                    NpyArray::new(&[], NpyData::F64(vec![t.pca.total_variance]))?,
                ),
            ]);
        }
        Ok(out)
    }

    /// Writes `model.npz` (atomically).
    pub fn save_npz(&self, path: &Path) -> Result<()> {
        let arrays = self.npz_arrays()?;
        let refs: Vec<(&str, &NpyArray)> = arrays.iter().map(|(n, a)| (n.as_str(), a)).collect();
        npz::write_npz(path, &refs)
    }

    /// Reads a model from `model.npz` (as [`ShapeModel::save_npz`] writes it). The loaded
    /// PCA knows only the kept modes' variances.
    pub fn load_npz(path: &Path) -> Result<ShapeModel> {
        let bytes = crate::fsutil::read(path)?;
        Self::from_npz_bytes(&bytes, path)
    }

    /// [`ShapeModel::load_npz`] from the bytes of a `model.npz` held in memory; `path`
    /// names the file in errors.
    pub fn from_npz_bytes(bytes: &[u8], path: &Path) -> Result<ShapeModel> {
        let arrays = npz::parse_npz(bytes).map_err(|m| Error::format(path, m))?;
        let get = |name: &str| -> Result<&NpyArray> {
            arrays
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, a)| a)
                .ok_or_else(|| {
                    Error::format(path, format!("no array {name:?} (not a uvtrack model?)"))
                })
        };
        let bad = |name: &str, what: &str| Error::format(path, format!("array {name:?}: {what}"));
        let floats = |name: &str| -> Result<(Vec<usize>, Vec<f32>)> {
            let a = get(name)?;
            let v = a.to_f32().ok_or_else(|| bad(name, "not a float array"))?;
            Ok((a.shape.clone(), v))
        };
        let ints = |name: &str| -> Result<(Vec<usize>, Vec<u32>)> {
            let a = get(name)?;
            let v = a
                .to_u32()
                .ok_or_else(|| bad(name, "not a non-negative integer array"))?;
            Ok((a.shape.clone(), v))
        };
        let (ms, mean) = floats("mean")?;
        if ms.len() != 2 || ms[1] != 3 || ms[0] == 0 {
            return Err(bad("mean", &format!("shape {ms:?}, expected (V, 3)")));
        }
        let nv = ms[0];
        let (cs, comps) = floats("components")?;
        if cs.len() != 3 || cs[1] != nv || cs[2] != 3 {
            return Err(bad(
                "components",
                &format!("shape {cs:?}, expected (K, {nv}, 3)"),
            ));
        }
        let k = cs[0];
        let (ss, sd) = floats("stddev")?;
        if ss != [k] {
            return Err(bad("stddev", &format!("shape {ss:?}, expected ({k},)")));
        }
        let total = get("total_variance")?
            .to_f32()
            .and_then(|v| v.first().copied())
            .map(|v| v as f64)
            .ok_or_else(|| bad("total_variance", "not a float scalar"))?;
        let samples = ints("n_samples").map(|(_, v)| v.first().copied().unwrap_or(0) as usize)?;
        let align = match ints("align")?.1.first() {
            Some(0) => Align::None,
            Some(1) => Align::Rigid,
            Some(2) => Align::Procrustes,
            _ => {
                return Err(bad(
                    "align",
                    "expected 0 (none), 1 (rigid) or 2 (procrustes)",
                ))
            }
        };
        let tri = |name: &str| -> Result<Vec<[u32; 3]>> {
            let (s, v) = ints(name)?;
            if s.len() != 2 || s[1] != 3 {
                return Err(bad(name, &format!("shape {s:?}, expected (F, 3)")));
            }
            Ok(v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
        };
        let faces = tri("faces")?;
        let uv_faces = tri("uv_faces")?;
        let (us, uvf) = floats("uv")?;
        if us.len() != 2 || us[1] != 2 {
            return Err(bad("uv", &format!("shape {us:?}, expected (N, 2)")));
        }
        let uvs: Vec<[f32; 2]> = uvf.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
        let d = nv * 3;
        let pca = Pca {
            dim: d,
            samples,
            mean: mean.iter().map(|&x| x as f64).collect(),
            components: comps.chunks_exact(d.max(1)).map(|c| c.to_vec()).collect(),
            all_variances: sd.iter().map(|&s| (s as f64).powi(2)).collect(),
            total_variance: total,
        };
        let texture = if arrays.iter().any(|(n, _)| n == "tex_mean") {
            Some(load_texture_model(&floats, &get, &bad)?)
        } else {
            None
        };
        let model = ShapeModel {
            align,
            pca,
            faces,
            uvs,
            uv_faces,
            texture,
        };
        // topology sanity: the same checks a scan gets
        model
            .scan(model.mean(), None)
            .map_err(|e| Error::format(path, format!("model topology: {e}")))?;
        Ok(model)
    }
}

type Floats<'a> = dyn Fn(&str) -> Result<(Vec<usize>, Vec<f32>)> + 'a;
type Getter<'a> = dyn Fn(&str) -> Result<&'a NpyArray> + 'a;

fn load_texture_model<'a>(
    floats: &Floats<'a>,
    get: &Getter<'a>,
    bad: &dyn Fn(&str, &str) -> Error,
) -> Result<TextureModel> {
    let (ms, mean) = floats("tex_mean")?;
    if ms.len() != 3 || ms[2] != 3 {
        return Err(bad(
            "tex_mean",
            &format!("shape {ms:?}, expected (H, W, 3)"),
        ));
    }
    let (h, w) = (ms[0], ms[1]);
    if h == 0 || w == 0 {
        return Err(bad("tex_mean", &format!("shape {ms:?}: an empty texture")));
    }
    let mask = get("tex_mask")?;
    let NpyData::U8(m) = &mask.data else {
        return Err(bad("tex_mask", "expected uint8"));
    };
    if mask.shape != [h, w] {
        return Err(bad(
            "tex_mask",
            &format!("shape {:?}, expected ({h}, {w})", mask.shape),
        ));
    }
    let texels: Vec<u32> = (0..h * w)
        .filter(|&i| m[i] != 0)
        .map(|i| i as u32)
        .collect();
    let (cs, comps) = floats("tex_components")?;
    if cs.len() != 4 || cs[1..] != [h, w, 3] {
        return Err(bad(
            "tex_components",
            &format!("shape {cs:?}, expected (K, {h}, {w}, 3)"),
        ));
    }
    let (_, sd) = floats("tex_stddev")?;
    if sd.len() != cs[0] {
        return Err(bad("tex_stddev", "length differs from tex_components"));
    }
    let gather = |img: &[f32]| -> Vec<f32> {
        let mut v = Vec::with_capacity(texels.len() * 3);
        for &t in &texels {
            v.extend_from_slice(&img[t as usize * 3..t as usize * 3 + 3]);
        }
        v
    };
    let mean: Vec<f64> = gather(&mean).iter().map(|&x| x as f64).collect();
    let components: Vec<Vec<f32>> = comps.chunks_exact(h * w * 3).map(gather).collect();
    let all_variances: Vec<f64> = sd.iter().map(|&s| (s as f64).powi(2)).collect();
    let total = floats("tex_total_variance")?
        .1
        .first()
        .map(|&v| v as f64)
        .ok_or_else(|| bad("tex_total_variance", "empty"))?;
    Ok(TextureModel {
        width: w,
        height: h,
        pca: Pca {
            dim: texels.len() * 3,
            samples: 0,
            mean,
            components,
            all_variances,
            total_variance: total,
        },
        texels,
    })
}

/// What [`write_model_dir`] wrote.
#[derive(Clone, Debug)]
pub struct Written {
    pub files: Vec<PathBuf>,
}

/// Writes the model folder: `model.npz`, `mean.obj` (with the mean texture as `mean.png`
/// when there is a texture model) and `mode_<k>_{plus,minus}3sd.obj` for the first `modes`
/// modes (k from 1). Refuses to overwrite any of `inputs`.
pub fn write_model_dir(
    dir: &Path,
    model: &ShapeModel,
    modes: usize,
    inputs: &[PathBuf],
) -> Result<Written> {
    let inputs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
    let mut files = Vec::new();
    let mut out = |name: String| -> Result<PathBuf> {
        let p = dir.join(name);
        crate::fsutil::ensure_not_input(&p, &inputs)?;
        files.push(p.clone());
        Ok(p)
    };
    let npz_path = out("model.npz".into())?;
    let mean_tex = model.texture.as_ref().map(|t| t.image(&f32s(&t.pca.mean)));
    let mean_path = out("mean.obj".into())?;
    if mean_tex.is_some() {
        out("mean.mtl".into())?;
        out("mean.png".into())?;
    }
    let mut mode_paths = Vec::new();
    for k in 0..modes.min(model.modes()) {
        for (sign, name) in [(3.0, "plus"), (-3.0, "minus")] {
            mode_paths.push((k, sign, out(format!("mode_{}_{name}3sd.obj", k + 1))?));
        }
    }
    model.save_npz(&npz_path)?;
    crate::mesh::write_obj(&model.scan(model.mean(), mean_tex)?, &mean_path)?;
    for (k, sign, p) in mode_paths {
        let mut c = vec![0.0; k + 1];
        c[k] = sign;
        crate::mesh::write_obj(&model.scan(model.sample(&c)?, None)?, &p)?;
    }
    Ok(Written { files })
}
