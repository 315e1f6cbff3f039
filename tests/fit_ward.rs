//! The Ward SVBRDF fit (`btfgpu::fit`): recovery of known parameters from data rendered
//! with the model itself at the `tac7-30` directions, the simpler baselines, masked and
//! non-finite samples, and the fit folder (round trip, bad folders).
#![allow(clippy::needless_range_loop)] // channel loops index several arrays at once

mod common;

use std::path::{Path, PathBuf};

use btfgpu::capture::device::Device;
use btfgpu::capture::{Capture, CaptureWriter, Kind, Manifest, MANIFEST};
use btfgpu::color::rgb_to_yuv;
use btfgpu::directions::Direction;
use btfgpu::fit::{fit_capture, fit_capture_with, FitModel, FitOptions, WardFit, WardParams};
use btfgpu::formats::image::{write_exr, Image};
use btfgpu::formats::Scalar;
use common::*;
use glam::DVec3;
use rand::Rng;

/// Known parameters of one texel.
#[derive(Clone, Copy, Debug)]
struct Truth {
    diffuse: [f64; 3],
    specular: f64,
    alpha: f64,
    normal: DVec3,
}

/// The model value, written out here from the formula (independent of the fit's code):
/// `(rho_d / pi + rho_s lobe) max(n.l, 0)`, mono as luminance.
fn value(t: &Truth, view: Direction, light: Direction, kind: Kind) -> Vec<f32> {
    let (v, l) = (view.to_vec(), light.to_vec());
    let nl = t.normal.dot(l).max(0.0);
    let spec = t.specular * btfgpu::ward::lobe(l, v, t.normal, t.alpha);
    let rgb = t.diffuse.map(|d| (d / std::f64::consts::PI + spec) * nl);
    match kind {
        Kind::Rgb => rgb.iter().map(|&x| x as f32).collect(),
        Kind::Mono => vec![rgb_to_yuv(rgb)[0] as f32],
    }
}

/// Random texels: diffuse 0.05..0.6 per channel, specular 0.03..0.3, alpha 0.08..0.45,
/// normals tilted 3..15 degrees in random azimuths; texel 0 has the flat normal.
fn truths(n: usize, seed: u64) -> Vec<Truth> {
    let mut r = rng(seed);
    (0..n)
        .map(|i| {
            let tilt = if i == 0 {
                0.0
            } else {
                r.random_range(3.0f64..15.0).to_radians()
            };
            let az = r.random_range(0.0..std::f64::consts::TAU);
            Truth {
                diffuse: [0; 3].map(|_| r.random_range(0.05..0.6)),
                specular: r.random_range(0.03..0.3),
                alpha: r.random_range(0.08..0.45),
                normal: Direction::new(tilt, az).to_vec(),
            }
        })
        .collect()
}

/// Writes a `tac7-30` capture of `w` x `h` texels of the given truths (float EXR); `edit`
/// may change each image's pixels (image index, kind, interleaved data).
fn write_capture(
    dir: &Path,
    w: usize,
    h: usize,
    truth: &[Truth],
    edit: &dyn Fn(usize, Kind, &mut Vec<f32>),
) -> PathBuf {
    let configs = Device::by_name_or_file("tac7-30").unwrap().configurations();
    let mut cw = CaptureWriter::new(dir, w, h, Scalar::F32).unwrap();
    for (i, c) in configs.iter().enumerate() {
        let mut data: Vec<f32> = truth
            .iter()
            .flat_map(|t| value(t, c.view, c.light, c.kind))
            .collect();
        edit(i, c.kind, &mut data);
        let img = Image {
            width: w,
            height: h,
            channels: c.kind.channel_names().len(),
            data,
        };
        cw.add(c.kind, c.view, c.light, &img).unwrap();
    }
    cw.finish().unwrap()
}

