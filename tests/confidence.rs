//! The confidence map against held-out reconstructions (leave-one-out on two synthetic
//! classes, a `tac7-30` capture with shot noise): its predicted error per view-light row
//! is positively rank-correlated with the measured error, and directions the capture
//! covered are predicted more confident than grazing pairs no image came near.

mod common;

use btfgpu::basis::{BasisLearner, Ranks};
use btfgpu::capture::device::Device;
use btfgpu::capture::Capture;
use btfgpu::compress::CompressParams;
use btfgpu::directions::DirectionSet;
use btfgpu::eval::row_errors;
use btfgpu::formats::Scalar;
use btfgpu::reconstruct::{reconstruct_capture, Backend, Options};
use btfgpu::solve::confidence::spearman;
use btfgpu::synth::simulate::{simulate, Noise, Subject};
use btfgpu::synth::{synthesize, Class, Material, MaterialSpec};
use common::*;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn check_class(class: Class, held_out_seed: u64) {
    let dir = scratch(&format!("confidence-{}", class.name()));
    let set = DirectionSet::ubo2014();
    let params = CompressParams {
        components: 16,
        scalar: Scalar::F32,
        ..CompressParams::default()
    };
    let mut learner = BasisLearner::new(faer::Par::rayon(0));
    let mut held = None;
    for seed in 1..=4 {
        let m = Material::new(MaterialSpec::draw(class, 12, 12, seed));
        let btf = synthesize(&m, &set, &set, &params, &mut |_| {}).unwrap();
        if seed == held_out_seed {
            held = Some((btf, m));
        } else {
            learner.add(&format!("m{seed}"), &btf).unwrap();
        }
    }
    let (held_btf, truth) = held.unwrap();
    let (basis, _) = learner.finish(Ranks([48, 32, 32])).unwrap();
    let cap_dir = dir.join("capture");
    simulate(
        &Subject::Material(&truth),
        &Device::preset("tac7-30").unwrap().configurations(),
        Noise::shot(2000.0, 5).unwrap(),
        &cap_dir,
        &mut |_| {},
    )
    .unwrap();
    let capture = Capture::open(&cap_dir).unwrap();
    let options = Options {
        backend: Backend::Cpu,
        scalar: Scalar::F32,
        confidence: true,
        ..Options::default()
    };
    let rec = reconstruct_capture(&basis, &capture, &options, &mut |_| {}).unwrap();
    let conf = rec.report.confidence.clone().unwrap();
    assert_eq!((conf.views, conf.lights), (set.len(), set.len()));
    let measured = row_errors(&rec.btf, &held_btf).unwrap();
    let nl = set.len();
    for (c, ch) in conf.channels.iter().enumerate() {
        // Per row: how near the images that sample this channel came (the larger of the
        // view and light angles to one image's, minimised over images), degrees. Color is
        // sampled by the rgb images only.
        let images: Vec<_> = capture
            .manifest
            .images
            .iter()
            .filter(|e| c == 0 || e.kind == btfgpu::capture::Kind::Rgb)
            .collect();
        let nearness: Vec<f64> = (0..set.len() * nl)
            .map(|row| {
                let (v, l) = (set.get(row / nl), set.get(row % nl));
                images
                    .iter()
                    .map(|e| e.view.angle_to(v).max(e.light.angle_to(l)).to_degrees())
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        assert_eq!(ch.prior_fraction.len(), set.len() * nl);
        assert!(ch.sigma.is_some_and(|s| s > 0.0), "{c}: {:?}", ch.sigma);
        assert_eq!(ch.sd.len(), set.len() * nl);
        let rho = spearman(&ch.sd, &measured[c]).unwrap();
        // Covered: the basis pairs nearest to this channel's images.
        let sampling = &rec.report.sampling;
        let mut rows: Vec<usize> = sampling.images[c]
            .iter()
            .map(|&i| sampling.pairs[i].0 * nl + sampling.pairs[i].1)
            .collect();
        rows.sort_unstable();
        rows.dedup();
        let covered: Vec<f64> = rows.iter().map(|&r| ch.sd[r]).collect();
        let grazing: Vec<f64> = (0..ch.sd.len())
            .filter(|&r| {
                let (v, l) = (set.get(r / nl), set.get(r % nl));
                nearness[r] > 25.0 && v.theta.to_degrees() > 70.0 && l.theta.to_degrees() > 70.0
            })
            .map(|r| ch.sd[r])
            .collect();
        let (mc, mg) = (median(covered.clone()), median(grazing.clone()));
        eprintln!(
            "{} {}: Spearman rho {rho:.3} (predicted vs measured row error); median predicted sd covered {mc:.4e} ({} rows), far grazing {mg:.4e} ({} rows)",
            class.name(),
            ch.channel,
            covered.len(),
            grazing.len()
        );
        assert!(rho > 0.2, "{} {}: rho {rho}", class.name(), ch.channel);
        assert!(!covered.is_empty() && !grazing.is_empty());
        assert!(
            mc < mg,
            "{} {}: covered rows {mc} not more confident than far grazing ones {mg}",
            class.name(),
            ch.channel
        );
    }
}

#[test]
fn confidence_predicts_the_error_on_leather() {
    check_class(Class::Leather, 4);
}

#[test]
fn confidence_predicts_the_error_on_fabric() {
    check_class(Class::Fabric, 2);
}
