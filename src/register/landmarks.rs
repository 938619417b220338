//! Landmark files (format `uvtrack-landmarks` version 1, see `docs/landmarks.md`): named
//! points on one mesh, given as a triangle and barycentric coordinates, as a 3-D point
//! snapped to the surface, or as a UV point. Landmarks of the reference and of a scan with
//! the same name make one UV-space correspondence for the flow's sparse-constraint term.

use crate::error::{Error, Result};
use crate::geom::Surface;
use crate::mesh::Scan;
use crate::uv::{texel_from_uv, UvLocator};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Largest landmark file read (bytes): landmark files hold tens to thousands of points.
pub const MAX_LANDMARK_FILE_BYTES: u64 = 64 << 20;

/// Default largest distance (in the mesh's units) from a `position` landmark to the surface.
pub const DEFAULT_MAX_SNAP: f64 = 5.0;

/// Where a landmark is given.
#[derive(Clone, Debug, PartialEq)]
pub enum Location {
    /// A triangle (index as the mesh is loaded) and barycentric coordinates in it.
    Face { face: u32, bary: [f64; 3] },
    /// A 3-D point, snapped to the closest point of the surface.
    Position([f64; 3]),
    /// Texture coordinates (u right, v up).
    Uv([f64; 2]),
}

/// One named landmark as read from a file.
#[derive(Clone, Debug, PartialEq)]
pub struct Landmark {
    pub name: String,
    pub location: Location,
    /// Scale of this landmark's constraint (> 0, default 1).
    pub weight: f32,
}

/// The landmarks of one mesh.
#[derive(Clone, Debug)]
pub struct LandmarkSet {
    pub path: PathBuf,
    pub landmarks: Vec<Landmark>,
    /// Largest allowed snapping distance of `position` landmarks.
    pub max_snap: f64,
}

/// A landmark placed on a mesh: its UV point and surface point.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Placed {
    pub name: String,
    /// The triangle (as the mesh is loaded) and barycentric coordinates of the point.
    pub face: u32,
    pub bary: [f64; 3],
    /// Texture coordinates on the mesh (u right, v up).
    pub uv: [f64; 2],
    /// The surface point.
    pub position: [f32; 3],
    /// Distance from the given `position` to the surface (0 for the other forms).
    pub snap_distance: f64,
    pub weight: f32,
}

/// Landmarks of the reference and a scan paired by name.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Pairs {
    /// (name, reference UV, scan UV, weight) for every name in both files.
    pub pairs: Vec<(String, [f64; 2], [f64; 2], f32)>,
    /// Names found in only one of the two files.
    pub unpaired: Vec<String>,
}

impl Pairs {
    /// The pairs in texel coordinates of a `width × height` UV map (reference texel, scan
    /// texel, weight).
    pub fn texel_pairs(&self, width: usize, height: usize) -> Vec<([f32; 2], [f32; 2], f32)> {
        self.pairs
            .iter()
            .map(|(_, a, b, w)| {
                let ta = texel_from_uv(*a, [0.0, 0.0], width, height);
                let tb = texel_from_uv(*b, [0.0, 0.0], width, height);
                (
                    [ta[0] as f32, ta[1] as f32],
                    [tb[0] as f32, tb[1] as f32],
                    *w,
                )
            })
            .collect()
    }
}

fn finite_array<const N: usize>(v: &Value) -> Option<[f64; N]> {
    let a = v.as_array()?;
    if a.len() != N {
        return None;
    }
    let mut out = [0.0; N];
    for (o, x) in out.iter_mut().zip(a) {
        let x = x.as_f64()?;
        if !x.is_finite() {
            return None;
        }
        *o = x;
    }
    Some(out)
}

impl LandmarkSet {
    /// Reads and checks a landmark file.
    pub fn read(path: &Path) -> Result<LandmarkSet> {
        let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
        if !meta.is_file() {
            return Err(Error::format(path, "not a regular file"));
        }
        if meta.len() > MAX_LANDMARK_FILE_BYTES {
            return Err(Error::format(
                path,
                format!(
                    "{} bytes: larger than the {} bytes a landmark file may have",
                    meta.len(),
                    MAX_LANDMARK_FILE_BYTES
                ),
            ));
        }
        let bytes = crate::fsutil::read(path)?;
        Self::parse(&bytes, path)
    }

