//! Registration-space probe: builds the registration space of a reference, bakes the
//! reference and a scan into it (the scan through a given fit of the reference: its truth
//! positions when `--truth` is given) and writes the maps:
//! `cargo run --release --example space_probe -- REF SCAN OUT [cylindrical|own] [truth.json]`.

use std::path::PathBuf;
use uvtrack::register::bake::{bake, texture_density, BakeParams, BakeSource};
use uvtrack::register::space::{RegistrationSpace, SpaceKind};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let (rp, sp, out) = (
        PathBuf::from(&a[0]),
        PathBuf::from(&a[1]),
        PathBuf::from(&a[2]),
    );
    let force = match a.get(3).map(String::as_str) {
        Some("cylindrical") => Some(SpaceKind::Cylindrical),
        Some("own") => Some(SpaceKind::Own),
        _ => None,
    };
    std::fs::create_dir_all(&out)?;
    let r = uvtrack::register::load_textured(&rp, u64::MAX)?;
    let s = uvtrack::register::load_textured(&sp, u64::MAX)?;
    let tex = r.texture().unwrap();
    let t = std::time::Instant::now();
    let space = RegistrationSpace::new(&r, tex.width, tex.height, force)?;
    println!(
        "space {:?} {}x{}: {} of {} triangles, area share {:.3}, own chart share {:.3}, {:.2} s",
        space.kind,
        space.width,
        space.height,
        space.tris.len(),
        r.tris().len(),
        space.area_share,
        space.own_chart_share,
        t.elapsed().as_secs_f64()
    );
    if let Some(f) = &space.frame {
        println!(
            "frame axis {:?} front {:?} radius {:.1} h {:.1}..{:.1}",
            f.axis, f.front, f.radius, f.h_min, f.h_max
        );
    }
    let ref_mesh = space.mesh(space.gather(r.positions()), None)?;
    let dens = texture_density(&ref_mesh, space.width, space.height);
    let params = BakeParams {
        max_distance: 5.0,
        max_normal_angle_deg: 60.0,
    };
    let t = std::time::Instant::now();
    let rs = BakeSource::new(&r, dens)?;
    let rb = bake(&ref_mesh, &rs, space.width, space.height, &params)?;
    println!(
        "reference bake: valid {:.3}, {:.2} s",
        rb.valid_fraction,
        t.elapsed().as_secs_f64()
    );
    uvtrack::image::save_png(&rb.map, &out.join("ref_space.png"))?;
    // the scan through the fit: the truth positions if given, else the reference as it is
    let fit: Vec<[f32; 3]> = match a.get(4) {
        Some(tp) => {
            let truth = uvtrack::register::truth::Truth::read(std::path::Path::new(tp))?;
            let name = sp.file_stem().unwrap().to_string_lossy().into_owned();
            truth.scans[&name].clone()
        }
        None => r.positions().to_vec(),
    };
    let fit_mesh = space.mesh(space.gather(&fit), None)?;
    let t = std::time::Instant::now();
    let ss = BakeSource::new(&s, dens)?;
    let sb = bake(&fit_mesh, &ss, space.width, space.height, &params)?;
    println!(
        "scan bake: valid {:.3}, {:.2} s",
        sb.valid_fraction,
        t.elapsed().as_secs_f64()
    );
    uvtrack::image::save_png(&sb.map, &out.join("scan_space.png"))?;
    let m = uvtrack::image::Image::from_planes(space.width, space.height, 1, sb.valid.clone());
    uvtrack::image::save_png(&m, &out.join("scan_valid.png"))?;
    Ok(())
}
