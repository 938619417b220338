//! `uvtrack.register`: `uvtrack register` from Python, through
//! [`uvtrack::register::sequence::register_sequence_until`].
//!
//! The `**options` map onto [`RegisterConfig`] (and the run's [`SequenceOptions`]) as the
//! CLI's flags do. With `out=None` the run writes into a temporary folder that is removed
//! afterwards (the library writes each scan's outputs as it goes); the vertices and the
//! confidence come from memory either way. The sequence runs on a worker thread while this
//! (the calling) thread, without the GIL, polls for signals: on Ctrl-C no further scan is
//! started, the scan under way finishes (so only complete outputs are left) and
//! `KeyboardInterrupt` is raised.

use crate::arrays::{self, option, refuse_unknown};
use crate::{in_pool, method, panic_err, py_err, Error};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};
use uvtrack::flow::parametric::Motion;
use uvtrack::image::Lighting;
use uvtrack::mesh::{load_scan, LoadOptions};
use uvtrack::register::reference::Registration;
use uvtrack::register::report::{write_run_reports, RunSettings};
use uvtrack::register::sequence::{
    register_sequence_until, select_shard, LandmarkInputs, ScanResult, SequenceOptions,
};
use uvtrack::register::temporal::TemporalParams;
use uvtrack::register::{Mode, RegisterConfig};

/// How often the calling thread looks for a signal while a run goes on.
const SIGNAL_POLL: Duration = Duration::from_millis(50);

/// Largest side of the report pictures (as the CLI writes them).
const PICTURE_SIZE: usize = 512;

const KNOWN: &str = "preset, resolution, prealign, lighting, matches, confidence, mask, untangle, seam_continuation, landmark_weight, alpha, gamma, zeta, warps, sor_iters, max_pixels, max_vertices, force, shard, temporal_smooth, scan_landmarks, threads, uv_space, space_layout, scale, truth";

/// The settings of one run, from the arguments and `**options`.
struct Settings {
    cfg: RegisterConfig,
    mode: Mode,
    force: bool,
    shard: Option<(usize, usize)>,
    temporal: Option<TemporalParams>,
    scan_landmarks: Option<PathBuf>,
    threads: Option<usize>,
    mask: Option<PathBuf>,
    truth: Option<PathBuf>,
}

fn mode(name: &str) -> PyResult<Mode> {
    match name {
        "direct" => Ok(Mode::Direct),
        "tracked" => Ok(Mode::Tracked),
        "chain" => Ok(Mode::Chain),
        _ => Err(PyValueError::new_err(format!(
            "mode {name:?}: expected \"direct\", \"tracked\" or \"chain\""
        ))),
    }
}

fn prealign(v: &Bound<'_, PyAny>) -> PyResult<Option<Motion>> {
    if v.is_none() {
        return Ok(None);
    }
    let s: String = option("prealign", v)?;
    match s.as_str() {
        "none" => Ok(None),
        "translation" => Ok(Some(Motion::Translation)),
        "affine" => Ok(Some(Motion::Affine)),
        "homography" => Ok(Some(Motion::Homography)),
        _ => Err(PyValueError::new_err(format!(
            "prealign {s:?}: expected \"none\", \"translation\", \"affine\" or \"homography\""
        ))),
    }
}

fn lighting(v: &Bound<'_, PyAny>) -> PyResult<Lighting> {
    let s: String = option("lighting", v)?;
    [
        Lighting::None,
        Lighting::StructureTexture,
        Lighting::LocalNorm,
    ]
    .into_iter()
    .find(|l| l.name() == s)
    .ok_or_else(|| {
        PyValueError::new_err(format!(
            "lighting {s:?}: expected \"none\", \"structure-texture\" or \"local-norm\""
        ))
    })
}

/// `shard=(I, N)` or `"I/N"`.
fn shard(v: &Bound<'_, PyAny>) -> PyResult<(usize, usize)> {
    let (i, n) = match v.extract::<(usize, usize)>() {
        Ok(t) => t,
        Err(_) => {
            let s: String = option("shard", v)?;
            s.split_once('/')
                .and_then(|(i, n)| Some((i.trim().parse().ok()?, n.trim().parse().ok()?)))
                .ok_or_else(|| {
                    PyValueError::new_err(format!("shard {s:?}: expected \"I/N\" or (I, N)"))
                })?
        }
    };
    if n == 0 || i >= n {
        return Err(PyValueError::new_err(format!(
            "shard {i}/{n}: need 0 ≤ I < N"
        )));
    }
    Ok((i, n))
}

