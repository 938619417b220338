//! Ground-truth correspondence files (the sample generator's `truth.json`) and evaluation.

use super::{vertex_error, VertexError};
use crate::error::{Error, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Ground truth: per scan, the true position of every reference vertex, and which
/// reference vertices are visible (on the outer surface) in the reference and the scan.
#[derive(Clone, Debug, serde::Deserialize)]
pub struct Truth {
    pub units: String,
    pub scans: BTreeMap<String, Vec<[f32; 3]>>,
    #[serde(default)]
    pub visible: BTreeMap<String, Vec<u8>>,
}

impl Truth {
    /// Reads a truth.json.
    pub fn read(path: &Path) -> Result<Truth> {
        let bytes = crate::fsutil::read(path)?;
        Self::parse(&bytes, path)
    }

    /// Parses truth.json bytes held in memory; `path` names the file in errors. Every
    /// position must be finite.
    pub fn parse(bytes: &[u8], path: &Path) -> Result<Truth> {
        let t: Truth = serde_json::from_slice(bytes)
            .map_err(|e| Error::format(path, format!("not a truth file: {e}")))?;
        for (name, ps) in &t.scans {
            if let Some(i) = ps.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
                return Err(Error::format(
                    path,
                    format!("scan {name}: position {i} is not finite {:?}", ps[i]),
                ));
            }
        }
        // found by fuzzing: a visibility list shorter than its positions indexed past its end
        for (name, v) in &t.visible {
            let n = t.scans.get(name).map(Vec::len);
            if n != Some(v.len()) {
                return Err(Error::format(
                    path,
                    format!(
                        "visible.{name} has {} entries but scans.{name} has {}",
                        v.len(),
                        n.map(|n| n.to_string())
                            .unwrap_or_else(|| "no entry".into())
                    ),
                ));
            }
        }
        Ok(t)
    }

    /// Checks that every scan's truth holds one position per vertex of the reference
    /// (`vertices` of them, read from `reference`); `path` names the truth file in the
    /// error.
    pub fn check_vertices(&self, vertices: usize, path: &Path, reference: &Path) -> Result<()> {
        match self.scans.iter().find(|(_, p)| p.len() != vertices) {
            Some((name, p)) => Err(Error::format(
                path,
                format!(
                    "scan {name} has {} positions, the reference {} has {vertices} vertices",
                    p.len(),
                    reference.display()
                ),
            )),
            None => Ok(()),
        }
    }

    /// The scan files of a sample folder `dir`, in the truth's (sorted) scan order: each
    /// `NAME.obj`, or `NAME.glb` where there is no OBJ (the generator writes some scans as
    /// binary glTF).
    pub fn scan_files(&self, dir: &Path) -> Vec<PathBuf> {
        self.scans
            .keys()
            .map(|k| {
                let obj = dir.join(format!("{k}.obj"));
                if obj.exists() {
                    obj
                } else {
                    dir.join(format!("{k}.glb"))
                }
            })
            .collect()
    }

    /// Vertex errors of `positions` (one per reference vertex) for scan `name`, over the
    /// visible vertices and over all.
    pub fn evaluate(
        &self,
        name: &str,
        positions: &[[f32; 3]],
    ) -> Result<(VertexError, VertexError)> {
        let t = self
            .scans
            .get(name)
            .ok_or_else(|| Error::invalid(format!("no ground truth for scan {name}")))?;
        if t.len() != positions.len() {
            return Err(Error::invalid(format!(
                "ground truth of {name} has {} vertices, the registration {}",
                t.len(),
                positions.len()
            )));
        }
        let vis: Option<Vec<bool>> = self
            .visible
            .get(name)
            .map(|v| v.iter().map(|x| *x != 0).collect());
        let visible = vertex_error(positions, t, vis.as_deref());
        let all = vertex_error(positions, t, None);
        Ok((visible, all))
    }
}
