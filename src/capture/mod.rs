//! Captures on disk: a folder with `manifest.json` and EXR images.
//!
//! ```json
//! {"format": "btfgpu-capture", "version": 1, "width": 256, "height": 256,
//!  "images": [{"file": "img-0000.exr", "kind": "mono",
//!              "view": {"theta": 45.0, "phi": 90.0}, "light": {"theta": 22.5, "phi": 10.0},
//!              "mask": "optional-mask.exr"}]}
//! ```
//!
//! Directions are degrees in the sample's frame (turntable already applied). `mono` images
//! hold luminance in channel `Y`, `rgb` images channels `R`, `G`, `B`; linear values in the
//! database's units, half or float. Row 0 is the top row. A mask is a one-channel EXR whose
//! non-zero pixels are valid. A dense capture (every view-light pair of a direction set)
//! uses the same format; [`DenseLayout`] finds and checks its pairs.
//!
//! [`CaptureWriter`] writes into a hidden temporary folder beside the target and renames it
//! into place in [`CaptureWriter::finish`], so a failed run leaves no half capture.

mod dense;
pub mod device;
mod memory;

pub use dense::DenseLayout;
pub use memory::MemoryImage;

use crate::limits::{MAX_IMAGES, MAX_TEXELS};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::directions::{Direction, DirectionSet};
use crate::formats::image::{self, Image, ImageError};
use crate::formats::Scalar;

/// The manifest's file name inside a capture folder.
pub const MANIFEST: &str = "manifest.json";
/// The manifest's `format` value.
pub(crate) const FORMAT: &str = "btfgpu-capture";

/// Errors reading or writing a capture.
#[derive(Debug, Error)]
pub enum CaptureError {
    /// A file could not be read or written.
    #[error("{path}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// The capture would not fit the disk.
    #[error(transparent)]
    TooLarge(#[from] crate::limits::TooLarge),
    /// A device name that is neither a preset nor a readable device file.
    #[error("device '{name}': {message}")]
    Device { name: String, message: String },
    /// The manifest is not valid JSON of the expected shape.
    #[error("{path}: invalid manifest: {message}")]
    Manifest { path: String, message: String },
    /// An image file failed to decode.
    #[error(transparent)]
    Image(#[from] ImageError),
    /// A `.btf` image to write into a capture could not be decoded.
    #[error(transparent)]
    Decode(#[from] crate::formats::decode::DecodeError),
    /// An image's size differs from the manifest's.
    #[error("{path}: image is {found_w}x{found_h}, the manifest says {width}x{height}")]
    Size {
        path: String,
        width: usize,
        height: usize,
        found_w: usize,
        found_h: usize,
    },
    /// A pixel is NaN or infinite.
    #[error("{path}: pixel (x {x}, y {y}) channel {channel} is not finite ({value})")]
    NonFinite {
        path: String,
        x: usize,
        y: usize,
        channel: usize,
        value: f32,
    },
    /// A dense capture lacks a view-light pair, or has one twice.
    #[error("{path}: not a dense capture: {message}")]
    NotDense { path: String, message: String },
    /// A direction set file could not be read.
    #[error(transparent)]
    Directions(#[from] crate::directions::DirectionsError),
    /// A device direction is too far from every stored direction of a BTF.
    #[error("{path}: {what} direction ({theta:.2}, {phi:.2}) of configuration {index} is {distance:.1} degrees from the nearest stored direction (at most {max} allowed): the file's direction set does not cover this device")]
    Unmatched {
        path: String,
        index: usize,
        what: &'static str,
        theta: f64,
        phi: f64,
        distance: f64,
        max: f64,
    },
    /// The output path is refused, or writing it failed.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
}

/// What an image holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// Luminance, EXR channel `Y`.
    Mono,
    /// Color, EXR channels `R`, `G`, `B`.
    Rgb,
}

impl Kind {
    /// The EXR channel names of this kind.
    pub fn channel_names(self) -> &'static [&'static str] {
        match self {
            Kind::Mono => &["Y"],
            Kind::Rgb => &["R", "G", "B"],
        }
    }
}

/// One image of a capture.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Entry {
    /// Image file, relative to the capture folder.
    pub file: String,
    /// `mono` or `rgb`.
    pub kind: Kind,
    /// View direction in the sample frame (degrees in the file).
    #[serde(with = "crate::directions::degrees")]
    pub view: Direction,
    /// Light direction in the sample frame (degrees in the file).
    #[serde(with = "crate::directions::degrees")]
    pub light: Direction,
    /// Optional one-channel mask file (non-zero = valid).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask: Option<String>,
}

/// The content of `manifest.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always `btfgpu-capture`.
    pub format: String,
    /// Always 1.
    pub version: u32,
    /// Image width in pixels (texels).
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// The images.
    pub images: Vec<Entry>,
}

