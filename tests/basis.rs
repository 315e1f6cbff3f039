//! The class basis: the merged basis equals the SVD of the explicit dense class matrix,
//! leave-one-out, rank caps, the file format, and bad input.

mod common;

use btfgpu::basis::{Basis, BasisLearner, Ranks};
use btfgpu::formats::dfmf::FactorizedBtf;
use btfgpu::formats::Scalar;
use common::*;
use faer::{Mat, Par};

/// The dense matrix of one channel (rows x texels).
fn dense(btf: &FactorizedBtf, ch: usize) -> Mat<f64> {
    Mat::from_fn(btf.rows(), btf.texels(), |i, t| {
        btf.channels[ch].value(i, t)
    })
}

fn materials(n: usize, texels: (usize, usize), comps: [usize; 3], seed: u64) -> Vec<FactorizedBtf> {
    let (views, lights) = (ubo_subset(5), ubo_subset(4));
    (0..n)
        .map(|i| {
            random_btf(
                &views,
                &lights,
                texels.0,
                texels.1,
                comps,
                Scalar::F64,
                seed + i as u64,
            )
        })
        .collect()
}

#[test]
fn merged_basis_equals_svd_of_the_dense_class_matrix() {
    // 3 materials of ranks 4/3/3 over 20 rows: the class has rank 12 (Y) and 9 (U, V);
    // then materials of 2 texels, fewer than their components (rank 2 each, class rank 6).
    for (texels, seed) in [((6, 5), 10), ((2, 1), 20)] {
        merged_basis_case(&materials(3, texels, [4, 3, 3], seed));
    }
}

fn merged_basis_case(mats: &[FactorizedBtf]) {
    let ranks = Ranks([5, 4, 4]);
    let basis = Basis::learn(mats, ranks).unwrap();
    for ch in 0..3 {
        let blocks: Vec<Mat<f64>> = mats.iter().map(|m| dense(m, ch)).collect();
        let rows = blocks[0].nrows();
        let cols: usize = blocks.iter().map(|b| b.ncols()).sum();
        let mut d = Mat::<f64>::zeros(rows, cols);
        let mut at = 0;
        for b in &blocks {
            d.as_mut().subcols_mut(at, b.ncols()).copy_from(b);
            at += b.ncols();
        }
        let svd = d.thin_svd().unwrap();
        let s = svd.S().column_vector();
        let k = ranks.0[ch];
        let bc = &basis.channels[ch];
        assert_eq!(bc.rank(), k);
        for j in 0..k {
            let rel = (bc.sigma[j] - s[j]).abs() / s[j];
            assert!(
                rel < 1e-9,
                "channel {ch} sigma {j}: {} vs {} ({rel:e})",
                bc.sigma[j],
                s[j]
            );
        }
        // Orthonormal basis of ours: U / sigma.
        let ub = Mat::<f64>::from_fn(rows, k, |i, j| bc.u[(i, j)] / bc.sigma[j]);
        let ud = svd.U().subcols(0, k).to_owned();
        // sin of the largest principal angle = ||(I - Ud Ud^T) Ub||_2.
        let resid = &ub - &ud * (ud.transpose() * &ub);
        let sin_max = resid.thin_svd().unwrap().S().column_vector()[0];
        assert!(sin_max < 1e-8, "channel {ch}: principal angle {sin_max:e}");
        // Truncation error equals the discarded singular values.
        let proj = &ub * (ub.transpose() * &d);
        let err = (&d - &proj).norm_l2();
        let tail: f64 = (k..s.nrows()).map(|i| s[i] * s[i]).sum::<f64>().sqrt();
        assert!(
            (err - tail).abs() <= 1e-9 * tail.max(1e-300),
            "channel {ch}: {err} vs {tail}"
        );
    }
}

