//! Error measures between BTFs, computed from their factors without forming the dense
//! matrices: for `A = Ua Va^T` and `B = Ub Vb^T` (per channel of color model 11),
//! `||A - B||^2 = tr(Ua^T Ua Va^T Va) + tr(Ub^T Ub Vb^T Vb) - 2 tr(Ua^T Ub Vb^T Va)`.
//!
//! Also the two reference points of a reconstruction: the error of the best the basis can
//! do (the BTF's orthogonal projection onto the basis) and of projecting nothing (the class
//! mean aBRDF at every texel).

pub mod image;

pub use image::{
    compare_images, compare_images_with, Appearance, ImageMetrics, MetricOptions, Pairs, Rendered,
};

use faer::{Mat, MatRef, Par};
use thiserror::Error;

use crate::basis::Basis;
use crate::directions::DirectionSet;
use crate::formats::dfmf::{Channel, FactorizedBtf};
use crate::solve::gram;

/// What `--basis` is for in an evaluation, as a residual basis's refusal names it.
const PROJECTION: &str = "the projection onto the basis (`eval --basis`, the oracle)";

/// Errors of the measures.
#[derive(Debug, Error)]
pub enum EvalError {
    /// The two BTFs do not have the same rows, texels, channels or directions.
    #[error("{0}")]
    Shape(String),
    /// An input `.btf` could not be read.
    #[error(transparent)]
    Dfmf(#[from] crate::formats::dfmf::DfmfError),
    /// The basis could not be read.
    #[error(transparent)]
    Basis(#[from] crate::basis::BasisError),
    /// A file's kind could not be told (it could not be opened).
    #[error(transparent)]
    Open(#[from] crate::output::OutputError),
    /// A material JSON could not be read.
    #[error(transparent)]
    Material(#[from] crate::synth::SynthError),
    /// A Ward fit folder could not be read.
    #[error(transparent)]
    Ward(#[from] crate::fit::FitError),
    /// A `.btf` image could not be decoded.
    #[error(transparent)]
    Decode(#[from] crate::formats::decode::DecodeError),
}

/// Relative Frobenius errors per channel of color model 11 (Y, U, V), with the two
/// reference points when asked for (both inputs `.btf` files on one direction set).
#[derive(Clone, Debug, serde::Serialize)]
pub struct FactorReport {
    /// Channel names.
    pub channels: Vec<String>,
    /// `||test - ref|| / ||ref||` per channel.
    pub test: Vec<f64>,
    /// The reference's projection onto the basis (the best the basis can do).
    pub projection: Option<Vec<f64>>,
    /// The training materials' mean aBRDF at every texel.
    pub class_mean: Option<Vec<f64>>,
}

/// What `eval` reports: image-space metrics, the oracle's with a basis, and the
/// factor-space measures when both inputs are `.btf` files.
#[derive(Clone, Debug, serde::Serialize)]
pub struct EvalReport {
    /// The ground truth.
    pub reference: String,
    /// What the reference is (`btf`, `material`, `ward`).
    pub reference_kind: &'static str,
    /// The candidate scored.
    pub candidate: String,
    /// What the candidate is.
    pub candidate_kind: &'static str,
    /// Image-space metrics of the candidate.
    pub image: ImageMetrics,
    /// Image-space metrics of the reference's projection onto the basis (`--basis`).
    pub oracle: Option<ImageMetrics>,
    /// Factor-space measures (both `.btf`).
    pub factor: Option<FactorReport>,
}

fn show(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:.4}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn show_image(f: &mut std::fmt::Formatter<'_>, name: &str, m: &ImageMetrics) -> std::fmt::Result {
    let psnr = m
        .psnr_db
        .map_or_else(|| "inf".to_string(), |p| format!("{p:.2}"));
    write!(
        f,
        "\n  {name:<24} rel RMSE {:.4}  RMSE {:.4e}  PSNR {psnr} dB  SSIM {:.4}  FLIP {} ({} pairs)",
        m.rel_rmse,
        m.rmse,
        m.ssim,
        m.flip.map_or_else(|| "-".to_string(), |x| format!("{x:.4}")),
        m.pairs
    )
}

impl std::fmt::Display for EvalReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "image space (linear RGB; PSNR, SSIM and FLIP of tone-mapped sRGB) against {} ({})",
            self.reference, self.reference_kind
        )?;
        show_image(f, &self.candidate, &self.image)?;
        if let Some(o) = &self.oracle {
            show_image(f, "projection onto basis", o)?;
        }
        write!(
            f,
            "\n  relative RMSE{} by view zenith x light zenith:",
            if self.image.flip.is_some() {
                " and FLIP"
            } else {
                ""
            }
        )?;
        for c in &self.image.by_zenith {
            write!(
                f,
                "\n    view {:>4.1}-{:<4.1} light {:>4.1}-{:<4.1}: {:.4}{} ({} pairs)",
                c.view_zenith[0],
                c.view_zenith[1],
                c.light_zenith[0],
                c.light_zenith[1],
                c.rel_rmse,
                c.flip
                    .map_or_else(String::new, |x| format!("  FLIP {x:.4}")),
                c.pairs
            )?;
        }
        if let Some(fr) = &self.factor {
            write!(
                f,
                "\nrelative Frobenius error per channel ({}) of the factors",
                fr.channels.join(", ")
            )?;
            write!(f, "\n  {:<24} {}", self.candidate, show(&fr.test))?;
            if let Some(p) = &fr.projection {
                write!(f, "\n  {:<24} {}", "projection onto basis", show(p))?;
            }
            if let Some(m) = &fr.class_mean {
                write!(f, "\n  {:<24} {}", "class mean", show(m))?;
            }
        }
        Ok(())
    }
}

/// A file that renders: a `.btf`, a synthetic material JSON or an SVBRDF fit.
pub enum Subject {
    /// A factorized BTF.
    Btf(Box<FactorizedBtf>),
    /// A synthetic material, rendered exactly.
    Material(crate::synth::Material),
    /// An SVBRDF fit (`btfgpu fit-ward`'s folder).
    Ward(crate::fit::WardFit),
}

impl Subject {
    /// Reads `path`, telling the kinds apart by content.
    pub fn load(path: &std::path::Path) -> Result<Self, EvalError> {
        Self::load_sized(path, None)
    }

    /// [`Subject::load`] for a reference that must have `size` texels (the candidate's):
    /// a material JSON of another size is refused from its description, before its
    /// tables are built (a large one takes minutes).
    pub fn load_sized(
        path: &std::path::Path,
        size: Option<(usize, usize)>,
    ) -> Result<Self, EvalError> {
        use crate::formats::{sniff, FileKind};
        match sniff(path)? {
            FileKind::Dfmf => Ok(Subject::Btf(Box::new(FactorizedBtf::read(path)?))),
            FileKind::Json => {
                let spec = crate::synth::MaterialSpec::load(path)?;
                if let Some((cw, ch)) = size.filter(|&s| s != (spec.width, spec.height)) {
                    return Err(EvalError::Shape(format!(
                        "{}: texel sizes differ: {} x {} (reference) vs {cw} x {ch} (candidate)",
                        path.display(),
                        spec.width,
                        spec.height
                    )));
                }
                Ok(Subject::Material(crate::synth::Material::new(spec)))
            }
            FileKind::Folder if !path.join(crate::fit::file::DESCRIPTION).exists() => {
                let what = if path.join(crate::capture::MANIFEST).exists() {
                    "a capture folder (its images are measurements, not a model to render at every direction)"
                } else {
                    "a folder without a Ward fit's description"
                };
                Err(EvalError::Shape(format!(
                    "{}: {what}; give a DFMF .btf, a btfgpu material JSON or a Ward fit folder (`btfgpu fit-ward`)",
                    path.display()
                )))
            }
            FileKind::Folder => Ok(Subject::Ward(crate::fit::WardFit::load(path)?)),
            _ => Err(EvalError::Shape(format!(
                "{}: not a DFMF .btf, a btfgpu material JSON or a Ward fit folder",
                path.display()
            ))),
        }
    }

    /// What it is.
    pub fn kind(&self) -> &'static str {
        match self {
            Subject::Btf(_) => "btf",
            Subject::Material(_) => "material",
            Subject::Ward(_) => "ward",
        }
    }

    /// As something that renders.
    pub fn appearance(&self) -> &dyn Appearance {
        match self {
            Subject::Btf(b) => b.as_ref(),
            Subject::Material(m) => m,
            Subject::Ward(w) => w,
        }
    }
}

/// Settings of [`evaluate`].
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// The view-light pairs.
    pub pairs: Pairs,
    /// A basis: also the oracle (the reference projected onto it).
    pub basis: Option<std::path::PathBuf>,
    /// Training materials: also the class mean (factor space).
    pub training: Vec<std::path::PathBuf>,
}

/// Scores `candidate` against `reference`: image-space metrics over the pairs of the
/// reference's direction sets (a material reference: the candidate's; neither has any:
/// UBO2014), the oracle with a basis, and the factor-space measures when both are `.btf`.
pub fn evaluate(
    reference: &std::path::Path,
    candidate: &std::path::Path,
    opts: &EvalOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<EvalReport, EvalError> {
    let t = Subject::load(candidate)?;
    let r = Subject::load_sized(reference, Some(t.appearance().size()))?;
    let named = |e: EvalError| {
        in_context(e, |m| {
            format!(
                "{} and {} cannot be compared: {m}",
                candidate.display(),
                reference.display()
            )
        })
    };
    // The basis, loaded where it is first needed and kept for the oracle.
    let mut loaded: Option<Basis> = None;
    let mut factor = None;
    if let (Subject::Btf(rb), Subject::Btf(tb)) = (&r, &t) {
        check(tb, rb).map_err(named)?;
        let errs = channel_errors(tb, rb)?;
        let norms: Vec<f64> = errs.iter().map(|e| e.1.max(1e-300)).collect();
        let rel = |v: &[f64]| -> Vec<f64> { v.iter().zip(&norms).map(|(e, n)| e / n).collect() };
        let projection = match &opts.basis {
            Some(b) => {
                let basis = loaded.insert(Basis::load_class(b, PROJECTION)?);
                Some(rel(
                    &projection_errors(basis, rb).map_err(|e| basis_named(e, b, reference))?
                ))
            }
            None => None,
        };
        let class_mean = if opts.training.is_empty() {
            None
        } else {
            let mats = opts
                .training
                .iter()
                .map(|p| FactorizedBtf::read(p))
                .collect::<Result<Vec<_>, _>>()?;
            Some(rel(&class_mean_errors(&mats, rb)?))
        };
        factor = Some(FactorReport {
            channels: rb.channel_names(),
            test: rel(&errs.iter().map(|e| e.0).collect::<Vec<_>>()),
            projection,
            class_mean,
        });
    }
    let sets = r
        .appearance()
        .directions()
        .or_else(|| t.appearance().directions())
        .map(|(v, l)| (v.clone(), l.clone()))
        .unwrap_or_else(|| (DirectionSet::ubo2014(), DirectionSet::ubo2014()));
    let image = compare_images(
        r.appearance(),
        t.appearance(),
        &sets.0,
        &sets.1,
        opts.pairs,
        progress,
    )
    .map_err(named)?;
    let oracle = match (&opts.basis, &r) {
        (Some(b), Subject::Btf(rb)) => {
            let basis = match loaded.take() {
                Some(basis) => basis,
                None => Basis::load_class(b, PROJECTION)?,
            };
            let p = projection(&basis, rb).map_err(|e| basis_named(e, b, reference))?;
            Some(compare_images(
                rb.as_ref(),
                &p,
                &sets.0,
                &sets.1,
                opts.pairs,
                &mut |_, _| {},
            )?)
        }
        (Some(_), _) => {
            return Err(EvalError::Shape(
                "--basis needs a .btf reference (the oracle projects its factors)".into(),
            ))
        }
        _ => None,
    };
    Ok(EvalReport {
        reference: reference.display().to_string(),
        reference_kind: r.kind(),
        candidate: candidate.display().to_string(),
        candidate_kind: t.kind(),
        image,
        oracle,
        factor,
    })
}

fn factors(ch: &Channel, rows: usize, texels: usize) -> (Mat<f64>, Mat<f64>) {
    let c = ch.components;
    (
        Mat::from_fn(rows, c, |i, k| ch.u[i * c + k]),
        Mat::from_fn(texels, c, |t, k| ch.sxv[t * c + k]),
    )
}

/// `tr(X Y)` for X: m x n, Y: n x m.
fn trace_of_product(x: &Mat<f64>, y: &Mat<f64>) -> f64 {
    let mut s = 0.0;
    for i in 0..x.nrows() {
        for j in 0..x.ncols() {
            s += x[(i, j)] * y[(j, i)];
        }
    }
    s
}

fn check(a: &FactorizedBtf, b: &FactorizedBtf) -> Result<(), EvalError> {
    if a.rows() != b.rows() || a.texels() != b.texels() || a.channels.len() != b.channels.len() {
        return Err(EvalError::Shape(format!(
            "shapes differ: {} rows x {} texels x {} channels vs {} x {} x {}",
            a.rows(),
            a.texels(),
            a.channels.len(),
            b.rows(),
            b.texels(),
            b.channels.len()
        )));
    }
    if a.color_model != b.color_model {
        return Err(EvalError::Shape(format!(
            "color models differ: {} vs {}",
            a.color_model, b.color_model
        )));
    }
    if a.channel_names() != b.channel_names() {
        return Err(EvalError::Shape(format!(
            "channel names differ: {:?} vs {:?}",
            a.channel_names(),
            b.channel_names()
        )));
    }
    same_directions((&a.views, &a.lights), (&b.views, &b.lights))
}

/// Refuses two (views, lights) direction sets that differ in length or in any entry
/// (directions stored as f32 radians: equal sets agree far below 1e-5 rad).
pub(crate) fn same_directions(
    a: (&DirectionSet, &DirectionSet),
    b: (&DirectionSet, &DirectionSet),
) -> Result<(), EvalError> {
    for (what, x, y) in [("view", a.0, b.0), ("light", a.1, b.1)] {
        if x.len() != y.len() {
            return Err(EvalError::Shape(format!(
                "{what} direction counts differ: {} vs {}",
                x.len(),
                y.len()
            )));
        }
        if let Some(i) = (0..x.len()).find(|&i| x.get(i).angle_to(y.get(i)) > 1e-5) {
            let (xt, xp) = x.get(i).to_degrees();
            let (yt, yp) = y.get(i).to_degrees();
            return Err(EvalError::Shape(format!(
                "{what} directions differ: {what} {i} is ({xt:.3}, {xp:.3}) degrees vs ({yt:.3}, {yp:.3})"
            )));
        }
    }
    Ok(())
}

/// Per channel: (||A - B||_F, ||B||_F), B the reference.
pub fn channel_errors(
    test: &FactorizedBtf,
    reference: &FactorizedBtf,
) -> Result<Vec<(f64, f64)>, EvalError> {
    check(test, reference)?;
    let (rows, texels) = (reference.rows(), reference.texels());
    Ok(test
        .channels
        .iter()
        .zip(&reference.channels)
        .map(|(ca, cb)| {
            let (ua, va) = factors(ca, rows, texels);
            let (ub, vb) = factors(cb, rows, texels);
            let aa = trace_of_product(
                &gram(ua.as_ref(), ua.as_ref()),
                &gram(va.as_ref(), va.as_ref()),
            );
            let bb = trace_of_product(
                &gram(ub.as_ref(), ub.as_ref()),
                &gram(vb.as_ref(), vb.as_ref()),
            );
            let ab = trace_of_product(
                &gram(ua.as_ref(), ub.as_ref()),
                &gram(vb.as_ref(), va.as_ref()),
            );
            ((aa + bb - 2.0 * ab).max(0.0).sqrt(), bb.max(0.0).sqrt())
        })
        .collect())
}

/// Per channel, per row (view-light pair): the RMS over texels of `A - B` in the color
/// model's encoded units (log Y, U/Y, V/Y), B the reference; exact from the factors
/// (`|a_r|^2 = u_r^T (V^T V) u_r` per row, no decoding).
pub fn row_errors(
    test: &FactorizedBtf,
    reference: &FactorizedBtf,
) -> Result<Vec<Vec<f64>>, EvalError> {
    check(test, reference)?;
    let (rows, texels) = (reference.rows(), reference.texels());
    Ok(test
        .channels
        .iter()
        .zip(&reference.channels)
        .map(|(ca, cb)| {
            let (ua, va) = factors(ca, rows, texels);
            let (ub, vb) = factors(cb, rows, texels);
            let (gaa, gbb, gab) = (
                gram(va.as_ref(), va.as_ref()),
                gram(vb.as_ref(), vb.as_ref()),
                gram(va.as_ref(), vb.as_ref()),
            );
            let quad = |x: MatRef<'_, f64>, g: &Mat<f64>, y: MatRef<'_, f64>, r: usize| {
                let mut s = 0.0;
                for i in 0..g.nrows() {
                    let mut t = 0.0;
                    for j in 0..g.ncols() {
                        t += g[(i, j)] * y[(r, j)];
                    }
                    s += x[(r, i)] * t;
                }
                s
            };
            (0..rows)
                .map(|r| {
                    let e = quad(ua.as_ref(), &gaa, ua.as_ref(), r)
                        + quad(ub.as_ref(), &gbb, ub.as_ref(), r)
                        - 2.0 * quad(ua.as_ref(), &gab, ub.as_ref(), r);
                    (e.max(0.0) / texels.max(1) as f64).sqrt()
                })
                .collect()
        })
        .collect())
}

/// A shape error between `--basis` and the reference, with both files named.
fn basis_named(e: EvalError, basis: &std::path::Path, reference: &std::path::Path) -> EvalError {
    in_context(e, |m| {
        format!(
            "the basis {} and the reference {} do not match: {m} (a basis learned on another direction set)",
            basis.display(),
            reference.display()
        )
    })
}

/// A shape error's message put in context (other errors unchanged).
fn in_context(e: EvalError, context: impl FnOnce(String) -> String) -> EvalError {
    match e {
        EvalError::Shape(m) => EvalError::Shape(context(m)),
        e => e,
    }
}

/// Per channel: ||B - P B||_F, P the orthogonal projector onto the basis's column space.
pub fn projection_errors(basis: &Basis, reference: &FactorizedBtf) -> Result<Vec<f64>, EvalError> {
    same_directions(
        (&basis.views, &basis.lights),
        (&reference.views, &reference.lights),
    )?;
    let (rows, texels) = (reference.rows(), reference.texels());
    Ok(basis
        .channels
        .iter()
        .zip(&reference.channels)
        .map(|(bc, cb)| {
            let q = bc.u.qr().compute_thin_Q();
            let (ub, vb) = factors(cb, rows, texels);
            let qtu = gram(q.as_ref(), ub.as_ref());
            let bb = trace_of_product(
                &gram(ub.as_ref(), ub.as_ref()),
                &gram(vb.as_ref(), vb.as_ref()),
            );
            let pp = trace_of_product(
                &gram(qtu.as_ref(), qtu.as_ref()),
                &gram(vb.as_ref(), vb.as_ref()),
            );
            (bb - pp).max(0.0).sqrt()
        })
        .collect())
}

/// The reference's orthogonal projection onto the basis, per channel of color model 11
/// (`Q Q^T A` with `Q` the basis's orthonormal columns), as a BTF: the best any
/// reconstruction with this basis can do (the oracle of image-space evaluation).
pub fn projection(basis: &Basis, reference: &FactorizedBtf) -> Result<FactorizedBtf, EvalError> {
    same_directions(
        (&basis.views, &basis.lights),
        (&reference.views, &reference.lights),
    )?;
    // The rows agree once the directions do.
    if reference.channels.len() != 3 {
        return Err(EvalError::Shape(format!(
            "the basis has {} rows, the BTF {} rows and {} channels",
            basis.rows(),
            reference.rows(),
            reference.channels.len()
        )));
    }
    let (rows, texels) = (reference.rows(), reference.texels());
    let channels = basis
        .channels
        .iter()
        .zip(&reference.channels)
        .map(|(bc, cb)| {
            let q = bc.u.qr().compute_thin_Q();
            let k = q.ncols();
            let (ub, vb) = factors(cb, rows, texels);
            let qtu = gram(q.as_ref(), ub.as_ref()); // k x C
            let mut sxv = Mat::<f64>::zeros(texels, k);
            faer::linalg::matmul::matmul(
                sxv.as_mut(),
                faer::Accum::Replace,
                vb.as_ref(),
                qtu.transpose(),
                1.0,
                Par::rayon(0),
            );
            Channel {
                scalar: crate::formats::Scalar::F64,
                components: k,
                sigma: vec![1.0; k],
                u: (0..rows * k).map(|i| q[(i / k, i % k)]).collect(),
                sxv: (0..texels * k).map(|i| sxv[(i / k, i % k)]).collect(),
            }
        })
        .collect();
    let mut out = FactorizedBtf::model11(
        &reference.views,
        &reference.lights,
        reference.width,
        reference.height,
        channels,
    );
    out.header.cosine_flag = reference.header.cosine_flag;
    Ok(out)
}

/// Per channel: the error of predicting every texel of `reference` by the mean aBRDF of
/// the training materials (mean over their texels).
pub fn class_mean_errors(
    training: &[FactorizedBtf],
    reference: &FactorizedBtf,
) -> Result<Vec<f64>, EvalError> {
    let (rows, texels) = (reference.rows(), reference.texels());
    let mut out = Vec::new();
    for c in 0..reference.channels.len() {
        let mut mean = vec![0.0; rows];
        let mut count = 0usize;
        for m in training {
            if m.rows() != rows || m.channels.len() != reference.channels.len() {
                return Err(EvalError::Shape(format!(
                    "a training material has {} rows and {} channels, the reference {} and {}",
                    m.rows(),
                    m.channels.len(),
                    rows,
                    reference.channels.len()
                )));
            }
            let ch = &m.channels[c];
            let k = ch.components;
            let mut vsum = vec![0.0; k];
            for row in ch.sxv.chunks_exact(k) {
                for (acc, &x) in vsum.iter_mut().zip(row) {
                    *acc += x;
                }
            }
            for (i, mi) in mean.iter_mut().enumerate() {
                *mi += (0..k).map(|j| ch.u[i * k + j] * vsum[j]).sum::<f64>();
            }
            count += m.texels();
        }
        for mi in &mut mean {
            *mi /= count.max(1) as f64;
        }
        // ||m 1^T - B||^2 = T ||m||^2 + ||B||^2 - 2 m^T U_b (V_b^T 1).
        let cb = &reference.channels[c];
        let k = cb.components;
        let (ub, vb) = factors(cb, rows, texels);
        let bb = trace_of_product(
            &gram(ub.as_ref(), ub.as_ref()),
            &gram(vb.as_ref(), vb.as_ref()),
        );
        let vsum: Vec<f64> = (0..k)
            .map(|j| (0..texels).map(|t| vb[(t, j)]).sum())
            .collect();
        let cross: f64 = (0..rows)
            .map(|i| mean[i] * (0..k).map(|j| ub[(i, j)] * vsum[j]).sum::<f64>())
            .sum();
        let mm: f64 = mean.iter().map(|x| x * x).sum();
        out.push((texels as f64 * mm + bb - 2.0 * cross).max(0.0).sqrt());
    }
    Ok(out)
}
