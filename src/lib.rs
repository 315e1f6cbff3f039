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
//! - [`basis`]: the class basis (per-material SVD, exact merge, safetensors files).
//! - [`solve`]: reconstruction: sampling, shared inverse, CPU reference, pipeline.
//! - [`gpu`]: the WGSL kernels through wgpu and the GPU reconstructor.
//! - [`synth`]: synthetic material classes with mesoscale effects.
//! - [`eval`]: error measures between BTFs, from their factors.
//! - [`bench`]: benchmarks shared by `btfgpu bench` and `cargo bench`.
//!
//! Reconstructing a capture with a class basis:
//!
//! ```no_run
//! use btfgpu::{basis::Basis, capture::Capture, formats::dfmf::Scalar};
//! use btfgpu::solve::{reconstruct_capture, Backend, Lambda};
//! let basis = Basis::load("leather.basis".as_ref())?;
//! let capture = Capture::open("scan".as_ref())?;
//! let lambda = Lambda { luminance: 5000.0, color: 100.0 };
//! let rec = reconstruct_capture(&basis, &capture, lambda, Backend::Auto, Scalar::F16, &mut |_| {})?;
//! rec.btf.write("scan.btf".as_ref())?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! Decoding one image of a `.btf`:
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
pub mod eval;
pub mod example;
pub mod formats;
pub mod gpu;
pub mod render;
pub mod solve;
pub mod synth;

/// Peak resident memory of this process in bytes (Linux `VmHWM`), if known.
pub fn peak_memory_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}
