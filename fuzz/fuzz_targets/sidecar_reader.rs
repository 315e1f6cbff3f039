//! Fuzzes the readers of a reconstruction's provenance sidecar (`OUT.btf.json`): the tile
//! check `merge` runs (`reconstruct::tile::check_tile_sidecar`) and the lambda curve
//! `compare` and `--lambda-plot` read (`reconstruct::curve_from_sidecar`). Any byte string
//! must give a result or an error, never panic nor make one allocation above 64 MiB +
//! 64 x the input length (`alloc_guard` aborts); a curve that is read has only values in
//! `0..=limits::MAX_CURVE_VALUE` (or NaN).
//!
//! Run from the repository root, see `fuzz/README.md`.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

mod alloc_guard;

#[global_allocator]
static GLOBAL: alloc_guard::Guard = alloc_guard::Guard;

fuzz_target!(|data: &[u8]| {
    alloc_guard::set_input_len(data.len());
    let _ = btfgpu::reconstruct::tile::check_tile_sidecar(data, Path::new("tile.btf"));
    if let Ok(Ok(choice)) = btfgpu::reconstruct::curve_from_sidecar(data, Path::new("tile.btf.json")) {
        let ok = |x: f64| x.is_nan() || (0.0..=btfgpu::limits::MAX_CURVE_VALUE).contains(&x);
        for c in &choice.curves {
            assert!(c.points.iter().all(|p| ok(p.lambda) && ok(p.error)));
        }
    }
});
