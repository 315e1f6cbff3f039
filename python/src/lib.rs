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

use std::any::Any;
use std::panic::AssertUnwindSafe;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use btfgpu::basis::{Basis, Ranks};
use btfgpu::capture::{Capture, Kind, MemoryImage};
use btfgpu::directions::{Direction, DirectionSet, Interpolation};
use btfgpu::formats::dfmf::{Channel, FactorizedBtf};
use btfgpu::formats::image::Image;
use btfgpu::formats::Scalar;
use btfgpu::reconstruct::{Backend, Options};
use btfgpu::solve::{AutoLambda, Lambda, LambdaSetting, Prior, Weighting};

// ---------------------------------------------------------------------------------------
// Errors

/// The message the command line prints for an error: the error and its sources, joined by
/// ": " (anyhow's `{:#}`).
fn chain(e: &(dyn std::error::Error + 'static)) -> String {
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
fn lib_err_as(py: Python<'_>, e: &(dyn std::error::Error + 'static), value: bool) -> PyErr {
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

fn lib_err(py: Python<'_>, e: &(dyn std::error::Error + 'static)) -> PyErr {
    lib_err_as(py, e, false)
}

/// An exception of `btfgpu._errors` (pure Python, so that `FileError` can be both an
/// `OSError` and a `btfgpu.Error`).
fn raise<A>(py: Python<'_>, class: &str, args: A) -> PyErr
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

fn bad(message: impl Into<String>) -> PyErr {
    PyValueError::new_err(message.into())
}

// ---------------------------------------------------------------------------------------
// Running without the GIL, with progress and interrupts

/// The payload a progress tick unwinds with when the callback raised or a signal
/// (Ctrl-C) arrived: the library call is left by unwinding (its temporary outputs are
/// removed on the way), and the exception raised.
struct Interrupt(PyErr);

/// Progress ticks of a long call: each takes the GIL, checks for signals and calls the
/// user's `progress(done, total)`, if any.
struct Ticks {
    callback: Option<Py<PyAny>>,
}

impl Ticks {
    fn tick(&self, done: usize, total: usize) {
        let r = Python::attach(|py| -> PyResult<()> {
            py.check_signals()?;
            if let Some(cb) = &self.callback {
                cb.call1(py, (done, total))?;
            }
            Ok(())
        });
        if let Err(e) = r {
            // No panic hook runs for resume_unwind: nothing is printed.
            std::panic::resume_unwind(Box::new(Interrupt(e)));
        }
    }
}

/// Runs `f` without the GIL; an exception of a progress tick comes back as that
/// exception, any other panic goes on as one (pyo3 raises `PanicException`).
fn detached<T, F>(py: Python<'_>, progress: Option<Py<PyAny>>, f: F) -> PyResult<T>
where
    T: Send,
    F: Send + FnOnce(&Ticks) -> T,
{
    let ticks = Ticks { callback: progress };
    let r: Result<T, Box<dyn Any + Send>> =
        py.detach(|| std::panic::catch_unwind(AssertUnwindSafe(|| f(&ticks))));
    match r {
        Ok(v) => Ok(v),
        Err(payload) => match payload.downcast::<Interrupt>() {
            Ok(i) => Err(i.0),
            Err(other) => std::panic::resume_unwind(other),
        },
    }
}

// ---------------------------------------------------------------------------------------
// Arrays in and out

/// A float32 numpy array argument, C-contiguous, as a slice and its shape; refused with
/// a message naming the argument otherwise.
fn f32_array<'py>(what: &str, obj: &Bound<'py, PyAny>) -> PyResult<(Vec<f32>, Vec<usize>)> {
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
fn directions_arg(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<Vec<Direction>> {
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

fn direction_arg(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<Direction> {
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
fn directions_out<'py>(py: Python<'py>, set: &DirectionSet) -> PyResult<Bound<'py, PyAny>> {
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
fn image_out<'py>(py: Python<'py>, img: Image) -> PyResult<Bound<'py, PyAny>> {
    let (h, w, c) = (img.height, img.width, img.channels);
    Ok(PyArray1::from_vec(py, img.data)
        .reshape([h, w, c])?
        .into_any())
}

/// Row-major f64 values as an `(rows, cols)` float32 array.
fn matrix_out<'py>(
    py: Python<'py>,
    values: &[f64],
    rows: usize,
    cols: usize,
) -> PyResult<Bound<'py, PyAny>> {
    let v: Vec<f32> = values.iter().map(|&x| x as f32).collect();
    Ok(PyArray1::from_vec(py, v).reshape([rows, cols])?.into_any())
}

/// A JSON value as Python objects (dicts, lists, numbers, strings, None).
fn json_out<'py>(py: Python<'py>, v: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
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

fn to_json<T: serde::Serialize>(v: &T) -> PyResult<serde_json::Value> {
    serde_json::to_value(v).map_err(|e| bad(e.to_string()))
}

fn scalar_arg(s: &str) -> PyResult<Scalar> {
    match s.to_ascii_lowercase().as_str() {
        "f16" => Ok(Scalar::F16),
        "f32" => Ok(Scalar::F32),
        "f64" => Ok(Scalar::F64),
        _ => Err(bad(format!("precision {s:?} is not one of f16, f32, f64"))),
    }
}

fn path_arg(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<PathBuf> {
    obj.extract::<PathBuf>()
        .map_err(|_| PyTypeError::new_err(format!("{what}: expected a path (str or os.PathLike)")))
}

// ---------------------------------------------------------------------------------------
// Btf

/// A factorized BTF (Bonn DFMF): per channel `value(row, texel) = U[row] . SxV[texel]`,
/// `row = view * n_lights + light`, texels in image order (row 0 at the top).
#[pyclass(module = "btfgpu", frozen)]
struct Btf {
    inner: Arc<FactorizedBtf>,
}

#[pymethods]
impl Btf {
    /// Reads a `.btf` (DFMF) file.
    #[staticmethod]
    fn open(py: Python<'_>, path: &Bound<'_, PyAny>) -> PyResult<Self> {
        let p = path_arg(path, "path")?;
        let btf = py
            .detach(|| FactorizedBtf::read(&p))
            .map_err(|e| lib_err(py, &e))?;
        Ok(Self {
            inner: Arc::new(btf),
        })
    }

    /// A color model 11 BTF (channels Y, U, V; btfgpu's default header) from factors:
    /// `channels` is a list of `(U, SxV)` float32 arrays, `U` `(views*lights, C)`, `SxV`
    /// `(width*height, C)`; `sigma` optional singular values per channel. The factors are
    /// rounded to `precision` as writing and reading back would.
    #[staticmethod]
    #[pyo3(signature = (views, lights, width, height, channels, sigma=None, precision="f32", cosine=false))]
    #[allow(clippy::too_many_arguments)]
    fn from_factors(
        views: &Bound<'_, PyAny>,
        lights: &Bound<'_, PyAny>,
        width: usize,
        height: usize,
        channels: &Bound<'_, PyAny>,
        sigma: Option<Vec<Vec<f64>>>,
        precision: &str,
        cosine: bool,
    ) -> PyResult<Self> {
        let scalar = scalar_arg(precision)?;
        let views = DirectionSet::new(directions_arg("views", views)?);
        let lights = DirectionSet::new(directions_arg("lights", lights)?);
        if views.is_empty() || lights.is_empty() {
            return Err(bad("views and lights must not be empty"));
        }
        if width == 0 || height == 0 {
            return Err(bad(format!("size {width}x{height} is empty")));
        }
        let list: Vec<Bound<'_, PyAny>> = channels
            .extract()
            .map_err(|_| bad("channels: expected a list of (U, SxV) arrays"))?;
        if list.len() != 3 {
            return Err(bad(format!(
                "channels: {} given, a color model 11 BTF has 3 (Y, U, V)",
                list.len()
            )));
        }
        if let Some(s) = &sigma {
            if s.len() != 3 {
                return Err(bad(format!("sigma: {} lists given, 3 needed", s.len())));
            }
        }
        let rows = views.len() * lights.len();
        let texels = width * height;
        let mut out = Vec::new();
        for (c, pair) in list.iter().enumerate() {
            let (u, sxv): (Bound<'_, PyAny>, Bound<'_, PyAny>) = pair
                .extract()
                .map_err(|_| bad(format!("channels[{c}]: expected a (U, SxV) pair")))?;
            let (ud, us) = f32_array(&format!("channels[{c}][0] (U)"), &u)?;
            let (vd, vs) = f32_array(&format!("channels[{c}][1] (SxV)"), &sxv)?;
            if us.len() != 2 || us[0] != rows {
                return Err(bad(format!(
                    "channels[{c}][0] (U): shape {us:?}, expected ({rows}, C) for {} views x {} lights",
                    views.len(),
                    lights.len()
                )));
            }
            let k = us[1];
            if vs.len() != 2 || vs[0] != texels || vs[1] != k {
                return Err(bad(format!(
                    "channels[{c}][1] (SxV): shape {vs:?}, expected ({texels}, {k}) for {width}x{height} texels"
                )));
            }
            for (what, d) in [("U", &ud), ("SxV", &vd)] {
                if let Some(i) = d.iter().position(|v| !v.is_finite()) {
                    return Err(bad(format!(
                        "channels[{c}] ({what}): [{}, {}] is not finite ({})",
                        i / k.max(1),
                        i % k.max(1),
                        d[i]
                    )));
                }
            }
            let sig = match &sigma {
                Some(s) if s[c].len() != k => {
                    return Err(bad(format!(
                        "sigma[{c}]: {} values for {k} components",
                        s[c].len()
                    )))
                }
                Some(s) => s[c].clone(),
                None => vec![0.0; k],
            };
            let round =
                |v: &[f32]| -> Vec<f64> { v.iter().map(|&x| scalar.round(f64::from(x))).collect() };
            out.push(Channel {
                scalar,
                components: k,
                sigma: sig.iter().map(|&x| scalar.round(x)).collect(),
                u: round(&ud),
                sxv: round(&vd),
            });
        }
        let mut btf = FactorizedBtf::model11(&views, &lights, width, height, out);
        btf.header.cosine_flag = cosine;
        btf.validate("the BTF").map_err(|e| bad(e.to_string()))?;
        Ok(Self {
            inner: Arc::new(btf),
        })
    }

    /// Writes the BTF as a DFMF file (atomically: the file appears only when complete).
    fn write(&self, py: Python<'_>, path: &Bound<'_, PyAny>) -> PyResult<()> {
        let p = path_arg(path, "path")?;
        let btf = self.inner.clone();
        py.detach(|| btf.write(&p)).map_err(|e| lib_err(py, &e))
    }

    #[getter]
    fn width(&self) -> usize {
        self.inner.width
    }
    #[getter]
    fn height(&self) -> usize {
        self.inner.height
    }
    /// View directions, `(n_views, 2)` float64 `(theta, phi)` radians.
    #[getter]
    fn views<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        directions_out(py, &self.inner.views)
    }
    /// Light directions (the same for every view), `(n_lights, 2)` radians.
    #[getter]
    fn lights<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        directions_out(py, &self.inner.lights)
    }
    /// Channel names (`Y`, `U`, `V` for color model 11).
    #[getter]
    fn channels(&self) -> Vec<String> {
        self.inner.channel_names()
    }
    /// Components per channel.
    #[getter]
    fn components(&self) -> Vec<usize> {
        self.inner.channels.iter().map(|c| c.components).collect()
    }
    /// Whether the data are multiplied by the light's cosine (header flag).
    #[getter]
    fn cosine(&self) -> bool {
        self.inner.header.cosine_flag
    }
    /// The color model (11: log Y, U/Y, V/Y; 0: plain RGB).
    #[getter]
    fn color_model(&self) -> u32 {
        self.inner.color_model
    }
    /// Stored scalar type per channel: `f16`, `f32` or `f64`.
    #[getter]
    fn precision(&self) -> Vec<&'static str> {
        self.inner
            .channels
            .iter()
            .map(|c| match c.scalar {
                Scalar::F16 => "f16",
                Scalar::F32 => "f32",
                Scalar::F64 => "f64",
            })
            .collect()
    }

    /// The image at stored view `view` and light `light` (indices) as linear RGB,
    /// `(height, width, 3)` float32, row 0 at the top.
    fn decode<'py>(
        &self,
        py: Python<'py>,
        view: usize,
        light: usize,
    ) -> PyResult<Bound<'py, PyAny>> {
        let btf = self.inner.clone();
        let img = py
            .detach(|| btfgpu::formats::decode::decode_rgb(&btf, view, light))
            .map_err(|e| lib_err_as(py, &e, true))?;
        image_out(py, img)
    }

    /// The image at any view and light direction `(theta, phi)` radians: the stored rows
    /// around it blended barycentrically (`interpolate=True`), else the nearest stored
    /// pair.
    #[pyo3(signature = (view_dir, light_dir, interpolate=true))]
    fn decode_at<'py>(
        &self,
        py: Python<'py>,
        view_dir: &Bound<'py, PyAny>,
        light_dir: &Bound<'py, PyAny>,
        interpolate: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let v = direction_arg("view_dir", view_dir)?;
        let l = direction_arg("light_dir", light_dir)?;
        let btf = self.inner.clone();
        let img = py
            .detach(|| {
                if interpolate {
                    btfgpu::formats::decode::decode_rgb_at(&btf, v, l, Interpolation::Barycentric)
                } else {
                    let (vi, li) = btfgpu::formats::decode::nearest_pair(&btf, v, l);
                    btfgpu::formats::decode::decode_rgb(&btf, vi, li)
                }
            })
            .map_err(|e| lib_err_as(py, &e, true))?;
        image_out(py, img)
    }

    /// The factors of a channel (index or name) as `(U, SxV)`: float32 arrays
    /// `(views*lights, C)` and `(width*height, C)` (copies: they outlive the Btf).
    fn factors<'py>(
        &self,
        py: Python<'py>,
        channel: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let c = self.channel_index(channel)?;
        let ch = &self.inner.channels[c];
        let k = ch.components;
        Ok((
            matrix_out(py, &ch.u, self.inner.rows(), k)?,
            matrix_out(py, &ch.sxv, self.inner.texels(), k)?,
        ))
    }

    /// The singular values of a channel (index or name), float64.
    fn sigma<'py>(
        &self,
        py: Python<'py>,
        channel: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let c = self.channel_index(channel)?;
        Ok(PyArray1::from_vec(py, self.inner.channels[c].sigma.clone()).into_any())
    }

    fn __repr__(&self) -> String {
        let b = &self.inner;
        format!(
            "Btf({}x{} texels, {} views x {} lights, channels {}, components {:?})",
            b.width,
            b.height,
            b.views.len(),
            b.lights.len(),
            b.channel_names().join(""),
            self.components()
        )
    }
}

