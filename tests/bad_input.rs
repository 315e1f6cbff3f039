//! The numbered bad-input and output cases of the layering issue, each on the real binary:
//! exit status, a message naming the file and what is wrong, no panic, nothing left
//! behind, inputs untouched. Test names carry the case number.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use btfgpu::basis::{Basis, BasisChannel};
use btfgpu::capture::{CaptureWriter, Kind, Manifest, MANIFEST};
use btfgpu::directions::{Direction, DirectionSet};
use btfgpu::formats::dfmf::FactorizedBtf;
use btfgpu::formats::image::{write_exr, Image};
use btfgpu::formats::Scalar;
use common::*;
use faer::Mat;

const W: usize = 6;
const H: usize = 5;

/// A basis on 10 x 10 directions and a capture at its own directions (mono and rgb).
struct Fixture {
    basis: PathBuf,
    capture: PathBuf,
    set: DirectionSet,
}

fn basis_on(set: &DirectionSet, u: impl Fn(usize, usize) -> f64) -> Basis {
    let rows = set.len() * set.len();
    Basis {
        views: set.clone(),
        lights: set.clone(),
        channels: [4, 3, 3].map(|k| BasisChannel {
            u: Mat::from_fn(rows, k, &u),
            sigma: vec![1.0; k],
            mean: None,
        }),
        materials: vec!["m".into()],
        residual: None,
    }
}

fn rgb(value: f32) -> Image {
    Image {
        width: W,
        height: H,
        channels: 3,
        data: (0..W * H * 3).map(|i| value + 0.002 * i as f32).collect(),
    }
}

fn mono(value: f32) -> Image {
    Image {
        width: W,
        height: H,
        channels: 1,
        data: (0..W * H).map(|i| value + 0.003 * i as f32).collect(),
    }
}

fn fixture(root: &Path, with_rgb: bool) -> Fixture {
    let set = ubo_subset(10);
    let basis = basis_on(&set, |i, j| {
        if j == 0 {
            1.0
        } else {
            ((i * 7 + j * 13) as f64).sin() * 0.3
        }
    });
    let basis_path = root.join("class.basis");
    basis.save(&basis_path).unwrap();
    let capture = root.join("capture");
    let mut w = CaptureWriter::new(&capture, W, H, Scalar::F32).unwrap();
    for i in 0..30 {
        let row = (i * 37 + 11) % 100;
        let (v, l) = (set.get(row / 10), set.get(row % 10));
        if with_rgb && i % 5 == 0 {
            w.add(Kind::Rgb, v, l, &rgb(0.2)).unwrap();
        } else {
            w.add(Kind::Mono, v, l, &mono(0.2)).unwrap();
        }
    }
    w.finish().unwrap();
    Fixture {
        basis: basis_path,
        capture,
        set,
    }
}

/// A dense rgb capture of 2 views x 2 lights in `root/dense`.
fn dense_capture(root: &Path) -> PathBuf {
    let dense = root.join("dense");
    let mut w = CaptureWriter::new(&dense, W, H, Scalar::F16).unwrap();
    for v in [0.0, 30.0] {
        for l in [10.0, 50.0] {
            w.add(
                Kind::Rgb,
                Direction::from_degrees(v, 0.0),
                Direction::from_degrees(l, 90.0),
                &rgb(0.3),
            )
            .unwrap();
        }
    }
    w.finish().unwrap()
}

fn reconstruct_args<'a>(f: &'a Fixture, out: &'a Path) -> Vec<&'a str> {
    vec![
        "reconstruct",
        "--basis",
        s(&f.basis),
        "--capture",
        s(&f.capture),
        "--out",
        s(out),
        "--lambda",
        "1",
        "--backend",
        "cpu",
    ]
}

/// No `.btfgpu-partial-*` anywhere under `dir`.
fn no_partials(dir: &Path) {
    for e in std::fs::read_dir(dir).unwrap() {
        let e = e.unwrap();
        let name = e.file_name().to_string_lossy().into_owned();
        assert!(!name.starts_with(".btfgpu-partial"), "left behind: {name}");
        if e.file_type().unwrap().is_dir() {
            no_partials(&e.path());
        }
    }
}

/// Runs the binary and asserts exit status 2 (clap's malformed command line), no panic.
fn btfgpu_usage_error(args: &[&str], needle: &str) {
    let out = btfgpu(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.contains(needle), "expected {needle:?} in: {err}");
}

fn small_btf(root: &Path, name: &str, seed: u64) -> PathBuf {
    let set = ubo_subset(10);
    let p = root.join(name);
    random_btf(&set, &set, W, H, [3, 2, 2], Scalar::F32, seed)
        .write(&p)
        .unwrap();
    p
}

