//! The non-rigid fit of a mesh (the reference, already in its rigid pose) to a surface (a
//! scan): closest-point ICP regularised by the mesh itself, with a falling stiffness.
//!
//! Two regularisers, selectable by [`NonRigidMethod`]:
//!
//! - [`NonRigidMethod::Laplacian`] (the default): the unknowns are the vertex positions
//!   `x`; the energy is `Σᵢ wᵢ |xᵢ − uᵢ|² + α (x − v)ᵀ L M⁻¹ L (x − v)`, the squared
//!   cotangent (or uniform) Laplacian of the displacement from the rigid pose `v` (a
//!   thin-plate bending energy of the displacement field, zero for translations). The
//!   system is `n × n` with three right-hand sides, and `L M⁻¹ L` is built once.
//! - [`NonRigidMethod::Affine`]: Amberg, Romdhani and Vetter's optimal-step non-rigid ICP
//!   (CVPR 2007): a 3×4 affine `Xᵢ` per vertex, the energy
//!   `Σᵢ wᵢ |Xᵢ ṽᵢ − uᵢ|² + α Σ₍ᵢ,ⱼ₎ |(Xᵢ − Xⱼ) G|²` with `G = diag(1, 1, 1, γ)` over the
//!   mesh edges: `4n × 4n` with three right-hand sides, 16 times the entries and about 64
//!   times the factorisation work of the Laplacian system.
//!
//! Why the Laplacian is the default: on the shipped sample (five scans, rigid pose first,
//! `tools/geom_probe.rs`, quick build, 2 cores, December 2026) it fits closer and faster:
//! visible vertices 0.698 mm mean / 5.02 mm p95 in 0.44 s a scan, against 0.858 / 5.60 mm
//! in 1.17 s for the affine NICP (from 1.110 mm after the rigid alignment).
//!
//! Both share the rest: the targets `uᵢ` are the closest points of the surface (blended with
//! their tangent-plane projection, [`NonRigidParams::tangential`]); a pair gets weight 0
//! when it is farther than the distance bound, when the normals differ by more than the
//! angle, or when the closest point lies on a boundary of the surface (a hole or the rim),
//! so that holes never attract; the worst `trim` of the remaining pairs are dropped;
//! optional [`Correspondence`]s add weighted point constraints; and every stiffness of the
//! schedule (stiff to loose) is iterated until the largest vertex move is small. Each
//! step is one sparse Cholesky solve (faer): the pattern is fixed, so the symbolic
//! factorisation is done once and only the numeric one per step. A stiffness level that
//! folds triangles (a normal turning by more than 90° from the rigid pose) is undone and
//! ends the schedule. Degenerate triangles are skipped; isolated vertices and components
//! without any data keep their rigid pose (a tiny pull to it keeps the systems definite).

use super::mesh3::{self, MeshRef};
use super::sparse::{Pattern, SpdSolver};
use super::surface::Surface;
use crate::error::{Error, Result};
use rayon::prelude::*;

/// The pull of every vertex to its rigid pose (relative to a data pair's weight 1), which
/// keeps the system definite where nothing else constrains a vertex.
const ANCHOR: f64 = 1e-6;
/// Cotangent edge weights are clamped to [MIN_EDGE_WEIGHT, MAX_COT] (needle triangles,
/// obtuse angles).
const MAX_COT: f64 = 100.0;
const MIN_EDGE_WEIGHT: f64 = 0.01;
/// Vertex areas (in squared mean spacings) are at least this.
const MIN_MASS: f64 = 0.05;

/// The regulariser of [`fit_nonrigid`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum NonRigidMethod {
    /// Vertex displacements, squared Laplacian (see the module documentation).
    #[default]
    Laplacian,
    /// Amberg et al.'s per-vertex affine transforms with edge stiffness.
    Affine,
}

impl NonRigidMethod {
    pub fn name(self) -> &'static str {
        match self {
            NonRigidMethod::Laplacian => "laplacian",
            NonRigidMethod::Affine => "affine",
        }
    }
}

/// The Laplacian of [`NonRigidMethod::Laplacian`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum LaplacianWeights {
    /// Cotangent weights and barycentric vertex areas of the rest mesh.
    #[default]
    Cotangent,
    /// Uniform (graph) weights.
    Uniform,
}

/// A point constraint: reference vertex `vertex` should land on `target` (world units),
/// with `weight` relative to one closest-point pair.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correspondence {
    pub vertex: u32,
    pub target: [f64; 3],
    pub weight: f64,
}

/// Settings of [`fit_nonrigid`].
#[derive(Clone, Debug)]
pub struct NonRigidParams {
    pub method: NonRigidMethod,
    /// The stiffness schedule, stiff to loose, as smoothing lengths relative to the mesh's
    /// bounding-box diagonal: the length over which the regulariser and the data term
    /// weigh alike (resolution independent: the weights are derived from it and the mean
    /// vertex spacing).
    pub stiffness: Vec<f64>,
    /// Steps at most per stiffness (4).
    pub iterations: usize,
    /// A stiffness is done when no vertex moved by more than this, relative to the mean
    /// vertex spacing (0.05).
    pub tolerance: f64,
    /// Pairs farther than this (relative to the diagonal) get weight 0 (0.05).
    pub max_distance: f64,
    /// Pairs whose normals differ by more than this many degrees get weight 0 (60).
    pub max_normal_angle_deg: f64,
    /// Fraction of the compatible pairs dropped as the worst by distance (0).
    pub trim: f64,
    /// The target of a pair: `tangential · closest + (1 − tangential) · (the vertex
    /// projected onto the closest point's tangent plane)`: 1 is point-to-point, 0 lets the
    /// vertex slide along the surface (1).
    pub tangential: f64,
    /// [`NonRigidMethod::Affine`]: weight of the translation column in the stiffness (1).
    pub gamma: f64,
    /// [`NonRigidMethod::Laplacian`]: its weights.
    pub laplacian: LaplacianWeights,
    /// A fitted vertex is matched when its closest point is compatible and within this
    /// distance, relative to the diagonal (0.01).
    pub match_distance: f64,
    /// Drop pairs that are not reciprocal (true): the target point's closest point on the
    /// deforming mesh must be near the vertex (see `Pairing::pair`).
    pub reciprocal: bool,
}

