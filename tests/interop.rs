//! Interop with an implementation nobody here wrote: files written by `btfgpu compress`
//! (half and f32) are decoded by `btf-extractor` 1.7.0 (the MIT C++ reader it vendors)
//! and must equal btfgpu's own decode within 1e-3, after the reader's clamp to [0, 1] and
//! BGR order.
//!
//! The Python environment comes from `BTFGPU_INTEROP_PYTHON`, else the test builds a
//! virtual environment in `target/interop-venv` (the recipe in `docs/dfmf.md#checking-against-btf-extractor`). If that cannot be
//! built the test fails: it never skips.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use btfgpu::compress::write_dense_from_btf;
use btfgpu::directions::DirectionSet;
use btfgpu::formats::dfmf::FactorizedBtf;
use btfgpu::formats::Scalar;
use common::*;

fn run(cmd: &mut Command) {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{cmd:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The Python of a venv with btf-extractor 1.7.0, building it once per test run.
fn python() -> PathBuf {
    static PYTHON: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    PYTHON.get_or_init(build_python).clone()
}

fn build_python() -> PathBuf {
    if let Ok(p) = std::env::var("BTFGPU_INTEROP_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/interop-venv");
    let py = venv.join("bin/python");
    let ok = py.is_file()
        && Command::new(&py)
            .args(["-c", "import btf_extractor, safetensors.numpy"])
            .output()
            .is_ok_and(|o| o.status.success());
    if !ok {
        let _ = std::fs::remove_dir_all(&venv);
        run(Command::new("python3").args(["-m", "venv"]).arg(&venv));
        run(Command::new(&py).args([
            "-m",
            "pip",
            "install",
            "-q",
            "numpy<2",
            "cython==0.29.37",
            "setuptools",
            "wheel",
            "poetry-core",
        ]));
        run(Command::new(&py).args([
            "-m",
            "pip",
            "install",
            "-q",
            "--no-build-isolation",
            "btf-extractor==1.7.0",
            "safetensors",
        ]));
    }
    py
}

fn read_f32(path: &Path) -> Vec<f32> {
    std::fs::read(path)
        .unwrap()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

/// Compares btf-extractor's decode of `file` with btfgpu's at several pairs.
fn compare(py: &Path, file: &Path, pairs: &[(usize, usize)], work: &Path) -> f32 {
    let btf = FactorizedBtf::read(file).unwrap();
    let script =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/interop/decode_btf_extractor.py");
    let mut cmd = Command::new(py);
    cmd.arg(&script).arg(file).arg(work);
    for (l, v) in pairs {
        cmd.arg(format!("{l},{v}"));
    }
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "btf-extractor failed on {}: {}",
        file.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<serde_json::Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), pairs.len());
    let mut worst = 0f32;
    for (line, &(l, v)) in lines.iter().zip(pairs) {
        // The reader's angle key (degrees, 0.1 rounding) names our directions.
        let key: Vec<f64> = line["key"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let (lt, lp) = btf.lights.get(l).to_degrees();
        let (vt, vp) = btf.views.get(v).to_degrees();
        let dphi = |a: f64, b: f64| ((a - b + 180.0).rem_euclid(360.0) - 180.0).abs();
        assert!(
            (key[0] - lt).abs() < 0.11 && (key[2] - vt).abs() < 0.11,
            "{key:?} vs {lt} {vt}"
        );
        if lt > 0.0 {
            assert!(dphi(key[1], lp) < 0.11, "{key:?} light phi {lp}");
        }
        if vt > 0.0 {
            assert!(dphi(key[3], vp) < 0.11, "{key:?} view phi {vp}");
        }
        let ours = btfgpu::formats::decode::decode_rgb(&btf, v, l).unwrap();
        assert_eq!(line["shape"], serde_json::json!([btf.height, btf.width, 3]));
        for suffix in ["f32", "angles.f32"] {
            let theirs = read_f32(&work.join(format!("{l}_{v}.{suffix}")));
            assert_eq!(theirs.len(), ours.data.len());
            for (px, (t, o)) in theirs
                .chunks_exact(3)
                .zip(ours.data.chunks_exact(3))
                .enumerate()
            {
                for c in 0..3 {
                    // BGR on their side, clamped to [0, 1].
                    let d = (t[2 - c] - o[c].clamp(0.0, 1.0)).abs();
                    assert!(
                        d <= 1e-3,
                        "{}: pair (light {l}, view {v}) pixel {px} channel {c}: theirs {} ours {}",
                        file.display(),
                        t[2 - c],
                        o[c]
                    );
                    worst = worst.max(d);
                }
            }
        }
    }
    worst
}

#[test]
fn btf_extractor_decodes_what_compress_writes() {
    let py = python();
    let dir = scratch("interop");
    // 20 views = 20 lights (the C++ reader needs equal counts), 7 x 5 texels: odd, non-square.
    let set = ubo_subset(20);
    let truth = random_btf(&set, &set, 7, 5, [5, 3, 3], Scalar::F64, 21);
    let cap = dir.join("dense");
    write_dense_from_btf(&truth, &cap, Scalar::F32, &mut |_| {}).unwrap();
    let pairs = [(0, 0), (3, 17), (19, 2), (11, 11), (7, 19)];
    for precision in ["f16", "f32"] {
        let out = dir.join(format!("compressed-{precision}.btf"));
        btfgpu_ok(&[
            "compress",
            s(&cap),
            "--components",
            "6",
            "--precision",
            precision,
            "--out",
            s(&out),
        ]);
        let work = dir.join(precision);
        std::fs::create_dir_all(&work).unwrap();
        let worst = compare(&py, &out, &pairs, &work);
        eprintln!("{precision}: largest difference {worst:e}");
    }
}

#[test]
fn btf_extractor_reads_a_ubo2014_layout_file() {
    let py = python();
    let dir = scratch("interop-ubo2014");
    let set = DirectionSet::ubo2014();
    let btf = random_btf(&set, &set, 4, 6, [9, 4, 4], Scalar::F16, 31);
    let file = dir.join("leather01_W4xH6_L151xV151.btf");
    btf.write(&file).unwrap();
    let work = dir.join("out");
    std::fs::create_dir_all(&work).unwrap();
    compare(&py, &file, &[(0, 0), (150, 0), (77, 140), (12, 99)], &work);
}

#[test]
fn safetensors_numpy_reads_a_basis() {
    use btfgpu::basis::{Basis, Ranks};
    let py = python();
    let dir = scratch("interop-basis");
    let (views, lights) = (ubo_subset(6), ubo_subset(5));
    let mats: Vec<FactorizedBtf> = (0..2)
        .map(|i| random_btf(&views, &lights, 4, 3, [4, 3, 3], Scalar::F64, 50 + i))
        .collect();
    let basis = Basis::learn(&mats, Ranks([5, 3, 3])).unwrap();
    let path = dir.join("class.basis");
    basis.save(&path).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/interop/read_basis.py");
    let out = Command::new(&py).arg(&script).arg(&path).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let meta = &v["metadata"];
    assert_eq!(meta["format"], "btfgpu-basis");
    assert_eq!(meta["version"], "1");
    assert_eq!(meta["color_model"], "11");
    let views_meta: Vec<[f64; 2]> = serde_json::from_str(meta["views"].as_str().unwrap()).unwrap();
    assert_eq!(views_meta, basis.views.to_pairs());
    let materials: Vec<String> = serde_json::from_str(meta["materials"].as_str().unwrap()).unwrap();
    assert_eq!(materials, basis.materials);
    for (name, ch) in ["Y", "U", "V"].iter().zip(&basis.channels) {
        let t = &v["tensors"][*name];
        assert_eq!(t["dtype"], "float32");
        assert_eq!(t["shape"], serde_json::json!([30, ch.rank()]));
        assert_eq!(t["first"].as_f64().unwrap(), ch.u[(0, 0)] as f32 as f64);
        let (r, k) = (ch.u.nrows(), ch.u.ncols());
        assert_eq!(
            t["last"].as_f64().unwrap(),
            ch.u[(r - 1, k - 1)] as f32 as f64
        );
        let sum: f64 = (0..r)
            .flat_map(|i| (0..k).map(move |j| (i, j)))
            .map(|(i, j)| ch.u[(i, j)] as f32 as f64)
            .sum();
        assert!((t["sum"].as_f64().unwrap() - sum).abs() < 1e-9 * sum.abs().max(1.0));
        let sg = &v["tensors"][format!("sigma_{name}")];
        assert_eq!(sg["dtype"], "float64");
        assert_eq!(sg["first"].as_f64().unwrap(), ch.sigma[0]);
    }
}
