//! A model's model.npz (zip of .npy arrays) through the model loader and its checks.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let _ = uvtrack::model::ShapeModel::from_npz_bytes(data, Path::new("model.npz"));
});
