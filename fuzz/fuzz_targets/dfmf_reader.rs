//! Fuzzes the DFMF reader: any byte string must parse or give an error, never panic or
//! allocate a size read from the file without checking it against the file's length.
//!
//! Run with `cargo fuzz run dfmf_reader` from the repository root (needs cargo-fuzz).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(btf) = btfgpu::formats::dfmf::FactorizedBtf::from_bytes(data, "fuzz.btf") {
        // A file that parses writes back to bytes that parse and write identically
        // (bytes, not values: a factor may be NaN).
        let mut out = Vec::new();
        btf.write_to(&mut out).expect("write to memory");
        let again = btfgpu::formats::dfmf::FactorizedBtf::from_bytes(&out, "rewritten.btf")
            .expect("a written file parses");
        let mut out2 = Vec::new();
        again.write_to(&mut out2).expect("write to memory");
        assert_eq!(out2, out);
    }
});
