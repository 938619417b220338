//! PNG/JPEG through the image loader's checks and limit, then used as a `--mask` is
//! (grey, resampled to a UV map).
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(img) = uvtrack::image::decode(data, 1 << 20) else {
        return;
    };
    let grey = img.to_grey();
    let _ = uvtrack::register::uv_map(&grey, 16, 16);
});