impl Btf {
    fn channel_index(&self, channel: &Bound<'_, PyAny>) -> PyResult<usize> {
        let n = self.inner.channels.len();
        if let Ok(i) = channel.extract::<usize>() {
            if i < n {
                return Ok(i);
            }
            return Err(bad(format!(
                "channel {i} is out of range (the BTF has {n})"
            )));
        }
        if let Ok(name) = channel.extract::<String>() {
            let names = self.inner.channel_names();
            return names.iter().position(|x| *x == name).ok_or_else(|| {
                bad(format!(
                    "channel {name:?} is not one of {}",
                    names.join(", ")
                ))
            });
        }
        Err(PyTypeError::new_err("channel: expected an index or a name"))
    }
}

// ---------------------------------------------------------------------------------------
// Basis

/// A class basis: per channel (Y, U, V) `U * Sigma` (rows x k), the singular values and
/// optionally the class mean (as k coefficients of `U * Sigma`).
#[pyclass(name = "Basis", module = "btfgpu", frozen)]
struct PyBasis {
    inner: Arc<Basis>,
}

fn ranks_arg(rank: &Bound<'_, PyAny>) -> PyResult<Ranks> {
    let check = |k: usize| {
        if k == 0 {
            Err(bad("rank: 0 is not a positive integer"))
        } else {
            Ok(k)
        }
    };
    if let Ok(k) = rank.extract::<usize>() {
        return Ok(Ranks([check(k)?; 3]));
    }
    if let Ok((ky, kc)) = rank.extract::<(usize, usize)>() {
        let kc = check(kc)?;
        return Ok(Ranks([check(ky)?, kc, kc]));
    }
    Err(bad("rank: expected K or (KY, KC), positive integers"))
}

