//! MTL material libraries.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let _ = uvtrack::mesh::parse_mtl(data, Path::new("dir/fuzz.mtl"));
});
