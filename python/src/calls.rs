//! The pipeline's calls: `reconstruct`, `fit_ward`, `evaluate`, `synth`, `simulate`.

use btfgpu::directions::{DirectionSet, SamplingRule};
use btfgpu::formats::Scalar;
use btfgpu::reconstruct::{Backend, Options};
use btfgpu::solve::{AutoLambda, Lambda, LambdaSetting, Prior, Weighting};
use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::path::PathBuf;
use std::sync::Arc;

use crate::*;

/// `lam`: "auto", "auto-min", "auto-1se", a number or (luminance, color); the CLI's
/// `--lambda`.
pub(crate) fn lambda_arg(lam: &Bound<'_, PyAny>) -> PyResult<LambdaSetting> {
    if let Ok(s) = lam.extract::<String>() {
        if let Some(a) = AutoLambda::from_name(&s) {
            return Ok(LambdaSetting::Auto(a));
        }
        return Err(bad(format!(
            "lam: {s:?} is not \"auto\", \"auto-min\", \"auto-1se\", a number or (luminance, color)"
        )));
    }
    let (ly, lc) = if let Ok(l) = lam.extract::<f64>() {
        (l, l)
    } else if let Ok(p) = lam.extract::<(f64, f64)>() {
        p
    } else {
        return Err(bad(
            "lam: expected \"auto\", \"auto-min\", \"auto-1se\", a number or (luminance, color)",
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

pub(crate) fn sampling_arg(s: &str) -> PyResult<SamplingRule> {
    match s {
        "nearest" => Ok(SamplingRule::Nearest),
        "interpolated" | "barycentric" => Ok(SamplingRule::Interpolated),
        "idw" => Ok(SamplingRule::InverseDistance { k: 3 }),
        _ => Err(bad(format!(
            "sampling: {s:?} is not one of nearest, interpolated, idw"
        ))),
    }
}

pub(crate) fn backend_arg(s: &str) -> PyResult<Backend> {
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
#[pyo3(signature = (basis, capture, lam=None, sampling="interpolated", backend="auto", confidence=false, precision="f16", weights="uniform", prior="auto", anchor=0.0, free_normals=btfgpu::residual::DEFAULT_NORMAL_BLEND.weight, block_mib=256, progress=None))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn reconstruct<'py>(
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
    free_normals: f64,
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
    let normal_blend = btfgpu::residual::NormalBlend {
        weight: free_normals,
        ..btfgpu::residual::DEFAULT_NORMAL_BLEND
    };
    normal_blend
        .check()
        .map_err(|e| bad(format!("free_normals: {e}")))?;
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
        prior: match prior {
            "auto" if basis.inner.residual.is_some() => Prior::Carrier,
            "auto" => Prior::Zero,
            _ => Prior::from_name(prior).ok_or_else(|| {
                bad(format!(
                    "prior: {prior:?} is not one of auto, zero, mean, carrier"
                ))
            })?,
        },
        anchor,
        carrier_rank: btfgpu::residual::DEFAULT_CARRIER_RANK,
        normal_blend,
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
    s.set_item("prior", r.sampling.prior.name())?;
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
pub(crate) fn fit_ward<'py>(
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
pub(crate) fn subject_path(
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
pub(crate) fn evaluate<'py>(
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
pub(crate) fn synth<'py>(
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
pub(crate) fn simulate(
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
