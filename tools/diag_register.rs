//! Dev probe: per reference vertex, the errors of the geometric fit, of the flow (scan
//! path and registration-space path) and of the blend, with the confidence and stretch,
//! as CSV per scan into OUT. `diag_register SAMPLE_DIR OUT`.
use std::io::Write;
use std::path::Path;
use uvtrack::flow::Method;
use uvtrack::register::reference::Registration;
use uvtrack::register::truth::Truth;
use uvtrack::register::{PreparedScan, RegisterConfig};

fn d(a: [f32; 3], b: [f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let dir = Path::new(&a[0]);
    let out = Path::new(&a[1]);
    std::fs::create_dir_all(out)?;
    let truth = Truth::read(&dir.join("truth.json"))?;
    let mut cfg = RegisterConfig::new(Method::Laplacian);
    if std::env::var_os("DIAG_FORCE_CYL").is_some() {
        cfg.space_layout = Some(uvtrack::register::space::SpaceKind::Cylindrical);
    }
    let reg = Registration::new(&dir.join("neutral.obj"), &cfg)?;
    println!("space {:?}", reg.space.space.kind);
    let nv = reg.reference.positions().len();
    for (name, path) in truth.scans.keys().zip(truth.scan_files(dir)) {
        let t0 = std::time::Instant::now();
        let scan = uvtrack::register::load_textured(&path, u64::MAX)?;
        let source = uvtrack::register::bake::BakeSource::new(&scan, reg.space.density)?;
        let geo = uvtrack::register::geometry::register_geometry(
            &reg.reference,
            &source.surface,
            &[],
            None,
            &cfg.geometry,
        )?;
        let nrm = uvtrack::register::proxy::vertex_normals(&geo.fit, reg.reference.tris());
        let mut fit_on = geo.fit.clone();
        uvtrack::register::proxy::onto_scan(&source, &mut fit_on, &nrm, &reg.space.bake);
        let tg = t0.elapsed().as_secs_f64();
        // registration-space path
        let sp = &reg.space;
        let sr = sp.register(&source, &geo.fit, None, &[], &reg.stretch)?;
        let mut reg_pos = fit_on.clone();
        let mut reg_flow = fit_on.clone();
        let mut reg_conf = vec![-1.0f32; nv];
        let mut reg_stat = vec![-1i32; nv];
        let mut reg_str = vec![-1.0f64; nv];
        for (i, &v) in sp.space.vertex_of.iter().enumerate() {
            reg_pos[v as usize] = sr.positions[i];
            reg_flow[v as usize] = sr.followed.positions[i];
            reg_conf[v as usize] = sr
                .vertex_confidence
                .as_ref()
                .map_or(1.0, |c| c.confidence[i]);
            reg_stat[v as usize] = sr.followed.status[i] as i32;
            reg_str[v as usize] = reg.stretch[i];
        }
        let tr = t0.elapsed().as_secs_f64() - tg;
        let t1 = std::time::Instant::now();
        let mut unw_pos = fit_on.clone();
        let mut unw_flow = vec![[f32::NAN; 3]; nv];
        let mut unw_conf = vec![-1.0f32; nv];
        let mut unw_stat = vec![-1i32; nv];
        if sp.space.frame.is_some() {
            let far = uvtrack::register::sequence::SPACE_MAX_FROM_FIT * reg.diagonal;
            let ur = sp.register_unwrapped(
                &source,
                &geo.pose,
                &fit_on,
                &[],
                &reg.stretch,
                far,
                uvtrack::register::sequence::SPACE_MIN_CONFIDENCE,
            )?;
            eprintln!(
                "unwrapped flow max {:.2} px, prealign {:?}, matches {}",
                ur.flow.max_magnitude(),
                ur.run.prealign,
                ur.run.matches
            );
            if std::env::var_os("DIAG_PICS").is_some() {
                ur.flow
                    .write_color_png(&out.join(format!("{name}_unw_flow.png")), None)?;
                uvtrack::image::save_png(&ur.proxy_map, &out.join(format!("{name}_unw_map.png")))?;
                uvtrack::image::save_png(&sp.reference.map, &out.join("ref_map.png"))?;
            }
            for (i, &v) in sp.space.vertex_of.iter().enumerate() {
                unw_pos[v as usize] = ur.positions[i];
                unw_flow[v as usize] = ur.followed.positions[i];
                unw_stat[v as usize] = ur.followed.status[i] as i32;
                unw_conf[v as usize] = ur
                    .vertex_confidence
                    .as_ref()
                    .map_or(1.0, |c| c.confidence[i]);
            }
        }
        let tu = t1.elapsed().as_secs_f64();
        // scan path (own layout only)
        let mut scan_pos = vec![[f32::NAN; 3]; nv];
        let mut scan_conf = vec![-1.0f32; nv];
        let mut scan_stat = vec![-1i32; nv];
        if reg.own_layout() {
            let prepared = reg.prepared();
            let target = PreparedScan::new(scan.clone(), prepared.width, prepared.height)?;
            let (flow, _) = prepared.flow_to_with(&target, None, &[])?;
            let r = prepared.resample(&target, &flow)?;
            let after = prepared.alignment(&target, &flow);
            let cp = cfg.confidence.clone().unwrap();
            let back =
                uvtrack::register::confidence::backward_flow(prepared, &target, cp.backward_scale)?;
            let c = uvtrack::register::confidence::vertex_confidence(
                prepared,
                &r,
                &after.warped,
                Some(&back),
                &cp,
            );
            scan_pos = r.positions.clone();
            scan_conf = c.confidence.clone();
            scan_stat = r.status.iter().map(|s| *s as i32).collect();
        }
        let t = &truth.scans[name.as_str()];
        let vis = &truth.visible[name.as_str()];
        let mut f =
            std::io::BufWriter::new(std::fs::File::create(out.join(format!("{name}.csv")))?);
        writeln!(f, "vis,matched,e_rigid,e_fit,e_fiton,e_regflow,e_reg,reg_conf,reg_stat,stretch,e_scan,scan_conf,scan_stat,e_unwflow,e_unw,unw_conf,d_unw_fit,d_scan_fit,unw_stat")?;
        let mut posed = reg.reference.positions().to_vec();
        for p in posed.iter_mut() {
            *p = geo.pose.apply(*p);
        }
        for v in 0..nv {
            writeln!(
                f,
                "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                vis[v],
                u8::from(geo.matched[v]),
                d(posed[v], t[v]),
                d(geo.fit[v], t[v]),
                d(fit_on[v], t[v]),
                d(reg_flow[v], t[v]),
                d(reg_pos[v], t[v]),
                reg_conf[v],
                reg_stat[v],
                reg_str[v],
                d(scan_pos[v], t[v]),
                scan_conf[v],
                scan_stat[v],
                d(unw_flow[v], t[v]),
                d(unw_pos[v], t[v]),
                unw_conf[v],
                d(unw_flow[v], fit_on[v]),
                d(scan_pos[v], fit_on[v]),
                unw_stat[v]
            )?;
        }
        println!("{name}: geometry {tg:.2} s, space {tr:.2} s, unwrapped {tu:.2} s");
    }
    Ok(())
}
