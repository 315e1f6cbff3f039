//! Helpers shared by the integration tests: seeded random factorized BTFs, the binary,
//! scratch folders.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use btfgpu::directions::DirectionSet;
use btfgpu::formats::dfmf::{Channel, FactorizedBtf};
use btfgpu::formats::Scalar;
use rand::{Rng, SeedableRng};

/// A seeded RNG.
pub fn rng(seed: u64) -> rand::rngs::StdRng {
    rand::rngs::StdRng::seed_from_u64(seed)
}

/// A random color model 11 BTF whose decoded RGB lies mostly inside (0, 1): channel 0
/// (log Y) around ln 0.25, chroma channels small. Values are already rounded to `scalar`.
pub fn random_btf(
    views: &DirectionSet,
    lights: &DirectionSet,
    width: usize,
    height: usize,
    components: [usize; 3],
    scalar: Scalar,
    seed: u64,
) -> FactorizedBtf {
    let mut r = rng(seed);
    let rows = views.len() * lights.len();
    let texels = width * height;
    let channels = (0..3)
        .map(|ch| {
            let c = components[ch];
            let mut u = vec![0.0; rows * c];
            let mut sxv = vec![0.0; texels * c];
            for i in 0..rows {
                for k in 0..c {
                    u[i * c + k] = if k == 0 { 1.0 } else { r.random::<f64>() - 0.5 };
                }
            }
            let base = if ch == 0 { (0.25f64).ln() } else { 0.0 };
            for t in 0..texels {
                for k in 0..c {
                    let s = 0.6 / (1.0 + k as f64);
                    sxv[t * c + k] = if k == 0 {
                        base + 0.3 * (r.random::<f64>() - 0.5)
                    } else {
                        s * (r.random::<f64>() - 0.5)
                    };
                }
            }
            let sigma = (0..c).map(|k| 1.0 / (1.0 + k as f64)).collect::<Vec<_>>();
            Channel {
                scalar,
                components: c,
                sigma: sigma.into_iter().map(|x| scalar.round(x)).collect(),
                u: u.into_iter().map(|x| scalar.round(x)).collect(),
                sxv: sxv.into_iter().map(|x| scalar.round(x)).collect(),
            }
        })
        .collect();
    FactorizedBtf::model11(views, lights, width, height, channels)
}

/// The first `n` UBO2014 directions.
pub fn ubo_subset(n: usize) -> DirectionSet {
    DirectionSet::new(DirectionSet::ubo2014().as_slice()[..n].to_vec())
}

/// A fresh scratch folder under the target directory (kept on failure for inspection).
pub fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs the `btfgpu` binary.
pub fn btfgpu(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_btfgpu"))
        .args(args)
        .output()
        .expect("run btfgpu")
}

/// Runs the binary and asserts success, returning stdout.
pub fn btfgpu_ok(args: &[&str]) -> String {
    let out = btfgpu(args);
    assert!(
        out.status.success(),
        "btfgpu {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Runs the binary, asserts a clean failure (exit 1, a `btfgpu:` message containing every
/// `needle`, no panic) and returns stderr.
pub fn btfgpu_fails(args: &[&str], needles: &[&str]) -> String {
    let out = btfgpu(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(1), "btfgpu {args:?}: {err}");
    assert!(!err.contains("panicked"), "panic: {err}");
    assert!(err.lines().any(|l| l.starts_with("btfgpu: ")), "{err}");
    for n in needles {
        assert!(err.contains(n), "expected {n:?} in: {err}");
    }
    err
}

/// The string of a path.
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Files in a folder (names), sorted.
pub fn files_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}
