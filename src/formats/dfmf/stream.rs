//! The stream writer: `SxV` factors written texel range by texel range.

use std::io::Write;
use std::path::Path;

use super::write::write_scalars_f32;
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
        Self::create_inner(path, skeleton, None)
    }

    /// [`StreamWriter::create`] with each channel's `U` (rows x C) given as a matrix, the
    /// skeleton's `u` empty: `U` is converted and written a block of rows at a time, so
    /// the basis is never copied whole into the file's row-major layout. The same bytes
    /// as a skeleton holding `U`.
    pub fn create_with_u(
        path: &Path,
        skeleton: &FactorizedBtf,
        u: &[faer::MatRef<'_, f64>],
    ) -> Result<Self, DfmfError> {
        let p = path.display().to_string();
        let rows = skeleton.rows();
        if u.len() != skeleton.channels.len()
            || skeleton
                .channels
                .iter()
                .zip(u)
                .any(|(ch, m)| !ch.u.is_empty() || m.nrows() != rows || m.ncols() != ch.components)
        {
            return Err(DfmfError::Inconsistent {
                path: p,
                message: format!(
                    "{} U matrices for {} channels of {rows} rows (the skeleton's U must be empty)",
                    u.len(),
                    skeleton.channels.len()
                ),
            });
        }
        Self::create_inner(path, skeleton, Some(u))
    }

    fn create_inner(
        path: &Path,
        skeleton: &FactorizedBtf,
        u: Option<&[faer::MatRef<'_, f64>]>,
    ) -> Result<Self, DfmfError> {
        use std::io::{Seek, SeekFrom};
        let p = path.display().to_string();
        skeleton.validate_sizes(&p, false, u.is_none())?;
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
            for (i, ch) in skeleton.channels.iter().enumerate() {
                let mut head = Vec::new();
                skeleton.write_channel_head(&mut head, ch).map_err(io)?;
                w.seek(SeekFrom::Start(offset)).map_err(io)?;
                w.write_all(&head).map_err(io)?;
                offset += head.len() as u64;
                if let Some(u) = u {
                    let written = write_u_rows(&mut w, ch.scalar, u[i]).map_err(io)?;
                    offset += written;
                }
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
            write_scalars_f32(&mut buf, scalar, &values[(t - t0) * c..(t - t0 + run) * c])
                .map_err(io)?;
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

/// Writes `u` row-major (row 0 first) as `scalar`s, a block of rows at a time through
/// [`super::write::write_scalars`] (the bytes a row-major copy would give); returns the
/// bytes written.
fn write_u_rows(
    w: &mut impl Write,
    scalar: Scalar,
    u: faer::MatRef<'_, f64>,
) -> std::io::Result<u64> {
    const BLOCK: usize = 64;
    let (rows, k) = (u.nrows(), u.ncols());
    for r0 in (0..rows).step_by(BLOCK) {
        let block = crate::layout::row_major_of(u.subrows(r0, BLOCK.min(rows - r0)), |x| x);
        super::write::write_scalars(w, scalar, &block)?;
    }
    Ok((rows * k * scalar.size() as usize) as u64)
}
