//! Dense two-frame optical flow: `I1(x) ≈ I2(x + w(x))`.
//!
//! Methods: `laplacian` (Brox data term, robust smoothness and the Laplacian cotangent mesh
//! term of Li, Cosker and Brown), `brox` (the same without the mesh term), `hs`
//! (Horn-Schunck, coarse to fine with warping) and `lk` (pyramidal iterative Lucas-Kanade).
//!
//! ```
//! use uvtrack::flow::{estimate, FlowConfig, Method};
//! use uvtrack::image::Image;
//! let a = Image::from_planes(32, 24, 1, (0..32 * 24).map(|i| ((i % 32) as f32 * 0.3).sin() * 0.5 + 0.5).collect());
//! let out = estimate(&a, &a, &FlowConfig::new(Method::Brox), &mut |_, _| {}).unwrap();
//! assert!(out.flow.u.iter().all(|u| u.abs() < 1e-3));
//! ```

pub mod classic;
pub mod features;
pub mod field;
pub mod laplacian;
pub mod median;
pub mod metrics;
pub mod parametric;
pub mod sor;
pub mod sparse;
pub mod variational;

pub use classic::{lucas_kanade, LkParams};
pub use features::{
    consistent, detect_features, match_detected, match_features, FeatureParams, Features,
};
pub use field::{flow_error, Flow, FlowError};
pub use sparse::Match;
pub use variational::{Penalty, Reference, VariationalParams};

use crate::error::Result;
use crate::geom::TriMesh2;
use crate::image::Image;

/// The flow methods.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Brox data term + robust smoothness + Laplacian cotangent mesh term (the default).
    Laplacian,
    /// Brox et al. 2004: the same without the mesh term.
    Brox,
    /// Horn-Schunck, coarse to fine with warping.
    Hs,
    /// Pyramidal iterative Lucas-Kanade.
    Lk,
}

impl Method {
    /// Lower-case name as used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Method::Laplacian => "laplacian",
            Method::Brox => "brox",
            Method::Hs => "hs",
            Method::Lk => "lk",
        }
    }
}

/// Where the Laplacian term's mesh comes from.
#[derive(Clone, Debug)]
pub enum MeshSpec {
    /// A regular triangulated grid with this vertex spacing in pixels (finest level).
    Grid(f32),
    /// Any triangle mesh in texel coordinates of the images.
    Mesh(TriMesh2),
}

/// Default vertex spacing of the regular grid mesh (pixels), as in the paper.
pub const DEFAULT_GRID_SPACING: f32 = 10.0;

/// A ladder of speed against accuracy, as DIS has ([`FlowConfig::preset`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// 10.8-11.0× faster than `balanced` on Middlebury and 31× on a 1024² pair (measured
    /// through the CLI, each beside `balanced` in one run, best of five), at 1.93× its mean EPE on
    /// Middlebury (0.418 against 0.217): the two finest pyramid levels skipped
    /// (the flow solved at 0.75² ≈ 0.56 of the resolution, then interpolated), two warps a
    /// level, about half the sweeps, a plain 3×3 median only. A preview.
    Fast,
    /// The documented defaults of each method.
    Balanced,
    /// Slower and more accurate: a finer pyramid, more warps and sweeps, a larger weighted
    /// median.
    Accurate,
}

impl Preset {
    /// Lower-case name as used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Fast => "fast",
            Preset::Balanced => "balanced",
            Preset::Accurate => "accurate",
        }
    }

    /// The preset applied to the variational parameters `p` (the `balanced` values of a
    /// method): only the schedule (pyramid, warps, sweeps, median) changes, never the
    /// energy's weights.
    pub fn apply(self, p: &mut VariationalParams) {
        match self {
            Preset::Balanced => {}
            Preset::Fast => {
                // measured on Middlebury (tools/tune; instructions on one thread, load
                // excluded) against the schedules around it: these give mean EPE 0.418
                // (1.93× balanced's 0.2170 since its weighted median has occlusion
                // weights, 1.84× its 0.2268 before; 0.441 against 0.239 before the data
                // term's normalisation) at 1/10.7 of balanced's instructions when balanced
                // had 15 sweeps (1/8.0 of its time since it has 10, in one process, best
                // of three); the former schedule (ratio 0.6, one level skipped, two warps
                // of 15 sweeps, 5×5 median) 0.408 at about 1/8; a 5×5 median 0.428 at
                // 1/8.9; one warp of 15 sweeps 0.460 at 1/13. One warp of balanced's
                // sweeps and median gives 0.433 at 1/10.2 of the time, but leaves a
                // 2.5-pixel shift of a 96×80 image at 1.5 pixels of error (too few levels
                // for one warp each). Three levels skipped with the occlusion-weighted 9×9
                // median on the last warp: 0.416 / 0.418 with 10 / 8 sweeps at 0.95 /
                // 0.94 of these instructions, 0.408 with a 5×5 plain median at 1.02, 0.440
                // with a 7×7 weighted median and 8 sweeps at 0.83 (RubberWhale and
                // Urban2, one thread); three levels skipped alone: 0.492
                p.warps = p.warps.min(2);
                p.sor_iters = p.sor_iters.div_ceil(2);
                p.median.radius = p.median.radius.min(1);
                p.median.weighted_radius = 0;
                // both warps filtered (leaving the first unfiltered, as balanced leaves
                // its first two: 0.418 against 0.415)
                p.median.plain_from = 0;
                p.finest_level = 2;
                p.mesh_levels = p.mesh_levels.max(p.finest_level + 1);
            }
            Preset::Accurate => {
                p.ratio = 0.8;
                p.warps += 1;
                p.sor_iters += p.sor_iters / 3;
                if p.median.weighted_radius > 0 {
                    p.median.weighted_radius += 2;
                }
            }
        }
    }
}

