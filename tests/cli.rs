//! End-to-end bad input through the real binary: each case exits 1 with a `btfgpu:` message
//! naming the file and what is wrong, never panics, and writes no output.

mod common;

use std::path::{Path, PathBuf};

use btfgpu::capture::{CaptureWriter, Kind, Manifest, MANIFEST};
use btfgpu::directions::Direction;
use btfgpu::formats::image::{write_exr, Image};
use btfgpu::formats::Scalar;
use common::*;

const W: usize = 4;
const H: usize = 3;

fn image(channels: usize, value: f32) -> Image {
    Image {
        width: W,
        height: H,
        channels,
        data: (0..W * H * channels)
            .map(|i| value + 0.01 * i as f32)
            .collect(),
    }
}

/// A valid dense capture: 2 views x 2 lights, rgb.
fn good_capture(root: &Path) -> PathBuf {
    let dir = root.join("cap");
    let mut w = CaptureWriter::new(&dir, W, H, Scalar::F16).unwrap();
    for v in [0.0, 30.0] {
        for l in [10.0, 50.0] {
            w.add(
                Kind::Rgb,
                Direction::from_degrees(v, 0.0),
                Direction::from_degrees(l, 90.0),
                &image(3, 0.2),
            )
            .unwrap();
        }
    }
    w.finish().unwrap()
}

fn edit_manifest(dir: &Path, f: impl FnOnce(&mut Manifest)) {
    let p = dir.join(MANIFEST);
    let mut m: Manifest = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    f(&mut m);
    std::fs::write(&p, serde_json::to_string(&m).unwrap()).unwrap();
}

/// The RGB pixels of a PNG.
fn png_pixels(path: &Path) -> image::RgbImage {
    image::open(path).unwrap().to_rgb8()
}

/// Capture image `i` tone-mapped at exposure 1 by the library (what `render --image i`
/// must write).
fn capture_png(root: &Path, cap: &Path, i: usize) -> image::RgbImage {
    let ci = btfgpu::capture::Capture::open(cap)
        .unwrap()
        .load(i)
        .unwrap();
    let path = root.join(format!("expect-{i}.png"));
    let rgb = btfgpu::formats::image::to_rgb(&ci.image);
    btfgpu::formats::image::write_rgb(&path, &rgb, 1.0).unwrap();
    let img = png_pixels(&path);
    assert_eq!(img.dimensions(), (W as u32, H as u32));
    img
}

