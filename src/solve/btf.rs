//! Building the output BTF from the solved coefficients: the DFMF factors of color model
//! 11 with the basis as `U` and the coefficients as `SxV`.

use super::*;

/// The reconstructed BTF: the basis as the left factor and the coefficients as `SxV`,
/// color model 11, the basis's directions.
pub fn to_btf(
    basis: &Basis,
    width: usize,
    height: usize,
    coef: &[Coefficients; 3],
    scalar: crate::formats::Scalar,
) -> crate::formats::dfmf::FactorizedBtf {
    btf_of(basis, width, height, Some(coef), scalar)
}

/// The reconstructed BTF's layout without its factors (empty `U` and `SxV`), for
/// [`crate::formats::dfmf::StreamWriter::create_with_u`] with the basis's `U`.
pub(crate) fn btf_skeleton(
    basis: &Basis,
    width: usize,
    height: usize,
    scalar: crate::formats::Scalar,
) -> crate::formats::dfmf::FactorizedBtf {
    btf_of(basis, width, height, None, scalar)
}

fn btf_of(
    basis: &Basis,
    width: usize,
    height: usize,
    coef: Option<&[Coefficients; 3]>,
    scalar: crate::formats::Scalar,
) -> crate::formats::dfmf::FactorizedBtf {
    use rayon::prelude::*;
    let channels = (0..3)
        .into_par_iter()
        .map(|c| {
            let bc = &basis.channels[c];
            let k = bc.u.ncols();
            let Some(co) = coef.map(|co| &co[c]) else {
                return crate::formats::dfmf::Channel {
                    scalar,
                    components: k,
                    sigma: bc.sigma.clone(),
                    u: Vec::new(),
                    sxv: Vec::new(),
                };
            };
            let texels = co.ncols();
            let u = crate::layout::row_major_of(bc.u.as_ref(), |x| x);
            let mut sxv = vec![0.0; texels * k];
            sxv.par_chunks_mut(k.max(1))
                .enumerate()
                .for_each(|(t, dst)| {
                    let col = co.col(t);
                    for (d, &x) in dst.iter_mut().zip(col.iter()) {
                        *d = x as f64;
                    }
                });
            crate::formats::dfmf::Channel {
                scalar,
                components: k,
                sigma: bc.sigma.clone(),
                u,
                sxv,
            }
        })
        .collect();
    crate::formats::dfmf::FactorizedBtf::model11(
        &basis.views,
        &basis.lights,
        width,
        height,
        channels,
    )
}
