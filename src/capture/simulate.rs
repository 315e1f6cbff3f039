//! The scanner simulator: renders what a device delivers after its own processing (HDR
//! images in the sample frame, mono cameras as luminance, color LEDs as RGB) from a
//! synthetic material at the device's exact directions, or from an existing BTF at each
//! configuration's nearest stored view and light.

use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand_distr::Distribution;

use super::device::Configuration;
use super::{CaptureError, CaptureWriter, Kind};
use crate::color::rgb_to_yuv;
use crate::directions::{Direction, DirectionSet};
use crate::formats::dfmf::FactorizedBtf;
use crate::formats::image::{ExrPrecision, Image};
use crate::synth::Material;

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
            if lambda > 0.0 && lambda.is_finite() {
                let k: f64 = rand_distr::Poisson::new(lambda)
                    .expect("positive rate")
                    .sample(&mut r);
                *x = (k / exposure) as f32;
            }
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
    let mut writer = CaptureWriter::new(out, w, h, ExrPrecision::Float)?;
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
                let (v, l) = crate::render::nearest_pair(b, c.view, c.light);
                let img =
                    crate::render::decode_rgb(b, v, l).map_err(|e| CaptureError::Manifest {
                        path: out.display().to_string(),
                        message: e.to_string(),
                    })?;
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
