//! Property tests of the geometry, with shared strategies: random triangles, jittered grid
//! layouts (optionally with some triangles flipped), small images.
//!
//! - barycentric coordinates reconstruct the point and are those it was built from;
//! - point location finds a triangle holding any point built inside the layout;
//! - flip and degenerate counts do not change when the UV layout is rotated;
//! - warping by the zero flow returns the image;
//! - the cotangent Laplacian of an affine field vanishes at interior vertices.

use proptest::prelude::*;
use uvtrack::flow::laplacian::Cotan;
use uvtrack::geom::{barycentric, signed_area2, TriMesh2};
use uvtrack::image::{warp, Image};
use uvtrack::uv::{analyse_flips, FlipParams, UvLocator};

/// A triangle whose doubled area is at least 0.05 of its bounding scale squared (not a
/// sliver), coordinates in [-10, 10].
fn triangle() -> impl Strategy<Value = [[f32; 2]; 3]> {
    prop::array::uniform3(prop::array::uniform2(-10.0f32..10.0)).prop_filter("not a sliver", |t| {
        let e = |a: [f32; 2], b: [f32; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
        let l = e(t[0], t[1]).max(e(t[1], t[2])).max(e(t[2], t[0]));
        signed_area2(t[0], t[1], t[2]).abs() > 0.05 * l * l && l > 0.1
    })
}

/// Barycentric weights, positive, summing to one.
fn weights() -> impl Strategy<Value = [f32; 3]> {
    prop::array::uniform3(0.01f32..1.0).prop_map(|w| {
        let s = w[0] + w[1] + w[2];
        [w[0] / s, w[1] / s, w[2] / s]
    })
}

fn mix(t: &[[f32; 2]; 3], l: [f32; 3]) -> [f32; 2] {
    [
        l[0] * t[0][0] + l[1] * t[1][0] + l[2] * t[2][0],
        l[0] * t[0][1] + l[1] * t[1][1] + l[2] * t[2][1],
    ]
}

/// A layout: an `n × m` grid of vertices over `[0.2, 0.8]²` (uv), interior vertices jittered
/// by up to 20 % of the spacing (so no triangle turns over), two triangles per cell.
#[derive(Clone, Debug)]
struct Layout {
    uvs: Vec<[f32; 2]>,
    tris: Vec<[u32; 3]>,
    nx: usize,
    ny: usize,
}

fn layout() -> impl Strategy<Value = Layout> {
    (3usize..9, 3usize..9)
        .prop_flat_map(|(nx, ny)| {
            (
                Just((nx, ny)),
                prop::collection::vec(prop::array::uniform2(-0.2f32..0.2), nx * ny),
            )
        })
        .prop_map(|((nx, ny), jitter)| {
            let (sx, sy) = (0.6 / (nx - 1) as f32, 0.6 / (ny - 1) as f32);
            let mut uvs = Vec::with_capacity(nx * ny);
            for j in 0..ny {
                for i in 0..nx {
                    let interior = i > 0 && j > 0 && i + 1 < nx && j + 1 < ny;
                    let d = if interior {
                        jitter[j * nx + i]
                    } else {
                        [0.0; 2]
                    };
                    uvs.push([0.2 + (i as f32 + d[0]) * sx, 0.2 + (j as f32 + d[1]) * sy]);
                }
            }
            let id = |i: usize, j: usize| (j * nx + i) as u32;
            let mut tris = Vec::new();
            for j in 0..ny - 1 {
                for i in 0..nx - 1 {
                    // counter-clockwise with v up
                    tris.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                    tris.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
                }
            }
            Layout { uvs, tris, nx, ny }
        })
}

/// A layout with up to a quarter of its triangles flipped (two corners swapped).
fn flipped_layout() -> impl Strategy<Value = Layout> {
    layout()
        .prop_flat_map(|l| {
            let n = l.tris.len();
            (Just(l), prop::collection::vec(0..n, 0..=n / 4))
        })
        .prop_map(|(mut l, flips)| {
            for f in flips {
                l.tris[f].swap(1, 2);
            }
            l
        })
}

fn rotate(uvs: &[[f32; 2]], angle: f32) -> Vec<[f32; 2]> {
    let (s, c) = angle.sin_cos();
    uvs.iter()
        .map(|p| {
            let (x, y) = (p[0] - 0.5, p[1] - 0.5);
            [0.5 + c * x - s * y, 0.5 + s * x + c * y]
        })
        .collect()
}

fn image() -> impl Strategy<Value = Image> {
    (
        1usize..12,
        1usize..12,
        prop_oneof![Just(1usize), Just(3usize)],
    )
        .prop_flat_map(|(w, h, c)| {
            prop::collection::vec(0.0f32..1.0, w * h * c)
                .prop_map(move |data| Image::from_planes(w, h, c, data))
        })
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 256,
        // no regression files next to the sources: failures print their minimal case
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn barycentric_coordinates_are_recovered(t in triangle(), l in weights()) {
        let p = mix(&t, l);
        let b = barycentric(p, t[0], t[1], t[2]).expect("non-degenerate");
        for k in 0..3 {
            prop_assert!((b[k] - l[k]).abs() < 1e-3, "{b:?} vs {l:?}");
        }
        let q = mix(&t, b);
        prop_assert!((q[0] - p[0]).abs() < 1e-3 && (q[1] - p[1]).abs() < 1e-3);
        prop_assert!((b[0] + b[1] + b[2] - 1.0).abs() < 1e-5);
    }

    #[test]
    fn degenerate_triangles_have_no_barycentric_coordinates(a in prop::array::uniform2(-5.0f32..5.0), p in prop::array::uniform2(-5.0f32..5.0)) {
        prop_assert!(barycentric(p, a, a, a).is_none());
    }

    #[test]
    fn point_location_finds_a_triangle_holding_the_point(l in layout(), pick in any::<prop::sample::Index>(), w in weights()) {
        let loc = UvLocator::new(&l.uvs, &l.tris).unwrap();
        let f = pick.index(l.tris.len());
        let t = l.tris[f].map(|i| l.uvs[i as usize]);
        let p = mix(&t, w);
        let found = loc.locate_inside(p).expect("a point inside the layout is located");
        prop_assert!(found.is_inside());
        let ft = l.tris[found.tri as usize].map(|i| l.uvs[i as usize]);
        let q = mix(&ft, found.bary);
        prop_assert!((q[0] - p[0]).abs() < 1e-4 && (q[1] - p[1]).abs() < 1e-4, "{p:?} → {q:?}");
        prop_assert!(found.bary.iter().all(|&b| b > -1e-4));
        // the located triangle is the one it was built in unless p is on a shared edge
        if w.iter().all(|&x| x > 0.02) {
            prop_assert_eq!(found.tri as usize, f);
        }
        // a point outside every triangle gets the nearest one, at a positive distance
        let out = loc.locate([0.05, 0.5]).unwrap();
        prop_assert!(!out.is_inside() && out.distance > 0.1);
    }

    #[test]
    fn flip_counts_do_not_change_when_the_layout_is_rotated(l in flipped_layout(), angle in 0.0f32..std::f32::consts::TAU) {
        let params = FlipParams { resolution: 64, ..Default::default() };
        let a = analyse_flips(&l.uvs, &l.tris, &params).unwrap();
        for uvs in [rotate(&l.uvs, angle), rotate(&l.uvs, std::f32::consts::FRAC_PI_2)] {
            let b = analyse_flips(&uvs, &l.tris, &params).unwrap();
            prop_assert_eq!(a.flipped, b.flipped);
            prop_assert_eq!(&a.flipped_faces, &b.flipped_faces);
            prop_assert_eq!(a.degenerate, b.degenerate);
            prop_assert_eq!(a.islands, b.islands);
        }
        // and the count is right: the swapped triangles are the minority of one island
        let swapped = l.tris.iter().filter(|t| {
            signed_area2(l.uvs[t[0] as usize], l.uvs[t[1] as usize], l.uvs[t[2] as usize]) < 0.0
        }).count();
        prop_assert_eq!(a.flipped, swapped);
        prop_assert_eq!(l.tris.len(), 2 * (l.nx - 1) * (l.ny - 1));
    }

    #[test]
    fn warping_by_the_zero_flow_returns_the_image(img in image()) {
        let n = img.width * img.height;
        let zero = vec![0.0f32; n];
        let out = warp(&img, &zero, &zero);
        prop_assert_eq!((out.width, out.height, out.channels), (img.width, img.height, img.channels));
        for (a, b) in out.data.iter().zip(&img.data) {
            prop_assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        }
    }

    #[test]
    fn cotangent_laplacian_vanishes_on_affine_fields(
        l in layout(),
        a in -3.0f32..3.0,
        b in -3.0f32..3.0,
        c in -3.0f32..3.0,
    ) {
        // the layout in texel units of a 100² image
        let verts: Vec<[f32; 2]> = l.uvs.iter().map(|p| [p[0] * 100.0, p[1] * 100.0]).collect();
        let mesh = TriMesh2::new(verts.clone(), l.tris.clone()).unwrap();
        let cot = Cotan::new(&mesh, &verts);
        let f: Vec<f32> = verts.iter().map(|p| a * p[0] + b * p[1] + c).collect();
        let d = cot.delta(&f);
        for j in 1..l.ny - 1 {
            for i in 1..l.nx - 1 {
                let k = j * l.nx + i;
                // relative to the size of the terms summed
                let scale: f32 = cot.rings[k]
                    .iter()
                    .map(|&(n, w)| (w * (f[k] - f[n as usize])).abs())
                    .sum::<f32>()
                    / cot.areas[k];
                prop_assert!(d[k].abs() <= 1e-4 * scale + 1e-5, "vertex {k}: δ = {} (scale {scale})", d[k]);
            }
        }
        // and it does not vanish on a quadratic field (the test can fail)
        let q: Vec<f32> = verts.iter().map(|p| p[0] * p[0] + p[1] * p[1]).collect();
        let dq = cot.delta(&q);
        let k = (l.ny / 2) * l.nx + l.nx / 2;
        prop_assert!(dq[k].abs() > 1e-3, "δ of |x|² = {}", dq[k]);
    }
}