impl Manifest {
    /// Equal up to the rounding of directions through degrees on disk (an ulp or so):
    /// what a manifest written and read back must be.
    pub fn same_as(&self, other: &Manifest) -> bool {
        let close = |a: Direction, b: Direction| {
            (a.theta - b.theta).abs() <= 1e-12 * a.theta.abs().max(1.0)
                && (a.phi - b.phi).abs() <= 1e-12 * a.phi.abs().max(1.0)
        };
        self.format == other.format
            && self.version == other.version
            && self.width == other.width
            && self.height == other.height
            && self.images.len() == other.images.len()
            && self.images.iter().zip(&other.images).all(|(a, b)| {
                a.file == b.file
                    && a.kind == b.kind
                    && a.mask == b.mask
                    && close(a.view, b.view)
                    && close(a.light, b.light)
            })
    }

    /// Pairs of entries that name the same image file (each pair once, by first index).
    pub(crate) fn duplicate_files(&self) -> Vec<(usize, usize)> {
        let mut first = std::collections::HashMap::new();
        let mut out = Vec::new();
        for (i, e) in self.images.iter().enumerate() {
            if let Some(&f) = first.get(e.file.as_str()) {
                out.push((f, i));
            } else {
                first.insert(e.file.as_str(), i);
            }
        }
        out
    }

    /// Parses and checks the bytes of a `manifest.json` (format, version, sizes,
    /// directions); `path` names the file in errors. The image files are not looked at.
    pub fn parse(bytes: &[u8], path: &str) -> Result<Self, CaptureError> {
        let bad = |message: String| CaptureError::Manifest {
            path: path.to_string(),
            message,
        };
        let manifest: Manifest = serde_json::from_slice(bytes).map_err(|e| bad(e.to_string()))?;
        manifest.check(path)?;
        Ok(manifest)
    }

    /// The checks of [`Manifest::parse`] on a manifest already in memory (format,
    /// version, sizes, image count, confined paths, directions); `path` names it in errors.
    pub fn check(&self, path: &str) -> Result<(), CaptureError> {
        let bad = |message: String| CaptureError::Manifest {
            path: path.to_string(),
            message,
        };
        let manifest = self;
        if manifest.format != FORMAT {
            return Err(bad(format!(
                "format is {:?}, expected {FORMAT:?}",
                manifest.format
            )));
        }
        if manifest.version != 1 {
            return Err(bad(format!(
                "version {} is not supported (1 is)",
                manifest.version
            )));
        }
        if manifest.width == 0 || manifest.height == 0 {
            return Err(bad(format!(
                "image size {}x{} is empty",
                manifest.width, manifest.height
            )));
        }
        match manifest.width.checked_mul(manifest.height) {
            Some(t) if t <= MAX_TEXELS => {}
            _ => {
                return Err(bad(format!(
                    "image size {}x{} is more than the {MAX_TEXELS} texels a capture may have",
                    manifest.width, manifest.height
                )))
            }
        }
        if manifest.images.is_empty() {
            return Err(bad("no images".into()));
        }
        if manifest.images.len() > MAX_IMAGES {
            return Err(bad(format!(
                "{} images, more than the {MAX_IMAGES} a capture may have",
                manifest.images.len()
            )));
        }
        for (i, e) in manifest.images.iter().enumerate() {
            for f in std::iter::once(&e.file).chain(e.mask.as_ref()) {
                if !confined(f) {
                    return Err(bad(format!(
                        "image {i}: '{f}' is not a path inside the capture folder (absolute, empty or with '..'): image and mask paths are relative to the folder the manifest is in (copy or link the files into it)"
                    )));
                }
            }
            for (what, a) in [("view", e.view), ("light", e.light)] {
                if !in_hemisphere(a) {
                    let (theta, phi) = a.to_degrees();
                    return Err(bad(format!(
                        "image {i} ({}): {what} direction (theta {theta}, phi {phi}) is not in the sample hemisphere (theta in 0..=90 degrees)",
                        e.file
                    )));
                }
            }
        }
        Ok(())
    }
}

/// A manifest path that stays inside the capture folder: relative, at least one name,
/// no `..`, no root or drive prefix. Links inside the folder are followed (the output
/// checks compare resolved paths, [`input_files`]).
fn confined(f: &str) -> bool {
    use std::path::Component;
    let p = Path::new(f);
    p.components()
        .all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
        && p.components().any(|c| matches!(c, Component::Normal(_)))
}