/// A complete flow configuration: the method and its parameters.
#[derive(Clone, Debug)]
pub struct FlowConfig {
    pub method: Method,
    /// Parameters of the variational methods (`laplacian`, `brox`, `hs`).
    pub variational: VariationalParams,
    /// Parameters of `lk`.
    pub lk: LkParams,
    /// Mesh of the `laplacian` method.
    pub mesh: MeshSpec,
}

impl FlowConfig {
    /// The documented defaults of `method`.
    pub fn new(method: Method) -> Self {
        let variational = match method {
            Method::Laplacian => VariationalParams::laplacian(),
            Method::Brox => VariationalParams::brox(),
            Method::Hs => VariationalParams::horn_schunck(),
            Method::Lk => VariationalParams::brox(),
        };
        FlowConfig {
            method,
            variational,
            lk: LkParams::default(),
            mesh: MeshSpec::Grid(DEFAULT_GRID_SPACING),
        }
    }

    /// The defaults of `method` with `preset` applied to its schedule ([`Preset::apply`];
    /// `lk` has no preset and keeps its defaults). `FlowConfig::preset(m, Preset::Balanced)`
    /// is `FlowConfig::new(m)`.
    pub fn preset(method: Method, preset: Preset) -> Self {
        let mut c = Self::new(method);
        if method != Method::Lk {
            preset.apply(&mut c.variational);
        }
        c
    }
}

/// A flow and what the method reports about it.
#[derive(Clone, Debug)]
pub struct FlowOutput {
    pub flow: Flow,
    /// Pyramid levels used.
    pub levels: usize,
    /// `lk` only: finest-level pixels that failed the conditioning test and were filled.
    pub filled: Option<usize>,
}

/// Prepares the reference of a variational method (pyramid, mask, mesh operators), to be
/// reused for many targets.
pub fn prepare_reference(i1: &Image, mask: Option<&[f32]>, cfg: &FlowConfig) -> Result<Reference> {
    prepare_reference_shared(std::sync::Arc::new(i1.clone()), mask, cfg)
}

/// [`prepare_reference`] keeping `i1` itself as the finest level ([`Reference::new_shared`]).
pub fn prepare_reference_shared(
    i1: std::sync::Arc<Image>,
    mask: Option<&[f32]>,
    cfg: &FlowConfig,
) -> Result<Reference> {
    let mesh = match (&cfg.mesh, cfg.method) {
        (_, m) if m != Method::Laplacian => None,
        (MeshSpec::Grid(s), _) => {
            if s.is_nan() || *s < 1.0 {
                return Err(crate::Error::invalid(format!(
                    "grid spacing must be at least 1 pixel, got {s}"
                )));
            }
            Some(TriMesh2::regular_grid(i1.width, i1.height, *s))
        }
        (MeshSpec::Mesh(m), _) => Some(m.clone()),
    };
    Reference::new_shared(i1, mask, mesh.as_ref(), &cfg.variational)
}

