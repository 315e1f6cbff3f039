//! Decoding images: one view-light pair of a factorized BTF to linear RGB (CPU), and
//! capture images to RGB for viewing.

use thiserror::Error;

use crate::color;
use crate::directions::Direction;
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