fn angle_deg(a: [f32; 3], b: DVec3) -> f64 {
    let a = DVec3::from_array(a.map(f64::from)).normalize();
    a.dot(b).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Largest relative diffuse error, relative specular error, relative alpha error and
/// normal error (degrees) over texels.
fn recovery_errors(fit: &WardFit, truth: &[Truth]) -> [f64; 4] {
    let mut e = [0.0f64; 4];
    for (p, t) in fit.texels.iter().zip(truth) {
        for c in 0..3 {
            e[0] = e[0].max((p.diffuse[c] as f64 - t.diffuse[c]).abs() / t.diffuse[c]);
        }
        e[1] = e[1].max((p.specular as f64 - t.specular).abs() / t.specular);
        e[2] = e[2].max((p.alpha as f64 - t.alpha).abs() / t.alpha);
        e[3] = e[3].max(angle_deg(p.normal, t.normal));
    }
    e
}

const W: usize = 4;
const H: usize = 3;

/// (a) Noise-free data from the model itself at the tac7-30 directions: the Ward fit
/// recovers every texel's parameters: diffuse within 0.5%, specular within 2%, alpha
/// within 2%, the normal within 0.5 degrees (the issue asks 2%, -, 10%, 2 degrees), and
/// the per-texel residual is below 1e-4. (b) On the same data (tilted normals, a
/// specular lobe) the fits without normals and without a lobe leave residuals many
/// times larger, per texel.
#[test]
fn ward_fit_recovers_known_parameters_and_beats_the_baselines() {
    let dir = scratch("fit-ward-recover");
    let truth = truths(W * H, 7);
    let cap = write_capture(&dir.join("capture"), W, H, &truth, &|_, _, _| {});
    let capture = Capture::open(&cap).unwrap();
    let mut calls = Vec::new();
    let ward = fit_capture(&capture, FitModel::Ward, &mut |d, n| calls.push((d, n))).unwrap();
    assert_eq!(calls.first(), Some(&(0, W * H)));
    assert_eq!(calls.last(), Some(&(W * H, W * H)));
    let e = recovery_errors(&ward, &truth);
    eprintln!(
        "ward recovery: diffuse {:.2e}, specular {:.2e}, alpha {:.2e} (relative), normal {:.2e} degrees; median residual {:.2e}",
        e[0], e[1], e[2], e[3], ward.median_rms()
    );
    for (i, (p, t)) in ward.texels.iter().zip(&truth).enumerate() {
        eprintln!(
            "texel {i}: truth {t:?}\n         fit   {p:?} rms {:.2e}",
            ward.rms[i]
        );
    }
    assert!(e[0] < 0.005, "diffuse {e:?}");
    assert!(e[1] < 0.02, "specular {e:?}");
    assert!(e[2] < 0.02, "alpha {e:?}");
    assert!(e[3] < 0.5, "normal {e:?}");
    assert!(ward.rms.iter().all(|&r| r < 1e-4), "{:?}", ward.rms);
    assert_eq!(ward.empty_texels, 0);

    // The fitted model reproduces the data at the capture's own directions.
    let err = ward.sample_error(&capture).unwrap();
    assert!(err.relative_rms < 1e-4, "{err:?}");
    assert_eq!(err.values, W * H * (672 + 112 * 3));

    // render and eval_rgb agree.
    let (v, l) = (
        Direction::from_degrees(30.0, 10.0),
        Direction::from_degrees(40.0, 200.0),
    );
    let img = ward.render(v, l);
    assert_eq!((img.width, img.height, img.channels), (W, H, 3));
    for t in 0..W * H {
        let e = ward.eval_rgb(t, v, l);
        for c in 0..3 {
            assert_eq!(img.data[t * 3 + c], e[c] as f32);
        }
        let want = value(&truth[t], v, l, Kind::Rgb);
        for c in 0..3 {
            assert!((e[c] as f32 - want[c]).abs() <= 1e-3 * want[c].abs().max(1e-3));
        }
    }

    // The auto model keeps the recovery: on data of the model itself it chooses lobes
    // (and normals where they are tilted), and its progress still runs from 0 to all.
    let mut calls = Vec::new();
    let auto = fit_capture(&capture, FitModel::Auto, &mut |d, n| calls.push((d, n))).unwrap();
    assert_eq!(calls.first(), Some(&(0, W * H)));
    assert_eq!(calls.last(), Some(&(W * H, W * H)));
    assert!(calls.windows(2).all(|w| w[0].0 <= w[1].0), "{calls:?}");
    let ea = recovery_errors(&auto, &truth);
    eprintln!("auto recovery {ea:?}, selected {:?}", auto.selected);
    assert_eq!(auto.selected[0], 0, "{:?}", auto.selected);
    assert!(
        ea[0] < 0.005 && ea[1] < 0.02 && ea[2] < 0.02 && ea[3] < 0.5,
        "{ea:?}"
    );

    let no_normal = fit_capture(&capture, FitModel::WardNoNormal, &mut |_, _| {}).unwrap();
    let lambert = fit_capture(&capture, FitModel::Lambert, &mut |_, _| {}).unwrap();
    assert!(no_normal.texels.iter().all(|p| p.normal == [0.0, 0.0, 1.0]));
    assert!(lambert
        .texels
        .iter()
        .all(|p| p.specular == 0.0 && p.normal == [0.0, 0.0, 1.0]));
    let errs = [&ward, &no_normal, &lambert].map(|f| f.sample_error(&capture).unwrap());
    eprintln!(
        "relative RMS over all samples: ward {:.2e}, ward-no-normal {:.3}, lambert {:.3}; median per texel {:.2e}, {:.3}, {:.3}",
        errs[0].relative_rms,
        errs[1].relative_rms,
        errs[2].relative_rms,
        ward.median_rms(),
        no_normal.median_rms(),
        lambert.median_rms()
    );
    for t in 1..W * H {
        // Tilted texels: both baselines leave far larger residuals.
        assert!(
            no_normal.rms[t] > 100.0 * ward.rms[t].max(1e-6),
            "texel {t}"
        );
        assert!(lambert.rms[t] > 100.0 * ward.rms[t].max(1e-6), "texel {t}");
    }
    // The flat texel: no-normal fits it too; Lambert cannot explain the lobe.
    assert!(no_normal.rms[0] < 1e-3, "{}", no_normal.rms[0]);
    assert!(lambert.rms[0] > 100.0 * ward.rms[0].max(1e-6));
    assert!(errs[1].relative_rms > 0.01 && errs[2].relative_rms > errs[0].relative_rms * 100.0);
}

/// The robust loss: with 5% of the values darkened to a fifth (as cast shadows do)
/// and 2% multiplicative noise on all values, the Ward fit stays within the issue's
/// tolerances: diffuse within 2%, alpha within 10%, the normal within 2 degrees (and the
/// specular strength within 10%).
#[test]
fn ward_fit_is_robust_to_shadowed_samples_and_noise() {
    let dir = scratch("fit-ward-robust");
    let truth = truths(W * H, 23);
    let cap = write_capture(&dir.join("capture"), W, H, &truth, &|i, _, data| {
        let mut r = rng(1000 + i as u64);
        for x in data.iter_mut() {
            *x *= 1.0 + 0.02 * (r.random::<f32>() * 2.0 - 1.0) * 1.7320508;
            if r.random::<f32>() < 0.05 {
                *x *= 0.2;
            }
        }
    });
    let capture = Capture::open(&cap).unwrap();
    let fit = fit_capture(&capture, FitModel::Ward, &mut |_, _| {}).unwrap();
    let e = recovery_errors(&fit, &truth);
    eprintln!(
        "robust recovery: diffuse {:.4}, specular {:.4}, alpha {:.4} (relative), normal {:.3} degrees",
        e[0], e[1], e[2], e[3]
    );
    assert!(e[0] < 0.02, "diffuse {e:?}");
    assert!(e[1] < 0.10, "specular {e:?}");
    assert!(e[2] < 0.10, "alpha {e:?}");
    assert!(e[3] < 2.0, "normal {e:?}");
}

/// `alpha_min` bounds the roughness (and is stored); out-of-range settings are refused.
#[test]
fn alpha_min_bounds_the_roughness() {
    let dir = scratch("fit-ward-alpha-min");
    let mut truth = truths(2, 3);
    truth[1].alpha = 0.03; // below the bound
    let cap = write_capture(&dir.join("capture"), 2, 1, &truth, &|_, _, _| {});
    let capture = Capture::open(&cap).unwrap();
    let opts = FitOptions { alpha_min: 0.05 };
    let fit = fit_capture_with(&capture, FitModel::Ward, &opts, &mut |_, _| {}).unwrap();
    assert!(
        fit.texels.iter().all(|p| p.alpha >= 0.05),
        "{:?}",
        fit.texels
    );
    assert_eq!(fit.texels[1].alpha, 0.05);
    assert_eq!(fit.alpha_min, 0.05);
    fit.save(&dir.join("fit")).unwrap();
    assert_eq!(WardFit::load(&dir.join("fit")).unwrap(), fit);
    for bad in [0.001, 1.5, f64::NAN] {
        let err = fit_capture_with(
            &capture,
            FitModel::Ward,
            &FitOptions { alpha_min: bad },
            &mut |_, _| {},
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("alpha_min"), "{err}");
    }
}

fn edit_manifest(cap: &Path, f: &dyn Fn(&mut Manifest)) {
    let p = cap.join(MANIFEST);
    let mut m = Manifest::parse(&std::fs::read(&p).unwrap(), "manifest").unwrap();
    f(&mut m);
    std::fs::write(&p, serde_json::to_string_pretty(&m).unwrap()).unwrap();
}

fn write_mask(path: &Path, w: usize, h: usize, invalid: &[usize]) {
    let data = (0..w * h)
        .map(|t| if invalid.contains(&t) { 0.0 } else { 1.0 })
        .collect();
    let img = Image {
        width: w,
        height: h,
        channels: 1,
        data,
    };
    write_exr(path, &img, &["Y"], Scalar::F32).unwrap();
}

/// (c) Masked samples are skipped, whatever they hold (NaN or a huge value), and the fit
/// still recovers the parameters; a texel masked in every image gets the empty
/// parameters; an unmasked NaN is refused with an error naming the image file.
#[test]
fn masked_samples_are_skipped_and_an_unmasked_nan_is_refused() {
    let dir = scratch("fit-ward-masked");
    let (w, h) = (3, 1);
    let truth = truths(w * h, 11);
    // Image 10 (mono): texel 0 is NaN; image 11 (mono): texel 0 is 1e6; image 0: texel 1
    // is NaN. Texel 2 is masked everywhere.
    let cap = write_capture(&dir.join("capture"), w, h, &truth, &|i, kind, data| {
        let c = kind.channel_names().len();
        match i {
            10 => data[0] = f32::NAN,
            11 => data[0] = 1e6,
            0 => data[c] = f32::NAN,
            _ => {}
        }
        // Garbage in texel 2 everywhere.
        for x in &mut data[2 * c..3 * c] {
            *x = -5.0;
        }
    });
    write_mask(&cap.join("mask-texel0.exr"), w, h, &[0, 2]);
    write_mask(&cap.join("mask-texel1.exr"), w, h, &[1, 2]);
    write_mask(&cap.join("mask-texel2.exr"), w, h, &[2]);
    edit_manifest(&cap, &|m| {
        for (i, e) in m.images.iter_mut().enumerate() {
            e.mask = Some(
                match i {
                    10 | 11 => "mask-texel0.exr",
                    0 => "mask-texel1.exr",
                    _ => "mask-texel2.exr",
                }
                .into(),
            );
        }
    });
    let capture = Capture::open(&cap).unwrap();
    let fit = fit_capture(&capture, FitModel::Ward, &mut |_, _| {}).unwrap();
    let e = recovery_errors(&fit, &truth[..2]);
    assert!(
        e[0] < 0.005 && e[1] < 0.02 && e[2] < 0.02 && e[3] < 0.5,
        "{e:?} {:?}",
        fit.texels
    );
    assert_eq!(fit.empty_texels, 1);
    assert_eq!(fit.texels[2], WardParams::EMPTY);
    assert_eq!(fit.rms[2], 0.0);
    let err = fit.sample_error(&capture).unwrap();
    let configs = Device::by_name_or_file("tac7-30").unwrap().configurations();
    let chans = |i: usize| configs[i].kind.channel_names().len();
    assert_eq!(
        err.values,
        2 * (672 + 336) - chans(10) - chans(11) - chans(0)
    );
    assert!(err.relative_rms < 1e-4, "{err:?}");
    // The folder of a fit with an empty texel loads back.
    fit.save(&dir.join("fit")).unwrap();
    assert_eq!(WardFit::load(&dir.join("fit")).unwrap(), fit);

    // Without the mask on image 10, its NaN is an error naming the file.
    edit_manifest(&cap, &|m| m.images[10].mask = None);
    let capture = Capture::open(&cap).unwrap();
    let msg = fit_capture(&capture, FitModel::Ward, &mut |_, _| {})
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("img-00010.exr") && msg.contains("not finite"),
        "{msg}"
    );
}

