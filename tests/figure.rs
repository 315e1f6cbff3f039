//! `btfgpu compare` figures and `btfgpu reconstruct --lambda-curve/--lambda-plot`, on the
//! real binary: a tiny synthetic leather class (8 x 8 texels, UBO2003 directions), a
//! `tac7-30` capture of its third material, an automatic-lambda reconstruction and a Ward
//! fit of it. The figure's layout is read from `compare --json` (the panels' rectangles),
//! so the tests check what is drawn where without hard-coding the layout.

mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::*;

struct Fixture {
    /// The third material's exact model.
    json: PathBuf,
    /// Its compressed BTF.
    btf: PathBuf,
    /// Another material's BTF (same directions and size).
    other: PathBuf,
    basis: PathBuf,
    capture: PathBuf,
    /// The automatic-lambda reconstruction (with its sidecar).
    rec: PathBuf,
    /// The Ward fit folder.
    ward: PathBuf,
}

/// Built once for all tests of this binary.
fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let root = scratch("figure-fixture");
        let class = root.join("class");
        btfgpu_ok(&[
            "synth",
            "--class",
            "leather",
            "--count",
            "3",
            "--size",
            "8x8",
            "--directions",
            "ubo2003",
            "--components",
            "6",
            "--out",
            s(&class),
        ]);
        let basis = root.join("c.basis");
        btfgpu_ok(&[
            "basis",
            "--out",
            s(&basis),
            s(&class.join("leather-01.btf")),
            s(&class.join("leather-02.btf")),
            "--rank",
            "8",
        ]);
        let capture = root.join("capture");
        btfgpu_ok(&[
            "capture",
            "--material",
            s(&class.join("leather-03.json")),
            "--device",
            "tac7-30",
            "--out",
            s(&capture),
        ]);
        let rec = root.join("rec.btf");
        btfgpu_ok(&[
            "reconstruct",
            "--basis",
            s(&basis),
            "--capture",
            s(&capture),
            "--out",
            s(&rec),
            "--backend",
            "cpu",
        ]);
        let ward = root.join("ward");
        btfgpu_ok(&["fit-ward", "--capture", s(&capture), "--out", s(&ward)]);
        Fixture {
            json: class.join("leather-03.json"),
            btf: class.join("leather-03.btf"),
            other: class.join("leather-01.btf"),
            basis,
            capture,
            rec,
            ward,
        }
    })
}

/// Runs `compare ... --json`, returning the report and stderr.
fn compare(args: &[&str]) -> (serde_json::Value, String) {
    let mut all = vec!["compare"];
    all.extend_from_slice(args);
    all.extend_from_slice(&["--pairs", "60", "--json"]);
    let out = btfgpu(&all);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "btfgpu {all:?}: {err}");
    (serde_json::from_slice(&out.stdout).unwrap(), err)
}

fn decode(p: &Path) -> image::RgbImage {
    image::open(p).unwrap().to_rgb8()
}

/// The pixels of a panel of the report.
fn panel_pixels(img: &image::RgbImage, panel: &serde_json::Value) -> Vec<[u8; 3]> {
    let g = |k: &str| panel[k].as_u64().unwrap() as u32;
    let (x, y, w, h) = (g("x"), g("y"), g("width"), g("height"));
    assert!(x + w <= img.width() && y + h <= img.height(), "{panel}");
    let mut v = Vec::new();
    for yy in y..y + h {
        for xx in x..x + w {
            v.push(img.get_pixel(xx, yy).0);
        }
    }
    v
}

fn panels<'a>(
    report: &'a serde_json::Value,
    kind: &str,
    candidate: Option<u64>,
) -> Vec<&'a serde_json::Value> {
    report["panels"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| p["kind"] == kind && p["candidate"].as_u64() == candidate)
        .collect()
}

fn variance(px: &[[u8; 3]]) -> f64 {
    let vals: Vec<f64> = px.iter().flat_map(|p| p.map(f64::from)).collect();
    let mean = vals.iter().sum::<f64>() / vals.len() as f64;
    vals.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / vals.len() as f64
}

