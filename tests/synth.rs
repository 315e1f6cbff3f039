//! Synthetic materials: the mesoscale effects are really in the data (parallax,
//! self-shadowing, broken reciprocity, all absent from the flat version of the same
//! material), rendering is deterministic and tileable, the stored BTF matches the render,
//! and the scanner simulator writes what the devices deliver.

#![allow(clippy::needless_range_loop)] // channel loops index several arrays at once

mod common;

use btfgpu::capture::{device::Device, Capture, Kind};
use btfgpu::compress::CompressParams;
use btfgpu::directions::{Direction, DirectionSet};
use btfgpu::formats::dfmf::FactorizedBtf;
use btfgpu::formats::Scalar;
use btfgpu::synth::simulate::{dense_configurations, simulate, Noise, Subject};
use btfgpu::synth::{synthesize, Class, Material, MaterialSpec};
use common::*;

fn leather(size: usize, seed: u64, flat: bool) -> Material {
    let mut spec = MaterialSpec::draw(Class::Leather, size, size, seed);
    spec.flat = flat;
    Material::new(spec)
}

fn render(m: &Material, view: Direction, light: Direction) -> Vec<[f64; 3]> {
    let vs = m.view_samples(view.to_vec());
    let mut out = vec![[0.0; 3]; m.width() * m.height()];
    m.shade(&vs, light.to_vec(), &mut out);
    out
}

fn lum(c: [f64; 3]) -> f64 {
    btfgpu::color::rgb_to_yuv(c)[0]
}

/// Share of texels whose luminance changes by more than 20% between two views.
fn changed_share(m: &Material, v1: Direction, v2: Direction, l: Direction) -> f64 {
    let (a, b) = (render(m, v1, l), render(m, v2, l));
    let n = a
        .iter()
        .zip(&b)
        .filter(|(x, y)| (lum(**x) - lum(**y)).abs() > 0.2 * lum(**x).max(lum(**y)))
        .count();
    n as f64 / a.len() as f64
}

#[test]
fn parallax_moves_what_a_texel_shows() {
    let (real, flat) = (leather(64, 7, false), leather(64, 7, true));
    // Views far from the light's mirror direction, so the specular lobe barely matters.
    let l = Direction::from_degrees(45.0, 180.0);
    let (v1, v2) = (
        Direction::from_degrees(0.0, 0.0),
        Direction::from_degrees(60.0, 90.0),
    );
    let (sr, sf) = (
        changed_share(&real, v1, v2, l),
        changed_share(&flat, v1, v2, l),
    );
    eprintln!("share of texels changing > 20% with view: real {sr:.3}, flat {sf:.3}");
    assert!(sr > 0.25, "real {sr}");
    assert!(sf < 0.02, "flat {sf}");
}

#[test]
fn shadowed_share_grows_with_light_zenith_and_shadows_are_dark() {
    let m = leather(64, 8, false);
    let vs = m.view_samples(Direction::from_degrees(0.0, 0.0).to_vec());
    let mut last = -1.0;
    for zenith in [0.0, 30.0, 60.0, 75.0] {
        let l = Direction::from_degrees(zenith, 40.0);
        let vis = m.visibility(&vs, l.to_vec());
        let share = vis.iter().filter(|&&v| v < 0.5).count() as f64 / vis.len() as f64;
        eprintln!("light zenith {zenith}: shadowed share {share:.3}");
        assert!(share > last, "zenith {zenith}: {share} <= {last}");
        last = share;
        if zenith == 75.0 {
            assert!(share > 0.05, "{share}");
            let mut rgb = vec![[0.0; 3]; vis.len()];
            m.shade(&vs, l.to_vec(), &mut rgb);
            let mean = |lit: bool| {
                let v: Vec<f64> = vis
                    .iter()
                    .zip(&rgb)
                    .filter(|(s, _)| (**s > 0.5) == lit)
                    .map(|(_, c)| lum(*c))
                    .collect();
                v.iter().sum::<f64>() / v.len() as f64
            };
            assert!(
                mean(false) < 0.5 * mean(true),
                "shadowed {} lit {}",
                mean(false),
                mean(true)
            );
        }
    }
    assert_eq!(
        leather(32, 8, true)
            .visibility(
                &leather(32, 8, true).view_samples(glam::DVec3::Z),
                Direction::from_degrees(75.0, 0.0).to_vec()
            )
            .iter()
            .filter(|&&v| v < 1.0)
            .count(),
        0
    );
}

