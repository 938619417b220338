//! The 3D view of report.html: per registered scan one binary glTF beside the page, a player
//! through the frames of the run, and the vendored three.js that draws them.
//!
//! Files, under `OUT/report/3d/`:
//!
//! - `NAME.glb`: two meshes, node `registered` (the reference's triangles in the scan's
//!   shape: `POSITION`; `COLOR_0` the per-vertex confidence, `COLOR_1` the distance to the
//!   ground truth where a truth file gave one, both RGBA bytes, linear as glTF wants them)
//!   and node `scan` (the scan's own triangles, `POSITION` only). No normals (the viewer
//!   computes them), no texture, 16-bit indices below 65 535 vertices: about 0.5 MB for a
//!   scan of 9k vertices. The root `extras.uvtrack` says what each colour holds.
//! - `NAME.glb.js`: the same bytes in base64 as a classic script calling
//!   `uvtrackGlb(name, base64)`. Chromium blocks `fetch()` and ES modules on `file://`
//!   pages but loads classic scripts, so the page reads the meshes this way and works
//!   opened from disk, with no request leaving `file://`.
//! - `three.report.min.js` and `three.LICENSE`: three.js (MIT), vendored in
//!   `assets/three/` and compiled in with `include_bytes!`.
//!
//! Colours: confidence through [`super::confidence::confidence_colour`] (red 0, yellow 0.5,
//! green 1), as in the UV confidence pictures; the error through the same ramp reversed,
//! green at 0 and red from the run's error scale up (the 95th percentile of the visible
//! vertices' errors over the run, rounded up to 1, 2 or 5 times a power of ten); vertices
//! the truth marks not visible are grey.

use super::confidence::confidence_colour;
use super::sequence::ScanResult;
use super::truth::Truth;
use super::{vertex_error, VertexError};
use crate::error::{Error, Result};
use crate::fsutil::{remove_stale_temps, write_bytes_atomic};
use crate::mesh::{load_scan, LoadOptions};
use base64::Engine;
use serde_json::json;
use std::path::Path;

/// three.js, bundled as one classic script (see `assets/three/README.md`).
pub const THREE_JS: &[u8] = include_bytes!("../../assets/three/three.report.min.js");
/// three.js's licence (MIT), written beside the script.
pub const THREE_LICENSE: &[u8] = include_bytes!("../../assets/three/LICENSE");
/// The viewer: reads the frames' scripts, draws every view with one WebGL context.
const VIEWER_JS: &str = include_str!("report3d.js");
/// Where the files go, relative to the output folder (and to report.html).
pub const SUBDIR: &str = "report/3d";

/// Grey of the vertices without a ground truth position on the surface.
const NO_TRUTH_GREY: f32 = 0.55;

/// Distances to the ground truth of one registered scan.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct TruthErrors {
    /// Over the vertices the truth marks visible (all where it marks none).
    pub visible: VertexError,
    pub all: VertexError,
}

/// One frame of the 3D view.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Frame3d {
    pub name: String,
    /// The GLB and its script, relative to report.html (percent-encoded for URLs); `None`
    /// when the frame could not be written (`note` says why).
    pub glb: Option<String>,
    pub script: Option<String>,
    /// Size of the GLB in bytes.
    pub bytes: usize,
    pub vertices: usize,
    pub triangles: usize,
    /// The scan's own mesh (0 when it could not be read: `note` says why).
    pub scan_vertices: usize,
    pub scan_triangles: usize,
    /// COLOR_0 holds the confidence.
    pub confidence: bool,
    /// COLOR_1 holds the error (the truth had this scan).
    pub truth: Option<TruthErrors>,
    pub note: Option<String>,
}

/// What [`write_views`] wrote.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Views3d {
    /// The registered and skipped scans, in run order (failed scans are left out).
    pub frames: Vec<Frame3d>,
    /// Error at which the error colour reaches red (with a truth file).
    pub error_scale: Option<f64>,
    /// The truth's units.
    pub units: Option<String>,
    /// Bytes of all the GLB files.
    pub bytes: usize,
}

/// Registered positions, and the per-vertex confidence where the run computed it.
type FrameData = (Vec<[f32; 3]>, Option<Vec<f32>>);

/// A mesh's positions and triangles.
pub type MeshRef<'a> = (&'a [[f32; 3]], &'a [[u32; 3]]);