/// Every file a capture folder's manifest names (the manifest, images and masks), for
/// the output checks ([`crate::inputs::check_not_input`]); only the folder's manifest
/// when it cannot be parsed (the command then fails on it before writing anything),
/// nothing when `dir` is not a capture folder.
pub fn input_files(dir: &Path) -> Vec<PathBuf> {
    let path = dir.join(MANIFEST);
    let Ok(bytes) = std::fs::read(&path) else {
        return Vec::new();
    };
    let mut out = vec![path.clone()];
    if let Ok(m) = Manifest::parse(&bytes, &path.display().to_string()) {
        for e in &m.images {
            out.push(dir.join(&e.file));
            out.extend(e.mask.as_ref().map(|f| dir.join(f)));
        }
    }
    out
}

/// One loaded capture image.
#[derive(Clone, Debug, PartialEq)]
pub struct CaptureImage {
    /// Its manifest entry.
    pub entry: Entry,
    /// Pixels: 1 (mono) or 3 (rgb) channels.
    pub image: Image,
    /// Per-pixel validity from the mask; `None` when the entry has none.
    pub mask: Option<Vec<bool>>,
}

/// A capture folder with its parsed manifest.
#[derive(Clone, Debug)]
pub struct Capture {
    /// The folder (for an in-memory capture, [`Capture::from_memory`], the name its
    /// errors show).
    pub dir: PathBuf,
    /// The manifest.
    pub manifest: Manifest,
    /// The images of an in-memory capture (`None`: read from `dir`).
    memory: Option<std::sync::Arc<memory::Memory>>,
}

/// Whether a direction lies in the sample hemisphere as manifests (and capture plans,
/// [`crate::design::Design::parse`]) take it: finite, theta in 0..=90 degrees.
pub fn in_hemisphere(a: Direction) -> bool {
    a.theta.is_finite()
        && a.phi.is_finite()
        && (0.0..=std::f64::consts::FRAC_PI_2 + 1e-12).contains(&a.theta)
}

impl Capture {
    /// Warnings for images that repeat an earlier image's file (their samples count more
    /// than once in any fit): the first few pairs by name, then one count, since a manifest
    /// may list thousands. Printed by `reconstruct` and `fit-ward`.
    pub fn repeated_file_warnings(&self) -> Vec<String> {
        const NAMED: usize = 5;
        let manifest = self.dir.join(MANIFEST);
        let twice = self.manifest.duplicate_files();
        let mut w: Vec<String> = twice
            .iter()
            .take(NAMED)
            .map(|&(a, b)| {
                format!(
                    "{}: images {a} and {b} are the same file '{}': its samples count more than once",
                    manifest.display(),
                    self.manifest.images[a].file
                )
            })
            .collect();
        if twice.len() > NAMED {
            w.push(format!(
                "{}: {} more images repeat an earlier image's file (only the first {NAMED} are named)",
                manifest.display(),
                twice.len() - NAMED
            ));
        }
        w
    }

    /// Opens a capture folder and checks its manifest (format, version, sizes, directions,
    /// that every image and mask file exists).
    pub fn open(dir: &Path) -> Result<Self, CaptureError> {
        let path = dir.join(MANIFEST);
        let p = path.display().to_string();
        let text = std::fs::read(&path).map_err(|source| CaptureError::Io {
            path: p.clone(),
            source,
        })?;
        let manifest = Manifest::parse(&text, &p)?;
        for (i, e) in manifest.images.iter().enumerate() {
            for f in std::iter::once(&e.file).chain(e.mask.as_ref()) {
                if !dir.join(f).is_file() {
                    return Err(CaptureError::Manifest {
                        path: p.clone(),
                        message: format!(
                            "image {i}: file '{f}' does not exist in {}",
                            dir.display()
                        ),
                    });
                }
            }
        }
        let capture = Self {
            dir: dir.to_path_buf(),
            manifest,
            memory: None,
        };
        // The first image's header against the manifest's size, before anyone sizes
        // buffers from the manifest (every image is checked again when read).
        let first = dir.join(&capture.manifest.images[0].file);
        let file = image::ExrRows::open(&first)?;
        capture.check_dims(&first, file.width, file.height)?;
        Ok(capture)
    }

