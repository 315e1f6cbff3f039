//! `btfgpu reconstruct` end to end: exact recovery of a BTF inside the basis span on both
//! backends, and bad input.

mod common;

use std::path::{Path, PathBuf};

use btfgpu::basis::{Basis, BasisChannel};
use btfgpu::capture::{CaptureWriter, Kind};
use btfgpu::color;
use btfgpu::directions::DirectionSet;
use btfgpu::formats::dfmf::FactorizedBtf;
use btfgpu::formats::image::Image;
use btfgpu::formats::Scalar;
use common::*;
use faer::linalg::solvers::Solve;
use faer::Mat;
use rand::Rng;

/// Copies a capture folder to `dst` and edits the copy's manifest.
fn copy_capture(src: &Path, dst: &Path, edit: impl FnOnce(&mut btfgpu::capture::Manifest)) {
    std::fs::create_dir_all(dst).unwrap();
    for entry in std::fs::read_dir(src).unwrap() {
        let p = entry.unwrap().path();
        std::fs::copy(&p, dst.join(p.file_name().unwrap())).unwrap();
    }
    let mp = dst.join(btfgpu::capture::MANIFEST);
    let mut m: btfgpu::capture::Manifest =
        serde_json::from_str(&std::fs::read_to_string(&mp).unwrap()).unwrap();
    edit(&mut m);
    std::fs::write(&mp, serde_json::to_string(&m).unwrap()).unwrap();
}

/// The provenance sidecar of a reconstruction, as JSON.
fn sidecar(out: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(btfgpu::reconstruct::sidecar_path(out)).unwrap();
    serde_json::from_str(&text).unwrap()
}

struct Setup {
    basis_path: PathBuf,
    capture: PathBuf,
    /// Channel values of the truth, per channel rows x texels.
    truth: [Mat<f64>; 3],
}

const W: usize = 9;
const H: usize = 7;

/// A basis on 10 x 10 directions and a capture of a BTF inside its span, at the basis's
/// own directions: 40 mono and 12 rgb images.
fn setup(dir: &Path, seed: u64) -> Setup {
    setup_with(dir, seed, &|_| 1.0)
}

/// [`setup`] with image `i`'s linear values multiplied by `gain(i)` (its log Y moves by
/// `ln gain`, its chroma stays).
fn setup_with(dir: &Path, seed: u64, gain: &dyn Fn(usize) -> f64) -> Setup {
    let mut r = rng(seed);
    let set = ubo_subset(10);
    let rows = 100;
    let texels = W * H;
    let ranks = [6, 4, 4];
    let channels = ranks.map(|k| BasisChannel {
        u: Mat::from_fn(rows, k, |i, j| {
            if j == 0 {
                1.0
            } else {
                0.3 * ((i * 7 + j * 13) as f64).sin() + 0.1 * (r.random::<f64>() - 0.5)
            }
        }),
        sigma: vec![1.0; k],
        mean: None,
    });
    let basis = Basis {
        views: set.clone(),
        lights: set.clone(),
        channels,
        materials: vec!["synthetic".into()],
        residual: None,
    };
    let basis_path = dir.join("class.basis");
    basis.save(&basis_path).unwrap();
    let basis = Basis::load(&basis_path).unwrap(); // f32-rounded, as the solver sees it
    let truth: [Mat<f64>; 3] = [0, 1, 2].map(|c| {
        let k = ranks[c];
        let base = if c == 0 { -1.2 } else { 0.0 };
        let v = Mat::<f64>::from_fn(
            k,
            texels,
            |j, _| if j == 0 { base } else { 0.0 } + 0.1 * (r.random::<f64>() - 0.5),
        );
        &basis.channels[c].u * &v
    });
    let capture = dir.join("capture");
    let mut w = CaptureWriter::new(&capture, W, H, Scalar::F32).unwrap();
    for i in 0..52 {
        let kind = if i % 13 < 3 { Kind::Rgb } else { Kind::Mono };
        let row = (i * 37 + 11) % rows;
        let (v, l) = (row / 10, row % 10);
        let g = gain(i);
        let rgb: Vec<[f64; 3]> = (0..texels)
            .map(|t| {
                color::decode([truth[0][(row, t)], truth[1][(row, t)], truth[2][(row, t)]])
                    .map(|x| x * g)
            })
            .collect();
        let img = match kind {
            Kind::Rgb => Image {
                width: W,
                height: H,
                channels: 3,
                data: rgb.iter().flat_map(|p| p.map(|x| x as f32)).collect(),
            },
            Kind::Mono => Image {
                width: W,
                height: H,
                channels: 1,
                data: (0..texels)
                    .map(|t| ((truth[0][(row, t)].exp() - color::EPS) * g) as f32)
                    .collect(),
            },
        };
        w.add(kind, set.get(v), set.get(l), &img).unwrap();
    }
    w.finish().unwrap();
    Setup {
        basis_path,
        capture,
        truth,
    }
}

