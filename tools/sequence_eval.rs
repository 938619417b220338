//! Error and mutual information against frame index over a registered 4D sequence, for
//! `laplacian`, `brox` and `hs` in `tracked` and `chain` modes (the seed paper's figure, on
//! our data), plus the temporal smoothing post-pass on `laplacian tracked`.
//!
//! ```text
//! cargo run --release --example make_sample -- --preset sequence --out target/samples/sequence
//! cargo run --release --example sequence_eval -- target/samples/sequence --plot docs/sequence.png
//! cargo run --release --example sequence_eval -- --plot docs/sequence.png --replot docs/sequence.json
//! ```
//!
//! (`--replot` redraws the plot from the JSON of an earlier run.)
//!
//! Prints a Markdown table (mean visible-vertex error over the frames, over the first and
//! the last third, and the least-squares slope in mm per frame), writes the plot and a JSON
//! file of every figure next to it.

use anyhow::{bail, Context, Result};
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use uvtrack::flow::Method;
use uvtrack::register::sequence::{register_sequence, SequenceOptions};
use uvtrack::register::temporal::{smooth_sequence, TemporalParams};
use uvtrack::register::truth::Truth;
use uvtrack::register::{Mode, RegisterConfig};

#[derive(serde::Serialize, serde::Deserialize)]
struct Run {
    method: String,
    mode: String,
    /// Per frame: visible-vertex mean error (mm), p95 (mm), MI after registration.
    error: Vec<f64>,
    p95: Vec<f64>,
    mi: Vec<f64>,
    /// RMS over visible vertices and inner frames of the second time difference of the
    /// error vector (estimate − truth): frame-to-frame jitter, blind to smooth bias (mm).
    jitter: f64,
    seconds_per_frame: f64,
}

fn slope(y: &[f64]) -> f64 {
    let n = y.len() as f64;
    let mx = (n - 1.0) / 2.0;
    let my = y.iter().sum::<f64>() / n;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (i, v) in y.iter().enumerate() {
        let dx = i as f64 - mx;
        sxy += dx * (v - my);
        sxx += dx * dx;
    }
    if sxx > 0.0 {
        sxy / sxx
    } else {
        0.0
    }
}

