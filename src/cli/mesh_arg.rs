//! `--mesh FILE`: a mesh's UV layout laid over an image as the Laplacian mesh.

use anyhow::Context;
use std::path::Path;
use uvtrack::geom::TriMesh2;
use uvtrack::mesh::{load_scan, LoadOptions};

/// Loads the UV layout of a mesh file (OBJ, glTF, GLB) as a mesh in texel coordinates of a
/// `w × h` image: UV (0, 0) is the bottom-left corner of the image and (1, 1) the top-right.
pub fn texel_mesh_from_file(
    path: &Path,
    w: usize,
    h: usize,
    max_vertices: u64,
) -> anyhow::Result<TriMesh2> {
    let opts = LoadOptions {
        max_vertices,
        ..LoadOptions::geometry_only()
    };
    let scan = load_scan(path, &opts)?;
    if scan.uvs().is_empty() {
        anyhow::bail!("{}: mesh has no UVs", path.display());
    }
    let live = scan
        .uv_tris()
        .iter()
        .filter(|t| uvtrack::uv::uv_signed_area2(scan.uvs(), **t) != 0.0)
        .count();
    if live == 0 {
        anyhow::bail!(
            "{}: every UV triangle is degenerate: no UV layout to lay over the image",
            path.display()
        );
    }
    uvtrack::uv::texel_mesh(scan.uvs(), scan.uv_tris(), w, h)
        .with_context(|| format!("{}: UV layout", path.display()))
}