impl Default for NonRigidParams {
    fn default() -> Self {
        NonRigidParams {
            method: NonRigidMethod::Laplacian,
            stiffness: vec![0.2, 0.1, 0.05, 0.025, 0.0125],
            iterations: 4,
            tolerance: 0.05,
            max_distance: 0.05,
            max_normal_angle_deg: 60.0,
            trim: 0.0,
            tangential: 1.0,
            gamma: 1.0,
            laplacian: LaplacianWeights::Cotangent,
            match_distance: 0.01,
            reciprocal: true,
        }
    }
}

impl NonRigidParams {
    fn check(&self) -> Result<()> {
        let bad = |what: &str| Err(Error::invalid(format!("non-rigid fit: {what}")));
        if self.stiffness.is_empty() || self.stiffness.iter().any(|s| !(s.is_finite() && *s > 0.0))
        {
            return bad("the stiffness schedule must be non-empty and positive");
        }
        if self.iterations == 0 {
            return bad("at least one iteration per stiffness is needed");
        }
        if !(self.max_distance > 0.0 && self.match_distance > 0.0) {
            return bad("the distance bounds must be positive");
        }
        if !(self.max_normal_angle_deg > 0.0 && self.max_normal_angle_deg <= 180.0) {
            return bad("the normal angle must be in (0, 180] degrees");
        }
        if !(0.0..0.9).contains(&self.trim) {
            return bad("trim must be in [0, 0.9)");
        }
        if !(0.0..=1.0).contains(&self.tangential) {
            return bad("tangential must be in [0, 1]");
        }
        if !(self.gamma > 0.0 && self.gamma.is_finite() && self.tolerance >= 0.0) {
            return bad("gamma must be positive and the tolerance ≥ 0");
        }
        Ok(())
    }
}

/// The result of [`fit_nonrigid`].
#[derive(Clone, Debug)]
pub struct NonRigidFit {
    /// The fitted position of every vertex.
    pub positions: Vec<[f32; 3]>,
    /// Per vertex, whether it has a valid counterpart on the surface: its closest point is
    /// within the match distance, the normals agree, and it is not on a boundary.
    pub matched: Vec<bool>,
    /// Fraction of the vertices used by proper triangles that are matched.
    pub matched_fraction: f64,
    /// Mean, median and RMS distance to the surface of the matched vertices.
    pub residual_mean: f64,
    pub residual_median: f64,
    pub residual_rms: f64,
    /// Mean distance of the fitted vertices from their input (rigid) positions.
    pub mean_displacement: f64,
    /// Linear solves done, and stiffness levels completed.
    pub solves: usize,
    pub levels: usize,
    /// Triangles whose normal turned by more than 90° from the input mesh.
    pub folds: usize,
    /// Whether a stiffness level was undone because it folded triangles that relaxing
    /// could not unfold.
    pub stopped_for_folds: bool,
    /// Vertices moved to unfold triangles (their displacement relaxed to their
    /// neighbours'), summed over the levels.
    pub relaxed_vertices: usize,
}

/// Fits `positions`/`tris` (the reference in its rigid pose on the surface) to `target`:
/// see the module documentation.
///
/// Errors: an invalid mesh or parameters, a correspondence naming a vertex out of range or
/// with a non-finite target or a negative weight, or a solve that fails.
pub fn fit_nonrigid(
    positions: &[[f32; 3]],
    tris: &[[u32; 3]],
    target: &Surface,
    extra: &[Correspondence],
    p: &NonRigidParams,
) -> Result<NonRigidFit> {
    p.check()?;
    MeshRef::new(positions, tris)?;
    let n = positions.len();
    for (k, c) in extra.iter().enumerate() {
        if c.vertex as usize >= n
            || !c.target.iter().all(|x| x.is_finite())
            || !(c.weight >= 0.0 && c.weight.is_finite())
        {
            return Err(Error::invalid(format!(
                "non-rigid fit: correspondence {k} (vertex {}, weight {}) is invalid for a mesh of {n} vertices",
                c.vertex, c.weight
            )));
        }
    }
    // Vertices split along texture seams (glTF, or OBJ writers that split) are one
    // surface point: the fit runs on the welded mesh, so that both sides of a seam stay
    // together, and the result is scattered back.
    let weld = mesh3::weld_by_position(positions);
    let mut compact = vec![u32::MAX; n];
    let mut welded_positions = Vec::with_capacity(n);
    for i in 0..n {
        let r = weld[i] as usize;
        if compact[r] == u32::MAX {
            compact[r] = welded_positions.len() as u32;
            welded_positions.push(positions[r]);
        }
        compact[i] = compact[r];
    }
    let welded_tris: Vec<[u32; 3]> = tris
        .iter()
        .map(|t| t.map(|k| compact[k as usize]))
        .collect();
    let welded_extra: Vec<Correspondence> = extra
        .iter()
        .map(|c| Correspondence {
            vertex: compact[c.vertex as usize],
            ..*c
        })
        .collect();
    let mut fit = fit_welded(&welded_positions, &welded_tris, target, &welded_extra, p)?;
    if welded_positions.len() != n {
        fit.positions = (0..n).map(|i| fit.positions[compact[i] as usize]).collect();
        fit.matched = (0..n).map(|i| fit.matched[compact[i] as usize]).collect();
        fit.mean_displacement = fit
            .positions
            .iter()
            .zip(positions)
            .map(|(a, b)| mesh3::norm(mesh3::sub(*a, *b)))
            .sum::<f64>()
            / n.max(1) as f64;
    }
    Ok(fit)
}

