//! Error measures between BTFs, computed from their factors without forming the dense
//! matrices: for `A = Ua Va^T` and `B = Ub Vb^T` (per channel of color model 11),
//! `||A - B||^2 = tr(Ua^T Ua Va^T Va) + tr(Ub^T Ub Vb^T Vb) - 2 tr(Ua^T Ub Vb^T Va)`.
//!
//! Also the two reference points of a reconstruction: the error of the best the basis can
//! do (the BTF's orthogonal projection onto the basis) and of projecting nothing (the class
//! mean aBRDF at every texel).

use faer::{Mat, MatRef, Par};
use thiserror::Error;

use crate::basis::Basis;
use crate::formats::dfmf::{Channel, FactorizedBtf};

/// Errors of the measures.
#[derive(Debug, Error)]
pub enum EvalError {
    /// The two BTFs do not have the same rows and texels.
    #[error("shapes differ: {0}")]
    Shape(String),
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
            "{} rows x {} texels x {} channels vs {} x {} x {}",
            a.rows(),
            a.texels(),
            a.channels.len(),
            b.rows(),
            b.texels(),
            b.channels.len()
        )));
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
