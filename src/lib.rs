//! # btfgpu
//!
//! Turns the sparse measurements of a fast SVBRDF scanner into full BTFs (bidirectional
//! texture functions) with a data-driven linear model, after Steinhausen et al., "Data-driven
//! Enhancement of SVBRDF Reflectance Data" (2018).
//!
//! The modules follow the data:
//!
//! - [`directions`]: view and light direction sets, turntable rotation, nearest lookup.
//! - [`color`]: color model 11, RGB <-> (log Y, U/Y, V/Y).
//! - [`formats`]: the Bonn DFMF `.btf` reader and writer, EXR and PNG images.
//! - [`capture`]: capture folders (`manifest.json` + EXR images), dense or sparse.
//! - [`compress`]: streaming truncated SVD of a dense BTF into DFMF factors.
//! - [`render`]: decoding images from a factorized BTF.
//!
//! ```no_run
//! use btfgpu::formats::dfmf::FactorizedBtf;
//! let btf = FactorizedBtf::read("leather05.btf".as_ref())?;
//! let image = btfgpu::render::decode_rgb(&btf, 0, 0)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod basis;
pub mod bench;
pub mod capture;
pub mod cli;
pub mod color;
pub mod compress;
pub mod directions;
pub mod example;
pub mod formats;
pub mod gpu;
pub mod render;
pub mod solve;

/// Peak resident memory of this process in bytes (Linux `VmHWM`), if known.
pub fn peak_memory_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}