/// The registered positions and confidence of a result: held in memory after a
/// registration, read back from its outputs for a scan skipped as up to date.
fn frame_data(r: &ScanResult, out_dir: &Path, nv: usize) -> Result<FrameData> {
    let pos = match &r.positions {
        Some(p) => p.clone(),
        None => {
            let obj = out_dir.join(format!("{}.obj", r.name));
            load_scan(&obj, &LoadOptions::geometry_only())?
                .positions()
                .to_vec()
        }
    };
    if pos.len() != nv {
        return Err(Error::invalid(format!(
            "{}: {} registered vertices, the reference has {nv}",
            r.name,
            pos.len()
        )));
    }
    let conf = match &r.vertex_confidence {
        Some(c) => Some(c.clone()),
        None => {
            let p = out_dir.join(format!("{}.confidence.npy", r.name));
            if p.is_file() {
                Some(
                    crate::model::npz::read_npy(&p)?
                        .to_f32()
                        .filter(|c| c.len() == nv)
                        .ok_or_else(|| Error::format(&p, "not one f32 per reference vertex"))?,
                )
            } else {
                None
            }
        }
    };
    Ok((pos, conf))
}

/// The smallest of 1, 2 or 5 times a power of ten that is at least `x` (1 for x ≤ 0).
pub fn nice_ceiling(x: f64) -> f64 {
    if !(x.is_finite() && x > 0.0) {
        return 1.0;
    }
    let e = 10f64.powf(x.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * e)
        .find(|v| *v >= x * (1.0 - 1e-12))
        .unwrap_or(10.0 * e)
}

/// A display colour (sRGB, 0..1) as the linear RGBA bytes of a glTF `COLOR_n`.
pub fn linear_rgba(c: [f32; 3]) -> [u8; 4] {
    let lin = |v: f32| {
        let v = v.clamp(0.0, 1.0);
        let l = if v <= 0.04045 {
            v / 12.92
        } else {
            ((v + 0.055) / 1.055).powf(2.4)
        };
        (l * 255.0).round() as u8
    };
    [lin(c[0]), lin(c[1]), lin(c[2]), 255]
}

/// The error colour: green at 0, yellow at half the scale, red from the scale up.
pub fn error_colour(e: f32, scale: f32) -> [f32; 3] {
    if !e.is_finite() {
        return [NO_TRUTH_GREY; 3];
    }
    confidence_colour(1.0 - e / scale)
}

/// A binary glTF put together buffer view by buffer view.
struct Glb {
    bin: Vec<u8>,
    views: Vec<serde_json::Value>,
    accessors: Vec<serde_json::Value>,
}

impl Glb {
    fn new() -> Self {
        Glb {
            bin: Vec::new(),
            views: Vec::new(),
            accessors: Vec::new(),
        }
    }

    fn view(&mut self, bytes: &[u8], target: u32) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        self.views
            .push(json!({"buffer": 0, "byteOffset": self.bin.len(),
            "byteLength": bytes.len(), "target": target}));
        self.bin.extend_from_slice(bytes);
        self.views.len() - 1
    }

    fn accessor(&mut self, a: serde_json::Value) -> usize {
        self.accessors.push(a);
        self.accessors.len() - 1
    }

    /// `POSITION` (finite, checked by the caller).
    fn positions(&mut self, p: &[[f32; 3]]) -> usize {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        let mut bytes = Vec::with_capacity(12 * p.len());
        for q in p {
            for k in 0..3 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
                bytes.extend_from_slice(&q[k].to_le_bytes());
            }
        }
        let v = self.view(&bytes, 34962);
        self.accessor(
            json!({"bufferView": v, "componentType": 5126, "count": p.len(),
            "type": "VEC3", "min": lo, "max": hi}),
        )
    }

    /// A `COLOR_n` of normalised RGBA bytes.
    fn colours(&mut self, c: &[[u8; 4]]) -> usize {
        let v = self.view(c.as_flattened(), 34962);
        self.accessor(
            json!({"bufferView": v, "componentType": 5121, "normalized": true,
            "count": c.len(), "type": "VEC4"}),
        )
    }

    /// Triangle indices, 16-bit where the vertices allow (65 535 is the restart index).
    fn indices(&mut self, tris: &[[u32; 3]], vertices: usize) -> usize {
        let flat = tris.as_flattened();
        let (bytes, ct): (Vec<u8>, u32) = if vertices < 65535 {
            (
                flat.iter()
                    .flat_map(|&i| (i as u16).to_le_bytes())
                    .collect(),
                5123,
            )
        } else {
            (flat.iter().flat_map(|&i| i.to_le_bytes()).collect(), 5125)
        };
        let v = self.view(&bytes, 34963);
        self.accessor(
            json!({"bufferView": v, "componentType": ct, "count": flat.len(),
            "type": "SCALAR"}),
        )
    }

    fn finish(mut self, mut root: serde_json::Value) -> Result<Vec<u8>> {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        root["buffers"] = json!([{"byteLength": self.bin.len()}]);
        root["bufferViews"] = serde_json::Value::Array(self.views);
        root["accessors"] = serde_json::Value::Array(self.accessors);
        let mut js = serde_json::to_vec(&root)
            .map_err(|e| Error::invalid(format!("cannot encode glTF JSON: {e}")))?;
        while !js.len().is_multiple_of(4) {
            js.push(b' ');
        }
        let total = 12 + 8 + js.len() + 8 + self.bin.len();
        let total = u32::try_from(total)
            .map_err(|_| Error::invalid("the 3D view's glb would exceed 4 GiB"))?;
        let mut out = Vec::with_capacity(total as usize);
        out.extend_from_slice(b"glTF");
        out.extend_from_slice(&2u32.to_le_bytes());
        out.extend_from_slice(&total.to_le_bytes());
        out.extend_from_slice(&(js.len() as u32).to_le_bytes());
        out.extend_from_slice(b"JSON");
        out.extend_from_slice(&js);
        out.extend_from_slice(&(self.bin.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&self.bin);
        Ok(out)
    }
}

