//! The variational solver: Brox data term (colour + gradient constancy), robust global
//! smoothness and the Laplacian cotangent mesh term, coarse to fine with warping and
//! lagged non-linearity (IRLS), each warp's linear system solved by red-black SOR with a
//! 2×2 block update per pixel.
//!
//! Horn-Schunck is the same machinery with quadratic penalties and no gradient term.

use super::field::Flow;
use super::laplacian::MeshOperator;
use super::median::{filter_flow, MedianParams, MedianScratch};
use super::sor::{RedBlack, SystemRow};
use super::sparse::{validate_matches, LevelMatches, Match};
use crate::error::{Error, Result};
use crate::geom::TriMesh2;
use crate::image::{
    deriv_x, deriv_x_row, deriv_y, deriv_y_row, gaussian_blur_plane, gaussian_blur_with, resize,
    warp_channel_into, warp_into, Image, Pyramid,
};
use rayon::prelude::*;
use std::sync::Arc;
use wide::f32x8;

/// Robust penalty ψ(s²).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum Penalty {
    /// ψ(s²) = sqrt(s² + ε²): robust to outliers (Brox; Ce Liu).
    Charbonnier,
    /// ψ(s²) = s² (Horn-Schunck).
    Quadratic,
}

/// Default β of the match term (see [`VariationalParams::match_weight`]), for the
/// normalised data term of the defaults ([`VariationalParams::normalise`]): the matches of
/// tests/sparse.rs recover their 33-pixel move from β = 3,000 to 30,000 (not at 1,000).
pub const DEFAULT_MATCH_WEIGHT: f32 = 6000.0;

/// β of the match term where the data term is not normalised (intensity units: `hs`, and
/// the registration flow): the former default, in the same proportion to α.
pub const UNNORMALISED_MATCH_WEIGHT: f32 = 100.0;
/// Default Charbonnier ε of the match term (pixels).
pub const DEFAULT_MATCH_EPSILON: f32 = 0.5;
/// Default footprint half-width of a match (pixels of each level).
pub const DEFAULT_MATCH_RADIUS: f32 = 1.0;

/// Parameters of the variational solver. Intensities are in [0, 1], flow in pixels.
#[derive(Clone, Debug, serde::Serialize)]
pub struct VariationalParams {
    /// Weight of the global smoothness term (λ in the paper, α in Brox and Liu).
    pub alpha: f32,
    /// Weight of the gradient-constancy term relative to colour constancy.
    pub gamma: f32,
    /// Weight of the Laplacian mesh term (ζ); 0 disables it (the `brox` method).
    pub zeta: f32,
    /// Charbonnier ε.
    pub epsilon: f32,
    /// Penalty of the data and smoothness terms.
    pub penalty: Penalty,
    /// Exponent `a` of the data term's generalised Charbonnier penalty, ψ(s²) = (s² + ε²)^a
    /// (with [`Penalty::Charbonnier`]; 0.5 is the Charbonnier itself, which the smoothness
    /// term keeps). Below 0.5 it is more robust to outliers of the colour and gradient
    /// constancy (occlusions, specularities), as Sun, Roth and Black found (0.45 there):
    /// on Middlebury, without [`Self::normalise`], 0.375 with α = 0.018 gave mean EPE 0.2336
    /// against 0.2386 for 0.5. With the normalised data term of the defaults it no longer
    /// helps (0.45: 0.2295, 0.4 with α 0.5: 0.2286, against 0.2279 for 0.5), so the default
    /// stays 0.5. Exponents k/8 are computed with square roots, others with `powf`.
    pub data_exponent: f32,
    /// ζ of the data term's constraint normalisation (Zimmer, Bruhn and Weickert's "Optic
    /// flow in harmony", as DeepFlow uses it): each channel's colour constraint divided by
    /// |∇I|² + ζ², each gradient constraint by |∇I_x|² + ζ² (resp. |∇I_y|² + ζ²), so that a
    /// constraint weighs the distance of the flow from its line in pixels, not in intensity;
    /// 0 = none (intensity units, 0-1).
    pub normalise: f32,
    /// Pyramid down-sampling factor.
    pub ratio: f32,
    /// The coarsest level is the last whose width and height are both at least this.
    pub min_size: usize,
    /// Warps (outer iterations) per pyramid level.
    pub warps: usize,
    /// Fixed-point (lagged non-linearity) iterations per warp.
    pub inner: usize,
    /// SOR sweeps per fixed-point iteration.
    pub sor_iters: usize,
    /// SOR relaxation factor. The `laplacian` and `brox` defaults, 10 sweeps at ω = 1.9,
    /// were measured on Middlebury against the 15 sweeps at ω = 1.8 before them (mean EPE
    /// 0.2268 against 0.2278; at ω = 1.9, 8 to 15 sweeps gave 0.2266-0.2300 with no trend,
    /// the solver's remaining error below what the warps and medians change).
    pub omega: f32,
    /// Tikhonov damping of the increment: `damping · α · |dw|²` is added to each warp's
    /// energy (as in Ce Liu's implementation, where it is 0.05). It keeps single pixels with
    /// a weak or ambiguous data term from jumping.
    pub damping: f32,
    /// σ of the Gaussian pre-smoothing applied to both frames before the derivatives and the
    /// temporal difference are taken (0 = none); it suppresses pixel noise in the data term.
    pub presmooth: f32,
    /// Median filtering of the flow after each warp (plain, and weighted near motion
    /// boundaries).
    pub median: MedianParams,
    /// The mesh term acts on this many of the finest levels.
    pub mesh_levels: usize,
    /// The flow is solved on the pyramid levels down to this one (0 = the full resolution)
    /// and then brought to the full resolution by bilinear interpolation: each level skipped
    /// divides the work by about 1/ratio² (the `fast` preset skips one).
    pub finest_level: usize,
    /// Re-evaluate the cotangent weights on the mesh deformed by the current flow at each
    /// warp (otherwise rest-pose weights).
    pub deformed_weights: bool,
    /// Weight β of the sparse-match term ([`super::sparse`]); it only acts when matches
    /// are given ([`Reference::flow_with`]).
    pub match_weight: f32,
    /// Charbonnier ε of the match term, in pixels of each level.
    pub match_epsilon: f32,
    /// Half-width (pixels of each level, at least 1 = the bilinear stencil) of the tent
    /// footprint that spreads a match onto the pixels around it.
    pub match_radius: f32,
}

impl VariationalParams {
    /// Defaults of the `laplacian` method.
    pub fn laplacian() -> Self {
        VariationalParams {
            alpha: 0.7,
            gamma: 1.0,
            zeta: 0.02,
            epsilon: 0.001,
            penalty: Penalty::Charbonnier,
            data_exponent: 0.5,
            normalise: 0.01,
            ratio: 0.75,
            min_size: 20,
            warps: 5,
            inner: 1,
            sor_iters: 10,
            omega: 1.9,
            damping: 0.05,
            presmooth: 0.6,
            median: MedianParams::default(),
            mesh_levels: 2,
            finest_level: 0,
            deformed_weights: false,
            match_weight: DEFAULT_MATCH_WEIGHT,
            match_epsilon: DEFAULT_MATCH_EPSILON,
            match_radius: DEFAULT_MATCH_RADIUS,
        }
    }

    /// Defaults of the `brox` method: `laplacian` without the mesh term.
    pub fn brox() -> Self {
        VariationalParams {
            zeta: 0.0,
            ..Self::laplacian()
        }
    }

    /// Defaults of the `hs` method: Horn-Schunck, coarse to fine with warping.
    pub fn horn_schunck() -> Self {
        VariationalParams {
            alpha: 0.002,
            gamma: 0.0,
            zeta: 0.0,
            penalty: Penalty::Quadratic,
            normalise: 0.0,
            // the schedule Horn-Schunck was measured with (0.5021 mean EPE; 10 sweeps at
            // ω = 1.9: 0.5029)
            sor_iters: 15,
            omega: 1.8,
            match_weight: UNNORMALISED_MATCH_WEIGHT,
            median: MedianParams {
                radius: 0,
                ..MedianParams::default()
            },
            ..Self::laplacian()
        }
    }

