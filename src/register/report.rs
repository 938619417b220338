//! report.json and report.html of a registration run.

use super::report3d::{self, Views3d};
use super::sequence::ScanResult;
use crate::error::Result;
use crate::fsutil::write_bytes_atomic;
use std::path::Path;

/// Settings recorded in the report.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RunInfo {
    pub reference: String,
    pub mode: String,
    pub method: String,
    /// `--preset` ("fast", "balanced", "accurate").
    pub preset: String,
    /// Pre-alignment model ("none", "translation", "affine", "homography").
    pub prealign: String,
    /// Lighting normalisation of the UV maps for the flow.
    pub lighting: String,
    pub width: usize,
    pub height: usize,
    pub reference_vertices: usize,
    pub hidden_reference_vertices: usize,
    /// `--uv-space` ("auto", "scan", "registration"); each scan's choice is in its entry.
    pub uv_space: String,
    /// The registration space: its layout ("own" or "cylindrical"), the share of the
    /// reference's area it shows, the share of the reference's area in its own largest UV
    /// chart (the test for "own"), and the unwrap's frame for made layouts.
    pub space_layout: String,
    pub space_area_share: f64,
    pub own_chart_share: f64,
    pub space_frame: Option<super::space::CylinderFrame>,
    /// Seconds preparing the reference (once per run).
    pub reference_seconds: f64,
    pub seconds: f64,
    /// The registered scans against the ground truth, where one was given (`--truth`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub truth: Option<TruthErrors>,
}

/// One registered scan against its ground truth ([`super::truth::Truth::evaluate`]): over
/// the vertices visible in both meshes, and over every reference vertex.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ScanTruthError {
    pub name: String,
    pub visible: super::VertexError,
    pub all: super::VertexError,
}

/// The registered scans of a run against a ground truth: per scan, and each figure's mean
/// over the scans (as the results tables give them), in the truth's `units`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TruthErrors {
    pub units: String,
    pub visible_mean: f64,
    pub visible_p95: f64,
    pub all_mean: f64,
    pub all_p95: f64,
    pub scans: Vec<ScanTruthError>,
}

/// The registered scans of `results` (those with positions and an entry in `truth`)
/// against `truth`; `None` when there is none to compare.
pub fn truth_errors(truth: &super::truth::Truth, results: &[ScanResult]) -> Option<TruthErrors> {
    let scans: Vec<ScanTruthError> = results
        .iter()
        .filter_map(|r| {
            let p = r.positions.as_ref()?;
            let (visible, all) = truth.evaluate(&r.name, p).ok()?;
            Some(ScanTruthError {
                name: r.name.clone(),
                visible,
                all,
            })
        })
        .collect();
    if scans.is_empty() {
        return None;
    }
    let mean =
        |f: &dyn Fn(&ScanTruthError) -> f64| scans.iter().map(f).sum::<f64>() / scans.len() as f64;
    Some(TruthErrors {
        units: truth.units.clone(),
        visible_mean: mean(&|s| s.visible.mean),
        visible_p95: mean(&|s| s.visible.p95),
        all_mean: mean(&|s| s.all.mean),
        all_p95: mean(&|s| s.all.p95),
        scans,
    })
}

