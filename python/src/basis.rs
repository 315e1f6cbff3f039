//! `btfgpu.Basis`: a class or residual basis learned, read, written, and its matrices.

use btfgpu::basis::{Basis, Ranks};
use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use std::path::PathBuf;
use std::sync::Arc;

use crate::*;

/// A class basis: per channel (Y, U, V) `U * Sigma` (rows x k), the singular values and
/// optionally the class mean (as k coefficients of `U * Sigma`).
#[pyclass(name = "Basis", module = "btfgpu", frozen)]
pub(crate) struct PyBasis {
    pub(crate) inner: Arc<Basis>,
}

pub(crate) fn ranks_arg(rank: &Bound<'_, PyAny>) -> PyResult<Ranks> {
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

/// What both learners check first: the rank argument and a non-empty file list.
fn learn_args(paths: &[PathBuf], rank: &Bound<'_, PyAny>) -> PyResult<Ranks> {
    let ranks = ranks_arg(rank)?;
    if paths.is_empty() {
        return Err(bad("paths: no .btf files given"));
    }
    Ok(ranks)
}

impl PyBasis {
    /// A learned basis, each channel whose requested rank the data do not support a
    /// `UserWarning` (as `btfgpu basis` warns).
    fn from_learned(py: Python<'_>, learned: btfgpu::basis::Learned) -> PyResult<Self> {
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
        let ranks = learn_args(&paths, rank)?;
        let learned = detached(py, progress, |t| {
            btfgpu::basis::learn_files(&paths, &exclude, ranks, &mut |_, d, n| t.tick(d, n))
        })?
        .map_err(|e| lib_err(py, &e))?;
        Self::from_learned(py, learned)
    }

    /// Learns a residual basis (`btfgpu basis --residual`) for the carrier reconstruction:
    /// each file is captured in simulation by `device` (a preset or a device JSON file)
    /// with `photons` of shot noise (0: exact values) seeded by `seed`, its `carrier`
    /// (`"ward-lobe"` by default, `"linear-normals"` or `"ward-refined"`, normals over `(2 radius +
    /// 1)^2` texels) fitted to that capture, and the basis learned from the residuals.
    /// `reconstruct(prior="auto")` takes the carrier prior with it.
    #[staticmethod]
    #[pyo3(signature = (paths, rank, device="tac7-30".to_string(), photons=2000.0, seed=1, radius=btfgpu::residual::DEFAULT_RADIUS, carrier=btfgpu::residual::DEFAULT_CARRIER.to_string(), exclude=Vec::new(), progress=None))]
    #[allow(clippy::too_many_arguments)] // the keyword arguments of `basis --residual`
    fn learn_residual(
        py: Python<'_>,
        paths: Vec<PathBuf>,
        rank: &Bound<'_, PyAny>,
        device: String,
        photons: f64,
        seed: u64,
        radius: usize,
        carrier: String,
        exclude: Vec<String>,
        progress: Option<Py<PyAny>>,
    ) -> PyResult<Self> {
        let ranks = learn_args(&paths, rank)?;
        let spec = btfgpu::residual::ResidualSpec {
            carrier,
            radius,
            device,
            photons,
            seed,
            components: btfgpu::residual::learn::TRAINING_COMPONENTS,
        };
        spec.check()
            .map_err(|e| bad(format!("residual basis: {e}")))?;
        let learned = detached(py, progress, |t| {
            btfgpu::residual::learn::learn_residual_files(
                &paths,
                &exclude,
                spec,
                ranks,
                None,
                &mut |_, d, n| t.tick(d, n),
            )
        })?
        .map_err(|e| lib_err(py, &e))?;
        Self::from_learned(py, learned)
    }

    /// What a residual basis was learned with (a dict: carrier, radius, device, photons,
    /// seed, components); None for a class basis.
    #[getter]
    fn residual<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        let Some(r) = &self.inner.residual else {
            return Ok(None);
        };
        let d = pyo3::types::PyDict::new(py);
        d.set_item("carrier", &r.carrier)?;
        d.set_item("radius", r.radius)?;
        d.set_item("device", &r.device)?;
        d.set_item("photons", r.photons)?;
        d.set_item("seed", r.seed)?;
        d.set_item("components", r.components)?;
        Ok(Some(d.into_any()))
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

pub(crate) fn basis_channel(channel: &Bound<'_, PyAny>) -> PyResult<usize> {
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
