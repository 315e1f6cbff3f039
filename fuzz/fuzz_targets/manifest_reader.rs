//! Fuzzes the capture manifest parser (`Manifest::parse`): any byte string must parse or
//! give an error, never panic nor make one allocation above 64 MiB + 64 x the input
//! length (`alloc_guard` aborts). A manifest that parses must serialise to JSON that parses
//! back to the same manifest (directions up to their rounding through degrees).
//!
//! Run from the repository root, see `fuzz/README.md`.
#![no_main]

use btfgpu::capture::Manifest;
use libfuzzer_sys::fuzz_target;

mod alloc_guard;

#[global_allocator]
static GLOBAL: alloc_guard::Guard = alloc_guard::Guard;

fuzz_target!(|data: &[u8]| {
    alloc_guard::set_input_len(data.len());
    if let Ok(m) = Manifest::parse(data, "manifest.json") {
        let text = serde_json::to_vec(&m).expect("a manifest serialises");
        let again = Manifest::parse(&text, "rewritten.json").expect("a written manifest parses");
        assert!(again.same_as(&m));
    }
});
