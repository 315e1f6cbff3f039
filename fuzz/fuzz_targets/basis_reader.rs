//! Fuzzes the basis reader: any byte string must parse or give an error, never panic or
//! allocate a size read from the file without checking it against the file's length
//! (`alloc_guard` aborts on one allocation above 64 MiB + 64 x the input length).
//! A basis that parses must write back (`to_bytes`) to a file that parses to the same
//! basis (values compared bit for bit; NaN equals NaN).
//!
//! Run from the repository root, see `fuzz/README.md`.
#![no_main]

use btfgpu::basis::Basis;
use libfuzzer_sys::fuzz_target;

mod alloc_guard;

#[global_allocator]
static GLOBAL: alloc_guard::Guard = alloc_guard::Guard;

fn same(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

fuzz_target!(|data: &[u8]| {
    alloc_guard::set_input_len(data.len());
    if let Ok(basis) = Basis::from_bytes(data, "fuzz.safetensors") {
        let again = Basis::from_bytes(&basis.to_bytes(), "rewritten.safetensors")
            .expect("a written basis parses");
        assert_eq!(again.views, basis.views);
        assert_eq!(again.lights, basis.lights);
        assert_eq!(again.materials, basis.materials);
        for (x, y) in again.channels.iter().zip(&basis.channels) {
            assert_eq!(x.u.shape(), y.u.shape());
            assert_eq!(x.sigma.len(), y.sigma.len());
            assert!(x.sigma.iter().zip(&y.sigma).all(|(a, b)| same(*a, *b)));
            for j in 0..x.u.ncols() {
                for i in 0..x.u.nrows() {
                    assert!(same(x.u[(i, j)], y.u[(i, j)]));
                }
            }
        }
    }
});
