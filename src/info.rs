//! What a file holds, as summaries that print as text ([`std::fmt::Display`]) and as JSON
//! ([`serde::Serialize`]): a DFMF `.btf` ([`BtfSummary`]), a class basis
//! ([`BasisSummary`]) or a capture folder ([`CaptureSummary`]). [`describe`] tells them
//! apart by content ([`crate::formats::sniff`]), not by name.

use std::fmt;
use std::path::Path;

use serde::Serialize;
use thiserror::Error;

use crate::basis::{Basis, BasisError, BASIS_FORMAT, BASIS_VERSION, CHANNEL_NAMES};
use crate::capture::{Capture, CaptureError, DenseLayout, Kind};
use crate::formats::dfmf::{text80_str, DfmfError, FactorizedBtf};
use crate::formats::{sniff, FileKind};
use crate::output::OutputError;

/// Errors describing a file.
#[derive(Debug, Error)]
pub enum InfoError {
    /// A `.btf` that does not parse.
    #[error(transparent)]
    Dfmf(#[from] DfmfError),
    /// A basis that does not parse.
    #[error(transparent)]
    Basis(#[from] BasisError),
    /// A capture folder that does not open.
    #[error(transparent)]
    Capture(#[from] CaptureError),
    /// The path cannot be read.
    #[error(transparent)]
    Io(#[from] OutputError),
    /// Neither a `.btf`, a basis nor a capture folder.
    #[error("{path}: not a DFMF .btf (signature !DFMF), a btfgpu basis (safetensors) or a capture folder")]
    Unknown { path: String },
}

/// One channel of a `.btf`.
#[derive(Clone, Debug, Serialize)]
pub struct BtfChannelSummary {
    /// Channel name (`R`, `G`, `B` for header versions below 4).
    pub name: String,
    /// Bytes per stored scalar.
    pub scalar_size: u8,
    /// Components stored.
    pub components: usize,
}

/// What a DFMF `.btf` holds.
#[derive(Clone, Debug, Serialize)]
pub struct BtfSummary {
    /// The file.
    pub file: String,
    /// `!DFMF08FC` or `!DFMF08FCR`.
    pub signature: String,
    /// Common header version.
    pub header_version: u32,
    /// Header text fields.
    pub measurement_setup: String,
    /// Header text fields.
    pub image_sensor: String,
    /// Header text fields.
    pub light_source: String,
    /// Values multiplied by the light's cosine.
    pub cosine_flag: bool,
    /// Texels.
    pub width: usize,
    /// Texels.
    pub height: usize,
    /// Stored views.
    pub views: usize,
    /// Stored lights per view.
    pub lights: usize,
    /// Rotation matrices.
    pub rotations: usize,
    /// Largest component count of a channel.
    pub components: usize,
    /// Color model (11: log Y, U/Y, V/Y).
    pub color_model: u32,
    /// The channels.
    pub channels: Vec<BtfChannelSummary>,
}

impl BtfSummary {
    /// Summarises a parsed `.btf`.
    pub fn of(btf: &FactorizedBtf, file: &Path) -> Self {
        let h = &btf.header;
        let names = btf.channel_names();
        Self {
            file: file.display().to_string(),
            signature: if btf.rotations.is_some() {
                "!DFMF08FCR"
            } else {
                "!DFMF08FC"
            }
            .into(),
            header_version: h.version,
            measurement_setup: text80_str(&h.measurement_setup),
            image_sensor: text80_str(&h.image_sensor),
            light_source: text80_str(&h.light_source),
            cosine_flag: h.cosine_flag,
            width: btf.width,
            height: btf.height,
            views: btf.views.len(),
            lights: btf.lights.len(),
            rotations: btf.rotations.as_ref().map_or(0, |r| r.len()),
            components: btf.max_components(),
            color_model: btf.color_model,
            channels: btf
                .channels
                .iter()
                .zip(names)
                .map(|(c, name)| BtfChannelSummary {
                    name,
                    scalar_size: c.scalar.size(),
                    components: c.components,
                })
                .collect(),
        }
    }
}

impl fmt::Display for BtfSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "file            {}", self.file)?;
        writeln!(
            f,
            "signature       {} (header version {})",
            self.signature, self.header_version
        )?;
        writeln!(f, "setup           {}", self.measurement_setup)?;
        writeln!(f, "sensor          {}", self.image_sensor)?;
        writeln!(f, "light source    {}", self.light_source)?;
        writeln!(f, "cosine flag     {}", self.cosine_flag)?;
        writeln!(f, "texels          {} x {}", self.width, self.height)?;
        writeln!(
            f,
            "directions      {} views x {} lights = {} rows",
            self.views,
            self.lights,
            self.views * self.lights
        )?;
        let model = match self.color_model {
            11 => "(log Y, U/Y, V/Y)",
            0 => "(plain channels)",
            _ => "(unknown)",
        };
        write!(f, "color model     {} {model}", self.color_model)?;
        for c in &self.channels {
            write!(
                f,
                "\nchannel {:<7} {} components, {}-byte scalars",
                c.name, c.components, c.scalar_size
            )?;
        }
        Ok(())
    }
}

/// One channel of a basis.
#[derive(Clone, Debug, Serialize)]
pub struct BasisChannelSummary {
    /// `Y`, `U` or `V`.
    pub name: String,
    /// Basis vectors.
    pub rank: usize,
    /// Largest singular value.
    pub sigma_first: Option<f64>,
    /// Smallest kept singular value.
    pub sigma_last: Option<f64>,
}

/// What a class basis holds.
#[derive(Clone, Debug, Serialize)]
pub struct BasisSummary {
    /// The file.
    pub file: String,
    /// `btfgpu-basis`.
    pub format: String,
    /// Format version.
    pub version: String,
    /// Views.
    pub views: usize,
    /// Lights.
    pub lights: usize,
    /// View-light rows.
    pub rows: usize,
    /// Always 11.
    pub color_model: u32,
    /// The training materials.
    pub materials: Vec<String>,
    /// The channels.
    pub channels: Vec<BasisChannelSummary>,
    /// A residual basis's spec (`basis --residual`); `None` for a class basis.
    pub residual: Option<crate::residual::ResidualSpec>,
}

impl BasisSummary {
    /// Summarises a loaded basis.
    pub fn of(basis: &Basis, file: &Path) -> Self {
        Self {
            file: file.display().to_string(),
            format: BASIS_FORMAT.into(),
            version: BASIS_VERSION.into(),
            views: basis.views.len(),
            lights: basis.lights.len(),
            rows: basis.rows(),
            color_model: 11,
            materials: basis.materials.clone(),
            channels: CHANNEL_NAMES
                .iter()
                .zip(&basis.channels)
                .map(|(n, c)| BasisChannelSummary {
                    name: n.to_string(),
                    rank: c.rank(),
                    sigma_first: c.sigma.first().copied(),
                    sigma_last: c.sigma.last().copied(),
                })
                .collect(),
            residual: basis.residual.clone(),
        }
    }
}

impl fmt::Display for BasisSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "file            {}", self.file)?;
        writeln!(
            f,
            "format          {} version {}",
            self.format, self.version
        )?;
        writeln!(
            f,
            "directions      {} views x {} lights = {} rows",
            self.views, self.lights, self.rows
        )?;
        writeln!(f, "color model     11 (log Y, U/Y, V/Y)")?;
        match &self.residual {
            Some(r) => writeln!(f, "kind            residual basis: {r}")?,
            None => writeln!(f, "kind            class basis")?,
        }
        write!(f, "materials       {}", self.materials.join(", "))?;
        for c in &self.channels {
            write!(
                f,
                "\nchannel {:<7} rank {}, singular values {:.4e} .. {:.4e}",
                c.name,
                c.rank,
                c.sigma_first.unwrap_or(0.0),
                c.sigma_last.unwrap_or(0.0)
            )?;
        }
        Ok(())
    }
}