    /// Parses a landmark file's bytes; `path` names the file in errors.
    pub fn parse(bytes: &[u8], path: &Path) -> Result<LandmarkSet> {
        let err = |m: String| Error::format(path, m);
        let root: Value = serde_json::from_slice(bytes)
            .map_err(|e| err(format!("not valid JSON (line {}): {e}", e.line())))?;
        let obj = root
            .as_object()
            .ok_or_else(|| err("expected a JSON object with a \"landmarks\" array".into()))?;
        if let Some(f) = obj.get("format") {
            if f.as_str() != Some("uvtrack-landmarks") {
                return Err(err(format!(
                    "\"format\" is {f}, expected \"uvtrack-landmarks\""
                )));
            }
        }
        if let Some(v) = obj.get("version") {
            if v.as_u64() != Some(1) {
                return Err(err(format!(
                    "\"version\" is {v}; this uvtrack reads version 1"
                )));
            }
        }
        let max_snap = match obj.get("max_snap") {
            None => DEFAULT_MAX_SNAP,
            Some(v) => match v.as_f64() {
                Some(x) if x.is_finite() && x > 0.0 => x,
                _ => return Err(err(format!("\"max_snap\" is {v}: need a number > 0"))),
            },
        };
        let list = obj
            .get("landmarks")
            .and_then(|l| l.as_array())
            .ok_or_else(|| err("no \"landmarks\" array".into()))?;
        let mut landmarks = Vec::with_capacity(list.len());
        let mut seen = BTreeMap::new();
        for (i, item) in list.iter().enumerate() {
            let o = item
                .as_object()
                .ok_or_else(|| err(format!("landmark {i}: expected an object")))?;
            let name = match o.get("name").and_then(|n| n.as_str()) {
                Some(n) if !n.trim().is_empty() => n.to_string(),
                _ => {
                    return Err(err(format!(
                        "landmark {i}: missing or empty \"name\" (a non-empty string)"
                    )))
                }
            };
            let lerr = |m: String| err(format!("landmark \"{name}\" (entry {i}): {m}"));
            if let Some(j) = seen.insert(name.clone(), i) {
                return Err(lerr(format!("the name is used twice (also entry {j})")));
            }
            let forms = ["face", "position", "uv"]
                .iter()
                .filter(|k| o.contains_key(**k))
                .count();
            if forms != 1 {
                return Err(lerr(format!(
                    "give exactly one of \"face\" (with \"bary\"), \"position\" or \"uv\"; found {forms}"
                )));
            }
            let location = if let Some(f) = o.get("face") {
                let face = f
                    .as_u64()
                    .filter(|&f| f <= u32::MAX as u64)
                    .ok_or_else(|| lerr(format!("\"face\" is {f}: need a triangle index")))?
                    as u32;
                let b = o
                    .get("bary")
                    .ok_or_else(|| lerr("\"face\" needs \"bary\"".into()))?;
                let bary = finite_array::<3>(b)
                    .ok_or_else(|| lerr(format!("\"bary\" is {b}: need three finite numbers")))?;
                if bary.iter().any(|&x| x < -1e-6) || (bary.iter().sum::<f64>() - 1.0).abs() > 1e-4
                {
                    return Err(lerr(format!(
                        "\"bary\" {bary:?}: barycentric coordinates must be ≥ 0 and sum to 1"
                    )));
                }
                Location::Face { face, bary }
            } else if let Some(p) = o.get("position") {
                Location::Position(finite_array::<3>(p).ok_or_else(|| {
                    lerr(format!("\"position\" is {p}: need three finite numbers"))
                })?)
            } else {
                let u = &o["uv"];
                Location::Uv(
                    finite_array::<2>(u)
                        .ok_or_else(|| lerr(format!("\"uv\" is {u}: need two finite numbers")))?,
                )
            };
            let weight = match o.get("weight") {
                None => 1.0,
                Some(w) => match w.as_f64() {
                    Some(x) if x.is_finite() && x > 0.0 && x < 1e6 => x as f32,
                    _ => return Err(lerr(format!("\"weight\" is {w}: need a number > 0"))),
                },
            };
            landmarks.push(Landmark {
                name,
                location,
                weight,
            });
        }
        Ok(LandmarkSet {
            path: path.to_path_buf(),
            landmarks,
            max_snap,
        })
    }