#[pymethods]
impl PyBasis {
    /// Learns a class basis from `.btf` files (color model 11, one direction set); `rank`
    /// is K or (KY, KC); `exclude` leaves out files by stem; `progress(done, total)`.
    #[staticmethod]
    #[pyo3(signature = (paths, rank, exclude=Vec::new(), progress=None))]
    fn learn(
        py: Python<'_>,
        paths: Vec<PathBuf>,
        rank: &Bound<'_, PyAny>,
        exclude: Vec<String>,
        progress: Option<Py<PyAny>>,
    ) -> PyResult<Self> {
        let ranks = ranks_arg(rank)?;
        if paths.is_empty() {
            return Err(bad("paths: no .btf files given"));
        }
        let learned = detached(py, progress, |t| {
            btfgpu::basis::learn_files(&paths, &exclude, ranks, &mut |_, d, n| t.tick(d, n))
        })?
        .map_err(|e| lib_err(py, &e))?;
        for c in &learned.caps {
            let msg = format!(
                "channel {}: rank {} requested, the data support {}; the basis has rank {}",
                c.channel, c.requested, c.available, c.available
            );
            PyErr::warn(
                py,
                py.get_type::<pyo3::exceptions::PyUserWarning>().as_any(),
                &std::ffi::CString::new(msg).unwrap_or_default(),
                1,
            )?;
        }
        Ok(Self {
            inner: Arc::new(learned.basis),
        })
    }

