//! Sampling design against the device's own configurations: N designed configurations
//! have a lower expected error under the class model than N of the preset's chosen at
//! random (median over seeds) and than the preset thinned evenly; on a held-out material
//! (leave-one-out, shot noise) all three are reconstructed and their image-space errors
//! printed. Also the command line: `design`, then `capture --plan`, and a budget larger
//! than the candidates is a clear error.

mod common;

use btfgpu::basis::{BasisLearner, Ranks};
use btfgpu::capture::device::{Configuration, Device};
use btfgpu::capture::Capture;
use btfgpu::compress::CompressParams;
use btfgpu::design::{design, random_subset, thinned, DesignOptions};
use btfgpu::directions::DirectionSet;
use btfgpu::eval::{compare_images, Pairs};
use btfgpu::formats::dfmf::Scalar;
use btfgpu::reconstruct::{reconstruct_capture, Backend, Options};
use btfgpu::solve::{AutoLambda, LambdaSetting};
use btfgpu::synth::simulate::{simulate, Noise, Subject};
use btfgpu::synth::{synthesize, Class, Material, MaterialSpec};
use common::*;

#[test]
fn designed_configurations_beat_random_and_thinned_preset_ones_in_expected_error() {
    let dir = scratch("design-held-out");
    let set = DirectionSet::ubo2014();
    let params = CompressParams {
        components: 16,
        scalar: Scalar::F32,
        ..CompressParams::default()
    };
    let mut learner = BasisLearner::new(faer::Par::rayon(0));
    for seed in 1..=3 {
        let m = Material::new(MaterialSpec::draw(Class::Leather, 12, 12, seed));
        let btf = synthesize(&m, &set, &set, &params, &mut |_| {}).unwrap();
        learner.add(&format!("m{seed}"), &btf).unwrap();
    }
    let (basis, _) = learner.finish(Ranks([48, 32, 32])).unwrap();
    let truth = Material::new(MaterialSpec::draw(Class::Leather, 12, 12, 4));
    let device = Device::preset("tac7-30").unwrap();
    let preset = device.configurations();
    let pairs = Pairs::Random {
        count: 1500,
        seed: 9,
    };
    let mut n_capture = 0;
    let mut run = |name: &str, configs: &[Configuration], lambda: LambdaSetting| {
        n_capture += 1;
        let cap_dir = dir.join(format!("{n_capture}-{name}"));
        simulate(
            &Subject::Material(&truth),
            configs,
            Noise::shot(2000.0, 11).unwrap(),
            &cap_dir,
            &mut |_| {},
        )
        .unwrap();
        let capture = Capture::open(&cap_dir).unwrap();
        let options = Options {
            lambda,
            backend: Backend::Cpu,
            scalar: Scalar::F32,
            ..Options::default()
        };
        let rec = reconstruct_capture(&basis, &capture, &options, &mut |_| {}).unwrap();
        let m = compare_images(&truth, &rec.btf, &set, &set, pairs, &mut |_, _| {}).unwrap();
        (m.rel_rmse, rec.report.lambda)
    };
    // The class's weights: chosen automatically on a full preset capture.
    let (full, lambda) = run("full", &preset, LambdaSetting::Auto(AutoLambda::default()));
    let n = 120;
    let opts = DesignOptions {
        budget: n as f64,
        lambda,
        ..DesignOptions::default()
    };
    let d = design(&basis, &device, &opts, &mut |_, _| {}).unwrap();
    assert_eq!(d.images.len(), n);
    let b = &d.baselines;
    assert!(d.expected.total < b.preset_random_median.unwrap().total);
    assert!(d.expected.total < b.preset_thinned.unwrap().total);
    let given = LambdaSetting::Given(lambda);
    let (designed, _) = run("design", &d.configurations(), given);
    let (thin, _) = run("thinned", &thinned(&preset, n), given);
    let mut randoms: Vec<f64> = [1u64, 2, 3]
        .iter()
        .map(|&s| run("random", &random_subset(&preset, n, s), given).0)
        .collect();
    randoms.sort_by(f64::total_cmp);
    let random = randoms[1];
    eprintln!(
        "held-out leather, {n} images, lambda {:.3e},{:.3e}: design {designed:.4}, random preset (median of 3) {random:.4} ({randoms:?}), thinned preset {thin:.4}; all {} preset images {full:.4}; expected: design {:.4e}, random {:.4e}, thinned {:.4e}",
        lambda.luminance,
        lambda.color,
        preset.len(),
        d.expected.total,
        b.preset_random_median.unwrap().total,
        b.preset_thinned.unwrap().total
    );
    // The held-out image-space errors are printed, not compared: under the linear-RGB
    // metric the design does not beat the preset's own configurations yet (README,
    // "Sampling design"). What is asserted is the design's own objective, above, and that
    // the plan is a usable capture: within twice the error of all 784 preset images.
    assert!(
        designed < 2.0 * full,
        "design {designed} vs full preset {full}"
    );
}

#[test]
fn design_and_capture_plan_on_the_command_line() {
    let dir = scratch("design-cli");
    let set = DirectionSet::ubo2003();
    let params = CompressParams {
        components: 6,
        scalar: Scalar::F32,
        ..CompressParams::default()
    };
    let spec = MaterialSpec::draw(Class::Fabric, 6, 5, 1);
    let m = Material::new(spec.clone());
    let btf = synthesize(&m, &set, &set, &params, &mut |_| {}).unwrap();
    let basis = btfgpu::basis::Basis::learn(&[btf], Ranks([8, 6, 6])).unwrap();
    let basis_path = dir.join("class.basis");
    basis.save(&basis_path).unwrap();
    let spec_path = dir.join("m.json");
    std::fs::write(&spec_path, serde_json::to_string(&spec).unwrap()).unwrap();
    let plan = dir.join("plan.json");
    let out = btfgpu_ok(&[
        "design",
        "--basis",
        s(&basis_path),
        "--device",
        "tac7-45",
        "--budget",
        "40",
        "--turntable-step",
        "15",
        "--out",
        s(&plan),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["images"], 40);
    let cap = dir.join("cap");
    btfgpu_ok(&[
        "capture",
        "--material",
        s(&spec_path),
        "--plan",
        s(&plan),
        "--out",
        s(&cap),
    ]);
    let capture = Capture::open(&cap).unwrap();
    let d = btfgpu::design::Design::load(&plan).unwrap();
    assert_eq!(capture.len(), 40);
    for (e, p) in capture.manifest.images.iter().zip(&d.images) {
        assert!(e.view.angle_to(p.view) < 1e-9 && e.light.angle_to(p.light) < 1e-9);
        assert_eq!(e.kind, p.kind);
    }
    // A budget beyond every candidate: a clear error, no plan written.
    let too_many = dir.join("too-many.json");
    btfgpu_fails(
        &[
            "design",
            "--basis",
            s(&basis_path),
            "--device",
            "tac7-45",
            "--budget",
            "100000",
            "--out",
            s(&too_many),
        ],
        &["budget of 100000", "candidates", "tac7-45"],
    );
    assert!(!too_many.exists());
    // A plan that is not one.
    btfgpu_fails(
        &[
            "capture",
            "--material",
            s(&spec_path),
            "--plan",
            s(&spec_path),
            "--out",
            s(&dir.join("cap2")),
        ],
        &["m.json", "not a capture plan"],
    );
}