impl Settings {
    fn new(mode_name: &str, method_name: &str, options: &Bound<'_, PyDict>) -> PyResult<Self> {
        let geometry = method_name == "geometry";
        // the preset first: it makes the configuration that the other options change
        let preset = match options.get_item("preset")? {
            None => uvtrack::flow::Preset::Balanced,
            Some(v) if v.is_none() => uvtrack::flow::Preset::Balanced,
            Some(v) => {
                use uvtrack::flow::Preset;
                let name = option::<String>("preset", &v)?;
                [Preset::Fast, Preset::Balanced, Preset::Accurate]
                    .into_iter()
                    .find(|p| p.name() == name)
                    .ok_or_else(|| {
                        PyValueError::new_err(format!(
                            "preset={name:?}: \"fast\", \"balanced\" or \"accurate\""
                        ))
                    })?
            }
        };
        let mut s = Settings {
            cfg: RegisterConfig::preset(
                if geometry {
                    uvtrack::flow::Method::Laplacian
                } else {
                    method(method_name)?
                },
                preset,
            ),
            mode: mode(mode_name)?,
            force: false,
            shard: None,
            temporal: None,
            scan_landmarks: None,
            threads: None,
            mask: None,
            truth: None,
        };
        let mut unknown = Vec::new();
        let cfg = &mut s.cfg;
        cfg.geometry_only = geometry;
        for (k, v) in options.iter() {
            let key: String = k.extract()?;
            let f = || option::<f32>(&key, &v);
            let u = || option::<usize>(&key, &v);
            let b = || option::<bool>(&key, &v);
            match key.as_str() {
                "preset" => {}
                "resolution" => cfg.resolution = option::<Option<usize>>(&key, &v)?,
                "prealign" => cfg.prealign = prealign(&v)?,
                "lighting" => cfg.lighting = lighting(&v)?,
                "matches" => cfg.matches = b()?,
                "confidence" => {
                    if !b()? {
                        cfg.confidence = None;
                    }
                }
                "mask" => s.mask = option::<Option<PathBuf>>(&key, &v)?,
                "truth" => s.truth = option::<Option<PathBuf>>(&key, &v)?,
                "untangle" => cfg.untangle = b()?,
                "seam_continuation" => cfg.seam_continuation = b()?,
                "landmark_weight" => cfg.landmark_weight = f()?,
                "alpha" => cfg.flow.variational.alpha = f()?,
                "gamma" => cfg.flow.variational.gamma = f()?,
                "zeta" => cfg.flow.variational.zeta = f()?,
                "warps" => cfg.flow.variational.warps = u()?,
                "sor_iters" => cfg.flow.variational.sor_iters = u()?,
                "max_pixels" => cfg.max_texture_pixels = option::<u64>(&key, &v)?,
                "max_vertices" => cfg.max_vertices = option::<u64>(&key, &v)?,
                "force" => s.force = b()?,
                "shard" => {
                    s.shard = if v.is_none() { None } else { Some(shard(&v)?) };
                }
                "temporal_smooth" => {
                    s.temporal = match option::<Option<f32>>(&key, &v)? {
                        Some(sigma) if sigma.is_finite() && sigma > 0.0 && sigma <= 100.0 => {
                            Some(TemporalParams {
                                sigma,
                                ..Default::default()
                            })
                        }
                        Some(sigma) => {
                            return Err(PyValueError::new_err(format!(
                                "temporal_smooth={sigma}: need a σ in frames, 0 < σ ≤ 100"
                            )))
                        }
                        None => None,
                    }
                }
                "scan_landmarks" => s.scan_landmarks = option::<Option<PathBuf>>(&key, &v)?,
                "threads" => s.threads = option::<Option<usize>>(&key, &v)?,
                "uv_space" => {
                    cfg.uv_space = match option::<String>(&key, &v)?.as_str() {
                        "auto" => uvtrack::register::UvSpace::Auto,
                        "scan" => uvtrack::register::UvSpace::Scan,
                        "registration" => uvtrack::register::UvSpace::Registration,
                        o => {
                            return Err(PyValueError::new_err(format!(
                                "uv_space={o:?}: \"auto\", \"scan\" or \"registration\""
                            )))
                        }
                    }
                }
                "space_layout" => {
                    cfg.space_layout = match option::<String>(&key, &v)?.as_str() {
                        "auto" => None,
                        "own" => Some(uvtrack::register::space::SpaceKind::Own),
                        "cylindrical" => Some(uvtrack::register::space::SpaceKind::Cylindrical),
                        o => {
                            return Err(PyValueError::new_err(format!(
                                "space_layout={o:?}: \"auto\", \"own\" or \"cylindrical\""
                            )))
                        }
                    }
                }
                "scale" => cfg.geometry.rigid.scale = b()?,
                _ => unknown.push(key),
            }
        }
        refuse_unknown("register", &unknown, KNOWN)?;
        if s.temporal.is_some() && s.shard.is_some() {
            return Err(PyValueError::new_err(
                "temporal_smooth needs the whole sequence: it cannot be used with shard",
            ));
        }
        Ok(s)
    }
}

