//! The carrier reconstruction (`basis --residual`, `reconstruct --prior carrier`): a
//! residual basis learned from BTFs through simulated captures, the basis file's spec,
//! the prior checks, the GPU path against the CPU path (lavapipe in CI), and the CLI.

mod common;

use std::path::Path;

use btfgpu::basis::{Basis, Ranks};
use btfgpu::capture::device::Device;
use btfgpu::capture::Capture;
use btfgpu::directions::DirectionSet;
use btfgpu::formats::dfmf::FactorizedBtf;
use btfgpu::formats::Scalar;
use btfgpu::reconstruct::{reconstruct_capture, Backend, Options};
use btfgpu::residual::learn::ResidualLearner;
use btfgpu::residual::{ResidualSpec, LINEAR_NORMALS, WARD_REFINED};
use btfgpu::solve::{Lambda, LambdaSetting, Prior};
use btfgpu::synth::simulate::{simulate, Noise, Subject};
use common::*;

fn spec() -> ResidualSpec {
    ResidualSpec {
        carrier: LINEAR_NORMALS.into(),
        radius: 1,
        device: "tac7-30".into(),
        photons: 0.0,
        seed: 5,
        components: 6,
    }
}

/// Random UBO2014 BTFs of `w` x `h` texels (seeded).
fn materials(n: usize, w: usize, h: usize, seed: u64) -> Vec<FactorizedBtf> {
    let set = DirectionSet::ubo2014();
    (0..n)
        .map(|i| random_btf(&set, &set, w, h, [4, 3, 3], Scalar::F32, seed + i as u64))
        .collect()
}

fn configs() -> Vec<btfgpu::capture::device::Configuration> {
    Device::preset("tac7-30").unwrap().configurations()
}

/// A residual basis of three random materials.
fn residual_basis() -> Basis {
    residual_basis_of(spec())
}

/// A residual basis of three random materials, learned with `spec`.
fn residual_basis_of(spec: ResidualSpec) -> Basis {
    let m = materials(3, 9, 7, 40);
    let named: Vec<(String, &FactorizedBtf)> = m
        .iter()
        .enumerate()
        .map(|(i, b)| (format!("m{i}"), b))
        .collect();
    let mut learner = ResidualLearner::new(spec, configs(), None).unwrap();
    for (name, b) in &named {
        learner.add(name, b).unwrap();
    }
    learner.finish(Ranks([5, 4, 4])).unwrap().0
}

/// A tac7-30 capture of a fresh random material of 13 x 11 texels, in `dir`.
fn capture(dir: &Path) -> Capture {
    let b = &materials(1, 13, 11, 99)[0];
    let out = dir.join("capture");
    simulate(&Subject::Btf(b), &configs(), Noise::None, &out, &mut |_| {}).unwrap();
    Capture::open(&out).unwrap()
}

/// `btfgpu reconstruct --basis basis --capture capture --out out EXTRA...`, then its sidecar.
fn reconstruct_cli(basis: &str, capture: &str, out: &str, extra: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "reconstruct",
        "--basis",
        basis,
        "--capture",
        capture,
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    btfgpu_ok(&args);
    serde_json::from_str(&std::fs::read_to_string(format!("{out}.json")).unwrap()).unwrap()
}

fn options(backend: Backend) -> Options {
    Options {
        lambda: LambdaSetting::Given(Lambda {
            luminance: 2.0,
            color: 1.5,
        }),
        backend,
        scalar: Scalar::F32,
        prior: Prior::Carrier,
        carrier_rank: 7,
        ..Options::default()
    }
}