    /// Reads a basis file (safetensors).
    #[staticmethod]
    fn open(py: Python<'_>, path: &Bound<'_, PyAny>) -> PyResult<Self> {
        let p = path_arg(path, "path")?;
        let basis = py.detach(|| Basis::load(&p)).map_err(|e| lib_err(py, &e))?;
        Ok(Self {
            inner: Arc::new(basis),
        })
    }

    /// Writes the basis file (safetensors, atomically).
    fn save(&self, py: Python<'_>, path: &Bound<'_, PyAny>) -> PyResult<()> {
        let p = path_arg(path, "path")?;
        let b = self.inner.clone();
        py.detach(|| b.save(&p)).map_err(|e| lib_err(py, &e))
    }

    #[getter]
    fn views<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        directions_out(py, &self.inner.views)
    }
    #[getter]
    fn lights<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        directions_out(py, &self.inner.lights)
    }
    /// Ranks of Y, U, V.
    #[getter]
    fn ranks(&self) -> Vec<usize> {
        self.inner.channels.iter().map(|c| c.rank()).collect()
    }
    /// Rows (views x lights).
    #[getter]
    fn rows(&self) -> usize {
        self.inner.rows()
    }
    /// The training materials' names.
    #[getter]
    fn materials(&self) -> Vec<String> {
        self.inner.materials.clone()
    }

    /// `U * Sigma` of a channel (0, 1, 2 or Y, U, V): `(rows, k)` float32 (columns
    /// orthogonal, of norms `sigma`).
    fn u<'py>(&self, py: Python<'py>, channel: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let ch = &self.inner.channels[basis_channel(channel)?];
        let (r, k) = (ch.u.nrows(), ch.u.ncols());
        let mut v = Vec::with_capacity(r * k);
        for i in 0..r {
            for j in 0..k {
                v.push(ch.u[(i, j)] as f32);
            }
        }
        Ok(PyArray1::from_vec(py, v).reshape([r, k])?.into_any())
    }

    /// Singular values of a channel, float64.
    fn sigma<'py>(
        &self,
        py: Python<'py>,
        channel: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let ch = &self.inner.channels[basis_channel(channel)?];
        Ok(PyArray1::from_vec(py, ch.sigma.clone()).into_any())
    }

    /// The class mean of a channel as `k` coefficients of `u(channel)` (float32), or None
    /// when the basis file has none.
    fn mean<'py>(
        &self,
        py: Python<'py>,
        channel: &Bound<'py, PyAny>,
    ) -> PyResult<Option<Bound<'py, PyAny>>> {
        let ch = &self.inner.channels[basis_channel(channel)?];
        Ok(ch
            .mean
            .as_ref()
            .map(|m| PyArray1::from_vec(py, m.iter().map(|&x| x as f32).collect()).into_any()))
    }

    fn __repr__(&self) -> String {
        format!(
            "Basis({} views x {} lights, ranks {:?}, {} materials)",
            self.inner.views.len(),
            self.inner.lights.len(),
            self.ranks(),
            self.inner.materials.len()
        )
    }
}

fn basis_channel(channel: &Bound<'_, PyAny>) -> PyResult<usize> {
    if let Ok(i) = channel.extract::<usize>() {
        if i < 3 {
            return Ok(i);
        }
        return Err(bad(format!("channel {i} is out of range (0, 1, 2)")));
    }
    match channel.extract::<String>().as_deref() {
        Ok("Y") => Ok(0),
        Ok("U") => Ok(1),
        Ok("V") => Ok(2),
        _ => Err(bad("channel: expected 0, 1, 2 or 'Y', 'U', 'V'")),
    }
}

// ---------------------------------------------------------------------------------------
// Capture

/// A capture: images with their view and light directions, from a folder or arrays.
#[pyclass(name = "Capture", module = "btfgpu", frozen)]
struct PyCapture {
    inner: Arc<Capture>,
}

#[pymethods]
impl PyCapture {
    /// Opens a capture folder (`manifest.json` + EXR images).
    #[staticmethod]
    fn open(py: Python<'_>, folder: &Bound<'_, PyAny>) -> PyResult<Self> {
        let p = path_arg(folder, "folder")?;
        let c = py
            .detach(|| Capture::open(&p))
            .map_err(|e| lib_err(py, &e))?;
        Ok(Self { inner: Arc::new(c) })
    }

