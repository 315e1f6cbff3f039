//! Fuzzes the Ward fit folder's description parser (`fit::file::parse_description`, the
//! `ward.json` that `render`, `eval` and `compare` read): any byte string must parse or
//! give an error, never panic nor make one allocation above 64 MiB + 64 x the input
//! length (`alloc_guard` aborts). A description that parses must serialise to JSON that
//! parses back to the same model.
//!
//! Run from the repository root, see `fuzz/README.md`.
#![no_main]

use btfgpu::fit::file::parse_description;
use libfuzzer_sys::fuzz_target;

mod alloc_guard;

#[global_allocator]
static GLOBAL: alloc_guard::Guard = alloc_guard::Guard;

fuzz_target!(|data: &[u8]| {
    alloc_guard::set_input_len(data.len());
    if let Ok((d, model)) = parse_description(data, "ward.json") {
        let text = serde_json::to_vec(&d).expect("a description serialises");
        let (_, again) = parse_description(&text, "rewritten.json").expect("a written description parses");
        assert_eq!(again, model);
    }
});