#[test]
fn a_residual_basis_records_its_spec_and_survives_the_file() {
    let basis = residual_basis();
    assert_eq!(basis.residual.as_ref(), Some(&spec()));
    assert_eq!(basis.materials, ["m0", "m1", "m2"]);
    assert!(basis
        .channels
        .iter()
        .all(|c| c.rank() >= 1 && c.rank() <= 5));
    let dir = scratch("carrier-basis-file");
    let path = dir.join("res.basis");
    basis.save(&path).unwrap();
    let back = Basis::load(&path).unwrap();
    assert_eq!(back.residual, basis.residual);
    assert_eq!(back.materials, basis.materials);
    assert!((0..3).all(|c| back.channels[c].rank() == basis.channels[c].rank()));
    assert_eq!(Basis::residual_of_file(&path).unwrap(), Some(spec()));
    // A class basis has none.
    let class = Basis::learn(&materials(2, 4, 4, 7), Ranks([3, 2, 2])).unwrap();
    let cpath = dir.join("class.basis");
    class.save(&cpath).unwrap();
    assert_eq!(Basis::residual_of_file(&cpath).unwrap(), None);
    // A spec the reader does not know is refused, naming the file and the key.
    let mut bad = basis.clone();
    bad.residual = Some(ResidualSpec {
        carrier: "phong".into(),
        ..spec()
    });
    let bpath = dir.join("bad.basis");
    bad.save(&bpath).unwrap();
    for e in [
        Basis::load(&bpath).unwrap_err().to_string(),
        Basis::residual_of_file(&bpath).unwrap_err().to_string(),
    ] {
        assert!(
            e.contains("bad.basis") && e.contains("'residual'") && e.contains("phong"),
            "{e}"
        );
    }
}

#[test]
fn the_carrier_reconstruction_on_the_gpu_matches_the_cpu() {
    let basis = residual_basis();
    let dir = scratch("carrier-gpu");
    let cap = capture(&dir);
    let cpu = reconstruct_capture(&basis, &cap, &options(Backend::Cpu), &mut |_| {}).unwrap();
    let gpu = reconstruct_capture(&basis, &cap, &options(Backend::Gpu), &mut |_| {}).unwrap();
    assert!(
        gpu.report.backend != cpu.report.backend,
        "{}",
        gpu.report.backend
    );
    assert_eq!(cpu.report.sampling.prior, Prior::Carrier);
    let rows = basis.rows();
    let texels = 13 * 11;
    for c in 0..3 {
        let (a, b) = (&cpu.btf.channels[c], &gpu.btf.channels[c]);
        // The residual basis's components, then the carrier's 7.
        assert_eq!(a.components, basis.channels[c].rank() + 7);
        assert_eq!(b.components, a.components);
        let (mut worst, mut scale) = (0.0f64, 0.0f64);
        for r in (0..rows).step_by(17) {
            for t in 0..texels {
                let (x, y) = (a.value(r, t), b.value(r, t));
                assert!(y.is_finite(), "channel {c} row {r} texel {t}: {y}");
                worst = worst.max((x - y).abs());
                scale = scale.max(x.abs());
            }
        }
        assert!(
            worst <= 1e-4 * scale.max(1.0),
            "channel {c}: {worst} of {scale}"
        );
    }
    // The carrier part alone (lambda huge: the residual shrinks to zero) differs from the
    // whole: the residual solve contributes.
    let shrunk = Options {
        lambda: LambdaSetting::Given(Lambda {
            luminance: 1e9,
            color: 1e9,
        }),
        ..options(Backend::Cpu)
    };
    let carrier = reconstruct_capture(&basis, &cap, &shrunk, &mut |_| {}).unwrap();
    let d: f64 = (0..texels)
        .map(|t| (carrier.btf.channels[0].value(100, t) - cpu.btf.channels[0].value(100, t)).abs())
        .sum();
    assert!(d > 1e-6, "{d}");
}

/// The refined carrier (`ward-refined`): the basis records it, its training residuals
/// differ from the closed form's, and the reconstruction fits it (most normals moved
/// from the closed form's) where a closed-form basis fits the closed form.
#[test]
fn the_refined_carrier_is_learned_and_fitted_as_its_basis_says() {
    let refined_spec = ResidualSpec {
        carrier: WARD_REFINED.into(),
        ..spec()
    };
    let refined = residual_basis_of(refined_spec.clone());
    let linear = residual_basis();
    assert_eq!(refined.residual.as_ref(), Some(&refined_spec));
    let d: f64 = (0..refined.rows())
        .step_by(13)
        .map(|r| (refined.channels[0].u[(r, 0)] - linear.channels[0].u[(r, 0)]).abs())
        .sum();
    assert!(d > 1e-6, "the two carriers' bases are the same: {d}");
    let dir = scratch("carrier-refined");
    let cap = capture(&dir);
    let rank = btfgpu::residual::reconstruct::CarrierRank(7);
    let opts = options(Backend::Cpu);
    let of = |basis: &Basis| {
        btfgpu::residual::reconstruct_carrier(basis, &cap, &opts, rank, &mut |_| {})
            .unwrap()
            .fit
    };
    let (fr, fl) = (of(&refined), of(&linear));
    // The closed form's normals are z or the window's average, whose neighbours share
    // most of it; the refined normals are each texel's own.
    let angle = |a: [f32; 3], b: [f32; 3]| {
        let d: f32 = (0..3).map(|k| a[k] * b[k]).sum();
        d.clamp(-1.0, 1.0).acos().to_degrees()
    };
    let moved = fr
        .texels
        .iter()
        .zip(&fl.texels)
        .filter(|(r, l)| angle(r.normal, l.normal) > 0.1)
        .count();
    assert!(
        moved * 2 > fr.texels.len(),
        "{moved} of {}",
        fr.texels.len()
    );
}

