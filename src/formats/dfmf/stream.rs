//! The stream writer: `SxV` factors written texel range by texel range.

use std::io::Write;
use std::path::Path;

use super::write::write_scalars;
use super::*;

/// Writes a DFMF file whose `SxV` factors arrive in pieces (ranges of texels, any order),
/// so a reconstruction streams its coefficients to disk instead of holding them. The
/// layout is fixed up front; pieces go to their offsets (texel rows bottom-up). The file is
/// a temporary beside the target until [`StreamWriter::finish`], which checks that every
/// texel of every channel was written.
pub struct StreamWriter {
    file: crate::output::PartialFile,
    width: usize,
    height: usize,
    /// Per channel: scalar, components, offset of `SxV`.
    channels: Vec<(Scalar, usize, u64)>,
    /// Per channel and texel: written yet.
    written: Vec<Vec<bool>>,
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
        let mut file = crate::output::PartialFile::create(path)?;
        let mut offset;
        let mut channels = Vec::with_capacity(skeleton.channels.len());
        {
            let mut w = std::io::BufWriter::new(file.file_mut());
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
                channels.push((ch.scalar, ch.components, offset));
                offset += (skeleton.texels() * ch.components * ch.scalar.size() as usize) as u64;
            }
            w.flush().map_err(io)?;
        }
        file.file_mut().set_len(offset).map_err(io)?;
        Ok(Self {
            written: vec![vec![false; skeleton.texels()]; skeleton.channels.len()],
            file,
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
        let (scalar, c, base) = self.channels[channel];
        assert_eq!(values.len() % c.max(1), 0, "whole texels");
        let n = values.len() / c.max(1);
        assert!(t0 + n <= self.width * self.height, "texels in range");
        let target = self.file.target().display().to_string();
        let io = |source| DfmfError::Io {
            path: target.clone(),
            source,
        };
        // Each texel once: a range written twice must not hide one never written.
        let written = &mut self.written[channel];
        if let Some(tw) = (t0..t0 + n).find(|&t| written[t]) {
            return Err(DfmfError::Inconsistent {
                path: target.clone(),
                message: format!("channel {channel}: texel {tw} written twice"),
            });
        }
        written[t0..t0 + n].fill(true);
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
            let f = self.file.file_mut();
            f.seek(SeekFrom::Start(base + file_texel * c as u64 * size))
                .map_err(io)?;
            f.write_all(&buf).map_err(io)?;
            t += run;
        }
        Ok(())
    }

    /// Checks completeness, then moves the file into place.
    pub fn finish(self) -> Result<(), DfmfError> {
        let p = self.file.target().display().to_string();
        let texels = self.width * self.height;
        for (i, w) in self.written.iter().enumerate() {
            if let Some(first) = w.iter().position(|&x| !x) {
                let done = w.iter().filter(|&&x| x).count();
                return Err(DfmfError::Inconsistent {
                    path: p,
                    message: format!(
                        "channel {i}: {done} of {texels} texels written (texel {first} is missing)"
                    ),
                });
            }
        }
        self.file.commit()?;
        Ok(())
    }
}