#[test]
fn compare_draws_every_candidate_with_its_error_image_and_the_lambda_curve() {
    let f = fixture();
    let dir = scratch("figure-compare");
    let fig = dir.join("fig.png");
    // The reference itself, the reconstruction, the Ward fit.
    let (report, err) = compare(&[
        "--reference",
        s(&f.btf),
        s(&f.btf),
        s(&f.rec),
        s(&f.ward),
        "--out",
        s(&fig),
    ]);
    let img = decode(&fig);
    assert_eq!(
        (img.width() as u64, img.height() as u64),
        (
            report["width"].as_u64().unwrap(),
            report["height"].as_u64().unwrap()
        )
    );
    let all: Vec<[u8; 3]> = img.pixels().map(|p| p.0).collect();
    assert!(variance(&all) > 100.0, "the figure is blank");
    // Three default rows, three candidates.
    let rows = report["pairs"].as_array().unwrap();
    assert_eq!(rows.len(), 3, "{report}");
    assert!(rows[2]["view"][0].as_f64().unwrap() > 60.0, "a grazing row");
    assert_eq!(report["candidates"].as_array().unwrap().len(), 3);
    assert_eq!(panels(&report, "error", Some(0)).len(), 3);
    let zero: Vec<u8> = report["zero_error_rgb"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as u8)
        .collect();
    let zero = [zero[0], zero[1], zero[2]];
    for (p, reference) in
        panels(&report, "error", Some(0))
            .into_iter()
            .zip(panels(&report, "reference", None))
    {
        // The candidate identical to the reference: every error texel is zero.
        assert!(
            panel_pixels(&img, p).iter().all(|&q| q == zero),
            "identical candidate, error panel {p}"
        );
        let cand = panels(&report, "candidate", Some(0))
            .into_iter()
            .find(|c| c["pair"] == p["pair"])
            .unwrap();
        let (a, b) = (panel_pixels(&img, reference), panel_pixels(&img, cand));
        assert_eq!(a, b, "same image, same exposure");
        assert!(variance(&a) > 1.0, "the reference image is not flat");
    }
    // The reconstruction differs from the reference somewhere.
    assert!(panels(&report, "error", Some(1))
        .into_iter()
        .any(|p| panel_pixels(&img, p).iter().any(|&q| q != zero)));
    let c = &report["candidates"];
    assert_eq!(c[0]["overall"]["rel_rmse"], 0.0);
    assert!(c[0]["overall"]["psnr_db"].is_null());
    assert_eq!(c[0]["overall"]["pairs"], 60);
    assert!(c[1]["overall"]["rel_rmse"].as_f64().unwrap() > 0.0);
    assert!(c[2]["per_pair"][0]["rel_rmse"].as_f64().unwrap() > 0.0);
    // The reconstruction's sidecar holds the automatic lambda's curve; the others have
    // none, and stderr says so.
    assert_eq!(report["lambda_curves"], serde_json::json!(["rec.btf"]));
    assert!(
        err.contains("no lambda-curve panel for leather-03.btf"),
        "{err}"
    );

    // One candidate: a narrower figure, no curve panel, so also lower.
    let fig1 = dir.join("fig1.png");
    let (one, _) = compare(&["--reference", s(&f.json), s(&f.ward), "--out", s(&fig1)]);
    let img1 = decode(&fig1);
    assert!(
        img1.width() < img.width(),
        "width grows with the candidates"
    );
    assert!(img1.height() < img.height());
    assert_eq!(one["width"].as_u64().unwrap(), img1.width() as u64);
    assert!(one["lambda_curves"].as_array().unwrap().is_empty());
    assert_eq!(panels(&one, "error", Some(0)).len(), 3);
}

