//! Synthetic material classes: measured-like BTFs with mesoscale effects (parallax,
//! self-shadowing and masking, inter-reflection between grains) on top of spatially
//! varying diffuse color, specular strength and roughness. See [`material`] for the model.
//!
//! [`synthesize`] renders a material at every view-light pair of two direction sets, a view
//! at a time, straight into the streaming compressor ([`crate::compress`]), so the dense
//! matrix (18 GB for 256 x 256 texels) is never held.

pub mod material;

pub use material::{Class, Material, MaterialSpec, Params};

use faer::Mat;

use crate::compress::{compress, CompressError, CompressParams, RowSource};
use crate::directions::DirectionSet;
use crate::formats::dfmf::FactorizedBtf;

/// Texels rendered together by one task.
const TEXEL_CHUNK: usize = 1024;

/// A material as a row source: rows `view * lights + light`, color model 11.
pub struct SynthSource<'a> {
    material: &'a Material,
    views: &'a DirectionSet,
    lights: &'a DirectionSet,
    cached: Option<(usize, material::ViewSamples)>,
}

impl<'a> SynthSource<'a> {
    /// A source over `material` at the given directions.
    pub fn new(material: &'a Material, views: &'a DirectionSet, lights: &'a DirectionSet) -> Self {
        Self {
            material,
            views,
            lights,
            cached: None,
        }
    }
}

impl RowSource for SynthSource<'_> {
    fn rows(&self) -> usize {
        self.views.len() * self.lights.len()
    }

    fn cols(&self) -> usize {
        self.material.width() * self.material.height()
    }

    fn channels(&self) -> usize {
        3
    }

    fn fill(
        &mut self,
        start: usize,
        end: usize,
        out: &mut [Mat<f64>],
    ) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
        use rayon::prelude::*;
        let nl = self.lights.len();
        let mut row = start;
        while row < end {
            // The rows of one view: its ray march once, then its lights in parallel.
            let v = row / nl;
            let group_end = end.min((v + 1) * nl);
            if self.cached.as_ref().is_none_or(|(cv, _)| *cv != v) {
                let vs = self.material.view_samples(self.views.get(v).to_vec());
                self.cached = Some((v, vs));
            }
            let (_, vs) = self.cached.as_ref().expect("cached view");
            let (material, lights) = (self.material, self.lights);
            // Parallel over texel ranges; each range renders all lights of the view and
            // writes its own columns of the three (column-major) blocks.
            let [o0, o1, o2] = out else {
                return Err("the synthetic source has three channels".into());
            };
            o0.as_mut()
                .par_col_chunks_mut(TEXEL_CHUNK)
                .zip(o1.as_mut().par_col_chunks_mut(TEXEL_CHUNK))
                .zip(o2.as_mut().par_col_chunks_mut(TEXEL_CHUNK))
                .enumerate()
                .for_each(|(ci, ((mut c0, mut c1), mut c2))| {
                    let t0 = ci * TEXEL_CHUNK;
                    let mut rgb = vec![[0.0; 3]; c0.ncols()];
                    for r in row..group_end {
                        material.shade_texels(vs, t0, lights.get(r % nl).to_vec(), &mut rgb);
                        let i = r - start;
                        for (j, c) in rgb.iter().enumerate() {
                            let e = crate::color::encode(*c).expect("rendered values are finite");
                            c0[(i, j)] = e[0];
                            c1[(i, j)] = e[1];
                            c2[(i, j)] = e[2];
                        }
                    }
                });
            row = group_end;
        }
        Ok(())
    }
}

/// Renders a material at every pair of `views` x `lights` into a compressed color model 11
/// BTF with the cosine flag set; `progress(rows_done)`.
pub fn synthesize(
    material: &Material,
    views: &DirectionSet,
    lights: &DirectionSet,
    params: &CompressParams,
    progress: &mut dyn FnMut(usize),
) -> Result<FactorizedBtf, CompressError> {
    let mut src = SynthSource::new(material, views, lights);
    // Blocks of whole views, so each view's ray march runs once.
    let params = CompressParams {
        block_rows: if params.block_rows == 0 {
            lights.len()
        } else {
            params.block_rows
        },
        ..params.clone()
    };
    let channels = compress(&mut src, &params, progress)?;
    let mut btf =
        FactorizedBtf::model11(views, lights, material.width(), material.height(), channels);
    btf.header.cosine_flag = true;
    btf.header.measurement_setup = crate::formats::dfmf::text80(&format!(
        "btfgpu synth {} seed {}",
        material.spec.class.name(),
        material.spec.seed
    ));
    Ok(btf)
}
