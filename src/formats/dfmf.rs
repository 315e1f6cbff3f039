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

use std::fs::File;
use std::io::{BufReader, Read, Write};
use std::path::Path;

use half::f16;
use thiserror::Error;

use crate::directions::{Direction, DirectionSet};

/// The signature every DFMF file starts with.
pub const SIGNATURE: &[u8; 9] = b"!DFMF08FC";

/// Byte length of the fixed part of the common header (size, version, texts, ppmm, rgb).
const FIXED_HEADER_BYTES: u64 = 4 + 4 + 3 * 80 + 4 + 12;

/// Most channels a file may declare (the readers support 3; spectral files have more).
pub const MAX_CHANNELS: u32 = 64;

/// Scalar type of a channel's factors.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scalar {
    /// IEEE 754 half (`scalar_size` 2).
    F16,
    /// f32 (`scalar_size` 4).
    F32,
    /// f64 (`scalar_size` 8).
    F64,
}

impl Scalar {
    /// The `scalar_size` byte.
    pub fn size(self) -> u8 {
        match self {
            Scalar::F16 => 2,
            Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    /// From the `scalar_size` byte.
    pub fn from_size(size: u8) -> Option<Self> {
        match size {
            2 => Some(Scalar::F16),
            4 => Some(Scalar::F32),
            8 => Some(Scalar::F64),
            _ => None,
        }
    }

    /// Rounds a value to this scalar type (as writing and reading it back would).
    pub fn round(self, x: f64) -> f64 {
        match self {
            Scalar::F16 => f16::from_f64(x).to_f64(),
            Scalar::F32 => x as f32 as f64,
            Scalar::F64 => x,
        }
    }
}

/// Errors reading or writing a DFMF file.
#[derive(Debug, Error)]
pub enum DfmfError {
    /// The file could not be opened, read or written.
    #[error("{path}: {source}")]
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
    /// The in-memory BTF is inconsistent and cannot be written.
    #[error("{path}: cannot write: {message}")]
    Inconsistent { path: String, message: String },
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
pub fn text80_str(t: &[u8; 80]) -> String {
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

impl Header {
    /// Number of channels the header declares.
    pub fn channel_count(&self) -> usize {
        if self.version > 3 {
            self.channel_names.len()
        } else {
            3
        }
    }

    /// Byte count of the common header as written (the `size` field).
    pub fn byte_size(&self) -> u64 {
        let mut n = FIXED_HEADER_BYTES;
        if self.version > 1 {
            n += 4;
        }
        if self.version > 2 {
            n += 4 + self.xml.len() as u64;
        }
        if self.version > 3 {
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
    /// View directions, `(theta, phi)` radians as stored (f32).
    pub views: Vec<[f32; 2]>,
    /// Light directions (the same list for every view).
    pub lights: Vec<[f32; 2]>,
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

/// f32 angle pairs of a direction set, as DFMF stores them.
pub fn angles_of(set: &DirectionSet) -> Vec<[f32; 2]> {
    set.as_slice()
        .iter()
        .map(|d| [d.theta as f32, d.phi as f32])
        .collect()
}

impl FactorizedBtf {
    /// Number of view-light pairs (matrix rows).
    pub fn rows(&self) -> usize {
        self.views.len() * self.lights.len()
    }

    /// Number of texels (matrix columns).
    pub fn texels(&self) -> usize {
        self.width * self.height
    }

    /// The view directions as a set.
    pub fn view_set(&self) -> DirectionSet {
        DirectionSet::new(
            self.views
                .iter()
                .map(|a| Direction::new(a[0] as f64, a[1] as f64))
                .collect(),
        )
    }

    /// The light directions as a set.
    pub fn light_set(&self) -> DirectionSet {
        DirectionSet::new(
            self.lights
                .iter()
                .map(|a| Direction::new(a[0] as f64, a[1] as f64))
                .collect(),
        )
    }

    /// The largest component count over the channels (the file's `components` field).
    pub fn max_components(&self) -> usize {
        self.channels
            .iter()
            .map(|c| c.components)
            .max()
            .unwrap_or(0)
    }

    /// Reads a DFMF file.
    pub fn read(path: &Path) -> Result<Self, DfmfError> {
        let p = path.display().to_string();
        let file = File::open(path).map_err(|source| DfmfError::Io {
            path: p.clone(),
            source,
        })?;
        let len = file
            .metadata()
            .map_err(|source| DfmfError::Io {
                path: p.clone(),
                source,
            })?
            .len();
        read_from(BufReader::with_capacity(1 << 20, file), len, &p)
    }

    /// Parses a DFMF file held in memory; `name` is used in errors.
    pub fn from_bytes(bytes: &[u8], name: &str) -> Result<Self, DfmfError> {
        read_from(bytes, bytes.len() as u64, name)
    }

    /// Checks that sizes agree with each other before writing.
    pub fn validate(&self, name: &str) -> Result<(), DfmfError> {
        self.validate_sizes(name, true)
    }

    fn validate_sizes(&self, name: &str, with_sxv: bool) -> Result<(), DfmfError> {
        let bad = |message: String| DfmfError::Inconsistent {
            path: name.to_string(),
            message,
        };
        let h = &self.header;
        if !(1..=4).contains(&h.version) {
            return Err(bad(format!("header version {} is not 1 to 4", h.version)));
        }
        if h.version > 3 && h.channel_names.len() != self.channels.len() {
            return Err(bad(format!(
                "{} channel names for {} channels",
                h.channel_names.len(),
                self.channels.len()
            )));
        }
        if h.version <= 3 && self.channels.len() != 3 {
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
                || ch.u.len() != self.rows() * c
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

    /// Writes the file atomically (temporary file, then rename).
    pub fn write(&self, path: &Path) -> Result<(), DfmfError> {
        let p = path.display().to_string();
        self.validate(&p)?;
        let io = |source| DfmfError::Io {
            path: p.clone(),
            source,
        };
        super::write_atomically(path, |w| self.write_to(w)).map_err(io)
    }

    /// Serialises into a writer (no validation; see [`FactorizedBtf::validate`]).
    pub fn write_to(&self, w: &mut impl Write) -> std::io::Result<()> {
        self.write_prefix(w)?;
        for ch in &self.channels {
            self.write_channel_head(w, ch)?;
            // Bottom-up texel rows in the file.
            let c = ch.components;
            if self.width * c == 0 {
                // No texels: a height read from a file may be up to u32::MAX.
                continue;
            }
            for y in (0..self.height).rev() {
                let start = y * self.width * c;
                write_scalars(w, ch.scalar, &ch.sxv[start..start + self.width * c])?;
            }
        }
        Ok(())
    }

    /// Bytes of everything before the first channel.
    fn write_prefix(&self, w: &mut impl Write) -> std::io::Result<()> {
        let h = &self.header;
        w.write_all(SIGNATURE)?;
        let rotations: &[[f32; 9]] = match &self.rotations {
            Some(r) => {
                w.write_all(b"R")?;
                r
            }
            None => &[],
        };
        w.write_all(&(h.byte_size() as u32).to_le_bytes())?;
        w.write_all(&h.version.to_le_bytes())?;
        w.write_all(&h.measurement_setup)?;
        w.write_all(&h.image_sensor)?;
        w.write_all(&h.light_source)?;
        w.write_all(&h.ppmm.to_le_bytes())?;
        for x in h.rgb_scale {
            w.write_all(&x.to_le_bytes())?;
        }
        if h.version > 1 {
            w.write_all(&(h.cosine_flag as u32).to_le_bytes())?;
        }
        if h.version > 2 {
            w.write_all(&(h.xml.len() as u32).to_le_bytes())?;
            w.write_all(&h.xml)?;
        }
        if h.version > 3 {
            w.write_all(&(h.channel_names.len() as u32).to_le_bytes())?;
            for name in &h.channel_names {
                w.write_all(&(name.len() as u32).to_le_bytes())?;
                w.write_all(name)?;
            }
        }
        w.write_all(&(self.views.len() as u32).to_le_bytes())?;
        for v in &self.views {
            w.write_all(&v[0].to_le_bytes())?;
            w.write_all(&v[1].to_le_bytes())?;
            w.write_all(&(self.lights.len() as u32).to_le_bytes())?;
            for l in &self.lights {
                w.write_all(&l[0].to_le_bytes())?;
                w.write_all(&l[1].to_le_bytes())?;
            }
        }
        w.write_all(&(self.width as u32).to_le_bytes())?;
        w.write_all(&(self.height as u32).to_le_bytes())?;
        if self.rotations.is_some() {
            w.write_all(&(rotations.len() as u32).to_le_bytes())?;
            for m in rotations {
                for x in m {
                    w.write_all(&x.to_le_bytes())?;
                }
            }
        }
        w.write_all(&(self.max_components() as u32).to_le_bytes())?;
        w.write_all(&self.color_model.to_le_bytes())?;
        for x in self.color_mean.iter().chain(&self.color_transform) {
            w.write_all(&x.to_le_bytes())?;
        }
        Ok(())
    }

    /// A channel's bytes before its `SxV`: scalar size, counts, singular values, `U`.
    fn write_channel_head(&self, w: &mut impl Write, ch: &Channel) -> std::io::Result<()> {
        w.write_all(&[ch.scalar.size()])?;
        w.write_all(&(ch.components as u32).to_le_bytes())?;
        w.write_all(&(self.rows() as u32).to_le_bytes())?;
        w.write_all(&(self.texels() as u32).to_le_bytes())?;
        write_scalars(w, ch.scalar, &ch.sigma)?;
        write_scalars(w, ch.scalar, &ch.u)
    }

    /// Decodes channel values at one view-light pair into `out` (texels x channels,
    /// image order), before any color transform.
    pub fn channel_values(&self, view: usize, light: usize) -> Vec<[f64; 3]> {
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

fn write_scalars(w: &mut impl Write, scalar: Scalar, xs: &[f64]) -> std::io::Result<()> {
    let mut buf = Vec::with_capacity(xs.len().min(1 << 16) * scalar.size() as usize);
    for chunk in xs.chunks(1 << 16) {
        buf.clear();
        match scalar {
            Scalar::F16 => {
                for &x in chunk {
                    buf.extend_from_slice(&f16::from_f64(x).to_le_bytes());
                }
            }
            Scalar::F32 => {
                for &x in chunk {
                    buf.extend_from_slice(&(x as f32).to_le_bytes());
                }
            }
            Scalar::F64 => {
                for &x in chunk {
                    buf.extend_from_slice(&x.to_le_bytes());
                }
            }
        }
        w.write_all(&buf)?;
    }
    Ok(())
}

/// A reader that knows how many bytes are left and where it is.
struct Cursor<'a, R: Read> {
    r: R,
    offset: u64,
    len: u64,
    path: &'a str,
}

impl<R: Read> Cursor<'_, R> {
    fn remaining(&self) -> u64 {
        self.len.saturating_sub(self.offset)
    }

    /// Fails unless `needed` bytes are left for `field`.
    fn need(&self, field: &'static str, needed: u64) -> Result<(), DfmfError> {
        if needed > self.remaining() {
            return Err(DfmfError::Truncated {
                path: self.path.to_string(),
                field,
                offset: self.offset,
                needed,
                available: self.remaining(),
            });
        }
        Ok(())
    }

    fn bytes(&mut self, field: &'static str, n: usize) -> Result<Vec<u8>, DfmfError> {
        self.need(field, n as u64)?;
        let mut buf = vec![0u8; n];
        self.fill(field, &mut buf)?;
        Ok(buf)
    }

    fn fill(&mut self, field: &'static str, buf: &mut [u8]) -> Result<(), DfmfError> {
        self.need(field, buf.len() as u64)?;
        self.r.read_exact(buf).map_err(|e| {
            if e.kind() == std::io::ErrorKind::UnexpectedEof {
                DfmfError::Truncated {
                    path: self.path.to_string(),
                    field,
                    offset: self.offset,
                    needed: buf.len() as u64,
                    available: 0,
                }
            } else {
                DfmfError::Io {
                    path: self.path.to_string(),
                    source: e,
                }
            }
        })?;
        self.offset += buf.len() as u64;
        Ok(())
    }

    fn u8(&mut self, field: &'static str) -> Result<u8, DfmfError> {
        let mut b = [0u8; 1];
        self.fill(field, &mut b)?;
        Ok(b[0])
    }

    fn u32(&mut self, field: &'static str) -> Result<u32, DfmfError> {
        let mut b = [0u8; 4];
        self.fill(field, &mut b)?;
        Ok(u32::from_le_bytes(b))
    }

    fn f32(&mut self, field: &'static str) -> Result<f32, DfmfError> {
        let mut b = [0u8; 4];
        self.fill(field, &mut b)?;
        Ok(f32::from_le_bytes(b))
    }

    fn text80(&mut self, field: &'static str) -> Result<[u8; 80], DfmfError> {
        let mut b = [0u8; 80];
        self.fill(field, &mut b)?;
        Ok(b)
    }

    fn invalid(&self, field: &'static str, offset: u64, message: String) -> DfmfError {
        DfmfError::Invalid {
            path: self.path.to_string(),
            field,
            offset,
            message,
        }
    }

    /// Reads `count` scalars after checking they fit in the file.
    fn scalars(
        &mut self,
        field: &'static str,
        scalar: Scalar,
        count: u64,
    ) -> Result<Vec<f64>, DfmfError> {
        let size = scalar.size() as u64;
        let bytes = count.saturating_mul(size);
        self.need(field, bytes)?;
        let mut out = Vec::with_capacity(count as usize);
        let mut buf = vec![0u8; (1usize << 16) * size as usize];
        let mut left = count as usize;
        while left > 0 {
            let n = left.min(1 << 16);
            let b = &mut buf[..n * size as usize];
            self.fill(field, b)?;
            match scalar {
                Scalar::F16 => out.extend(
                    b.chunks_exact(2)
                        .map(|c| f16::from_le_bytes([c[0], c[1]]).to_f64()),
                ),
                Scalar::F32 => out.extend(
                    b.chunks_exact(4)
                        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64),
                ),
                Scalar::F64 => out.extend(
                    b.chunks_exact(8)
                        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes"))),
                ),
            }
            left -= n;
        }
        Ok(out)
    }
}

fn read_from<R: Read>(r: R, len: u64, path: &str) -> Result<FactorizedBtf, DfmfError> {
    let mut cur = Cursor {
        r,
        offset: 0,
        len,
        path,
    };
    let sig_len = (SIGNATURE.len() as u64).min(len) as usize;
    let mut sig = vec![0u8; sig_len];
    cur.fill("signature", &mut sig)?;
    if sig != SIGNATURE {
        return Err(DfmfError::Signature {
            path: path.to_string(),
            found: String::from_utf8_lossy(&sig).into_owned(),
        });
    }
    // `R` or the first byte of the header size.
    let header_start;
    let mut first = [0u8; 4];
    let rotations_present;
    let b = cur.u8("signature suffix or header size")?;
    if b == b'R' {
        rotations_present = true;
        header_start = cur.offset;
        cur.fill("header size", &mut first)?;
    } else {
        rotations_present = false;
        header_start = cur.offset - 1;
        first[0] = b;
        cur.fill("header size", &mut first[1..])?;
    }
    let size = u32::from_le_bytes(first) as u64;
    let version_at = cur.offset;
    let version = cur.u32("header version")?;
    if !(1..=4).contains(&version) {
        return Err(cur.invalid(
            "header version",
            version_at,
            format!("version {version} is not 1 to 4"),
        ));
    }
    let measurement_setup = cur.text80("measurement setup text")?;
    let image_sensor = cur.text80("image sensor text")?;
    let light_source = cur.text80("light source text")?;
    let ppmm = cur.f32("ppmm")?;
    let rgb_scale = [
        cur.f32("rgb scale")?,
        cur.f32("rgb scale")?,
        cur.f32("rgb scale")?,
    ];
    let cosine_flag = if version > 1 {
        let at = cur.offset;
        match cur.u32("cosine flag")? {
            0 => false,
            1 => true,
            v => return Err(cur.invalid("cosine flag", at, format!("{v} is not 0 or 1"))),
        }
    } else {
        false
    };
    let xml = if version > 2 {
        let n = cur.u32("xml length")?;
        cur.bytes("xml", n as usize)?
    } else {
        Vec::new()
    };
    let mut channel_names = Vec::new();
    if version > 3 {
        let at = cur.offset;
        let n = cur.u32("channel count")?;
        if n == 0 || n > MAX_CHANNELS {
            return Err(cur.invalid(
                "channel count",
                at,
                format!("{n} channels (1 to {MAX_CHANNELS} allowed)"),
            ));
        }
        for _ in 0..n {
            let len = cur.u32("channel name length")?;
            channel_names.push(cur.bytes("channel name", len as usize)?);
        }
    }
    let read = cur.offset - header_start;
    if read != size {
        return Err(cur.invalid(
            "header size",
            header_start,
            format!("header declares {size} bytes but its fields take {read}"),
        ));
    }
    let header = Header {
        version,
        measurement_setup,
        image_sensor,
        light_source,
        ppmm,
        rgb_scale,
        cosine_flag,
        xml,
        channel_names,
    };
    let channel_count = header.channel_count();

    let at = cur.offset;
    let view_count = cur.u32("view count")? as u64;
    // Each view takes at least 12 bytes.
    if view_count == 0 {
        return Err(cur.invalid("view count", at, "no views".into()));
    }
    cur.need("views", view_count * 12)?;
    let mut views = Vec::with_capacity(view_count as usize);
    let mut lights: Vec<[f32; 2]> = Vec::new();
    for vi in 0..view_count {
        let theta = cur.f32("view theta")?;
        let phi = cur.f32("view phi")?;
        views.push([theta, phi]);
        let at = cur.offset;
        let n = cur.u32("light count")? as u64;
        if n == 0 {
            return Err(cur.invalid("light count", at, format!("view {vi} has no lights")));
        }
        if vi > 0 && n != lights.len() as u64 {
            return Err(cur.invalid(
                "light count",
                at,
                format!(
                    "view {vi} has {n} lights, view 0 has {} (all views must share one light list)",
                    lights.len()
                ),
            ));
        }
        cur.need("light directions", n * 8)?;
        if vi == 0 {
            lights.reserve(n as usize);
            for _ in 0..n {
                lights.push([cur.f32("light theta")?, cur.f32("light phi")?]);
            }
        } else {
            // Readers take the first view's list; later lists are read past.
            for _ in 0..n * 2 {
                cur.f32("light direction")?;
            }
        }
    }
    for (what, list) in [("view direction", &views), ("light direction", &lights)] {
        if let Some(i) = list
            .iter()
            .position(|a| !a[0].is_finite() || !a[1].is_finite())
        {
            return Err(cur.invalid(what, at, format!("entry {i} is not finite")));
        }
    }
    let width = cur.u32("width")? as u64;
    let height = cur.u32("height")? as u64;
    let rotations = if rotations_present {
        let at = cur.offset;
        let n = cur.u32("rotation count")? as u64;
        cur.need("rotations", n * 36).map_err(|_| {
            cur.invalid(
                "rotation count",
                at,
                format!("{n} rotation matrices do not fit in the file"),
            )
        })?;
        let mut r = Vec::with_capacity(n as usize);
        for _ in 0..n {
            let mut m = [0f32; 9];
            for x in &mut m {
                *x = cur.f32("rotation matrix")?;
            }
            r.push(m);
        }
        Some(r)
    } else {
        None
    };
    let components_at = cur.offset;
    let components = cur.u32("components")? as u64;
    let color_model = cur.u32("color model")?;
    let mut color_mean = [0f32; 3];
    for x in &mut color_mean {
        *x = cur.f32("color mean")?;
    }
    let mut color_transform = [0f32; 9];
    for x in &mut color_transform {
        *x = cur.f32("color transform")?;
    }

    let rows = view_count * lights.len() as u64;
    let texels = width * height;
    let mut channels = Vec::with_capacity(channel_count);
    let mut max_c = 0;
    for ci in 0..channel_count {
        let at = cur.offset;
        let size = cur.u8("scalar size")?;
        let scalar = Scalar::from_size(size).ok_or_else(|| {
            cur.invalid(
                "scalar size",
                at,
                format!("channel {ci}: scalar size {size} is not 2, 4 or 8"),
            )
        })?;
        let at = cur.offset;
        let c = cur.u32("channel components")? as u64;
        if c == 0 {
            return Err(cur.invalid(
                "channel components",
                at,
                format!("channel {ci} has 0 components"),
            ));
        }
        let at_rows = cur.offset;
        let n_rows = cur.u32("rows")? as u64;
        if n_rows != rows {
            return Err(cur.invalid(
                "rows",
                at_rows,
                format!("channel {ci}: {n_rows} rows, expected views x lights = {rows}"),
            ));
        }
        let at_cols = cur.offset;
        let n_cols = cur.u32("cols")? as u64;
        if n_cols != texels {
            return Err(cur.invalid(
                "cols",
                at_cols,
                format!("channel {ci}: {n_cols} columns, expected width x height = {texels}"),
            ));
        }
        // Everything this channel needs must be in the file before anything is allocated.
        let total = c
            .checked_mul(1 + rows + texels)
            .and_then(|n| n.checked_mul(scalar.size() as u64));
        match total {
            Some(t) if t <= cur.remaining() => {}
            Some(t) => {
                return Err(DfmfError::Truncated {
                    path: path.to_string(),
                    field: "channel factors (C x (1 + rows + texels) scalars)",
                    offset: at,
                    needed: t,
                    available: cur.remaining(),
                })
            }
            None => {
                return Err(cur.invalid(
                    "channel components",
                    at,
                    format!(
                        "channel {ci}: {c} components x ({rows} rows + {texels} texels) overflow"
                    ),
                ))
            }
        }
        let sigma = cur.scalars("singular values", scalar, c)?;
        let u = cur.scalars("U", scalar, rows * c)?;
        let mut sxv_file = cur.scalars("SxV", scalar, texels * c)?;
        // Flip bottom-up file rows into image order, in place.
        let row_len = (width * c) as usize;
        // A zero-width file may declare any height (texels = 0): nothing to flip, and
        // looping over u32::MAX / 2 empty rows would take a minute.
        let h = if row_len == 0 { 0 } else { height as usize };
        for y in 0..h / 2 {
            let (top, bottom) = sxv_file.split_at_mut((h - 1 - y) * row_len);
            top[y * row_len..(y + 1) * row_len].swap_with_slice(&mut bottom[..row_len]);
        }
        max_c = max_c.max(c);
        channels.push(Channel {
            scalar,
            components: c as usize,
            sigma,
            u,
            sxv: sxv_file,
        });
    }
    if components != max_c {
        return Err(cur.invalid(
            "components",
            components_at,
            format!("declares {components} components, the channels have at most {max_c}"),
        ));
    }
    if cur.remaining() > 0 {
        return Err(DfmfError::TrailingBytes {
            path: path.to_string(),
            offset: cur.offset,
            count: cur.remaining(),
        });
    }
    Ok(FactorizedBtf {
        header,
        rotations,
        views,
        lights,
        width: width as usize,
        height: height as usize,
        color_model,
        color_mean,
        color_transform,
        channels,
    })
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
            views: angles_of(views),
            lights: angles_of(lights),
            width,
            height,
            color_model: crate::color::COLOR_MODEL_LOG_YUV,
            color_mean: [0.0; 3],
            color_transform: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            channels,
        }
    }
}

/// Writes a DFMF file whose `SxV` factors arrive in pieces (ranges of texels, any order),
/// so a reconstruction streams its coefficients to disk instead of holding them. The
/// layout is fixed up front; pieces go to their offsets (texel rows bottom-up). The file is
/// a temporary beside the target until [`StreamWriter::finish`], which checks that every
/// texel of every channel was written.
pub struct StreamWriter {
    file: tempfile::NamedTempFile,
    target: std::path::PathBuf,
    width: usize,
    height: usize,
    /// Per channel: scalar, components, offset of `SxV`, texels written.
    channels: Vec<(Scalar, usize, u64, usize)>,
}

impl StreamWriter {
    /// Lays out the file of `skeleton`, whose channels' `sxv` may be empty (they are
    /// ignored): everything but the `SxV` factors is written now.
    pub fn create(path: &Path, skeleton: &FactorizedBtf) -> Result<Self, DfmfError> {
        use std::io::{Seek, SeekFrom};
        let p = path.display().to_string();
        skeleton.validate_sizes(&p, false)?;
        let io = |source| DfmfError::Io {
            path: p.clone(),
            source,
        };
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        let mut file = tempfile::Builder::new()
            .prefix(".btfgpu-partial-")
            .tempfile_in(dir)
            .map_err(io)?;
        let mut offset;
        let mut channels = Vec::with_capacity(skeleton.channels.len());
        {
            let mut w = std::io::BufWriter::new(file.as_file_mut());
            let mut head = Vec::new();
            skeleton.write_prefix(&mut head).map_err(io)?;
            w.write_all(&head).map_err(io)?;
            offset = head.len() as u64;
            for ch in &skeleton.channels {
                let mut head = Vec::new();
                skeleton.write_channel_head(&mut head, ch).map_err(io)?;
                w.seek(SeekFrom::Start(offset)).map_err(io)?;
                w.write_all(&head).map_err(io)?;
                offset += head.len() as u64;
                channels.push((ch.scalar, ch.components, offset, 0));
                offset += (skeleton.texels() * ch.components * ch.scalar.size() as usize) as u64;
            }
            w.flush().map_err(io)?;
        }
        file.as_file().set_len(offset).map_err(io)?;
        Ok(Self {
            file,
            target: path.to_path_buf(),
            width: skeleton.width,
            height: skeleton.height,
            channels,
        })
    }

    /// Writes the `SxV` rows of texels `t0..t0 + n` (image order) of a channel: `values`
    /// holds n x C, texel-major. Each texel must be written once.
    pub fn write_texels(
        &mut self,
        channel: usize,
        t0: usize,
        values: &[f32],
    ) -> Result<(), DfmfError> {
        use std::io::{Seek, SeekFrom};
        let (scalar, c, base, _) = self.channels[channel];
        assert_eq!(values.len() % c.max(1), 0, "whole texels");
        let n = values.len() / c.max(1);
        assert!(t0 + n <= self.width * self.height, "texels in range");
        let io = |source| DfmfError::Io {
            path: self.target.display().to_string(),
            source,
        };
        let size = scalar.size() as u64;
        let mut t = t0;
        let mut buf = Vec::new();
        while t < t0 + n {
            // A run of texels within one image row is contiguous in the file.
            let (y, x) = (t / self.width, t % self.width);
            let run = (self.width - x).min(t0 + n - t);
            let file_texel = ((self.height - 1 - y) * self.width + x) as u64;
            buf.clear();
            let vals: Vec<f64> = values[(t - t0) * c..(t - t0 + run) * c]
                .iter()
                .map(|&v| v as f64)
                .collect();
            write_scalars(&mut buf, scalar, &vals).map_err(io)?;
            let f = self.file.as_file_mut();
            f.seek(SeekFrom::Start(base + file_texel * c as u64 * size))
                .map_err(io)?;
            f.write_all(&buf).map_err(io)?;
            t += run;
        }
        self.channels[channel].3 += n;
        Ok(())
    }

    /// Checks completeness, then moves the file into place.
    pub fn finish(self) -> Result<(), DfmfError> {
        let p = self.target.display().to_string();
        let texels = self.width * self.height;
        for (i, ch) in self.channels.iter().enumerate() {
            if ch.3 != texels {
                return Err(DfmfError::Inconsistent {
                    path: p,
                    message: format!("channel {i}: {} of {texels} texels written", ch.3),
                });
            }
        }
        let io = |source| DfmfError::Io {
            path: p.clone(),
            source,
        };
        self.file.as_file().sync_all().map_err(io)?;
        self.file.persist(&self.target).map_err(|e| io(e.error))?;
        Ok(())
    }
}