#[test]
fn compare_pairs_can_be_given() {
    let f = fixture();
    let dir = scratch("figure-pairs");
    let fig = dir.join("fig.png");
    let (report, _) = compare(&[
        "--reference",
        s(&f.json),
        s(&f.btf),
        "--out",
        s(&fig),
        "--pair",
        "0,0,30,180",
        "--pair",
        "60,0,60,180",
        "--cell",
        "64",
    ]);
    let rows = report["pairs"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    // Snapped to stored UBO2003 directions, near the asked ones.
    assert!((rows[1]["view"][0].as_f64().unwrap() - 60.0).abs() < 10.0);
    assert_eq!(report["panels"][0]["width"], 64);
    let img = decode(&fig);
    assert_eq!(img.width() as u64, report["width"].as_u64().unwrap());
    btfgpu_usage_error(&[
        "compare",
        "--reference",
        s(&f.json),
        s(&f.btf),
        "--out",
        s(&fig),
        "--pair",
        "0,0,30",
    ]);
}

fn btfgpu_usage_error(args: &[&str]) {
    let out = btfgpu(args);
    assert_eq!(out.status.code(), Some(2), "{args:?}");
}

/// No `.btfgpu-partial-*` in `dir`.
fn no_partials(dir: &Path) {
    for name in files_in(dir) {
        assert!(!name.starts_with(".btfgpu-partial"), "left behind: {name}");
    }
}

#[test]
fn compare_bad_input_names_the_file_and_leaves_nothing() {
    let f = fixture();
    let dir = scratch("figure-bad");
    let fig = dir.join("fig.png");
    let missing = dir.join("missing.btf");
    btfgpu_fails(
        &[
            "compare",
            "--reference",
            s(&f.json),
            s(&f.rec),
            s(&missing),
            "--out",
            s(&fig),
        ],
        &["missing.btf"],
    );
    assert!(!fig.exists());
    no_partials(&dir);
    // The output is an input: the candidate itself, or inside the Ward fit's folder.
    let before = std::fs::read(&f.rec).unwrap();
    btfgpu_fails(
        &[
            "compare",
            "--reference",
            s(&f.json),
            s(&f.rec),
            "--out",
            s(&f.rec),
        ],
        &["rec.btf", "input"],
    );
    assert_eq!(std::fs::read(&f.rec).unwrap(), before);
    let inside = f.ward.join("fig.png");
    btfgpu_fails(
        &[
            "compare",
            "--reference",
            s(&f.json),
            s(&f.ward),
            "--out",
            s(&inside),
        ],
        &["fig.png", "input"],
    );
    assert!(!inside.exists());
    // Mismatched texel sizes.
    let small = dir.join("small.btf");
    let set = btfgpu::directions::DirectionSet::ubo2003();
    random_btf(&set, &set, 7, 8, [3, 2, 2], btfgpu::formats::Scalar::F32, 1)
        .write(&small)
        .unwrap();
    btfgpu_fails(
        &[
            "compare",
            "--reference",
            s(&f.btf),
            s(&small),
            "--out",
            s(&fig),
        ],
        &["small.btf", "texel sizes differ"],
    );
    // Different direction sets.
    let ubo = dir.join("ubo.btf");
    let sub = ubo_subset(10);
    random_btf(&sub, &sub, 8, 8, [3, 2, 2], btfgpu::formats::Scalar::F32, 2)
        .write(&ubo)
        .unwrap();
    btfgpu_fails(
        &[
            "compare",
            "--reference",
            s(&f.btf),
            s(&f.other),
            s(&ubo),
            "--out",
            s(&fig),
        ],
        &["ubo.btf", "direction"],
    );
    assert!(!fig.exists());
    no_partials(&dir);
    // Issue 19, class 2: the figure's size is checked before any rendering (a u32
    // product overflowed in the buffer and plotters panicked).
    btfgpu_fails(
        &[
            "compare",
            "--reference",
            s(&f.json),
            s(&f.rec),
            s(&f.ward),
            s(&f.other),
            "--cell",
            "4096",
            "--out",
            s(&fig),
        ],
        &["the figure would be", "pixels", "lower --cell"],
    );
    assert!(!fig.exists());
    // Issue 19, class 3 (hangs): a sidecar whose lambda curve holds absurd values (a
    // lambda of 1e307 made the log axis loop) is a clear error naming the sidecar.
    let copy = dir.join("tampered.btf");
    std::fs::copy(&f.rec, &copy).unwrap();
    let side = btfgpu::reconstruct::sidecar_path(&f.rec);
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&side).unwrap()).unwrap();
    v["lambda"]["choice"]["curves"][0]["points"][0]["lambda"] = 1e307.into();
    std::fs::write(
        btfgpu::reconstruct::sidecar_path(&copy),
        serde_json::to_string(&v).unwrap(),
    )
    .unwrap();
    btfgpu_fails(
        &[
            "compare",
            "--reference",
            s(&f.json),
            s(&copy),
            "--out",
            s(&fig),
        ],
        &["tampered.btf.json", "lambda is 1e307", "outside"],
    );
    assert!(!fig.exists());
    no_partials(&dir);
}