    /// A capture from arrays that never touched disk: `images` a list of float32 arrays,
    /// `(h, w)` or `(h, w, 1)` for mono (luminance), `(h, w, 3)` for rgb; `views` and
    /// `lights` `(n, 2)` `(theta, phi)` radians in the sample frame; `kinds` a list of
    /// `"mono"`/`"rgb"` (None: from the shapes); `masks` None or a list of `(h, w)` bool
    /// arrays (True = valid) or None.
    #[staticmethod]
    #[pyo3(signature = (images, views, lights, kinds=None, masks=None))]
    fn from_arrays(
        py: Python<'_>,
        images: &Bound<'_, PyAny>,
        views: &Bound<'_, PyAny>,
        lights: &Bound<'_, PyAny>,
        kinds: Option<Vec<String>>,
        masks: Option<Vec<Option<Bound<'_, PyAny>>>>,
    ) -> PyResult<Self> {
        let list: Vec<Bound<'_, PyAny>> = images
            .extract()
            .map_err(|_| PyTypeError::new_err("images: expected a list of float32 arrays"))?;
        let n = list.len();
        if n == 0 {
            return Err(bad("images: no images"));
        }
        let views = directions_arg("views", views)?;
        let lights = directions_arg("lights", lights)?;
        for (what, len) in [("views", views.len()), ("lights", lights.len())] {
            if len != n {
                return Err(bad(format!("{what}: {len} directions for {n} images")));
            }
        }
        if let Some(k) = &kinds {
            if k.len() != n {
                return Err(bad(format!("kinds: {} kinds for {n} images", k.len())));
            }
        }
        if let Some(m) = &masks {
            if m.len() != n {
                return Err(bad(format!("masks: {} masks for {n} images", m.len())));
            }
        }
        let mut out = Vec::with_capacity(n);
        let mut size: Option<(usize, usize)> = None;
        for (i, obj) in list.iter().enumerate() {
            let what = format!("images[{i}]");
            let (data, shape) = f32_array(&what, obj)?;
            let (h, w, c) = match shape[..] {
                [h, w] => (h, w, 1),
                [h, w, c] if c == 1 || c == 3 => (h, w, c),
                _ => {
                    return Err(bad(format!(
                        "{what}: shape {shape:?}, expected (h, w), (h, w, 1) or (h, w, 3)"
                    )))
                }
            };
            let kind = match kinds.as_ref().map(|k| k[i].as_str()) {
                None => {
                    if c == 1 {
                        Kind::Mono
                    } else {
                        Kind::Rgb
                    }
                }
                Some("mono") => Kind::Mono,
                Some("rgb") => Kind::Rgb,
                Some(other) => {
                    return Err(bad(format!(
                        "kinds[{i}]: {other:?} is not \"mono\" or \"rgb\""
                    )))
                }
            };
            let want = kind.channel_names().len();
            if c != want {
                return Err(bad(format!(
                    "{what}: {c} channels, a {} image has {want}",
                    if want == 1 { "mono" } else { "rgb" }
                )));
            }
            match size {
                None => size = Some((w, h)),
                Some((w0, h0)) if (w0, h0) != (w, h) => {
                    return Err(bad(format!(
                        "{what}: {w}x{h} pixels, images[0] is {w0}x{h0}"
                    )))
                }
                _ => {}
            }
            let mask = match masks.as_ref().and_then(|m| m[i].as_ref()) {
                None => None,
                Some(m) => Some(mask_arg(&format!("masks[{i}]"), m, h, w)?),
            };
            for (idx, &v) in data.iter().enumerate() {
                let px = idx / c;
                if !v.is_finite() && mask.as_ref().is_none_or(|k: &Vec<bool>| k[px]) {
                    return Err(bad(format!(
                        "{what}: pixel (x {}, y {}) channel {} is not finite ({v}) and not masked out",
                        px % w,
                        px / w,
                        idx % c
                    )));
                }
            }
            for (dwhat, d) in [("views", views[i]), ("lights", lights[i])] {
                if !d.is_in_hemisphere() {
                    return Err(bad(format!(
                        "{dwhat}[{i}]: ({}, {}) is not in the upper hemisphere (theta in 0..=pi/2 radians)",
                        d.theta, d.phi
                    )));
                }
            }
            out.push(MemoryImage {
                kind,
                view: views[i],
                light: lights[i],
                image: Image {
                    width: w,
                    height: h,
                    channels: c,
                    data,
                },
                mask,
            });
        }
        let (w, h) = size.unwrap_or((0, 0));
        let cap = Capture::from_memory(Path::new("<arrays>"), w, h, out)
            .map_err(|e| lib_err_as(py, &e, true))?;
        Ok(Self {
            inner: Arc::new(cap),
        })
    }

    /// Writes the capture as a folder (manifest and float EXR images) that `open` and
    /// the command line read back to the same values.
    fn write(&self, py: Python<'_>, folder: &Bound<'_, PyAny>) -> PyResult<String> {
        let p = path_arg(folder, "folder")?;
        let c = self.inner.clone();
        let out = py
            .detach(|| c.write_folder(&p))
            .map_err(|e| lib_err(py, &e))?;
        Ok(out.display().to_string())
    }

    #[getter]
    fn width(&self) -> usize {
        self.inner.manifest.width
    }
    #[getter]
    fn height(&self) -> usize {
        self.inner.manifest.height
    }
    fn __len__(&self) -> usize {
        self.inner.len()
    }
    /// `(n, 2)` view directions, radians.
    #[getter]
    fn views<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let set = DirectionSet::new(self.inner.manifest.images.iter().map(|e| e.view).collect());
        directions_out(py, &set)
    }
    /// `(n, 2)` light directions, radians.
    #[getter]
    fn lights<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let set = DirectionSet::new(self.inner.manifest.images.iter().map(|e| e.light).collect());
        directions_out(py, &set)
    }
    /// `"mono"` or `"rgb"` per image.
    #[getter]
    fn kinds(&self) -> Vec<&'static str> {
        self.inner
            .manifest
            .images
            .iter()
            .map(|e| match e.kind {
                Kind::Mono => "mono",
                Kind::Rgb => "rgb",
            })
            .collect()
    }
    /// The folder (`<arrays>` for a capture from arrays).
    #[getter]
    fn folder(&self) -> String {
        self.inner.dir.display().to_string()
    }

    /// Image `i` as `(h, w, c)` float32 (c = 1 mono, 3 rgb) and its mask (`(h, w)` bool,
    /// or None).
    fn image<'py>(
        &self,
        py: Python<'py>,
        i: usize,
    ) -> PyResult<(Bound<'py, PyAny>, Option<Bound<'py, PyAny>>)> {
        let c = self.inner.clone();
        let img = py
            .detach(|| c.load(i))
            .map_err(|e| lib_err_as(py, &e, true))?;
        let (w, h) = (img.image.width, img.image.height);
        let mask = match img.mask {
            Some(m) => Some(PyArray1::from_vec(py, m).reshape([h, w])?.into_any()),
            None => None,
        };
        Ok((image_out(py, img.image)?, mask))
    }

    fn __repr__(&self) -> String {
        let m = &self.inner.manifest;
        format!(
            "Capture({}: {} images of {}x{})",
            self.inner.dir.display(),
            m.images.len(),
            m.width,
            m.height
        )
    }
}