#[test]
fn apparent_brdf_reciprocity_breaks_only_with_geometry() {
    let (real, flat) = (leather(48, 9, false), leather(48, 9, true));
    let set = ubo_subset(49); // up to the 45-degree ring
    let pairs: Vec<(Direction, Direction)> = (0..20)
        .map(|i| (set.get((i * 7 + 3) % 49), set.get((i * 11 + 20) % 49)))
        .collect();
    let mut broken = 0usize;
    let mut total = 0usize;
    let mut flat_worst = 0f64;
    for &(v, l) in &pairs {
        for (m, is_real) in [(&real, true), (&flat, false)] {
            let (a, b) = (render(m, v, l), render(m, l, v));
            for (x, y) in a.iter().zip(&b) {
                // Divide the light's cosine (the cosine flag) out of both.
                let (fa, fb) = (lum(*x) / l.to_vec().z, lum(*y) / v.to_vec().z);
                let rel = (fa - fb).abs() / fa.max(fb);
                if is_real {
                    total += 1;
                    broken += (rel > 0.1) as usize;
                } else {
                    flat_worst = flat_worst.max(rel);
                }
            }
        }
    }
    let share = broken as f64 / total as f64;
    eprintln!(
        "reciprocity broken by > 10% for {share:.3} of texel-pairs; flat worst {flat_worst:e}"
    );
    assert!(share > 0.2, "{share}");
    assert!(flat_worst < 1e-9, "{flat_worst}");
}

#[test]
fn deterministic_positive_and_tileable() {
    for class in [Class::Leather, Class::Fabric] {
        let spec = MaterialSpec::draw(class, 40, 40, 3);
        let (a, b) = (Material::new(spec.clone()), Material::new(spec.clone()));
        let (v, l) = (
            Direction::from_degrees(52.5, 7.5),
            Direction::from_degrees(30.0, 195.0),
        );
        let (ra, rb) = (render(&a, v, l), render(&b, v, l));
        assert_eq!(ra, rb, "{class:?} deterministic");
        assert!(ra.iter().flatten().all(|x| x.is_finite() && *x > 0.0));
        // Tileable: a material twice the size with the same features per period... is the
        // same pattern twice. Same spec with doubled size and feature size doubled would
        // change the noise lattice, so check wrap-around continuity instead: the jump
        // across the border is no larger than the largest jump inside.
        let w = 40;
        let lumr: Vec<f64> = ra.iter().map(|c| lum(*c)).collect();
        let jump = |x0: usize, x1: usize, y: usize| (lumr[y * w + x0] - lumr[y * w + x1]).abs();
        let inner = (0..w)
            .flat_map(|y| (0..w - 1).map(move |x| (x, y)))
            .map(|(x, y)| jump(x, x + 1, y))
            .fold(0.0, f64::max);
        let border = (0..w).map(|y| jump(w - 1, 0, y)).fold(0.0, f64::max);
        assert!(
            border <= inner * 1.0001,
            "{class:?}: border jump {border} vs inner {inner}"
        );
        // Materials of a class differ by their seed.
        assert_ne!(MaterialSpec::draw(class, 40, 40, 4).params, spec.params);
    }
}

#[test]
fn stored_btf_matches_the_render_and_capture_from_btf_reproduces_it() {
    let dir = scratch("synth-btf");
    let set = DirectionSet::ubo2003();
    let spec = MaterialSpec::draw(Class::Fabric, 24, 20, 5);
    let m = Material::new(spec);
    let params = CompressParams {
        components: 40,
        scalar: Scalar::F32,
        ..CompressParams::default()
    };
    let btf = synthesize(&m, &set, &set, &params, &mut |_| {}).unwrap();
    assert!(btf.header.cosine_flag);
    let path = dir.join("fabric-01.btf");
    btf.write(&path).unwrap();
    let btf = FactorizedBtf::read(&path).unwrap();
    // Render vs stored, in the color model's channels, over a spread of pairs.
    let (mut num, mut den) = (0.0, 0.0);
    for i in 0..40 {
        let (v, l) = ((i * 13) % 81, (i * 29 + 5) % 81);
        let rgb = render(&m, set.get(v), set.get(l));
        for (t, c) in rgb.iter().enumerate() {
            let e = btfgpu::color::encode(*c).unwrap();
            for k in 0..3 {
                let d = btf.channels[k].value(v * 81 + l, t) - e[k];
                num += d * d;
                den += e[k] * e[k];
            }
        }
    }
    let rel = (num / den).sqrt();
    eprintln!("stored BTF vs render (40 components of 81 x 81 pairs): relative error {rel:.4}");
    assert!(rel < 0.02, "{rel}");
    // capture --material FILE.btf at its own directions gives the stored values.
    let cap = dir.join("cap");
    let configs: Vec<_> = dense_configurations(&set).into_iter().step_by(97).collect();
    simulate(
        &Subject::Btf(&btf),
        &configs,
        Noise::None,
        &cap,
        &mut |_| {},
    )
    .unwrap();
    let capture = Capture::open(&cap).unwrap();
    assert_eq!(capture.len(), configs.len());
    for i in [0, 5, capture.len() - 1] {
        let img = capture.load(i).unwrap();
        let row = (i * 97 / 81) * 81 + (i * 97) % 81;
        let want = btfgpu::formats::decode::decode_rgb(&btf, row / 81, row % 81).unwrap();
        assert_eq!(img.image.data, want.data, "image {i}");
    }
}