    fn validate(&self) -> Result<()> {
        let ok = self.alpha > 0.0
            && self.gamma >= 0.0
            && self.zeta >= 0.0
            && self.epsilon > 0.0
            && self.data_exponent > 0.0
            && self.data_exponent <= 1.0
            && self.normalise >= 0.0
            && self.ratio > 0.1
            && self.ratio < 0.99
            && self.min_size >= 4
            && self.warps >= 1
            && self.inner >= 1
            && self.damping >= 0.0
            && self.presmooth >= 0.0
            && self.omega > 0.0
            && self.omega < 2.0
            && self.match_weight >= 0.0
            && self.match_epsilon > 0.0
            && self.match_radius >= 1.0;
        if ok
            && [
                self.alpha,
                self.gamma,
                self.zeta,
                self.epsilon,
                self.normalise,
                self.match_weight,
                self.match_epsilon,
                self.match_radius,
            ]
            .iter()
            .all(|v| v.is_finite())
        {
            Ok(())
        } else {
            Err(Error::invalid(format!("invalid flow parameters: {self:?}")))
        }
    }
}

/// One level of the precomputed reference.
#[derive(Clone, Debug)]
struct RefLevel {
    /// The level's image (the finest may be shared with the caller: [`Reference::new_shared`]).
    img: Arc<Image>,
    /// `img` pre-smoothed for the data term (empty on the levels finer than
    /// [`VariationalParams::finest_level`], which are never solved; so are their mask and
    /// mesh).
    smooth: Image,
    /// Data-term weight per pixel (1 everywhere without a mask).
    mask: Option<Vec<f32>>,
    /// Mesh in this level's texel coordinates, its rest-pose operator, and the operator's
    /// indexing for the packed solver.
    mesh: Option<(TriMesh2, MeshOperator, PackedOperator)>,
}

/// What the mesh term's sweeps need of an operator beyond its rows, fixed by the operator
/// and the level's width: built once per reference level (not once per warp, as it was:
/// sequential work of 3-5 ms a warp on a 360×270 level), or per warp for
/// [`VariationalParams::deformed_weights`], whose operator changes.
#[derive(Clone, Debug)]
struct PackedOperator {
    /// Per entry of the operator: its column's packed index ([`RedBlack::flat`]).
    pcols: Vec<u32>,
    /// Packed index of each support pixel.
    psupport: Vec<u32>,
    /// The operator's transpose by support pixel (CSR: `tstart`, rows `trow`, values
    /// `tval`; each pixel's rows increasing).
    tstart: Vec<u32>,
    trow: Vec<u32>,
    tval: Vec<f32>,
    /// ‖M_k‖₁ per row (the Gershgorin bound of the diagonal).
    l1: Vec<f32>,
}

impl PackedOperator {
    fn new(op: &MeshOperator, w: usize) -> Self {
        let flat = |c: u32| RedBlack::flat(w, c as usize % w, c as usize / w);
        let pcols: Vec<u32> = op.cols.par_iter().map(|&c| flat(c)).collect();
        let psupport: Vec<u32> = op.support.par_iter().map(|&c| flat(c)).collect();
        // each entry's position in the support, the operator's sorted, distinct columns,
        // through a table by pixel
        let mut at = vec![u32::MAX; op.width * op.height];
        for (i, &c) in op.support.iter().enumerate() {
            at[c as usize] = i as u32;
        }
        let scols: Vec<u32> = op.cols.par_iter().map(|&c| at[c as usize]).collect();
        debug_assert!(scols.iter().all(|&s| s != u32::MAX));
        let ns = op.support.len();
        let mut tstart = vec![0u32; ns + 1];
        for &sc in &scols {
            tstart[sc as usize + 1] += 1;
        }
        for s in 0..ns {
            tstart[s + 1] += tstart[s];
        }
        let mut next = tstart[..ns].to_vec();
        let mut trow = vec![0u32; op.cols.len()];
        let mut tval = vec![0.0f32; op.cols.len()];
        for k in 0..op.rows() {
            for e in op.row_start[k] as usize..op.row_start[k + 1] as usize {
                let s = scols[e] as usize;
                let at = next[s] as usize;
                next[s] += 1;
                trow[at] = k as u32;
                tval[at] = op.vals[e];
            }
        }
        let l1 = (0..op.rows())
            .map(|k| op.row(k).1.iter().map(|x| x.abs()).sum())
            .collect();
        PackedOperator {
            pcols,
            psupport,
            tstart,
            trow,
            tval,
            l1,
        }
    }
}

/// The reference frame prepared once (pyramid, mask, mesh operators) and reused for any
/// number of targets: registration flows one reference to many scans.
#[derive(Clone, Debug)]
pub struct Reference {
    levels: Vec<RefLevel>,
    params: VariationalParams,
}

impl Reference {
    /// Prepares `img` with optional data mask (same size, weight 0..1 per pixel) and mesh
    /// (texel coordinates of `img`).
    pub fn new(
        img: &Image,
        mask: Option<&[f32]>,
        mesh: Option<&TriMesh2>,
        params: &VariationalParams,
    ) -> Result<Self> {
        Self::new_shared(Arc::new(img.clone()), mask, mesh, params)
    }

    /// [`Reference::new`] keeping `img` itself as the finest level (no copy: a caller that
    /// holds the image too shares it).
    pub fn new_shared(
        img: Arc<Image>,
        mask: Option<&[f32]>,
        mesh: Option<&TriMesh2>,
        params: &VariationalParams,
    ) -> Result<Self> {
        params.validate()?;
        if img.width < 2 || img.height < 2 {
            return Err(Error::invalid(format!(
                "image is {}×{}; flow needs at least 2×2",
                img.width, img.height
            )));
        }
        if !img.is_finite() {
            return Err(Error::invalid("reference image has non-finite values"));
        }
        if let Some(m) = mask {
            if m.len() != img.len() {
                return Err(Error::invalid("mask size differs from the image size"));
            }
        }
        let (coarse, _) = Pyramid::coarse_levels(
            &img,
            params.ratio,
            params.min_size.min(img.width.min(img.height)),
            MAX_LEVELS,
        );
        let mut pyr_levels = vec![img.clone()];
        pyr_levels.extend(coarse.into_iter().map(Arc::new));
        let nl = pyr_levels.len();
        let mut levels = Vec::with_capacity(nl);
        let mask_img = mask.map(|m| Image::from_planes(img.width, img.height, 1, m.to_vec()));
        // the levels finer than `finest_level` are never solved: only their size is kept
        let solved = params.finest_level.min(nl - 1);
        // the pre-smoothing's horizontal pass, one buffer for every level (finest first)
        let mut blur_tmp = Vec::new();
        for (l, level) in pyr_levels.into_iter().enumerate() {
            let (w, h) = (level.width, level.height);
            if l < solved {
                levels.push(RefLevel {
                    smooth: Image::new(0, 0, level.channels),
                    img: level,
                    mask: None,
                    mesh: None,
                });
                continue;
            }
            let lmask = mask_img.as_ref().map(|m| {
                if l == 0 {
                    m.data.clone()
                } else {
                    resize(m, w, h).data
                }
            });
            let lmesh = match mesh {
                Some(m) if params.zeta > 0.0 && l < params.mesh_levels => {
                    let sx = w as f32 / img.width as f32;
                    let sy = h as f32 / img.height as f32;
                    let verts = m
                        .verts
                        .iter()
                        .map(|p| [(p[0] + 0.5) * sx - 0.5, (p[1] + 0.5) * sy - 0.5])
                        .collect();
                    let lm = TriMesh2 {
                        verts,
                        tris: m.tris.clone(),
                    };
                    let op = MeshOperator::new(&lm, &lm.verts, w, h)?;
                    let packed = PackedOperator::new(&op, w);
                    Some((lm, op, packed))
                }
                _ => None,
            };
            let mut smooth = Image::new(w, h, level.channels);
            gaussian_blur_with(&level, params.presmooth, &mut smooth, &mut blur_tmp);
            levels.push(RefLevel {
                smooth,
                img: level,
                mask: lmask,
                mesh: lmesh,
            });
        }
        Ok(Reference {
            levels,
            params: params.clone(),
        })
    }