/// Writes DIR/report.json; with `views`, their frames (GLB files and sizes, distances to
/// the ground truth) as `view3d`.
pub fn write_json(
    dir: &Path,
    info: &RunInfo,
    results: &[ScanResult],
    views: Option<&Views3d>,
) -> Result<()> {
    let mut j = serde_json::json!({ "run": info, "scans": results });
    if let Some(v) = views {
        j["view3d"] = serde_json::to_value(v).map_err(|e| crate::Error::invalid(e.to_string()))?;
    }
    let text =
        serde_json::to_string_pretty(&j).map_err(|e| crate::Error::invalid(e.to_string()))?;
    write_bytes_atomic(&dir.join("report.json"), text.as_bytes())
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Writes DIR/report.html: per scan the maps, the warped scan, the differences before and
/// after, the flow colour map and the folds, with the figures; with `views` (written by
/// [`report3d::write_views`]) the 3D player through the frames and a 3D view per scan.
pub fn write_html(
    dir: &Path,
    info: &RunInfo,
    results: &[ScanResult],
    views: Option<&Views3d>,
) -> Result<()> {
    let mut h = String::new();
    h.push_str("<!doctype html><html><head><meta charset=\"utf-8\"><title>uvtrack registration report</title>");
    h.push_str("<style>body{font-family:sans-serif;margin:2em;background:#fafafa}table{border-collapse:collapse}td,th{padding:3px 8px;border-bottom:1px solid #ddd;text-align:right}th{background:#eee}.scan{margin:2em 0;padding:1em;background:#fff;border:1px solid #ddd}.pics{display:flex;flex-wrap:wrap;gap:8px}.pics figure{margin:0}.pics img{width:256px;height:auto;display:block}figcaption{font-size:80%;text-align:center}.failed{color:#b00}");
    h.push_str(report3d::CSS);
    h.push_str("</style></head><body>");
    h.push_str(&format!(
        "<h1>Registration report</h1><p>Reference <code>{}</code>: {} vertices ({} in folds of its UV layout, not visible in its texture); UV map {}×{}; method <b>{}</b>, mode <b>{}</b>; {:.1} s in all.</p>",
        esc(&info.reference),
        info.reference_vertices,
        info.hidden_reference_vertices,
        info.width,
        info.height,
        esc(&info.method),
        esc(&info.mode),
        info.seconds
    ));
    h.push_str("<table><tr><th>scan</th><th>status</th><th>time (s)</th><th>residual before → after</th><th>MI before → after</th><th>NCC before → after</th><th>folds</th><th>outside (across a seam)</th><th>seam mean / max</th></tr>");
    for r in results {
        h.push_str(&format!(
            "<tr><td><a href=\"#{n}\">{n}</a></td><td class=\"{st}\">{st}</td><td>{:.2}</td><td>{:.4} → {:.4}</td><td>{:.3} → {:.3}</td><td>{:.3} → {:.3}</td><td>{}</td><td>{} ({})</td><td>{:.3} / {:.3}</td></tr>",
            r.seconds,
            r.before.data_residual,
            r.after.data_residual,
            r.before.mi,
            r.after.mi,
            r.before.ncc,
            r.after.ncc,
            r.folds,
            r.outside,
            r.outside_continued,
            r.seam_disagreement_mean,
            r.seam_disagreement_max,
            n = esc(&r.name),
            st = esc(&r.status)
        ));
    }
    h.push_str("</table>");
    if let Some(v) = views {
        h.push_str(&report3d::html_player(v));
    }
    for r in results {
        h.push_str(&format!(
            "<div class=\"scan\" id=\"{0}\"><h2>{0}</h2>",
            esc(&r.name)
        ));
        if let Some(e) = &r.error {
            h.push_str(&format!("<p class=\"failed\">{}</p></div>", esc(e)));
            continue;
        }
        // this scan's frame of the 3D view: the view and its figures
        let frame = views.and_then(|v| {
            let k = v.frames.iter().position(|f| f.name == r.name)?;
            Some((report3d::html_scan_view(v, k), report3d::scan_figures(v, k)))
        });
        let (view3d, figures3d) = frame.unwrap_or_default();
        if r.status != "ok" {
            h.push_str("<p>Outputs were up to date; not recomputed.</p>");
            h.push_str(&view3d);
            if let Some(f) = figures3d {
                h.push_str(&format!("<p>{f}.</p>"));
            }
            h.push_str("</div>");
            continue;
        }
        h.push_str(&format!(
            "<p><img src=\"report/{}_strip.png\" alt=\"summary strip\" style=\"max-width:100%\"></p>{view3d}<div class=\"pics\">",
            esc(&r.name)
        ));
        let pics = [
            ("reference.png", "reference UV map"),
            (&format!("{}_scan.png", r.name) as &str, "scan UV map"),
            (
                &format!("{}_warped.png", r.name),
                "scan warped into the reference layout",
            ),
            (&format!("{}_diff_before.png", r.name), "difference before"),
            (&format!("{}_diff_after.png", r.name), "difference after"),
            (&format!("{}_flow.png", r.name), "flow (Middlebury colours)"),
            (
                &format!("{}_folds.png", r.name),
                "reference layout, folds in red",
            ),
        ];
        let conf_pic = format!("{}_confidence.png", r.name);
        let conf = r.confidence.as_ref().map(|_| {
            (
                conf_pic.as_str(),
                "confidence over the reference layout (red 0, yellow 0.5, green 1)",
            )
        });
        for (f, cap) in pics.into_iter().chain(conf) {
            h.push_str(&format!(
                "<figure><img src=\"report/{}\" alt=\"{}\"><figcaption>{}</figcaption></figure>",
                esc(f),
                esc(cap),
                esc(cap)
            ));
        }
        h.push_str(&format!(
            "</div><p>Time {:.2} s (flow {:.2} s); largest flow {:.1} texels; folds {}; vertices outside the scan's charts {} ({} followed across a seam); seam disagreement mean {:.4}, max {:.4}; usable scan UV triangles {:.1} %.</p>",
            r.seconds,
            r.flow_seconds,
            r.max_flow,
            r.folds,
            r.outside,
            r.outside_continued,
            r.seam_disagreement_mean,
            r.seam_disagreement_max,
            100.0 * r.usable_scan_triangles
        ));
        let mut extra = vec![format!("sparse matches {}", r.matches)];
        if let Some(c) = &r.confidence {
            extra.push(format!(
                "confidence mean {:.3}, {:.1} % of the vertices below 0.5, forward-backward error mean {:.2} / p95 {:.2} texels",
                c.mean,
                100.0 * c.low_fraction,
                c.fb_error_mean,
                c.fb_error_p95
            ));
        }
        if let Some(l) = &r.landmarks {
            extra.push(format!(
                "landmarks: {} pairs{}{}",
                l.pairs,
                if l.unpaired.is_empty() {
                    String::new()
                } else {
                    format!(" ({} names in one file only)", l.unpaired.len())
                },
                match (l.error_mean, l.error_max) {
                    (Some(m), Some(x)) =>
                        format!(", distance after registration mean {m:.3}, max {x:.3}"),
                    _ => String::new(),
                }
            ));
        }
        if let Some(p) = &r.prealign {
            extra.push(match (&p.fit, &p.error) {
                (_, Some(e)) => format!("pre-alignment: {}", esc(e)),
                (Some(f), None) => format!(
                    "pre-alignment: NCC {:.3} (identity {:.3}), {:.2} s",
                    f.ncc, f.ncc_identity, p.seconds
                ),
                (None, None) => "pre-alignment: none".into(),
            });
        }
        if let Some(o) = &r.smoothed_output {
            extra.push(format!(
                "temporally smoothed: <code>{}</code>, change mean {:.3}, max {:.3}",
                esc(&o.display().to_string()),
                r.smoothing_change_mean,
                r.smoothing_change_max
            ));
        }
        extra.extend(figures3d);
        h.push_str(&format!("<p>{}.</p></div>", extra.join("; ")));
    }
    if let Some(v) = views {
        h.push_str(&report3d::html_scripts(v));
    }
    h.push_str("</body></html>\n");
    write_bytes_atomic(&dir.join("report.html"), h.as_bytes())
}

/// The settings of a run as the report names them.
pub struct RunSettings<'a> {
    pub reference: &'a Path,
    pub mode: super::Mode,
    /// The method's name (a flow method, or "geometry").
    pub method: &'a str,
    /// When the run started (for its total time).
    pub started: std::time::Instant,
}

