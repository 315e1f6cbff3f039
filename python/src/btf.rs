//! `btfgpu.Btf`: a factorized BTF (Bonn DFMF) read, built from factors, decoded and written.

use btfgpu::directions::{DirectionSet, SamplingRule};
use btfgpu::formats::dfmf::{Channel, FactorizedBtf};
use btfgpu::formats::Scalar;
use numpy::PyArray1;
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use std::sync::Arc;

use crate::*;

/// A factorized BTF (Bonn DFMF): per channel `value(row, texel) = U[row] . SxV[texel]`,
/// `row = view * n_lights + light`, texels in image order (row 0 at the top).
#[pyclass(module = "btfgpu", frozen)]
pub(crate) struct Btf {
    pub(crate) inner: Arc<FactorizedBtf>,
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
                    btfgpu::formats::decode::decode_rgb_at(&btf, v, l, SamplingRule::Interpolated)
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