/// The dense layout of a capture, when it has one.
#[derive(Clone, Debug, Serialize)]
pub struct DenseSummary {
    /// Distinct views.
    pub views: usize,
    /// Distinct lights.
    pub lights: usize,
}

/// What a capture folder holds.
#[derive(Clone, Debug, Serialize)]
pub struct CaptureSummary {
    /// The folder.
    pub folder: String,
    /// `btfgpu-capture`.
    pub format: String,
    /// Manifest version.
    pub version: u32,
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Images.
    pub images: usize,
    /// Mono (luminance) images.
    pub mono: usize,
    /// RGB images.
    pub rgb: usize,
    /// Images with a mask.
    pub masked: usize,
    /// Range of view zenith angles, degrees.
    pub view_theta: [f64; 2],
    /// Range of light zenith angles, degrees.
    pub light_theta: [f64; 2],
    /// The dense layout, if every pair of its views and lights is present once.
    pub dense: Option<DenseSummary>,
}

impl CaptureSummary {
    /// Summarises an opened capture.
    pub fn of(cap: &Capture) -> Self {
        let m = &cap.manifest;
        let mono = m.images.iter().filter(|e| e.kind == Kind::Mono).count();
        let range = |v: Vec<f64>| {
            [
                v.iter().copied().fold(f64::INFINITY, f64::min),
                v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            ]
        };
        Self {
            folder: cap.dir.display().to_string(),
            format: m.format.clone(),
            version: m.version,
            width: m.width,
            height: m.height,
            images: m.images.len(),
            mono,
            rgb: m.images.len() - mono,
            masked: m.images.iter().filter(|e| e.mask.is_some()).count(),
            view_theta: range(m.images.iter().map(|e| e.view.to_degrees().0).collect()),
            light_theta: range(m.images.iter().map(|e| e.light.to_degrees().0).collect()),
            dense: DenseLayout::of(cap).ok().map(|d| DenseSummary {
                views: d.views.len(),
                lights: d.lights.len(),
            }),
        }
    }
}