    /// An identity of the capture for merging its tiles: hex SHA-256 of the manifest's
    /// bytes and, per image and mask in manifest order, its file's length and contents.
    /// Two captures differ here whenever any pixel file differs (the files are read once
    /// more, in 1 MiB pieces; `reconstruct` hashes beside its solve).
    pub fn digest(&self) -> Result<String, CaptureError> {
        use sha2::Digest;
        use std::io::Read;
        if let Some(m) = &self.memory {
            return Ok(m.digest(&self.manifest));
        }
        let io = |p: &Path| {
            let p = p.to_path_buf();
            move |source| CaptureError::Io {
                path: p.display().to_string(),
                source,
            }
        };
        let path = self.dir.join(MANIFEST);
        let mut hasher = sha2::Sha256::new();
        hasher.update(std::fs::read(&path).map_err(io(&path))?);
        let mut buf = vec![0u8; 1 << 20];
        for e in &self.manifest.images {
            for f in std::iter::once(&e.file).chain(e.mask.as_ref()) {
                let p = self.dir.join(f);
                let mut file = std::fs::File::open(&p).map_err(io(&p))?;
                let len = file.metadata().map_err(io(&p))?.len();
                hasher.update(len.to_le_bytes());
                loop {
                    let n = file.read(&mut buf).map_err(io(&p))?;
                    if n == 0 {
                        break;
                    }
                    hasher.update(&buf[..n]);
                }
            }
        }
        Ok(hasher
            .finalize()
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect())
    }

    /// Number of images.
    pub fn len(&self) -> usize {
        self.manifest.images.len()
    }

    /// True when there are no images (never for an opened capture).
    pub fn is_empty(&self) -> bool {
        self.manifest.images.is_empty()
    }

    /// Loads image `i`, checking its channels, size and that every pixel is finite
    /// (masked-out pixels may be anything).
    pub fn load(&self, i: usize) -> Result<CaptureImage, CaptureError> {
        if let Some(m) = &self.memory {
            return m.load(self.entry(i)?, i);
        }
        let entry = self.entry(i)?.clone();
        let path = self.dir.join(&entry.file);
        let image = image::read_exr_channels(&path, entry.kind.channel_names())?;
        self.check_size(&path, &image)?;
        let mask = match &entry.mask {
            Some(m) => {
                let mpath = self.dir.join(m);
                let mimg = image::read_exr_mask(&mpath)?;
                self.check_size(&mpath, &mimg)?;
                Some(mimg.data.iter().map(|&v| v != 0.0).collect::<Vec<bool>>())
            }
            None => None,
        };
        let c = image.channels;
        for (idx, &v) in image.data.iter().enumerate() {
            let px = idx / c;
            if !v.is_finite() && mask.as_ref().is_none_or(|m| m[px]) {
                return Err(CaptureError::NonFinite {
                    path: path.display().to_string(),
                    x: px % image.width,
                    y: px / image.width,
                    channel: idx % c,
                    value: v,
                });
            }
        }
        Ok(CaptureImage { entry, image, mask })
    }

    fn entry(&self, i: usize) -> Result<&Entry, CaptureError> {
        self.manifest
            .images
            .get(i)
            .ok_or_else(|| CaptureError::Manifest {
                path: self.dir.join(MANIFEST).display().to_string(),
                message: format!(
                    "image {i} does not exist (the capture has {})",
                    self.manifest.images.len()
                ),
            })
    }

    /// The listed texel rows (strictly increasing) of image `i` as planes (1 for mono: Y;
    /// 3 for rgb: R, G, B), `width * rows.len()` values each, row `rows[j]` of the image as
    /// row `j`, NaN where the mask marks a pixel invalid. Checks
    /// the image's and the mask's size against the manifest, and that every valid pixel of
    /// these rows is finite. Reads only the file blocks holding these rows, so a capture
    /// larger than memory is read a row block at a time.
    pub fn load_rows(
        &self,
        i: usize,
        rows: &[usize],
    ) -> Result<(Kind, Vec<Vec<f32>>), CaptureError> {
        let entry = self.entry(i)?;
        if let Some(m) = &self.memory {
            return m.load_rows(entry.kind, i, self.manifest.width, rows);
        }
        let path = self.dir.join(&entry.file);
        let file = image::ExrRows::open(&path)?;
        self.check_dims(&path, file.width, file.height)?;
        let mut planes = file.read(entry.kind.channel_names(), rows)?;
        if let Some(m) = &entry.mask {
            let mpath = self.dir.join(m);
            let mfile = image::ExrRows::open(&mpath)?;
            self.check_dims(&mpath, mfile.width, mfile.height)?;
            let mask = mfile.read_mask(rows)?;
            for plane in &mut planes {
                for (v, &m) in plane.iter_mut().zip(&mask) {
                    if m == 0.0 {
                        *v = f32::NAN;
                    }
                }
            }
            // Masked pixels are NaN now; any other non-finite value is an error.
            for (channel, plane) in planes.iter().enumerate() {
                if let Some(t) = (0..plane.len()).find(|&t| mask[t] != 0.0 && !plane[t].is_finite())
                {
                    return Err(self.non_finite(&path, t, rows, channel, plane[t]));
                }
            }
        } else {
            for (channel, plane) in planes.iter().enumerate() {
                if let Some(t) = plane.iter().position(|v| !v.is_finite()) {
                    return Err(self.non_finite(&path, t, rows, channel, plane[t]));
                }
            }
        }
        Ok((entry.kind, planes))
    }

