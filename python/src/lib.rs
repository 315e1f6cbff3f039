//! `btfgpu._btfgpu`: the Python bindings of btfgpu (pyo3 + numpy). The package `btfgpu`
//! (python/btfgpu/) re-exports these with docstrings and type stubs.
//!
//! Data cross as numpy arrays: images and factors float32, directions float64 radians
//! `(theta, phi)`, C order. Long calls run without the GIL; their progress ticks take it
//! back briefly to call the optional callback and to check for signals, so Ctrl-C
//! interrupts them with `KeyboardInterrupt` (every output the library writes is temporary
//! until complete and removed on the way out). Library errors become `ValueError` (bad
//! arguments), `btfgpu.FileError` (an `OSError` carrying the path) or `btfgpu.Error`,
//! with the message the command line prints.

use pyo3::prelude::*;

mod arrays;
mod basis;
mod btf;
mod calls;
mod capture;
mod detach;
mod errors;

use arrays::*;
use basis::*;
use btf::*;
use calls::*;
use capture::*;
use detach::*;
use errors::*;

#[pymodule]
fn _btfgpu(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Btf>()?;
    m.add_class::<PyBasis>()?;
    m.add_class::<PyCapture>()?;
    m.add_function(wrap_pyfunction!(reconstruct, m)?)?;
    m.add_function(wrap_pyfunction!(fit_ward, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(synth, m)?)?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add(
        "DEFAULT_FREE_NORMALS",
        btfgpu::residual::DEFAULT_NORMAL_BLEND.weight,
    )?;
    Ok(())
}
