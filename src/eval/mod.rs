//! Error measures between BTFs, computed from their factors without forming the dense
//! matrices: for `A = Ua Va^T` and `B = Ub Vb^T` (per channel of color model 11),
//! `||A - B||^2 = tr(Ua^T Ua Va^T Va) + tr(Ub^T Ub Vb^T Vb) - 2 tr(Ua^T Ub Vb^T Va)`.
//!
//! Also the two reference points of a reconstruction: the error of the best the basis can
//! do (the BTF's orthogonal projection onto the basis) and of projecting nothing (the class
//! mean aBRDF at every texel).

pub mod image;

pub use image::{compare_images, Appearance, ImageMetrics, Pairs};

use faer::{Mat, MatRef, Par};
use thiserror::Error;

use crate::basis::Basis;
use crate::formats::dfmf::{Channel, FactorizedBtf};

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
}

/// Relative Frobenius errors per channel of color model 11 (Y, U, V), with the two
/// reference points when asked for.
#[derive(Clone, Debug, serde::Serialize)]
pub struct EvalReport {
    /// The ground truth.
    pub reference: String,
    /// The BTF scored.
    pub candidate: String,
    /// Channel names.
    pub channels: Vec<String>,
    /// `||test - ref|| / ||ref||` per channel.
    pub test: Vec<f64>,
    /// The reference's projection onto the basis (the best the basis can do).
    pub projection: Option<Vec<f64>>,
    /// The training materials' mean aBRDF at every texel.
    pub class_mean: Option<Vec<f64>>,
}

impl std::fmt::Display for EvalReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let show = |v: &[f64]| {
            v.iter()
                .map(|x| format!("{x:.4}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        write!(
            f,
            "relative Frobenius error per channel ({}) against {}",
            self.channels.join(", "),
            self.reference
        )?;
        write!(f, "\n  {:<24} {}", self.candidate, show(&self.test))?;
        if let Some(p) = &self.projection {
            write!(f, "\n  {:<24} {}", "projection onto basis", show(p))?;
        }
        if let Some(m) = &self.class_mean {
            write!(f, "\n  {:<24} {}", "class mean", show(m))?;
        }
        Ok(())
    }
}

/// Scores `candidate` against `reference` (both `.btf` files), optionally with the
/// projection onto a basis and the class mean of training materials as reference points.
pub fn evaluate(
    reference: &std::path::Path,
    candidate: &std::path::Path,
    basis: Option<&std::path::Path>,
    training: &[std::path::PathBuf],
) -> Result<EvalReport, EvalError> {
    let r = FactorizedBtf::read(reference)?;
    let t = FactorizedBtf::read(candidate)?;
    check(&t, &r).map_err(|e| {
        EvalError::Shape(format!(
            "{} and {} cannot be compared: {e}",
            candidate.display(),
            reference.display()
        ))
    })?;
    let errs = channel_errors(&t, &r)?;
    let norms: Vec<f64> = errs.iter().map(|e| e.1.max(1e-300)).collect();
    let rel = |v: &[f64]| -> Vec<f64> { v.iter().zip(&norms).map(|(e, n)| e / n).collect() };
    let projection = match basis {
        Some(b) => Some(rel(&projection_errors(&Basis::load(b)?, &r)?)),
        None => None,
    };
    let class_mean = if training.is_empty() {
        None
    } else {
        let mats = training
            .iter()
            .map(|p| FactorizedBtf::read(p))
            .collect::<Result<Vec<_>, _>>()?;
        Some(rel(&class_mean_errors(&mats, &r)?))
    };
    Ok(EvalReport {
        reference: reference.display().to_string(),
        candidate: candidate.display().to_string(),
        channels: r.channel_names(),
        test: rel(&errs.iter().map(|e| e.0).collect::<Vec<_>>()),
        projection,
        class_mean,
    })
}

fn factors(ch: &Channel, rows: usize, texels: usize) -> (Mat<f64>, Mat<f64>) {
    let c = ch.components;
    (
        Mat::from_fn(rows, c, |i, k| ch.u[i * c + k]),
        Mat::from_fn(texels, c, |t, k| ch.sxv[t * c + k]),
    )
}

fn gram(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Mat<f64> {
    let mut g = Mat::zeros(a.ncols(), b.ncols());
    faer::linalg::matmul::matmul(
        g.as_mut(),
        faer::Accum::Replace,
        a.transpose(),
        b,
        1.0,
        Par::rayon(0),
    );
    g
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
    // Directions stored as f32 radians: equal sets agree far below 1e-5 rad.
    for (what, x, y) in [
        ("view", &a.views, &b.views),
        ("light", &a.lights, &b.lights),
    ] {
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

/// Per channel: ||B - P B||_F, P the orthogonal projector onto the basis's column space.
pub fn projection_errors(basis: &Basis, reference: &FactorizedBtf) -> Result<Vec<f64>, EvalError> {
    if basis.rows() != reference.rows() {
        return Err(EvalError::Shape(format!(
            "basis has {} rows, BTF {}",
            basis.rows(),
            reference.rows()
        )));
    }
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
    if basis.rows() != reference.rows() || reference.channels.len() != 3 {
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