    fn non_finite(
        &self,
        path: &Path,
        t: usize,
        rows: &[usize],
        channel: usize,
        value: f32,
    ) -> CaptureError {
        let w = self.manifest.width.max(1);
        CaptureError::NonFinite {
            path: path.display().to_string(),
            x: t % w,
            y: rows[t / w],
            channel,
            value,
        }
    }

    fn check_size(&self, path: &Path, img: &Image) -> Result<(), CaptureError> {
        self.check_dims(path, img.width, img.height)
    }

    fn check_dims(&self, path: &Path, width: usize, height: usize) -> Result<(), CaptureError> {
        let m = &self.manifest;
        if width != m.width || height != m.height {
            return Err(CaptureError::Size {
                path: path.display().to_string(),
                width: m.width,
                height: m.height,
                found_w: width,
                found_h: height,
            });
        }
        Ok(())
    }
}

/// Writes a capture folder atomically: images go into a hidden temporary folder beside
/// `dir`, renamed to `dir` by [`CaptureWriter::finish`]. Dropping the writer without
/// finishing removes the temporary folder.
pub struct CaptureWriter {
    tmp: crate::output::PartialDir,
    manifest: Manifest,
    precision: Scalar,
}

impl CaptureWriter {
    /// Starts a capture of `width` x `height` images. Fails if `dir` exists and is not an
    /// empty folder.
    pub fn new(
        dir: &Path,
        width: usize,
        height: usize,
        precision: Scalar,
    ) -> Result<Self, CaptureError> {
        let tmp = crate::output::PartialDir::create(dir)?;
        Ok(Self {
            tmp,
            manifest: Manifest {
                format: FORMAT.into(),
                version: 1,
                width,
                height,
                images: Vec::new(),
            },
            precision,
        })
    }

    /// The file name the next image will get.
    pub fn next_file_name(&self) -> String {
        format!("img-{:05}.exr", self.manifest.images.len())
    }

    /// Adds an image (1 channel for mono, 3 for rgb).
    pub fn add(
        &mut self,
        kind: Kind,
        view: Direction,
        light: Direction,
        img: &Image,
    ) -> Result<(), CaptureError> {
        let file = self.next_file_name();
        self.add_named(&file, kind, view, light, img)
    }

    /// Adds an image under a given file name.
    pub(crate) fn add_named(
        &mut self,
        file: &str,
        kind: Kind,
        view: Direction,
        light: Direction,
        img: &Image,
    ) -> Result<(), CaptureError> {
        self.write_file(file, kind, img)?;
        self.push_entry(file, kind, view, light);
        Ok(())
    }

    /// Writes an image file without listing it yet (callable from several threads);
    /// [`CaptureWriter::push_entry`] lists it.
    pub fn write_file(&self, file: &str, kind: Kind, img: &Image) -> Result<(), CaptureError> {
        let dir = self.tmp.path();
        image::write_exr(&dir.join(file), img, kind.channel_names(), self.precision)?;
        Ok(())
    }

    /// Lists an image written by [`CaptureWriter::write_file`] in the manifest.
    pub fn push_entry(&mut self, file: &str, kind: Kind, view: Direction, light: Direction) {
        self.manifest.images.push(Entry {
            file: file.to_string(),
            kind,
            view,
            light,
            mask: None,
        });
    }

    /// Writes the manifest and moves the folder into place.
    pub fn finish(self) -> Result<PathBuf, CaptureError> {
        let mpath = self.tmp.path().join(MANIFEST);
        let io = |p: &Path| {
            let p = p.display().to_string();
            move |source| CaptureError::Io { path: p, source }
        };
        let json = serde_json::to_string_pretty(&self.manifest).expect("manifest serialises");
        std::fs::write(&mpath, json).map_err(io(self.tmp.target()))?;
        Ok(self.tmp.commit()?)
    }
}
