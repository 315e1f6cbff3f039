//! The Bonn DFMF `.btf` format (decorrelated full matrix factorization), as read by the
//! public readers (the C++ reader vendored by `btf-extractor`, `btflib`, `pysmtb`).
//!
//! All values little-endian. Layout:
//!
//! | bytes | field |
//! |---|---|
//! | 9 | signature `!DFMF08FC` |
//! | 0 or 1 | `R`: rotation matrices follow the texture size |
//! | 4 | `u32 size`: byte count of the common header, this field included |
//! | 4 | `u32 version` (1 to 4) |
//! | 3 x 80 | text: measurement setup, image sensor, light source (NUL padded) |
//! | 4 + 12 | `f32 ppmm`, `f32[3] rgb scale` |
//! | 4 | version > 1: `u32 cosine_flag` (data multiplied by the light's cosine) |
//! | 4 + n | version > 2: `u32 len`, XML bytes |
//! | 4 + .. | version > 3: `u32 channel_count`, per channel `u32 len` + name bytes (else 3 channels) |
//! | 4 | `u32 view_count` |
//! | per view | `f32 theta, f32 phi` (radians), `u32 light_count`, `light_count` x `f32 theta, f32 phi` |
//! | 8 | `u32 width, u32 height` |
//! | with `R` | `u32 n`, n x `f32[9]` rotation matrices |
//! | 4 + 4 | `u32 components` (the largest per channel), `u32 color_model` |
//! | 12 + 36 | `f32[3] color_mean`, `f32[9] color_transform` |
//! | per channel | `u8 scalar_size` (2, 4, 8), `u32 C`, `u32 rows`, `u32 cols`, `C` singular values, `U` rows x C row-major, `SxV` cols x C row-major |
//!
//! The file ends exactly there. The value of a channel at (row, texel) is
//! `sum_k U[row, k] * SxV[texel, k]`, with `row = view * light_count + light`. Texel rows
//! are stored bottom-up: the readers flip them on load, and so does this module, so
//! [`FactorizedBtf`] holds texels in image order (row 0 at the top).
//!
//! Readers take the light list of the first view and require the same count for every
//! view; this one does too. The readers disagree on the size of a rotation matrix (9 or 3
//! floats); this reader takes 9 (as the C++ reader does), and the writer always writes the
//! `R` signature with zero rotations, which every reader accepts.
//!
//! The reader checks every count against the bytes left in the file before it allocates,
//! and every error names the field and its byte offset.

mod read;
mod stream;
mod write;

pub use stream::StreamWriter;

use thiserror::Error;

use crate::directions::{Direction, DirectionSet};

/// The signature every DFMF file starts with.
pub(crate) const SIGNATURE: &[u8; 9] = b"!DFMF08FC";

/// Byte length of the fixed part of the common header (size, version, texts, ppmm, rgb).
const FIXED_HEADER_BYTES: u64 = 4 + 4 + 3 * 80 + 4 + 12;

use super::Scalar;

/// Errors reading or writing a DFMF file.
#[derive(Debug, Error)]
pub enum DfmfError {
    /// The file could not be opened, read or written.
    #[error("{path}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// The file is not a DFMF file.
    #[error("{path}: not a DFMF file: signature {found:?} at offset 0, expected \"!DFMF08FC\"")]
    Signature { path: String, found: String },
    /// The file ends inside a field.
    #[error("{path}: truncated: field '{field}' at byte offset {offset} needs {needed} bytes, {available} left")]
    Truncated {
        path: String,
        field: &'static str,
        offset: u64,
        needed: u64,
        available: u64,
    },
    /// A field holds a value the format does not allow.
    #[error("{path}: invalid field '{field}' at byte offset {offset}: {message}")]
    Invalid {
        path: String,
        field: &'static str,
        offset: u64,
        message: String,
    },
    /// Bytes follow the last channel.
    #[error("{path}: {count} trailing bytes after the last channel, at byte offset {offset}")]
    TrailingBytes {
        path: String,
        offset: u64,
        count: u64,
    },
    /// A factor is NaN or infinite.
    #[error("{path}: channel {channel}: {factor} at {at} is {value} (byte offset {offset}); factors must be finite")]
    NonFinite {
        path: String,
        channel: usize,
        factor: &'static str,
        at: String,
        value: f64,
        offset: u64,
    },
    /// The in-memory BTF is inconsistent and cannot be written.
    #[error("{path}: cannot write: {message}")]
    Inconsistent { path: String, message: String },
    /// The output path is refused, or writing it failed.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
}

