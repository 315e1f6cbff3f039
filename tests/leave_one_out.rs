//! Leave-one-out on a synthetic leather class: a held-out material reconstructed from a
//! simulated `tac7-30` capture beats the class mean and is within a small factor of the
//! best the basis can do (its own projection onto the basis), on both backends.

mod common;

use btfgpu::basis::{BasisLearner, Ranks};
use btfgpu::capture::device::Device;
use btfgpu::capture::Capture;
use btfgpu::compress::CompressParams;
use btfgpu::directions::DirectionSet;
use btfgpu::eval::{channel_errors, class_mean_errors, projection_errors};
use btfgpu::formats::Scalar;
use btfgpu::reconstruct::{reconstruct_capture, Backend, Options};
use btfgpu::solve::Lambda;
use btfgpu::synth::simulate::{simulate, Noise, Subject};
use btfgpu::synth::{synthesize, Class, Material, MaterialSpec};
use common::*;

#[test]
fn held_out_leather_is_reconstructed_between_projection_and_class_mean() {
    let dir = scratch("leave-one-out");
    let set = DirectionSet::ubo2014();
    let params = CompressParams {
        components: 24,
        scalar: Scalar::F32,
        ..CompressParams::default()
    };
    let mut materials = Vec::new();
    let mut specs = Vec::new();
    for seed in 1..=4 {
        let spec = MaterialSpec::draw(Class::Leather, 16, 16, seed);
        let m = Material::new(spec.clone());
        materials.push(synthesize(&m, &set, &set, &params, &mut |_| {}).unwrap());
        specs.push(spec);
    }
    let (held_out, training) = materials.split_last().unwrap();
    let mut learner = BasisLearner::new(faer::Par::rayon(0));
    for (i, m) in training.iter().enumerate() {
        learner.add(&format!("leather-{:02}", i + 1), m).unwrap();
    }
    let (basis, _) = learner.finish(Ranks([72, 72, 72])).unwrap();
    let cap_dir = dir.join("capture");
    let m = Material::new(specs[3].clone());
    simulate(
        &Subject::Material(&m),
        &Device::preset("tac7-30").unwrap().configurations(),
        Noise::None,
        &cap_dir,
        &mut |_| {},
    )
    .unwrap();
    let capture = Capture::open(&cap_dir).unwrap();
    let lambda = Lambda {
        luminance: 30.0,
        color: 2.0,
    };
    let proj = projection_errors(&basis, held_out).unwrap();
    let mean = class_mean_errors(training, held_out).unwrap();
    for backend in [Backend::Cpu, Backend::Gpu] {
        let options = Options {
            lambda: lambda.into(),
            backend,
            scalar: Scalar::F32,
            ..Options::default()
        };
        let rec = reconstruct_capture(&basis, &capture, &options, &mut |_| {}).unwrap();
        let errs = channel_errors(&rec.btf, held_out).unwrap();
        for c in 0..3 {
            let (e, norm) = errs[c];
            let (e, p, mn) = (e / norm, proj[c] / norm, mean[c] / norm);
            eprintln!("{backend:?} channel {c}: reconstruction {e:.4}, projection {p:.4}, class mean {mn:.4}");
            assert!(
                e < mn,
                "channel {c}: reconstruction {e} does not beat the class mean {mn}"
            );
            assert!(
                e < 3.0 * p,
                "channel {c}: reconstruction {e} is not within 3x of the projection {p}"
            );
        }
    }
}