/// Checks that every index names a vertex and every position is finite.
fn check_mesh(what: &str, pos: &[[f32; 3]], tris: &[[u32; 3]]) -> Result<()> {
    if let Some(i) = pos.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
        return Err(Error::invalid(format!(
            "{what}: vertex {i} is not finite {:?}",
            pos[i]
        )));
    }
    if let Some(t) = tris
        .iter()
        .position(|t| t.iter().any(|&i| i as usize >= pos.len()))
    {
        return Err(Error::invalid(format!(
            "{what}: triangle {t} names a vertex past the {} vertices",
            pos.len()
        )));
    }
    Ok(())
}

/// The meshes of one frame as a GLB: the registered mesh with its colours, and the scan's
/// own mesh where it could be read.
pub struct FrameMeshes<'a> {
    pub name: &'a str,
    pub positions: &'a [[f32; 3]],
    pub triangles: &'a [[u32; 3]],
    pub confidence: Option<&'a [f32]>,
    /// Distance to the truth per vertex (NaN where the truth has no visible position).
    pub error: Option<&'a [f32]>,
    pub error_scale: f32,
    pub scan: Option<MeshRef<'a>>,
}

/// Encodes [`FrameMeshes`] as a binary glTF (see the [module docs](self) for the layout).
pub fn frame_glb(f: &FrameMeshes) -> Result<Vec<u8>> {
    check_mesh(
        &format!("{}: registered mesh", f.name),
        f.positions,
        f.triangles,
    )?;
    let nv = f.positions.len();
    for (what, v) in [("confidence", f.confidence), ("error", f.error)] {
        if let Some(v) = v {
            if v.len() != nv {
                return Err(Error::invalid(format!(
                    "{}: {} {what} values for {nv} vertices",
                    f.name,
                    v.len()
                )));
            }
        }
    }
    let mut g = Glb::new();
    let mut attrs = json!({"POSITION": g.positions(f.positions)});
    let mut colours = Vec::new();
    if let Some(c) = f.confidence {
        let c: Vec<[u8; 4]> = c
            .iter()
            .map(|&c| linear_rgba(confidence_colour(c)))
            .collect();
        attrs["COLOR_0"] = g.colours(&c).into();
        colours.push("confidence");
    }
    if let Some(e) = f.error {
        let c: Vec<[u8; 4]> = e
            .iter()
            .map(|&e| linear_rgba(error_colour(e, f.error_scale)))
            .collect();
        attrs[format!("COLOR_{}", colours.len())] = g.colours(&c).into();
        colours.push("error");
    }
    let idx = g.indices(f.triangles, nv);
    let mut meshes = vec![json!({"name": "registered",
        "primitives": [{"attributes": attrs, "indices": idx, "material": 0, "mode": 4}]})];
    let mut nodes = vec![json!({"name": "registered", "mesh": 0})];
    if let Some((sp, st)) = f.scan {
        check_mesh(&format!("{}: scan", f.name), sp, st)?;
        let p = g.positions(sp);
        let i = g.indices(st, sp.len());
        meshes.push(
            json!({"name": "scan", "primitives": [{"attributes": {"POSITION": p},
            "indices": i, "material": 1, "mode": 4}]}),
        );
        nodes.push(json!({"name": "scan", "mesh": 1}));
    }
    let material = |name: &str, grey: f32| {
        json!({"name": name, "doubleSided": true, "pbrMetallicRoughness": {
            "baseColorFactor": [grey, grey, grey, 1.0], "metallicFactor": 0.0,
            "roughnessFactor": 1.0}})
    };
    let root = json!({
        "asset": {"version": "2.0", "generator": "uvtrack report"},
        "scene": 0,
        "scenes": [{"nodes": (0..nodes.len()).collect::<Vec<_>>()}],
        "nodes": nodes,
        "meshes": meshes,
        "materials": [material("registered", 1.0), material("scan", 0.6)],
        "extras": {"uvtrack": {"frame": f.name, "colours": colours,
            "error_scale": f.error.map(|_| f.error_scale)}},
    });
    g.finish(root)
}