/// Writes a line to Python's `sys.stderr` (so that notebooks show it).
fn to_stderr(line: &str) {
    Python::attach(|py| {
        if let Ok(err) = py.import("sys").and_then(|s| s.getattr("stderr")) {
            let _ = err.call_method1("write", (format!("{line}\n"),));
            let _ = err.call_method0("flush");
        }
    });
}

/// A skipped scan's vertices and confidence, read back from its outputs.
type ReadBack = (Vec<[f32; 3]>, Option<Vec<f32>>);

/// What a run gives back to Python: per scan its result and, for scans that were up to date
/// (skipped), the vertices and confidence read back from their outputs.
struct Done {
    faces: Vec<[u32; 3]>,
    results: Vec<ScanResult>,
    read_back: Vec<Option<ReadBack>>,
    smoothed: Vec<Option<Vec<[f32; 3]>>>,
    temporary: bool,
}

fn read_positions(p: &Path, max_vertices: u64) -> uvtrack::Result<Vec<[f32; 3]>> {
    let opts = LoadOptions {
        max_vertices,
        ..LoadOptions::geometry_only()
    };
    Ok(load_scan(p, &opts)?.positions().to_vec())
}

/// The run itself (on the worker thread, without the GIL).
fn run(
    reference: &Path,
    scans: &[PathBuf],
    out: Option<&Path>,
    landmarks: Option<&Path>,
    progress: bool,
    s: Settings,
    stop: &AtomicBool,
) -> PyResult<Done> {
    let t0 = Instant::now();
    let mut cfg = s.cfg;
    if let Some(m) = &s.mask {
        cfg.mask =
            Some(uvtrack::image::load_with_limit(m, cfg.max_texture_pixels).map_err(py_err)?);
    }
    if s.mode == Mode::Chain && cfg.uv_space == uvtrack::register::UvSpace::Auto {
        // chaining composes flows between the scans' own layouts
        cfg.uv_space = uvtrack::register::UvSpace::Scan;
    }
    // a bad truth file stops the run before any scan
    let truth = match &s.truth {
        Some(p) => Some(uvtrack::register::truth::Truth::read(p).map_err(py_err)?),
        None => None,
    };
    let reg = Registration::new(reference, &cfg).map_err(py_err)?;
    if let (Some(t), Some(p)) = (&truth, &s.truth) {
        t.check_vertices(reg.reference.positions().len(), p, reference)
            .map_err(py_err)?;
    }
    // without `out`, a temporary folder (removed when `tmp` drops) takes the outputs
    let (out_dir, tmp) = match out {
        Some(o) => (o.to_path_buf(), None),
        None => {
            let t = tempfile::Builder::new()
                .prefix("uvtrack-register-")
                .tempdir()
                .map_err(|e| Error::new_err(format!("cannot make a temporary folder: {e}")))?;
            (t.path().to_path_buf(), Some(t))
        }
    };
    let opts = SequenceOptions {
        mode: s.mode,
        out_dir: out_dir.clone(),
        force: s.force,
        shard: s.shard,
        picture_size: PICTURE_SIZE,
        temporal: s.temporal,
        landmarks: landmarks.map(|r| LandmarkInputs {
            reference: r.to_path_buf(),
            scan_dir: s.scan_landmarks.clone(),
        }),
    };
    let todo = select_shard(scans, s.shard).len();
    let mut done = 0;
    let results = register_sequence_until(
        &reg,
        scans,
        &opts,
        &mut |r| {
            done += 1;
            if progress {
                to_stderr(&format!("[{done}/{todo}] {}", r.summary_line()));
            }
        },
        &mut || stop.load(Ordering::SeqCst),
    )
    .map_err(py_err)?;
    if stop.load(Ordering::SeqCst) {
        return Err(pyo3::exceptions::PyKeyboardInterrupt::new_err(
            "registration stopped",
        ));
    }
    let max_v = cfg.max_vertices;
    let mut read_back = Vec::with_capacity(results.len());
    let mut smoothed = Vec::with_capacity(results.len());
    for r in &results {
        read_back.push(if r.status == "skipped" {
            let obj = out_dir.join(format!("{}.obj", r.name));
            let pos = read_positions(&obj, max_v).map_err(py_err)?;
            let npy = out_dir.join(format!("{}.confidence.npy", r.name));
            let conf = if npy.is_file() {
                uvtrack::model::npz::read_npy(&npy)
                    .map_err(py_err)?
                    .to_f32()
                    .filter(|c| c.len() == pos.len())
            } else {
                None
            };
            Some((pos, conf))
        } else {
            None
        });
        smoothed.push(match &r.smoothed_output {
            Some(p) => Some(read_positions(p, max_v).map_err(py_err)?),
            None => None,
        });
    }
    let failed = results.iter().filter(|r| r.status == "failed").count();
    if out.is_some() {
        write_run_reports(
            &out_dir,
            &reg,
            &RunSettings {
                reference,
                mode: s.mode,
                method: if cfg.geometry_only {
                    "geometry"
                } else {
                    cfg.flow.method.name()
                },
                started: t0,
            },
            &results,
            truth.as_ref(),
        )
        .map_err(py_err)?;
    }
    if progress {
        to_stderr(&format!(
            "registered {} of {} scans ({} skipped, {} failed) in {:.1} s{}",
            results.iter().filter(|r| r.status == "ok").count(),
            results.len(),
            results.iter().filter(|r| r.status == "skipped").count(),
            failed,
            t0.elapsed().as_secs_f64(),
            out.map(|o| format!(" -> {}", o.join("report.html").display()))
                .unwrap_or_default()
        ));
    }
    Ok(Done {
        faces: reg.reference.tris().to_vec(),
        results,
        read_back,
        smoothed,
        temporary: tmp.is_some(),
    })
}