fn small_fit(dir: &Path, model: FitModel) -> (WardFit, PathBuf) {
    let truth = truths(2 * 2, 5);
    let cap = write_capture(&dir.join("capture"), 2, 2, &truth, &|_, _, _| {});
    let fit = fit_capture(&Capture::open(&cap).unwrap(), model, &mut |_, _| {}).unwrap();
    let out = dir.join("fit");
    fit.save(&out).unwrap();
    (fit, out)
}

/// (d) save then load gives the same fit, for every model; the folder holds exactly the
/// description and the five maps; an existing non-empty folder is refused.
#[test]
fn save_and_load_round_trip() {
    for model in FitModel::ALL {
        let dir = scratch(&format!("fit-ward-roundtrip-{model}"));
        let (fit, out) = small_fit(&dir, model);
        let back = WardFit::load(&out).unwrap();
        assert_eq!(back, fit);
        let mut names: Vec<String> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        assert_eq!(
            names,
            [
                "alpha.exr",
                "diffuse.exr",
                "normal.exr",
                "residual.exr",
                "specular.exr",
                "ward.json"
            ]
        );
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("ward.json")).unwrap()).unwrap();
        assert_eq!(json["format"], "btfgpu-ward");
        assert_eq!(json["version"], 1);
        assert_eq!(json["model"], model.name());
        assert_eq!(json["width"], 2);
        assert_eq!(
            json["files"]["normal"]["channels"],
            serde_json::json!(["X", "Y", "Z"])
        );
        assert_eq!(
            json["capture"],
            dir.join("capture").display().to_string().as_str()
        );
        // Nothing is written over an existing fit.
        let err = fit.save(&out).unwrap_err().to_string();
        assert!(err.contains("not an empty folder"), "{err}");
        assert_eq!(WardFit::load(&out).unwrap(), fit);
    }
}

