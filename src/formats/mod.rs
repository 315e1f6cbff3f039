//! File formats: the Bonn DFMF `.btf` container ([`dfmf`]) and its CPU decode
//! ([`decode`]), the image files of
//! captures and renders ([`image`]: EXR in, EXR and PNG out), and [`sniff`], which tells
//! a `.btf`, a basis file and a capture folder apart.
//!
//! Every writer here goes through [`crate::output`]: the bytes land in a temporary file
//! beside the target, which is renamed over it only once everything was written, so a
//! failed command never leaves half a file behind.

pub mod decode;
pub mod dfmf;
pub mod image;

use std::io::Read;

use half::f16;
use std::path::Path;

/// The scalar precision of stored values, one name for every format: a DFMF channel's
/// factors (`scalar_size` 2, 4 or 8) and EXR samples (half or float; EXR has no f64,
/// which is written as float). Also the command line's `--precision` (f16 or f32).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum Scalar {
    /// IEEE 754 half (`scalar_size` 2).
    F16,
    /// f32 (`scalar_size` 4).
    F32,
    /// f64 (`scalar_size` 8; read, and written by the library, but not offered by
    /// `--precision`: the GPU path computes in f32).
    #[cfg_attr(feature = "cli", value(skip))]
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
    pub(crate) fn from_size(size: u8) -> Option<Self> {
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

/// What a path holds, from its first bytes (or its being a folder).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FileKind {
    /// A DFMF `.btf` (signature `!DFMF`).
    Dfmf,
    /// A safetensors file (a btfgpu basis): an 8-byte header length, then `{`.
    Safetensors,
    /// A folder (a capture).
    Folder,
    /// A JSON document (starts with `{` or `[`).
    Json,
    /// Anything else.
    Unknown,
}

/// Tells what `path` holds from its first bytes; errors name the path.
pub fn sniff(path: &Path) -> Result<FileKind, crate::output::OutputError> {
    let io = |e: std::io::Error| crate::output::OutputError::Io {
        path: path.display().to_string(),
        message: crate::output::io_message(&e),
    };
    let meta = std::fs::metadata(path).map_err(io)?;
    if meta.is_dir() {
        return Ok(FileKind::Folder);
    }
    let mut head = [0u8; 16];
    let mut f = std::fs::File::open(path).map_err(io)?;
    let mut n = 0;
    while n < head.len() {
        match f.read(&mut head[n..]).map_err(io)? {
            0 => break,
            k => n += k,
        }
    }
    let head = &head[..n];
    // A `.btf` that lost its signature is still reported as a DFMF file, so the reader
    // says what is wrong with it.
    let btf_name = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("btf"));
    if head.starts_with(b"!DFMF") || (btf_name && !(n >= 9 && head[8] == b'{')) {
        return Ok(FileKind::Dfmf);
    }
    if n >= 9 && head[8] == b'{' {
        return Ok(FileKind::Safetensors);
    }
    match head.iter().find(|b| !b.is_ascii_whitespace()) {
        Some(b'{') | Some(b'[') => Ok(FileKind::Json),
        _ => Ok(FileKind::Unknown),
    }
}
