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
    /// A channel holds integer samples, which are not radiance values.
    #[error("{path}: channel '{name}' holds 32-bit unsigned integers; captures need half or float samples")]
    IntegerChannel { path: String, name: String },
    /// A mask pixel is NaN.
    #[error(
        "{path}: mask pixel (x {x}, y {y}) is NaN; a mask holds 0 (invalid) or non-zero (valid)"
    )]
    MaskNan { path: String, x: usize, y: usize },
    /// The output name has no supported extension.
    #[error(
        "{path}: an image output must end in .exr or .png (EXR: linear RGB, PNG: tone-mapped sRGB)"
    )]
    OutputKind { path: String },
    /// A mask must have exactly one channel.
    #[error("{path}: a mask needs exactly one channel, the file has {found:?}")]
    MaskChannels { path: String, found: Vec<String> },
    /// The output path is refused, or writing it failed.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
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
        if matches!(ch.sample_data, FlatSamples::U32(_)) {
            return Err(ImageError::IntegerChannel {
                path: p.clone(),
                name: name.to_string(),
            });
        }
        planes.push(ch.sample_data.values_as_f32().collect::<Vec<f32>>());
    }
    Ok(interleave(width, height, &planes))
}

/// Reads a one-channel EXR mask (any channel name).
pub(crate) fn read_exr_mask(path: &Path) -> std::result::Result<Image, ImageError> {
    let file = ExrRows::open(path)?;
    let (w, h) = (file.width, file.height);
    let rows: Vec<usize> = (0..h).collect();
    let plane = file.read_mask(&rows)?;
    Ok(interleave(w, h, &[plane]))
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

use super::Scalar;

/// Writes an EXR file atomically with the given channel names (interleaved data in
/// `image`, one name per channel).
pub fn write_exr(
    path: &Path,
    image: &Image,
    names: &[&str],
    precision: Scalar,
) -> std::result::Result<(), ImageError> {
    assert_eq!(names.len(), image.channels, "one name per channel");
    let p = path.display().to_string();
    let n = image.width * image.height;
    let mut chans: SmallVec<[AnyChannel<FlatSamples>; 4]> = SmallVec::new();
    for (c, name) in names.iter().enumerate() {
        let plane = (0..n).map(|i| image.data[i * image.channels + c]);
        let samples = match precision {
            Scalar::F16 => FlatSamples::F16(plane.map(f16::from_f32).collect()),
            Scalar::F32 | Scalar::F64 => FlatSamples::F32(plane.collect()),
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
    crate::output::write_atomically(path, |w| {
        img.write().to_buffered(w).map_err(|e| err(e.to_string()))
    })
}

/// sRGB transfer function of a linear value in `[0, 1]`.
pub(crate) fn srgb_encode(x: f32) -> f32 {
    let x = x.clamp(0.0, 1.0);
    if x <= 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    }
}

/// Writes linear RGB (3 channels) as an 8-bit sRGB PNG, scaled by `exposure`, atomically.
pub(crate) fn write_png(
    path: &Path,
    image: &Image,
    exposure: f32,
) -> std::result::Result<(), ImageError> {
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
    crate::output::write_atomically(path, |w| {
        buf.write_to(w, ::image::ImageFormat::Png)
            .map_err(|e| ImageError::Write {
                path: p.clone(),
                message: e.to_string(),
            })
    })
}

/// The kind of an image output, from its extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutputKind {
    /// `.exr`: linear RGB, float.
    Exr,
    /// `.png`: tone-mapped 8-bit sRGB.
    Png,
}

impl OutputKind {
    /// From the path's extension (case-insensitive).
    pub fn of(path: &Path) -> std::result::Result<Self, ImageError> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref()
        {
            Some("exr") => Ok(OutputKind::Exr),
            Some("png") => Ok(OutputKind::Png),
            _ => Err(ImageError::OutputKind {
                path: path.display().to_string(),
            }),
        }
    }
}

/// Writes a linear RGB image as EXR (float) or PNG (sRGB, scaled by `exposure`), by the
/// path's extension.
pub fn write_rgb(path: &Path, image: &Image, exposure: f32) -> std::result::Result<(), ImageError> {
    match OutputKind::of(path)? {
        OutputKind::Exr => write_exr(path, image, &["R", "G", "B"], Scalar::F32),
        OutputKind::Png => write_png(path, image, exposure),
    }
}

/// An EXR file opened for reading chosen rows: its header is read, its pixels are not.
///
/// [`ExrRows::read`] decodes only the blocks (line blocks or tiles) that hold the asked
/// rows, so a capture far larger than memory can be read a row block at a time.
pub struct ExrRows {
    path: std::path::PathBuf,
    reader: exr::block::reader::Reader<std::io::BufReader<std::fs::File>>,
    /// Pixels per row (of the first layer's data window).
    pub width: usize,
    /// Rows.
    pub height: usize,
}

