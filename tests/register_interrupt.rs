//! No data lost: `uvtrack register` killed (SIGKILL) part-way through the shipped sample
//! leaves only complete outputs (every output present parses; temporary files at most,
//! which the rerun clears), a rerun skips the scans that were finished and completes the
//! rest, and the inputs are byte-for-byte unchanged (checksums before and after).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const SCANS: [&str; 5] = [
    "scan_01.obj",
    "scan_02.obj",
    "scan_03.obj",
    "scan_04.glb",
    "scan_05.glb",
];

fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("meshes/sample")
}

/// FNV-1a (64 bit) of every file in `dir`, by name.
fn checksums(dir: &Path) -> BTreeMap<String, u64> {
    let mut out = BTreeMap::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_file() {
            let mut h: u64 = 0xcbf2_9ce4_8422_2325;
            for b in std::fs::read(&p).unwrap() {
                h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
            }
            out.insert(p.file_name().unwrap().to_string_lossy().into_owned(), h);
        }
    }
    out
}

fn register(out: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_uvtrack"));
    c.arg("register")
        .arg("--reference")
        .arg(sample().join("neutral.obj"));
    for s in SCANS {
        c.arg(sample().join(s));
    }
    c.arg("--out")
        .arg(out)
        .args(["--resolution", "256", "--threads", "2", "--quiet"]);
    c
}

fn temps(out: &Path) -> Vec<PathBuf> {
    let mut v = Vec::new();
    for d in [out.to_path_buf(), out.join("report")] {
        if let Ok(rd) = std::fs::read_dir(&d) {
            for e in rd {
                let p = e.unwrap().path();
                let n = p.file_name().unwrap().to_string_lossy().into_owned();
                if n.starts_with('.') && n.contains(".tmp") {
                    v.push(p);
                }
            }
        }
    }
    v
}

/// Every registered output present parses, with the reference's vertex count (8,844) and
/// a 256-wide flow; returns the stems whose outputs are all there.
fn check_outputs(out: &Path) -> Vec<String> {
    let mut complete = Vec::new();
    for s in SCANS {
        let stem = s.split('.').next().unwrap();
        let obj = out.join(format!("{stem}.obj"));
        let flo = out.join(format!("{stem}.flo"));
        if obj.exists() {
            let scan = uvtrack::mesh::load_scan(&obj, &Default::default())
                .unwrap_or_else(|e| panic!("{}: incomplete output: {e}", obj.display()));
            assert_eq!(scan.positions().len(), 8844, "{}", obj.display());
            assert!(scan.texture().is_some(), "{}", obj.display());
        }
        if flo.exists() {
            let f = uvtrack::flow::Flow::read_flo(&flo)
                .unwrap_or_else(|e| panic!("{}: incomplete output: {e}", flo.display()));
            assert_eq!(f.width, 256);
            assert!(obj.exists(), "{} without its .obj", flo.display());
            complete.push(stem.to_string());
        }
    }
    complete
}

#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "registers five scans: run with cargo test --release"
)]
fn killed_register_leaves_complete_outputs_and_a_rerun_finishes_the_rest() {
    let before = checksums(&sample());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let mut child = register(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // kill as soon as the first scan is complete (its .flo is the last output written)
    let t0 = Instant::now();
    loop {
        let first = SCANS.iter().any(|s| {
            let stem = s.split('.').next().unwrap();
            out.join(format!("{stem}.flo")).exists()
        });
        if first {
            break;
        }
        if let Some(st) = child.try_wait().unwrap() {
            panic!("register ended ({st}) before any scan was complete");
        }
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "no output after 300 s"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    let running = child.try_wait().unwrap().is_none();
    child.kill().unwrap(); // SIGKILL: no chance to clean up
    child.wait().unwrap();
    assert!(running, "register finished before it could be killed");
    let done = check_outputs(&out);
    let left = temps(&out);
    println!(
        "killed after {:.2} s: {} of {} scans complete ({}), {} temporary file(s) left: {:?}",
        t0.elapsed().as_secs_f64(),
        done.len(),
        SCANS.len(),
        done.join(", "),
        left.len(),
        left
    );
    assert!(!done.is_empty() && done.len() < SCANS.len(), "{done:?}");
    assert!(
        !out.join("report.json").exists(),
        "a report of the killed run"
    );

    // the rerun: finished scans skipped, the rest registered, no temporary file left
    let o = register(&out).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(temps(&out), Vec::<PathBuf>::new());
    assert_eq!(check_outputs(&out).len(), SCANS.len());
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let mut skipped = Vec::new();
    for r in report["scans"].as_array().unwrap() {
        let name = r["name"].as_str().unwrap().to_string();
        let status = r["status"].as_str().unwrap();
        let expected = if done.contains(&name) {
            "skipped"
        } else {
            "ok"
        };
        assert_eq!(status, expected, "{name}");
        if status == "skipped" {
            skipped.push(name);
        }
    }
    assert_eq!(skipped, done);
    println!(
        "rerun: {} skipped, {} registered, exit 0, no temporary files",
        skipped.len(),
        SCANS.len() - skipped.len()
    );
    // the inputs are untouched
    assert_eq!(checksums(&sample()), before, "an input changed");
}