fn load_err(dir: &Path) -> String {
    match WardFit::load(dir) {
        Ok(_) => panic!("{} loaded", dir.display()),
        Err(e) => {
            // The error chain as the command line prints it.
            let mut s = e.to_string();
            let mut src = std::error::Error::source(&e);
            while let Some(x) = src {
                s.push_str(": ");
                s.push_str(&x.to_string());
                src = x.source();
            }
            s
        }
    }
}

fn set_json(out: &Path, f: &dyn Fn(&mut serde_json::Value)) {
    let p = out.join("ward.json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&p, serde_json::to_vec(&v).unwrap()).unwrap();
}

/// (e) Broken fit folders give errors naming the file and what is wrong, never a panic.
#[test]
fn broken_fit_folders_give_clear_errors() {
    let dir = scratch("fit-ward-broken");
    let (_, good) = small_fit(&dir, FitModel::Ward);
    let copy = |name: &str| -> PathBuf {
        let d = dir.join(name);
        std::fs::create_dir_all(&d).unwrap();
        for e in std::fs::read_dir(&good).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), d.join(e.file_name())).unwrap();
        }
        d
    };
    let expect = |d: &Path, parts: &[&str]| {
        let msg = load_err(d);
        for p in parts {
            assert!(msg.contains(p), "{msg:?} lacks {p:?}");
        }
    };

    let d = copy("not-json");
    std::fs::write(d.join("ward.json"), b"{\"format\": \"btfgpu-ward\", ").unwrap();
    expect(&d, &["ward.json", "invalid fit description"]);

    let d = copy("no-json");
    std::fs::remove_file(d.join("ward.json")).unwrap();
    expect(&d, &["ward.json", "No such file"]);

    let d = copy("format");
    set_json(&d, &|v| v["format"] = "btfgpu-capture".into());
    expect(&d, &["ward.json", "format"]);

    let d = copy("version");
    set_json(&d, &|v| v["version"] = 2.into());
    expect(&d, &["ward.json", "version 2"]);

    let d = copy("model");
    set_json(&d, &|v| v["model"] = "phong".into());
    expect(&d, &["ward.json", "\"phong\""]);

    let d = copy("size-zero");
    set_json(&d, &|v| v["width"] = 0.into());
    expect(&d, &["ward.json", "size 0x2"]);

    let d = copy("size-mismatch");
    set_json(&d, &|v| v["width"] = 3.into());
    expect(&d, &["diffuse.exr", "2x2", "3x2"]);

    let d = copy("map-missing-key");
    set_json(&d, &|v| {
        v["files"].as_object_mut().unwrap().remove("alpha");
    });
    expect(&d, &["ward.json", "\"alpha\" is missing"]);

    let d = copy("path-escape");
    set_json(&d, &|v| {
        v["files"]["alpha"]["file"] = "../fit/alpha.exr".into()
    });
    expect(&d, &["ward.json", "not a plain file name"]);

    let d = copy("channels");
    set_json(&d, &|v| {
        v["files"]["normal"]["channels"] = serde_json::json!(["R", "G", "B"])
    });
    expect(&d, &["ward.json", "files.normal.channels"]);

    let d = copy("missing-file");
    std::fs::remove_file(d.join("alpha.exr")).unwrap();
    expect(&d, &["alpha.exr", "missing", "ward.json"]);

    let d = copy("not-exr");
    std::fs::write(d.join("specular.exr"), b"not an exr").unwrap();
    expect(&d, &["specular.exr", "cannot read EXR"]);

    let d = copy("wrong-channels");
    let img = Image {
        width: 2,
        height: 2,
        channels: 1,
        data: vec![0.2; 4],
    };
    write_exr(&d.join("normal.exr"), &img, &["Y"], Scalar::F32).unwrap();
    expect(&d, &["normal.exr", "missing channel 'X'"]);

    let bad_map = |name: &str, file: &str, chans: &[&str], values: Vec<f32>, parts: &[&str]| {
        let d = copy(name);
        let img = Image {
            width: 2,
            height: 2,
            channels: chans.len(),
            data: values,
        };
        write_exr(&d.join(file), &img, chans, Scalar::F32).unwrap();
        let mut all = vec![file];
        all.extend_from_slice(parts);
        expect(&d, &all);
    };
    let mut v = vec![0.3f32; 12];
    v[4] = f32::NAN;
    bad_map(
        "nan",
        "diffuse.exr",
        &["R", "G", "B"],
        v,
        &["x 1, y 0", "not finite"],
    );
    bad_map(
        "alpha-range",
        "alpha.exr",
        &["Y"],
        vec![0.2, 0.2, 0.2, 1.5],
        &["x 1, y 1", "alpha 1.5"],
    );
    bad_map(
        "negative",
        "specular.exr",
        &["Y"],
        vec![0.2, -0.1, 0.2, 0.2],
        &["negative"],
    );
    bad_map(
        "normal",
        "normal.exr",
        &["X", "Y", "Z"],
        vec![0.0, 0.0, 1.0, 0.0, 0.0, 2.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0],
        &["x 1, y 0", "unit vector"],
    );
    let mut v = vec![0.2f32; 4];
    v[2] = f32::INFINITY;
    bad_map("inf", "residual.exr", &["Y"], v, &["not finite"]);

    // A stored alpha_min above the stored alphas.
    let d = copy("alpha-min");
    set_json(&d, &|v| v["alpha_min"] = 0.9.into());
    expect(&d, &["alpha.exr", "is not in [0.9, 1]"]);

    // A Lambert fit may not carry a specular lobe.
    let d = copy("lambert-specular");
    set_json(&d, &|v| v["model"] = "lambert".into());
    expect(&d, &["specular.exr", "lambert"]);
}