/// [`fit_nonrigid`] on a mesh without duplicate positions.
fn fit_welded(
    positions: &[[f32; 3]],
    tris: &[[u32; 3]],
    target: &Surface,
    extra: &[Correspondence],
    p: &NonRigidParams,
) -> Result<NonRigidFit> {
    let mesh = MeshRef::new(positions, tris)?;
    let n = positions.len();
    let (areas, total_area) = mesh3::vertex_areas(mesh);
    let used = areas.iter().filter(|a| **a > 0.0).count();
    if used == 0 || !(total_area > 0.0 && total_area.is_finite()) {
        return Err(Error::invalid(
            "non-rigid fit: the mesh has no triangle of non-zero area",
        ));
    }
    let diag = mesh3::used_diagonal(mesh);
    // the working frame: centred, in units of the mean vertex spacing
    let h = (total_area / used as f64).sqrt();
    let mut centre = [0.0f64; 3];
    for (q, a) in positions.iter().zip(&areas) {
        for c in 0..3 {
            centre[c] += q[c] as f64 * a;
        }
    }
    let centre = centre.map(|c| c / total_area);
    let frame = Frame { centre, h };
    let rest: Vec<[f64; 3]> = positions.iter().map(|q| frame.to(*q)).collect();

    let mut model: Box<dyn Model> = match p.method {
        NonRigidMethod::Laplacian => Box::new(LaplacianModel::new(mesh, &rest, p.laplacian)?),
        NonRigidMethod::Affine => Box::new(AffineModel::new(mesh, &rest, p.gamma, &frame, diag)?),
    };
    let constraints: Vec<(usize, [f64; 3], f64)> = extra
        .iter()
        .filter(|c| c.weight > 0.0)
        .map(|c| {
            let t = c.target;
            (
                c.vertex as usize,
                [
                    (t[0] - centre[0]) / h,
                    (t[1] - centre[1]) / h,
                    (t[2] - centre[2]) / h,
                ],
                c.weight,
            )
        })
        .collect();

    // the deforming mesh itself, for its normals and the reciprocal test
    let mut own = Surface::from_mesh(mesh)?;
    let spacing = local_spacing(mesh);
    let rest_normals = face_normals(tris, &rest);
    let pairing = Pairing {
        target,
        cos_max: p.max_normal_angle_deg.to_radians().cos() as f32,
        reciprocal: p.reciprocal,
    };
    let bound = (p.max_distance * diag) as f32;
    let mut x = rest.clone();
    let mut world: Vec<[f32; 3]> = positions.to_vec();
    let none = Target {
        tri: u32::MAX,
        ..Target::default()
    };
    let mut targets = vec![none; n];
    let mut next_targets = Vec::with_capacity(n);
    // per vertex, one proper triangle around it (the reciprocal search's guess)
    let mut incident = vec![u32::MAX; n];
    for (f, t) in tris.iter().enumerate() {
        if mesh3::is_proper(*t, mesh.corners(f)) {
            for &k in t {
                incident[k as usize] = f as u32;
            }
        }
    }
    let mut dists: Vec<f32> = Vec::with_capacity(n);
    let mut solves = 0;
    let mut levels = 0;
    let mut stopped_for_folds = false;
    let mut weights = vec![0.0f64; n];
    let mut goals = vec![[0.0f64; 3]; n];
    let mut relaxed = 0usize;
    let neighbours = vertex_neighbours(tris, n);
    for &s in &p.stiffness {
        let smoothing = s * diag / h;
        let before = x.clone();
        for step in 0..p.iterations {
            let t_pair = std::time::Instant::now();
            (0..n)
                .into_par_iter()
                .map(|i| {
                    // after a level's first step only the weighted vertices use a pair
                    if step > 0 && weights[i] <= 0.0 {
                        return Target {
                            w: 0.0,
                            ..targets[i]
                        };
                    }
                    let guess = targets[i].tri;
                    pairing.pair(&own, i, world[i], spacing[i], bound, guess, incident[i])
                })
                .collect_into_vec(&mut next_targets);
            std::mem::swap(&mut targets, &mut next_targets);
            if p.trim > 0.0 {
                trim(&mut targets, &mut dists, p.trim);
            }
            // the pair's target: the closest point, or its tangent plane's foot
            for (i, t) in targets.iter().enumerate() {
                let xi = x[i];
                goals[i] = if t.w > 0.0 {
                    let c = frame.to(t.q);
                    let nq = t.n.map(|v| v as f64);
                    let off =
                        (c[0] - xi[0]) * nq[0] + (c[1] - xi[1]) * nq[1] + (c[2] - xi[2]) * nq[2];
                    let m = p.tangential;
                    [0, 1, 2].map(|k| m * c[k] + (1.0 - m) * (xi[k] + off * nq[k]))
                } else {
                    // a vertex that lost its pair during the level stays where it is
                    xi
                };
            }
            let t_pair = t_pair.elapsed().as_secs_f64() * 1e3;
            let t_solve = std::time::Instant::now();
            if step == 0 {
                // the pairs of the level's first step fix its weights and factorisation
                for (w, t) in weights.iter_mut().zip(&targets) {
                    *w = t.w as f64;
                }
                model.factorize(smoothing, &weights, &constraints)?;
            }
            let next = model.solve(&goals, &constraints)?;
            if std::env::var_os("UVT_TRACE").is_some() {
                let mut why = [0usize; 5];
                for t in targets.iter() {
                    why[t.why as usize] += 1;
                }
                eprintln!(
                    "  level {s} (smoothing {smoothing:.2} spacings): pairs {} (rejected far/boundary/normal/reciprocal {:?}) pair {:.1} ms solve {:.1} ms",
                    targets.iter().filter(|d| d.w > 0.0).count(),
                    &why[1..],
                    t_pair,
                    t_solve.elapsed().as_secs_f64() * 1e3
                );
            }
            solves += 1;
            let moved = next
                .iter()
                .zip(&x)
                .map(|(a, b)| dist(*a, *b))
                .fold(0.0, f64::max);
            x = next;
            for (w, xi) in world.iter_mut().zip(&x) {
                *w = frame.from(*xi);
            }
            own.set_positions(&world)?;
            if moved <= p.tolerance {
                break;
            }
        }
        let folded = folded_triangles(tris, &x, &rest_normals);
        if std::env::var_os("UVT_TRACE").is_some() {
            eprintln!("  level {s}: folds {}", folded.len());
            for &f in &folded {
                let t = tris[f];
                let [a, b, c] = t.map(|k| x[k as usize]);
                let [ra, rb, rc] = t.map(|k| rest[k as usize]);
                let nn = mesh3::cross(sub3(b, a), sub3(c, a));
                let rn = mesh3::cross(sub3(rb, ra), sub3(rc, ra));
                eprintln!(
                    "    tri {f} {t:?}: signed area ratio {:.4}, rest area {:.5} quality {:.3}",
                    mesh3::dot(nn, rn) / mesh3::dot(rn, rn),
                    0.5 * mesh3::norm(rn),
                    4.0 * 3f64.sqrt() * 0.5 * mesh3::norm(rn)
                        / (mesh3::dot(sub3(rb, ra), sub3(rb, ra))
                            + mesh3::dot(sub3(rc, rb), sub3(rc, rb))
                            + mesh3::dot(sub3(ra, rc), sub3(ra, rc)))
                );
            }
        }
        if !folded.is_empty() && std::env::var_os("UVT_NOFOLDSTOP").is_none() {
            // relax the displacement around the folds; if that fails, keep the previous
            // level's fit and stop (a looser level would fold more)
            match relax_folds(&mut x, &rest, tris, &neighbours, &rest_normals, folded) {
                Some(moved) => relaxed += moved,
                None => {
                    x = before;
                    stopped_for_folds = true;
                }
            }
            for (w, xi) in world.iter_mut().zip(&x) {
                *w = frame.from(*xi);
            }
            own.set_positions(&world)?;
            if stopped_for_folds {
                break;
            }
        }
        levels += 1;
    }

    // the result's figures
    let match_bound = (p.match_distance * diag) as f32;
    let fin: Vec<Target> = (0..n)
        .into_par_iter()
        .map(|i| {
            let guess = targets[i].tri;
            pairing.pair(
                &own,
                i,
                world[i],
                spacing[i],
                match_bound,
                guess,
                incident[i],
            )
        })
        .collect();
    let matched: Vec<bool> = fin.iter().map(|t| t.w > 0.0).collect();
    let mut res: Vec<f64> = fin
        .iter()
        .filter(|t| t.w > 0.0)
        .map(|t| t.d as f64)
        .collect();
    res.sort_by(|a, b| a.total_cmp(b));
    let k = res.len().max(1) as f64;
    let residual_mean = res.iter().sum::<f64>() / k;
    let residual_rms = (res.iter().map(|d| d * d).sum::<f64>() / k).sqrt();
    let residual_median = if res.is_empty() {
        0.0
    } else {
        res[res.len() / 2]
    };
    let mean_displacement = world
        .iter()
        .zip(positions)
        .map(|(a, b)| mesh3::norm(mesh3::sub(*a, *b)))
        .sum::<f64>()
        / n.max(1) as f64;
    let folds = count_folds(tris, &x, &rest_normals);
    let matched_fraction = matched
        .iter()
        .zip(&areas)
        .filter(|(m, a)| **m && **a > 0.0)
        .count() as f64
        / used as f64;
    Ok(NonRigidFit {
        positions: world,
        matched,
        matched_fraction,
        residual_mean,
        residual_median,
        residual_rms,
        mean_displacement,
        solves,
        levels,
        folds,
        stopped_for_folds,
        relaxed_vertices: relaxed,
    })
}

