//! Reading DFMF files: every count is checked against the bytes left before anything is
//! allocated, and every error names the field and its byte offset.

use crate::limits::MAX_CHANNELS;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;

use half::f16;

use super::*;

impl FactorizedBtf {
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

fn to_set(list: &[[f32; 2]]) -> DirectionSet {
    DirectionSet::new(
        list.iter()
            .map(|a| Direction::new(a[0] as f64, a[1] as f64))
            .collect(),
    )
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
    let fields = VersionFields::of(version);
    let cosine_flag = if fields.cosine_flag {
        let at = cur.offset;
        match cur.u32("cosine flag")? {
            0 => false,
            1 => true,
            v => return Err(cur.invalid("cosine flag", at, format!("{v} is not 0 or 1"))),
        }
    } else {
        false
    };
    let xml = if fields.xml {
        let n = cur.u32("xml length")?;
        cur.bytes("xml", n as usize)?
    } else {
        Vec::new()
    };
    let mut channel_names = Vec::new();
    if fields.channel_names {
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
    let mut lights: Vec<[f32; 2]> = Vec::new();
    let mut views_f32: Vec<[f32; 2]> = Vec::with_capacity(view_count as usize);
    for vi in 0..view_count {
        let theta = cur.f32("view theta")?;
        let phi = cur.f32("view phi")?;
        views_f32.push([theta, phi]);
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
    for (what, list) in [("view direction", &views_f32), ("light direction", &lights)] {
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
        let at_u = cur.offset;
        let u = cur.scalars("U", scalar, rows * c)?;
        let at_sxv = cur.offset;
        let mut sxv_file = cur.scalars("SxV", scalar, texels * c)?;
        // A NaN or infinite factor poisons every value it touches: refuse it here, named.
        let (cu, w) = (c as usize, width as usize);
        let size = scalar.size() as u64;
        if let Some(i) = u.iter().position(|x| !x.is_finite()) {
            return Err(DfmfError::NonFinite {
                path: path.to_string(),
                channel: ci,
                factor: "U",
                at: format!("row {}, component {}", i / cu, i % cu),
                value: u[i],
                offset: at_u + i as u64 * size,
            });
        }
        if let Some(i) = sxv_file.iter().position(|x| !x.is_finite()) {
            let ft = i / cu;
            let (fy, x) = (ft / w, ft % w);
            return Err(DfmfError::NonFinite {
                path: path.to_string(),
                channel: ci,
                factor: "SxV",
                at: format!(
                    "texel (x {x}, y {}), component {}",
                    height as usize - 1 - fy,
                    i % cu
                ),
                value: sxv_file[i],
                offset: at_sxv + i as u64 * size,
            });
        }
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
        views: to_set(&views_f32),
        lights: to_set(&lights),
        width: width as usize,
        height: height as usize,
        color_model,
        color_mean,
        color_transform,
        channels,
    })
}
