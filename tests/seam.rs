//! Following a flow across a chart edge: `PreparedScan::continue_across_edge` on a cylinder
//! whose cylindrical unwrap has a seam, with the answer known in closed form.

use uvtrack::geom::Surface;
use uvtrack::image::Image;
use uvtrack::mesh::{Scan, ScanParts};
use uvtrack::register::PreparedScan;

const R: f32 = 50.0;
const H: f32 = 100.0;
const SEGMENTS: usize = 96;
const ROWS: usize = 24;

/// A cylinder of radius R and height H around the y axis, unwrapped cylindrically: u = θ/2π,
/// v = y/H. The positions are shared across the seam at θ = 0; the UVs are not (u = 0 on
/// one side, u = 1 on the other), so the layout stops where the surface goes on.
fn cylinder() -> Scan {
    let mut positions = Vec::new();
    let mut uvs = Vec::new();
    for j in 0..=ROWS {
        let y = H * j as f32 / ROWS as f32;
        for i in 0..SEGMENTS {
            let t = std::f32::consts::TAU * i as f32 / SEGMENTS as f32;
            positions.push([R * t.sin(), y, R * t.cos()]);
        }
        for i in 0..=SEGMENTS {
            uvs.push([i as f32 / SEGMENTS as f32, j as f32 / ROWS as f32]);
        }
    }
    let (mut tris, mut uv_tris) = (Vec::new(), Vec::new());
    for j in 0..ROWS {
        for i in 0..SEGMENTS {
            let p = |jj: usize, ii: usize| (jj * SEGMENTS + ii % SEGMENTS) as u32;
            let q = |jj: usize, ii: usize| (jj * (SEGMENTS + 1) + ii) as u32;
            tris.push([p(j, i), p(j, i + 1), p(j + 1, i + 1)]);
            uv_tris.push([q(j, i), q(j, i + 1), q(j + 1, i + 1)]);
            tris.push([p(j, i), p(j + 1, i + 1), p(j + 1, i)]);
            uv_tris.push([q(j, i), q(j + 1, i + 1), q(j + 1, i)]);
        }
    }
    Scan::new(ScanParts {
        positions,
        tris,
        uvs,
        uv_tris,
        normals: Vec::new(),
        normal_tris: Vec::new(),
        face_material: Vec::new(),
        material_names: Vec::new(),
        texture: Some(Image::new(64, 64, 3)),
        texture_path: None,
        source: None,
        source_vertex: None,
        tiles: None,
    })
    .unwrap()
}

fn on_cylinder(u: f32, v: f32) -> [f32; 3] {
    let t = std::f32::consts::TAU * u;
    [R * t.sin(), H * v, R * t.cos()]
}

fn dist(a: [f32; 3], b: [f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[test]
fn a_point_past_the_seam_lands_on_the_other_side_of_the_cylinder() {
    let scan = cylinder();
    let surface = Surface::new(&scan).unwrap();
    let prepared = PreparedScan::new(scan, 256, 256).unwrap();
    // past the u = 1 edge by 0.01 … 0.04 of a turn (3 … 13 mm of skin): the surface goes on
    // at u = 0.01 … 0.04, on the far side of the layout
    for k in 1..=4 {
        let d = 0.01 * k as f32;
        for v in [0.3f32, 0.5, 0.7] {
            let (p, step) = prepared
                .continue_across_edge([1.0 + d as f64, v as f64], &surface)
                .unwrap_or_else(|| panic!("refused at u = 1 + {d}, v = {v}"));
            let want = on_cylinder(d, v);
            // the plane's continuation meets the cylinder at atan(s/R) instead of s/R: at
            // 13 mm, 0.3 mm along the arc; the rest is the polygon's chord error
            assert!(
                dist(p, want) < 0.4,
                "u = 1 + {d}, v = {v}: {p:?}, want {want:?}"
            );
            let arc = std::f32::consts::TAU * R * d;
            assert!((step - arc).abs() < 0.05 * arc, "{step} against {arc}");
            // and the nearest point of the chart (what the resampling took before) is off
            // by the whole step
            assert!(dist(on_cylinder(1.0, v), want) > 0.9 * arc);
        }
        // the same from the u = 0 edge, going the other way
        let (p, _) = prepared
            .continue_across_edge([-(d as f64), 0.5], &surface)
            .unwrap();
        assert!(dist(p, on_cylinder(1.0 - d, 0.5)) < 0.4, "{p:?}");
    }
}

#[test]
fn a_point_past_the_mesh_boundary_or_inside_a_chart_is_not_continued() {
    let scan = cylinder();
    let surface = Surface::new(&scan).unwrap();
    let prepared = PreparedScan::new(scan, 256, 256).unwrap();
    // below the bottom rim and above the top one the surface does not go on
    for v in [-0.02f64, -0.05, 1.03] {
        assert!(
            prepared.continue_across_edge([0.4, v], &surface).is_none(),
            "v = {v}"
        );
    }
    // inside the chart there is nothing to continue
    assert!(prepared
        .continue_across_edge([0.4, 0.5], &surface)
        .is_none());
}
