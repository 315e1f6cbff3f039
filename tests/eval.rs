//! `btfgpu eval` in image space: a BTF against itself, against its synthetic material's
//! exact model, the oracle with a basis, and mismatched inputs.

mod common;

use btfgpu::formats::Scalar;
use common::*;

#[test]
fn a_btf_against_itself_has_zero_error_and_infinite_psnr() {
    let root = scratch("eval-self");
    let set = ubo_subset(10);
    let p = root.join("a.btf");
    random_btf(&set, &set, 9, 7, [3, 2, 2], Scalar::F32, 1)
        .write(&p)
        .unwrap();
    let v: serde_json::Value = serde_json::from_str(&btfgpu_ok(&[
        "eval",
        "--reference",
        s(&p),
        "--candidate",
        s(&p),
        "--json",
    ]))
    .unwrap();
    assert_eq!(v["image"]["rmse"], 0.0, "{v}");
    assert_eq!(v["image"]["rel_rmse"], 0.0);
    assert!(v["image"]["psnr_db"].is_null(), "identical: infinite PSNR");
    assert!((v["image"]["ssim"].as_f64().unwrap() - 1.0).abs() < 1e-9);
    assert_eq!(v["image"]["flip"], 0.0, "identical: FLIP 0");
    assert_eq!(v["image"]["pairs"], 100);
    assert_eq!(v["factor"]["test"][0], 0.0);
    let text = btfgpu_ok(&["eval", "--reference", s(&p), s(&p)]);
    assert!(text.contains("PSNR inf dB"), "{text}");
}

#[test]
fn a_material_json_reference_scores_its_compressed_btf_and_the_oracle_is_better() {
    let root = scratch("eval-material");
    let class = root.join("class");
    btfgpu_ok(&[
        "synth",
        "--class",
        "leather",
        "--count",
        "3",
        "--size",
        "12x12",
        "--directions",
        "ubo2003",
        "--components",
        "6",
        "--out",
        s(&class),
    ]);
    let json = class.join("leather-01.json");
    let btf = class.join("leather-01.btf");
    let v: serde_json::Value = serde_json::from_str(&btfgpu_ok(&[
        "eval",
        "--reference",
        s(&json),
        "--candidate",
        s(&btf),
        "--pairs",
        "300",
        "--json",
    ]))
    .unwrap();
    let e = v["image"]["rel_rmse"].as_f64().unwrap();
    assert!(
        e > 0.0 && e < 0.3,
        "6 components of the material itself: {v}"
    );
    assert_eq!(v["image"]["pairs"], 300);
    assert_eq!(v["reference_kind"], "material");
    let flip_self = v["image"]["flip"].as_f64().unwrap();
    assert!(flip_self > 0.0 && flip_self < 1.0, "{v}");
    // The same material kept at 24 components is closer on both measures (measured: rel.
    // RMSE 0.274 at 6, 0.189 at 24; FLIP 0.084 and 0.049).
    let class24 = root.join("class24");
    btfgpu_ok(&[
        "synth",
        "--class",
        "leather",
        "--count",
        "1",
        "--size",
        "12x12",
        "--directions",
        "ubo2003",
        "--components",
        "24",
        "--out",
        s(&class24),
    ]);
    let v24: serde_json::Value = serde_json::from_str(&btfgpu_ok(&[
        "eval",
        "--reference",
        s(&json),
        "--candidate",
        s(&class24.join("leather-01.btf")),
        "--pairs",
        "300",
        "--json",
    ]))
    .unwrap();
    let e24 = v24["image"]["rel_rmse"].as_f64().unwrap();
    let flip24 = v24["image"]["flip"].as_f64().unwrap();
    assert!(e24 > 0.0 && e24 < 0.8 * e, "{e24} vs {e} at 6 components");
    assert!(
        flip24 < 0.8 * flip_self,
        "{flip24} vs {flip_self} at 6 components"
    );
    // The oracle: another material's BTF projected onto a basis of the class.
    let basis = root.join("c.basis");
    btfgpu_ok(&[
        "basis",
        "--out",
        s(&basis),
        s(&class.join("leather-02.btf")),
        s(&class.join("leather-03.btf")),
        "--rank",
        "8",
    ]);
    let v: serde_json::Value = serde_json::from_str(&btfgpu_ok(&[
        "eval",
        "--reference",
        s(&btf),
        "--candidate",
        s(&class.join("leather-02.btf")),
        "--basis",
        s(&basis),
        "--pairs",
        "300",
        "--json",
    ]))
    .unwrap();
    let (cand, oracle) = (
        v["image"]["rel_rmse"].as_f64().unwrap(),
        v["oracle"]["rel_rmse"].as_f64().unwrap(),
    );
    assert!(
        oracle < cand,
        "projection {oracle} vs another material {cand}"
    );
    // FLIP orders them as RMSE does: another material is farther than the material's
    // own compressed BTF from its exact model.
    let flip_other = v["image"]["flip"].as_f64().unwrap();
    assert!(
        flip_other > flip_self && flip_other < 1.0,
        "{flip_other} vs {flip_self}"
    );
    // The zenith table: its cells' pairs add up to the pairs evaluated, and their
    // pair-weighted FLIP to the overall FLIP.
    let cells = v["image"]["by_zenith"].as_array().unwrap();
    assert!(cells.len() > 1, "{cells:?}");
    let pairs: u64 = cells.iter().map(|c| c["pairs"].as_u64().unwrap()).sum();
    assert_eq!(pairs, v["image"]["pairs"].as_u64().unwrap());
    let weighted: f64 = cells
        .iter()
        .map(|c| c["flip"].as_f64().unwrap() * c["pairs"].as_f64().unwrap())
        .sum::<f64>()
        / pairs as f64;
    assert!(
        (weighted - flip_other).abs() <= 1e-9 * flip_other,
        "{weighted} vs {flip_other}"
    );
    let spread = cells
        .iter()
        .map(|c| c["flip"].as_f64().unwrap())
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), x| {
            (lo.min(x), hi.max(x))
        });
    assert!(spread.0 < spread.1, "cells differ: {spread:?}");
}

#[test]
fn mismatched_inputs_are_clear_errors() {
    let root = scratch("eval-mismatch");
    let set = ubo_subset(10);
    let a = root.join("a.btf");
    let b = root.join("b.btf");
    random_btf(&set, &set, 9, 7, [3, 2, 2], Scalar::F32, 1)
        .write(&a)
        .unwrap();
    random_btf(&set, &set, 8, 7, [3, 2, 2], Scalar::F32, 2)
        .write(&b)
        .unwrap();
    btfgpu_fails(
        &["eval", "--reference", s(&a), "--candidate", s(&b)],
        &["a.btf", "b.btf", "cannot be compared"],
    );
    let junk = root.join("junk.txt");
    std::fs::write(&junk, "hello").unwrap();
    btfgpu_fails(
        &["eval", "--reference", s(&junk), "--candidate", s(&a)],
        &[
            "junk.txt",
            "not a DFMF .btf, a btfgpu material JSON or a Ward fit folder",
        ],
    );
}