    /// Places every landmark on `scan` (the mesh the file describes). Errors name the file
    /// and the landmark.
    pub fn place(&self, scan: &Scan) -> Result<Vec<Placed>> {
        // built on first use: most files give one form only
        let mut locator: Option<UvLocator> = None;
        let mut surface: Option<Surface> = None;
        let mut out = Vec::with_capacity(self.landmarks.len());
        let ntri = scan.tris().len();
        for l in &self.landmarks {
            let lerr =
                |m: String| Error::format(&self.path, format!("landmark \"{}\": {m}", l.name));
            let (tri, bary, snap) = match &l.location {
                Location::Face { face, bary } => {
                    if *face as usize >= ntri {
                        return Err(lerr(format!(
                            "face {face} is out of range: the mesh has {ntri} triangles"
                        )));
                    }
                    (*face as usize, *bary, 0.0)
                }
                Location::Position(p) => {
                    if surface.is_none() {
                        surface = Some(Surface::new(scan).map_err(&lerr)?);
                    }
                    let s = surface.as_ref().expect("built above");
                    // far outside the mesh's box: no closest-point query (parry3d works in
                    // f32 and a point like 1e30 overflows it)
                    let gap = s.box_distance(*p);
                    if gap.is_nan() || gap > self.max_snap {
                        return Err(lerr(format!(
                            "position {p:?} is at least {gap:.3} from the surface, farther than max_snap {}",
                            self.max_snap
                        )));
                    }
                    let (tri, bary, d) = s.closest(*p);
                    if d > self.max_snap {
                        return Err(lerr(format!(
                            "position {p:?} is {d:.3} from the surface, farther than max_snap {}",
                            self.max_snap
                        )));
                    }
                    (tri, bary, d)
                }
                Location::Uv(uv) => {
                    if locator.is_none() {
                        locator = Some(UvLocator::new(scan.uvs(), scan.uv_tris())?);
                    }
                    let loc = locator
                        .as_ref()
                        .expect("built above")
                        .locate_inside([uv[0] as f32, uv[1] as f32])
                        .ok_or_else(|| lerr(format!("uv {uv:?} lies outside every UV triangle")))?;
                    (
                        loc.tri as usize,
                        [loc.bary[0] as f64, loc.bary[1] as f64, loc.bary[2] as f64],
                        0.0,
                    )
                }
            };
            let t = scan.tris()[tri];
            let ut = scan.uv_tris()[tri];
            let mut uv = [0.0f64; 2];
            let mut pos = [0.0f32; 3];
            for k in 0..3 {
                let q = scan.uvs()[ut[k] as usize];
                let x = scan.positions()[t[k] as usize];
                uv[0] += bary[k] * q[0] as f64;
                uv[1] += bary[k] * q[1] as f64;
                for c in 0..3 {
                    pos[c] += (bary[k] as f32) * x[c];
                }
            }
            out.push(Placed {
                name: l.name.clone(),
                face: tri as u32,
                bary,
                uv,
                position: pos,
                snap_distance: snap,
                weight: l.weight,
            });
        }
        Ok(out)
    }
}

/// The mean and largest 3-D distance between where the registered mesh (reference topology,
/// `positions` one per reference vertex) puts the reference's landmarks and where the scan's
/// landmarks are, over the pairs; `None` without pairs.
pub fn landmark_error(
    reference: &Scan,
    positions: &[[f32; 3]],
    ref_placed: &[Placed],
    scan_placed: &[Placed],
) -> Option<(f64, f64)> {
    let by_name: BTreeMap<&str, &Placed> =
        scan_placed.iter().map(|p| (p.name.as_str(), p)).collect();
    let (mut sum, mut max, mut n) = (0.0f64, 0.0f64, 0usize);
    for r in ref_placed {
        let Some(s) = by_name.get(r.name.as_str()) else {
            continue;
        };
        let t = reference.tris().get(r.face as usize)?;
        let mut p = [0.0f64; 3];
        for k in 0..3 {
            let x = positions.get(t[k] as usize)?;
            for c in 0..3 {
                p[c] += r.bary[k] * x[c] as f64;
            }
        }
        let d = (0..3)
            .map(|c| (p[c] - s.position[c] as f64).powi(2))
            .sum::<f64>()
            .sqrt();
        sum += d;
        max = max.max(d);
        n += 1;
    }
    (n > 0).then(|| (sum / n as f64, max))
}