/// Rounds of [`relax_folds`] (each with twice the radius).
const RELAX_ROUNDS: usize = 4;

/// Per vertex, its neighbours along the edges of proper and improper triangles alike.
fn vertex_neighbours(tris: &[[u32; 3]], n: usize) -> Vec<Vec<u32>> {
    let mut nb: Vec<Vec<u32>> = vec![Vec::new(); n];
    for t in tris {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            if a != b {
                nb[a as usize].push(b);
                nb[b as usize].push(a);
            }
        }
    }
    for v in nb.iter_mut() {
        v.sort_unstable();
        v.dedup();
    }
    nb
}

/// Removes folds by relaxing the displacement around them: the vertices within a radius
/// of the folded triangles' corners (1, 2, 4, ... mean spacings, one round each while a
/// fold is left) get the harmonic displacement of the patch (each vertex's the mean of its
/// neighbours', the patch's rim fixed), which makes the patch a smoothly moved copy of the
/// unfolded rest shape. Returns the
/// number of vertices moved, or `None` when folds remain after `RELAX_ROUNDS` rounds.
fn relax_folds(
    x: &mut [[f64; 3]],
    rest: &[[f64; 3]],
    tris: &[[u32; 3]],
    nb: &[Vec<u32>],
    rest_normals: &[Option<[f64; 3]>],
    mut folded: Vec<usize>,
) -> Option<usize> {
    let n = x.len();
    let mut patch = vec![false; n];
    let mut members: Vec<u32> = Vec::new();
    for round in 0..RELAX_ROUNDS {
        if folded.is_empty() {
            return Some(members.len());
        }
        let radius = (1u32 << round) as f64;
        // breadth-first from the folded corners, within `radius` of the nearest seed
        let mut front: Vec<(u32, [f64; 3])> = folded
            .iter()
            .flat_map(|&f| tris[f])
            .map(|v| (v, rest[v as usize]))
            .collect();
        let mut seen = vec![false; n];
        for &(v, _) in &front {
            seen[v as usize] = true;
        }
        while let Some((v, seed)) = front.pop() {
            if !patch[v as usize] {
                patch[v as usize] = true;
                members.push(v);
            }
            for &u in &nb[v as usize] {
                if !seen[u as usize] && dist(rest[u as usize], seed) <= radius {
                    seen[u as usize] = true;
                    front.push((u, seed));
                }
            }
        }
        harmonic_displacement(x, rest, nb, &patch, &members)?;
        folded = folded_triangles(tris, x, rest_normals);
    }
    folded.is_empty().then_some(members.len())
}