/// The common header of a DFMF file.
#[derive(Clone, Debug, PartialEq)]
pub struct Header {
    /// Header version, 1 to 4.
    pub version: u32,
    /// Measurement setup text (80 bytes, NUL padded).
    pub measurement_setup: [u8; 80],
    /// Image sensor text.
    pub image_sensor: [u8; 80],
    /// Light source text.
    pub light_source: [u8; 80],
    /// Pixels per millimetre.
    pub ppmm: f32,
    /// Per-channel RGB scale.
    pub rgb_scale: [f32; 3],
    /// Data multiplied by the light's cosine (version > 1; false before).
    pub cosine_flag: bool,
    /// XML string (version > 2; empty before).
    pub xml: Vec<u8>,
    /// Channel names (version > 3). Empty for versions before 4, which have 3 channels.
    pub channel_names: Vec<Vec<u8>>,
}

/// Makes an 80-byte NUL-padded text field; longer text is cut.
pub fn text80(s: &str) -> [u8; 80] {
    let mut out = [0u8; 80];
    let b = s.as_bytes();
    let n = b.len().min(79);
    out[..n].copy_from_slice(&b[..n]);
    out
}

/// The text of an 80-byte field up to its first NUL (lossy UTF-8).
pub(crate) fn text80_str(t: &[u8; 80]) -> String {
    let end = t.iter().position(|&c| c == 0).unwrap_or(80);
    String::from_utf8_lossy(&t[..end]).into_owned()
}

impl Default for Header {
    fn default() -> Self {
        Self {
            version: 4,
            measurement_setup: text80("btfgpu"),
            image_sensor: text80(""),
            light_source: text80(""),
            ppmm: 0.0,
            rgb_scale: [1.0; 3],
            cosine_flag: false,
            xml: Vec::new(),
            channel_names: vec![b"Y".to_vec(), b"U".to_vec(), b"V".to_vec()],
        }
    }
}

/// The optional fields of a common header version: the one place these rules are written
/// (reader, writer, size and checks all ask here).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct VersionFields {
    /// `u32 cosine_flag` (version > 1).
    pub cosine_flag: bool,
    /// `u32 len` + XML bytes (version > 2).
    pub xml: bool,
    /// `u32 channel_count` + names (version > 3); before that, 3 channels.
    pub channel_names: bool,
}

impl VersionFields {
    /// The fields of `version`.
    pub fn of(version: u32) -> Self {
        Self {
            cosine_flag: version > 1,
            xml: version > 2,
            channel_names: version > 3,
        }
    }
}

impl Header {
    /// The optional fields this header's version has.
    pub fn fields(&self) -> VersionFields {
        VersionFields::of(self.version)
    }

    /// Number of channels the header declares.
    pub fn channel_count(&self) -> usize {
        if self.fields().channel_names {
            self.channel_names.len()
        } else {
            3
        }
    }

    /// Byte count of the common header as written (the `size` field).
    pub fn byte_size(&self) -> u64 {
        let mut n = FIXED_HEADER_BYTES;
        if self.fields().cosine_flag {
            n += 4;
        }
        if self.fields().xml {
            n += 4 + self.xml.len() as u64;
        }
        if self.fields().channel_names {
            n += 4 + self
                .channel_names
                .iter()
                .map(|c| 4 + c.len() as u64)
                .sum::<u64>();
        }
        n
    }
}

/// One channel's factors: value(row, texel) = `sum_k u[row * c + k] * sxv[texel * c + k]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Channel {
    /// How the factors are stored in the file.
    pub scalar: Scalar,
    /// This channel's component count `C`.
    pub components: usize,
    /// The `C` singular values (the readers do not use them).
    pub sigma: Vec<f64>,
    /// Left factor, rows x C, row-major.
    pub u: Vec<f64>,
    /// Right factor (singular values folded in), texels x C, row-major, texels in image
    /// order (row 0 at the top).
    pub sxv: Vec<f64>,
}

impl Channel {
    /// Value at (row, texel).
    pub fn value(&self, row: usize, texel: usize) -> f64 {
        let c = self.components;
        let u = &self.u[row * c..(row + 1) * c];
        let v = &self.sxv[texel * c..(texel + 1) * c];
        u.iter().zip(v).map(|(a, b)| a * b).sum()
    }
}

/// A BTF stored as per-channel low-rank factors: the content of a DFMF file.
#[derive(Clone, Debug, PartialEq)]
pub struct FactorizedBtf {
    /// The common header.
    pub header: Header,
    /// Rotation matrices (`None`: signature without `R`; writers always write `R`).
    pub rotations: Option<Vec<[f32; 9]>>,
    /// View directions (stored as f32 radians: values are f32-exact).
    pub views: DirectionSet,
    /// Light directions (the same list for every view).
    pub lights: DirectionSet,
    /// Texels per row.
    pub width: usize,
    /// Texel rows.
    pub height: usize,
    /// Color model (11: log Y, U/Y, V/Y; 0: plain channels).
    pub color_model: u32,
    /// Color mean (unused for model 11).
    pub color_mean: [f32; 3],
    /// Color transform (unused for model 11).
    pub color_transform: [f32; 9],
    /// The channels, in order.
    pub channels: Vec<Channel>,
}