fn mask_arg(what: &str, obj: &Bound<'_, PyAny>, h: usize, w: usize) -> PyResult<Vec<bool>> {
    let arr = obj.cast::<PyArrayDyn<bool>>().map_err(|_| {
        bad(format!(
            "{what}: expected a numpy bool array of shape ({h}, {w})"
        ))
    })?;
    if arr.shape() != [h, w] {
        return Err(bad(format!(
            "{what}: shape {:?}, expected ({h}, {w})",
            arr.shape()
        )));
    }
    if !arr.is_c_contiguous() {
        return Err(bad(format!(
            "{what}: the array is not C-contiguous (use numpy.ascontiguousarray)"
        )));
    }
    let ro = arr
        .try_readonly()
        .map_err(|e| bad(format!("{what}: {e}")))?;
    Ok(ro
        .as_slice()
        .map_err(|e| bad(format!("{what}: {e}")))?
        .to_vec())
}

// ---------------------------------------------------------------------------------------
// Reconstruction, fit, evaluation, synthetic data

/// `lam`: "auto", "auto-min", a number or (luminance, color); the CLI's `--lambda`.
fn lambda_arg(lam: &Bound<'_, PyAny>) -> PyResult<LambdaSetting> {
    if let Ok(s) = lam.extract::<String>() {
        let t = s.trim();
        if t.eq_ignore_ascii_case("auto") {
            return Ok(LambdaSetting::Auto(AutoLambda::default()));
        }
        if t.eq_ignore_ascii_case("auto-min") {
            return Ok(LambdaSetting::Auto(AutoLambda {
                minimum: true,
                ..AutoLambda::default()
            }));
        }
        return Err(bad(format!(
            "lam: {s:?} is not \"auto\", \"auto-min\", a number or (luminance, color)"
        )));
    }
    let (ly, lc) = if let Ok(l) = lam.extract::<f64>() {
        (l, l)
    } else if let Ok(p) = lam.extract::<(f64, f64)>() {
        p
    } else {
        return Err(bad(
            "lam: expected \"auto\", \"auto-min\", a number or (luminance, color)",
        ));
    };
    for v in [ly, lc] {
        if !v.is_finite() || v < 0.0 {
            return Err(bad(format!("lam: lambda must be finite and >= 0, got {v}")));
        }
        if v > btfgpu::limits::MAX_LAMBDA {
            return Err(bad(format!(
                "lam: lambda {v} is too large (at most {:e}: its square must stay finite)",
                btfgpu::limits::MAX_LAMBDA
            )));
        }
    }
    Ok(LambdaSetting::Given(Lambda {
        luminance: ly,
        color: lc,
    }))
}

fn sampling_arg(s: &str) -> PyResult<Interpolation> {
    match s {
        "nearest" => Ok(Interpolation::Nearest),
        "interpolated" | "barycentric" => Ok(Interpolation::Barycentric),
        "idw" => Ok(Interpolation::InverseDistance { k: 3 }),
        _ => Err(bad(format!(
            "sampling: {s:?} is not one of nearest, interpolated, idw"
        ))),
    }
}

fn backend_arg(s: &str) -> PyResult<Backend> {
    match s {
        "auto" => Ok(Backend::Auto),
        "gpu" => Ok(Backend::Gpu),
        "cpu" => Ok(Backend::Cpu),
        _ => Err(bad(format!("backend: {s:?} is not one of auto, gpu, cpu"))),
    }
}