/// Sets the displacement (from `rest`) of the `members` of `patch` to the harmonic one
/// (uniform weights) with the displacement of the vertices around the patch fixed.
/// `None` when the solve fails.
fn harmonic_displacement(
    x: &mut [[f64; 3]],
    rest: &[[f64; 3]],
    nb: &[Vec<u32>],
    patch: &[bool],
    members: &[u32],
) -> Option<()> {
    let m = members.len();
    let mut local = vec![u32::MAX; x.len()];
    for (k, &v) in members.iter().enumerate() {
        local[v as usize] = k as u32;
    }
    let local_ref = &local;
    let pattern = Pattern::new(
        m,
        members.iter().enumerate().flat_map(|(k, &v)| {
            nb[v as usize]
                .iter()
                .filter(|u| patch[**u as usize])
                .map(move |&u| (k, local_ref[u as usize] as usize))
        }),
    );
    let mut values = vec![0.0; pattern.nnz()];
    let mut rhs = vec![0.0; 3 * m];
    for (k, &v) in members.iter().enumerate() {
        let v = v as usize;
        // a tiny pull to the current displacement keeps a patch without a rim definite
        let d0 = sub3(x[v], rest[v]);
        values[pattern.index(k, k)?] += nb[v].len() as f64 + 1e-9;
        for c in 0..3 {
            rhs[c * m + k] += 1e-9 * d0[c];
        }
        for &u in &nb[v] {
            let u = u as usize;
            if patch[u] {
                let j = local[u] as usize;
                if j < k {
                    values[pattern.index(k, j)?] -= 1.0;
                }
            } else {
                let d = sub3(x[u], rest[u]);
                for c in 0..3 {
                    rhs[c * m + k] += d[c];
                }
            }
        }
    }
    let mut solver = SpdSolver::new(pattern, 3).ok()?;
    solver.factorize(&values).ok()?;
    solver.solve(&mut rhs, 3).ok()?;
    for (k, &v) in members.iter().enumerate() {
        let v = v as usize;
        x[v] = [0, 1, 2].map(|c| rest[v][c] + rhs[c * m + k]);
    }
    Some(())
}

/// Drops (w = 0) the worst `fraction` of the pairs by distance.
fn trim(targets: &mut [Target], dists: &mut Vec<f32>, fraction: f64) {
    dists.clear();
    dists.extend(targets.iter().filter(|t| t.w > 0.0).map(|t| t.d));
    if dists.is_empty() {
        return;
    }
    let keep = (((1.0 - fraction) * dists.len() as f64).ceil() as usize).clamp(1, dists.len());
    let (_, cut, _) = dists.select_nth_unstable_by(keep - 1, |a, b| a.total_cmp(b));
    let cut = *cut;
    for t in targets.iter_mut() {
        if t.d > cut {
            t.w = 0.0;
        }
    }
}

/// Per vertex, the mean length of its edges in proper triangles (0 for an isolated one).
fn local_spacing(mesh: MeshRef) -> Vec<f32> {
    let mut sum = vec![0.0f64; mesh.positions.len()];
    let mut count = vec![0u32; mesh.positions.len()];
    for (e, _) in mesh3::edges_with_counts(mesh) {
        let (a, b) = (e[0] as usize, e[1] as usize);
        let l = mesh3::norm(mesh3::sub(mesh.positions[a], mesh.positions[b]));
        for v in [a, b] {
            sum[v] += l;
            count[v] += 1;
        }
    }
    sum.iter()
        .zip(&count)
        .map(|(s, c)| if *c > 0 { (s / *c as f64) as f32 } else { 0.0 })
        .collect()
}

/// World ↔ working coordinates: centred, in units of the mean vertex spacing.
struct Frame {
    centre: [f64; 3],
    h: f64,
}

impl Frame {
    #[inline]
    fn to(&self, p: [f32; 3]) -> [f64; 3] {
        [0, 1, 2].map(|k| (p[k] as f64 - self.centre[k]) / self.h)
    }
    #[inline]
    fn from(&self, x: [f64; 3]) -> [f32; 3] {
        [0, 1, 2].map(|k| (x[k] * self.h + self.centre[k]) as f32)
    }
}

#[inline]
fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// One vertex's closest-point pair; `w = 0` when it is no counterpart.
#[derive(Clone, Copy, Default)]
struct Target {
    why: u8,
    /// The target triangle (`u32::MAX` for none): the next step's guess.
    tri: u32,
    q: [f32; 3],
    n: [f32; 3],
    d: f32,
    w: f32,
}

/// How vertices are paired with the target surface.
struct Pairing<'a> {
    target: &'a Surface,
    cos_max: f32,
    reciprocal: bool,
}

/// A pair is reciprocal when the closest point of the deforming mesh to the target point
/// lies within this many local edge lengths of the vertex ...
const RECIPROCAL_SPACINGS: f32 = 1.0;
/// ... or within this fraction of the pair's distance.
const RECIPROCAL_FRACTION: f32 = 0.5;

impl Pairing<'_> {
    /// Vertex `i` at `x` (on the deforming mesh `own`, with local edge length `spacing`):
    /// its closest point on the target within `bound`, or `w = 0` when that is no
    /// counterpart: too far, on a boundary of the target, normals apart, or (reciprocal)
    /// closer to another part of the deforming mesh than to this vertex, as for a surface
    /// inside the mesh (an eyeball behind the eyelid, the inside of the mouth) whose
    /// closest target point belongs to the outer surface in front of it.
    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn pair(
        &self,
        own: &Surface,
        i: usize,
        x: [f32; 3],
        spacing: f32,
        bound: f32,
        guess: u32,
        own_tri: u32,
    ) -> Target {
        let normal = own.vertex_normals()[i];
        let none = Target {
            d: f32::INFINITY,
            tri: u32::MAX,
            ..Target::default()
        };
        if mesh3::dot32(normal, normal) < 0.5 {
            return none;
        }
        let guess = (guess != u32::MAX).then_some(guess);
        let Some(h) = self.target.project_near(x, bound, guess) else {
            return Target { why: 1, ..none };
        };
        // a rejected pair still gives the next step its guess
        let none = Target { tri: h.tri, ..none };
        if h.on_boundary {
            return Target { why: 2, ..none };
        }
        if mesh3::dot32(normal, h.normal) < self.cos_max {
            return Target { why: 3, ..none };
        }
        // |back − x| ≤ |back − q| + |q − x| ≤ 2 d: no need to look when that passes
        let tolerance = (RECIPROCAL_SPACINGS * spacing).max(RECIPROCAL_FRACTION * h.distance);
        if self.reciprocal && 2.0 * h.distance > tolerance {
            let back = own.project_near(h.point, h.distance * 1.0001 + 1e-6, Some(own_tri));
            if let Some(b) = back {
                let gap = mesh3::norm(mesh3::sub(b.point, x)) as f32;
                if gap > tolerance {
                    return Target { why: 4, ..none };
                }
            }
        }
        Target {
            why: 0,
            tri: h.tri,
            q: h.point,
            n: h.normal,
            d: h.distance,
            w: 1.0,
        }
    }
}