/// Flow from `i1` to `i2` with the configured method. `progress(done, total)` is called
/// after each pyramid level.
pub fn estimate(
    i1: &Image,
    i2: &Image,
    cfg: &FlowConfig,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<FlowOutput> {
    if cfg.method == Method::Lk {
        let r = lucas_kanade(i1, i2, &cfg.lk, progress)?;
        return Ok(FlowOutput {
            flow: r.flow,
            levels: r.levels,
            filled: Some(r.filled),
        });
    }
    estimate_shared(std::sync::Arc::new(i1.clone()), i2, cfg, progress)
}

/// [`estimate`] keeping `i1` itself as the finest level of the reference (no copy of it,
/// as [`prepare_reference_shared`]).
pub fn estimate_shared(
    i1: std::sync::Arc<Image>,
    i2: &Image,
    cfg: &FlowConfig,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<FlowOutput> {
    if cfg.method == Method::Lk {
        let r = lucas_kanade(&i1, i2, &cfg.lk, progress)?;
        return Ok(FlowOutput {
            flow: r.flow,
            levels: r.levels,
            filled: Some(r.filled),
        });
    }
    // the reference and the target's pyramid at the same time: each one's serial parts
    // (allocations, the mesh operator's scatter, the small levels) overlap the other's
    // parallel loops
    let (reference, coarse) = rayon::join(
        || prepare_reference_shared(i1, None, cfg),
        || Reference::target_pyramid(i2, &cfg.variational),
    );
    let reference = reference?;
    let flow = reference.flow_to_pyramid(i2, coarse, progress)?;
    Ok(FlowOutput {
        flow,
        levels: reference.num_levels(),
        filled: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth texture and the same texture moved by (du, dv): `a(x) = b(x + (du, dv))`.
    fn shifted_pair(w: usize, h: usize, du: f32, dv: f32) -> (Image, Image) {
        let f = |x: f32, y: f32| {
            0.5 + 0.2 * (0.31 * x + 0.1 * y).sin() * (0.23 * y - 0.05 * x).cos()
                + 0.1 * (0.17 * x * 0.7 + 0.29 * y).sin()
        };
        let mut a = Image::new(w, h, 1);
        let mut b = Image::new(w, h, 1);
        for y in 0..h {
            for x in 0..w {
                a.data[y * w + x] = f(x as f32 + du, y as f32 + dv);
                b.data[y * w + x] = f(x as f32, y as f32);
            }
        }
        (a, b)
    }

    #[test]
    fn every_preset_recovers_a_known_translation() {
        let (w, h) = (96, 80);
        let (a, b) = shifted_pair(w, h, 2.5, -1.25);
        for preset in [Preset::Fast, Preset::Balanced, Preset::Accurate] {
            let cfg = FlowConfig::preset(Method::Laplacian, preset);
            let out = estimate(&a, &b, &cfg, &mut |_, _| {}).unwrap();
            let (mut err, mut n) = (0.0f32, 0);
            for y in 8..h - 8 {
                for x in 8..w - 8 {
                    let i = y * w + x;
                    err += (out.flow.u[i] - 2.5).hypot(out.flow.v[i] + 1.25);
                    n += 1;
                }
            }
            let mean = err / n as f32;
            assert!(mean < 0.1, "{}: mean endpoint error {mean}", preset.name());
        }
    }

    #[test]
    fn estimate_is_the_reference_flow_bit_for_bit() {
        // estimate makes the reference and the target's pyramid at the same time, and the
        // solver carries its buffers from level to level: the same flow, to the bit, as a
        // reference prepared first and a target flowed to after it, twice over (the second
        // flow reuses nothing of the first)
        let (a, b) = shifted_pair(61, 47, 1.5, -0.75);
        let mut b3 = Image::new(61, 47, 3);
        for c in 0..3 {
            for (i, v) in b3.plane_mut(c).iter_mut().enumerate() {
                *v = b.data[i] * (0.6 + 0.2 * c as f32);
            }
        }
        let mut a3 = b3.clone();
        for c in 0..3 {
            for (i, v) in a3.plane_mut(c).iter_mut().enumerate() {
                *v = a.data[i] * (0.6 + 0.2 * c as f32);
            }
        }
        for preset in [Preset::Fast, Preset::Balanced] {
            let cfg = FlowConfig::preset(Method::Laplacian, preset);
            let out = estimate(&a3, &b3, &cfg, &mut |_, _| {}).unwrap();
            let reference = prepare_reference(&a3, None, &cfg).unwrap();
            for _ in 0..2 {
                let f = reference.flow_to(&b3, None, &mut |_, _| {}).unwrap();
                assert!(f
                    .u
                    .iter()
                    .zip(&out.flow.u)
                    .all(|(x, y)| x.to_bits() == y.to_bits()));
                assert!(f
                    .v
                    .iter()
                    .zip(&out.flow.v)
                    .all(|(x, y)| x.to_bits() == y.to_bits()));
            }
            let mean = out.flow.u.iter().sum::<f32>() / out.flow.u.len() as f32;
            assert!((mean - 1.5).abs() < 0.3, "{}: mean u {mean}", preset.name());
        }
        // a target of another size is still refused
        let cfg = FlowConfig::new(Method::Laplacian);
        let small = Image::new(60, 47, 3);
        let e = estimate(&a3, &small, &cfg, &mut |_, _| {}).unwrap_err();
        assert!(e.to_string().contains("sizes differ"), "{e}");
    }

    #[test]
    fn balanced_is_the_default_and_fast_skips_the_two_finest_levels() {
        for m in [Method::Laplacian, Method::Brox, Method::Hs] {
            let d = FlowConfig::new(m).variational;
            let b = FlowConfig::preset(m, Preset::Balanced).variational;
            assert_eq!(format!("{d:?}"), format!("{b:?}"));
            let f = FlowConfig::preset(m, Preset::Fast).variational;
            assert_eq!(f.finest_level, 2);
            assert!(f.warps < d.warps && f.sor_iters < d.sor_iters && f.ratio == d.ratio);
            // the mesh term still acts on the finest level solved
            assert!(m != Method::Laplacian || f.mesh_levels > f.finest_level);
            let a = FlowConfig::preset(m, Preset::Accurate).variational;
            assert!(a.warps > d.warps && a.ratio > d.ratio && a.sor_iters > d.sor_iters);
        }
    }
}
