//! The scanner simulator: renders what a device delivers after its own processing (HDR
//! images in the sample frame, mono cameras as luminance, color LEDs as RGB) from a
//! synthetic material at the device's exact directions, or from an existing BTF at each
//! configuration's nearest stored view and light.

use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand_distr::Distribution;

use super::Material;
use crate::capture::device::Configuration;
use crate::capture::{CaptureError, CaptureWriter, Kind};
use crate::color::rgb_to_yuv;
use crate::directions::{Direction, DirectionSet};
use crate::formats::dfmf::FactorizedBtf;
use crate::formats::image::Image;
use crate::formats::Scalar;

/// What is photographed.
pub enum Subject<'a> {
    /// A synthetic material, rendered at exact directions.
    Material(&'a Material),
    /// A stored BTF, at the nearest stored view and light.
    Btf(&'a FactorizedBtf),
}

/// Photon noise of HDR photographs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Noise {
    /// Exact values.
    None,
    /// Poisson shot noise: a value x becomes `Poisson(x * exposure) / exposure`.
    Shot {
        /// Photon counts per unit of reflectance.
        exposure: f64,
        /// Seed of the noise.
        seed: u64,
    },
}

impl Noise {
    /// Shot noise at `photons` counts per unit of reflectance, checked: finite, positive.
    pub fn shot(photons: f64, seed: u64) -> Result<Self, String> {
        if !(photons.is_finite() && photons > 0.0) {
            return Err(format!(
                "the photon count must be a positive finite number, got {photons}"
            ));
        }
        Ok(Noise::Shot {
            exposure: photons,
            seed,
        })
    }
}

/// The configurations of a device: a preset name (`tac7-30`, `tac7-45`), a device JSON
/// file, or `dense:SET` for every view-light pair of a direction set (`ubo2014`,
/// `ubo2003` or a file).
pub fn configurations(device: &str) -> Result<Vec<Configuration>, CaptureError> {
    match device.strip_prefix("dense:") {
        Some("") => Err(CaptureError::Device {
            name: device.to_string(),
            message: "a dense capture needs a direction set: dense:ubo2014, dense:ubo2003 or dense:FILE.json".into(),
        }),
        Some(set) => Ok(dense_configurations(&DirectionSet::by_name_or_file(set)?)),
        None => Ok(crate::capture::device::Device::by_name_or_file(device)?.configurations()),
    }
}

/// Every view-light pair of a direction set, as rgb configurations (a dense capture).
pub fn dense_configurations(set: &DirectionSet) -> Vec<Configuration> {
    let mut out = Vec::with_capacity(set.len() * set.len());
    for &view in set.as_slice() {
        for &light in set.as_slice() {
            out.push(Configuration {
                view,
                light,
                kind: Kind::Rgb,
            });
        }
    }
    out
}