fn face_normals(tris: &[[u32; 3]], x: &[[f64; 3]]) -> Vec<Option<[f64; 3]>> {
    tris.iter()
        .map(|t| {
            let [a, b, c] = t.map(|k| x[k as usize]);
            let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
            let n = mesh3::cross(u, v);
            let l = mesh3::norm(n);
            let e = mesh3::dot(u, u).max(mesh3::dot(v, v));
            (t[0] != t[1] && t[1] != t[2] && t[0] != t[2] && l > 1e-9 * e).then(|| n.map(|c| c / l))
        })
        .collect()
}

/// Triangles proper in the rest pose whose normal now points against the rest normal.
fn count_folds(tris: &[[u32; 3]], x: &[[f64; 3]], rest: &[Option<[f64; 3]>]) -> usize {
    folded_triangles(tris, x, rest).len()
}

/// The indices of the triangles that [`count_folds`] counts.
fn folded_triangles(tris: &[[u32; 3]], x: &[[f64; 3]], rest: &[Option<[f64; 3]>]) -> Vec<usize> {
    tris.iter()
        .zip(rest)
        .enumerate()
        .filter(|(_, (t, r))| {
            let Some(r) = r else { return false };
            let [a, b, c] = t.map(|k| x[k as usize]);
            let n = mesh3::cross(
                [b[0] - a[0], b[1] - a[1], b[2] - a[2]],
                [c[0] - a[0], c[1] - a[1], c[2] - a[2]],
            );
            mesh3::dot(n, *r) <= 0.0
        })
        .map(|(f, _)| f)
        .collect()
}

/// A regulariser with its solver (working frame). The weights are set, and the system
/// factorised, once per stiffness level; each step then solves for new targets.
trait Model {
    /// Factorises the system for smoothing length `smoothing` (in mean vertex spacings),
    /// per-vertex data weights and the point constraints' weights.
    fn factorize(
        &mut self,
        smoothing: f64,
        weights: &[f64],
        constraints: &[(usize, [f64; 3], f64)],
    ) -> Result<()>;
    /// The new positions for per-vertex data targets (used where the weight is > 0) and
    /// the constraints' targets, with the last factorisation.
    fn solve(
        &mut self,
        targets: &[[f64; 3]],
        constraints: &[(usize, [f64; 3], f64)],
    ) -> Result<Vec<[f64; 3]>>;
}

/// The undirected edges of the proper triangles.
fn mesh_edges(mesh: MeshRef) -> Vec<[u32; 2]> {
    mesh3::edges_with_counts(mesh)
        .into_iter()
        .map(|(e, _)| e)
        .collect()
}

struct LaplacianModel {
    solver: SpdSolver,
    /// `L M⁻¹ L` in the pattern's order.
    bending: Vec<f64>,
    /// `L M⁻¹ L · rest`, per coordinate (column-major n × 3).
    bending_rest: Vec<f64>,
    /// Vertex k's terms of `L M⁻¹ L` (entries `term_ptr[k]..term_ptr[k + 1]`): its value
    /// index and value, so that the bending can be weighted per vertex.
    term_ptr: Vec<usize>,
    term_idx: Vec<usize>,
    term_val: Vec<f64>,
    diag: Vec<usize>,
    rest: Vec<[f64; 3]>,
    values: Vec<f64>,
    rhs: Vec<f64>,
    /// The weights and stiffness of the last factorisation.
    weights: Vec<f64>,
    alpha: f64,
}

impl LaplacianModel {
    fn new(mesh: MeshRef, rest: &[[f64; 3]], weights: LaplacianWeights) -> Result<Self> {
        let n = rest.len();
        // L as rows of (column, value), diagonal included; M the vertex areas
        let mut rows: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
        let mut mass = vec![0.0f64; n];
        let add = |rows: &mut Vec<Vec<(usize, f64)>>, i: usize, j: usize, w: f64| {
            rows[i].push((j, -w));
            rows[j].push((i, -w));
            rows[i].push((i, w));
            rows[j].push((j, w));
        };
        match weights {
            LaplacianWeights::Cotangent => {
                // per edge ½ Σ cot of the opposite angles, summed before clamping
                let mut cots: Vec<((usize, usize), f64)> = Vec::with_capacity(3 * mesh.tris.len());
                for (f, t) in mesh.tris.iter().enumerate() {
                    if !mesh3::is_proper(*t, mesh.corners(f)) {
                        continue;
                    }
                    let p = t.map(|k| rest[k as usize]);
                    let area2 = {
                        let u = sub3(p[1], p[0]);
                        let v = sub3(p[2], p[0]);
                        mesh3::norm(mesh3::cross(u, v))
                    };
                    for k in 0..3 {
                        let (i, j) = (t[(k + 1) % 3] as usize, t[(k + 2) % 3] as usize);
                        let a = sub3(rest[i], p[k]);
                        let b = sub3(rest[j], p[k]);
                        cots.push(((i.min(j), i.max(j)), 0.5 * mesh3::dot(a, b) / area2));
                        mass[t[k] as usize] += area2 / 6.0;
                    }
                }
                cots.sort_unstable_by_key(|c| c.0);
                let mut k = 0;
                while k < cots.len() {
                    let (e, mut w) = cots[k];
                    k += 1;
                    while k < cots.len() && cots[k].0 == e {
                        w += cots[k].1;
                        k += 1;
                    }
                    // Negative weights (obtuse opposite angles) make L indefinite, and its
                    // null space then holds wobbles that the bending cannot see: on
                    // sliver-strewn meshes those fold. Clamped to positive, L is a weighted
                    // graph Laplacian (null space: the constants per component).
                    add(&mut rows, e.0, e.1, w.clamp(MIN_EDGE_WEIGHT, MAX_COT));
                }
                // slivers' tiny areas would make their bending rows huge
                for m in mass.iter_mut().filter(|m| **m > 0.0) {
                    *m = m.max(MIN_MASS);
                }
            }
            LaplacianWeights::Uniform => {
                for e in mesh_edges(mesh) {
                    add(&mut rows, e[0] as usize, e[1] as usize, 1.0);
                }
                for (f, t) in mesh.tris.iter().enumerate() {
                    if !mesh3::is_proper(*t, mesh.corners(f)) {
                        continue;
                    }
                    for &k in t {
                        mass[k as usize] += 1.0 / 3.0;
                    }
                }
            }
        }
        for r in rows.iter_mut() {
            r.sort_unstable_by_key(|e| e.0);
            let mut merged: Vec<(usize, f64)> = Vec::with_capacity(r.len());
            for &(j, w) in r.iter() {
                match merged.last_mut() {
                    Some(m) if m.0 == j => m.1 += w,
                    _ => merged.push((j, w)),
                }
            }
            *r = merged;
        }
        // B = L M⁻¹ L: vertex k couples every pair of its closed neighbourhood
        let pattern = Pattern::new(
            n,
            (0..n)
                .flat_map(|k| {
                    let r = &rows[k];
                    r.iter()
                        .flat_map(move |&(i, _)| r.iter().map(move |&(j, _)| (i, j)))
                })
                .collect::<Vec<_>>(),
        );
        // vertex k's share of B: (entry, value) for the pairs of its closed neighbourhood
        let mut term_ptr = vec![0usize; n + 1];
        let mut term_idx = Vec::new();
        let mut term_val = Vec::new();
        for k in 0..n {
            if mass[k] > 0.0 {
                let r = &rows[k];
                for &(i, li) in r {
                    for &(j, lj) in r {
                        if j > i {
                            continue;
                        }
                        let idx = pattern.index(i, j).ok_or_else(|| {
                            Error::invalid("non-rigid fit: bending pattern is incomplete")
                        })?;
                        term_idx.push(idx);
                        term_val.push(li * lj / mass[k]);
                    }
                }
            }
            term_ptr[k + 1] = term_idx.len();
        }
        let diag = (0..n)
            .map(|i| {
                pattern
                    .index(i, i)
                    .expect("the diagonal is in every pattern")
            })
            .collect();
        let values = vec![0.0; pattern.nnz()];
        let nnz = pattern.nnz();
        let solver = SpdSolver::new(pattern, 3)?;
        let mut model = LaplacianModel {
            solver,
            bending: vec![0.0; nnz],
            bending_rest: vec![0.0; 3 * n],
            term_ptr,
            term_idx,
            term_val,
            diag,
            rest: rest.to_vec(),
            values,
            rhs: vec![0.0; 3 * n],
            weights: vec![0.0; n],
            alpha: 0.0,
        };
        model.stiffen(&vec![1.0; n]);
        Ok(model)
    }
}

