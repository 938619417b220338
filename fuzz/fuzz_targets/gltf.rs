//! glTF JSON and GLB, with embedded buffers and textures (data: URIs, buffer views).
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;
use uvtrack::mesh::LoadOptions;

fuzz_target!(|data: &[u8]| {
    let opts = LoadOptions {
        max_texture_pixels: 1 << 20,
        max_vertices: 100_000,
        ..Default::default()
    };
    let Ok(scan) = uvtrack::mesh::parse_gltf(data, Path::new("fuzz.glb"), &opts) else {
        return;
    };
    let params = uvtrack::uv::FlipParams {
        resolution: 16,
        ..Default::default()
    };
    let _ = uvtrack::uv::analyse_flips(scan.uvs(), scan.uv_tris(), &params);
});
