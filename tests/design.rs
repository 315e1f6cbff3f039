//! Sampling design against the device's own configurations: on a held-out material of
//! each class (shot noise), N configurations of the cross-validated design reconstruct
//! with a lower image-space error than N of the preset's chosen at random (median over
//! seeds) and than the preset thinned evenly; the A-optimal design wins on its expected
//! error. Also the command line: `design` (with and without `--training`), then
//! `capture --plan`, and a budget larger than the candidates is a clear error.

mod common;

use btfgpu::basis::{BasisLearner, Ranks};
use btfgpu::capture::device::{Configuration, Device};
use btfgpu::capture::Capture;
use btfgpu::compress::CompressParams;
use btfgpu::design::{
    design, design_with, random_subset, thinned, Criterion, DesignOptions, RANDOM_SEEDS,
};
use btfgpu::directions::DirectionSet;
use btfgpu::eval::{compare_images_with, MetricOptions, Pairs, Rendered};
use btfgpu::formats::Scalar;
use btfgpu::reconstruct::{reconstruct_capture, Backend, Options};
use btfgpu::solve::{AutoLambda, LambdaSetting};
use btfgpu::synth::simulate::{simulate, Noise, Subject};
use btfgpu::synth::{synthesize, Class, Material, MaterialSpec};
use common::*;

/// One class: six training materials (12 x 12 texels, 16 components) and a basis of
/// rank 48/32/32, a held-out material captured by `tac7-30` with shot noise, the weights
/// chosen automatically on its full preset capture; then 120 images by the
/// cross-validated design (turntable candidates every 15 degrees), the preset evenly thinned
/// and the preset at random (median of the design's seeds), each reconstructed with those weights and scored in image space
/// (relative RMSE, linear RGB, 1500 seeded pairs). Returns (design, thinned, random
/// median, all 784), and checks the A-optimal design's own objective on the way.
fn held_out(class: Class, dir: &std::path::Path) -> [f64; 4] {
    let set = DirectionSet::ubo2014();
    let params = CompressParams {
        components: 16,
        scalar: Scalar::F32,
        ..CompressParams::default()
    };
    let mut learner = BasisLearner::new(faer::Par::rayon(0));
    let mut training = Vec::new();
    for seed in 1..=6 {
        let m = Material::new(MaterialSpec::draw(class, 12, 12, seed));
        let btf = synthesize(&m, &set, &set, &params, &mut |_| {}).unwrap();
        learner.add(&format!("m{seed}"), &btf).unwrap();
        training.push((format!("m{seed}"), btf));
    }
    let (basis, _) = learner.finish(Ranks([48, 32, 32])).unwrap();
    let truth = Material::new(MaterialSpec::draw(class, 12, 12, 100));
    let device = Device::preset("tac7-30").unwrap();
    let preset = device.configurations();
    let pairs = Pairs::Random {
        count: 1500,
        seed: 9,
    };
    let reference = Rendered::new(&truth, &set, &set, pairs).unwrap();
    let mut n_capture = 0;
    let mut run = |name: &str, configs: &[Configuration], lambda: LambdaSetting| {
        n_capture += 1;
        let cap_dir = dir.join(format!("{}-{n_capture}-{name}", class.name()));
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
        std::fs::remove_dir_all(&cap_dir).unwrap();
        let rmse_only = MetricOptions { flip: false };
        let m = compare_images_with(
            &reference,
            &rec.btf,
            &set,
            &set,
            pairs,
            rmse_only,
            &mut |_, _| {},
        )
        .unwrap();
        (m.rel_rmse, rec.report.lambda)
    };
    let (full, lambda) = run("full", &preset, LambdaSetting::Auto(AutoLambda::default()));
    let n = 120;
    let opts = DesignOptions {
        budget: n as f64,
        lambda,
        turntable_step_deg: 15.0,
        ..DesignOptions::default()
    };
    // The A-optimal design wins on its own objective, the expected error under the noise
    // model.
    let a = design(&basis, &device, &opts, &mut |_, _| {}).unwrap();
    assert_eq!(a.criterion, Criterion::AOptimal);
    assert!(a.expected.total < a.baselines.preset_random_median.unwrap().total);
    assert!(a.expected.total < a.baselines.preset_thinned.unwrap().total);
    // The cross-validated one on the training materials' reconstruction, and (below) on
    // the held-out material.
    let d = design_with(&basis, &device, &opts, &training, &mut |_, _| {}).unwrap();
    assert_eq!(d.images.len(), n);
    assert_eq!(d.criterion, Criterion::CrossValidated);
    let cv = d.cross_validated.clone().unwrap();
    assert_eq!(cv.training.len(), 6);
    assert!(cv.design.total < cv.preset_random_median.unwrap().total);
    assert!(cv.design.total < cv.preset_thinned.unwrap().total);
    let given = LambdaSetting::Given(lambda);
    let (designed, _) = run("design", &d.configurations(), given);
    let (thin, _) = run("thinned", &thinned(&preset, n), given);
    let mut randoms: Vec<f64> = RANDOM_SEEDS
        .iter()
        .map(|&s| run("random", &random_subset(&preset, n, s), given).0)
        .collect();
    randoms.sort_by(f64::total_cmp);
    let random = randoms[randoms.len() / 2];
    eprintln!(
        "held-out {} (6 training materials), {n} images, lambda {:.3e},{:.3e}: cross-validated design {designed:.4}, preset thinned {thin:.4}, preset at random (median of {}) {random:.4} ({randoms:.4?}); all {} preset images {full:.4}; cross-validated error: design {:.4}, thinned {:.4}, random {:.4}",
        class.name(),
        lambda.luminance,
        lambda.color,
        randoms.len(),
        preset.len(),
        cv.design.total,
        cv.preset_thinned.unwrap().total,
        cv.preset_random_median.unwrap().total,
    );
    [designed, thin, random, full]
}

