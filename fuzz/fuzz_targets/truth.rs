//! Ground-truth JSON (truth.json).
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    if let Ok(t) = uvtrack::register::truth::Truth::parse(data, Path::new("truth.json")) {
        for (name, p) in &t.scans {
            let _ = t.evaluate(name, p);
        }
    }
});