fn mean(y: &[f64]) -> f64 {
    y.iter().sum::<f64>() / y.len().max(1) as f64
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut dir: Option<PathBuf> = None;
    let mut plot = PathBuf::from("docs/sequence.png");
    let mut resolution: Option<usize> = None;
    let mut i = 0;
    while i < args.len() {
        match args[i].as_str() {
            "--plot" => {
                plot = PathBuf::from(args.get(i + 1).context("--plot needs a path")?);
                i += 1;
            }
            "--replot" => {
                // redraw a plot from the JSON an earlier run wrote, without registering
                let json = PathBuf::from(args.get(i + 1).context("--replot needs a JSON file")?);
                let runs: Vec<Run> = serde_json::from_slice(
                    &std::fs::read(&json).with_context(|| format!("reading {}", json.display()))?,
                )
                .with_context(|| format!("parsing {}", json.display()))?;
                let drawn = drawn_runs(&runs);
                draw(&plot, &drawn)?;
                println!("wrote {}", plot.display());
                return Ok(());
            }
            "--resolution" => {
                resolution = Some(args.get(i + 1).context("--resolution needs N")?.parse()?);
                i += 1;
            }
            a if dir.is_none() => dir = Some(PathBuf::from(a)),
            a => bail!("unexpected argument {a}"),
        }
        i += 1;
    }
    let dir = dir.context("usage: sequence_eval DIR [--plot PNG] [--resolution N]")?;
    let truth = Truth::read(&dir.join("truth.json"))?;
    let frames: Vec<String> = truth.scans.keys().cloned().collect();
    let scans: Vec<PathBuf> = truth.scan_files(&dir);
    println!("{} frames in {}", frames.len(), dir.display());
    let evaluate = |name: &str, pos: &[[f32; 3]]| -> Result<(f64, f64)> {
        let (vis, _) = truth.evaluate(name, pos)?;
        Ok((vis.mean, vis.p95))
    };
    let jitter = |pos: &[Vec<[f32; 3]>]| -> f64 {
        let (mut sum, mut n) = (0.0f64, 0usize);
        for t in 1..pos.len().saturating_sub(1) {
            let names = [&frames[t - 1], &frames[t], &frames[t + 1]];
            let tr = names.map(|k| &truth.scans[k]);
            let vis = names.map(|k| &truth.visible[k]);
            for v in 0..pos[t].len() {
                if vis.iter().any(|m| m[v] == 0) {
                    continue;
                }
                let mut d2 = 0.0f64;
                for c in 0..3 {
                    let e = |k: usize| (pos[t - 1 + k][v][c] - tr[k][v][c]) as f64;
                    d2 += (e(0) - 2.0 * e(1) + e(2)).powi(2);
                }
                sum += d2;
                n += 1;
            }
        }
        (sum / n.max(1) as f64).sqrt()
    };
    let mut runs: Vec<Run> = Vec::new();
    for method in [Method::Laplacian, Method::Brox, Method::Hs] {
        for mode in [Mode::Tracked, Mode::Chain] {
            let mut cfg = RegisterConfig::new(method);
            cfg.resolution = resolution;
            // confidence only where the smoothing uses it
            if !(method == Method::Laplacian && mode == Mode::Tracked) {
                cfg.confidence = None;
            }
            let r =
                uvtrack::register::reference::Registration::new(&dir.join("neutral.obj"), &cfg)?;
            let out = std::env::temp_dir().join(format!(
                "uvtrack_seq_{}_{:?}_{}",
                method.name(),
                mode,
                std::process::id()
            ));
            let opts = SequenceOptions {
                mode,
                out_dir: out.clone(),
                force: true,
                shard: None,
                picture_size: 128,
                temporal: None,
                landmarks: None,
            };
            let t = std::time::Instant::now();
            let res = register_sequence(&r, &scans, &opts, &mut |s| {
                eprint!("\r{} {:?} {}   ", method.name(), mode, s.name)
            })?;
            let secs = t.elapsed().as_secs_f64() / res.len().max(1) as f64;
            eprintln!();
            let mut run = Run {
                method: method.name().into(),
                mode: format!("{mode:?}").to_lowercase(),
                error: vec![],
                p95: vec![],
                mi: vec![],
                jitter: 0.0,
                seconds_per_frame: secs,
            };
            let mut all_pos = Vec::new();
            let mut all_conf = Vec::new();
            for s in &res {
                let pos = s
                    .positions
                    .as_ref()
                    .with_context(|| format!("{} failed: {:?}", s.name, s.error))?;
                let (m, p) = evaluate(&s.name, pos)?;
                run.error.push(m);
                run.p95.push(p);
                run.mi.push(s.after.mi);
                all_pos.push(pos.clone());
                if let Some(c) = &s.vertex_confidence {
                    all_conf.push(c.clone());
                }
            }
            run.jitter = jitter(&all_pos);
            let mi = run.mi.clone();
            runs.push(run);
            if all_conf.len() == all_pos.len() && !all_conf.is_empty() {
                // the post-pass at its default σ (drawn) and at others (table only)
                for sigma in [TemporalParams::default().sigma, 0.75, 1.0, 1.5, 3.0] {
                    let params = TemporalParams {
                        sigma,
                        ..Default::default()
                    };
                    let sm = smooth_sequence(&all_pos, Some(&all_conf), &params)?;
                    let mut srun = Run {
                        method: method.name().into(),
                        mode: format!("tracked + temporal smoothing σ {sigma}"),
                        error: vec![],
                        p95: vec![],
                        mi: mi.clone(),
                        jitter: jitter(&sm),
                        seconds_per_frame: secs,
                    };
                    for (s, p) in res.iter().zip(&sm) {
                        let (m, q) = evaluate(&s.name, p)?;
                        srun.error.push(m);
                        srun.p95.push(q);
                    }
                    runs.push(srun);
                }
            }
            let _ = std::fs::remove_dir_all(&out);
        }
    }
    println!("| method | mode | mean error (mm) | p95 (mm) | first third | last third | slope (mm / frame) | jitter (mm) | MI first → last | s / frame |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for r in &runs {
        let n = r.error.len();
        let third = (n / 3).max(1);
        println!(
            "| {} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:+.4} | {:.3} | {:.3} → {:.3} | {:.2} |",
            r.method,
            r.mode,
            mean(&r.error),
            mean(&r.p95),
            mean(&r.error[..third]),
            mean(&r.error[n - third..]),
            slope(&r.error),
            r.jitter,
            r.mi.first().copied().unwrap_or(0.0),
            r.mi.last().copied().unwrap_or(0.0),
            r.seconds_per_frame
        );
    }
    draw(&plot, &drawn_runs(&runs))?;
    let json = plot.with_extension("json");
    uvtrack::fsutil::write_atomic(&json, |w| {
        serde_json::to_writer_pretty(w, &runs).map_err(|e| uvtrack::Error::invalid(e.to_string()))
    })?;
    println!("wrote {} and {}", plot.display(), json.display());
    Ok(())
}

