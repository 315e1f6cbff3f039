//! Library errors as Python exceptions, with the messages the command line prints.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// The message the command line prints for an error: the error and its sources, joined by
/// ": " (anyhow's `{:#}`).
pub(crate) fn chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut parts = vec![e.to_string()];
    let mut cur = e.source();
    while let Some(s) = cur {
        let m = s.to_string();
        if parts.last() != Some(&m) {
            parts.push(m);
        }
        cur = s.source();
    }
    parts.join(": ")
}

/// A library error as a Python exception: `btfgpu.FileError` (an `OSError`, with the
/// path as `filename`) when an I/O error is its cause, `ValueError` when `value` says the
/// error is about the arguments, else `btfgpu.Error`.
pub(crate) fn lib_err_as(
    py: Python<'_>,
    e: &(dyn std::error::Error + 'static),
    value: bool,
) -> PyErr {
    let message = chain(e);
    let mut parent: Option<&(dyn std::error::Error + 'static)> = None;
    let mut cur: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(x) = cur {
        if let Some(io) = x.downcast_ref::<std::io::Error>() {
            let path = parent.map(|p| p.to_string());
            return raise(py, "FileError", (message, path, io.raw_os_error()));
        }
        parent = Some(x);
        cur = x.source();
    }
    if value {
        return PyValueError::new_err(message);
    }
    raise(py, "Error", (message,))
}

pub(crate) fn lib_err(py: Python<'_>, e: &(dyn std::error::Error + 'static)) -> PyErr {
    lib_err_as(py, e, false)
}

/// An exception of `btfgpu._errors` (pure Python, so that `FileError` can be both an
/// `OSError` and a `btfgpu.Error`).
pub(crate) fn raise<A>(py: Python<'_>, class: &str, args: A) -> PyErr
where
    A: for<'py> pyo3::call::PyCallArgs<'py>,
{
    let made = py
        .import("btfgpu._errors")
        .and_then(|m| m.getattr(class))
        .and_then(|c| c.call1(args));
    match made {
        Ok(v) => PyErr::from_value(v),
        Err(e) => e,
    }
}

pub(crate) fn bad(message: impl Into<String>) -> PyErr {
    PyValueError::new_err(message.into())
}
