//! Decoding images: one view-light pair of a factorized BTF to linear RGB (CPU), and
//! capture images to RGB for viewing.

use thiserror::Error;

use crate::color;
use crate::directions::{Direction, Interpolation, Interpolator};
use crate::formats::dfmf::FactorizedBtf;
use crate::formats::image::Image;

/// Errors decoding an image.
#[derive(Debug, Error)]
pub enum RenderError {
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
    rule: Interpolation,
    backend: crate::reconstruct::Backend,
) -> Result<(Image, String), RenderError> {
    let (mut images, on) = decode_many(btf, &[(view, light)], rule, backend)?;
    Ok((images.remove(0), on))
}

/// [`decode_rgb_on`] for many pairs: on a GPU the factors are uploaded once.
pub fn decode_many(
    btf: &FactorizedBtf,
    pairs: &[(Direction, Direction)],
    rule: Interpolation,
    backend: crate::reconstruct::Backend,
) -> Result<(Vec<Image>, String), RenderError> {
    use crate::gpu::{AdapterChoice, GpuContext};
    use crate::reconstruct::Backend;
    let ctx = match backend {
        Backend::Cpu => None,
        Backend::Gpu => Some(GpuContext::new(AdapterChoice::Any)?),
        Backend::Auto => GpuContext::new(AdapterChoice::Hardware).ok(),
    };
    let Some(ctx) = ctx else {
        let images = pairs
            .iter()
            .map(|&(v, l)| decode_rgb_at(btf, v, l, rule))
            .collect::<Result<Vec<_>, _>>()?;
        return Ok((images, "cpu".into()));
    };
    if btf.channels.len() != 3 {
        return Err(RenderError::Channels(btf.channels.len()));
    }
    if btf.color_model != 0 && btf.color_model != color::COLOR_MODEL_LOG_YUV {
        return Err(RenderError::ColorModel(btf.color_model));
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

/// Decodes the image at (view, light) to linear RGB, row 0 at the top, as the public
/// readers do before clamping (f32 arithmetic for model 11, like the C++ reader).
pub fn decode_rgb(btf: &FactorizedBtf, view: usize, light: usize) -> Result<Image, RenderError> {
    if btf.channels.len() != 3 {
        return Err(RenderError::Channels(btf.channels.len()));
    }
    for (what, index, count) in [
        ("view", view, btf.views.len()),
        ("light", light, btf.lights.len()),
    ] {
        if index >= count {
            return Err(RenderError::Index { what, index, count });
        }
    }
    let model = btf.color_model;
    if model != 0 && model != color::COLOR_MODEL_LOG_YUV {
        return Err(RenderError::ColorModel(model));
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
/// ([`crate::directions::interpolate`]; `Interpolation::Nearest` gives the nearest
/// stored row itself). A pair at stored directions gets its own row exactly.
pub fn interpolated_rows(
    btf: &FactorizedBtf,
    view: Direction,
    light: Direction,
    rule: Interpolation,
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
    rule: Interpolation,
) -> Result<Image, RenderError> {
    if btf.channels.len() != 3 {
        return Err(RenderError::Channels(btf.channels.len()));
    }
    let model = btf.color_model;
    if model != 0 && model != color::COLOR_MODEL_LOG_YUV {
        return Err(RenderError::ColorModel(model));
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

/// A one- or three-channel image as RGB (mono becomes gray).
pub fn to_rgb(img: &Image) -> Image {
    if img.channels == 3 {
        return img.clone();
    }
    let mut data = Vec::with_capacity(img.width * img.height * 3);
    for px in img.data.chunks(img.channels) {
        data.extend_from_slice(&[px[0]; 3]);
    }
    Image {
        width: img.width,
        height: img.height,
        channels: 3,
        data,
    }
}

/// Tiles equally sized RGB images into a grid of `cols` columns with a `gap`-pixel black
/// border.
pub fn grid(images: &[Image], cols: usize, gap: usize) -> Image {
    assert!(!images.is_empty() && cols > 0);
    let (w, h) = (images[0].width, images[0].height);
    let rows = images.len().div_ceil(cols);
    let gw = cols * w + (cols + 1) * gap;
    let gh = rows * h + (rows + 1) * gap;
    let mut data = vec![0f32; gw * gh * 3];
    for (i, img) in images.iter().enumerate() {
        let (ox, oy) = (gap + (i % cols) * (w + gap), gap + (i / cols) * (h + gap));
        for y in 0..h {
            let src = &img.data[y * w * 3..(y + 1) * w * 3];
            let d = ((oy + y) * gw + ox) * 3;
            data[d..d + w * 3].copy_from_slice(src);
        }
    }
    Image {
        width: gw,
        height: gh,
        channels: 3,
        data,
    }
}
