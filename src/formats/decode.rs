//! The CPU decode of a factorized BTF: one view-light pair to linear RGB (at stored
//! directions, or anywhere through the direction interpolation), the blended basis rows
//! the GPU decode (`gpu::decode`) takes, and the nearest stored pair. Plain f64 code with
//! the inverse color model in f32 like the public C++ reader; every module that needs
//! images of a `.btf` without a GPU (compress, synth, eval, example) decodes here.

use thiserror::Error;

use crate::color;
use crate::directions::{Direction, Interpolator, SamplingRule};
use crate::formats::dfmf::FactorizedBtf;
use crate::formats::image::Image;

/// Errors decoding an image.
#[derive(Debug, Error)]
pub enum DecodeError {
    /// The color model has no RGB decoding here.
    #[error("color model {0} cannot be decoded to RGB (supported: 0 = RGB, 11 = log Y, U/Y, V/Y)")]
    ColorModel(u32),
    /// Not three channels.
    #[error("{0} channels cannot be decoded to RGB (3 needed)")]
    Channels(usize),
    /// Index out of range.
    #[error("{what} index {index} is out of range (the BTF has {count})")]
    Index {
        what: &'static str,
        index: usize,
        count: usize,
    },
}

/// Decodes the image at (view, light) to linear RGB, row 0 at the top, as the public
/// readers do before clamping (f32 arithmetic for model 11, like the C++ reader).
pub fn decode_rgb(btf: &FactorizedBtf, view: usize, light: usize) -> Result<Image, DecodeError> {
    if btf.channels.len() != 3 {
        return Err(DecodeError::Channels(btf.channels.len()));
    }
    for (what, index, count) in [
        ("view", view, btf.views.len()),
        ("light", light, btf.lights.len()),
    ] {
        if index >= count {
            return Err(DecodeError::Index { what, index, count });
        }
    }
    let model = btf.color_model;
    if model != 0 && model != color::COLOR_MODEL_LOG_YUV {
        return Err(DecodeError::ColorModel(model));
    }
    let values = btf.channel_values(view, light);
    let mut data = Vec::with_capacity(values.len() * 3);
    for v in values {
        let rgb = if model == 0 {
            [v[0] as f32, v[1] as f32, v[2] as f32]
        } else {
            color::decode_f32([v[0] as f32, v[1] as f32, v[2] as f32])
        };
        data.extend_from_slice(&rgb);
    }
    Ok(Image {
        width: btf.width,
        height: btf.height,
        channels: 3,
        data,
    })
}

/// Per channel, the basis row of the image at (view, light): the stored rows around the
/// pair blended with the interpolation weights of the view and of the light
/// ([`crate::directions::interpolate`]; `SamplingRule::Nearest` gives the nearest
/// stored row itself). A pair at stored directions gets its own row exactly.
pub fn interpolated_rows(
    btf: &FactorizedBtf,
    view: Direction,
    light: Direction,
    rule: SamplingRule,
) -> Vec<Vec<f64>> {
    let wv = Interpolator::new(&btf.views, rule).weights(view);
    let wl = Interpolator::new(&btf.lights, rule).weights(light);
    let nl = btf.lights.len();
    btf.channels
        .iter()
        .map(|ch| {
            let k = ch.components;
            let mut row = vec![0.0; k];
            for &(v, a) in &wv {
                for &(l, b) in &wl {
                    let r = v * nl + l;
                    let w = a * b;
                    for (j, x) in row.iter_mut().enumerate() {
                        *x += w * ch.u[r * k + j];
                    }
                }
            }
            row
        })
        .collect()
}

/// Decodes the image at any (view, light) to linear RGB (the CPU reference of the GPU
/// decode): [`interpolated_rows`], then per texel the dot products with the factors (f64)
/// and the inverse color model (f32, as [`decode_rgb`]). At stored directions it equals
/// [`decode_rgb`] there.
pub fn decode_rgb_at(
    btf: &FactorizedBtf,
    view: Direction,
    light: Direction,
    rule: SamplingRule,
) -> Result<Image, DecodeError> {
    if btf.channels.len() != 3 {
        return Err(DecodeError::Channels(btf.channels.len()));
    }
    let model = btf.color_model;
    if model != 0 && model != color::COLOR_MODEL_LOG_YUV {
        return Err(DecodeError::ColorModel(model));
    }
    let rows = interpolated_rows(btf, view, light, rule);
    let mut data = Vec::with_capacity(btf.texels() * 3);
    for t in 0..btf.texels() {
        let mut v = [0.0f64; 3];
        for (c, ch) in btf.channels.iter().enumerate() {
            let k = ch.components;
            v[c] = rows[c]
                .iter()
                .zip(&ch.sxv[t * k..(t + 1) * k])
                .map(|(a, b)| a * b)
                .sum();
        }
        let rgb = if model == 0 {
            v.map(|x| x as f32)
        } else {
            color::decode_f32(v.map(|x| x as f32))
        };
        data.extend_from_slice(&rgb);
    }
    Ok(Image {
        width: btf.width,
        height: btf.height,
        channels: 3,
        data,
    })
}

/// Indices of the stored view and light nearest to the given directions.
pub fn nearest_pair(btf: &FactorizedBtf, view: Direction, light: Direction) -> (usize, usize) {
    let v = btf.views.clone().nearest(view).map(|x| x.0).unwrap_or(0);
    let l = btf.lights.clone().nearest(light).map(|x| x.0).unwrap_or(0);
    (v, l)
}