#[test]
fn cross_validated_designs_beat_random_and_thinned_preset_ones_on_held_out_materials() {
    let dir = scratch("design-held-out");
    for class in [Class::Leather, Class::Fabric] {
        let [designed, thin, random, _full] = held_out(class, &dir);
        assert!(
            designed < random,
            "{}: design {designed} vs random median {random}",
            class.name()
        );
        assert!(
            designed < thin,
            "{}: design {designed} vs thinned {thin}",
            class.name()
        );
    }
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
    let m2 = Material::new(MaterialSpec::draw(Class::Fabric, 6, 5, 2));
    let btf2 = synthesize(&m2, &set, &set, &params, &mut |_| {}).unwrap();
    let (t1, t2) = (dir.join("fabric-01.btf"), dir.join("fabric-02.btf"));
    btf.write(&t1).unwrap();
    btf2.write(&t2).unwrap();
    let basis = btfgpu::basis::Basis::learn(&[btf, btf2], Ranks([8, 6, 6])).unwrap();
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
    assert_eq!(v["criterion"], "a-optimal");
    assert!(v["cross_validated"].is_null());
    // Cross-validated on the two training materials.
    let cv_plan = dir.join("plan-cv.json");
    let out = btfgpu_ok(&[
        "design",
        "--basis",
        s(&basis_path),
        "--device",
        "tac7-45",
        "--budget",
        "30",
        "--turntable-step",
        "15",
        "--training",
        s(&t1),
        s(&t2),
        "--out",
        s(&cv_plan),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["images"], 30);
    assert_eq!(v["criterion"], "cross-validated");
    assert_eq!(
        v["cross_validated"]["training"].as_array().unwrap().len(),
        2
    );
    let cv = btfgpu::design::Design::load(&cv_plan).unwrap();
    let c = cv.cross_validated.unwrap();
    // The greedy minimises this very error: it beats as many of the device's own
    // configurations, evenly thinned or drawn at random (the median of the seeds).
    let thinned = c.preset_thinned.as_ref().unwrap().total;
    let random = c.preset_random_median.as_ref().unwrap().total;
    assert!(
        c.design.total > 0.0 && c.design.total < thinned && c.design.total < random,
        "design {} vs thinned {thinned}, random median {random}",
        c.design.total
    );
    // One training material cannot be left out against the others; the same material
    // twice (issue 19, class 5; here through another spelling of its path) would be left
    // out against a copy of itself.
    let again = t1.parent().unwrap().join(".").join(t1.file_name().unwrap());
    for (training, out, needles) in [
        (vec![&t1], "one.json", &["fabric-01.btf", "at least 2"][..]),
        (
            vec![&t1, &t2, &again],
            "dup.json",
            &["is the same file as", "fabric-01.btf", "copy of itself"][..],
        ),
    ] {
        let out = dir.join(out);
        let mut args = vec![
            "design",
            "--basis",
            s(&basis_path),
            "--device",
            "tac7-45",
            "--budget",
            "30",
            "--training",
        ];
        args.extend(training.iter().map(|p| s(p)));
        args.extend(["--out", s(&out)]);
        btfgpu_fails(&args, needles);
        assert!(!out.exists());
    }
    // Issue 19, class 2: a turntable step that would make billions of candidates is
    // refused with the count before any is made (it aborted on a 1.4 TB allocation).
    btfgpu_fails(
        &[
            "design",
            "--basis",
            s(&basis_path),
            "--device",
            "tac7-45",
            "--budget",
            "30",
            "--turntable-step",
            "1e-9",
            "--out",
            s(&dir.join("tiny-step.json")),
        ],
        &[
            "turntable step of 0.000000001 degrees",
            "candidates",
            "larger --turntable-step",
        ],
    );
    assert!(!dir.join("tiny-step.json").exists());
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
    // Issue 19, class 6: a plan direction `reconstruct` would refuse (theta -30 points
    // up, but no capture manifest takes it) is refused by `capture --plan` already.
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&plan).unwrap()).unwrap();
    v["images"][0]["view"]["theta"] = (-30.0).into();
    let bad_plan = dir.join("bad-plan.json");
    std::fs::write(&bad_plan, serde_json::to_string(&v).unwrap()).unwrap();
    btfgpu_fails(
        &[
            "capture",
            "--material",
            s(&spec_path),
            "--plan",
            s(&bad_plan),
            "--out",
            s(&dir.join("cap3")),
        ],
        &["bad-plan.json", "image 0", "sample hemisphere"],
    );
    assert!(!dir.join("cap3").exists());
}
