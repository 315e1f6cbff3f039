//! numpy arrays in (checked: dtype, shape, finiteness, contiguity; errors name the argument) and out.

use btfgpu::directions::{Direction, DirectionSet};
use btfgpu::formats::image::Image;
use btfgpu::formats::Scalar;
use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::path::PathBuf;

use crate::*;

/// A float32 numpy array argument, C-contiguous, as a slice and its shape; refused with
/// a message naming the argument otherwise.
pub(crate) fn f32_array<'py>(
    what: &str,
    obj: &Bound<'py, PyAny>,
) -> PyResult<(Vec<f32>, Vec<usize>)> {
    let Ok(arr) = obj.cast::<PyArrayDyn<f32>>() else {
        if let Ok(u) = obj.cast::<numpy::PyUntypedArray>() {
            return Err(bad(format!(
                "{what}: dtype {} is not float32 (convert with .astype(numpy.float32))",
                u.dtype()
            )));
        }
        return Err(PyTypeError::new_err(format!(
            "{what}: expected a numpy float32 array, got {}",
            obj.get_type().name()?
        )));
    };
    if !arr.is_c_contiguous() {
        return Err(bad(format!(
            "{what}: the array is not C-contiguous (use numpy.ascontiguousarray)"
        )));
    }
    let ro = arr
        .try_readonly()
        .map_err(|e| bad(format!("{what}: {e}")))?;
    let data = ro
        .as_slice()
        .map_err(|e| bad(format!("{what}: {e}")))?
        .to_vec();
    Ok((data, arr.shape().to_vec()))
}

/// A float64 array of `(n, 2)` directions `(theta, phi)` in radians.
pub(crate) fn directions_arg(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<Vec<Direction>> {
    let arr: Vec<Vec<f64>> = obj.extract().map_err(|_| {
        bad(format!(
            "{what}: expected an (n, 2) array of (theta, phi) in radians"
        ))
    })?;
    arr.iter()
        .enumerate()
        .map(|(i, r)| {
            let [t, p] = r[..] else {
                return Err(bad(format!(
                    "{what}[{i}]: {} values, expected (theta, phi)",
                    r.len()
                )));
            };
            if !(t.is_finite() && p.is_finite()) {
                return Err(bad(format!("{what}[{i}]: ({t}, {p}) is not finite")));
            }
            Ok(Direction::new(t, p))
        })
        .collect()
}

pub(crate) fn direction_arg(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<Direction> {
    let (t, p): (f64, f64) = obj
        .extract()
        .map_err(|_| bad(format!("{what}: expected (theta, phi) in radians")))?;
    if !(t.is_finite() && p.is_finite() && (0.0..=std::f64::consts::FRAC_PI_2 + 1e-12).contains(&t))
    {
        return Err(bad(format!(
            "{what}: ({t}, {p}) is not in the upper hemisphere (theta in 0..=pi/2 radians)"
        )));
    }
    Ok(Direction::new(t, p))
}

/// `(n, 2)` float64 radians of a direction set.
pub(crate) fn directions_out<'py>(
    py: Python<'py>,
    set: &DirectionSet,
) -> PyResult<Bound<'py, PyAny>> {
    let flat: Vec<f64> = set
        .as_slice()
        .iter()
        .flat_map(|d| [d.theta, d.phi])
        .collect();
    Ok(PyArray1::from_vec(py, flat)
        .reshape([set.len(), 2])?
        .into_any())
}

/// An image as an `(h, w, c)` float32 array, without copying its pixels.
pub(crate) fn image_out<'py>(py: Python<'py>, img: Image) -> PyResult<Bound<'py, PyAny>> {
    let (h, w, c) = (img.height, img.width, img.channels);
    Ok(PyArray1::from_vec(py, img.data)
        .reshape([h, w, c])?
        .into_any())
}

/// Row-major f64 values as an `(rows, cols)` float32 array.
pub(crate) fn matrix_out<'py>(
    py: Python<'py>,
    values: &[f64],
    rows: usize,
    cols: usize,
) -> PyResult<Bound<'py, PyAny>> {
    let v: Vec<f32> = values.iter().map(|&x| x as f32).collect();
    Ok(PyArray1::from_vec(py, v).reshape([rows, cols])?.into_any())
}

/// A JSON value as Python objects (dicts, lists, numbers, strings, None).
pub(crate) fn json_out<'py>(py: Python<'py>, v: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    use serde_json::Value;
    Ok(match v {
        Value::Null => py.None().into_bound(py),
        Value::Bool(b) => pyo3::types::PyBool::new(py, *b).to_owned().into_any(),
        Value::Number(n) => {
            if let Some(i) = n.as_i64() {
                i.into_pyobject(py)?.into_any()
            } else if let Some(u) = n.as_u64() {
                u.into_pyobject(py)?.into_any()
            } else {
                n.as_f64().unwrap_or(f64::NAN).into_pyobject(py)?.into_any()
            }
        }
        Value::String(s) => s.into_pyobject(py)?.into_any(),
        Value::Array(a) => {
            let list = PyList::empty(py);
            for x in a {
                list.append(json_out(py, x)?)?;
            }
            list.into_any()
        }
        Value::Object(o) => {
            let d = PyDict::new(py);
            for (k, x) in o {
                d.set_item(k, json_out(py, x)?)?;
            }
            d.into_any()
        }
    })
}

pub(crate) fn to_json<T: serde::Serialize>(v: &T) -> PyResult<serde_json::Value> {
    serde_json::to_value(v).map_err(|e| bad(e.to_string()))
}

pub(crate) fn scalar_arg(s: &str) -> PyResult<Scalar> {
    match s.to_ascii_lowercase().as_str() {
        "f16" => Ok(Scalar::F16),
        "f32" => Ok(Scalar::F32),
        "f64" => Ok(Scalar::F64),
        _ => Err(bad(format!("precision {s:?} is not one of f16, f32, f64"))),
    }
}

pub(crate) fn path_arg(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<PathBuf> {
    obj.extract::<PathBuf>()
        .map_err(|_| PyTypeError::new_err(format!("{what}: expected a path (str or os.PathLike)")))
}
