//! Fuzzes the DFMF reader: any byte string must parse or give an error, never panic or
//! allocate a size read from the file without checking it against the file's length
//! (`alloc_guard` aborts on one allocation above 64 MiB + 64 x the input length).
//!
//! Run from the repository root, see `fuzz/README.md`.
#![no_main]

use libfuzzer_sys::fuzz_target;

mod alloc_guard;

#[global_allocator]
static GLOBAL: alloc_guard::Guard = alloc_guard::Guard;

fuzz_target!(|data: &[u8]| {
    alloc_guard::set_input_len(data.len());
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
