//! Writing DFMF files: the whole file at once (atomically), or its prefix and channel
//! heads for the stream writer.

use std::io::Write;
use std::path::Path;

use half::f16;

use super::*;

impl FactorizedBtf {
    /// Writes the file atomically (temporary file, then rename).
    pub fn write(&self, path: &Path) -> Result<(), DfmfError> {
        let p = path.display().to_string();
        self.validate(&p)?;
        let io = |source| DfmfError::Io {
            path: p.clone(),
            source,
        };
        crate::output::write_atomically(path, |w| self.write_to(w).map_err(io))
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
    pub(super) fn write_prefix(&self, w: &mut impl Write) -> std::io::Result<()> {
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
        if h.fields().cosine_flag {
            w.write_all(&(h.cosine_flag as u32).to_le_bytes())?;
        }
        if h.fields().xml {
            w.write_all(&(h.xml.len() as u32).to_le_bytes())?;
            w.write_all(&h.xml)?;
        }
        if h.fields().channel_names {
            w.write_all(&(h.channel_names.len() as u32).to_le_bytes())?;
            for name in &h.channel_names {
                w.write_all(&(name.len() as u32).to_le_bytes())?;
                w.write_all(name)?;
            }
        }
        w.write_all(&(self.views.len() as u32).to_le_bytes())?;
        for v in self.views.as_slice() {
            w.write_all(&(v.theta as f32).to_le_bytes())?;
            w.write_all(&(v.phi as f32).to_le_bytes())?;
            w.write_all(&(self.lights.len() as u32).to_le_bytes())?;
            for l in self.lights.as_slice() {
                w.write_all(&(l.theta as f32).to_le_bytes())?;
                w.write_all(&(l.phi as f32).to_le_bytes())?;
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
    pub(super) fn write_channel_head(
        &self,
        w: &mut impl Write,
        ch: &Channel,
    ) -> std::io::Result<()> {
        w.write_all(&[ch.scalar.size()])?;
        w.write_all(&(ch.components as u32).to_le_bytes())?;
        w.write_all(&(self.rows() as u32).to_le_bytes())?;
        w.write_all(&(self.texels() as u32).to_le_bytes())?;
        write_scalars(w, ch.scalar, &ch.sigma)?;
        write_scalars(w, ch.scalar, &ch.u)
    }
}

/// [`write_scalars`] of f32 values: the same bytes (f32 -> f64 is exact, so rounding to
/// f16 gives the same value either way), converted a slice at a time (F16C where the CPU
/// has it).
pub(super) fn write_scalars_f32(
    w: &mut impl Write,
    scalar: Scalar,
    xs: &[f32],
) -> std::io::Result<()> {
    use half::slice::HalfFloatSliceExt;
    match scalar {
        Scalar::F16 if cfg!(target_endian = "little") => {
            let mut half = vec![f16::ZERO; xs.len().min(1 << 16)];
            for chunk in xs.chunks(1 << 16) {
                let h = &mut half[..chunk.len()];
                h.convert_from_f32_slice(chunk);
                w.write_all(bytemuck::cast_slice(h))?;
            }
            Ok(())
        }
        Scalar::F32 if cfg!(target_endian = "little") => w.write_all(bytemuck::cast_slice(xs)),
        _ => {
            let wide: Vec<f64> = xs.iter().map(|&x| x as f64).collect();
            write_scalars(w, scalar, &wide)
        }
    }
}

/// Writes `xs` as `scalar`s, little endian. Large inputs are converted a batch of chunks at
/// a time in parallel (the same bytes, in order).
pub(super) fn write_scalars(w: &mut impl Write, scalar: Scalar, xs: &[f64]) -> std::io::Result<()> {
    use rayon::prelude::*;
    const CHUNK: usize = 1 << 16;
    const BATCH: usize = 32 * CHUNK;
    for batch in xs.chunks(BATCH) {
        let bytes: Vec<Vec<u8>> = batch
            .par_chunks(CHUNK)
            .map(|chunk| scalar_bytes(scalar, chunk))
            .collect();
        for b in &bytes {
            w.write_all(b)?;
        }
    }
    Ok(())
}

/// The bytes of `xs` as `scalar`s, little endian.
fn scalar_bytes(scalar: Scalar, xs: &[f64]) -> Vec<u8> {
    let mut buf = Vec::with_capacity(xs.len() * scalar.size() as usize);
    match scalar {
        Scalar::F16 => {
            for &x in xs {
                buf.extend_from_slice(&f16::from_f64(x).to_le_bytes());
            }
        }
        Scalar::F32 => {
            for &x in xs {
                buf.extend_from_slice(&(x as f32).to_le_bytes());
            }
        }
        Scalar::F64 => {
            for &x in xs {
                buf.extend_from_slice(&x.to_le_bytes());
            }
        }
    }
    buf
}