/// The `auto` model is a baseline that deserves the name: on a capture where the Ward fit
/// with normals extrapolates worse than a Lambertian fit to directions the scanner never
/// measured (a synthetic fabric, two turntable angles of `tac7-45`, 224 images, 20
/// photons per unit of reflectance), `auto` is not worse than Lambert there; on the same
/// material captured well (all of `tac7-45`, 2000 photons) it keeps the lobes and beats
/// Lambert by far. Scored against the material's exact model at 600 seeded pairs of the
/// UBO2014 directions (held-out directions: the eval pairs are not the capture's).
#[test]
fn auto_fit_is_never_worse_than_lambert_on_held_out_directions() {
    use btfgpu::directions::DirectionSet;
    use btfgpu::eval::{compare_images, Pairs};
    use btfgpu::synth::simulate::{simulate, Noise, Subject};
    use btfgpu::synth::{Class, Material, MaterialSpec};
    let dir = scratch("fit-ward-auto");
    let material = Material::new(MaterialSpec::draw(Class::Fabric, 16, 16, 24));
    let set = DirectionSet::ubo2014();
    let mut sparse = Device::preset("tac7-45").unwrap();
    sparse.turntable = vec![0.0, 90.0];
    let full = Device::preset("tac7-45").unwrap();
    let score = |fit: &WardFit| {
        compare_images(
            &material,
            fit,
            &set,
            &set,
            Pairs::Random {
                count: 600,
                seed: 5,
            },
            &mut |_, _| {},
        )
        .unwrap()
        .rel_rmse
    };
    for (name, device, photons, ward_loses) in [
        ("sparse-dark", &sparse, 20.0, true),
        ("full", &full, 2000.0, false),
    ] {
        let cap = simulate(
            &Subject::Material(&material),
            &device.configurations(),
            Noise::shot(photons, 3).unwrap(),
            &dir.join(name),
            &mut |_| {},
        )
        .unwrap();
        let capture = Capture::open(&cap).unwrap();
        let fits = [FitModel::Ward, FitModel::Lambert, FitModel::Auto]
            .map(|m| fit_capture(&capture, m, &mut |_, _| {}).unwrap());
        let [ward, lambert, auto] = [&fits[0], &fits[1], &fits[2]].map(score);
        eprintln!(
            "{name}: ward {ward:.4}, lambert {lambert:.4}, auto {auto:.4} (selected {:?})",
            fits[2].selected
        );
        assert_eq!(fits[2].selected.iter().sum::<usize>(), 256);
        if ward_loses {
            // Today's fit is worse than Lambert here: the case the auto model exists for.
            assert!(ward > 1.2 * lambert, "ward {ward}, lambert {lambert}");
        } else {
            assert!(ward < 0.8 * lambert, "ward {ward}, lambert {lambert}");
            assert!(auto < 0.8 * lambert, "auto {auto}, lambert {lambert}");
        }
        assert!(auto <= lambert * 1.001, "auto {auto}, lambert {lambert}");
    }
}

