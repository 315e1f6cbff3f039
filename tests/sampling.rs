//! Interpolated sampling: a capture taken exactly at the basis's directions gives the same
//! reconstruction under every sampling rule (each image's taps are its own row alone), and
//! one taken between them does not.

mod common;

use btfgpu::basis::{BasisLearner, Ranks};
use btfgpu::capture::device::{Configuration, Device};
use btfgpu::capture::Capture;
use btfgpu::compress::CompressParams;
use btfgpu::directions::{DirectionSet, SamplingRule};
use btfgpu::formats::Scalar;
use btfgpu::reconstruct::{reconstruct_capture, Backend, Options};
use btfgpu::solve::Lambda;
use btfgpu::synth::simulate::{simulate, Noise, Subject};
use btfgpu::synth::{synthesize, Class, Material, MaterialSpec};
use common::*;

#[test]
fn capture_at_basis_directions_is_the_same_under_every_rule() {
    let dir = scratch("sampling-snapped");
    let set = DirectionSet::ubo2003();
    let params = CompressParams {
        components: 8,
        scalar: Scalar::F32,
        ..CompressParams::default()
    };
    let mut learner = BasisLearner::new(faer::Par::rayon(0));
    for seed in 1..=2 {
        let m = Material::new(MaterialSpec::draw(Class::Leather, 9, 7, seed));
        let btf = synthesize(&m, &set, &set, &params, &mut |_| {}).unwrap();
        learner.add(&format!("m{seed}"), &btf).unwrap();
    }
    let (basis, _) = learner.finish(Ranks([12, 8, 8])).unwrap();
    let truth = Material::new(MaterialSpec::draw(Class::Leather, 9, 7, 3));
    let configs = Device::preset("tac7-30").unwrap().configurations();
    let snap = |d| set.get(set.nearest(d).unwrap().0);
    let snapped: Vec<Configuration> = configs
        .iter()
        .map(|c| Configuration {
            view: snap(c.view),
            light: snap(c.light),
            kind: c.kind,
        })
        .collect();
    let lambda = Lambda {
        luminance: 20.0,
        color: 2.0,
    };
    let mut results = Vec::new();
    for (name, cfgs) in [("snapped", &snapped), ("device", &configs)] {
        let cap_dir = dir.join(name);
        simulate(
            &Subject::Material(&truth),
            cfgs,
            Noise::shot(5000.0, 3).unwrap(),
            &cap_dir,
            &mut |_| {},
        )
        .unwrap();
        let capture = Capture::open(&cap_dir).unwrap();
        let factors: Vec<Vec<Vec<f64>>> = [
            SamplingRule::Nearest,
            SamplingRule::Interpolated,
            SamplingRule::InverseDistance { k: 3 },
        ]
        .into_iter()
        .map(|sampling| {
            let options = Options {
                lambda: lambda.into(),
                sampling,
                backend: Backend::Cpu,
                scalar: Scalar::F32,
                confidence: false,
                tile: None,
                kernel: None,
                ..Default::default()
            };
            let rec = reconstruct_capture(&basis, &capture, &options, &mut |_| {}).unwrap();
            assert_eq!(rec.report.sampling.rule, sampling);
            rec.btf.channels.iter().map(|c| c.sxv.clone()).collect()
        })
        .collect();
        results.push(factors);
    }
    let snapped = &results[0];
    assert_eq!(
        snapped[0], snapped[1],
        "barycentric differs at stored directions"
    );
    assert_eq!(
        snapped[0], snapped[2],
        "inverse distance differs at stored directions"
    );
    let device = &results[1];
    assert_ne!(
        device[0], device[1],
        "between stored directions the rules must differ"
    );
}