/// A direction set rounded to what DFMF stores (f32 radians), so a BTF built in memory
/// equals itself written and read back.
pub fn stored(set: &DirectionSet) -> DirectionSet {
    DirectionSet::new(
        set.as_slice()
            .iter()
            .map(|d| Direction::new(d.theta as f32 as f64, d.phi as f32 as f64))
            .collect(),
    )
}

impl FactorizedBtf {
    /// Channel names: the header's (version 4), else `R`, `G`, `B`.
    pub fn channel_names(&self) -> Vec<String> {
        if self.header.fields().channel_names {
            self.header
                .channel_names
                .iter()
                .map(|n| String::from_utf8_lossy(n).into_owned())
                .collect()
        } else {
            ["R", "G", "B"].iter().map(|s| s.to_string()).collect()
        }
    }

    /// Number of view-light pairs (matrix rows).
    pub fn rows(&self) -> usize {
        self.views.len() * self.lights.len()
    }

    /// Number of texels (matrix columns).
    pub fn texels(&self) -> usize {
        self.width * self.height
    }

    /// The largest component count over the channels (the file's `components` field).
    pub(crate) fn max_components(&self) -> usize {
        self.channels
            .iter()
            .map(|c| c.components)
            .max()
            .unwrap_or(0)
    }

    /// Checks that sizes agree with each other before writing.
    pub fn validate(&self, name: &str) -> Result<(), DfmfError> {
        self.validate_sizes(name, true, true)
    }

    pub(super) fn validate_sizes(
        &self,
        name: &str,
        with_sxv: bool,
        with_u: bool,
    ) -> Result<(), DfmfError> {
        let bad = |message: String| DfmfError::Inconsistent {
            path: name.to_string(),
            message,
        };
        let h = &self.header;
        if !(1..=4).contains(&h.version) {
            return Err(bad(format!("header version {} is not 1 to 4", h.version)));
        }
        if h.fields().channel_names && h.channel_names.len() != self.channels.len() {
            return Err(bad(format!(
                "{} channel names for {} channels",
                h.channel_names.len(),
                self.channels.len()
            )));
        }
        if !h.fields().channel_names && self.channels.len() != 3 {
            return Err(bad(format!(
                "header version {} implies 3 channels, have {}",
                h.version,
                self.channels.len()
            )));
        }
        if self.views.is_empty() || self.lights.is_empty() {
            return Err(bad("no views or no lights".into()));
        }
        for (i, ch) in self.channels.iter().enumerate() {
            let c = ch.components;
            if ch.sigma.len() != c
                || (with_u && ch.u.len() != self.rows() * c)
                || (with_sxv && ch.sxv.len() != self.texels() * c)
            {
                return Err(bad(format!(
                    "channel {i}: factor sizes (sigma {}, U {}, SxV {}) do not match C={c}, rows={}, texels={}",
                    ch.sigma.len(),
                    ch.u.len(),
                    ch.sxv.len(),
                    self.rows(),
                    self.texels()
                )));
            }
        }
        for (what, n) in [
            ("views", self.views.len()),
            ("lights", self.lights.len()),
            ("width", self.width),
            ("height", self.height),
            ("rows", self.rows()),
            ("texels", self.texels()),
        ] {
            if n > u32::MAX as usize {
                return Err(bad(format!("{what} = {n} does not fit the u32 field")));
            }
        }
        Ok(())
    }

    /// Decodes channel values at one view-light pair into `out` (texels x channels,
    /// image order), before any color transform.
    pub(crate) fn channel_values(&self, view: usize, light: usize) -> Vec<[f64; 3]> {
        let row = view * self.lights.len() + light;
        (0..self.texels())
            .map(|t| {
                let mut v = [0.0; 3];
                for (k, ch) in self.channels.iter().take(3).enumerate() {
                    v[k] = ch.value(row, t);
                }
                v
            })
            .collect()
    }
}

impl FactorizedBtf {
    /// A color model 11 BTF with btfgpu's default header (version 4, channels `Y`, `U`,
    /// `V`, the `R` signature with no rotations) from factor channels.
    pub fn model11(
        views: &DirectionSet,
        lights: &DirectionSet,
        width: usize,
        height: usize,
        channels: Vec<Channel>,
    ) -> Self {
        Self {
            header: Header::default(),
            rotations: Some(Vec::new()),
            views: stored(views),
            lights: stored(lights),
            width,
            height,
            color_model: crate::color::COLOR_MODEL_LOG_YUV,
            color_mean: [0.0; 3],
            color_transform: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            channels,
        }
    }
}