/// The classic script that hands `glb` to the page: `uvtrackGlb(name, base64);`.
pub fn glb_script(name: &str, glb: &[u8]) -> Vec<u8> {
    let b64 = base64::engine::general_purpose::STANDARD.encode(glb);
    let name = serde_json::Value::from(name).to_string();
    format!("uvtrackGlb({name},\"{b64}\");\n").into_bytes()
}

/// A file name as a relative URL path segment (RFC 3986 unreserved characters kept).
pub fn url_segment(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || b"-._~".contains(&b) {
            o.push(b as char);
        } else {
            o.push_str(&format!("%{b:02X}"));
        }
    }
    o
}

/// Per-vertex distances of `pos` to the truth of `name` (NaN where the truth marks a vertex
/// not visible), with their figures; `None` when the truth has no such scan.
fn truth_distances(
    truth: &Truth,
    name: &str,
    pos: &[[f32; 3]],
) -> Result<Option<(Vec<f32>, TruthErrors)>> {
    let Some(t) = truth.scans.get(name) else {
        return Ok(None);
    };
    if t.len() != pos.len() {
        return Err(Error::invalid(format!(
            "the ground truth of {name} has {} vertices, the registration {}",
            t.len(),
            pos.len()
        )));
    }
    let vis: Option<Vec<bool>> = truth
        .visible
        .get(name)
        .map(|v| v.iter().map(|x| *x != 0).collect());
    let d = pos
        .iter()
        .zip(t)
        .enumerate()
        .map(|(i, (a, b))| {
            if vis.as_ref().is_some_and(|v| !v[i]) {
                f32::NAN
            } else {
                super::dist(a, b)
            }
        })
        .collect();
    let errors = TruthErrors {
        visible: vertex_error(pos, t, vis.as_deref()),
        all: vertex_error(pos, t, None),
    };
    Ok(Some((d, errors)))
}

