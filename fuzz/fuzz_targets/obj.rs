//! OBJ text → validated scan → the UV-layout checks `flips` and registration run on it.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(scan) = uvtrack::mesh::parse_obj(data, Path::new("fuzz.obj"), 100_000) else {
        return;
    };
    let params = uvtrack::uv::FlipParams {
        resolution: 16,
        ..Default::default()
    };
    let _ = uvtrack::uv::analyse_flips(scan.uvs(), scan.uv_tris(), &params);
    let _ = uvtrack::uv::texel_mesh(scan.uvs(), scan.uv_tris(), 16, 16);
});
