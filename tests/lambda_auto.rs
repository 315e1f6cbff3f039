//! `--lambda auto` against ground truth: on held-out synthetic materials of two classes
//! (leave-one-out, a `tac7-30` capture with shot noise), the automatically chosen weights
//! give an image-space error (linear RGB relative RMSE, as `eval` reports it) within 5% of
//! the best weights of a 2-D log grid over LY x LC found with the ground truth; and at
//! each one's best grid weights, interpolated sampling beats the nearest mapping.

mod common;

use btfgpu::basis::{BasisLearner, Ranks};
use btfgpu::capture::device::Device;
use btfgpu::capture::Capture;
use btfgpu::compress::CompressParams;
use btfgpu::directions::{DirectionSet, SamplingRule};
use btfgpu::eval::{compare_images_with, MetricOptions, Pairs, Rendered};
use btfgpu::formats::Scalar;
use btfgpu::reconstruct::{reconstruct_capture, Backend, Options};
use btfgpu::solve::{AutoLambda, Lambda, LambdaSetting};
use btfgpu::synth::simulate::{simulate, Noise, Subject};
use btfgpu::synth::{synthesize, Class, Material, MaterialSpec};
use common::*;

fn check_class(class: Class, held_out_seed: u64) {
    let dir = scratch(&format!("lambda-auto-{}", class.name()));
    let set = DirectionSet::ubo2014();
    let params = CompressParams {
        components: 24,
        scalar: Scalar::F32,
        ..CompressParams::default()
    };
    let mut learner = BasisLearner::new(faer::Par::rayon(0));
    for seed in (1..=4).filter(|&s| s != held_out_seed) {
        let m = Material::new(MaterialSpec::draw(class, 16, 16, seed));
        let btf = synthesize(&m, &set, &set, &params, &mut |_| {}).unwrap();
        learner.add(&format!("m{seed}"), &btf).unwrap();
    }
    let (basis, _) = learner.finish(Ranks([64, 48, 48])).unwrap();
    let truth = Material::new(MaterialSpec::draw(class, 16, 16, held_out_seed));
    let cap_dir = dir.join("capture");
    simulate(
        &Subject::Material(&truth),
        &Device::preset("tac7-30").unwrap().configurations(),
        Noise::shot(2000.0, 7).unwrap(),
        &cap_dir,
        &mut |_| {},
    )
    .unwrap();
    let capture = Capture::open(&cap_dir).unwrap();
    let pairs = Pairs::Random {
        count: 1500,
        seed: 3,
    };
    // The exact model's images once; every weight of the grid is scored against them
    // (relative RMSE only: FLIP would cost more than the reconstruction).
    let reference = Rendered::new(&truth, &set, &set, pairs).unwrap();
    let rmse_only = MetricOptions { flip: false };
    let error_with = |setting: LambdaSetting, sampling: SamplingRule| -> (f64, Lambda) {
        let options = Options {
            lambda: setting,
            sampling,
            backend: Backend::Cpu,
            scalar: Scalar::F32,
            confidence: false,
            tile: None,
            kernel: None,
            ..Default::default()
        };
        let rec = reconstruct_capture(&basis, &capture, &options, &mut |_| {}).unwrap();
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
    // The default sampling (interpolated) is the one auto is held to.
    let error = |setting: LambdaSetting| error_with(setting, Options::default().sampling);
    let (auto_err, auto) = error(LambdaSetting::Auto(AutoLambda::default()));
    // The grid: 7 x 7 log-spaced weights over five decades around the basis's scale.
    let top = basis.channels[0].sigma[0];
    let grid: Vec<f64> = (0..7)
        .map(|i| top * 10f64.powf(-4.5 + 0.75 * i as f64))
        .collect();
    let best_of = |sampling: SamplingRule| {
        let mut best = (f64::INFINITY, 0.0, 0.0);
        for &ly in &grid {
            for &lc in &grid {
                let given = LambdaSetting::Given(Lambda {
                    luminance: ly,
                    color: lc,
                });
                let (e, _) = error_with(given, sampling);
                eprintln!(
                    "{} {} grid LY {ly:.3e} LC {lc:.3e}: rel RMSE {e:.4}",
                    class.name(),
                    sampling.name()
                );
                if e < best.0 {
                    best = (e, ly, lc);
                }
            }
        }
        best
    };
    let best = best_of(Options::default().sampling);
    // Interpolated sampling against the paper's nearest mapping, each at its own best
    // weights.
    let nearest = best_of(SamplingRule::Nearest);
    eprintln!(
        "{}: best rel RMSE interpolated {:.4}, nearest {:.4}",
        class.name(),
        best.0,
        nearest.0
    );
    assert_eq!(Options::default().sampling, SamplingRule::Interpolated);
    assert!(
        best.0 < nearest.0,
        "{}: interpolated sampling's best error {} is not below nearest's {}",
        class.name(),
        best.0,
        nearest.0
    );
    eprintln!(
        "{}: auto LY {:.3e} LC {:.3e} rel RMSE {auto_err:.4}; grid best LY {:.3e} LC {:.3e} rel RMSE {:.4} (ratio {:.3})",
        class.name(),
        auto.luminance,
        auto.color,
        best.1,
        best.2,
        best.0,
        auto_err / best.0
    );
    assert!(
        auto_err <= 1.05 * best.0,
        "{}: auto lambda error {auto_err} is not within 5% of the grid's best {}",
        class.name(),
        best.0
    );
}

#[test]
fn auto_lambda_is_within_5_percent_of_the_ground_truth_grid_on_leather() {
    check_class(Class::Leather, 4);
}

#[test]
fn auto_lambda_is_within_5_percent_of_the_ground_truth_grid_on_fabric() {
    check_class(Class::Fabric, 2);
}