fn apply_noise(data: &mut [f32], noise: Noise, image: usize) {
    if let Noise::Shot { exposure, seed } = noise {
        let mut r = rand::rngs::StdRng::seed_from_u64(
            seed ^ (image as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        for x in data.iter_mut() {
            let lambda = (*x as f64 * exposure).max(0.0);
            if !(lambda > 0.0 && lambda.is_finite()) {
                continue;
            }
            // Above ~1e7 photons Poisson(lambda) is Normal(lambda, sqrt(lambda)) to far
            // below f32 resolution, and rand_distr's Poisson refuses rates near 2^64.
            let k: f64 = match rand_distr::Poisson::new(lambda) {
                Ok(p) if lambda < 1e7 => p.sample(&mut r),
                _ => {
                    let z: f64 = rand_distr::StandardNormal.sample(&mut r);
                    (lambda + z * lambda.sqrt()).max(0.0)
                }
            };
            *x = (k / exposure) as f32;
        }
    }
}

fn image_of(rgb: &[[f64; 3]], width: usize, height: usize, kind: Kind) -> Image {
    let data: Vec<f32> = match kind {
        Kind::Rgb => rgb.iter().flat_map(|p| p.map(|x| x as f32)).collect(),
        Kind::Mono => rgb.iter().map(|&p| rgb_to_yuv(p)[0] as f32).collect(),
    };
    Image {
        width,
        height,
        channels: kind.channel_names().len(),
        data,
    }
}

/// Refuses a capture whose images (every one in f32, a little more than the EXR files
/// take) would not fit the disk holding `out`.
fn check_capture_disk(
    configs: &[Configuration],
    w: usize,
    h: usize,
    out: &Path,
) -> Result<(), crate::limits::TooLarge> {
    let planes: u64 = configs
        .iter()
        .map(|c| if c.kind == Kind::Rgb { 3 } else { 1 })
        .sum();
    crate::limits::check_disk(
        "the capture's images",
        out,
        planes
            .saturating_mul((w as u64).saturating_mul(h as u64))
            .saturating_mul(4),
    )
}

/// Renders every configuration and writes a capture folder (float EXR); `progress(done)`.
pub fn simulate(
    subject: &Subject<'_>,
    configs: &[Configuration],
    noise: Noise,
    out: &Path,
    progress: &mut dyn FnMut(usize),
) -> Result<PathBuf, CaptureError> {
    let (w, h) = match subject {
        Subject::Material(m) => (m.width(), m.height()),
        Subject::Btf(b) => (b.width, b.height),
    };
    let subject_name = match subject {
        Subject::Material(m) => format!("material seed {}", m.spec.seed),
        Subject::Btf(b) => crate::formats::dfmf::text80_str(&b.header.measurement_setup),
    };
    check_capture_disk(configs, w, h, out)?;
    let mut writer = CaptureWriter::new(out, w, h, Scalar::F32)?;
    let mut rgb = vec![[0.0; 3]; w * h];
    let mut cached: Option<(Direction, crate::synth::material::ViewSamples)> = None;
    for (i, c) in configs.iter().enumerate() {
        match subject {
            Subject::Material(m) => {
                if cached.as_ref().is_none_or(|(v, _)| *v != c.view) {
                    cached = Some((c.view, m.view_samples(c.view.to_vec())));
                }
                let (_, vs) = cached.as_ref().expect("cached view");
                m.shade(vs, c.light.to_vec(), &mut rgb);
            }
            Subject::Btf(b) => {
                let (v, l) = crate::formats::decode::nearest_pair(b, c.view, c.light);
                for (what, dir, stored) in [
                    ("view", c.view, b.views.get(v)),
                    ("light", c.light, b.lights.get(l)),
                ] {
                    let distance = dir.angle_to(stored).to_degrees();
                    if distance > crate::directions::MAX_MAPPING_DEGREES {
                        let (theta, phi) = dir.to_degrees();
                        return Err(CaptureError::Unmatched {
                            path: subject_name.to_string(),
                            index: i,
                            what,
                            theta,
                            phi,
                            distance,
                            max: crate::directions::MAX_MAPPING_DEGREES,
                        });
                    }
                }
                let img = crate::formats::decode::decode_rgb(b, v, l)?;
                for (p, px) in rgb.iter_mut().zip(img.data.chunks_exact(3)) {
                    *p = [px[0] as f64, px[1] as f64, px[2] as f64];
                }
            }
        }
        let mut img = image_of(&rgb, w, h, c.kind);
        apply_noise(&mut img.data, noise, i);
        writer.add(c.kind, c.view, c.light, &img)?;
        progress(i + 1);
    }
    writer.finish()
}

/// Errors of simulating a capture of a material file.
#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    /// The material file is neither a `.btf` nor a material JSON.
    #[error("{path}: not a DFMF .btf or a btfgpu material JSON ({found})")]
    Material { path: String, found: &'static str },
    /// The material JSON is invalid.
    #[error(transparent)]
    Spec(#[from] super::SynthError),
    /// The `.btf` could not be read.
    #[error(transparent)]
    Dfmf(#[from] crate::formats::dfmf::DfmfError),
    /// The capture could not be written.
    #[error(transparent)]
    Capture(#[from] CaptureError),
    /// The output is refused.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
}

/// Simulates a capture of the material in `material` (a `.btf`, at each configuration's
/// nearest stored view and light, within [`crate::directions::MAX_MAPPING_DEGREES`]; or a
/// material JSON, rendered exactly), told apart by content.
pub fn simulate_file(
    material: &Path,
    configs: &[Configuration],
    noise: Noise,
    out: &Path,
    progress: &mut dyn FnMut(usize),
) -> Result<PathBuf, SimulateError> {
    use crate::formats::{sniff, FileKind};
    crate::inputs::check_not_input(out, &[material])?;
    if configs.is_empty() {
        return Err(CaptureError::Manifest {
            path: out.display().to_string(),
            message: "the device has no configurations".into(),
        }
        .into());
    }
    match sniff(material)? {
        FileKind::Dfmf => {
            let btf = FactorizedBtf::read(material)?;
            simulate(&Subject::Btf(&btf), configs, noise, out, progress).map_err(|e| match e {
                CaptureError::Unmatched {
                    index,
                    what,
                    theta,
                    phi,
                    distance,
                    max,
                    ..
                } => CaptureError::Unmatched {
                    path: material.display().to_string(),
                    index,
                    what,
                    theta,
                    phi,
                    distance,
                    max,
                }
                .into(),
                e => e.into(),
            })
        }
        FileKind::Json => {
            // The disk check from the declared size, before the material is built (a
            // large one takes minutes).
            let spec = super::MaterialSpec::load(material)?;
            check_capture_disk(configs, spec.width, spec.height, out)
                .map_err(CaptureError::from)?;
            let m = Material::new(spec);
            Ok(simulate(
                &Subject::Material(&m),
                configs,
                noise,
                out,
                progress,
            )?)
        }
        kind => Err(SimulateError::Material {
            path: material.display().to_string(),
            found: match kind {
                FileKind::Safetensors => "it is a safetensors file, e.g. a basis",
                FileKind::Folder => "it is a folder",
                _ => "unrecognised content",
            },
        }),
    }
}