    /// Width and height of the finest level.
    pub fn size(&self) -> (usize, usize) {
        (self.levels[0].img.width, self.levels[0].img.height)
    }

    /// Number of pyramid levels.
    pub fn num_levels(&self) -> usize {
        self.levels.len()
    }

    /// The parameters the reference was prepared with.
    pub fn params(&self) -> &VariationalParams {
        &self.params
    }

    /// Flow from the reference to `target` (same size and channels), optionally starting from
    /// `init` (finest resolution). `progress` is called with (level done, levels).
    pub fn flow_to(
        &self,
        target: &Image,
        init: Option<&Flow>,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Flow> {
        self.flow_to_masked(target, None, init, progress)
    }

    /// [`Reference::flow_to`] with a data weight on the target (0..1 per target pixel, e.g.
    /// the texels inside the scan's UV charts): the data term at x is weighted by the
    /// reference mask at x and the target mask at x + w(x).
    pub fn flow_to_masked(
        &self,
        target: &Image,
        target_mask: Option<&[f32]>,
        init: Option<&Flow>,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Flow> {
        self.flow_with(target, target_mask, init, &[], progress)
    }

    /// [`Reference::flow_to_masked`] with sparse matches (texel coordinates of the finest
    /// level, from the reference to the target): the match term
    /// `β Σ_j ρ_j ψ(|w(p_j) − (q_j − p_j)|²)` ([`super::sparse`]) joins the energy on every
    /// pyramid level. Matches of weight 0 are ignored; a match with a non-finite or
    /// out-of-image coordinate, or a negative or non-finite weight, is an error naming it.
    /// Without matches (or with β = 0) the result is exactly that of `flow_to_masked`.
    pub fn flow_with(
        &self,
        target: &Image,
        target_mask: Option<&[f32]>,
        init: Option<&Flow>,
        matches: &[Match],
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Flow> {
        self.flow_with_pyramid(target, None, target_mask, init, matches, progress)
    }

    /// [`Reference::flow_to`] with the target's coarser levels already made, as
    /// [`Reference::target_pyramid`] makes them (a caller that prepares the reference can
    /// make them at the same time: [`super::estimate_shared`]).
    pub(crate) fn flow_to_pyramid(
        &self,
        target: &Image,
        coarse: Vec<Image>,
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Flow> {
        self.flow_with_pyramid(target, Some(coarse), None, None, &[], progress)
    }

    /// The coarser levels of `target` (finest first, the finest itself excluded), as the
    /// flow of a reference of its size made with `params` needs them; a pure function of
    /// the image and the parameters, so it can be made before the reference is.
    pub(crate) fn target_pyramid(target: &Image, params: &VariationalParams) -> Vec<Image> {
        let min = params.min_size.min(target.width.min(target.height));
        Pyramid::coarse_levels(target, params.ratio, min, MAX_LEVELS).0
    }

    fn flow_with_pyramid(
        &self,
        target: &Image,
        coarse: Option<Vec<Image>>,
        target_mask: Option<&[f32]>,
        init: Option<&Flow>,
        matches: &[Match],
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Flow> {
        validate_matches(matches, self.size().0, self.size().1)?;
        let use_matches = self.params.match_weight > 0.0 && matches.iter().any(|m| m.weight > 0.0);
        let (w0, h0) = self.size();
        let c0 = self.levels[0].img.channels;
        if target.width != w0 || target.height != h0 {
            return Err(Error::invalid(format!(
                "image sizes differ: reference {w0}×{h0}, target {}×{}",
                target.width, target.height
            )));
        }
        if target.channels != c0 {
            return Err(Error::invalid(format!(
                "channel counts differ: reference {c0}, target {}",
                target.channels
            )));
        }
        if !target.is_finite() {
            return Err(Error::invalid("target image has non-finite values"));
        }
        if let Some(f) = init {
            if f.width != w0 || f.height != h0 {
                return Err(Error::invalid(
                    "initial flow size differs from the image size",
                ));
            }
        }
        if let Some(m) = target_mask {
            if m.len() != w0 * h0 {
                return Err(Error::invalid(
                    "target mask size differs from the image size",
                ));
            }
        }
        // With matches every warp is median filtered: the plain median outvotes the
        // matches' outliers, which skipping the first warps of a level lets through
        // (tests/sparse.rs).
        let with_matches;
        let p = if use_matches && self.params.median.plain_from > 0 {
            let mut q = self.params.clone();
            q.median.plain_from = 0;
            with_matches = q;
            &with_matches
        } else {
            &self.params
        };
        let nl = self.levels.len();
        // the target's coarser levels and data weights, each dropped once its level is done
        // (the finest level is the caller's target and mask, not copied)
        let mut coarse = coarse.unwrap_or_else(|| Self::target_pyramid(target, p));
        if coarse.len() + 1 != nl {
            return Err(Error::invalid(format!(
                "the target's pyramid has {} levels, the reference's {nl}",
                coarse.len() + 1
            )));
        }
        let mut coarse_masks: Vec<Vec<f32>> = match target_mask {
            Some(m) => {
                let img = Image::from_planes(w0, h0, 1, m.to_vec());
                self.levels[1..]
                    .iter()
                    .map(|rl| resize(&img, rl.img.width, rl.img.height).data)
                    .collect()
            }
            None => Vec::new(),
        };
        let mut u: Vec<f32> = Vec::new();
        let mut v: Vec<f32> = Vec::new();
        let (mut pw, mut ph) = (0usize, 0usize);
        let stop = p.finest_level.min(nl - 1);
        let mut ws = Workspace::default();
        let finest = &self.levels[stop].img;
        ws.reserve(finest.width * finest.height, tensor_planes(p));
        for l in (stop..nl).rev() {
            let rl = &self.levels[l];
            let (w, h) = (rl.img.width, rl.img.height);
            if l == nl - 1 {
                (u, v) = match init {
                    Some(f) => {
                        let g = f.resized(w, h);
                        (g.u, g.v)
                    }
                    None => (vec![0.0; w * h], vec![0.0; w * h]),
                };
            } else {
                let g = Flow {
                    width: pw,
                    height: ph,
                    u: std::mem::take(&mut u),
                    v: std::mem::take(&mut v),
                }
                .resized(w, h);
                (u, v) = (g.u, g.v);
            }
            // levels are popped coarsest first: the last one left is level l
            let (level_img, level_mask) = if l == 0 {
                (None, None)
            } else {
                (coarse.pop(), coarse_masks.pop())
            };
            let i2 = level_img.as_ref().unwrap_or(target);
            let tmask = level_mask.as_deref().or(target_mask);
            let lm = if use_matches {
                // by pixel: the solver takes each row's entries as one run
                let mut lm = LevelMatches::new(matches, w0, h0, w, h, p.match_radius);
                lm.sort_by_pixel();
                lm
            } else {
                LevelMatches::default()
            };
            // on a worker of the pool (a no-op when called on one): the level's parallel
            // loops then fork and join locally, not each injected from outside and waited for
            rayon::scope(|_| {
                let mut solver = LevelSolver::new(rl, i2, tmask, &lm, p, std::mem::take(&mut ws));
                solver.run(&mut u, &mut v);
                ws = solver.into_workspace();
            });
            (pw, ph) = (w, h);
            progress(nl - l, nl);
        }
        let flow = Flow {
            width: pw,
            height: ph,
            u,
            v,
        };
        Ok(if stop > 0 {
            progress(nl, nl);
            flow.resized(w0, h0)
        } else {
            flow
        })
    }
}

/// Most pyramid levels of a reference, the finest included.
const MAX_LEVELS: usize = 64;

/// Fewest operator rows (or support pixels) one rayon task of the mesh term takes.
const MESH_TASK_ROWS: usize = 512;

/// Fewest pixels one rayon task of a row-wise pass takes.
const ROW_TASK_PIXELS: usize = 8192;

/// Most memory that warping the target in all its channels at once may add over warping
/// one channel at a time (the other channels' planes): 32 MiB, a 2048² three-channel level
/// (the warp's instructions on Middlebury less than half; a 4096² level warps one channel
/// at a time, as every level did before).
const JOINT_WARP_BYTES: usize = 32 << 20;

/// Eight consecutive values of `s` from `at`.
#[inline(always)]
fn load8(s: &[f32], at: usize) -> f32x8 {
    let mut a = [0.0f32; 8];
    a.copy_from_slice(&s[at..at + 8]);
    f32x8::from(a)
}

/// Planes of the colour-constancy motion tensor per pixel: Σ_c of ix², ix·iy, iy², ix·iz,
/// iy·iz, iz² (the linearised residual's quadratic form in (du, dv, 1)).
const COLOUR_TENSOR: usize = 6;
/// Planes with the gradient-constancy tensor too: the same six sums of the residuals
/// (ixz + ixx du + ixy dv, iyz + ixy du + iyy dv).
const FULL_TENSOR: usize = 12;

/// The tensor planes a data term of `p` needs.
fn tensor_planes(p: &VariationalParams) -> usize {
    if p.gamma > 0.0 {
        FULL_TENSOR
    } else {
        COLOUR_TENSOR
    }
}

/// The data term's inputs: the motion tensors and robust-penalty parameters.
///
/// The linearised residuals are quadratic forms in the increment (du, dv, 1), so the data
/// term needs, per pixel, only the six sums over channels of each form (`np` of them, row
/// by row: row y of tensor plane k at `j[(y·np + k)·w ..]`) instead of the eight
/// derivative planes of every channel: 12 planes for any number of channels instead of 24
/// for three, and one pass over them per system instead of two.
struct DataTerm<'a> {
    j: &'a [f32],
    np: usize,
    w: usize,
    du: &'a [f32],
    dv: &'a [f32],
    outside: &'a [u8],
    mask: Option<&'a [f32]>,
    tmask: Option<&'a [f32]>,
    gamma: f32,
    eps2: f32,
    penalty: Penalty,
    /// [`VariationalParams::data_exponent`].
    exponent: f32,
}

/// `Some(m)` where `1 − exponent` is `m / 8` with `m` in 1..=7 (the data term's ψ' is then
/// a product of square roots).
fn eighths_below_one(exponent: f32) -> Option<u32> {
    let m = (1.0 - exponent) * 8.0;
    (m.fract() == 0.0 && (1.0..=7.0).contains(&m)).then_some(m as u32)
}

/// The quadratic form `t` (J11, J12, J22, J13, J23, J33) at the increment (du, dv), never
/// below zero (rounding of the expanded form).
#[inline(always)]
fn tensor_form(t: [f32x8; 6], du: f32x8, dv: f32x8) -> f32x8 {
    let two = f32x8::splat(2.0);
    let s = t[0] * du * du
        + two * t[1] * du * dv
        + t[2] * dv * dv
        + two * (t[3] * du + t[4] * dv)
        + t[5];
    s.max(f32x8::ZERO)
}

impl DataTerm<'_> {
    /// The data term's 2×2 blocks and right-hand sides of row `y`.
    #[inline(never)]
    #[allow(clippy::too_many_arguments)]
    fn row(
        &self,
        y: usize,
        a11: &mut [f32],
        a12: &mut [f32],
        a22: &mut [f32],
        b1: &mut [f32],
        b2: &mut [f32],
    ) {
        let (w, np, gamma, eps2, penalty) = (self.w, self.np, self.gamma, self.eps2, self.penalty);
        let o = y * w;
        let jr = &self.j[y * np * w..(y + 1) * np * w];
        let gradient = gamma > 0.0 && np == FULL_TENSOR;
        let (e2, g) = (f32x8::splat(eps2), f32x8::splat(gamma));
        let (a, am1) = (f32x8::splat(self.exponent), self.exponent - 1.0);
        let eighths = eighths_below_one(self.exponent);
        let psi = |s: f32x8| match (penalty, eighths) {
            // ψ'(s²) = a (s² + ε²)^(a − 1); for a = k/8, 1 − a = m/8 is a product of the
            // roots x^(1/2), x^(1/4), x^(1/8) (exact, and a third of `powf`'s work)
            (Penalty::Charbonnier, Some(m)) => {
                let r2 = (s + e2).sqrt();
                let r4 = if m & 3 != 0 { r2.sqrt() } else { r2 };
                let mut den = if m & 4 != 0 { r2 } else { f32x8::splat(1.0) };
                if m & 2 != 0 {
                    den *= r4;
                }
                if m & 1 != 0 {
                    den *= r4.sqrt();
                }
                a / den
            }
            (Penalty::Charbonnier, None) => a * (s + e2).powf(am1),
            (Penalty::Quadratic, _) => f32x8::splat(1.0),
        };
        let weight = |i: usize| -> f32 {
            if self.outside[i] != 0 {
                0.0
            } else {
                self.mask.map_or(1.0, |m| m[i]) * self.tmask.map_or(1.0, |m| m[i])
            }
        };
        // eight pixels at a time (the last group padded): a zero data weight gives zero
        // blocks (ψ' is finite)
        for x in (0..w).step_by(8) {
            let lanes = (w - x).min(8);
            let get = |s: &[f32], at: usize| -> f32x8 {
                if lanes == 8 {
                    load8(s, at)
                } else {
                    f32x8::from(std::array::from_fn::<f32, 8, _>(|l| {
                        if l < lanes {
                            s[at + l]
                        } else {
                            0.0
                        }
                    }))
                }
            };
            let mw = f32x8::from(std::array::from_fn::<f32, 8, _>(|l| {
                if l < lanes {
                    weight(o + x + l)
                } else {
                    0.0
                }
            }));
            let (dui, dvi) = (get(self.du, o + x), get(self.dv, o + x));
            let t: [f32x8; 6] = std::array::from_fn(|k| get(jr, k * w + x));
            let pd = mw * psi(tensor_form(t, dui, dvi));
            let (mut c11, mut c12, mut c22) = (pd * t[0], pd * t[1], pd * t[2]);
            let (mut c1, mut c2) = (-(pd * t[3]), -(pd * t[4]));
            if gradient {
                let q: [f32x8; 6] = std::array::from_fn(|k| get(jr, (COLOUR_TENSOR + k) * w + x));
                let pg = mw * g * psi(tensor_form(q, dui, dvi));
                c11 += pg * q[0];
                c12 += pg * q[1];
                c22 += pg * q[2];
                c1 -= pg * q[3];
                c2 -= pg * q[4];
            }
            let (c11, c12, c22) = (c11.to_array(), c12.to_array(), c22.to_array());
            let (c1, c2) = (c1.to_array(), c2.to_array());
            a11[x..x + lanes].copy_from_slice(&c11[..lanes]);
            a12[x..x + lanes].copy_from_slice(&c12[..lanes]);
            a22[x..x + lanes].copy_from_slice(&c22[..lanes]);
            b1[x..x + lanes].copy_from_slice(&c1[..lanes]);
            b2[x..x + lanes].copy_from_slice(&c2[..lanes]);
        }
    }
}

/// `*t = v` for the first channel, `*t += v` for the others.
#[inline(always)]
fn put<const FIRST: bool>(t: &mut f32, v: f32) {
    if FIRST {
        *t = v;
    } else {
        *t += v;
    }
}

/// Adds (`FIRST`: writes, with no zeroing pass) a channel's contribution to row `y` of the
/// motion tensors (`out`, `np` sub-rows of `w`): from the channel's first derivatives `ix`,
/// `iy` and temporal difference `iz` (whole planes), the second derivatives of the row with
/// the same 5-point stencils ([`deriv_x_row`], [`deriv_y_row`]) into `scratch` (5·w).
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn tensor_row<const FIRST: bool>(
    ix: &[f32],
    iy: &[f32],
    iz: &[f32],
    w: usize,
    h: usize,
    y: usize,
    out: &mut [f32],
    scratch: &mut [f32],
    z2: f32,
) {
    let put = put::<FIRST>;
    let r = y * w..(y + 1) * w;
    let (x0, y0, z0) = (&ix[r.clone()], &iy[r.clone()], &iz[r]);
    {
        let (a, rest) = out.split_at_mut(w);
        let (b, rest) = rest.split_at_mut(w);
        let (c, rest) = rest.split_at_mut(w);
        let (d, rest) = rest.split_at_mut(w);
        let (e, rest) = rest.split_at_mut(w);
        let f = &mut rest[..w];
        for x in 0..w {
            let (mut gx, mut gy, mut gz) = (x0[x], y0[x], z0[x]);
            if z2 > 0.0 {
                let n = (gx * gx + gy * gy + z2).sqrt().recip();
                (gx, gy, gz) = (gx * n, gy * n, gz * n);
            }
            put(&mut a[x], gx * gx);
            put(&mut b[x], gx * gy);
            put(&mut c[x], gy * gy);
            put(&mut d[x], gx * gz);
            put(&mut e[x], gy * gz);
            put(&mut f[x], gz * gz);
        }
    }
    if out.len() < FULL_TENSOR * w {
        return;
    }
    let (ixx, rest) = scratch.split_at_mut(w);
    let (ixy, rest) = rest.split_at_mut(w);
    let (iyy, rest) = rest.split_at_mut(w);
    let (ixz, iyz) = rest.split_at_mut(w);
    deriv_x_row(x0, ixx);
    deriv_y_row(ix, w, h, y, ixy);
    deriv_y_row(iy, w, h, y, iyy);
    deriv_x_row(z0, ixz);
    deriv_y_row(iz, w, h, y, &mut iyz[..w]);
    let g = &mut out[COLOUR_TENSOR * w..FULL_TENSOR * w];
    let (a, rest) = g.split_at_mut(w);
    let (b, rest) = rest.split_at_mut(w);
    let (c, rest) = rest.split_at_mut(w);
    let (d, rest) = rest.split_at_mut(w);
    let (e, f) = rest.split_at_mut(w);
    for x in 0..w {
        let (xx, xy, yy, xz, yz) = (ixx[x], ixy[x], iyy[x], ixz[x], iyz[x]);
        // the x-derivative's constraint p = (xx, xy | xz) and the y-derivative's
        // q = (xy, yy | yz), each normalised on its own
        let (mut p, mut q) = ([xx, xy, xz], [xy, yy, yz]);
        if z2 > 0.0 {
            let n1 = (xx * xx + xy * xy + z2).sqrt().recip();
            let n2 = (xy * xy + yy * yy + z2).sqrt().recip();
            p = p.map(|t| t * n1);
            q = q.map(|t| t * n2);
        }
        put(&mut a[x], p[0] * p[0] + q[0] * q[0]);
        put(&mut b[x], p[0] * p[1] + q[0] * q[1]);
        put(&mut c[x], p[1] * p[1] + q[1] * q[1]);
        put(&mut d[x], p[0] * p[2] + q[0] * q[2]);
        put(&mut e[x], p[1] * p[2] + q[1] * q[2]);
        put(&mut f[x], p[2] * p[2] + q[2] * q[2]);
    }
}

/// Row `y` of [`LevelSolver::occlusion`]: `e2` the squared data residual summed over the
/// channels, `ie` = 1/(2σₑ² · channels), `id` = 1/(2σ_d²) (0: no divergence term).
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn occlusion_row(
    e2: &[f32],
    u: &[f32],
    v: &[f32],
    w: usize,
    h: usize,
    y: usize,
    ie: f32,
    id: f32,
    row: &mut [f32],
) {
    let (ym, yp) = (y.saturating_sub(1), (y + 1).min(h - 1));
    // central differences, one-sided at the border
    let sy = 1.0 / (yp - ym).max(1) as f32;
    let (ur, vm, vp) = (&u[y * w..][..w], &v[ym * w..][..w], &v[yp * w..][..w]);
    let er = &e2[y * w..][..w];
    for (x, o) in row.iter_mut().enumerate().take(w) {
        let (xm, xp) = (x.saturating_sub(1), (x + 1).min(w - 1));
        let sx = if xp - xm == 2 { 0.5 } else { 1.0 };
        let div = (ur[xp] - ur[xm]) * sx + (vp[x] - vm[x]) * sy;
        let dn = div.min(0.0);
        // floored: where a whole window is occluded its weighted median stays a weighted
        // median of its flow (the centre's colour and spatial weights are 1), instead of
        // the smallest value of weights that all underflowed to 0
        *o = (-(er[x] * ie) - dn * dn * id).exp().max(MIN_VISIBILITY);
    }
}

/// The smallest occlusion weight of [`occlusion_row`].
const MIN_VISIBILITY: f32 = 1e-6;

/// Row `y` of the smoothness weights α ψ'(|∇(u + du)|² + |∇(v + dv)|²) (forward
/// differences, zero across the last column and row).
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn smoothness_row(
    u: &[f32],
    v: &[f32],
    du: &[f32],
    dv: &[f32],
    w: usize,
    h: usize,
    y: usize,
    alpha: f32,
    eps2: f32,
    penalty: Penalty,
    out: &mut [f32],
) {
    let o = y * w;
    let r = o..o + w;
    let (u0, v0, du0, dv0) = (&u[r.clone()], &v[r.clone()], &du[r.clone()], &dv[r]);
    // x differences
    for x in 0..w - 1 {
        let ux = u0[x + 1] + du0[x + 1] - u0[x] - du0[x];
        let vx = v0[x + 1] + dv0[x + 1] - v0[x] - dv0[x];
        out[x] = ux * ux + vx * vx;
    }
    out[w - 1] = 0.0;
    if y + 1 < h {
        let r1 = o + w..o + 2 * w;
        let (u1, v1, du1, dv1) = (&u[r1.clone()], &v[r1.clone()], &du[r1.clone()], &dv[r1]);
        for x in 0..w {
            let uy = u1[x] + du1[x] - u0[x] - du0[x];
            let vy = v1[x] + dv1[x] - v0[x] - dv0[x];
            out[x] += uy * uy + vy * vy;
        }
    }
    match penalty {
        Penalty::Charbonnier => out
            .iter_mut()
            .for_each(|t| *t = alpha * 0.5 / (*t + eps2).sqrt()),
        Penalty::Quadratic => out.iter_mut().for_each(|t| *t = alpha),
    }
}

/// The smoothness weights of row `y`'s edges to the row below: the mean of the two
/// pixels' weights `phi`, 0 in the last row.
#[inline]
fn edges_below(phi: &[f32], w: usize, h: usize, y: usize, out: &mut [f32]) {
    if y + 1 < h {
        let (p0, p1) = (&phi[y * w..(y + 1) * w], &phi[(y + 1) * w..(y + 2) * w]);
        for x in 0..w {
            out[x] = 0.5 * (p0[x] + p1[x]);
        }
    } else {
        out.iter_mut().for_each(|e| *e = 0.0);
    }
}

/// Adds row `y` of the smoothness term's pull on the current flow component `f`,
/// Σ_n w_n (f_n − f), to `b`, from the row's edge weights: to the right (`wx`), below
/// (`wy`) and above (`wy_up`, unread in row 0).
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn smoothness_rhs_row(
    f: &[f32],
    wx: &[f32],
    wy: &[f32],
    wy_up: &[f32],
    w: usize,
    h: usize,
    y: usize,
    b: &mut [f32],
) {
    let o = y * w;
    let f0 = &f[o..o + w];
    for x in 0..w - 1 {
        b[x] += wx[x] * (f0[x + 1] - f0[x]);
    }
    for x in 1..w {
        b[x] += wx[x - 1] * (f0[x - 1] - f0[x]);
    }
    if y + 1 < h {
        let f1 = &f[o + w..o + 2 * w];
        for x in 0..w {
            b[x] += wy[x] * (f1[x] - f0[x]);
        }
    }
    if y > 0 {
        let fm = &f[o - w..o];
        for x in 0..w {
            b[x] += wy_up[x] * (fm[x] - f0[x]);
        }
    }
}

/// The level solver's buffers, carried from one level to the next by
/// [`Reference::flow_with`]. The levels are solved coarse to fine, each larger than the
/// last: with the capacity of the finest reserved ([`Workspace::reserve`]), a buffer grows
/// by each level's extra pixels only, zeroed by the pool's workers, and keeps the last
/// level's values in front, which every pass overwrites before it reads them; the packed
/// solver, whose padding must be zero, is zeroed whole, in parallel. Each level allocated
/// and zeroed all its planes on one thread before: 4-5 ms of a `fast` 640×480 flow of
/// 60-70 ms on two threads.
#[derive(Default)]
struct Workspace {
    /// Four planes of scratch for one channel at a time (the warped channel, the
    /// pre-smoothing buffer, blended image, temporal difference, derivatives); the first
    /// holds the smoothness weights.
    t: [Vec<f32>; 4],
    /// The target warped in all its channels at once, where those planes are small
    /// enough ([`JOINT_WARP_BYTES`]): the interpolation weights are then computed once per
    /// pixel instead of once per channel. None where each channel is warped by itself.
    warped: Option<Image>,
    /// Target data weight at this level, warped by the current flow (empty without one).
    tmask_w: Vec<f32>,
    outside: Vec<u8>,
    /// Motion tensors ([`DataTerm`]), row-interleaved.
    j: Vec<f32>,
    /// The increment (natural layout) between the packed solver's sweeps.
    du: Vec<f32>,
    dv: Vec<f32>,
    // mesh term, per pixel of the operator's support (in its order): the implicit
    // diagonal and the explicit coupling; per operator row: the robust weight
    dm: Vec<f32>,
    gu: Vec<f32>,
    gv: Vec<f32>,
    cm: Vec<f32>,
    /// M (u + du) per operator row.
    mu: Vec<f32>,
    mv: Vec<f32>,
    median: MedianScratch,
    /// Occlusion likelihood per pixel for the weighted median (empty when unused).
    occ: Vec<f32>,
    /// The packed red-black solver of each warp's linear system.
    rb: RedBlack,
}

impl Workspace {
    /// Capacity for a level of `n` pixels in the image-sized buffers (untouched memory
    /// until a level uses it).
    fn reserve(&mut self, n: usize, np: usize) {
        for v in self.t.iter_mut().chain([&mut self.du, &mut self.dv]) {
            v.reserve_exact(n);
        }
        self.j.reserve_exact(np * n);
        self.outside.reserve_exact(n);
    }
}

/// Work buffers of one level, allocated once and reused by every warp.
struct LevelSolver<'a> {
    rl: &'a RefLevel,
    i2: &'a Image,
    /// Sparse matches spread onto this level's pixels (empty: no match term).
    matches: &'a LevelMatches,
    p: &'a VariationalParams,
    w: usize,
    h: usize,
    nc: usize,
    /// Target data weight at this level (warped into `ws.tmask_w`).
    tmask: Option<&'a [f32]>,
    /// Tensor planes: [`FULL_TENSOR`] with the gradient term, else [`COLOUR_TENSOR`].
    np: usize,
    /// The buffers, sized for this level.
    ws: Workspace,
}

#[inline]
fn psi_deriv(s2: f32, eps2: f32, penalty: Penalty) -> f32 {
    match penalty {
        Penalty::Charbonnier => 0.5 / (s2 + eps2).sqrt(),
        Penalty::Quadratic => 1.0,
    }
}

impl<'a> LevelSolver<'a> {
    /// The solver of level `rl`, in the buffers of `ws` (given back by
    /// [`LevelSolver::into_workspace`]).
    fn new(
        rl: &'a RefLevel,
        i2: &'a Image,
        tmask: Option<&'a [f32]>,
        matches: &'a LevelMatches,
        p: &'a VariationalParams,
        mut ws: Workspace,
    ) -> Self {
        use crate::image::par_resize;
        let (w, h, nc) = (rl.img.width, rl.img.height, rl.img.channels);
        let n = w * h;
        let np = tensor_planes(p);
        for b in ws.t.iter_mut().chain([&mut ws.du, &mut ws.dv]) {
            par_resize(b, n, 0.0, false);
        }
        let joint = nc > 1 && (nc - 1) * n * std::mem::size_of::<f32>() <= JOINT_WARP_BYTES;
        ws.warped = joint.then(|| {
            let mut d = ws.warped.take().map(|img| img.data).unwrap_or_default();
            par_resize(&mut d, nc * n, 0.0, false);
            Image::from_planes(w, h, nc, d)
        });
        par_resize(&mut ws.j, np * n, 0.0, false);
        if tmask.is_some() {
            par_resize(&mut ws.tmask_w, n, 1.0, true);
        } else {
            ws.tmask_w.clear();
        }
        par_resize(&mut ws.outside, n, 0, false);
        ws.rb.reset(w, h, rl.mesh.is_some());
        LevelSolver {
            rl,
            i2,
            matches,
            p,
            w,
            h,
            nc,
            tmask,
            np,
            ws,
        }
    }

    /// The buffers, for the next level.
    fn into_workspace(self) -> Workspace {
        self.ws
    }

    fn run(&mut self, u: &mut [f32], v: &mut [f32]) {
        let rl = self.rl;
        for warp in 0..self.p.warps {
            let every = self.p.median.weighted_every.max(1);
            let weighted = warp + 1 == self.p.warps || (warp + 1) % every == 0;
            let occlusion = weighted
                && self.p.median.radius > 0
                && self.p.median.weighted_radius > 0
                && self.p.median.sigma_occ_error > 0.0;
            self.linearise(u, v, occlusion);
            let deformed: Option<(MeshOperator, PackedOperator)>;
            let op: Option<(&MeshOperator, &PackedOperator)> = match &rl.mesh {
                Some((mesh, op, packed)) => {
                    if self.p.deformed_weights {
                        let pos: Vec<[f32; 2]> = mesh
                            .verts
                            .iter()
                            .map(|q| {
                                let st =
                                    super::laplacian::bilinear_stencil(q[0], q[1], self.w, self.h);
                                let (mut fu, mut fv) = (0.0, 0.0);
                                for (i, b) in st {
                                    fu += b * u[i as usize];
                                    fv += b * v[i as usize];
                                }
                                [q[0] + fu, q[1] + fv]
                            })
                            .collect();
                        // fall back to rest weights if the operator cannot be built
                        deformed = MeshOperator::new(mesh, &pos, self.w, self.h).ok().map(|d| {
                            let pd = PackedOperator::new(&d, self.w);
                            (d, pd)
                        });
                        Some(deformed.as_ref().map_or((op, packed), |(d, pd)| (d, pd)))
                    } else {
                        Some((op, packed))
                    }
                }
                None => None,
            };
            for d in [&mut self.ws.du, &mut self.ws.dv] {
                d.par_chunks_mut(ROW_TASK_PIXELS).for_each(|c| c.fill(0.0));
            }
            for _ in 0..self.p.inner {
                self.build_system(u, v, op);
                for _ in 0..self.p.sor_iters {
                    if let Some(op) = op {
                        self.mesh_residual(u, v, op.0, op.1);
                    }
                    self.ws.rb.half_sweep(0, self.p.omega);
                    self.ws.rb.half_sweep(1, self.p.omega);
                }
                self.ws.rb.unpack(&mut self.ws.du, &mut self.ws.dv);
            }
            if std::env::var("UVT_DEBUG").is_ok() {
                let m = self.ws.du.iter().fold(0.0f32, |a, b| a.max(b.abs()));
                let g = self.ws.gu.iter().fold(0.0f32, |a, b| a.max(b.abs()));
                let d = self.ws.dm.iter().fold(0.0f32, |a, b| a.max(b.abs()));
                let c = self.ws.cm.iter().fold(0.0f32, |a, b| a.max(b.abs()));
                eprintln!(
                    "level {}x{} max du {m} gu {g} dm {d} cm {c}",
                    self.w, self.h
                );
            }
            for i in 0..u.len() {
                u[i] += self.ws.du[i];
                v[i] += self.ws.dv[i];
            }
            if weighted || warp >= self.p.median.plain_from {
                let occ = if occlusion {
                    self.occlusion(u, v);
                    Some(&self.ws.occ[..])
                } else {
                    None
                };
                filter_flow(
                    u,
                    v,
                    &rl.img,
                    &self.p.median,
                    weighted,
                    occ,
                    &mut self.ws.median,
                );
            }
        }
    }

    /// The occlusion likelihood of each pixel, in place of the squared residual in
    /// `self.ws.occ` ([`Self::linearise`]): exp(−e²/2σₑ²) · exp(−d²/2σ_d²), e² the mean over
    /// the channels of the squared difference between the (pre-smoothed) reference and
    /// the target warped by this warp's starting flow, d the divergence of the updated
    /// flow (u, v) (central differences) where negative, else 0.
    fn occlusion(&mut self, u: &[f32], v: &[f32]) {
        let (w, h, nc) = (self.w, self.h, self.nc);
        let mp = &self.p.median;
        let ie = 1.0 / (2.0 * mp.sigma_occ_error * mp.sigma_occ_error * nc as f32);
        let id = if mp.sigma_occ_div > 0.0 {
            1.0 / (2.0 * mp.sigma_occ_div * mp.sigma_occ_div)
        } else {
            0.0
        };
        // into the free scratch plane (the smoothness weights are rebuilt each warp), then
        // swapped in
        let e2 = &self.ws.occ;
        self.ws.t[0]
            .par_chunks_mut(w)
            .enumerate()
            .for_each(|(y, row)| occlusion_row(e2, u, v, w, h, y, ie, id, row));
        std::mem::swap(&mut self.ws.occ, &mut self.ws.t[0]);
    }

    /// Warps the target by the current flow and computes the motion tensors, one channel
    /// at a time.
    fn linearise(&mut self, u: &[f32], v: &[f32], residual: bool) {
        let (w, h, nc, np) = (self.w, self.h, self.nc, self.np);
        if let Some(tm) = &self.tmask {
            self.ws
                .tmask_w
                .par_chunks_mut(w)
                .enumerate()
                .for_each(|(y, row)| {
                    for (x, t) in row.iter_mut().enumerate() {
                        let i = y * w + x;
                        *t = crate::image::sample_bilinear(
                            tm,
                            w,
                            h,
                            x as f32 + u[i],
                            y as f32 + v[i],
                        );
                    }
                });
        }
        let rows = (ROW_TASK_PIXELS / w.max(1)).max(1);
        let [ta, tb, tc, td] = &mut self.ws.t;
        if let Some(all) = &mut self.ws.warped {
            // every channel at once, the out-of-image flags with them (the same values as
            // one channel at a time)
            warp_into(self.i2, u, v, all, Some(&mut self.ws.outside[..]));
        }
        for c in 0..nc {
            let i1 = self.rl.smooth.plane(c);
            // the target's channel warped by the flow (td, or its plane of the joint warp;
            // the out-of-image flags with the first), pre-smoothed into tb (ta: the blur's
            // buffer)
            if let Some(all) = &self.ws.warped {
                gaussian_blur_plane(all.plane(c), w, h, self.p.presmooth, tb, ta);
            } else {
                let flags = if c == 0 {
                    Some(&mut self.ws.outside[..])
                } else {
                    None
                };
                warp_channel_into(self.i2, c, u, v, td, flags);
                gaussian_blur_plane(td, w, h, self.p.presmooth, tb, ta);
            }
            // blended image for the spatial derivatives (ta), temporal difference (tc); with
            // `residual`, its square summed over the channels into occ
            let i2w = &*tb;
            let blend = |i: usize, b: &mut f32, z: &mut f32| {
                *b = 0.5 * (i1[i] + i2w[i]);
                *z = i2w[i] - i1[i];
            };
            if residual {
                self.ws.occ.resize(w * h, 0.0);
                ta.par_iter_mut()
                    .zip(tc.par_iter_mut())
                    .zip(self.ws.occ.par_iter_mut())
                    .enumerate()
                    .with_min_len(ROW_TASK_PIXELS)
                    .for_each(|(i, ((b, z), e))| {
                        blend(i, b, z);
                        *e = if c == 0 { 0.0 } else { *e } + *z * *z;
                    });
            } else {
                ta.par_iter_mut()
                    .zip(tc.par_iter_mut())
                    .enumerate()
                    .with_min_len(ROW_TASK_PIXELS)
                    .for_each(|(i, (b, z))| blend(i, b, z));
            }
            // ix into tb, iy into td (both read only above)
            deriv_x(ta, w, tb);
            deriv_y(ta, w, h, td);
            let (ix, iy, iz) = (&*tb, &*td, &*tc);
            let z2 = self.p.normalise * self.p.normalise;
            self.ws
                .j
                .par_chunks_mut(np * w)
                .enumerate()
                .with_min_len(rows)
                .for_each_init(
                    || vec![0.0f32; 5 * w],
                    |scratch, (y, out)| {
                        if c == 0 {
                            tensor_row::<true>(ix, iy, iz, w, h, y, out, scratch, z2)
                        } else {
                            tensor_row::<false>(ix, iy, iz, w, h, y, out, scratch, z2)
                        }
                    },
                );
        }
    }

    /// Robust weights from the current iterate and the per-pixel 2×2 systems, packed into
    /// the red-black solver row by row (no image-sized planes of the system).
    fn build_system(&mut self, u: &[f32], v: &[f32], op: Option<(&MeshOperator, &PackedOperator)>) {
        let (w, h) = (self.w, self.h);
        let p = self.p;
        let eps2 = p.epsilon * p.epsilon;
        // mesh term: robust weights per vertex row and the diagonal of Mᵀ C M (per support
        // pixel)
        if let Some((op, pk)) = op {
            let (du, dv) = (&self.ws.du, &self.ws.dv);
            self.ws.cm.resize(op.rows(), 0.0);
            self.ws
                .cm
                .par_iter_mut()
                .enumerate()
                .with_min_len(MESH_TASK_ROWS)
                .for_each(|(k, cm)| {
                    *cm = 0.0;
                    if !op.active[k] {
                        return;
                    }
                    let (cols, vals) = op.row(k);
                    let (mut mu, mut mv) = (0.0f32, 0.0f32);
                    for (&c, &x) in cols.iter().zip(vals) {
                        let c = c as usize;
                        mu += x * (u[c] + du[c]);
                        mv += x * (v[c] + dv[c]);
                    }
                    *cm = p.zeta
                        * op.areas[k]
                        * psi_deriv(mu * mu + mv * mv, eps2, Penalty::Charbonnier);
                });
            // Gershgorin bound of Mᵀ C M: dm_i = Σ_k c_k |M_ki| ‖M_k‖₁ ≥ Σ_j |(MᵀCM)_ij|, so
            // the splitting (rest + diag(dm)) − (diag(dm) − MᵀCM) has a positive
            // semi-definite explicit part and the iteration converges. Gathered per support
            // pixel through the transpose, whose rows increase: the sums of a scatter over
            // the rows, in the same order.
            let cm = &self.ws.cm;
            self.ws.dm.resize(op.support.len(), 0.0);
            self.ws
                .dm
                .par_iter_mut()
                .enumerate()
                .with_min_len(MESH_TASK_ROWS)
                .for_each(|(s, dm)| {
                    let mut acc = 0.0f32;
                    for e in pk.tstart[s] as usize..pk.tstart[s + 1] as usize {
                        let k = pk.trow[e] as usize;
                        acc += cm[k] * pk.tval[e].abs() * pk.l1[k];
                    }
                    *dm = acc;
                });
        }
        // smoothness weights: α ψ'(|∇(u+du)|² + |∇(v+dv)|²) per pixel (forward differences),
        // averaged onto the edges to the right and below as each row is packed
        let (alpha, penalty) = (p.alpha, p.penalty);
        let rows = (ROW_TASK_PIXELS / w.max(1)).max(1);
        {
            let (du, dv) = (&self.ws.du, &self.ws.dv);
            self.ws.t[0]
                .par_chunks_mut(w)
                .enumerate()
                .with_min_len(rows)
                .for_each(|(y, row)| {
                    smoothness_row(u, v, du, dv, w, h, y, alpha, eps2, penalty, row)
                });
        }
        let dt = DataTerm {
            j: &self.ws.j,
            np: self.np,
            w,
            du: &self.ws.du,
            dv: &self.ws.dv,
            outside: &self.ws.outside,
            mask: self.rl.mask.as_deref(),
            tmask: self.tmask.map(|_| &self.ws.tmask_w[..]),
            gamma: p.gamma,
            eps2,
            penalty,
            exponent: p.data_exponent,
        };
        let phi = &self.ws.t[0];
        let (du, dv) = (&self.ws.du, &self.ws.dv);
        let lm = self.matches;
        let (beta, me2) = (p.match_weight, p.match_epsilon * p.match_epsilon);
        let support = op.map(|o| &o.0.support[..]);
        let dm = &self.ws.dm;
        self.ws
            .rb
            .load_rows(p.damping * p.alpha, du, dv, |y, row: &mut SystemRow| {
                // data term
                dt.row(
                    y,
                    &mut row.a11,
                    &mut row.a12,
                    &mut row.a22,
                    &mut row.b1,
                    &mut row.b2,
                );
                // edge weights: the mean of the two pixels' weights, 0 across the borders
                let o = y * w;
                let p0 = &phi[o..o + w];
                for x in 0..w - 1 {
                    row.wx[x] = 0.5 * (p0[x] + p0[x + 1]);
                }
                row.wx[w - 1] = 0.0;
                edges_below(phi, w, h, y, &mut row.wy);
                if y > 0 {
                    edges_below(phi, w, h, y - 1, &mut row.wy_up);
                }
                // right-hand side: subtract the smoothness gradient of the current flow
                smoothness_rhs_row(u, &row.wx, &row.wy, &row.wy_up, w, h, y, &mut row.b1);
                smoothness_rhs_row(v, &row.wx, &row.wy, &row.wy_up, w, h, y, &mut row.b2);
                // match term: β ρ b ψ'(|u + du − d|²) on the diagonal, and its pull towards d
                for k in lm.range(o, o + w) {
                    let i = lm.idx[k] as usize;
                    let (ru, rv) = (lm.du[k] - u[i], lm.dv[k] - v[i]);
                    let (eu, ev) = (du[i] - ru, dv[i] - rv);
                    let phi = beta
                        * lm.weight[k]
                        * psi_deriv(eu * eu + ev * ev, me2, Penalty::Charbonnier);
                    let x = i - o;
                    row.a11[x] += phi;
                    row.a22[x] += phi;
                    row.b1[x] += phi * ru;
                    row.b2[x] += phi * rv;
                }
                // the mesh term's implicit diagonal
                row.diag.iter_mut().for_each(|d| *d = 0.0);
                if let Some(sup) = support {
                    let a = sup.partition_point(|&c| (c as usize) < o);
                    let b = sup.partition_point(|&c| (c as usize) < o + w);
                    for s in a..b {
                        row.diag[sup[s] as usize - o] = dm[s];
                    }
                }
            });
    }

    /// gu, gv = Mᵀ C M (u + du) minus the diagonal part, for the current du (Jacobi
    /// treatment of the mesh coupling inside each SOR sweep), into the packed solver's
    /// explicit term.
    fn mesh_residual(&mut self, u: &[f32], v: &[f32], op: &MeshOperator, pk: &PackedOperator) {
        // (M (u + du))_k per operator row, then (Mᵀ C M (u + du))_s per support pixel
        // through the transpose (its entries in increasing k: the sums in the same order as
        // a scatter over the rows would make them)
        let rows = op.rows();
        self.ws.mu.resize(rows, 0.0);
        self.ws.mv.resize(rows, 0.0);
        self.ws.gu.resize(op.support.len(), 0.0);
        self.ws.gv.resize(op.support.len(), 0.0);
        let (rb, pcols, cm) = (&self.ws.rb, &pk.pcols, &self.ws.cm);
        self.ws
            .mu
            .par_iter_mut()
            .zip(self.ws.mv.par_iter_mut())
            .enumerate()
            .with_min_len(MESH_TASK_ROWS)
            .for_each(|(k, (mu, mv))| {
                (*mu, *mv) = (0.0, 0.0);
                if cm[k] == 0.0 {
                    return;
                }
                let (a, b) = (op.row_start[k] as usize, op.row_start[k + 1] as usize);
                let (cols, vals, pc) = (&op.cols[a..b], &op.vals[a..b], &pcols[a..b]);
                for ((&c, &x), &f) in cols.iter().zip(vals).zip(pc) {
                    let c = c as usize;
                    let (du, dv) = rb.get_flat(f);
                    *mu += x * (u[c] + du);
                    *mv += x * (v[c] + dv);
                }
            });
        let (mu, mv, dm) = (&self.ws.mu, &self.ws.mv, &self.ws.dm);
        let (tstart, trow, tval, psupport) = (&pk.tstart, &pk.trow, &pk.tval, &pk.psupport);
        self.ws
            .gu
            .par_iter_mut()
            .zip(self.ws.gv.par_iter_mut())
            .enumerate()
            .with_min_len(MESH_TASK_ROWS)
            .for_each(|(s, (gu, gv))| {
                let (mut su, mut sv) = (0.0f32, 0.0f32);
                for e in tstart[s] as usize..tstart[s + 1] as usize {
                    let k = trow[e] as usize;
                    let ck = cm[k];
                    if ck == 0.0 {
                        continue;
                    }
                    su += ck * tval[e] * mu[k];
                    sv += ck * tval[e] * mv[k];
                }
                // remove the diagonal part acting on du (it is treated implicitly)
                let (du, dv) = rb.get_flat(psupport[s]);
                (*gu, *gv) = (su - dm[s] * du, sv - dm[s] * dv);
            });
        for (s, &f) in pk.psupport.iter().enumerate() {
            self.ws
                .rb
                .set_explicit_flat(f, self.ws.gu[s], self.ws.gv[s]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn occlusion_weights_have_their_known_values() {
        let (w, h) = (6, 4);
        let (ie, id) = (1.0 / (2.0 * 0.04 * 0.04), 1.0 / (2.0 * 0.3 * 0.3));
        let zero = vec![0.0f32; w * h];
        let mut row = vec![0.0f32; w];
        // no residual, no motion: visible
        occlusion_row(&zero, &zero, &zero, w, h, 1, ie, id, &mut row);
        assert!(row.iter().all(|&o| o == 1.0), "{row:?}");
        // a residual of one σₑ: exp(−1/2)
        let e2 = vec![0.04f32 * 0.04; w * h];
        occlusion_row(&e2, &zero, &zero, w, h, 1, ie, id, &mut row);
        assert!(row.iter().all(|&o| (o - (-0.5f32).exp()).abs() < 1e-5));
        // a flow converging at one σ_d a pixel, u = −0.3 x: exp(−1/2), at the borders
        // too (one-sided differences); diverging: visible
        for (slope, want) in [(-0.3f32, (-0.5f32).exp()), (0.3, 1.0)] {
            let u: Vec<f32> = (0..w * h).map(|i| slope * (i % w) as f32).collect();
            occlusion_row(&zero, &u, &zero, w, h, 2, ie, id, &mut row);
            assert!(
                row.iter().all(|&o| (o - want).abs() < 1e-5),
                "{slope}: {row:?}"
            );
        }
        // a residual far beyond σₑ: floored, not 0
        let big = vec![3.0f32; w * h];
        occlusion_row(&big, &zero, &zero, w, h, 0, ie, id, &mut row);
        assert!(row.iter().all(|&o| o == MIN_VISIBILITY));
    }
}