/// Writes a run's reports into `out_dir`: the 3D view's files, report.json and
/// report.html, with distances to `truth` where given. The CLI and the Python binding
/// share it.
pub fn write_run_reports(
    out_dir: &Path,
    reg: &super::reference::Registration,
    settings: &RunSettings,
    results: &[ScanResult],
    truth: Option<&super::truth::Truth>,
) -> Result<RunInfo> {
    let cfg = &reg.config;
    let prepared = reg.prepared();
    let info = RunInfo {
        reference: settings.reference.display().to_string(),
        mode: format!("{:?}", settings.mode).to_lowercase(),
        method: settings.method.to_string(),
        preset: cfg.preset.name().into(),
        prealign: cfg.prealign.map_or("none", |m| m.name()).into(),
        lighting: cfg.lighting.name().into(),
        width: prepared.width,
        height: prepared.height,
        reference_vertices: reg.reference.positions().len(),
        hidden_reference_vertices: prepared.hidden.iter().filter(|h| **h).count(),
        uv_space: cfg.uv_space.name().into(),
        space_layout: format!("{:?}", reg.space.space.kind).to_lowercase(),
        space_area_share: reg.space.space.area_share,
        own_chart_share: reg.space.space.own_chart_share,
        space_frame: reg.space.space.frame,
        reference_seconds: reg.seconds,
        seconds: settings.started.elapsed().as_secs_f64(),
        truth: truth.and_then(|t| truth_errors(t, results)),
    };
    let views = super::report3d::write_views(
        out_dir,
        reg.reference.tris(),
        reg.reference.positions().len(),
        results,
        truth,
        &crate::mesh::LoadOptions {
            max_vertices: cfg.max_vertices,
            ..crate::mesh::LoadOptions::geometry_only()
        },
    )?;
    write_json(out_dir, &info, results, Some(&views))?;
    write_html(out_dir, &info, results, Some(&views))?;
    Ok(info)
}