/// The class mean the basis stores is the mean over every training texel of its
/// least-squares coefficients in the basis (solved here texel by texel from the dense
/// matrices, materials of different sizes weighing by their texels), and it survives the
/// file; a basis without one loads as such.
#[test]
fn class_mean_is_the_training_texels_mean_coefficients() {
    let dir = scratch("basis-mean");
    let mut mats = materials(2, (6, 5), [4, 3, 3], 30);
    mats.extend(materials(1, (3, 2), [4, 3, 3], 40));
    let basis = Basis::learn(&mats, Ranks([6, 5, 5])).unwrap();
    let total: usize = mats.iter().map(|m| m.texels()).sum();
    for ch in 0..3 {
        let bc = &basis.channels[ch];
        let mean = bc.mean.as_ref().expect("a learned basis has a mean");
        assert_eq!(mean.len(), bc.rank());
        // Least squares per texel: (U^T U) c = U^T x.
        let gram = bc.u.transpose() * &bc.u;
        let llt = gram.llt(faer::Side::Lower).unwrap();
        let mut want = vec![0.0; bc.rank()];
        for m in &mats {
            let x = dense(m, ch);
            let coef = faer::linalg::solvers::Solve::solve(&llt, bc.u.transpose() * &x);
            for t in 0..x.ncols() {
                for (j, w) in want.iter_mut().enumerate() {
                    *w += coef[(j, t)] / total as f64;
                }
            }
        }
        let scale = want.iter().fold(0.0f64, |a, &x| a.max(x.abs()));
        for j in 0..bc.rank() {
            assert!(
                (mean[j] - want[j]).abs() <= 1e-9 * scale,
                "channel {ch} coefficient {j}: {} vs {}",
                mean[j],
                want[j]
            );
        }
    }
    let path = dir.join("m.basis");
    basis.save(&path).unwrap();
    let back = Basis::load(&path).unwrap();
    for ch in 0..3 {
        assert_eq!(back.channels[ch].mean, basis.channels[ch].mean);
    }
    let mut old = basis.clone();
    for c in &mut old.channels {
        c.mean = None;
    }
    old.save(&path).unwrap();
    assert!(Basis::load(&path)
        .unwrap()
        .channels
        .iter()
        .all(|c| c.mean.is_none()));
}

#[test]
fn file_round_trip_and_rank_cap() {
    let dir = scratch("basis-file");
    let mats = materials(2, (4, 3), [3, 2, 2], 20);
    let mut learner = BasisLearner::new(Par::Seq);
    learner.add("leather01", &mats[0]).unwrap();
    learner.add("leather02", &mats[1]).unwrap();
    let (basis, caps) = learner.finish(Ranks([512, 4, 4])).unwrap();
    // 2 materials x 3 (Y) or 2 (U, V) components, sharing the constant first column of U:
    // ranks 5 and 3.
    assert_eq!(caps.len(), 3, "{caps:?}");
    assert_eq!(
        (caps[0].channel, caps[0].requested, caps[0].available),
        ("Y", 512, 5)
    );
    assert_eq!(
        (caps[2].channel, caps[2].requested, caps[2].available),
        ("V", 4, 3)
    );
    assert_eq!(basis.channels[0].rank(), 5);
    assert_eq!(basis.channels[1].rank(), 3);
    let path = dir.join("class.basis");
    basis.save(&path).unwrap();
    let back = Basis::load(&path).unwrap();
    assert_eq!(back.materials, vec!["leather01", "leather02"]);
    assert_eq!(back.views, basis.views);
    for (a, b) in back.channels.iter().zip(&basis.channels) {
        assert_eq!(a.sigma, b.sigma);
        for i in 0..a.u.nrows() {
            for j in 0..a.u.ncols() {
                assert_eq!(a.u[(i, j)], b.u[(i, j)] as f32 as f64);
            }
        }
    }
}