#[test]
fn span_member_is_recovered_on_both_backends() {
    let dir = scratch("reconstruct-exact");
    let su = setup(&dir, 3);
    for backend in ["cpu", "gpu"] {
        let out = dir.join(format!("{backend}.btf"));
        let o = btfgpu(&[
            "reconstruct",
            "--basis",
            s(&su.basis_path),
            "--capture",
            s(&su.capture),
            "--out",
            s(&out),
            "--lambda",
            "1e-6,1e-6",
            "--backend",
            backend,
            "--precision",
            "f32",
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{backend}: {err}");
        assert!(err.contains("backend:"), "{err}");
        let btf = FactorizedBtf::read(&out).unwrap();
        assert_eq!(
            (btf.width, btf.height, btf.views.len(), btf.lights.len()),
            (W, H, 10, 10)
        );
        for c in 0..3 {
            let (mut num, mut den) = (0.0, 0.0);
            for row in 0..100 {
                for t in 0..W * H {
                    let d = btf.channels[c].value(row, t) - su.truth[c][(row, t)];
                    num += d * d;
                    den += su.truth[c][(row, t)].powi(2);
                }
            }
            let rel = (num / den).sqrt();
            assert!(rel <= 1e-4, "{backend} channel {c}: relative error {rel:e}");
        }
    }
    // The sidecar records the sampling: interpolated by default, nearest when asked; at
    // the basis's own directions both give the same factors.
    let sampling_of = |out: &Path| -> String {
        sidecar(out)["sampling"]["method"]
            .as_str()
            .unwrap()
            .to_string()
    };
    assert_eq!(sampling_of(&dir.join("cpu.btf")), "interpolated");
    let nearest = dir.join("nearest.btf");
    btfgpu_ok(&[
        "reconstruct",
        "--basis",
        s(&su.basis_path),
        "--capture",
        s(&su.capture),
        "--out",
        s(&nearest),
        "--lambda",
        "1e-6,1e-6",
        "--backend",
        "cpu",
        "--precision",
        "f32",
        "--sampling",
        "nearest",
    ]);
    assert_eq!(sampling_of(&nearest), "nearest");
    let (a, b) = (
        FactorizedBtf::read(&dir.join("cpu.btf")).unwrap(),
        FactorizedBtf::read(&nearest).unwrap(),
    );
    for c in 0..3 {
        assert_eq!(a.channels[c].sxv, b.channels[c].sxv, "channel {c}");
    }
}

#[test]
fn auto_backend_falls_back_with_a_notice_or_names_a_hardware_gpu() {
    let dir = scratch("reconstruct-auto");
    let su = setup(&dir, 4);
    let out = dir.join("auto.btf");
    let o = btfgpu(&[
        "reconstruct",
        "--basis",
        s(&su.basis_path),
        "--capture",
        s(&su.capture),
        "--out",
        s(&out),
        "--lambda",
        "0.01",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let hardware = !err.contains("backend: cpu (faer)");
    assert!(
        hardware || err.contains("notice: no hardware GPU adapter found; using the CPU"),
        "{err}"
    );
    assert!(
        !err.contains("llvmpipe"),
        "auto must not pick a CPU Vulkan driver: {err}"
    );
}

/// One bad-input case of `reconstruct`: its own scratch folder, basis and capture (cases
/// edit copies, never a shared manifest), and the output it must not leave behind.
struct BadCase {
    dir: PathBuf,
    su: Setup,
    out: PathBuf,
}

impl BadCase {
    fn new(name: &str) -> Self {
        let dir = scratch(&format!("reconstruct-bad-{name}"));
        let su = setup(&dir, 5);
        let out = dir.join("out.btf");
        BadCase { dir, su, out }
    }

    fn args<'a>(&'a self, basis: &'a Path, cap: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
        let mut args = vec![
            "reconstruct",
            "--basis",
            s(basis),
            "--capture",
            s(cap),
            "--out",
            s(&self.out),
        ];
        args.extend_from_slice(extra);
        args
    }

    /// `reconstruct` on the CPU fails with every needle in its message, writing nothing.
    fn fails(&self, basis: &Path, cap: &Path, needles: &[&str]) {
        btfgpu_fails(&self.args(basis, cap, &["--backend", "cpu"]), needles);
        assert!(!self.out.exists());
    }

    /// `reconstruct` with `extra` is a usage error (clap's exit status 2) whose message
    /// holds every needle, writing nothing.
    fn usage_error(&self, extra: &[&str], needles: &[&str]) {
        let o = btfgpu(&self.args(&self.su.basis_path, &self.su.capture, extra));
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {err}");
        for n in needles {
            assert!(err.contains(n), "{extra:?}: no '{n}' in: {err}");
        }
        assert!(!self.out.exists());
    }
}

/// A pinned kernel no device runs (a workgroup of 256 as one subgroup; subgroups are 8
/// wide on lavapipe, at most 128 on GPUs).
#[test]
fn bad_input_kernel_no_device_runs() {
    let c = BadCase::new("kernel-device");
    let args = c.args(
        &c.su.basis_path,
        &c.su.capture,
        &["--backend", "gpu", "--kernel", "tex-256x32x2-sg"],
    );
    btfgpu_fails(&args, &["tex-256x32x2-sg", "subgroups"]);
    assert!(!c.out.exists());
}

/// A kernel name that is no kernel is a usage error.
#[test]
fn bad_input_kernel_name() {
    let c = BadCase::new("kernel-name");
    c.usage_error(
        &["--backend", "gpu", "--kernel", "tex-8x30x2"],
        &["not a kernel name"],
    );
}

/// Issue 19, class 3 (hangs): names the parser used to accept and a driver then compiled
/// forever are refused as usage errors, before any device is opened.
#[test]
fn bad_input_kernel_outside_the_generator() {
    let c = BadCase::new("kernel-bounds");
    for (name, needle) in [
        ("tex-8x16x64", "1024 asked"),
        ("reg-8x32x8", "256 asked"),
        ("reg-8x4x2-u4096", "4096 asked"),
        ("wg-16x16-64x8-k8", "512 asked"),
        ("wg-64x64-4x4-k8", "4096 asked"),
    ] {
        c.usage_error(
            &["--backend", "gpu", "--kernel", name],
            &["outside what btfgpu generates", needle],
        );
    }
}

/// Issue 19, class 5 (false claims): a capture whose views all lie on one zenith ring
/// cannot cross-validate lambda over rings; it used to report two rings and use 1,1.
#[test]
fn bad_input_views_on_one_ring() {
    let c = BadCase::new("one-ring");
    let one_ring = c.dir.join("one-ring");
    // Every view at the pole (the basis has it; other rings of this small basis are sparse).
    copy_capture(&c.su.capture, &one_ring, |m| {
        for e in &mut m.images {
            e.view = btfgpu::directions::Direction::from_degrees(0.0, 0.0);
        }
    });
    c.fails(
        &c.su.basis_path,
        &one_ring,
        &["one view-zenith ring", "give --lambda LY,LC"],
    );
}

/// The same for one weight: the views on several rings, but every rgb image on one; the
/// color curve would be empty and the color lambda a silent 1.
#[test]
fn bad_input_rgb_views_on_one_ring() {
    let c = BadCase::new("rgb-one-ring");
    let rgb_ring = c.dir.join("rgb-one-ring");
    copy_capture(&c.su.capture, &rgb_ring, |m| {
        for e in &mut m.images {
            if e.kind == btfgpu::capture::Kind::Rgb {
                e.view = btfgpu::directions::Direction::from_degrees(0.0, 0.0);
            }
        }
    });
    c.fails(
        &c.su.basis_path,
        &rgb_ring,
        &[
            "color samples lie on 1 view-zenith ring",
            "color lambda cannot be cross-validated",
            "give --lambda LY,LC",
        ],
    );
}

/// A basis whose directions cannot cover the capture: only the pole and the 11-degree
/// ring, while the capture reaches 23.5 degrees.
#[test]
fn bad_input_basis_does_not_cover_the_capture() {
    let c = BadCase::new("small-basis");
    let mut small = Basis::load(&c.su.basis_path).unwrap();
    small.views = DirectionSet::new(small.views.as_slice()[..7].to_vec());
    small.lights = DirectionSet::new(small.lights.as_slice()[..7].to_vec());
    for ch in &mut small.channels {
        ch.u = ch.u.subrows(0, 49).to_owned();
    }
    let small_path = c.dir.join("small.basis");
    small.save(&small_path).unwrap();
    c.fails(
        &small_path,
        &c.su.capture,
        &["the basis's direction set does not cover this capture"],
    );
}

/// A capture direction outside the hemisphere.
#[test]
fn bad_input_direction_outside_the_hemisphere() {
    let c = BadCase::new("hemisphere");
    let bad = c.dir.join("below");
    copy_capture(&c.su.capture, &bad, |m| {
        let phi = m.images[3].view.phi;
        m.images[3].view = btfgpu::directions::Direction::new(100f64.to_radians(), phi);
    });
    c.fails(&c.su.basis_path, &bad, &["not in the sample hemisphere"]);
}

/// An image of another size than the manifest says, named in the message.
#[test]
fn bad_input_image_of_the_wrong_size() {
    let c = BadCase::new("image-size");
    let bad = c.dir.join("wide");
    let mut first = None;
    copy_capture(&c.su.capture, &bad, |m| {
        first = Some((m.images[0].file.clone(), m.images[0].kind));
    });
    let (first, kind) = first.unwrap();
    let (channels, names): (usize, &[&str]) = match kind {
        Kind::Rgb => (3, &["R", "G", "B"]),
        Kind::Mono => (1, &["Y"]),
    };
    let img = Image {
        width: W + 2,
        height: H,
        channels,
        data: vec![0.5; (W + 2) * H * channels],
    };
    btfgpu::formats::image::write_exr(&bad.join(&first), &img, names, Scalar::F32).unwrap();
    c.fails(&c.su.basis_path, &bad, &[&first, "the manifest says 9x7"]);
}

/// A file that is no basis.
#[test]
fn bad_input_not_a_basis() {
    let c = BadCase::new("not-basis");
    let not_basis = c.dir.join("x.basis");
    std::fs::write(&not_basis, b"garbage").unwrap();
    c.fails(
        &not_basis,
        &c.su.capture,
        &["x.basis", "not a btfgpu basis"],
    );
}

/// A negative lambda: a command-line error that says why.
#[test]
fn bad_input_negative_lambda() {
    let c = BadCase::new("lambda");
    c.usage_error(&["--lambda", "-1,5"], &["lambda must be finite and >= 0"]);
}

#[test]
fn confidence_map_as_json_and_png() {
    let dir = scratch("reconstruct-confidence");
    let su = setup(&dir, 5);
    let run = |out: &Path, conf: &Path| {
        btfgpu(&[
            "reconstruct",
            "--basis",
            s(&su.basis_path),
            "--capture",
            s(&su.capture),
            "--out",
            s(out),
            "--lambda",
            "0.1,0.1",
            "--backend",
            "cpu",
            "--confidence",
            s(conf),
        ])
    };
    let json = dir.join("conf.json");
    let o = run(&dir.join("a.btf"), &json);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["format"], "btfgpu-confidence");
    assert_eq!(
        (v["views"].as_u64(), v["lights"].as_u64()),
        (Some(10), Some(10))
    );
    let chans = v["channels"].as_array().unwrap();
    assert_eq!(chans.len(), 3);
    for c in chans {
        let sd = c["sd"].as_array().unwrap();
        assert_eq!(sd.len(), 100);
        assert!(sd.iter().all(|x| x.as_f64().is_some_and(|x| x >= 0.0)));
        let pf = c["prior_fraction"].as_array().unwrap();
        // Rows the capture sampled are constrained, others are not: the fractions differ.
        let (lo, hi) = pf
            .iter()
            .map(|x| x.as_f64().unwrap())
            .fold((1.0f64, 0.0f64), |(a, b), x| (a.min(x), b.max(x)));
        assert!(lo < hi, "{lo} {hi}");
    }
    let png = dir.join("conf.png");
    let o = run(&dir.join("b.btf"), &png);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let img = image::open(&png).unwrap().to_rgb8();
    let first = *img.get_pixel(0, 0);
    assert!(img.pixels().any(|p| *p != first), "blank confidence map");
    // A name that is neither .json nor .png: refused before any work, nothing written.
    let bad = dir.join("conf.txt");
    let out = dir.join("c.btf");
    let o = run(&out, &bad);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("conf.txt") && err.contains(".json or .png"),
        "{err}"
    );
    assert!(!out.exists() && !bad.exists());
}

#[test]
fn tiles_merge_into_the_one_shot_file_bitwise() {
    let dir = scratch("reconstruct-tiles");
    let su = setup(&dir, 6);
    let rec = |out: &Path, extra: &[&str]| {
        let mut args = vec![
            "reconstruct",
            "--basis",
            s(&su.basis_path),
            "--capture",
            s(&su.capture),
            "--out",
            s(out),
        ];
        args.extend_from_slice(extra);
        btfgpu_ok(&args);
    };
    for backend in ["cpu", "gpu"] {
        let full = dir.join(format!("{backend}-full.btf"));
        rec(&full, &["--backend", backend]);
        // Three tiles of 7 rows (2, 2 and 3 rows), each its own process.
        let tiles: Vec<std::path::PathBuf> = (0..3)
            .map(|i| dir.join(format!("{backend}-tile{i}.btf")))
            .collect();
        for (i, t) in tiles.iter().enumerate() {
            rec(t, &["--backend", backend, "--tile", &format!("{i}/3")]);
            let side = sidecar(t);
            assert_eq!(side["tile"]["index"], i);
            // Where the time went, stage by stage.
            let stages: Vec<&str> = side["stages"]
                .as_array()
                .unwrap()
                .iter()
                .map(|p| p[0].as_str().unwrap())
                .collect();
            // The solve's own phases, per backend.
            let phases: &[&str] = if backend == "cpu" {
                &[
                    "solve: inverse",
                    "solve: gather",
                    "solve: multiply",
                    "solve: flagged",
                ]
            } else {
                &[
                    "solve: inverse",
                    "solve: kernels",
                    "solve: readback",
                    "solve: flagged",
                ]
            };
            for stage in ["load", "lambda", "solve", "write"].iter().chain(phases) {
                assert!(stages.contains(stage), "{stages:?}");
            }
            assert_eq!(FactorizedBtf::read(t).unwrap().height, [2, 2, 3][i]);
        }
        let merged = dir.join(format!("{backend}-merged.btf"));
        // Any order.
        btfgpu_ok(&[
            "merge",
            "--out",
            s(&merged),
            s(&tiles[2]),
            s(&tiles[0]),
            s(&tiles[1]),
        ]);
        assert_eq!(
            std::fs::read(&full).unwrap(),
            std::fs::read(&merged).unwrap(),
            "{backend}: merged tiles differ from the one-shot file"
        );
        // Refusals: a missing tile, a tile given twice, a whole reconstruction.
        let out = dir.join(format!("{backend}-bad.btf"));
        btfgpu_fails(
            &["merge", "--out", s(&out), s(&tiles[0]), s(&tiles[2])],
            &["missing [1/3]"],
        );
        btfgpu_fails(
            &[
                "merge",
                "--out",
                s(&out),
                s(&tiles[0]),
                s(&tiles[0]),
                s(&tiles[2]),
            ],
            &["given twice [0/3]"],
        );
        btfgpu_fails(
            &["merge", "--out", s(&out), s(&full)],
            &["full.btf", "not a tile"],
        );
        assert!(!out.exists());
        // A tile written before the rule was named `interpolated` (its sidecar says
        // `barycentric`) is the same reconstruction; a tile of another rule is not.
        let side_path = btfgpu::reconstruct::sidecar_path(&tiles[1]);
        let side_text = std::fs::read_to_string(&side_path).unwrap();
        let mut side: serde_json::Value = serde_json::from_str(&side_text).unwrap();
        assert_eq!(side["sampling"]["method"], "interpolated");
        for (method, merges) in [("barycentric", true), ("nearest", false)] {
            side["sampling"]["method"] = serde_json::json!(method);
            std::fs::write(&side_path, serde_json::to_string_pretty(&side).unwrap()).unwrap();
            let args = [
                "merge",
                "--out",
                s(&out),
                s(&tiles[0]),
                s(&tiles[1]),
                s(&tiles[2]),
            ];
            if merges {
                btfgpu_ok(&args);
                assert_eq!(std::fs::read(&full).unwrap(), std::fs::read(&out).unwrap());
                std::fs::remove_file(&out).unwrap();
                let _ = std::fs::remove_file(btfgpu::reconstruct::sidecar_path(&out));
            } else {
                btfgpu_fails(&args, &["its sampling differs"]);
                assert!(!out.exists());
            }
        }
        std::fs::write(&side_path, &side_text).unwrap();
    }
    // Tiles from different backends merge, with a warning, and the sidecar says so.
    let mixed = dir.join("mixed-backends.btf");
    let tiles: Vec<String> = ["cpu", "gpu", "cpu"]
        .iter()
        .enumerate()
        .map(|(i, b)| dir.join(format!("{b}-tile{i}.btf")).display().to_string())
        .collect();
    let out = common::btfgpu(&["merge", "--out", s(&mixed), &tiles[0], &tiles[1], &tiles[2]]);
    assert!(out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("different backends"), "{err}");
    let side = sidecar(&mixed);
    assert!(
        side["backend"].as_str().unwrap().starts_with("mixed: "),
        "{side}"
    );
    assert_eq!(side["tile_backends"].as_array().unwrap().len(), 3);
    // Tiles made with different weights are refused.
    let a = dir.join("l1-tile0.btf");
    let b = dir.join("l2-tile1.btf");
    rec(
        &a,
        &["--backend", "cpu", "--lambda", "0.1", "--tile", "0/2"],
    );
    rec(
        &b,
        &["--backend", "cpu", "--lambda", "0.2", "--tile", "1/2"],
    );
    let out = dir.join("mixed.btf");
    btfgpu_fails(
        &["merge", "--out", s(&out), s(&a), s(&b)],
        &["l2-tile1.btf", "lambda differs"],
    );
    assert!(!out.exists());
    // And tiles made with different tap anchors.
    let c = dir.join("anchored-tile1.btf");
    rec(
        &c,
        &[
            "--backend",
            "cpu",
            "--lambda",
            "0.1",
            "--tile",
            "1/2",
            "--anchor",
            "0.3",
        ],
    );
    btfgpu_fails(
        &["merge", "--out", s(&out), s(&a), s(&c)],
        &["anchored-tile1.btf", "sampling differs"],
    );
    assert!(!out.exists());
    // More tiles than rows; also where that tile has rows (issue 19, class 4:
    // 99999998/99999999 of 7 rows is row 6).
    for tile in ["0/8", "99999998/99999999"] {
        btfgpu_fails(
            &[
                "reconstruct",
                "--basis",
                s(&su.basis_path),
                "--capture",
                s(&su.capture),
                "--out",
                s(&dir.join("x.btf")),
                "--tile",
                tile,
            ],
            &[tile, "at most 7 tiles"],
        );
    }
    assert!(!dir.join("x.btf").exists());
    // Issue 19, class 4: tiles of two different captures of the same size are refused
    // (the capture's digest is in every sidecar).
    let other = dir.join("other-capture");
    copy_capture(&su.capture, &other, |m| {
        let l = m.images[0].light.to_degrees();
        m.images[0].light = btfgpu::directions::Direction::from_degrees(l.0, l.1 + 1.0);
    });
    let theirs = dir.join("other-tile1.btf");
    btfgpu_ok(&[
        "reconstruct",
        "--basis",
        s(&su.basis_path),
        "--capture",
        s(&other),
        "--out",
        s(&theirs),
        "--backend",
        "cpu",
        "--tile",
        "1/3",
    ]);
    let ours: Vec<std::path::PathBuf> = (0..3)
        .map(|i| dir.join(format!("cpu-tile{i}.btf")))
        .collect();
    let out = dir.join("two-captures.btf");
    btfgpu_fails(
        &[
            "merge",
            "--out",
            s(&out),
            s(&ours[0]),
            s(&theirs),
            s(&ours[2]),
        ],
        &[
            "other-tile1.btf",
            "capture (its manifest or image files differ)",
        ],
    );
    assert!(!out.exists());
    // Issue 19, class 4, second round: the same manifest, byte for byte, with the pixels
    // of two images swapped (files of equal length): the digest covers the pixels.
    let swapped = dir.join("swapped-pixels");
    std::fs::create_dir_all(&swapped).unwrap();
    for entry in std::fs::read_dir(&su.capture).unwrap() {
        let p = entry.unwrap().path();
        std::fs::copy(&p, swapped.join(p.file_name().unwrap())).unwrap();
    }
    let m = btfgpu::capture::Capture::open(&swapped).unwrap().manifest;
    let (a0, a1) = (0..m.images.len())
        .flat_map(|i| (i + 1..m.images.len()).map(move |j| (i, j)))
        .find(|&(i, j)| {
            let (p, q) = (
                swapped.join(&m.images[i].file),
                swapped.join(&m.images[j].file),
            );
            m.images[i].kind == m.images[j].kind
                && std::fs::read(&p).unwrap() != std::fs::read(&q).unwrap()
                && std::fs::metadata(&p).unwrap().len() == std::fs::metadata(&q).unwrap().len()
        })
        .expect("two images of one kind and length");
    let (p, q) = (
        swapped.join(&m.images[a0].file),
        swapped.join(&m.images[a1].file),
    );
    let (bp, bq) = (std::fs::read(&p).unwrap(), std::fs::read(&q).unwrap());
    std::fs::write(&p, bq).unwrap();
    std::fs::write(&q, bp).unwrap();
    let theirs2 = dir.join("swapped-tile1.btf");
    btfgpu_ok(&[
        "reconstruct",
        "--basis",
        s(&su.basis_path),
        "--capture",
        s(&swapped),
        "--out",
        s(&theirs2),
        "--backend",
        "cpu",
        "--tile",
        "1/3",
    ]);
    btfgpu_fails(
        &[
            "merge",
            "--out",
            s(&out),
            s(&ours[0]),
            s(&theirs2),
            s(&ours[2]),
        ],
        &[
            "swapped-tile1.btf",
            "capture (its manifest or image files differ)",
        ],
    );
    assert!(!out.exists());
    // A tile's .btf beside another tile's sidecar: its SHA-256 is not the sidecar's.
    let impostor = dir.join("impostor.btf");
    std::fs::copy(&ours[0], &impostor).unwrap();
    std::fs::copy(
        btfgpu::reconstruct::sidecar_path(&ours[1]),
        btfgpu::reconstruct::sidecar_path(&impostor),
    )
    .unwrap();
    btfgpu_fails(
        &[
            "merge",
            "--out",
            s(&out),
            s(&ours[0]),
            s(&impostor),
            s(&ours[2]),
        ],
        &["impostor.btf", "is not the file its sidecar", "SHA-256"],
    );
    assert!(!out.exists());
    // A sidecar without the tile's hash (an older btfgpu's): refused, with what to do.
    let old_tile = dir.join("old-tile1.btf");
    std::fs::copy(&ours[1], &old_tile).unwrap();
    let mut v = sidecar(&ours[1]);
    v["tile"].as_object_mut().unwrap().remove("sha256");
    std::fs::write(
        btfgpu::reconstruct::sidecar_path(&old_tile),
        serde_json::to_string(&v).unwrap(),
    )
    .unwrap();
    btfgpu_fails(
        &[
            "merge",
            "--out",
            s(&out),
            s(&ours[0]),
            s(&old_tile),
            s(&ours[2]),
        ],
        &["records no SHA-256", "reconstruct the tile again"],
    );
    assert!(!out.exists());
    // A sidecar claiming a huge tile count: a short error, not gigabytes of tile names.
    let side_path = btfgpu::reconstruct::sidecar_path(&theirs);
    let mut v = sidecar(&theirs);
    v["tile"]["count"] = 99_999_999.into();
    std::fs::write(&side_path, serde_json::to_string(&v).unwrap()).unwrap();
    let err = btfgpu_fails(
        &["merge", "--out", s(&out), s(&theirs)],
        &["at most as many tiles as it has rows"],
    );
    assert!(err.len() < 2000, "{} bytes of error", err.len());
    assert!(!out.exists());
}

/// `--weights luminance|luminance2`: every image weighs by its mean linear luminance over
/// the median image's (or its square), the same weight for all texels; the result is the
/// weighted Tikhonov solution `(A^T W A + lambda^2 I)^-1 A^T W b`, written out here
/// independently, on both backends; the sidecar records the rule, and the weights change
/// the result (against `uniform`) where lambda shrinks it.
#[test]
fn weighted_fit_is_the_weighted_normal_equations_on_both_backends() {
    let dir = scratch("reconstruct-weights");
    // Images from about 1/20 to 20 times as bright as the median one.
    let gain = |i: usize| (3.0 * ((i * 7) as f64).sin()).exp();
    let su = setup_with(&dir, 5, &gain);
    let basis = Basis::load(&su.basis_path).unwrap();
    let lambda = 4.0;
    let run = |backend: &str, weights: &str| -> FactorizedBtf {
        let out = dir.join(format!("{backend}-{weights}.btf"));
        btfgpu_ok(&[
            "reconstruct",
            "--basis",
            s(&su.basis_path),
            "--capture",
            s(&su.capture),
            "--out",
            s(&out),
            "--lambda",
            &format!("{lambda},{lambda}"),
            "--backend",
            backend,
            "--precision",
            "f32",
            "--weights",
            weights,
        ]);
        assert_eq!(sidecar(&out)["sampling"]["weights"], weights);
        FactorizedBtf::read(&out).unwrap()
    };
    // The images as setup() wrote them: row, kind, mean linear luminance.
    let texels = W * H;
    let images: Vec<(usize, bool, f64, f64)> = (0..52)
        .map(|i| {
            let row = (i * 37 + 11) % 100;
            let y = (0..texels)
                .map(|t| (su.truth[0][(row, t)].exp() - color::EPS) * gain(i))
                .sum::<f64>()
                / texels as f64;
            (row, i % 13 < 3, y, gain(i).ln())
        })
        .collect();
    let mut ys: Vec<f64> = images.iter().map(|x| x.2).collect();
    ys.sort_by(f64::total_cmp);
    let median = ys[ys.len() / 2];
    let uniform = run("cpu", "uniform");
    for (weights, power) in [("luminance", 1), ("luminance2", 2)] {
        let cpu = run("cpu", weights);
        let gpu = run("gpu", weights);
        let mut moved: f64 = 0.0;
        for c in 0..3 {
            let k = basis.channels[c].rank();
            let samples: Vec<&(usize, bool, f64, f64)> =
                images.iter().filter(|x| c == 0 || x.1).collect();
            let a = Mat::<f64>::from_fn(samples.len(), k, |i, j| {
                basis.channels[c].u[(samples[i].0, j)]
            });
            let w: Vec<f64> = samples.iter().map(|x| (x.2 / median).powi(power)).collect();
            let mut g = Mat::<f64>::zeros(k, k);
            for i in 0..samples.len() {
                for p in 0..k {
                    for q in 0..k {
                        g[(p, q)] += w[i] * a[(i, p)] * a[(i, q)];
                    }
                }
            }
            for p in 0..k {
                g[(p, p)] += lambda * lambda;
            }
            // log Y moves by ln gain; U/Y and V/Y do not.
            let b = Mat::<f64>::from_fn(samples.len(), texels, |i, t| {
                let shift = if c == 0 { samples[i].3 } else { 0.0 };
                w[i] * (su.truth[c][(samples[i].0, t)] + shift)
            });
            let rhs = a.transpose() * &b;
            let want = g.full_piv_lu().solve(&rhs);
            for t in 0..texels {
                for j in 0..k {
                    let x = want[(j, t)];
                    let (got_c, got_g) = (
                        cpu.channels[c].sxv[t * k + j],
                        gpu.channels[c].sxv[t * k + j],
                    );
                    let tol = 2e-3 * x.abs().max(0.05);
                    assert!(
                        (got_c - x).abs() <= tol,
                        "{weights} c{c} t{t} j{j}: cpu {got_c} vs {x}"
                    );
                    assert!(
                        (got_g - got_c).abs() <= tol,
                        "{weights} c{c} t{t} j{j}: gpu {got_g} vs cpu {got_c}"
                    );
                    moved = moved.max((got_c - uniform.channels[c].sxv[t * k + j]).abs());
                }
            }
        }
        assert!(
            moved > 1e-3,
            "{weights}: the weights changed nothing ({moved:e})"
        );
    }
}

/// The cross-validation's variants (`bench fidelity` scores them): light-zenith folds add
/// one fold per light ring beside the view rings and move the choice; scoring held-out
/// samples at their nearest stored row is the same as scoring their blend when every
/// image sits on a stored direction (as here), so the choice is unchanged.
#[test]
fn lambda_cross_validation_variants() {
    use btfgpu::solve::{choose_lambda, AutoLambda, SampleMap};
    let dir = scratch("reconstruct-cv-variants");
    let su = setup(&dir, 8);
    let basis = Basis::load(&su.basis_path).unwrap();
    let capture = btfgpu::capture::Capture::open(&su.capture).unwrap();
    let stack = btfgpu::reconstruct::load_stack(&capture).unwrap();
    let sampling = SampleMap::with_rule(
        &capture.manifest.images,
        &basis,
        btfgpu::directions::SamplingRule::Interpolated,
    )
    .unwrap();
    let base = choose_lambda(&basis, &stack, &sampling, &AutoLambda::default()).unwrap();
    let lights = choose_lambda(
        &basis,
        &stack,
        &sampling,
        &AutoLambda {
            light_folds: true,
            ..AutoLambda::default()
        },
    )
    .unwrap();
    let rings = |set: &DirectionSet| {
        let mut r: Vec<i64> = set
            .as_slice()
            .iter()
            .map(|d| (d.theta.to_degrees() / 7.5).round() as i64)
            .collect();
        r.sort_unstable();
        r.dedup();
        r.len()
    };
    assert!(rings(&basis.lights) >= 2);
    assert!(
        lights.folds > base.folds,
        "light folds: {} vs {}",
        lights.folds,
        base.folds
    );
    assert_ne!(lights.curves[0].points, base.curves[0].points);
    let rows = choose_lambda(
        &basis,
        &stack,
        &sampling,
        &AutoLambda {
            score_rows: true,
            ..AutoLambda::default()
        },
    )
    .unwrap();
    assert_eq!(rows.lambda, base.lambda);
    // The curve's minimum: never above the one-standard-error rule's choice, and the
    // lowest point of each curve.
    let min = choose_lambda(
        &basis,
        &stack,
        &sampling,
        &AutoLambda {
            minimum: true,
            ..AutoLambda::default()
        },
    )
    .unwrap();
    assert_eq!((min.rule, base.rule), ("minimum", "one-standard-error"));
    for (m, b) in min.curves.iter().zip(&base.curves) {
        assert!(
            m.chosen <= b.chosen,
            "{}: {} > {}",
            m.weight,
            m.chosen,
            b.chosen
        );
        let lowest = m
            .points
            .iter()
            .min_by(|p, q| p.error.total_cmp(&q.error))
            .unwrap();
        assert_eq!(m.chosen, lowest.lambda, "{}", m.weight);
    }
}

/// The tap anchors (`reconstruct --anchor K`) are what their documentation says: the
/// shared inverse with the anchors equals the least-squares fit over the samples plus one
/// virtual sample per tap row (the sample's value, weight `epsilon w_j`, `epsilon = K /
/// (1 - K)`) with lambda scaled by `sqrt(1 + epsilon)`; under nearest sampling (one tap a
/// sample) they add nothing.
#[test]
fn tap_anchors_are_the_augmented_least_squares() {
    use btfgpu::solve::SampleMap;
    let dir = scratch("reconstruct-anchors");
    let su = setup(&dir, 9);
    let basis = Basis::load(&su.basis_path).unwrap();
    let capture = btfgpu::capture::Capture::open(&su.capture).unwrap();
    let mut sampling = SampleMap::with_rule(
        &capture.manifest.images,
        &basis,
        btfgpu::directions::SamplingRule::Nearest,
    )
    .unwrap();
    let u = basis.channels[0].u.as_ref();
    let (rows, k) = (u.nrows(), u.ncols());
    let n = sampling.len(0);
    let all: Vec<usize> = (0..n).collect();
    sampling.anchor = 0.4;
    assert!(sampling.spread_gram(u, 0, &all).norm_max() == 0.0);
    // Two or three taps per image, as interpolated sampling gives off the stored directions.
    let mut r = rng(90);
    for taps in sampling.taps.iter_mut() {
        let row = taps[0].0;
        let w = r.random_range(0.3..0.8);
        let other = (row + r.random_range(1..rows)) % rows;
        *taps = vec![
            (row, w),
            (other, (1.0 - w) * 0.7),
            ((other + 1) % rows, (1.0 - w) * 0.3),
        ];
    }
    let (kappa, lambda) = (0.4, 0.7);
    let eps = kappa / (1.0 - kappa);
    let m = sampling.inverse(u, 0, None, lambda).unwrap();
    let b: Vec<f64> = (0..n).map(|_| r.random_range(-1.0..1.0)).collect();
    let got: Vec<f64> = (0..k)
        .map(|j| (0..n).map(|s| m[(j, s)] * b[s]).sum())
        .collect();
    // The augmented problem, written out.
    let a = sampling.design(u, 0, &all);
    let mut g = a.transpose() * &a;
    let mut rhs: Vec<f64> = (0..k)
        .map(|j| (0..n).map(|s| a[(s, j)] * b[s]).sum())
        .collect();
    for (s, &bs) in b.iter().enumerate() {
        for &(row, w) in &sampling.taps[sampling.images[0][s]] {
            for i in 0..k {
                rhs[i] += eps * w * u[(row, i)] * bs;
                for j in 0..k {
                    g[(i, j)] += eps * w * u[(row, i)] * u[(row, j)];
                }
            }
        }
    }
    for i in 0..k {
        g[(i, i)] += lambda * lambda * (1.0 + eps);
    }
    let want = g
        .llt(faer::Side::Lower)
        .unwrap()
        .solve(Mat::from_fn(k, 1, |i, _| rhs[i]));
    let mut moved = 0.0f64;
    sampling.anchor = 0.0;
    let plain = sampling.inverse(u, 0, None, lambda).unwrap();
    for j in 0..k {
        let scale = want[(j, 0)].abs().max(1.0);
        assert!(
            (got[j] - want[(j, 0)]).abs() <= 1e-9 * scale,
            "coefficient {j}: {} vs {}",
            got[j],
            want[(j, 0)]
        );
        let p: f64 = (0..n).map(|s| plain[(j, s)] * b[s]).sum();
        moved = moved.max((p - got[j]).abs());
    }
    assert!(moved > 1e-3, "the anchors changed nothing ({moved:e})");
    // On the command line: recorded in the sidecar, with the lambda rule; a weight
    // outside [0, 1) refused.
    let out = dir.join("anchored.btf");
    let args = |anchor: &'static str| {
        vec![
            "reconstruct".to_string(),
            "--basis".into(),
            s(&su.basis_path).into(),
            "--capture".into(),
            s(&su.capture).into(),
            "--out".into(),
            s(&out).into(),
            "--backend".into(),
            "cpu".into(),
            "--lambda".into(),
            "auto-min".into(),
            "--anchor".into(),
            anchor.into(),
        ]
    };
    let a = args("0.3");
    let o = btfgpu(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("minimum rule"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let side = sidecar(&out);
    assert_eq!(side["sampling"]["anchor"], 0.3);
    assert_eq!(side["lambda"]["choice"]["rule"], "minimum");
    std::fs::remove_file(&out).unwrap();
    std::fs::remove_file(btfgpu::reconstruct::sidecar_path(&out)).unwrap();
    for bad in ["1", "-0.1", "nan", "x"] {
        let a = args(bad);
        let o = btfgpu(&a.iter().map(String::as_str).collect::<Vec<_>>());
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "--anchor {bad}: {err}");
        assert!(
            err.contains("--anchor") && !err.contains("panicked"),
            "{err}"
        );
        assert!(!out.exists());
    }
}