/// Pairs the reference's and a scan's placed landmarks by name (in the reference's order).
pub fn pair(reference: &[Placed], scan: &[Placed]) -> Pairs {
    let by_name: BTreeMap<&str, &Placed> = scan.iter().map(|p| (p.name.as_str(), p)).collect();
    let mut out = Pairs::default();
    for r in reference {
        match by_name.get(r.name.as_str()) {
            Some(s) => out
                .pairs
                .push((r.name.clone(), r.uv, s.uv, r.weight.min(s.weight))),
            None => out.unpaired.push(r.name.clone()),
        }
    }
    let ref_names: std::collections::BTreeSet<&str> =
        reference.iter().map(|p| p.name.as_str()).collect();
    for s in scan {
        if !ref_names.contains(s.name.as_str()) {
            out.unpaired.push(s.name.clone());
        }
    }
    out
}

/// The landmark file of a scan: `DIR/NAME.landmarks.json` beside `scan`, or in `dir` when
/// given.
pub fn scan_landmark_path(scan: &Path, dir: Option<&Path>) -> PathBuf {
    let stem = super::sequence::stem_of(scan);
    let name = format!("{stem}.landmarks.json");
    match dir {
        Some(d) => d.join(name),
        None => scan.with_file_name(name),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::ScanParts;

    /// A 10 × 10 square in the z = 0 plane, two triangles, UVs = position / 20 + 0.25 (the
    /// layout covers u, v in 0.25..0.75).
    fn square() -> Scan {
        let positions = vec![
            [0.0, 0.0, 0.0],
            [10.0, 0.0, 0.0],
            [10.0, 10.0, 0.0],
            [0.0, 10.0, 0.0],
        ];
        let uvs = positions
            .iter()
            .map(|p: &[f32; 3]| [p[0] / 20.0 + 0.25, p[1] / 20.0 + 0.25])
            .collect();
        Scan::new(ScanParts {
            positions,
            tris: vec![[0, 1, 2], [0, 2, 3]],
            uvs,
            uv_tris: vec![[0, 1, 2], [0, 2, 3]],
            ..Default::default()
        })
        .unwrap()
    }

    fn parse(s: &str) -> Result<LandmarkSet> {
        LandmarkSet::parse(s.as_bytes(), Path::new("lm.json"))
    }

    fn err(s: &str) -> String {
        format!("{}", parse(s).unwrap_err())
    }

    #[test]
    fn the_three_forms_place_on_the_mesh() {
        let set = parse(
            r#"{"format":"uvtrack-landmarks","version":1,"landmarks":[
            {"name":"a","face":0,"bary":[0.5,0.25,0.25]},
            {"name":"b","position":[2.0,6.0,1.5],"weight":0.5},
            {"name":"c","uv":[0.5,0.6]}]}"#,
        )
        .unwrap();
        let placed = set.place(&square()).unwrap();
        // a: 0.5·(0,0) + 0.25·(10,0) + 0.25·(10,10) = (5, 2.5)
        let a = &placed[0];
        assert!((a.position[0] - 5.0).abs() < 1e-5 && (a.position[1] - 2.5).abs() < 1e-5);
        assert!((a.uv[0] - 0.5).abs() < 1e-6 && (a.uv[1] - 0.375).abs() < 1e-6);
        // b: snapped straight down onto the plane, 1.5 away
        let b = &placed[1];
        assert!((b.snap_distance - 1.5).abs() < 1e-5);
        assert!((b.uv[0] - 0.35).abs() < 1e-6 && (b.uv[1] - 0.55).abs() < 1e-6);
        assert_eq!(b.weight, 0.5);
        assert!(b.position[2].abs() < 1e-6);
        // c: uv (0.5, 0.6) is the point (5, 7)
        let c = &placed[2];
        assert!((c.position[0] - 5.0).abs() < 1e-4 && (c.position[1] - 7.0).abs() < 1e-4);
    }

    #[test]
    fn pairs_by_name_and_converts_to_texels() {
        let r = parse(r#"{"landmarks":[{"name":"a","uv":[0.3,0.3]},{"name":"b","uv":[0.5,0.5]}]}"#)
            .unwrap()
            .place(&square())
            .unwrap();
        let s =
            parse(r#"{"landmarks":[{"name":"b","uv":[0.625,0.5]},{"name":"z","uv":[0.5,0.5]}]}"#)
                .unwrap()
                .place(&square())
                .unwrap();
        let p = pair(&r, &s);
        assert_eq!(p.pairs.len(), 1);
        assert_eq!(p.pairs[0].0, "b");
        assert_eq!(p.unpaired, vec!["a".to_string(), "z".to_string()]);
        let t = p.texel_pairs(100, 100);
        // uv 0.5 → texel 49.5 in x; v 0.5 → 49.5 in y; uv 0.625 → 62.0
        assert!((t[0].0[0] - 49.5).abs() < 1e-4 && (t[0].0[1] - 49.5).abs() < 1e-4);
        assert!((t[0].1[0] - 62.0).abs() < 1e-4);
    }

    #[test]
    fn bad_files_name_the_landmark() {
        let cases = [
            ("[]", "JSON object"),
            (
                r#"{"landmarks":[{"face":0,"bary":[1,0,0]}]}"#,
                "landmark 0: missing",
            ),
            (
                r#"{"landmarks":[{"name":"x","face":0,"bary":[1,0,0]},{"name":"x","uv":[0.5,0.5]}]}"#,
                "\"x\" (entry 1): the name is used twice",
            ),
            (
                r#"{"landmarks":[{"name":"x","face":0,"bary":[1,0,0],"uv":[0.5,0.5]}]}"#,
                "exactly one",
            ),
            (r#"{"landmarks":[{"name":"x"}]}"#, "exactly one"),
            (r#"{"landmarks":[{"name":"x","face":0}]}"#, "needs \"bary\""),
            (
                r#"{"landmarks":[{"name":"x","face":-1,"bary":[1,0,0]}]}"#,
                "triangle index",
            ),
            (
                r#"{"landmarks":[{"name":"x","face":0,"bary":[0.5,0.2,0.2]}]}"#,
                "sum to 1",
            ),
            (
                r#"{"landmarks":[{"name":"x","face":0,"bary":[1.5,-0.5,0]}]}"#,
                "≥ 0",
            ),
            (
                r#"{"landmarks":[{"name":"x","position":[1,2]}]}"#,
                "three finite",
            ),
            (
                r#"{"landmarks":[{"name":"x","position":[1,"a",3]}]}"#,
                "three finite",
            ),
            (r#"{"landmarks":[{"name":"x","uv":[1e999,0]}]}"#, "JSON"),
            (
                r#"{"landmarks":[{"name":"x","uv":[0.5,0.5],"weight":0}]}"#,
                "\"weight\"",
            ),
            (r#"{"version":2,"landmarks":[]}"#, "version 1"),
            (r#"{"format":"other","landmarks":[]}"#, "uvtrack-landmarks"),
            (r#"{"landmarks":[{"name":"x","uv":[0.5,0.5]}"#, "JSON"),
        ];
        for (text, want) in cases {
            let e = err(text);
            assert!(e.contains("lm.json") && e.contains(want), "{text}: {e}");
        }
        let scan = square();
        let place_err = |t: &str| format!("{}", parse(t).unwrap().place(&scan).unwrap_err());
        let e = place_err(r#"{"landmarks":[{"name":"far","position":[5,5,9]}]}"#);
        assert!(e.contains("\"far\"") && e.contains("max_snap"), "{e}");
        let e = place_err(r#"{"landmarks":[{"name":"out","uv":[0.9,0.9]}]}"#);
        assert!(
            e.contains("\"out\"") && e.contains("outside every UV triangle"),
            "{e}"
        );
        let e = place_err(r#"{"landmarks":[{"name":"f","face":2,"bary":[1,0,0]}]}"#);
        assert!(e.contains("\"f\"") && e.contains("out of range"), "{e}");
        // a larger max_snap accepts the far point
        let ok = parse(r#"{"max_snap":10,"landmarks":[{"name":"far","position":[5,5,9]}]}"#)
            .unwrap()
            .place(&scan)
            .unwrap();
        assert!((ok[0].snap_distance - 9.0).abs() < 1e-5);
    }
}