/// The lobe-refined carrier mixes in its free-normal twin by view zenith
/// (`NormalBlend`): the held fit and the residual solve are the same with or without it;
/// at every row the file holds `(1 - w) (residual + held carrier) + w free carrier` in the
/// color model (`w` the view's share: the full share toward the normal, none at grazing
/// views), exactly when the carrier keeps every texel's component; an invalid share is
/// refused.
#[test]
fn the_lobe_carrier_mixes_in_free_normals_toward_the_normal() {
    use btfgpu::residual::{carrier_encoded, NormalBlend, DEFAULT_NORMAL_BLEND, WARD_LOBE};
    let basis = residual_basis_of(ResidualSpec {
        carrier: WARD_LOBE.into(),
        ..spec()
    });
    let dir = scratch("carrier-free-normals");
    let cap = capture(&dir);
    let texels = cap.manifest.width * cap.manifest.height;
    // As many carrier components as texels: the carrier factors are exact.
    let rank = btfgpu::residual::reconstruct::CarrierRank(texels);
    let run = |blend: NormalBlend| {
        let o = Options {
            normal_blend: blend,
            ..options(Backend::Cpu)
        };
        btfgpu::residual::reconstruct_carrier(&basis, &cap, &o, rank, &mut |_| {}).unwrap()
    };
    let (mixed, held) = (run(DEFAULT_NORMAL_BLEND), run(NormalBlend::OFF));
    assert!(held.free.is_none());
    let free = mixed.free.as_ref().expect("a free-normal fit");
    assert_eq!(mixed.fit, held.fit);
    assert!(
        free.texels
            .iter()
            .zip(&held.fit.texels)
            .any(|(a, b)| a.normal != b.normal),
        "the free normals are the held ones"
    );
    let (views, lights) = (&basis.views, &basis.lights);
    let (mut worst, mut toward, mut grazing) = (0.0f64, 0usize, 0usize);
    for v in 0..views.len() {
        let w = DEFAULT_NORMAL_BLEND.at(views.get(v).theta);
        if w > 0.0 {
            toward += 1;
        } else {
            grazing += 1;
        }
        for l in (0..lights.len()).step_by(17) {
            let r = v * lights.len() + l;
            let (vd, ld) = (views.get(v).to_vec(), lights.get(l).to_vec());
            for t in (0..texels).step_by(5) {
                let f = carrier_encoded(&free.texels[t], vd, ld);
                for (c, &fc) in f.iter().enumerate() {
                    let (m, h) = (&mixed.btf.channels[c], &held.btf.channels[c]);
                    let k = basis.channels[c].rank();
                    // The residual part: the same solve, the rows scaled.
                    let rm: f64 = (0..k)
                        .map(|j| m.u[r * m.components + j] * m.sxv[t * m.components + j])
                        .sum();
                    let rh: f64 = (0..k)
                        .map(|j| h.u[r * h.components + j] * h.sxv[t * h.components + j])
                        .sum();
                    worst = worst.max((rm - (1.0 - w) * rh).abs());
                    let want = (1.0 - w) * h.value(r, t) + w * fc;
                    worst = worst.max((m.value(r, t) - want).abs());
                }
            }
        }
    }
    assert!(
        toward > 0 && grazing > 0,
        "{toward} views toward the normal, {grazing} grazing"
    );
    assert!(worst < 1e-3, "largest error {worst}");
    let bad = Options {
        normal_blend: NormalBlend {
            weight: 1.5,
            ..DEFAULT_NORMAL_BLEND
        },
        ..options(Backend::Cpu)
    };
    let e = btfgpu::residual::reconstruct_carrier(&basis, &cap, &bad, rank, &mut |_| {})
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("share"), "{e}");
    // The CLI refuses it before reading anything (clap's usage error, exit 2).
    for w in ["1.5", "-0.1", "half"] {
        let out = btfgpu(&[
            "reconstruct",
            "--basis",
            "x.basis",
            "--capture",
            "cap",
            "--out",
            "o.btf",
            "--free-normals",
            w,
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(
            err.contains("--free-normals") && err.contains("share"),
            "{err}"
        );
    }
}

#[test]
fn a_basis_of_the_wrong_kind_for_the_prior_is_refused() {
    let basis = residual_basis();
    let dir = scratch("carrier-kinds");
    let cap = capture(&dir);
    for prior in [Prior::Zero, Prior::Mean] {
        let o = Options {
            prior,
            ..options(Backend::Cpu)
        };
        let e = reconstruct_capture(&basis, &cap, &o, &mut |_| {})
            .err()
            .expect("refused")
            .to_string();
        assert!(
            e.contains("residual basis") && e.contains(prior.name()),
            "{e}"
        );
    }
    let class = Basis::learn(&materials(2, 4, 4, 7), Ranks([3, 2, 2])).unwrap();
    let e = reconstruct_capture(&class, &cap, &options(Backend::Cpu), &mut |_| {})
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("--prior carrier needs a residual basis"), "{e}");
    let tiled = Options {
        tile: Some(btfgpu::reconstruct::Tile::parse("0/2").unwrap()),
        ..options(Backend::Cpu)
    };
    let e = reconstruct_capture(&basis, &cap, &tiled, &mut |_| {})
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("--tile"), "{e}");
}