#[test]
fn case_01_outputs_that_are_not_regular_files_are_refused_and_modes_kept() {
    use std::os::unix::fs::{FileTypeExt, PermissionsExt};
    let root = scratch("bad-01");
    let f = fixture(&root, true);
    // A FIFO.
    let fifo = root.join("pipe.btf");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    btfgpu_fails(
        &reconstruct_args(&f, &fifo),
        &["pipe.btf", "a FIFO", "not a regular file"],
    );
    assert!(std::fs::symlink_metadata(&fifo)
        .unwrap()
        .file_type()
        .is_fifo());
    // A symbolic link (to a file that must stay as it is).
    let target = root.join("target.btf");
    std::fs::write(&target, b"keep").unwrap();
    let link = root.join("link.btf");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    btfgpu_fails(&reconstruct_args(&f, &link), &["link.btf", "symbolic link"]);
    assert!(std::fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
    assert_eq!(std::fs::read(&target).unwrap(), b"keep");
    // A folder.
    let dir = root.join("folder.btf");
    std::fs::create_dir(&dir).unwrap();
    btfgpu_fails(&reconstruct_args(&f, &dir), &["folder.btf", "a folder"]);
    assert!(dir.is_dir());
    // A replaced regular file keeps its mode; a new one gets the umask's (not 0600).
    let out = root.join("out.btf");
    std::fs::write(&out, b"old").unwrap();
    std::fs::set_permissions(&out, std::fs::Permissions::from_mode(0o640)).unwrap();
    btfgpu_ok(&reconstruct_args(&f, &out));
    let mode = std::fs::metadata(&out).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o640);
    assert!(FactorizedBtf::read(&out).is_ok());
    let fresh = root.join("fresh.btf");
    btfgpu_ok(&reconstruct_args(&f, &fresh));
    let mode = std::fs::metadata(&fresh).unwrap().permissions().mode() & 0o777;
    assert_ne!(mode, 0o600, "a new output gets the umask's mode");
    assert!(mode & 0o044 != 0 || mode & 0o022 == 0, "mode {mode:o}");
    no_partials(&root);
}

#[test]
fn case_02_an_output_equal_to_or_inside_an_input_is_refused() {
    let root = scratch("bad-02");
    let f = fixture(&root, true);
    let basis_bytes = std::fs::read(&f.basis).unwrap();
    let manifest = f.capture.join(MANIFEST);
    let manifest_bytes = std::fs::read(&manifest).unwrap();
    btfgpu_fails(
        &reconstruct_args(&f, &f.basis),
        &["class.basis", "would overwrite the input"],
    );
    btfgpu_fails(
        &reconstruct_args(&f, &manifest),
        &["manifest.json", "would overwrite the input"],
    );
    let a = small_btf(&root, "a.btf", 1);
    let b = small_btf(&root, "b.btf", 2);
    let a_bytes = std::fs::read(&a).unwrap();
    btfgpu_fails(
        &["basis", "--out", s(&a), s(&a), s(&b), "--rank", "2"],
        &["a.btf", "would overwrite the input"],
    );
    // A dense capture for compress.
    let dense = dense_capture(&root);
    let dense_manifest = std::fs::read(dense.join(MANIFEST)).unwrap();
    btfgpu_fails(
        &[
            "compress",
            s(&dense),
            "-c",
            "2",
            "--out",
            s(&dense.join(MANIFEST)),
        ],
        &["manifest.json", "would overwrite the input"],
    );
    assert_eq!(std::fs::read(&f.basis).unwrap(), basis_bytes);
    assert_eq!(std::fs::read(&manifest).unwrap(), manifest_bytes);
    assert_eq!(std::fs::read(&a).unwrap(), a_bytes);
    assert_eq!(std::fs::read(dense.join(MANIFEST)).unwrap(), dense_manifest);
    no_partials(&root);
}

