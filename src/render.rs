//! Rendering a factorized BTF on the chosen backend: the GPU decode kernel
//! (`shaders/decode.wgsl`) when a GPU is chosen, else the CPU decode of
//! [`crate::formats::decode`], one pair or many (a contact sheet's pairs).

use thiserror::Error;

use crate::color;
use crate::directions::{Direction, SamplingRule};
use crate::formats::decode::{decode_rgb_at, interpolated_rows, DecodeError};
use crate::formats::dfmf::FactorizedBtf;
use crate::formats::image::Image;

/// Errors decoding an image on the chosen backend.
#[derive(Debug, Error)]
pub enum RenderError {
    /// The BTF cannot be decoded (color model, channels, index).
    #[error(transparent)]
    Decode(#[from] DecodeError),
    /// The GPU decode failed.
    #[error(transparent)]
    Gpu(#[from] crate::gpu::GpuError),
}

/// Decodes the image at (view, light) with `rule` on `backend`: `Auto` takes a hardware
/// GPU when there is one and the CPU otherwise, `Gpu` any adapter (lavapipe included),
/// `Cpu` [`decode_rgb_at`]. Returns the image and what decoded it.
pub fn decode_rgb_on(
    btf: &FactorizedBtf,
    view: Direction,
    light: Direction,
    rule: SamplingRule,
    backend: crate::reconstruct::Backend,
) -> Result<(Image, String), RenderError> {
    let (mut images, on) = decode_many(btf, &[(view, light)], rule, backend)?;
    Ok((images.remove(0), on))
}

/// [`decode_rgb_on`] for many pairs: on a GPU the factors are uploaded once.
pub fn decode_many(
    btf: &FactorizedBtf,
    pairs: &[(Direction, Direction)],
    rule: SamplingRule,
    backend: crate::reconstruct::Backend,
) -> Result<(Vec<Image>, String), RenderError> {
    let (ctx, _cpu_because) = backend.context()?;
    let Some(ctx) = ctx else {
        let images = pairs
            .iter()
            .map(|&(v, l)| decode_rgb_at(btf, v, l, rule))
            .collect::<Result<Vec<_>, _>>()?;
        return Ok((images, "cpu".into()));
    };
    if btf.channels.len() != 3 {
        return Err(DecodeError::Channels(btf.channels.len()).into());
    }
    if btf.color_model != 0 && btf.color_model != color::COLOR_MODEL_LOG_YUV {
        return Err(DecodeError::ColorModel(btf.color_model).into());
    }
    let factors = crate::gpu::decode::DecodeFactors::upload(&ctx.device, btf)?;
    let kernel = crate::gpu::decode::DecodeKernel::new(&ctx.device);
    let mut images = Vec::with_capacity(pairs.len());
    for &(v, l) in pairs {
        let rows = interpolated_rows(btf, v, l, rule);
        let data = kernel.decode(&ctx.device, &ctx.queue, &factors, &rows, false)?;
        images.push(Image {
            width: btf.width,
            height: btf.height,
            channels: 3,
            data,
        });
    }
    Ok((images, ctx.describe()))
}

/// The pairs of a `views x lights` contact sheet: row `i` views from zenith
/// `75 i / (views - 1)` degrees (0 for one row) at azimuth `view_phi`, column `j` lights
/// at zenith `light_theta` from azimuth `360 j / lights` degrees; row-major.
pub fn sheet_pairs(
    views: usize,
    lights: usize,
    view_phi_deg: f64,
    light_theta_deg: f64,
) -> Vec<(Direction, Direction)> {
    let mut out = Vec::with_capacity(views * lights);
    for i in 0..views {
        let vt = if views > 1 {
            75.0 * i as f64 / (views - 1) as f64
        } else {
            0.0
        };
        for j in 0..lights {
            out.push((
                Direction::from_degrees(vt, view_phi_deg),
                Direction::from_degrees(light_theta_deg, 360.0 * j as f64 / lights as f64),
            ));
        }
    }
    out
}