#[test]
fn reconstruct_writes_the_lambda_curve_and_its_plot() {
    let f = fixture();
    let dir = scratch("figure-lambda");
    let out = dir.join("r.btf");
    let curve = dir.join("curve.json");
    let plot = dir.join("curve.png");
    btfgpu_ok(&[
        "reconstruct",
        "--basis",
        s(&f.basis),
        "--capture",
        s(&f.capture),
        "--out",
        s(&out),
        "--backend",
        "cpu",
        "--lambda-curve",
        s(&curve),
        "--lambda-plot",
        s(&plot),
    ]);
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&curve).unwrap()).unwrap();
    let side: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("r.btf.json")).unwrap()).unwrap();
    assert_eq!(v["lambda"][0], side["lambda"]["luminance"]);
    assert_eq!(v["lambda"][1], side["lambda"]["color"]);
    assert_eq!(v, side["lambda"]["choice"]);
    let curves = v["curves"].as_array().unwrap();
    assert_eq!(curves.len(), 2);
    for c in curves {
        let chosen = c["chosen"].as_f64().unwrap();
        assert!(chosen > 0.0);
        assert!(c["points"]
            .as_array()
            .unwrap()
            .iter()
            .any(|p| p["lambda"].as_f64() == Some(chosen)));
    }
    let img = decode(&plot);
    let px: Vec<[u8; 3]> = img.pixels().map(|p| p.0).collect();
    assert!(variance(&px) > 100.0, "the plot is blank");
    no_partials(&dir);
}

#[test]
fn lambda_curve_outputs_are_refused_with_a_given_lambda_or_an_input_path() {
    let f = fixture();
    let dir = scratch("figure-lambda-refused");
    let out = dir.join("r.btf");
    let curve = dir.join("curve.json");
    let plot = dir.join("curve.png");
    let args = |extra: &[&str]| -> Vec<String> {
        let mut a: Vec<String> = [
            "reconstruct",
            "--basis",
            s(&f.basis),
            "--capture",
            s(&f.capture),
            "--out",
            s(&out),
            "--backend",
            "cpu",
        ]
        .iter()
        .map(|x| x.to_string())
        .collect();
        a.extend(extra.iter().map(|x| x.to_string()));
        a
    };
    let run = |extra: &[&str], needles: &[&str]| {
        let a = args(extra);
        let a: Vec<&str> = a.iter().map(|x| x.as_str()).collect();
        btfgpu_fails(&a, needles);
    };
    run(
        &["--lambda", "1,1", "--lambda-curve", s(&curve)],
        &["curve.json", "automatic lambda"],
    );
    run(
        &["--lambda", "30", "--lambda-plot", s(&plot)],
        &["curve.png", "automatic lambda"],
    );
    let before = std::fs::read(&f.basis).unwrap();
    run(&["--lambda-curve", s(&f.basis)], &["c.basis", "input"]);
    assert_eq!(std::fs::read(&f.basis).unwrap(), before);
    run(&["--lambda-plot", s(&out)], &["r.btf"]);
    // Two outputs on one file, also through another spelling of it: refused before any
    // work, nothing written.
    let same = dir.join("c.json");
    let again = dir.join(".").join("c.json");
    run(
        &["--confidence", s(&same), "--lambda-curve", s(&again)],
        &["--confidence", "--lambda-curve", "name the same file"],
    );
    run(
        &["--lambda-curve", s(&dir.join("r.btf.json"))],
        &["its sidecar", "--lambda-curve", "name the same file"],
    );
    assert!(!same.exists() && !out.exists());
    // Checked before the work: nothing was written.
    assert!(!out.exists() && !curve.exists() && !plot.exists());
    assert!(files_in(&dir).is_empty(), "{:?}", files_in(&dir));
}