/// Reconstructs a capture with a class basis, as `btfgpu reconstruct` does (the same
/// options and defaults), into a Btf in memory; returns `(btf, report)`.
#[pyfunction]
#[pyo3(signature = (basis, capture, lam=None, sampling="interpolated", backend="auto", confidence=false, precision="f16", weights="uniform", prior="zero", anchor=0.0, block_mib=256, progress=None))]
#[allow(clippy::too_many_arguments)]
fn reconstruct<'py>(
    py: Python<'py>,
    basis: &PyBasis,
    capture: &PyCapture,
    lam: Option<&Bound<'py, PyAny>>,
    sampling: &str,
    backend: &str,
    confidence: bool,
    precision: &str,
    weights: &str,
    prior: &str,
    anchor: f64,
    block_mib: u64,
    progress: Option<Py<PyAny>>,
) -> PyResult<(Btf, Bound<'py, PyAny>)> {
    let lambda = match lam {
        Some(l) => lambda_arg(l)?,
        None => LambdaSetting::Auto(AutoLambda::default()),
    };
    let scalar = match scalar_arg(precision)? {
        Scalar::F64 => return Err(bad("precision: \"f64\" is not offered (f16 or f32)")),
        s => s,
    };
    if !(0.0..1.0).contains(&anchor) {
        return Err(bad(format!(
            "anchor: the anchors' weight must lie in [0, 1), got {anchor}"
        )));
    }
    if !(1..=1 << 20).contains(&block_mib) {
        return Err(bad(format!("block_mib: {block_mib} is not in 1..=1048576")));
    }
    let options = Options {
        lambda,
        sampling: sampling_arg(sampling)?,
        backend: backend_arg(backend)?,
        scalar,
        confidence,
        tile: None,
        kernel: None,
        block_bytes: (block_mib as usize) << 20,
        weighting: Weighting::from_name(weights).ok_or_else(|| {
            bad(format!(
                "weights: {weights:?} is not one of uniform, luminance, luminance2"
            ))
        })?,
        prior: Prior::from_name(prior)
            .ok_or_else(|| bad(format!("prior: {prior:?} is not one of zero, mean")))?,
        anchor,
    };
    let (b, c) = (basis.inner.clone(), capture.inner.clone());
    let total = c.manifest.width * c.manifest.height;
    let rec = detached(py, progress, |t| {
        btfgpu::reconstruct::reconstruct_capture(&b, &c, &options, &mut |d| t.tick(d, total))
    })?
    .map_err(|e| lib_err(py, &e))?;
    // The factors as the file stores them (the library keeps them unrounded in memory),
    // so that the Btf equals itself written and read back, and the CLI's output.
    let mut rec = rec;
    for ch in &mut rec.btf.channels {
        let s = ch.scalar;
        for v in [&mut ch.u, &mut ch.sxv, &mut ch.sigma] {
            v.iter_mut().for_each(|x| *x = s.round(*x));
        }
    }
    let r = &rec.report;
    let d = PyDict::new(py);
    let lam = PyDict::new(py);
    lam.set_item("luminance", r.lambda.luminance)?;
    lam.set_item("color", r.lambda.color)?;
    d.set_item("lambda", lam)?;
    d.set_item(
        "lambda_choice",
        match &r.lambda_choice {
            Some(ch) => json_out(py, &to_json(ch)?)?,
            None => py.None().into_bound(py),
        },
    )?;
    let secs = PyDict::new(py);
    for (k, v) in &r.seconds {
        secs.set_item(k, v)?;
    }
    d.set_item("seconds", secs)?;
    d.set_item("backend", &r.backend)?;
    d.set_item("notice", r.notice.clone())?;
    d.set_item("warnings", r.warnings.clone())?;
    d.set_item("blocks", r.blocks)?;
    let flagged = PyList::empty(py);
    for f in &r.flagged {
        let x = PyDict::new(py);
        x.set_item("partial", f.partial)?;
        x.set_item("empty", f.empty)?;
        flagged.append(x)?;
    }
    d.set_item("flagged", flagged)?;
    let s = PyDict::new(py);
    s.set_item("rule", r.sampling.rule.name())?;
    s.set_item("y_samples", r.sampling.len(0))?;
    s.set_item("color_samples", r.sampling.len(1))?;
    s.set_item("max_distance_deg", r.sampling.max_distance_deg)?;
    d.set_item("sampling", s)?;
    d.set_item(
        "confidence",
        match &r.confidence {
            Some(cf) => json_out(py, &to_json(cf)?)?,
            None => py.None().into_bound(py),
        },
    )?;
    Ok((
        Btf {
            inner: Arc::new(rec.btf),
        },
        d.into_any(),
    ))
}

/// Fits every texel of a capture with the vendor-style Ward model (`btfgpu fit-ward`);
/// returns the maps as arrays.
#[pyfunction]
#[pyo3(signature = (capture, model="auto", alpha_min=btfgpu::fit::DEFAULT_ALPHA_MIN, progress=None))]
fn fit_ward<'py>(
    py: Python<'py>,
    capture: &PyCapture,
    model: &str,
    alpha_min: f64,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    use btfgpu::fit::{FitModel, FitOptions, ALPHA_MAX, ALPHA_MIN};
    let m = FitModel::from_name(model).ok_or_else(|| {
        bad(format!(
            "model: {model:?} is not one of ward, ward-no-normal, lambert, auto"
        ))
    })?;
    if !(ALPHA_MIN..=ALPHA_MAX).contains(&alpha_min) {
        return Err(bad(format!(
            "alpha_min: {alpha_min} is not in [{ALPHA_MIN}, {ALPHA_MAX}]"
        )));
    }
    let c = capture.inner.clone();
    let opts = FitOptions { alpha_min };
    let fit = detached(py, progress, |t| {
        btfgpu::fit::fit_capture_with(&c, m, &opts, &mut |d, n| t.tick(d, n))
    })?
    .map_err(|e| lib_err(py, &e))?;
    let (w, h) = (fit.width, fit.height);
    let d = PyDict::new(py);
    let plane = |f: &dyn Fn(&btfgpu::fit::WardParams) -> f32| -> Vec<f32> {
        fit.texels.iter().map(f).collect()
    };
    let vec3 = |f: &dyn Fn(&btfgpu::fit::WardParams) -> [f32; 3]| -> Vec<f32> {
        fit.texels.iter().flat_map(f).collect()
    };
    d.set_item(
        "diffuse",
        PyArray1::from_vec(py, vec3(&|p| p.diffuse)).reshape([h, w, 3])?,
    )?;
    d.set_item(
        "specular",
        PyArray1::from_vec(py, plane(&|p| p.specular)).reshape([h, w])?,
    )?;
    d.set_item(
        "alpha",
        PyArray1::from_vec(py, plane(&|p| p.alpha)).reshape([h, w])?,
    )?;
    d.set_item(
        "normal",
        PyArray1::from_vec(py, vec3(&|p| p.normal)).reshape([h, w, 3])?,
    )?;
    d.set_item(
        "rms",
        PyArray1::from_vec(py, fit.rms.clone()).reshape([h, w])?,
    )?;
    d.set_item("model", fit.model.name())?;
    d.set_item("empty_texels", fit.empty_texels)?;
    let sel = PyDict::new(py);
    sel.set_item("lambert", fit.selected[0])?;
    sel.set_item("ward-no-normal", fit.selected[1])?;
    sel.set_item("ward", fit.selected[2])?;
    d.set_item("selected", sel)?;
    d.set_item("median_rms", fit.median_rms())?;
    d.set_item("alpha_min", fit.alpha_min)?;
    Ok(d.into_any())
}