#[test]
fn case_03_component_counts_are_capped_by_the_data_rank() {
    let root = scratch("bad-03");
    let class = root.join("class");
    let out = btfgpu(&[
        "synth",
        "--class",
        "leather",
        "--size",
        "4x4",
        "--directions",
        "ubo2003",
        "--components",
        "100000",
        "--out",
        s(&class),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("warning: 100000 components requested"),
        "{err}"
    );
    let info: serde_json::Value = serde_json::from_str(&btfgpu_ok(&[
        "info",
        s(&class.join("leather-01.btf")),
        "--json",
    ]))
    .unwrap();
    // 4 x 4 texels: rank at most 16.
    assert_eq!(info["components"], 16, "{info}");
    let size = std::fs::metadata(class.join("leather-01.btf"))
        .unwrap()
        .len();
    assert!(size < 2_000_000, "{size} bytes");
    // compress -c 1000 of a 4-row dense capture stores 4.
    let dense = dense_capture(&root);
    let c = root.join("c.btf");
    let out = btfgpu(&["compress", s(&dense), "-c", "1000", "--out", s(&c)]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("1000 components requested"), "{err}");
    let info: serde_json::Value =
        serde_json::from_str(&btfgpu_ok(&["info", s(&c), "--json"])).unwrap();
    assert_eq!(info["components"], 4, "{info}");
}

#[test]
fn case_04_shot_noise_with_a_huge_photon_count_does_not_panic() {
    let root = scratch("bad-04");
    let mat = small_btf(&root, "m.btf", 4);
    let dense_set = root.join("set.json");
    // Directions of the BTF itself, so the capture maps exactly.
    let set = ubo_subset(10);
    let pairs: Vec<[f64; 2]> = set
        .as_slice()
        .iter()
        .map(|d| [d.theta.to_degrees(), d.phi.to_degrees()])
        .collect();
    std::fs::write(&dense_set, serde_json::to_string(&pairs).unwrap()).unwrap();
    let device = format!("dense:{}", s(&dense_set));
    let cap = root.join("cap");
    btfgpu_ok(&[
        "capture",
        "--material",
        s(&mat),
        "--device",
        &device,
        "--out",
        s(&cap),
        "--noise",
        "shot",
        "--photons",
        "1e20",
    ]);
    assert!(cap.join(MANIFEST).is_file());
    for bad in ["nan", "-1", "0", "inf"] {
        let out = root.join(format!("cap-{bad}"));
        btfgpu_fails(
            &[
                "capture",
                "--material",
                s(&mat),
                "--device",
                &device,
                "--out",
                s(&out),
                "--noise",
                "shot",
                "--photons",
                bad,
            ],
            &["--photons", "positive finite"],
        );
        assert!(!out.exists());
    }
    // The photon count is --photons; --exposure is render's tone-map multiplier only.
    btfgpu_usage_error(
        &[
            "capture",
            "--material",
            s(&mat),
            "--device",
            &device,
            "--out",
            s(&root.join("x")),
            "--exposure",
            "5",
        ],
        "--exposure",
    );
    no_partials(&root);
}

#[test]
fn case_05_huge_sizes_fail_fast_with_the_numbers() {
    let root = scratch("bad-05");
    let t = std::time::Instant::now();
    let out = root.join("ex");
    btfgpu_fails(
        &["example", "--size", "100000", "--out", s(&out)],
        &["needs about", "GiB of memory", "available"],
    );
    assert!(!out.exists());
    let class = root.join("class");
    btfgpu_fails(
        &[
            "synth",
            "--class",
            "leather",
            "--size",
            "16384x16384",
            "--out",
            s(&class),
        ],
        &["needs about", "GiB of memory"],
    );
    assert!(!class.exists());
    // Refused before allocating: well under the time an allocation of terabytes would take.
    assert!(t.elapsed().as_secs() < 20, "{:?}", t.elapsed());
}

/// Starts `args`, waits until a `.btfgpu-partial-*` appears in `dir`, sends SIGINT, and
/// returns the exit status.
fn interrupt_when_partial(args: &[&str], dir: &Path) -> std::process::ExitStatus {
    let mut child = Command::new(env!("CARGO_BIN_EXE_btfgpu"))
        .args(args)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    loop {
        let partial = std::fs::read_dir(dir)
            .map(|rd| {
                rd.filter_map(|e| e.ok()).any(|e| {
                    e.file_name()
                        .to_string_lossy()
                        .starts_with(".btfgpu-partial")
                })
            })
            .unwrap_or(false);
        if partial {
            break;
        }
        if let Some(st) = child.try_wait().unwrap() {
            panic!("finished before a partial output appeared: {st}");
        }
        assert!(start.elapsed().as_secs() < 60, "no partial output appeared");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    std::thread::sleep(std::time::Duration::from_millis(50));
    let ok = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok);
    child.wait().unwrap()
}

#[test]
fn case_06_synth_writes_its_class_atomically() {
    let root = scratch("bad-06");
    // Into a non-empty folder: refused, its content untouched.
    let full = root.join("full");
    std::fs::create_dir(&full).unwrap();
    std::fs::write(full.join("mine.txt"), b"mine").unwrap();
    let synth = |out: &Path, extra: &[&str]| {
        let mut a = vec![
            "synth",
            "--class",
            "fabric",
            "--size",
            "8x8",
            "--directions",
            "ubo2003",
            "--components",
            "4",
            "--count",
            "3",
            "--out",
            s(out),
        ];
        a.extend_from_slice(extra);
        a.into_iter().map(String::from).collect::<Vec<String>>()
    };
    let args = synth(&full, &[]);
    let args: Vec<&str> = args.iter().map(|x| x.as_str()).collect();
    btfgpu_fails(&args, &["full", "not an empty folder"]);
    assert_eq!(files_in(&full), vec!["mine.txt"]);
    // A --grid that cannot be written: no class left behind.
    let class = root.join("class");
    let grid = root.join("no-such-dir").join("grid.png");
    let args = synth(&class, &["--grid", s(&grid)]);
    let args: Vec<&str> = args.iter().map(|x| x.as_str()).collect();
    btfgpu_fails(&args, &["grid.png"]);
    assert!(!class.exists());
    no_partials(&root);
    // Interrupted: exit 130, nothing left.
    let args = synth(&class, &[]);
    let args: Vec<&str> = args.iter().map(|x| x.as_str()).collect();
    let st = interrupt_when_partial(&args, &root);
    assert_eq!(st.code(), Some(130), "{st}");
    assert!(!class.exists());
    no_partials(&root);
}

#[test]
fn case_07_an_interrupt_removes_partial_outputs() {
    let root = scratch("bad-07");
    // A capture of every UBO2003 pair (6,561 images): long enough to interrupt.
    let set = DirectionSet::ubo2003();
    let mat = root.join("m.btf");
    random_btf(&set, &set, 8, 8, [2, 2, 2], Scalar::F32, 7)
        .write(&mat)
        .unwrap();
    let device = "dense:ubo2003".to_string();
    let cap = root.join("cap");
    let st = interrupt_when_partial(
        &[
            "capture",
            "--material",
            s(&mat),
            "--device",
            &device,
            "--out",
            s(&cap),
        ],
        &root,
    );
    assert_eq!(st.code(), Some(130), "{st}");
    assert!(!cap.exists());
    no_partials(&root);
}

/// A `.btf` whose factor `SxV` has a NaN at texel 5 of channel 1.
fn nan_btf(root: &Path) -> PathBuf {
    let set = ubo_subset(10);
    let mut btf = random_btf(&set, &set, W, H, [3, 2, 2], Scalar::F32, 8);
    btf.channels[1].sxv[5 * 2] = f64::NAN;
    let p = root.join("nan.btf");
    btf.write(&p).unwrap();
    p
}

#[test]
fn case_08_non_finite_factors_are_refused_with_file_channel_and_index() {
    let root = scratch("bad-08");
    let bad = nan_btf(&root);
    let good = small_btf(&root, "good.btf", 9);
    let needles = ["nan.btf", "channel 1", "SxV", "texel", "must be finite"];
    btfgpu_fails(&["eval", "--reference", s(&good), s(&bad)], &needles);
    btfgpu_fails(&["eval", "--reference", s(&bad), s(&good)], &needles);
    let png = root.join("x.png");
    btfgpu_fails(
        &[
            "render",
            s(&bad),
            "--view",
            "0,0",
            "--light",
            "0,0",
            "--out",
            s(&png),
        ],
        &needles,
    );
    assert!(!png.exists());
    let cap = root.join("cap");
    btfgpu_fails(
        &[
            "capture",
            "--material",
            s(&bad),
            "--device",
            "tac7-30",
            "--out",
            s(&cap),
        ],
        &needles,
    );
    assert!(!cap.exists());
    let basis = root.join("b.basis");
    btfgpu_fails(
        &[
            "basis",
            "--out",
            s(&basis),
            s(&good),
            s(&bad),
            "--rank",
            "2",
        ],
        &needles,
    );
    assert!(!basis.exists());
    // A basis with a NaN column: named as such, not "singular ... use lambda > 0".
    let f = fixture(&root, true);
    let mut b = Basis::load(&f.basis).unwrap();
    b.channels[0].u[(3, 2)] = f64::NAN;
    b.save(&f.basis).unwrap();
    let out = root.join("r.btf");
    btfgpu_fails(
        &reconstruct_args(&f, &out),
        &["class.basis", "tensor 'Y'", "must be finite"],
    );
    assert!(!out.exists());
    no_partials(&root);
}

#[test]
fn case_09_capture_of_a_btf_enforces_the_mapping_distance() {
    let root = scratch("bad-09");
    // Directions only near the pole: the tac7-30 cameras at 45 and 67.5 degrees are far.
    let near_pole = ubo_subset(7);
    let p = root.join("pole.btf");
    random_btf(&near_pole, &near_pole, W, H, [2, 2, 2], Scalar::F32, 9)
        .write(&p)
        .unwrap();
    let cap = root.join("cap");
    btfgpu_fails(
        &[
            "capture",
            "--material",
            s(&p),
            "--device",
            "tac7-30",
            "--out",
            s(&cap),
        ],
        &[
            "pole.btf",
            "degrees from the nearest stored direction",
            "at most 10",
        ],
    );
    assert!(!cap.exists());
    no_partials(&root);
}

#[test]
fn case_10_a_device_without_cameras_or_lights_is_an_error() {
    let root = scratch("bad-10");
    let mat = small_btf(&root, "m.btf", 10);
    for (name, cameras, lights) in [
        (
            "no-cameras.json",
            "[]",
            r#"[{"theta": 45.0, "phi": 0.0, "kind": "mono"}]"#,
        ),
        ("no-lights.json", r#"[{"theta": 45.0, "phi": 0.0}]"#, "[]"),
    ] {
        let dev = root.join(name);
        std::fs::write(
            &dev,
            format!(
                r#"{{"format": "btfgpu-device", "version": 1, "name": "x", "cameras": {cameras}, "lights": {lights}, "turntable": [0.0]}}"#
            ),
        )
        .unwrap();
        let cap = root.join("cap");
        btfgpu_fails(
            &[
                "capture",
                "--material",
                s(&mat),
                "--device",
                s(&dev),
                "--out",
                s(&cap),
            ],
            &[name, "at least one of each"],
        );
        assert!(!cap.exists());
    }
    no_partials(&root);
}

#[test]
fn case_11_messages_say_it_once_and_blame_the_right_file() {
    let root = scratch("bad-11");
    let good = small_btf(&root, "good.btf", 11);
    // A missing file: its path, the reason once, no temporary name.
    let missing = root.join("missing.btf");
    let err = btfgpu_fails(
        &["eval", "--reference", s(&missing), s(&good)],
        &["missing.btf", "No such file"],
    );
    assert_eq!(err.matches("No such file").count(), 1, "{err}");
    assert!(err.matches("os error").count() <= 1, "{err}");
    assert!(!err.contains(".btfgpu-partial"), "{err}");
    // A folder given as a .btf: said once.
    let dir_btf = root.join("folder.btf");
    std::fs::create_dir(&dir_btf).unwrap();
    let err = btfgpu_fails(
        &["eval", "--reference", s(&dir_btf), s(&good)],
        &["folder.btf"],
    );
    assert!(
        err.lines().count() <= 2 && err.matches("directory").count() <= 1,
        "{err}"
    );
    // An output in a missing folder: named, once.
    let out = root.join("no-such-dir").join("x.basis");
    let err = btfgpu_fails(
        &["basis", "--out", s(&out), s(&good), "--rank", "2"],
        &["no-such-dir"],
    );
    assert!(!err.contains(".btfgpu-partial"), "{err}");
    // A rank-0 class (all-zero materials) blames the data, not the output file.
    let set = ubo_subset(10);
    let mut zero = random_btf(&set, &set, W, H, [2, 2, 2], Scalar::F32, 12);
    for ch in &mut zero.channels {
        ch.u.iter_mut().for_each(|x| *x = 0.0);
    }
    let z = root.join("zero.btf");
    zero.write(&z).unwrap();
    let out = root.join("z.basis");
    let err = btfgpu_fails(
        &["basis", "--out", s(&out), s(&z)],
        &["zero in every material"],
    );
    assert!(!err.contains("z.basis"), "{err}");
    // A lambda whose square overflows.
    let f = fixture(&root, true);
    let r = root.join("r.btf");
    let mut args = reconstruct_args(&f, &r);
    args[8] = "1e308,1e308";
    btfgpu_usage_error(&args, "too large");
    // A basis given as a material.
    let cap = root.join("cap");
    btfgpu_fails(
        &[
            "capture",
            "--material",
            s(&f.basis),
            "--device",
            "tac7-30",
            "--out",
            s(&cap),
        ],
        &["class.basis", "safetensors"],
    );
    assert!(!cap.exists());
}

#[test]
fn case_12_inputs_that_were_accepted_silently() {
    let root = scratch("bad-12");
    // A NaN mask value.
    let f = fixture(&root, true);
    let mask = f.capture.join("mask.exr");
    let mut m = mono(1.0);
    m.data[4] = f32::NAN;
    write_exr(&mask, &m, &["Y"], Scalar::F32).unwrap();
    let edit = |cap: &Path, g: &dyn Fn(&mut Manifest)| {
        let p = cap.join(MANIFEST);
        let mut man: Manifest = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
        g(&mut man);
        std::fs::write(&p, serde_json::to_vec(&man).unwrap()).unwrap();
    };
    edit(&f.capture, &|man| {
        man.images[2].mask = Some("mask.exr".into())
    });
    let out = root.join("r.btf");
    btfgpu_fails(&reconstruct_args(&f, &out), &["mask.exr", "NaN"]);
    assert!(!out.exists());
    edit(&f.capture, &|man| man.images[2].mask = None);
    // Duplicate capture images: a warning that names them.
    edit(&f.capture, &|man| {
        let e = man.images[3].clone();
        man.images.push(e);
    });
    let o = btfgpu(&reconstruct_args(&f, &out));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("warning") && err.contains("same file"),
        "{err}"
    );
    // fit-ward warns the same way (its fit weighs the repeated image's samples twice too).
    let fit = root.join("fit");
    let o = btfgpu(&[
        "fit-ward",
        "--capture",
        s(&f.capture),
        "--out",
        s(&fit),
        "--model",
        "lambert",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("warning")
            && err.contains("same file")
            && err.contains("count more than once"),
        "{err}"
    );
    // A uint32 EXR channel.
    {
        use exr::prelude::*;
        let file = f.capture.join(&{
            let man: Manifest =
                serde_json::from_slice(&std::fs::read(f.capture.join(MANIFEST)).unwrap()).unwrap();
            assert_eq!(man.images[1].kind, Kind::Mono);
            man.images[1].file.clone()
        });
        let ch = AnyChannel::new("Y", FlatSamples::U32(vec![7; W * H]));
        let layer = Layer::new(
            (W, H),
            LayerAttributes::default(),
            Encoding::FAST_LOSSLESS,
            AnyChannels::sort(SmallVec::from_vec(vec![ch])),
        );
        exr::image::Image::from_layer(layer)
            .write()
            .to_file(&file)
            .unwrap();
        std::fs::remove_file(&out).unwrap();
        btfgpu_fails(
            &reconstruct_args(&f, &out),
            &[".exr", "32-bit unsigned integers"],
        );
        assert!(!out.exists());
    }
    // A mono-only capture: a warning that the color is zero.
    let root2 = root.join("mono");
    std::fs::create_dir(&root2).unwrap();
    let f2 = fixture(&root2, false);
    let out2 = root2.join("r.btf");
    let o = btfgpu(&reconstruct_args(&f2, &out2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("no rgb images"), "{err}");
    // The same .btf twice in basis.
    let a = small_btf(&root, "a.btf", 21);
    let b = root.join("b.basis");
    btfgpu_fails(
        &["basis", "--out", s(&b), s(&a), s(&a), "--rank", "2"],
        &["a.btf", "the same material as"],
    );
    assert!(!b.exists());
    // A copy of it (other path, same bytes) is the same material.
    let copy = root.join("copy-of-a.btf");
    std::fs::copy(&a, &copy).unwrap();
    btfgpu_fails(
        &["basis", "--out", s(&b), s(&a), s(&copy), "--rank", "2"],
        &["copy-of-a.btf", "the same material as", "a copy of it"],
    );
    assert!(!b.exists());
    // render --exposure nan or -1.
    let png = root.join("x.png");
    for e in ["nan", "-1"] {
        btfgpu_usage_error(
            &[
                "render",
                s(&a),
                "--view",
                "0,0",
                "--light",
                "0,0",
                "--out",
                s(&png),
                "--exposure",
                e,
            ],
            "exposure",
        );
    }
    assert!(!png.exists());
    // eval of BTFs whose direction sets or channel names differ.
    let other_set: DirectionSet = DirectionSet::new(ubo_subset(11).as_slice()[1..].to_vec());
    let c = root.join("c.btf");
    random_btf(&other_set, &other_set, W, H, [3, 2, 2], Scalar::F32, 22)
        .write(&c)
        .unwrap();
    btfgpu_fails(
        &["eval", "--reference", s(&a), s(&c)],
        &["a.btf", "c.btf", "directions differ"],
    );
    let set = ubo_subset(10);
    let mut rgb_names = random_btf(&set, &set, W, H, [3, 2, 2], Scalar::F32, 23);
    rgb_names.header.channel_names = vec![b"R".to_vec(), b"G".to_vec(), b"B".to_vec()];
    let d = root.join("d.btf");
    rgb_names.write(&d).unwrap();
    btfgpu_fails(
        &["eval", "--reference", s(&a), s(&d)],
        &["channel names differ"],
    );
    // Issue 19, class 6: a basis on another direction set names both files.
    let other_basis = root.join("other.basis");
    basis_on(&other_set, |i, j| ((i * 3 + j) % 7) as f64)
        .save(&other_basis)
        .unwrap();
    btfgpu_fails(
        &[
            "eval",
            "--reference",
            s(&a),
            s(&a),
            "--basis",
            s(&other_basis),
        ],
        &["other.basis", "a.btf", "do not match"],
    );
    let _ = f.set;
    no_partials(&root);
}

/// Issue 19, second round, class 1 (an input destroyed): a Ward fit folder's maps are
/// inputs too, also when linked from elsewhere; `render FIT --out` on one is refused and
/// the file stays as it was.
#[test]
fn case_13_class_1_a_fit_folders_linked_map_is_an_input() {
    let root = scratch("bad-13");
    let f = fixture(&root, true);
    let fit = root.join("fit");
    btfgpu_ok(&["fit-ward", "--capture", s(&f.capture), "--out", s(&fit)]);
    let elsewhere = root.join("elsewhere");
    std::fs::create_dir(&elsewhere).unwrap();
    let map = elsewhere.join("n.exr");
    std::fs::rename(fit.join("normal.exr"), &map).unwrap();
    std::os::unix::fs::symlink(&map, fit.join("normal.exr")).unwrap();
    let before = std::fs::read(&map).unwrap();
    let spelled = root.join("elsewhere/../elsewhere/n.exr");
    btfgpu_fails(
        &[
            "render",
            s(&fit),
            "--view",
            "0,0",
            "--light",
            "45,0",
            "--out",
            s(&spelled),
        ],
        &["would overwrite the input", "normal.exr"],
    );
    assert_eq!(std::fs::read(&map).unwrap(), before, "the map was changed");
    // An output inside an input folder says so (not "overwrite").
    btfgpu_fails(
        &[
            "render",
            s(&fit),
            "--view",
            "0,0",
            "--light",
            "45,0",
            "--out",
            s(&fit.join("new.png")),
        ],
        &["lies inside the input folder"],
    );
    assert!(!fit.join("new.png").exists());
}

/// Issue 19, second round, class 2 (sizes checked first): a manifest listing more images
/// than a capture may have; a material whose declared size cannot be captured on this
/// disk is refused before it is built (building it would need tens of GiB); a contact
/// sheet larger than a figure may be.
#[test]
fn case_14_class_2_image_counts_material_sizes_and_sheets_are_checked_first() {
    let root = scratch("bad-14");
    let f = fixture(&root, true);
    let many = root.join("many");
    std::fs::create_dir(&many).unwrap();
    for e in std::fs::read_dir(&f.capture).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, many.join(p.file_name().unwrap())).unwrap();
    }
    let mp = many.join(MANIFEST);
    let mut m: Manifest = serde_json::from_str(&std::fs::read_to_string(&mp).unwrap()).unwrap();
    let first = m.images.clone();
    while m.images.len() <= btfgpu::limits::MAX_IMAGES {
        m.images.extend(first.iter().cloned());
    }
    std::fs::write(&mp, serde_json::to_string(&m).unwrap()).unwrap();
    let out = root.join("r.btf");
    let mut args = reconstruct_args(&f, &out);
    args[4] = s(&many);
    btfgpu_fails(
        &args,
        &["manifest.json", "more than the 100000 a capture may have"],
    );
    assert!(!out.exists());
    // A material of 16384 x 16384 texels (its tables alone would be about 64 GiB):
    // refused from its declared size, before it is built.
    let class = root.join("class");
    btfgpu_ok(&[
        "synth",
        "--class",
        "leather",
        "--count",
        "1",
        "--size",
        "8x8",
        "--directions",
        "ubo2003",
        "--components",
        "2",
        "--out",
        s(&class),
    ]);
    let spec = class.join("leather-01.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&spec).unwrap()).unwrap();
    v["width"] = 16384.into();
    v["height"] = 16384.into();
    let big = root.join("big.json");
    std::fs::write(&big, v.to_string()).unwrap();
    let cap = root.join("big-capture");
    btfgpu_fails(
        &[
            "capture",
            "--material",
            s(&big),
            "--device",
            "tac7-30",
            "--out",
            s(&cap),
        ],
        &["big.json", "16384 x 16384 texels", "GiB of memory"],
    );
    assert!(!cap.exists());
    // A reference of another size than the candidate: refused from its description,
    // before it is built (2048 x 2048 texels would take a while), by `eval` and `compare`.
    v["width"] = 2048.into();
    v["height"] = 2048.into();
    let mid = root.join("mid.json");
    std::fs::write(&mid, v.to_string()).unwrap();
    let cand = small_btf(&root, "cand0.btf", 9);
    btfgpu_fails(
        &["eval", "--reference", s(&mid), "--candidate", s(&cand)],
        &["mid.json", "texel sizes differ", "2048 x 2048"],
    );
    btfgpu_fails(
        &[
            "compare",
            "--reference",
            s(&mid),
            "--out",
            s(&root.join("cmp.png")),
            s(&cand),
        ],
        &["mid.json", "texel sizes differ"],
    );
    assert!(!root.join("cmp.png").exists());
    // The same for `eval` and `compare`, which render it.
    btfgpu_fails(
        &[
            "eval",
            "--reference",
            s(&big),
            "--candidate",
            s(&small_btf(&root, "cand.btf", 8)),
        ],
        &["big.json", "GiB of memory"],
    );
    no_partials(&root);
    // `synth --count` too large for the disk names the flag.
    btfgpu_fails(
        &[
            "synth",
            "--class",
            "leather",
            "--count",
            "1000000000",
            "--size",
            "4x4",
            "--directions",
            "ubo2003",
            "--out",
            s(&root.join("huge-class")),
        ],
        &["--count", "disk space"],
    );
    // A contact sheet of 64 x 64 images of a 6 x 5 .btf is fine; of a large one it is
    // refused before decoding.
    let btf = random_btf(&f.set, &f.set, 4096, 4, [1, 1, 1], Scalar::F16, 3);
    let wide = root.join("wide.btf");
    btf.write(&wide).unwrap();
    let png = root.join("sheet.png");
    btfgpu_fails(
        &["render", s(&wide), "--sheet", "64x64", "--out", s(&png)],
        &["--sheet 64x64", "more than the 200000000 a figure may have"],
    );
    assert!(!png.exists());
}

/// Issue 19, second round, class 6 (messages that mislead): each names what is wrong.
#[test]
fn case_15_class_6_messages_name_the_cause() {
    let root = scratch("bad-15");
    let f = fixture(&root, true);
    let png = root.join("x.png");
    // A render input that does not exist.
    btfgpu_fails(
        &[
            "render",
            s(&root.join("nosuch")),
            "--image",
            "0",
            "--out",
            s(&png),
        ],
        &["nosuch", "no such file or folder"],
    );
    // An image index beyond the capture.
    btfgpu_fails(
        &[
            "render",
            s(&f.capture),
            "--image",
            "18446744073709551615",
            "--out",
            s(&png),
        ],
        &["--image 18446744073709551615", "has 30 images"],
    );
    // A device file that is JSON of another shape is called a device file.
    let dev = root.join("dev.json");
    std::fs::write(&dev, r#"{"foo": 1}"#).unwrap();
    let err = btfgpu_fails(
        &[
            "capture",
            "--material",
            s(&small_btf(&root, "m.btf", 4)),
            "--device",
            s(&dev),
            "--out",
            s(&root.join("c")),
        ],
        &["dev.json", "not a device file"],
    );
    assert!(!err.contains("manifest"), "{err}");
    // A direction file that cannot be read: the cause once.
    let err = btfgpu_fails(
        &[
            "capture",
            "--material",
            s(&small_btf(&root, "m2.btf", 5)),
            "--device",
            "dense:nosuch-directions.json",
            "--out",
            s(&root.join("c2")),
        ],
        &["nosuch-directions.json"],
    );
    assert_eq!(err.matches("No such file").count(), 1, "{err}");
    // `dense:` without a set says what it needs (it used to print a file named '').
    let err = btfgpu_fails(
        &[
            "capture",
            "--material",
            s(&small_btf(&root, "m3.btf", 7)),
            "--device",
            "dense:",
            "--out",
            s(&root.join("c3")),
        ],
        &["device 'dense:'", "needs a direction set", "dense:ubo2014"],
    );
    assert!(!err.contains("''"), "{err}");
    assert!(!root.join("c3").exists());
    // A capture folder given as the reference of `eval`.
    btfgpu_fails(
        &[
            "eval",
            "--reference",
            s(&f.capture),
            "--candidate",
            s(&small_btf(&root, "c.btf", 6)),
        ],
        &["a capture folder", "give a DFMF .btf"],
    );
    assert!(!png.exists());
    no_partials(&root);
}

/// Issue 19, second round, class 7 (leftovers): an interrupted `example` leaves no
/// output folder (it is written under a temporary name and renamed at the end).
#[test]
fn case_16_class_7_an_interrupted_example_leaves_nothing() {
    let root = scratch("bad-16");
    let out = root.join("ex");
    let st = interrupt_when_partial(&["example", "--size", "96", "--out", s(&out)], &root);
    assert_eq!(st.code(), Some(130), "{st}");
    assert!(!out.exists(), "the output folder was left behind");
    no_partials(&root);
}