/// Writes the 3D view's files for the registered and skipped scans of `results` into
/// `out_dir/report/3d/` (see the [module docs](self)); `reference_tris` are the reference's
/// triangles, `scan_load` how to read the scans' own meshes again. A frame that cannot be
/// written is recorded with a note and the others go on; an error is returned only when
/// the folder or three.js cannot be written.
pub fn write_views(
    out_dir: &Path,
    reference_tris: &[[u32; 3]],
    reference_vertices: usize,
    results: &[ScanResult],
    truth: Option<&Truth>,
    scan_load: &LoadOptions,
) -> Result<Views3d> {
    let dir = out_dir.join(SUBDIR);
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    remove_stale_temps(&dir)?;
    write_bytes_atomic(&dir.join("three.report.min.js"), THREE_JS)?;
    write_bytes_atomic(&dir.join("three.LICENSE"), THREE_LICENSE)?;
    // first the positions and the distances to the truth: the error scale is the run's
    let mut data = Vec::new();
    for r in results.iter().filter(|r| r.status != "failed") {
        let d = frame_data(r, out_dir, reference_vertices).and_then(|(pos, conf)| {
            let t = match truth {
                Some(t) => truth_distances(t, &r.name, &pos)?,
                None => None,
            };
            Ok((pos, conf, t))
        });
        data.push((r, d));
    }
    let mut pooled: Vec<f32> = data
        .iter()
        .filter_map(|(_, d)| d.as_ref().ok())
        .filter_map(|(_, _, t)| t.as_ref())
        .flat_map(|(d, _)| d.iter().copied().filter(|x| x.is_finite()))
        .collect();
    let error_scale = (!pooled.is_empty()).then(|| {
        pooled.sort_by(f32::total_cmp);
        let k = ((pooled.len() as f64 * 0.95).ceil() as usize).clamp(1, pooled.len()) - 1;
        nice_ceiling(pooled[k] as f64)
    });
    let mut frames = Vec::with_capacity(data.len());
    let mut total = 0;
    for (r, d) in data {
        let mut f = Frame3d {
            name: r.name.clone(),
            glb: None,
            script: None,
            bytes: 0,
            vertices: reference_vertices,
            triangles: reference_tris.len(),
            scan_vertices: 0,
            scan_triangles: 0,
            confidence: false,
            truth: None,
            note: None,
        };
        let written = d.and_then(|(pos, conf, t)| {
            let mut notes = Vec::new();
            let scan = match load_scan(&r.input, scan_load) {
                Ok(s) => Some(s),
                Err(e) => {
                    notes.push(format!("scan not shown: {e}"));
                    None
                }
            };
            if truth.is_some() && t.is_none() {
                notes.push("no ground truth for this scan".to_string());
            }
            let glb = frame_glb(&FrameMeshes {
                name: &r.name,
                positions: &pos,
                triangles: reference_tris,
                confidence: conf.as_deref(),
                error: t.as_ref().map(|t| t.0.as_slice()),
                error_scale: error_scale.unwrap_or(1.0) as f32,
                scan: scan.as_ref().map(|s| (s.positions(), s.tris())),
            })?;
            let file = format!("{}.glb", r.name);
            write_bytes_atomic(&dir.join(&file), &glb)?;
            write_bytes_atomic(&dir.join(format!("{file}.js")), &glb_script(&r.name, &glb))?;
            f.bytes = glb.len();
            f.glb = Some(format!("{SUBDIR}/{}", url_segment(&file)));
            f.script = Some(format!("{SUBDIR}/{}", url_segment(&format!("{file}.js"))));
            if let Some(s) = &scan {
                f.scan_vertices = s.positions().len();
                f.scan_triangles = s.tris().len();
            }
            f.confidence = conf.is_some();
            f.truth = t.map(|t| t.1);
            Ok(notes)
        });
        match written {
            Ok(notes) if !notes.is_empty() => f.note = Some(notes.join("; ")),
            Ok(_) => {}
            Err(e) => f.note = Some(format!("3D view not written: {e}")),
        }
        total += f.bytes;
        frames.push(f);
    }
    Ok(Views3d {
        frames,
        error_scale,
        units: truth.map(|t| t.units.clone()),
        bytes: total,
    })
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The player section of report.html: one large view, the frame slider and the toggles.
pub fn html_player(v: &Views3d) -> String {
    let n = v.frames.len();
    if n == 0 {
        return "<div class=\"v3d-player\" id=\"view3d\"><h2>3D view</h2><p>No scan was registered: nothing to show in 3D.</p></div>".into();
    }
    let has_conf = v.frames.iter().any(|f| f.confidence);
    let has_err = v.frames.iter().any(|f| f.truth.is_some());
    let mut h = String::from("<div class=\"v3d-player\" id=\"view3d\"><h2>3D view</h2>");
    h.push_str(
        "<noscript><p class=\"failed\">The 3D view needs JavaScript and WebGL.</p></noscript>",
    );
    h.push_str("<div class=\"v3d-bar\"><button type=\"button\" id=\"v3d-play\">▶ play</button>");
    h.push_str(&format!(
        "<input type=\"range\" id=\"v3d-frame\" min=\"0\" max=\"{}\" value=\"0\" step=\"1\" aria-label=\"frame\"{}>",
        n.saturating_sub(1),
        if n < 2 { " disabled" } else { "" }
    ));
    h.push_str(&format!(
        "<span id=\"v3d-frame-name\">{}</span> <span class=\"v3d-count\">(frame <span id=\"v3d-frame-index\">1</span> of {n})</span></div>",
        esc(v.frames.first().map_or("", |f| f.name.as_str()))
    ));
    h.push_str("<div class=\"v3d-bar\"><label><input type=\"checkbox\" id=\"v3d-show-registered\" checked> registered mesh</label>");
    h.push_str("<label>scan <select id=\"v3d-scan\"><option value=\"beside\" selected>beside</option><option value=\"overlay\">overlaid (translucent)</option><option value=\"off\">hidden</option></select></label>");
    h.push_str("<label>colour <select id=\"v3d-colour\">");
    if has_conf {
        h.push_str("<option value=\"confidence\" selected>confidence</option>");
    }
    if has_err {
        h.push_str(&format!(
            "<option value=\"error\"{}>error against the truth</option>",
            if has_conf { "" } else { " selected" }
        ));
    }
    h.push_str("<option value=\"plain\">plain</option></select></label>");
    h.push_str("<button type=\"button\" id=\"v3d-reset\">reset views</button></div>");
    h.push_str("<canvas class=\"v3d\" id=\"v3d-main\" data-frame-index=\"player\" width=\"880\" height=\"520\"></canvas>");
    let mut legend = Vec::new();
    if has_conf {
        legend.push("confidence: <span class=\"sw\" style=\"background:#d92619\"></span> 0 <span class=\"sw\" style=\"background:#d9d919\"></span> 0.5 <span class=\"sw\" style=\"background:#19d919\"></span> 1".to_string());
    }
    if let Some(s) = v.error_scale {
        let u = esc(v.units.as_deref().unwrap_or(""));
        legend.push(format!(
            "error: <span class=\"sw\" style=\"background:#19d919\"></span> 0 <span class=\"sw\" style=\"background:#d9d919\"></span> {} {u} <span class=\"sw\" style=\"background:#d92619\"></span> ≥ {} {u} <span class=\"sw\" style=\"background:#8c8c8c\"></span> not visible in the truth",
            s / 2.0,
            s
        ));
    }
    legend.push(
        "drag to turn, wheel to zoom, right-drag to move; the scan's own mesh in grey".to_string(),
    );
    h.push_str(&format!(
        "<p class=\"v3d-legend\">{}</p><p class=\"v3d-note\" id=\"v3d-note\"></p></div>",
        legend.join(" · ")
    ));
    h
}

/// The 3D view of scan `index` (in [`Views3d::frames`]) for its section of the report
/// (empty when its frame could not be written).
pub fn html_scan_view(v: &Views3d, index: usize) -> String {
    match v.frames.get(index) {
        Some(f) if f.glb.is_some() => format!(
            "<figure class=\"v3d-fig\"><canvas class=\"v3d\" data-frame-index=\"{index}\" width=\"520\" height=\"360\"></canvas><figcaption>registered mesh and scan in 3D (<a href=\"{}\" download>{}.glb</a>, {:.0} kB)</figcaption></figure>",
            f.glb.as_deref().unwrap_or(""),
            esc(&f.name),
            f.bytes as f64 / 1000.0
        ),
        _ => String::new(),
    }
}

/// The figures of scan `index`'s 3D view for its section (HTML): the distances to the
/// truth, and what could not be shown.
pub fn scan_figures(v: &Views3d, index: usize) -> Option<String> {
    let f = v.frames.get(index)?;
    let mut figs = Vec::new();
    if let Some(t) = &f.truth {
        let u = esc(v.units.as_deref().unwrap_or(""));
        figs.push(format!(
            "distance to the truth over the visible vertices mean {:.3} {u}, p95 {:.3} {u}, max {:.3} {u} ({} vertices; over all {:.3} / {:.3} / {:.3})",
            t.visible.mean, t.visible.p95, t.visible.max, t.visible.vertices, t.all.mean, t.all.p95, t.all.max
        ));
    }
    if let Some(n) = &f.note {
        figs.push(esc(n));
    }
    (!figs.is_empty()).then(|| figs.join("; "))
}

/// The scripts at the end of report.html: three.js, the frames as JSON, the viewer (none
/// without frames).
pub fn html_scripts(v: &Views3d) -> String {
    if v.frames.is_empty() {
        return String::new();
    }
    let frames: Vec<serde_json::Value> = v
        .frames
        .iter()
        .map(|f| {
            json!({"name": f.name, "script": f.script, "confidence": f.confidence,
                "error": f.truth.is_some(), "note": f.note})
        })
        .collect();
    let data = json!({"frames": frames, "errorScale": v.error_scale});
    // `<` only occurs inside JSON strings, where \u003c reads the same
    let data = data.to_string().replace('<', "\\u003c");
    format!(
        "<script src=\"{SUBDIR}/three.report.min.js\"></script><script type=\"application/json\" id=\"v3d-data\">{data}</script><script>{VIEWER_JS}</script>"
    )
}

/// The CSS of the 3D view.
pub const CSS: &str = ".v3d-player{margin:2em 0;padding:1em;background:#fff;border:1px solid #ddd}.v3d-bar{display:flex;flex-wrap:wrap;gap:12px;align-items:center;margin:6px 0}#v3d-frame{width:320px}canvas.v3d{display:block;background:#2b2f36;max-width:100%;cursor:grab;touch-action:none}.v3d-fig{margin:8px 0;display:inline-block}.v3d-legend{font-size:85%}.sw{display:inline-block;width:0.9em;height:0.9em;vertical-align:middle;border:1px solid #999}";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_ceiling_rounds_up_to_1_2_5() {
        assert_eq!(nice_ceiling(0.0), 1.0);
        assert_eq!(nice_ceiling(-3.0), 1.0);
        assert_eq!(nice_ceiling(f64::NAN), 1.0);
        assert_eq!(nice_ceiling(1.0), 1.0);
        assert_eq!(nice_ceiling(1.3), 2.0);
        assert_eq!(nice_ceiling(2.0), 2.0);
        assert_eq!(nice_ceiling(3.7), 5.0);
        assert_eq!(nice_ceiling(7.2), 10.0);
        assert!((nice_ceiling(0.0423) - 0.05).abs() < 1e-12);
        assert!((nice_ceiling(0.794) - 1.0).abs() < 1e-12);
        assert!((nice_ceiling(180.0) - 200.0).abs() < 1e-9);
    }

    #[test]
    fn linear_colours() {
        assert_eq!(linear_rgba([0.0, 1.0, 0.5]), [0, 255, 55, 255]);
        // the error ramp is the confidence ramp reversed
        assert_eq!(error_colour(0.0, 2.0), confidence_colour(1.0));
        assert_eq!(error_colour(1.0, 2.0), confidence_colour(0.5));
        assert_eq!(error_colour(5.0, 2.0), confidence_colour(0.0));
        assert_eq!(error_colour(f32::NAN, 2.0), [NO_TRUTH_GREY; 3]);
    }

    #[test]
    fn url_segments_escape_all_but_unreserved() {
        assert_eq!(url_segment("scan_01.glb"), "scan_01.glb");
        assert_eq!(url_segment("a b#?%.glb"), "a%20b%23%3F%25.glb");
        assert_eq!(url_segment("é"), "%C3%A9");
    }

    fn grid(n: usize) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let mut p = Vec::new();
        for y in 0..n {
            for x in 0..n {
                p.push([x as f32, y as f32, (x * y) as f32 * 0.1]);
            }
        }
        let mut t = Vec::new();
        for y in 0..n - 1 {
            for x in 0..n - 1 {
                let i = (y * n + x) as u32;
                let n = n as u32;
                t.push([i, i + 1, i + n]);
                t.push([i + 1, i + n + 1, i + n]);
            }
        }
        (p, t)
    }

    /// The GLB read back by the gltf crate has both meshes with the positions, triangles
    /// and colours put in.
    #[test]
    fn frame_glb_reads_back() {
        let (p, t) = grid(5);
        let (sp, st) = grid(3);
        let conf: Vec<f32> = (0..p.len()).map(|i| i as f32 / 24.0).collect();
        let mut err: Vec<f32> = (0..p.len()).map(|i| i as f32 * 0.1).collect();
        err[3] = f32::NAN;
        let glb = frame_glb(&FrameMeshes {
            name: "f",
            positions: &p,
            triangles: &t,
            confidence: Some(&conf),
            error: Some(&err),
            error_scale: 2.0,
            scan: Some((&sp, &st)),
        })
        .unwrap();
        assert_eq!(
            u32::from_le_bytes(glb[8..12].try_into().unwrap()) as usize,
            glb.len()
        );
        let g = gltf::Gltf::from_slice(&glb).unwrap();
        let blob = g.blob.as_deref().unwrap();
        let meshes: Vec<_> = g.meshes().collect();
        assert_eq!(meshes.len(), 2);
        let read = |m: &gltf::Mesh| {
            let prim = m.primitives().next().unwrap();
            let r = prim.reader(|_| Some(blob));
            let pos: Vec<[f32; 3]> = r.read_positions().unwrap().collect();
            let idx: Vec<u32> = r.read_indices().unwrap().into_u32().collect();
            let c0 = r
                .read_colors(0)
                .map(|c| c.into_rgba_u8().collect::<Vec<_>>());
            let c1 = r
                .read_colors(1)
                .map(|c| c.into_rgba_u8().collect::<Vec<_>>());
            (pos, idx, c0, c1)
        };
        let (pos, idx, c0, c1) = read(&meshes[0]);
        assert_eq!(pos, p);
        assert_eq!(idx, t.as_flattened());
        let c0 = c0.unwrap();
        let c1 = c1.unwrap();
        for i in 0..p.len() {
            assert_eq!(c0[i], linear_rgba(confidence_colour(conf[i])));
            assert_eq!(c1[i], linear_rgba(error_colour(err[i], 2.0)));
        }
        assert_eq!(c1[3], linear_rgba([NO_TRUTH_GREY; 3]));
        let (pos, idx, c0, _) = read(&meshes[1]);
        assert_eq!(pos, sp);
        assert_eq!(idx, st.as_flattened());
        assert!(c0.is_none());
        let jl = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
        let root: serde_json::Value = serde_json::from_slice(&glb[20..20 + jl]).unwrap();
        assert_eq!(
            root["extras"]["uvtrack"]["colours"],
            json!(["confidence", "error"])
        );
        assert_eq!(root["extras"]["uvtrack"]["error_scale"], json!(2.0));
    }

    #[test]
    fn frame_glb_refuses_bad_meshes() {
        let (mut p, t) = grid(3);
        let ok = |p: &[[f32; 3]], t: &[[u32; 3]]| {
            frame_glb(&FrameMeshes {
                name: "f",
                positions: p,
                triangles: t,
                confidence: None,
                error: None,
                error_scale: 1.0,
                scan: None,
            })
        };
        assert!(ok(&p, &t).is_ok());
        let mut bad = t.clone();
        bad[2][1] = 9;
        let e = ok(&p, &bad).unwrap_err().to_string();
        assert!(e.contains("triangle 2"), "{e}");
        p[4][2] = f32::NAN;
        let e = ok(&p, &t).unwrap_err().to_string();
        assert!(e.contains("vertex 4"), "{e}");
    }

    fn frame(name: &str, written: bool) -> Frame3d {
        Frame3d {
            name: name.into(),
            glb: written.then(|| format!("report/3d/{}.glb", url_segment(name))),
            script: written.then(|| format!("report/3d/{}.glb.js", url_segment(name))),
            bytes: 1000,
            vertices: 9,
            triangles: 8,
            scan_vertices: 0,
            scan_triangles: 0,
            confidence: true,
            truth: None,
            note: (!written).then(|| "3D view not written: broken".to_string()),
        }
    }

    #[test]
    fn html_escapes_names_and_leaves_out_frames_without_files() {
        let v = Views3d {
            frames: vec![frame("a</script><b>", true), frame("c", false)],
            error_scale: None,
            units: None,
            bytes: 1000,
        };
        let s = html_scripts(&v);
        assert_eq!(s.matches("</script>").count(), 3, "{s}");
        assert!(s.contains(r#""name":"a\u003c/script>\u003cb>""#), "{s}");
        assert!(s.contains(r#""script":"report/3d/a%3C%2Fscript%3E%3Cb%3E.glb.js""#));
        let p = html_player(&v);
        assert!(p.contains("max=\"1\"") && p.contains("a&lt;/script&gt;&lt;b&gt;"));
        assert!(!p.contains("<b>"));
        // no error colours without a truth
        assert!(p.contains("value=\"confidence\"") && !p.contains("value=\"error\""));
        assert!(html_scan_view(&v, 0).contains("data-frame-index=\"0\""));
        assert!(html_scan_view(&v, 1).is_empty());
        assert!(html_scan_view(&v, 2).is_empty());
        assert_eq!(scan_figures(&v, 0), None);
        assert_eq!(
            scan_figures(&v, 1).as_deref(),
            Some("3D view not written: broken")
        );
        let none = Views3d {
            frames: Vec::new(),
            error_scale: None,
            units: None,
            bytes: 0,
        };
        assert!(html_scripts(&none).is_empty());
        assert!(!html_player(&none).contains("<canvas"));
    }

    fn result(
        name: &str,
        status: &str,
        input: &Path,
        positions: Option<Vec<[f32; 3]>>,
    ) -> ScanResult {
        let mut r = ScanResult::failed(name.into(), input.to_path_buf(), String::new());
        r.status = status.into();
        r.error = (status == "failed").then(|| "it failed".to_string());
        r.usable_scan_triangles = 1.0;
        r.positions = positions;
        r
    }

    /// A frame that cannot be shown whole is written with a note, one that cannot be
    /// read at all is noted and left without files, failed scans are left out, and the
    /// error scale is the 95th percentile of the distances, rounded up.
    #[test]
    fn write_views_notes_what_it_cannot_show() {
        let dir = tempfile::tempdir().unwrap();
        let (p, t) = grid(4);
        let moved: Vec<[f32; 3]> = p.iter().map(|q| [q[0], q[1], q[2] + 0.3]).collect();
        let gone = dir.path().join("no_such_scan.obj");
        let results = [
            result("ok_no_scan", "ok", &gone, Some(moved.clone())),
            result("failed", "failed", &gone, None),
            // skipped, but its registered OBJ is not there to read back
            result("skipped_no_obj", "skipped", &gone, None),
        ];
        let truth = Truth {
            units: "mm".into(),
            scans: [("ok_no_scan".to_string(), p.clone())].into(),
            visible: Default::default(),
        };
        let v = write_views(
            dir.path(),
            &t,
            p.len(),
            &results,
            Some(&truth),
            &LoadOptions::geometry_only(),
        )
        .unwrap();
        let names: Vec<&str> = v.frames.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["ok_no_scan", "skipped_no_obj"]);
        let (a, b) = (&v.frames[0], &v.frames[1]);
        assert!(a.glb.is_some() && a.scan_vertices == 0);
        let note = a.note.as_deref().unwrap();
        assert!(note.starts_with("scan not shown: ") && note.contains("no_such_scan.obj"));
        let t0 = a.truth.unwrap();
        assert!((t0.visible.mean - 0.3).abs() < 1e-6 && t0.visible.vertices == p.len());
        assert_eq!(v.error_scale, Some(0.5));
        assert!(b.glb.is_none() && b.bytes == 0);
        let note = b.note.as_deref().unwrap();
        assert!(
            note.starts_with("3D view not written: ") && note.contains("skipped_no_obj.obj"),
            "{note}"
        );
        let d3 = dir.path().join(SUBDIR);
        let glb = std::fs::read(d3.join("ok_no_scan.glb")).unwrap();
        assert_eq!(glb.len(), a.bytes);
        assert_eq!(v.bytes, a.bytes);
        let g = gltf::Gltf::from_slice(&glb).unwrap();
        assert_eq!(g.nodes().count(), 1, "no scan node without the scan");
        assert!(!d3.join("skipped_no_obj.glb").exists());
        assert_eq!(
            std::fs::read(d3.join("three.report.min.js")).unwrap(),
            THREE_JS
        );
    }

    #[test]
    fn glb_script_holds_the_bytes() {
        let s = String::from_utf8(glb_script("a\"b", &[0, 1, 2, 250])).unwrap();
        assert_eq!(s, "uvtrackGlb(\"a\\\"b\",\"AAEC+g==\");\n");
    }
}