/// Writes `obj` to a temporary `.btf` when it is a Btf; the path otherwise.
fn subject_path(
    py: Python<'_>,
    obj: &Bound<'_, PyAny>,
    what: &str,
    dir: &mut Option<tempfile::TempDir>,
) -> PyResult<PathBuf> {
    if let Ok(b) = obj.cast::<Btf>() {
        if dir.is_none() {
            *dir = Some(tempfile::tempdir().map_err(|e| lib_err(py, &e))?);
        }
        let p = dir
            .as_ref()
            .map(|d| d.path().join(format!("{what}.btf")))
            .unwrap_or_default();
        let btf = b.get().inner.clone();
        py.detach(|| btf.write(&p)).map_err(|e| lib_err(py, &e))?;
        return Ok(p);
    }
    path_arg(obj, what)
}

/// Scores `candidate` against `reference` (`btfgpu eval --json`): each a path (`.btf`,
/// material JSON, Ward fit folder) or a Btf; `pairs` "all" or a count of seeded pairs.
#[pyfunction]
#[pyo3(signature = (reference, candidate, pairs=None, seed=1, basis=None, training=Vec::new(), progress=None))]
#[allow(clippy::too_many_arguments)]
fn evaluate<'py>(
    py: Python<'py>,
    reference: &Bound<'py, PyAny>,
    candidate: &Bound<'py, PyAny>,
    pairs: Option<&Bound<'py, PyAny>>,
    seed: u64,
    basis: Option<PathBuf>,
    training: Vec<PathBuf>,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    use btfgpu::eval::{EvalOptions, Pairs};
    let pairs = match pairs {
        None => Pairs::All,
        Some(p) => {
            if let Ok(s) = p.extract::<String>() {
                if s.trim().eq_ignore_ascii_case("all") {
                    Pairs::All
                } else {
                    return Err(bad(format!(
                        "pairs: expected \"all\" or a positive count, got {s:?}"
                    )));
                }
            } else {
                match p.extract::<usize>() {
                    Ok(count) if count > 0 => Pairs::Random { count, seed },
                    _ => return Err(bad("pairs: expected \"all\" or a positive count")),
                }
            }
        }
    };
    let mut tmp = None;
    let r = subject_path(py, reference, "reference", &mut tmp)?;
    let c = subject_path(py, candidate, "candidate", &mut tmp)?;
    let opts = EvalOptions {
        pairs,
        basis,
        training,
    };
    let report = detached(py, progress, |t| {
        btfgpu::eval::evaluate(&r, &c, &opts, &mut |d, n| t.tick(d, n))
    })?
    .map_err(|e| lib_err(py, &e))?;
    json_out(py, &to_json(&report)?)
}

/// Synthesizes a material class into folder `out` (`btfgpu synth`): `.btf` and `.json`
/// per material; returns the summary.
#[pyfunction]
#[pyo3(signature = (klass, out, count=1, size=(256, 256), directions="ubo2014", components=32, seed=1, precision="f16", progress=None))]
#[allow(clippy::too_many_arguments)]
fn synth<'py>(
    py: Python<'py>,
    klass: &str,
    out: PathBuf,
    count: usize,
    size: (usize, usize),
    directions: &str,
    components: usize,
    seed: u64,
    precision: &str,
    progress: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    use btfgpu::synth::{write_class, Class, ClassJob};
    let class = match klass {
        "leather" => Class::Leather,
        "fabric" => Class::Fabric,
        _ => {
            return Err(bad(format!(
                "klass: {klass:?} is not one of leather, fabric"
            )))
        }
    };
    for (what, v) in [("width", size.0), ("height", size.1)] {
        if v == 0 || v > 1 << 14 {
            return Err(bad(format!("size: {what} {v} is not in 1..=16384")));
        }
    }
    let scalar = scalar_arg(precision)?;
    let set = DirectionSet::by_name_or_file(directions).map_err(|e| lib_err_as(py, &e, true))?;
    let job = ClassJob {
        class,
        count,
        width: size.0,
        height: size.1,
        directions: set,
        components,
        seed,
        scalar,
        grid: None,
    };
    let s = detached(py, progress, |t| {
        write_class(&job, &out, &mut |d, n| t.tick(d, n))
    })?
    .map_err(|e| lib_err(py, &e))?;
    json_out(py, &to_json(&s)?)
}

/// Simulates a scanner's capture of a material (`btfgpu capture`): `material` a synth
/// JSON or a `.btf`; `device` tac7-45, tac7-30, a device JSON or dense:SET; shot noise
/// at `photons` when given. Returns the capture folder's path.
#[pyfunction]
#[pyo3(signature = (material, device, out, photons=None, seed=1, progress=None))]
fn simulate(
    py: Python<'_>,
    material: PathBuf,
    device: &str,
    out: PathBuf,
    photons: Option<f64>,
    seed: u64,
    progress: Option<Py<PyAny>>,
) -> PyResult<String> {
    use btfgpu::synth::simulate::{configurations, simulate_file, Noise};
    let configs = configurations(device).map_err(|e| lib_err_as(py, &e, true))?;
    let noise = match photons {
        None => Noise::None,
        Some(p) => Noise::shot(p, seed).map_err(|e| bad(format!("photons: {e}")))?,
    };
    let n = configs.len();
    let r = detached(py, progress, |t| {
        simulate_file(&material, &configs, noise, &out, &mut |d| t.tick(d, n))
    })?
    .map_err(|e| lib_err(py, &e))?;
    Ok(r.display().to_string())
}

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
    Ok(())
}
