//! `btfgpu.Capture`: a capture folder, or one built from arrays that never touched disk.

use btfgpu::capture::{Capture, Kind, MemoryImage};
use btfgpu::directions::DirectionSet;
use btfgpu::formats::image::Image;
use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use std::path::Path;
use std::sync::Arc;

use crate::*;

/// A capture: images with their view and light directions, from a folder or arrays.
#[pyclass(name = "Capture", module = "btfgpu", frozen)]
pub(crate) struct PyCapture {
    pub(crate) inner: Arc<Capture>,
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
                if !btfgpu::capture::in_hemisphere(d) {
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

pub(crate) fn mask_arg(
    what: &str,
    obj: &Bound<'_, PyAny>,
    h: usize,
    w: usize,
) -> PyResult<Vec<bool>> {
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