#[test]
fn the_cli_learns_a_residual_basis_and_reconstructs_with_it_by_default() {
    let dir = scratch("carrier-cli");
    let m = materials(3, 6, 5, 70);
    let mut files = Vec::new();
    for (i, b) in m.iter().enumerate() {
        let p = dir.join(format!("leather-{i}.btf"));
        b.write(&p).unwrap();
        files.push(p.display().to_string());
    }
    let basis = dir.join("res.basis").display().to_string();
    let mut args = vec![
        "basis",
        "--residual",
        "--rank",
        "4",
        "--photons",
        "0",
        "--out",
        &basis,
    ];
    args.extend(files.iter().map(|s| s.as_str()));
    let out = btfgpu(&args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains(
            "(residual basis: carrier ward-lobe (normals over 5 x 5 texels), training captures by tac7-30 (0 photons"
        ),
        "{err}"
    );
    // No scratch captures are left beside the output.
    let left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    let info = btfgpu_ok(&["info", &basis]);
    assert!(info.contains("residual basis: carrier ward-lobe (normals over 5 x 5 texels), training captures by tac7-30 (0 photons"), "{info}");
    let cap = capture(&dir);
    let capdir = cap.dir.display().to_string();
    let out = dir.join("r.btf").display().to_string();
    let sidecar = reconstruct_cli(&basis, &capdir, &out, &[]);
    assert_eq!(sidecar["sampling"]["prior"], "carrier", "{sidecar}");
    // The free normals' mix, as the reconstruction made it.
    let free = &sidecar["sampling"]["free_normals"];
    let d = btfgpu::residual::DEFAULT_NORMAL_BLEND;
    assert_eq!(free["share"], d.weight, "{sidecar}");
    assert_eq!(free["ramp_degrees"][1], d.ramp[1], "{sidecar}");
    assert_eq!(free["start"], d.start.name().as_str(), "{sidecar}");
    // The residual's automatic lambda: half a standard error by default, the class
    // basis's one standard error when asked for.
    let choice = &sidecar["lambda"]["choice"];
    assert_eq!(choice["rule"], "standard-errors", "{sidecar}");
    assert_eq!(choice["standard_errors"], 0.5, "{sidecar}");
    let out1 = dir.join("r1.btf").display().to_string();
    let side1 = reconstruct_cli(&basis, &capdir, &out1, &["--lambda", "auto-1se"]);
    assert_eq!(
        side1["lambda"]["choice"]["rule"], "one-standard-error",
        "{side1}"
    );
    assert_eq!(side1["lambda"]["choice"]["standard_errors"], 1.0, "{side1}");
    assert_eq!(
        side1["sampling"]["free_normals"]["share"], d.weight,
        "{side1}"
    );
    let out0 = dir.join("r0.btf").display().to_string();
    let side0 = reconstruct_cli(&basis, &capdir, &out0, &["--free-normals", "0"]);
    assert!(side0["sampling"]["free_normals"].is_null(), "{side0}");
    assert_ne!(
        std::fs::read(&out0).unwrap(),
        std::fs::read(&out).unwrap(),
        "the free normals changed nothing"
    );
    // The 1-SE rule's weights are never smaller than the half-SE rule's.
    for w in 0..2 {
        let (half, one) = (
            choice["lambda"][w].as_f64().unwrap(),
            side1["lambda"]["choice"]["lambda"][w].as_f64().unwrap(),
        );
        assert!(one >= half, "weight {w}: {one} against {half}");
        // The same curve (same capture, folds and texels), each rule's bound its own.
        let (ch, c1) = (
            &choice["curves"][w],
            &side1["lambda"]["choice"]["curves"][w],
        );
        assert_eq!(ch["points"], c1["points"]);
        assert!(
            !ch["points"].as_array().unwrap().is_empty(),
            "weight {w} has no curve"
        );
        let f = |c: &serde_json::Value, k: &str| c[k].as_f64().unwrap();
        assert!(f(ch, "error") <= f(ch, "bound"), "{ch}");
        assert!(f(ch, "bound") <= f(c1, "bound"), "{ch} against {c1}");
    }
    let btf = FactorizedBtf::read(Path::new(&out)).unwrap();
    let b = Basis::load(Path::new(&basis)).unwrap();
    assert!(btf.channels[0].components > b.channels[0].rank());
    // The paper's prior with a residual basis, and --residual without files, are refused.
    let out2 = dir.join("r2.btf").display().to_string();
    btfgpu_fails(
        &[
            "reconstruct",
            "--basis",
            &basis,
            "--capture",
            &capdir,
            "--out",
            &out2,
            "--prior",
            "zero",
        ],
        &["residual basis", "--prior zero"],
    );
    assert!(!Path::new(&out2).exists());
    // What needs a class basis refuses a residual one, naming the file, and writes nothing.
    let plan = dir.join("plan.json").display().to_string();
    btfgpu_fails(
        &[
            "design", "--basis", &basis, "--device", "tac7-45", "--budget", "40", "--out", &plan,
        ],
        &[
            "res.basis",
            "residual basis",
            "capture design",
            "class basis",
        ],
    );
    assert!(!Path::new(&plan).exists());
    btfgpu_fails(
        &[
            "eval",
            "--reference",
            &files[0],
            "--candidate",
            &files[1],
            "--basis",
            &basis,
        ],
        &["res.basis", "residual basis", "eval --basis", "class basis"],
    );
    // The refined carrier by name; an unknown one is refused.
    let refined = dir.join("refined.basis").display().to_string();
    let mut args = vec![
        "basis",
        "--residual",
        "--carrier",
        "ward-refined",
        "--rank",
        "4",
        "--photons",
        "0",
        "--out",
        &refined,
    ];
    args.extend(files.iter().map(|s| s.as_str()));
    let out = btfgpu(&args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("carrier ward-refined (normals over 5 x 5 texels)"),
        "{err}"
    );
    let info = btfgpu_ok(&["info", &refined]);
    assert!(
        info.contains("residual basis: carrier ward-refined"),
        "{info}"
    );
    let bad = btfgpu(&[
        "basis",
        "--residual",
        "--carrier",
        "phong",
        "--out",
        &out2,
        &files[0],
    ]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(2), "{err}");
    assert!(
        err.contains("phong") && err.contains("ward-refined"),
        "{err}"
    );
    assert!(!Path::new(&out2).exists());
    btfgpu_fails(
        &[
            "basis",
            "--residual",
            "--device",
            "no-such-device",
            "--out",
            &out2,
            &files[0],
        ],
        &["no-such-device"],
    );
}
