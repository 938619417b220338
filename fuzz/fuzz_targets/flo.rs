//! Middlebury .flo, from a stream and from bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;
use uvtrack::flow::Flow;

fuzz_target!(|data: &[u8]| {
    let a = Flow::read_from(data, 1 << 22);
    let b = Flow::parse_flo(data);
    assert_eq!(a.is_ok(), b.is_ok());
    if let Ok(f) = a {
        // bytes, not fields: NaN != NaN
        assert_eq!(f.to_flo_bytes(), data);
    }
});
