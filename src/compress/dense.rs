//! A dense capture as a [`RowSource`] for the streaming compressor: rows in
//! `view * lights + light` order, images loaded in parallel block by block and encoded
//! into color model 11 on the way.

use rayon::prelude::*;

use super::RowSource;
use crate::capture::{Capture, CaptureError, DenseLayout, Kind};
use crate::color;

/// A dense capture read block by block.
pub struct DenseSource<'a> {
    capture: &'a Capture,
    layout: &'a DenseLayout,
}

impl<'a> DenseSource<'a> {
    /// A source over a capture and its checked layout.
    pub fn new(capture: &'a Capture, layout: &'a DenseLayout) -> Self {
        Self { capture, layout }
    }

    fn encoded_row(&self, row: usize) -> Result<Vec<[f64; 3]>, CaptureError> {
        let idx = self.layout.image_of_row[row];
        let img = self.capture.load(idx)?;
        let path = self.capture.dir.join(&img.entry.file).display().to_string();
        if let Some(mask) = &img.mask {
            if let Some(px) = mask.iter().position(|&m| !m) {
                return Err(CaptureError::NotDense {
                    path,
                    message: format!(
                        "pixel (x {}, y {}) is masked out; compression needs complete images",
                        px % img.image.width,
                        px / img.image.width
                    ),
                });
            }
        }
        let c = img.image.channels;
        Ok(img
            .image
            .data
            .chunks_exact(c)
            .map(|px| {
                let rgb = match img.entry.kind {
                    Kind::Mono => [px[0] as f64; 3],
                    Kind::Rgb => [px[0] as f64, px[1] as f64, px[2] as f64],
                };
                color::encode(rgb).expect("pixels were checked finite")
            })
            .collect())
    }
}

impl RowSource for DenseSource<'_> {
    fn rows(&self) -> usize {
        self.layout.image_of_row.len()
    }

    fn cols(&self) -> usize {
        self.capture.manifest.width * self.capture.manifest.height
    }

    fn channels(&self) -> usize {
        3
    }

    fn fill(
        &mut self,
        start: usize,
        end: usize,
        out: &mut [faer::MatMut<'_, f64>],
    ) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
        let rows: Vec<Vec<[f64; 3]>> = (start..end)
            .into_par_iter()
            .map(|row| self.encoded_row(row))
            .collect::<Result<_, _>>()?;
        crate::compress::scatter_rows(&rows, out);
        Ok(())
    }
}

/// Compresses a dense capture into a color model 11 BTF on the capture's own direction
/// sets; `progress(rows_done)` after each block.
pub fn compress_dense(
    capture: &Capture,
    layout: &DenseLayout,
    params: &crate::compress::CompressParams,
    progress: &mut dyn FnMut(usize),
) -> Result<crate::formats::dfmf::FactorizedBtf, crate::compress::CompressError> {
    let mut source = DenseSource::new(capture, layout);
    let channels = crate::compress::compress(&mut source, params, progress)?;
    Ok(crate::formats::dfmf::FactorizedBtf::model11(
        &layout.views,
        &layout.lights,
        capture.manifest.width,
        capture.manifest.height,
        channels,
    ))
}

/// Writes the dense capture of a factorized BTF: one linear RGB image per view-light pair,
/// in row order, at the BTF's own directions. Fails for a BTF that cannot be decoded to
/// RGB.
pub fn write_dense_from_btf(
    btf: &crate::formats::dfmf::FactorizedBtf,
    dir: &std::path::Path,
    precision: crate::formats::Scalar,
    progress: &mut dyn FnMut(usize),
) -> Result<std::path::PathBuf, CaptureError> {
    let mut w = crate::capture::CaptureWriter::new(dir, btf.width, btf.height, precision)?;
    let (views, lights) = (btf.views.clone(), btf.lights.clone());
    let nl = lights.len();
    let rows = views.len() * nl;
    // Decode and write a view's worth of images in parallel, list them in row order.
    let mut done = 0;
    for chunk_start in (0..rows).step_by(nl.max(64)) {
        let chunk_end = (chunk_start + nl.max(64)).min(rows);
        (chunk_start..chunk_end)
            .into_par_iter()
            .try_for_each(|row| {
                let img = crate::formats::decode::decode_rgb(btf, row / nl, row % nl)?;
                w.write_file(&dense_file_name(row), Kind::Rgb, &img)
            })?;
        for row in chunk_start..chunk_end {
            w.push_entry(
                &dense_file_name(row),
                Kind::Rgb,
                views.get(row / nl),
                lights.get(row % nl),
            );
        }
        done = chunk_end;
        progress(done);
    }
    debug_assert_eq!(done, rows);
    w.finish()
}

fn dense_file_name(row: usize) -> String {
    format!("img-{row:05}.exr")
}
