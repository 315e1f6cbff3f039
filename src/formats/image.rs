//! Image files: EXR in (capture images and masks, half or float), EXR and PNG out.
//!
//! Pixels are f32, row 0 at the top (EXR's increasing line order), interleaved by
//! channel. PNG output is tone-mapped: linear value times the exposure, clamped to
//! `[0, 1]`, sRGB-encoded, 8 bits.

use std::path::Path;

use exr::prelude::*;
use thiserror::Error;

/// Errors reading or writing an image file.
#[derive(Debug, Error)]
pub enum ImageError {
    /// The file could not be read or decoded.
    #[error("{path}: cannot read EXR image: {message}")]
    Read { path: String, message: String },
    /// The file could not be written.
    #[error("{path}: cannot write image: {message}")]
    Write { path: String, message: String },
    /// A channel the capture's `kind` needs is not in the file.
    #[error("{path}: missing channel '{name}' (the file has {found:?})")]
    MissingChannel {
        path: String,
        name: String,
        found: Vec<String>,
    },
    /// A mask must have exactly one channel.
    #[error("{path}: a mask needs exactly one channel, the file has {found:?}")]
    MaskChannels { path: String, found: Vec<String> },
}

/// A decoded image: `channels` interleaved f32 values per pixel, row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Channels per pixel.
    pub channels: usize,
    /// `width * height * channels` values.
    pub data: Vec<f32>,
}

type FlatImage = exr::image::Image<exr::image::Layer<exr::image::AnyChannels<FlatSamples>>>;

/// The first valid layer of an EXR file, all channels.
fn read_first_layer(path: &Path) -> std::result::Result<FlatImage, ImageError> {
    read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_file(path)
        .map_err(|e| ImageError::Read {
            path: path.display().to_string(),
            message: e.to_string(),
        })
}

/// Reads the named channels of an EXR file (first valid layer), converting half and u32
/// samples to f32; row 0 is the top row.
pub fn read_exr_channels(path: &Path, names: &[&str]) -> std::result::Result<Image, ImageError> {
    let p = path.display().to_string();
    let image = read_first_layer(path)?;
    let layer = &image.layer_data;
    let (width, height) = (layer.size.width(), layer.size.height());
    let list = &layer.channel_data.list;
    let found: Vec<String> = list.iter().map(|c| c.name.to_string()).collect();
    let mut planes = Vec::with_capacity(names.len());
    for name in names {
        let ch = list
            .iter()
            .find(|c| c.name.to_string() == *name)
            .ok_or_else(|| ImageError::MissingChannel {
                path: p.clone(),
                name: name.to_string(),
                found: found.clone(),
            })?;
        planes.push(ch.sample_data.values_as_f32().collect::<Vec<f32>>());
    }
    Ok(interleave(width, height, &planes))
}

/// Reads a one-channel EXR mask (any channel name).
pub fn read_exr_mask(path: &Path) -> std::result::Result<Image, ImageError> {
    let p = path.display().to_string();
    let image = read_first_layer(path)?;
    let layer = &image.layer_data;
    let list = &layer.channel_data.list;
    if list.len() != 1 {
        return Err(ImageError::MaskChannels {
            path: p,
            found: list.iter().map(|c| c.name.to_string()).collect(),
        });
    }
    let plane: Vec<f32> = list[0].sample_data.values_as_f32().collect();
    Ok(interleave(
        layer.size.width(),
        layer.size.height(),
        &[plane],
    ))
}

fn interleave(width: usize, height: usize, planes: &[Vec<f32>]) -> Image {
    let channels = planes.len();
    let mut data = vec![0f32; width * height * channels];
    for (c, plane) in planes.iter().enumerate() {
        for (i, &v) in plane.iter().enumerate() {
            data[i * channels + c] = v;
        }
    }
    Image {
        width,
        height,
        channels,
        data,
    }
}

/// Sample precision of written EXR files.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExrPrecision {
    /// 16-bit half floats.
    Half,
    /// 32-bit floats.
    Float,
}

/// Writes an EXR file atomically with the given channel names (interleaved data in
/// `image`, one name per channel).
pub fn write_exr(
    path: &Path,
    image: &Image,
    names: &[&str],
    precision: ExrPrecision,
) -> std::result::Result<(), ImageError> {
    assert_eq!(names.len(), image.channels, "one name per channel");
    let p = path.display().to_string();
    let n = image.width * image.height;
    let mut chans: SmallVec<[AnyChannel<FlatSamples>; 4]> = SmallVec::new();
    for (c, name) in names.iter().enumerate() {
        let plane = (0..n).map(|i| image.data[i * image.channels + c]);
        let samples = match precision {
            ExrPrecision::Half => FlatSamples::F16(plane.map(f16::from_f32).collect()),
            ExrPrecision::Float => FlatSamples::F32(plane.collect()),
        };
        chans.push(AnyChannel::new(*name, samples));
    }
    let layer = Layer::new(
        (image.width, image.height),
        LayerAttributes::default(),
        Encoding::FAST_LOSSLESS,
        AnyChannels::sort(chans),
    );
    let img = exr::image::Image::from_layer(layer);
    let err = |message: String| ImageError::Write {
        path: p.clone(),
        message,
    };
    super::write_atomically(path, |w| {
        img.write()
            .to_buffered(w)
            .map_err(|e| std::io::Error::other(e.to_string()))
    })
    .map_err(|e| err(e.to_string()))
}

/// sRGB transfer function of a linear value in `[0, 1]`.
pub fn srgb_encode(x: f32) -> f32 {
    let x = x.clamp(0.0, 1.0);
    if x <= 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    }
}

/// Writes linear RGB (3 channels) as an 8-bit sRGB PNG, scaled by `exposure`, atomically.
pub fn write_png(path: &Path, image: &Image, exposure: f32) -> std::result::Result<(), ImageError> {
    assert_eq!(image.channels, 3, "PNG output takes RGB");
    let bytes: Vec<u8> = image
        .data
        .iter()
        .map(|&v| {
            let v = if v.is_finite() { v * exposure } else { 0.0 };
            (srgb_encode(v) * 255.0 + 0.5) as u8
        })
        .collect();
    let p = path.display().to_string();
    let buf = ::image::RgbImage::from_raw(image.width as u32, image.height as u32, bytes)
        .expect("buffer size matches");
    super::write_atomically(path, |w| {
        buf.write_to(w, ::image::ImageFormat::Png)
            .map_err(|e| std::io::Error::other(e.to_string()))
    })
    .map_err(|e| ImageError::Write {
        path: p,
        message: e.to_string(),
    })
}