/// `uvtrack.register` (the native half): a list of dicts, one per scan, for
/// `uvtrack.Registration`.
#[pyfunction]
#[pyo3(signature = (reference, scans, out, mode, method, landmarks, progress, options))]
#[allow(clippy::too_many_arguments)]
pub fn register<'py>(
    py: Python<'py>,
    reference: PathBuf,
    scans: Vec<PathBuf>,
    out: Option<PathBuf>,
    mode: &str,
    method: &str,
    landmarks: Option<PathBuf>,
    progress: bool,
    options: &Bound<'py, PyDict>,
) -> PyResult<Bound<'py, PyList>> {
    if scans.is_empty() {
        return Err(PyValueError::new_err("register: no scans given"));
    }
    let settings = Settings::new(mode, method, options)?;
    let threads = settings.threads;
    let stop = AtomicBool::new(false);
    let signal: Mutex<Option<PyErr>> = Mutex::new(None);
    let done = py.detach(|| {
        std::thread::scope(|scope| {
            let worker = scope.spawn(|| {
                in_pool(threads, || {
                    run(
                        &reference,
                        &scans,
                        out.as_deref(),
                        landmarks.as_deref(),
                        progress,
                        settings,
                        &stop,
                    )
                })
            });
            while !worker.is_finished() {
                std::thread::park_timeout(SIGNAL_POLL);
                if !stop.load(Ordering::SeqCst) {
                    if let Err(e) = Python::attach(|py| py.check_signals()) {
                        if let Ok(mut s) = signal.lock() {
                            *s = Some(e);
                        }
                        stop.store(true, Ordering::SeqCst);
                        to_stderr("uvtrack: interrupted, finishing the scan under way");
                    }
                }
            }
            worker.join().unwrap_or_else(|p| Err(panic_err(&*p)))
        })
    });
    // the signal's own exception (KeyboardInterrupt, or what a handler raised) wins
    if let Some(e) = signal.into_inner().ok().flatten() {
        return Err(e);
    }
    let done = done?;
    let json = py.import("json")?;
    let list = PyList::empty(py);
    for ((r, back), sm) in done.results.iter().zip(done.read_back).zip(done.smoothed) {
        let d = PyDict::new(py);
        d.set_item("name", &r.name)?;
        let ok = r.status != "failed";
        d.set_item("status", if ok { "ok" } else { "failed" })?;
        d.set_item("error", r.error.as_deref())?;
        let (pos, conf) = match back {
            Some((p, c)) => (Some(p), c),
            None => (r.positions.clone(), r.vertex_confidence.clone()),
        };
        d.set_item("vertices", pos.map(|p| arrays::rows(py, &p)).transpose()?)?;
        d.set_item(
            "faces",
            if ok {
                Some(arrays::rows(py, &done.faces)?)
            } else {
                None
            },
        )?;
        d.set_item("confidence", conf.map(|c| arrays::vector(py, c)))?;
        d.set_item("smoothed", sm.map(|p| arrays::rows(py, &p)).transpose()?)?;
        let mut entry = serde_json::to_value(r).map_err(|e| Error::new_err(e.to_string()))?;
        if done.temporary {
            // the files were in a temporary folder, now removed
            entry["output"] = serde_json::Value::Null;
            entry["smoothed_output"] = serde_json::Value::Null;
        }
        d.set_item("report", json.call_method1("loads", (entry.to_string(),))?)?;
        list.append(d)?;
    }
    Ok(list)
}