#[test]
fn cli_leave_one_out_info_and_rank_warning() {
    let dir = scratch("basis-cli");
    let mats = materials(3, (4, 3), [3, 2, 2], 30);
    let mut paths = Vec::new();
    for (i, m) in mats.iter().enumerate() {
        let p = dir.join(format!("leather0{}.btf", i + 1));
        m.write(&p).unwrap();
        paths.push(p);
    }
    let all = dir.join("all.basis");
    let out = btfgpu(&[
        "basis",
        "--out",
        s(&all),
        s(&paths[0]),
        s(&paths[1]),
        s(&paths[2]),
        "--exclude",
        "leather02",
        "--rank",
        "4,2",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let pair = dir.join("pair.basis");
    btfgpu_ok(&[
        "basis",
        "--out",
        s(&pair),
        s(&paths[0]),
        s(&paths[2]),
        "--rank",
        "4,2",
    ]);
    let (a, b) = (Basis::load(&all).unwrap(), Basis::load(&pair).unwrap());
    assert_eq!(a, b, "--exclude must equal learning without the file");
    assert_eq!(a.materials, vec!["leather01", "leather03"]);
    // Rank above what 2 materials support (5, see above): capped, with a warning.
    let capped = dir.join("capped.basis");
    let out = btfgpu(&["basis", "--out", s(&capped), s(&paths[0]), s(&paths[2])]);
    assert!(out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("warning: channel Y: rank 512 requested, the data support 5"),
        "{err}"
    );
    let json = btfgpu_ok(&["info", s(&capped), "--json"]);
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["channels"][0]["rank"], 5);
    assert_eq!(v["views"], 5);
    assert_eq!(v["materials"][1], "leather03");
    assert!(btfgpu_ok(&["info", s(&capped)]).contains("rank 5"));
}

#[test]
fn bad_inputs_write_no_basis() {
    let dir = scratch("basis-bad");
    let mats = materials(2, (4, 3), [3, 2, 2], 40);
    let good = dir.join("good.btf");
    mats[0].write(&good).unwrap();
    let out = dir.join("class.basis");

    // Other directions.
    let other = random_btf(
        &ubo_subset(6),
        &ubo_subset(4),
        4,
        3,
        [2, 2, 2],
        Scalar::F32,
        1,
    );
    let p = dir.join("otherdirs.btf");
    other.write(&p).unwrap();
    btfgpu_fails(
        &["basis", "--out", s(&out), s(&good), s(&p)],
        &["otherdirs", "view directions differ", "6 vs 5"],
    );
    let mut shifted = mats[1].clone();
    let mut l = shifted.lights.as_slice().to_vec();
    l[2].phi += 1e-3;
    shifted.lights = btfgpu::directions::DirectionSet::new(l);
    let p = dir.join("shifted.btf");
    shifted.write(&p).unwrap();
    btfgpu_fails(
        &["basis", "--out", s(&out), s(&good), s(&p)],
        &["shifted", "light directions differ", "direction 2"],
    );

    // Color model 0.
    let mut m0 = mats[1].clone();
    m0.color_model = 0;
    let p = dir.join("model0.btf");
    m0.write(&p).unwrap();
    btfgpu_fails(
        &["basis", "--out", s(&out), s(&good), s(&p)],
        &["model0", "color model 0"],
    );

    // A corrupt file in the list.
    let bytes = std::fs::read(&good).unwrap();
    let p = dir.join("corrupt.btf");
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    btfgpu_fails(
        &["basis", "--out", s(&out), s(&good), s(&p)],
        &["corrupt.btf", "truncated"],
    );

    btfgpu_fails(
        &["basis", "--out", s(&out), s(&good), "--exclude", "nope"],
        &["--exclude nope"],
    );
    btfgpu_fails(&["info", s(&p.with_extension("basis"))], &["corrupt.basis"]);
    assert!(!out.exists());
    assert!(files_in(&dir).iter().all(|f| !f.contains("partial")));
}

#[test]
fn factor_error_measures_equal_dense_computation() {
    use btfgpu::eval::{channel_errors, class_mean_errors, projection_errors};
    let mats = materials(3, (5, 4), [3, 2, 2], 60);
    let basis = Basis::learn(&mats[..2], Ranks([3, 2, 2])).unwrap();
    let (a, b) = (&mats[0], &mats[2]);
    let errs = channel_errors(a, b).unwrap();
    let proj = projection_errors(&basis, b).unwrap();
    let mean = class_mean_errors(&mats[..2], b).unwrap();
    for c in 0..3 {
        let (da, db) = (dense(a, c), dense(b, c));
        assert!(((&da - &db).norm_l2() - errs[c].0).abs() < 1e-9 * db.norm_l2());
        assert!((db.norm_l2() - errs[c].1).abs() < 1e-9 * db.norm_l2());
        let q = basis.channels[c].u.qr().compute_thin_Q();
        let p = &db - &q * (q.transpose() * &db);
        assert!(
            (p.norm_l2() - proj[c]).abs() < 1e-6 * db.norm_l2(),
            "{} vs {}",
            p.norm_l2(),
            proj[c]
        );
        let rows = db.nrows();
        let mut m = vec![0.0; rows];
        for t in &mats[..2] {
            let d = dense(t, c);
            for i in 0..rows {
                m[i] += (0..d.ncols()).map(|j| d[(i, j)]).sum::<f64>();
            }
        }
        let count: usize = mats[..2].iter().map(|t| t.texels()).sum();
        let pred = Mat::<f64>::from_fn(rows, db.ncols(), |i, _| m[i] / count as f64);
        assert!(((&pred - &db).norm_l2() - mean[c]).abs() < 1e-9 * db.norm_l2());
    }
}

#[test]
fn partials_merged_equal_the_one_shot_basis() {
    let dir = scratch("basis-partial");
    let mats = materials(4, (5, 4), [4, 3, 3], 41);
    let mut paths = Vec::new();
    for (i, m) in mats.iter().enumerate() {
        let p = dir.join(format!("m{}.btf", i + 1));
        m.write(&p).unwrap();
        paths.push(p);
    }
    let one = dir.join("one.basis");
    btfgpu_ok(&[
        "basis",
        "--out",
        s(&one),
        s(&paths[0]),
        s(&paths[1]),
        s(&paths[2]),
        s(&paths[3]),
        "--rank",
        "6,4",
    ]);
    // One partial of one material, one of two, one of one: separate processes.
    let parts = [dir.join("a.part"), dir.join("b.part"), dir.join("c.part")];
    btfgpu_ok(&["basis", "--partial", "--out", s(&parts[0]), s(&paths[0])]);
    btfgpu_ok(&[
        "basis",
        "--partial",
        "--out",
        s(&parts[1]),
        s(&paths[1]),
        s(&paths[2]),
    ]);
    btfgpu_ok(&["basis", "--partial", "--out", s(&parts[2]), s(&paths[3])]);
    let merged = dir.join("merged.basis");
    btfgpu_ok(&[
        "basis",
        "--out",
        s(&merged),
        "--merge",
        s(&parts[0]),
        s(&parts[1]),
        s(&parts[2]),
        "--rank",
        "6,4",
    ]);
    let (a, b) = (Basis::load(&one).unwrap(), Basis::load(&merged).unwrap());
    assert!(
        a.channels.iter().all(|c| c.mean.is_some()),
        "a learned basis stores its class mean"
    );
    assert_eq!(a, b, "merged partials differ from the one-shot basis");
    // Principal angles between the spaces, for the record: the merge is exact.
    for c in 0..3 {
        let (ua, ub) = (&a.channels[c].u, &b.channels[c].u);
        let qa = ua.qr().compute_thin_Q();
        let qb = ub.qr().compute_thin_Q();
        // sin of the largest principal angle: |(I - Qa Qa^T) Qb|_2 (acos of the cosines
        // would lose half the digits near 0).
        let r = &qb - &qa * (qa.transpose() * &qb);
        let s = r.singular_values().unwrap();
        let sin = s.iter().copied().fold(0.0, f64::max);
        assert!(
            sin < 1e-8,
            "channel {c}: sin of the largest principal angle {sin:e}"
        );
    }
    // Refusals: a full basis is not a partial, a partial twice, --exclude with --merge.
    let out = dir.join("bad.basis");
    btfgpu_fails(
        &["basis", "--out", s(&out), "--merge", s(&one)],
        &["one.basis", "not a partial basis"],
    );
    btfgpu_fails(
        &[
            "basis",
            "--out",
            s(&out),
            "--merge",
            s(&parts[0]),
            s(&parts[0]),
        ],
        &["a.part", "already in the basis"],
    );
    btfgpu_fails(
        &[
            "basis",
            "--out",
            s(&out),
            "--merge",
            s(&parts[0]),
            "--exclude",
            "m1",
        ],
        &["--exclude"],
    );
    assert!(!out.exists());
    // Issue 19, class 6: a partial whose values are damaged (1e300, whose squares
    // overflow in the merge) names the file and the tensor instead of failing in an SVD.
    let bytes = std::fs::read(&parts[0]).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let (key, t) = header
        .as_object()
        .unwrap()
        .iter()
        .find(|(k, t)| k.starts_with("U") && t["dtype"] == "F64")
        .expect("an f64 factor tensor");
    let at = 8 + n + t["data_offsets"][0].as_u64().unwrap() as usize;
    let mut damaged = bytes.clone();
    damaged[at..at + 8].copy_from_slice(&1e300f64.to_le_bytes());
    let bad_part = dir.join("damaged.part");
    std::fs::write(&bad_part, damaged).unwrap();
    btfgpu_fails(
        &[
            "basis",
            "--out",
            s(&out),
            "--merge",
            s(&bad_part),
            s(&parts[2]),
        ],
        &["damaged.part", key.as_str(), "beyond 1e100"],
    );
    assert!(!out.exists());
    // Second round: every value of the luminance factor just under the reader's bound (9e99)
    // passes the reader, but the merge overflows; the merged basis is refused, not written
    // for `reconstruct` to refuse later.
    let t = &header["Y.0"];
    let at = 8 + n + t["data_offsets"][0].as_u64().unwrap() as usize;
    let len =
        (t["data_offsets"][1].as_u64().unwrap() - t["data_offsets"][0].as_u64().unwrap()) as usize;
    let mut near = bytes.clone();
    for x in near[at..at + len].chunks_exact_mut(8) {
        x.copy_from_slice(&9e99f64.to_le_bytes());
    }
    let near_part = dir.join("near-bound.part");
    std::fs::write(&near_part, near).unwrap();
    btfgpu_fails(
        &[
            "basis",
            "--out",
            s(&out),
            "--merge",
            s(&near_part),
            s(&parts[2]),
        ],
        &["merged basis is not finite", "too large to merge"],
    );
    assert!(!out.exists());
}