impl ExrRows {
    /// Opens `path` and reads its header (the first layer, as [`read_exr_channels`] does).
    pub fn open(path: &Path) -> std::result::Result<Self, ImageError> {
        let p = path.display().to_string();
        let err = |message: String| ImageError::Read {
            path: p.clone(),
            message,
        };
        let file = std::fs::File::open(path).map_err(|e| err(e.to_string()))?;
        let reader = exr::block::read(std::io::BufReader::new(file), false)
            .map_err(|e| err(e.to_string()))?;
        let header = reader
            .headers()
            .first()
            .ok_or_else(|| err("the file has no layer".into()))?;
        if header.deep {
            return Err(err("deep data is not supported".into()));
        }
        let size = header.layer_size;
        Ok(Self {
            path: path.to_path_buf(),
            width: size.width(),
            height: size.height(),
            reader,
        })
    }

    /// The channel names of the first layer.
    pub fn channel_names(&self) -> Vec<String> {
        self.reader.headers()[0]
            .channels
            .list
            .iter()
            .map(|c| c.name.to_string())
            .collect()
    }

    /// The listed rows (strictly increasing) of a validity mask, checked as
    /// [`read_exr_mask`] checks a whole one: exactly one channel (any name) and no NaN.
    pub(crate) fn read_mask(self, rows: &[usize]) -> std::result::Result<Vec<f32>, ImageError> {
        let names = self.channel_names();
        let (p, w) = (self.path.display().to_string(), self.width.max(1));
        if names.len() != 1 {
            return Err(ImageError::MaskChannels {
                path: p,
                found: names,
            });
        }
        let mask = self.read(&[names[0].as_str()], rows)?.remove(0);
        if let Some(t) = mask.iter().position(|v| v.is_nan()) {
            return Err(ImageError::MaskNan {
                path: p,
                x: t % w,
                y: rows[t / w],
            });
        }
        Ok(mask)
    }

    /// The listed rows (strictly increasing) of the named channels as planes, one per name
    /// in the order given, `width * rows.len()` values each: row `rows[i]` of the file is
    /// row `i` of the planes (half and float samples as f32). A row the file does not hold
    /// stays NaN.
    pub fn read(
        self,
        names: &[&str],
        rows: &[usize],
    ) -> std::result::Result<Vec<Vec<f32>>, ImageError> {
        use exr::block::reader::ChunksReader;
        let p = self.path.display().to_string();
        let err = |message: String| ImageError::Read {
            path: p.clone(),
            message,
        };
        if rows.windows(2).any(|p| p[0] >= p[1]) {
            return Err(err("the rows asked for are not strictly increasing".into()));
        }
        if let Some(&last) = rows.last().filter(|&&r| r >= self.height) {
            return Err(err(format!(
                "row {last} asked for, the image has {} rows",
                self.height
            )));
        }
        let header = &self.reader.headers()[0];
        let list = &header.channels.list;
        // The plane each file channel goes to, if asked for.
        let mut target: Vec<Option<usize>> = vec![None; list.len()];
        for (plane, name) in names.iter().enumerate() {
            let Some(i) = list.iter().position(|c| c.name.to_string() == *name) else {
                return Err(ImageError::MissingChannel {
                    path: p.clone(),
                    name: name.to_string(),
                    found: self.channel_names(),
                });
            };
            let ch = &list[i];
            if ch.sample_type == SampleType::U32 {
                return Err(ImageError::IntegerChannel {
                    path: p.clone(),
                    name: name.to_string(),
                });
            }
            if ch.sampling != Vec2(1, 1) {
                return Err(err(format!(
                    "channel '{name}' is subsampled ({} x {}); captures need full-resolution channels",
                    ch.sampling.x(),
                    ch.sampling.y()
                )));
            }
            target[i] = Some(plane);
        }
        let types: Vec<SampleType> = list.iter().map(|c| c.sample_type).collect();
        let channels = header.channels.clone();
        let w = self.width;
        let mut planes = vec![vec![f32::NAN; w * rows.len()]; names.len()];
        if rows.is_empty() {
            return Ok(planes);
        }
        let chunks = self
            .reader
            .filter_chunks(false, |_, tile, block| {
                let (top, h) = (block.pixel_position.y(), block.pixel_size.height());
                // The first listed row at or below the block's top is inside the block.
                let first = rows.partition_point(|&r| r < top);
                block.layer == 0
                    && tile.is_largest_resolution_level()
                    && rows.get(first).is_some_and(|&r| r < top + h)
            })
            .map_err(|e| err(e.to_string()))?;
        let blocks = chunks.sequential_decompressor(false);
        for block in blocks {
            let block = block.map_err(|e| err(e.to_string()))?;
            for line in block.lines(&channels) {
                let loc = line.location;
                let (x, y, n) = (loc.position.x(), loc.position.y(), loc.sample_count);
                let Some(plane) = target[loc.channel] else {
                    continue;
                };
                let (Ok(row), true) = (rows.binary_search(&y), x + n <= w) else {
                    continue;
                };
                let out = &mut planes[plane][row * w + x..row * w + x + n];
                let read = match types[loc.channel] {
                    SampleType::F32 => line.read_samples_into_slice(out),
                    _ => {
                        let mut half = vec![f16::ZERO; n];
                        let r = line.read_samples_into_slice(&mut half);
                        for (o, h) in out.iter_mut().zip(&half) {
                            *o = h.to_f32();
                        }
                        r
                    }
                };
                read.map_err(|e| err(e.to_string()))?;
            }
        }
        Ok(planes)
    }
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
