//! `btfgpu compress`: a dense capture made from known low-rank factors is recovered, and
//! with fewer components the error equals the discarded singular values.

mod common;

use btfgpu::capture::{Capture, DenseLayout};
use btfgpu::compress::{compress, CompressParams, RowSource};
use btfgpu::compress::{write_dense_from_btf, DenseSource};
use btfgpu::formats::dfmf::FactorizedBtf;
use btfgpu::formats::Scalar;
use common::*;
use faer::Mat;

/// The encoded dense matrices (one per channel) of a capture, read whole (test sizes only).
fn dense_channels(cap: &Capture) -> Vec<Mat<f64>> {
    let layout = DenseLayout::of(cap).unwrap();
    let mut src = DenseSource::new(cap, &layout);
    let mut out: Vec<Mat<f64>> = (0..3).map(|_| Mat::zeros(src.rows(), src.cols())).collect();
    let rows = src.rows();
    let mut views: Vec<_> = out.iter_mut().map(|m| m.as_mut()).collect();
    src.fill(0, rows, &mut views).unwrap();
    out
}

fn frobenius_error(a: &Mat<f64>, btf: &FactorizedBtf, ch: usize) -> f64 {
    let c = &btf.channels[ch];
    let mut e = 0.0;
    for i in 0..a.nrows() {
        for t in 0..a.ncols() {
            e += (a[(i, t)] - c.value(i, t)).powi(2);
        }
    }
    e.sqrt()
}

#[test]
fn recovers_a_low_rank_capture_through_the_cli() {
    let dir = scratch("compress-low-rank");
    let (views, lights) = (ubo_subset(12), ubo_subset(9));
    let truth = random_btf(&views, &lights, 6, 5, [5, 3, 4], Scalar::F64, 1);
    let cap = dir.join("dense");
    write_dense_from_btf(&truth, &cap, Scalar::F32, &mut |_| {}).unwrap();
    let out = dir.join("c.btf");
    btfgpu_ok(&[
        "compress",
        s(&cap),
        "--components",
        "5",
        "--precision",
        "f32",
        "--block-rows",
        "17",
        "--out",
        s(&out),
    ]);
    let btf = FactorizedBtf::read(&out).unwrap();
    assert_eq!(
        (btf.views.len(), btf.lights.len(), btf.width, btf.height),
        (12, 9, 6, 5)
    );
    assert_eq!(btf.color_model, 11);
    let mut worst = 0f64;
    for ch in 0..3 {
        for row in 0..btf.rows() {
            for t in 0..btf.texels() {
                let d = (btf.channels[ch].value(row, t) - truth.channels[ch].value(row, t)).abs();
                worst = worst.max(d);
            }
        }
    }
    assert!(worst < 1e-4, "largest channel error {worst}");
}

#[test]
fn truncation_error_equals_discarded_singular_values() {
    let dir = scratch("compress-truncation");
    let (views, lights) = (ubo_subset(10), ubo_subset(11));
    // Ranks 7 and 40: below and above the working rank (3 + 16) of the streaming SVD.
    let truth = random_btf(&views, &lights, 8, 7, [7, 40, 40], Scalar::F64, 2);
    let cap_dir = dir.join("dense");
    write_dense_from_btf(&truth, &cap_dir, Scalar::F32, &mut |_| {}).unwrap();
    let cap = Capture::open(&cap_dir).unwrap();
    let dense = dense_channels(&cap);
    let layout = DenseLayout::of(&cap).unwrap();
    let keep = 3;
    for oversample in [16, 0] {
        let params = CompressParams {
            components: keep,
            oversample,
            block_rows: 13,
            scalar: Scalar::F64,
            ..CompressParams::default()
        };
        let channels =
            compress(&mut DenseSource::new(&cap, &layout), &params, &mut |_| {}).unwrap();
        let btf = FactorizedBtf::model11(&views, &lights, 8, 7, channels);
        for (ch, a) in dense.iter().enumerate() {
            let sv = a.thin_svd().unwrap();
            let s = sv.S().column_vector();
            let tail: f64 = (keep..s.nrows()).map(|i| s[i] * s[i]).sum::<f64>().sqrt();
            let err = frobenius_error(a, &btf, ch);
            eprintln!(
                "oversample {oversample}, channel {ch}: error / discarded = {}",
                err / tail
            );
            // Exact while the data's rank fits the working rank; otherwise within a few
            // percent of optimal (streaming discards a little at every block).
            let rank = truth.channels[ch].components;
            let slack = if rank <= keep + oversample {
                1.0 + 1e-6
            } else {
                1.02
            };
            assert!(
                err <= tail * slack + 1e-9,
                "oversample {oversample}, channel {ch}: error {err} vs discarded {tail}"
            );
            // Nothing better than optimal is possible: the test would catch a wrong tail.
            assert!(err >= tail * (1.0 - 1e-6), "channel {ch}: {err} < {tail}");
            for k in 0..keep {
                let rel = (btf.channels[ch].sigma[k] - s[k]).abs() / s[k];
                assert!(
                    rel < 0.05,
                    "sigma {k}: {} vs {}",
                    btf.channels[ch].sigma[k],
                    s[k]
                );
            }
        }
    }
}