#[test]
fn device_capture_round_trips_through_the_manifest() {
    let dir = scratch("synth-capture");
    let m = leather(16, 2, false);
    let device = Device::preset("tac7-45").unwrap();
    let configs = device.configurations();
    let out = dir.join("cap");
    simulate(
        &Subject::Material(&m),
        &configs,
        Noise::None,
        &out,
        &mut |_| {},
    )
    .unwrap();
    let cap = Capture::open(&out).unwrap();
    assert_eq!(cap.len(), 560);
    let mono = cap
        .manifest
        .images
        .iter()
        .filter(|e| e.kind == Kind::Mono)
        .count();
    assert_eq!((mono, cap.len() - mono), (480, 80));
    // Directions are the device's exact ones, turntable applied, not snapped.
    for (e, c) in cap.manifest.images.iter().zip(&configs) {
        assert!(e.view.angle_to(c.view) < 1e-9);
        assert!(e.light.angle_to(c.light) < 1e-9);
        assert_eq!(e.kind, c.kind);
    }
    // Image 0: camera at zenith 5, first LED, turntable 0 -> exact render (luminance).
    let img = cap.load(0).unwrap();
    let want = render(&m, configs[0].view, configs[0].light);
    for (g, w) in img.image.data.iter().zip(&want) {
        assert!((*g as f64 - lum(*w)).abs() <= 1e-6 * lum(*w).max(1.0));
    }
    // Shot noise: unbiased on average, deterministic for a seed, and really noisy.
    let n1 = dir.join("noisy1");
    let n2 = dir.join("noisy2");
    let few: Vec<_> = configs[..3].to_vec();
    for p in [&n1, &n2] {
        simulate(
            &Subject::Material(&m),
            &few,
            Noise::Shot {
                exposure: 500.0,
                seed: 9,
            },
            p,
            &mut |_| {},
        )
        .unwrap();
    }
    let (a, b) = (
        Capture::open(&n1).unwrap().load(0).unwrap(),
        Capture::open(&n2).unwrap().load(0).unwrap(),
    );
    assert_eq!(a.image.data, b.image.data);
    let exact = cap.load(0).unwrap().image.data;
    let diff = a
        .image
        .data
        .iter()
        .zip(&exact)
        .filter(|(x, y)| x != y)
        .count();
    assert!(diff > exact.len() / 2);
    let (ma, me) = (a.image.data.iter().sum::<f32>(), exact.iter().sum::<f32>());
    assert!((ma - me).abs() < 0.1 * me, "{ma} vs {me}");
}

#[test]
fn synth_and_capture_commands() {
    let dir = scratch("synth-cli");
    let out = dir.join("class");
    btfgpu_ok(&[
        "synth",
        "--class",
        "fabric",
        "--count",
        "2",
        "--size",
        "12x10",
        "--directions",
        "ubo2003",
        "--components",
        "8",
        "--seed",
        "4",
        "--out",
        s(&out),
    ]);
    assert_eq!(
        files_in(&out),
        vec![
            "fabric-01.btf",
            "fabric-01.json",
            "fabric-02.btf",
            "fabric-02.json"
        ]
    );
    let spec: MaterialSpec =
        serde_json::from_str(&std::fs::read_to_string(out.join("fabric-02.json")).unwrap())
            .unwrap();
    assert_eq!((spec.seed, spec.width, spec.height), (5, 12, 10));
    let cap = dir.join("cap");
    btfgpu_ok(&[
        "capture",
        "--material",
        s(&out.join("fabric-01.json")),
        "--device",
        "tac7-30",
        "--out",
        s(&cap),
    ]);
    assert_eq!(Capture::open(&cap).unwrap().len(), 784);
    let dense = dir.join("dense");
    btfgpu_ok(&[
        "capture",
        "--material",
        s(&out.join("fabric-01.btf")),
        "--device",
        "dense:ubo2003",
        "--out",
        s(&dense),
    ]);
    assert_eq!(Capture::open(&dense).unwrap().len(), 81 * 81);
    btfgpu_fails(
        &[
            "capture",
            "--material",
            s(&out.join("fabric-01.json")),
            "--device",
            "nope.json",
            "--out",
            s(&dir.join("x")),
        ],
        &["nope.json"],
    );
    let o = btfgpu(&[
        "synth",
        "--class",
        "leather",
        "--size",
        "0x4",
        "--out",
        s(&dir.join("y")),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("not an integer in 1..=16384"));
    assert!(!dir.join("y").exists());
}
