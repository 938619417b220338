//! `--mesh FILE.obj`: a mesh's UV layout laid over an image as the Laplacian mesh.

use std::path::Path;
use uvtrack::geom::TriMesh2;

/// Loads the UV layout of an OBJ as a mesh in texel coordinates of a `w × h` image:
/// UV (0, 0) is the bottom-left corner of the image and (1, 1) the top-right, so
/// `x = u·w − ½`, `y = (1 − v)·h − ½`.
pub fn texel_mesh_from_obj(path: &Path, w: usize, h: usize) -> anyhow::Result<TriMesh2> {
    let opts = tobj::LoadOptions {
        triangulate: true,
        single_index: false,
        ..Default::default()
    };
    let (models, _) = tobj::load_obj(path, &opts)
        .map_err(|e| anyhow::anyhow!("{}: cannot read OBJ: {e}", path.display()))?;
    let mut verts = Vec::new();
    let mut tris = Vec::new();
    for m in &models {
        let mesh = &m.mesh;
        if mesh.texcoords.is_empty() || mesh.texcoord_indices.len() != mesh.indices.len() {
            anyhow::bail!("{}: mesh has no UVs (vt) for its faces", path.display());
        }
        let base = verts.len() as u32;
        for t in mesh.texcoords.chunks_exact(2) {
            verts.push([t[0] * w as f32 - 0.5, (1.0 - t[1]) * h as f32 - 0.5]);
        }
        for t in mesh.texcoord_indices.chunks_exact(3) {
            tris.push([base + t[0], base + t[1], base + t[2]]);
        }
    }
    TriMesh2::new(verts, tris).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}