impl fmt::Display for CaptureSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "capture         {}", self.folder)?;
        writeln!(f, "images          {} x {} texels", self.width, self.height)?;
        writeln!(
            f,
            "count           {} ({} mono, {} rgb, {} with a mask)",
            self.images, self.mono, self.rgb, self.masked
        )?;
        writeln!(
            f,
            "view zenith     {:.2} .. {:.2} degrees",
            self.view_theta[0], self.view_theta[1]
        )?;
        writeln!(
            f,
            "light zenith    {:.2} .. {:.2} degrees",
            self.light_theta[0], self.light_theta[1]
        )?;
        match &self.dense {
            Some(d) => write!(
                f,
                "dense           yes: {} views x {} lights",
                d.views, d.lights
            ),
            None => write!(f, "dense           no (sparse capture)"),
        }
    }
}

/// A summary of any of the three kinds.
#[derive(Clone, Debug, Serialize)]
#[serde(untagged)]
pub enum Summary {
    /// A `.btf`.
    Btf(BtfSummary),
    /// A basis.
    Basis(BasisSummary),
    /// A capture folder.
    Capture(CaptureSummary),
}

impl fmt::Display for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Summary::Btf(s) => s.fmt(f),
            Summary::Basis(s) => s.fmt(f),
            Summary::Capture(s) => s.fmt(f),
        }
    }
}

/// Reads `path` (a `.btf`, a basis or a capture folder) and summarises it.
pub fn describe(path: &Path) -> Result<Summary, InfoError> {
    match sniff(path)? {
        FileKind::Folder => Ok(Summary::Capture(CaptureSummary::of(&Capture::open(path)?))),
        FileKind::Dfmf => Ok(Summary::Btf(BtfSummary::of(
            &FactorizedBtf::read(path)?,
            path,
        ))),
        FileKind::Safetensors => Ok(Summary::Basis(BasisSummary::of(&Basis::load(path)?, path))),
        _ => Err(InfoError::Unknown {
            path: path.display().to_string(),
        }),
    }
}