#[inline]
fn sub3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

impl LaplacianModel {
    /// The bending `L M⁻¹ L` with vertex k's terms weighted by `multiplier[k]`.
    fn stiffen(&mut self, multiplier: &[f64]) {
        let n = self.rest.len();
        self.bending.iter_mut().for_each(|b| *b = 0.0);
        for (k, c) in multiplier.iter().enumerate() {
            for t in self.term_ptr[k]..self.term_ptr[k + 1] {
                self.bending[self.term_idx[t]] += c * self.term_val[t];
            }
        }
        self.bending_rest.iter_mut().for_each(|b| *b = 0.0);
        for (idx, (c, r)) in self.solver.pattern().entries().enumerate() {
            let v = self.bending[idx];
            for k in 0..3 {
                self.bending_rest[k * n + r] += v * self.rest[c][k];
                if r != c {
                    self.bending_rest[k * n + c] += v * self.rest[r][k];
                }
            }
        }
    }
}

impl Model for LaplacianModel {
    fn factorize(
        &mut self,
        smoothing: f64,
        weights: &[f64],
        constraints: &[(usize, [f64; 3], f64)],
    ) -> Result<()> {
        let alpha = smoothing.powi(4);
        self.alpha = alpha;
        for (v, b) in self.values.iter_mut().zip(&self.bending) {
            *v = alpha * b;
        }
        for (i, w) in weights.iter().enumerate() {
            self.values[self.diag[i]] += ANCHOR + w.max(0.0);
        }
        for &(i, _, w) in constraints {
            self.values[self.diag[i]] += w;
        }
        self.weights.copy_from_slice(weights);
        self.solver.factorize(&self.values)
    }

    fn solve(
        &mut self,
        targets: &[[f64; 3]],
        constraints: &[(usize, [f64; 3], f64)],
    ) -> Result<Vec<[f64; 3]>> {
        let n = self.rest.len();
        for (k, r) in self.rhs.iter_mut().zip(&self.bending_rest) {
            *k = self.alpha * r;
        }
        let rhs = &mut self.rhs;
        let mut add = |i: usize, w: f64, u: [f64; 3]| {
            for k in 0..3 {
                rhs[k * n + i] += w * u[k];
            }
        };
        for i in 0..n {
            add(i, ANCHOR, self.rest[i]);
            if self.weights[i] > 0.0 {
                add(i, self.weights[i], targets[i]);
            }
        }
        for &(i, u, w) in constraints {
            add(i, w, u);
        }
        self.solver.solve(&mut self.rhs, 3)?;
        Ok((0..n)
            .map(|i| [self.rhs[i], self.rhs[n + i], self.rhs[2 * n + i]])
            .collect())
    }
}

/// Amberg et al.'s model: `X` is `4n × 3`, vertex `i`'s transform in rows `4i..4i+4`, so
/// that its position is `ṽᵢᵀ Xᵢ` with `ṽᵢ = (vᵢ / R, 1)` in the working frame scaled by
/// the mesh radius `R` (then `G`'s γ = 1 weighs rotation and translation alike).
struct AffineModel {
    solver: SpdSolver,
    /// The graph-Laplacian stiffness `L ⊗ G²` in the pattern's order.
    stiffness: Vec<f64>,
    /// Per edge, its vertices and the value indices of its (i,i), (j,j), (i,j) entries
    /// per row of the 4×4 blocks; and G².
    edge_terms: Vec<(usize, usize, [[usize; 3]; 4])>,
    g2: [f64; 4],
    /// Per vertex, the positions of its 4×4 diagonal block's lower entries
    /// (`block[i][a][b]`, b ≤ a).
    block: Vec<[[usize; 4]; 4]>,
    /// `ṽᵢ` per vertex.
    vt: Vec<[f64; 4]>,
    /// Scale from the working frame to the affine one (1 / R in spacings).
    unit: f64,
    /// Edges and G² (for the per-step stiffness scale).
    values: Vec<f64>,
    rhs: Vec<f64>,
    weights: Vec<f64>,
    n: usize,
}

