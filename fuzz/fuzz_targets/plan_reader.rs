//! Fuzzes the capture plan parser (`design::Design::parse`, what `capture --plan` reads):
//! any byte string must parse or give an error, never panic nor make one allocation above
//! 64 MiB + 64 x the input length (`alloc_guard` aborts). A plan that parses must
//! serialise to JSON that parses back to a plan of the same images.
//!
//! Run from the repository root, see `fuzz/README.md`.
#![no_main]

use btfgpu::design::Design;
use libfuzzer_sys::fuzz_target;

mod alloc_guard;

#[global_allocator]
static GLOBAL: alloc_guard::Guard = alloc_guard::Guard;

fuzz_target!(|data: &[u8]| {
    alloc_guard::set_input_len(data.len());
    if let Ok(d) = Design::parse(data, "plan.json") {
        let text = serde_json::to_vec(&d).expect("a plan serialises");
        let again = Design::parse(&text, "rewritten.json").expect("a written plan parses");
        assert_eq!(again.images.len(), d.images.len());
    }
});