/// `render FIT`: a Ward fit folder renders at any view and light (linear EXR equal to
/// `WardFit::render`), and as a contact sheet; `--image` is refused with the folder named.
#[test]
fn render_accepts_a_ward_fit_folder() {
    let dir = scratch("fit-ward-render");
    let (fit, out) = small_fit(&dir, FitModel::Auto);
    let exr = dir.join("w.exr");
    btfgpu_ok(&[
        "render",
        s(&out),
        "--view",
        "30,10",
        "--light",
        "40,200",
        "--out",
        s(&exr),
    ]);
    let got = btfgpu::formats::image::read_exr_channels(&exr, &["R", "G", "B"]).unwrap();
    let want = fit.render(
        Direction::from_degrees(30.0, 10.0),
        Direction::from_degrees(40.0, 200.0),
    );
    assert_eq!((got.width, got.height), (want.width, want.height));
    assert!(want.data.iter().any(|&x| x > 0.0));
    for (g, w) in got.data.iter().zip(&want.data) {
        assert!((g - w).abs() <= 1e-6 * w.abs().max(1.0), "{g} vs {w}");
    }
    let sheet = dir.join("sheet.png");
    btfgpu_ok(&["render", s(&out), "--sheet", "2x3", "--out", s(&sheet)]);
    assert!(std::fs::metadata(&sheet).unwrap().len() > 0);
    btfgpu_fails(
        &[
            "render",
            s(&out),
            "--image",
            "0",
            "--out",
            s(&dir.join("x.png")),
        ],
        &["Ward fit folder", "--image"],
    );
}