impl AffineModel {
    fn new(mesh: MeshRef, rest: &[[f64; 3]], gamma: f64, frame: &Frame, diag: f64) -> Result<Self> {
        let n = rest.len();
        // the mesh radius in working units (half the diagonal)
        let radius = (0.5 * diag / frame.h).max(1e-12);
        let unit = 1.0 / radius;
        let edges = mesh_edges(mesh);
        let mut entries = Vec::with_capacity(n * 10 + edges.len() * 4);
        for i in 0..n {
            for a in 0..4 {
                for b in 0..=a {
                    entries.push((4 * i + a, 4 * i + b));
                }
            }
        }
        for e in &edges {
            let (i, j) = (e[0] as usize, e[1] as usize);
            for a in 0..4 {
                entries.push((4 * i + a, 4 * j + a));
            }
        }
        let pattern = Pattern::new(4 * n, entries);
        let g2 = [1.0, 1.0, 1.0, gamma * gamma];
        let at = |pattern: &Pattern, r: usize, c: usize| {
            pattern
                .index(r, c)
                .ok_or_else(|| Error::invalid("non-rigid fit: affine pattern is incomplete"))
        };
        let mut edge_terms = Vec::with_capacity(edges.len());
        for e in &edges {
            let (i, j) = (e[0] as usize, e[1] as usize);
            let mut idx = [[0usize; 3]; 4];
            for (a, row) in idx.iter_mut().enumerate() {
                *row = [
                    at(&pattern, 4 * i + a, 4 * i + a)?,
                    at(&pattern, 4 * j + a, 4 * j + a)?,
                    at(&pattern, 4 * i + a, 4 * j + a)?,
                ];
            }
            edge_terms.push((i, j, idx));
        }
        let stiffness = vec![0.0; pattern.nnz()];
        let mut block = vec![[[0usize; 4]; 4]; n];
        for (i, bl) in block.iter_mut().enumerate() {
            for a in 0..4 {
                for b in 0..=a {
                    bl[a][b] = at(&pattern, 4 * i + a, 4 * i + b)?;
                    bl[b][a] = bl[a][b];
                }
            }
        }
        let vt = rest
            .iter()
            .map(|v| [v[0] * unit, v[1] * unit, v[2] * unit, 1.0])
            .collect();
        let values = vec![0.0; pattern.nnz()];
        let solver = SpdSolver::new(pattern, 3)?;
        let mut model = AffineModel {
            solver,
            stiffness,
            edge_terms,
            g2,
            block,
            vt,
            unit,
            values,
            rhs: vec![0.0; 12 * n],
            weights: vec![0.0; n],
            n,
        };
        model.stiffen(&vec![1.0; n]);
        Ok(model)
    }
}

impl AffineModel {
    /// The edge stiffness with each edge weighted by the larger multiplier of its ends.
    fn stiffen(&mut self, multiplier: &[f64]) {
        self.stiffness.iter_mut().for_each(|s| *s = 0.0);
        for &(i, j, idx) in &self.edge_terms {
            let c = multiplier[i].max(multiplier[j]);
            for (a, e) in idx.iter().enumerate() {
                let w = c * self.g2[a];
                self.stiffness[e[0]] += w;
                self.stiffness[e[1]] += w;
                self.stiffness[e[2]] -= w;
            }
        }
    }
}

impl Model for AffineModel {
    fn factorize(
        &mut self,
        smoothing: f64,
        weights: &[f64],
        constraints: &[(usize, [f64; 3], f64)],
    ) -> Result<()> {
        // data residuals in affine units (ṽᵀX − u·unit). The edge term is first order: a
        // displacement varying over ℓ changes a neighbour's translation by about d·h/ℓ, so
        // the two terms balance over `smoothing` = ℓ/h spacings when α = smoothing²
        let alpha = smoothing * smoothing;
        for (v, s) in self.values.iter_mut().zip(&self.stiffness) {
            *v = alpha * s;
        }
        let (values, block, vt) = (&mut self.values, &self.block, &self.vt);
        // the anchor pulls Xᵢ to the identity (the rest position): ANCHOR · |Xᵢ − X⁰|²
        for bl in block.iter() {
            for (a, row) in bl.iter().enumerate() {
                values[row[a]] += ANCHOR;
            }
        }
        let mut add = |i: usize, w: f64| {
            let v = vt[i];
            for a in 0..4 {
                for b in 0..=a {
                    values[block[i][a][b]] += w * v[a] * v[b];
                }
            }
        };
        for (i, w) in weights.iter().enumerate() {
            if *w > 0.0 {
                add(i, *w);
            }
        }
        for &(i, _, w) in constraints {
            add(i, w);
        }
        self.weights.copy_from_slice(weights);
        self.solver.factorize(&self.values)
    }

    fn solve(
        &mut self,
        targets: &[[f64; 3]],
        constraints: &[(usize, [f64; 3], f64)],
    ) -> Result<Vec<[f64; 3]>> {
        let n = self.n;
        let m = 4 * n;
        let unit = self.unit;
        self.rhs.iter_mut().for_each(|r| *r = 0.0);
        let (rhs, vt) = (&mut self.rhs, &self.vt);
        for i in 0..n {
            for k in 0..3 {
                // ANCHOR · X⁰: the identity's rows
                rhs[k * m + 4 * i + k] += ANCHOR;
            }
        }
        let mut add = |i: usize, w: f64, u: [f64; 3]| {
            let v = vt[i];
            for a in 0..4 {
                for k in 0..3 {
                    rhs[k * m + 4 * i + a] += w * v[a] * u[k] * unit;
                }
            }
        };
        for i in 0..n {
            if self.weights[i] > 0.0 {
                add(i, self.weights[i], targets[i]);
            }
        }
        for &(i, u, w) in constraints {
            add(i, w, u);
        }
        self.solver.solve(&mut self.rhs, 3)?;
        let rhs = &self.rhs;
        Ok((0..n)
            .map(|i| {
                let v = self.vt[i];
                [0, 1, 2].map(|k| (0..4).map(|a| v[a] * rhs[k * m + 4 * i + a]).sum::<f64>() / unit)
            })
            .collect())
    }
}
