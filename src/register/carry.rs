//! The flow's correction carried to where the geometric fit stands.
//!
//! Where the flow is followed, a registered vertex moves from its place on the geometric fit
//! by the flow's correction (the skin's slide along the surface that geometry cannot see).
//! Where the fit stands (a nostril's rim, a vertex that left the scan's unwrap, a stretched
//! part of the space, a vertex the space does not show), the fit alone is the answer, and
//! the fit is worst exactly where the surface bends most: next to a vertex that the flow
//! puts 0.1 mm from the truth, the fit may be 2 mm off. The correction field is smooth over
//! the surface, so it is carried in from the followed vertices around: a screened harmonic
//! interpolation over the reference's edges (weights 1/|e|², fixed at the followed vertices,
//! fading to zero over [`CARRY_LENGTH`] of the diagonal away from them), then put back on the
//! scan's surface where the fit had a counterpart there.

use crate::error::Result;
use crate::geom::sparse::{Pattern, SpdSolver};

/// How far (in the reference's diagonal) the correction reaches into a region where the fit
/// stands before it fades (e-fold length of the screening): long enough to bridge a nostril
/// or an eyelid, short enough that a correction does not spread over a region with nothing
/// to say. Measured (atlas sample, mean mm all vertices / face): none 0.621 / 0.245,
/// 0.015: 0.503 / 0.164, 0.03: 0.483 / 0.162, 0.06: 0.502 / 0.161; the shipped sample
/// alike. On the paper's path (`--uv-space scan`) carrying was worse (all 2.92 → 3.23 mm:
/// its flow is poor on the neck and the back, and that correction would spread), so only
/// the registration space's path carries.
pub const CARRY_LENGTH: f64 = 0.03;

/// A followed vertex is an outlier of the flow when its correction differs from the median
/// of its followed neighbours' (component by component) by more than this share of its
/// mean edge length (a floor against rounding), plus [`OUTLIER_CORRECTION_SHARE`] of that
/// median's length, plus [`OUTLIER_SPREAD`] times the neighbours' own spread about it (their
/// median absolute deviation): a break that its neighbours do not share. Measured (the
/// reference registered to itself, largest vertex error; atlas sample face mean; hard
/// sample face mean): no test 2.46 / 0.162 / 0.332 mm; edge share 0.5 alone 0.45 / 0.167 /
/// 0.392; 0.5 with the correction share 0.453 / 0.159 / 0.332; 0.1 with the spread term
/// 0.067 / 0.158 / 0.332; 0.02 with it 0.006 / 0.156 / 0.332 (about 70 outliers a scan of
/// some 5,000 followed vertices). 0.25 of the edge alone took the atlas face to 0.197 mm.
pub const OUTLIER_EDGE_SHARE: f64 = 0.02;

/// The part of the outlier test that grows with the correction itself: where the skin
/// slides far (a jaw dropped 25 mm), neighbouring corrections differ more.
pub const OUTLIER_CORRECTION_SHARE: f64 = 0.25;

/// The part of the outlier test that grows with how much the neighbours' corrections
/// already differ among themselves (strain, a fold of the skin).
pub const OUTLIER_SPREAD: f64 = 3.0;

/// What [`carry_correction`] did.
#[derive(Clone, Debug, Default)]
pub struct Carried {
    /// Vertices where the fit stood that took a carried correction.
    pub moved: usize,
    /// Followed vertices found to be outliers (now standing, with a carried correction).
    pub outliers: Vec<usize>,
}