/// Runs `compress` on a broken capture and checks the failure and that no output exists.
fn compress_fails(root: &Path, cap: &Path, needles: &[&str]) {
    let out = root.join("out.btf");
    btfgpu_fails(&["compress", s(cap), "-c", "2", "--out", s(&out)], needles);
    assert!(!out.exists());
    let leftovers: Vec<_> = files_in(root)
        .into_iter()
        .filter(|f| f.contains("partial"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn good_capture_compresses_and_renders() {
    let root = scratch("cli-good");
    let cap = good_capture(&root);
    let out = root.join("out.btf");
    btfgpu_ok(&["compress", s(&cap), "-c", "2", "--out", s(&out)]);
    let btf = btfgpu::formats::dfmf::FactorizedBtf::read(&out).unwrap();
    assert_eq!((btf.width, btf.height, btf.rows()), (W, H, 4));
    assert!(btf.channels.iter().all(|c| (1..=2).contains(&c.components)));
    let png = root.join("img.png");
    btfgpu_ok(&["render", s(&cap), "--image", "3", "--out", s(&png)]);
    assert_eq!(png_pixels(&png), capture_png(&root, &cap, 3));
    let v: serde_json::Value =
        serde_json::from_str(&btfgpu_ok(&["info", s(&cap), "--json"])).unwrap();
    assert_eq!(
        (v["images"].as_u64(), v["rgb"].as_u64(), v["width"].as_u64()),
        (Some(4), Some(4), Some(4))
    );
    assert_eq!(v["dense"]["views"], 2);
    assert!(btfgpu_ok(&["info", s(&cap)]).contains("dense           yes: 2 views x 2 lights"));
}

#[test]
fn missing_manifest_and_invalid_json() {
    let root = scratch("cli-manifest");
    let cap = good_capture(&root);
    std::fs::write(cap.join(MANIFEST), "{not json").unwrap();
    compress_fails(&root, &cap, &["manifest.json", "invalid manifest"]);
    std::fs::remove_file(cap.join(MANIFEST)).unwrap();
    compress_fails(&root, &cap, &["manifest.json", "No such file"]);
}

#[test]
fn manifest_naming_a_missing_file() {
    let root = scratch("cli-missing-file");
    let cap = good_capture(&root);
    std::fs::remove_file(cap.join("img-00002.exr")).unwrap();
    compress_fails(&root, &cap, &["img-00002.exr", "does not exist"]);
}

#[test]
fn wrong_channel_names() {
    let root = scratch("cli-channels");
    let cap = good_capture(&root);
    edit_manifest(&cap, |m| m.images[1].kind = Kind::Mono);
    compress_fails(&root, &cap, &["img-00001.exr", "missing channel 'Y'"]);
}

#[test]
fn mismatched_image_size() {
    let root = scratch("cli-size");
    let cap = good_capture(&root);
    let big = Image {
        width: W + 1,
        height: H,
        channels: 3,
        data: vec![0.5; (W + 1) * H * 3],
    };
    write_exr(
        &cap.join("img-00003.exr"),
        &big,
        &["R", "G", "B"],
        Scalar::F32,
    )
    .unwrap();
    compress_fails(
        &root,
        &cap,
        &["img-00003.exr", "image is 5x3, the manifest says 4x3"],
    );
}

#[test]
fn nan_pixels() {
    let root = scratch("cli-nan");
    let cap = good_capture(&root);
    let mut img = image(3, 0.3);
    img.data[3 * (2 * W + 1) + 1] = f32::NAN;
    write_exr(
        &cap.join("img-00000.exr"),
        &img,
        &["R", "G", "B"],
        Scalar::F32,
    )
    .unwrap();
    compress_fails(
        &root,
        &cap,
        &["img-00000.exr", "pixel (x 1, y 2) channel 1 is not finite"],
    );
}

#[test]
fn not_dense_and_outside_hemisphere() {
    let root = scratch("cli-dense");
    let cap = good_capture(&root);
    edit_manifest(&cap, |m| {
        m.images.pop();
    });
    compress_fails(
        &root,
        &cap,
        &["not a dense capture", "1 of 4 view-light pairs are missing"],
    );
    edit_manifest(&cap, |m| m.images[0].light.theta = 120f64.to_radians());
    compress_fails(
        &root,
        &cap,
        &["manifest.json", "not in the sample hemisphere"],
    );
    edit_manifest(&cap, |m| {
        m.images[0].light.theta = 10f64.to_radians();
        let dup = m.images[0].clone();
        m.images.push(dup);
    });
    compress_fails(&root, &cap, &["have the same view and light"]);
    edit_manifest(&cap, |m| m.format = "other".into());
    compress_fails(&root, &cap, &["format is \"other\""]);
}

#[test]
fn corrupt_btf_for_info_and_render() {
    let root = scratch("cli-corrupt-btf");
    let set = ubo_subset(3);
    let btf = random_btf(&set, &set, 3, 2, [2, 1, 1], btfgpu::formats::Scalar::F16, 3);
    let good = root.join("good.btf");
    btf.write(&good).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let cut = root.join("cut.btf");
    std::fs::write(&cut, &bytes[..bytes.len() - 7]).unwrap();
    btfgpu_fails(&["info", s(&cut)], &["cut.btf", "truncated", "byte offset"]);
    let out = root.join("x.png");
    btfgpu_fails(
        &[
            "render",
            s(&cut),
            "--view",
            "0,0",
            "--light",
            "0,0",
            "--out",
            s(&out),
        ],
        &["cut.btf", "truncated"],
    );
    assert!(!out.exists());
    std::fs::write(&cut, b"hello").unwrap();
    btfgpu_fails(&["info", s(&cut)], &["cut.btf", "not a DFMF file"]);
    btfgpu_fails(&["info", s(&root.join("none.btf"))], &["none.btf"]);
    btfgpu_fails(
        &[
            "render",
            s(&good),
            "--view",
            "0,0",
            "--light",
            "0,0",
            "--out",
            s(&root.join("x.jpg")),
        ],
        &["must end in .exr or .png"],
    );
    btfgpu_fails(&["render", s(&good), "--out", s(&out)], &["--view"]);
    // clap's own errors exit 2.
    let o = btfgpu(&[
        "render",
        s(&good),
        "--view",
        "100,0",
        "--light",
        "0,0",
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("upper hemisphere"));
    assert!(!out.exists());
}

#[test]
fn every_command_has_help() {
    for cmd in [
        "info",
        "render",
        "compress",
        "basis",
        "reconstruct",
        "synth",
        "capture",
        "eval",
        "compare",
        "bench",
        "example",
        "fit-ward",
        "demo",
        "design",
        "merge",
    ] {
        let out = btfgpu_ok(&[cmd, "--help"]);
        assert!(out.contains("Usage"), "{cmd}: {out}");
    }
}

/// The demo's sizes are checked before anything is written: zero pairs, more pairs than
/// UBO2014 has, absurd class sizes and texel sizes are clear errors, and no output
/// folder appears.
#[test]
fn demo_sizes_are_checked_before_any_work() {
    let dir = scratch("cli-demo-sizes");
    let out = dir.join("demo");
    for (args, needle) in [
        (vec!["--pairs", "0"], "--pairs 0"),
        (vec!["--pairs", "22802"], "22801"),
        (vec!["--materials", "1000000000"], "3 to 256 materials"),
        (vec!["--materials", "2"], "3 to 256 materials"),
        (vec!["--size", "1000000"], "1 to 1024 texels"),
    ] {
        let mut a = vec!["demo", "--out", s(&out)];
        a.extend(args);
        btfgpu_fails(&a, &[needle]);
        assert!(!out.exists(), "{a:?} left {}", out.display());
        assert!(files_in(&dir).is_empty(), "{a:?}: {:?}", files_in(&dir));
    }
}

/// The demo end to end at a toy size, for each class: the report names the class and its
/// held-out material, and every method's metrics are there.
#[test]
fn demo_runs_for_each_class() {
    let dir = scratch("cli-demo-classes");
    for class in ["fabric", "leather"] {
        let out = dir.join(class);
        let mut a = vec!["demo", "--out", s(&out), "--size", "6", "--materials", "4"];
        a.extend(["--pairs", "60", "--backend", "cpu"]);
        if class == "leather" {
            a.extend(["--class", "leather"]);
        }
        btfgpu_ok(&a);
        let text = std::fs::read_to_string(out.join("report.json")).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["sizes"]["class"], class, "{text}");
        assert_eq!(v["held_out"], format!("{class}-04"));
        for m in ["btf", "ward"] {
            let e = v[m]["metrics"]["rel_rmse"].as_f64().unwrap();
            assert!(e.is_finite() && e > 0.0, "{class} {m}: {e}");
        }
        let md = std::fs::read_to_string(out.join("report.md")).unwrap();
        assert!(md.contains(&format!("synthetic {class} class")), "{md}");
    }
}

/// Issue 19, class 1 (an input file destroyed): manifest paths stay inside the capture
/// folder, and an output is checked against every file a capture names, links resolved.
#[test]
fn inputs_confined_manifest_paths_outside_the_folder_are_refused() {
    let root = scratch("cli-confined");
    let cap = good_capture(&root);
    let outside = root.join("v.exr");
    std::fs::copy(cap.join("img-00000.exr"), &outside).unwrap();
    let before = std::fs::read(&outside).unwrap();
    for path in [
        outside.display().to_string(),
        "../v.exr".to_string(),
        "a/../../v.exr".into(),
    ] {
        let p = path.clone();
        edit_manifest(&cap, move |m| m.images[0].file = p);
        let out = root.join("r.png");
        for args in [
            vec!["render", s(&cap), "--image", "0", "--out", s(&outside)],
            vec!["render", s(&cap), "--image", "0", "--out", s(&out)],
            vec!["compress", s(&cap), "-c", "2", "--out", s(&outside)],
        ] {
            btfgpu_fails(
                &args,
                &[
                    "manifest.json",
                    "image 0",
                    "not a path inside the capture folder",
                ],
            );
        }
        assert_eq!(
            std::fs::read(&outside).unwrap(),
            before,
            "{path}: the input changed"
        );
        assert!(!out.exists());
    }
}

#[cfg(unix)]
#[test]
fn inputs_confined_an_output_that_is_a_linked_capture_image_is_refused() {
    let root = scratch("cli-linked-input");
    let cap = good_capture(&root);
    let outside = root.join("elsewhere.exr");
    std::fs::rename(cap.join("img-00001.exr"), &outside).unwrap();
    std::os::unix::fs::symlink(&outside, cap.join("img-00001.exr")).unwrap();
    let before = std::fs::read(&outside).unwrap();
    // The link works as an input...
    let ok = root.join("ok.png");
    btfgpu_ok(&["render", s(&cap), "--image", "1", "--out", s(&ok)]);
    assert_eq!(png_pixels(&ok), capture_png(&root, &cap, 1));
    // ... and its target is refused as an output, by every command that reads a capture.
    for args in [
        vec!["render", s(&cap), "--image", "0", "--out", s(&outside)],
        vec!["compress", s(&cap), "-c", "2", "--out", s(&outside)],
    ] {
        btfgpu_fails(&args, &["would overwrite the input", "img-00001.exr"]);
    }
    assert_eq!(std::fs::read(&outside).unwrap(), before);
}

/// Issue 19, classes 2 and 6: a manifest's size is checked before anything is sized from
/// it, and a size that disagrees with the images names the image, not the output.
#[test]
fn sizes_checked_manifest_sizes_are_checked_at_open() {
    let root = scratch("cli-manifest-size");
    let cap = good_capture(&root);
    let out = root.join("out.btf");
    for (w, h, needle) in [
        (usize::MAX, usize::MAX, "texels a capture may have"),
        (4_294_967_295, 4_294_967_295, "texels a capture may have"),
        (100_000, 100_000, "texels a capture may have"),
        (40_000, 20_000, "img-00000.exr"),
    ] {
        edit_manifest(&cap, move |m| {
            m.width = w;
            m.height = h;
        });
        btfgpu_fails(
            &["compress", s(&cap), "-c", "2", "--out", s(&out)],
            &[needle],
        );
        let rec = btfgpu(&[
            "fit-ward",
            "--capture",
            s(&cap),
            "--out",
            s(&root.join("w")),
        ]);
        assert_eq!(rec.status.code(), Some(1));
        let err = String::from_utf8_lossy(&rec.stderr);
        assert!(err.contains(needle) && !err.contains("panicked"), "{err}");
        assert!(!out.exists() && !root.join("w").exists());
    }
}

/// Issue 19, class 2: compression sizes are checked before anything is allocated
/// (`--oversample 1000000000` panicked in the allocator; `--block-rows` had no cap).
#[test]
fn sizes_checked_compression_parameters() {
    let root = scratch("cli-compress-sizes");
    let cap = good_capture(&root);
    let out = root.join("out.btf");
    for (flag, value, needle) in [
        (
            "--oversample",
            "1000000000",
            "oversampling (--oversample) 1000000000 is more than 4096",
        ),
        (
            "--block-rows",
            "100000",
            "rows per block (--block-rows) 100000 is more than 4096",
        ),
    ] {
        btfgpu_fails(
            &[
                "compress",
                s(&cap),
                "-c",
                "2",
                flag,
                value,
                "--out",
                s(&out),
            ],
            &[needle],
        );
        assert!(!out.exists());
    }
}

/// `btfgpu calibrate` on a toy class: per scanner every rule scored on every training
/// material (each reconstructed with a basis of the others), the chosen rule the one with
/// the lowest geometric mean, its `reconstruct` flags printed; the JSON written where
/// asked; too few materials, a copy of one, and an output over an input refused.
#[test]
fn calibrate_chooses_the_rule_with_the_lowest_geometric_mean() {
    let root = scratch("cli-calibrate");
    let class = root.join("class");
    btfgpu_ok(&[
        "synth",
        "--class",
        "fabric",
        "--count",
        "3",
        "--size",
        "6x6",
        "--directions",
        "ubo2014",
        "--components",
        "3",
        "--out",
        s(&class),
    ]);
    let files: Vec<PathBuf> = (1..=3)
        .map(|i| class.join(format!("fabric-0{i}.btf")))
        .collect();
    let out = root.join("cal.json");
    let mut args = vec!["calibrate", "--training"];
    args.extend(files.iter().map(|f| s(f)));
    args.extend([
        "--device",
        "tac7-30,tac7-45",
        "--rank",
        "6",
        "--pairs",
        "40",
        "--backend",
        "cpu",
        "--out",
        s(&out),
    ]);
    let stdout = btfgpu_ok(&args);
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(v["format"], "btfgpu-calibration");
    let cals = v["calibrations"].as_array().unwrap();
    assert_eq!(cals.len(), 2);
    for (c, scanner) in cals.iter().zip(["tac7-30", "tac7-45"]) {
        assert_eq!(c["scanner"], scanner);
        assert_eq!(c["materials"].as_array().unwrap().len(), 3);
        let scores = c["scores"].as_array().unwrap();
        let names: Vec<&str> = scores
            .iter()
            .map(|r| r["rule"]["name"].as_str().unwrap())
            .collect();
        assert_eq!(names, btfgpu::calibrate::RULES.map(|r| r.name));
        let mut best = (0, f64::INFINITY);
        for (i, r) in scores.iter().enumerate() {
            let per: Vec<f64> = r["per_material"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            assert_eq!(per.len(), 3);
            assert!(per.iter().all(|x| x.is_finite() && *x > 0.0), "{r}");
            // The geometric mean of the per-material errors.
            let g = (per.iter().map(|x| x.ln()).sum::<f64>() / 3.0).exp();
            let got = r["rel_rmse"].as_f64().unwrap();
            assert!((g - got).abs() <= 1e-12 * g, "{g} {got}");
            if got < best.1 {
                best = (i, got);
            }
        }
        assert_eq!(c["chosen"].as_u64().unwrap() as usize, best.0);
        let flags = scores[best.0]["flags"].as_str().unwrap();
        assert!(
            stdout.contains(&format!("{scanner}: reconstruct with {flags}")),
            "{stdout}"
        );
    }
    // Refusals.
    let one = [
        "calibrate",
        "--training",
        s(&files[0]),
        "--device",
        "tac7-30",
    ];
    btfgpu_fails(&one, &["fabric-01.btf", "at least 2"]);
    let copy = root.join("copy.btf");
    std::fs::copy(&files[0], &copy).unwrap();
    btfgpu_fails(
        &["calibrate", "--training", s(&files[0]), s(&copy)],
        &["copy.btf", "a copy of it"],
    );
    let before = std::fs::read(&files[1]).unwrap();
    btfgpu_fails(
        &[
            "calibrate",
            "--training",
            s(&files[0]),
            s(&files[1]),
            "--out",
            s(&files[1]),
        ],
        &["fabric-02.btf", "would overwrite the input"],
    );
    assert_eq!(std::fs::read(&files[1]).unwrap(), before);
}

/// `reconstruct --calibration CAL.json [--scanner NAME]` reconstructs with the rule the file
/// chose for the scanner: bitwise what the rule's own flags give, and not the defaults'
/// result; a file of several scanners needs `--scanner`, an unknown scanner and a bad file
/// are refused naming the file, `--lambda` / `--weights` beside it are a usage error, and
/// an output over the calibration file is refused.
#[test]
fn reconstruct_takes_the_rule_a_calibration_chose() {
    use btfgpu::calibrate::file::{to_json, Recorded};
    use btfgpu::calibrate::{Calibration, RuleScore, RULES};
    let root = scratch("cli-reconstruct-calibration");
    let class = root.join("class");
    btfgpu_ok(&[
        "synth",
        "--class",
        "leather",
        "--count",
        "3",
        "--size",
        "7x5",
        "--directions",
        "ubo2014",
        "--components",
        "3",
        "--out",
        s(&class),
    ]);
    let file = |i: usize| class.join(format!("leather-0{i}.btf"));
    let basis = root.join("class.basis");
    btfgpu_ok(&[
        "basis",
        "--out",
        s(&basis),
        s(&file(1)),
        s(&file(2)),
        "--rank",
        "6",
    ]);
    let cap = root.join("cap");
    btfgpu_ok(&[
        "capture",
        "--material",
        s(&file(3)),
        "--device",
        "tac7-30",
        "--out",
        s(&cap),
        "--noise",
        "shot",
        "--photons",
        "500",
    ]);
    // tac7-30 chose the curve's minimum with luminance weights, tac7-45 the defaults.
    let calibration = |scanner: &str, chosen: usize| Calibration {
        scanner: scanner.into(),
        materials: vec!["leather-01".into(), "leather-02".into()],
        scores: RULES
            .iter()
            .map(|r| RuleScore {
                rule: *r,
                flags: r.flags(),
                rel_rmse: 0.2,
                per_material: vec![0.2, 0.2],
            })
            .collect(),
        chosen,
    };
    assert_eq!(RULES[3].name, "btf-cv-min-w-lum");
    let recorded = Recorded {
        photons: 2000.0,
        seed: 1,
        pairs: 500,
        rank: 6,
    };
    let cal = root.join("cal.json");
    std::fs::write(
        &cal,
        to_json(
            &[calibration("tac7-30", 3), calibration("tac7-45", 0)],
            &recorded,
        ),
    )
    .unwrap();
    let run = |out: &Path, extra: &[&str]| {
        let mut args = vec![
            "reconstruct",
            "--basis",
            s(&basis),
            "--capture",
            s(&cap),
            "--out",
            s(out),
            "--backend",
            "cpu",
        ];
        args.extend_from_slice(extra);
        btfgpu(&args)
    };
    let calibrated = root.join("calibrated.btf");
    let o = run(
        &calibrated,
        &["--calibration", s(&cal), "--scanner", "tac7-30"],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("(tac7-30): --lambda auto-min --weights luminance"),
        "{err}"
    );
    let flagged = root.join("flagged.btf");
    let o = run(
        &flagged,
        &["--lambda", "auto-min", "--weights", "luminance"],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let defaults = root.join("defaults.btf");
    assert!(run(&defaults, &[]).status.success());
    let bytes = |p: &Path| std::fs::read(p).unwrap();
    assert_eq!(bytes(&calibrated), bytes(&flagged), "the rule's own flags");
    assert_ne!(bytes(&calibrated), bytes(&defaults), "the defaults");
    // The other scanner's rule is the defaults.
    let other = root.join("other.btf");
    assert!(
        run(&other, &["--calibration", s(&cal), "--scanner", "tac7-45"])
            .status
            .success()
    );
    assert_eq!(bytes(&other), bytes(&defaults));
    // Refusals.
    let fails = |out: &str, extra: &[&str], needles: &[&str]| {
        let o = run(&root.join(out), extra);
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert_eq!(o.status.code(), Some(1), "{extra:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
        for n in needles {
            assert!(err.contains(n), "{extra:?}: expected {n:?} in: {err}");
        }
        assert!(!root.join(out).exists(), "{extra:?}: {out} written");
    };
    fails(
        "a.btf",
        &["--calibration", s(&cal)],
        &[
            "cal.json",
            "several scanners (tac7-30, tac7-45)",
            "--scanner",
        ],
    );
    fails(
        "b.btf",
        &["--calibration", s(&cal), "--scanner", "tac7-60"],
        &["cal.json", "no calibration for the scanner \"tac7-60\""],
    );
    let broken = root.join("broken.json");
    std::fs::write(&broken, "{\"format\": \"btfgpu-calibration\"").unwrap();
    fails(
        "c.btf",
        &["--calibration", s(&broken)],
        &["broken.json", "not a btfgpu-calibration file"],
    );
    fails(
        "d.btf",
        &["--calibration", s(&root.join("missing.json"))],
        &["missing.json"],
    );
    let before = bytes(&cal);
    let o = run(&cal, &["--calibration", s(&cal), "--scanner", "tac7-30"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("would overwrite the input"), "{err}");
    assert_eq!(bytes(&cal), before);
    // Usage errors (clap's exit status 2).
    for extra in [
        &["--calibration", s(&cal), "--lambda", "3"][..],
        &["--calibration", s(&cal), "--weights", "luminance"][..],
        &["--scanner", "tac7-30"][..],
    ] {
        let o = run(&root.join("e.btf"), extra);
        assert_eq!(o.status.code(), Some(2), "{extra:?}");
        assert!(!root.join("e.btf").exists());
    }
}