/// The runs the plot shows: the smoothing at its default σ only.
fn drawn_runs(runs: &[Run]) -> Vec<&Run> {
    let default_mode = format!(
        "tracked + temporal smoothing σ {}",
        TemporalParams::default().sigma
    );
    runs.iter()
        .filter(|r| !r.mode.contains("smoothing") || r.mode == default_mode)
        .collect()
}

fn colour(method: &str) -> RGBColor {
    match method {
        "laplacian" => RGBColor(31, 119, 180),
        "brox" => RGBColor(255, 127, 14),
        _ => RGBColor(44, 160, 44),
    }
}

fn draw(path: &Path, runs: &[&Run]) -> Result<()> {
    plotters::style::register_font(
        "sans-serif",
        FontStyle::Normal,
        include_bytes!("../assets/fonts/DejaVuSansMono.ttf"),
    )
    .map_err(|_| anyhow::anyhow!("the embedded font does not load"))?;
    if let Some(p) = path.parent() {
        std::fs::create_dir_all(p)?;
    }
    let tmp = path.with_extension("tmp.png");
    {
        let root = BitMapBackend::new(&tmp, (1400, 560)).into_drawing_area();
        root.fill(&WHITE)?;
        let (left, right) = root.split_horizontally(700);
        let n = runs.iter().map(|r| r.error.len()).max().unwrap_or(1);
        let emax = runs
            .iter()
            .flat_map(|r| r.error.iter())
            .cloned()
            .fold(0.0f64, f64::max)
            * 1.1;
        let (mlo, mhi) = runs
            .iter()
            .filter(|r| !r.mode.contains("smoothing"))
            .flat_map(|r| r.mi.iter())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        let emin = runs
            .iter()
            .flat_map(|r| r.error.iter())
            .cloned()
            .fold(f64::INFINITY, f64::min)
            .max(1e-3)
            * 0.8;
        let x = 0.0..(n.max(2) - 1) as f64;
        let pad = 0.05 * (mhi - mlo).max(1e-3);
        let mut err_chart = ChartBuilder::on(&left)
            .caption("Vertex error against frame", ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(x.clone(), 0.0..emax.max(emin * 2.0))?;
        err_chart
            .configure_mesh()
            .x_desc("frame")
            .y_desc("mean error, visible vertices (mm)")
            .y_labels(12)
            .y_label_formatter(&|v| format!("{v:.2}"))
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 15))
            .draw()?;
        let mut mi_chart = ChartBuilder::on(&right)
            .caption("Mutual information against frame", ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(x, (mlo - pad)..(mhi + pad))?;
        mi_chart
            .configure_mesh()
            .x_desc("frame")
            .y_desc("MI, reference vs warped scan (bits)")
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 15))
            .draw()?;
        for r in runs {
            let smoothing = r.mode.contains("smoothing");
            let style = if smoothing {
                ShapeStyle::from(&BLACK).stroke_width(1)
            } else {
                ShapeStyle::from(&colour(&r.method)).stroke_width(if r.mode == "chain" {
                    2
                } else {
                    3
                })
            };
            let label = format!("{} {}", r.method, r.mode);
            let series = |d: &[f64]| -> Vec<(f64, f64)> {
                d.iter().enumerate().map(|(i, v)| (i as f64, *v)).collect()
            };
            let e = series(&r.error);
            let m = series(&r.mi);
            if r.mode == "chain" {
                err_chart
                    .draw_series(DashedLineSeries::new(e.clone(), 8, 5, style))?
                    .label(label.clone())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 8, y)], style));
                mi_chart
                    .draw_series(DashedLineSeries::new(m.clone(), 8, 5, style))?
                    .label(label)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 8, y)], style));
            } else {
                err_chart
                    .draw_series(LineSeries::new(e.clone(), style))?
                    .label(label.clone())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
                if !smoothing {
                    mi_chart
                        .draw_series(LineSeries::new(m.clone(), style))?
                        .label(label)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
                }
            }
            err_chart.draw_series(e.iter().map(|p| Circle::new(*p, 2, style.filled())))?;
            if !smoothing {
                mi_chart.draw_series(m.iter().map(|p| Circle::new(*p, 2, style.filled())))?;
            }
        }
        err_chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font(("sans-serif", 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
        mi_chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerLeft)
            .label_font(("sans-serif", 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
        root.present()?;
    }
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
}