/// Moves every vertex of `positions` that is not `followed` by the correction carried from
/// the followed ones: `positions[v] = fit[v] + d[v]`, where `d = positions − fit` at the
/// followed vertices and `d` is the screened harmonic interpolation elsewhere. First the
/// followed vertices whose correction breaks from their neighbours' (see
/// [`OUTLIER_EDGE_SHARE`]) are taken out of `followed`. `tris`: the reference's triangles;
/// `length`: the fading length in mesh units.
pub fn carry_correction(
    tris: &[[u32; 3]],
    fit: &[[f32; 3]],
    positions: &mut [[f32; 3]],
    followed: &mut [bool],
    length: f64,
) -> Result<Carried> {
    let n = positions.len();
    let mut out = Carried::default();
    if fit.len() != n || followed.len() != n || length.is_nan() || length <= 0.0 {
        return Ok(out);
    }
    // free vertices: the ones where the fit stands, and that have a followed vertex within
    // reach over the edges (others would get a correction of zero)
    let mut free_of = vec![u32::MAX; n];
    let mut free: Vec<usize> = Vec::new();
    let mut edges: Vec<(u32, u32, f64)> = Vec::with_capacity(tris.len() * 3 / 2);
    {
        let mut seen = std::collections::HashSet::with_capacity(tris.len() * 2);
        for t in tris {
            for k in 0..3 {
                let (a, b) = (t[k].min(t[(k + 1) % 3]), t[k].max(t[(k + 1) % 3]));
                if a == b || b as usize >= n || !seen.insert((a, b)) {
                    continue;
                }
                let (pa, pb) = (fit[a as usize], fit[b as usize]);
                let l2: f64 = (0..3).map(|c| (pa[c] as f64 - pb[c] as f64).powi(2)).sum();
                if l2.is_finite() && l2 > 0.0 {
                    edges.push((a, b, 1.0 / l2.max(1e-12 * length * length)));
                }
            }
        }
    }
    // a followed vertex whose correction breaks from its followed neighbours' (their
    // median), by more than their own spread and a share of the correction, was sent by
    // the flow onto another surface (behind an ear's rim, within a sliver of overlap of
    // the unwrap): the skin's slide is smooth at that scale, so it stands with the fit and
    // takes the carried correction instead
    {
        let mut nbr: Vec<Vec<u32>> = vec![Vec::new(); n];
        let mut len = vec![0.0f64; n];
        for &(a, b, w) in &edges {
            let l = (1.0 / w).sqrt();
            nbr[a as usize].push(b);
            nbr[b as usize].push(a);
            len[a as usize] += l;
            len[b as usize] += l;
        }
        // against the component-wise median of the followed neighbours, so that two
        // outliers side by side do not hide each other
        let mut vals: Vec<f64> = Vec::with_capacity(16);
        let mut all_out = Vec::new();
        // twice: an outlier hides part of a neighbour's break from the others
        for _ in 0..2 {
            let pos: &[[f32; 3]] = positions;
            let corr =
                |v: usize| -> [f64; 3] { [0, 1, 2].map(|c| pos[v][c] as f64 - fit[v][c] as f64) };
            let outliers: Vec<usize> = (0..n)
                .filter(|&v| {
                    if !followed[v] {
                        return false;
                    }
                    let d = corr(v);
                    let mut r2 = 0.0;
                    let mut m2 = 0.0;
                    let mut s2 = 0.0;
                    for c in 0..3 {
                        vals.clear();
                        vals.extend(
                            nbr[v]
                                .iter()
                                .filter(|&&j| followed[j as usize])
                                .map(|&j| corr(j as usize)[c]),
                        );
                        if vals.len() < 2 {
                            // too few followed neighbours to check it against: a vertex at
                            // the fringe of the followed part, where the flow is least sure
                            return true;
                        }
                        vals.sort_unstable_by(f64::total_cmp);
                        let k = vals.len();
                        let med = if k % 2 == 1 {
                            vals[k / 2]
                        } else {
                            0.5 * (vals[k / 2 - 1] + vals[k / 2])
                        };
                        r2 += (d[c] - med).powi(2);
                        m2 += med * med;
                        for x in vals.iter_mut() {
                            *x = (*x - med).abs();
                        }
                        vals.sort_unstable_by(f64::total_cmp);
                        s2 += vals[k / 2].powi(2);
                    }
                    r2.sqrt()
                        > OUTLIER_EDGE_SHARE * len[v] / nbr[v].len().max(1) as f64
                            + OUTLIER_CORRECTION_SHARE * m2.sqrt()
                            + OUTLIER_SPREAD * s2.sqrt()
                })
                .collect();
            for &v in &outliers {
                followed[v] = false;
                positions[v] = fit[v];
            }
            all_out.extend(outliers);
        }
        all_out.sort_unstable();
        out.outliers = all_out;
    }
    let any_followed = followed.iter().any(|f| *f);
    for v in 0..n {
        if !followed[v] && any_followed {
            free_of[v] = free.len() as u32;
            free.push(v);
        }
    }
    if free.is_empty() {
        return Ok(out);
    }
    let m = free.len();
    let pattern = Pattern::new(
        m,
        edges.iter().filter_map(|&(a, b, _)| {
            let (fa, fb) = (free_of[a as usize], free_of[b as usize]);
            (fa != u32::MAX && fb != u32::MAX).then_some((fa as usize, fb as usize))
        }),
    );
    let mut values = vec![0.0f64; pattern.nnz()];
    let mut degree = vec![0u32; m];
    let mut rhs = vec![0.0f64; 3 * m];
    let correction =
        |v: usize| -> [f64; 3] { [0, 1, 2].map(|c| positions[v][c] as f64 - fit[v][c] as f64) };
    for &(a, b, w) in &edges {
        let (fa, fb) = (free_of[a as usize], free_of[b as usize]);
        for (f, other, fo) in [(fa, b, fb), (fb, a, fa)] {
            if f == u32::MAX {
                continue;
            }
            let f = f as usize;
            degree[f] += 1;
            if let Some(k) = pattern.index(f, f) {
                values[k] += w;
            }
            if fo == u32::MAX {
                // a followed neighbour: its correction is known
                let d = correction(other as usize);
                for c in 0..3 {
                    rhs[c * m + f] += w * d[c];
                }
            } else if f < fo as usize {
                if let Some(k) = pattern.index(f, fo as usize) {
                    values[k] -= w;
                }
            }
        }
    }
    // the screening: μ = (degree / 4) / length² per vertex, the scale at which a regular
    // grid's sum over its edges is the Laplacian; on every free vertex, so that the system
    // is positive definite even in a region of no followed vertex
    let inv_l2 = 1.0 / (length * length);
    for f in 0..m {
        if let Some(k) = pattern.index(f, f) {
            values[k] += (degree[f].max(1) as f64 / 4.0) * inv_l2;
        }
    }
    let mut solver = SpdSolver::new(pattern, 3)?;
    solver.factorize(&values)?;
    solver.solve(&mut rhs, 3)?;
    for (f, &v) in free.iter().enumerate() {
        let d = [rhs[f], rhs[m + f], rhs[2 * m + f]];
        if !d.iter().all(|x| x.is_finite()) {
            continue;
        }
        positions[v] = [0, 1, 2].map(|c| (fit[v][c] as f64 + d[c]) as f32);
        out.moved += 1;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A strip of a regular grid (unit spacing) in the plane z = 0.
    fn grid(nx: usize, ny: usize) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let mut p = Vec::new();
        for y in 0..ny {
            for x in 0..nx {
                p.push([x as f32, y as f32, 0.0]);
            }
        }
        (p, crate::geom::mesh3::grid_tris(nx, ny, &[]))
    }

    #[test]
    fn a_constant_correction_fills_a_hole_and_fades_away_from_it() {
        let (fit, tris) = grid(41, 41);
        let n = fit.len();
        // followed: a ring around the centre, with a correction of (0, 0, 1); a hole of
        // radius 3 inside, and the rest outside the ring stands too
        let mut followed = vec![false; n];
        let mut positions = fit.clone();
        for v in 0..n {
            let (x, y) = (fit[v][0] - 20.0, fit[v][1] - 20.0);
            let r = (x * x + y * y).sqrt();
            if (3.0..=6.0).contains(&r) {
                followed[v] = true;
                positions[v][2] = 1.0;
            }
        }
        let r = carry_correction(&tris, &fit, &mut positions, &mut followed, 50.0).unwrap();
        assert!(r.outliers.is_empty());
        assert_eq!(r.moved, followed.iter().filter(|f| !**f).count());
        // the hole's centre takes nearly the whole correction (a long fading length)
        let c = 20 * 41 + 20;
        assert!((positions[c][2] - 1.0).abs() < 0.02, "{}", positions[c][2]);
        assert_eq!([positions[c][0], positions[c][1]], [20.0, 20.0]);
        // followed vertices keep their positions
        for v in 0..n {
            if followed[v] {
                assert_eq!(positions[v][2], 1.0);
            }
        }
        // with a short fading length, the corner (20 units from the ring) keeps the fit
        let mut short = fit.clone();
        for v in 0..n {
            if followed[v] {
                short[v][2] = 1.0;
            }
        }
        carry_correction(&tris, &fit, &mut short, &mut followed, 2.0).unwrap();
        assert!(short[0][2].abs() < 1e-3, "{}", short[0][2]);
        // and the centre of the hole, 3 units in, takes part of it
        assert!(short[c][2] > 0.2 && short[c][2] < 1.0, "{}", short[c][2]);
    }

    #[test]
    fn a_linear_correction_is_carried_on_linearly_into_a_small_hole() {
        let (fit, tris) = grid(21, 21);
        let n = fit.len();
        let mut followed = vec![true; n];
        let mut positions = fit.clone();
        for v in 0..n {
            positions[v][2] = 0.1 * fit[v][0];
        }
        let hole = [10 * 21 + 10, 10 * 21 + 11, 11 * 21 + 10];
        for &v in &hole {
            followed[v] = false;
            positions[v][2] = 0.0;
        }
        carry_correction(&tris, &fit, &mut positions, &mut followed, 100.0).unwrap();
        for &v in &hole {
            let want = 0.1 * fit[v][0];
            assert!(
                (positions[v][2] - want).abs() < 2e-3,
                "{} {}",
                positions[v][2],
                want
            );
        }
    }

    #[test]
    fn nothing_followed_or_nothing_standing_moves_nothing() {
        let (fit, tris) = grid(5, 5);
        let mut p = fit.clone();
        let r = carry_correction(&tris, &fit, &mut p, &mut [false; 25], 1.0).unwrap();
        assert_eq!((r.moved, r.outliers.len()), (0, 0));
        let r = carry_correction(&tris, &fit, &mut p, &mut [true; 25], 1.0).unwrap();
        assert_eq!((r.moved, r.outliers.len()), (0, 0));
        assert_eq!(p, fit);
    }

    #[test]
    fn a_vertex_sent_onto_another_surface_is_an_outlier_and_takes_its_neighbours_correction() {
        let (fit, tris) = grid(21, 21);
        let n = fit.len();
        let mut followed = vec![true; n];
        // a smooth slide of 0.2 along x everywhere, and one vertex thrown 3 units off
        let mut positions: Vec<[f32; 3]> = fit.iter().map(|p| [p[0] + 0.2, p[1], p[2]]).collect();
        let bad = 7 * 21 + 12;
        positions[bad] = [fit[bad][0] + 0.2, fit[bad][1], fit[bad][2] - 3.0];
        let r = carry_correction(&tris, &fit, &mut positions, &mut followed, 10.0).unwrap();
        assert_eq!(r.outliers, vec![bad]);
        assert!(!followed[bad]);
        assert_eq!(r.moved, 1);
        let want = [fit[bad][0] + 0.2, fit[bad][1], fit[bad][2]];
        for c in 0..3 {
            assert!(
                (positions[bad][c] - want[c]).abs() < 0.01,
                "{:?}",
                positions[bad]
            );
        }
        // its neighbours, followed, keep their own positions
        assert_eq!(
            positions[bad + 1],
            [fit[bad + 1][0] + 0.2, fit[bad + 1][1], 0.0]
        );
    }
}
